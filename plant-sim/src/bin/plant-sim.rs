//! `plant-sim`: the simulated plant process. Parses arguments, loads the scenario's
//! `[plant]` table, serves the simulator with the bridge runner, maps the outcome to an exit
//! code.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use tdyn_plant_sim::arm_backend::ArmBackend;
use tdyn_plant_sim::bridge::Backend;
use tdyn_plant_sim::bridge::{self, RunnerOptions};
use tdyn_plant_sim::config::{Clock, PAPER_SCENARIO, PlantKind, ValidatedPlant};
use tdyn_plant_sim::physics::{ArmSim, Sim};
use tdyn_plant_sim::sim_backend::SimBackend;
use tdyn_protocol::BusConfig;

/// The tdyn plant simulator: the paper's two-link arm and its stiff environment (or an arm
/// from a URDF file against a stiff table), publishing
/// joint_state and force_sensor and applying joint_torque over iceoryx2. It stands in for a
/// bridge to real drives.
///
/// Exit codes: 0 done, 2 bad configuration, 4 bus error or another plant already serves the
/// prefix.
#[derive(Debug, Parser)]
#[command(name = "plant-sim", version)]
struct Args {
    /// Scenario file (TOML; the [plant] table is used). Default: the built-in paper scenario.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Service prefix of the robot (default: $TDYN_PREFIX or "tdyn").
    #[arg(long)]
    prefix: Option<String>,
    /// Override plant.clock: "realtime" or "lockstep".
    #[arg(long)]
    clock: Option<Clock>,
    /// Stop after this many cycles (default: run until stopped).
    #[arg(long)]
    cycles: Option<u64>,
    /// Write the plant's figures (bincode) here at exit.
    #[arg(long)]
    summary: Option<PathBuf>,
    /// Check the configuration and exit.
    #[arg(long)]
    check: bool,
    /// Ask for no real-time treatment (normal scheduler, no locked memory), whatever
    /// [plant.rt] says: for shared machines.
    #[arg(long)]
    no_rt: bool,
}

fn main() -> ExitCode {
    tdyn_rt::process::init_logging();
    let args = Args::parse();
    let (file, text) = match tdyn_scenario::read_scenario(args.scenario.as_deref(), PAPER_SCENARIO)
    {
        Ok(t) => t,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::from(2);
        }
    };
    let cfg = match ValidatedPlant::from_text(&file, &text) {
        Ok(c) => c,
        Err(e) => {
            tracing::error!("{e}");
            return ExitCode::from(2);
        }
    };
    // Built before anything else runs, so a bad arm or start fails with exit 2.
    let mut backend: Box<dyn Backend> = match &cfg.kind {
        PlantKind::Planar(sim) => match Sim::new(sim) {
            Ok(s) => Box::new(SimBackend::new(s)),
            Err(e) => {
                tracing::error!("{}", e.in_file(&file, "plant"));
                return ExitCode::from(2);
            }
        },
        PlantKind::Urdf { arm, sim } => match ArmSim::new((**arm).clone(), sim) {
            Ok(s) => Box::new(ArmBackend::new(s)),
            Err(e) => {
                tracing::error!("{}", e.in_file(&file, "plant"));
                return ExitCode::from(2);
            }
        },
    };
    if args.check {
        println!("{file}: plant configuration is valid");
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
    let clock = args.clock.unwrap_or(cfg.raw.clock);
    let rt = if args.no_rt {
        cfg.raw.rt.off()
    } else {
        // Real time by default for a real-time clock; a lockstep plant is not timed.
        cfg.raw.rt.resolve(
            tdyn_rt::setup::DEFAULT_PLANT_PRIORITY,
            clock == Clock::Realtime,
        )
    };
    let opts = RunnerOptions {
        bus,
        clock,
        torque_timing: cfg.raw.torque_timing,
        // plant.clock_ppm (a study option) shortens the real-time clock's period.
        period_ns: match clock {
            Clock::Realtime => cfg.clock_period_ns,
            Clock::Lockstep => cfg.period_ns,
        },
        hold_cycles: cfg.raw.bridge.hold_cycles,
        safe_damping: cfg.safe_damping,
        tau_max_nm: cfg.tau_max_nm,
        tau_step_max_nm: cfg.tau_step_max_nm,
        status_every_cycles: cfg.raw.bridge.status_every_cycles,
        max_cycles: args.cycles,
        rt,
        stop,
        republish_ns: 100_000_000,
    };
    match bridge::run(&mut backend, &opts) {
        Ok(summary) => {
            if let Some(path) = &args.summary {
                let bytes =
                    match bincode::serde::encode_to_vec(&summary, bincode::config::standard()) {
                        Ok(b) => b,
                        Err(e) => {
                            tracing::error!("cannot encode the summary: {e}");
                            return ExitCode::from(1);
                        }
                    };
                if let Err(e) = std::fs::write(path, bytes) {
                    tracing::error!("{}: cannot write the summary: {e}", path.display());
                    return ExitCode::from(1);
                }
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::from(4)
        }
    }
}
