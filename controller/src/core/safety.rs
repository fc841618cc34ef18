//! Input watchdog and mode supervisor. Pure: the shell feeds it what arrived each cycle and
//! it says which law to run. Inputs are *stale* when no new sample arrived for a number of
//! cycles, *invalid* when non-finite, out of range, of the wrong size or version, or when
//! sequence numbers run backwards. Either puts the controller in safe mode; it returns to
//! run mode only after a number of consecutive good cycles.

use super::types::{AxisArray, JointArray, Mode, StateSample, WrenchSample};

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
    /// A sequence number jumped forward further than the time since the last sample allows
    /// (a corrupt or foreign sample, or a counter about to wrap).
    SeqJump = 9,
    /// A sample came from another plant instance than the one this controller follows while
    /// that one is still alive: two plants publish on one prefix.
    ForeignPlant = 10,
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
            SeqJump,
            ForeignPlant,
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
            SafeReason::SeqJump => {
                "sequence number jumped forward implausibly (corrupt or foreign sample)"
            }
            SafeReason::ForeignPlant => {
                "samples from a second plant instance on this prefix (two plants publish)"
            }
        }
    }
}

/// Limits of valid inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputLimits {
    /// Joints of the arm.
    pub dof: usize,
    /// Task axes.
    pub axes: usize,
    /// Whether the task needs the sensor's moments (a rotational force axis).
    pub needs_moment: bool,
    /// Largest |q| [rad].
    pub q_rad: JointArray,
    /// Largest |qd| [rad/s].
    pub qd_rad_s: JointArray,
    /// Largest |f| per task axis [N or N m].
    pub f_n: AxisArray,
}

/// Checks one joint state.
pub fn check_state(s: &StateSample, lim: &InputLimits) -> Option<SafeReason> {
    let n = lim.dof;
    if !s.version_ok || s.dof != n {
        return Some(SafeReason::WrongShape);
    }
    let q = &s.q_rad[..n];
    let qd = &s.qd_rad_s[..n];
    if q.iter().chain(qd).any(|v| !v.is_finite()) {
        return Some(SafeReason::NonFiniteState);
    }
    if (0..n).any(|i| q[i].abs() > lim.q_rad[i] || qd[i].abs() > lim.qd_rad_s[i]) {
        return Some(SafeReason::StateOutOfRange);
    }
    None
}

/// Checks one force reading, `task_f` being its force per task axis.
pub fn check_force(w: &WrenchSample, task_f: &AxisArray, lim: &InputLimits) -> Option<SafeReason> {
    let components = if lim.needs_moment { 6 } else { 3 };
    // 3 or 6, whenever it comes (start-up refuses others too): a 4 mid-run is as wrong.
    if !w.version_ok || !(w.components == 3 || w.components == 6) || w.components < components {
        return Some(SafeReason::WrongShape);
    }
    if w.force_n.iter().chain(&w.moment_nm).any(|x| !x.is_finite()) {
        return Some(SafeReason::NonFiniteForce);
    }
    if (0..lim.axes).any(|i| task_f[i].abs() > lim.f_n[i]) {
        return Some(SafeReason::ForceOutOfRange);
    }
    None
}

/// What the supervisor decided for one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decision {
    /// Mode to run this cycle.
    pub mode: Mode,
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
    mode: Mode,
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
            mode: Mode::Run,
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
            (Mode::Run, Some(r)) => {
                self.mode = Mode::Safe;
                self.last_reason = Some(r);
                self.safe_entries += 1;
                self.good_run = 0;
                d.entered_safe = Some(r);
            }
            (Mode::Safe, Some(_)) => self.good_run = 0,
            (Mode::Safe, None) => {
                // Only cycles with fresh data count as good.
                if new_state {
                    self.good_run += 1;
                }
                if self.good_run >= self.recover_cycles {
                    self.mode = Mode::Run;
                    d.resumed = true;
                }
            }
            _ => {}
        }
        if self.mode == Mode::Safe {
            self.safe_cycles += 1;
        }
        d.mode = self.mode;
        d
    }

    /// Current mode.
    pub fn mode(&self) -> Mode {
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

    fn lim() -> InputLimits {
        let mut l = InputLimits {
            dof: 2,
            axes: 2,
            needs_moment: false,
            q_rad: [0.0; 8],
            qd_rad_s: [0.0; 8],
            f_n: [0.0; 6],
        };
        l.q_rad[..2].fill(3.0);
        l.qd_rad_s[..2].fill(10.0);
        l.f_n[..2].fill(1000.0);
        l
    }

    fn state(q: [f64; 2]) -> StateSample {
        let mut s = StateSample::zero(2);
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
        let mut w = WrenchSample::zero();
        let task_f = |w: &WrenchSample| [w.force_n[1], w.force_n[2], 0.0, 0.0, 0.0, 0.0];
        assert_eq!(check_force(&w, &task_f(&w), &lim()), None);
        w.force_n[2] = f64::INFINITY;
        assert_eq!(
            check_force(&w, &task_f(&w), &lim()),
            Some(SafeReason::NonFiniteForce)
        );
        w.force_n[2] = -2000.0;
        assert_eq!(
            check_force(&w, &task_f(&w), &lim()),
            Some(SafeReason::ForceOutOfRange)
        );
        w.force_n[2] = 0.0;
        w.moment_nm[0] = f64::NAN;
        assert_eq!(
            check_force(&w, &task_f(&w), &lim()),
            Some(SafeReason::NonFiniteForce),
            "a NaN anywhere in the wrench is refused, used or not"
        );
        w.moment_nm[0] = 0.0;
        w.components = 3;
        let mut needs = lim();
        needs.needs_moment = true;
        assert_eq!(
            check_force(&w, &task_f(&w), &needs),
            Some(SafeReason::WrongShape)
        );
    }

    #[test]
    fn stale_window_is_counted_in_cycles_and_recovery_needs_good_cycles() {
        let mut s = Supervisor::new(3, 4);
        assert_eq!(s.update(true, true, None, false).mode, Mode::Run);
        assert_eq!(s.update(false, false, None, false).mode, Mode::Run);
        assert_eq!(s.update(false, false, None, false).mode, Mode::Run);
        let d = s.update(false, false, None, false);
        assert_eq!(
            (d.mode, d.entered_safe),
            (Mode::Safe, Some(SafeReason::StaleState))
        );
        for _ in 0..3 {
            assert_eq!(s.update(true, true, None, false).mode, Mode::Safe);
        }
        let d = s.update(true, true, None, false);
        assert!(d.resumed && d.mode == Mode::Run);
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
        assert_eq!(s.mode(), Mode::Safe);
        assert!(s.update(true, true, None, false).resumed);
        assert_eq!(s.last_reason(), Some(SafeReason::NonFiniteForce));
    }
}
