//! `tdyn`: the command a control engineer reaches for. Thin: parse arguments, call the
//! subcommand, map the error to an exit code (2 for bad input, 1 otherwise).
//!
//! - `tdyn run`: controller and simulated plant side by side on a scenario ([`run`]).

mod plots;
mod report;
mod run;
mod scenario;

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use clap::{Parser, Subcommand};

/// tdyn: position/force control of robot arms with high-order target dynamics, over
/// iceoryx2. Run the paper's scenario, design and check compensators, benchmark the loop.
#[derive(Debug, Parser)]
#[command(name = "tdyn", version)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Start plant-sim and controller as two processes on a scenario, show progress, then
    /// print the result table and write run.csv, summary.json, force.png, trajectory.png.
    Run(run::RunArgs),
}

/// Input the user must fix (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_target(false)
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    if let Err(e) = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed)) {
        eprintln!("error: cannot install the ctrl-c handler: {e}");
        return ExitCode::from(1);
    }
    let result = match cli.command {
        Cmd::Run(args) => run::run(&args, stop).map(|outcome| {
            println!("{}", report::table(&outcome.summary));
            println!(
                "  files: {d}/run.csv, {d}/summary.json, {d}/force.png, {d}/trajectory.png",
                d = outcome.out_dir.display()
            );
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<BadInput>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
