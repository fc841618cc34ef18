//! Cost of one `terms()` call (pose, Jacobian, `Jdot qd`, CRBA, RNEA in one pass) for the
//! Panda (7 joints) and the UR5 (6), and of the model part of one control cycle: `terms()`
//! plus a Cholesky solve `M u = rhs` of the padded 8x8 mass matrix.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Cholesky;
use tdyn_model::{Arm, Joints, UrdfArm, UrdfArmConfig};

fn arm(urdf: &str, base: &str, tool: &str) -> UrdfArm {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    UrdfArm::load(&UrdfArmConfig::new(urdf, base, tool), &repo).unwrap()
}

fn state(dof: usize) -> (Joints, Joints) {
    let mut q = Joints::zeros();
    let mut qd = Joints::zeros();
    for i in 0..dof {
        q[i] = 0.3 + 0.17 * i as f64;
        qd[i] = 0.5 - 0.11 * i as f64;
    }
    (q, qd)
}

fn arm_terms(c: &mut Criterion) {
    let panda = arm("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp");
    let ur5 = arm("models/ur5/ur5_robot.urdf", "base_link", "tool0");
    let mut group = c.benchmark_group("arm_terms");
    for (name, arm) in [("panda", &panda), ("ur5", &ur5)] {
        let (q, qd) = state(arm.dof());
        group.bench_function(name, |b| {
            b.iter(|| arm.terms(black_box(&q), black_box(&qd)))
        });
    }
    let (q, qd) = state(7);
    let rhs = Joints::from_fn(|i, _| if i < 7 { 1.0 + i as f64 } else { 0.0 });
    group.bench_function("panda_terms_and_solve", |b| {
        b.iter(|| {
            let t = panda.terms(black_box(&q), black_box(&qd));
            let chol = Cholesky::new(t.mass)?;
            Some(chol.solve(&(rhs - t.bias)) + t.jacobian.transpose() * t.jdot_qd)
        })
    });
    group.bench_function("panda_gravity_torques", |b| {
        b.iter(|| panda.gravity_torques(black_box(&q)))
    });
    group.finish();
}

criterion_group!(benches, arm_terms);
criterion_main!(benches);
