//! The force-sensor model: true force plus a constant bias plus reproducible Gaussian noise.

use serde::{Deserialize, Serialize};

use tdyn_model::TaskVec;

use super::{ConfigError, require_finite, require_non_negative};

/// Force-sensor imperfections (`[plant.sensor]`; every key optional, the default is ideal).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Constant offset added to each task axis \[N\].
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub force_bias_n: [f64; 2],
    /// Standard deviation of white Gaussian noise on each task axis \[N\], >= 0.
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub force_noise_std_n: [f64; 2],
    /// Seed of the noise generator; the same seed gives the same noise sequence.
    pub seed: u64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            force_bias_n: [0.0; 2],
            force_noise_std_n: [0.0; 2],
            seed: 1,
        }
    }
}

impl SensorConfig {
    /// Checks the values; keys in the error are relative to this table.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for i in 0..2 {
            require_finite(&format!("force_bias_n[{i}]"), self.force_bias_n[i])?;
            require_non_negative(
                &format!("force_noise_std_n[{i}]"),
                self.force_noise_std_n[i],
                "N",
            )?;
        }
        Ok(())
    }
}

/// SplitMix64 (Steele, Lea & Flood 2014): tiny, fast, full-period, and good enough for
/// measurement noise; written out here so runs are reproducible without a dependency.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `(0, 1]` (never 0, so `ln` below stays finite).
    fn next_open01(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// A force sensor: `f_s = f + bias + std * n`, `n` standard normal per axis.
///
/// Each reading draws one Box-Muller pair (one normal per axis) whatever the deviations, so
/// turning noise on for one axis does not shift the other's sequence. With a zero deviation
/// the noise term is exactly zero (a finite normal times 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceSensor {
    bias_n: TaskVec<2>,
    noise_std_n: TaskVec<2>,
    rng: SplitMix64,
}

impl ForceSensor {
    /// A sensor with the given (validated) imperfections, noise generator seeded from
    /// `config.seed`.
    pub fn new(config: &SensorConfig) -> Self {
        Self {
            bias_n: TaskVec::<2>::from(config.force_bias_n),
            noise_std_n: TaskVec::<2>::from(config.force_noise_std_n),
            rng: SplitMix64 { state: config.seed },
        }
    }

    /// Reads the sensor once: the true force `f_n` plus bias and fresh noise \[N\].
    pub fn measure(&mut self, f_n: &TaskVec<2>) -> TaskVec<2> {
        let radius = (-2.0 * self.rng.next_open01().ln()).sqrt();
        let (sin, cos) = (core::f64::consts::TAU * self.rng.next_open01()).sin_cos();
        let normal = TaskVec::<2>::new(radius * cos, radius * sin);
        f_n + self.bias_n + self.noise_std_n.component_mul(&normal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensor_zero_noise_is_exact() {
        let mut s = ForceSensor::new(&SensorConfig::default());
        let f = TaskVec::<2>::new(0.123_456_789, -100.000_000_1);
        for _ in 0..1000 {
            assert_eq!(s.measure(&f), f);
        }
        let mut biased = ForceSensor::new(&SensorConfig {
            force_bias_n: [1.5, -2.0],
            ..SensorConfig::default()
        });
        assert_eq!(biased.measure(&f), f + TaskVec::<2>::new(1.5, -2.0));
    }

    #[test]
    fn sensor_noise_is_reproducible_per_seed() {
        let cfg = SensorConfig {
            force_noise_std_n: [0.5, 2.0],
            seed: 42,
            ..SensorConfig::default()
        };
        let f = TaskVec::<2>::new(0.0, -100.0);
        let mut a = ForceSensor::new(&cfg);
        let mut b = ForceSensor::new(&cfg);
        let mut c = ForceSensor::new(&SensorConfig { seed: 43, ..cfg });
        let mut differs = false;
        for _ in 0..100 {
            let (ra, rb, rc) = (a.measure(&f), b.measure(&f), c.measure(&f));
            assert_eq!(ra, rb);
            differs |= ra != rc;
        }
        assert!(differs);
    }

    #[test]
    fn sensor_noise_has_configured_mean_and_deviation() {
        let cfg = SensorConfig {
            force_bias_n: [0.0, 3.0],
            force_noise_std_n: [0.5, 2.0],
            seed: 7,
        };
        let mut s = ForceSensor::new(&cfg);
        let n = 100_000;
        let (mut sum, mut sum_sq) = (TaskVec::<2>::zeros(), TaskVec::<2>::zeros());
        for _ in 0..n {
            let r = s.measure(&TaskVec::<2>::zeros());
            sum += r;
            sum_sq += r.component_mul(&r);
        }
        let mean = sum / n as f64;
        let std = (sum_sq / n as f64 - mean.component_mul(&mean)).map(f64::sqrt);
        // 100k samples: the sample mean is within ~4 sigma/sqrt(n) = 0.013 sigma, the sample
        // deviation within ~1 %.
        assert!((mean[0] - 0.0).abs() < 0.5 * 0.013 && (mean[1] - 3.0).abs() < 2.0 * 0.013);
        assert!((std[0] / 0.5 - 1.0).abs() < 0.01 && (std[1] / 2.0 - 1.0).abs() < 0.01);
    }

    #[test]
    fn sensor_validate_names_the_key() {
        let cfg = SensorConfig {
            force_noise_std_n: [0.0, -1.0],
            ..SensorConfig::default()
        };
        assert_eq!(cfg.validate().unwrap_err().key, "force_noise_std_n[1]");
        let cfg = SensorConfig {
            force_bias_n: [f64::INFINITY, 0.0],
            ..SensorConfig::default()
        };
        assert_eq!(cfg.validate().unwrap_err().key, "force_bias_n[0]");
    }
}
