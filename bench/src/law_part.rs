//! The law's compute alone, for the floor of the spinning state tick: one step of the
//! paper's law (both axes, the paper's second-order H on z) timed in this process, in blocks
//! (a block's mean per step is one sample, since one step is shorter than the clock's
//! resolution is worth). The same law and inputs as `cargo bench -p tdyn-controller --bench
//! law_step`; inputs vary per step so that nothing is folded away.

use std::hint::black_box;

use tdyn_analysis::{Discretization, SosFilter};
use tdyn_controller::core::law::{LawConfig, Measurement, TargetDynamicsLaw};
use tdyn_controller::core::task::Setpoint;
use tdyn_model::{Elbow, JointVec, TaskVec, TwoLinkParams, TwoLinkPlanar};
use tdyn_rt::monotonic_ns;

/// Steps per block.
const BLOCK: u64 = 1_000;

/// What one law step took.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LawStep {
    /// Blocks timed.
    pub blocks: u64,
    /// Steps per block.
    pub steps_per_block: u64,
    /// Median over the blocks of the mean step [ns].
    pub p50_ns: f64,
    /// Fastest block's mean step [ns].
    pub min_ns: f64,
}

/// Times `blocks` blocks of law steps (after as many untimed ones).
pub fn measure(blocks: u64) -> Option<LawStep> {
    let model = TwoLinkPlanar::new(TwoLinkParams::paper()).ok()?;
    let q0 = model.inverse_kinematics([2.3, -0.0001], Elbow::Up).ok()?;
    let h_z = SosFilter::design(
        &[0.064, 2.56, 25.6],
        &[1.0, 160.0, 0.0],
        1e-3,
        Discretization::Tustin,
    )
    .ok()?;
    let mut law = TargetDynamicsLaw::new(
        model,
        LawConfig {
            kp: [400.0; 2],
            kv: [40.0; 2],
            h: [SosFilter::zero(), h_z],
            sigma_min_m_per_rad: 0.05,
            dls_lambda_max: 0.05,
        },
    );
    let mut sp = Setpoint::zero();
    sp.x_m[0] = 2.3;
    sp.f_n[1] = -100.0;
    let mut k = 0u64;
    let mut step = |law: &mut TargetDynamicsLaw<TwoLinkPlanar, 2>| {
        k += 1;
        let d = (k % 1000) as f64 * 1e-6;
        let m = Measurement {
            q_rad: JointVec::<2>::new(q0[0] + d, q0[1] - d),
            qd_rad_s: JointVec::<2>::new(0.01, -0.02),
            f_n: TaskVec::<2>::new(0.0, -99.0 - d),
        };
        black_box(law.step(black_box(&m), black_box(&sp)));
    };
    for _ in 0..blocks * BLOCK {
        step(&mut law);
    }
    let mut means: Vec<f64> = (0..blocks)
        .map(|_| {
            let t0 = monotonic_ns();
            for _ in 0..BLOCK {
                step(&mut law);
            }
            (monotonic_ns() - t0) as f64 / BLOCK as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    Some(LawStep {
        blocks,
        steps_per_block: BLOCK,
        p50_ns: *means.get(means.len() / 2)?,
        min_ns: *means.first()?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_law_step_is_timed_and_takes_some_time() {
        let s = measure(5).expect("the paper's law builds");
        assert_eq!((s.blocks, s.steps_per_block), (5, BLOCK));
        assert!(s.min_ns > 0.0 && s.min_ns <= s.p50_ns, "{s:?}");
    }
}
