//! What releases a control cycle: the controller's own absolute-deadline clock
//! (`tick = "timer"`), the same clock phase-locked to the plant's states (`tick = "locked"`),
//! or each new joint state (`tick = "state"`, always so against a lockstep plant). One
//! `next()` for all, which also hands over the newest state.
//!
//! How the wait is spent (`wait`): sleeping (`sleep`), sleeping to a little before the
//! release and spinning the rest (`hybrid`), or spinning (`spin`, isolated cores only), on
//! the clock for the timer ticks and on the subscriber for the state tick. A lockstep plant's
//! states are polled briefly, then waited for, whatever `wait` says.
//!
//! The locked tick ([`tdyn_rt::lock`] has the law): at each release of its clock it takes the
//! newest state, and measures the phase from the state's stamp; the lock then moves the next
//! release by at most its step bound, so that releases come `margin` after the states. Once
//! locked, the wait ends a learned lead before the lock's release ([`tdyn_rt::WakeLead`]:
//! the measured lateness of this loop's wake-ups against the measured arrival of the
//! states), so that the loop is usually awake before the state comes; a state not there yet
//! is then waited for (its event for `sleep`, a poll of the subscriber for `hybrid` and
//! `spin`) up to `grace` past the lock's release, and the cycle starts when it comes (its
//! scheduled and actual release both move by the wait, so that wake-up latency stays the
//! clock's own lateness and compute stays the work), or, when it does not come, with the
//! state before.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tdyn_rt::{
    LockConfig, LockReport, Periodic, PhaseLock, Wait, WaitMode, WakeLead, monotonic_ns,
};

use super::ports::Ports;
use crate::core::types::StateSample;

/// With a lockstep plant, how long to poll for the next state before blocking on its event
/// [ns]: the next state usually follows within microseconds (one RK4 period of the plant), so
/// polling saves two event wake-ups a cycle.
pub const LOCKSTEP_SPIN_NS: u64 = 50_000;

/// A first state stamped further than this from the controller's clock [ns] is on another
/// time base: the locked tick cannot measure the phase from it.
pub const STAMP_PLAUSIBLE_NS: u64 = 1_000_000_000;

/// One release.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Released {
    /// When the cycle was scheduled to start [ns] (`locked`: moved later by the time waited
    /// for a late state).
    pub scheduled_ns: u64,
    /// When it started.
    pub actual_ns: u64,
    /// Its deadline.
    pub deadline_ns: u64,
    /// Releases of the own clock skipped before it.
    pub skipped: u64,
    /// The newest state received for it, if any.
    pub state: Option<StateSample>,
    /// A lockstep plant sent nothing within the lockstep timeout.
    pub timed_out: bool,
}

/// The source of releases.
// One value per controller, built once and never moved in the loop: boxing the larger
// variant would only add an indirection to every release.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum ReleaseSource {
    /// The controller's own clock.
    Timer {
        /// The absolute-deadline clock.
        clock: Periodic,
        /// How to wait for it.
        wait: Wait,
    },
    /// The controller's own clock, phase-locked to the plant's states.
    Locked {
        /// The absolute-deadline clock (its next release moved by the lock).
        clock: Periodic,
        /// How to wait for it (and for a late state).
        wait: Wait,
        /// The phase lock.
        lock: PhaseLock,
        /// How long before the lock's release the wait ends (learned).
        lead: WakeLead,
        /// The last state taken (seq, stamp): a repeat of it is no new state.
        last: Option<(u64, u64)>,
    },
    /// Each new joint state.
    State {
        /// The plant runs in lockstep.
        lockstep: bool,
        /// How long to wait for a state before releasing without one [ns].
        timeout_ns: u64,
        /// Period [ns] (the deadline is one period after the release).
        period_ns: u64,
        /// How to wait (real-time plants only).
        wait: Wait,
        /// When the next state is expected (`hybrid` stops sleeping a little before) [ns].
        expected_ns: u64,
        /// A state to release the next cycle with (the first one, found while connecting).
        pending: Option<StateSample>,
        /// The last state released (a repeat of it does not release a cycle).
        last: Option<(u64, u64)>,
    },
}

impl ReleaseSource {
    /// The timer source, first release one period from now.
    pub fn timer(period_ns: u64, wait: Wait) -> ReleaseSource {
        ReleaseSource::Timer {
            clock: Periodic::new(period_ns),
            wait,
        }
    }

    /// The phase-locked timer, first release at the phase of `first` (the state found while
    /// connecting): `margin` after a multiple of the period from its stamp, at least one
    /// period from `now_ns`.
    pub fn locked(cfg: LockConfig, wait: Wait, first: &StateSample, now_ns: u64) -> Self {
        let lock = PhaseLock::new(cfg);
        let first_ns = if stamp_on_our_clock(first, now_ns) {
            lock.first_release_ns(first.stamp_ns, now_ns + cfg.period_ns)
        } else {
            now_ns + cfg.period_ns
        };
        ReleaseSource::Locked {
            clock: Periodic::starting_at(first_ns, cfg.period_ns),
            wait,
            lock,
            lead: WakeLead::new(cfg.period_ns / 4),
            last: Some((first.seq, first.stamp_ns)),
        }
    }

    /// The state source, whose first release is `first` (found while connecting).
    pub fn state(
        lockstep: bool,
        timeout_ns: u64,
        period_ns: u64,
        wait: Wait,
        first: StateSample,
    ) -> Self {
        ReleaseSource::State {
            lockstep,
            timeout_ns,
            period_ns,
            wait,
            expected_ns: 0,
            pending: Some(first),
            last: None,
        }
    }

    /// The lock's last phase error [ns] (0 for the other ticks), for controller_status.
    pub fn phase_offset_ns(&self) -> i64 {
        match self {
            ReleaseSource::Locked { lock, .. } => lock.last_error_ns(),
            _ => 0,
        }
    }

    /// What the lock did, for the run's summary (`None` for the other ticks). Outside the
    /// loop only (copies a small struct).
    pub fn lock_report(&self) -> Option<LockReport> {
        match self {
            ReleaseSource::Locked { lock, lead, .. } => Some(LockReport {
                lead_ns: lead.lead_ns(),
                ..lock.report()
            }),
            _ => None,
        }
    }

    /// Waits for the next release. `None` when `stop` was set while waiting.
    pub fn next(&mut self, ports: &mut Ports, stop: &AtomicBool) -> Option<Released> {
        match self {
            ReleaseSource::Timer { clock, wait } => {
                let r = loop {
                    if let Some(r) = clock.wait_with(wait) {
                        break r;
                    }
                    if stop.load(Ordering::Relaxed) {
                        return None;
                    }
                };
                Some(Released {
                    scheduled_ns: r.scheduled_ns,
                    actual_ns: r.actual_ns,
                    deadline_ns: r.deadline_ns,
                    skipped: r.skipped,
                    state: ports.take_state(),
                    timed_out: false,
                })
            }
            ReleaseSource::Locked {
                clock,
                wait,
                lock,
                lead,
                last,
            } => {
                if wait.mode != WaitMode::Sleep {
                    // As for the state tick: polling never consumes the state's events.
                    ports.wait_state(Duration::ZERO);
                }
                let waits = lock.waits_for_late_states();
                let ahead_ns = if waits { lead.lead_ns() } else { 0 };
                let r = loop {
                    if let Some(r) = clock.wait_ahead_with(wait, ahead_ns) {
                        break r;
                    }
                    if stop.load(Ordering::Relaxed) {
                        return None;
                    }
                };
                // The lock's own release; the wait ended `ahead_ns` before it.
                let release_ns = r.scheduled_ns + ahead_ns;
                let cfg = *lock.config();
                // A state stamped half a period or more before this release's expected one
                // belongs to the period before (it came too late for its own release): this
                // period's is still to come, so it is waited for as if none had been there,
                // and the older one used only if it does not come.
                let expected_stamp_ns = release_ns.saturating_sub(cfg.margin_ns);
                let this_period =
                    |s: &StateSample| s.stamp_ns + cfg.period_ns / 2 >= expected_stamp_ns;
                let mut state = take_new(ports, last);
                let mut moved_ns = 0;
                if waits && !state.as_ref().is_some_and(this_period) {
                    let older = state;
                    let seen = older.map(|s| (s.seq, s.stamp_ns)).or(*last);
                    let until_ns = release_ns + cfg.grace_ns;
                    let newer = wait_for_new(ports, &seen, until_ns, wait.mode, stop);
                    let found_ns = monotonic_ns();
                    // Late: not there by the lock's release (waiting before it is the plan).
                    if newer.is_none() || found_ns > release_ns {
                        lock.note_late(found_ns.saturating_sub(release_ns), newer.is_some());
                    }
                    if newer.is_some() {
                        moved_ns = found_ns.saturating_sub(r.actual_ns);
                        lock.note_released_by_state();
                    }
                    state = newer.or(older);
                }
                if let Some(s) = &state {
                    *last = Some((s.seq, s.stamp_ns));
                    // When the wake came against this state (a stamp from long ago, e.g. a
                    // state left over from a missed period, says nothing about it).
                    let woke_after = r.actual_ns as i64 - s.stamp_ns as i64;
                    if this_period(s) && woke_after.unsigned_abs() < cfg.period_ns / 2 {
                        lead.observe(woke_after, ahead_ns);
                    }
                }
                let step = lock.update(release_ns, state.as_ref().map(|s| s.stamp_ns));
                clock.shift_next(step);
                Some(Released {
                    scheduled_ns: r.scheduled_ns + moved_ns,
                    actual_ns: r.actual_ns + moved_ns,
                    deadline_ns: clock.next_ns(),
                    skipped: r.skipped,
                    state,
                    timed_out: false,
                })
            }
            ReleaseSource::State {
                lockstep,
                timeout_ns,
                period_ns,
                wait,
                expected_ns,
                pending,
                last,
            } => {
                if !*lockstep && wait.mode != WaitMode::Sleep {
                    // A polling wait never consumes the state's events: drop them now, after
                    // the cycle before (off the latency path), so that they never pile up.
                    ports.wait_state(Duration::ZERO);
                }
                let t0 = monotonic_ns();
                let mut got = pending.take();
                while got.is_none() {
                    got = take_new(ports, last);
                    if got.is_some() {
                        break;
                    }
                    let now = monotonic_ns();
                    let waited = now - t0;
                    if stop.load(Ordering::Relaxed) {
                        return None;
                    }
                    if waited >= *timeout_ns {
                        break;
                    }
                    let spin_from = wait.sleep_end_ns(*expected_ns);
                    let spin = if *lockstep {
                        waited < LOCKSTEP_SPIN_NS
                    } else {
                        now >= spin_from && wait.mode != WaitMode::Sleep
                    };
                    if spin {
                        core::hint::spin_loop();
                        continue;
                    }
                    let mut left = (*timeout_ns - waited).min(100_000_000);
                    if !*lockstep && wait.mode == WaitMode::Hybrid {
                        left = left.min(spin_from - now);
                    }
                    ports.wait_state(Duration::from_nanos(left));
                }
                if let Some(s) = &got {
                    *last = Some((s.seq, s.stamp_ns));
                }
                let now = monotonic_ns();
                *expected_ns = now + *period_ns;
                Some(Released {
                    scheduled_ns: now,
                    actual_ns: now,
                    deadline_ns: now + *period_ns,
                    skipped: 0,
                    timed_out: *lockstep && got.is_none(),
                    state: got,
                })
            }
        }
    }
}

/// Whether `first`'s stamp is on this controller's CLOCK_MONOTONIC (the locked tick measures
/// the phase from stamps; a bridge stamping with another clock leaves it free-running).
pub fn stamp_on_our_clock(first: &StateSample, now_ns: u64) -> bool {
    first.stamp_ns.abs_diff(now_ns) < STAMP_PLAUSIBLE_NS
}

/// The newest state since the last call, unless it is the one taken before.
fn take_new(ports: &mut Ports, last: &Option<(u64, u64)>) -> Option<StateSample> {
    ports
        .take_state()
        .filter(|s| *last != Some((s.seq, s.stamp_ns)))
}

/// Waits for a new state until `until_ns`: on its event (`sleep`) or polling (`hybrid`,
/// `spin`). `None` when none came (or `stop` was set).
fn wait_for_new(
    ports: &mut Ports,
    last: &Option<(u64, u64)>,
    until_ns: u64,
    mode: WaitMode,
    stop: &AtomicBool,
) -> Option<StateSample> {
    loop {
        if let Some(s) = take_new(ports, last) {
            return Some(s);
        }
        let now = monotonic_ns();
        if now >= until_ns || stop.load(Ordering::Relaxed) {
            return None;
        }
        match mode {
            WaitMode::Sleep => {
                ports.wait_state(Duration::from_nanos(until_ns - now));
            }
            WaitMode::Hybrid | WaitMode::Spin => core::hint::spin_loop(),
        }
    }
}
