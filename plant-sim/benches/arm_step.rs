//! Cost of one plant step of a URDF arm (one 1 ms period = 10 RK4 substeps, 40 evaluations of
//! `terms()` plus a Cholesky solve): the Panda in free motion and pressing on a table.

use std::hint::black_box;
use std::path::Path;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use tdyn_model::{Arm, Joints, UrdfArm, UrdfArmConfig, Vec6};
use tdyn_plant_sim::physics::{ArmSim, ArmSimConfig, PlaneConfig};

const PANDA_READY: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785];

fn arm_step(c: &mut Criterion) {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cfg = UrdfArmConfig::new("models/panda/panda.urdf", "panda_link0", "panda_hand_tcp");
    let arm = UrdfArm::load(&cfg, &repo).unwrap();
    let mut q = Joints::zeros();
    q.rows_mut(0, 7).copy_from_slice(&PANDA_READY);
    let tool_z = arm.tool_pose(&q).position_m[2];
    let sim_cfg = |plane| ArmSimConfig {
        period_s: 1e-3,
        substeps: 10,
        start_q_rad: PANDA_READY.to_vec(),
        plane,
    };
    let mut group = c.benchmark_group("arm_step");

    let free = ArmSim::new(arm.clone(), &sim_cfg(None)).unwrap();
    let tau_free = free.arm().gravity_torques(&q);
    group.bench_function("panda_free", |b| {
        b.iter_batched_ref(
            || free.clone(),
            |sim| sim.step(black_box(&tau_free)),
            BatchSize::SmallInput,
        )
    });

    // 5e5 N/m: the stiffest table 10 substeps resolve for the Panda (1e6 needs 11). The tool
    // is 0.2 mm deep, pushed with 100 N.
    let plane = PlaneConfig::table(tool_z + 2e-4, 5e5);
    let contact = ArmSim::new(arm, &sim_cfg(Some(plane))).unwrap();
    assert!(contact.in_contact());
    let t = contact.arm().terms(&q, &Joints::zeros());
    let tau_contact =
        t.gravity + t.jacobian.transpose() * Vec6::new(0.0, 0.0, -100.0, 0.0, 0.0, 0.0);
    group.bench_function("panda_contact", |b| {
        b.iter_batched_ref(
            || contact.clone(),
            |sim| sim.step(black_box(&tau_contact)),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(benches, arm_step);
criterion_main!(benches);
