//! `tdyn record-figures` (hidden): the physics figures of `tdyn run` from a controller's
//! record, for a run whose plant was not plant-sim (a bridge in C or Python, MuJoCo): the
//! same code computes both, so they can be put side by side. Prints one JSON object.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use tdyn_controller::{RunRecord, Validated};
use tdyn_plant_sim::config::ValidatedPlant;

use crate::report::RunKind;
use crate::{BadInput, scenario};

/// Arguments of `tdyn record-figures`.
#[derive(Debug, Args)]
pub struct FiguresArgs {
    /// The controller's record (`controller --record FILE`).
    #[arg(long)]
    record: PathBuf,
    /// The scenario the controller ran (its task and the surface the figures refer to).
    /// Default: the built-in paper scenario.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Also write the record as run.csv's columns to this file.
    #[arg(long)]
    csv: Option<PathBuf>,
}

/// Reads the record and prints the figures as JSON.
pub fn run(args: &FiguresArgs) -> Result<String> {
    let (file, text) = scenario::read(args.scenario.as_deref())?;
    let ctrl = Validated::from_text(&file, &text).map_err(|e| BadInput(e.to_string()))?;
    let plant = ValidatedPlant::from_text(&file, &text).map_err(|e| BadInput(e.to_string()))?;
    let record = RunRecord::read(&args.record)
        .with_context(|| format!("--record {}", args.record.display()))?;
    if record.rows.is_empty() {
        return Err(BadInput(format!(
            "--record {}: the record has no cycles (the controller stopped before its first)",
            args.record.display()
        ))
        .into());
    }
    let kind = RunKind::of(&ctrl, &plant);
    if let Some(csv) = &args.csv {
        kind.write_csv(&record, csv)
            .with_context(|| format!("--csv {}", csv.display()))?;
    }
    let (physics, arm) = kind.figures(&record);
    Ok(serde_json::to_string_pretty(&serde_json::json!({
        "physics": physics,
        "arm": arm,
        "rows": record.rows.len(),
        "completed_in_run": record.summary.completed_in_run,
        "safe_entries": record.summary.safe_entries,
    }))?)
}
