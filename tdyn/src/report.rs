//! What a run shows: `run.csv`, the figures of `summary.json`, and the result table. The
//! paper's planar arm here (its `run.csv` and figures, and the surface figures any arm gets over
//! a profile); an arm's Cartesian task in [`crate::arm_report`].

use std::io::Write;
use std::path::Path;

use serde::Serialize;
use tdyn_controller::config::ArmSpec;
use tdyn_controller::core::task::Task;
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
            ControllerMode::from_wire(u32::from(r.mode)).name(),
            r.state_seq
        )?;
    }
    out.flush()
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
        }
        out.push_str(&format!(
            "  plant: {} cycles, {} missed torques (longest run {}), {} safe-torque cycles\n",
            pl.cycles, pl.missed_torques, pl.max_consecutive_missed, pl.safe_cycles
        ));
    }
    for w in &c.rt_warnings {
        out.push_str(&format!("  note: {w}\n"));
    }
    out
}
