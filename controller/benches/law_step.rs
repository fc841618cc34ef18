//! One control-law step (issue 5 target: p50 under 1 us): both axes with the paper's
//! second-order H, and with a sixth-order H on z. Inputs vary per iteration so the work is
//! not constant-folded.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tdyn_analysis::{Discretization, SosFilter};
use tdyn_controller::core::law::{LawConfig, Measurement, TargetDynamicsLaw};
use tdyn_controller::core::task::Setpoint;
use tdyn_model::{Elbow, JointVec, TaskVec, TwoLinkParams, TwoLinkPlanar};

fn law_with(h_z: SosFilter) -> TargetDynamicsLaw<TwoLinkPlanar, 2> {
    let model = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
    let cfg = LawConfig {
        kp: [400.0; 2],
        kv: [40.0; 2],
        h: [SosFilter::zero(), h_z],
        sigma_min_m_per_rad: 0.05,
        dls_lambda_max: 0.05,
    };
    TargetDynamicsLaw::new(model, cfg)
}

fn bench(c: &mut Criterion) {
    let model = TwoLinkPlanar::new(TwoLinkParams::paper()).unwrap();
    let q0 = model.inverse_kinematics([2.3, -0.0001], Elbow::Up).unwrap();
    let mut sp = Setpoint::zero();
    sp.x_m[0] = 2.3;
    sp.xd_m_s[0] = 0.1;
    sp.f_n[1] = -100.0;
    let eq19 = SosFilter::design(
        &[0.064, 2.56, 25.6],
        &[1.0, 160.0, 0.0],
        1e-3,
        Discretization::Tustin,
    )
    .unwrap();
    // Sixth order: poles spread from 1 to 2000 rad/s, one at the origin (force tracking).
    let den6 = [1.0, 2311.0, 5.84e5, 3.4e7, 5.2e8, 1.0e9, 0.0];
    let num6 = [0.0, 0.06, 120.0, 3.0e4, 1.5e6, 1.0e7, 2.0e7];
    let order6 = SosFilter::design(&num6, &den6, 1e-3, Discretization::Tustin).unwrap();
    let mut group = c.benchmark_group("law_step");
    for (name, h) in [("paper_h_order2", eq19), ("h_order6", order6)] {
        let mut law = law_with(h);
        let mut k = 0u64;
        group.bench_function(name, |b| {
            b.iter(|| {
                k += 1;
                let d = (k % 1000) as f64 * 1e-6;
                let m = Measurement {
                    q_rad: JointVec::<2>::new(q0[0] + d, q0[1] - d),
                    qd_rad_s: JointVec::<2>::new(0.01, -0.02),
                    f_n: TaskVec::<2>::new(0.0, -99.0 - d),
                };
                black_box(law.step(black_box(&m), black_box(&sp)))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
