//! The per-axis report behind `tdyn analyze --json`.

use crate::contact::{AnalysisError, AxisSpec, ContactLoop, Environment, KE_SEARCH_MAX, Tracking};
use crate::filter::Discretization;
use crate::poly::pairs::to_pairs;
use crate::sampled::SampledLoop;
use crate::tf::TransferFunction;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;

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

/// Which sampled model the `discrete_*` fields of an [`AxisReport`] come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SampledModel {
    /// The loop that runs ([`crate::sampled`]): the arm's contact mode on `m_eff`.
    ContactMode,
    /// The rigid-arm limit `m_eff -> infinity` ([`ContactLoop::discrete_poles`]).
    RigidArm,
}

/// The stiffest stable environment with more torque delay than the verdict assumes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DelayBound {
    /// Cycles of torque delay added to the assumed ones.
    pub extra_torque_delay_cycles: usize,
    /// The torque delay this bound is for (assumed plus extra).
    pub torque_delay_cycles: usize,
    /// The sensor delay (as assumed).
    pub sensor_delay_cycles: usize,
    /// Largest stable `K_E` (N/m); `null` when unbounded up to the report's
    /// `ke_search_max_n_per_m`, 0 when no stiffness at or below the given one is stable.
    pub max_stable_ke: Option<f64>,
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
    /// Whole samples of delay modelled beyond the one inherent in sample-and-hold (the
    /// torque delay, as `torque_delay_cycles`).
    pub extra_delay_samples: usize,
    /// Which sampled model the `discrete_*` fields come from.
    pub sampled_model: SampledModel,
    /// Effective mass of the arm at the contact along this axis (kg); `null` for the
    /// rigid-arm model.
    pub m_eff_kg: Option<f64>,
    /// Whole cycles of torque delay the verdict assumes.
    pub torque_delay_cycles: usize,
    /// And the fraction of a cycle on top of them, `[0, 1)`.
    pub torque_delay_fraction: f64,
    /// The environment is stiffer than the first bound (`max_stable_ke_discrete`), so the
    /// verdict is unstable even if the poles at this stiffness are inside the unit circle (a
    /// window above an unstable band).
    pub beyond_first_bound: bool,
    /// Whole cycles of sensor delay the verdict assumes.
    pub sensor_delay_cycles: usize,
    /// The stiffest environment the sampled search looked at (N/m): a `null` bound means
    /// stable up to here.
    pub ke_search_max_n_per_m: f64,
    /// The sampled bound with 0, 1, 2, ... more cycles of torque delay than assumed.
    pub max_stable_ke_by_extra_delay: Vec<DelayBound>,
    /// Whether the environment pushes along this axis in the sampled model. `false` for a
    /// tangential axis on a frictionless surface: its sampled loop is the free one, which no
    /// stiffness changes (bounds `null`); the continuous fields still use the paper's
    /// diagonal `E`.
    pub environment_along_axis: bool,
}

/// Analyse one axis against one environment at the loop's period and discretization in the
/// **rigid-arm** sampled model (see
/// [`ContactLoop::discrete_poles`](crate::contact::ContactLoop::discrete_poles)); the loop
/// that runs is [`analyze_axis_sampled`]'s.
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
    let poles = l.discrete_poles(period_s, method, extra_delay_samples)?;
    let bound = l
        .max_stable_ke_discrete(period_s, method, extra_delay_samples)?
        .as_option();
    let mut r = continuous_part(&l, poles, bound, period_s, method)?;
    r.extra_delay_samples = extra_delay_samples;
    r.torque_delay_cycles = extra_delay_samples;
    r.max_stable_ke_by_extra_delay = vec![DelayBound {
        extra_torque_delay_cycles: 0,
        torque_delay_cycles: extra_delay_samples,
        sensor_delay_cycles: 0,
        max_stable_ke: bound,
    }];
    Ok(r)
}

/// Analyse one axis with the sampled model of the loop that runs ([`crate::sampled`]):
/// the verdict and bound at `lp`'s delays, and the bound again with each of
/// `extra_torque_delays` more cycles of torque delay (e.g. `[0, 1, 2]`). `stop` (ctrl-c)
/// ends the stiffness searches with [`AnalysisError::Cancelled`].
pub fn analyze_axis_sampled(
    axis: &AxisSpec,
    env: &Environment,
    lp: &SampledLoop,
    extra_torque_delays: &[usize],
    stop: Option<&AtomicBool>,
) -> Result<AxisReport, AnalysisError> {
    let l = ContactLoop::new(axis, env)?;
    let v = l.sampled_verdict(lp)?;
    // The first bound (stable from soft contact up): a window of stability above an
    // unstable band is no operating point, so the verdict is unstable there too.
    let b = l.first_stable_ke_sampled(lp, stop)?;
    let mut table = Vec::with_capacity(extra_torque_delays.len());
    for &extra in extra_torque_delays {
        let d = lp.torque_delay_cycles + extra;
        let bound = if extra == 0 {
            b
        } else {
            l.first_stable_ke_sampled(&lp.with_delays(d, lp.sensor_delay_cycles), stop)?
        };
        table.push(DelayBound {
            extra_torque_delay_cycles: extra,
            torque_delay_cycles: d,
            sensor_delay_cycles: lp.sensor_delay_cycles,
            max_stable_ke: bound.as_option(),
        });
    }
    let mut r = continuous_part(&l, v.poles, b.as_option(), lp.period_s, lp.discretization)?;
    r.sampled_model = SampledModel::ContactMode;
    r.m_eff_kg = lp.m_eff_kg.is_finite().then_some(lp.m_eff_kg);
    r.extra_delay_samples = lp.torque_delay_cycles;
    r.torque_delay_cycles = lp.torque_delay_cycles;
    r.torque_delay_fraction = lp.torque_delay_fraction;
    r.sensor_delay_cycles = lp.sensor_delay_cycles;
    r.ke_search_max_n_per_m = b.search_max_n_per_m;
    r.beyond_first_bound = match b.bound {
        crate::contact::StiffnessBound::Max(k) => env.ke_n_per_m > k,
        crate::contact::StiffnessBound::NeverStable => true,
        crate::contact::StiffnessBound::Unbounded => false,
    };
    r.stable_discrete &= !r.beyond_first_bound;
    r.max_stable_ke_by_extra_delay = table;
    Ok(r)
}

/// [`analyze_axis_sampled`] for an axis the environment does not push along (a tangential
/// axis on a frictionless surface, `f_y = 0` in the plant): the continuous analysis against
/// `env` as the paper writes it (diagonal `E`), the sampled loop in free motion (no contact
/// force, none sensed), whose stability no stiffness changes, so every bound is `null`.
pub fn analyze_axis_sampled_free(
    axis: &AxisSpec,
    env: &Environment,
    lp: &SampledLoop,
    extra_torque_delays: &[usize],
) -> Result<AxisReport, AnalysisError> {
    let l = ContactLoop::new(axis, env)?;
    let free = ContactLoop::new(axis, &Environment::default())?;
    let v = free.sampled_verdict(lp)?;
    let mut r = continuous_part(&l, v.poles, None, lp.period_s, lp.discretization)?;
    r.sampled_model = SampledModel::ContactMode;
    r.m_eff_kg = lp.m_eff_kg.is_finite().then_some(lp.m_eff_kg);
    r.extra_delay_samples = lp.torque_delay_cycles;
    r.torque_delay_cycles = lp.torque_delay_cycles;
    r.sensor_delay_cycles = lp.sensor_delay_cycles;
    r.max_stable_ke_by_extra_delay = extra_torque_delays
        .iter()
        .map(|&extra| DelayBound {
            extra_torque_delay_cycles: extra,
            torque_delay_cycles: lp.torque_delay_cycles + extra,
            sensor_delay_cycles: lp.sensor_delay_cycles,
            max_stable_ke: None,
        })
        .collect();
    r.torque_delay_fraction = lp.torque_delay_fraction;
    r.environment_along_axis = false;
    Ok(r)
}

/// The report with the continuous analysis filled in and the given sampled poles and bound
/// (rigid-arm defaults for the sampled-model fields).
fn continuous_part(
    l: &ContactLoop,
    poles: Vec<crate::poly::C64>,
    max_stable_ke_discrete: Option<f64>,
    period_s: f64,
    method: Discretization,
) -> Result<AxisReport, AnalysisError> {
    let roots = l.continuous_roots()?;
    let free = l.free_roots()?;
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
        max_stable_ke_discrete,
        stable_free: crate::contact::all_in_lhp(&free),
        characteristic: l.characteristic().highest_first(),
        discrete_spectral_radius: poles.iter().map(|z| z.norm()).fold(0.0, f64::max),
        period_s,
        discretization: method,
        extra_delay_samples: 0,
        sampled_model: SampledModel::RigidArm,
        m_eff_kg: None,
        torque_delay_cycles: 0,
        torque_delay_fraction: 0.0,
        beyond_first_bound: false,
        sensor_delay_cycles: 0,
        ke_search_max_n_per_m: KE_SEARCH_MAX,
        max_stable_ke_by_extra_delay: Vec::new(),
        environment_along_axis: true,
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
    fn sampled_report_gives_the_verdict_at_the_assumed_delay_and_the_delay_table() {
        let axis = AxisSpec::new(400.0, 40.0, &[0.064, 2.56, 25.6], &[1.0, 160.0, 0.0]);
        let env = Environment::spring(1e6);
        let lp = SampledLoop::new(1e-3, Discretization::Tustin, 6.9).with_delays(1, 0);
        let r = analyze_axis_sampled(&axis, &env, &lp, &[0, 1, 2], None).unwrap();
        assert_eq!(r.sampled_model, SampledModel::ContactMode);
        assert_eq!(r.m_eff_kg, Some(6.9));
        assert_eq!((r.torque_delay_cycles, r.extra_delay_samples), (1, 1));
        assert!(r.stable_discrete && r.stable_continuous);
        let delays: Vec<usize> = r
            .max_stable_ke_by_extra_delay
            .iter()
            .map(|b| b.torque_delay_cycles)
            .collect();
        assert_eq!(delays, [1, 2, 3]);
        let k: Vec<f64> = r
            .max_stable_ke_by_extra_delay
            .iter()
            .map(|b| b.max_stable_ke.unwrap())
            .collect();
        assert_eq!(Some(k[0]), r.max_stable_ke_discrete);
        assert!(k[0] > k[1] && k[1] > k[2] && k[2] > 1e6, "{k:?}");
        // The poles are the sampled model's: 2 (contact mode) + 2 (H) + 1 (delay).
        assert_eq!(r.discrete_poles.len(), 5);
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["sampled_model"], "contact_mode");
        assert_eq!(
            v["max_stable_ke_by_extra_delay"][2]["torque_delay_cycles"],
            3
        );
        // Unstable: the stiffness above the one-delay bound.
        let stiff = Environment::spring(k[0] * 1.25);
        let r = analyze_axis_sampled(&axis, &stiff, &lp, &[0], None).unwrap();
        assert!(!r.stable_discrete && r.discrete_spectral_radius > 1.0);
        assert!(r.max_stable_ke_discrete.unwrap() < stiff.ke_n_per_m);
    }

    #[test]
    fn tangential_axis_samples_free_motion_whatever_the_stiffness() {
        let lp = SampledLoop::new(1e-3, Discretization::Tustin, 4.4).with_delays(3, 0);
        let axis = AxisSpec::position_only(400.0, 40.0);
        let soft =
            analyze_axis_sampled_free(&axis, &Environment::spring(1e3), &lp, &[0, 1]).unwrap();
        let stiff =
            analyze_axis_sampled_free(&axis, &Environment::spring(1e9), &lp, &[0, 1]).unwrap();
        assert!(!soft.environment_along_axis);
        assert_eq!(soft.discrete_poles, stiff.discrete_poles);
        assert!(stiff.stable_discrete);
        assert!(
            stiff
                .max_stable_ke_by_extra_delay
                .iter()
                .all(|b| b.max_stable_ke.is_none())
        );
        // The same axis with the stiff environment along it would not be stable.
        let along =
            analyze_axis_sampled(&axis, &Environment::spring(1e9), &lp, &[0], None).unwrap();
        assert!(along.environment_along_axis && !along.stable_discrete);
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
