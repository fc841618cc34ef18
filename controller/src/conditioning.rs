//! Torque conditioning: the last step before a torque leaves the controller. Pure, fixed
//! size, never allocates. Order: replace non-finite values, saturate, rate limit, and check
//! once more, so that whatever the law computed, what is published is finite, bounded and
//! continuous. Every intervention is counted.

use tdyn_protocol::command_flags;

/// Counters of interventions since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ConditioningCounters {
    /// Cycles on which a non-finite torque was replaced by the fallback.
    pub non_finite: u64,
    /// Cycles on which a joint torque was clipped to its saturation.
    pub saturated: u64,
    /// Cycles on which a joint torque change was limited.
    pub rate_limited: u64,
}

/// Saturation and rate limit per joint, with the last published torque as state.
#[derive(Debug, Clone)]
pub struct TorqueConditioner<const N: usize> {
    tau_max_nm: [f64; N],
    step_max_nm: [f64; N],
    last_nm: Option<[f64; N]>,
    counters: ConditioningCounters,
}

impl<const N: usize> TorqueConditioner<N> {
    /// A conditioner with saturation `tau_max_nm` and largest change per cycle `step_max_nm`
    /// (both > 0; validated by the config).
    pub fn new(tau_max_nm: [f64; N], step_max_nm: [f64; N]) -> Self {
        TorqueConditioner {
            tau_max_nm,
            step_max_nm,
            last_nm: None,
            counters: ConditioningCounters::default(),
        }
    }

    /// Conditions `tau_nm`. `fallback_nm` replaces it when it is not finite (the safe law's
    /// torque; zero if that is not finite either). Returns the torque to publish and the
    /// [`command_flags`] raised.
    pub fn condition(&mut self, tau_nm: [f64; N], fallback_nm: [f64; N]) -> ([f64; N], u32) {
        let mut flags = 0;
        let mut tau = tau_nm;
        if tau.iter().any(|t| !t.is_finite()) {
            self.counters.non_finite += 1;
            tau = if fallback_nm.iter().all(|t| t.is_finite()) {
                fallback_nm
            } else {
                [0.0; N]
            };
        }
        let mut saturated = false;
        for (t, max) in tau.iter_mut().zip(self.tau_max_nm) {
            if t.abs() > max {
                *t = t.clamp(-max, max);
                saturated = true;
            }
        }
        if saturated {
            self.counters.saturated += 1;
            flags |= command_flags::SATURATED;
        }
        if let Some(last) = self.last_nm {
            let mut limited = false;
            for i in 0..N {
                let step = tau[i] - last[i];
                if step.abs() > self.step_max_nm[i] {
                    tau[i] = last[i] + step.clamp(-self.step_max_nm[i], self.step_max_nm[i]);
                    limited = true;
                }
            }
            if limited {
                self.counters.rate_limited += 1;
                flags |= command_flags::RATE_LIMITED;
            }
        }
        // Cannot trigger with finite inputs and limits; kept as the guarantee of last resort.
        if tau.iter().any(|t| !t.is_finite()) {
            tau = [0.0; N];
        }
        self.last_nm = Some(tau);
        (tau, flags)
    }

    /// Starts the rate limit from `tau_nm` (e.g. the torque a plant holds when we take over).
    pub fn seed(&mut self, tau_nm: [f64; N]) {
        if tau_nm.iter().all(|t| t.is_finite()) {
            self.last_nm = Some(tau_nm);
        }
    }

    /// Interventions since start.
    pub fn counters(&self) -> ConditioningCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_torque_is_replaced_by_the_fallback_and_counted() {
        let mut c = TorqueConditioner::new([100.0; 2], [1000.0; 2]);
        let (tau, _) = c.condition([f64::NAN, 1.0], [5.0, 6.0]);
        assert_eq!(tau, [5.0, 6.0]);
        let (tau, _) = c.condition([f64::INFINITY, 1.0], [f64::NAN, 0.0]);
        assert_eq!(tau, [0.0, 0.0]);
        assert_eq!(c.counters().non_finite, 2);
    }

    #[test]
    fn saturation_clips_each_joint_and_flags_it() {
        let mut c = TorqueConditioner::new([100.0, 50.0], [1e9; 2]);
        let (tau, flags) = c.condition([150.0, -80.0], [0.0; 2]);
        assert_eq!(tau, [100.0, -50.0]);
        assert_ne!(flags & command_flags::SATURATED, 0);
        assert_eq!(c.counters().saturated, 1);
    }

    #[test]
    fn rate_limit_bounds_the_change_per_cycle() {
        let mut c = TorqueConditioner::new([1e4; 2], [10.0, 10.0]);
        c.seed([0.0, 0.0]);
        let (tau, flags) = c.condition([100.0, -3.0], [0.0; 2]);
        assert_eq!(tau, [10.0, -3.0]);
        assert_ne!(flags & command_flags::RATE_LIMITED, 0);
        let (tau, _) = c.condition([100.0, -3.0], [0.0; 2]);
        assert_eq!(tau, [20.0, -3.0]);
        assert_eq!(c.counters().rate_limited, 2);
    }
}
