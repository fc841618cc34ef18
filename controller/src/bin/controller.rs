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
/// Exit codes: 0 done (or stopped by ctrl-c), 2 bad configuration (or a plant whose start
/// the configuration refuses), 3 no plant, 4 bus or peer error (another controller runs on
/// the prefix, the plant was lost or obeys another controller), 5 the task did not complete
/// in run mode (it ended in safe mode, or spent more than controller.watchdog.max_safe_share
/// of its cycles there).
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
    /// Override controller.tick: "timer" (own clock), "state" (each joint_state releases a
    /// cycle) or "locked" (own clock, phase-locked to the joint states).
    #[arg(long)]
    tick: Option<Tick>,
    /// Override controller.wait: "sleep", "hybrid" (sleep, then spin controller.spin_us before
    /// each release) or "spin" (isolated cores only).
    #[arg(long)]
    wait: Option<tdyn_rt::WaitMode>,
    /// Ask for no real-time treatment (normal scheduler, no locked memory), whatever
    /// [controller.rt] says: for shared machines.
    #[arg(long)]
    no_rt: bool,
    /// Stream the per-cycle run record (bincode) to this file.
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
        if let Some(w) = args.wait {
            parsed.controller.wait = w;
        }
        if args.no_rt {
            parsed.controller.rt = parsed.controller.rt.off();
        }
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
        Ok(outcome) if outcome.stopped || outcome.summary.completed_in_run => ExitCode::SUCCESS,
        Ok(outcome) => {
            tracing::error!(
                "the task did not complete in run mode: {} safe-mode entries, {} of {} cycles in safe mode (controller.watchdog.max_safe_share allows a share of {}); see the log above for the reasons",
                outcome.summary.safe_entries,
                outcome.summary.safe_cycles,
                outcome.summary.cycles,
                cfg.shell.max_safe_share
            );
            ExitCode::from(5)
        }
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::from(match e {
                RunError::StartRefused { .. } => 2,
                RunError::NoPlant { .. } | RunError::NoForce { .. } => 3,
                RunError::Claimed(_)
                | RunError::PeerMismatch { .. }
                | RunError::PlantLost { .. }
                | RunError::BoundElsewhere { .. }
                | RunError::Bus(_) => 4,
                RunError::Record(_) => 2,
            })
        }
    }
}
