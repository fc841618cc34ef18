//! Torque conditioning: the last step before a torque leaves the controller. Pure, fixed
//! size, never allocates. Order: replace non-finite values, saturate, rate limit, and check
//! once more, so that whatever the law computed, what is published is finite, bounded and
//! continuous. Every intervention is counted.

use tdyn_rt::limit_torque;

use super::types::{JointArray, MAX_JOINTS, flags};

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
pub struct TorqueConditioner {
    dof: usize,
    tau_max_nm: JointArray,
    step_max_nm: JointArray,
    last_nm: Option<JointArray>,
    counters: ConditioningCounters,
}

impl TorqueConditioner {
    /// A conditioner for `dof` joints with saturation `tau_max_nm` and largest change per
    /// cycle `step_max_nm` (both > 0 for the first `dof` entries; validated by the config).
    pub fn new(dof: usize, tau_max_nm: JointArray, step_max_nm: JointArray) -> Self {
        TorqueConditioner {
            dof: dof.min(MAX_JOINTS),
            tau_max_nm,
            step_max_nm,
            last_nm: None,
            counters: ConditioningCounters::default(),
        }
    }

    /// Conditions `tau_nm`. `fallback_nm` replaces it when it is not finite (the safe law's
    /// torque; zero if that is not finite either). Returns the torque to publish and the
    /// [`flags`] raised.
    pub fn condition(&mut self, tau_nm: JointArray, fallback_nm: JointArray) -> (JointArray, u32) {
        let n = self.dof;
        let mut out = 0;
        let mut tau = tau_nm;
        if tau[..n].iter().any(|t| !t.is_finite()) {
            self.counters.non_finite += 1;
            tau = if fallback_nm[..n].iter().all(|t| t.is_finite()) {
                fallback_nm
            } else {
                [0.0; MAX_JOINTS]
            };
        }
        let limited = limit_torque(
            &mut tau,
            self.last_nm.as_ref(),
            &self.tau_max_nm,
            &self.step_max_nm,
            n,
            0.0,
        );
        if limited.saturated {
            self.counters.saturated += 1;
            out |= flags::SATURATED;
        }
        if limited.rate_limited {
            self.counters.rate_limited += 1;
            out |= flags::RATE_LIMITED;
        }
        // Cannot trigger with finite inputs and limits; kept as the guarantee of last resort.
        if tau[..n].iter().any(|t| !t.is_finite()) {
            tau = [0.0; MAX_JOINTS];
        }
        self.last_nm = Some(tau);
        (tau, out)
    }

    /// Starts the rate limit from `tau_nm` (the torque the plant applies when we take over
    /// or resume). Ignored if not finite.
    pub fn seed(&mut self, tau_nm: &JointArray) {
        if tau_nm[..self.dof].iter().all(|t| t.is_finite()) {
            self.last_nm = Some(*tau_nm);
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

    fn j(v: &[f64]) -> JointArray {
        let mut a = [0.0; MAX_JOINTS];
        a[..v.len()].copy_from_slice(v);
        a
    }

    #[test]
    fn non_finite_torque_is_replaced_by_the_fallback_and_counted() {
        let mut c = TorqueConditioner::new(2, j(&[100.0; 2]), j(&[1000.0; 2]));
        let (tau, _) = c.condition(j(&[f64::NAN, 1.0]), j(&[5.0, 6.0]));
        assert_eq!(tau, j(&[5.0, 6.0]));
        let (tau, _) = c.condition(j(&[f64::INFINITY, 1.0]), j(&[f64::NAN, 0.0]));
        assert_eq!(tau, j(&[0.0, 0.0]));
        assert_eq!(c.counters().non_finite, 2);
    }

    #[test]
    fn saturation_clips_each_joint_and_flags_it() {
        let mut c = TorqueConditioner::new(2, j(&[100.0, 50.0]), j(&[1e9; 2]));
        let (tau, f) = c.condition(j(&[150.0, -80.0]), j(&[0.0; 2]));
        assert_eq!(tau, j(&[100.0, -50.0]));
        assert_ne!(f & flags::SATURATED, 0);
        assert_eq!(c.counters().saturated, 1);
    }

    #[test]
    fn rate_limit_bounds_the_change_per_cycle_from_the_seed() {
        let mut c = TorqueConditioner::new(2, j(&[1e4; 2]), j(&[10.0, 10.0]));
        c.seed(&j(&[0.0, 0.0]));
        let (tau, f) = c.condition(j(&[100.0, -3.0]), j(&[0.0; 2]));
        assert_eq!(tau, j(&[10.0, -3.0]));
        assert_ne!(f & flags::RATE_LIMITED, 0);
        let (tau, _) = c.condition(j(&[100.0, -3.0]), j(&[0.0; 2]));
        assert_eq!(tau, j(&[20.0, -3.0]));
        assert_eq!(c.counters().rate_limited, 2);
        // A resumption starts again from what the plant applies, not from our last command.
        c.seed(&j(&[90.0, 0.0]));
        let (tau, _) = c.condition(j(&[100.0, 0.0]), j(&[0.0; 2]));
        assert_eq!(tau, j(&[100.0, 0.0]));
    }
}
