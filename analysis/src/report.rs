//! The per-axis report behind `tdyn analyze --json`.

use crate::contact::{AnalysisError, AxisSpec, ContactLoop, Environment, Tracking};
use crate::filter::Discretization;
use crate::poly::pairs::to_pairs;
use crate::tf::TransferFunction;
use serde::Serialize;
use std::collections::BTreeMap;

/// DC value and peak gain of one sensitivity function. `None` (JSON `null`) means unbounded
/// (for `peak_rad_s`: the peak is approached only as `w -> infinity`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SensitivitySummary {
    /// `S(0)`.
    pub dc: Option<f64>,
    /// `max_w |S(jw)|` (the H-infinity norm for a stable loop).
    pub hinf: Option<f64>,
    /// Frequency of that peak (rad/s).
    pub peak_rad_s: Option<f64>,
}

impl SensitivitySummary {
    fn of(tf: &TransferFunction) -> Result<SensitivitySummary, AnalysisError> {
        let p = tf.peak_gain()?;
        Ok(SensitivitySummary {
            dc: tf.dc(),
            hinf: p.value,
            peak_rad_s: p.peak_rad_s,
        })
    }
}

/// The four sensitivities of Eq. 9, keyed as in the JSON (`S_xx`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SensitivityReport {
    /// Position error per position disturbance.
    #[serde(rename = "S_xx")]
    pub s_xx: SensitivitySummary,
    /// Position error per force disturbance.
    #[serde(rename = "S_xf")]
    pub s_xf: SensitivitySummary,
    /// Force error per position disturbance.
    #[serde(rename = "S_fx")]
    pub s_fx: SensitivitySummary,
    /// Force error per force disturbance.
    #[serde(rename = "S_ff")]
    pub s_ff: SensitivitySummary,
}

/// Everything `tdyn analyze` reports for one axis. The first ten fields are the JSON shape
/// of issue 3; the rest are extra keys.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AxisReport {
    /// Roots of `G D + E N` (rad/s) as `[re, im]`.
    pub continuous_roots: Vec<[f64; 2]>,
    /// Roots of `G` (rad/s) as `[re, im]`.
    pub free_roots: Vec<[f64; 2]>,
    /// Poles of the sampled loop (z-plane) as `[re, im]`.
    pub discrete_poles: Vec<[f64; 2]>,
    /// Contact loop stable in continuous time.
    pub stable_continuous: bool,
    /// Sampled loop stable (all poles inside the unit circle).
    pub stable_discrete: bool,
    /// Tracking mode (Theorem 3.1 / Fact 3.1).
    pub tracking: Tracking,
    /// Sensitivity summaries.
    pub sensitivity: SensitivityReport,
    /// Largest stable `K_E` (N/m) of the continuous loop; `null` when unbounded (up to
    /// 1e12), 0 when no stiffness at or below the given one is stable.
    pub max_stable_ke_continuous: Option<f64>,
    /// Same for the sampled loop.
    pub max_stable_ke_discrete: Option<f64>,
    /// Free motion (`G` alone) stable.
    pub stable_free: bool,
    /// `G D + E N`, highest power first.
    pub characteristic: Vec<f64>,
    /// Largest `|z|` of the sampled loop.
    pub discrete_spectral_radius: f64,
    /// Sample period used (s).
    pub period_s: f64,
    /// Discretization used.
    pub discretization: Discretization,
    /// Whole samples of delay modelled beyond the one inherent in sample-and-hold.
    pub extra_delay_samples: usize,
}

/// Analyse one axis against one environment at the loop's period and discretization, with the
/// one sample of delay of the lockstep loop (see
/// [`ContactLoop::discrete_poles`](crate::contact::ContactLoop::discrete_poles)).
pub fn analyze_axis(
    axis: &AxisSpec,
    env: &Environment,
    period_s: f64,
    method: Discretization,
) -> Result<AxisReport, AnalysisError> {
    analyze_axis_with_delay(axis, env, period_s, method, 0)
}

/// [`analyze_axis`] with `extra_delay_samples` more samples between computing a command and
/// applying it.
pub fn analyze_axis_with_delay(
    axis: &AxisSpec,
    env: &Environment,
    period_s: f64,
    method: Discretization,
    extra_delay_samples: usize,
) -> Result<AxisReport, AnalysisError> {
    let l = ContactLoop::new(axis, env)?;
    let roots = l.continuous_roots()?;
    let free = l.free_roots()?;
    let poles = l.discrete_poles(period_s, method, extra_delay_samples)?;
    let s = l.sensitivities();
    Ok(AxisReport {
        continuous_roots: to_pairs(&roots),
        free_roots: to_pairs(&free),
        discrete_poles: to_pairs(&poles),
        stable_continuous: crate::contact::all_in_lhp(&roots),
        stable_discrete: crate::contact::all_in_unit_disc(&poles),
        tracking: l.tracking(),
        sensitivity: SensitivityReport {
            s_xx: SensitivitySummary::of(&s.s_xx)?,
            s_xf: SensitivitySummary::of(&s.s_xf)?,
            s_fx: SensitivitySummary::of(&s.s_fx)?,
            s_ff: SensitivitySummary::of(&s.s_ff)?,
        },
        max_stable_ke_continuous: l.max_stable_ke_continuous()?.as_option(),
        max_stable_ke_discrete: l
            .max_stable_ke_discrete(period_s, method, extra_delay_samples)?
            .as_option(),
        stable_free: crate::contact::all_in_lhp(&free),
        characteristic: l.characteristic().highest_first(),
        discrete_spectral_radius: poles.iter().map(|z| z.norm()).fold(0.0, f64::max),
        period_s,
        discretization: method,
        extra_delay_samples,
    })
}

/// The whole `tdyn analyze --json` object: `{"axes": {"z": {...}, ...}}`, axes by name.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct Report {
    /// Per-axis reports, by axis name.
    pub axes: BTreeMap<String, AxisReport>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_axis_report_has_issue_shape() {
        let axis = AxisSpec::new(400.0, 40.0, &[0.064, 2.56, 25.6], &[1.0, 160.0, 0.0]);
        let r = analyze_axis(
            &axis,
            &Environment::spring(1e6),
            1e-3,
            Discretization::Tustin,
        )
        .unwrap();
        assert!(r.stable_continuous && r.stable_discrete && r.stable_free);
        assert_eq!(r.tracking, Tracking::Force);
        assert_eq!(r.continuous_roots.len(), 4);
        assert_eq!(r.sensitivity.s_fx.dc, Some(0.0));
        assert_eq!(r.sensitivity.s_ff.dc, Some(0.0));
        assert_eq!(r.max_stable_ke_continuous, None);
        assert!(r.max_stable_ke_discrete.unwrap() > 1e6);
        // S_xx = 64000 / (s^2 + 160 s + 64000) after (s + 20)^2 cancels: zeta^2 = 0.1, so the
        // peak is 1 / (2 zeta sqrt(1 - zeta^2)) = 5/3 at w_n sqrt(1 - 2 zeta^2) = sqrt(51200).
        let sxx = r.sensitivity.s_xx;
        assert!((sxx.hinf.unwrap() - 5.0 / 3.0).abs() < 1e-9, "{sxx:?}");
        assert!(
            (sxx.peak_rad_s.unwrap() - 51200f64.sqrt()).abs() < 1e-3,
            "{sxx:?}"
        );
        let mut report = Report::default();
        report.axes.insert("z".into(), r.clone());
        let v = serde_json::to_value(&report).unwrap();
        let z = &v["axes"]["z"];
        for key in [
            "continuous_roots",
            "free_roots",
            "discrete_poles",
            "stable_continuous",
            "stable_discrete",
            "tracking",
            "sensitivity",
            "max_stable_ke_continuous",
            "max_stable_ke_discrete",
        ] {
            assert!(z.get(key).is_some(), "missing {key}");
        }
        assert_eq!(z["tracking"], "force");
        assert!(z["max_stable_ke_continuous"].is_null());
        assert_eq!(z["continuous_roots"][0].as_array().unwrap().len(), 2);
        for s in ["S_xx", "S_xf", "S_fx", "S_ff"] {
            for k in ["dc", "hinf", "peak_rad_s"] {
                assert!(z["sensitivity"][s].get(k).is_some(), "{s}.{k}");
            }
        }
    }

    #[test]
    fn position_axis_and_mass_report() {
        let r = analyze_axis(
            &AxisSpec::position_only(400.0, 40.0),
            &Environment::spring(1e6),
            1e-3,
            Discretization::Zoh,
        )
        .unwrap();
        assert_eq!(r.tracking, Tracking::Position);
        assert_eq!(r.continuous_roots.len(), 2);
        assert_eq!(r.sensitivity.s_xx.hinf, Some(0.0));
        assert_eq!(r.max_stable_ke_discrete, None);
        // With environment mass, S_fx = -E G D / Q is improper: unbounded at high frequency.
        let axis = AxisSpec::new(400.0, 40.0, &[0.064, 2.56, 25.6], &[1.0, 160.0, 0.0]);
        let env = Environment {
            me_kg: 1.0,
            ce_ns_per_m: 10.0,
            ke_n_per_m: 1e6,
        };
        let r = analyze_axis(&axis, &env, 1e-3, Discretization::Tustin).unwrap();
        assert_eq!(r.sensitivity.s_fx.hinf, None);
        assert_eq!(r.sensitivity.s_fx.peak_rad_s, None);
        assert_eq!(r.discrete_poles.len(), 5);
        let v = serde_json::to_value(&r).unwrap();
        assert!(v["sensitivity"]["S_fx"]["hinf"].is_null());
    }

    #[test]
    fn analyze_refuses_bad_period() {
        let e = analyze_axis(
            &AxisSpec::position_only(400.0, 40.0),
            &Environment::spring(1e6),
            -1.0,
            Discretization::Tustin,
        )
        .unwrap_err();
        assert!(e.to_string().contains("> 0 s"), "{e}");
    }
}
