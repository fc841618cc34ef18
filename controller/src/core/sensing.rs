//! The controller's side of a real force sensor (`[controller.force_sensor]`): tare, tool
//! gravity compensation and a low-pass, applied to the published wrench before the law sees
//! it. Every part is off by default; with all off the wrench passes through untouched.
//!
//! Order, per cycle, with `R` the sensor's orientation (sensor axes to world axes, from the
//! law's model at the measured joints; identity when the law has none):
//!
//! ```text
//! f1 = f_raw - w_tool - R b          (w_tool = (0, 0, m g) in world axes: the arm holds the
//!                                      tool up, so the sensor reads it as a pull)
//! f  = LP(f1)                         (per component, discretized at the loop's period)
//! ```
//!
//! The bias `b` lives in the sensor's frame (a strain-gauge offset turns with the sensor);
//! the tare estimates it as the mean of `R^T (f_raw - w_tool)` over `tare_s` while the tip is
//! in free space. Without the tool compensation the tare also takes the tool's weight into
//! `b`, which is only right at the orientation it was taken in: that error is what the
//! compensation removes.

use serde::Deserialize;
use tdyn_analysis::{Discretization, SosFilter};
use tdyn_scenario::KeyError;

use super::types::WrenchSample;

/// Most tare requests in a task.
pub const MAX_TARES: usize = 16;

/// `[controller.force_sensor]` of the scenario file.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ForceSensorConfig {
    /// Length of a tare: the bias is the mean reading over this long [s]; 0 (default): no
    /// tare. The first tare runs at the task's start; needs `[task.contact]`, which holds
    /// the tip in free space meanwhile.
    pub tare_s: f64,
    /// More tares on request, at these task times [s] (each skipped, with a log line, if the
    /// force loop is engaged then).
    pub tare_at_s: Vec<f64>,
    /// Mass of the tool outboard of the sensor [kg]; 0 (default): no gravity compensation.
    pub tool_mass_kg: f64,
    /// The tool's centre of mass in the sensor's frame [m] (for the moment of its weight).
    pub tool_com_m: [f64; 3],
    /// Gravity [m/s^2] along world -z (default 9.81).
    pub gravity_mps2: Option<f64>,
    /// Cut-off of the low-pass on the sensed force [Hz]; 0 (default): no filter.
    pub lowpass_hz: f64,
    /// Order of the low-pass: 1, or 2 (Butterworth, the default).
    pub lowpass_order: Option<u32>,
}

/// What the sensing stage reports on a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SensingEvent {
    /// A tare finished: the new bias is in use.
    Tared,
    /// A tare was requested while the force loop was engaged: skipped.
    TareSkipped,
}

/// The validated, discretized sensing stage (built once; never allocates in a cycle).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceSensing {
    tare_cycles: u64,
    tare_at: [u64; MAX_TARES],
    n_tares: usize,
    next_tare: usize,
    weight_n: f64,
    com_m: [f64; 3],
    filter: Option<[SosFilter; 6]>,
    bias_f: [f64; 3],
    bias_m: [f64; 3],
    acc_f: [f64; 3],
    acc_m: [f64; 3],
    acc_n: u64,
    taring: bool,
}

fn err(key: impl Into<String>, message: impl Into<String>) -> KeyError {
    KeyError::new(key, message)
}

/// The low-pass `wc / (s + wc)` (order 1) or `wc^2 / (s^2 + sqrt(2) wc s + wc^2)` (order 2)
/// with `wc = 2 pi cutoff_hz`, as numerator and denominator (highest power first).
pub fn lowpass_tf(cutoff_hz: f64, order: u32) -> (Vec<f64>, Vec<f64>) {
    let wc = core::f64::consts::TAU * cutoff_hz;
    if order == 1 {
        (vec![wc], vec![1.0, wc])
    } else {
        (
            vec![wc * wc],
            vec![1.0, core::f64::consts::SQRT_2 * wc, wc * wc],
        )
    }
}

impl ForceSensorConfig {
    /// The discrete low-pass this config asks for at `period_s` (`None`: no filter). Error
    /// keys are relative to the table.
    pub fn lowpass(
        &self,
        period_s: f64,
        method: Discretization,
    ) -> Result<Option<SosFilter>, KeyError> {
        if self.lowpass_hz == 0.0 {
            return Ok(None);
        }
        let nyquist = 0.5 / period_s;
        if !(self.lowpass_hz.is_finite() && self.lowpass_hz > 0.0 && self.lowpass_hz < nyquist) {
            return Err(err(
                "lowpass_hz",
                format!(
                    "must be 0 (no filter) or between 0 and the loop's Nyquist frequency {nyquist} Hz, got {}",
                    self.lowpass_hz
                ),
            ));
        }
        let order = self.lowpass_order.unwrap_or(2);
        if !(order == 1 || order == 2) {
            return Err(err("lowpass_order", format!("must be 1 or 2, got {order}")));
        }
        let (num, den) = lowpass_tf(self.lowpass_hz, order);
        SosFilter::design(&num, &den, period_s, method)
            .map(Some)
            .map_err(|e| err("lowpass_hz", e.to_string()))
    }
}

impl ForceSensing {
    /// Validates `cfg` (error keys relative to `[controller.force_sensor]`) for a loop at
    /// `period_s` whose task lasts `duration_s`.
    pub fn new(
        cfg: &ForceSensorConfig,
        period_s: f64,
        method: Discretization,
        duration_s: f64,
    ) -> Result<ForceSensing, KeyError> {
        if !(cfg.tare_s.is_finite() && cfg.tare_s >= 0.0) {
            return Err(err(
                "tare_s",
                format!("must be >= 0 s (0: no tare), got {}", cfg.tare_s),
            ));
        }
        let tare_cycles = (cfg.tare_s / period_s).round() as u64;
        if cfg.tare_s > 0.0 && tare_cycles == 0 {
            return Err(err("tare_s", "must last at least one control period"));
        }
        if !cfg.tare_at_s.is_empty() && tare_cycles == 0 {
            return Err(err(
                "tare_at_s",
                "tares on request need tare_s > 0 (how long each one averages)",
            ));
        }
        if cfg.tare_at_s.len() > MAX_TARES {
            return Err(err(
                "tare_at_s",
                format!("at most {MAX_TARES} tares on request"),
            ));
        }
        let mut tare_at = [u64::MAX; MAX_TARES];
        let mut last = 0.0;
        for (i, t) in cfg.tare_at_s.iter().enumerate() {
            if !(t.is_finite() && *t > last && *t < duration_s) {
                return Err(err(
                    format!("tare_at_s[{i}]"),
                    format!(
                        "must be increasing task times after 0 and before the end ({duration_s} s), got {t}"
                    ),
                ));
            }
            last = *t;
            tare_at[i] = (t / period_s).round() as u64;
        }
        if !(cfg.tool_mass_kg.is_finite() && cfg.tool_mass_kg >= 0.0) {
            return Err(err(
                "tool_mass_kg",
                format!("must be >= 0 kg, got {}", cfg.tool_mass_kg),
            ));
        }
        for (i, c) in cfg.tool_com_m.iter().enumerate() {
            if !c.is_finite() {
                return Err(err(format!("tool_com_m[{i}]"), "must be a finite number"));
            }
        }
        let g = cfg.gravity_mps2.unwrap_or(9.81);
        if !(g.is_finite() && g >= 0.0) {
            return Err(err("gravity_mps2", format!("must be >= 0, got {g}")));
        }
        let filter = cfg.lowpass(period_s, method)?.map(|f| [f; 6]);
        Ok(ForceSensing {
            tare_cycles,
            tare_at,
            n_tares: cfg.tare_at_s.len(),
            next_tare: 0,
            weight_n: cfg.tool_mass_kg * g,
            com_m: cfg.tool_com_m,
            filter,
            bias_f: [0.0; 3],
            bias_m: [0.0; 3],
            acc_f: [0.0; 3],
            acc_m: [0.0; 3],
            acc_n: 0,
            taring: tare_cycles > 0,
        })
    }

    /// Whether a tare is averaging now (the contact supervisor holds the tip meanwhile).
    pub fn taring(&self) -> bool {
        self.taring
    }

    /// The tool's weight as the arm holds it, world axes [N] (zero without compensation):
    /// removed from the reading, so the law's `J^T f` no longer carries it and the core adds
    /// `J^T w_tool` to the torque instead (the arm's payload, as a robot's load setting does).
    pub fn tool_weight_n(&self) -> Option<[f64; 3]> {
        (self.weight_n != 0.0).then_some([0.0, 0.0, self.weight_n])
    }

    /// The bias estimate in the sensor's frame [N].
    pub fn bias_n(&self) -> [f64; 3] {
        self.bias_f
    }

    /// One cycle: the wrench `w` as published, `r` the sensor's orientation (sensor to
    /// world), `cycle` the task cycle, `engaged` whether the force loop is engaged (a tare
    /// then is skipped). Returns the wrench the law sees.
    pub fn process(
        &mut self,
        w: &WrenchSample,
        r: &[[f64; 3]; 3],
        cycle: u64,
        engaged: bool,
    ) -> (WrenchSample, Option<SensingEvent>) {
        let mut event = None;
        if self.next_tare < self.n_tares && cycle >= self.tare_at[self.next_tare] {
            self.next_tare += 1;
            if engaged {
                event = Some(SensingEvent::TareSkipped);
            } else {
                self.taring = true;
                self.acc_n = 0;
                self.acc_f = [0.0; 3];
                self.acc_m = [0.0; 3];
            }
        }
        // Tool weight (world axes) and its moment about the sensor: r_world x w.
        let wf = [0.0, 0.0, self.weight_n];
        let c = mat_vec(r, &self.com_m);
        let wm = [c[1] * wf[2], -c[0] * wf[2], 0.0];
        let mut f = [0.0; 3];
        let mut m = [0.0; 3];
        for i in 0..3 {
            f[i] = w.force_n[i] - wf[i];
            m[i] = w.moment_nm[i] - wm[i];
        }
        if self.taring {
            let fs = mat_t_vec(r, &f);
            let ms = mat_t_vec(r, &m);
            for i in 0..3 {
                self.acc_f[i] += fs[i];
                self.acc_m[i] += ms[i];
            }
            self.acc_n += 1;
            if self.acc_n >= self.tare_cycles {
                let n = self.acc_n as f64;
                self.bias_f = self.acc_f.map(|v| v / n);
                self.bias_m = self.acc_m.map(|v| v / n);
                self.taring = false;
                event = Some(SensingEvent::Tared);
            }
        }
        let bf = mat_vec(r, &self.bias_f);
        let bm = mat_vec(r, &self.bias_m);
        let mut out = *w;
        for i in 0..3 {
            out.force_n[i] = f[i] - bf[i];
            out.moment_nm[i] = m[i] - bm[i];
        }
        if let Some(lp) = &mut self.filter {
            for i in 0..3 {
                out.force_n[i] = lp[i].step(out.force_n[i]);
                out.moment_nm[i] = lp[3 + i].step(out.moment_nm[i]);
            }
        }
        (out, event)
    }
}

fn mat_vec(r: &[[f64; 3]; 3], v: &[f64; 3]) -> [f64; 3] {
    core::array::from_fn(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

fn mat_t_vec(r: &[[f64; 3]; 3], v: &[f64; 3]) -> [f64; 3] {
    core::array::from_fn(|i| r[0][i] * v[0] + r[1][i] * v[1] + r[2][i] * v[2])
}

/// Rotation about world x by `theta` (the planar arm's tool, turning in the y-z plane).
pub fn rot_x(theta: f64) -> [[f64; 3]; 3] {
    let (s, c) = theta.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

/// No rotation.
pub const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

#[cfg(test)]
mod tests {
    use super::*;

    fn wrench(f: [f64; 3]) -> WrenchSample {
        WrenchSample {
            force_n: f,
            ..WrenchSample::zero()
        }
    }

    #[test]
    fn tare_with_compensation_holds_across_orientations_and_without_it_does_not() {
        // A sensor-frame bias of (0, 1, -2) N and a 1 kg tool.
        let b = [0.0, 1.0, -2.0];
        let reading = |theta: f64| {
            let r = rot_x(theta);
            let rb = mat_vec(&r, &b);
            wrench([rb[0], rb[1], rb[2] + 9.81])
        };
        let cfg = ForceSensorConfig {
            tare_s: 0.01,
            tool_mass_kg: 1.0,
            ..Default::default()
        };
        let mut s = ForceSensing::new(&cfg, 1e-3, Discretization::Tustin, 6.0).unwrap();
        let mut plain = ForceSensing::new(
            &ForceSensorConfig {
                tool_mass_kg: 0.0,
                ..cfg.clone()
            },
            1e-3,
            Discretization::Tustin,
            6.0,
        )
        .unwrap();
        let r0 = rot_x(-1.0);
        let mut ev = None;
        for k in 0..10 {
            ev = s.process(&reading(-1.0), &r0, k, false).1;
            plain.process(&reading(-1.0), &r0, k, false);
        }
        assert_eq!(ev, Some(SensingEvent::Tared));
        assert!(!s.taring());
        for (est, truth) in s.bias_n().iter().zip(b) {
            assert!((est - truth).abs() < 1e-12);
        }
        // Turned by 1 rad: compensated and tared, the force is zero; tared only, it is not.
        let r1 = rot_x(0.0);
        let (f, _) = s.process(&reading(0.0), &r1, 20, false);
        assert!(f.force_n.iter().all(|v| v.abs() < 1e-12), "{:?}", f.force_n);
        let (f, _) = plain.process(&reading(0.0), &r1, 20, false);
        assert!(f.force_n[1].abs() > 1.0, "{:?}", f.force_n);
    }

    #[test]
    fn off_passes_the_wrench_through_and_requests_in_contact_are_skipped() {
        let mut s = ForceSensing::new(
            &ForceSensorConfig::default(),
            1e-3,
            Discretization::Tustin,
            6.0,
        )
        .unwrap();
        let w = wrench([0.1, -3.7, -100.25]);
        assert_eq!(s.process(&w, &rot_x(0.7), 0, false).0, w);
        let cfg = ForceSensorConfig {
            tare_s: 0.01,
            tare_at_s: vec![1.0],
            ..Default::default()
        };
        let mut s = ForceSensing::new(&cfg, 1e-3, Discretization::Tustin, 6.0).unwrap();
        for k in 0..10 {
            s.process(&w, &IDENTITY, k, false);
        }
        assert_eq!(
            s.process(&w, &IDENTITY, 1000, true).1,
            Some(SensingEvent::TareSkipped)
        );
        assert!(!s.taring());
    }

    #[test]
    fn lowpass_has_unit_dc_gain_and_attenuates_noise() {
        let cfg = ForceSensorConfig {
            lowpass_hz: 20.0,
            ..Default::default()
        };
        let mut s = ForceSensing::new(&cfg, 1e-3, Discretization::Tustin, 6.0).unwrap();
        let mut out = 0.0;
        for k in 0..2000 {
            // -100 N plus an alternating 10 N (500 Hz, the Nyquist frequency).
            let x = -100.0 + if k % 2 == 0 { 10.0 } else { -10.0 };
            out = s
                .process(&wrench([0.0, 0.0, x]), &IDENTITY, k, false)
                .0
                .force_n[2];
        }
        assert!((out + 100.0).abs() < 1e-3, "{out}");
    }

    #[test]
    fn bad_values_name_the_key() {
        let bad = |c: ForceSensorConfig| {
            ForceSensing::new(&c, 1e-3, Discretization::Tustin, 6.0)
                .unwrap_err()
                .key
        };
        assert_eq!(
            bad(ForceSensorConfig {
                lowpass_hz: 600.0,
                ..Default::default()
            }),
            "lowpass_hz"
        );
        assert_eq!(
            bad(ForceSensorConfig {
                lowpass_hz: 10.0,
                lowpass_order: Some(3),
                ..Default::default()
            }),
            "lowpass_order"
        );
        assert_eq!(
            bad(ForceSensorConfig {
                tare_at_s: vec![1.0],
                ..Default::default()
            }),
            "tare_at_s"
        );
        assert_eq!(
            bad(ForceSensorConfig {
                tare_s: 0.1,
                tare_at_s: vec![2.0, 1.0],
                ..Default::default()
            }),
            "tare_at_s[1]"
        );
    }
}
