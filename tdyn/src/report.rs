//! What a run shows: `run.csv`, the figures of `summary.json`, and the result table. The
//! paper's planar arm here (its `run.csv` and figures, and the surface figures any arm gets over
//! a profile); an arm's Cartesian task in [`crate::arm_report`].

use std::io::Write;
use std::path::Path;

use serde::Serialize;
use tdyn_controller::config::ArmSpec;
use tdyn_controller::core::task::{Task, TaskSpec};
use tdyn_controller::{LoopSummary, RunRecord, Validated};
use tdyn_plant_sim::bridge::PlantSummary;
use tdyn_plant_sim::config::ValidatedPlant;
use tdyn_plant_sim::physics::{EnvironmentConfig, SurfaceConfig};
use tdyn_protocol::{ControllerMode, Figures};

use crate::arm_report::{self, ArmContext, ArmFigures};

/// Writes `run.csv`: one row per control cycle. Physics only (no timing columns), so two
/// lockstep runs give byte-identical files.
pub fn write_csv(record: &RunRecord, env: &EnvironmentConfig, path: &Path) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(
        out,
        "t_s,y_m,z_m,y_d_m,z_d_m,f_y_n,f_z_n,f_d_y_n,f_d_z_n,tau1_nm,tau2_nm,q1_rad,q2_rad,qd1_rad_s,qd2_rad_s,z_s_m,h_z,mode,state_seq"
    )?;
    for r in &record.rows {
        writeln!(
            out,
            "{:.4},{:.9},{:.9},{:.9},{:.9},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{},{}",
            r.t_s,
            r.x_m[0],
            r.x_m[1],
            r.x_d_m[0],
            r.x_d_m[1],
            r.f_n[0],
            r.f_n[1],
            r.f_d_n[0],
            r.f_d_n[1],
            r.tau_nm[0],
            r.tau_nm[1],
            r.q_rad[0],
            r.q_rad[1],
            r.qd_rad_s[0],
            r.qd_rad_s[1],
            surface_height(env, r.x_m[0]).unwrap_or(f64::NAN),
            r.h_out[1],
            mode_cell(r),
            r.state_seq
        )?;
    }
    out.flush()
}

/// Spans `[start, end]` of task time [s] over which `pred` holds for consecutive rows.
pub fn spans(
    rows: &[tdyn_controller::RecordRow],
    pred: impl Fn(&tdyn_controller::RecordRow) -> bool,
) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = Vec::new();
    let mut open: Option<f64> = None;
    let mut last_t = 0.0;
    for r in rows {
        match (pred(r), open) {
            (true, None) => open = Some(r.t_s),
            (false, Some(t0)) => {
                out.push([t0, r.t_s]);
                open = None;
            }
            _ => {}
        }
        last_t = r.t_s;
    }
    if let Some(t0) = open {
        out.push([t0, last_t]);
    }
    out
}

/// The spans of safe mode (rows whose mode is `safe`).
pub fn safe_spans(record: &RunRecord) -> Vec<[f64; 2]> {
    spans(&record.rows, |r| r.mode == ControllerMode::Safe as u8)
}

/// The task's force channel: the task axis with the largest force the task commands, if it
/// exceeds 1 N (or N m), with that force's size.
fn force_channel(task: &Task, rows: &[tdyn_controller::RecordRow]) -> Option<(usize, f64)> {
    (0..task.axes())
        .map(|k| {
            (
                k,
                rows.iter()
                    .map(|r| task.at(r.t_s).f_n[k].abs())
                    .fold(0.0, f64::max),
            )
        })
        .filter(|(_, f)| *f > 1.0)
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// Whether row `r` pushes on channel `k` with at least 5 % of the force the task commands
/// there (`fd`; a contact's force has the commanded one's sign).
fn pushing(r: &tdyn_controller::RecordRow, k: usize, fd: f64) -> bool {
    r.f_n[k] * fd.signum() >= 0.05 * fd.abs()
}

/// The spans, from 0.5 s after the first contact, in which the task commanded its full contact
/// force (within 1 %: not its ramps, not the lift-off) but the tool pushed with less than 5 %
/// of it: it had lost contact. Judged
/// against the task's own set-point, not the one a contact supervisor made of it (which is
/// zero while it approaches or after it gave up).
pub fn lost_contact_spans(record: &RunRecord, task: &Task) -> Vec<[f64; 2]> {
    let Some((k, f_max)) = force_channel(task, &record.rows) else {
        return Vec::new();
    };
    let commanded = |r: &tdyn_controller::RecordRow| {
        let fd = task.at(r.t_s).f_n[k];
        (fd.abs() >= 0.99 * f_max).then_some(fd)
    };
    let Some(first) = record
        .rows
        .iter()
        .position(|r| commanded(r).is_some_and(|fd| pushing(r, k, fd)))
    else {
        return Vec::new();
    };
    // The impact's bounce is the impact criterion's business: from 0.5 s after first contact
    // (as the settled force error).
    let settled_from = record.rows[first].t_s + 0.5;
    let first = first
        + record.rows[first..]
            .iter()
            .position(|r| r.t_s >= settled_from)
            .unwrap_or(record.rows.len() - first);
    spans(&record.rows[first..], |r| {
        commanded(r).is_some_and(|fd| !pushing(r, k, fd))
    })
}

/// Whether the tool ever pushed with 5 % of the task's contact force while it was commanded.
fn contact_seen(record: &RunRecord, task: &Task) -> bool {
    force_channel(task, &record.rows).is_some_and(|(k, f_max)| {
        record.rows.iter().any(|r| {
            let fd = task.at(r.t_s).f_n[k];
            fd.abs() >= 0.5 * f_max && pushing(r, k, fd)
        })
    })
}

/// One criterion of `[task.spec]`, judged.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Criterion {
    /// The key of `[task.spec]`.
    pub key: String,
    /// Its limit.
    pub limit: f64,
    /// What the run measured (`None`: it could not be measured, e.g. no contact).
    pub value: Option<f64>,
    /// `value <= limit`.
    pub pass: bool,
    /// Why it failed, or what it measured over.
    pub note: String,
}

/// The verdict of a run against its `[task.spec]`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Verdict {
    /// Every criterion passed.
    pub in_spec: bool,
    /// One per key of `[task.spec]`.
    pub criteria: Vec<Criterion>,
}

/// Judges `summary` (and the record it came from) against `spec`.
pub fn verdict(spec: &TaskSpec, summary: &Summary, record: &RunRecord, task: &Task) -> Verdict {
    let p = summary.physics.as_ref();
    let a = summary.arm.as_ref();
    let settled = |b: Option<f64>, af: Option<f64>| match (b, af) {
        (Some(x), Some(y)) => Some(x.max(y)),
        (x, y) => x.or(y),
    };
    let rows = record.rows.len().max(1) as f64;
    let safe_rows = record
        .rows
        .iter()
        .filter(|r| r.mode == ControllerMode::Safe as u8)
        .count() as f64;
    let lost = &summary.lost_contact_spans_s;
    let contact_seen = contact_seen(record, task);
    let criteria = spec
        .criteria()
        .into_iter()
        .map(|(key, limit)| {
            let (value, what) = match key {
                "max_settled_force_error_n" => (
                    a.map_or_else(
                        || {
                            p.and_then(|p| {
                                settled(p.settled_error_before_n, p.settled_error_after_n)
                            })
                        },
                        |a| settled(a.settled_error_before_n, a.settled_error_after_n),
                    ),
                    "no settled contact phase (no contact?)",
                ),
                "max_transient_force_error_n" => (
                    a.map_or_else(
                        || p.and_then(|p| p.slope_worst_error_n),
                        |a| a.slide_worst_error_n,
                    ),
                    "no slope or slide in contact (no contact?)",
                ),
                "max_impact_n" => (
                    a.map_or_else(
                        || p.and_then(|p| p.contact_s.map(|_| p.impact_peak_n)),
                        |a| a.impact_peak_n,
                    ),
                    "no contact, so no impact",
                ),
                "max_final_position_error_m" => (
                    a.map_or_else(
                        || p.map(|p| p.final_position_error_m),
                        |a| a.final_position_error_m,
                    ),
                    "no final position",
                ),
                "max_safe_share" => (Some(safe_rows / rows), ""),
                "max_lost_contact_s" => (
                    contact_seen.then(|| lost.iter().map(|s| s[1] - s[0]).fold(0.0, f64::max)),
                    "the tool never pushed with the commanded force",
                ),
                _ => (None, "unknown criterion"),
            };
            let pass = value.is_some_and(|v| v <= limit);
            let note = match value {
                None => format!("not measured: {what}"),
                Some(v) if v > limit => format!("{v:.4} exceeds the limit {limit}"),
                Some(_) => String::new(),
            };
            Criterion {
                key: key.to_string(),
                limit,
                value,
                pass,
                note,
            }
        })
        .collect::<Vec<_>>();
    Verdict {
        in_spec: criteria.iter().all(|c| c.pass),
        criteria,
    }
}

/// The spec lines of the result table.
fn verdict_lines(v: &Verdict, out: &mut String) {
    out.push_str(&format!(
        "  spec ([task.spec]): {}
",
        if v.in_spec { "in spec" } else { "OUT OF SPEC" }
    ));
    for c in &v.criteria {
        out.push_str(&format!(
            "    {:<28} <= {:<10} {:>12}  {}{}
",
            c.key,
            c.limit,
            c.value.map_or("-".to_string(), |v| format!("{v:.4}")),
            if c.pass { "pass" } else { "FAIL" },
            if c.note.is_empty() {
                String::new()
            } else {
                format!(" ({})", c.note)
            }
        ));
    }
}

/// The `mode` cell of a run.csv row: the controller mode, with `+repeat` when the cycle ran
/// on the joint state of the row before (`REPEATED_STATE`: no new state came for its
/// release; its `t_s` is still one period or more after the row before).
pub fn mode_cell(r: &tdyn_controller::RecordRow) -> String {
    let mode = ControllerMode::from_wire(u32::from(r.mode)).name();
    if r.flags & tdyn_protocol::command_flags::REPEATED_STATE != 0 {
        format!("{mode}+repeat")
    } else {
        mode.to_string()
    }
}

/// Height of the surface under `y`, `None` where there is no surface.
pub fn surface_height(env: &EnvironmentConfig, y_m: f64) -> Option<f64> {
    (y_m >= env.y_min_m && y_m <= env.y_max_m).then(|| env.surface.height_m(y_m))
}

/// Physics figures of a run over a surface profile (the paper's claims, in numbers).
#[derive(Debug, Clone, Serialize, Default, PartialEq)]
pub struct PhysicsFigures {
    /// First time the tip touches the surface [s].
    pub contact_s: Option<f64>,
    /// Largest |f_z| within 0.5 s after first contact [N] (the impact).
    pub impact_peak_n: f64,
    /// Largest |f_z - f_d_z| on the flat before the slope, from 0.5 s after contact [N].
    pub settled_error_before_n: Option<f64>,
    /// The same as a fraction of |f_d|.
    pub settled_error_before_rel: Option<f64>,
    /// Largest |f_z - f_d_z| while the tip is over the slope [N].
    pub slope_worst_error_n: Option<f64>,
    /// The same as a fraction of |f_d|.
    pub slope_worst_error_rel: Option<f64>,
    /// Largest |f_z - f_d_z| on the flat after the slope, from 0.5 s after leaving it until
    /// the lift-off begins [N].
    pub settled_error_after_n: Option<f64>,
    /// The same as a fraction of |f_d|.
    pub settled_error_after_rel: Option<f64>,
    /// Largest |f_z| after the lift-off ended [N] (should be 0: free space).
    pub force_after_liftoff_n: Option<f64>,
    /// Tip height at the end [m].
    pub final_z_m: f64,
    /// Desired height at the end [m].
    pub final_z_d_m: f64,
    /// Tip position error |x_d - x| at the end [m] (both axes).
    pub final_position_error_m: f64,
}

/// Times that split the paper task into phases (from the scenario's task).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phases {
    /// Force setpoint of the contact phase [N] (negative: pushing down).
    pub f_contact_n: f64,
    /// When the lift-off ramp starts [s].
    pub liftoff_start_s: f64,
    /// When it ends [s].
    pub liftoff_end_s: f64,
}

/// The contact force and the lift-off of the task's force channel `axis` (the normal axis):
/// the lift-off is its change that ends at `end_s` (the task's last change), found by
/// stepping back one `period_s` at a time. The planar arm's normal axis is channel 1 (`z`).
pub fn phases_on_axis(task: &Task, axis: usize, end_s: f64, period_s: f64) -> Phases {
    let sp0 = task.at(0.0);
    let end = end_s;
    if (task.at(end).f_n[axis] - sp0.f_n[axis]).abs() < 1e-9 {
        // The force setpoint never changes: no lift-off phase.
        return Phases {
            f_contact_n: sp0.f_n[axis],
            liftoff_start_s: f64::INFINITY,
            liftoff_end_s: 0.0,
        };
    }
    let mut start = end;
    let step = period_s;
    let f_end = task.at(end).f_n[axis];
    while start > 0.0 && (task.at(start - step).f_n[axis] - f_end).abs() > 1e-9 {
        start -= step;
        if (task.at(start).f_n[axis] - sp0.f_n[axis]).abs() < 1e-9 {
            break;
        }
    }
    Phases {
        f_contact_n: sp0.f_n[axis],
        liftoff_start_s: start,
        liftoff_end_s: end,
    }
}

/// A surface profile as the figures see it: the level `offset_m + z_s(s)` along the surface's
/// normal, where the profile coordinate `s` lies within `range_m` (free space elsewhere).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileView {
    /// The profile `z_s(s)`.
    pub surface: SurfaceConfig,
    /// Where the surface exists along `s` [m].
    pub range_m: (f64, f64),
    /// Level of the plane the profile sits on [m] (0 for the paper's surface).
    pub offset_m: f64,
    /// Sign of a pushing normal force (-1: pushing down on a floor is `f_z < 0`).
    pub push_sign: f64,
}

impl ProfileView {
    /// The paper's environment: the surface over `y_min <= y <= y_max`, pushing is `f_z < 0`.
    pub fn planar(env: &EnvironmentConfig) -> ProfileView {
        ProfileView {
            surface: env.surface,
            range_m: (env.y_min_m, env.y_max_m),
            offset_m: 0.0,
            push_sign: -1.0,
        }
    }

    /// Level of the surface at profile coordinate `s`, `None` where there is no surface.
    pub fn level_m(&self, s_m: f64) -> Option<f64> {
        (s_m >= self.range_m.0 && s_m <= self.range_m.1)
            .then(|| self.offset_m + self.surface.height_m(s_m))
    }
}

/// One row as the surface figures see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackRow {
    /// Task time [s].
    pub t_s: f64,
    /// Profile coordinate of the tool [m] (`y` for the paper).
    pub along_m: f64,
    /// Height of the tool along the surface's normal [m].
    pub height_m: f64,
    /// Sensed normal force [N].
    pub f_n: f64,
    /// Desired normal force [N].
    pub f_d_n: f64,
}

/// Computes the paper's figures from the planar arm's record.
pub fn physics_figures(record: &RunRecord, env: &EnvironmentConfig, ph: &Phases) -> PhysicsFigures {
    let rows: Vec<TrackRow> = record
        .rows
        .iter()
        .map(|r| TrackRow {
            t_s: r.t_s,
            along_m: r.x_m[0],
            height_m: r.x_m[1],
            f_n: r.f_n[1],
            f_d_n: r.f_d_n[1],
        })
        .collect();
    let mut fig = surface_figures(&rows, &ProfileView::planar(env), ph);
    if let Some(last) = record.rows.last() {
        fig.final_z_m = last.x_m[1];
        fig.final_z_d_m = last.x_d_m[1];
        fig.final_position_error_m =
            ((last.x_d_m[0] - last.x_m[0]).powi(2) + (last.x_d_m[1] - last.x_m[1]).powi(2)).sqrt();
    }
    fig
}

/// Largest value, `None` for none.
pub fn max_of(it: impl Iterator<Item = f64>) -> Option<f64> {
    it.fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
}

/// The force figures over a surface profile (the final position is the caller's).
pub fn surface_figures(rows: &[TrackRow], view: &ProfileView, ph: &Phases) -> PhysicsFigures {
    let mut fig = PhysicsFigures::default();
    // Contact: a pushing force while the tip is at or below the surface (a static load alone
    // also gives a force, but not there).
    let contact = rows
        .iter()
        .find(|r| {
            r.f_n * view.push_sign > 0.0
                && view
                    .level_m(r.along_m)
                    .is_some_and(|zs| r.height_m <= zs + 1e-6)
        })
        .map(|r| r.t_s);
    fig.contact_s = contact;
    // Relative errors only mean something against a real force setpoint.
    let fd = ph.f_contact_n.abs();
    let rel = |e: f64| (fd > 1.0).then_some(e / fd);
    let s = &view.surface;
    let err = |r: &TrackRow| (r.f_n - r.f_d_n).abs();
    if let Some(tc) = contact {
        fig.impact_peak_n = rows
            .iter()
            .filter(|r| r.t_s >= tc && r.t_s <= tc + 0.5)
            .map(|r| r.f_n.abs())
            .fold(0.0, f64::max);
        let before = max_of(
            rows.iter()
                .filter(|r| {
                    r.t_s >= tc + 0.5 && r.along_m < s.step_start_y_m && r.t_s < ph.liftoff_start_s
                })
                .map(err),
        );
        fig.settled_error_before_n = before;
        fig.settled_error_before_rel = before.and_then(rel);
        let on_slope = max_of(
            rows.iter()
                .filter(|r| {
                    r.along_m >= s.step_start_y_m
                        && r.along_m <= s.step_end_y_m
                        && r.t_s < ph.liftoff_start_s
                })
                .map(err),
        );
        fig.slope_worst_error_n = on_slope;
        fig.slope_worst_error_rel = on_slope.and_then(rel);
        let left_slope = rows
            .iter()
            .find(|r| r.along_m > s.step_end_y_m)
            .map(|r| r.t_s);
        if let Some(tl) = left_slope {
            let after = max_of(
                rows.iter()
                    .filter(|r| r.t_s >= tl + 0.5 && r.t_s < ph.liftoff_start_s)
                    .map(err),
            );
            fig.settled_error_after_n = after;
            fig.settled_error_after_rel = after.and_then(rel);
        }
    }
    fig.force_after_liftoff_n = max_of(
        rows.iter()
            .filter(|r| r.t_s >= ph.liftoff_end_s)
            .map(|r| r.f_n.abs()),
    );
    fig
}

/// Which report a run gets, chosen by both sides' configurations: the paper's planar arm
/// against the paper's planar plant keeps the paper's `run.csv` and figures; every other pair
/// (an arm from a URDF file on either side) gets the arm report.
#[derive(Debug, Clone)]
pub enum RunKind {
    /// The paper's planar arm and surface.
    Paper {
        /// The plant's environment.
        env: EnvironmentConfig,
        /// The task's contact force and lift-off.
        phases: Phases,
    },
    /// An arm's Cartesian task.
    Arm(Box<ArmContext>),
}

impl RunKind {
    /// The report for controller `ctrl` against plant `plant`.
    pub fn of(ctrl: &Validated, plant: &ValidatedPlant) -> RunKind {
        match (&ctrl.arm, plant.planar()) {
            (ArmSpec::Planar { .. }, Some(sim)) => RunKind::Paper {
                env: sim.environment,
                phases: phases_on_axis(
                    &ctrl.task,
                    1,
                    ctrl.task.settled_after_s(),
                    ctrl.raw.period_s,
                ),
            },
            _ => RunKind::Arm(Box::new(ArmContext::new(ctrl, plant))),
        }
    }

    /// Writes `run.csv`.
    pub fn write_csv(&self, record: &RunRecord, path: &Path) -> std::io::Result<()> {
        match self {
            RunKind::Paper { env, .. } => write_csv(record, env, path),
            RunKind::Arm(ctx) => arm_report::write_csv(ctx, record, path),
        }
    }

    /// The figures: the paper's (over a surface profile) and the arm task's.
    pub fn figures(&self, record: &RunRecord) -> (Option<PhysicsFigures>, Option<ArmFigures>) {
        match self {
            RunKind::Paper { env, phases } => (Some(physics_figures(record, env, phases)), None),
            RunKind::Arm(ctx) => (
                arm_report::profile_figures(ctx, record),
                Some(arm_report::figures(ctx, record)),
            ),
        }
    }
}

/// The whole `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// `realtime` or `lockstep`.
    pub plant_clock: String,
    /// `timer` or `state`.
    pub tick: String,
    /// The paper's figures, for a run over a surface profile (the paper's arm and surface, or
    /// a table with a profile).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub physics: Option<PhysicsFigures>,
    /// The figures of an arm's Cartesian task (a URDF arm: press, slide, lift-off).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm: Option<ArmFigures>,
    /// Controller loop figures.
    pub controller: LoopSummary,
    /// Plant figures (end-to-end latency, missed torques).
    pub plant: Option<PlantSummary>,
    /// Simulated time over wall time of the controller loop.
    pub speed_vs_realtime: f64,
    /// Rows in run.csv.
    pub rows: usize,
    /// The contact loop at the delay the run implies (the measured end to end).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delay_margin: Option<crate::sweep::predict::DelayMargin>,
    /// How the run ended: the controller's `task_done`, `stopped`, `plant_lost` or
    /// `bound_elsewhere`, or `killed_by_signal_<n>` / `exit_<code>` when its record has no
    /// summary.
    pub ended: String,
    /// The controller wrote its summary at the end (false: it was killed, and the outputs
    /// cover the rows it had recorded).
    pub record_complete: bool,
    /// Task-time spans `[start, end]` [s] in safe mode.
    pub safe_spans_s: Vec<[f64; 2]>,
    /// Task-time spans [s] after first contact in which the tool had lost contact while a
    /// contact force was commanded.
    pub lost_contact_spans_s: Vec<[f64; 2]>,
    /// The verdict against `[task.spec]` (`None`: the scenario states no spec).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verdict: Option<Verdict>,
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn fmt_opt(v: Option<f64>, unit: &str, rel: Option<f64>) -> String {
    match (v, rel) {
        (Some(v), Some(r)) => format!("{v:.2} {unit} ({:.2} %)", r * 100.0),
        (Some(v), None) => format!("{v:.2} {unit}"),
        _ => "-".to_string(),
    }
}

fn fig_row(name: &str, f: &Figures) -> String {
    if f.count == 0 {
        return format!("  {name:<22} {:>9}", "-");
    }
    format!(
        "  {name:<22} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1}   (n = {})",
        us(f.min_ns),
        us(f.p50_ns),
        us(f.p99_ns),
        us(f.p999_ns),
        us(f.max_ns),
        f.count
    )
}

/// The paper's physics lines of the table.
fn physics_lines(p: &PhysicsFigures, out: &mut String) {
    out.push_str(&format!(
        "    first contact               {}\n",
        p.contact_s.map_or("-".into(), |t| format!("t = {t:.3} s"))
    ));
    out.push_str(&format!(
        "    peak force at impact        {:.1} N\n",
        p.impact_peak_n
    ));
    out.push_str(&format!(
        "    settled force error before  {}\n",
        fmt_opt(p.settled_error_before_n, "N", p.settled_error_before_rel)
    ));
    out.push_str(&format!(
        "    worst force error on slope  {}\n",
        fmt_opt(p.slope_worst_error_n, "N", p.slope_worst_error_rel)
    ));
    out.push_str(&format!(
        "    settled force error after   {}\n",
        fmt_opt(p.settled_error_after_n, "N", p.settled_error_after_rel)
    ));
    out.push_str(&format!(
        "    force after lift-off        {}\n",
        fmt_opt(p.force_after_liftoff_n, "N", None)
    ));
    out.push_str(&format!(
        "    final tip height            {:.4} m (desired {:.4} m)\n",
        p.final_z_m, p.final_z_d_m
    ));
}

/// The result table printed at the end of `tdyn run`.
pub fn table(s: &Summary) -> String {
    let c = &s.controller;
    let mut out = String::new();
    out.push_str(&format!(
        "\nResult of scenario {:?} (plant clock {}, tick {}, {} cycles, {:.1}x real time)\n",
        s.scenario, s.plant_clock, s.tick, c.cycles, s.speed_vs_realtime
    ));
    if let Some(a) = &s.arm {
        out.push_str(&arm_report::lines(a));
    }
    if let Some(p) = &s.physics {
        out.push_str(if s.arm.is_some() {
            "  over the surface profile (the paper's figures)\n"
        } else {
            "  physics\n"
        });
        physics_lines(p, &mut out);
    }
    out.push_str("  loop\n");
    out.push_str(&format!(
        "    deadline misses {} (longest run {}), stale cycles {}, safe-mode entries {}, torque interventions {}\n",
        c.deadline_misses,
        c.max_consecutive_misses,
        c.stale_cycles,
        c.safe_entries,
        c.saturated + c.rate_limited + c.non_finite_torques
    ));
    if let Some(pl) = s.plant.as_ref().filter(|_| s.plant_clock != "lockstep") {
        // Which tick ran and the latency it gave, in one line (the rows below have the rest;
        // in lockstep nothing waits on a clock, so there is no latency to speak of).
        let lock = c.lock.as_ref().map_or(String::new(), |l| {
            format!(
                " (phase-locked in {:.1} % of {} releases, wake-up lead {:.0} us)",
                100.0 * l.locked_releases as f64 / l.releases.max(1) as f64,
                l.releases,
                us(l.lead_ns)
            )
        });
        out.push_str(&format!(
            "    tick {}: end to end p50 {:.1} us, p99 {:.1} us{lock}\n",
            s.tick,
            us(pl.end_to_end.p50_ns),
            us(pl.end_to_end.p99_ns)
        ));
    }
    out.push_str(&format!(
        "  {:<22} {:>9} {:>9} {:>9} {:>9} {:>9}  [us]\n",
        "timing", "min", "p50", "p99", "p99.9", "max"
    ));
    // In lockstep nothing waits on a clock: wake-up latency, the age of a sample and the
    // end-to-end time measure nothing there, so only the compute time is shown.
    let lockstep = s.plant_clock == "lockstep";
    if !lockstep {
        out.push_str(&fig_row("wake-up latency", &c.wake_latency));
        out.push('\n');
    }
    out.push_str(&fig_row("compute", &c.compute));
    out.push('\n');
    if !lockstep {
        out.push_str(&fig_row("sample age at use", &c.sample_age));
        out.push('\n');
    }
    if let Some(pl) = &s.plant {
        if !lockstep {
            out.push_str(&fig_row("end to end", &pl.end_to_end));
            out.push('\n');
            if let Some(m) = &s.delay_margin {
                out.push_str(&m.lines());
            }
        }
        out.push_str(&format!(
            "  plant: {} cycles, {} missed torques (longest run {}), {} safe-torque cycles\n",
            pl.cycles, pl.missed_torques, pl.max_consecutive_missed, pl.safe_cycles
        ));
    }
    for w in &c.rt_warnings {
        out.push_str(&format!("  note: {w}\n"));
    }
    if !s.safe_spans_s.is_empty() || !s.lost_contact_spans_s.is_empty() {
        let total = |v: &[[f64; 2]]| v.iter().map(|s| s[1] - s[0]).sum::<f64>();
        out.push_str(&format!(
            "  safe mode: {} span(s), {:.3} s; lost contact: {} span(s), {:.3} s\n",
            s.safe_spans_s.len(),
            total(&s.safe_spans_s),
            s.lost_contact_spans_s.len(),
            total(&s.lost_contact_spans_s)
        ));
    }
    if let Some(v) = &s.verdict {
        verdict_lines(v, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use tdyn_controller::RecordRow;

    fn row(t_s: f64, mode: ControllerMode, flags: u32) -> RecordRow {
        RecordRow {
            t_s,
            mode: mode as u8,
            flags,
            ..RecordRow::default()
        }
    }

    #[test]
    fn spans_cover_consecutive_rows_and_a_repeat_is_marked() {
        let rows: Vec<RecordRow> = (0..10)
            .map(|k| {
                let m = if (3..6).contains(&k) || k == 9 {
                    ControllerMode::Safe
                } else {
                    ControllerMode::Run
                };
                row(k as f64 * 1e-3, m, 0)
            })
            .collect();
        let rec = RunRecord {
            rows,
            ..RunRecord::default()
        };
        // A span runs from its first safe row to the next run row (or the last row).
        let t = |k: usize| rec.rows[k].t_s;
        assert_eq!(safe_spans(&rec), vec![[t(3), t(6)], [t(9), t(9)]]);
        let r = row(0.0, ControllerMode::Run, 0);
        assert_eq!(mode_cell(&r), "run");
        let r = row(
            0.0,
            ControllerMode::Safe,
            tdyn_protocol::command_flags::REPEATED_STATE,
        );
        assert_eq!(mode_cell(&r), "safe+repeat");
    }
}
