//! The sampled-data contact loop as it runs: one task axis of the computed-torque law at the
//! loop's period, against the arm's effective mass at the contact and a stiff environment,
//! exact between samples.
//!
//! What runs (controller/src/law.rs, plant-sim/src/physics/sim.rs): at sample `k` the law
//! reads `x_k`, `xd_k` and the sensed force `f_s,k`, computes
//! `a_k = xdd_d + Kv xcd + Kp xc - (H_d * fc)_k` (the discretized `H` with its direct
//! feedthrough) and the torque `tau_k = v + M u_k + J^T f_s,k`; the plant holds `tau` over the
//! period while the contact force `f(t) = K_E z + C_E zd + M_E zdd` acts continuously. In task
//! space that is `xdd = a_k + Lambda^-1 (f_s,k - f(t))` with `Lambda^-1 = J M^-1 J^T`; along the
//! contact normal (`f` has no other component) the axis is the oscillator
//!
//! ```text
//! (m_eff + M_E) zdd + C_E zd + K_E z = m_eff r_k,     r_k = a_k + f_s,k / m_eff
//! m_eff = 1 / (J M^-1 J^T)_zz at the contact pose
//! ```
//!
//! driven by the held input `r_k`. Within one period this is a stiff oscillator, not a
//! double integrator: at the paper's values (`m_eff = 6.9 kg`, `K_E = 1e6`) the contact mode
//! turns by `sqrt(K_E / m_eff) T = 0.38 rad` per sample, and by `pi` at `K_E = 6.8e7`. So the
//! model here is the exact ZOH sampling of that oscillator (Van Loan's matrix exponential),
//! closed through the law's discrete `H`, with
//! - a torque delay of `d_tau` whole cycles (the plant applies `r_{k - d_tau}`): from the
//!   timing (a timer tick against a free-running plant) or the plant's study option;
//! - a sensor delay of `d_s` whole cycles (the law reads `f_{k - d_s}`; position and velocity
//!   are fresh);
//! - an optional low-pass in the force path ([`ForceFilter`]): a discrete filter the
//!   controller runs on the published force, or a continuous one ahead of sampling.
//!
//! The sensed force at instant `k` is the one the plant publishes: with `M_E != 0` it depends
//! on the acceleration under the input held over `[k-1, k]`, which adds one state.
//!
//! The limit `m_eff -> infinity` (pass `f64::INFINITY`) is the rigid-arm model of
//! [`ContactLoop::discrete_poles`]: the feedthrough `J^T f_s` then cancels the contact force
//! exactly and the axis is the double integrator `zdd = a`. That model is exact only when
//! `K_E T^2 / m_eff` is small; it predicted a bound of 4.9e6 N/m for the paper's `H`, where
//! the loop that runs is stable to 6.7e7 N/m (see the tests).
//!
//! Not modelled: changes of the pose within the transient (the linearization holds `J` and
//! `M` at the contact pose), a model mismatch between the controller's `M_hat` and the arm
//! (`m_eff` is the controller's), torque saturation and rate limits, and the unilateral
//! contact (a loop that loses stability here bounces off the surface in the plant).

use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::{DMatrix, DVector, RowDVector};
use serde::Serialize;

use crate::contact::{AnalysisError, ContactLoop, Environment, KE_SEARCH_MAX, StiffnessBound};
use crate::filter::{Discretization, SosFilter, StateSpace};
use crate::poly::{C64, balance, eigenvalues};

/// Most whole cycles of torque delay, and of sensor delay, the model accepts (twice the
/// plant's study option, whose ring holds 16, so timing plus plant delay always fits).
pub const MAX_DELAY_CYCLES: usize = 32;

/// Loop periods the model accepts \[s\]: 1 us to 1 s (the controller runs at 10 us to 0.1 s).
pub const PERIOD_RANGE_S: (f64, f64) = (1e-6, 1.0);

/// Effective masses the model accepts \[kg\] (or `f64::INFINITY` for the rigid-arm limit).
pub const M_EFF_RANGE_KG: (f64, f64) = (1e-3, 1e9);

/// Largest gain magnitude (`Kp` in 1/s^2, `Kv` in 1/s) the model accepts: beyond it the
/// sampled matrices overflow long before the loop means anything.
pub const MAX_GAIN: f64 = 1e12;

/// The stiffness search follows the contact mode up to this phase per sample,
/// `sqrt(K_E / m_eff) T` \[rad\] (32 turns per period, or [`KE_SEARCH_MAX`] if that is lower):
/// far beyond anything a plant integrates (it would need thousands of substeps).
pub const MAX_CONTACT_PHASE_RAD: f64 = 64.0 * std::f64::consts::PI;

/// Step of the stiffness scan in contact phase per sample \[rad\]. With a delay-free loop and
/// an undamped spring, thin unstable bands sit around `sqrt(K_E / m_eff) T = n pi`; the ones
/// at even `n` are about 0.12 rad wide at the paper's values, so this step finds them (the
/// thinner ones just below odd `n pi` get points of their own, see `scan_points`).
const PHASE_STEP_RAD: f64 = 0.05;

/// Steps per octave of the geometric part of the scan (about 4.4 % in `K_E`).
const STEPS_PER_OCTAVE: f64 = 16.0;

/// A low-pass in the force path, ahead of the law.
// The discrete variant holds a whole fixed-size `SosFilter`; the value is built once per
// analysis, so being `Copy` (like `SosFilter` itself) is worth more than its size.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum ForceFilter {
    /// The law reads the force as the plant publishes it.
    #[default]
    None,
    /// A discrete filter the controller runs at the loop rate on the published force (design
    /// it with [`SosFilter::design`] at the loop's period).
    Discrete {
        /// The filter.
        filter: SosFilter,
        /// `true`: only `H` sees the filtered force and the torque's `J^T f_s` uses the raw
        /// reading; `false`: the law uses the filtered force everywhere.
        compensator_only: bool,
    },
    /// A continuous first-order low-pass `wc / (s + wc)` ahead of sampling (sensor
    /// electronics, an anti-alias filter): the law only ever sees its output.
    FirstOrder {
        /// Cut-off `wc` \[rad/s\].
        cutoff_rad_s: f64,
    },
    /// A continuous second-order low-pass `wc^2 / (s^2 + 2 zeta wc s + wc^2)` ahead of
    /// sampling.
    SecondOrder {
        /// Natural frequency `wc` \[rad/s\].
        cutoff_rad_s: f64,
        /// Damping ratio `zeta` (0.707 for Butterworth).
        damping: f64,
    },
}

/// How the loop runs along one axis: everything of the sampled model besides the gains, `H`
/// and the environment (those are the [`ContactLoop`]'s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampledLoop {
    /// Control period `T` \[s\].
    pub period_s: f64,
    /// Discretization of `H`, as the controller does it.
    pub discretization: Discretization,
    /// Effective mass of the arm at the contact along this axis, `1 / (J M^-1 J^T)_ii` at the
    /// contact pose \[kg\]; `f64::INFINITY` gives the rigid-arm model.
    pub m_eff_kg: f64,
    /// Whole cycles between computing a torque and the plant applying it (0 for lockstep).
    pub torque_delay_cycles: usize,
    /// The part of a cycle, in `[0, 1)`, by which the torque is later still: over each period
    /// the plant holds the previous torque for this fraction of it and the new one after
    /// (a torque that takes effect when it arrives, within the period). 0: whole cycles only.
    pub torque_delay_fraction: f64,
    /// Whole cycles by which the force the law reads is older than the state.
    pub sensor_delay_cycles: usize,
    /// Low-pass in the force path.
    pub force_filter: ForceFilter,
}

impl SampledLoop {
    /// The delay-free loop (lockstep) at `period_s` with `H` discretized by `discretization`,
    /// against effective mass `m_eff_kg`, no force filter.
    pub fn new(period_s: f64, discretization: Discretization, m_eff_kg: f64) -> SampledLoop {
        SampledLoop {
            period_s,
            discretization,
            m_eff_kg,
            torque_delay_cycles: 0,
            torque_delay_fraction: 0.0,
            sensor_delay_cycles: 0,
            force_filter: ForceFilter::None,
        }
    }

    /// The same loop with a torque delay of `delay_cycles` cycles, whole or not (a fraction
    /// within 1e-9 of a whole number is taken as that number); the sensor delay is kept.
    pub fn with_torque_delay(self, delay_cycles: f64) -> Self {
        let (whole, fraction) = split_cycles(delay_cycles);
        SampledLoop {
            torque_delay_cycles: whole,
            torque_delay_fraction: fraction,
            ..self
        }
    }

    /// The whole torque delay in cycles (whole plus fraction).
    pub fn torque_delay(&self) -> f64 {
        self.torque_delay_cycles as f64 + self.torque_delay_fraction
    }

    /// The same loop with the given delays.
    pub fn with_delays(self, torque_delay_cycles: usize, sensor_delay_cycles: usize) -> Self {
        SampledLoop {
            torque_delay_cycles,
            sensor_delay_cycles,
            ..self
        }
    }

    /// Checks every number against the model's ranges; the message names the parameter.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let (lo, hi) = PERIOD_RANGE_S;
        if !(self.period_s.is_finite() && self.period_s >= lo && self.period_s <= hi) {
            return Err(AnalysisError::OutOfRange {
                name: "period_s",
                value: self.period_s,
                expected: "a period from 1e-6 s to 1 s (0.001 for 1 kHz)",
            });
        }
        let (lo, hi) = M_EFF_RANGE_KG;
        let m = self.m_eff_kg;
        if !(m == f64::INFINITY || (m.is_finite() && m >= lo && m <= hi)) {
            return Err(AnalysisError::OutOfRange {
                name: "m_eff_kg",
                value: m,
                expected: "an effective mass from 1e-3 kg to 1e9 kg (or infinity for the rigid-arm model)",
            });
        }
        let fr = self.torque_delay_fraction;
        if !(fr.is_finite() && (0.0..1.0).contains(&fr)) {
            return Err(AnalysisError::OutOfRange {
                name: "torque_delay_fraction",
                value: fr,
                expected: "a fraction of a cycle in [0, 1) (whole cycles go in torque_delay_cycles)",
            });
        }
        for (name, d) in [
            ("torque_delay_cycles", self.torque_delay_cycles),
            ("sensor_delay_cycles", self.sensor_delay_cycles),
        ] {
            if d > MAX_DELAY_CYCLES {
                return Err(AnalysisError::OutOfRange {
                    name,
                    value: d as f64,
                    expected: "at most 32 whole cycles",
                });
            }
        }
        match self.force_filter {
            ForceFilter::None => {}
            ForceFilter::Discrete { filter, .. } => {
                let p = filter.period_s();
                if !filter.is_zero() && (p - self.period_s).abs() > 1e-12 * self.period_s {
                    return Err(AnalysisError::OutOfRange {
                        name: "force_filter period_s",
                        value: p,
                        expected: "the loop's period: design the force filter at the control period",
                    });
                }
            }
            ForceFilter::FirstOrder { cutoff_rad_s } => check_cutoff(cutoff_rad_s)?,
            ForceFilter::SecondOrder {
                cutoff_rad_s,
                damping,
            } => {
                check_cutoff(cutoff_rad_s)?;
                if !(damping.is_finite() && (0.01..=100.0).contains(&damping)) {
                    return Err(AnalysisError::OutOfRange {
                        name: "force_filter damping",
                        value: damping,
                        expected: "a damping ratio from 0.01 to 100 (0.707 for Butterworth)",
                    });
                }
            }
        }
        Ok(())
    }
}

/// `delay_cycles` as whole cycles and a fraction in `[0, 1)`; a value within 1e-9 of a whole
/// number is that number, and a negative or non-finite one gives a fraction the model refuses
/// (so [`SampledLoop::validate`] names it).
pub fn split_cycles(delay_cycles: f64) -> (usize, f64) {
    if !(delay_cycles.is_finite() && delay_cycles >= 0.0) {
        return (
            0,
            if delay_cycles.is_nan() {
                f64::NAN
            } else {
                -1.0
            },
        );
    }
    let nearest = delay_cycles.round();
    if (delay_cycles - nearest).abs() < 1e-9 {
        return (nearest as usize, 0.0);
    }
    let whole = delay_cycles.floor();
    (whole as usize, delay_cycles - whole)
}

fn check_cutoff(w: f64) -> Result<(), AnalysisError> {
    if w.is_finite() && (1e-3..=1e9).contains(&w) {
        Ok(())
    } else {
        Err(AnalysisError::OutOfRange {
            name: "force_filter cutoff_rad_s",
            value: w,
            expected: "a cut-off from 1e-3 to 1e9 rad/s",
        })
    }
}

/// The sampled loop's verdict at one stiffness.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SampledVerdict {
    /// Closed-loop poles (z-plane).
    #[serde(with = "crate::poly::pairs")]
    pub poles: Vec<C64>,
    /// Largest `|z|`.
    pub spectral_radius: f64,
    /// Every pole strictly inside the unit circle (`|z| < 1 - 1e-10`).
    pub stable: bool,
}

/// The stiffest stable environment of the sampled loop, and how far the search looked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SampledBound {
    /// The bound (see [`StiffnessBound`]; `Unbounded` means stable up to `search_max_n_per_m`).
    pub bound: StiffnessBound,
    /// The stiffest environment the search looked at \[N/m\]: [`KE_SEARCH_MAX`], or lower where
    /// the contact mode would turn by more than [`MAX_CONTACT_PHASE_RAD`] per sample.
    pub search_max_n_per_m: f64,
}

impl SampledBound {
    /// `None` when unbounded, `Some(0)` when never stable, else the stiffness.
    pub fn as_option(&self) -> Option<f64> {
        self.bound.as_option()
    }
}

/// The sampled loop's answer to a step of the desired force (see
/// [`ContactLoop::sampled_step_response`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SampledStep {
    /// Sample instants \[s\], from 0 (the step).
    pub t_s: Vec<f64>,
    /// The force the plant publishes at each instant \[N\] (the linearized loop about the
    /// operating point: 0 before the step).
    pub f_n: Vec<f64>,
}

/// Where [`ContactLoop::first_stable_ke_sampled`] starts: a soft contact \[N/m\].
pub const SOFT_KE_N_PER_M: f64 = 1e3;

impl ContactLoop {
    /// The first bound: the stiffest environment up to which the sampled loop is stable all
    /// the way from soft contact ([`SOFT_KE_N_PER_M`], or this loop's `K_E` if softer), with
    /// this loop's `M_E` and `C_E`. A stiffer environment is unstable even where the loop is
    /// stable again in a window above an unstable band: an impact, which makes and breaks the
    /// one-sided contact, sweeps the loop through the band (so it is no operating point).
    pub fn first_stable_ke_sampled(
        &self,
        lp: &SampledLoop,
        stop: Option<&AtomicBool>,
    ) -> Result<SampledBound, AnalysisError> {
        let env = self.environment();
        let soft = Environment {
            ke_n_per_m: SOFT_KE_N_PER_M.min(env.ke_n_per_m),
            ..*env
        };
        ContactLoop::new(self.axis(), &soft)?.max_stable_ke_sampled(lp, stop)
    }

    /// Stable at this loop's `K_E` and below the first bound
    /// ([`ContactLoop::first_stable_ke_sampled`]).
    pub fn stable_below_first_bound(
        &self,
        lp: &SampledLoop,
        stop: Option<&AtomicBool>,
    ) -> Result<bool, AnalysisError> {
        let ke = self.environment().ke_n_per_m;
        Ok(match self.first_stable_ke_sampled(lp, stop)?.bound {
            StiffnessBound::Unbounded => self.sampled_verdict(lp)?.stable,
            StiffnessBound::Max(k) => ke <= k,
            StiffnessBound::NeverStable => false,
        })
    }

    /// The sampled loop as it runs (its delays included) after the desired force steps to
    /// `f_d_n` at sample 0: the force the plant publishes at each of `samples` instants.
    pub fn sampled_step_response(
        &self,
        lp: &SampledLoop,
        f_d_n: f64,
        samples: usize,
    ) -> Result<SampledStep, AnalysisError> {
        if !f_d_n.is_finite() || !(2..=1_000_000).contains(&samples) {
            return Err(AnalysisError::BadArgument(
                "the sampled step response needs a finite step and 2 to 1e6 samples",
            ));
        }
        let (m, y) = Model::new(self, lp)?.matrix_with(self.environment(), true)?;
        let n = m.nrows();
        let mut x = DVector::<f64>::zeros(n);
        x[n - 1] = f_d_n;
        let mut out = SampledStep {
            t_s: Vec::with_capacity(samples),
            f_n: Vec::with_capacity(samples),
        };
        for k in 0..samples {
            out.t_s.push(k as f64 * lp.period_s);
            out.f_n.push((&y * &x)[0]);
            x = &m * &x;
        }
        Ok(out)
    }

    /// State-transition matrix of the sampled loop (see the [module](self) for the model).
    pub fn sampled_matrix(&self, lp: &SampledLoop) -> Result<DMatrix<f64>, AnalysisError> {
        Model::new(self, lp)?.matrix(self.environment())
    }

    /// Closed-loop poles (z-plane) of the sampled loop.
    pub fn sampled_poles(&self, lp: &SampledLoop) -> Result<Vec<C64>, AnalysisError> {
        Model::new(self, lp)?.poles(self.environment())
    }

    /// Poles, largest `|z|` and stable or not.
    pub fn sampled_verdict(&self, lp: &SampledLoop) -> Result<SampledVerdict, AnalysisError> {
        verdict(Model::new(self, lp)?.poles(self.environment())?)
    }

    /// The stiffest environment (`M_E`, `C_E` held) for which the sampled loop is stable on the
    /// whole range from the given `K_E` (1 N/m when it is 0) up; if the given `K_E` is unstable,
    /// the top of the nearest stable range below it ([`StiffnessBound`]).
    ///
    /// Search: the stiffness rises through the union of a geometric grid (16 steps per
    /// octave) and a grid uniform in the contact mode's phase per sample (steps of 0.05 rad,
    /// plus points just below each `phase = n pi`), which resolves the thin bands of a
    /// delay-free loop; at the first unstable point the bound is bisected (in `log K_E`) to
    /// 1e-6 relative. A band narrower than both grids can be stepped over. At most some 5 000
    /// evaluations, each a small eigenvalue problem; `stop` (ctrl-c) is checked at each and
    /// ends the search with [`AnalysisError::Cancelled`].
    pub fn max_stable_ke_sampled(
        &self,
        lp: &SampledLoop,
        stop: Option<&AtomicBool>,
    ) -> Result<SampledBound, AnalysisError> {
        let model = Model::new(self, lp)?;
        let env = *self.environment();
        let search_max = if lp.m_eff_kg.is_finite() {
            let k_phase = lp.m_eff_kg * (MAX_CONTACT_PHASE_RAD / lp.period_s).powi(2);
            KE_SEARCH_MAX.min(k_phase)
        } else {
            KE_SEARCH_MAX
        };
        let stable = |ke: f64| -> Result<bool, AnalysisError> {
            if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
                return Err(AnalysisError::Cancelled);
            }
            let poles = model.poles(&Environment {
                ke_n_per_m: ke,
                ..env
            })?;
            Ok(crate::contact::all_in_unit_disc(&poles))
        };
        let start = if env.ke_n_per_m > 0.0 {
            env.ke_n_per_m
        } else {
            1.0
        };
        let bound = if stable(start)? {
            // Walk up through the candidates, in increasing order, to the first unstable one.
            let mut lo = start;
            let mut hi = None;
            for k in scan_points(start, search_max, lp) {
                if !stable(k)? {
                    hi = Some(k);
                    break;
                }
                lo = k;
            }
            match hi {
                None => StiffnessBound::Unbounded,
                Some(hi) => StiffnessBound::Max(bisect(lo, hi, &stable)?),
            }
        } else {
            // Walk down to the nearest stable stiffness, then find the top of its range.
            let mut hi = start;
            let step = 2f64.powf(1.0 / STEPS_PER_OCTAVE);
            loop {
                let k = hi / step;
                if k < start * 1e-9 {
                    break StiffnessBound::NeverStable;
                }
                if stable(k)? {
                    break StiffnessBound::Max(bisect(k, hi, &stable)?);
                }
                hi = k;
            }
        };
        Ok(SampledBound {
            bound,
            search_max_n_per_m: search_max,
        })
    }
}

/// The stiffnesses the upward search visits after `start`, ascending, ending with
/// `search_max`: a geometric grid, a grid uniform in the contact mode's phase per sample,
/// and two points just below each `phase = n pi` (where the thinnest unstable bands of a
/// delay-free loop sit: at the paper's values the one below `pi` spans 0.8 % of the phase).
fn scan_points(start: f64, search_max: f64, lp: &SampledLoop) -> Vec<f64> {
    let mut k = Vec::new();
    let step = 2f64.powf(1.0 / STEPS_PER_OCTAVE);
    let mut g = start * step;
    while g < search_max {
        k.push(g);
        g *= step;
    }
    if lp.m_eff_kg.is_finite() {
        let stiffness = |phase: f64| lp.m_eff_kg * (phase / lp.period_s).powi(2);
        let phase_max = (search_max / lp.m_eff_kg).sqrt() * lp.period_s;
        let mut p = ((start / lp.m_eff_kg).sqrt() * lp.period_s / PHASE_STEP_RAD).floor();
        while p * PHASE_STEP_RAD < phase_max {
            p += 1.0;
            k.push(stiffness(p * PHASE_STEP_RAD));
        }
        let mut n = 1.0;
        while n * std::f64::consts::PI < phase_max {
            for eps in [1e-3, 4e-3] {
                k.push(stiffness(n * std::f64::consts::PI * (1.0 - eps)));
            }
            n += 1.0;
        }
    }
    k.retain(|&x| x > start && x < search_max);
    if search_max > start {
        k.push(search_max);
    }
    k.sort_by(f64::total_cmp);
    k.dedup();
    k
}

/// Largest stable stiffness in `[lo, hi]` where `lo` is stable and `hi` is not: bisection in
/// `log K` to 1e-6 relative.
fn bisect(
    mut lo: f64,
    mut hi: f64,
    stable: &impl Fn(f64) -> Result<bool, AnalysisError>,
) -> Result<f64, AnalysisError> {
    while hi / lo > 1.0 + 1e-6 {
        let mid = (lo * hi).sqrt();
        if stable(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(lo)
}

fn verdict(poles: Vec<C64>) -> Result<SampledVerdict, AnalysisError> {
    let spectral_radius = poles.iter().map(|z| z.norm()).fold(0.0, f64::max);
    Ok(SampledVerdict {
        stable: crate::contact::all_in_unit_disc(&poles),
        spectral_radius,
        poles,
    })
}

/// Where each part of the state lives, and the parts that do not depend on the environment.
struct Model {
    kp: f64,
    kv: f64,
    period_s: f64,
    m_eff_kg: f64,
    h: StateSpace,
    /// Discrete force filter (0 states when none) and whether only `H` sees its output.
    f: StateSpace,
    compensator_only: bool,
    /// Continuous low-pass `l' = al l + bl f`, `y = c' l` (0 states when none).
    lp: Option<StateSpace>,
    ds: usize,
    dt: usize,
    /// The fraction of a period the previous torque is still held (0: whole cycles only).
    frac: f64,
}

impl Model {
    fn new(l: &ContactLoop, lp: &SampledLoop) -> Result<Model, AnalysisError> {
        lp.validate()?;
        let axis = l.axis();
        for (name, value) in [("Kp", axis.kp), ("Kv", axis.kv)] {
            if !(value.is_finite() && value.abs() <= MAX_GAIN) {
                return Err(AnalysisError::OutOfRange {
                    name,
                    value,
                    expected: "a gain of magnitude at most 1e12",
                });
            }
        }
        let h =
            SosFilter::design(&axis.num, &axis.den, lp.period_s, lp.discretization)?.state_space();
        let (f, compensator_only) = match lp.force_filter {
            ForceFilter::Discrete {
                filter,
                compensator_only,
            } => (filter.state_space(), compensator_only),
            _ => (StateSpace::gain(1.0), false),
        };
        let lp_ss = match lp.force_filter {
            ForceFilter::FirstOrder { cutoff_rad_s: w } => Some(StateSpace {
                a: DMatrix::from_element(1, 1, -w),
                b: DVector::from_element(1, w),
                c: DVector::from_element(1, 1.0),
                d: 0.0,
            }),
            ForceFilter::SecondOrder {
                cutoff_rad_s: w,
                damping: zeta,
            } => Some(StateSpace {
                a: DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -w * w, -2.0 * zeta * w]),
                b: DVector::from_vec(vec![0.0, w * w]),
                c: DVector::from_vec(vec![1.0, 0.0]),
                d: 0.0,
            }),
            _ => None,
        };
        Ok(Model {
            kp: axis.kp,
            kv: axis.kv,
            period_s: lp.period_s,
            m_eff_kg: lp.m_eff_kg,
            h,
            f,
            compensator_only,
            lp: lp_ss,
            ds: lp.sensor_delay_cycles,
            dt: lp.torque_delay_cycles,
            frac: lp.torque_delay_fraction,
        })
    }

    fn poles(&self, env: &Environment) -> Result<Vec<C64>, AnalysisError> {
        eigenvalues(self.matrix(env)?).ok_or(AnalysisError::BadArgument(
            "the eigenvalues of the sampled loop did not converge: check the gains, H, the \
             environment and the effective mass for extreme values",
        ))
    }

    /// Exact ZOH sampling of the arm's contact mode (and the continuous low-pass) over one
    /// period: `x(k+1) = Phi x(k) + Gamma r_k`, states `[z, zd, l...]`. Also returns the rows
    /// that give the contact force `f = Cf x + Df r` (used by the no-low-pass reading).
    fn plant(&self, env: &Environment) -> Result<(DMatrix<f64>, DVector<f64>), AnalysisError> {
        self.plant_over(env, self.period_s)
    }

    /// The plant over one period with the torque switching within it: `x(k+1) = Phi x(k) +
    /// Gamma_new r_new + Gamma_old r_old`, the old input held for `frac T`, the new one for
    /// the rest: `Gamma_new = Gamma((1 - frac) T)`, `Gamma_old = Phi((1 - frac) T)
    /// Gamma(frac T)` (exact: the state is continuous at the switch). `Gamma_old` is `None`
    /// without a fraction.
    #[allow(clippy::type_complexity)]
    fn plant_split(
        &self,
        env: &Environment,
    ) -> Result<(DMatrix<f64>, DVector<f64>, Option<DVector<f64>>), AnalysisError> {
        let (phi, gamma) = self.plant(env)?;
        if self.frac == 0.0 {
            return Ok((phi, gamma, None));
        }
        let t = self.period_s;
        let (phi_late, gamma_new) = self.plant_over(env, (1.0 - self.frac) * t)?;
        let (_, gamma_early) = self.plant_over(env, self.frac * t)?;
        let gamma_old = &phi_late * gamma_early;
        Ok((phi, gamma_new, Some(gamma_old)))
    }

    /// [`Model::plant`] over `t` seconds instead of one period.
    fn plant_over(
        &self,
        env: &Environment,
        t: f64,
    ) -> Result<(DMatrix<f64>, DVector<f64>), AnalysisError> {
        let (ratio, k_over, c_over) = self.mass_terms(env);
        let nl = self.lp.as_ref().map_or(0, |s| s.a.nrows());
        let nx = 2 + nl;
        // Continuous: zdd = ratio r - c_over zd - k_over z;
        // f = ratio (K_E z + C_E zd + M_E r); l' = Al l + Bl f.
        let mut aug = DMatrix::<f64>::zeros(nx + 1, nx + 1);
        aug[(0, 1)] = t;
        aug[(1, 0)] = -k_over * t;
        aug[(1, 1)] = -c_over * t;
        aug[(1, nx)] = ratio * t;
        if let Some(lp) = &self.lp {
            let cf = [ratio * env.ke_n_per_m, ratio * env.ce_ns_per_m];
            let df = ratio * env.me_kg;
            for i in 0..nl {
                for j in 0..nl {
                    aug[(2 + i, 2 + j)] = lp.a[(i, j)] * t;
                }
                aug[(2 + i, 0)] = lp.b[i] * cf[0] * t;
                aug[(2 + i, 1)] = lp.b[i] * cf[1] * t;
                aug[(2 + i, nx)] = lp.b[i] * df * t;
            }
        }
        if aug.iter().any(|v| !v.is_finite()) {
            return Err(AnalysisError::BadArgument(
                "the sampled contact model overflowed: the environment, the effective mass or \
                 the period is too extreme",
            ));
        }
        // Balance before the exponential: at high stiffness the oscillator's entries span
        // many decades (`K_E / m T` against `T`), and scaling and squaring an unbalanced
        // matrix loses digits; the diagonal similarity is undone exactly afterwards.
        let scale = balance(&mut aug);
        let mut e = aug.exp();
        for i in 0..=nx {
            for j in 0..=nx {
                e[(i, j)] *= scale[i] / scale[j];
            }
        }
        let phi = e.view((0, 0), (nx, nx)).into_owned();
        let gamma = e.view((0, nx), (nx, 1)).column(0).into_owned();
        if phi.iter().chain(gamma.iter()).any(|v| !v.is_finite()) {
            return Err(AnalysisError::BadArgument(
                "the sampled contact model overflowed: the environment, the effective mass or \
                 the period is too extreme",
            ));
        }
        Ok((phi, gamma))
    }

    /// `(m / (m + M_E), K_E / (m + M_E), C_E / (m + M_E))`; the rigid-arm limit for an
    /// infinite `m` (the arm ignores the contact force, which only enters through the sensor).
    fn mass_terms(&self, env: &Environment) -> (f64, f64, f64) {
        let m = self.m_eff_kg;
        if m.is_finite() {
            let mt = m + env.me_kg;
            (m / mt, env.ke_n_per_m / mt, env.ce_ns_per_m / mt)
        } else {
            (1.0, 0.0, 0.0)
        }
    }

    fn matrix(&self, env: &Environment) -> Result<DMatrix<f64>, AnalysisError> {
        Ok(self.matrix_with(env, false)?.0)
    }

    /// The loop's matrix and the row that reads the plant's sensed force at instant k; with
    /// `setpoint`, one more state holds a constant desired force `f_d` (`H` then sees
    /// `f_s - f_d`), for the step response.
    fn matrix_with(
        &self,
        env: &Environment,
        setpoint: bool,
    ) -> Result<(DMatrix<f64>, RowDVector<f64>), AnalysisError> {
        let (phi, gamma, gamma_old) = self.plant_split(env)?;
        let (ratio, _, _) = self.mass_terms(env);
        let nx = phi.nrows();
        let nl = nx - 2;
        let nh = self.h.a.nrows();
        let nf = self.f.a.nrows();
        let (ds, dt) = (self.ds, self.dt);
        // With a fraction, the queue of past inputs holds one more: r_{k - dt - 1}, still
        // held over the start of period k.
        let nq = dt + usize::from(gamma_old.is_some());
        // Without a continuous low-pass and with M_E != 0 the reading depends on the input
        // held over the last period.
        let has_rp = self.lp.is_none() && env.me_kg != 0.0;
        let (ix, ih, iff) = (0, nx, nx + nh);
        let (is, iq) = (iff + nf, iff + nf + ds);
        let ir = iq + nq;
        let ic = ir + usize::from(has_rp);
        let n = ic + usize::from(setpoint);
        let e = |i: usize| {
            let mut r = RowDVector::<f64>::zeros(n);
            r[i] = 1.0;
            r
        };
        // The plant's reading at instant k (homogeneous loop: f_d = 0, x_d = x0 = 0).
        let y_now = match &self.lp {
            Some(lp) => {
                let mut r = RowDVector::<f64>::zeros(n);
                for i in 0..nl {
                    r[ix + 2 + i] = lp.c[i];
                }
                r
            }
            None => {
                let mut r = RowDVector::<f64>::zeros(n);
                r[ix] = ratio * env.ke_n_per_m;
                r[ix + 1] = ratio * env.ce_ns_per_m;
                if has_rp {
                    r[ir] = ratio * env.me_kg;
                }
                r
            }
        };
        // What the plant publishes (d_s cycles old), and what the law makes of it.
        let published = if ds == 0 {
            y_now.clone()
        } else {
            e(is + ds - 1)
        };
        let mut filtered = &published * self.f.d;
        for j in 0..nf {
            filtered[iff + j] += self.f.c[j];
        }
        let mut f_h = filtered.clone();
        if setpoint {
            f_h[ic] -= 1.0;
        }
        let f_feed = if self.compensator_only {
            published.clone()
        } else {
            filtered
        };
        // a = -Kp z - Kv zd - (C_h w + D_h f);  r = a + f / m_eff (the held J^T f_s).
        let mut r = &f_h * (-self.h.d);
        for j in 0..nh {
            r[ih + j] -= self.h.c[j];
        }
        r[ix] -= self.kp;
        r[ix + 1] -= self.kv;
        if self.m_eff_kg.is_finite() {
            r += &f_feed * (1.0 / self.m_eff_kg);
        }
        let applied = if dt == 0 { r.clone() } else { e(iq + dt - 1) };
        let mut m = DMatrix::<f64>::zeros(n, n);
        for i in 0..nx {
            let mut row = &applied * gamma[i];
            if let Some(g) = &gamma_old {
                row[iq + dt] += g[i];
            }
            for j in 0..nx {
                row[ix + j] += phi[(i, j)];
            }
            m.set_row(ix + i, &row);
        }
        for i in 0..nh {
            let mut row = &f_h * self.h.b[i];
            for j in 0..nh {
                row[ih + j] += self.h.a[(i, j)];
            }
            m.set_row(ih + i, &row);
        }
        for i in 0..nf {
            let mut row = &published * self.f.b[i];
            for j in 0..nf {
                row[iff + j] += self.f.a[(i, j)];
            }
            m.set_row(iff + i, &row);
        }
        if ds > 0 {
            m.set_row(is, &y_now);
            for i in 1..ds {
                m.set_row(is + i, &e(is + i - 1));
            }
        }
        if nq > 0 {
            m.set_row(iq, &r);
            for i in 1..nq {
                m.set_row(iq + i, &e(iq + i - 1));
            }
        }
        if has_rp {
            m.set_row(ir, &applied);
        }
        if setpoint {
            m[(ic, ic)] = 1.0;
        }
        Ok((m, y_now))
    }
}

#[cfg(test)]
mod tests;
