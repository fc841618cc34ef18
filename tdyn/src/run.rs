//! `tdyn run`: the controller and the simulated plant as two OS processes over iceoryx2
//! ([`tdyn_launch::Pair`]), a progress line while they run, then the result table and the
//! output files.
//!
//! Nothing is created before every input is checked. The outputs are written into a
//! temporary folder next to the target and swapped into place whole when the run has a
//! result ([`tdyn_launch::Staging`]); a failed run leaves the previous results as they were,
//! and a second run on the same folder is refused while the first holds it.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use tdyn_controller::core::safety::SafeReason;
use tdyn_controller::{RunRecord, Tick, Validated};
use tdyn_launch::exit::{describe_plant, plant_code};
use tdyn_launch::staging::{StagingError, check_target};
use tdyn_launch::{
    BadInput, Binaries, ChildOutput, ControllerExit, Interrupted, LineSink, Pair, PairExit,
    PairSpec, ProcessEnd, Staging,
};
use tdyn_plant_sim::bridge::PlantSummary;
use tdyn_plant_sim::config::{Clock, ValidatedPlant};
use tdyn_protocol::names::NameError;
use tdyn_protocol::{Bus, BusConfig, ControllerMode, ControllerStatus};

use crate::report::{self, Summary};
use crate::{console, plots, scenario};

/// Arguments of `tdyn run`.
#[derive(Debug, Args, Clone)]
pub struct RunArgs {
    /// Scenario file (default: the paper scenario, built in).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Output folder (default: out/<scenario name>/). Replaced whole when the run has a
    /// result; it may only hold files of an earlier run.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Plant clock: "realtime" (1 kHz wall clock) or "lockstep" (as fast as the loop allows,
    /// deterministic). Default: the scenario's.
    #[arg(long)]
    pub plant_clock: Option<Clock>,
    /// Controller tick: "timer", "state" or "locked" (the timer phase-locked to the plant's
    /// states). Default: the scenario's ("state" in lockstep).
    #[arg(long)]
    pub tick: Option<Tick>,
    /// Run both loops without real-time treatment (normal scheduler, no locked memory),
    /// whatever the scenario's [controller.rt] and [plant.rt] say: for shared machines. By
    /// default both ask for SCHED_FIFO and locked memory where the rights allow.
    #[arg(long)]
    pub no_rt: bool,
    /// Service prefix (default: a fresh one per run, so runs never collide).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print no progress line.
    #[arg(long)]
    pub quiet: bool,
    /// Also record every topic (states, forces, torques, the controller's set-points, both
    /// statuses) into run.mcap for Foxglove or PlotJuggler, through the recorder of
    /// `tdyn record`.
    #[arg(long)]
    pub mcap: bool,
}

/// The files a run writes into its output folder: the only ones a later run may replace.
pub const OUTPUT_FILES: &[&str] = &[
    "run.csv",
    "summary.json",
    "force.png",
    "trajectory.png",
    "orientation.png",
    "null_space.png",
    "scenario.toml",
    "record.bin",
    "plant.bin",
    "run.mcap",
    "run-layout.json",
];

/// What a finished run produced.
#[derive(Debug)]
pub struct RunOutcome {
    /// Output folder.
    pub out_dir: PathBuf,
    /// The summary written to summary.json.
    pub summary: Summary,
    /// How the controller and the plant ended.
    pub exit: PairExit,
    /// The result files written into `out_dir` (data and pictures).
    pub files: Vec<&'static str>,
    /// What `--mcap` recorded into run.mcap.
    pub mcap: Option<tdyn_recorder::RecordingSummary>,
}

/// The run failed after it started: no results were written (the output folder is as it
/// was), and `tdyn run` exits with `code`.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct RunFailed {
    /// The exit code of `tdyn run`.
    pub code: u8,
    /// What happened and what to do.
    pub message: String,
}

/// Everything checked before anything is created.
struct Plan {
    text: String,
    ctrl: Validated,
    plant: ValidatedPlant,
    clock: Clock,
    tick: Tick,
    out_dir: PathBuf,
    bus: BusConfig,
    binaries: Binaries,
}

/// The default output folder `out/<scenario.name>`, if the name is a plain folder name.
fn default_out_dir(name: &str) -> Result<PathBuf, BadInput> {
    let plain = !name.is_empty()
        && name.len() <= 64
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    if plain {
        Ok(PathBuf::from("out").join(name))
    } else {
        Err(BadInput(format!(
            "scenario.name {name:?} cannot name the default output folder out/<name>: use 1-64 letters, digits, '-', '_' or '.' (not starting with '.'), or pass --out DIR"
        )))
    }
}

fn bus_error(prefix_from_flag: bool, e: NameError) -> BadInput {
    match e {
        NameError::BadPrefix(_) | NameError::PrefixTooLong { .. } if prefix_from_flag => {
            BadInput(format!("--prefix: {e}"))
        }
        NameError::BadPrefix(_) | NameError::PrefixTooLong { .. } => {
            BadInput(format!("service prefix: {e}"))
        }
        NameError::BadRoot(_) => BadInput(format!("TDYN_IOX_ROOT: {e}")),
    }
}

fn staging_error(out_flag: bool, e: StagingError) -> BadInput {
    if out_flag {
        BadInput(format!("--out: {e}"))
    } else {
        BadInput(format!(
            "output folder (from scenario.name; pass --out to choose another): {e}"
        ))
    }
}

/// Checks every input: the scenario (both sides), the flags, the prefix, the output folder,
/// the binaries. Creates nothing.
fn plan(args: &RunArgs) -> Result<Plan> {
    let (file, text) = scenario::read(args.scenario.as_deref())?;
    let ctrl = Validated::from_text(&file, &text).map_err(|e| BadInput(e.to_string()))?;
    let plant = ValidatedPlant::from_text(&file, &text).map_err(|e| BadInput(e.to_string()))?;
    let clock = args.plant_clock.unwrap_or(plant.raw.clock);
    let tick = match (args.tick, clock) {
        (Some(t), _) => t,
        (None, Clock::Lockstep) => Tick::State,
        (None, Clock::Realtime) => ctrl.raw.tick,
    };
    if clock == Clock::Lockstep && tick != Tick::State {
        return Err(BadInput(format!(
            "--tick {} cannot run against a lockstep plant (the plant waits for each torque): use --tick state or --plant-clock realtime",
            tick.name()
        ))
        .into());
    }
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| run_prefix(std::process::id()));
    let bus = BusConfig::new(&prefix).map_err(|e| bus_error(args.prefix.is_some(), e))?;
    let out_dir = match &args.out {
        Some(p) => p.clone(),
        None => default_out_dir(&ctrl.meta.name)?,
    };
    check_target(&out_dir, OUTPUT_FILES).map_err(|e| staging_error(args.out.is_some(), e))?;
    let binaries = Binaries::locate()?;
    Ok(Plan {
        text,
        ctrl,
        plant,
        clock,
        tick,
        out_dir,
        bus,
        binaries,
    })
}

/// The progress line's text.
fn progress(s: &ControllerStatus, period_s: f64, total: u64, t0: Instant) -> String {
    format!(
        "t = {:5.2} s of {:.1} s  [{}]  misses {}  safe entries {}  wall {:.1} s",
        s.cycles as f64 * period_s,
        total as f64 * period_s,
        ControllerMode::from_wire(s.mode).name(),
        s.deadline_misses,
        s.safe_entries,
        t0.elapsed().as_secs_f64()
    )
}

/// The exit code and message of a run that produced no result.
fn failure(exit: &PairExit, detail: &str, out_dir: &Path) -> RunFailed {
    let code = if exit.plant_failed_first {
        match exit.plant {
            ProcessEnd::Exited(c @ (plant_code::BAD_CONFIGURATION | plant_code::BUS)) => c as u8,
            _ => 1,
        }
    } else {
        match exit.controller {
            ControllerExit::BadConfiguration => 2,
            ControllerExit::NoPlant => 3,
            ControllerExit::BusOrPeer => 4,
            ControllerExit::TaskIncomplete => 5,
            _ => 1,
        }
    };
    let what = if exit.plant_failed_first {
        format!(
            "plant-sim ended before the controller reported anything (plant-sim {}), so the controller was stopped",
            describe_plant(exit.plant)
        )
    } else {
        format!("the run failed: {}", exit.describe())
    };
    RunFailed {
        code,
        message: format!(
            "{what}{detail}; nothing was written, {} is as it was",
            out_dir.display()
        ),
    }
}

/// Runs a scenario end to end. `stop` is the ctrl-c flag.
pub fn run(args: &RunArgs, stop: Arc<AtomicBool>) -> Result<RunOutcome> {
    let plan = plan(args)?;
    if stop.load(Ordering::Relaxed) {
        return Err(Interrupted(
            "stopped by ctrl-c before the run started; nothing written".into(),
        )
        .into());
    }
    clean_stale_run_prefixes();
    let staging = Staging::claim(&plan.out_dir, OUTPUT_FILES)
        .map_err(|e| staging_error(args.out.is_some(), e))?;
    let dir = staging.dir().to_path_buf();
    let scenario_path = dir.join("scenario.toml");
    std::fs::write(&scenario_path, &plan.text)
        .with_context(|| format!("cannot write {}", scenario_path.display()))?;
    let record_path = dir.join("record.bin");
    let plant_path = dir.join("plant.bin");
    tracing::info!(
        "scenario {:?}: plant clock {}, tick {}, prefix {}, output {}",
        plan.ctrl.meta.name,
        plan.clock.name(),
        plan.tick.name(),
        plan.bus.prefix,
        plan.out_dir.display()
    );
    let spec = PairSpec {
        binaries: plan.binaries.clone(),
        // The children read the scenario file where it lies, so that its relative paths (a
        // URDF) resolve from its folder as they did when it was checked; the copy in the output
        // folder records the text (the built-in paper scenario has no paths).
        scenario: args.scenario.clone().unwrap_or(scenario_path),
        bus: plan.bus.clone(),
        plant_clock: plan.clock,
        tick: plan.tick,
        record: Some(record_path.clone()),
        plant_summary: Some(plant_path.clone()),
        // On a terminal the children's lines print above the progress line.
        output: if console::shows_progress(args.quiet) {
            ChildOutput::Lines(LineSink(Arc::new(console::line)))
        } else {
            ChildOutput::Inherit
        },
        stop_grace: Duration::from_secs(5),
        no_rt: args.no_rt,
        log_filter: console::child_log_filter(args.quiet),
    };
    // Subscribed before the plant starts, so the recording has every sample from the first.
    let recorder = if args.mcap {
        // The Foxglove layout made for this arm, beside the recording.
        crate::record::write_layout(
            &dir.join("run-layout.json"),
            &crate::record::arm_model(&plan.ctrl),
            &[],
        )?;
        Some(start_recorder(&plan, &dir.join("run.mcap"))?)
    } else {
        None
    };
    let pair = Pair::start(&spec)?;
    let total = plan.ctrl.task_cycles();
    let period_s = plan.ctrl.raw.period_s;
    let t0 = Instant::now();
    let mut last_print: Option<Instant> = None;
    let mut told_stop = false;
    let bar = console::Progress::start(args.quiet);
    let exit = pair.supervise(&stop, &mut |s| {
        if stop.load(Ordering::Relaxed) && !told_stop {
            console::line("stopping: asking controller and plant to shut down ...");
            told_stop = true;
        }
        if bar.shown() && last_print.is_none_or(|t| t.elapsed() > Duration::from_millis(250)) {
            bar.set(|| progress(s, period_s, total, t0));
            last_print = Some(Instant::now());
        }
    });
    bar.finish();
    let mcap = recorder.and_then(|r| match r.stop() {
        Ok(s) => Some(s),
        Err(e) => {
            tracing::warn!("run.mcap is incomplete: {e}");
            None
        }
    });
    // Only the fresh per-run prefix: a prefix the user gave may be shared with others.
    if args.prefix.is_none() {
        // Both ended by themselves: their nodes removed their own files, so the dead-node
        // sweep (a node of its own, milliseconds) is needed only after a kill or a crash.
        let clean = exit.controller == ControllerExit::Done
            && exit.plant == ProcessEnd::Exited(0)
            && !exit.controller_killed
            && !exit.plant_killed;
        clean_prefix(&plan.bus, !clean);
    }

    // Whatever ended the run (the task, a signal, a lost plant, a fault exit, even a killed
    // controller), the outputs cover every cycle the record holds and say how it ended; only
    // a run without a single recorded cycle leaves the folder as it was.
    if exit.plant_failed_first {
        return Err(failure(&exit, "", &plan.out_dir).into());
    }
    let record = match RunRecord::read(&record_path) {
        Ok(r) if !r.rows.is_empty() => r,
        Ok(_) => {
            return Err(failure(
                &exit,
                ": the controller stopped before the first cycle",
                &plan.out_dir,
            )
            .into());
        }
        Err(e) => return Err(failure(&exit, &format!(": no record ({e})"), &plan.out_dir).into()),
    };
    let plant_summary: Option<PlantSummary> = std::fs::read(&plant_path).ok().and_then(|b| {
        bincode::serde::decode_from_slice(&b, bincode::config::standard())
            .ok()
            .map(|(s, _)| s)
    });
    // The report follows the arms of both sides: the paper's, or an arm's Cartesian task.
    let kind = report::RunKind::of(&plan.ctrl, &plan.plant);
    kind.write_csv(&record, &dir.join("run.csv"))?;
    let (physics, arm) = kind.figures(&record);
    let sim_s = record.rows.len() as f64 * record.period_s;
    let delay_margin = plant_summary.as_ref().and_then(|p| {
        crate::sweep::predict::delay_margin(
            &plan.ctrl,
            &plan.plant,
            plan.clock,
            p.end_to_end.p99_ns,
        )
    });
    let mut summary = Summary {
        delay_margin,
        scenario: record.scenario.clone(),
        plant_clock: plan.clock.name().to_string(),
        tick: record.tick.clone(),
        physics,
        arm,
        speed_vs_realtime: if record.summary.wall_s > 0.0 {
            sim_s / record.summary.wall_s
        } else {
            0.0
        },
        controller: record.summary.clone(),
        plant: plant_summary,
        rows: record.rows.len(),
        ended: ended(&exit, &record),
        record_complete: record.complete,
        safe_spans_s: report::safe_spans(&record),
        lost_contact_spans_s: report::lost_contact_spans(&record, &plan.ctrl.task),
        verdict: None,
    };
    summary.verdict = plan
        .ctrl
        .task
        .spec()
        .map(|spec| report::verdict(spec, &summary, &record, &plan.ctrl.task));
    write_summary(&summary, &exit, &dir.join("summary.json"))?;
    let mut files = vec!["run.csv", "summary.json"];
    let shading = plots::Shading {
        safe: summary.safe_spans_s.clone(),
        lost_contact: summary.lost_contact_spans_s.clone(),
    };
    files.extend(plots::pictures(&kind, &record, &shading, &dir));
    let out_dir = staging
        .commit()
        .map_err(|e| anyhow::anyhow!("cannot put the results in place: {e}"))?;
    Ok(RunOutcome {
        out_dir,
        summary,
        exit,
        files,
        mcap,
    })
}

/// The recorder of `--mcap`, on the run's bus.
fn start_recorder(plan: &Plan, path: &Path) -> Result<tdyn_recorder::Recorder> {
    let metadata = [
        ("prefix", plan.bus.prefix.clone()),
        ("scenario", plan.ctrl.meta.name.clone()),
        ("plant_clock", plan.clock.name().to_string()),
        ("tick", plan.tick.name().to_string()),
        ("period_s", plan.ctrl.raw.period_s.to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let opts = tdyn_recorder::RecordingOptions {
        out: Some(path.to_path_buf()),
        arm: Some(crate::record::arm_model(&plan.ctrl)),
        metadata,
        lockstep_drain_fifo: plan.clock == Clock::Lockstep,
        ..Default::default()
    };
    tdyn_recorder::Recorder::start(&plan.bus, &opts)
        .with_context(|| format!("--mcap: cannot record into {}", path.display()))
}

/// `summary.json`: the summary, plus how both processes ended.
fn write_summary(summary: &Summary, exit: &PairExit, path: &Path) -> Result<()> {
    let mut v = serde_json::to_value(summary)?;
    if let Some(obj) = v.as_object_mut() {
        obj.insert(
            "exit".into(),
            serde_json::json!({
                "controller": exit.controller,
                "controller_code": exit.controller.code(),
                "controller_meaning": exit.controller.describe(),
                "plant": exit.plant,
                "plant_meaning": describe_plant(exit.plant),
                "stopped_by_request": exit.stop_requested,
                "last_safe_reason": exit.last_status
                    .and_then(|s| SafeReason::from_code(s.safe_reason))
                    .map(SafeReason::describe),
            }),
        );
    }
    std::fs::write(path, serde_json::to_string_pretty(&v)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

/// How the run ended, in one word for summary.json's `ended`: the controller's own account
/// when its record has one (`task_done`, `stopped`, `plant_lost`, `bound_elsewhere`), else
/// what its exit says (`killed_by_signal_<n>`, `exit_<code>`).
fn ended(exit: &PairExit, record: &RunRecord) -> String {
    if record.complete && !record.summary.end.is_empty() {
        return record.summary.end.clone();
    }
    match exit.controller {
        ControllerExit::Killed(sig) => format!("killed_by_signal_{sig}"),
        c => c
            .code()
            .map_or_else(|| "unknown".to_string(), |code| format!("exit_{code}")),
    }
}

/// Exit code of `tdyn run` for a run that ended normally but out of its `[task.spec]`.
pub const OUT_OF_SPEC: u8 = 6;

/// The lines `tdyn run` prints after the table about how the run ended, and its exit code.
pub fn ending(outcome: &RunOutcome) -> (Vec<String>, u8) {
    let exit = &outcome.exit;
    let mut lines = Vec::new();
    if !outcome.summary.record_complete {
        lines.push(format!(
            "  the controller's record has no summary (the controller {}): the outputs cover the {} cycles it recorded",
            exit.controller.describe(),
            outcome.summary.rows
        ));
    }
    let early = match exit.controller {
        ControllerExit::Done | ControllerExit::TaskIncomplete => None,
        ControllerExit::BusOrPeer => Some(4),
        ControllerExit::BadConfiguration => Some(2),
        ControllerExit::NoPlant => Some(3),
        ControllerExit::Failed(_) | ControllerExit::Killed(_) => Some(1),
    };
    if let Some(code) = early {
        lines.push(format!(
            "  the run ended early ({}; {}): the outputs cover the {} cycles run before; exit {code}",
            outcome.summary.ended,
            exit.controller.describe(),
            outcome.summary.rows
        ));
        return (lines, code);
    }
    if exit.stop_requested {
        lines.push(format!(
            "  stopped on request (ctrl-c or SIGTERM): the outputs cover the {} cycles run before",
            outcome.summary.rows
        ));
    }
    if !exit.plant.success() || exit.plant_killed {
        lines.push(format!(
            "  note: plant-sim {}{}",
            describe_plant(exit.plant),
            if exit.plant_killed {
                " (killed after the stop grace period)"
            } else {
                ""
            }
        ));
    }
    if exit.controller == ControllerExit::TaskIncomplete {
        let reason = exit
            .last_status
            .and_then(|s| SafeReason::from_code(s.safe_reason))
            .map_or(String::new(), |r| {
                format!(" (last safe-mode reason: {})", r.describe())
            });
        lines.push(format!(
            "  the run ended in safe mode: the task did not complete in run mode{reason}; controller exit 5"
        ));
        return (lines, 5);
    }
    // Only a task that ran to its end is judged by its exit code (a run stopped on request
    // keeps exit 0; its verdict is still in the table and summary.json).
    let judged = outcome.summary.ended == "task_done";
    if let Some(v) = outcome
        .summary
        .verdict
        .as_ref()
        .filter(|v| judged && !v.in_spec)
    {
        let failed: Vec<String> = v
            .criteria
            .iter()
            .filter(|c| !c.pass)
            .map(|c| format!("{} ({})", c.key, c.note))
            .collect();
        lines.push(format!(
            "  out of spec: {}; exit {OUT_OF_SPEC}",
            failed.join(", ")
        ));
        return (lines, OUT_OF_SPEC);
    }
    (lines, 0)
}

/// The fresh per-run prefix of the `tdyn run` with process id `pid`.
fn run_prefix(pid: u32) -> String {
    format!("tdyn-run-{pid}")
}

/// Removes what a fresh per-run prefix leaves once nobody uses it: the resources of its dead
/// nodes (a child that had to be killed, or all of them when a `tdyn run` was killed), through
/// iceoryx2's own dead-node cleanup, then the one `global_mgmt` file per prefix that iceoryx2
/// leaves in `/dev/shm` even after a clean exit.
fn clean_prefix(bus: &BusConfig, sweep: bool) {
    if sweep && let Ok(b) = Bus::open("tdyn-run-cleanup", bus) {
        b.cleanup_dead_nodes();
    }
    let mark = bus.file_prefix();
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&mark) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

/// Cleans the prefixes of earlier `tdyn run`s that were killed before they could
/// (`iox2_tdyn-run-<pid>_` files in `/dev/shm` whose process is gone).
fn clean_stale_run_prefixes() {
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return;
    };
    let mut dead: Vec<u32> = entries
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let (pid, _) = name.strip_prefix("iox2_tdyn-run-")?.split_once('_')?;
            pid.parse::<u32>().ok()
        })
        .filter(|pid| !Path::new(&format!("/proc/{pid}")).exists())
        .collect();
    dead.sort_unstable();
    dead.dedup();
    for pid in dead {
        if let Ok(bus) = BusConfig::new(&run_prefix(pid)) {
            clean_prefix(&bus, true);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair_exit(controller: ControllerExit, plant: ProcessEnd) -> PairExit {
        PairExit {
            controller,
            plant,
            stop_requested: false,
            controller_killed: false,
            plant_killed: false,
            plant_failed_first: false,
            last_status: None,
        }
    }

    fn outcome(exit: PairExit) -> RunOutcome {
        RunOutcome {
            out_dir: PathBuf::from("out/x"),
            summary: Summary {
                scenario: "x".into(),
                plant_clock: "lockstep".into(),
                tick: "state".into(),
                physics: Some(Default::default()),
                arm: None,
                controller: Default::default(),
                plant: None,
                speed_vs_realtime: 1.0,
                rows: 10,
                delay_margin: None,
                ended: "task_done".into(),
                record_complete: true,
                safe_spans_s: Vec::new(),
                lost_contact_spans_s: Vec::new(),
                verdict: None,
            },
            exit,
            files: vec!["run.csv", "summary.json"],
            mcap: None,
        }
    }

    #[test]
    fn run_exit_code_is_0_only_for_a_controller_exit_0() {
        let (lines, code) = ending(&outcome(pair_exit(
            ControllerExit::Done,
            ProcessEnd::Exited(0),
        )));
        assert_eq!((code, lines.len()), (0, 0));
        let (lines, code) = ending(&outcome(pair_exit(
            ControllerExit::TaskIncomplete,
            ProcessEnd::Exited(0),
        )));
        assert_eq!(code, 5);
        assert!(
            lines
                .iter()
                .any(|l| l.contains("the run ended in safe mode")),
            "{lines:?}"
        );
    }

    #[test]
    fn failed_runs_pass_the_controllers_documented_codes_on() {
        let out = Path::new("out/x");
        for (c, code) in [
            (ControllerExit::BadConfiguration, 2),
            (ControllerExit::NoPlant, 3),
            (ControllerExit::BusOrPeer, 4),
            (ControllerExit::TaskIncomplete, 5),
            (ControllerExit::Failed(9), 1),
            (ControllerExit::Killed(9), 1),
        ] {
            let f = failure(&pair_exit(c, ProcessEnd::Exited(0)), "", out);
            assert_eq!(f.code, code, "{c:?}: {}", f.message);
            assert!(f.message.contains("out/x is as it was"), "{}", f.message);
        }
        let mut plant_first = pair_exit(ControllerExit::Done, ProcessEnd::Exited(2));
        plant_first.plant_failed_first = true;
        let f = failure(&plant_first, "", out);
        assert_eq!(f.code, 2);
        assert!(
            f.message.contains("plant-sim ended before"),
            "{}",
            f.message
        );
    }

    #[test]
    fn default_out_dir_refuses_names_that_leave_out() {
        assert_eq!(
            default_out_dir("paper").unwrap(),
            PathBuf::from("out/paper")
        );
        assert_eq!(
            default_out_dir("paper_v2.1-b").unwrap(),
            PathBuf::from("out/paper_v2.1-b")
        );
        for bad in [
            "",
            "..",
            ".hidden",
            "a/b",
            "../../etc",
            "/abs",
            "a b",
            "x\0y",
            "é",
        ] {
            let e = default_out_dir(bad).unwrap_err();
            assert!(
                e.0.contains("scenario.name") && e.0.contains("--out"),
                "{bad:?}: {}",
                e.0
            );
        }
    }
}
