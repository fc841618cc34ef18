//! Where the surface exists and its mechanical properties (paper Eqs. 5-6, SPEC section 2).

use serde::{Deserialize, Serialize};

use tdyn_model::TaskVec;

use super::{ConfigError, SurfaceConfig, require_finite, require_non_negative};

/// The contact environment (`[plant.environment]`): a surface `z_s(y)` present for
/// `y_min_m <= y <= y_max_m` (free space elsewhere) with mass-damper-spring properties.
///
/// While the tip is below the surface, `f_z = M_E zdd + C_E zd + K_E (z - z_s(y))`, clamped
/// so that it never pulls (`f_z <= 0`), and `f_y = 0` (frictionless). `zd` is the tip's
/// vertical velocity, as SPEC writes it (not the rate of change of the penetration along a
/// slope).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentConfig {
    /// Start of the surface along y \[m\].
    pub y_min_m: f64,
    /// End of the surface along y \[m\], `> y_min_m`.
    pub y_max_m: f64,
    /// `K_E` [N/m], >= 0.
    pub stiffness_n_per_m: f64,
    /// `C_E` [N s/m], >= 0.
    pub damping_ns_per_m: f64,
    /// `M_E` \[kg\], >= 0: mass of the environment that moves with the tip while in contact.
    pub mass_kg: f64,
    /// Height profile.
    pub surface: SurfaceConfig,
}

impl EnvironmentConfig {
    /// The paper's environment: surface on 2 m <= y <= 3 m, `K_E = 1e6 N/m`, `C_E = M_E = 0`,
    /// the Eq. 17 step.
    pub fn paper() -> Self {
        Self {
            y_min_m: 2.0,
            y_max_m: 3.0,
            stiffness_n_per_m: 1e6,
            damping_ns_per_m: 0.0,
            mass_kg: 0.0,
            surface: SurfaceConfig::paper(),
        }
    }

    /// No contact anywhere (all properties zero); the paper's geometry is kept.
    pub fn free_space() -> Self {
        Self {
            stiffness_n_per_m: 0.0,
            damping_ns_per_m: 0.0,
            mass_kg: 0.0,
            ..Self::paper()
        }
    }

    /// Checks the values; keys in the error are relative to this table.
    pub fn validate(&self) -> Result<(), ConfigError> {
        require_finite("y_min_m", self.y_min_m)?;
        require_finite("y_max_m", self.y_max_m)?;
        if self.y_min_m >= self.y_max_m {
            return Err(ConfigError::new(
                "y_max_m",
                format!(
                    "must be > y_min_m ({}), got {}; give the y range where the surface exists",
                    self.y_min_m, self.y_max_m
                ),
            ));
        }
        require_non_negative("stiffness_n_per_m", self.stiffness_n_per_m, "N/m")?;
        require_non_negative("damping_ns_per_m", self.damping_ns_per_m, "N s/m")?;
        require_non_negative("mass_kg", self.mass_kg, "kg")?;
        self.surface
            .validate()
            .map_err(|e| ConfigError::new(e.key, e.problem).under("surface"))
    }

    /// Penetration `z - z_s(y)` \[m\] (negative) if the tip at `tip_m = [y, z]` is below the
    /// surface where the surface exists, `None` otherwise.
    pub fn penetration_m(&self, tip_m: &TaskVec<2>) -> Option<f64> {
        let (y_m, z_m) = (tip_m[0], tip_m[1]);
        if !(self.y_min_m..=self.y_max_m).contains(&y_m) {
            return None;
        }
        let penetration_m = z_m - self.surface.height_m(y_m);
        (penetration_m < 0.0).then_some(penetration_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn environment_validate_names_the_key() {
        let mut e = EnvironmentConfig::paper();
        e.stiffness_n_per_m = -5.0;
        let msg = e.validate().unwrap_err().to_string();
        assert!(
            msg.starts_with("stiffness_n_per_m: must be >= 0, got -5"),
            "{msg}"
        );

        let mut e = EnvironmentConfig::paper();
        e.damping_ns_per_m = -1.0;
        assert_eq!(e.validate().unwrap_err().key, "damping_ns_per_m");

        let mut e = EnvironmentConfig::paper();
        e.mass_kg = f64::NAN;
        assert_eq!(e.validate().unwrap_err().key, "mass_kg");

        let mut e = EnvironmentConfig::paper();
        e.y_max_m = 2.0;
        assert_eq!(e.validate().unwrap_err().key, "y_max_m");

        let mut e = EnvironmentConfig::paper();
        e.surface.step_start_y_m = 3.0;
        assert_eq!(e.validate().unwrap_err().key, "surface.step_end_y_m");

        assert!(EnvironmentConfig::paper().validate().is_ok());
        assert!(EnvironmentConfig::free_space().validate().is_ok());
    }

    #[test]
    fn penetration_only_below_surface_inside_range() {
        let e = EnvironmentConfig::paper();
        let p = |y: f64, z: f64| e.penetration_m(&TaskVec::<2>::new(y, z));
        assert_eq!(p(2.1, -0.001), Some(-0.001));
        assert_eq!(p(2.1, 0.001), None);
        assert_eq!(p(2.1, 0.0), None);
        assert_eq!(p(1.99, -0.001), None);
        assert_eq!(p(3.01, -0.05), None);
        assert!((p(2.9, -0.011).unwrap() + 0.001).abs() < 1e-15);
        assert_eq!(p(f64::NAN, -1.0), None);
    }
}
