//! Who owns the plant's time, and the wait for the torque of the coming period.
//!
//! - `realtime`: the plant's own absolute-deadline clock. After publishing state k it watches
//!   for the torque answering k until just before its next tick (the arrival time is the
//!   end-to-end latency), then sleeps to the tick; the runner then integrates period k with
//!   the newest torque as `[plant] torque_timing` says: from its arrival within the period
//!   (`arrival`, the time this wait reports), from the next tick (`next_tick`), or over the
//!   whole period (`period`, the idealisation).
//! - `lockstep`: after publishing state k it waits for the torque answering k (or the
//!   controller's final command); nothing moves meanwhile. It re-publishes the waiting state
//!   and force now and then, so a controller that starts late still finds them.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tdyn_protocol::{ControllerMode, ForceSensor, JointState, JointTorque};
use tdyn_rt::{Periodic, Release, monotonic_ns};

use super::keeper::TorqueKeeper;
use super::ports::PlantPorts;

/// Lockstep: how long to poll for the answering torque before blocking on its event [ns].
pub const LOCKSTEP_SPIN_NS: u64 = 50_000;

/// A lockstep plant lets go of a bound controller that sent no torque for this wall time
/// (killed, or stalled): the arm goes on its brakes and the next controller may bind.
pub const LOCKSTEP_RELEASE_NS: u64 = 2_000_000_000;

/// Real time: the part of the period left to the absolute-deadline sleep [ns].
const SLEEP_MARGIN_NS: u64 = 50_000;

/// What the wait for a period's torque found.
#[derive(Debug, Clone, Copy)]
pub struct Waited {
    /// The newest command the keeper accepted, if any.
    pub newest: Option<JointTorque>,
    /// Publish of state k to the arrival of the torque answering it [ns], if it came.
    pub end_to_end_ns: Option<u64>,
    /// Publish of state k to the moment the newest accepted command was taken [ns] (real
    /// time; 0 in lockstep, where the answer acts over the whole period).
    pub newest_after_ns: u64,
    /// The tick that started the new period (real time only).
    pub release: Option<Release>,
    /// Stopped while waiting (lockstep: the plant must not advance on a torque nobody sent).
    pub stopped: bool,
}

/// The plant's clock.
#[derive(Debug)]
pub enum PlantClock {
    /// Own periodic clock.
    Realtime {
        /// The absolute-deadline clock.
        clock: Periodic,
    },
    /// Wait for each answer.
    Lockstep {
        /// Re-publish the waiting state this often [ns].
        republish_ns: u64,
    },
}

impl PlantClock {
    /// Waits for the torque of the period after state `k` (published at `publish_ns`).
    /// Every command drained passes the keeper's screen (counted there when refused).
    #[allow(clippy::too_many_arguments)]
    pub fn wait_torque(
        &mut self,
        ports: &mut PlantPorts,
        keeper: &mut TorqueKeeper,
        k: u64,
        publish_ns: u64,
        state: &JointState,
        force: &ForceSensor,
        stop: &AtomicBool,
    ) -> Waited {
        match self {
            PlantClock::Realtime { clock } => {
                let deadline_ns = clock.next_ns();
                let mut answer_ns = None;
                let mut newest = None;
                let mut newest_ns = publish_ns;
                loop {
                    ports.take_each_torque(|t| {
                        if keeper.screen(t) {
                            let now = monotonic_ns();
                            if t.answers_seq == k && answer_ns.is_none() {
                                answer_ns = Some(now);
                            }
                            newest = Some(*t);
                            newest_ns = now;
                        }
                    });
                    let now = monotonic_ns();
                    if answer_ns.is_some()
                        || now + SLEEP_MARGIN_NS >= deadline_ns
                        || stop.load(Ordering::Relaxed)
                    {
                        break;
                    }
                    // A high-resolution wait (ppoll): returns at the answer or just before the
                    // tick, never jiffies late.
                    ports.wait_torque(Duration::from_nanos(deadline_ns - now - SLEEP_MARGIN_NS));
                }
                let release = loop {
                    if let Some(r) = clock.wait() {
                        break Some(r);
                    }
                    if stop.load(Ordering::Relaxed) {
                        break None;
                    }
                };
                // A late answer, or the controller's final command, may come in the margin.
                ports.take_each_torque(|t| {
                    if keeper.screen(t) {
                        newest = Some(*t);
                        newest_ns = monotonic_ns();
                    }
                });
                Waited {
                    newest,
                    end_to_end_ns: answer_ns.map(|a| a - publish_ns),
                    newest_after_ns: newest_ns.saturating_sub(publish_ns),
                    stopped: release.is_none(),
                    release,
                }
            }
            PlantClock::Lockstep { republish_ns } => {
                let mut last_pub = publish_ns;
                loop {
                    let mut answer = None;
                    ports.take_each_torque(|t| {
                        if keeper.screen(t)
                            && (t.answers_seq == k
                                || ControllerMode::from_wire(t.mode) == ControllerMode::Stopped)
                        {
                            answer = Some(*t);
                        }
                    });
                    if answer.is_some() {
                        return Waited {
                            newest: answer,
                            end_to_end_ns: Some(monotonic_ns() - publish_ns),
                            newest_after_ns: 0,
                            release: None,
                            stopped: false,
                        };
                    }
                    if stop.load(Ordering::Relaxed) {
                        return Waited {
                            newest: None,
                            end_to_end_ns: None,
                            newest_after_ns: 0,
                            release: None,
                            stopped: true,
                        };
                    }
                    let now = monotonic_ns();
                    if now - last_pub > *republish_ns {
                        ports.publish_pair(force, state);
                        last_pub = now;
                    }
                    // No period passes while a lockstep plant waits, so the hold window
                    // never runs out: a controller silent for this wall time is let go.
                    if now - publish_ns > LOCKSTEP_RELEASE_NS {
                        keeper.release_silent();
                    }
                    // The answer usually comes within microseconds: poll briefly before
                    // blocking on the event (saves a wake-up a cycle).
                    if now - publish_ns < LOCKSTEP_SPIN_NS {
                        core::hint::spin_loop();
                        continue;
                    }
                    ports.wait_torque(Duration::from_millis(20));
                }
            }
        }
    }
}
