//! Scenario files: the built-in paper scenario, or a file.

use std::path::Path;

use anyhow::Result;

/// Reads `path`, or the built-in paper scenario. Returns (name for messages, text).
pub fn read(path: Option<&Path>) -> Result<(String, String)> {
    tdyn_controller::config::read_scenario_text(path)
        .map_err(|e| crate::BadInput(e.to_string()).into())
}
