//! Validation: the raw tables of [`super::schema`] become [`Validated`], the form the core and
//! the shell use ("parse, don't validate"). Every refusal names the key and says what to
//! give instead; values that are each fine but cannot work together are refused here too
//! (a task out of reach, periods that differ between plant and controller, a start pose the
//! watchdog would refuse, a segment past the scenario's end).

use std::path::Path;
use tdyn_analysis::{ForceFilter, SosFilter};

use tdyn_model::{Arm, Elbow, TwoLinkPlanar, UrdfArm, UrdfArmConfig};
use tdyn_rt::{LockConfig, RtSettings, Wait};
use tdyn_scenario::check::{self, per};
use tdyn_scenario::{ConfigError, KeyError, parse_toml};

use super::schema::{
    AxisConfig, ControllerConfig, ControllerFile, FrameName, ModelConfig, ScenarioMeta, Tick,
};
use super::stability::{
    LoopTiming, check_contact_stability, path_contact_mass_kg, timing_delay_cycles,
    timing_delay_for,
};
use crate::core::CoreConfig;
use crate::core::cartesian::{
    AxisLawConfig, CartesianAxis, CartesianLaw, CartesianLawConfig, CartesianSettings,
    NullSpaceConfig, OrientationReference, TaskFrame,
};
use crate::core::law::{Law, LawConfig, PlanarLaw};
use crate::core::safety::InputLimits;
use crate::core::sensing::ForceSensing;
use crate::core::task::Task;
use crate::core::types::{JointArray, MAX_AXES, MAX_JOINTS};

/// Task axis names of the planar two-link arm.
pub const PLANAR2_AXES: [&str; 2] = ["y", "z"];

/// Longest task [s] (115 days): task time stays exact in `f64` to well below a microsecond.
pub const MAX_DURATION_S: f64 = 1.0e7;

/// The stiffest environment the start-up check accepts as an expectation [N/m]; beyond it the
/// numbers stop meaning anything physical (steel on steel is about 1e9).
pub const MAX_STIFFNESS_N_PER_M: f64 = 1.0e12;

/// What the shell needs, validated (it never reads the raw tables).
#[derive(Debug, Clone, PartialEq)]
pub struct ShellSettings {
    /// Control period [ns].
    pub period_ns: u64,
    /// What releases a cycle.
    pub tick: Tick,
    /// How long to wait for the plant's first state [ns].
    pub wait_for_plant_ns: u64,
    /// controller_status every this many cycles.
    pub status_every_cycles: u64,
    /// Lockstep: no state for this long is staleness [ns].
    pub lockstep_timeout_ns: u64,
    /// No state for this long ends a task run [ns].
    pub plant_lost_ns: u64,
    /// Largest share of cycles in safe mode of a task completed in run mode.
    pub max_safe_share: f64,
    /// Real-time treatment of the loop thread (as given; resolved at start, when the plant's
    /// clock is known).
    pub rt: RtSettings,
    /// How the loop waits for its release.
    pub wait: Wait,
    /// The phase lock (`tick = "locked"`).
    pub lock: LockConfig,
    /// Joints the plant must have.
    pub dof: usize,
}

/// The arm the controller models and the law that runs on it.
// Built once per process and never moved in the loop: variant sizes do not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum ArmSpec {
    /// The paper's planar two-link arm with its square law (task axes y, z).
    Planar {
        /// The model.
        model: TwoLinkPlanar,
        /// Gains and discretized compensators of the axes y, z.
        law: LawConfig<2>,
    },
    /// An arm from a URDF file with the Cartesian law on up to six axes.
    Urdf {
        /// The model, boxed: it is large and built once.
        arm: Box<UrdfArm>,
        /// The law's validated settings (boxed with the arm: large, built once).
        settings: Box<CartesianSettings>,
        /// The force axes' target dynamics, for the start-up stability check at the pose the
        /// plant reports.
        axes: Vec<(CartesianAxis, AxisConfig)>,
    },
}

/// Everything the controller needs, validated.
#[derive(Debug, Clone)]
pub struct Validated {
    /// `[scenario]`.
    pub meta: ScenarioMeta,
    /// The raw `[controller]` (for reports; the loop uses the validated fields).
    pub raw: ControllerConfig,
    /// The controller's arm and its law's gains.
    pub arm: ArmSpec,
    /// Task axis names, in the order of the task's channels.
    pub axis_names: Vec<&'static str>,
    /// The task.
    pub task: Task,
    /// The force-sensing stage (`[controller.force_sensor]`; `None`: off).
    pub sensing: Option<ForceSensing>,
    /// The core's settings.
    pub core: CoreConfig,
    /// Validity limits of the inputs.
    pub limits: InputLimits,
    /// The shell's settings.
    pub shell: ShellSettings,
    /// Where it came from.
    pub file: String,
}

impl Validated {
    /// Parses and validates scenario `text` from `file`.
    pub fn from_text(file: &str, text: &str) -> Result<Validated, ConfigError> {
        let parsed: ControllerFile = parse_toml(file, text)?;
        Validated::new(file, parsed)
    }

    /// Validates an already parsed file.
    pub fn new(file: &str, parsed: ControllerFile) -> Result<Validated, ConfigError> {
        let at = |table: &'static str| move |e: KeyError| e.in_file(file, table);
        let c = &parsed.controller;
        let meta = parsed.scenario.clone();
        check::within("duration_s", meta.duration_s, 1e-3, MAX_DURATION_S, "s")
            .map_err(at("scenario"))?;
        let period_s = check::within("period_s", c.period_s, 1e-5, 0.1, "s (0.001 for 1 kHz)")
            .map_err(at("controller"))?;
        check::within("wait_for_plant_s", c.wait_for_plant_s, 1e-3, 86_400.0, "s")
            .map_err(at("controller"))?;
        check::count("status_every_cycles", c.status_every_cycles, 1, 1_000_000)
            .map_err(at("controller"))?;
        let (arm, axis_names, needs_moment) = match &c.model {
            ModelConfig::Planar(params) => {
                params.validate().map_err(|pe| {
                    KeyError::new(pe.key, pe.problem).in_file(file, "controller.model")
                })?;
                let model = TwoLinkPlanar::new(*params).map_err(|pe| {
                    KeyError::new(pe.key, pe.problem).in_file(file, "controller.model")
                })?;
                let law = validate_axes(c, &PLANAR2_AXES).map_err(at("controller"))?;
                (ArmSpec::Planar { model, law }, PLANAR2_AXES.to_vec(), false)
            }
            ModelConfig::Urdf(urdf) => urdf_parts(file, c, urdf)?,
        };
        let dof = arm_dof(&arm);
        let axes = axis_names.len();
        validate_inverse(c).map_err(at("controller.inverse"))?;
        let w = &c.watchdog;
        let wd = "controller.watchdog";
        check::count("stale_cycles", w.stale_cycles, 1, 1_000_000).map_err(at(wd))?;
        check::count("recover_cycles", w.recover_cycles, 1, 10_000_000).map_err(at(wd))?;
        check::within(
            "lockstep_timeout_s",
            w.lockstep_timeout_s,
            1e-3,
            3600.0,
            "s",
        )
        .map_err(at(wd))?;
        check::within("plant_lost_s", w.plant_lost_s, 1e-3, 86_400.0, "s").map_err(at(wd))?;
        check::within(
            "max_safe_share",
            w.max_safe_share,
            0.0,
            1.0,
            "(a share of the cycles)",
        )
        .map_err(at(wd))?;
        if w.plant_lost_s < w.lockstep_timeout_s {
            return Err(ConfigError::new(
                file,
                format!("{wd}.plant_lost_s"),
                format!(
                    "must be at least lockstep_timeout_s = {} s (the plant counts as lost only after it was stale), got {}",
                    w.lockstep_timeout_s, w.plant_lost_s
                ),
            ));
        }
        let q_limit: [f64; MAX_JOINTS] = per(
            "q_limit_rad",
            &w.q_limit_rad,
            dof,
            "joint",
            "rad",
            check::positive,
        )
        .map_err(at(wd))?;
        let qd_limit: [f64; MAX_JOINTS] = per(
            "qd_limit_rad_s",
            &w.qd_limit_rad_s,
            dof,
            "joint",
            "rad/s",
            check::positive,
        )
        .map_err(at(wd))?;
        let f_limit: [f64; MAX_AXES] = per(
            "f_limit_n",
            &w.f_limit_n,
            axes,
            "task axis",
            "N",
            check::positive,
        )
        .map_err(at(wd))?;
        let lim = "controller.limits";
        let tau_max: [f64; MAX_JOINTS] = per(
            "tau_max_nm",
            &c.limits.tau_max_nm,
            dof,
            "joint",
            "N m",
            check::positive,
        )
        .map_err(at(lim))?;
        let rate: [f64; MAX_JOINTS] = per(
            "tau_rate_max_nm_per_s",
            &c.limits.tau_rate_max_nm_per_s,
            dof,
            "joint",
            "N m/s",
            check::positive,
        )
        .map_err(at(lim))?;
        let safe_damping: [f64; MAX_JOINTS] = per(
            "damping_nms_per_rad",
            &c.safe.damping_nms_per_rad,
            dof,
            "joint",
            "N m s/rad",
            check::positive,
        )
        .map_err(at("controller.safe"))?;
        let env = &c.expected_environment;
        let ee = "controller.expected_environment";
        check::within(
            "stiffness_n_per_m",
            env.stiffness_n_per_m,
            0.0,
            MAX_STIFFNESS_N_PER_M,
            "N/m",
        )
        .map_err(at(ee))?;
        check::within("damping_ns_per_m", env.damping_ns_per_m, 0.0, 1e9, "N s/m")
            .map_err(at(ee))?;
        check::within("mass_kg", env.mass_kg, 0.0, 1e6, "kg").map_err(at(ee))?;
        c.rt.validate()
            .map_err(|m| ConfigError::new(file, "controller.rt", m))?;
        let period_ns = (period_s * 1e9).round() as u64;
        let lock = c
            .lock
            .validate(period_ns)
            .map_err(|m| ConfigError::new(file, "controller.lock", m))?;
        let spin_us = check::within(
            "spin_us",
            c.spin_us,
            0.0,
            period_s * 1e6,
            "us (at most the period)",
        )
        .map_err(at("controller"))?;
        let task = Task::new(&parsed.task, &axis_names, meta.duration_s).map_err(at("task"))?;
        let sensing = match &c.force_sensor {
            None => None,
            Some(fs) => {
                let s = ForceSensing::new(fs, period_s, c.discretization, meta.duration_s)
                    .map_err(at("controller.force_sensor"))?;
                if fs.tool_mass_kg > 0.0 && !matches!(arm, ArmSpec::Planar { .. }) {
                    return Err(ConfigError::new(
                        file,
                        "controller.force_sensor.tool_mass_kg",
                        "tool gravity compensation is available for the planar arm only (a URDF arm's sensor frame and payload are not modelled yet): set it to 0, or add the tool to the URDF",
                    ));
                }
                if fs.tare_s > 0.0 && task.contact().is_none() {
                    return Err(ConfigError::new(
                        file,
                        "controller.force_sensor.tare_s",
                        "a tare needs [task.contact], which holds the tip in free space while the sensor is averaged (without it the force loop would act on the untared force): add [task.contact] or set tare_s = 0",
                    ));
                }
                Some(s)
            }
        };
        if let ArmSpec::Planar { model, .. } = &arm {
            check_reach(model, &task, meta.duration_s).map_err(at("task"))?;
        }
        if let (false, Some(params)) = (c.allow_unstable, c.model.planar()) {
            // The planar arm's contact pose is the task's start; a URDF arm's is checked at
            // the pose the plant reports (`Validated::check_stability_at`).
            let timing = loop_timing(file, c, parsed.plant.as_ref())?;
            let m_eff = path_contact_mass_kg(params, &task, meta.duration_s)
                .map_err(|m| ConfigError::new(file, "task", m))?;
            for (i, name) in PLANAR2_AXES.iter().enumerate() {
                check_contact_stability(name, &c.axes[*name], &timing, m_eff[i], env)
                    .map_err(|m| ConfigError::new(file, format!("controller.axes.{name}"), m))?;
            }
        }
        if let Some(plant) = &parsed.plant {
            check_against_plant(plant, period_s, &arm, &q_limit).map_err(at("plant"))?;
        }
        let limits = InputLimits {
            dof,
            axes,
            needs_moment,
            q_rad: q_limit,
            qd_rad_s: qd_limit,
            f_n: f_limit,
        };
        let mut step_max = [0.0; MAX_JOINTS];
        for i in 0..dof {
            step_max[i] = rate[i] * period_s;
        }
        let secs = |s: f64| (s * 1e9).round() as u64;
        Ok(Validated {
            meta,
            raw: c.clone(),
            arm,
            axis_names,
            task,
            sensing,
            core: CoreConfig {
                period_s,
                safe_damping,
                tau_max_nm: tau_max,
                tau_step_max_nm: step_max,
                stale_cycles: w.stale_cycles,
                recover_cycles: w.recover_cycles,
            },
            limits,
            shell: ShellSettings {
                period_ns: secs(period_s),
                tick: c.tick,
                wait_for_plant_ns: secs(c.wait_for_plant_s),
                status_every_cycles: c.status_every_cycles,
                lockstep_timeout_ns: secs(w.lockstep_timeout_s),
                plant_lost_ns: secs(w.plant_lost_s),
                max_safe_share: w.max_safe_share,
                rt: c.rt.clone(),
                wait: Wait {
                    mode: c.wait,
                    spin_ns: (spin_us * 1000.0).round() as u64,
                },
                lock,
                dof,
            },
            file: file.to_string(),
        })
    }

    /// Number of cycles of the task.
    pub fn task_cycles(&self) -> u64 {
        (self.meta.duration_s / self.core.period_s).round() as u64
    }

    /// The control law this configuration describes, built once at start-up from the first
    /// state `q_start_rad` (a Cartesian task's tool frame and orientation reference are the
    /// tool's there).
    pub fn build_law(&self, q_start_rad: &JointArray) -> Box<dyn Law> {
        match &self.arm {
            ArmSpec::Planar { model, law } => Box::new(PlanarLaw::new(*model, law.clone())),
            ArmSpec::Urdf { arm, settings, .. } => {
                Box::new(CartesianLaw::new(arm.clone(), **settings, q_start_rad))
            }
        }
    }

    /// The controller core this configuration describes (supervisor, task, law, sensing,
    /// conditioning), built from the plant's first state: what the loop and a sweep's worker
    /// both run.
    pub fn build_core(&self, q_start_rad: &JointArray) -> crate::core::ControllerCore {
        crate::core::ControllerCore::new(self.core, self.build_law(q_start_rad), self.task)
            .with_sensing(self.sensing)
    }

    /// The start-up stability check of a URDF arm's force axes at the pose the plant reports
    /// (the effective mass depends on it), with the timing of `plant_lockstep` and the tick in
    /// use. The planar arm was checked at validation (its contact pose is the task's start).
    pub fn check_stability_at(
        &self,
        q_rad: &JointArray,
        plant_lockstep: bool,
        tick: Tick,
    ) -> Result<(), ConfigError> {
        let ArmSpec::Urdf { arm, axes, .. } = &self.arm else {
            return Ok(());
        };
        if self.raw.allow_unstable {
            return Ok(());
        }
        let timing = LoopTiming {
            period_s: self.core.period_s,
            method: self.raw.discretization,
            torque_delay_cycles: timing_delay_cycles(plant_lockstep, tick == Tick::State),
            torque_delay_fraction: 0.0,
            sensor_delay_cycles: 0,
            force_filter: force_filter(&self.raw).map_err(|e| {
                ConfigError::new(
                    &self.file,
                    format!("controller.force_sensor.{}", e.key),
                    e.problem,
                )
            })?,
        };
        let mut q = tdyn_model::Joints::zeros();
        q.as_mut_slice()[..MAX_JOINTS].copy_from_slice(q_rad);
        for (axis, a) in axes {
            let m_eff = effective_mass_kg(arm, &q, axis.index());
            check_contact_stability(
                axis.name(),
                a,
                &timing,
                m_eff,
                &self.raw.expected_environment,
            )
            .map_err(|m| {
                ConfigError::new(
                    &self.file,
                    format!("controller.axes.{}", axis.name()),
                    format!("at the plant's start pose: {m}"),
                )
            })?;
        }
        Ok(())
    }
}

/// `1 / (J M^-1 J^T)_ii` of world axis `i` (0..3 linear, 3..6 angular) at `q` [kg or kg m^2].
fn effective_mass_kg(arm: &UrdfArm, q: &tdyn_model::Joints, i: usize) -> f64 {
    let t = arm.terms(q, &tdyn_model::Joints::zeros());
    let Some(chol) = t.mass.cholesky() else {
        return f64::INFINITY;
    };
    let row = t.jacobian.row(i).transpose();
    let v = row.dot(&chol.solve(&row));
    if v > 0.0 { 1.0 / v } else { f64::INFINITY }
}

fn arm_dof(arm: &ArmSpec) -> usize {
    match arm {
        ArmSpec::Planar { .. } => 2,
        ArmSpec::Urdf { arm, .. } => arm.dof(),
    }
}

/// A URDF arm: the model, the Cartesian law's axes and settings. Returns the spec, the axis
/// names in channel order, and whether a rotational axis is force controlled (the sensor must
/// then measure moments).
fn urdf_parts(
    file: &str,
    c: &ControllerConfig,
    urdf: &UrdfArmConfig,
) -> Result<(ArmSpec, Vec<&'static str>, bool), ConfigError> {
    let base = Path::new(file).parent().unwrap_or(Path::new("."));
    let arm = UrdfArm::load(urdf, base)
        .map_err(|e| ConfigError::new(file, "controller.model", e.to_string()))?;
    let mut axes: Vec<(CartesianAxis, AxisConfig)> = Vec::new();
    for (name, a) in &c.axes {
        let axis = CartesianAxis::from_name(name).ok_or_else(|| {
            ConfigError::new(
                file,
                format!("controller.axes.{name}"),
                "unknown axis: a Cartesian task has axes x, y, z, rx, ry, rz",
            )
        })?;
        axes.push((axis, a.clone()));
    }
    axes.sort_by_key(|(axis, _)| axis.index());
    let mut law_axes = Vec::new();
    let mut needs_moment = false;
    for (axis, a) in &axes {
        let key = format!("axes.{}", axis.name());
        let h = axis_filter(c, &key, a).map_err(|e| e.in_file(file, "controller"))?;
        needs_moment |= axis.is_rotation() && !h.is_zero();
        law_axes.push(AxisLawConfig {
            axis: *axis,
            kp_per_s2: a.kp_per_s2,
            kv_per_s: a.kv_per_s,
            h,
        });
    }
    let cfg = CartesianLawConfig {
        axes: law_axes,
        frame: match c.cartesian.frame {
            FrameName::World => TaskFrame::World,
            FrameName::Tool => TaskFrame::Tool,
        },
        orientation: match c.cartesian.orientation_rpy_rad {
            Some(rpy) => OrientationReference::Rpy(rpy),
            None => OrientationReference::ToolAtStart,
        },
        null_space: c.null_space.as_ref().map(|n| NullSpaceConfig {
            kp_per_s2: n.kp_per_s2.clone(),
            kv_per_s: n.kv_per_s.clone(),
            q_rest_rad: n.q_rest_rad.clone(),
        }),
        sigma_min_m_per_rad: c.inverse.sigma_min_m_per_rad,
        dls_lambda_max: c.inverse.dls_lambda_max,
    };
    let settings = CartesianSettings::new(&cfg, &arm).map_err(|e| e.in_file(file, "controller"))?;
    let names = settings.axis_names();
    let force_axes = axes
        .into_iter()
        .filter(|(_, a)| a.h_num.iter().any(|v| *v != 0.0))
        .collect();
    Ok((
        ArmSpec::Urdf {
            arm: Box::new(arm),
            settings: Box::new(settings),
            axes: force_axes,
        },
        names,
        needs_moment,
    ))
}

/// The timing the start-up check assumes: the configured tick against the scenario's plant
/// clock, plus the plant's delay study options (the `[plant]` table of the same file).
/// The force low-pass of `[controller.force_sensor]` as the sampled model sees it: the law
/// uses the filtered force everywhere (`H` and the torque's `J^T f` alike).
pub fn force_filter(c: &ControllerConfig) -> Result<ForceFilter, KeyError> {
    let Some(fs) = &c.force_sensor else {
        return Ok(ForceFilter::None);
    };
    Ok(match fs.lowpass(c.period_s, c.discretization)? {
        None => ForceFilter::None,
        Some(filter) => ForceFilter::Discrete {
            filter,
            compensator_only: false,
        },
    })
}

fn loop_timing(
    file: &str,
    c: &ControllerConfig,
    plant: Option<&toml::Value>,
) -> Result<LoopTiming, ConfigError> {
    let get = |key: &str| plant.and_then(|p| p.get(key));
    let lockstep = get("clock").and_then(toml::Value::as_str) == Some("lockstep");
    let cycles = |key: &str| {
        get(key)
            .and_then(toml::Value::as_integer)
            .map_or(0, |v| v.clamp(0, 64) as usize)
    };
    // plant.torque_delay_s as the plant resolves it: rounded up to its substep (with
    // `substeps = "auto"` the count is the plant's to choose; the delay is taken as given).
    let delay_s = get("torque_delay_s")
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .filter(|d| d.is_finite() && *d > 0.0)
        .unwrap_or(0.0);
    let study = match get("substeps").and_then(toml::Value::as_integer) {
        Some(n) if n > 0 => {
            let x = delay_s / c.period_s * n as f64;
            let steps = if (x - x.round()).abs() < 1e-6 {
                x.round()
            } else {
                x.ceil()
            };
            steps / n as f64
        }
        _ => delay_s / c.period_s,
    }
    .min(64.0);
    let (study_whole, study_fraction) = tdyn_analysis::sampled::split_cycles(study);
    Ok(LoopTiming {
        period_s: c.period_s,
        method: c.discretization,
        // `tick = "locked"` is checked as the free timer it is before the lock and after a
        // loss: one cycle of delay (locked, a state is answered in its own period).
        torque_delay_cycles: timing_delay_for(
            lockstep,
            c.tick == Tick::State,
            get("torque_timing").and_then(toml::Value::as_str),
        ) + cycles("torque_delay_cycles")
            + study_whole,
        torque_delay_fraction: study_fraction,
        sensor_delay_cycles: cycles("sensor_delay_cycles"),
        force_filter: force_filter(c).map_err(|e| {
            ConfigError::new(
                file,
                format!("controller.force_sensor.{}", e.key),
                e.problem,
            )
        })?,
    })
}

/// Gains and compensators of every task axis.
fn validate_axes(c: &ControllerConfig, axes: &[&str; 2]) -> Result<LawConfig<2>, KeyError> {
    for name in c.axes.keys() {
        if !axes.contains(&name.as_str()) {
            return Err(KeyError::new(
                format!("axes.{name}"),
                format!(
                    "unknown axis: the planar arm has axes {}",
                    axes.join(" and ")
                ),
            ));
        }
    }
    let mut kp = [0.0; 2];
    let mut kv = [0.0; 2];
    let mut h = [SosFilter::zero(); 2];
    for (i, name) in axes.iter().enumerate() {
        let key = format!("axes.{name}");
        let a = c.axes.get(*name).ok_or_else(|| {
            KeyError::new(
                &key,
                "missing: give kp_per_s2, kv_per_s, h_num and h_den (h_num = [0.0] for a pure position axis)",
            )
        })?;
        h[i] = axis_filter(c, &key, a)?;
        kp[i] = a.kp_per_s2;
        kv[i] = a.kv_per_s;
    }
    Ok(LawConfig {
        kp,
        kv,
        h,
        sigma_min_m_per_rad: c.inverse.sigma_min_m_per_rad,
        dls_lambda_max: c.inverse.dls_lambda_max,
    })
}

/// The axis's gains checked and its `H` discretized (`H = 0` for a pure position axis).
fn axis_filter(c: &ControllerConfig, key: &str, a: &AxisConfig) -> Result<SosFilter, KeyError> {
    // G(s) = s^2 + Kv s + Kp is stable iff Kp > 0 and Kv > 0.
    check::within(
        &format!("{key}.kp_per_s2"),
        a.kp_per_s2,
        1e-12,
        1e12,
        "1/s^2",
    )
    .map_err(|e| KeyError::new(e.key, format!("{} (free motion must be stable)", e.problem)))?;
    check::within(&format!("{key}.kv_per_s"), a.kv_per_s, 1e-12, 1e9, "1/s")
        .map_err(|e| KeyError::new(e.key, format!("{} (free motion must be stable)", e.problem)))?;
    if a.h_num.is_empty() {
        return Err(KeyError::new(
            format!("{key}.h_num"),
            "is empty: give the numerator of H (highest power of s first), or h_num = [0.0] for a pure position axis (H = 0)",
        ));
    }
    if a.h_den.is_empty() {
        return Err(KeyError::new(
            format!("{key}.h_den"),
            "is empty: give the denominator of H (highest power of s first), [1.0] for H = 0",
        ));
    }
    let num_is_zero = a.h_num.iter().all(|v| *v == 0.0);
    if num_is_zero && a.h_den.iter().all(|v| v.is_finite()) && a.h_den.iter().any(|v| *v != 0.0) {
        return Ok(SosFilter::zero());
    }
    SosFilter::design(&a.h_num, &a.h_den, c.period_s, c.discretization)
        .map_err(|fe| KeyError::new(format!("{key}.h_num / h_den"), fe.to_string()))
}

fn validate_inverse(c: &ControllerConfig) -> Result<(), KeyError> {
    let inv = &c.inverse;
    check::within(
        "sigma_min_m_per_rad",
        inv.sigma_min_m_per_rad,
        0.0,
        1e3,
        "m/rad",
    )?;
    check::within("dls_lambda_max", inv.dls_lambda_max, 1e-9, 1e3, "m/rad")?;
    Ok(())
}

/// Every position the task asks for must be reachable: the desired tip at every sampled
/// instant (10 ms apart, and every segment boundary) lies within the arm's annulus. Keys are
/// relative to `[task]`.
fn check_reach(model: &TwoLinkPlanar, task: &Task, duration_s: f64) -> Result<(), KeyError> {
    let [l1, l2] = model.params().link_length_m;
    let (r_min, r_max) = ((l1 - l2).abs(), l1 + l2);
    let step = 0.01_f64.min(duration_s);
    let n = (duration_s / step).ceil() as u64;
    let times = (0..=n).map(|k| (k as f64 * step).min(duration_s)).chain(
        (0..task.axes()).flat_map(|i| task.position_channel(i).breakpoints_s().collect::<Vec<_>>()),
    );
    for t in times {
        let sp = task.at(t);
        let r = sp.x_m[0].hypot(sp.x_m[1]);
        if !(r_min..=r_max).contains(&r) {
            let key = if t == 0.0 { "start_x_m" } else { "position" };
            return Err(KeyError::new(
                key,
                format!(
                    "the desired tip ({:.4}, {:.4}) m at t = {t:.3} s is {r:.4} m from the base, outside the arm's reach ({r_min} m to {r_max} m): move the task's positions within reach",
                    sp.x_m[0], sp.x_m[1]
                ),
            ));
        }
    }
    Ok(())
}

/// What must agree with the plant's table of the same scenario file: the period, and the
/// start pose must pass the controller's watchdog. Keys are relative to `[plant]`.
fn check_against_plant(
    plant: &toml::Value,
    period_s: f64,
    arm: &ArmSpec,
    q_limit: &[f64; MAX_JOINTS],
) -> Result<(), KeyError> {
    if let Some(p) = plant.get("period_s").and_then(toml::Value::as_float)
        && (p - period_s).abs() > 1e-12 * period_s
    {
        return Err(KeyError::new(
            "period_s",
            format!(
                "is {p} s but controller.period_s is {period_s} s: plant and controller must run at the same period (one torque answers each state)"
            ),
        ));
    }
    let start = plant.get("start");
    let q_start: Option<Vec<f64>> = match arm {
        ArmSpec::Planar { model, .. } => {
            let tip = start
                .and_then(|s| s.get("tip_m"))
                .and_then(toml::Value::as_array)
                .map(|a| {
                    a.iter()
                        .filter_map(toml::Value::as_float)
                        .collect::<Vec<_>>()
                });
            let elbow = match start
                .and_then(|s| s.get("elbow"))
                .and_then(toml::Value::as_str)
            {
                Some("down") => Elbow::Down,
                _ => Elbow::Up,
            };
            tip.filter(|t| t.len() == 2)
                .and_then(|t| model.inverse_kinematics([t[0], t[1]], elbow).ok())
                .map(|q| vec![q[0], q[1]])
        }
        ArmSpec::Urdf { .. } => start
            .and_then(|s| s.get("q_rad"))
            .and_then(toml::Value::as_array)
            .map(|a| a.iter().filter_map(toml::Value::as_float).collect()),
    };
    let key = match arm {
        ArmSpec::Planar { .. } => "start.tip_m",
        ArmSpec::Urdf { .. } => "start.q_rad",
    };
    for (i, q) in q_start.iter().flatten().enumerate().take(MAX_JOINTS) {
        if q.abs() > q_limit[i] {
            return Err(KeyError::new(
                key,
                format!(
                    "puts joint {} at {q:.4} rad, beyond controller.watchdog.q_limit_rad[{i}] = {} rad: the controller would refuse the plant's first state; widen the limit or move the start",
                    i + 1,
                    q_limit[i]
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PAPER_SCENARIO;

    #[test]
    fn built_in_paper_scenario_is_valid() {
        let v = Validated::from_text("paper", PAPER_SCENARIO).unwrap();
        assert_eq!(v.task_cycles(), 6000);
        let ArmSpec::Planar { law, .. } = &v.arm else {
            panic!("the paper's arm is the planar one");
        };
        assert_eq!(law.kp, [400.0, 400.0]);
        assert!(law.h[0].is_zero());
        assert_eq!(law.h[1].order(), 2);
        assert_eq!(v.axis_names, ["y", "z"]);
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

    fn refused(text: &str) -> ConfigError {
        Validated::from_text("s.toml", text).unwrap_err()
    }

    #[test]
    fn force_sensor_settings_are_checked_where_they_meet_the_task() {
        let tare = with(
            "[controller.watchdog]",
            "[controller.force_sensor]\ntare_s = 0.2\n\n[controller.watchdog]",
        );
        let e = refused(&tare);
        assert_eq!(e.key, "controller.force_sensor.tare_s");
        assert!(e.message.contains("[task.contact]"), "{e}");
        let filter = with(
            "[controller.watchdog]",
            "[controller.force_sensor]\nlowpass_hz = 900.0\n\n[controller.watchdog]",
        );
        assert_eq!(refused(&filter).key, "controller.force_sensor.lowpass_hz");
        let contact = format!(
            "{PAPER_SCENARIO}\n[task.contact]\napproach_speed_m_s = 0.01\nmax_travel_m = 0.02\nthreshold_n = 5.0\nramp_s = 0.0\nbleed_s = 0.2\n"
        );
        assert_eq!(refused(&contact).key, "task.contact.ramp_s");
        let ok = format!(
            "{}\n[task.contact]\napproach_speed_m_s = 0.01\nmax_travel_m = 0.02\nthreshold_n = 5.0\nramp_s = 0.1\nbleed_s = 0.2\n",
            tare
        );
        let v = Validated::from_text("s.toml", &ok).unwrap();
        assert!(v.sensing.is_some_and(|s| s.taring()) && v.task.contact().is_some());
    }

    #[test]
    fn values_that_cannot_work_together_are_refused_naming_the_key() {
        // A task position out of reach (the arm reaches 4 m).
        let e = refused(&with("to_m = 2.95", "to_m = 4.5"));
        assert_eq!(e.key, "task.position", "{e}");
        assert!(e.message.contains("outside the arm's reach"), "{e}");
        let e = refused(&with("start_x_m = [2.05, 0.0]", "start_x_m = [5.0, 0.0]"));
        assert_eq!(e.key, "task.start_x_m", "{e}");
        // Plant and controller periods differ.
        let e = refused(&with(
            "period_s = 0.001            # state publish period",
            "period_s = 0.002            # state publish period",
        ));
        assert_eq!(e.key, "plant.period_s", "{e}");
        // The plant's start pose violates the watchdog.
        let e = refused(&with(
            "q_limit_rad = [6.2832, 6.2832]",
            "q_limit_rad = [6.2832, 1.0]",
        ));
        assert_eq!(e.key, "plant.start.tip_m", "{e}");
        // A segment past the scenario's end.
        let e = refused(&with("duration_s = 6.0", "duration_s = 4.8"));
        assert!(
            e.key.starts_with("task.") && e.key.ends_with(".end_s"),
            "{e}"
        );
        // An empty numerator would silently turn force control off.
        let e = refused(&with("h_num = [0.0640, 2.5600, 25.600]", "h_num = []"));
        assert_eq!(e.key, "controller.axes.z.h_num", "{e}");
        // More values than joints.
        let e = refused(&with(
            "tau_max_nm = [1500.0, 1500.0]             #",
            "tau_max_nm = [1500.0, 1500.0, 9.0]             #",
        ));
        assert_eq!(e.key, "controller.limits.tau_max_nm", "{e}");
        assert!(e.message.contains("expected 2 values"), "{e}");
        // Extreme numbers.
        let e = refused(&with(
            "stiffness_n_per_m = 1.0e6\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
            "stiffness_n_per_m = 1.0e300\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
        ));
        assert_eq!(
            e.key, "controller.expected_environment.stiffness_n_per_m",
            "{e}"
        );
        let e = refused(&with("duration_s = 6.0", "duration_s = 1e300"));
        assert_eq!(e.key, "scenario.duration_s", "{e}");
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
    fn the_start_up_check_assumes_the_delay_of_the_configured_timing() {
        // The paper's H is stable up to about 6.7e7 N/m in the loop that runs without delay,
        // and up to about 2.0e7 N/m with the one cycle a timer tick against a free-running
        // plant adds (see analysis/src/sampled.rs and tests/tests/stability.rs).
        let stiff = with(
            "stiffness_n_per_m = 1.0e6\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
            "stiffness_n_per_m = 4.0e7\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
        );
        let timer = Validated::from_text("s.toml", &stiff).unwrap_err();
        assert_eq!(timer.key, "controller.axes.z", "{timer}");
        assert!(
            timer.message.contains("1 cycle(s) of torque delay"),
            "{timer}"
        );
        let state = stiff.replacen("tick = \"locked\"", "tick = \"state\"", 1);
        assert!(Validated::from_text("s.toml", &state).is_ok());
        let lockstep = stiff.replacen("clock = \"realtime\"", "clock = \"lockstep\"", 1);
        assert!(Validated::from_text("s.toml", &lockstep).is_ok());
        // A plant study delay counts on top.
        let delayed = state.replacen("substeps = 10", "substeps = 10\ntorque_delay_cycles = 2", 1);
        assert!(Validated::from_text("s.toml", &delayed).is_err());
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
