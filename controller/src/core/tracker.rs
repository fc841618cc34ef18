//! The input tracker: what arrived at each release, judged. Pure bookkeeping of sequence
//! numbers (new, repeated, skipped, backwards, implausibly far ahead), of which plant
//! instance the controller follows, of task time, and of the last good state and force the
//! law may use. It knows nothing of the wire or the clock: the shell hands it the samples of
//! one release and the time.
//!
//! Task time: with its own clock (`Clocking::Timer`) the controller counts releases, skipped
//! ones too; released by states (`Clocking::State`, always so in lockstep) it follows the
//! plant's sequence numbers, so the task does not run ahead of the plant whatever the jitter
//! of the states' arrival. In every mode task time advances by at least one period per
//! cycle: a cycle that got no new state (a late state, a refused one, a lockstep timeout)
//! runs one period after the last ([`Tracked::repeated`] marks it), and a state whose seq
//! maps to a time already run is used at the next period ([`TrackerCounts::lead_cycles`]
//! counts those periods). So the record's time strictly increases, one row per cycle.

use super::safety::{InputLimits, SafeReason, check_force, check_state};
use super::types::{AxisArray, StateSample, WrenchSample};

/// Sequence numbers a plant may skip beyond what the time since its last state explains.
pub const SEQ_GAP_MARGIN: u64 = 16;

/// What releases the controller's cycles, as far as task time is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clocking {
    /// The controller's own periodic clock.
    Timer,
    /// Each new joint state.
    State,
}

/// The tracker's fixed settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// What releases cycles.
    pub clocking: Clocking,
    /// The plant runs in lockstep (every state follows the last by exactly one seq).
    pub lockstep: bool,
    /// The control period [ns].
    pub period_ns: u64,
    /// Cycles without a state after which the followed plant counts as gone (then a new plant
    /// instance may take its place).
    pub stale_cycles: u64,
    /// Validity limits of the inputs.
    pub limits: InputLimits,
}

/// The samples of one release.
#[derive(Debug, Clone, Copy)]
pub struct Arrivals<'a> {
    /// Releases of the controller's own clock skipped before this one (timer only).
    pub skipped: u64,
    /// The newest joint state received since the last release, if any.
    pub state: Option<&'a StateSample>,
    /// The newest force reading received since the last release, if any.
    pub force: Option<&'a WrenchSample>,
    /// A lockstep plant sent nothing for the lockstep timeout (it is gone or stuck).
    pub timed_out: bool,
    /// Controller time of the release [ns].
    pub now_ns: u64,
}

/// How one release's inputs were judged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    /// A new, valid joint state arrived (the supervisor's freshness).
    pub state_fresh: bool,
    /// A new, valid force reading arrived. (No start-up grace is needed: the tracker starts
    /// from a state and force of the same seq.)
    pub force_fresh: bool,
    /// The first problem found, if any.
    pub fault: Option<SafeReason>,
    /// The inputs are stale now, whatever the cycle counts say (lockstep timeout).
    pub stale_now: bool,
    /// Task cycle of this release.
    pub task_cycle: u64,
    /// The controller began following a new plant instance (its predecessor went silent).
    pub new_plant: bool,
    /// The force reading used is older than the state used.
    pub force_stale: bool,
    /// No new state was accepted for this release: the cycle runs on the state of the cycle
    /// before (a repeated row of the record, at a later task time).
    pub repeated: bool,
}

/// Running counts of the inputs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TrackerCounts {
    /// Joint states that arrived but were never used (overwritten by a newer one).
    pub skipped_states: u64,
    /// Releases of the own clock that were skipped (woke a period or more late).
    pub skipped_releases: u64,
    /// Repeated states (a lockstep plant re-publishes the state it waits on).
    pub repeats: u64,
    /// Samples of another plant instance, refused.
    pub foreign_samples: u64,
    /// Plant instances followed after the first (restarts).
    pub plant_restarts: u64,
    /// Cycles that ran on the state of the cycle before ([`Tracked::repeated`]).
    pub repeated_cycles: u64,
    /// State clocking: periods the task time ran ahead of the plant's seq, because a cycle
    /// without a new state moved it on one period (the largest lead seen).
    pub lead_cycles: u64,
}

/// The tracker.
#[derive(Debug, Clone)]
pub struct InputTracker {
    cfg: TrackerConfig,
    plant_id: u64,
    /// Task cycle at the followed plant's `seq_base` (state clocking).
    task_offset: u64,
    seq_base: u64,
    task_cycle: u64,
    last_state_seq: u64,
    last_state_ns: u64,
    releases: u64,
    cycles_without_state: u64,
    newest: StateSample,
    good_state: StateSample,
    good_force: WrenchSample,
    last_force_seq: Option<u64>,
    last_force_stamp: u64,
    /// (plant, seq, stamp) of the state the last cycle used.
    last_used: (u64, u64, u64),
    counts: TrackerCounts,
}

impl InputTracker {
    /// A tracker starting with the first state and force of one plant cycle (the shell waits
    /// for a pair of the same seq, so that the first cycle never runs without a force).
    pub fn new(
        cfg: TrackerConfig,
        first_state: &StateSample,
        first_force: &WrenchSample,
        now_ns: u64,
    ) -> InputTracker {
        InputTracker {
            cfg,
            plant_id: first_state.plant_id,
            task_offset: 0,
            seq_base: first_state.seq,
            task_cycle: 0,
            last_state_seq: first_state.seq,
            last_state_ns: now_ns,
            releases: 0,
            cycles_without_state: 0,
            newest: *first_state,
            good_state: *first_state,
            good_force: *first_force,
            last_force_seq: Some(first_force.seq),
            last_force_stamp: first_force.stamp_ns,
            last_used: (first_state.plant_id, first_state.seq, first_state.stamp_ns),
            counts: TrackerCounts::default(),
        }
    }

    /// The newest state received, valid or not: the cycle's torque answers it (a lockstep
    /// plant waits for exactly that answer; an invalid state is answered with the safe law).
    pub fn newest_state(&self) -> &StateSample {
        &self.newest
    }

    /// The last valid state (what the law uses).
    pub fn good_state(&self) -> &StateSample {
        &self.good_state
    }

    /// The last valid force reading.
    pub fn good_force(&self) -> &WrenchSample {
        &self.good_force
    }

    /// The counts so far.
    pub fn counts(&self) -> TrackerCounts {
        self.counts
    }

    /// Task cycle of the last release.
    pub fn task_cycle(&self) -> u64 {
        self.task_cycle
    }

    /// Judges one release's arrivals. `task_force` maps a wrench onto the task axes (the
    /// law's `task_force`), for the force range check.
    pub fn update(
        &mut self,
        a: &Arrivals<'_>,
        task_force: impl Fn(&WrenchSample) -> AxisArray,
    ) -> Tracked {
        let first = self.releases == 0;
        self.releases += 1;
        let mut fault = None;
        let mut state_fresh = false;
        let mut new_plant = false;
        let mut state_seen = false;
        if let Some(s) = a.state.filter(|s| !first || s.seq != self.last_state_seq) {
            state_seen = true;
            let judged = self.judge_state(s, a.now_ns, &mut new_plant);
            match judged {
                Judged::Repeat => state_seen = false,
                Judged::Refused(r) => fault = Some(r),
                Judged::Accepted => match check_state(s, &self.cfg.limits) {
                    None => {
                        self.good_state = *s;
                        state_fresh = true;
                    }
                    Some(r) => fault = Some(r),
                },
            }
        } else if first {
            // The first release uses the pair the tracker was built with.
            state_seen = true;
            state_fresh = check_state(&self.good_state, &self.cfg.limits).is_none();
            if !state_fresh {
                fault = check_state(&self.good_state, &self.cfg.limits);
            }
        }
        self.cycles_without_state = if state_seen {
            0
        } else {
            self.cycles_without_state + 1
        };

        // Task time.
        match self.cfg.clocking {
            Clocking::Timer => {
                if !first {
                    self.task_cycle += 1 + a.skipped;
                }
                self.counts.skipped_releases += a.skipped;
            }
            Clocking::State => {
                // Follows the plant: seq of the newest accepted state of the followed plant,
                // but never stands still: a cycle is one period after the one before.
                let by_seq = self.task_offset + (self.last_state_seq - self.seq_base);
                self.task_cycle = if first {
                    by_seq
                } else {
                    by_seq.max(self.task_cycle.saturating_add(1))
                };
                self.counts.lead_cycles = self.counts.lead_cycles.max(self.task_cycle - by_seq);
            }
        }
        let used = (
            self.good_state.plant_id,
            self.good_state.seq,
            self.good_state.stamp_ns,
        );
        let repeated = !first && used == self.last_used;
        self.last_used = used;
        if repeated {
            self.counts.repeated_cycles += 1;
        }

        let mut force_ok = false;
        let force = a.force.or(first.then_some(&self.good_force));
        // An exact repeat of the last force reading (same plant, seq and stamp: a lockstep
        // plant re-publishing while it waits) is ignored, as a repeated state is.
        let force = force.filter(|f| {
            first
                || !(f.plant_id == self.plant_id
                    && Some(f.seq) == self.last_force_seq
                    && f.stamp_ns == self.last_force_stamp)
        });
        if let Some(f) = force {
            if f.plant_id != self.plant_id {
                self.counts.foreign_samples += 1;
                fault = fault.or(Some(SafeReason::ForeignPlant));
            } else {
                if let Some(prev) = self.last_force_seq
                    && f.seq <= prev
                    && !first
                    && fault.is_none()
                    && a.state.is_none_or(|s| s.seq > f.seq)
                {
                    fault = Some(SafeReason::SeqBackwards);
                }
                self.last_force_seq = Some(f.seq);
                self.last_force_stamp = f.stamp_ns;
                match check_force(f, &task_force(f), &self.cfg.limits) {
                    None => {
                        self.good_force = *f;
                        force_ok = true;
                    }
                    Some(r) => fault = fault.or(Some(r)),
                }
            }
        }
        Tracked {
            state_fresh: state_fresh && fault.is_none_or(|r| !is_state_fault(r)),
            force_fresh: force_ok,
            fault,
            stale_now: a.timed_out,
            task_cycle: self.task_cycle,
            new_plant,
            force_stale: self.good_force.seq < self.good_state.seq,
            repeated,
        }
    }

    fn judge_state(&mut self, s: &StateSample, now_ns: u64, new_plant: &mut bool) -> Judged {
        if s.plant_id != self.plant_id {
            if self.cycles_without_state < self.cfg.stale_cycles {
                // The followed plant is alive: a second plant publishes on this prefix.
                self.counts.foreign_samples += 1;
                return Judged::Refused(SafeReason::ForeignPlant);
            }
            // The followed plant went silent and a new instance took its place: follow it,
            // and let task time run on from where it was.
            self.counts.plant_restarts += 1;
            *new_plant = true;
            self.plant_id = s.plant_id;
            self.task_offset = self.task_cycle + 1;
            self.seq_base = s.seq;
            self.last_state_seq = s.seq;
            self.last_state_ns = now_ns;
            self.newest = *s;
            return Judged::Accepted;
        }
        if s.seq == self.last_state_seq && s.stamp_ns == self.newest.stamp_ns {
            self.counts.repeats += 1;
            return Judged::Repeat;
        }
        self.newest = *s;
        if s.seq <= self.last_state_seq {
            return Judged::Refused(SafeReason::SeqBackwards);
        }
        let gap = s.seq - self.last_state_seq;
        // A lockstep plant advances one seq per answered state (a bad sample in between may
        // leave a hole: a small margin); a real-time one at most one per period of the time
        // since the last state (doubled, plus the margin, for jitter).
        let plausible = if self.cfg.lockstep {
            gap <= SEQ_GAP_MARGIN
        } else {
            let elapsed = now_ns.saturating_sub(self.last_state_ns) / self.cfg.period_ns.max(1);
            gap <= elapsed.saturating_mul(2).saturating_add(SEQ_GAP_MARGIN)
        };
        // Task time must stay representable whatever the plant's seq does.
        let room = u64::MAX - self.task_offset - (self.last_state_seq - self.seq_base);
        if !plausible || gap > room {
            return Judged::Refused(SafeReason::SeqJump);
        }
        self.counts.skipped_states += gap - 1;
        self.last_state_seq = s.seq;
        self.last_state_ns = now_ns;
        Judged::Accepted
    }
}

enum Judged {
    Accepted,
    Repeat,
    Refused(SafeReason),
}

/// Faults that make the state unusable (a force fault leaves the state fresh).
fn is_state_fault(r: SafeReason) -> bool {
    matches!(
        r,
        SafeReason::NonFiniteState
            | SafeReason::StateOutOfRange
            | SafeReason::SeqBackwards
            | SafeReason::SeqJump
            | SafeReason::WrongShape
            | SafeReason::ForeignPlant
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::types::MAX_AXES;

    fn limits() -> InputLimits {
        let mut l = InputLimits {
            dof: 2,
            axes: 2,
            needs_moment: false,
            q_rad: [0.0; 8],
            qd_rad_s: [0.0; 8],
            f_n: [0.0; 6],
        };
        l.q_rad[..2].fill(6.0);
        l.qd_rad_s[..2].fill(20.0);
        l.f_n[..2].fill(5000.0);
        l
    }

    fn cfg(clocking: Clocking, lockstep: bool) -> TrackerConfig {
        TrackerConfig {
            clocking,
            lockstep,
            period_ns: 1_000_000,
            stale_cycles: 5,
            limits: limits(),
        }
    }

    fn state(seq: u64) -> StateSample {
        let mut s = StateSample::zero(2);
        s.seq = seq;
        s.stamp_ns = seq.wrapping_mul(1_000_000);
        s.plant_id = 7;
        s
    }

    fn force(seq: u64) -> WrenchSample {
        let mut f = WrenchSample::zero();
        f.seq = seq;
        f.stamp_ns = seq.wrapping_mul(1_000_000);
        f.plant_id = 7;
        f
    }

    fn yz(w: &WrenchSample) -> AxisArray {
        let mut a = [0.0; MAX_AXES];
        a[0] = w.force_n[1];
        a[1] = w.force_n[2];
        a
    }

    struct Drive {
        t: InputTracker,
        now_ns: u64,
    }

    impl Drive {
        fn new(c: TrackerConfig, seq0: u64) -> Drive {
            Drive {
                t: InputTracker::new(c, &state(seq0), &force(seq0), 0),
                now_ns: 0,
            }
        }
        fn release(&mut self, s: Option<StateSample>, skipped: u64) -> Tracked {
            self.now_ns += (1 + skipped) * 1_000_000;
            let f = s.map(|s| WrenchSample {
                plant_id: s.plant_id,
                ..force(s.seq)
            });
            let a = Arrivals {
                skipped,
                state: s.as_ref(),
                force: f.as_ref(),
                timed_out: false,
                now_ns: self.now_ns,
            };
            self.t.update(&a, yz)
        }
    }

    #[test]
    fn state_clocking_follows_the_plants_seq_whatever_the_arrival_jitter() {
        // The plant's publish time jitters: some releases see no state, the next one sees a
        // gap of two. Task time must equal the plant's seq, not count both.
        let mut d = Drive::new(cfg(Clocking::State, false), 1000);
        assert_eq!(d.release(Some(state(1000)), 0).task_cycle, 0);
        let mut seq = 1000;
        for k in 0..200 {
            if k % 3 == 1 {
                let tr = d.release(None, 0);
                assert_eq!(
                    tr.task_cycle,
                    seq - 1000 + 1,
                    "no state: the cycle is one period after the last"
                );
                assert!(!tr.state_fresh && tr.repeated);
            } else {
                seq += if k % 3 == 2 { 2 } else { 1 };
                let tr = d.release(Some(state(seq)), 0);
                assert_eq!(tr.task_cycle, seq - 1000, "the next state's seq catches up");
                assert!(
                    tr.state_fresh && !tr.repeated && tr.fault.is_none(),
                    "{tr:?}"
                );
            }
        }
        assert_eq!(d.t.counts().skipped_states, 66);
        assert_eq!(d.t.counts().repeated_cycles, 67);
        assert_eq!(d.t.counts().lead_cycles, 1);
    }

    #[test]
    fn timer_clocking_counts_releases_and_skipped_ones() {
        let mut d = Drive::new(cfg(Clocking::Timer, false), 0);
        assert_eq!(d.release(Some(state(0)), 0).task_cycle, 0);
        assert_eq!(d.release(Some(state(1)), 0).task_cycle, 1);
        // Woke two periods late: two releases skipped, task time keeps real time.
        assert_eq!(d.release(Some(state(4)), 2).task_cycle, 4);
        assert_eq!(d.release(None, 0).task_cycle, 5);
        assert_eq!(d.t.counts().skipped_releases, 2);
        assert_eq!(d.t.counts().skipped_states, 2);
    }

    #[test]
    fn a_lockstep_repeat_is_neither_new_nor_backwards() {
        let mut d = Drive::new(cfg(Clocking::State, true), 0);
        d.release(Some(state(0)), 0);
        let tr = d.release(Some(state(1)), 0);
        assert!(tr.state_fresh);
        // The plant re-publishes the state it waits on (same seq, same stamp).
        let tr = d.release(Some(state(1)), 0);
        assert!(
            !tr.state_fresh && tr.fault.is_none() && tr.repeated,
            "{tr:?}"
        );
        assert_eq!(d.t.counts().repeats, 1);
        // A cycle is always one period after the one before.
        assert_eq!(tr.task_cycle, 2);
    }

    #[test]
    fn backwards_and_implausible_jumps_are_faults_and_task_time_only_steps_on() {
        let mut d = Drive::new(cfg(Clocking::State, false), 100);
        d.release(Some(state(100)), 0);
        d.release(Some(state(101)), 0);
        let tr = d.release(Some(state(99)), 0);
        assert_eq!(tr.fault, Some(SafeReason::SeqBackwards));
        assert!(!tr.state_fresh);
        // One period after the last state, a seq 10^6 ahead cannot be real.
        let tr = d.release(Some(state(1_000_101)), 0);
        assert_eq!(tr.fault, Some(SafeReason::SeqJump));
        assert_eq!(tr.task_cycle, 3, "one period per cycle, not the seq's jump");
        // Near the end of the range: refused, never wraps task time.
        let tr = d.release(Some(state(u64::MAX - 1)), 0);
        assert_eq!(tr.fault, Some(SafeReason::SeqJump));
        let tr = d.release(Some(state(102)), 0);
        assert!(tr.state_fresh && tr.fault.is_none());
        assert_eq!(tr.task_cycle, 5);
        assert_eq!(d.t.counts().lead_cycles, 3);
    }

    #[test]
    fn a_plant_starting_near_the_end_of_the_seq_range_runs_normally() {
        let start = u64::MAX - 50;
        let mut d = Drive::new(cfg(Clocking::State, true), start);
        d.release(Some(state(start)), 0);
        for k in 1..=40 {
            let tr = d.release(Some(state(start + k)), 0);
            assert_eq!((tr.task_cycle, tr.fault), (k, None));
        }
    }

    #[test]
    fn lockstep_gaps_are_implausible() {
        let mut d = Drive::new(cfg(Clocking::State, true), 0);
        d.release(Some(state(0)), 0);
        assert_eq!(
            d.release(Some(state(3)), 0).fault,
            None,
            "a small hole is fine"
        );
        assert_eq!(
            d.release(Some(state(1000)), 0).fault,
            Some(SafeReason::SeqJump)
        );
    }

    #[test]
    fn a_second_plant_is_refused_while_the_first_lives_and_followed_once_it_is_gone() {
        let mut d = Drive::new(cfg(Clocking::State, false), 0);
        d.release(Some(state(0)), 0);
        d.release(Some(state(1)), 0);
        let mut other = state(500);
        other.plant_id = 9;
        let tr = d.release(Some(other), 0);
        assert_eq!(tr.fault, Some(SafeReason::ForeignPlant));
        assert_eq!(d.t.counts().foreign_samples, 2, "its state and its force");
        // The first plant goes silent for the stale window; then the new one is followed and
        // task time runs on.
        for _ in 0..5 {
            d.release(None, 0);
        }
        let mut next = state(0);
        next.plant_id = 9;
        let tr = d.release(Some(next), 0);
        assert!(tr.new_plant && tr.fault.is_none(), "{tr:?}");
        assert_eq!(tr.task_cycle, 8, "after the 2 + 5 cycles run so far");
        next.seq = 1;
        next.stamp_ns = 1_000_000;
        assert_eq!(d.release(Some(next), 0).task_cycle, 9);
    }

    #[test]
    fn a_state_arriving_late_in_timer_clocking_is_used_on_the_next_release() {
        let mut d = Drive::new(cfg(Clocking::Timer, false), 0);
        d.release(Some(state(0)), 0);
        // Release 1 finds nothing (state 1 is late); release 2 finds state 1: not skipped.
        assert!(!d.release(None, 0).state_fresh);
        let tr = d.release(Some(state(1)), 0);
        assert!(tr.state_fresh);
        assert_eq!(d.t.counts().skipped_states, 0);
        assert_eq!(tr.task_cycle, 2);
    }

    #[test]
    fn an_exact_force_repeat_is_ignored_and_a_wrong_shape_is_refused_mid_run() {
        let mut d = Drive::new(cfg(Clocking::State, true), 0);
        d.release(Some(state(0)), 0);
        d.release(Some(state(1)), 0);
        // The same force reading again (same seq and stamp), alone: neither new nor backwards.
        let f = force(1);
        let tr = d.t.update(
            &Arrivals {
                skipped: 0,
                state: None,
                force: Some(&f),
                timed_out: false,
                now_ns: 3_000_000,
            },
            yz,
        );
        assert!(tr.fault.is_none() && !tr.force_fresh, "{tr:?}");
        // Another stamp with the same seq is a sequence fault.
        let mut g = force(1);
        g.stamp_ns += 1;
        let tr = d.t.update(
            &Arrivals {
                skipped: 0,
                state: None,
                force: Some(&g),
                timed_out: false,
                now_ns: 4_000_000,
            },
            yz,
        );
        assert_eq!(tr.fault, Some(SafeReason::SeqBackwards));
        // A force of 4 components mid-run is refused, as at start.
        let s = state(2);
        let mut bad = force(2);
        bad.components = 4;
        let tr = d.t.update(
            &Arrivals {
                skipped: 0,
                state: Some(&s),
                force: Some(&bad),
                timed_out: false,
                now_ns: 5_000_000,
            },
            yz,
        );
        assert_eq!(tr.fault, Some(SafeReason::WrongShape));
    }

    #[test]
    fn a_bad_value_is_a_fault_but_keeps_the_last_good_state() {
        let mut d = Drive::new(cfg(Clocking::State, true), 0);
        d.release(Some(state(0)), 0);
        let mut bad = state(1);
        bad.q_rad[0] = f64::NAN;
        let tr = d.release(Some(bad), 0);
        assert_eq!(tr.fault, Some(SafeReason::NonFiniteState));
        assert_eq!(d.t.good_state().seq, 0);
        assert_eq!(
            d.t.newest_state().seq,
            1,
            "the torque answers the newest state"
        );
    }
}
