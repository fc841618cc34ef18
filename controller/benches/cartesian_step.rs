//! One step of the Cartesian law (`terms()`, the task-frame errors, the dynamically
//! consistent solve and the null space) for the 7-joint Panda: six task axes (z and rz with
//! the paper's second-order H), and three axes (z force, x and y position) with the posture
//! task in the four-dimensional null space; the UR5 on six axes for comparison, and
//! `terms()` alone as the floor. Inputs vary per iteration so the work is not
//! constant-folded.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use tdyn_analysis::{Discretization, SosFilter};
use tdyn_controller::core::cartesian::{
    AxisLawConfig, CartesianAxis, CartesianLaw, CartesianLawConfig, CartesianSettings,
    NullSpaceConfig, OrientationReference, TaskFrame,
};
use tdyn_controller::core::law::Law;
use tdyn_controller::core::task::Setpoint;
use tdyn_controller::core::types::{MAX_JOINTS, WrenchSample};
use tdyn_model::{Arm, Joints, UrdfArm, UrdfArmConfig};

const PANDA_REST: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
const UR5_START: [f64; 6] = [0.3, -1.2, 1.5, -1.9, -1.57, 0.4];

fn arm(urdf: &str, base: &str, tool: &str) -> UrdfArm {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    UrdfArm::load(&UrdfArmConfig::new(urdf, base, tool), &repo).unwrap()
}

fn panda() -> UrdfArm {
    arm("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp")
}

fn law(arm: UrdfArm, axes: &[CartesianAxis], rest: Option<&[f64]>, q0: &[f64]) -> CartesianLaw {
    let eq19 = SosFilter::design(
        &[0.064, 2.56, 25.6],
        &[1.0, 160.0, 0.0],
        1e-3,
        Discretization::Tustin,
    )
    .unwrap();
    let cfg = CartesianLawConfig {
        axes: axes
            .iter()
            .map(|&axis| AxisLawConfig {
                axis,
                kp_per_s2: 400.0,
                kv_per_s: 40.0,
                h: if matches!(axis, CartesianAxis::Z | CartesianAxis::Rz) {
                    eq19
                } else {
                    SosFilter::zero()
                },
            })
            .collect(),
        frame: TaskFrame::World,
        orientation: OrientationReference::ToolAtStart,
        null_space: rest.map(|r| NullSpaceConfig {
            kp_per_s2: vec![25.0; r.len()],
            kv_per_s: vec![10.0; r.len()],
            q_rest_rad: r.to_vec(),
        }),
        sigma_min_m_per_rad: 0.05,
        dls_lambda_max: 0.05,
    };
    let s = CartesianSettings::new(&cfg, &arm).unwrap();
    let mut q = [0.0; MAX_JOINTS];
    q[..q0.len()].copy_from_slice(q0);
    CartesianLaw::new(Box::new(arm), s, &q)
}

fn bench(c: &mut Criterion) {
    use CartesianAxis::*;
    let mut group = c.benchmark_group("cartesian_step");
    let cases = [
        (
            "panda_6_axes",
            law(panda(), &[X, Y, Z, Rx, Ry, Rz], None, &PANDA_REST),
            7,
        ),
        (
            "panda_3_axes_null_space",
            law(panda(), &[Z, X, Y], Some(&PANDA_REST), &PANDA_REST),
            7,
        ),
        (
            "ur5_6_axes",
            law(
                arm("models/ur5/ur5_robot.urdf", "base_link", "tool0"),
                &[X, Y, Z, Rx, Ry, Rz],
                None,
                &UR5_START,
            ),
            6,
        ),
    ];
    for (name, mut law, dof) in cases {
        let start = if dof == 7 {
            &PANDA_REST[..]
        } else {
            &UR5_START[..]
        };
        let mut q0 = [0.0; MAX_JOINTS];
        q0[..dof].copy_from_slice(start);
        let mut sp = Setpoint::zero();
        sp.x_m = law.task_position(&q0);
        sp.x_m[0] += 0.01;
        sp.xd_m_s[1] = 0.05;
        sp.f_n[0] = -10.0;
        let mut w = WrenchSample::zero();
        w.force_n = [1.0, -2.0, -9.0];
        w.moment_nm = [0.1, 0.0, -0.2];
        let mut k = 0u64;
        group.bench_function(name, |b| {
            b.iter(|| {
                k += 1;
                let d = (k % 1000) as f64 * 1e-6;
                let mut q = q0;
                let mut qd = [0.0; MAX_JOINTS];
                for i in 0..dof {
                    q[i] += d * (1.0 + i as f64 * 0.1);
                    qd[i] = 0.01 * (i as f64 - 3.0) - d;
                }
                black_box(law.step(black_box(&q), black_box(&qd), black_box(&w), black_box(&sp)))
            })
        });
    }
    let panda = panda();
    let mut k = 0u64;
    group.bench_function("panda_terms_only", |b| {
        b.iter(|| {
            k += 1;
            let d = (k % 1000) as f64 * 1e-6;
            let q = Joints::from_fn(|i, _| if i < 7 { PANDA_REST[i] + d } else { 0.0 });
            let qd = Joints::from_fn(|i, _| if i < 7 { 0.01 * i as f64 - d } else { 0.0 });
            black_box(panda.terms(black_box(&q), black_box(&qd)))
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
