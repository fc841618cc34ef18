//! The controller's configuration: the `[scenario]`, `[controller]` and `[task]` tables of a
//! scenario file, read with serde and validated once into the form the loop uses ("parse,
//! don't validate"). Every error names the file and the key, and says what is expected.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;
use tdyn_analysis::{AxisSpec, ContactLoop, Discretization, Environment, SosFilter};
use tdyn_model::{TwoLinkParams, TwoLinkPlanar};
use tdyn_rt::RtSettings;

use crate::law::LawConfig;
use crate::task::{Task, TaskConfig};

/// The paper scenario (SPEC section 2), compiled in so the binaries work from any folder.
pub const PAPER_SCENARIO: &str = include_str!("../../deploy/scenarios/paper.toml");

/// Task axis names of the planar two-link arm.
pub const PLANAR2_AXES: [&str; 2] = ["y", "z"];

/// `[scenario]`: what the run is.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ScenarioMeta {
    /// Short name (used for the output folder).
    pub name: String,
    /// One line on what the scenario shows.
    #[serde(default)]
    pub description: String,
    /// Length of the task [s]; the controller stops after it.
    pub duration_s: f64,
}

/// How a control cycle is released.
#[derive(
    Debug, Clone, Copy, Default, Deserialize, serde::Serialize, PartialEq, Eq, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Tick {
    /// Own absolute-deadline clock on CLOCK_MONOTONIC; reads the newest samples.
    #[default]
    Timer,
    /// Each new joint_state releases one cycle (the plant owns the clock).
    State,
}

impl Tick {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Tick::Timer => "timer",
            Tick::State => "state",
        }
    }
}

/// `[controller.axes.<name>]`: target dynamics of one task axis,
/// `(s^2 + Kv s + Kp) xc = H(s) fc`, `H = num/den`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    /// `Kp` [1/s^2].
    pub kp_per_s2: f64,
    /// `Kv` [1/s].
    pub kv_per_s: f64,
    /// Numerator of `H`, highest power of s first [m/(s^2 N) scaled]. Empty or all zero: `H = 0`.
    #[serde(default)]
    pub h_num: Vec<f64>,
    /// Denominator of `H`, highest power first (normalized to monic).
    #[serde(default = "one")]
    pub h_den: Vec<f64>,
}

fn one() -> Vec<f64> {
    vec![1.0]
}

/// `[controller.inverse]`: handling of a near-singular Jacobian.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct InverseConfig {
    /// Smallest singular value of `J` [m/rad] below which the damped inverse is used (the
    /// paper's task stays above 1 m/rad; the stretched elbow is at 0).
    pub sigma_min_m_per_rad: f64,
    /// Largest damping of the damped least-squares inverse, reached at `det J = 0` [m/rad].
    pub dls_lambda_max: f64,
}

impl Default for InverseConfig {
    fn default() -> Self {
        InverseConfig {
            sigma_min_m_per_rad: 0.05,
            dls_lambda_max: 0.05,
        }
    }
}

/// `[controller.watchdog]`: when inputs count as stale or invalid.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct WatchdogConfig {
    /// Cycles without a new joint_state (or force sample) before safe mode.
    pub stale_cycles: u64,
    /// Consecutive good cycles before leaving safe mode.
    pub recover_cycles: u64,
    /// With a lockstep plant nothing moves while the controller waits, so staleness is
    /// judged on wall time instead: no state for this long means the plant is gone [s].
    pub lockstep_timeout_s: f64,
    /// Largest |q| accepted [rad], per joint.
    pub q_limit_rad: Vec<f64>,
    /// Largest |qd| accepted [rad/s], per joint.
    pub qd_limit_rad_s: Vec<f64>,
    /// Largest |f| accepted [N], per task axis.
    pub f_limit_n: Vec<f64>,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        WatchdogConfig {
            stale_cycles: 5,
            recover_cycles: 50,
            lockstep_timeout_s: 2.0,
            q_limit_rad: vec![2.0 * std::f64::consts::PI; 2],
            qd_limit_rad_s: vec![20.0; 2],
            f_limit_n: vec![5000.0; 2],
        }
    }
}

/// `[controller.limits]`: torque conditioning, the last step before publishing.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// Saturation |tau| per joint [N m].
    pub tau_max_nm: Vec<f64>,
    /// Rate limit |dtau/dt| per joint [N m/s].
    pub tau_rate_max_nm_per_s: Vec<f64>,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        LimitsConfig {
            tau_max_nm: vec![3000.0; 2],
            tau_rate_max_nm_per_s: vec![2.0e6; 2],
        }
    }
}

/// `[controller.safe]`: the safe law (gravity compensation plus joint damping).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SafeConfig {
    /// Joint damping [N m s/rad], per joint.
    pub damping_nms_per_rad: Vec<f64>,
}

impl Default for SafeConfig {
    fn default() -> Self {
        SafeConfig {
            damping_nms_per_rad: vec![60.0; 2],
        }
    }
}

/// `[controller.expected_environment]`: the environment the compensator was designed for;
/// the start-up stability check uses it.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ExpectedEnvironment {
    /// Stiffness `K_E` [N/m].
    pub stiffness_n_per_m: f64,
    /// Damping `C_E` [N s/m].
    pub damping_ns_per_m: f64,
    /// Mass `M_E` [kg].
    pub mass_kg: f64,
}

impl Default for ExpectedEnvironment {
    fn default() -> Self {
        ExpectedEnvironment {
            stiffness_n_per_m: 1.0e6,
            damping_ns_per_m: 0.0,
            mass_kg: 0.0,
        }
    }
}

/// `[controller]` of the scenario file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Control period [s] (0.001 for 1 kHz).
    pub period_s: f64,
    /// How cycles are released.
    #[serde(default)]
    pub tick: Tick,
    /// Discretization of every `H_i` (`tustin` or `zoh`).
    #[serde(default)]
    pub discretization: Discretization,
    /// How long to wait for the first joint_state before giving up [s].
    #[serde(default = "default_wait")]
    pub wait_for_plant_s: f64,
    /// Publish controller_status every this many cycles (100 = 10 Hz at 1 kHz).
    #[serde(default = "default_status_every")]
    pub status_every_cycles: u64,
    /// Run even when the stability check fails (for studies; never on real drives).
    #[serde(default)]
    pub allow_unstable: bool,
    /// The controller's model of the arm (its estimate `M_hat`, `v_hat`).
    pub model: TwoLinkParams,
    /// Target dynamics per task axis (`y`, `z`).
    pub axes: BTreeMap<String, AxisConfig>,
    /// Near-singular Jacobian handling.
    #[serde(default)]
    pub inverse: InverseConfig,
    /// Input watchdog.
    #[serde(default)]
    pub watchdog: WatchdogConfig,
    /// Torque conditioning.
    #[serde(default)]
    pub limits: LimitsConfig,
    /// Safe law.
    #[serde(default)]
    pub safe: SafeConfig,
    /// Environment assumed by the stability check.
    #[serde(default)]
    pub expected_environment: ExpectedEnvironment,
    /// Real-time treatment of the loop thread.
    #[serde(default)]
    pub rt: RtSettings,
}

fn default_wait() -> f64 {
    10.0
}
fn default_status_every() -> u64 {
    100
}

/// What the controller reads from a scenario file. The plant's table is ignored here.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerFile {
    /// `[scenario]`.
    pub scenario: ScenarioMeta,
    /// `[controller]`.
    pub controller: ControllerConfig,
    /// `[task]`.
    pub task: TaskConfig,
    /// `[plant]`: read by the plant, not here.
    #[serde(default)]
    pub plant: Option<toml::Value>,
}

/// A config that cannot be used. Displays as `file: key: message`.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
#[error("{file}: {key}: {message}")]
pub struct ConfigError {
    /// File the config came from (`<built-in paper scenario>` for the default).
    pub file: String,
    /// Key path, e.g. `controller.axes.z.h_den`.
    pub key: String,
    /// What is wrong and what is expected.
    pub message: String,
}

/// Reads a scenario file's text: `path`, or the built-in paper scenario when `None`.
/// Returns (name for messages, text).
pub fn read_scenario_text(path: Option<&Path>) -> Result<(String, String), ConfigError> {
    match path {
        None => Ok((
            "<built-in paper scenario>".to_string(),
            PAPER_SCENARIO.to_string(),
        )),
        Some(p) => {
            let name = p.display().to_string();
            std::fs::read_to_string(p)
                .map(|t| (name.clone(), t))
                .map_err(|e| ConfigError {
                    file: name,
                    key: "-".to_string(),
                    message: format!("cannot read the scenario file: {e}"),
                })
        }
    }
}

/// Parses TOML `text` (from `file`) into `T`, mapping serde's message (which names the key,
/// the line and what was expected) into a [`ConfigError`].
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    file: &str,
    text: &str,
) -> Result<T, ConfigError> {
    toml::from_str(text).map_err(|e: toml::de::Error| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].lines().count().max(1));
        ConfigError {
            file: match line {
                Some(l) => format!("{file}:{l}"),
                None => file.to_string(),
            },
            key: "parse".to_string(),
            message: e.message().trim().to_string(),
        }
    })
}

/// Everything the loop needs, validated.
#[derive(Debug, Clone)]
pub struct Validated {
    /// `[scenario]`.
    pub meta: ScenarioMeta,
    /// The raw `[controller]` (for reports).
    pub raw: ControllerConfig,
    /// The controller's arm model.
    pub model: TwoLinkPlanar,
    /// Law gains and discretized compensators.
    pub law: LawConfig<2>,
    /// The task.
    pub task: Task<2>,
    /// Period [ns].
    pub period_ns: u64,
    /// Watchdog limits, per joint / axis.
    pub q_limit_rad: [f64; 2],
    /// Largest |qd| [rad/s].
    pub qd_limit_rad_s: [f64; 2],
    /// Largest |f| [N].
    pub f_limit_n: [f64; 2],
    /// Torque saturation [N m].
    pub tau_max_nm: [f64; 2],
    /// Torque rate limit per cycle [N m].
    pub tau_step_max_nm: [f64; 2],
    /// Safe-law damping [N m s/rad].
    pub safe_damping: [f64; 2],
    /// Where it came from.
    pub file: String,
}

/// The start-up stability check (paper Eq. 10, and the sampled loop at the real rate with
/// the real discretization): the same analysis `tdyn analyze` runs. An axis with `H = 0`
/// has no contact loop to check.
fn check_contact_stability(
    name: &str,
    a: &AxisConfig,
    period_s: f64,
    method: Discretization,
    env: &ExpectedEnvironment,
) -> Result<(), String> {
    if a.h_num.iter().all(|v| *v == 0.0) {
        return Ok(());
    }
    let spec = AxisSpec::new(a.kp_per_s2, a.kv_per_s, &a.h_num, &a.h_den);
    let environment = Environment {
        me_kg: env.mass_kg,
        ce_ns_per_m: env.damping_ns_per_m,
        ke_n_per_m: env.stiffness_n_per_m,
    };
    let lp = ContactLoop::new(&spec, &environment).map_err(|err| err.to_string())?;
    let fmt_roots = |roots: &[tdyn_analysis::C64]| {
        roots
            .iter()
            .map(|r| format!("{:.4}{:+.4}j", r.re, r.im))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let roots = lp.continuous_roots().map_err(|err| err.to_string())?;
    let stable_c = lp.is_stable_continuous().map_err(|err| err.to_string())?;
    let poles = lp
        .discrete_poles(period_s, method, 0)
        .map_err(|err| err.to_string())?;
    let stable_d = tdyn_analysis::contact::all_in_unit_disc(&poles);
    if stable_c && stable_d {
        return Ok(());
    }
    let radius = poles.iter().map(|p| p.norm()).fold(0.0, f64::max);
    Err(format!(
        "the contact loop of axis {name} is unstable against the expected environment (K_E = {} N/m, C_E = {} N s/m, M_E = {} kg): continuous roots of G D + E N: [{}]{}; sampled loop at {} s ({:?}): largest |z| = {radius:.4}{}. Redesign H (tdyn design, then check with tdyn analyze), or set controller.allow_unstable = true for a study (never on real drives)",
        env.stiffness_n_per_m,
        env.damping_ns_per_m,
        env.mass_kg,
        fmt_roots(&roots),
        if stable_c {
            " (stable)"
        } else {
            " (a root with Re >= 0)"
        },
        period_s,
        method,
        if stable_d {
            " (stable)"
        } else {
            " (outside the unit circle)"
        },
    ))
}

impl Validated {
    /// Parses and validates scenario `text` from `file`.
    pub fn from_text(file: &str, text: &str) -> Result<Validated, ConfigError> {
        let parsed: ControllerFile = parse_toml(file, text)?;
        Validated::new(file, parsed)
    }

    /// Validates an already parsed file.
    pub fn new(file: &str, parsed: ControllerFile) -> Result<Validated, ConfigError> {
        let e = |key: &str, message: String| ConfigError {
            file: file.to_string(),
            key: key.to_string(),
            message,
        };
        let c = &parsed.controller;
        let meta = parsed.scenario.clone();
        if !(meta.duration_s.is_finite() && meta.duration_s > 0.0) {
            return Err(e(
                "scenario.duration_s",
                format!("must be a time > 0 s, got {}", meta.duration_s),
            ));
        }
        if !(c.period_s.is_finite() && c.period_s >= 1e-5 && c.period_s <= 0.1) {
            return Err(e(
                "controller.period_s",
                format!(
                    "must be a period between 1e-5 and 0.1 s (0.001 for 1 kHz), got {}",
                    c.period_s
                ),
            ));
        }
        if !(c.wait_for_plant_s.is_finite() && c.wait_for_plant_s > 0.0) {
            return Err(e(
                "controller.wait_for_plant_s",
                format!("must be > 0 s, got {}", c.wait_for_plant_s),
            ));
        }
        if c.status_every_cycles == 0 {
            return Err(e(
                "controller.status_every_cycles",
                "must be at least 1".to_string(),
            ));
        }
        c.model
            .validate()
            .map_err(|pe| e(&format!("controller.model.{}", pe.key), pe.problem.clone()))?;
        let model = TwoLinkPlanar::new(c.model)
            .map_err(|pe| e(&format!("controller.model.{}", pe.key), pe.problem.clone()))?;
        for name in c.axes.keys() {
            if !PLANAR2_AXES.contains(&name.as_str()) {
                return Err(e(
                    &format!("controller.axes.{name}"),
                    format!(
                        "unknown axis: the planar arm has axes {}",
                        PLANAR2_AXES.join(" and ")
                    ),
                ));
            }
        }
        let mut kp = [0.0; 2];
        let mut kv = [0.0; 2];
        let mut h = [SosFilter::zero(); 2];
        for (i, name) in PLANAR2_AXES.iter().enumerate() {
            let key = format!("controller.axes.{name}");
            let a = c.axes.get(*name).ok_or_else(|| {
                e(
                    &key,
                    "missing: give kp_per_s2, kv_per_s and optionally h_num, h_den".to_string(),
                )
            })?;
            // G(s) = s^2 + Kv s + Kp is stable iff Kp > 0 and Kv > 0.
            if !(a.kp_per_s2.is_finite() && a.kp_per_s2 > 0.0) {
                return Err(e(
                    &format!("{key}.kp_per_s2"),
                    format!(
                        "must be > 0 1/s^2 (free motion must be stable), got {}",
                        a.kp_per_s2
                    ),
                ));
            }
            if !(a.kv_per_s.is_finite() && a.kv_per_s > 0.0) {
                return Err(e(
                    &format!("{key}.kv_per_s"),
                    format!(
                        "must be > 0 1/s (free motion must be stable), got {}",
                        a.kv_per_s
                    ),
                ));
            }
            kp[i] = a.kp_per_s2;
            kv[i] = a.kv_per_s;
            let num_is_zero = a.h_num.iter().all(|v| *v == 0.0);
            h[i] = if num_is_zero
                && a.h_den.iter().all(|v| v.is_finite())
                && a.h_den.iter().any(|v| *v != 0.0)
            {
                SosFilter::zero()
            } else {
                SosFilter::design(&a.h_num, &a.h_den, c.period_s, c.discretization)
                    .map_err(|fe| e(&format!("{key}.h_num / h_den"), fe.to_string()))?
            };
        }
        let inv = &c.inverse;
        if !(inv.sigma_min_m_per_rad.is_finite() && inv.sigma_min_m_per_rad >= 0.0) {
            return Err(e(
                "controller.inverse.sigma_min_m_per_rad",
                format!("must be >= 0 m/rad, got {}", inv.sigma_min_m_per_rad),
            ));
        }
        if !(inv.dls_lambda_max.is_finite() && inv.dls_lambda_max > 0.0) {
            return Err(e(
                "controller.inverse.dls_lambda_max",
                format!("must be > 0 m/rad, got {}", inv.dls_lambda_max),
            ));
        }
        let w = &c.watchdog;
        if w.stale_cycles == 0 {
            return Err(e(
                "controller.watchdog.stale_cycles",
                "must be at least 1 cycle".to_string(),
            ));
        }
        if !(w.lockstep_timeout_s.is_finite() && w.lockstep_timeout_s > 0.0) {
            return Err(e(
                "controller.watchdog.lockstep_timeout_s",
                format!("must be > 0 s, got {}", w.lockstep_timeout_s),
            ));
        }
        let positive2 = |key: &str, v: &[f64], unit: &str| -> Result<[f64; 2], ConfigError> {
            if v.len() != 2 {
                return Err(e(
                    key,
                    format!(
                        "expected 2 values [{unit}], one per joint or axis, got {}",
                        v.len()
                    ),
                ));
            }
            for (j, x) in v.iter().enumerate() {
                if !(x.is_finite() && *x > 0.0) {
                    return Err(e(
                        &format!("{key}[{j}]"),
                        format!("must be > 0 {unit}, got {x}"),
                    ));
                }
            }
            Ok([v[0], v[1]])
        };
        let q_limit_rad = positive2("controller.watchdog.q_limit_rad", &w.q_limit_rad, "rad")?;
        let qd_limit_rad_s = positive2(
            "controller.watchdog.qd_limit_rad_s",
            &w.qd_limit_rad_s,
            "rad/s",
        )?;
        let f_limit_n = positive2("controller.watchdog.f_limit_n", &w.f_limit_n, "N")?;
        let tau_max_nm = positive2("controller.limits.tau_max_nm", &c.limits.tau_max_nm, "N m")?;
        let rate = positive2(
            "controller.limits.tau_rate_max_nm_per_s",
            &c.limits.tau_rate_max_nm_per_s,
            "N m/s",
        )?;
        let safe_damping = positive2(
            "controller.safe.damping_nms_per_rad",
            &c.safe.damping_nms_per_rad,
            "N m s/rad",
        )?;
        let env = &c.expected_environment;
        for (k, v) in [
            ("stiffness_n_per_m", env.stiffness_n_per_m),
            ("damping_ns_per_m", env.damping_ns_per_m),
            ("mass_kg", env.mass_kg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(e(
                    &format!("controller.expected_environment.{k}"),
                    format!("must be >= 0, got {v}"),
                ));
            }
        }
        c.rt.validate().map_err(|m| e("controller.rt", m))?;
        if !c.allow_unstable {
            for name in PLANAR2_AXES {
                check_contact_stability(name, &c.axes[name], c.period_s, c.discretization, env)
                    .map_err(|m| e(&format!("controller.axes.{name}"), m))?;
            }
        }
        let task = Task::new(&parsed.task, &PLANAR2_AXES).map_err(|te| e(&te.key, te.message))?;
        let law = LawConfig {
            kp,
            kv,
            h,
            sigma_min_m_per_rad: inv.sigma_min_m_per_rad,
            dls_lambda_max: inv.dls_lambda_max,
        };
        Ok(Validated {
            meta,
            raw: c.clone(),
            model,
            law,
            task,
            period_ns: (c.period_s * 1e9).round() as u64,
            q_limit_rad,
            qd_limit_rad_s,
            f_limit_n,
            tau_max_nm,
            tau_step_max_nm: [rate[0] * c.period_s, rate[1] * c.period_s],
            safe_damping,
            file: file.to_string(),
        })
    }

    /// Number of cycles of the task.
    pub fn task_cycles(&self) -> u64 {
        (self.meta.duration_s / self.raw.period_s).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_paper_scenario_is_valid() {
        let v = Validated::from_text("paper", PAPER_SCENARIO).unwrap();
        assert_eq!(v.task_cycles(), 6000);
        assert_eq!(v.law.kp, [400.0, 400.0]);
        assert!(v.law.h[0].is_zero());
        assert_eq!(v.law.h[1].order(), 2);
    }

    fn with(old: &str, new: &str) -> String {
        assert!(
            PAPER_SCENARIO.contains(old),
            "test fixture: {old:?} not in the paper scenario"
        );
        PAPER_SCENARIO.replacen(old, new, 1)
    }

    #[test]
    fn wrong_type_names_key_line_and_expectation() {
        let text = with("kp_per_s2 = 400.0", "kp_per_s2 = \"fast\"");
        let err = Validated::from_text("s.toml", &text).unwrap_err();
        let msg = err.to_string();
        assert!(msg.starts_with("s.toml:"), "{msg}");
        assert!(msg.contains("float") || msg.contains("f64"), "{msg}");
    }

    #[test]
    fn unknown_key_is_refused() {
        let text = with("kp_per_s2 = 400.0", "kp_per_s2 = 400.0\nkpp = 1.0");
        let msg = Validated::from_text("s.toml", &text)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("unknown field `kpp`"), "{msg}");
    }

    #[test]
    fn missing_key_is_named() {
        let text = with("period_s = 0.001            # 1 kHz", "");
        let msg = Validated::from_text("s.toml", &text)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("missing field `period_s`"), "{msg}");
    }

    #[test]
    fn non_positive_gain_names_the_axis_key() {
        let text = with("kv_per_s = 40.0", "kv_per_s = -40.0");
        let err = Validated::from_text("s.toml", &text).unwrap_err();
        assert!(err.key.ends_with(".kv_per_s"), "{err}");
    }

    #[test]
    fn unstable_compensator_is_refused_with_its_roots_unless_allowed() {
        // Ten times the paper's numerator: the contact loop goes unstable at 1 kHz.
        let text = with(
            "h_num = [0.0640, 2.5600, 25.600]",
            "h_num = [0.640, 25.600, 256.00]",
        );
        let err = Validated::from_text("s.toml", &text).unwrap_err();
        assert_eq!(err.key, "controller.axes.z", "{err}");
        assert!(
            err.message.contains("unstable") && err.message.contains("largest |z|"),
            "{err}"
        );
        let allowed = text.replacen(
            "status_every_cycles = 100   # controller_status",
            "allow_unstable = true\nstatus_every_cycles = 100   # controller_status",
            1,
        );
        assert!(Validated::from_text("s.toml", &allowed).is_ok());
        // A stiffer expected environment than the design tolerates is refused too.
        let stiff = with(
            "stiffness_n_per_m = 1.0e6\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
            "stiffness_n_per_m = 1.0e8\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
        );
        assert!(
            Validated::from_text("s.toml", &stiff)
                .unwrap_err()
                .message
                .contains("K_E = 100000000")
        );
    }

    #[test]
    fn improper_compensator_is_refused() {
        let text = with(
            "h_num = [0.0640, 2.5600, 25.600]",
            "h_num = [1.0, 0.0640, 2.5600, 25.600]",
        );
        let err = Validated::from_text("s.toml", &text).unwrap_err();
        assert!(err.key.contains("axes.z.h_num"), "{err}");
        assert!(err.message.contains("proper"), "{err}");
    }
}
