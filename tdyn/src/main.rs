//! `tdyn`: the command a control engineer reaches for. Thin: parse arguments, call the
//! subcommand, map the error to an exit code (2 for bad input, 1 otherwise; `tdyn analyze`
//! exits 3 for an unstable configuration).
//!
//! - `tdyn run`: controller and simulated plant side by side on a scenario ([`run`]).
//! - `tdyn analyze` / `tdyn design`: stability analysis and pole placement of `H(s)`.
//! - `tdyn bench`: loop latency next to cyclictest, and the transport alone ([`bench`]).
//! - `tdyn status`: the latest controller and plant status of a running robot.

mod analyze;
mod bench;
mod bench_loop;
mod design;
mod plots;
mod report;
mod run;
mod scenario;
mod status;

use std::process::ExitCode;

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
    /// Analyse every axis of a controller config against an environment (paper Secs. 3-4):
    /// free and contact roots, the sampled loop as it runs (effective mass, the timing's
    /// delay), tracking mode, sensitivities, the stiffest stable environment; --json for one
    /// JSON object, --plots DIR for Bode and step PNGs. Exits 3 when a loop is unstable.
    Analyze(analyze::AnalyzeArgs),
    /// Design a compensator H(s) by pole placement (paper Sec. 4, Eq. 16) for given gains,
    /// environment, tracking mode, orders and contact roots; prints the check and the
    /// [controller.axes.<name>] TOML snippet (--json for machines).
    Design(design::DesignArgs),
    /// Loop latency and jitter of the real 1 kHz loop next to cyclictest, the transport
    /// alone (iceoryx2 vs Unix socket vs UDP), machine facts; optionally under stress-ng load.
    Bench(bench::BenchArgs),
    /// Internal: the echo side of `tdyn bench`'s transport round trips.
    #[command(name = bench::ECHO_SUBCOMMAND, hide = true)]
    BenchEcho(bench::EchoArgs),
    /// Print the latest controller and plant status of a running robot (--watch to follow).
    Status(status::StatusArgs),
}

/// Input the user must fix (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

fn main() -> ExitCode {
    tdyn_rt::process::init_logging();
    let cli = Cli::parse();
    let stop = match tdyn_rt::process::stop_flag() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    let result = match cli.command {
        Cmd::Run(args) => run::run(&args, stop).map(|outcome| {
            println!("{}", report::table(&outcome.summary));
            println!(
                "  files: {d}/run.csv, {d}/summary.json, {d}/force.png, {d}/trajectory.png",
                d = outcome.out_dir.display()
            );
        }),
        Cmd::Analyze(args) => match analyze::run(&args, &stop) {
            Ok(out) => {
                print!("{}", out.text);
                if !out.stable {
                    return ExitCode::from(analyze::EXIT_UNSTABLE);
                }
                Ok(())
            }
            Err(e) => Err(e),
        },
        Cmd::Design(args) => design::run(&args, &stop).map(|text| print!("{text}")),
        Cmd::Bench(args) => {
            let stop = stop.clone();
            bench::run(&args, &mut |req: &bench::LoopRequest| {
                bench_loop::run_real_loop(req, stop.clone())
            })
        }
        Cmd::BenchEcho(args) => bench::echo_main(args),
        Cmd::Status(args) => status::run(&args, &stop),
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
