//! Cost of one plant step (one 1 ms period = 10 RK4 substeps at 10 kHz, 40 evaluations of the
//! dynamics), in free motion and pressing on the surface.

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use tdyn_model::{Elbow, JointVec, Manipulator, TaskVec};
use tdyn_plant_sim::physics::{Sim, SimConfig};

fn plant_step(c: &mut Criterion) {
    let config = SimConfig::paper();
    let mut group = c.benchmark_group("plant_step");

    // Free motion: the paper's start pose, 2 mm above the surface, gravity compensated.
    let free = Sim::new(&config).unwrap();
    let tau_free = free.arm().gravity_torques(&free.q_rad());
    group.bench_function("free", |b| {
        b.iter_batched_ref(
            || free.clone(),
            |sim| sim.step(black_box(&tau_free)),
            BatchSize::SmallInput,
        )
    });

    // Contact: tip 0.1 mm into the surface on the slope, pressing with 100 N.
    let mut contact = Sim::new(&config).unwrap();
    let q = contact
        .arm()
        .inverse_kinematics([2.4, -0.0043], Elbow::Up)
        .unwrap();
    contact.reset_to(&q, &JointVec::<2>::zeros());
    let tau_contact = contact.arm().gravity_torques(&q)
        + contact.arm().jacobian(&q).transpose() * TaskVec::<2>::new(0.0, -100.0);
    assert!(contact.in_contact());
    group.bench_function("contact", |b| {
        b.iter_batched_ref(
            || contact.clone(),
            |sim| sim.step(black_box(&tau_contact)),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
