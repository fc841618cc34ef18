//! The force-sensor model: true force plus a constant bias plus reproducible Gaussian noise,
//! and, for a real sensor on the planar arm's tool, a bias in the sensor's own frame that
//! drifts, white noise of a given density, the tool's weight and a first-order bandwidth
//! ([`ForceSensor::measure_at`]). Every part is off by default.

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
    /// Bias in the sensor's own frame (it turns with the tool: axes along and across link
    /// 2) \[N\]. Default 0.
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub sensor_bias_n: [f64; 2],
    /// Slow drift of that bias (thermal), sensor frame \[N/s\]. Default 0.
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub bias_drift_n_per_s: [f64; 2],
    /// White noise density, sensor frame \[N/sqrt(Hz)\]: each reading at rate `fs` carries
    /// noise of deviation `density sqrt(fs / 2)`. Default 0. Seeded from `seed` on a stream
    /// of its own (the `force_noise_std_n` sequence does not change).
    #[serde(deserialize_with = "tdyn_scenario::exact::array")]
    pub noise_density_n_per_sqrt_hz: [f64; 2],
    /// Bandwidth of the sensor (a first-order low-pass on the force it sees) \[Hz\]; 0
    /// (default): unlimited.
    pub bandwidth_hz: f64,
    /// Mass of the tool outboard of the sensor \[kg\]: the arm carries its weight and the
    /// sensor reads it (as a pull up, in its own frame). Default 0.
    pub tool_mass_kg: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            force_bias_n: [0.0; 2],
            force_noise_std_n: [0.0; 2],
            seed: 1,
            sensor_bias_n: [0.0; 2],
            bias_drift_n_per_s: [0.0; 2],
            noise_density_n_per_sqrt_hz: [0.0; 2],
            bandwidth_hz: 0.0,
            tool_mass_kg: 0.0,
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
            require_finite(&format!("sensor_bias_n[{i}]"), self.sensor_bias_n[i])?;
            require_finite(
                &format!("bias_drift_n_per_s[{i}]"),
                self.bias_drift_n_per_s[i],
            )?;
            require_non_negative(
                &format!("noise_density_n_per_sqrt_hz[{i}]"),
                self.noise_density_n_per_sqrt_hz[i],
                "N/sqrt(Hz)",
            )?;
        }
        require_non_negative("bandwidth_hz", self.bandwidth_hz, "Hz")?;
        require_non_negative("tool_mass_kg", self.tool_mass_kg, "kg")?;
        Ok(())
    }

    /// Whether any part of the real sensor ([`ForceSensor::measure_at`]) is on.
    pub fn is_real(&self) -> bool {
        self.sensor_bias_n != [0.0; 2]
            || self.bias_drift_n_per_s != [0.0; 2]
            || self.noise_density_n_per_sqrt_hz != [0.0; 2]
            || self.bandwidth_hz != 0.0
            || self.tool_mass_kg != 0.0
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
    real: Option<RealSensor>,
}

/// The real sensor's parts (see [`ForceSensor::measure_at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct RealSensor {
    bias_n: TaskVec<2>,
    drift_n_per_s: TaskVec<2>,
    /// Deviation per reading, `density sqrt(fs / 2)`.
    noise_std_n: TaskVec<2>,
    /// First-order low-pass coefficient per reading, `1 - exp(-2 pi f_b T)` (1: none).
    alpha: f64,
    /// The low-pass's state, sensor frame; `None` until the first reading (a sensor is on
    /// long before a run starts, so it begins settled).
    state: Option<TaskVec<2>>,
    /// The tool's weight as the arm holds it, world axes (a pull up: `+m g` along z).
    tool_weight_n: TaskVec<2>,
    rng: SplitMix64,
}

impl ForceSensor {
    /// A sensor with the given (validated) imperfections, noise generator seeded from
    /// `config.seed`.
    pub fn new(config: &SensorConfig) -> Self {
        Self::with_period(config, 1e-3, 9.81)
    }

    /// A sensor read once every `period_s` on an arm under gravity `gravity_mps2` (both
    /// matter only for the real sensor's parts).
    pub fn with_period(config: &SensorConfig, period_s: f64, gravity_mps2: f64) -> Self {
        let real = config.is_real().then(|| RealSensor {
            bias_n: TaskVec::<2>::from(config.sensor_bias_n),
            drift_n_per_s: TaskVec::<2>::from(config.bias_drift_n_per_s),
            noise_std_n: TaskVec::<2>::from(config.noise_density_n_per_sqrt_hz)
                * (0.5 / period_s).sqrt(),
            alpha: if config.bandwidth_hz > 0.0 {
                1.0 - (-core::f64::consts::TAU * config.bandwidth_hz * period_s).exp()
            } else {
                1.0
            },
            state: None,
            tool_weight_n: TaskVec::<2>::new(0.0, config.tool_mass_kg * gravity_mps2),
            // A stream of its own, so the older noise's sequence stays what it was.
            rng: SplitMix64 {
                state: config.seed ^ 0xD1B5_4A32_D192_ED03,
            },
        });
        Self {
            bias_n: TaskVec::<2>::from(config.force_bias_n),
            noise_std_n: TaskVec::<2>::from(config.force_noise_std_n),
            rng: SplitMix64 { state: config.seed },
            real,
        }
    }

    /// The tool's weight the arm carries, world axes \[N\] (zero without a tool).
    pub fn tool_weight_n(&self) -> TaskVec<2> {
        self.real.map_or(TaskVec::<2>::zeros(), |r| r.tool_weight_n)
    }

    /// Reads the sensor once at time `t_s` with the sensor turned by `theta_rad` about world
    /// x (sensor axes to world axes). With the real parts off this is [`ForceSensor::measure`].
    /// Otherwise, with `R` that rotation, the sensor sees `s = R^T (f + w_tool)` in its own
    /// frame, its bandwidth low-passes it, its bias, drift and noise add to it there, and the
    /// reading is published in world axes, `R (LP(s) + b + drift t + n)` (plus the
    /// world-axis bias and noise of [`ForceSensor::measure`]).
    pub fn measure_at(&mut self, f_n: &TaskVec<2>, theta_rad: f64, t_s: f64) -> TaskVec<2> {
        let Some(r) = &mut self.real else {
            return self.measure(f_n);
        };
        let (sin, cos) = theta_rad.sin_cos();
        let w = f_n + r.tool_weight_n;
        let seen = TaskVec::<2>::new(cos * w[0] + sin * w[1], -sin * w[0] + cos * w[1]);
        let y = match r.state {
            None => seen,
            Some(y) => y + (seen - y) * r.alpha,
        };
        r.state = Some(y);
        let radius = (-2.0 * r.rng.next_open01().ln()).sqrt();
        let (ns, nc) = (core::f64::consts::TAU * r.rng.next_open01()).sin_cos();
        let normal = TaskVec::<2>::new(radius * nc, radius * ns);
        let s = y + r.bias_n + r.drift_n_per_s * t_s + r.noise_std_n.component_mul(&normal);
        let world = TaskVec::<2>::new(cos * s[0] - sin * s[1], sin * s[0] + cos * s[1]);
        self.measure(&world)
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
            ..SensorConfig::default()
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
    fn real_sensor_sees_the_tool_in_its_frame_drifts_and_is_reproducible() {
        let cfg = SensorConfig {
            sensor_bias_n: [0.5, -1.0],
            bias_drift_n_per_s: [0.0, 0.1],
            tool_mass_kg: 1.0,
            ..SensorConfig::default()
        };
        let mut s = ForceSensor::with_period(&cfg, 1e-3, 9.81);
        let f = TaskVec::<2>::new(0.0, -100.0);
        // Sensor axes along the world's: f + weight + bias + drift.
        let r = s.measure_at(&f, 0.0, 2.0);
        assert!((r - TaskVec::<2>::new(0.5, -100.0 + 9.81 - 1.0 + 0.2)).norm() < 1e-12);
        // Turned a quarter: the bias turns with the sensor, the weight stays vertical.
        let r = s.measure_at(&f, core::f64::consts::FRAC_PI_2, 0.0);
        assert!(
            (r - TaskVec::<2>::new(1.0, -100.0 + 9.81 + 0.5)).norm() < 1e-9,
            "{r}"
        );
        // Noise by density: deviation density sqrt(fs / 2), same seed same sequence.
        let noisy = SensorConfig {
            noise_density_n_per_sqrt_hz: [0.0, 0.01],
            seed: 5,
            ..SensorConfig::default()
        };
        let (mut a, mut b) = (
            ForceSensor::with_period(&noisy, 1e-3, 9.81),
            ForceSensor::with_period(&noisy, 1e-3, 9.81),
        );
        let n = 50_000;
        let mut sum_sq = 0.0;
        for _ in 0..n {
            let ra = a.measure_at(&TaskVec::<2>::zeros(), 0.0, 0.0);
            assert_eq!(ra, b.measure_at(&TaskVec::<2>::zeros(), 0.0, 0.0));
            sum_sq += ra[1] * ra[1];
        }
        let std = (sum_sq / n as f64).sqrt();
        assert!((std / (0.01 * 500f64.sqrt()) - 1.0).abs() < 0.02, "{std}");
    }

    #[test]
    fn real_sensor_bandwidth_is_first_order() {
        let cfg = SensorConfig {
            bandwidth_hz: 100.0,
            ..SensorConfig::default()
        };
        let mut s = ForceSensor::with_period(&cfg, 1e-3, 9.81);
        s.measure_at(&TaskVec::<2>::zeros(), 0.0, 0.0);
        // A step: after one time constant (1.59 ms) about 63 %; one reading is 1 ms.
        let r = s.measure_at(&TaskVec::<2>::new(0.0, -100.0), 0.0, 0.0);
        let alpha = 1.0 - (-core::f64::consts::TAU * 0.1f64).exp();
        assert!((r[1] + 100.0 * alpha).abs() < 1e-9, "{r}");
        // Off, measure_at is measure.
        let mut ideal = ForceSensor::new(&SensorConfig::default());
        let f = TaskVec::<2>::new(0.3, -7.0);
        assert_eq!(ideal.measure_at(&f, 1.0, 3.0), f);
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
