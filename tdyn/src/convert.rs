//! `tdyn convert`: a controller's `--record` file (the streamed `RunRecord`) to MCAP, with the
//! channels and schemas of `tdyn record` as far as a record holds the data
//! ([`tdyn_recorder::convert`]).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use tdyn_launch::BadInput;
use tdyn_recorder::RecordError;

/// Arguments of `tdyn convert`.
#[derive(Debug, Args, Clone)]
pub struct ConvertArgs {
    /// The record written by `controller --record FILE` (or record.bin of a `tdyn run`).
    pub record: PathBuf,
    /// MCAP file to write (must not exist).
    #[arg(long)]
    pub out: PathBuf,
    /// Joint names for /joint_states, comma-separated in chain order (default: the
    /// scenario's arm's, else q1, q2, ...).
    #[arg(long, value_delimiter = ',')]
    pub joint_names: Vec<String>,
    /// The run's scenario file (scenario.toml of a `tdyn run`): with it the file has /tf, the
    /// links in 3D (/robot) and the tool's pose and set-point.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
}

/// Runs `tdyn convert`; returns the line to print.
pub fn run(args: &ConvertArgs) -> Result<String> {
    let arm = match &args.scenario {
        Some(path) => {
            let (file, text) = crate::scenario::read(Some(path))?;
            let v = tdyn_controller::Validated::from_text(&file, &text)
                .map_err(|e| BadInput(e.to_string()))?;
            Some(crate::record::arm_model(&v))
        }
        None => None,
    };
    let s = tdyn_recorder::convert::convert(&args.record, &args.out, &args.joint_names, arm)
        .map_err(|e| -> anyhow::Error {
            match e {
                RecordError::Record(_) => BadInput(format!(
                    "{e}: give a record written by `controller --record` of this tdyn version"
                ))
                .into(),
                RecordError::Create { .. } => BadInput(format!("--out: {e}")).into(),
                other => other.into(),
            }
        })?;
    let rows = s.topics.get("controller_trace").map_or(0, |c| c.written);
    Ok(format!(
        "converted {} ({rows} cycles) to {} ({:.1} MB): {} messages on {} channels",
        args.record.display(),
        args.out.display(),
        s.file_bytes as f64 / 1e6,
        s.messages,
        s.channels.len()
    ))
}
