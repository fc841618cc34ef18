//! The surface height profile `z_s(y)`: a smooth step down (paper Eq. 17, generalized).

use serde::{Deserialize, Serialize};

use crate::ParamsError;

fn require_finite(key: &str, value: f64) -> Result<(), ParamsError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ParamsError {
            key: key.to_string(),
            problem: format!("must be a finite number, got {value}"),
        })
    }
}

/// A flat surface at `base_z_m` with one smooth step down of `step_depth_m` between
/// `step_start_y_m` and `step_end_y_m` (`[plant.environment.surface]`, and the controller's geometry feedforward).
///
/// ```text
/// z_s(y) = base                                            y < start
///        = base - depth/2 (1 + sin(pi (y - mid) / (end - start)))   start <= y <= end
///        = base - depth                                    y > end
/// ```
///
/// with `mid = (start + end) / 2`. The half sine wave has zero slope at both ends, so height
/// and slope are continuous everywhere. With the paper's values (0, 2.25, 2.75, 0.01) this is
/// exactly Eq. 17, `z = -0.005 (1 + sin(2 pi (y - 2.5)))`. A negative depth is a step up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceConfig {
    /// Height of the surface before the step \[m\].
    pub base_z_m: f64,
    /// Where the step begins \[m\].
    pub step_start_y_m: f64,
    /// Where the step ends \[m\], `> step_start_y_m`.
    pub step_end_y_m: f64,
    /// How far the surface drops across the step \[m\].
    pub step_depth_m: f64,
}

impl SurfaceConfig {
    /// The paper's 1 cm step between y = 2.25 m and 2.75 m (Eq. 17).
    pub fn paper() -> Self {
        Self {
            base_z_m: 0.0,
            step_start_y_m: 2.25,
            step_end_y_m: 2.75,
            step_depth_m: 0.01,
        }
    }

    /// Checks the values; keys in the error are relative to this table.
    pub fn validate(&self) -> Result<(), ParamsError> {
        require_finite("base_z_m", self.base_z_m)?;
        require_finite("step_start_y_m", self.step_start_y_m)?;
        require_finite("step_end_y_m", self.step_end_y_m)?;
        require_finite("step_depth_m", self.step_depth_m)?;
        if self.step_start_y_m >= self.step_end_y_m {
            return Err(ParamsError {
                key: "step_end_y_m".to_string(),
                problem: format!(
                    "must be > step_start_y_m ({}), got {}; the step needs a positive width \
                     (set step_depth_m = 0 for a flat surface)",
                    self.step_start_y_m, self.step_end_y_m
                ),
            });
        }
        Ok(())
    }

    /// The phase `pi (y - mid) / (end - start)` in `[-pi/2, pi/2]` on the step.
    fn phase_rad(&self, y_m: f64) -> f64 {
        let mid_m = 0.5 * (self.step_start_y_m + self.step_end_y_m);
        core::f64::consts::PI * (y_m - mid_m) / (self.step_end_y_m - self.step_start_y_m)
    }

    /// Surface height `z_s(y)` \[m\].
    pub fn height_m(&self, y_m: f64) -> f64 {
        if y_m < self.step_start_y_m {
            self.base_z_m
        } else if y_m > self.step_end_y_m {
            self.base_z_m - self.step_depth_m
        } else {
            self.base_z_m - 0.5 * self.step_depth_m * (1.0 + self.phase_rad(y_m).sin())
        }
    }

    /// Surface slope `dz_s/dy` [m/m] (for analysis and geometry feedforward).
    pub fn slope(&self, y_m: f64) -> f64 {
        if y_m < self.step_start_y_m || y_m > self.step_end_y_m {
            0.0
        } else {
            let width_m = self.step_end_y_m - self.step_start_y_m;
            -0.5 * self.step_depth_m * self.phase_rad(y_m).cos() * core::f64::consts::PI / width_m
        }
    }
}

impl SurfaceConfig {
    /// Surface curvature `d^2 z_s/dy^2` [1/m] (for the feedforward's acceleration).
    pub fn curvature(&self, y_m: f64) -> f64 {
        if y_m < self.step_start_y_m || y_m > self.step_end_y_m {
            0.0
        } else {
            let k = core::f64::consts::PI / (self.step_end_y_m - self.step_start_y_m);
            0.5 * self.step_depth_m * self.phase_rad(y_m).sin() * k * k
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn eq17(y: f64) -> f64 {
        -0.005 * (1.0 + (2.0 * core::f64::consts::PI * (y - 2.5)).sin())
    }

    #[test]
    fn surface_matches_eq17_on_the_step() {
        let s = SurfaceConfig::paper();
        for y in [2.25, 2.3, 2.4, 2.5, 2.55, 2.6, 2.7, 2.75] {
            assert!(
                (s.height_m(y) - eq17(y)).abs() < 1e-15,
                "y = {y}: {} vs {}",
                s.height_m(y),
                eq17(y)
            );
        }
        assert_eq!(s.height_m(2.0), 0.0);
        assert_eq!(s.height_m(2.2499), 0.0);
        assert_eq!(s.height_m(2.7501), -0.01);
        assert_eq!(s.height_m(3.0), -0.01);
        assert!((s.height_m(2.5) + 0.005).abs() < 1e-15);
    }

    #[test]
    fn surface_is_continuous_in_value_and_slope_at_step_ends() {
        let s = SurfaceConfig::paper();
        for y0 in [2.25, 2.75] {
            let eps = 1e-9;
            assert!((s.height_m(y0 - eps) - s.height_m(y0 + eps)).abs() < 1e-12);
            assert!((s.slope(y0 - eps) - s.slope(y0 + eps)).abs() < 1e-6);
            assert!(s.slope(y0).abs() < 1e-12);
        }
    }

    #[test]
    fn slope_matches_finite_difference_of_height() {
        let s = SurfaceConfig {
            base_z_m: 0.3,
            step_start_y_m: -1.0,
            step_end_y_m: 0.5,
            step_depth_m: -0.2,
        };
        for i in 0..=40 {
            let y = -1.5 + 0.05 * i as f64;
            let h = 1e-6;
            let fd = (s.height_m(y + h) - s.height_m(y - h)) / (2.0 * h);
            // The second derivative jumps at the step ends, so the central difference is only
            // first-order accurate there: error ~ h |z''| ~ 1e-6 * 0.44.
            assert!((s.slope(y) - fd).abs() < 1e-6, "y = {y}");
        }
        // Steepest at mid-step: -depth * pi / (2 width) for the paper (= -0.01 pi).
        let p = SurfaceConfig::paper();
        assert!((p.slope(2.5) + 0.01 * core::f64::consts::PI).abs() < 1e-15);
    }

    #[test]
    fn surface_validate_rejects_empty_step() {
        let mut s = SurfaceConfig::paper();
        s.step_end_y_m = 2.25;
        let err = s.validate().unwrap_err();
        assert_eq!(err.key, "step_end_y_m");
        s.step_end_y_m = f64::NAN;
        assert!(s.validate().unwrap_err().problem.contains("finite"));
    }

    #[test]
    fn curvature_is_the_derivative_of_slope() {
        let s = SurfaceConfig::paper();
        let h = 1e-6;
        for y in [2.3, 2.45, 2.6, 2.7] {
            let fd = (s.slope(y + h) - s.slope(y - h)) / (2.0 * h);
            assert!(
                (fd - s.curvature(y)).abs() < 1e-5,
                "y = {y}: {fd} vs {}",
                s.curvature(y)
            );
        }
        assert_eq!(s.curvature(2.0), 0.0);
    }
}
