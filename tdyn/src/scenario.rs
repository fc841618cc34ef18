//! Scenario files: the built-in paper scenario, or a file read with the size cap and the
//! regular-file check of [`tdyn_scenario::file`] (a FIFO or `/dev/zero` is refused at
//! once).

use std::path::Path;

use tdyn_launch::BadInput;
use tdyn_scenario::file::read_scenario_file;

/// Reads `path`, or the built-in paper scenario. Returns (name for messages, text).
pub fn read(path: Option<&Path>) -> Result<(String, String), BadInput> {
    match path {
        None => Ok((
            "<built-in paper scenario>".to_string(),
            tdyn_controller::config::PAPER_SCENARIO.to_string(),
        )),
        Some(p) => read_scenario_file(p)
            .map(|text| (p.display().to_string(), text))
            .map_err(|e| BadInput(format!("--scenario {e}"))),
    }
}
