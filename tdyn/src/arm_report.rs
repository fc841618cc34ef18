//! What the run of an arm's Cartesian task shows (an arm from a URDF file, or any arm against
//! a URDF plant): `run.csv` with world-frame columns every arm has and per-joint columns for
//! any number of joints, the figures of a press task (approach, press, slide, lift-off), and
//! their lines in the result table.
//!
//! The phases come from the task, never from fixed times ([`ArmPhases`]): the **normal axis**
//! is the linear task axis with the largest commanded force, the **slide** is the position
//! segment(s) of another linear axis while that force is held, the **lift-off** is the
//! normal force's last ramp when it ends at zero.

use std::io::Write;
use std::path::Path;

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use serde::Serialize;
use tdyn_controller::config::ArmSpec;
use tdyn_controller::config::schema::FrameName;
use tdyn_controller::core::cartesian::CartesianAxis;
use tdyn_controller::core::task::{Setpoint, Task};
use tdyn_controller::core::types::MAX_JOINTS;
use tdyn_controller::{RecordRow, RunRecord, Validated};
use tdyn_model::{Arm, Joints, UrdfArm};
use tdyn_plant_sim::config::{PlantKind, ValidatedPlant};
use tdyn_plant_sim::physics::{EnvironmentConfig, PlaneConfig};

use crate::report::{
    Phases, PhysicsFigures, ProfileView, TrackRow, max_of, phases_on_axis, surface_figures,
};

/// How long after an event (first contact, the slide's end) the force counts as settled [s]
/// (as the paper's figures: the contact loop's slowest roots are at -20 1/s).
pub const SETTLE_S: f64 = 0.5;

/// How long after first contact the impact peak is looked for [s].
pub const IMPACT_WINDOW_S: f64 = 0.5;

/// The environment as the report sees it: the plane `n . x = height` with an optional profile
/// (the plant's `[plant.table]`, or the planar plant's surface).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Table {
    normal: Vector3<f64>,
    height_m: f64,
    profile: Option<(Vector3<f64>, ProfileView)>,
}

fn unit(v: [f64; 3]) -> Vector3<f64> {
    let v = Vector3::from(v);
    let n = v.norm();
    if n > 0.0 { v / n } else { Vector3::z() }
}

impl Table {
    /// A URDF plant's table (validated by the plant: a non-zero normal, a profile direction in
    /// the plane).
    pub fn from_plane(p: &PlaneConfig) -> Table {
        let normal = unit(p.normal);
        Table {
            normal,
            height_m: p.height_m,
            profile: p.profile.as_ref().map(|pr| {
                let range_m = pr
                    .range_m
                    .map_or((f64::NEG_INFINITY, f64::INFINITY), |[lo, hi]| (lo, hi));
                (
                    unit(pr.direction),
                    ProfileView {
                        surface: pr.surface,
                        range_m,
                        offset_m: p.height_m,
                        // Set from the normal axis in `profile_figures`.
                        push_sign: -1.0,
                    },
                )
            }),
        }
    }

    /// The planar plant's surface: normal +z, the profile along +y over `[y_min, y_max]`.
    pub fn from_planar(env: &EnvironmentConfig) -> Table {
        Table {
            normal: Vector3::z(),
            height_m: 0.0,
            profile: Some((Vector3::y(), ProfileView::planar(env))),
        }
    }

    /// Level of the surface along the normal under the point `p`, `None` where there is none.
    pub fn level_m(&self, p: &Vector3<f64>) -> Option<f64> {
        match &self.profile {
            None => Some(self.height_m),
            Some((d, view)) => view.level_m(d.dot(p)),
        }
    }
}

/// A position segment of a tangential axis while the contact force is held.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slide {
    /// Task channel of the axis that moves furthest.
    pub axis: usize,
    /// First segment's start [s].
    pub start_s: f64,
    /// Last segment's end [s].
    pub end_s: f64,
    /// Length of the longest move [m].
    pub length_m: f64,
}

/// The phases of a press task, from the task itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmPhases {
    /// Task channel of the normal (force) axis; `None`: no force is commanded.
    pub normal: Option<usize>,
    /// The commanded contact force on it [N] (the largest in magnitude, with its sign).
    pub f_contact_n: f64,
    /// The slide, if there is one.
    pub slide: Option<Slide>,
    /// The lift-off ramp `[start, end]` [s]: the normal force's last change, ending at 0.
    pub liftoff_s: Option<(f64, f64)>,
}

impl ArmPhases {
    /// Reads the phases off `task` (channels named by `axes`), sampled every `period_s` over
    /// `duration_s`.
    pub fn from_task(task: &Task, axes: &[CartesianAxis], duration_s: f64, period_s: f64) -> Self {
        let n = (duration_s / period_s).round().max(1.0) as usize;
        let sps: Vec<Setpoint> = (0..=n).map(|j| task.at(j as f64 * period_s)).collect();
        let linear: Vec<usize> = (0..axes.len())
            .filter(|&i| !axes[i].is_rotation())
            .collect();
        let mut normal: Option<(usize, f64)> = None;
        for sp in &sps {
            for &i in &linear {
                if normal.is_none_or(|(_, f)| sp.f_n[i].abs() > f.abs()) {
                    normal = Some((i, sp.f_n[i]));
                }
            }
        }
        let Some((k, f_c)) = normal.filter(|(_, f)| f.abs() > 1e-9) else {
            return ArmPhases {
                normal: None,
                f_contact_n: 0.0,
                slide: None,
                liftoff_s: None,
            };
        };
        let tol = 1e-9 * f_c.abs().max(1.0);
        let held = |t0: f64, t1: f64| {
            sps.iter()
                .enumerate()
                .filter(|(j, _)| {
                    let t = *j as f64 * period_s;
                    t >= t0 && t <= t1
                })
                .all(|(_, sp)| (sp.f_n[k] - f_c).abs() <= tol)
        };
        let mut slide: Option<Slide> = None;
        for &i in linear.iter().filter(|&&i| i != k) {
            let ch = task.position_channel(i);
            let bps: Vec<f64> = ch.breakpoints_s().skip(1).collect();
            for seg in bps.chunks_exact(2) {
                let (s, e) = (seg[0], seg[1]);
                let length = (ch.at(e).value - ch.at(s).value).abs();
                if length <= 1e-9 || !held(s, e) {
                    continue;
                }
                slide = Some(match slide {
                    None => Slide {
                        axis: i,
                        start_s: s,
                        end_s: e,
                        length_m: length,
                    },
                    Some(sl) => Slide {
                        axis: if length > sl.length_m { i } else { sl.axis },
                        start_s: sl.start_s.min(s),
                        end_s: sl.end_s.max(e),
                        length_m: sl.length_m.max(length),
                    },
                });
            }
        }
        // The lift-off: the normal force's last change, if it ends at zero.
        let f_end = sps[n].f_n[k];
        let last_change = (0..n).rev().find(|&j| (sps[j].f_n[k] - f_end).abs() > tol);
        let liftoff_s = match last_change {
            Some(j) if f_end.abs() <= tol => {
                let ph = phases_on_axis(task, k, (j + 1) as f64 * period_s, period_s);
                ph.liftoff_start_s
                    .is_finite()
                    .then_some((ph.liftoff_start_s, ph.liftoff_end_s))
            }
            _ => None,
        };
        ArmPhases {
            normal: Some(k),
            f_contact_n: f_c,
            slide,
            liftoff_s,
        }
    }
}

/// What the report needs of the configuration, built once from both sides' validated tables.
#[derive(Debug, Clone)]
pub struct ArmContext {
    /// The controller's model, when it is a URDF arm (its tool frame at the start is a tool
    /// task frame).
    arm: Option<Box<UrdfArm>>,
    dof: usize,
    tool_link: String,
    axes: Vec<CartesianAxis>,
    tool_frame: bool,
    q_rest: Option<Vec<f64>>,
    table: Option<Table>,
    task: Task,
    period_s: f64,
    phases: ArmPhases,
}

impl ArmContext {
    /// The context of the controller `ctrl` against the plant `plant`.
    pub fn new(ctrl: &Validated, plant: &ValidatedPlant) -> ArmContext {
        let (arm, axes, tool_frame, q_rest, tool_link) = match &ctrl.arm {
            ArmSpec::Planar { .. } => (
                None,
                vec![CartesianAxis::Y, CartesianAxis::Z],
                false,
                None,
                "tip".to_string(),
            ),
            ArmSpec::Urdf { arm, settings, .. } => (
                Some(arm.clone()),
                settings.axis_list().to_vec(),
                ctrl.raw.cartesian.frame == FrameName::Tool,
                settings
                    .has_null_space()
                    .then(|| settings.q_rest_rad().as_slice()[..arm.dof()].to_vec()),
                arm.tool_link().to_string(),
            ),
        };
        let table = match &plant.kind {
            PlantKind::Planar(sim) => Some(Table::from_planar(&sim.environment)),
            PlantKind::Urdf { sim, .. } => sim.plane.as_ref().map(Table::from_plane),
        };
        let period_s = ctrl.core.period_s;
        ArmContext {
            dof: ctrl.shell.dof,
            arm,
            tool_link,
            phases: ArmPhases::from_task(&ctrl.task, &axes, ctrl.meta.duration_s, period_s),
            axes,
            tool_frame,
            q_rest,
            table,
            task: ctrl.task,
            period_s,
        }
    }
}

/// The task frame as the law fixed it at the start: `world_from_task` and its origin.
#[derive(Debug, Clone, Copy)]
struct Frame {
    rot: Matrix3<f64>,
    origin: Vector3<f64>,
}

fn task_frame(ctx: &ArmContext, first: Option<&RecordRow>) -> Frame {
    let world = Frame {
        rot: Matrix3::identity(),
        origin: Vector3::zeros(),
    };
    match (ctx.tool_frame, &ctx.arm, first) {
        (true, Some(arm), Some(r)) => {
            // The law takes the tool frame at the plant's first state, the first row's.
            let q = Joints::from_column_slice(&r.q_rad[..MAX_JOINTS]);
            let pose = arm.tool_pose(&q);
            Frame {
                rot: pose.rotation,
                origin: pose.position_m,
            }
        }
        _ => world,
    }
}

/// One row in world terms, derived from the record.
#[derive(Debug, Clone, Copy)]
struct Derived {
    p: Vector3<f64>,
    p_d: Vector3<f64>,
    f_d_world: Vector3<f64>,
    rot_err_task: Option<f64>,
    level: Option<f64>,
    drift: Option<f64>,
    self_motion: Option<f64>,
}

/// The part of the posture error `e = q - q_rest` the posture task acts on: its projection
/// onto the task Jacobian's null space that is orthogonal in the mass matrix's metric,
/// `N e` with `N = I - M^-1 J^T (J M^-1 J^T)^-1 J` (the law's dynamically consistent
/// projector). With equal posture gains on every joint (the shipped scenarios) the posture
/// task at rest drives exactly this to zero; the rest of `e` is what the task's own motion
/// needs. `None` without a posture task or a URDF model.
fn self_motion_rad(ctx: &ArmContext, fr: &Frame, r: &RecordRow) -> Option<f64> {
    let (arm, rest) = (ctx.arm.as_ref()?, ctx.q_rest.as_ref()?);
    let n = ctx.dof;
    let q = Joints::from_column_slice(&r.q_rad[..MAX_JOINTS]);
    let terms = arm.terms(&q, &Joints::zeros());
    let m = ctx.axes.len();
    // The task rows of the Jacobian in task axes, as the law forms them.
    let j = DMatrix::from_fn(m, n, |i, col| {
        let k = ctx.axes[i].index();
        let (base, c) = if k < 3 { (0, k) } else { (3, k - 3) };
        (0..3)
            .map(|row| fr.rot[(row, c)] * terms.jacobian[(base + row, col)])
            .sum::<f64>()
    });
    let mass = DMatrix::from_fn(n, n, |a, b| terms.mass[(a, b)]);
    let e = DVector::from_fn(n, |a, _| r.q_rad[a] - rest[a]);
    let minv_jt = mass.cholesky()?.solve(&j.transpose());
    let lambda_inv = &j * &minv_jt;
    let y = lambda_inv.cholesky()?.solve(&(&j * &e));
    Some((e - minv_jt * y).norm())
}

fn derive(ctx: &ArmContext, fr: &Frame, r: &RecordRow) -> Derived {
    let p = Vector3::from(r.tool_position_m);
    let rt = fr.rot.transpose();
    // Desired tool position: the task's set-point on its linear axes, the tool's own
    // coordinate on the others; desired force on the linear axes (zero elsewhere).
    let mut x_task = rt * (p - fr.origin);
    let mut f_task = Vector3::zeros();
    let e_task = rt * Vector3::from(r.rot_err_rad);
    let mut rot2 = None::<f64>;
    for (i, a) in ctx.axes.iter().enumerate() {
        let k = a.index();
        if k < 3 {
            x_task[k] = r.x_d_m[i];
            f_task[k] = r.f_d_n[i];
        } else {
            rot2 = Some(rot2.unwrap_or(0.0) + e_task[k - 3].powi(2));
        }
    }
    let drift = ctx.q_rest.as_ref().map(|rest| {
        rest.iter()
            .enumerate()
            .map(|(j, q0)| (r.q_rad[j] - q0).powi(2))
            .sum::<f64>()
            .sqrt()
    });
    Derived {
        p,
        p_d: fr.origin + fr.rot * x_task,
        f_d_world: fr.rot * f_task,
        rot_err_task: rot2.map(f64::sqrt),
        level: ctx.table.as_ref().and_then(|t| t.level_m(&p)),
        drift,
        self_motion: self_motion_rad(ctx, fr, r),
    }
}

/// The figures of an arm's Cartesian task (`summary.json`'s `arm`).
#[derive(Debug, Clone, Serialize, Default, PartialEq)]
pub struct ArmFigures {
    /// Joints of the arm.
    pub dof: usize,
    /// The tool frame's link.
    pub tool_link: String,
    /// Task axes, in channel order.
    pub axes: Vec<String>,
    /// `world` or `tool`.
    pub frame: String,
    /// The normal (force) axis, if a force is commanded.
    pub normal_axis: Option<String>,
    /// The commanded contact force on it [N].
    pub f_d_n: Option<f64>,
    /// The slide's axis.
    pub slide_axis: Option<String>,
    /// The slide's time span `[start, end]` [s].
    pub slide_s: Option<[f64; 2]>,
    /// Length of the slide [m].
    pub slide_length_m: Option<f64>,
    /// The lift-off's time span [s].
    pub liftoff_s: Option<[f64; 2]>,
    /// First time the tool pushes on the surface [s].
    pub contact_s: Option<f64>,
    /// Largest |f| on the normal axis within 0.5 s of first contact [N].
    pub impact_peak_n: Option<f64>,
    /// Largest |f - f_d| on the normal axis from 0.5 s after contact until the slide [N].
    pub settled_error_before_n: Option<f64>,
    /// The same as a fraction of |f_d|.
    pub settled_error_before_rel: Option<f64>,
    /// Largest |f - f_d| during the slide [N].
    pub slide_worst_error_n: Option<f64>,
    /// The same as a fraction of |f_d|.
    pub slide_worst_error_rel: Option<f64>,
    /// Largest |f - f_d| from 0.5 s after the slide until the lift-off [N].
    pub settled_error_after_n: Option<f64>,
    /// The same as a fraction of |f_d|.
    pub settled_error_after_rel: Option<f64>,
    /// Largest tangential position error |x_d - x| (the linear task axes but the normal one)
    /// during the slide [m].
    pub tangential_error_slide_m: Option<f64>,
    /// The same from 0.5 s after the slide until the lift-off [m].
    pub tangential_error_after_m: Option<f64>,
    /// Largest orientation error over the task's rotation axes, the whole run [rad].
    pub orientation_error_max_rad: Option<f64>,
    /// The same during the slide [rad].
    pub orientation_error_slide_rad: Option<f64>,
    /// Null-space drift |q - q_rest| at the end [rad] (with a posture task). It includes the
    /// joint motion the task itself needs (a slide moves the joints).
    pub null_space_drift_end_rad: Option<f64>,
    /// Its largest value over the run [rad].
    pub null_space_drift_max_rad: Option<f64>,
    /// The self-motion part of `q - q_rest` (its dynamically consistent projection onto the
    /// task Jacobian's null space, the part the posture task acts on) at the end [rad].
    pub self_motion_end_rad: Option<f64>,
    /// Its largest value over the run [rad].
    pub self_motion_max_rad: Option<f64>,
    /// Largest |f| (world force) after the lift-off ended [N] (0: free space).
    pub force_after_liftoff_n: Option<f64>,
    /// The normal axis's position at the end [m].
    pub final_height_m: Option<f64>,
    /// Its set-point at the end [m].
    pub final_height_d_m: Option<f64>,
    /// |x_d - x| over the linear task axes at the end [m].
    pub final_position_error_m: Option<f64>,
}

fn linear_error(ctx: &ArmContext, r: &RecordRow, skip: Option<usize>) -> Option<f64> {
    let mut sum = None::<f64>;
    for (i, a) in ctx.axes.iter().enumerate() {
        if !a.is_rotation() && Some(i) != skip {
            sum = Some(sum.unwrap_or(0.0) + (r.x_d_m[i] - r.x_m[i]).powi(2));
        }
    }
    sum.map(f64::sqrt)
}

/// The press figures of `record`.
pub fn figures(ctx: &ArmContext, record: &RunRecord) -> ArmFigures {
    let rows = &record.rows;
    let fr = task_frame(ctx, rows.first());
    let derived: Vec<Derived> = rows.iter().map(|r| derive(ctx, &fr, r)).collect();
    let ph = &ctx.phases;
    let name = |i: usize| ctx.axes[i].name().to_string();
    let mut fig = ArmFigures {
        dof: ctx.dof,
        tool_link: ctx.tool_link.clone(),
        axes: ctx.axes.iter().map(|a| a.name().to_string()).collect(),
        frame: if ctx.tool_frame { "tool" } else { "world" }.to_string(),
        normal_axis: ph.normal.map(name),
        f_d_n: ph.normal.map(|_| ph.f_contact_n),
        slide_axis: ph.slide.map(|s| name(s.axis)),
        slide_s: ph.slide.map(|s| [s.start_s, s.end_s]),
        slide_length_m: ph.slide.map(|s| s.length_m),
        liftoff_s: ph.liftoff_s.map(|(a, b)| [a, b]),
        ..ArmFigures::default()
    };
    let both = || rows.iter().zip(derived.iter());
    fig.orientation_error_max_rad = max_of(derived.iter().filter_map(|d| d.rot_err_task));
    fig.null_space_drift_max_rad = max_of(derived.iter().filter_map(|d| d.drift));
    fig.null_space_drift_end_rad = derived.last().and_then(|d| d.drift);
    fig.self_motion_max_rad = max_of(derived.iter().filter_map(|d| d.self_motion));
    fig.self_motion_end_rad = derived.last().and_then(|d| d.self_motion);
    if let Some(last) = rows.last() {
        fig.final_position_error_m = linear_error(ctx, last, None);
        if let Some(k) = ph.normal {
            fig.final_height_m = Some(last.x_m[k]);
            fig.final_height_d_m = Some(last.x_d_m[k]);
        }
    }
    let liftoff_start = ph.liftoff_s.map_or(f64::INFINITY, |l| l.0);
    if let Some((_, end)) = ph.liftoff_s {
        fig.force_after_liftoff_n =
            max_of(rows.iter().filter(|r| r.t_s >= end).map(|r| {
                Vector3::new(r.wrench_world[0], r.wrench_world[1], r.wrench_world[2]).norm()
            }));
    }
    let Some(k) = ph.normal else {
        return fig;
    };
    let f_c = ph.f_contact_n;
    let rel = |e: f64| (f_c.abs() > 1.0).then_some(e / f_c.abs());
    let err = |r: &RecordRow| (r.f_n[k] - r.f_d_n[k]).abs();
    let force_in =
        |t0: f64, t1: f64| max_of(rows.iter().filter(|r| r.t_s >= t0 && r.t_s < t1).map(err));
    let tangential_in = |t0: f64, t1: f64| {
        max_of(
            rows.iter()
                .filter(|r| r.t_s >= t0 && r.t_s < t1)
                .filter_map(|r| linear_error(ctx, r, Some(k))),
        )
    };
    // Contact: the normal force pushes the way the task commands.
    let contact = both()
        .find(|(r, _)| r.f_n[k] * f_c.signum() > 0.0)
        .map(|(r, _)| r.t_s);
    fig.contact_s = contact;
    if let Some(tc) = contact {
        fig.impact_peak_n = max_of(
            rows.iter()
                .filter(|r| r.t_s >= tc && r.t_s <= tc + IMPACT_WINDOW_S)
                .map(|r| r.f_n[k].abs()),
        );
        let until = ph.slide.map_or(liftoff_start, |s| s.start_s);
        let before = force_in(tc + SETTLE_S, until);
        fig.settled_error_before_n = before;
        fig.settled_error_before_rel = before.and_then(rel);
    }
    if let Some(sl) = ph.slide {
        // The slide's end is inside the slide: the windows are [start, end] and after.
        let end = sl.end_s + 0.5 * ctx.period_s;
        let during = force_in(sl.start_s, end);
        fig.slide_worst_error_n = during;
        fig.slide_worst_error_rel = during.and_then(rel);
        let after = force_in(sl.end_s + SETTLE_S, liftoff_start);
        fig.settled_error_after_n = after;
        fig.settled_error_after_rel = after.and_then(rel);
        fig.tangential_error_slide_m = tangential_in(sl.start_s, end);
        fig.orientation_error_slide_rad = max_of(
            both()
                .filter(|(r, _)| r.t_s >= sl.start_s && r.t_s < end)
                .filter_map(|(_, d)| d.rot_err_task),
        );
        fig.tangential_error_after_m = tangential_in(sl.end_s + SETTLE_S, liftoff_start);
    }
    fig
}

/// The paper's figures over the table's profile, when it has one and a force is commanded:
/// the same definitions as the paper's planar run, on the profile coordinate and the height
/// along the table's normal.
pub fn profile_figures(ctx: &ArmContext, record: &RunRecord) -> Option<PhysicsFigures> {
    let table = ctx.table.as_ref()?;
    let (d, view) = table.profile.as_ref()?;
    let k = ctx.phases.normal?;
    let fr = task_frame(ctx, record.rows.first());
    let axis_world = fr.rot.column(ctx.axes[k].index()).into_owned();
    // The plane pushes the tool along +n, so the tool's force on it is along -n.
    let view = ProfileView {
        push_sign: -axis_world.dot(&table.normal).signum(),
        ..*view
    };
    let rows: Vec<TrackRow> = record
        .rows
        .iter()
        .map(|r| {
            let p = Vector3::from(r.tool_position_m);
            TrackRow {
                t_s: r.t_s,
                along_m: d.dot(&p),
                height_m: table.normal.dot(&p),
                f_n: r.f_n[k],
                f_d_n: r.f_d_n[k],
            }
        })
        .collect();
    let ph: Phases = phases_on_axis(&ctx.task, k, ctx.task.settled_after_s(), ctx.period_s);
    let mut fig = surface_figures(&rows, &view, &ph);
    if let Some(last) = record.rows.last() {
        fig.final_z_m = last.x_m[k];
        fig.final_z_d_m = last.x_d_m[k];
        fig.final_position_error_m = linear_error(ctx, last, None).unwrap_or(0.0);
    }
    Some(fig)
}

/// Columns of an arm's `run.csv`, for `dof` joints and the task `axes` (with a posture task:
/// `null_space`).
pub fn csv_header(dof: usize, axes: &[CartesianAxis], null_space: bool) -> String {
    let mut h = vec![
        "t_s",
        "x_m",
        "y_m",
        "z_m",
        "x_d_m",
        "y_d_m",
        "z_d_m",
        "f_x_n",
        "f_y_n",
        "f_z_n",
        "m_x_nm",
        "m_y_nm",
        "m_z_nm",
        "f_d_x_n",
        "f_d_y_n",
        "f_d_z_n",
        "rot_err_rad",
        "rot_err_x_rad",
        "rot_err_y_rad",
        "rot_err_z_rad",
        "surface_m",
    ]
    .into_iter()
    .map(str::to_string)
    .collect::<Vec<_>>();
    if null_space {
        h.push("null_drift_rad".into());
    }
    for a in axes {
        let (u, fu) = if a.is_rotation() {
            ("rad", "nm")
        } else {
            ("m", "n")
        };
        let n = a.name();
        h.push(format!("task_{n}_{u}"));
        h.push(format!("task_{n}_d_{u}"));
        h.push(format!("task_f_{n}_{fu}"));
        h.push(format!("task_f_d_{n}_{fu}"));
        h.push(format!("task_h_{n}"));
    }
    for (prefix, unit) in [("tau", "nm"), ("q", "rad"), ("qd", "rad_s")] {
        for j in 1..=dof {
            h.push(format!("{prefix}{j}_{unit}"));
        }
    }
    h.push("mode".into());
    h.push("state_seq".into());
    h.join(",")
}

/// Writes an arm's `run.csv`: one row per control cycle, physics only (two lockstep runs give
/// byte-identical files). World-frame columns first (tool position, its set-point, the sensed
/// wrench, the desired force, the orientation error, the surface under the tool), then the
/// task axes as the controller tracked them, then the joints.
pub fn write_csv(ctx: &ArmContext, record: &RunRecord, path: &Path) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    let null_space = ctx.q_rest.is_some();
    writeln!(out, "{}", csv_header(ctx.dof, &ctx.axes, null_space))?;
    let fr = task_frame(ctx, record.rows.first());
    for r in &record.rows {
        let d = derive(ctx, &fr, r);
        let w = &r.wrench_world;
        let e = Vector3::from(r.rot_err_rad);
        write!(
            out,
            "{:.4},{:.9},{:.9},{:.9},{:.9},{:.9},{:.9},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6e},{:.6e},{:.6e},{:.6e},{:.9}",
            r.t_s,
            d.p[0],
            d.p[1],
            d.p[2],
            d.p_d[0],
            d.p_d[1],
            d.p_d[2],
            w[0],
            w[1],
            w[2],
            w[3],
            w[4],
            w[5],
            d.f_d_world[0],
            d.f_d_world[1],
            d.f_d_world[2],
            e.norm(),
            e[0],
            e[1],
            e[2],
            d.level.unwrap_or(f64::NAN),
        )?;
        if null_space {
            write!(out, ",{:.9}", d.drift.unwrap_or(f64::NAN))?;
        }
        for (i, a) in ctx.axes.iter().enumerate() {
            if a.is_rotation() {
                write!(
                    out,
                    ",{:.9e},{:.9e},{:.6},{:.6},{:.9}",
                    r.x_m[i], r.x_d_m[i], r.f_n[i], r.f_d_n[i], r.h_out[i]
                )?;
            } else {
                write!(
                    out,
                    ",{:.9},{:.9},{:.6},{:.6},{:.9}",
                    r.x_m[i], r.x_d_m[i], r.f_n[i], r.f_d_n[i], r.h_out[i]
                )?;
            }
        }
        for v in &r.tau_nm[..ctx.dof] {
            write!(out, ",{v:.6}")?;
        }
        for v in r.q_rad[..ctx.dof].iter().chain(&r.qd_rad_s[..ctx.dof]) {
            write!(out, ",{v:.9}")?;
        }
        writeln!(out, ",{},{}", crate::report::mode_cell(r), r.state_seq)?;
    }
    out.flush()
}

/// Per-row series the pictures of an arm's run draw (world terms).
#[derive(Debug, Clone, Default)]
pub struct ArmTrack {
    /// Task time [s].
    pub t_s: Vec<f64>,
    /// Name of the normal axis (`z`), if a force is commanded.
    pub normal_axis: Option<String>,
    /// Sensed and desired force on the normal axis [N].
    pub f_n: Vec<(f64, f64)>,
    /// Name of the slide's axis (`x`); the path is drawn along it.
    pub along_axis: String,
    /// Tool position along the slide direction, and its set-point [m].
    pub along_m: Vec<(f64, f64)>,
    /// Tool height along the table's normal (world z without a table), and its set-point [m].
    pub height_m: Vec<(f64, f64)>,
    /// Level of the table under the tool [m] (`None`: no surface there).
    pub level_m: Vec<Option<f64>>,
    /// Orientation error over the task's rotation axes [rad], if it has any.
    pub rot_err_rad: Option<Vec<f64>>,
    /// Null-space drift |q - q_rest| [rad], with a posture task.
    pub drift_rad: Option<Vec<f64>>,
    /// Its part in the task's null space [rad] (see `ArmFigures::self_motion_end_rad`).
    pub self_motion_rad: Option<Vec<f64>>,
}

/// The series of `record` for the pictures.
pub fn track(ctx: &ArmContext, record: &RunRecord) -> ArmTrack {
    let rows = &record.rows;
    let fr = task_frame(ctx, rows.first());
    let derived: Vec<Derived> = rows.iter().map(|r| derive(ctx, &fr, r)).collect();
    let ph = &ctx.phases;
    // Along the slide's axis; without a slide, the first tangential linear axis (or x).
    let along_axis = ph.slide.map(|s| ctx.axes[s.axis]).unwrap_or_else(|| {
        ctx.axes
            .iter()
            .enumerate()
            .find(|(i, a)| !a.is_rotation() && Some(*i) != ph.normal)
            .map_or(CartesianAxis::X, |(_, a)| *a)
    });
    let dir = fr.rot.column(along_axis.index()).into_owned();
    let up = ctx.table.as_ref().map_or(Vector3::z(), |t| t.normal);
    let has_rot = ctx.axes.iter().any(|a| a.is_rotation());
    ArmTrack {
        t_s: rows.iter().map(|r| r.t_s).collect(),
        normal_axis: ph.normal.map(|k| ctx.axes[k].name().to_string()),
        f_n: ph.normal.map_or_else(Vec::new, |k| {
            rows.iter().map(|r| (r.f_n[k], r.f_d_n[k])).collect()
        }),
        along_axis: along_axis.name().to_string(),
        along_m: derived
            .iter()
            .map(|d| (dir.dot(&d.p), dir.dot(&d.p_d)))
            .collect(),
        height_m: derived
            .iter()
            .map(|d| (up.dot(&d.p), up.dot(&d.p_d)))
            .collect(),
        level_m: derived.iter().map(|d| d.level).collect(),
        rot_err_rad: has_rot.then(|| {
            derived
                .iter()
                .map(|d| d.rot_err_task.unwrap_or(0.0))
                .collect()
        }),
        drift_rad: ctx
            .q_rest
            .is_some()
            .then(|| derived.iter().map(|d| d.drift.unwrap_or(0.0)).collect()),
        self_motion_rad: derived
            .iter()
            .map(|d| d.self_motion)
            .collect::<Option<Vec<f64>>>(),
    }
}

fn force_err(v: Option<f64>, rel: Option<f64>) -> String {
    match (v, rel) {
        (Some(v), Some(r)) => format!("{v:.3} N ({:.3} %)", r * 100.0),
        (Some(v), None) => format!("{v:.3} N"),
        _ => "-".to_string(),
    }
}

fn mm(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{:.3} mm", v * 1000.0))
}

/// The lines of the result table for an arm's task.
pub fn lines(a: &ArmFigures) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "  task: {} joints (tool {}), axes {} of the {} frame\n",
        a.dof,
        a.tool_link,
        a.axes.join(" "),
        a.frame
    ));
    let mut phases = Vec::new();
    if let (Some(n), Some(f)) = (&a.normal_axis, a.f_d_n) {
        phases.push(format!("force {f:.1} N on {n}"));
    }
    if let (Some(ax), Some([s, e]), Some(l)) = (&a.slide_axis, a.slide_s, a.slide_length_m) {
        phases.push(format!("slide {l:.3} m along {ax} over {s:.3}-{e:.3} s"));
    }
    if let Some([s, e]) = a.liftoff_s {
        phases.push(format!("lift-off {s:.3}-{e:.3} s"));
    }
    if !phases.is_empty() {
        out.push_str(&format!("    ({})\n", phases.join("; ")));
    }
    out.push_str(&format!(
        "    first contact               {}\n",
        a.contact_s.map_or("-".into(), |t| format!("t = {t:.3} s"))
    ));
    out.push_str(&format!(
        "    peak force at impact        {}\n",
        a.impact_peak_n.map_or("-".into(), |f| format!("{f:.1} N"))
    ));
    out.push_str(&format!(
        "    settled force error before  {}\n",
        force_err(a.settled_error_before_n, a.settled_error_before_rel)
    ));
    out.push_str(&format!(
        "    worst force error in slide  {}\n",
        force_err(a.slide_worst_error_n, a.slide_worst_error_rel)
    ));
    out.push_str(&format!(
        "    settled force error after   {}\n",
        force_err(a.settled_error_after_n, a.settled_error_after_rel)
    ));
    out.push_str(&format!(
        "    tangential error in slide   {} (settled after: {})\n",
        mm(a.tangential_error_slide_m),
        mm(a.tangential_error_after_m)
    ));
    let mrad = |e: Option<f64>| e.map_or("-".into(), |e| format!("{:.4} mrad", e * 1000.0));
    out.push_str(&format!(
        "    max orientation error       {}\n",
        match a.orientation_error_max_rad {
            Some(_) => format!(
                "{} (in the slide: {})",
                mrad(a.orientation_error_max_rad),
                mrad(a.orientation_error_slide_rad)
            ),
            None => "- (no rotation axes in the task)".into(),
        }
    ));
    out.push_str(&format!(
        "    null-space drift            {}\n",
        match (a.null_space_drift_end_rad, a.null_space_drift_max_rad) {
            (Some(e), Some(m)) => format!("|q - q_rest| {e:.4} rad at the end (max {m:.4} rad)"),
            _ => "- (no posture task)".into(),
        }
    ));
    if let (Some(e), Some(m)) = (a.self_motion_end_rad, a.self_motion_max_rad) {
        out.push_str(&format!(
            "      of it in the null space   {e:.2e} rad at the end (max {m:.2e} rad)\n"
        ));
    }
    out.push_str(&format!(
        "    force after lift-off        {}\n",
        a.force_after_liftoff_n
            .map_or("-".into(), |f| format!("{f:.3} N"))
    ));
    if let (Some(n), Some(h), Some(hd)) = (&a.normal_axis, a.final_height_m, a.final_height_d_m) {
        out.push_str(&format!(
            "    final height ({n})            {h:.4} m (desired {hd:.4} m); position error {}\n",
            mm(a.final_position_error_m)
        ));
    } else {
        out.push_str(&format!(
            "    final position error        {}\n",
            mm(a.final_position_error_m)
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> (Validated, ValidatedPlant) {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/scenarios")
            .join(name);
        let text = std::fs::read_to_string(&path).unwrap();
        let file = path.display().to_string();
        (
            Validated::from_text(&file, &text).unwrap(),
            ValidatedPlant::from_text(&file, &text).unwrap(),
        )
    }

    #[test]
    fn phases_of_the_panda_press_come_from_its_task() {
        let (ctrl, plant) = scenario("panda_press.toml");
        let ctx = ArmContext::new(&ctrl, &plant);
        let ph = ctx.phases;
        assert_eq!(ph.normal, Some(2), "z is the force axis");
        assert_eq!(ph.f_contact_n, -20.0);
        let sl = ph.slide.expect("a slide");
        assert_eq!((sl.axis, sl.start_s, sl.end_s), (0, 1.0, 3.5));
        assert!((sl.length_m - 0.2).abs() < 1e-12, "{}", sl.length_m);
        let (a, b) = ph.liftoff_s.expect("a lift-off");
        assert!((a - 4.5).abs() < 1e-6 && (b - 5.0).abs() < 1e-9, "{a} {b}");
    }

    #[test]
    fn a_move_while_the_force_ramps_is_not_a_slide() {
        let (ctrl, plant) = scenario("panda_press.toml");
        // The z move of the lift-off happens while the force ramps to zero: not a slide,
        // whatever its axis; a task without a force has no phases at all.
        let ctx = ArmContext::new(&ctrl, &plant);
        assert_ne!(ctx.phases.slide.map(|s| s.axis), Some(2));
        let mut text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/panda_press.toml"),
        )
        .unwrap();
        text = text.replace(
            "start_f_n = [0.0, 0.0, -20.0, 0.0, 0.0, 0.0]",
            "start_f_n = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]",
        );
        text = text.replace("to_n = 0.0", "to_n = -5.0");
        let file = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/scenarios/panda_press.toml")
            .display()
            .to_string();
        let ctrl = Validated::from_text(&file, &text).unwrap();
        let ctx = ArmContext::new(&ctrl, &plant);
        let ph = ctx.phases;
        // The force now rises only at 4.5-5.0 s, after the x move: no slide, no lift-off.
        assert_eq!(ph.normal, Some(2));
        assert_eq!(ph.f_contact_n, -5.0);
        assert_eq!(ph.slide, None);
        assert_eq!(ph.liftoff_s, None);
    }

    #[test]
    fn csv_header_has_world_columns_and_one_set_per_joint() {
        let axes = [CartesianAxis::X, CartesianAxis::Rz];
        let h = csv_header(7, &axes, true);
        let cols: Vec<&str> = h.split(',').collect();
        for c in [
            "t_s",
            "x_m",
            "y_m",
            "z_m",
            "f_x_n",
            "f_y_n",
            "f_z_n",
            "f_d_z_n",
            "rot_err_rad",
            "null_drift_rad",
            "task_x_m",
            "task_rz_d_rad",
            "task_f_rz_nm",
            "q7_rad",
            "qd7_rad_s",
            "tau7_nm",
        ] {
            assert!(cols.contains(&c), "{c} missing from {h}");
        }
        assert!(!cols.contains(&"q8_rad"));
        assert_eq!(cols.len(), 21 + 1 + 2 * 5 + 3 * 7 + 2);
    }

    #[test]
    fn profile_table_levels_match_the_planar_surface() {
        let env = EnvironmentConfig::paper();
        let planar = Table::from_planar(&env);
        for y in [1.9, 2.0, 2.3, 2.5, 2.74, 3.0, 3.1] {
            let p = Vector3::new(0.0, y, 0.0);
            assert_eq!(
                planar.level_m(&p),
                crate::report::surface_height(&env, y),
                "y = {y}"
            );
        }
    }
}
