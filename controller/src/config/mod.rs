//! The controller's configuration: the `[scenario]`, `[controller]` and `[task]` tables of a
//! scenario file.
//!
//! - [`schema`]: the tables as serde reads them.
//! - [`validate`]: [`Validated`], what the core and the shell use; every error names the key.
//! - [`stability`]: the start-up stability check of every force axis.

pub mod schema;
pub mod stability;
pub mod validate;

use std::path::Path;

pub use schema::{
    AxisConfig, ControllerConfig, ControllerFile, ExpectedEnvironment, InverseConfig, LimitsConfig,
    SafeConfig, ScenarioMeta, Tick, WatchdogConfig,
};
pub use tdyn_scenario::{ConfigError, parse_toml};
pub use validate::{ArmSpec, PLANAR2_AXES, ShellSettings, Validated};

/// The paper scenario (SPEC section 2), compiled in so the binaries work from any folder.
pub const PAPER_SCENARIO: &str = include_str!("../../../deploy/scenarios/paper.toml");

/// Reads a scenario file's text: `path`, or the built-in paper scenario when `None`. Returns
/// (name for messages, text). Refuses non-regular and oversized files.
pub fn read_scenario_text(path: Option<&Path>) -> Result<(String, String), ConfigError> {
    tdyn_scenario::read_scenario(path, PAPER_SCENARIO)
}
