//! Pure plant physics (SPEC section 2): arm, environment, force sensor, integrator.
//!
//! - [`SurfaceConfig`] (from `tdyn-model`, shared with the controller's feedforward): the
//!   smooth step `z_s(y)` of Eq. 17, generalized.
//! - [`environment`]: [`EnvironmentConfig`], where the surface exists and how stiff it is.
//! - [`sensor`]: [`SensorConfig`] and [`ForceSensor`] (bias plus reproducible Gaussian noise).
//! - [`config`]: [`SimConfig`] (the `[plant]` table), [`StartConfig`], validation.
//! - [`sim`]: [`Sim`], the plant state and its RK4 `step`.
//! - [`arm_sim`]: [`ArmSim`], any [`tdyn_model::Arm`] (a URDF arm) against a stiff plane
//!   ([`PlaneConfig`], optionally with the surface profile), 6-axis wrench in world axes.
//! - [`delay`]: [`DelayLine`], the fixed ring behind the torque and sensor delay study options.
//!
//! Sign convention (SPEC section 1): `f` is the force the tool exerts ON the environment, in
//! task axes `[f_y, f_z]`; the environment pushes back with `-f`, so the arm obeys
//! `M qdd + v = tau - J^T f`. Pressing down on the surface gives `f_z < 0`.
//!
//! Nothing here allocates after construction, reads a clock or fails at run time: a state
//! that turns non-finite is refused and reported by [`Sim::diverged`].

#[cfg(test)]
mod alloc_count;
pub mod arm_sim;
pub mod config;
pub mod delay;
pub mod environment;
pub mod sensor;
pub mod sim;

pub use arm_sim::{ArmRates, ArmSim, ArmSimConfig, Plane, PlaneConfig, ProfileConfig};
pub use config::{MAX_OMEGA_STEP, SimConfig, StartConfig};
pub use delay::DelayLine;
pub use environment::EnvironmentConfig;
pub use sensor::{ForceSensor, SensorConfig};
pub use sim::{PlantRates, Sim};
pub use tdyn_model::surface::SurfaceConfig;

/// An invalid configuration value: the key relative to `[plant]` (e.g.
/// `environment.stiffness_n_per_m`) and what to fix. The shared type of every table.
pub type ConfigError = tdyn_scenario::KeyError;

/// `Err` naming `key` unless `value` is finite.
pub(crate) fn require_finite(key: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::new(
            key,
            format!("must be a finite number, got {value}"),
        ))
    }
}

/// `Err` naming `key` unless `value` is finite and `>= 0`.
pub(crate) fn require_non_negative(key: &str, value: f64, unit: &str) -> Result<(), ConfigError> {
    require_finite(key, value)?;
    if value < 0.0 {
        return Err(ConfigError::new(
            key,
            format!("must be >= 0, got {value}; give a value in {unit}, 0 to disable"),
        ));
    }
    Ok(())
}
