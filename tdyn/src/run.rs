//! `tdyn run`: the controller and the simulated plant as two OS processes over iceoryx2, a
//! progress line while they run, then the result table and the output files.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use tdyn_controller::{RunRecord, Tick, Validated};
use tdyn_plant_sim::bridge::PlantSummary;
use tdyn_plant_sim::config::{Clock, ValidatedPlant};
use tdyn_protocol::{Bus, BusConfig, ControllerMode, ControllerStatus};

use crate::report::{self, Phases, Summary};
use crate::{plots, scenario};

/// Arguments of `tdyn run`.
#[derive(Debug, Args, Clone)]
pub struct RunArgs {
    /// Scenario file (default: the paper scenario, built in).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Output folder (default: out/<scenario name>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Plant clock: "realtime" (1 kHz wall clock) or "lockstep" (as fast as the loop allows,
    /// deterministic). Default: the scenario's.
    #[arg(long)]
    pub plant_clock: Option<Clock>,
    /// Controller tick: "timer" or "state". Default: the scenario's ("state" in lockstep).
    #[arg(long)]
    pub tick: Option<Tick>,
    /// Service prefix (default: a fresh one per run, so runs never collide).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print no progress line.
    #[arg(long)]
    pub quiet: bool,
    /// iceoryx2 root for both processes (set by `tdyn bench`; default `$TDYN_IOX_ROOT`).
    #[arg(skip)]
    pub iox_root: Option<String>,
}

/// What a finished run produced.
#[derive(Debug)]
pub struct RunOutcome {
    /// Output folder.
    pub out_dir: PathBuf,
    /// The summary written to summary.json.
    pub summary: Summary,
}

/// Finds a sibling executable (`controller`, `plant-sim`) next to this one, or in
/// `$TDYN_BIN_DIR`.
pub fn sibling_binary(name: &str) -> Result<PathBuf> {
    let dir = match std::env::var_os("TDYN_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()?
            .parent()
            .map(Path::to_path_buf)
            .context("no folder for the tdyn executable")?,
    };
    let path = dir.join(name);
    if !path.exists() {
        bail!(
            "{} not found: build all binaries first (cargo build --release) or set TDYN_BIN_DIR to the folder holding controller and plant-sim",
            path.display()
        );
    }
    Ok(path)
}

fn kill_gently(child: &mut Child, name: &str, grace: Duration) {
    if let Ok(Some(_)) = child.try_wait() {
        return;
    }
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let t0 = Instant::now();
    while t0.elapsed() < grace {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::warn!("{name} did not stop within {grace:?} of SIGINT: killing it");
    let _ = child.kill();
    let _ = child.wait();
}

/// Runs a scenario end to end. `stop` is the ctrl-c flag.
pub fn run(args: &RunArgs, stop: Arc<AtomicBool>) -> Result<RunOutcome> {
    let (file, text) = scenario::read(args.scenario.as_deref())?;
    // Validate both sides before starting anything, so a bad file fails here, once.
    let ctrl = Validated::from_text(&file, &text).map_err(|e| crate::BadInput(e.to_string()))?;
    let plant =
        ValidatedPlant::from_text(&file, &text).map_err(|e| crate::BadInput(e.to_string()))?;
    let clock = args.plant_clock.unwrap_or(plant.raw.clock);
    let tick = match (args.tick, clock) {
        (Some(t), _) => t,
        (None, Clock::Lockstep) => Tick::State,
        (None, Clock::Realtime) => ctrl.raw.tick,
    };
    if clock == Clock::Lockstep && tick == Tick::Timer {
        bail!(
            "--tick timer cannot run against a lockstep plant (the plant waits for each torque): use --tick state or --plant-clock realtime"
        );
    }
    let out_dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&ctrl.meta.name));
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create {}", out_dir.display()))?;
    let scenario_path = out_dir.join("scenario.toml");
    std::fs::write(&scenario_path, &text)?;
    let record_path = out_dir.join("record.bin");
    let plant_path = out_dir.join("plant.bin");
    let _ = std::fs::remove_file(&record_path);
    let _ = std::fs::remove_file(&plant_path);
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| format!("tdyn-run-{}", std::process::id()));
    let bus_cfg = match &args.iox_root {
        Some(root) => BusConfig::with_root(&prefix, root)?,
        None => BusConfig::new(&prefix)?,
    };

    let plant_bin = sibling_binary("plant-sim")?;
    let ctrl_bin = sibling_binary("controller")?;
    tracing::info!(
        "scenario {:?} from {file}: plant clock {}, tick {}, prefix {prefix}, output {}",
        ctrl.meta.name,
        clock.name(),
        tick.name(),
        out_dir.display()
    );
    let mut plant_cmd = Command::new(&plant_bin);
    let mut ctrl_cmd = Command::new(&ctrl_bin);
    if let Some(root) = &args.iox_root {
        plant_cmd.env("TDYN_IOX_ROOT", root);
        ctrl_cmd.env("TDYN_IOX_ROOT", root);
    }
    let mut plant_child = plant_cmd
        .arg("--scenario")
        .arg(&scenario_path)
        .args(["--prefix", &prefix, "--clock", clock.name()])
        .arg("--summary")
        .arg(&plant_path)
        .stdin(Stdio::null())
        .spawn()
        .with_context(|| format!("cannot start {}", plant_bin.display()))?;
    let ctrl_child = ctrl_cmd
        .arg("--scenario")
        .arg(&scenario_path)
        .args(["--prefix", &prefix, "--tick", tick.name()])
        .arg("--record")
        .arg(&record_path)
        .stdin(Stdio::null())
        .spawn();
    let mut ctrl_child = match ctrl_child {
        Ok(c) => c,
        Err(e) => {
            kill_gently(&mut plant_child, "plant-sim", Duration::from_secs(2));
            return Err(e).with_context(|| format!("cannot start {}", ctrl_bin.display()));
        }
    };

    // Progress from controller_status, until the controller exits.
    let monitor = Bus::open("tdyn-run", &bus_cfg).ok();
    let status_sub = monitor
        .as_ref()
        .and_then(|b| b.subscriber::<ControllerStatus>().ok());
    let total = ctrl.task_cycles();
    let t0 = Instant::now();
    let mut last_print = Instant::now();
    let mut stop_sent = false;
    let mut latest: Option<ControllerStatus> = None;
    let ctrl_status = loop {
        if let Some(st) = ctrl_child.try_wait()? {
            break st;
        }
        if stop.load(Ordering::Relaxed) && !stop_sent {
            // ctrl-c: the terminal sent SIGINT to the whole group already; make sure.
            eprintln!("\nstopping: asking controller and plant to shut down ...");
            // SAFETY: kill(2) on our own child's pid.
            unsafe { libc::kill(ctrl_child.id() as libc::pid_t, libc::SIGINT) };
            stop_sent = true;
        }
        if let Some(sub) = &status_sub
            && let Ok(Some(s)) = sub.take_latest()
        {
            latest = Some(s);
        }
        if !args.quiet && last_print.elapsed() > Duration::from_millis(250) {
            if let Some(s) = &latest {
                eprint!(
                    "\r  t = {:5.2} s of {:.1} s  [{}]  misses {}  safe entries {}  wall {:.1} s   ",
                    s.cycles as f64 * ctrl.raw.period_s,
                    total as f64 * ctrl.raw.period_s,
                    ControllerMode::from_wire(s.mode).name(),
                    s.deadline_misses,
                    s.safe_entries,
                    t0.elapsed().as_secs_f64()
                );
            }
            last_print = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    if !args.quiet {
        eprintln!();
    }
    kill_gently(&mut plant_child, "plant-sim", Duration::from_secs(5));
    drop(status_sub);
    drop(monitor);
    if !ctrl_status.success() {
        bail!("the controller failed ({ctrl_status}); its message is above");
    }
    let record = RunRecord::read(&record_path).map_err(|e| anyhow::anyhow!("{e}"))?;
    if record.rows.is_empty() {
        bail!("the controller stopped before the first cycle: nothing to report");
    }
    let plant_summary: Option<PlantSummary> = std::fs::read(&plant_path).ok().and_then(|b| {
        bincode::serde::decode_from_slice(&b, bincode::config::standard())
            .ok()
            .map(|(s, _)| s)
    });
    let env = &plant.sim.environment;
    report::write_csv(&record, env, &out_dir.join("run.csv"))?;
    let phases = phases_of(&ctrl);
    let physics = report::physics_figures(&record, env, &phases);
    let sim_s = record.rows.len() as f64 * record.period_s;
    let summary = Summary {
        scenario: record.scenario.clone(),
        plant_clock: clock.name().to_string(),
        tick: record.tick.clone(),
        physics,
        speed_vs_realtime: if record.summary.wall_s > 0.0 {
            sim_s / record.summary.wall_s
        } else {
            0.0
        },
        controller: record.summary.clone(),
        plant: plant_summary,
        rows: record.rows.len(),
    };
    std::fs::write(
        out_dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    if let Err(e) = plots::force_plot(&record, &out_dir.join("force.png")) {
        tracing::warn!("force.png not written: {e}");
    }
    if let Err(e) = plots::trajectory_plot(&record, env, &out_dir.join("trajectory.png")) {
        tracing::warn!("trajectory.png not written: {e}");
    }
    Ok(RunOutcome { out_dir, summary })
}

/// Contact force and lift-off times of the scenario's task (for the figures).
fn phases_of(ctrl: &Validated) -> Phases {
    let sp0 = ctrl.task.at(0.0);
    // The lift-off is the last change of the force setpoint.
    let end = ctrl.task.settled_after_s();
    if (ctrl.task.at(end).f_n[1] - sp0.f_n[1]).abs() < 1e-9 {
        // The force setpoint never changes: no lift-off phase.
        return Phases {
            f_contact_n: sp0.f_n[1],
            liftoff_start_s: f64::INFINITY,
            liftoff_end_s: 0.0,
        };
    }
    let mut start = end;
    let step = ctrl.raw.period_s;
    let f_end = ctrl.task.at(end).f_n[1];
    while start > 0.0 && (ctrl.task.at(start - step).f_n[1] - f_end).abs() > 1e-9 {
        start -= step;
        if (ctrl.task.at(start).f_n[1] - sp0.f_n[1]).abs() < 1e-9 {
            break;
        }
    }
    Phases {
        f_contact_n: sp0.f_n[1],
        liftoff_start_s: start,
        liftoff_end_s: end,
    }
}
