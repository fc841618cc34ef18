//! Events of the plant's loop leave it through a lock-free ring; a normal-priority thread,
//! started before the real-time setup, turns them into log lines.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use tdyn_rt::{Event, EventRing};
use tracing::{debug, info, warn};

use super::keeper::KeeperEvents;

const BOUND: u8 = 1;
const HOLD: u8 = 2;
const SAFE: u8 = 3;
const RESUMED: u8 = 4;
const STOPPED: u8 = 5;
const REJECTED: u8 = 6;
const FOREIGN: u8 = 7;
const BUS_ERROR: u8 = 8;

/// The ring the loop pushes into.
pub type Ring = EventRing<64>;

/// Pushes what the keeper reported this cycle (the logger keeps a flood of refusals to one
/// line a second).
pub fn push_keeper(ring: &Ring, ev: &KeeperEvents, cycle: u64) {
    let push = |kind| {
        let _ = ring.push(Event {
            kind,
            code: 0,
            cycle,
        });
    };
    if ev.bound.is_some() {
        push(BOUND);
    }
    if ev.holding {
        push(HOLD);
    }
    if ev.safe {
        push(SAFE);
    }
    if ev.resumed {
        push(RESUMED);
    }
    if ev.stopped {
        push(STOPPED);
    }
    if ev.rejected {
        push(REJECTED);
    }
    if ev.foreign {
        push(FOREIGN);
    }
}

/// Pushes the first bus failure (later ones are only counted).
pub fn push_bus_error(ring: &Ring, cycle: u64) {
    let _ = ring.push(Event {
        kind: BUS_ERROR,
        code: 0,
        cycle,
    });
}

/// The logger thread.
#[derive(Debug)]
pub struct EventLogger {
    ring: Arc<Ring>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl EventLogger {
    /// Starts the thread (before the real-time setup). `hold` is the hold window for messages.
    pub fn start(hold: u64) -> EventLogger {
        let ring = Arc::new(Ring::new());
        let stop = Arc::new(AtomicBool::new(false));
        let (r, s) = (ring.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("tdyn-plant-log".into())
            .spawn(move || log_until(&r, &s, hold))
            .ok();
        EventLogger { ring, stop, thread }
    }

    /// The ring.
    pub fn ring(&self) -> &Ring {
        &self.ring
    }

    /// Logs what is left and stops the thread.
    pub fn finish(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn log_until(ring: &Ring, stop: &AtomicBool, hold: u64) {
    let mut last = (0u8, u64::MAX);
    // Against a free-running controller clock whose torques land near the plant's tick, a
    // missed torque (held one cycle, then fresh again) comes every few cycles: one hold and
    // its resumption per second are logged, the rest counted into the next logged one
    // (plant_status counts every missed torque).
    let mut last_hold = u64::MAX;
    let mut quiet_holds = 0u64;
    let mut hold_quiet = false;
    let mut holds_total = 0u64;
    loop {
        let done = stop.load(Ordering::Relaxed);
        while let Some(e) = ring.pop() {
            // Refusals come in floods: one line per kind and second of them.
            let mut quiet = matches!(e.kind, REJECTED | FOREIGN)
                && last.0 == e.kind
                && e.cycle.saturating_sub(last.1) < 1000;
            if e.kind == HOLD {
                holds_total += 1;
                hold_quiet = last_hold != u64::MAX && e.cycle.saturating_sub(last_hold) < 1000;
                quiet = hold_quiet;
                if hold_quiet {
                    quiet_holds += 1;
                } else {
                    last_hold = e.cycle;
                    if quiet_holds > 0 {
                        debug!(
                            "cycle {}: {quiet_holds} more short hold(s) (a torque missed, then fresh again) since the last one logged",
                            e.cycle
                        );
                        quiet_holds = 0;
                    }
                }
            } else if e.kind == RESUMED {
                quiet = hold_quiet;
            } else {
                hold_quiet = false;
            }
            if !quiet {
                log_one(&e, hold, last.0 == SAFE);
                last = (e.kind, e.cycle);
            }
        }
        if done {
            if holds_total > 0 {
                info!(
                    "{holds_total} short hold(s) in all: a torque missed, the last one held, then fresh again (plant_status missed_torques counts each cycle)"
                );
            }
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn log_one(e: &Event, hold: u64, after_safe: bool) {
    let c = e.cycle;
    match e.kind {
        BOUND => info!(
            "cycle {c}: a controller commands the arm (its torques are applied, others refused)"
        ),
        // Routine (a torque late by a cycle, then fresh again): counted, logged at debug; one
        // that lasts ends in SAFE, which warns.
        HOLD => debug!("cycle {c}: no fresh torque: holding the last one for up to {hold} cycles"),
        SAFE => warn!(
            "cycle {c}: no torque for {hold} cycles: safe torque (zero plus damping); another controller may now take over"
        ),
        RESUMED if after_safe => info!("cycle {c}: fresh torques again: applying them"),
        RESUMED => debug!("cycle {c}: fresh torques again: applying them"),
        STOPPED => info!("cycle {c}: the controller stopped and released the arm: safe torque"),
        REJECTED => warn!(
            "cycle {c}: rejected an invalid torque (non-finite, wrong dof or protocol version)"
        ),
        FOREIGN => warn!(
            "cycle {c}: rejected torques of another controller instance than the one commanding the arm (counted in plant_status foreign_torques)"
        ),
        BUS_ERROR => warn!(
            "cycle {c}: a publish or wait on the bus failed (counted in plant_status bus_errors)"
        ),
        _ => {}
    }
}
