//! The plant process's configuration: the `[plant]` table of a scenario file (the simulated
//! arm and environment, plus how the runner behaves), parsed and validated once.

use std::path::Path;

use serde::Deserialize;
use tdyn_model::{Arm, TwoLinkParams, UrdfArm, UrdfArmConfig};
use tdyn_protocol::MAX_DOF;
use tdyn_rt::RtSettings;
use tdyn_scenario::check::{self, per};
use tdyn_scenario::{ConfigError, KeyError, parse_toml};

use crate::physics::{
    ArmSimConfig, EnvironmentConfig, PlaneConfig, SensorConfig, SimConfig, StartConfig,
};

/// The paper scenario, built in so the binary works from any folder.
pub const PAPER_SCENARIO: &str = include_str!("../../deploy/scenarios/paper.toml");

/// Who owns the clock.
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Own 1 kHz absolute-deadline clock; applies the newest torque (zero-order hold).
    #[default]
    Realtime,
    /// Publish state k, wait for the torque answering k, then advance one period.
    Lockstep,
}

impl Clock {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Clock::Realtime => "realtime",
            Clock::Lockstep => "lockstep",
        }
    }
}

impl core::str::FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> Result<Clock, String> {
        match s {
            "realtime" => Ok(Clock::Realtime),
            "lockstep" => Ok(Clock::Lockstep),
            other => Err(format!(
                "unknown clock {other:?}: use \"realtime\" (own 1 kHz clock) or \"lockstep\" (wait for each torque)"
            )),
        }
    }
}

/// When a torque takes effect on a plant with its own (real-time) clock: `[plant]
/// torque_timing`. A lockstep plant ignores it: there the torque answering state k acts over
/// period k, later only by the study options `torque_delay_cycles` and `torque_delay_s`.
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum TorqueTiming {
    /// At its arrival within the period, resolved to the RK4 substep; the previous torque is
    /// held before it (a drive that applies a set-point when it comes). The default.
    #[default]
    Arrival,
    /// At the plant's next tick: the torque answering state k acts over period k + 1 (a
    /// drive synchronised to a SYNC signal, e.g. EtherCAT cyclic synchronous torque).
    NextTick,
    /// Over the whole period k, whenever it came within it: an idealisation (the arm never
    /// feels the loop's latency), kept to compare with.
    Period,
}

impl TorqueTiming {
    /// The name in the scenario file.
    pub fn name(self) -> &'static str {
        match self {
            TorqueTiming::Arrival => "arrival",
            TorqueTiming::NextTick => "next_tick",
            TorqueTiming::Period => "period",
        }
    }
}

/// `[plant] substeps`: a count, or `"auto"`: the fewest that resolve the stiffest contact
/// (see [`crate::physics::MAX_OMEGA_STEP`]), and never fewer than 10 kHz worth (SPEC section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Substeps {
    /// This many RK4 substeps per period.
    Count(u32),
    /// Chosen from the environment at validation.
    Auto,
}

impl<'de> Deserialize<'de> for Substeps {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        match toml::Value::deserialize(d)? {
            toml::Value::Integer(n) => u32::try_from(n).map(Substeps::Count).map_err(|_| {
                D::Error::custom(format!(
                    "substeps = {n}: give a count from 1 to {MAX_SUBSTEPS}, or \"auto\""
                ))
            }),
            toml::Value::String(s) if s == "auto" => Ok(Substeps::Auto),
            other => Err(D::Error::custom(format!(
                "substeps = {other}: give a whole number of RK4 substeps per period (10 for \
                 10 kHz at 1 kHz), or \"auto\" to take the fewest the contact needs"
            ))),
        }
    }
}

/// `[plant.bridge]`: what the runner does with the torques it gets (any backend): its own
/// limits, and what happens when torques stop coming.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// Missed cycles during which the last torque is held; then the safe torque.
    #[serde(default = "default_hold")]
    pub hold_cycles: u64,
    /// Safe torque `-damping * qd` per joint [N m s/rad] (a braked drive).
    pub safe_damping_nms_per_rad: Vec<f64>,
    /// The plant's own torque limit per joint [N m]: whatever it is sent, it applies no more
    /// (a drive's last line of defence).
    pub tau_max_nm: Vec<f64>,
    /// The plant's own rate limit per joint [N m/s].
    pub tau_rate_max_nm_per_s: Vec<f64>,
    /// Publish plant_status every this many cycles.
    #[serde(default = "default_status_every")]
    pub status_every_cycles: u64,
}

fn default_hold() -> u64 {
    20
}
fn default_status_every() -> u64 {
    100
}

/// `[plant]` of the scenario file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    /// `realtime` or `lockstep`.
    #[serde(default)]
    pub clock: Clock,
    /// Publish period [s].
    pub period_s: f64,
    /// RK4 substeps per period, or `"auto"`.
    pub substeps: Substeps,
    /// When a torque takes effect (real-time clock only; default `arrival`).
    #[serde(default)]
    pub torque_timing: TorqueTiming,
    /// The true arm: the planar two-link arm's parameters, or an arm from a URDF file.
    pub arm: PlantArm,
    /// Start pose of the planar arm (tip position and elbow branch).
    #[serde(default)]
    pub start: Option<StartConfig>,
    /// Start pose of a URDF arm, one position per joint [rad].
    #[serde(default)]
    pub start_q_rad: Option<Vec<f64>>,
    /// Environment of the planar arm (the paper's surface).
    #[serde(default)]
    pub environment: Option<EnvironmentConfig>,
    /// Environment of a URDF arm: a stiff plane (a table); none: free space.
    #[serde(default)]
    pub table: Option<PlaneConfig>,
    /// Force sensor model (planar arm).
    #[serde(default)]
    pub sensor: SensorConfig,
    /// Constant force on a static load [N] (the paper's `f_0`; planar arm; default none).
    #[serde(default)]
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub load_n: [f64; 2],
    /// Study option: torques applied this many cycles late (default 0, at most 16).
    #[serde(default)]
    pub torque_delay_cycles: u32,
    /// Study option: a further torque delay in seconds, fractions of a cycle resolved to the
    /// substep (default 0; planar arm): a lockstep run with a measured latency.
    #[serde(default)]
    pub torque_delay_s: f64,
    /// Study option: force readings published this many cycles late (default 0, at most 16).
    #[serde(default)]
    pub sensor_delay_cycles: u32,
    /// Study option: the planar arm's truth has link `i`'s mass and inertia times
    /// `mass_scale[i]` (default: none, the arm as given). The controller's model is not
    /// changed, so a scale `s` makes its estimate `1/s` of the truth (a mass-mismatch study).
    /// A URDF arm takes its own `[plant.arm] mass_scale`.
    #[serde(default)]
    pub mass_scale: Vec<f64>,
    /// Study option: the real-time clock runs this many ppm fast (+) or slow (-) against the
    /// host's CLOCK_MONOTONIC, like a drive's crystal (default 0, at most +-1000; resolution 1
    /// ns of the period). Physics still advances `period_s` per period.
    #[serde(default)]
    pub clock_ppm: f64,
    /// Runner behaviour.
    pub bridge: BridgeConfig,
    /// Real-time treatment of the plant thread.
    #[serde(default)]
    pub rt: RtSettings,
}

/// `[plant.arm]`: the planar two-link arm's parameters (the paper's arm), or an arm from a
/// URDF file (`urdf = "..."`, `base_link`, `tool_link`, `mass_scale`, ...).
#[derive(Debug, Clone, PartialEq)]
pub enum PlantArm {
    /// The planar two-link arm in the y-z plane.
    Planar(TwoLinkParams),
    /// A serial chain from a URDF file; a relative path is taken from the scenario's folder.
    Urdf(UrdfArmConfig),
}

impl<'de> Deserialize<'de> for PlantArm {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        // A `urdf` key makes it a URDF arm; each kind then checks its own keys.
        let v = toml::Value::deserialize(d)?;
        if v.get("urdf").is_some() {
            UrdfArmConfig::deserialize(v)
                .map(PlantArm::Urdf)
                .map_err(|e| D::Error::custom(format!("(URDF arm) {}", e.message())))
        } else {
            TwoLinkParams::deserialize(v)
                .map(PlantArm::Planar)
                .map_err(|e| {
                    D::Error::custom(format!(
                        "(planar arm; give urdf = \"...\" for an arm from a URDF file) {}",
                        e.message()
                    ))
                })
        }
    }
}

/// What the plant simulates.
#[derive(Debug, Clone)]
pub enum PlantKind {
    /// The paper's planar arm and surface.
    Planar(SimConfig),
    /// An arm from a URDF file against an optional table.
    Urdf {
        /// The arm (the plant's truth), boxed: it is large and built once.
        arm: Box<UrdfArm>,
        /// Start pose, substeps, table.
        sim: ArmSimConfig,
    },
}

/// What the plant reads from a scenario file; the controller's tables are ignored here.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantFile {
    /// `[scenario]`: read by the controller.
    #[serde(default)]
    pub scenario: Option<toml::Value>,
    /// `[plant]`.
    pub plant: PlantConfig,
    /// `[controller]`: read by the controller.
    #[serde(default)]
    pub controller: Option<toml::Value>,
    /// `[task]`: read by the controller.
    #[serde(default)]
    pub task: Option<toml::Value>,
}

/// Most RK4 substeps per period: 100 kHz at 1 kHz is plenty for any stiffness tdyn's
/// validation accepts at that rate; more only burns the loop's time.
pub const MAX_SUBSTEPS: u32 = 10_000;

/// The validated plant configuration.
#[derive(Debug, Clone)]
pub struct ValidatedPlant {
    /// The raw table.
    pub raw: PlantConfig,
    /// The simulator's part.
    pub kind: PlantKind,
    /// Joints of the arm.
    pub dof: usize,
    /// Safe damping per joint.
    pub safe_damping: [f64; MAX_DOF],
    /// The plant's own torque limit per joint [N m].
    pub tau_max_nm: [f64; MAX_DOF],
    /// The plant's own rate limit per joint, as the largest change per period [N m].
    pub tau_step_max_nm: [f64; MAX_DOF],
    /// Period [ns].
    pub period_ns: u64,
    /// Period of the real-time clock [ns]: `period_ns` shortened by `clock_ppm`.
    pub clock_period_ns: u64,
    /// RK4 substeps per period (`"auto"` resolved).
    pub substeps: u32,
    /// Where it came from.
    pub file: String,
}

impl ValidatedPlant {
    /// The planar arm's simulator config, if the plant is the planar arm.
    pub fn planar(&self) -> Option<&SimConfig> {
        match &self.kind {
            PlantKind::Planar(sim) => Some(sim),
            PlantKind::Urdf { .. } => None,
        }
    }

    /// Parses and validates scenario `text` from `file`.
    pub fn from_text(file: &str, text: &str) -> Result<ValidatedPlant, ConfigError> {
        let parsed: PlantFile = parse_toml(file, text)?;
        let p = parsed.plant;
        let at = |e: KeyError| e.in_file(file, "plant");
        check::within("period_s", p.period_s, 1e-5, 0.1, "s (0.001 for 1 kHz)").map_err(at)?;
        let substeps = match p.substeps {
            Substeps::Count(n) => {
                check::count("substeps", u64::from(n), 1, u64::from(MAX_SUBSTEPS)).map_err(at)?;
                n
            }
            // Resolved below, from the environment; the floor until then.
            Substeps::Auto => auto_floor(p.period_s),
        };
        let (kind, dof) = match &p.arm {
            PlantArm::Planar(params) => {
                let need = |key: &str| {
                    ConfigError::new(
                        file,
                        format!("plant.{key}"),
                        "missing: the planar arm needs [plant.start] (tip_m, elbow) and [plant.environment]",
                    )
                };
                if p.start_q_rad.is_some() || p.table.is_some() {
                    return Err(ConfigError::new(
                        file,
                        if p.table.is_some() {
                            "plant.table"
                        } else {
                            "plant.start_q_rad"
                        },
                        "is for an arm from a URDF file; the planar arm takes [plant.start] and [plant.environment]",
                    ));
                }
                let mut arm = *params;
                if !p.mass_scale.is_empty() {
                    let scale: [f64; 2] =
                        per("mass_scale", &p.mass_scale, 2, "link", "1", check::positive)
                            .map_err(at)?;
                    for (i, s) in scale.iter().enumerate() {
                        arm.mass_kg[i] *= s;
                        arm.inertia_kgm2[i] *= s;
                    }
                }
                let mut sim = SimConfig {
                    period_s: p.period_s,
                    substeps,
                    arm,
                    environment: p.environment.ok_or_else(|| need("environment"))?,
                    start: p.start.ok_or_else(|| need("start"))?,
                    sensor: p.sensor,
                    load_n: p.load_n,
                    torque_delay_cycles: p.torque_delay_cycles,
                    torque_delay_s: p.torque_delay_s,
                    sensor_delay_cycles: p.sensor_delay_cycles,
                };
                if p.substeps == Substeps::Auto {
                    sim.substeps = sim.needed_substeps(substeps);
                    if sim.substeps > MAX_SUBSTEPS {
                        return Err(ConfigError::new(
                            file,
                            "plant.substeps",
                            format!(
                                "\"auto\" needs {} substeps per period for this contact, beyond the \
                                 {MAX_SUBSTEPS} the plant runs: soften the environment or \
                                 shorten period_s",
                                sim.substeps
                            ),
                        ));
                    }
                }
                sim.validate().map_err(at)?;
                (PlantKind::Planar(sim), 2)
            }
            PlantArm::Urdf(urdf) => {
                let wrong = |key: &str| {
                    ConfigError::new(
                        file,
                        format!("plant.{key}"),
                        "is for the planar arm; an arm from a URDF file takes start_q_rad and an optional [plant.table]",
                    )
                };
                if p.start.is_some() {
                    return Err(wrong("start"));
                }
                if p.environment.is_some() {
                    return Err(wrong("environment"));
                }
                if p.load_n != [0.0; 2] {
                    return Err(wrong("load_n"));
                }
                if p.sensor != SensorConfig::default() {
                    return Err(ConfigError::new(
                        file,
                        "plant.sensor",
                        "the sensor model is not available for URDF arms yet (their wrench is ideal): remove [plant.sensor]",
                    ));
                }
                if !p.mass_scale.is_empty() {
                    return Err(ConfigError::new(
                        file,
                        "plant.mass_scale",
                        "is for the planar arm; an arm from a URDF file takes mass_scale in [plant.arm]",
                    ));
                }
                if p.substeps == Substeps::Auto {
                    return Err(ConfigError::new(
                        file,
                        "plant.substeps",
                        "\"auto\" is available for the planar arm only: give a count (plant-sim \
                         names the fewest the table needs)",
                    ));
                }
                if p.torque_delay_cycles != 0
                    || p.sensor_delay_cycles != 0
                    || p.torque_delay_s != 0.0
                {
                    return Err(ConfigError::new(
                        file,
                        "plant.torque_delay_cycles",
                        "the delay study options are available for the planar arm only: remove them",
                    ));
                }
                let base = Path::new(file).parent().unwrap_or(Path::new("."));
                let arm = UrdfArm::load(urdf, base)
                    .map_err(|e| ConfigError::new(file, "plant.arm", e.to_string()))?;
                let sim = ArmSimConfig {
                    period_s: p.period_s,
                    substeps,
                    start_q_rad: p.start_q_rad.clone().ok_or_else(|| {
                        ConfigError::new(
                            file,
                            "plant.start_q_rad",
                            "missing: give the arm's start pose, one position per joint [rad]",
                        )
                    })?,
                    plane: p.table,
                };
                // Builds the simulator once to validate the start pose, the plane and the
                // integration step against the arm.
                crate::physics::ArmSim::new(arm.clone(), &sim).map_err(at)?;
                let dof = arm.dof();
                (
                    PlantKind::Urdf {
                        arm: Box::new(arm),
                        sim,
                    },
                    dof,
                )
            }
        };
        let b = &p.bridge;
        let bt = |e: KeyError| e.in_file(file, "plant.bridge");
        check::count("hold_cycles", b.hold_cycles, 0, 1_000_000).map_err(bt)?;
        check::count("status_every_cycles", b.status_every_cycles, 1, 1_000_000).map_err(bt)?;
        let safe_damping = per(
            "safe_damping_nms_per_rad",
            &b.safe_damping_nms_per_rad,
            dof,
            "joint",
            "N m s/rad",
            check::non_negative,
        )
        .map_err(bt)?;
        let tau_max_nm = per(
            "tau_max_nm",
            &b.tau_max_nm,
            dof,
            "joint",
            "N m",
            check::positive,
        )
        .map_err(bt)?;
        let rate: [f64; MAX_DOF] = per(
            "tau_rate_max_nm_per_s",
            &b.tau_rate_max_nm_per_s,
            dof,
            "joint",
            "N m/s",
            check::positive,
        )
        .map_err(bt)?;
        p.rt.validate()
            .map_err(|m| ConfigError::new(file, "plant.rt", m))?;
        check::within("clock_ppm", p.clock_ppm, -1000.0, 1000.0, "ppm").map_err(at)?;
        let substeps = match &kind {
            PlantKind::Planar(sim) => sim.substeps,
            PlantKind::Urdf { sim, .. } => sim.substeps,
        };
        Ok(ValidatedPlant {
            substeps,
            period_ns: (p.period_s * 1e9).round() as u64,
            clock_period_ns: (p.period_s * 1e9 / (1.0 + p.clock_ppm * 1e-6)).round() as u64,
            dof,
            safe_damping,
            tau_max_nm,
            tau_step_max_nm: rate.map(|r| r * p.period_s),
            kind,
            raw: p,
            file: file.to_string(),
        })
    }
}

/// The fewest substeps `"auto"` takes: 10 kHz worth (SPEC section 2: the plant integrates at
/// 10 kHz or finer), at least 1.
fn auto_floor(period_s: f64) -> u32 {
    let n = (period_s * 1e4 - 1e-9).ceil();
    if n.is_finite() && n >= 1.0 {
        (n.min(f64::from(MAX_SUBSTEPS))) as u32
    } else {
        1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_paper_plant_is_valid() {
        let v = ValidatedPlant::from_text("paper", PAPER_SCENARIO).unwrap();
        assert_eq!(v.raw.clock, Clock::Realtime);
        assert_eq!(v.period_ns, 1_000_000);
        let PlantKind::Planar(sim) = &v.kind else {
            panic!("the paper's plant is the planar arm");
        };
        assert_eq!(*sim, SimConfig::paper());
    }

    #[test]
    fn negative_stiffness_names_the_key() {
        let text = PAPER_SCENARIO.replacen(
            "stiffness_n_per_m = 1.0e6   # K_E",
            "stiffness_n_per_m = -5.0",
            1,
        );
        let e = ValidatedPlant::from_text("s.toml", &text).unwrap_err();
        assert_eq!(e.key, "plant.environment.stiffness_n_per_m", "{e}");
    }

    #[test]
    fn too_coarse_integration_is_refused_with_a_workable_value() {
        let text = PAPER_SCENARIO.replacen("substeps = 10", "substeps = 1", 1);
        let e = ValidatedPlant::from_text("s.toml", &text).unwrap_err();
        assert!(e.key.contains("substeps"), "{e}");
    }

    #[test]
    fn auto_substeps_take_what_the_contact_needs_and_never_fewer_than_10_khz() {
        let auto = PAPER_SCENARIO.replacen("substeps = 10", "substeps = \"auto\"", 1);
        let v = ValidatedPlant::from_text("s.toml", &auto).unwrap();
        assert_eq!(v.substeps, 10);
        assert_eq!(v.planar().unwrap().substeps, 10);
        let stiff = auto.replacen(
            "stiffness_n_per_m = 1.0e6   # K_E",
            "stiffness_n_per_m = 1.0e9",
            1,
        );
        let v = ValidatedPlant::from_text("s.toml", &stiff).unwrap();
        // sqrt(1e9 / (35/12)) * 1e-3 / 0.1 = 185.2
        assert_eq!(v.substeps, 186);
        let bad = PAPER_SCENARIO.replacen("substeps = 10", "substeps = \"many\"", 1);
        let e = ValidatedPlant::from_text("s.toml", &bad).unwrap_err();
        assert!(e.to_string().contains("\"auto\""), "{e}");
    }

    #[test]
    fn torque_timing_defaults_to_arrival_and_names_the_choices() {
        let v = ValidatedPlant::from_text("paper", PAPER_SCENARIO).unwrap();
        assert_eq!(v.raw.torque_timing, TorqueTiming::Arrival);
        let t = PAPER_SCENARIO.replacen(
            "substeps = 10",
            "substeps = 10\ntorque_timing = \"next_tick\"",
            1,
        );
        let v = ValidatedPlant::from_text("s.toml", &t).unwrap();
        assert_eq!(v.raw.torque_timing, TorqueTiming::NextTick);
        let t = PAPER_SCENARIO.replacen(
            "substeps = 10",
            "substeps = 10\ntorque_timing = \"soon\"",
            1,
        );
        let e = ValidatedPlant::from_text("s.toml", &t).unwrap_err();
        assert!(e.to_string().contains("arrival"), "{e}");
    }

    #[test]
    fn a_substep_count_in_the_billions_is_refused() {
        let text = PAPER_SCENARIO.replacen("substeps = 10", "substeps = 4000000000", 1);
        let e = ValidatedPlant::from_text("s.toml", &text).unwrap_err();
        assert_eq!(e.key, "plant.substeps", "{e}");
    }

    #[test]
    fn mass_scale_scales_the_truths_links_and_names_a_bad_value() {
        let text =
            PAPER_SCENARIO.replacen("[plant.arm]", "mass_scale = [2.0, 0.5]\n\n[plant.arm]", 1);
        let v = ValidatedPlant::from_text("s.toml", &text).unwrap();
        let arm = v.planar().unwrap().arm;
        assert_eq!(arm.mass_kg, [20.0, 5.0]);
        assert_eq!(arm.inertia_kgm2[1], 3.3333333333333335 * 0.5);
        let text =
            PAPER_SCENARIO.replacen("[plant.arm]", "mass_scale = [2.0, 0.0]\n\n[plant.arm]", 1);
        let e = ValidatedPlant::from_text("s.toml", &text).unwrap_err();
        assert_eq!(e.key, "plant.mass_scale[1]", "{e}");
        let text = PAPER_SCENARIO.replacen("[plant.arm]", "mass_scale = [2.0]\n\n[plant.arm]", 1);
        let e = ValidatedPlant::from_text("s.toml", &text).unwrap_err();
        assert_eq!(e.key, "plant.mass_scale", "{e}");
    }

    #[test]
    fn the_plants_own_limits_need_one_value_per_joint() {
        let text = PAPER_SCENARIO.replacen(
            "tau_max_nm = [1500.0, 1500.0]   # the plant's own",
            "tau_max_nm = [1500.0]   # the plant's own",
            1,
        );
        let e = ValidatedPlant::from_text("s.toml", &text).unwrap_err();
        assert_eq!(e.key, "plant.bridge.tau_max_nm", "{e}");
    }
}
