//! `tdyn analyze`: every axis of a controller config against an environment `E(s)` (paper
//! Secs. 3-4): free and contact roots (Eq. 10), the tracking mode (Theorem 3.1, Fact 3.1),
//! the four sensitivities (Eq. 9), and the stability of the loop as it runs: sampled at the
//! real period with the real discretization, the arm's effective mass at the contact, and the
//! delay the configured timing produces (`tdyn_analysis::sampled`); the stiffest stable
//! environment for that delay and for one and two cycles more. As text, as one JSON object
//! (`--json`), and as PNG plots (`--plots`). Exit code 3 when a loop is unstable.
//!
//! The mathematics is `tdyn_analysis`'s; this module reads files, picks the environment, the
//! contact pose and the delay, formats and draws.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, anyhow};
use clap::Args;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use tdyn_analysis::{
    AnalysisError, AxisReport, AxisSpec, C64, ContactLoop, Discretization, Environment, Report,
    SampledLoop, SensitivitySummary, StepInput, StepResponse, Tracking, TransferFunction,
    analyze_axis_sampled, analyze_axis_sampled_free, bode,
};
use tdyn_controller::Tick;
use tdyn_controller::config::stability;
use tdyn_controller::config::{
    ControllerConfig, PAPER_SCENARIO, PLANAR2_AXES, parse_toml, read_scenario_text,
};
use tdyn_model::TwoLinkParams;
use tdyn_plant_sim::config::{Clock, TorqueTiming};
use tdyn_plant_sim::physics::EnvironmentConfig;
use tdyn_plant_sim::physics::delay::MAX_DELAY_CYCLES;

use crate::BadInput;
use crate::plots::register_font;

/// Exit code of `tdyn analyze` when a loop is unstable (0: stable, 2: bad input).
pub const EXIT_UNSTABLE: u8 = 3;

/// Arguments of `tdyn analyze`.
#[derive(Debug, Args, Clone)]
#[command(
    after_help = "Exit codes: 0 every loop stable; 3 a loop is unstable (the report \
    says which and why); 2 bad input (the message names the file, key or option); 1 other \
    errors. The sampled verdict assumes the delay the timing produces: lockstep plant 0, \
    tick = state 0, tick = timer against a real-time plant 1 cycle, plus the plant's \
    torque_delay_cycles / sensor_delay_cycles study options."
)]
pub struct AnalyzeArgs {
    /// TOML file with a [controller] table (a scenario file will do; its other tables are
    /// ignored). Default: the [controller] of --scenario if it has one, else the built-in
    /// paper scenario.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Scenario file whose [plant.environment] gives E(s) = M_E s^2 + C_E s + K_E (and whose
    /// [plant] gives the clock and the delay study options). Default: the config file's
    /// [plant.environment], else its [controller.expected_environment].
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Environment stiffness K_E [N/m] (overrides the file's), 0 to 1e12.
    #[arg(long, value_name = "N/m", allow_negative_numbers = true)]
    pub ke: Option<f64>,
    /// Environment damping C_E [N s/m] (overrides the file's), 0 to 1e9.
    #[arg(long, value_name = "Ns/m", allow_negative_numbers = true)]
    pub ce: Option<f64>,
    /// Environment mass M_E [kg] (overrides the file's), 0 to 1e6.
    #[arg(long, value_name = "kg", allow_negative_numbers = true)]
    pub me: Option<f64>,
    /// Plant clock the verdict assumes, as `tdyn run --plant-clock` (default: plant.clock).
    #[arg(long, value_enum)]
    pub plant_clock: Option<Clock>,
    /// Controller tick the verdict assumes, as `tdyn run --tick` (default: controller.tick).
    #[arg(long, value_enum)]
    pub tick: Option<Tick>,
    /// Study: the plant applies each torque N cycles late (overrides
    /// plant.torque_delay_cycles; 0 to 16), on top of the timing's delay.
    #[arg(long, value_name = "N")]
    pub torque_delay: Option<u32>,
    /// Study: the plant publishes each force reading N cycles late (overrides
    /// plant.sensor_delay_cycles; 0 to 16).
    #[arg(long, value_name = "N")]
    pub sensor_delay: Option<u32>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write bode_<axis>.png and step_<axis>.png for every axis with H != 0 into DIR.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
}

/// The desired-force step of the contact step plot [N]: the paper's 100 N press (pushing down
/// is negative, SPEC's force convention).
const STEP_FORCE_N: f64 = -100.0;

/// Frequency range of the Bode plots [rad/s].
const BODE_RANGE_RAD_S: (f64, f64) = (0.1, 1e4);

/// The axis the environment pushes along in the sampled model: the plant's environment is
/// a surface `z_s(y)` that pushes along z only (frictionless, `f_y = 0`), so along y the
/// sampled loop is the free one. (The continuous fields keep the paper's diagonal `E`.)
const CONTACT_AXIS: &str = "z";

/// The bound table: the assumed torque delay, and one and two cycles more.
const EXTRA_DELAYS: [usize; 3] = [0, 1, 2];

/// Ranges of the environment the analysis accepts: beyond them the numbers mean nothing
/// physical and only cost time (`K_E` up to the stiffness search's limit).
const KE_MAX_N_PER_M: f64 = tdyn_analysis::contact::KE_SEARCH_MAX;
const CE_MAX_NS_PER_M: f64 = 1e9;
const ME_MAX_KG: f64 = 1e6;

/// The parts of a TOML file `tdyn analyze` reads; every other table is ignored.
#[derive(Debug, Deserialize)]
struct ControllerPart {
    controller: Option<ControllerConfig>,
}

#[derive(Debug, Deserialize)]
struct PlantFilePart {
    plant: Option<PlantPart>,
}

#[derive(Debug, Deserialize)]
struct PlantPart {
    environment: Option<EnvironmentConfig>,
    clock: Option<Clock>,
    torque_timing: Option<String>,
    torque_delay_cycles: Option<u32>,
    torque_delay_s: Option<f64>,
    substeps: Option<toml::Value>,
    sensor_delay_cycles: Option<u32>,
}

#[derive(Debug, Deserialize)]
struct TaskFilePart {
    task: Option<TaskPart>,
}

#[derive(Debug, Deserialize)]
struct TaskPart {
    start_x_m: Vec<f64>,
}

/// The delay the verdict assumes, and why.
#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    /// Plant clock assumed.
    pub plant_clock: &'static str,
    /// Controller tick assumed.
    pub tick: &'static str,
    /// Cycles of torque delay from the timing alone.
    pub timing_delay_cycles: usize,
    /// The plant's torque delay study option.
    pub plant_torque_delay_cycles: usize,
    /// The plant's sensor delay study option.
    pub plant_sensor_delay_cycles: usize,
    /// When a real-time plant applies a torque (`arrival`, `next_tick`, `period`).
    pub torque_timing: &'static str,
    /// The plant's `torque_delay_s` study option as the plant resolves it, in cycles.
    pub plant_torque_delay_s_cycles: f64,
    /// Total torque delay the verdict assumes, whole cycles.
    pub torque_delay_cycles: usize,
    /// And the fraction of a cycle on top, `[0, 1)`.
    pub torque_delay_fraction: f64,
    /// Total sensor delay the verdict assumes.
    pub sensor_delay_cycles: usize,
    /// Why, in words.
    pub reason: String,
    /// Where the clock, tick and study options came from.
    pub source: String,
}

/// One axis: what was analysed and what came out.
#[derive(Debug, Clone)]
pub struct AxisAnalysis {
    /// Axis name as in the config.
    pub name: String,
    /// Gains and compensator.
    pub spec: AxisSpec,
    /// The library's report.
    pub report: AxisReport,
    /// The sampled loop the verdict is for (period, delays, effective mass, force filter).
    pub sampled: SampledLoop,
}

/// Everything `tdyn analyze` found.
#[derive(Debug, Clone)]
pub struct Analysis {
    /// Where the controller came from.
    pub controller_source: String,
    /// Where the environment came from (and which flags overrode it).
    pub environment_source: String,
    /// The environment used.
    pub env: Environment,
    /// Control period [s].
    pub period_s: f64,
    /// Discretization of `H`.
    pub discretization: Discretization,
    /// The delay assumed.
    pub timing: Timing,
    /// The tip position the effective masses are taken at [m].
    pub contact_pose_m: [f64; 2],
    /// Where that pose came from.
    pub contact_pose_source: String,
    /// Per axis, in config order.
    pub axes: Vec<AxisAnalysis>,
    /// The controller's low-pass on the sensed force, when configured (part of the loop).
    pub force_lowpass: Option<String>,
}

/// What `tdyn analyze` prints, and whether every loop is stable (else exit code 3).
#[derive(Debug)]
pub struct Output {
    /// For stdout.
    pub text: String,
    /// Every axis stable in free motion, in contact and sampled.
    pub stable: bool,
}

/// The `--json` object: the issue's `{"axes": {...}}` plus context keys.
#[derive(Debug, Serialize)]
struct JsonOut {
    #[serde(flatten)]
    report: Report,
    environment: Environment,
    environment_source: String,
    controller_source: String,
    period_s: f64,
    discretization: Discretization,
    timing: Timing,
    contact_pose_m: [f64; 2],
    contact_pose_source: String,
    /// The force low-pass included in the sampled loop, when configured.
    #[serde(skip_serializing_if = "Option::is_none")]
    force_lowpass: Option<String>,
    /// Every axis stable in free motion, in contact and sampled.
    stable: bool,
}

/// Runs `tdyn analyze`; returns what to print on stdout and the verdict. `stop` is the
/// ctrl-c flag: the stiffness searches check it.
pub fn run(args: &AnalyzeArgs, stop: &AtomicBool) -> Result<Output> {
    let analysis = analyze(args, stop)?;
    let stable = all_stable(&analysis);
    let mut out = if args.json {
        let report = Report {
            axes: analysis
                .axes
                .iter()
                .map(|a| (a.name.clone(), a.report.clone()))
                .collect::<BTreeMap<_, _>>(),
        };
        let json = JsonOut {
            report,
            environment: analysis.env,
            environment_source: analysis.environment_source.clone(),
            controller_source: analysis.controller_source.clone(),
            period_s: analysis.period_s,
            discretization: analysis.discretization,
            timing: analysis.timing.clone(),
            contact_pose_m: analysis.contact_pose_m,
            contact_pose_source: analysis.contact_pose_source.clone(),
            force_lowpass: analysis.force_lowpass.clone(),
            stable,
        };
        serde_json::to_string_pretty(&json)? + "\n"
    } else {
        human(&analysis)
    };
    if let Some(dir) = &args.plots {
        let written = write_plots(&analysis, dir)?;
        // Keep stdout one JSON object with --json; the file list goes to stderr then.
        let list = if written.is_empty() {
            "plots: no axis has H != 0, nothing to plot".to_string()
        } else {
            format!(
                "plots: {}",
                written
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        if args.json {
            eprintln!("{list}");
        } else {
            out.push_str(&list);
            out.push('\n');
        }
    }
    Ok(Output { text: out, stable })
}

/// Reads the files, picks the environment, the contact pose and the delay, and analyses
/// every axis.
pub fn analyze(args: &AnalyzeArgs, stop: &AtomicBool) -> Result<Analysis> {
    let scenario = match &args.scenario {
        Some(p) => Some(read(Some(p))?),
        None => None,
    };
    // The controller: --config, else --scenario's [controller], else the built-in paper.
    let (controller_source, controller_text, controller) = match &args.config {
        Some(p) => {
            let (file, text) = read(Some(p))?;
            let c = controller_of(&file, &text)?.ok_or_else(|| {
                BadInput(format!(
                    "{file}: no [controller] table: give a file with [controller] and \
                     [controller.axes.<name>] tables (a scenario file will do)"
                ))
            })?;
            (file, text, c)
        }
        None => {
            let from_scenario = match &scenario {
                Some((file, text)) => {
                    controller_of(file, text)?.map(|c| (file.clone(), text.clone(), c))
                }
                None => None,
            };
            match from_scenario {
                Some(found) => found,
                None => {
                    let (file, text) = read(None)?;
                    let c = controller_of(&file, &text)?
                        .ok_or_else(|| anyhow!("the built-in scenario has no [controller]"))?;
                    (file, text, c)
                }
            }
        }
    };
    // The [plant] that runs: --scenario's, else the config file's own.
    let (plant_file, plant_text) = match &scenario {
        Some((f, t)) => (f.as_str(), t.as_str()),
        None => (controller_source.as_str(), controller_text.as_str()),
    };
    let plant = plant_of(plant_file, plant_text)?;
    let (env, environment_source) = environment(
        args,
        plant.as_ref(),
        plant_file,
        &controller_source,
        &controller,
    )?;
    if controller.axes.is_empty() {
        return Err(BadInput(format!(
            "{controller_source}: [controller.axes] is empty: give at least one \
             [controller.axes.<name>] table with kp_per_s2, kv_per_s, h_num, h_den"
        ))
        .into());
    }
    let timing = timing(args, plant.as_ref(), plant_file, &controller)?;
    let (contact_pose_m, contact_pose_source) =
        contact_pose(&controller_source, &controller_text, scenario.as_ref())?;
    let Some(model) = controller.model.planar() else {
        return Err(BadInput(format!(
            "{controller_source}: controller.model is an arm from a URDF file: tdyn analyze works on the planar arm's axes today; for a URDF arm the controller checks every force axis at start, at the pose the plant reports (or use tdyn design --m-eff with the arm's effective mass)"
        ))
        .into());
    };
    let m_eff = contact_mass_kg(model, contact_pose_m).map_err(|e| {
        BadInput(format!(
            "{controller_source}: controller.model at the contact pose ({}, {}) m from \
             {contact_pose_source}: {e}",
            contact_pose_m[0], contact_pose_m[1]
        ))
    })?;
    // The lightest pose of the task's path, when the files hold a whole scenario: the loop is
    // stiffest there (the start pose alone was 25 % optimistic on the paper's slide).
    let candidates = [
        Some((controller_source.clone(), controller_text.clone())),
        scenario.clone(),
    ];
    let path = candidates
        .iter()
        .flatten()
        .find_map(|(f, t)| path_pose(f, t, model).map(|p| (f.clone(), p)));
    let (contact_pose_m, contact_pose_source, m_eff) = match path {
        Some((file, (pose, t, m))) => (
            pose,
            format!(
                "the lightest pose of {file}'s task path, at t = {t:.2} s (sampled every 10 ms)"
            ),
            m,
        ),
        None => (contact_pose_m, contact_pose_source, m_eff),
    };
    // The force low-pass is part of the loop: its lag changes the stiffest stable contact.
    let force_filter =
        tdyn_controller::config::validate::force_filter(&controller).map_err(|e| {
            BadInput(format!(
                "{controller_source}: controller.force_sensor.{}: {}",
                e.key, e.problem
            ))
        })?;
    let force_lowpass = controller.force_sensor.as_ref().and_then(|fs| {
        (fs.lowpass_hz > 0.0).then(|| {
            format!(
                "order {} at {} Hz on the sensed force (H and J^T f see its output)",
                fs.lowpass_order.unwrap_or(2),
                num(fs.lowpass_hz)
            )
        })
    });
    let mut axes = Vec::new();
    for (name, a) in &controller.axes {
        let Some(i) = PLANAR2_AXES.iter().position(|n| n == name) else {
            return Err(BadInput(format!(
                "{controller_source}: controller.axes.{name}: unknown axis: the planar arm \
                 has axes {}",
                PLANAR2_AXES.join(" and ")
            ))
            .into());
        };
        let spec = AxisSpec::new(a.kp_per_s2, a.kv_per_s, &a.h_num, &a.h_den);
        let lp = SampledLoop {
            force_filter,
            ..SampledLoop::new(controller.period_s, controller.discretization, m_eff[i])
                .with_delays(timing.torque_delay_cycles, timing.sensor_delay_cycles)
                .with_torque_delay(timing.torque_delay_cycles as f64 + timing.torque_delay_fraction)
        };
        let report = if *name == CONTACT_AXIS {
            analyze_axis_sampled(&spec, &env, &lp, &EXTRA_DELAYS, Some(stop))
        } else {
            analyze_axis_sampled_free(&spec, &env, &lp, &EXTRA_DELAYS)
        }
        .map_err(|e| -> anyhow::Error {
            if e == AnalysisError::Cancelled {
                anyhow!("tdyn analyze: {e}")
            } else {
                BadInput(format!(
                    "{controller_source}: controller.axes.{name} (period_s = {}): {e}",
                    controller.period_s
                ))
                .into()
            }
        })?;
        axes.push(AxisAnalysis {
            name: name.clone(),
            spec,
            report,
            sampled: lp,
        });
    }
    Ok(Analysis {
        controller_source,
        environment_source,
        env,
        period_s: controller.period_s,
        discretization: controller.discretization,
        timing,
        contact_pose_m,
        contact_pose_source,
        axes,
        force_lowpass,
    })
}

/// The lightest pose of the task's scripted path in scenario `text` (its controller and task
/// validated as the controller does, the stability check aside), the time there and the
/// smallest effective masses over the path; `None` when the file is no whole scenario.
fn path_pose(file: &str, text: &str, model: &TwoLinkParams) -> Option<([f64; 2], f64, [f64; 2])> {
    let mut doc: toml::Table = toml::from_str(text).ok()?;
    doc.get_mut("controller")?
        .as_table_mut()?
        .insert("allow_unstable".into(), true.into());
    let lenient = toml::to_string(&doc).ok()?;
    let v = tdyn_controller::Validated::from_text(file, &lenient).ok()?;
    let d = v.meta.duration_s;
    let (pose, t) = stability::lightest_pose_m(model, &v.task, d, 1).ok()?;
    let m = stability::path_contact_mass_kg(model, &v.task, d).ok()?;
    Some((pose, t, m))
}

/// Effective mass of the arm at the contact along each task axis `[y, z]`,
/// `1 / (J M^-1 J^T)_ii`, of `model` (the controller's, as the law uses it) with the tip at
/// `tip_m` on the elbow-up branch. The start position of the task is where the paper's arm
/// meets the surface.
pub fn contact_mass_kg(model: &TwoLinkParams, tip_m: [f64; 2]) -> Result<[f64; 2], String> {
    // The controller's start-up check uses the same function.
    tdyn_controller::config::stability::contact_mass_kg(model, tip_m)
}

/// [`contact_mass_kg`] of the built-in paper scenario: its controller model at its task start.
pub(crate) fn paper_contact_mass_kg() -> Result<[f64; 2]> {
    let file = "<built-in paper scenario>";
    let c = controller_of(file, PAPER_SCENARIO)?
        .ok_or_else(|| anyhow!("the built-in scenario has no [controller]"))?;
    let (pose, _) = contact_pose(file, PAPER_SCENARIO, None)?;
    let model = c
        .model
        .planar()
        .ok_or_else(|| anyhow!("{file}: the built-in scenario's arm is the planar one"))?;
    contact_mass_kg(model, pose).map_err(|e| anyhow!("{file}: {e}"))
}

/// The cycles of torque delay the configured timing produces, and why (see
/// plant-sim/src/bridge.rs: a real-time plant applies the newest torque at its next tick, over
/// the coming period of simulated time).
pub fn timing_delay_cycles(
    clock: Clock,
    tick: Tick,
    torque_timing: TorqueTiming,
) -> (usize, &'static str) {
    match (clock, torque_timing) {
        (Clock::Realtime, TorqueTiming::Period) => {
            return (
                0,
                "torque_timing = period: the real-time plant applies whatever came within the \
                 period over all of it (the idealisation: the arm never feels the latency)",
            );
        }
        (Clock::Realtime, TorqueTiming::NextTick) => {
            return (
                1,
                "torque_timing = next_tick: the real-time plant applies the answer to state k \
                 from its next tick, over period k + 1 (a SYNC-driven drive)",
            );
        }
        _ => {}
    }
    match (clock, tick) {
        (Clock::Lockstep, _) => (
            0,
            "lockstep plant: it publishes state k, waits for the torque answering k and holds \
             it over the next period",
        ),
        (Clock::Realtime, Tick::State) => (
            0,
            "tick = state: each state releases a cycle and the answer reaches the plant within \
             the period, where the plant applies it from its arrival (torque_timing = \
             arrival): the reaction time, a fraction of a cycle that only a run measures, is \
             not included (tdyn run prints the bound at the measured end to end)",
        ),
        (Clock::Realtime, Tick::Locked) => (
            0,
            "tick = locked: the controller's clock is phase-locked to release just after each \
             state, and its answer reaches the plant before the plant's next tick, which holds \
             it over the coming period (a state later than the lock's grace adds a cycle)",
        ),
        (Clock::Realtime, Tick::Timer) => (
            1,
            "tick = timer against a free-running real-time plant that applies each torque from \
             its arrival (torque_timing = arrival): the answer comes anywhere within the period \
             by the two clocks' phase, so one cycle is assumed (a late cycle adds more; tdyn \
             run prints the bound at the measured end to end)",
        ),
    }
}

fn timing(
    args: &AnalyzeArgs,
    plant: Option<&PlantPart>,
    plant_file: &str,
    controller: &ControllerConfig,
) -> Result<Timing> {
    let clock = args
        .plant_clock
        .or(plant.and_then(|p| p.clock))
        .unwrap_or_default();
    let tick = args.tick.unwrap_or(controller.tick);
    let torque_timing = match plant.and_then(|p| p.torque_timing.as_deref()) {
        None | Some("arrival") => TorqueTiming::Arrival,
        Some("next_tick") => TorqueTiming::NextTick,
        Some("period") => TorqueTiming::Period,
        Some(other) => {
            return Err(BadInput(format!(
                "{plant_file} plant.torque_timing = {other:?}: give \"arrival\", \"next_tick\" or \"period\""
            ))
            .into());
        }
    };
    let (timing_delay, why) = timing_delay_cycles(clock, tick, torque_timing);
    let mut source = vec![
        if args.plant_clock.is_some() {
            "--plant-clock".to_string()
        } else if plant.and_then(|p| p.clock).is_some() {
            format!("{plant_file} plant.clock")
        } else {
            "the default plant clock (realtime)".to_string()
        },
        if args.tick.is_some() {
            "--tick".to_string()
        } else {
            "controller.tick".to_string()
        },
    ];
    let mut study = |flag: Option<u32>, key: &str, file_value: Option<u32>| -> Result<usize> {
        let (v, from) = match (flag, file_value) {
            (Some(v), _) => (
                v,
                format!("--{}", key.replace("_cycles", "").replace('_', "-")),
            ),
            (None, Some(v)) => (v, format!("{plant_file} plant.{key}")),
            (None, None) => return Ok(0),
        };
        if v > MAX_DELAY_CYCLES {
            return Err(BadInput(format!(
                "{from} = {v}: the plant's delay study option takes 0 to {MAX_DELAY_CYCLES} cycles"
            ))
            .into());
        }
        source.push(from);
        Ok(v as usize)
    };
    let plant_torque = study(
        args.torque_delay,
        "torque_delay_cycles",
        plant.and_then(|p| p.torque_delay_cycles),
    )?;
    let plant_sensor = study(
        args.sensor_delay,
        "sensor_delay_cycles",
        plant.and_then(|p| p.sensor_delay_cycles),
    )?;
    // plant.torque_delay_s, resolved to the plant's substep as the plant applies it.
    let delay_s = plant.and_then(|p| p.torque_delay_s).unwrap_or(0.0);
    if !(delay_s.is_finite()
        && (0.0..=MAX_DELAY_CYCLES as f64 * controller.period_s).contains(&delay_s))
    {
        return Err(BadInput(format!(
            "{plant_file} plant.torque_delay_s = {delay_s}: the plant's delay study option takes 0 to {} s",
            MAX_DELAY_CYCLES as f64 * controller.period_s
        ))
        .into());
    }
    let substeps = plant
        .and_then(|p| p.substeps.as_ref())
        .and_then(toml::Value::as_integer)
        .filter(|n| *n > 0);
    let delay_s_cycles = match substeps {
        Some(n) => {
            let step_s = controller.period_s / n as f64;
            tdyn_plant_sim::physics::config::substeps_of(delay_s, step_s) as f64 / n as f64
        }
        None => delay_s / controller.period_s,
    };
    if delay_s > 0.0 {
        source.push(format!("{plant_file} plant.torque_delay_s"));
    }
    let (total_whole, fraction) =
        tdyn_analysis::sampled::split_cycles((timing_delay + plant_torque) as f64 + delay_s_cycles);
    let mut reason = format!("{timing_delay} from the timing ({why})");
    if delay_s > 0.0 {
        let _ = write!(
            reason,
            ", plus {} from the plant's torque_delay_s study option ({} s, resolved to the substep)",
            num(delay_s_cycles),
            num(delay_s)
        );
    }
    if plant_torque > 0 {
        let _ = write!(
            reason,
            ", plus {plant_torque} from the plant's torque delay study option"
        );
    }
    if plant_sensor > 0 {
        let _ = write!(
            reason,
            "; force readings {plant_sensor} cycle(s) old from the plant's sensor delay study \
             option"
        );
    }
    Ok(Timing {
        plant_clock: clock.name(),
        tick: tick.name(),
        timing_delay_cycles: timing_delay,
        plant_torque_delay_cycles: plant_torque,
        plant_sensor_delay_cycles: plant_sensor,
        torque_timing: torque_timing.name(),
        plant_torque_delay_s_cycles: delay_s_cycles,
        torque_delay_cycles: total_whole,
        torque_delay_fraction: fraction,
        sensor_delay_cycles: plant_sensor,
        reason,
        source: source.join(", "),
    })
}

/// The tip position the effective masses are taken at: the task's start position (`[task]
/// start_x_m` of the controller's file, else of --scenario, else the built-in paper task).
fn contact_pose(
    controller_source: &str,
    controller_text: &str,
    scenario: Option<&(String, String)>,
) -> Result<([f64; 2], String)> {
    let mut candidates = vec![(controller_source, controller_text)];
    if let Some((f, t)) = scenario {
        candidates.push((f.as_str(), t.as_str()));
    }
    for (file, text) in candidates {
        let part: TaskFilePart = parse_toml(file, text)
            .map_err(|e| BadInput(format!("{} (in the [task] table): {}", e.file, e.message)))?;
        if let Some(task) = part.task {
            if task.start_x_m.len() != 2 || task.start_x_m.iter().any(|v| !v.is_finite()) {
                return Err(BadInput(format!(
                    "{file}: task.start_x_m = {:?}: give the start position as [y, z] in m",
                    task.start_x_m
                ))
                .into());
            }
            return Ok((
                [task.start_x_m[0], task.start_x_m[1]],
                format!("{file} [task] start_x_m"),
            ));
        }
    }
    let part: TaskFilePart =
        parse_toml("<built-in paper scenario>", PAPER_SCENARIO).map_err(|e| anyhow!("{e}"))?;
    let start = part
        .task
        .map(|t| t.start_x_m)
        .filter(|v| v.len() == 2)
        .ok_or_else(|| anyhow!("the built-in paper scenario has no [task] start_x_m"))?;
    Ok((
        [start[0], start[1]],
        "the built-in paper scenario's [task] start_x_m (no [task] in the files given)".into(),
    ))
}

fn read(path: Option<&Path>) -> Result<(String, String)> {
    read_scenario_text(path).map_err(|e| BadInput(e.to_string()).into())
}

/// The `[controller]` table of `text`, if any.
fn controller_of(file: &str, text: &str) -> Result<Option<ControllerConfig>> {
    let part: ControllerPart = parse_toml(file, text).map_err(|e| {
        BadInput(format!(
            "{}{} (in the [controller] table): {}",
            e.file,
            e.line.map_or(String::new(), |l| format!(":{l}")),
            e.message
        ))
    })?;
    Ok(part.controller)
}

/// The `[plant]` keys `tdyn analyze` reads, if the file has a `[plant]` table.
fn plant_of(file: &str, text: &str) -> Result<Option<PlantPart>> {
    let part: PlantFilePart = parse_toml(file, text).map_err(|e| {
        BadInput(format!(
            "{}{} (in the [plant] table): {}",
            e.file,
            e.line.map_or(String::new(), |l| format!(":{l}")),
            e.message
        ))
    })?;
    Ok(part.plant)
}

/// Checks an environment against the ranges the analysis accepts; `name` says where each
/// value came from (a flag or a key).
fn check_environment(env: &Environment, name: impl Fn(&str) -> String) -> Result<()> {
    for (key, v, max, unit) in [
        ("ke", env.ke_n_per_m, KE_MAX_N_PER_M, "N/m"),
        ("ce", env.ce_ns_per_m, CE_MAX_NS_PER_M, "N s/m"),
        ("me", env.me_kg, ME_MAX_KG, "kg"),
    ] {
        // 0, or 1e-6 up: a subnormal stiffness means 0 and only breaks the root finding.
        if !(v.is_finite() && (v == 0.0 || (1e-6..=max).contains(&v))) {
            return Err(BadInput(format!(
                "{} {v:?}: the environment must be 0 or a number from 1e-6 to {max:e} {unit} \
                 (the paper's environment is passive; beyond that the analysis means nothing)",
                name(key)
            ))
            .into());
        }
    }
    Ok(())
}

/// `E(s)`: --scenario's `[plant.environment]`, else the config file's, else its
/// `[controller.expected_environment]`; then the flags.
fn environment(
    args: &AnalyzeArgs,
    plant: Option<&PlantPart>,
    plant_file: &str,
    controller_source: &str,
    controller: &ControllerConfig,
) -> Result<(Environment, String)> {
    let all_flags = args.ke.is_some() && args.ce.is_some() && args.me.is_some();
    let from_plant = match plant.and_then(|p| p.environment.as_ref()) {
        Some(env) => {
            env.validate()
                .map_err(|e| BadInput(format!("{plant_file}: plant.environment.{e}")))?;
            let env = Environment {
                me_kg: env.mass_kg,
                ce_ns_per_m: env.damping_ns_per_m,
                ke_n_per_m: env.stiffness_n_per_m,
            };
            check_environment(&env, |k| {
                let key = match k {
                    "ke" => "stiffness_n_per_m",
                    "ce" => "damping_ns_per_m",
                    _ => "mass_kg",
                };
                format!("{plant_file}: plant.environment.{key} =")
            })?;
            Some((env, format!("{plant_file} [plant.environment]")))
        }
        None => None,
    };
    let scenario_given = args.scenario.is_some();
    let (mut env, mut source) = match from_plant {
        Some(found) => found,
        None if scenario_given && all_flags => (Environment::default(), String::new()),
        None if scenario_given => {
            return Err(BadInput(format!(
                "{plant_file}: no [plant.environment] table: give a scenario file with one \
                 (stiffness_n_per_m, damping_ns_per_m, mass_kg, ...), or all of --ke, \
                 --ce and --me"
            ))
            .into());
        }
        None => {
            let e = &controller.expected_environment;
            let env = Environment {
                me_kg: e.mass_kg,
                ce_ns_per_m: e.damping_ns_per_m,
                ke_n_per_m: e.stiffness_n_per_m,
            };
            check_environment(&env, |k| {
                let key = match k {
                    "ke" => "stiffness_n_per_m",
                    "ce" => "damping_ns_per_m",
                    _ => "mass_kg",
                };
                format!("{controller_source}: controller.expected_environment.{key} =")
            })?;
            (
                env,
                format!("{controller_source} [controller.expected_environment]"),
            )
        }
    };
    let mut flags = Vec::new();
    for (flag, value, slot) in [
        ("--ke", args.ke, &mut env.ke_n_per_m),
        ("--ce", args.ce, &mut env.ce_ns_per_m),
        ("--me", args.me, &mut env.me_kg),
    ] {
        if let Some(v) = value {
            *slot = v;
            flags.push(flag);
        }
    }
    check_environment(&env, |k| format!("--{k}"))?;
    if !flags.is_empty() {
        source = if all_flags {
            "flags --ke --ce --me".to_string()
        } else {
            format!("{source}, overridden by {}", flags.join(" "))
        };
    }
    Ok((env, source))
}

fn all_stable(a: &Analysis) -> bool {
    a.axes
        .iter()
        .all(|x| x.report.stable_free && x.report.stable_continuous && x.report.stable_discrete)
}

// ---------------------------------------------------------------------------------------
// Text

/// A number for people: 6 significant digits, exponent form outside 1e-3..1e5, no trailing
/// zeros.
pub(crate) fn num(x: f64) -> String {
    num_sig(x, 6)
}

/// [`num`] with `sig` significant digits.
pub(crate) fn num_sig(x: f64, sig: usize) -> String {
    let sig = sig.max(1);
    if x == 0.0 {
        return "0".to_string();
    }
    if !x.is_finite() {
        return x.to_string();
    }
    let a = x.abs();
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{x:.prec$e}", prec = sig - 1);
        let (mantissa, exp) = s.split_once('e').unwrap_or((&s, "0"));
        return format!("{}e{exp}", trim_zeros(mantissa));
    }
    let decimals = (sig as i32 - 1 - a.log10().floor() as i32).max(0) as usize;
    trim_zeros(&format!("{x:.decimals$}")).to_string()
}

/// An axis tick: [`num`], with the rounding noise of a tick at zero (`2.8e-17`) shown as 0.
fn tick(v: f64) -> String {
    if v.abs() < 1e-10 {
        "0".to_string()
    } else {
        num(v)
    }
}

fn trim_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

/// Roots as `a, b ± cj, ...`, conjugate pairs folded, slowest (closest to the imaginary
/// axis) first; `extra` appends a note per root or pair.
pub(crate) fn roots_text(roots: &[[f64; 2]], extra: impl Fn([f64; 2]) -> String) -> String {
    let mut upper: Vec<[f64; 2]> = roots.iter().copied().filter(|r| r[1] >= 0.0).collect();
    let lower = roots.iter().filter(|r| r[1] < 0.0).count();
    let paired = lower == upper.iter().filter(|r| r[1] > 0.0).count();
    if !paired {
        upper = roots.to_vec();
    }
    upper.sort_by(|a, b| b[0].total_cmp(&a[0]).then(a[1].total_cmp(&b[1])));
    if upper.is_empty() {
        return "none".to_string();
    }
    upper
        .iter()
        .map(|&[re, im]| {
            let z = if im == 0.0 {
                num(re)
            } else if paired {
                format!("{} ± {}j", num(re), num(im.abs()))
            } else {
                format!(
                    "{}{}{}j",
                    num(re),
                    if im < 0.0 { "-" } else { "+" },
                    num(im.abs())
                )
            };
            z + &extra([re, im])
        })
        .collect::<Vec<_>>()
        .join(", ")
}

pub(crate) fn poly_text(c: &[f64]) -> String {
    let n = c.len();
    let mut out = String::new();
    for (i, &v) in c.iter().enumerate() {
        if v == 0.0 {
            continue;
        }
        let p = n - 1 - i;
        let mag = v.abs();
        let coef = if mag == 1.0 && p > 0 {
            String::new()
        } else {
            num(mag) + if p > 0 { " " } else { "" }
        };
        let var = match p {
            0 => String::new(),
            1 => "s".to_string(),
            _ => format!("s^{p}"),
        };
        if out.is_empty() {
            out = format!("{}{coef}{var}", if v < 0.0 { "-" } else { "" });
        } else {
            let _ = write!(out, " {} {coef}{var}", if v < 0.0 { "-" } else { "+" });
        }
    }
    if out.is_empty() { "0".to_string() } else { out }
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "unbounded".to_string(), num)
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "NO" }
}

fn tracking_text(a: &AxisAnalysis) -> String {
    let h_zero = a.spec.num.iter().all(|v| *v == 0.0);
    let words = match a.report.tracking {
        Tracking::Force => {
            "force: H has a pole at s = 0 (Theorem 3.1, Fact 3.1b), so S_fx(0) = S_ff(0) = 0 \
             and the force error vanishes in steady state for step inputs"
        }
        Tracking::Position if h_zero => {
            "position: H = 0, a pure position axis: S_xx = S_xf = 0, the position error \
             vanishes and the contact force is not controlled"
        }
        Tracking::Position => {
            "position: H has a zero at s = 0 (Theorem 3.1, Fact 3.1a), so S_xx(0) = S_xf(0) = 0 \
             and the position error vanishes in steady state for step inputs"
        }
        Tracking::None => {
            "none: H has neither a pole nor a zero at s = 0 (Theorem 3.1), so both the \
             position and the force error settle at non-zero values"
        }
    };
    if a.report.stable_continuous {
        words.to_string()
    } else {
        format!("{words}; but the contact loop is unstable, so the theorem does not apply")
    }
}

fn ke_text(bound: Option<f64>, given: f64, search_max: f64) -> String {
    match bound {
        None => format!(
            "unbounded (stable up to {} N/m, the search limit)",
            num(search_max)
        ),
        Some(0.0) => "none (unstable for every K_E at or below the given one)".into(),
        Some(k) if k < given => format!("{} N/m (below the given K_E: unstable here)", num(k)),
        Some(k) if given > 0.0 => format!("{} N/m ({}x the given K_E)", num(k), num(k / given)),
        Some(k) => format!("{} N/m", num(k)),
    }
}

fn cycles(n: usize) -> String {
    if n == 1 {
        "1 cycle".to_string()
    } else {
        format!("{n} cycles")
    }
}

/// The torque delay assumed, whole or not.
fn torque_cycles(tm: &Timing) -> String {
    if tm.torque_delay_fraction == 0.0 {
        cycles(tm.torque_delay_cycles)
    } else {
        format!(
            "{} cycles",
            num(tm.torque_delay_cycles as f64 + tm.torque_delay_fraction)
        )
    }
}

fn human(a: &Analysis) -> String {
    let mut o = String::new();
    let e = a.env;
    let hz = 1.0 / a.period_s;
    let method = match a.discretization {
        Discretization::Tustin => "tustin",
        Discretization::Zoh => "zoh",
    };
    let tm = &a.timing;
    let _ = writeln!(o, "tdyn analyze: controller from {}", a.controller_source);
    let _ = writeln!(
        o,
        "  environment E(s) = {}: K_E = {} N/m, C_E = {} N s/m, M_E = {} kg (from {})",
        poly_text(&[e.me_kg, e.ce_ns_per_m, e.ke_n_per_m]),
        num(e.ke_n_per_m),
        num(e.ce_ns_per_m),
        num(e.me_kg),
        a.environment_source
    );
    let _ = writeln!(
        o,
        "  sampled at {} Hz (T = {} s), H discretized by {method}; the loop as it runs: the \
         arm's contact mode on its effective mass, the held J^T f_s, exact between samples",
        num(hz),
        num(a.period_s)
    );
    if let Some(lp) = &a.force_lowpass {
        let _ = writeln!(o, "  force low-pass in the loop: {lp}");
    }
    let _ = writeln!(
        o,
        "  delay assumed: torque {}, sensor {}: {} (plant clock {}, tick {}, torque timing {}; from {})",
        torque_cycles(tm),
        cycles(tm.sensor_delay_cycles),
        tm.reason,
        tm.plant_clock,
        tm.tick,
        tm.torque_timing,
        tm.source
    );
    let _ = writeln!(
        o,
        "  contact pose ({}, {}) m (from {}), the controller's arm model",
        num(a.contact_pose_m[0]),
        num(a.contact_pose_m[1]),
        a.contact_pose_source
    );
    for x in &a.axes {
        let r = &x.report;
        let h = if x.spec.num.iter().all(|v| *v == 0.0) {
            "0 (pure position axis)".to_string()
        } else {
            format!(
                "({}) / ({})",
                poly_text(&x.spec.num),
                poly_text(&x.spec.den)
            )
        };
        let _ = writeln!(o);
        let _ = writeln!(
            o,
            "axis {}: G(s) = {}, H(s) = {h}",
            x.name,
            poly_text(&[1.0, x.spec.kv, x.spec.kp])
        );
        let _ = writeln!(
            o,
            "  free roots (G = 0)         {}   stable: {}",
            roots_text(&r.free_roots, |_| String::new()),
            yes(r.stable_free)
        );
        let _ = writeln!(
            o,
            "  contact roots (Eq. 10)     {}   stable: {}",
            roots_text(&r.continuous_roots, |_| String::new()),
            yes(r.stable_continuous)
        );
        let _ = writeln!(
            o,
            "  effective mass at the contact m_eff = {} kg (1 / (J M^-1 J^T)_{}{})",
            r.m_eff_kg.map_or_else(|| "infinite".to_string(), num),
            x.name,
            x.name
        );
        let _ = writeln!(
            o,
            "  sampled poles (z-plane)    {}",
            roots_text(&r.discrete_poles, |[re, im]| format!(
                " (|z| {})",
                num(re.hypot(im))
            ))
        );
        let _ = writeln!(
            o,
            "    inside unit circle: {} (largest |z| = {}), stable sampled: {}",
            yes(r.stable_discrete),
            num(r.discrete_spectral_radius),
            yes(r.stable_discrete)
        );
        let _ = writeln!(o, "  tracking: {}", tracking_text(x));
        let _ = writeln!(
            o,
            "  sensitivity (Eq. 9)  {:>12} {:>12} {:>14}",
            "DC", "H-inf", "peak [rad/s]"
        );
        let s = &r.sensitivity;
        for (label, v) in [
            ("S_xx [m/m]", s.s_xx),
            ("S_xf [m/N]", s.s_xf),
            ("S_fx [N/m]", s.s_fx),
            ("S_ff [N/N]", s.s_ff),
        ] {
            let SensitivitySummary {
                dc,
                hinf,
                peak_rad_s,
            } = v;
            let _ = writeln!(
                o,
                "    {label:<16} {:>12} {:>12} {:>14}",
                opt(dc),
                opt(hinf),
                opt(peak_rad_s)
            );
        }
        let _ = writeln!(
            o,
            "  max stable K_E   continuous (Eq. 10): {}",
            ke_text(
                r.max_stable_ke_continuous,
                e.ke_n_per_m,
                tdyn_analysis::contact::KE_SEARCH_MAX
            )
        );
        if !r.environment_along_axis {
            let _ = writeln!(
                o,
                "                   sampled: no environment along {} (the surface is \
                 frictionless, f_{} = 0): the free loop above, whatever K_E",
                x.name, x.name
            );
        }
        for b in r
            .max_stable_ke_by_extra_delay
            .iter()
            .filter(|_| r.environment_along_axis)
        {
            let label = match b.extra_torque_delay_cycles {
                0 => "sampled, as assumed:".to_string(),
                n => format!("sampled, +{}:", cycles(n)),
            };
            let _ = writeln!(
                o,
                "                   {label:<21}{} (torque delay {}, sensor {})",
                ke_text(b.max_stable_ke, e.ke_n_per_m, r.ke_search_max_n_per_m),
                b.torque_delay_cycles,
                b.sensor_delay_cycles
            );
        }
    }
    let _ = writeln!(o);
    let _ = writeln!(o, "{}", verdict(a, method, hz));
    o
}

fn verdict(a: &Analysis, method: &str, hz: f64) -> String {
    let tm = &a.timing;
    let delay = format!(
        "torque delay {}, sensor delay {}",
        torque_cycles(tm),
        cycles(tm.sensor_delay_cycles)
    );
    let mut problems = Vec::new();
    for x in &a.axes {
        let r = &x.report;
        if !r.stable_free {
            problems.push(format!(
                "axis {} in free motion (G has a root in the right half-plane or on the axis)",
                x.name
            ));
        }
        if !r.stable_continuous {
            problems.push(format!("axis {} in contact (continuous time)", x.name));
        }
        if !r.stable_discrete {
            problems.push(format!(
                "axis {} sampled at {} Hz with {delay} (largest |z| = {})",
                x.name,
                num(hz),
                num(r.discrete_spectral_radius)
            ));
        }
    }
    if problems.is_empty() {
        format!(
            "verdict: stable: every axis is stable in free motion and in contact with this \
             environment, in continuous time and sampled at {} Hz ({method}, {delay})",
            num(hz)
        )
    } else {
        format!(
            "verdict: UNSTABLE: {}; do not run this configuration against this environment \
             (exit code {EXIT_UNSTABLE})",
            problems.join("; ")
        )
    }
}

// ---------------------------------------------------------------------------------------
// Plots

/// Writes the plots of every axis with `H != 0`; returns the files written.
fn write_plots(a: &Analysis, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| {
        BadInput(format!(
            "cannot create the plot folder {}: {e}",
            dir.display()
        ))
    })?;
    let mut written = Vec::new();
    for x in &a.axes {
        let l = ContactLoop::new(&x.spec, &a.env)
            .map_err(|e| BadInput(format!("axis {}: {e}", x.name)))?;
        if l.is_position_axis() {
            continue;
        }
        let bode_path = dir.join(format!("bode_{}.png", x.name));
        bode_plot(&l, x, &bode_path)
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("cannot draw {}", bode_path.display()))?;
        written.push(bode_path);
        let loop_path = dir.join(format!("loop_{}.png", x.name));
        loop_plot(&l, x, &loop_path)
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("cannot draw {}", loop_path.display()))?;
        written.push(loop_path);
        let step_path = dir.join(format!("step_{}.png", x.name));
        step_plot(&l, x, &step_path)
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("cannot draw {}", step_path.display()))?;
        written.push(step_path);
    }
    Ok(written)
}

type PlotResult = Result<(), Box<dyn std::error::Error>>;

fn span(vals: impl Iterator<Item = f64>, pad: f64, min_span: f64) -> (f64, f64) {
    let (lo, hi) = vals
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let mid = 0.5 * (lo + hi);
    let half = (0.5 * (hi - lo)).max(0.5 * min_span) * (1.0 + 2.0 * pad);
    (mid - half, mid + half)
}

fn env_caption(env: &Environment) -> String {
    format!(
        "K_E = {} N/m, C_E = {} N s/m, M_E = {} kg",
        num(env.ke_n_per_m),
        num(env.ce_ns_per_m),
        num(env.me_kg)
    )
}

/// `bode_<axis>.png`: `|S(jw)|` in dB of the four sensitivities, one panel each.
fn bode_plot(l: &ContactLoop, x: &AxisAnalysis, path: &Path) -> PlotResult {
    register_font();
    let root = BitMapBackend::new(path, (1400, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!(
            "Sensitivities of axis {} (Eq. 9), {}",
            x.name,
            env_caption(l.environment())
        ),
        ("sans-serif", 28),
    )?;
    let s = l.sensitivities();
    let sum = &x.report.sensitivity;
    let panels: [(&str, &str, &TransferFunction, SensitivitySummary, RGBColor); 4] = [
        (
            "S_xx",
            "position error / position input [m/m]",
            &s.s_xx,
            sum.s_xx,
            BLUE,
        ),
        (
            "S_xf",
            "position error / force input [m/N]",
            &s.s_xf,
            sum.s_xf,
            RGBColor(0, 140, 0),
        ),
        (
            "S_fx",
            "force error / position input [N/m]",
            &s.s_fx,
            sum.s_fx,
            RED,
        ),
        (
            "S_ff",
            "force error / force input [N/N]",
            &s.s_ff,
            sum.s_ff,
            RGBColor(150, 0, 150),
        ),
    ];
    let (w_lo, w_hi) = BODE_RANGE_RAD_S;
    for ((name, what, tf, summary, color), area) in
        panels.into_iter().zip(root.split_evenly((2, 2)))
    {
        let pts: Vec<(f64, f64)> = bode(tf, w_lo, w_hi, 600)
            .into_iter()
            .filter(|(_, db)| db.is_finite())
            .collect();
        let (lo, hi) = span(pts.iter().map(|p| p.1), 0.06, 6.0);
        let mut chart = ChartBuilder::on(&area)
            .caption(format!("{name}: {what}"), ("sans-serif", 22))
            .margin(15)
            .margin_right(30)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d((w_lo..w_hi).log_scale(), lo..hi)?;
        chart
            .configure_mesh()
            .x_desc("frequency w [rad/s]")
            .y_desc(format!("|{name}(jw)| [dB]"))
            .x_label_formatter(&|w| num(*w))
            .y_label_formatter(&|v| tick(*v))
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .draw()?;
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
            .label(format!("|{name}(jw)|"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        if let (Some(peak), Some(w)) = (summary.hinf, summary.peak_rad_s)
            && peak > 0.0
            && (w_lo..=w_hi).contains(&w)
        {
            let db = 20.0 * peak.log10();
            chart
                .draw_series(std::iter::once(Circle::new((w, db), 6, BLACK.filled())))?
                .label(format!(
                    "peak {} dB at {} rad/s",
                    num_sig(db, 4),
                    num_sig(w, 4)
                ))
                .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.filled()));
        }
        crate::plots::legend(&mut chart, SeriesLabelPosition::LowerRight, 16)?;
    }
    root.present()?;
    Ok(())
}

/// Gain and phase margins of an open loop sampled over ascending frequencies `(w, L(jw))`:
/// `(phase margin [deg] at the gain crossover [rad/s], gain margin [dB] at the phase
/// crossover [rad/s])`, each `None` when the curve has no such crossing.
type Margins = (Option<(f64, f64)>, Option<(f64, f64)>);

fn margins(pts: &[(f64, f64, f64)]) -> Margins {
    // pts: (w, |L| dB, unwrapped phase deg)
    let mut pm = None;
    let mut gm = None;
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        if pm.is_none() && a.1 >= 0.0 && b.1 < 0.0 {
            let f = a.1 / (a.1 - b.1);
            let phase = a.2 + f * (b.2 - a.2);
            pm = Some((180.0 + phase, a.0 + f * (b.0 - a.0)));
        }
        // A crossing of -180 (mod 360) from above.
        let k = ((a.2 + 180.0) / 360.0).floor();
        let line = -180.0 + 360.0 * k;
        if gm.is_none() && a.2 >= line && b.2 < line {
            let f = (a.2 - line) / (a.2 - b.2);
            gm = Some((-(a.1 + f * (b.1 - a.1)), a.0 + f * (b.0 - a.0)));
        }
    }
    (pm, gm)
}

/// `loop_<axis>.png`: the contact loop's open loop `L = E N / (G D)` (Eq. 10 broken at the
/// force), magnitude and phase, without delay and with the delay the verdict assumes as
/// `e^{-s tau}` (`tau` = the torque delay plus half a period for the hold), with the gain
/// and phase margins of each: the frequency-domain view of the sampled verdict (an
/// approximation up to the Nyquist frequency; the verdict is the sampled model's poles).
fn loop_plot(l: &ContactLoop, x: &AxisAnalysis, path: &Path) -> PlotResult {
    register_font();
    let lp = &x.sampled;
    let tau = (lp.torque_delay() + 0.5) * lp.period_s;
    let nyquist = std::f64::consts::PI / lp.period_s;
    let (w_lo, w_hi) = (BODE_RANGE_RAD_S.0, nyquist);
    let (g, d, e, n) = (l.g().clone(), l.h().den, l.e().clone(), l.h().num);
    let curve = |delay_s: f64| -> Vec<(f64, f64, f64)> {
        let mut out: Vec<(f64, f64, f64)> = Vec::with_capacity(1200);
        let mut last_phase: Option<f64> = None;
        for i in 0..1200 {
            let w = w_lo * (w_hi / w_lo).powf(i as f64 / 1199.0);
            let s = C64::new(0.0, w);
            let lw =
                e.eval(s) * n.eval(s) / (g.eval(s) * d.eval(s)) * C64::new(0.0, -w * delay_s).exp();
            let db = 20.0 * lw.norm().log10();
            let mut ph = lw.arg().to_degrees();
            if let Some(p) = last_phase {
                while ph - p > 180.0 {
                    ph -= 360.0;
                }
                while ph - p < -180.0 {
                    ph += 360.0;
                }
            }
            last_phase = Some(ph);
            if db.is_finite() && ph.is_finite() {
                out.push((w, db, ph));
            }
        }
        out
    };
    let free = curve(0.0);
    let delayed = curve(tau);
    let (m_free, m_del) = (margins(&free), margins(&delayed));
    let root = BitMapBackend::new(path, (1300, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!(
            "Axis {}: open contact loop L = E N / (G D), {}; delay {} cycles + T/2 hold = {} ms as e^(-s tau)",
            x.name,
            env_caption(l.environment()),
            num(lp.torque_delay()),
            num_sig(tau * 1e3, 4)
        ),
        ("sans-serif", 19),
    )?;
    let panels = root.split_evenly((2, 1));
    let fmt_m = |m: Margins| {
        format!(
            "phase margin {}, gain margin {}",
            m.0.map_or("- (no gain crossover)".into(), |(pm, w)| format!(
                "{} deg at {} rad/s",
                num_sig(pm, 3),
                num_sig(w, 4)
            )),
            m.1.map_or("- (no phase crossover)".into(), |(gm, w)| format!(
                "{} dB at {} rad/s",
                num_sig(gm, 3),
                num_sig(w, 4)
            ))
        )
    };
    let blue = RGBColor(30, 90, 200);
    let orange = RGBColor(230, 120, 0);
    let (lo, hi) = span(free.iter().chain(&delayed).map(|p| p.1), 0.05, 20.0);
    let mut chart = ChartBuilder::on(&panels[0])
        .caption("magnitude |L(jw)|", ("sans-serif", 20))
        .margin(15)
        .margin_right(30)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d((w_lo..w_hi).log_scale(), lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("frequency w [rad/s] (to the Nyquist frequency pi/T)")
        .y_desc("|L(jw)| [dB]")
        .x_label_formatter(&|w| num(*w))
        .y_label_formatter(&|v| tick(*v))
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    crate::plots::line(
        &mut chart,
        free.iter().map(|p| (p.0, p.1)),
        blue,
        2,
        &format!("no delay: {}", fmt_m(m_free)),
    )?;
    crate::plots::line(
        &mut chart,
        delayed.iter().map(|p| (p.0, p.1)),
        orange,
        2,
        &format!("with the delay: {}", fmt_m(m_del)),
    )?;
    crate::plots::line(&mut chart, [(w_lo, 0.0), (w_hi, 0.0)], BLACK, 1, "0 dB")?;
    crate::plots::legend(&mut chart, SeriesLabelPosition::LowerLeft, 15)?;
    let (plo, phi) = span(
        free.iter().chain(&delayed).map(|p| p.2).chain([-180.0]),
        0.05,
        90.0,
    );
    let mut chart = ChartBuilder::on(&panels[1])
        .caption("phase of L(jw)", ("sans-serif", 20))
        .margin(15)
        .margin_right(30)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d((w_lo..w_hi).log_scale(), plo..phi)?;
    chart
        .configure_mesh()
        .x_desc("frequency w [rad/s]")
        .y_desc("phase [deg]")
        .x_label_formatter(&|w| num(*w))
        .y_label_formatter(&|v| tick(*v))
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    crate::plots::line(
        &mut chart,
        free.iter().map(|p| (p.0, p.2)),
        blue,
        2,
        "no delay",
    )?;
    crate::plots::line(
        &mut chart,
        delayed.iter().map(|p| (p.0, p.2)),
        orange,
        2,
        "with the delay",
    )?;
    crate::plots::line(
        &mut chart,
        [(w_lo, -180.0), (w_hi, -180.0)],
        BLACK,
        1,
        "-180 deg",
    )?;
    for (m, c) in [(m_free, blue), (m_del, orange)] {
        if let Some((pm, w)) = m.0 {
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(w, -180.0), (w, -180.0 + pm)],
                c.stroke_width(4),
            )))?;
        }
    }
    crate::plots::legend(&mut chart, SeriesLabelPosition::LowerLeft, 15)?;
    root.present()?;
    Ok(())
}

/// A time span that shows the response settle (8 time constants of the slowest root), or
/// grow (when a root is unstable), within 1 ms .. 60 s.
fn step_span_s(roots: &[[f64; 2]]) -> f64 {
    let slowest = roots
        .iter()
        .filter(|r| r[0] < 0.0)
        .map(|r| -r[0])
        .fold(f64::INFINITY, f64::min);
    let growth = roots.iter().map(|r| r[0]).fold(0.0, f64::max);
    let mut t = if slowest.is_finite() {
        8.0 / slowest
    } else {
        1.0
    };
    if growth > 0.0 {
        t = t.min(6.0 / growth);
    }
    t.clamp(1e-3, 60.0)
}

/// Shortens `t_end_s` to twice the 1 % settling time of the force in `resp` (roots that `N`
/// cancels, like the paper's -20, -20, leave no trace in the response, so the roots alone
/// overstate the span). Keeps `t_end_s` when the force has not settled by then.
fn settled_span_s(resp: &StepResponse, t_end_s: f64) -> f64 {
    let f = &resp.f_n;
    let Some(&last) = f.last() else {
        return t_end_s;
    };
    let (lo, hi) = f
        .iter()
        .fold((0.0f64, 0.0f64), |(l, h), v| (l.min(*v), h.max(*v)));
    let band = 0.01 * (hi - lo).max(f64::MIN_POSITIVE);
    let outside = f.iter().rposition(|v| (v - last).abs() > band);
    match outside {
        Some(i) if i + 1 < f.len() => (2.0 * resp.t_s[i + 1]).clamp(1e-3, t_end_s),
        Some(_) => t_end_s,
        None => t_end_s,
    }
}

/// `step_<axis>.png`: force and position after a step of [`STEP_FORCE_N`] in `f_d`.
fn step_plot(l: &ContactLoop, x: &AxisAnalysis, path: &Path) -> PlotResult {
    register_font();
    let t_long = step_span_s(&x.report.continuous_roots);
    let probe = l.step_response(StepInput::ForceDesired, STEP_FORCE_N, t_long, 4000)?;
    let t_end = settled_span_s(&probe, t_long);
    let resp = l.step_response(StepInput::ForceDesired, STEP_FORCE_N, t_end, 1500)?;
    // The loop that runs: sampled, with its delay (the verdict is this loop's).
    let lp = &x.sampled;
    let samples = ((t_end / lp.period_s).ceil() as usize).clamp(2, 200_000);
    let sampled = if x.report.environment_along_axis {
        l.sampled_step_response(lp, STEP_FORCE_N, samples).ok()
    } else {
        None
    };
    let root = BitMapBackend::new(path, (1300, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!(
            "Axis {}: step of f_d to {} N at t = 0 ({})",
            x.name,
            num(STEP_FORCE_N),
            env_caption(l.environment())
        ),
        ("sans-serif", 22),
    )?;
    let panels = root.split_evenly((2, 1));
    // A growing sampled response is shown to 3 |f_d|, where it leaves the frame.
    let cap = 3.0 * STEP_FORCE_N.abs();
    let (f_lo, f_hi) = span(
        resp.f_n
            .iter()
            .copied()
            .chain(
                sampled
                    .iter()
                    .flat_map(|s| s.f_n.iter().map(|f| f.clamp(-cap, cap))),
            )
            .chain([0.0, STEP_FORCE_N]),
        0.05,
        1e-6,
    );
    let delay = lp.torque_delay();
    let mut chart = ChartBuilder::on(&panels[0])
        .caption(
            format!(
                "sensed force: continuous loop, and the sampled loop as it runs (T = {} s, torque delay {} cycles, m_eff = {} kg){}",
                num(lp.period_s),
                num(delay),
                num_sig(lp.m_eff_kg, 4),
                if x.report.stable_discrete {
                    ""
                } else {
                    ": UNSTABLE"
                }
            ),
            ("sans-serif", 17),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..t_end, f_lo..f_hi)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc("force [N] (push < 0)")
        .y_label_formatter(&|v| tick(*v))
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    crate::plots::line(
        &mut chart,
        resp.t_s.iter().copied().zip(resp.f_n.iter().copied()),
        BLUE,
        3,
        "continuous loop (Eq. 10)",
    )?;
    if let Some(s) = &sampled {
        let orange = RGBColor(230, 120, 0);
        // Held between samples: the force the law reads.
        let held: Vec<(f64, f64)> = s
            .t_s
            .iter()
            .zip(&s.f_n)
            .flat_map(|(t, f)| {
                let f = f.clamp(-2.0 * cap, 2.0 * cap);
                [(*t, f), (*t + lp.period_s, f)]
            })
            .filter(|(t, _)| *t <= t_end)
            .collect();
        crate::plots::line(
            &mut chart,
            held,
            orange,
            2,
            &format!(
                "sampled loop, read at each sample ({} cycles of torque delay)",
                num(delay)
            ),
        )?;
    }
    crate::plots::line(
        &mut chart,
        [(0.0, STEP_FORCE_N), (t_end, STEP_FORCE_N)],
        RED,
        1,
        "desired f_d",
    )?;
    crate::plots::legend(&mut chart, SeriesLabelPosition::UpperRight, 16)?;
    let mm = 1000.0;
    let (x_lo, x_hi) = span(resp.x_m.iter().map(|v| v * mm).chain([0.0]), 0.05, 1e-9);
    let mut chart = ChartBuilder::on(&panels[1])
        .caption(
            "tool position x (from the contact point, into the surface < 0)",
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..t_end, x_lo..x_hi)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc("position x [mm]")
        .y_label_formatter(&|v| tick(*v))
        .label_style(("sans-serif", 16))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    chart
        .draw_series(LineSeries::new(
            resp.t_s
                .iter()
                .copied()
                .zip(resp.x_m.iter().map(|v| v * mm)),
            RGBColor(0, 140, 0).stroke_width(2),
        ))?
        .label("x")
        .legend(|(x, y)| {
            PathElement::new(
                vec![(x, y), (x + 20, y)],
                RGBColor(0, 140, 0).stroke_width(2),
            )
        });
    crate::plots::legend(&mut chart, SeriesLabelPosition::UpperRight, 16)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn num_is_short_and_readable() {
        assert_eq!(num(0.0), "0");
        assert_eq!(num(-20.0000000001), "-20");
        assert_eq!(num(1e6), "1e6");
        assert_eq!(num(1.5e-6), "1.5e-6");
        assert_eq!(num(226.27417), "226.274");
        assert_eq!(num(0.98019), "0.98019");
    }

    #[test]
    fn roots_text_folds_conjugates() {
        let r = [[-80.0, 240.0], [-80.0, -240.0], [-20.0, 0.0], [-20.0, 0.0]];
        assert_eq!(roots_text(&r, |_| String::new()), "-20, -20, -80 ± 240j");
    }

    #[test]
    fn poly_text_skips_zero_terms() {
        assert_eq!(poly_text(&[1.0, 160.0, 0.0]), "s^2 + 160 s");
        assert_eq!(poly_text(&[0.0, 0.0, 1e6]), "1e6");
        assert_eq!(poly_text(&[2.0, -3.0, 1.0]), "2 s^2 - 3 s + 1");
    }
}
