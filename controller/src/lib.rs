//! The tdyn controller.
//!
//! Pure core (no clocks, IPC, threads or files; never allocates in a cycle):
//! - [`law`]: computed torque with high-order target dynamics (SPEC section 1).
//! - [`task`]: setpoint trajectories from the scenario's segments, and the resume blend.
//! - [`safety`]: input validation and the run/safe mode supervisor.
//! - [`conditioning`]: torque NaN check, saturation and rate limit.
//!
//! Around it:
//! - [`config`]: the scenario file's controller tables, parsed and validated once.
//! - [`record`]: the per-cycle run record (preallocated, written at exit).
//! - [`shell`]: the hard-periodic loop over iceoryx2 (`tick = "timer"` or `"state"`).
#![warn(missing_docs)]

pub mod conditioning;
pub mod config;
pub mod law;
pub mod record;
pub mod safety;
pub mod shell;
pub mod task;

pub use config::{ConfigError, Tick, Validated};
pub use record::{LoopSummary, RecordRow, RunRecord};
pub use shell::{RunError, RunOptions, run};
