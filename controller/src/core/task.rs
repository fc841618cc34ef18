//! The task: setpoint trajectories of position and force per task axis, from the scenario
//! file's `[task]` table (a list of segments, not code).
//!
//! Each channel (position or force of one axis) starts at its initial value and is moved by
//! quintic segments: zero velocity and acceleration at both ends, so the commanded
//! acceleration `xdd_d` that the law feeds forward stays continuous.

use serde::Deserialize;
use tdyn_model::surface::SurfaceConfig;
use tdyn_scenario::KeyError;

use super::contact::{ContactConfig, ContactSupervisor};
use super::types::{AxisArray, MAX_AXES};

/// `[task]` of the scenario file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// Desired tip position at t = 0, one value per task axis [m].
    pub start_x_m: Vec<f64>,
    /// Desired force at t = 0, one value per task axis [N] (force the tool exerts on the
    /// environment: pushing down is negative z).
    pub start_f_n: Vec<f64>,
    /// Quintic moves of the position setpoint.
    #[serde(default)]
    pub position: Vec<PositionSegment>,
    /// Quintic ramps of the force setpoint.
    #[serde(default)]
    pub force: Vec<ForceSegment>,
    /// Cooperation of the two inputs (paper Sec. 4): feed the roughly known surface forward
    /// as the normal position input.
    #[serde(default)]
    pub surface_feedforward: Option<SurfaceFeedforward>,
    /// Contact-aware approach, engagement and release of one force axis (default off: the
    /// paper's law alone).
    #[serde(default)]
    pub contact: Option<ContactConfig>,
    /// What "done" means for this task: `tdyn run` judges each criterion given (docs/integrity.md).
    #[serde(default)]
    pub spec: Option<TaskSpec>,
}

/// `[task.spec]`: the limits a run must meet to be in spec. Each key is optional; a key left
/// out is not judged. `tdyn run` gives a verdict per key in its table and in summary.json and
/// exits 6 when one fails (docs/integrity.md).
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Largest settled force error on the force axis, before and after a slope or slide
    /// (from 0.5 s after contact until the lift-off) [N].
    pub max_settled_force_error_n: Option<f64>,
    /// Largest force error over the slope (the paper's surface) or during the slide [N].
    pub max_transient_force_error_n: Option<f64>,
    /// Largest |f| on the force axis within 0.5 s of first contact (the impact) [N].
    pub max_impact_n: Option<f64>,
    /// Largest tool position error |x_d - x| at the end of the task [m].
    pub max_final_position_error_m: Option<f64>,
    /// Largest share of the cycles in safe mode, 0 to 1.
    pub max_safe_share: Option<f64>,
    /// Largest time without contact while a contact force was commanded, after first contact
    /// and before the lift-off [s].
    pub max_lost_contact_s: Option<f64>,
}

impl TaskSpec {
    /// The criteria given, as (key, limit).
    pub fn criteria(&self) -> Vec<(&'static str, f64)> {
        [
            ("max_settled_force_error_n", self.max_settled_force_error_n),
            (
                "max_transient_force_error_n",
                self.max_transient_force_error_n,
            ),
            ("max_impact_n", self.max_impact_n),
            (
                "max_final_position_error_m",
                self.max_final_position_error_m,
            ),
            ("max_safe_share", self.max_safe_share),
            ("max_lost_contact_s", self.max_lost_contact_s),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
        .collect()
    }

    fn validate(&self) -> Result<(), KeyError> {
        for (key, v) in self.criteria() {
            if !(v.is_finite() && v >= 0.0) {
                return Err(err(
                    format!("spec.{key}"),
                    format!("must be a finite number >= 0, got {v}"),
                ));
            }
            if key == "max_safe_share" && v > 1.0 {
                return Err(err(
                    format!("spec.{key}"),
                    format!("is a share of the cycles, 0 to 1, got {v}"),
                ));
            }
        }
        Ok(())
    }
}

/// `[task.surface_feedforward]`: when the surface geometry is roughly known, the normal
/// position input becomes `z_d = z_task + (z_s(y_d) - base_z_m) + f_d / K_E`: the task's
/// height plus the known change of the surface under the desired tangential position plus
/// the penetration at the desired force. This shrinks `E (x_d - x_0)`, the position
/// disturbance that drives the force error in Eq. 15.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SurfaceFeedforward {
    /// Normal axis (default `z`).
    #[serde(default = "axis_z")]
    pub normal_axis: String,
    /// Tangential axis the surface varies along (default `y`).
    #[serde(default = "axis_y")]
    pub along_axis: String,
    /// Assumed environment stiffness `K_E` [N/m].
    pub stiffness_n_per_m: f64,
    /// Assumed surface profile.
    pub surface: SurfaceConfig,
}

fn axis_z() -> String {
    "z".to_string()
}
fn axis_y() -> String {
    "y".to_string()
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Feedforward {
    normal: usize,
    along: usize,
    inv_ke: f64,
    surface: SurfaceConfig,
}

/// `[[task.position]]`: move `axis` to `to_m` between `start_s` and `end_s`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PositionSegment {
    /// Task axis name (`y` or `z` for the planar arm).
    pub axis: String,
    /// Start time [s].
    pub start_s: f64,
    /// End time [s].
    pub end_s: f64,
    /// Target position [m].
    pub to_m: f64,
}

/// `[[task.force]]`: ramp the desired force of `axis` to `to_n` between `start_s` and `end_s`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ForceSegment {
    /// Task axis name.
    pub axis: String,
    /// Start time [s].
    pub start_s: f64,
    /// End time [s].
    pub end_s: f64,
    /// Target force [N].
    pub to_n: f64,
}

/// Most segments per channel (fixed, so evaluating the task never allocates).
pub const MAX_SEGMENTS: usize = 16;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Quintic {
    start_s: f64,
    end_s: f64,
    from: f64,
    to: f64,
}

/// One channel: an initial value and time-ordered, non-overlapping quintic segments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Channel {
    initial: f64,
    segments: [Quintic; MAX_SEGMENTS],
    len: usize,
}

/// Value, rate and acceleration of a channel at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Value (m or N).
    pub value: f64,
    /// First derivative (m/s or N/s).
    pub rate: f64,
    /// Second derivative (m/s^2 or N/s^2).
    pub accel: f64,
}

impl Channel {
    /// A channel that holds `initial` forever.
    pub fn constant(initial: f64) -> Channel {
        Channel {
            initial,
            segments: [Quintic::default(); MAX_SEGMENTS],
            len: 0,
        }
    }

    /// Evaluates at time `t_s`. Pure, no allocation.
    pub fn at(&self, t_s: f64) -> Sample {
        let mut value = self.initial;
        for seg in &self.segments[..self.len] {
            if t_s < seg.start_s {
                break;
            }
            if t_s >= seg.end_s {
                value = seg.to;
                continue;
            }
            let d = seg.end_s - seg.start_s;
            let tau = (t_s - seg.start_s) / d;
            let delta = seg.to - seg.from;
            // s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5: s, s', s'' vanish at both ends except s(1) = 1.
            let s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
            let ds = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau);
            let dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau);
            return Sample {
                value: seg.from + delta * s,
                rate: delta * ds / d,
                accel: delta * dds / (d * d),
            };
        }
        Sample {
            value,
            rate: 0.0,
            accel: 0.0,
        }
    }

    /// Times at which the channel's value is extreme or changes course: 0 and every segment's
    /// start and end (a quintic is monotonic in between).
    pub fn breakpoints_s(&self) -> impl Iterator<Item = f64> + '_ {
        core::iter::once(0.0).chain(
            self.segments[..self.len]
                .iter()
                .flat_map(|q| [q.start_s, q.end_s]),
        )
    }

    /// Every value the channel holds between its segments: the initial one and each
    /// segment's target (a quintic stays between its ends).
    pub fn values(&self) -> impl Iterator<Item = f64> + '_ {
        core::iter::once(self.initial).chain(self.segments[..self.len].iter().map(|q| q.to))
    }

    /// Time after which the channel no longer changes [s].
    pub fn settled_after_s(&self) -> f64 {
        if self.len == 0 {
            0.0
        } else {
            self.segments[self.len - 1].end_s
        }
    }
}

/// The whole task: a position channel and a force channel per task axis (at most
/// [`MAX_AXES`]; the first `axes` are in use).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Task {
    axes: usize,
    position: [Channel; MAX_AXES],
    force: [Channel; MAX_AXES],
    feedforward: Option<Feedforward>,
    contact: Option<ContactSupervisor>,
    recovery: Option<ContactSupervisor>,
    spec: Option<TaskSpec>,
}

/// Setpoint of one instant: what the law tracks, per task axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Desired position `x_d` [m].
    pub x_m: AxisArray,
    /// Desired velocity `xd_d` [m/s].
    pub xd_m_s: AxisArray,
    /// Desired acceleration `xdd_d` [m/s^2].
    pub xdd_m_s2: AxisArray,
    /// Desired force `f_d` [N].
    pub f_n: AxisArray,
    /// Per axis: `None` runs the compensator `H` on the force error (the paper's law);
    /// `Some(v)` puts the axis under position control: `H` is held reset and its output
    /// replaced by `v` (the value being bled off after a release, 0 in free space). Set by
    /// the contact supervisor ([`super::contact`]); a task without one leaves every axis `None`.
    pub h_override: [Option<f64>; MAX_AXES],
}

impl Setpoint {
    /// All zero.
    pub fn zero() -> Setpoint {
        Setpoint {
            x_m: [0.0; MAX_AXES],
            xd_m_s: [0.0; MAX_AXES],
            xdd_m_s2: [0.0; MAX_AXES],
            f_n: [0.0; MAX_AXES],
            h_override: [None; MAX_AXES],
        }
    }
}

fn err(key: impl Into<String>, message: impl Into<String>) -> KeyError {
    KeyError::new(key, message)
}

impl Task {
    /// Builds the task from its config (`[task]`; error keys are relative to it), with `axes`
    /// the task axis names of the model and `duration_s` the scenario's length (no segment
    /// may end after it).
    pub fn new(cfg: &TaskConfig, axes: &[&str], duration_s: f64) -> Result<Task, KeyError> {
        let n = axes.len().min(MAX_AXES);
        let fixed = |key: &str, v: &[f64], unit: &str| -> Result<AxisArray, KeyError> {
            if v.len() != n {
                return Err(err(
                    key,
                    format!(
                        "expected {n} values [{unit}], one per task axis ({}), got {}",
                        axes.join(", "),
                        v.len()
                    ),
                ));
            }
            let mut out = [0.0; MAX_AXES];
            for (i, x) in v.iter().enumerate() {
                if !x.is_finite() {
                    return Err(err(format!("{key}[{i}]"), "must be a finite number"));
                }
                out[i] = *x;
            }
            Ok(out)
        };
        let x0 = fixed("start_x_m", &cfg.start_x_m, "m")?;
        let f0 = fixed("start_f_n", &cfg.start_f_n, "N")?;
        let mut position = x0.map(Channel::constant);
        let mut force = f0.map(Channel::constant);
        let pos: Vec<(&str, f64, f64, f64)> = cfg
            .position
            .iter()
            .map(|s| (s.axis.as_str(), s.start_s, s.end_s, s.to_m))
            .collect();
        let frc: Vec<(&str, f64, f64, f64)> = cfg
            .force
            .iter()
            .map(|s| (s.axis.as_str(), s.start_s, s.end_s, s.to_n))
            .collect();
        add_segments(&mut position, &pos, axes, "position", "to_m", duration_s)?;
        add_segments(&mut force, &frc, axes, "force", "to_n", duration_s)?;
        let feedforward = match &cfg.surface_feedforward {
            None => None,
            Some(ff) => {
                let key = "surface_feedforward";
                let find = |name: &str, k: &str| {
                    axes.iter().position(|a| *a == name).ok_or_else(|| {
                        err(
                            format!("{key}.{k}"),
                            format!("unknown axis {name:?}: expected one of {}", axes.join(", ")),
                        )
                    })
                };
                let normal = find(&ff.normal_axis, "normal_axis")?;
                let along = find(&ff.along_axis, "along_axis")?;
                if normal == along {
                    return Err(err(
                        format!("{key}.along_axis"),
                        "must differ from normal_axis",
                    ));
                }
                if !(ff.stiffness_n_per_m.is_finite() && ff.stiffness_n_per_m > 0.0) {
                    return Err(err(
                        format!("{key}.stiffness_n_per_m"),
                        format!("must be > 0 N/m, got {}", ff.stiffness_n_per_m),
                    ));
                }
                ff.surface
                    .validate()
                    .map_err(|e| err(format!("{key}.surface.{}", e.key), e.problem))?;
                Some(Feedforward {
                    normal,
                    along,
                    inv_ke: 1.0 / ff.stiffness_n_per_m,
                    surface: ff.surface,
                })
            }
        };
        let contact = cfg
            .contact
            .as_ref()
            .map(|c| {
                ContactSupervisor::new(c, axes)
                    .map_err(|e| err(format!("contact.{}", e.key), e.problem))
            })
            .transpose()?;
        if let Some(spec) = &cfg.spec {
            spec.validate()?;
        }
        let mut task = Task {
            axes: n,
            position,
            force,
            feedforward,
            contact,
            recovery: None,
            spec: cfg.spec,
        };
        if contact.is_none() {
            task.recovery = task.recovery_supervisor(axes);
        }
        Ok(task)
    }

    /// The push side of each task axis: the sign of every force the task commands on it
    /// (+1 or -1), 0 where it commands none, or both signs (a two-sided contact). A force
    /// set-point on the other side would pull on a contact that can only push.
    pub fn push_signs(&self) -> AxisArray {
        let mut out = [0.0; MAX_AXES];
        for (i, o) in out.iter_mut().enumerate().take(self.axes) {
            let (neg, pos) = self.force[i]
                .values()
                .fold((false, false), |(n, p), v| (n || v < 0.0, p || v > 0.0));
            *o = match (neg, pos) {
                (true, false) => -1.0,
                (false, true) => 1.0,
                _ => 0.0,
            };
        }
        out
    }

    /// For a task that commands a one-sided force but has no `[task.contact]`: the contact
    /// supervisor that takes the force axis back into contact after safe mode (a guarded
    /// re-approach at 20 mm/s over at most 20 mm, contact at 5 N or 5 % of the largest
    /// commanded force, the force ramped from the contact force over 0.1 s), never a force
    /// set-point blended into free space. `None` without such a force.
    fn recovery_supervisor(&self, axes: &[&str]) -> Option<ContactSupervisor> {
        let signs = self.push_signs();
        let (axis, f_max) = (0..self.axes)
            .filter(|&i| signs[i] != 0.0)
            .map(|i| (i, self.force[i].values().map(f64::abs).fold(0.0, f64::max)))
            .max_by(|a, b| a.1.total_cmp(&b.1))?;
        let cfg = ContactConfig {
            axis: axes.get(axis)?.to_string(),
            approach_speed_m_s: 0.02,
            max_travel_m: 0.02,
            threshold_n: (0.05 * f_max).max(5.0).min(0.5 * f_max),
            release_threshold_n: None,
            persist_cycles: 3,
            ramp_s: 0.1,
            bleed_s: 0.2,
        };
        ContactSupervisor::new(&cfg, axes).ok()
    }

    /// The supervisor of [`Task::push_signs`]'s force axis that re-approaches after safe mode
    /// when the task has no `[task.contact]` (`None`: it has one, or no one-sided force).
    pub fn recovery(&self) -> Option<ContactSupervisor> {
        self.recovery
    }

    /// `[task.spec]`, if the scenario states one.
    pub fn spec(&self) -> Option<&TaskSpec> {
        self.spec.as_ref()
    }

    /// Number of task axes.
    pub fn axes(&self) -> usize {
        self.axes
    }

    /// The setpoint at task time `t_s`. Pure, no allocation.
    pub fn at(&self, t_s: f64) -> Setpoint {
        let mut sp = Setpoint::zero();
        for i in 0..self.axes {
            let p = self.position[i].at(t_s);
            sp.x_m[i] = p.value;
            sp.xd_m_s[i] = p.rate;
            sp.xdd_m_s2[i] = p.accel;
            sp.f_n[i] = self.force[i].at(t_s).value;
        }
        if let Some(ff) = &self.feedforward {
            let (n, a) = (ff.normal, ff.along);
            let y = sp.x_m[a];
            let (yd, ydd) = (sp.xd_m_s[a], sp.xdd_m_s2[a]);
            let (slope, curv) = (ff.surface.slope(y), ff.surface.curvature(y));
            let f = self.force[n].at(t_s);
            sp.x_m[n] += ff.surface.height_m(y) - ff.surface.base_z_m + f.value * ff.inv_ke;
            sp.xd_m_s[n] += slope * yd + f.rate * ff.inv_ke;
            sp.xdd_m_s2[n] += curv * yd * yd + slope * ydd + f.accel * ff.inv_ke;
        }
        sp
    }

    /// Time after which no setpoint changes [s].
    pub fn settled_after_s(&self) -> f64 {
        self.position[..self.axes]
            .iter()
            .chain(self.force[..self.axes].iter())
            .map(Channel::settled_after_s)
            .fold(0.0, f64::max)
    }

    /// The contact supervisor of `[task.contact]`, in its initial state (`None`: off).
    pub fn contact(&self) -> Option<ContactSupervisor> {
        self.contact
    }

    /// The position channel of axis `i` (for checks over the whole task, e.g. reach).
    pub fn position_channel(&self, i: usize) -> &Channel {
        &self.position[i]
    }
}

fn add_segments(
    channels: &mut [Channel; MAX_AXES],
    segs: &[(&str, f64, f64, f64)],
    axes: &[&str],
    table: &str,
    to_key: &str,
    duration_s: f64,
) -> Result<(), KeyError> {
    for (n, &(axis, start, end, to)) in segs.iter().enumerate() {
        let key = format!("{table}[{n}]");
        let i = axes.iter().position(|a| *a == axis).ok_or_else(|| {
            err(
                format!("{key}.axis"),
                format!("unknown axis {axis:?}: expected one of {}", axes.join(", ")),
            )
        })?;
        if !(start.is_finite() && start >= 0.0) {
            return Err(err(
                format!("{key}.start_s"),
                format!("must be a finite time >= 0 s, got {start}"),
            ));
        }
        if !(end.is_finite() && end > start) {
            return Err(err(
                format!("{key}.end_s"),
                format!("must be later than start_s = {start} s, got {end}"),
            ));
        }
        if end > duration_s {
            return Err(err(
                format!("{key}.end_s"),
                format!(
                    "ends at {end} s, after the scenario's end (scenario.duration_s = {duration_s} s): the move would be cut short; end it earlier or lengthen the scenario"
                ),
            ));
        }
        if !to.is_finite() {
            return Err(err(format!("{key}.{to_key}"), "must be a finite number"));
        }
        let ch = &mut channels[i];
        if ch.len == MAX_SEGMENTS {
            return Err(err(
                key,
                format!("at most {MAX_SEGMENTS} segments per axis and channel"),
            ));
        }
        let from = if ch.len == 0 {
            ch.initial
        } else {
            ch.segments[ch.len - 1].to
        };
        if ch.len > 0 && start < ch.segments[ch.len - 1].end_s {
            return Err(err(
                format!("{key}.start_s"),
                format!(
                    "segments of axis {axis} must be in time order without overlap: this one starts at {start} s, before the previous one ends at {} s",
                    ch.segments[ch.len - 1].end_s
                ),
            ));
        }
        ch.segments[ch.len] = Quintic {
            start_s: start,
            end_s: end,
            from,
            to,
        };
        ch.len += 1;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> TaskConfig {
        TaskConfig {
            start_x_m: vec![2.05, 0.0],
            start_f_n: vec![0.0, -100.0],
            position: vec![
                PositionSegment {
                    axis: "y".into(),
                    start_s: 1.0,
                    end_s: 4.0,
                    to_m: 2.95,
                },
                PositionSegment {
                    axis: "z".into(),
                    start_s: 4.5,
                    end_s: 5.0,
                    to_m: 0.05,
                },
            ],
            force: vec![ForceSegment {
                axis: "z".into(),
                start_s: 4.5,
                end_s: 5.0,
                to_n: 0.0,
            }],
            surface_feedforward: None,
            contact: None,
            spec: None,
        }
    }

    #[test]
    fn surface_feedforward_follows_the_known_geometry() {
        let mut c = paper();
        c.surface_feedforward = Some(SurfaceFeedforward {
            normal_axis: "z".into(),
            along_axis: "y".into(),
            stiffness_n_per_m: 1e6,
            surface: SurfaceConfig::paper(),
        });
        let task = Task::new(&c, &["y", "z"], 6.0).unwrap();
        let plain = Task::new(&paper(), &["y", "z"], 6.0).unwrap();
        // On the flat: the penetration at -100 N, 0.1 mm.
        assert!((task.at(0.5).x_m[1] - (-1e-4)).abs() < 1e-15);
        // Mid-slope y_d = 2.5 at t = 2.5 s: z_s = -5 mm.
        let sp = task.at(2.5);
        assert!((sp.x_m[1] - (-0.005 - 1e-4)).abs() < 1e-12, "{}", sp.x_m[1]);
        // The feedforward's velocity is the derivative of its position.
        let h = 1e-6;
        let fd = (task.at(2.3 + h).x_m[1] - task.at(2.3 - h).x_m[1]) / (2.0 * h);
        assert!((fd - task.at(2.3).xd_m_s[1]).abs() < 1e-7);
        assert_eq!(task.at(2.5).x_m[0], plain.at(2.5).x_m[0]);
        let mut bad = c.clone();
        bad.surface_feedforward.as_mut().unwrap().stiffness_n_per_m = 0.0;
        assert_eq!(
            Task::new(&bad, &["y", "z"], 6.0).unwrap_err().key,
            "surface_feedforward.stiffness_n_per_m"
        );
    }

    #[test]
    fn quintic_has_zero_rate_and_accel_at_both_ends_and_hits_the_target() {
        let task = Task::new(&paper(), &["y", "z"], 6.0).unwrap();
        let a = task.at(1.0);
        assert_eq!(a.x_m[0], 2.05);
        assert_eq!((a.xd_m_s[0], a.xdd_m_s2[0]), (0.0, 0.0));
        let mid = task.at(2.5);
        assert!((mid.x_m[0] - 2.5).abs() < 1e-12);
        // Peak velocity of a quintic is 15/8 of the mean velocity.
        assert!((mid.xd_m_s[0] - 15.0 / 8.0 * 0.9 / 3.0).abs() < 1e-12);
        let end = task.at(4.0);
        assert!((end.x_m[0] - 2.95).abs() < 1e-12 && end.xd_m_s[0] == 0.0);
        assert!(task.at(3.999_999).xdd_m_s2[0].abs() < 1e-4);
        assert_eq!(task.at(6.0).f_n, [0.0; MAX_AXES]);
        assert_eq!(task.at(0.0).f_n[..2], [0.0, -100.0]);
        assert!((task.at(6.0).x_m[1] - 0.05).abs() < 1e-15);
        assert_eq!(task.settled_after_s(), 5.0);
    }

    #[test]
    fn rate_is_the_derivative_of_value() {
        let task = Task::new(&paper(), &["y", "z"], 6.0).unwrap();
        let h = 1e-6;
        for t in [1.3, 2.0, 3.7] {
            let fd = (task.at(t + h).x_m[0] - task.at(t - h).x_m[0]) / (2.0 * h);
            assert!((fd - task.at(t).xd_m_s[0]).abs() < 1e-6);
            let fdd = (task.at(t + h).xd_m_s[0] - task.at(t - h).xd_m_s[0]) / (2.0 * h);
            assert!((fdd - task.at(t).xdd_m_s2[0]).abs() < 1e-5);
        }
    }

    #[test]
    fn bad_segments_name_the_key() {
        let mut c = paper();
        c.position[0].axis = "x".into();
        assert_eq!(
            Task::new(&c, &["y", "z"], 6.0).unwrap_err().key,
            "position[0].axis"
        );
        let mut c = paper();
        c.position[1] = PositionSegment {
            axis: "y".into(),
            start_s: 3.0,
            end_s: 5.0,
            to_m: 2.0,
        };
        let e = Task::new(&c, &["y", "z"], 6.0).unwrap_err();
        assert_eq!(e.key, "position[1].start_s");
        assert!(e.problem.contains("overlap"));
        let mut c = paper();
        c.force[0].end_s = 4.0;
        assert_eq!(
            Task::new(&c, &["y", "z"], 6.0).unwrap_err().key,
            "force[0].end_s"
        );
        let mut c = paper();
        c.start_f_n = vec![1.0];
        assert!(
            Task::new(&c, &["y", "z"], 6.0)
                .unwrap_err()
                .problem
                .contains("expected 2 values")
        );
        let mut c = paper();
        c.force[0].end_s = 6.5;
        let e = Task::new(&c, &["y", "z"], 6.0).unwrap_err();
        assert_eq!(e.key, "force[0].end_s");
        assert!(e.problem.contains("after the scenario's end"), "{e}");
    }
}

/// Resume blend: when the controller returns to run mode, the task setpoint may be far from
/// where the arm is. The setpoint then starts at the measured position and force and joins
/// the task along a quintic over `duration_s`, so the torque does not jump.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blend {
    axes: usize,
    start_s: f64,
    duration_s: f64,
    dx_m: AxisArray,
    df_n: AxisArray,
}

impl Blend {
    /// A blend of `axes` task axes starting at `t_s` from `measured_x_m`/`measured_f_n`
    /// towards the setpoint `sp`.
    pub fn start(
        axes: usize,
        t_s: f64,
        duration_s: f64,
        sp: &Setpoint,
        measured_x_m: &AxisArray,
        measured_f_n: &AxisArray,
    ) -> Self {
        let mut dx_m = [0.0; MAX_AXES];
        let mut df_n = [0.0; MAX_AXES];
        for i in 0..axes {
            dx_m[i] = measured_x_m[i] - sp.x_m[i];
            df_n[i] = measured_f_n[i] - sp.f_n[i];
        }
        Blend {
            axes,
            start_s: t_s,
            duration_s: duration_s.max(1e-6),
            dx_m,
            df_n,
        }
    }

    /// `sp` with the remaining offset applied at `t_s`; `None` once the blend is over.
    pub fn apply(&self, t_s: f64, sp: &Setpoint) -> Option<Setpoint> {
        let d = self.duration_s;
        let tau = (t_s - self.start_s) / d;
        if tau >= 1.0 {
            return None;
        }
        let tau = tau.max(0.0);
        // Remaining fraction r = 1 - s(tau), with s the quintic of `Channel::at`.
        let r = 1.0 - tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau));
        let dr = -30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / d;
        let ddr = -60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (d * d);
        let mut out = *sp;
        for i in 0..self.axes {
            out.x_m[i] += self.dx_m[i] * r;
            out.xd_m_s[i] += self.dx_m[i] * dr;
            out.xdd_m_s2[i] += self.dx_m[i] * ddr;
            out.f_n[i] += self.df_n[i] * r;
        }
        Some(out)
    }
}

#[cfg(test)]
mod blend_tests {
    use super::*;

    #[test]
    fn blend_starts_at_the_measurement_and_ends_on_the_task() {
        let mut sp = Setpoint::zero();
        sp.x_m[0] = 2.0;
        sp.f_n[1] = -100.0;
        let mut x = [0.0; MAX_AXES];
        x[..2].copy_from_slice(&[2.1, 0.05]);
        let b = Blend::start(2, 3.0, 1.0, &sp, &x, &[0.0; MAX_AXES]);
        let at0 = b.apply(3.0, &sp).unwrap();
        assert!((at0.x_m[0] - 2.1).abs() < 1e-12 && (at0.x_m[1] - 0.05).abs() < 1e-12);
        assert_eq!(at0.f_n, [0.0; MAX_AXES]);
        assert_eq!(at0.xd_m_s, [0.0; MAX_AXES]);
        let mid = b.apply(3.5, &sp).unwrap();
        assert!((mid.x_m[0] - 2.05).abs() < 1e-12);
        assert!(b.apply(4.0, &sp).is_none());
    }
}
