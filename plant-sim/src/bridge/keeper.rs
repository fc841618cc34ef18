//! The torque keeper: which torque the robot gets this period. Pure bookkeeping, shared by
//! both clocks and every backend.
//!
//! - It applies the torques of one controller instance only: the first valid command binds
//!   it; commands of any other instance are rejected and counted, until the bound one
//!   releases the arm (its final `stopped` command) or goes silent past the hold window
//!   (dead or stalled): then the next controller may take over.
//! - A command of the bound controller whose `seq` does not advance on the last one it
//!   screened (a replay of its own earlier torques, or another process publishing with its
//!   id) is refused and counted (`rejected`, and `replayed` on its own).
//! - A lockstep plant sees no periods pass while it waits, so the hold window never runs
//!   out there: the clock calls [`TorqueKeeper::release_silent`] after a wall-time limit
//!   without a torque, which puts the arm on its brakes and lets the next controller bind.
//! - It enforces the plant's own torque and rate limits (a drive's last line of defence,
//!   whatever it is sent), counting each clamp.
//! - Before any controller commanded the arm it stays on its brakes; when torques stop
//!   coming it holds the last one for `hold_cycles`, then applies the safe torque (zero plus
//!   joint damping, a braked drive) until fresh torques come again.

use tdyn_protocol::{ControllerMode, JointTorque, MAX_DOF, PROTOCOL_VERSION, plant_flags};
use tdyn_rt::limit_torque;

/// The keeper's fixed settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeeperConfig {
    /// Joints.
    pub dof: usize,
    /// Missed cycles with the last torque held before the safe torque.
    pub hold_cycles: u64,
    /// Safe torque `-damping * qd` per joint [N m s/rad].
    pub safe_damping: [f64; MAX_DOF],
    /// The plant's own saturation per joint [N m].
    pub tau_max_nm: [f64; MAX_DOF],
    /// The plant's own largest change per cycle [N m].
    pub tau_step_max_nm: [f64; MAX_DOF],
}

/// What the robot gets this period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Apply {
    /// Brakes on, no torque (no controller yet).
    Brake,
    /// This torque.
    Torque([f64; MAX_DOF]),
}

/// What happened this cycle that the log should tell (at most one of each).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct KeeperEvents {
    /// A controller was bound (its first command, or a takeover).
    pub bound: Option<u64>,
    /// The first missed torque of a run of misses.
    pub holding: bool,
    /// The safe torque engaged after `hold_cycles` misses.
    pub safe: bool,
    /// Fresh torques again after safe.
    pub resumed: bool,
    /// The bound controller sent its final command.
    pub stopped: bool,
    /// An invalid command was rejected.
    pub rejected: bool,
    /// A command of another controller instance was rejected.
    pub foreign: bool,
}

/// Counts since start.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct KeeperCounts {
    /// Cycles without a fresh torque while a controller was bound.
    pub missed: u64,
    /// Longest run of them.
    pub max_missed_run: u64,
    /// Cycles with the safe torque.
    pub safe_cycles: u64,
    /// Times the safe torque engaged.
    pub safe_entries: u64,
    /// Cycles on the brakes.
    pub braked_cycles: u64,
    /// Invalid commands (version, dof, non-finite), and commands of the bound controller
    /// whose seq did not advance (`replayed`).
    pub rejected: u64,
    /// Commands of the bound controller whose seq did not advance on the last one screened:
    /// a replay, or a second process publishing with its id. Counted in `rejected` too.
    pub replayed: u64,
    /// Times a silent bound controller was let go on the wall-time limit (lockstep).
    pub silent_releases: u64,
    /// Commands of another controller than the bound one.
    pub foreign: u64,
    /// Commands clamped to the plant's torque limit.
    pub saturated: u64,
    /// Commands clamped to the plant's rate limit.
    pub rate_limited: u64,
    /// Largest change of the applied torque from one period to the next while a controller's
    /// command was applied (fresh or held), over all joints [N m].
    pub max_command_step_nm: f64,
    /// Largest |torque| applied to any joint [N m].
    pub max_abs_torque_nm: f64,
}

/// The keeper.
#[derive(Debug, Clone)]
pub struct TorqueKeeper {
    cfg: KeeperConfig,
    bound: Option<u64>,
    last_seq: Option<u64>,
    /// (controller, seq) of the last command that passed the screen.
    screened: Option<(u64, u64)>,
    last_tau: [f64; MAX_DOF],
    applied: [f64; MAX_DOF],
    braked: bool,
    safe: bool,
    released: bool,
    /// The command applied was clamped to the plant's own limits (the `LIMITED` flag).
    limited: bool,
    missed_run: u64,
    counts: KeeperCounts,
    pending: KeeperEvents,
}

impl TorqueKeeper {
    /// A keeper with the arm on its brakes, no controller bound.
    pub fn new(cfg: KeeperConfig) -> TorqueKeeper {
        TorqueKeeper {
            cfg,
            bound: None,
            last_seq: None,
            screened: None,
            last_tau: [0.0; MAX_DOF],
            applied: [0.0; MAX_DOF],
            braked: true,
            safe: false,
            released: false,
            limited: false,
            missed_run: 0,
            counts: KeeperCounts::default(),
            pending: KeeperEvents::default(),
        }
    }

    /// The controller instance the plant is bound to (0: none).
    pub fn bound_controller(&self) -> u64 {
        self.bound.unwrap_or(0)
    }

    /// Counts so far.
    pub fn counts(&self) -> KeeperCounts {
        self.counts
    }

    /// The torque applied over the last period (zero on the brakes).
    pub fn applied(&self) -> &[f64; MAX_DOF] {
        &self.applied
    }

    /// A command the plant may apply: protocol version, dof, every used torque finite, a
    /// controller id (0 names none), and not `waiting` (a starting controller's torques are
    /// not meant to be applied: they neither bind the plant nor take it off its brakes).
    fn valid(&self, t: &JointTorque) -> bool {
        t.version == PROTOCOL_VERSION
            && t.dof as usize == self.cfg.dof
            && t.tau_nm[..self.cfg.dof].iter().all(|v| v.is_finite())
            && t.controller_id != 0
            && ControllerMode::from_wire(t.mode) != ControllerMode::Waiting
    }

    /// Whether the bound controller let go: it stopped, or went silent past the hold window.
    fn free(&self) -> bool {
        self.bound.is_none() || self.released || self.missed_run > self.cfg.hold_cycles
    }

    /// Whether a command from `controller_id` would be applied (the lockstep clock waits only
    /// for those).
    pub fn accepts(&self, controller_id: u64) -> bool {
        self.bound == Some(controller_id) || self.free()
    }

    /// Judges one received command: whether it may be applied. Invalid commands (version,
    /// dof, non-finite) and commands of another controller than the bound one are counted
    /// here, once each, and refused. The clocks pass every sample they drain through this.
    pub fn screen(&mut self, t: &JointTorque) -> bool {
        if !self.valid(t) {
            self.counts.rejected += 1;
            self.pending.rejected = true;
            false
        } else if !self.accepts(t.controller_id) {
            self.counts.foreign += 1;
            self.pending.foreign = true;
            false
        } else if self
            .screened
            .is_some_and(|(id, seq)| id == t.controller_id && t.seq <= seq)
        {
            // A controller's seq counts its cycles: one that does not advance is not its.
            self.counts.replayed += 1;
            self.counts.rejected += 1;
            self.pending.rejected = true;
            false
        } else {
            self.screened = Some((t.controller_id, t.seq));
            true
        }
    }

    /// Lets go of a bound controller that sent nothing for a wall-time limit (a lockstep
    /// plant, where no period passes while it waits, calls it): the arm goes on its brakes
    /// and the next controller's first valid command binds it (the bound one too, if it
    /// comes back). Returns whether a controller was let go.
    pub fn release_silent(&mut self) -> bool {
        if self.bound.is_none() || self.released {
            return false;
        }
        self.released = true;
        self.braked = true;
        self.safe = false;
        self.counts.silent_releases += 1;
        true
    }

    /// Decides this period's torque from the newest command that passed [`Self::screen`], if
    /// any. `qd` is the state the safe torque damps.
    pub fn decide(
        &mut self,
        newest: Option<&JointTorque>,
        qd: &[f64; MAX_DOF],
    ) -> (Apply, KeeperEvents) {
        let mut ev = core::mem::take(&mut self.pending);
        let fresh = newest.filter(|t| {
            (self.last_seq != Some(t.seq) || self.bound != Some(t.controller_id))
                && self.accepts(t.controller_id)
        });
        match fresh {
            Some(t) => self.take(t, &mut ev),
            // Nothing is missing while no controller is bound or after it let go.
            None if self.bound.is_none() || self.released => {}
            None => {
                self.counts.missed += 1;
                self.missed_run += 1;
                self.counts.max_missed_run = self.counts.max_missed_run.max(self.missed_run);
                ev.holding = self.missed_run == 1;
                if self.missed_run > self.cfg.hold_cycles && !self.safe {
                    self.safe = true;
                    self.counts.safe_entries += 1;
                    ev.safe = true;
                }
            }
        }
        let apply = if self.braked {
            self.counts.braked_cycles += 1;
            Apply::Brake
        } else if self.safe {
            self.counts.safe_cycles += 1;
            // A drive's braking torque is bounded by what it can give, like any other.
            let mut tau = [0.0; MAX_DOF];
            for i in 0..self.cfg.dof {
                let max = self.cfg.tau_max_nm[i];
                tau[i] = (-self.cfg.safe_damping[i] * qd[i]).clamp(-max, max);
            }
            Apply::Torque(tau)
        } else {
            Apply::Torque(self.last_tau)
        };
        let tau = match apply {
            Apply::Brake => [0.0; MAX_DOF],
            Apply::Torque(t) => t,
        };
        if !self.braked && !self.safe {
            let step = (0..self.cfg.dof)
                .map(|i| (tau[i] - self.applied[i]).abs())
                .fold(0.0, f64::max);
            self.counts.max_command_step_nm = self.counts.max_command_step_nm.max(step);
        }
        let peak = tau[..self.cfg.dof]
            .iter()
            .fold(0.0_f64, |m, t| m.max(t.abs()));
        self.counts.max_abs_torque_nm = self.counts.max_abs_torque_nm.max(peak);
        self.applied = tau;
        (apply, ev)
    }

    /// Takes a fresh command of an accepted controller.
    fn take(&mut self, t: &JointTorque, ev: &mut KeeperEvents) {
        if self.bound != Some(t.controller_id) || self.released {
            self.bound = Some(t.controller_id);
            ev.bound = Some(t.controller_id);
        }
        self.released = false;
        self.last_seq = Some(t.seq);
        self.missed_run = 0;
        if ControllerMode::from_wire(t.mode) == ControllerMode::Stopped {
            // The final command releases the arm: safe torque, and any controller may come.
            ev.stopped = true;
            self.released = true;
            self.braked = false;
            if !self.safe {
                self.safe = true;
                self.counts.safe_entries += 1;
            }
            return;
        }
        if self.safe {
            self.safe = false;
            ev.resumed = true;
        }
        self.braked = false;
        let mut tau = t.tau_nm;
        // The plant's own limits, from what it applied last (its safe torque included). A
        // command the controller put at the limit may exceed it here by rounding: let it pass.
        let limited = limit_torque(
            &mut tau,
            Some(&self.applied),
            &self.cfg.tau_max_nm,
            &self.cfg.tau_step_max_nm,
            self.cfg.dof,
            1e-9,
        );
        if limited.saturated {
            self.counts.saturated += 1;
        }
        if limited.rate_limited {
            self.counts.rate_limited += 1;
        }
        self.limited = limited.saturated || limited.rate_limited;
        self.last_tau = tau;
    }

    /// [`plant_flags`] of the keeper's state.
    pub fn flags(&self) -> u32 {
        let mut f = 0;
        if self.braked {
            f |= plant_flags::BRAKED;
        }
        if self.missed_run > 0 && !self.safe && !self.braked {
            f |= plant_flags::HOLDING_TORQUE;
        }
        if self.safe {
            f |= plant_flags::SAFE_TORQUE;
        }
        if self.limited && !self.safe && !self.braked {
            f |= plant_flags::LIMITED;
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> KeeperConfig {
        let mut c = KeeperConfig {
            dof: 2,
            hold_cycles: 3,
            safe_damping: [0.0; MAX_DOF],
            tau_max_nm: [0.0; MAX_DOF],
            tau_step_max_nm: [0.0; MAX_DOF],
        };
        c.safe_damping[..2].fill(10.0);
        c.tau_max_nm[..2].fill(1000.0);
        c.tau_step_max_nm[..2].fill(100.0);
        c
    }

    fn cmd(id: u64, seq: u64, tau: [f64; 2]) -> JointTorque {
        let mut t = JointTorque {
            seq,
            dof: 2,
            mode: ControllerMode::Run as u32,
            controller_id: id,
            ..JointTorque::default()
        };
        t.tau_nm[..2].copy_from_slice(&tau);
        t
    }

    fn torque(a: Apply) -> [f64; 2] {
        match a {
            Apply::Torque(t) => [t[0], t[1]],
            Apply::Brake => panic!("braked"),
        }
    }

    const QD: [f64; MAX_DOF] = [1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];

    /// One cycle in which `t` was the only command received.
    fn feed(k: &mut TorqueKeeper, t: &JointTorque) -> (Apply, KeeperEvents) {
        let ok = k.screen(t);
        k.decide(ok.then_some(t), &QD)
    }

    #[test]
    fn brakes_until_the_first_command_then_applies_it() {
        let mut k = TorqueKeeper::new(cfg());
        assert_eq!(k.decide(None, &QD).0, Apply::Brake);
        assert_ne!(k.flags() & plant_flags::BRAKED, 0);
        assert_eq!(
            k.counts().missed,
            0,
            "waiting for a controller is not a miss"
        );
        let (a, ev) = feed(&mut k, &cmd(7, 0, [50.0, -20.0]));
        assert_eq!(torque(a), [50.0, -20.0]);
        assert_eq!(ev.bound, Some(7));
        assert_eq!(k.bound_controller(), 7);
        assert_eq!(k.flags() & plant_flags::BRAKED, 0);
    }

    #[test]
    fn another_controllers_commands_are_rejected_while_the_bound_one_lives() {
        let mut k = TorqueKeeper::new(cfg());
        feed(&mut k, &cmd(7, 0, [50.0, 0.0]));
        // Our controller is silent (dead or stalled) while another one publishes: within the
        // hold window the plant holds our last torque and refuses the intruder's.
        for s in 1..=3 {
            let (a, ev) = feed(&mut k, &cmd(9, s, [-90.0, 90.0]));
            assert!(ev.foreign);
            assert_eq!(torque(a), [50.0, 0.0]);
        }
        // The window ends: the plant goes to its safe torque, still refusing the intruder.
        let (a, ev) = feed(&mut k, &cmd(9, 4, [-90.0, 90.0]));
        assert!(ev.foreign && ev.safe);
        assert_eq!(torque(a), [-10.0, 10.0]);
        assert_eq!(k.counts().foreign, 4);
        // Now the bound controller counts as gone: the other may take over (from the safe
        // torque, within the rate limit).
        let (a, ev) = feed(&mut k, &cmd(9, 5, [-40.0, 0.0]));
        assert_eq!(ev.bound, Some(9));
        assert_eq!(torque(a)[0], -40.0);
        assert_eq!(k.bound_controller(), 9);
    }

    #[test]
    fn an_interleaved_intruder_is_never_applied() {
        // Both controllers publish every cycle: the bound one's torques go through, the
        // intruder's are all counted and dropped.
        let mut k = TorqueKeeper::new(cfg());
        for s in 0..100u64 {
            let newest = if s % 2 == 0 {
                cmd(7, s, [10.0, 10.0])
            } else {
                cmd(9, s, [-5000.0, 5000.0])
            };
            let (a, _) = feed(&mut k, &newest);
            assert_eq!(torque(a), [10.0, 10.0], "cycle {s}");
        }
        assert_eq!(k.counts().foreign, 50);
    }

    #[test]
    fn the_plants_own_limits_clamp_and_count() {
        let mut k = TorqueKeeper::new(cfg());
        let (a, _) = feed(&mut k, &cmd(7, 0, [5000.0, -30.0]));
        // From the brakes (zero torque): at most 100 N m per cycle, and the state says so.
        assert_eq!(torque(a), [100.0, -30.0]);
        assert_ne!(k.flags() & plant_flags::LIMITED, 0);
        let (a, _) = feed(&mut k, &cmd(7, 1, [5000.0, -30.0]));
        assert_eq!(torque(a), [200.0, -30.0]);
        assert_eq!(k.counts().rate_limited, 2);
        for s in 2..20 {
            feed(&mut k, &cmd(7, s, [5000.0, -30.0]));
        }
        let (a, _) = feed(&mut k, &cmd(7, 20, [5000.0, -30.0]));
        assert_eq!(torque(a), [1000.0, -30.0]);
        assert!(k.counts().saturated > 0);
        assert!(k.counts().max_command_step_nm <= 100.0 * (1.0 + 1e-9));
    }

    #[test]
    fn hold_then_safe_then_resume_from_the_safe_torque_within_the_rate_limit() {
        let mut k = TorqueKeeper::new(cfg());
        for s in 0..5 {
            feed(&mut k, &cmd(7, s, [s as f64 * 90.0, 0.0]));
        }
        assert_eq!(k.applied()[0], 360.0);
        for n in 1..=3 {
            let (a, ev) = k.decide(None, &QD);
            assert_eq!(torque(a), [360.0, 0.0]);
            assert_eq!(ev.holding, n == 1);
        }
        let (a, ev) = k.decide(None, &QD);
        assert!(ev.safe);
        assert_eq!(torque(a), [-10.0, 10.0]);
        // The stalled controller wakes and asks for 360 again: at most one step from the safe
        // torque, whatever it asks.
        let (a, ev) = feed(&mut k, &cmd(7, 5, [360.0, 0.0]));
        assert!(ev.resumed);
        assert_eq!(torque(a), [90.0, 0.0]);
        assert_eq!(k.counts().safe_entries, 1);
    }

    #[test]
    fn the_final_command_releases_the_arm_to_the_safe_torque_and_the_next_controller() {
        let mut k = TorqueKeeper::new(cfg());
        feed(&mut k, &cmd(7, 0, [50.0, 0.0]));
        let mut stop = cmd(7, 1, [50.0, 0.0]);
        stop.mode = ControllerMode::Stopped as u32;
        let (a, ev) = feed(&mut k, &stop);
        assert!(ev.stopped);
        assert_eq!(torque(a), [-10.0, 10.0]);
        for _ in 0..10 {
            k.decide(None, &QD);
        }
        assert_eq!(
            k.counts().missed,
            0,
            "after the final command nothing is missing"
        );
        let (a, ev) = feed(&mut k, &cmd(9, 0, [5.0, 0.0]));
        assert_eq!(ev.bound, Some(9));
        assert_eq!(torque(a), [5.0, 0.0]);
    }

    #[test]
    fn invalid_commands_are_rejected_and_counted() {
        let mut k = TorqueKeeper::new(cfg());
        let mut t = cmd(7, 0, [f64::NAN, 0.0]);
        assert!(feed(&mut k, &t).1.rejected);
        t = cmd(7, 1, [1.0, 0.0]);
        t.dof = 3;
        assert!(feed(&mut k, &t).1.rejected);
        t = cmd(7, 2, [1.0, 0.0]);
        t.version = 1;
        assert!(feed(&mut k, &t).1.rejected);
        // Controller id 0 names none; a waiting controller's torque is not meant to be
        // applied: neither binds the plant nor takes it off its brakes.
        assert!(feed(&mut k, &cmd(0, 3, [1.0, 0.0])).1.rejected);
        t = cmd(7, 4, [1.0, 0.0]);
        t.mode = ControllerMode::Waiting as u32;
        let (a, ev) = feed(&mut k, &t);
        assert!(ev.rejected && a == Apply::Brake);
        assert_eq!(k.counts().rejected, 5);
        assert_eq!(k.bound_controller(), 0);
    }

    #[test]
    fn a_replay_or_a_spoof_of_the_bound_controller_is_never_applied() {
        let mut k = TorqueKeeper::new(cfg());
        for s in 0..10 {
            feed(&mut k, &cmd(7, s, [10.0, 0.0]));
        }
        // Its own earlier torques again, and a second process publishing with its id but
        // without its seq: refused and counted, the last good torque held.
        // (Three of them: within the hold window, so the last good torque is still held.)
        for s in [9, 3, 0] {
            let (a, ev) = feed(&mut k, &cmd(7, s, [-900.0, 900.0]));
            assert!(ev.rejected, "seq {s}");
            assert_eq!(torque(a), [10.0, 0.0]);
        }
        assert_eq!((k.counts().replayed, k.counts().rejected), (3, 3));
        let (a, _) = feed(&mut k, &cmd(7, 10, [20.0, 0.0]));
        assert_eq!(torque(a), [20.0, 0.0], "the real next torque goes through");
        // Even after the controller released the arm, its old torques stay refused.
        let mut stop = cmd(7, 11, [0.0, 0.0]);
        stop.mode = ControllerMode::Stopped as u32;
        feed(&mut k, &stop);
        assert!(feed(&mut k, &cmd(7, 5, [300.0, 0.0])).1.rejected);
    }

    #[test]
    fn a_silent_controller_let_go_on_the_wall_time_limit_leaves_the_arm_to_the_next() {
        let mut k = TorqueKeeper::new(cfg());
        feed(&mut k, &cmd(7, 0, [50.0, 0.0]));
        assert!(k.release_silent());
        assert_eq!(k.counts().silent_releases, 1);
        assert_ne!(k.flags() & plant_flags::BRAKED, 0, "back on the brakes");
        assert!(!k.release_silent(), "once");
        let (a, ev) = feed(&mut k, &cmd(9, 0, [5.0, 0.0]));
        assert_eq!(ev.bound, Some(9));
        assert_eq!(torque(a), [5.0, 0.0]);
        assert_eq!(k.bound_controller(), 9);
        assert!(feed(&mut k, &cmd(7, 1, [50.0, 0.0])).1.foreign);
    }
}
