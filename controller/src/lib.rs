//! The tdyn controller.
//!
//! - [`core`]: the pure core: input tracker, supervisor, task, law (computed torque with
//!   high-order target dynamics, SPEC section 1) and torque conditioning. No clocks, IPC,
//!   threads or files; never allocates in a cycle.
//! - [`config`]: the scenario file's controller tables, parsed and validated once.
//! - [`record`]: the per-cycle run record, streamed through a lock-free ring to a file.
//! - [`shell`]: the hard-periodic loop over iceoryx2 (`tick = "timer"` or `"state"`).
#![warn(missing_docs)]

pub mod config;
pub mod core;
pub mod record;
pub mod shell;

pub use config::{ConfigError, Tick, Validated};
pub use record::{LoopSummary, RecordRow, RunRecord};
pub use shell::{RunError, RunOptions, RunOutcome, run};
