//! What releases a control cycle: the controller's own absolute-deadline clock
//! (`tick = "timer"`), or each new joint state (`tick = "state"`, always so against a
//! lockstep plant). One `next()` for both, which also hands over the newest state.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tdyn_rt::{Periodic, monotonic_ns};

use super::ports::Ports;
use crate::core::types::StateSample;

/// With a lockstep plant, how long to poll for the next state before blocking on its event
/// [ns]: the next state usually follows within microseconds (one RK4 period of the plant), so
/// polling saves two event wake-ups a cycle.
pub const LOCKSTEP_SPIN_NS: u64 = 50_000;

/// One release.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Released {
    /// When the cycle was scheduled to start [ns].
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
    },
    /// Each new joint state.
    State {
        /// The plant runs in lockstep.
        lockstep: bool,
        /// How long to wait for a state before releasing without one [ns].
        timeout_ns: u64,
        /// Period [ns] (the deadline is one period after the release).
        period_ns: u64,
        /// A state to release the next cycle with (the first one, found while connecting).
        pending: Option<StateSample>,
        /// The last state released (a repeat of it does not release a cycle).
        last: Option<(u64, u64)>,
    },
}

impl ReleaseSource {
    /// The timer source, first release one period from now.
    pub fn timer(period_ns: u64) -> ReleaseSource {
        ReleaseSource::Timer {
            clock: Periodic::new(period_ns),
        }
    }

    /// The state source, whose first release is `first` (found while connecting).
    pub fn state(lockstep: bool, timeout_ns: u64, period_ns: u64, first: StateSample) -> Self {
        ReleaseSource::State {
            lockstep,
            timeout_ns,
            period_ns,
            pending: Some(first),
            last: None,
        }
    }

    /// Waits for the next release. `None` when `stop` was set while waiting.
    pub fn next(&mut self, ports: &mut Ports, stop: &AtomicBool) -> Option<Released> {
        match self {
            ReleaseSource::Timer { clock } => {
                let r = loop {
                    if let Some(r) = clock.wait() {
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
            ReleaseSource::State {
                lockstep,
                timeout_ns,
                period_ns,
                pending,
                last,
            } => {
                let t0 = monotonic_ns();
                let mut got = pending.take();
                while got.is_none() {
                    got = ports
                        .take_state()
                        .filter(|s| *last != Some((s.seq, s.stamp_ns)));
                    if got.is_some() {
                        break;
                    }
                    let waited = monotonic_ns() - t0;
                    if stop.load(Ordering::Relaxed) {
                        return None;
                    }
                    if waited >= *timeout_ns {
                        break;
                    }
                    if *lockstep && waited < LOCKSTEP_SPIN_NS {
                        core::hint::spin_loop();
                        continue;
                    }
                    let left = (*timeout_ns - waited).min(100_000_000);
                    ports.wait_state(Duration::from_nanos(left));
                }
                if let Some(s) = &got {
                    *last = Some((s.seq, s.stamp_ns));
                }
                let now = monotonic_ns();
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
