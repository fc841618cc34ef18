//! The URDF arm against Pinocchio: golden values written by `tools/golden/pinocchio_golden.py`
//! (50 seeded random states per arm) for the Panda, the UR5, the paper's two-link arm and a
//! test chain with every joint and folding case (`tests/data/mixed_chain.urdf`).
//!
//! Agreement is relative: for each quantity at each state, the largest entry-wise difference
//! must be below 1e-10 times the largest entry of Pinocchio's value (1e-12 absolute for a
//! quantity that is zero).

use std::path::{Path, PathBuf};

use serde::Deserialize;
use tdyn_model::{Arm, Joints, UrdfArm, UrdfArmConfig};

const REL_TOL: f64 = 1e-10;

#[derive(Deserialize)]
struct Golden {
    urdf: String,
    base_link: String,
    tool_link: String,
    gravity_mps2: [f64; 3],
    joint_names: Vec<String>,
    samples: Vec<Sample>,
}

#[derive(Deserialize)]
struct Sample {
    q: Vec<f64>,
    qd: Vec<f64>,
    mass: Vec<Vec<f64>>,
    nle: Vec<f64>,
    gravity: Vec<f64>,
    jacobian: Vec<Vec<f64>>,
    jdot_qd: Vec<f64>,
    tool_position: Vec<f64>,
    tool_rotation: Vec<Vec<f64>>,
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn joints(v: &[f64]) -> Joints {
    let mut out = Joints::zeros();
    for (i, x) in v.iter().enumerate() {
        out[i] = *x;
    }
    out
}

/// Worst relative difference so far, per quantity.
#[derive(Default)]
struct Worst {
    entries: Vec<(&'static str, f64)>,
}

impl Worst {
    fn check(&mut self, what: &'static str, ours: &[f64], pin: &[f64]) {
        assert_eq!(ours.len(), pin.len());
        let scale = pin.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        let diff = ours
            .iter()
            .zip(pin)
            .fold(0.0_f64, |m, (a, b)| m.max((a - b).abs()));
        // Relative to the quantity's size; a quantity that is zero is held to 1e-12 absolute,
        // expressed on the same scale.
        let rel = if scale > 0.0 {
            diff / scale
        } else {
            diff * REL_TOL / 1e-12
        };
        match self.entries.iter_mut().find(|(w, _)| *w == what) {
            Some((_, worst)) => *worst = worst.max(rel),
            None => self.entries.push((what, rel)),
        }
    }
}

impl Worst {
    fn max(&self) -> f64 {
        self.entries.iter().fold(0.0, |m, (_, r)| m.max(*r))
    }
}

/// Worst relative difference from Pinocchio over all samples and quantities, with the config
/// changed by `tweak` first.
fn compare(name: &str, tweak: impl Fn(&mut UrdfArmConfig)) -> Worst {
    let path = repo().join(format!("model/tests/golden/{name}.json"));
    let golden: Golden = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let mut cfg = UrdfArmConfig::new(&golden.urdf, &golden.base_link, &golden.tool_link);
    cfg.gravity_mps2 = golden.gravity_mps2;
    tweak(&mut cfg);
    let arm = UrdfArm::load(&cfg, &repo()).unwrap();
    let n = arm.dof();
    assert_eq!(arm.joint_names(), golden.joint_names.as_slice());
    assert_eq!(golden.samples.len(), 50);
    let mut worst = Worst::default();
    for s in &golden.samples {
        let (q, qd) = (joints(&s.q), joints(&s.qd));
        let t = arm.terms(&q, &qd);
        let mass: Vec<f64> = (0..n)
            .flat_map(|r| (0..n).map(move |c| (r, c)))
            .map(|(r, c)| t.mass[(r, c)])
            .collect();
        let pin_mass: Vec<f64> = s.mass.iter().flatten().copied().collect();
        worst.check("M", &mass, &pin_mass);
        worst.check("nle", &t.bias.as_slice()[..n], &s.nle);
        worst.check("g", &t.gravity.as_slice()[..n], &s.gravity);
        worst.check(
            "g (gravity_torques)",
            &arm.gravity_torques(&q).as_slice()[..n],
            &s.gravity,
        );
        let jac: Vec<f64> = (0..6)
            .flat_map(|r| (0..n).map(move |c| (r, c)))
            .map(|(r, c)| t.jacobian[(r, c)])
            .collect();
        let pin_jac: Vec<f64> = s.jacobian.iter().flatten().copied().collect();
        worst.check("J", &jac, &pin_jac);
        worst.check("Jdot qd", t.jdot_qd.as_slice(), &s.jdot_qd);
        worst.check(
            "tool position",
            t.tool.position_m.as_slice(),
            &s.tool_position,
        );
        let rot: Vec<f64> = (0..3)
            .flat_map(|r| (0..3).map(move |c| (r, c)))
            .map(|(r, c)| t.tool.rotation[(r, c)])
            .collect();
        let pin_rot: Vec<f64> = s.tool_rotation.iter().flatten().copied().collect();
        worst.check("tool rotation", &rot, &pin_rot);
        assert_eq!(arm.tool_pose(&q), t.tool);
        // Padding beyond dof: identity mass, zero vectors and columns.
        for i in n..tdyn_model::MAX_JOINTS {
            assert_eq!(t.bias[i], 0.0);
            assert_eq!(t.mass[(i, i)], 1.0);
            assert!((0..6).all(|r| t.jacobian[(r, i)] == 0.0));
        }
    }
    worst
}

fn check_arm(name: &str) {
    let worst = compare(name, |_| {});
    let summary: Vec<String> = worst
        .entries
        .iter()
        .map(|(w, r)| format!("{w} {r:.1e}"))
        .collect();
    eprintln!("{name}: worst relative difference: {}", summary.join(", "));
    assert!(
        worst.max() <= REL_TOL,
        "{name} differs from Pinocchio: {}",
        summary.join(", ")
    );
}

#[test]
fn panda_matches_pinocchio() {
    check_arm("panda");
}

#[test]
fn ur5_matches_pinocchio() {
    check_arm("ur5");
}

#[test]
fn paper_two_link_matches_pinocchio() {
    check_arm("paper_two_link");
}

#[test]
fn mixed_chain_matches_pinocchio() {
    check_arm("mixed_chain");
}

/// The comparison is sharp enough to see a model error far smaller than any real one: one
/// body's mass 1 ppm off, or gravity 1 ppm off.
#[test]
fn comparison_detects_a_one_ppm_model_change() {
    let heavier = compare("panda", |cfg| {
        cfg.mass_scale = vec![1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0 + 1e-6];
    });
    assert!(heavier.max() > 100.0 * REL_TOL, "{}", heavier.max());
    let stronger = compare("ur5", |cfg| cfg.gravity_mps2[2] *= 1.0 + 1e-6);
    assert!(stronger.max() > 100.0 * REL_TOL, "{}", stronger.max());
}
