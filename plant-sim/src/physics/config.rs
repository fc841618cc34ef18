//! The `[plant]` table: everything the simulated plant needs, validated in one place.

use serde::{Deserialize, Serialize};

use tdyn_model::{Elbow, TwoLinkParams, TwoLinkPlanar};

use super::{ConfigError, EnvironmentConfig, SensorConfig, require_finite};

/// Largest allowed `omega * h` for the stiffest contact mode (`omega` its natural frequency,
/// `h` the RK4 step).
///
/// Classical RK4 is stable up to `omega h ~ 2.8` on an undamped oscillator, but accuracy is
/// what matters here: at `omega h = 0.1` the per-step amplitude error is `(omega h)^6 / 144 ~
/// 7e-9` and the relative frequency error `(omega h)^4 / 120 ~ 1e-6`, so the simulated contact
/// force is essentially exact while the step stays affordable.
pub const MAX_OMEGA_STEP: f64 = 0.1;

/// Initial condition: the tip at rest at `tip_m` on the `elbow` branch (`[plant.start]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartConfig {
    /// Tip position `[y, z]` \[m\].
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub tip_m: [f64; 2],
    /// Inverse-kinematics branch.
    pub elbow: Elbow,
}

impl StartConfig {
    /// The paper's start: at rest 2 mm above the surface at (2.05, 0.002), elbow up.
    pub fn paper() -> Self {
        Self {
            tip_m: [2.05, 0.002],
            elbow: Elbow::Up,
        }
    }
}

/// Configuration of the simulated plant (the `[plant]` table of a scenario).
///
/// Build a [`super::Sim`] from it with [`super::Sim::new`], which validates it first.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Publish period \[s\]: one [`super::Sim::step`] advances the plant this much.
    pub period_s: f64,
    /// RK4 substeps per period (the integration step is `period_s / substeps`).
    pub substeps: u32,
    /// The arm (`[plant.arm]`).
    pub arm: TwoLinkParams,
    /// The contact environment (`[plant.environment]`).
    pub environment: EnvironmentConfig,
    /// Initial condition (`[plant.start]`).
    pub start: StartConfig,
    /// Force-sensor model (`[plant.sensor]`, optional: ideal by default).
    #[serde(default)]
    pub sensor: SensorConfig,
    /// Constant force the tool exerts on a static load, task axes \[N\] (the paper's force
    /// disturbance `f_0`, Eq. 5): sensed, and felt by the arm as `-J^T f_0`. Default none.
    #[serde(default)]
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub load_n: [f64; 2],
    /// Study option: the plant applies the torque it was given this many steps earlier
    /// (default 0; at most [`super::delay::MAX_DELAY_CYCLES`]). Until that many torques came,
    /// it applies the first one. For checking the stability analysis against whole cycles of
    /// delay in a deterministic lockstep run; never on a real robot.
    #[serde(default)]
    pub torque_delay_cycles: u32,
    /// Study option: a further torque delay in seconds, any fraction of a cycle (default 0):
    /// over each period the plant holds the previous torque for this long and the new one
    /// after, resolved to the RK4 substep (rounded up: a torque acts from the first substep
    /// that starts at or after it). Whole cycles in it add to `torque_delay_cycles`. A lockstep
    /// run with the end-to-end latency a real-time run measured reproduces that run
    /// deterministically (docs/timing.md).
    #[serde(default)]
    pub torque_delay_s: f64,
    /// Study option: each force reading published is the one measured this many readings
    /// earlier (default 0, at most [`super::delay::MAX_DELAY_CYCLES`]); until then, the first.
    #[serde(default)]
    pub sensor_delay_cycles: u32,
}

impl SimConfig {
    /// SPEC section 2: publish at 1 kHz, RK4 at 10 kHz, the paper's arm, environment and
    /// start pose, an ideal sensor.
    pub fn paper() -> Self {
        Self {
            period_s: 1e-3,
            substeps: 10,
            arm: TwoLinkParams::paper(),
            environment: EnvironmentConfig::paper(),
            start: StartConfig::paper(),
            sensor: SensorConfig::default(),
            load_n: [0.0; 2],
            torque_delay_cycles: 0,
            torque_delay_s: 0.0,
            sensor_delay_cycles: 0,
        }
    }

    /// The study torque delay as the plant applies it: whole cycles (`torque_delay_cycles`
    /// plus the whole cycles of `torque_delay_s`) and the substeps of each period over which
    /// the previous torque is still held (`0..substeps`).
    pub fn torque_delay_resolved(&self) -> (u32, u32) {
        let n = self.substeps.max(1);
        let steps = substeps_of(self.torque_delay_s, self.step_s());
        (
            self.torque_delay_cycles + (steps / u64::from(n)) as u32,
            (steps % u64::from(n)) as u32,
        )
    }

    /// The study torque delay the plant applies, in cycles (whole and fraction, as resolved
    /// to the substep).
    pub fn torque_delay_cycles_resolved(&self) -> f64 {
        let (whole, switch) = self.torque_delay_resolved();
        f64::from(whole) + f64::from(switch) / f64::from(self.substeps.max(1))
    }

    /// The fewest RK4 substeps per period that resolve the stiffest contact mode (see
    /// [`MAX_OMEGA_STEP`]), and never fewer than `at_least`: what `substeps = "auto"` takes.
    pub fn needed_substeps(&self, at_least: u32) -> u32 {
        let Ok(arm) = TwoLinkPlanar::new(self.arm) else {
            return at_least.max(1);
        };
        let needed = (self.period_s * self.contact_omega_rad_s(&arm) / MAX_OMEGA_STEP).ceil();
        if needed.is_finite() && needed >= 1.0 {
            (needed.min(f64::from(u32::MAX)) as u32).max(at_least)
        } else {
            at_least.max(1)
        }
    }

    /// The fastest contact mode's natural frequency on the smallest effective tip mass
    /// [rad/s].
    fn contact_omega_rad_s(&self, arm: &TwoLinkPlanar) -> f64 {
        let env = &self.environment;
        let mass_kg = arm.min_tip_mass_kg() + env.mass_kg;
        let (k, c) = (env.stiffness_n_per_m, env.damping_ns_per_m);
        let discriminant = c * c - 4.0 * mass_kg * k;
        if discriminant < 0.0 {
            (k / mass_kg).sqrt()
        } else {
            (c + discriminant.sqrt()) / (2.0 * mass_kg)
        }
    }

    /// The RK4 step `period_s / substeps` \[s\].
    pub fn step_s(&self) -> f64 {
        self.period_s / f64::from(self.substeps.max(1))
    }

    /// Checks everything [`super::Sim::new`] relies on: each value, the start pose's
    /// reachability, and that the RK4 step resolves the contact (see [`MAX_OMEGA_STEP`]).
    /// Keys in the error are relative to `[plant]`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        require_finite("period_s", self.period_s)?;
        if self.period_s <= 0.0 {
            return Err(ConfigError::new(
                "period_s",
                format!(
                    "must be > 0 s, got {}; give the publish period (0.001 for 1 kHz)",
                    self.period_s
                ),
            ));
        }
        if self.substeps == 0 {
            return Err(ConfigError::new(
                "substeps",
                "must be >= 1, got 0; give the RK4 substeps per period (10 for 10 kHz at a \
                 1 kHz period)",
            ));
        }
        let arm = TwoLinkPlanar::new(self.arm)
            .map_err(|e| ConfigError::new(e.key, e.problem).under("arm"))?;
        self.environment
            .validate()
            .map_err(|e| e.under("environment"))?;
        self.sensor.validate().map_err(|e| e.under("sensor"))?;
        require_finite("load_n[0]", self.load_n[0])?;
        require_finite("load_n[1]", self.load_n[1])?;
        require_finite("torque_delay_s", self.torque_delay_s)?;
        let max_s = f64::from(super::delay::MAX_DELAY_CYCLES) * self.period_s;
        if !(0.0..=max_s).contains(&self.torque_delay_s) {
            return Err(ConfigError::new(
                "torque_delay_s",
                format!(
                    "must be from 0 to {max_s} s ({} cycles), got {}; it is a study option (0 for none)",
                    super::delay::MAX_DELAY_CYCLES,
                    self.torque_delay_s
                ),
            ));
        }
        for (key, d) in [
            ("torque_delay_cycles", self.torque_delay_cycles),
            ("sensor_delay_cycles", self.sensor_delay_cycles),
        ] {
            if d > super::delay::MAX_DELAY_CYCLES {
                return Err(ConfigError::new(
                    key,
                    format!(
                        "must be at most {} cycles, got {d}; it is a study option (0 for none)",
                        super::delay::MAX_DELAY_CYCLES
                    ),
                ));
            }
        }
        let (whole, _) = self.torque_delay_resolved();
        if whole > super::delay::MAX_DELAY_CYCLES {
            return Err(ConfigError::new(
                "torque_delay_s",
                format!(
                    "with torque_delay_cycles = {} the delay comes to {whole} whole cycles, beyond the {} the plant offers: lower one of them",
                    self.torque_delay_cycles,
                    super::delay::MAX_DELAY_CYCLES
                ),
            ));
        }
        arm.inverse_kinematics(self.start.tip_m, self.start.elbow)
            .map_err(|e| ConfigError::new("start.tip_m", e.to_string()))?;
        self.check_contact_resolution(&arm)
    }

    /// Rejects an RK4 step too long for the stiffest contact the arm can make.
    ///
    /// The contact mode is `m s^2 + C_E s + K_E` with `m` the environment mass plus the
    /// smallest effective tip mass over all poses (so the bound holds wherever the arm
    /// touches); `omega` is the magnitude of its fastest root.
    fn check_contact_resolution(&self, arm: &TwoLinkPlanar) -> Result<(), ConfigError> {
        let env = &self.environment;
        let mass_kg = arm.min_tip_mass_kg() + env.mass_kg;
        let (k, c) = (env.stiffness_n_per_m, env.damping_ns_per_m);
        let omega_rad_s = self.contact_omega_rad_s(arm);
        let step_s = self.step_s();
        let omega_step = omega_rad_s * step_s;
        if omega_step <= MAX_OMEGA_STEP {
            return Ok(());
        }
        let needed = (self.period_s * omega_rad_s / MAX_OMEGA_STEP).ceil();
        Err(ConfigError::new(
            "substeps",
            format!(
                "{} per period give an RK4 step of {step_s:.3e} s, too long for the contact: \
                 environment.stiffness_n_per_m = {k} and damping_ns_per_m = {c} on the \
                 smallest effective tip mass, {mass_kg:.3} kg, put the fastest contact mode at \
                 {omega_rad_s:.0} rad/s, so omega*h = {omega_step:.3} > {MAX_OMEGA_STEP}; set substeps >= {needed} (or \
                 shorten period_s)",
                self.substeps
            ),
        ))
    }
}

/// Substeps of `step_s` that `delay_s` covers, rounded up (a delay within 1e-6 of a substep
/// boundary is that boundary, so 0.5 ms at 0.1 ms substeps is exactly 5).
pub fn substeps_of(delay_s: f64, step_s: f64) -> u64 {
    if !(delay_s.is_finite() && delay_s > 0.0 && step_s > 0.0) {
        return 0;
    }
    let x = delay_s / step_s;
    let nearest = x.round();
    if (x - nearest).abs() < 1e-6 {
        nearest as u64
    } else {
        x.ceil() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_config_is_valid() {
        SimConfig::paper().validate().unwrap();
        assert!((SimConfig::paper().step_s() - 1e-4).abs() < 1e-18);
    }

    #[test]
    fn validate_names_keys_relative_to_plant() {
        let mut c = SimConfig::paper();
        c.environment.stiffness_n_per_m = -5.0;
        let msg = c.validate().unwrap_err().to_string();
        assert!(
            msg.starts_with("environment.stiffness_n_per_m: must be >= 0, got -5"),
            "{msg}"
        );

        let mut c = SimConfig::paper();
        c.arm.link_length_m[1] = 0.0;
        let msg = c.validate().unwrap_err().to_string();
        assert!(
            msg.starts_with("arm.link_length_m[1]: must be > 0 m, got 0"),
            "{msg}"
        );

        let mut c = SimConfig::paper();
        c.environment.surface.step_end_y_m = 2.0;
        assert_eq!(
            c.validate().unwrap_err().key,
            "environment.surface.step_end_y_m"
        );

        let mut c = SimConfig::paper();
        c.sensor.force_noise_std_n[0] = -0.1;
        assert_eq!(c.validate().unwrap_err().key, "sensor.force_noise_std_n[0]");

        let mut c = SimConfig::paper();
        c.start.tip_m = [4.5, 0.0];
        let err = c.validate().unwrap_err();
        assert_eq!(err.key, "start.tip_m");
        assert!(err.problem.contains("4 m"), "{err}");

        let mut c = SimConfig::paper();
        c.period_s = 0.0;
        assert_eq!(c.validate().unwrap_err().key, "period_s");

        let mut c = SimConfig::paper();
        c.torque_delay_cycles = 17;
        let err = c.validate().unwrap_err();
        assert_eq!(err.key, "torque_delay_cycles");
        assert!(err.problem.contains("at most 16"), "{err}");
        c.torque_delay_cycles = 16;
        c.sensor_delay_cycles = 1000;
        assert_eq!(c.validate().unwrap_err().key, "sensor_delay_cycles");
    }

    #[test]
    fn validate_rejects_zero_or_too_few_substeps_and_says_how_many() {
        let mut c = SimConfig::paper();
        c.substeps = 0;
        assert_eq!(c.validate().unwrap_err().key, "substeps");

        // Paper arm: smallest tip mass 35/12 kg, so omega = sqrt(1e6 / 2.917) = 586 rad/s
        // and 1 ms needs ceil(5.86) = 6 substeps.
        c.substeps = 5;
        let err = c.validate().unwrap_err();
        assert_eq!(err.key, "substeps");
        assert!(err.problem.contains("substeps >= 6"), "{err}");
        c.substeps = 6;
        c.validate().unwrap();

        // Heavy damping: the fast real root C/m governs.
        let mut c = SimConfig::paper();
        c.environment.damping_ns_per_m = 1e4;
        let err = c.validate().unwrap_err();
        assert!(err.problem.contains("substeps >= 34"), "{err}");

        // Free space needs nothing.
        let mut c = SimConfig::paper();
        c.environment = EnvironmentConfig::free_space();
        c.substeps = 1;
        c.validate().unwrap();
    }

    #[test]
    fn torque_delay_s_resolves_to_whole_cycles_and_substeps() {
        let mut c = SimConfig::paper();
        assert_eq!(c.torque_delay_resolved(), (0, 0));
        c.torque_delay_s = 0.5e-3;
        assert_eq!(c.torque_delay_resolved(), (0, 5));
        c.torque_delay_s = 0.545e-3; // rounded up to the next substep
        assert_eq!(c.torque_delay_resolved(), (0, 6));
        assert!((c.torque_delay_cycles_resolved() - 0.6).abs() < 1e-12);
        c.torque_delay_s = 2.0e-3;
        c.torque_delay_cycles = 1;
        assert_eq!(c.torque_delay_resolved(), (3, 0));
        c.validate().unwrap();
        c.torque_delay_s = -1e-3;
        assert_eq!(c.validate().unwrap_err().key, "torque_delay_s");
        c.torque_delay_s = 15.5e-3;
        c.torque_delay_cycles = 1;
        c.validate().unwrap(); // 16 whole cycles and a half: the ring holds 16
        c.torque_delay_cycles = 2;
        let err = c.validate().unwrap_err();
        assert!(
            err.problem.contains("17 whole cycles, beyond the 16"),
            "{err}"
        );
    }

    #[test]
    fn needed_substeps_is_what_validation_asks_for() {
        let mut c = SimConfig::paper();
        // Paper: 586 rad/s needs 6; never below the floor asked for.
        assert_eq!(c.needed_substeps(1), 6);
        assert_eq!(c.needed_substeps(10), 10);
        for ke in [3.16e6, 1e8, 1e9] {
            c.environment.stiffness_n_per_m = ke;
            c.substeps = c.needed_substeps(10);
            c.validate().unwrap();
            c.substeps -= 1;
            if c.substeps >= 10 {
                assert_eq!(c.validate().unwrap_err().key, "substeps", "{ke}");
            }
        }
    }

    #[test]
    fn config_round_trips_through_toml_and_rejects_unknown_keys() {
        let text = toml::to_string(&SimConfig::paper()).unwrap();
        let back: SimConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, SimConfig::paper());

        let text = r#"
            period_s = 0.001
            substeps = 10
            [arm]
            link_length_m = [2.0, 2.0]
            com_m = [1.0, 1.0]
            mass_kg = [10.0, 10.0]
            inertia_kgm2 = [3.3333333333333335, 3.3333333333333335]
            gravity_mps2 = 9.81
            [environment]
            y_min_m = 2.0
            y_max_m = 3.0
            stiffness_n_per_m = 1e6
            damping_ns_per_m = 0.0
            mass_kg = 0.0
            [environment.surface]
            base_z_m = 0.0
            step_start_y_m = 2.25
            step_end_y_m = 2.75
            step_depth_m = 0.01
            [start]
            tip_m = [2.05, 0.002]
            elbow = "up"
        "#;
        let parsed: SimConfig = toml::from_str(text).unwrap();
        assert_eq!(parsed, SimConfig::paper());

        let with_typo = text.replace("stiffness_n_per_m", "stifness_n_per_m");
        assert!(toml::from_str::<SimConfig>(&with_typo).is_err());
        let with_sensor = format!("{text}\n[sensor]\nforce_noise_std_n = [0.0, 0.5]\n");
        let parsed: SimConfig = toml::from_str(&with_sensor).unwrap();
        assert_eq!(parsed.sensor.force_noise_std_n, [0.0, 0.5]);
        assert_eq!(parsed.sensor.seed, 1);
    }
}
