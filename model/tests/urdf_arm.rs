//! The URDF loader: the paper's arm as a URDF against the closed-form `TwoLinkPlanar`, the
//! config's mount, mass scale, armature and friction, and one test per load error.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use tdyn_model::{
    Arm, JointVec, Joints, MAX_JOINTS, Manipulator, TwoLinkParams, TwoLinkPlanar, UrdfArm,
    UrdfArmConfig, UrdfError,
};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn load(urdf: &str, base: &str, tool: &str) -> UrdfArm {
    UrdfArm::load(&UrdfArmConfig::new(urdf, base, tool), &repo()).unwrap()
}

fn panda() -> UrdfArm {
    load("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp")
}

fn mixed_cfg() -> UrdfArmConfig {
    UrdfArmConfig::new("model/tests/data/mixed_chain.urdf", "base", "tool")
}

/// Deterministic pseudo-random states (a simple LCG: no dependency, same on every machine).
fn states(dof: usize, count: usize) -> Vec<(Joints, Joints)> {
    let mut seed: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = move || {
        seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    (0..count)
        .map(|_| {
            let mut q = Joints::zeros();
            let mut qd = Joints::zeros();
            for i in 0..dof {
                q[i] = 2.5 * next();
                qd[i] = 2.0 * next();
            }
            (q, qd)
        })
        .collect()
}

fn load_err(text: &str, cfg: &UrdfArmConfig) -> String {
    UrdfArm::from_urdf_str(text, Path::new("test.urdf"), cfg)
        .unwrap_err()
        .to_string()
}

#[test]
fn paper_urdf_matches_two_link_planar() {
    let urdf = load("models/paper_two_link/two_link.urdf", "base", "tip");
    let planar = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
    assert_eq!(urdf.dof(), 2);
    assert_eq!(urdf.joint_names(), Arm::joint_names(&planar));
    for (q, qd) in states(2, 200) {
        let (q2, qd2) = (
            JointVec::<2>::new(q[0], q[1]),
            JointVec::<2>::new(qd[0], qd[1]),
        );
        let t = urdf.terms(&q, &qd);
        let close = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
                "{what}: {a} vs {b} at q {q2:?} qd {qd2:?}"
            )
        };
        let (m, v, j, jd) = (
            planar.mass_matrix(&q2),
            planar.bias_forces(&q2, &qd2),
            planar.jacobian(&q2),
            planar.jacobian_dot_qd(&q2, &qd2),
        );
        for r in 0..2 {
            close(t.bias[r], v[r], "v");
            close(t.jdot_qd[r + 1], jd[r], "Jdot qd");
            for c in 0..2 {
                close(t.mass[(r, c)], m[(r, c)], "M");
                close(t.jacobian[(r + 1, c)], j[(r, c)], "J");
            }
        }
        let x = planar.forward_kinematics(&q2);
        close(t.tool.position_m[1], x[0], "y");
        close(t.tool.position_m[2], x[1], "z");
        // The planar arm's own Arm view says the same in all six rows.
        let p = Arm::terms(&planar, &q, &qd);
        for r in 0..6 {
            close(t.jdot_qd[r], p.jdot_qd[r], "Jdot qd (Arm)");
            for c in 0..2 {
                close(t.jacobian[(r, c)], p.jacobian[(r, c)], "J (Arm)");
            }
        }
        for r in 0..3 {
            close(
                t.tool.position_m[r],
                p.tool.position_m[r],
                "tool position (Arm)",
            );
            for c in 0..3 {
                close(
                    t.tool.rotation[(r, c)],
                    p.tool.rotation[(r, c)],
                    "tool rotation (Arm)",
                );
            }
        }
        for i in 0..2 {
            close(t.gravity[i], p.gravity[i], "g (Arm)");
            close(
                Arm::gravity_torques(&urdf, &q)[i],
                Arm::gravity_torques(&planar, &q)[i],
                "gravity_torques (Arm)",
            );
        }
        close(
            urdf.potential_energy_j(&q),
            planar.potential_energy_j(&q),
            "potential energy",
        );
        assert_eq!(p.mass[(5, 5)], 1.0);
    }
}

/// The gradient of the potential energy is the gravity torque (checks `potential_energy_j`,
/// which Pinocchio's golden values do not cover).
#[test]
fn gravity_torques_are_the_potential_gradient() {
    for arm in [panda(), UrdfArm::load(&mixed_cfg(), &repo()).unwrap()] {
        for (q, _) in states(arm.dof(), 10) {
            let g = arm.gravity_torques(&q);
            for i in 0..arm.dof() {
                let mut dq = Joints::zeros();
                dq[i] = 1e-6;
                let fd =
                    (arm.potential_energy_j(&(q + dq)) - arm.potential_energy_j(&(q - dq))) / 2e-6;
                assert!(
                    (fd - g[i]).abs() < 1e-6 * (1.0 + g[i].abs()),
                    "{fd} vs {}",
                    g[i]
                );
            }
        }
    }
}

fn rpy(r: f64, p: f64, y: f64) -> Matrix3<f64> {
    *(nalgebra::Rotation3::from_euler_angles(r, p, y)).matrix()
}

#[test]
fn mounted_base_moves_the_tool_and_turns_gravity() {
    let plain = UrdfArm::load(&mixed_cfg(), &repo()).unwrap();
    let mut cfg = mixed_cfg();
    cfg.base_xyz_m = [0.5, -1.0, 0.8];
    cfg.base_rpy_rad = [0.3, -0.6, 1.1];
    let mounted = UrdfArm::load(&cfg, &repo()).unwrap();
    let r = rpy(0.3, -0.6, 1.1);
    let p = Vector3::new(0.5, -1.0, 0.8);
    // The unmounted arm in a world whose gravity is the mounted one's, seen from the root.
    let mut turned = mixed_cfg();
    let g_root = r.transpose() * Vector3::new(0.0, 0.0, -9.81);
    turned.gravity_mps2 = [g_root[0], g_root[1], g_root[2]];
    let turned = UrdfArm::load(&turned, &repo()).unwrap();
    for (q, qd) in states(4, 20) {
        let a = plain.terms(&q, &qd);
        let b = mounted.terms(&q, &qd);
        let c = turned.terms(&q, &qd);
        assert!((b.tool.position_m - (r * a.tool.position_m + p)).norm() < 1e-12);
        assert!((b.tool.rotation - r * a.tool.rotation).norm() < 1e-12);
        for i in 0..4 {
            let ja = a.jacobian.column(i);
            let jb = b.jacobian.column(i);
            assert!((jb.fixed_rows::<3>(0) - r * ja.fixed_rows::<3>(0)).norm() < 1e-12);
            assert!((jb.fixed_rows::<3>(3) - r * ja.fixed_rows::<3>(3)).norm() < 1e-12);
        }
        assert!((b.mass - a.mass).norm() < 1e-12);
        assert!((b.gravity - c.gravity).norm() < 1e-11);
        assert!((b.bias - c.bias).norm() < 1e-11);
        assert!(
            (b.gravity - a.gravity).norm() > 1e-3,
            "the mount must change gravity"
        );
    }
}

#[test]
fn mass_scale_armature_and_friction_enter_where_they_should() {
    let arm = panda();
    let mut cfg = UrdfArmConfig::new("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp");
    cfg.mass_scale = vec![2.0; 7];
    let doubled = UrdfArm::load(&cfg, &repo()).unwrap();
    cfg.mass_scale = vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.5];
    let heavy_hand = UrdfArm::load(&cfg, &repo()).unwrap();
    cfg.mass_scale.clear();
    cfg.armature_kgm2 = vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7];
    cfg.friction_nms_per_rad = vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
    let geared = UrdfArm::load(&cfg, &repo()).unwrap();
    assert!((doubled.moving_mass_kg() - 2.0 * arm.moving_mass_kg()).abs() < 1e-12);
    for (q, qd) in states(7, 10) {
        let a = arm.terms(&q, &qd);
        let d = doubled.terms(&q, &qd);
        let h = heavy_hand.terms(&q, &qd);
        let g = geared.terms(&q, &qd);
        let m7 = a.mass.fixed_view::<7, 7>(0, 0);
        assert!((d.mass.fixed_view::<7, 7>(0, 0) - m7 * 2.0).norm() < 1e-12);
        assert!((d.bias - a.bias * 2.0).norm() < 1e-10);
        assert_eq!(d.jacobian, a.jacobian);
        // Scaling the last body by 1.5 adds half its inertia, seen through the Jacobian of
        // that body: a nonzero, positive semidefinite change.
        let delta = h.mass - a.mass;
        assert!(delta.norm() > 1e-6);
        assert!(delta.symmetric_eigenvalues().iter().all(|&e| e > -1e-12));
        for i in 0..7 {
            assert!((g.mass[(i, i)] - a.mass[(i, i)] - 0.1 * (i + 1) as f64).abs() < 1e-12);
            let expect = a.bias[i] + (i + 1) as f64 * qd[i];
            assert!((g.bias[i] - expect).abs() < 1e-12);
            assert_eq!(g.gravity[i], a.gravity[i]);
        }
    }
}

#[test]
fn panda_model_has_its_urdf_limits_and_the_hand_mass() {
    let arm = panda();
    assert_eq!(arm.dof(), 7);
    assert_eq!(arm.joint_names()[3], "panda_joint4");
    let l = arm.limits();
    assert_eq!((l.lower[3], l.upper[3]), (-3.0718, -0.0698));
    assert_eq!((l.velocity[4], l.effort[4]), (2.61, 12.0));
    assert_eq!(l.effort[7], 0.0);
    // Links 1-7, the hand and both (locked) fingers.
    let expect = 4.970684
        + 0.646926
        + 3.228604
        + 3.587895
        + 1.225946
        + 1.666555
        + 0.735522
        + 0.73
        + 0.015
        + 0.015;
    assert!((arm.moving_mass_kg() - expect).abs() < 1e-12);
    assert_eq!(arm.body_links()[6], "panda_link7");

    let ur5 = load("models/ur5/ur5_robot.urdf", "base_link", "tool0");
    assert_eq!(ur5.dof(), 6);
    let two = load("models/paper_two_link/two_link.urdf", "base", "tip");
    assert_eq!(two.limits().upper[0], f64::INFINITY);
}

#[test]
fn config_reads_from_toml_with_defaults_and_rejects_unknown_keys() {
    let cfg: UrdfArmConfig = toml::from_str(
        r#"
        urdf = "models/ur5/ur5_robot.urdf"
        base_link = "base_link"
        tool_link = "tool0"
        "#,
    )
    .unwrap();
    assert_eq!(
        cfg,
        UrdfArmConfig::new("models/ur5/ur5_robot.urdf", "base_link", "tool0")
    );
    assert_eq!(cfg.gravity_mps2, [0.0, 0.0, -9.81]);
    let err = toml::from_str::<UrdfArmConfig>(
        r#"
        urdf = "a.urdf"
        base_link = "b"
        tool_link = "t"
        armature = [0.1]
        "#,
    )
    .unwrap_err();
    assert!(err.to_string().contains("armature"), "{err}");
}

// ---- errors: each names the key or element and says what to do ----

#[test]
fn unknown_link_lists_the_links() {
    let cfg = UrdfArmConfig::new("models/ur5/ur5_robot.urdf", "base_link", "tool_0");
    let msg = UrdfArm::load(&cfg, &repo()).unwrap_err().to_string();
    assert!(
        msg.starts_with("tool_link = `tool_0` is not a link"),
        "{msg}"
    );
    assert!(
        msg.contains("`tool0`") && msg.contains("`wrist_3_link`"),
        "{msg}"
    );
}

#[test]
fn tool_not_below_base_is_refused_with_the_path() {
    let cfg = UrdfArmConfig::new("models/panda/panda.urdf", "panda_link5", "panda_link3");
    let msg = UrdfArm::load(&cfg, &repo()).unwrap_err().to_string();
    assert!(
        msg.starts_with("tool_link = `panda_link3` is not below base_link"),
        "{msg}"
    );
    assert!(
        msg.contains("`panda_link2`") && msg.contains("pick a base_link"),
        "{msg}"
    );
    let cfg = UrdfArmConfig::new("models/panda/panda.urdf", "panda_link7", "panda_hand");
    let msg = UrdfArm::load(&cfg, &repo()).unwrap_err().to_string();
    assert!(msg.contains("no moving joint"), "{msg}");
}

#[test]
fn missing_file_and_bad_xml_are_reported() {
    let cfg = UrdfArmConfig::new("models/nope.urdf", "a", "b");
    let err = UrdfArm::load(&cfg, &repo()).unwrap_err();
    assert!(matches!(err, UrdfError::Read { .. }));
    assert!(err.to_string().contains("nope.urdf"), "{err}");
    let msg = load_err("<robot name='x'><link name='a'>", &cfg);
    assert!(msg.contains("not a valid URDF"), "{msg}");
}

fn link(name: &str, mass: f64) -> String {
    format!(
        "<link name='{name}'><inertial><origin xyz='0 0 0.1'/><mass value='{mass}'/>\
         <inertia ixx='0.01' ixy='0' ixz='0' iyy='0.01' iyz='0' izz='0.01'/></inertial></link>"
    )
}

fn joint(name: &str, kind: &str, parent: &str, child: &str, extra: &str) -> String {
    format!(
        "<joint name='{name}' type='{kind}'><parent link='{parent}'/><child link='{child}'/>\
         <origin xyz='0 0 0.2' rpy='0 0 0'/><axis xyz='0 1 0'/>\
         <limit lower='-1' upper='1' effort='10' velocity='1'/>{extra}</joint>"
    )
}

/// A chain of `n` revolute joints from `l0` to `l{n}`.
fn chain_urdf(n: usize) -> String {
    let mut s = String::from("<robot name='c'>");
    s += &link("l0", 1.0);
    for i in 1..=n {
        s += &link(&format!("l{i}"), 1.0);
        s += &joint(
            &format!("j{i}"),
            "revolute",
            &format!("l{}", i - 1),
            &format!("l{i}"),
            "",
        );
    }
    s + "</robot>"
}

#[test]
fn more_than_eight_joints_is_refused() {
    let cfg = UrdfArmConfig::new("c.urdf", "l0", "l9");
    let msg = load_err(&chain_urdf(9), &cfg);
    assert!(
        msg.contains("9 moving joints") && msg.contains("more than the 8"),
        "{msg}"
    );
    let ok = UrdfArm::from_urdf_str(
        &chain_urdf(9),
        Path::new("c.urdf"),
        &UrdfArmConfig::new("c.urdf", "l1", "l9"),
    );
    assert_eq!(ok.unwrap().dof(), MAX_JOINTS);
}

#[test]
fn unsupported_joint_type_on_the_chain_is_refused() {
    let text = chain_urdf(2).replace("name='j2' type='revolute'", "name='j2' type='floating'");
    let msg = load_err(&text, &UrdfArmConfig::new("c.urdf", "l0", "l2"));
    assert!(
        msg.contains("joint `j2` type is Floating")
            && msg.contains("revolute, continuous, prismatic"),
        "{msg}"
    );
}

#[test]
fn mimic_joint_on_the_chain_is_refused() {
    let cfg = UrdfArmConfig::new(
        "models/panda/panda.urdf",
        "panda_link0",
        "panda_rightfinger",
    );
    let msg = UrdfArm::load(&cfg, &repo()).unwrap_err().to_string();
    assert!(msg.contains("joint `panda_finger_joint2` <mimic>"), "{msg}");
    // The un-mimicked finger is an 8-joint chain.
    let cfg = UrdfArmConfig::new("models/panda/panda.urdf", "panda_link0", "panda_leftfinger");
    assert_eq!(UrdfArm::load(&cfg, &repo()).unwrap().dof(), 8);
}

#[test]
fn moving_link_without_inertial_is_refused() {
    let text = chain_urdf(2).replace(&link("l1", 1.0), "<link name='l1'/>");
    let msg = load_err(&text, &UrdfArmConfig::new("c.urdf", "l0", "l2"));
    assert!(
        msg.contains("link `l1` <inertial> is missing or has zero mass"),
        "{msg}"
    );
    assert!(msg.contains("joint `j1` moves it"), "{msg}");
    // A massless link is fine when something with mass is fixed to it.
    let text = text.replace(
        "</robot>",
        &format!(
            "{}{}</robot>",
            link("pad", 0.5),
            joint("pad_joint", "fixed", "l1", "pad", "")
        ),
    );
    assert!(
        UrdfArm::from_urdf_str(
            &text,
            Path::new("c.urdf"),
            &UrdfArmConfig::new("c.urdf", "l0", "l2")
        )
        .is_ok()
    );
}

#[test]
fn joint_moving_no_inertia_is_refused() {
    // A point mass on the axis of a joint with nothing beyond it: M is singular everywhere.
    let text = "<robot name='p'><link name='a'/>\
        <link name='b'><inertial><mass value='1'/><inertia ixx='0' ixy='0' ixz='0' iyy='0' iyz='0' izz='0'/></inertial></link>\
        <joint name='j' type='revolute'><parent link='a'/><child link='b'/><axis xyz='0 0 1'/>\
        <limit lower='-1' upper='1' effort='1' velocity='1'/></joint></robot>";
    let msg = load_err(text, &UrdfArmConfig::new("p.urdf", "a", "b"));
    assert!(msg.contains("not positive definite"), "{msg}");
    let mut cfg = UrdfArmConfig::new("p.urdf", "a", "b");
    cfg.armature_kgm2 = vec![0.01];
    assert!(UrdfArm::from_urdf_str(text, Path::new("p.urdf"), &cfg).is_ok());
}

#[test]
fn non_finite_numbers_are_refused_with_the_element() {
    let text = chain_urdf(2).replacen("<origin xyz='0 0 0.2'", "<origin xyz='0 nan 0.2'", 1);
    let msg = load_err(&text, &UrdfArmConfig::new("c.urdf", "l0", "l2"));
    assert!(
        msg.contains("joint `j1` <origin xyz>") && msg.contains("finite"),
        "{msg}"
    );
    let text = chain_urdf(2).replacen("<mass value='1'/>", "<mass value='inf'/>", 2);
    let msg = load_err(&text, &UrdfArmConfig::new("c.urdf", "l0", "l2"));
    assert!(msg.contains("link `l1` <inertial><mass>"), "{msg}");
    let mut cfg = UrdfArmConfig::new("c.urdf", "l0", "l2");
    cfg.gravity_mps2 = [0.0, f64::NAN, -9.81];
    let msg = load_err(&chain_urdf(2), &cfg);
    assert!(msg.starts_with("gravity_mps2 is"), "{msg}");
}

#[test]
fn per_joint_arrays_of_the_wrong_length_or_sign_are_refused() {
    let mut cfg = UrdfArmConfig::new("c.urdf", "l0", "l3");
    cfg.armature_kgm2 = vec![0.1, 0.2];
    let msg = load_err(&chain_urdf(3), &cfg);
    assert!(
        msg.starts_with("armature_kgm2 has 2 entries but the chain has 3 joints (j1, j2, j3)"),
        "{msg}"
    );
    cfg.armature_kgm2.clear();
    cfg.friction_nms_per_rad = vec![0.1, -0.2, 0.0];
    let msg = load_err(&chain_urdf(3), &cfg);
    assert!(
        msg.starts_with("friction_nms_per_rad[1] (joint `j2`) is -0.2"),
        "{msg}"
    );
    cfg.friction_nms_per_rad.clear();
    cfg.mass_scale = vec![1.0, 0.0, 1.0];
    let msg = load_err(&chain_urdf(3), &cfg);
    assert!(msg.starts_with("mass_scale[1] (joint `j2`) is 0"), "{msg}");
}

#[test]
fn zero_axis_and_reversed_limits_are_refused() {
    let text = chain_urdf(2).replacen("<axis xyz='0 1 0'/>", "<axis xyz='0 0 0'/>", 1);
    let msg = load_err(&text, &UrdfArmConfig::new("c.urdf", "l0", "l2"));
    assert!(
        msg.contains("joint `j1` <axis xyz>") && msg.contains("zero vector"),
        "{msg}"
    );
    let text = chain_urdf(2).replacen("lower='-1' upper='1'", "lower='1' upper='-1'", 1);
    let msg = load_err(&text, &UrdfArmConfig::new("c.urdf", "l0", "l2"));
    assert!(
        msg.contains("joint `j1` <limit>") && msg.contains("swap"),
        "{msg}"
    );
}

#[test]
fn link_poses_of_the_paper_urdf_and_the_closed_form_arm_agree_and_carry_the_tool() {
    let urdf = load("models/paper_two_link/two_link.urdf", "base", "tip");
    let planar = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
    assert_eq!(urdf.link_names(), Arm::link_names(&planar));
    let l2 = TwoLinkParams::paper().link_length_m[1];
    let mut a = [tdyn_model::ToolPose::identity(); MAX_JOINTS];
    let mut b = a;
    for (q, _) in states(2, 100) {
        urdf.link_poses(&q, &mut a);
        planar.link_poses(&q, &mut b);
        for i in 0..2 {
            assert!(
                (a[i].position_m - b[i].position_m).norm() < 1e-12,
                "link {i} at {q:?}"
            );
        }
        // The tool lies l2 along link 2's own y axis (the closed form's link direction).
        let tip = b[1].position_m + b[1].rotation * Vector3::new(0.0, l2, 0.0);
        assert!((tip - Arm::tool_pose(&planar, &q).position_m).norm() < 1e-12);
    }
}

#[test]
fn the_tool_is_fixed_in_the_last_link_of_the_panda() {
    let arm = panda();
    assert_eq!(arm.link_names().len(), arm.dof());
    let mut poses = [tdyn_model::ToolPose::identity(); MAX_JOINTS];
    let mut offset: Option<(Vector3<f64>, Matrix3<f64>)> = None;
    for (q, _) in states(arm.dof(), 50) {
        arm.link_poses(&q, &mut poses);
        let last = poses[arm.dof() - 1];
        let tool = arm.tool_pose(&q);
        let here = (
            last.rotation.transpose() * (tool.position_m - last.position_m),
            last.rotation.transpose() * tool.rotation,
        );
        match &offset {
            None => offset = Some(here),
            Some((p, r)) => {
                assert!((here.0 - p).norm() < 1e-12, "tool offset moved at {q:?}");
                assert!((here.1 - r).norm() < 1e-12, "tool rotation moved at {q:?}");
            }
        }
        // Every link is a rotation (orthonormal, det 1).
        for p in &poses[..arm.dof()] {
            assert!((p.rotation.transpose() * p.rotation - Matrix3::identity()).norm() < 1e-12);
        }
    }
}
