//! Tools of the real-time shells (controller loop, bridge runner):
//!
//! - [`clock`]: CLOCK_MONOTONIC time and a periodic release on absolute deadlines
//!   (`clock_nanosleep(TIMER_ABSTIME)`: `next += period`, never `sleep(period)`).
//! - [`wait`]: how a loop waits for its release: sleep, sleep then spin, or spin.
//! - [`lock`]: the phase lock of a periodic clock to stamped arrivals (`tick = "locked"`).
//! - [`setup`]: mlockall, SCHED_FIFO, CPU affinity and a prefaulted stack, each of which
//!   degrades to a warning where the process lacks the rights.
//! - [`stats`]: preallocated latency histograms that record without allocating and
//!   summarize into [`stats::Percentiles`].
//! - [`limits`]: torque saturation and rate limit (controller conditioning, plant defence).
//! - [`events`]: a lock-free ring of small events, drained by a low-priority logger thread.
//! - [`process`]: logging and the ctrl-c stop flag every tdyn process sets up first.
#![warn(missing_docs)]

pub mod clock;
pub mod events;
pub mod limits;
pub mod lock;
pub mod process;
pub mod setup;
pub mod stats;
pub mod wait;

pub use clock::{Periodic, Release, monotonic_ns};
pub use events::{Event, EventRing};
pub use limits::{Limited, limit_torque};
pub use lock::{LockConfig, LockReport, LockSettings, LockState, PhaseLock, WakeLead};
pub use setup::{RtReport, RtSettings};
pub use stats::{LatencyHistogram, Percentiles};
pub use wait::{Wait, WaitMode};
