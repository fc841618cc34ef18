//! `controller`: the tdyn controller process. Parses arguments, loads the scenario, calls
//! `tdyn_controller::run`, maps the outcome to an exit code.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use tdyn_controller::config::{parse_toml, read_scenario_text};
use tdyn_controller::{RunError, RunOptions, Tick, Validated};
use tdyn_protocol::BusConfig;

/// The tdyn controller: high-order target dynamics with computed torque, in a hard-periodic
/// loop over iceoryx2. Reads joint_state and force_sensor, publishes joint_torque and
/// controller_status under the prefix.
///
/// Exit codes: 0 done, 2 bad configuration, 3 no plant, 4 bus or peer error.
#[derive(Debug, Parser)]
#[command(name = "controller", version)]
struct Args {
    /// Scenario file (TOML; the [scenario], [controller] and [task] tables are used).
    /// Default: the paper scenario built into the binary.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Service prefix of the robot (default: $TDYN_PREFIX or "tdyn").
    #[arg(long)]
    prefix: Option<String>,
    /// Override controller.tick: "timer" (own clock) or "state" (each joint_state releases a cycle).
    #[arg(long, value_enum)]
    tick: Option<Tick>,
    /// Write the per-cycle run record (bincode) here at exit.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Keep running after the task ends, until stopped (deployment).
    #[arg(long)]
    forever: bool,
    /// Check the configuration and exit.
    #[arg(long)]
    check: bool,
    /// Run even if the start-up stability check fails (studies only; never on real drives).
    #[arg(long)]
    allow_unstable: bool,
}

fn main() -> ExitCode {
    tdyn_rt::process::init_logging();
    let args = Args::parse();
    let cfg = match read_scenario_text(args.scenario.as_deref()).and_then(|(file, text)| {
        let mut parsed: tdyn_controller::config::ControllerFile = parse_toml(&file, &text)?;
        parsed.controller.allow_unstable |= args.allow_unstable;
        Validated::new(&file, parsed)
    }) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::from(2);
        }
    };
    if args.check {
        println!("{}: configuration is valid", cfg.file);
        return ExitCode::SUCCESS;
    }
    let bus = match BusConfig::from_flag_or_env(args.prefix.as_deref()) {
        Ok(b) => b,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::from(2);
        }
    };
    let stop = match tdyn_rt::process::stop_flag() {
        Ok(s) => s,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::from(1);
        }
    };
    let opts = RunOptions {
        bus,
        record: args.record,
        tick: args.tick,
        stop,
        run_forever: args.forever,
    };
    match tdyn_controller::run(&cfg, &opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::from(match e {
                RunError::NoPlant { .. } => 3,
                RunError::PeerMismatch { .. } | RunError::Bus(_) => 4,
                RunError::Record(_) => 1,
            })
        }
    }
}
