//! The plant process's configuration: the `[plant]` table of a scenario file (the simulated
//! arm and environment, plus how the runner behaves), parsed and validated once.

use serde::Deserialize;
use tdyn_model::TwoLinkParams;
use tdyn_rt::RtSettings;

use crate::physics::{EnvironmentConfig, SensorConfig, SimConfig, StartConfig};

/// The paper scenario, built in so the binary works from any folder.
pub const PAPER_SCENARIO: &str = include_str!("../../deploy/scenarios/paper.toml");

/// Who owns the clock.
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq, clap::ValueEnum)]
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

/// `[plant.bridge]`: what the runner does when torques stop coming (any backend).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Missed cycles during which the last torque is held; then the safe torque.
    pub hold_cycles: u64,
    /// Safe torque `-damping * qd` per joint [N m s/rad] (a braked drive).
    pub safe_damping_nms_per_rad: Vec<f64>,
    /// Publish plant_status every this many cycles.
    pub status_every_cycles: u64,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            hold_cycles: 20,
            safe_damping_nms_per_rad: vec![60.0; 2],
            status_every_cycles: 100,
        }
    }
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
    /// RK4 substeps per period.
    pub substeps: u32,
    /// The true arm.
    pub arm: TwoLinkParams,
    /// Start pose.
    pub start: StartConfig,
    /// Environment.
    pub environment: EnvironmentConfig,
    /// Force sensor model.
    #[serde(default)]
    pub sensor: SensorConfig,
    /// Constant force on a static load [N] (the paper's `f_0`; default none).
    #[serde(default)]
    pub load_n: [f64; 2],
    /// Study option: torques applied this many cycles late (default 0, at most 16).
    #[serde(default)]
    pub torque_delay_cycles: u32,
    /// Study option: force readings published this many cycles late (default 0, at most 16).
    #[serde(default)]
    pub sensor_delay_cycles: u32,
    /// Runner behaviour.
    #[serde(default)]
    pub bridge: BridgeConfig,
    /// Real-time treatment of the plant thread.
    #[serde(default)]
    pub rt: RtSettings,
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

/// A plant configuration that cannot be used. Displays as `file: key: message`.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
#[error("{file}: {key}: {message}")]
pub struct PlantConfigError {
    /// File.
    pub file: String,
    /// Key path, e.g. `plant.environment.stiffness_n_per_m`.
    pub key: String,
    /// What is wrong and what is expected.
    pub message: String,
}

/// The validated plant configuration.
#[derive(Debug, Clone)]
pub struct ValidatedPlant {
    /// The raw table.
    pub raw: PlantConfig,
    /// The simulator's part.
    pub sim: SimConfig,
    /// Safe damping per joint.
    pub safe_damping: [f64; 2],
    /// Period [ns].
    pub period_ns: u64,
    /// Where it came from.
    pub file: String,
}

impl ValidatedPlant {
    /// Parses and validates scenario `text` from `file`.
    pub fn from_text(file: &str, text: &str) -> Result<ValidatedPlant, PlantConfigError> {
        let parsed: PlantFile = toml::from_str(text).map_err(|e: toml::de::Error| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].lines().count().max(1));
            PlantConfigError {
                file: line.map_or(file.to_string(), |l| format!("{file}:{l}")),
                key: "parse".into(),
                message: e.message().trim().to_string(),
            }
        })?;
        let p = parsed.plant;
        let err = |key: String, message: String| PlantConfigError {
            file: file.to_string(),
            key,
            message,
        };
        let sim = SimConfig {
            period_s: p.period_s,
            substeps: p.substeps,
            arm: p.arm,
            environment: p.environment,
            start: p.start,
            sensor: p.sensor,
            load_n: p.load_n,
            torque_delay_cycles: p.torque_delay_cycles,
            sensor_delay_cycles: p.sensor_delay_cycles,
        };
        sim.validate()
            .map_err(|e| err(format!("plant.{}", e.key), e.problem))?;
        let b = &p.bridge;
        if b.safe_damping_nms_per_rad.len() != 2 {
            return Err(err(
                "plant.bridge.safe_damping_nms_per_rad".into(),
                format!(
                    "expected 2 values [N m s/rad], one per joint, got {}",
                    b.safe_damping_nms_per_rad.len()
                ),
            ));
        }
        for (i, d) in b.safe_damping_nms_per_rad.iter().enumerate() {
            if !(d.is_finite() && *d >= 0.0) {
                return Err(err(
                    format!("plant.bridge.safe_damping_nms_per_rad[{i}]"),
                    format!("must be >= 0 N m s/rad, got {d}"),
                ));
            }
        }
        if b.status_every_cycles == 0 {
            return Err(err(
                "plant.bridge.status_every_cycles".into(),
                "must be at least 1".into(),
            ));
        }
        p.rt.validate().map_err(|m| err("plant.rt".into(), m))?;
        Ok(ValidatedPlant {
            period_ns: (p.period_s * 1e9).round() as u64,
            safe_damping: [b.safe_damping_nms_per_rad[0], b.safe_damping_nms_per_rad[1]],
            sim,
            raw: p,
            file: file.to_string(),
        })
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
        assert_eq!(v.sim, SimConfig::paper());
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
}
