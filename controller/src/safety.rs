//! Input watchdog and mode supervisor. Pure: the shell feeds it what arrived each cycle and
//! it says which law to run. Inputs are *stale* when no new sample arrived for a number of
//! cycles, *invalid* when non-finite, out of range, of the wrong size or version, or when
//! sequence numbers run backwards. Either puts the controller in safe mode; it returns to
//! run mode only after a number of consecutive good cycles.

use tdyn_protocol::{ControllerMode, ForceSensor, JointState, PROTOCOL_VERSION};

/// Why the controller is (or was last) in safe mode. The code goes into controller_status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum SafeReason {
    /// No new joint_state for the stale window.
    StaleState = 1,
    /// No new force sample for the stale window.
    StaleForce = 2,
    /// A joint state value is NaN or infinite.
    NonFiniteState = 3,
    /// A force value is NaN or infinite.
    NonFiniteForce = 4,
    /// A joint position or velocity is beyond its configured limit.
    StateOutOfRange = 5,
    /// A force is beyond its configured limit.
    ForceOutOfRange = 6,
    /// A sequence number ran backwards (a stale or replayed sample, or a restarted peer).
    SeqBackwards = 7,
    /// The sample's dof or protocol version does not match this controller.
    WrongShape = 8,
}

impl SafeReason {
    /// Decodes a status code.
    pub fn from_code(code: u32) -> Option<SafeReason> {
        use SafeReason::*;
        [
            StaleState,
            StaleForce,
            NonFiniteState,
            NonFiniteForce,
            StateOutOfRange,
            ForceOutOfRange,
            SeqBackwards,
            WrongShape,
        ]
        .into_iter()
        .find(|r| *r as u32 == code)
    }

    /// What it means, for logs and `tdyn status`.
    pub fn describe(self) -> &'static str {
        match self {
            SafeReason::StaleState => {
                "joint_state stale: no new sample within the watchdog window (plant or bridge stopped?)"
            }
            SafeReason::StaleForce => {
                "force_sensor stale: no new sample within the watchdog window"
            }
            SafeReason::NonFiniteState => "joint_state holds NaN or infinite values",
            SafeReason::NonFiniteForce => "force_sensor holds NaN or infinite values",
            SafeReason::StateOutOfRange => {
                "joint position or velocity beyond controller.watchdog limits"
            }
            SafeReason::ForceOutOfRange => "force beyond controller.watchdog.f_limit_n",
            SafeReason::SeqBackwards => {
                "sequence number ran backwards (replayed sample or restarted peer)"
            }
            SafeReason::WrongShape => "sample has the wrong dof/axes or protocol version",
        }
    }
}

/// Limits of valid inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputLimits<const N: usize> {
    /// Largest |q| [rad].
    pub q_rad: [f64; N],
    /// Largest |qd| [rad/s].
    pub qd_rad_s: [f64; N],
    /// Largest |f| [N].
    pub f_n: [f64; N],
}

/// Checks one joint state.
pub fn check_state<const N: usize>(s: &JointState, lim: &InputLimits<N>) -> Option<SafeReason> {
    if s.version != PROTOCOL_VERSION || s.dof as usize != N {
        return Some(SafeReason::WrongShape);
    }
    let q = &s.q_rad[..N];
    let qd = &s.qd_rad_s[..N];
    if q.iter().chain(qd).any(|v| !v.is_finite()) {
        return Some(SafeReason::NonFiniteState);
    }
    if (0..N).any(|i| q[i].abs() > lim.q_rad[i] || qd[i].abs() > lim.qd_rad_s[i]) {
        return Some(SafeReason::StateOutOfRange);
    }
    None
}

/// Checks one force sample.
pub fn check_force<const N: usize>(f: &ForceSensor, lim: &InputLimits<N>) -> Option<SafeReason> {
    if f.version != PROTOCOL_VERSION || f.axes as usize != N {
        return Some(SafeReason::WrongShape);
    }
    let v = &f.f_n[..N];
    if v.iter().any(|x| !x.is_finite()) {
        return Some(SafeReason::NonFiniteForce);
    }
    if (0..N).any(|i| v[i].abs() > lim.f_n[i]) {
        return Some(SafeReason::ForceOutOfRange);
    }
    None
}

/// What the supervisor decided for one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decision {
    /// Mode to run this cycle.
    pub mode: ControllerMode,
    /// Set on the cycle the controller entered safe mode.
    pub entered_safe: Option<SafeReason>,
    /// Set on the cycle it returned to run mode (the shell re-initializes the law).
    pub resumed: bool,
}

/// Mode machine: run <-> safe.
#[derive(Debug, Clone)]
pub struct Supervisor {
    stale_cycles: u64,
    recover_cycles: u64,
    mode: ControllerMode,
    good_run: u64,
    cycles_without_state: u64,
    cycles_without_force: u64,
    last_reason: Option<SafeReason>,
    safe_entries: u64,
    safe_cycles: u64,
    stale_cycles_total: u64,
}

impl Supervisor {
    /// Starts in run mode (the shell only starts cycling once a first valid sample came).
    pub fn new(stale_cycles: u64, recover_cycles: u64) -> Supervisor {
        Supervisor {
            stale_cycles,
            recover_cycles,
            mode: ControllerMode::Run,
            good_run: 0,
            cycles_without_state: 0,
            cycles_without_force: 0,
            last_reason: None,
            safe_entries: 0,
            safe_cycles: 0,
            stale_cycles_total: 0,
        }
    }

    /// One cycle: whether a new state and a new force sample arrived, and the first problem
    /// found in them (`fault`). `stale_now` forces staleness (e.g. a lockstep wall-time timeout).
    pub fn update(
        &mut self,
        new_state: bool,
        new_force: bool,
        fault: Option<SafeReason>,
        stale_now: bool,
    ) -> Decision {
        self.cycles_without_state = if new_state {
            0
        } else {
            self.cycles_without_state + 1
        };
        self.cycles_without_force = if new_force {
            0
        } else {
            self.cycles_without_force + 1
        };
        if !new_state {
            self.stale_cycles_total += 1;
        }
        let problem = fault.or(
            if stale_now || self.cycles_without_state >= self.stale_cycles {
                Some(SafeReason::StaleState)
            } else if self.cycles_without_force >= self.stale_cycles {
                Some(SafeReason::StaleForce)
            } else {
                None
            },
        );
        let mut d = Decision {
            mode: self.mode,
            entered_safe: None,
            resumed: false,
        };
        match (self.mode, problem) {
            (ControllerMode::Run, Some(r)) => {
                self.mode = ControllerMode::Safe;
                self.last_reason = Some(r);
                self.safe_entries += 1;
                self.good_run = 0;
                d.entered_safe = Some(r);
            }
            (ControllerMode::Safe, Some(_)) => self.good_run = 0,
            (ControllerMode::Safe, None) => {
                // Only cycles with fresh data count as good.
                if new_state {
                    self.good_run += 1;
                }
                if self.good_run >= self.recover_cycles {
                    self.mode = ControllerMode::Run;
                    d.resumed = true;
                }
            }
            _ => {}
        }
        if self.mode == ControllerMode::Safe {
            self.safe_cycles += 1;
        }
        d.mode = self.mode;
        d
    }

    /// Current mode.
    pub fn mode(&self) -> ControllerMode {
        self.mode
    }
    /// Reason of the last safe-mode entry.
    pub fn last_reason(&self) -> Option<SafeReason> {
        self.last_reason
    }
    /// Times safe mode was entered.
    pub fn safe_entries(&self) -> u64 {
        self.safe_entries
    }
    /// Cycles spent in safe mode.
    pub fn safe_cycles(&self) -> u64 {
        self.safe_cycles
    }
    /// Cycles that ran without a new joint state.
    pub fn stale_cycles_total(&self) -> u64 {
        self.stale_cycles_total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lim() -> InputLimits<2> {
        InputLimits {
            q_rad: [3.0; 2],
            qd_rad_s: [10.0; 2],
            f_n: [1000.0; 2],
        }
    }

    fn state(q: [f64; 2]) -> JointState {
        let mut s = JointState {
            dof: 2,
            ..JointState::default()
        };
        s.q_rad[..2].copy_from_slice(&q);
        s
    }

    #[test]
    fn invalid_inputs_are_classified() {
        assert_eq!(check_state(&state([0.1, -0.2]), &lim()), None);
        assert_eq!(
            check_state(&state([f64::NAN, 0.0]), &lim()),
            Some(SafeReason::NonFiniteState)
        );
        assert_eq!(
            check_state(&state([4.0, 0.0]), &lim()),
            Some(SafeReason::StateOutOfRange)
        );
        let mut wrong = state([0.0, 0.0]);
        wrong.dof = 3;
        assert_eq!(check_state(&wrong, &lim()), Some(SafeReason::WrongShape));
        let mut f = ForceSensor {
            axes: 2,
            ..ForceSensor::default()
        };
        assert_eq!(check_force(&f, &lim()), None);
        f.f_n[1] = f64::INFINITY;
        assert_eq!(check_force(&f, &lim()), Some(SafeReason::NonFiniteForce));
        f.f_n[1] = -2000.0;
        assert_eq!(check_force(&f, &lim()), Some(SafeReason::ForceOutOfRange));
    }

    #[test]
    fn stale_window_is_counted_in_cycles_and_recovery_needs_good_cycles() {
        let mut s = Supervisor::new(3, 4);
        assert_eq!(s.update(true, true, None, false).mode, ControllerMode::Run);
        assert_eq!(
            s.update(false, false, None, false).mode,
            ControllerMode::Run
        );
        assert_eq!(
            s.update(false, false, None, false).mode,
            ControllerMode::Run
        );
        let d = s.update(false, false, None, false);
        assert_eq!(
            (d.mode, d.entered_safe),
            (ControllerMode::Safe, Some(SafeReason::StaleState))
        );
        for _ in 0..3 {
            assert_eq!(s.update(true, true, None, false).mode, ControllerMode::Safe);
        }
        let d = s.update(true, true, None, false);
        assert!(d.resumed && d.mode == ControllerMode::Run);
        assert_eq!(s.safe_entries(), 1);
    }

    #[test]
    fn a_fault_during_recovery_restarts_the_count() {
        let mut s = Supervisor::new(3, 3);
        s.update(true, true, Some(SafeReason::NonFiniteForce), false);
        s.update(true, true, None, false);
        s.update(true, true, None, false);
        s.update(true, true, Some(SafeReason::SeqBackwards), false);
        s.update(true, true, None, false);
        s.update(true, true, None, false);
        assert_eq!(s.mode(), ControllerMode::Safe);
        assert!(s.update(true, true, None, false).resumed);
        assert_eq!(s.last_reason(), Some(SafeReason::NonFiniteForce));
    }
}
