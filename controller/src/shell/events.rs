//! Events of the loop (safe mode entered, resumed, a new plant, ...) leave it through a
//! lock-free ring; a normal-priority thread, started before the real-time setup so that it
//! inherits neither SCHED_FIFO nor the loop's CPU, turns them into log lines.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use tdyn_rt::{Event, EventRing};
use tracing::{info, warn};

use crate::core::RESUME_BLEND_S;
use crate::core::safety::SafeReason;

/// Safe mode entered (code: the reason).
pub const SAFE: u8 = 1;
/// Back in run mode.
pub const RESUMED: u8 = 2;
/// A state's seq ran backwards, or jumped.
pub const SEQ_FAULT: u8 = 3;
/// The Jacobian went near singular (first time).
pub const SINGULAR: u8 = 4;
/// A new plant instance is followed.
pub const NEW_PLANT: u8 = 5;
/// A publish or wait failed (first time; later ones are only counted).
pub const BUS_ERROR: u8 = 6;
/// The plant obeys another controller.
pub const BOUND_ELSEWHERE: u8 = 7;
/// No state for the lost window: the plant is gone.
pub const PLANT_LOST: u8 = 8;

/// The contact supervisor acted (code: [`crate::core::contact::ContactEvent::code`]).
pub const CONTACT: u8 = 9;
/// The force-sensing stage: a tare finished (code 0) or was skipped in contact (code 1).
pub const SENSING: u8 = 10;

/// The ring the loop pushes into.
pub type Ring = EventRing<256>;

/// The logger thread.
#[derive(Debug)]
pub struct EventLogger {
    ring: Arc<Ring>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl EventLogger {
    /// Starts the thread. Call before the real-time setup.
    pub fn start() -> EventLogger {
        let ring = Arc::new(Ring::new());
        let stop = Arc::new(AtomicBool::new(false));
        let (r, s) = (ring.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("tdyn-ctrl-log".into())
            .spawn(move || log_until(&r, &s))
            .ok();
        EventLogger { ring, stop, thread }
    }

    /// The ring to push into.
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

/// Pushes an event (never blocks; a full ring drops and counts it).
pub fn push(ring: &Ring, kind: u8, code: u8, cycle: u64) {
    let _ = ring.push(Event { kind, code, cycle });
}

fn log_until(ring: &Ring, stop: &AtomicBool) {
    loop {
        let done = stop.load(Ordering::Relaxed);
        while let Some(e) = ring.pop() {
            log_one(&e);
        }
        if done {
            if ring.dropped() > 0 {
                warn!(
                    "{} loop events were dropped (event ring full)",
                    ring.dropped()
                );
            }
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn log_one(e: &Event) {
    let c = e.cycle;
    match e.kind {
        SAFE => warn!(
            "cycle {c}: entered safe mode (gravity compensation + damping): {}",
            SafeReason::from_code(u32::from(e.code)).map_or("unknown", SafeReason::describe)
        ),
        RESUMED => info!(
            "cycle {c}: inputs good again, back in run mode (set-point blends in over {RESUME_BLEND_S} s)"
        ),
        SEQ_FAULT => warn!(
            "cycle {c}: joint_state seq {}: a replayed, corrupt or foreign sample",
            if e.code == 0 {
                "ran backwards"
            } else {
                "jumped implausibly far"
            }
        ),
        SINGULAR => warn!("cycle {c}: Jacobian near singular: damped least-squares inverse in use"),
        NEW_PLANT => info!(
            "cycle {c}: a new plant instance took the silent one's place: following it (run again after the recovery window)"
        ),
        BUS_ERROR => warn!(
            "cycle {c}: a publish or wait on the bus failed (counted in controller_status bus_errors); a persistent failure is a fault"
        ),
        BOUND_ELSEWHERE => warn!(
            "cycle {c}: the plant applies another controller's torques, not ours: this controller stops"
        ),
        CONTACT => match e.code {
            0 => info!(
                "cycle {c}: contact detected: the force loop engages, its set-point ramps from the force at contact"
            ),
            1 => warn!(
                "cycle {c}: contact lost while a force was commanded: the force axis is back under position control (counted in controller_status contact_losses); no new approach until the task's force set-point is zero"
            ),
            2 => info!(
                "cycle {c}: force set-point at zero: the force axis is released to position control"
            ),
            _ => warn!(
                "cycle {c}: the guarded approach travelled its max_travel_m without finding the surface: it holds there"
            ),
        },
        SENSING => match e.code {
            0 => info!("cycle {c}: force sensor tared: the new bias is in use"),
            _ => warn!(
                "cycle {c}: tare requested while in contact: skipped (a tare needs free space)"
            ),
        },
        PLANT_LOST => {
            warn!("cycle {c}: no joint_state for the plant-lost window: the plant is gone")
        }
        _ => {}
    }
}
