//! `tdyn`: the command a control engineer reaches for. Thin: parse arguments, call the
//! subcommand, map the error to an exit code (2 for bad input; `tdyn analyze` exits 3 for an
//! unstable configuration).
//!
//! - `tdyn run`: controller and simulated plant side by side on a scenario ([`run`]).
//! - `tdyn analyze` / `tdyn design`: stability analysis and pole placement of `H(s)`.
//! - `tdyn bench`: loop latency next to cyclictest, and the transport alone (`tdyn-bench`).
//! - `tdyn status`: the latest controller and plant status of a running robot.
//! - `tdyn record` / `tdyn convert`: a running robot, or a controller record, to MCAP; the
//!   Foxglove live view (`tdyn-recorder`).
//!
//! Exit codes: 0 done; 1 a failure of tdyn itself or of something it runs; 2 bad input (a
//! flag, a scenario, an output folder); `tdyn run` passes the controller's 3 (no plant),
//! 4 (bus or peer error) and 5 (the run ended in safe mode) through, and exits 6 for a run out
//! of its `[task.spec]`; 130 stopped by ctrl-c before there was a result.

mod analyze;
mod arm_report;
mod console;
mod convert;
mod design;
mod figures;
mod plots;
mod record;
mod report;
mod run;
mod scenario;
mod status;
mod sweep;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub use tdyn_launch::BadInput;
use tdyn_launch::{INTERRUPTED_EXIT_CODE, Interrupted};

/// tdyn: position/force control of robot arms with high-order target dynamics, over
/// iceoryx2. Run the paper's scenario, design and check compensators, benchmark the loop.
#[derive(Debug, Parser)]
#[command(name = "tdyn", version)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

// Each command's first line is its one-line summary in `tdyn --help`; the paragraphs after
// the blank line are shown by `tdyn CMD --help` only.
#[derive(Debug, Subcommand)]
enum Cmd {
    /// Run controller and simulated plant on a scenario; print the result, write the files.
    ///
    /// Starts plant-sim and controller as two processes on a scenario, shows progress (on a
    /// terminal), then prints the result table and writes run.csv, summary.json, force.png,
    /// trajectory.png (an arm's run also orientation.png, null_space.png).
    /// Exit codes: 0 done, 2 bad input, 3 no plant, 4 bus or peer error, 5 the run ended in
    /// safe mode, 6 out of the scenario's [task.spec], 1 anything else.
    Run(run::RunArgs),
    /// Check the stability of a controller config against an environment.
    ///
    /// Analyses every axis (paper Secs. 3-4): free and contact roots, the sampled loop as it
    /// runs (effective mass, the timing's delay), tracking mode, sensitivities, the stiffest
    /// stable environment; --json for one JSON object, --plots DIR for Bode and step PNGs.
    /// Exits 3 when a loop is unstable.
    Analyze(analyze::AnalyzeArgs),
    /// Design a compensator H(s) by pole placement.
    ///
    /// Pole placement (paper Sec. 4, Eq. 16) for given gains, environment, tracking mode,
    /// orders and contact roots; prints the check and the [controller.axes.<name>] TOML
    /// snippet (--json for machines).
    Design(design::DesignArgs),
    /// Measure loop latency and jitter next to cyclictest, and the transport alone.
    ///
    /// The real 1 kHz loop next to cyclictest (alternating in slices), the transport alone
    /// (iceoryx2 vs Unix socket vs UDP), machine facts; optionally under stress-ng load.
    Bench(tdyn_bench::BenchArgs),
    /// Internal: the echo side of `tdyn bench`'s transport round trips.
    #[command(name = tdyn_bench::ECHO_SUBCOMMAND, hide = true)]
    BenchEcho(tdyn_bench::EchoArgs),
    /// Print the latest controller and plant status of a running robot.
    ///
    /// --watch follows it (a terminal view).
    Status(status::StatusArgs),
    /// Record a running robot to MCAP and/or serve it live to Foxglove.
    ///
    /// Records every topic of a running robot to MCAP (Foxglove, PlotJuggler) and/or serves
    /// it live over the Foxglove WebSocket protocol (--live ADDR:PORT), until ctrl-c or
    /// --duration; then prints the messages and gaps per topic. A separate normal-priority
    /// process: the robot's loops are untouched. A prefix on which nothing is published
    /// within --wait-for-robot is an error naming the prefixes in use.
    Record(record::RecordArgs),
    /// Convert a controller record to MCAP.
    ///
    /// The record of `controller --record`, or record.bin of `tdyn run`.
    Convert(convert::ConvertArgs),
    /// Internal: the physics figures of a controller record as JSON (runs of other plants).
    #[command(name = "record-figures", hide = true)]
    RecordFigures(figures::FiguresArgs),
    /// Sweep scenario keys in lockstep on all cores; tabulate and plot each point.
    ///
    /// --set KEY=a,b,c | a..b:n | a..b:n:log, a grid or --sample N. Per point the run's
    /// figures, a verdict and the analysis's prediction; writes sweep.csv, sweep.json and
    /// plots. Exit 130 after ctrl-c (the finished points are written).
    /// Beyond one machine: --shard I/N, then `tdyn sweep merge DIR` (`tdyn sweep status DIR`
    /// while the shards run; docs/slurm.md).
    Sweep(sweep::SweepArgs),
}

/// The exit code of an error: bad input 2, a failed run its own code, ctrl-c 130, else 1.
fn exit_code(e: &anyhow::Error) -> u8 {
    if e.downcast_ref::<BadInput>().is_some() {
        2
    } else if let Some(f) = e.downcast_ref::<run::RunFailed>() {
        f.code
    } else if e.downcast_ref::<Interrupted>().is_some() {
        INTERRUPTED_EXIT_CODE
    } else {
        1
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Log lines go above a progress line; --quiet leaves warnings and errors only.
    let quiet = match &cli.command {
        Cmd::Run(a) => a.quiet,
        Cmd::Record(a) => a.quiet,
        Cmd::Sweep(a) => a.quiet,
        _ => false,
    };
    console::init_logging(quiet);
    // Only the commands that poll the ctrl-c flag install its handler; the others keep the
    // default SIGINT action and end at once.
    let stop = match &cli.command {
        Cmd::Run(_) | Cmd::Bench(_) | Cmd::Status(_) | Cmd::Record(_) | Cmd::Sweep(_) => {
            match tdyn_rt::process::stop_flag() {
                Ok(s) => s,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(1);
                }
            }
        }
        _ => Default::default(),
    };
    let result = match cli.command {
        Cmd::Run(args) => run::run(&args, stop).map(|outcome| {
            println!("{}", report::table(&outcome.summary));
            let d = outcome.out_dir.display();
            let files: Vec<String> = outcome.files.iter().map(|f| format!("{d}/{f}")).collect();
            println!("  files: {}", files.join(", "));
            if let Some(m) = &outcome.mcap {
                println!(
                    "  recording: {d}/run.mcap ({d}/run-layout.json: its Foxglove layout), {} messages on {} channels, {} lost{}",
                    m.messages,
                    m.channels.len(),
                    m.gaps,
                    if m.gaps == 0 {
                        ""
                    } else {
                        " (the recorder fell behind and its buffers overflowed)"
                    }
                );
            }
            let (lines, code) = run::ending(&outcome);
            for l in lines {
                println!("{l}");
            }
            code
        }),
        Cmd::Analyze(args) => analyze::run(&args, &stop).map(|out| {
            print!("{}", out.text);
            if out.stable {
                0
            } else {
                analyze::EXIT_UNSTABLE
            }
        }),
        Cmd::Design(args) => design::run(&args, &stop).map(|text| {
            print!("{text}");
            0
        }),
        Cmd::Bench(args) => tdyn_bench::run(&args, stop).map(|()| 0),
        Cmd::BenchEcho(args) => tdyn_bench::echo_main(args).map(|()| 0),
        Cmd::Status(args) => status::run(&args, &stop).map(|()| 0),
        Cmd::Record(args) => record::run(&args, &stop).map(|()| 0),
        Cmd::Convert(args) => convert::run(&args).map(|line| {
            println!("{line}");
            0
        }),
        Cmd::Sweep(args) => sweep::run(&args, stop).map(|out| {
            print!("{}", out.text);
            out.code
        }),
        Cmd::RecordFigures(args) => figures::run(&args).map(|json| {
            println!("{json}");
            0
        }),
    };
    match result {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(exit_code(&e))
        }
    }
}
