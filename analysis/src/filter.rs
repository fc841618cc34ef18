//! Discretization of a compensator `H(s) = N(s)/D(s)` and its realization as a cascade of
//! second-order sections (SOS), ready to run in the 1 kHz loop.
//!
//! Why sections and not one high-order difference equation: at 1 kHz the poles of a force
//! compensator sit close to `z = 1` (a 1 rad/s pole is `z = 0.999`). A single direct-form
//! denominator then has coefficients of size ~binomial(k, k/2) whose sum nearly cancels, so
//! rounding them loses about six digits for a sixth-order filter (see the test
//! `sixth_order_sos_keeps_digits_direct_form_loses`). Sections of order two keep each pole
//! pair's coefficients apart.
//!
//! How (start-up only, may allocate):
//! 1. poles and zeros of the continuous `H` from companion-matrix eigenvalues
//!    ([`Poly::roots`]);
//! 2. map them to the z-plane:
//!    - **Tustin**: `z = (1 + sT/2) / (1 - sT/2)` for each pole and zero, plus `k - m` zeros at
//!      `z = -1` (the image of `s = infinity`);
//!    - **ZOH**, exact: `H` is realized in continuous state space as a cascade of well-scaled
//!      first/second-order blocks, `[Phi Gamma; 0 1] = exp([A B; 0 0] T)` (nalgebra's Pade
//!      matrix exponential) gives the exact sampled system, the discrete poles are
//!      `exp(p T)` and the discrete zeros are the eigenvalues of the zero-dynamics matrix
//!      (`Phi - Gamma C / D` when `D != 0`, else `Phi - Gamma C Phi / (C Gamma)` minus its one
//!      structural eigenvalue at 0; ZOH of a strictly proper `H` has discrete relative degree
//!      1 unless the step response of `H` happens to vanish exactly at `t = T`);
//! 3. pair complex conjugates, pair the remaining real poles, give each pole pair its
//!    nearest zeros (complex zero pairs first), most resonant section first;
//! 4. set the gain so that the realized filter equals the exact discrete transfer function at
//!    one point: `z = 1` when `H(0)` is finite and non-zero (both methods preserve DC exactly),
//!    else at a point on the unit circle chosen far from every pole and zero (Tustin:
//!    `H_d(e^{jθ}) = H(j (2/T) tan(θ/2))` exactly; ZOH: the sampled state space evaluated there).
//!
//! Each section runs as direct form II transposed, the form with the best round-off
//! behaviour of the two-state forms in floating point, and the one the brief asks for.

use crate::poly::{C64, Poly, PolyError, RootFactor, eigenvalues, pair_conjugates};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Largest order `k` (denominator degree) of `H(s)` that [`SosFilter::design`] accepts.
pub const MAX_FILTER_ORDER: usize = 12;

/// Number of second-order sections a filter of [`MAX_FILTER_ORDER`] needs.
pub const MAX_SECTIONS: usize = MAX_FILTER_ORDER.div_ceil(2);

/// How `H(s)` is turned into a difference equation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Discretization {
    /// Bilinear transform `s = (2/T)(z-1)/(z+1)`: preserves stability and DC gain, warps
    /// frequency (exact at `w_d = (2/T) atan(w T / 2)`). The default.
    #[default]
    Tustin,
    /// Zero-order hold, exact: the filter's step response equals the continuous one at every
    /// sample instant (right for an input that really is held between samples).
    Zoh,
}

/// Why `H(s)` could not be turned into a filter. Each message says what to change.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FilterError {
    /// `den` has no coefficients.
    #[error(
        "H(s) denominator is empty: give D(s) highest power first, e.g. den = [1, 160, 0] for s^2 + 160 s"
    )]
    EmptyDenominator,
    /// Every denominator coefficient is zero.
    #[error(
        "H(s) denominator is all zeros (its leading coefficient is 0 after dropping leading zeros): \
         D(s) needs a non-zero coefficient, e.g. den = [1, 160, 0]"
    )]
    ZeroDenominator,
    /// A coefficient is NaN or infinite.
    #[error(
        "H(s) {part} coefficient {index} (counting from the highest power, from 0) is {value}: \
         every coefficient must be a finite number"
    )]
    NonFinite {
        /// `"numerator"` or `"denominator"`.
        part: &'static str,
        /// Position in the list as given.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// More zeros than poles: `H` would differentiate the force error.
    #[error(
        "H must be proper: numerator degree m={m} exceeds denominator degree k={k}; \
         drop numerator terms or add denominator poles so that m <= k"
    )]
    Improper {
        /// Numerator degree.
        m: usize,
        /// Denominator degree.
        k: usize,
    },
    /// The denominator degree exceeds [`MAX_FILTER_ORDER`].
    #[error(
        "H has order k={k} but at most {max} is supported: reduce the order \
         (cancel common factors of N and D, or drop poles far above the loop bandwidth)"
    )]
    OrderTooHigh {
        /// Denominator degree after dropping leading zeros.
        k: usize,
        /// [`MAX_FILTER_ORDER`].
        max: usize,
    },
    /// The sample period is not a positive finite number.
    #[error("sample period must be a finite number > 0 s, got {period_s}")]
    BadPeriod {
        /// The period given.
        period_s: f64,
    },
    /// Root finding on `N` or `D` failed.
    #[error("could not find the roots of the {part} of H(s): {source}")]
    Roots {
        /// `"numerator"` or `"denominator"`.
        part: &'static str,
        /// What went wrong.
        source: PolyError,
    },
    /// A pole or zero at `s = 2/T` has no finite Tustin image.
    #[error(
        "a {what} of H(s) at s = {s_rad_s} rad/s sits at s = 2/T, which Tustin maps to z = infinity: \
         use method = \"zoh\", change the period, or move that {what}"
    )]
    TustinSingular {
        /// `"pole"` or `"zero"`.
        what: &'static str,
        /// Where it is.
        s_rad_s: f64,
    },
    /// The exact ZOH computation met a degenerate case.
    #[error(
        "ZOH discretization failed: {reason}; use method = \"tustin\" or a slightly different period"
    )]
    ZohFailed {
        /// What degenerated.
        reason: &'static str,
    },
    /// Poles and zeros could not be grouped into sections (a bug: it cannot happen for a
    /// proper `H` with conjugate-paired roots).
    #[error(
        "internal error: could not group the poles and zeros of H into second-order sections; \
         please report it with the num/den you gave"
    )]
    Pairing,
    /// The discrete coefficients came out non-finite (e.g. overflow for extreme coefficients).
    #[error(
        "the discretized filter has non-finite coefficients: rescale H(s) (its coefficients span too many \
         decades for f64) or reduce its order"
    )]
    NonFiniteResult,
}

/// One second-order section `(b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`.
/// A first-order section has `b2 = a2 = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SosSection {
    /// Numerator `[b0, b1, b2]`.
    pub b: [f64; 3],
    /// Denominator `[a1, a2]` (`a0 = 1`).
    pub a: [f64; 2],
}

impl SosSection {
    /// The pass-through section (used to pad unused slots so `step` runs in constant time).
    pub const IDENTITY: SosSection = SosSection {
        b: [1.0, 0.0, 0.0],
        a: [0.0, 0.0],
    };

    /// Value at a point `z` of the complex plane.
    pub fn eval_z(&self, z: C64) -> C64 {
        let zi = z.inv();
        let num = (zi * self.b[2] + self.b[1]) * zi + self.b[0];
        let den = (zi * self.a[1] + self.a[0]) * zi + 1.0;
        num / den
    }

    /// Number of states this section needs (0, 1 or 2).
    fn n_states(&self) -> usize {
        if self.b[2] != 0.0 || self.a[1] != 0.0 {
            2
        } else if self.b[1] != 0.0 || self.a[0] != 0.0 {
            1
        } else {
            0
        }
    }
}

/// A discretized `H(s)` as a cascade of second-order sections with its running state.
///
/// Fixed size and `Copy`: no heap, so it can live inside the controller's state and be
/// swapped in whole. [`SosFilter::step`] always runs all [`MAX_SECTIONS`] slots (unused ones
/// are pass-through), so its cost does not depend on the order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SosFilter {
    sections: [SosSection; MAX_SECTIONS],
    /// DF-II-transposed state `[s1, s2]` per section.
    state: [[f64; 2]; MAX_SECTIONS],
    n_sections: usize,
    gain: f64,
    order: usize,
    dc_gain: f64,
    zero: bool,
    period_s: f64,
    method: Discretization,
}

impl Default for SosFilter {
    /// `H = 0`.
    fn default() -> Self {
        SosFilter::zero()
    }
}

impl SosFilter {
    /// Discretize `H(s) = num(s)/den(s)` (coefficients highest power first, as users write
    /// them: `[0.064, 2.56, 25.6]` / `[1, 160, 0]`) at `period_s` and realize it as a cascade
    /// of second-order sections (DF-II transposed), ready to run. Start-up only; allocates.
    ///
    /// Leading zeros in either list are dropped and the denominator need not be monic. A
    /// numerator of all zeros (or empty) gives `H = 0` ([`SosFilter::zero`]). See the module
    /// docs for the method.
    pub fn design(
        num: &[f64],
        den: &[f64],
        period_s: f64,
        method: Discretization,
    ) -> Result<SosFilter, FilterError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(FilterError::BadPeriod { period_s });
        }
        let Some((n, d)) = validate_h(num, den)? else {
            return Ok(SosFilter::zero());
        };
        let k = d.degree().unwrap_or(0);
        let dc_gain = dc_value(&n, &d);
        let mut filter = SosFilter {
            period_s,
            method,
            dc_gain,
            order: k,
            zero: false,
            ..SosFilter::zero()
        };
        if k == 0 {
            // A constant gain: nothing to discretize.
            filter.gain = n.coeff(0);
            return Ok(filter);
        }
        let poles = d.roots().map_err(|source| FilterError::Roots {
            part: "denominator",
            source,
        })?;
        let zeros = n.roots().map_err(|source| FilterError::Roots {
            part: "numerator",
            source,
        })?;
        let zpk = match method {
            Discretization::Tustin => tustin(&n, &d, &poles, &zeros, period_s)?,
            Discretization::Zoh => zoh(&n, &d, &poles, &zeros, period_s)?,
        };
        let sections = build_sections(&zpk.poles, &zpk.zeros)?;
        filter.n_sections = sections.len();
        for (slot, s) in filter.sections.iter_mut().zip(sections) {
            *slot = s;
        }
        filter.gain = zpk.gain;
        let finite = filter.gain.is_finite()
            && filter
                .sections
                .iter()
                .all(|s| s.b.iter().chain(&s.a).all(|v| v.is_finite()));
        if !finite {
            return Err(FilterError::NonFiniteResult);
        }
        Ok(filter)
    }

    /// `H = 0` (a pure position axis): [`SosFilter::step`] always returns 0.
    pub fn zero() -> SosFilter {
        SosFilter {
            sections: [SosSection::IDENTITY; MAX_SECTIONS],
            state: [[0.0; 2]; MAX_SECTIONS],
            n_sections: 0,
            gain: 0.0,
            order: 0,
            dc_gain: 0.0,
            zero: true,
            period_s: 0.0,
            method: Discretization::Tustin,
        }
    }

    /// One sample: input `x` (here the force error `fc_i`, in N), output `(H * fc)(k)`.
    /// No allocation, no branches on errors, never panics, constant time. A non-finite input
    /// makes the state non-finite until [`SosFilter::reset`] (the caller screens its inputs;
    /// see [`SosFilter::state_is_finite`]); an `H = 0` filter returns 0 even then.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let mut y = self.gain * x;
        for (c, s) in self.sections.iter().zip(self.state.iter_mut()) {
            let out = c.b[0] * y + s[0];
            s[0] = c.b[1] * y - c.a[0] * out + s[1];
            s[1] = c.b[2] * y - c.a[1] * out;
            y = out;
        }
        if self.zero { 0.0 } else { y }
    }

    /// Zero state (a bumpless restart re-initializes the filter this way).
    pub fn reset(&mut self) {
        self.state = [[0.0; 2]; MAX_SECTIONS];
    }

    /// True for `H = 0`.
    pub fn is_zero(&self) -> bool {
        self.zero
    }

    /// Order `k` after discretization (number of discrete poles; both methods keep `k`).
    pub fn order(&self) -> usize {
        self.order
    }

    /// DC gain `H(0)`, which Tustin and ZOH both preserve exactly; `±inf` when `H` has a
    /// pole at the origin (an integrator: force tracking), 0 for a zero at the origin.
    pub fn dc_gain(&self) -> f64 {
        self.dc_gain
    }

    /// Overall gain applied at the input of the cascade.
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// The sections in use (empty for `H = 0` and for a constant `H`).
    pub fn sections(&self) -> &[SosSection] {
        &self.sections[..self.n_sections]
    }

    /// Sample period (s) it was designed for (0 for [`SosFilter::zero`]).
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Discretization it was designed with.
    pub fn method(&self) -> Discretization {
        self.method
    }

    /// True while every state variable is finite.
    pub fn state_is_finite(&self) -> bool {
        self.state.iter().flatten().all(|v| v.is_finite())
    }

    /// Transfer function of the realized filter at a point `z` (from the section
    /// coefficients, i.e. exactly what `step` computes, up to rounding in `step`).
    pub fn eval_z(&self, z: C64) -> C64 {
        if self.zero {
            return C64::new(0.0, 0.0);
        }
        self.sections()
            .iter()
            .fold(C64::new(self.gain, 0.0), |acc, s| acc * s.eval_z(z))
    }

    /// Frequency response of the realized filter at `w_rad_s`: `H_d(e^{j w T})`.
    pub fn frequency_response(&self, w_rad_s: f64) -> C64 {
        self.eval_z(C64::from_polar(1.0, w_rad_s * self.period_s))
    }

    /// State-space `(A, B, C, D)` of the realized filter, `w(k+1) = A w + B x`,
    /// `y = C w + D x`, with exactly [`SosFilter::order`] states (first-order sections
    /// contribute one). Used to build the discrete closed loop.
    pub(crate) fn state_space(&self) -> StateSpace {
        // The input gain is a 0-state system y = g x in front of the sections.
        let mut ss = StateSpace::gain(if self.zero { 0.0 } else { self.gain });
        for s in self.sections() {
            let ns = s.n_states();
            // DF-II transposed: y = b0 u + s1; s1' = (b1 - a1 b0) u - a1 s1 + s2;
            // s2' = (b2 - a2 b0) u - a2 s1.
            let (sa, sb, sc) = match ns {
                2 => (
                    DMatrix::from_row_slice(2, 2, &[-s.a[0], 1.0, -s.a[1], 0.0]),
                    DVector::from_vec(vec![s.b[1] - s.a[0] * s.b[0], s.b[2] - s.a[1] * s.b[0]]),
                    DVector::from_vec(vec![1.0, 0.0]),
                ),
                1 => (
                    DMatrix::from_element(1, 1, -s.a[0]),
                    DVector::from_element(1, s.b[1] - s.a[0] * s.b[0]),
                    DVector::from_element(1, 1.0),
                ),
                _ => (DMatrix::zeros(0, 0), DVector::zeros(0), DVector::zeros(0)),
            };
            ss = ss.then(&StateSpace {
                a: sa,
                b: sb,
                c: sc,
                d: s.b[0],
            });
        }
        ss
    }
}

/// A single-input single-output state space `x' = A x + B u`, `y = C x + D u` (continuous)
/// or `x(k+1) = A x(k) + B u(k)` (discrete). `c` is stored as a column vector (the transpose
/// of the output row).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StateSpace {
    pub(crate) a: DMatrix<f64>,
    pub(crate) b: DVector<f64>,
    pub(crate) c: DVector<f64>,
    pub(crate) d: f64,
}

impl StateSpace {
    /// The static gain `y = d u` (no states).
    pub(crate) fn gain(d: f64) -> StateSpace {
        StateSpace {
            a: DMatrix::zeros(0, 0),
            b: DVector::zeros(0),
            c: DVector::zeros(0),
            d,
        }
    }

    /// Series connection: `self` feeds `next`.
    pub(crate) fn then(&self, next: &StateSpace) -> StateSpace {
        let (n1, n2) = (self.a.nrows(), next.a.nrows());
        let mut a = DMatrix::zeros(n1 + n2, n1 + n2);
        a.view_mut((0, 0), (n1, n1)).copy_from(&self.a);
        a.view_mut((n1, n1), (n2, n2)).copy_from(&next.a);
        a.view_mut((n1, 0), (n2, n1))
            .copy_from(&(&next.b * self.c.transpose()));
        let mut b = DVector::zeros(n1 + n2);
        b.rows_mut(0, n1).copy_from(&self.b);
        b.rows_mut(n1, n2).copy_from(&(&next.b * self.d));
        let mut c = DVector::zeros(n1 + n2);
        c.rows_mut(0, n1).copy_from(&(&self.c * next.d));
        c.rows_mut(n1, n2).copy_from(&next.c);
        StateSpace {
            a,
            b,
            c,
            d: next.d * self.d,
        }
    }
}

/// Checks `H = num/den` (highest power first) the way [`SosFilter::design`] does and returns
/// it normalized to a monic denominator; `None` for `H = 0`.
pub(crate) fn validate_h(num: &[f64], den: &[f64]) -> Result<Option<(Poly, Poly)>, FilterError> {
    check_finite("numerator", num)?;
    check_finite("denominator", den)?;
    if den.is_empty() {
        return Err(FilterError::EmptyDenominator);
    }
    let d = Poly::from_highest_first(den);
    let Some(k) = d.degree() else {
        return Err(FilterError::ZeroDenominator);
    };
    let n = Poly::from_highest_first(num);
    let Some(m) = n.degree() else {
        return Ok(None);
    };
    if m > k {
        return Err(FilterError::Improper { m, k });
    }
    if k > MAX_FILTER_ORDER {
        return Err(FilterError::OrderTooHigh {
            k,
            max: MAX_FILTER_ORDER,
        });
    }
    let lead = d.leading();
    Ok(Some((n.scale(1.0 / lead), d.scale(1.0 / lead))))
}

/// Exact ZOH sampling of a continuous state space at `dt` (Van Loan):
/// `exp([A B; 0 0] dt) = [Phi Gamma; 0 1]`.
pub(crate) fn sample_zoh(
    ss: &StateSpace,
    dt: f64,
) -> Result<(DMatrix<f64>, DVector<f64>), FilterError> {
    let k = ss.a.nrows();
    let mut aug = DMatrix::zeros(k + 1, k + 1);
    aug.view_mut((0, 0), (k, k)).copy_from(&(&ss.a * dt));
    aug.view_mut((0, k), (k, 1)).copy_from(&(&ss.b * dt));
    if aug.iter().any(|v| !v.is_finite()) {
        return Err(FilterError::NonFiniteResult);
    }
    let e = aug.exp();
    let phi: DMatrix<f64> = e.view((0, 0), (k, k)).into_owned();
    let gamma: DVector<f64> = e.view((0, k), (k, 1)).column(0).into_owned();
    if phi.iter().chain(gamma.iter()).any(|v| !v.is_finite()) {
        return Err(FilterError::NonFiniteResult);
    }
    Ok((phi, gamma))
}

fn check_finite(part: &'static str, v: &[f64]) -> Result<(), FilterError> {
    match v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        Some((index, &value)) => Err(FilterError::NonFinite { part, index, value }),
        None => Ok(()),
    }
}

/// DC value of `n/d` as a limit `s -> 0`: 0, finite, or `±inf` (more roots at the origin in
/// `d` than in `n`). Counts roots at the origin exactly, so a common factor `s` cancels.
pub(crate) fn dc_value(n: &Poly, d: &Poly) -> f64 {
    if n.is_zero() {
        return 0.0;
    }
    let (n0, d0) = (n.zeros_at_origin(), d.zeros_at_origin());
    let ratio = n.coeff(n0) / d.coeff(d0);
    match n0.cmp(&d0) {
        std::cmp::Ordering::Greater => 0.0,
        std::cmp::Ordering::Equal => ratio,
        std::cmp::Ordering::Less => f64::INFINITY.copysign(ratio),
    }
}

/// A discrete transfer function `gain * prod(z - zeros) / prod(z - poles)`; fewer zeros than
/// poles means a pure delay of the difference.
struct Zpk {
    zeros: Vec<C64>,
    poles: Vec<C64>,
    gain: f64,
}

fn tustin(
    n: &Poly,
    d: &Poly,
    poles: &[C64],
    zeros: &[C64],
    period_s: f64,
) -> Result<Zpk, FilterError> {
    let half_t = 0.5 * period_s;
    let map = |s: C64, what: &'static str| -> Result<C64, FilterError> {
        let den = C64::new(1.0, 0.0) - s * half_t;
        // |1 - sT/2| tiny means s is within 1e-9 (relative to 2/T) of the point 2/T.
        if den.norm() < 1e-9 {
            return Err(FilterError::TustinSingular {
                what,
                s_rad_s: s.re,
            });
        }
        Ok((C64::new(1.0, 0.0) + s * half_t) / den)
    };
    let zpoles = poles
        .iter()
        .map(|&p| map(p, "pole"))
        .collect::<Result<Vec<_>, _>>()?;
    let mut zzeros = zeros
        .iter()
        .map(|&z| map(z, "zero"))
        .collect::<Result<Vec<_>, _>>()?;
    // s = infinity maps to z = -1: one zero there per unit of relative degree.
    zzeros.resize(poles.len(), C64::new(-1.0, 0.0));
    let exact = |z: C64| -> C64 {
        // H_d(z) = H(s) at s = (2/T)(z-1)/(z+1), exactly.
        let s = (z - 1.0) / (z + 1.0) / half_t;
        n.eval(s) / d.eval(s)
    };
    let gain = match_gain(n, d, &zpoles, &zzeros, exact)?;
    Ok(Zpk {
        zeros: zzeros,
        poles: zpoles,
        gain,
    })
}

fn zoh(
    n: &Poly,
    d: &Poly,
    poles: &[C64],
    zeros: &[C64],
    period_s: f64,
) -> Result<Zpk, FilterError> {
    let ss = continuous_cascade(poles, zeros, n.leading())?;
    let (phi, gamma) = sample_zoh(&ss, period_s)?;
    let StateSpace { c, d: dd, .. } = ss;
    let k = phi.nrows();
    // Exact pole images; eig(Phi) would only add rounding.
    let zpoles: Vec<C64> = poles.iter().map(|&p| (p * period_s).exp()).collect();
    let mut zzeros = if dd != 0.0 {
        // Zero dynamics with feedthrough: u = -C x / D.
        let zd = &phi - &gamma * (c.transpose() / dd);
        eigenvalues(zd).ok_or(FilterError::ZohFailed {
            reason: "zero computation did not converge",
        })?
    } else {
        // Relative degree 1: y(k+1) = C Phi x + (C Gamma) u, so u = -C Phi x / (C Gamma).
        let cg = c.dot(&gamma);
        if cg == 0.0 || !cg.is_finite() {
            return Err(FilterError::ZohFailed {
                reason: "the step response of H vanishes at t = T (first Markov parameter C Gamma is 0)",
            });
        }
        let cphi = phi.transpose() * &c;
        let zd = &phi - &gamma * (cphi.transpose() / cg);
        let mut ev = eigenvalues(zd).ok_or(FilterError::ZohFailed {
            reason: "zero computation did not converge",
        })?;
        // (I - Gamma C / CGamma) is a projector, so one eigenvalue is structurally 0.
        if let Some(i) = (0..ev.len()).min_by(|&i, &j| ev[i].norm().total_cmp(&ev[j].norm())) {
            ev.swap_remove(i);
        }
        ev
    };
    // A zero of H at s = 0 gives an exact zero at z = 1 (H_d(1) = H(0) = 0); restore the
    // exactness the eigenvalue rounding took away, so position tracking stays exact.
    if n.zeros_at_origin() > 0
        && let Some(i) = (0..zzeros.len()).min_by(|&i, &j| {
            (zzeros[i] - 1.0)
                .norm()
                .total_cmp(&(zzeros[j] - 1.0).norm())
        })
        && (zzeros[i] - 1.0).norm() < 1e-6
    {
        zzeros[i] = C64::new(1.0, 0.0);
    }
    let exact = |z: C64| -> C64 {
        // C (zI - Phi)^-1 Gamma + D; singular only at a pole, which match_gain avoids.
        let m = DMatrix::<C64>::from_fn(k, k, |i, j| {
            let v = C64::new(-phi[(i, j)], 0.0);
            if i == j { v + z } else { v }
        });
        let rhs = DVector::<C64>::from_fn(k, |i, _| C64::new(gamma[i], 0.0));
        match m.lu().solve(&rhs) {
            Some(x) => (0..k).fold(C64::new(dd, 0.0), |acc, i| acc + x[i] * c[i]),
            None => C64::new(f64::NAN, 0.0),
        }
    };
    let gain = match_gain(n, d, &zpoles, &zzeros, exact)?;
    Ok(Zpk {
        zeros: zzeros,
        poles: zpoles,
        gain,
    })
}

/// Gain `K` of `K prod(z - zeros)/prod(z - poles)` such that it equals the exact discrete
/// transfer function at one point: `z = 1` when `H(0)` is finite and non-zero (Tustin and ZOH
/// both give `H_d(1) = H(0)`), else the point on the unit circle farthest from every pole and
/// zero among a log-spaced set of angles.
fn match_gain(
    n: &Poly,
    d: &Poly,
    poles: &[C64],
    zeros: &[C64],
    exact: impl Fn(C64) -> C64,
) -> Result<f64, FilterError> {
    let shape = |z: C64| -> C64 {
        let num = zeros
            .iter()
            .fold(C64::new(1.0, 0.0), |acc, &q| acc * (z - q));
        let den = poles
            .iter()
            .fold(C64::new(1.0, 0.0), |acc, &p| acc * (z - p));
        num / den
    };
    let (z0, h0) = if n.coeff(0) != 0.0 && d.coeff(0) != 0.0 {
        (C64::new(1.0, 0.0), C64::new(n.coeff(0) / d.coeff(0), 0.0))
    } else {
        let mut best = (f64::NEG_INFINITY, C64::new(1.0, 0.0));
        let mut theta = 0.01f64;
        while theta < 3.0 {
            let z = C64::from_polar(1.0, theta);
            let dist = poles
                .iter()
                .chain(zeros)
                .chain(std::iter::once(&C64::new(-1.0, 0.0)))
                .map(|&r| (z - r).norm())
                .fold(f64::INFINITY, f64::min);
            if dist > best.0 {
                best = (dist, z);
            }
            theta *= 1.25;
        }
        (best.1, exact(best.1))
    };
    let k = (h0 / shape(z0)).re;
    if k.is_finite() && k != 0.0 {
        Ok(k)
    } else {
        Err(FilterError::NonFiniteResult)
    }
}

/// Poles grouped into the denominator of one section.
#[derive(Debug, Clone, Copy)]
enum PoleGroup {
    One(f64),
    Two(f64, f64),
    Pair(C64),
}

impl PoleGroup {
    fn size(&self) -> usize {
        match self {
            PoleGroup::One(_) => 1,
            _ => 2,
        }
    }

    /// Distance from `r` to the nearest pole of the group.
    fn distance(&self, r: C64) -> f64 {
        match *self {
            PoleGroup::One(p) => (r - p).norm(),
            PoleGroup::Two(p, q) => (r - p).norm().min((r - q).norm()),
            PoleGroup::Pair(p) => (r - p).norm().min((r - p.conj()).norm()),
        }
    }

    /// Ascending coefficients of the monic polynomial with these roots.
    fn monic(&self) -> Vec<f64> {
        match *self {
            PoleGroup::One(p) => vec![-p, 1.0],
            PoleGroup::Two(p, q) => vec![p * q, -(p + q), 1.0],
            PoleGroup::Pair(p) => vec![p.norm_sqr(), -2.0 * p.re, 1.0],
        }
    }
}

/// A pole group with the zeros assigned to it.
struct Plan {
    poles: PoleGroup,
    zeros: Vec<RootFactor>,
}

impl Plan {
    fn zero_count(&self) -> usize {
        self.zeros
            .iter()
            .map(|z| match z {
                RootFactor::Real(_) => 1,
                RootFactor::Pair(_) => 2,
            })
            .sum()
    }

    /// Ascending coefficients of the monic polynomial of the assigned zeros.
    fn zero_monic(&self) -> Vec<f64> {
        let mut p = Poly::constant(1.0);
        for z in &self.zeros {
            p = match *z {
                RootFactor::Real(r) => p.mul(&Poly::from_ascending(vec![-r, 1.0])),
                RootFactor::Pair(r) => {
                    p.mul(&Poly::from_ascending(vec![r.norm_sqr(), -2.0 * r.re, 1.0]))
                }
            };
        }
        p.ascending().to_vec()
    }
}

/// Groups poles into sections (conjugate pairs; remaining real poles two by two, see below)
/// and gives each group its nearest zeros: complex zero pairs
/// first (each needs an empty two-pole group, and there are always enough because there are
/// at most as many zeros as poles), then real zeros to the nearest group with room.
fn plan(
    poles: &[C64],
    zeros: &[C64],
    priority: impl Fn(C64) -> f64,
) -> Result<Vec<Plan>, FilterError> {
    let pairing = |r: &[C64], part: &'static str| {
        pair_conjugates(r, 1e-12).map_err(|source| FilterError::Roots { part, source })
    };
    let pf = pairing(poles, "denominator")?;
    let zf = pairing(zeros, "numerator")?;
    let key = |f: &RootFactor| match *f {
        RootFactor::Real(r) => priority(C64::new(r, 0.0)),
        RootFactor::Pair(c) => priority(c),
    };
    let mut reals: Vec<f64> = pf
        .iter()
        .filter_map(|f| match f {
            RootFactor::Real(r) => Some(*r),
            RootFactor::Pair(_) => None,
        })
        .collect();
    reals.sort_by(|a, b| priority(C64::new(*a, 0.0)).total_cmp(&priority(C64::new(*b, 0.0))));
    let mut groups: Vec<PoleGroup> = pf
        .iter()
        .filter_map(|f| match f {
            RootFactor::Pair(c) => Some(PoleGroup::Pair(*c)),
            RootFactor::Real(_) => None,
        })
        .collect();
    // Real poles pair outside-in (first with last in priority order): in floating point a
    // section's pole sensitivity is ~eps / |p1 - p2| and its low-frequency gain loses
    // ~eps / |(1 - p1)(1 - p2)|, so a slow pole is best kept with a fast one, not with its
    // slow neighbour (unlike the fixed-point habit of pairing neighbours).
    let (mut lo, mut hi) = (0, reals.len());
    while hi > lo {
        if hi - lo == 1 {
            groups.push(PoleGroup::One(reals[lo]));
        } else {
            groups.push(PoleGroup::Two(reals[lo], reals[hi - 1]));
        }
        lo += 1;
        hi -= 1;
    }
    let gkey = |g: &PoleGroup| match *g {
        PoleGroup::One(p) | PoleGroup::Two(p, _) => priority(C64::new(p, 0.0)),
        PoleGroup::Pair(c) => priority(c),
    };
    groups.sort_by(|a, b| gkey(a).total_cmp(&gkey(b)));
    let mut plans: Vec<Plan> = groups
        .into_iter()
        .map(|poles| Plan {
            poles,
            zeros: Vec::new(),
        })
        .collect();
    let mut zf = zf;
    zf.sort_by(|a, b| key(a).total_cmp(&key(b)));
    let (zpairs, zreals): (Vec<RootFactor>, Vec<RootFactor>) = zf
        .into_iter()
        .partition(|f| matches!(f, RootFactor::Pair(_)));
    for z in zpairs.into_iter().chain(zreals) {
        let (need, at) = match z {
            RootFactor::Pair(c) => (2, c),
            RootFactor::Real(r) => (1, C64::new(r, 0.0)),
        };
        let best = plans
            .iter()
            .enumerate()
            .filter(|(_, p)| p.poles.size() - p.zero_count() >= need)
            .min_by(|a, b| a.1.poles.distance(at).total_cmp(&b.1.poles.distance(at)))
            .map(|(i, _)| i);
        match best {
            Some(i) => plans[i].zeros.push(z),
            None => return Err(FilterError::Pairing),
        }
    }
    Ok(plans)
}

/// Discrete sections from discrete poles and zeros; most resonant (closest to the unit
/// circle) first.
fn build_sections(poles: &[C64], zeros: &[C64]) -> Result<Vec<SosSection>, FilterError> {
    let plans = plan(poles, zeros, |z| (1.0 - z.norm()).abs())?;
    Ok(plans
        .iter()
        .map(|p| {
            let den = p.poles.monic();
            let num = p.zero_monic();
            let (dn, q) = (den.len() - 1, num.len() - 1);
            // Section = z^(q-d) prod(1 - zeta z^-1) / prod(1 - pi z^-1): numerator
            // coefficients in z^-1 are the monic ones reversed, delayed by d - q samples.
            let mut b = [0.0; 3];
            for (i, v) in num.iter().rev().enumerate() {
                b[dn - q + i] = *v;
            }
            let a = [den[dn - 1], if dn == 2 { den[0] } else { 0.0 }];
            SosSection { b, a }
        })
        .collect())
}

/// Continuous state space `(A, B, C, D)` of `gain * prod(s - zeros)/prod(s - poles)` as a
/// cascade of first/second-order blocks, each in a well-conditioned form: a complex pair
/// `σ ± jω` as the real modal block `[[σ, ω], [-ω, σ]]`, two real poles as the bidiagonal
/// block `[[p1, 0], [1, p2]]` (fine for repeated poles), one real pole as `[p]`. A companion
/// form of the whole `D(s)` would carry coefficients up to `prod |p_i|` and ruin the matrix
/// exponential. `C` is returned as a column vector.
pub(crate) fn continuous_cascade(
    poles: &[C64],
    zeros: &[C64],
    gain: f64,
) -> Result<StateSpace, FilterError> {
    // Priority: slowest first (arbitrary but deterministic; any order is exact).
    let plans = plan(poles, zeros, |s| s.norm())?;
    let mut ss = StateSpace::gain(1.0);
    for p in &plans {
        let den = p.poles.monic();
        let num = p.zero_monic();
        let dn = den.len() - 1;
        let sd = if num.len() - 1 == dn { 1.0 } else { 0.0 };
        // Remainder r(s) = num - sd * den, degree < dn: r0 + r1 s.
        let r = |i: usize| num.get(i).copied().unwrap_or(0.0) - sd * den[i];
        let (sa, sb, sc) = match p.poles {
            PoleGroup::One(q) => (
                DMatrix::from_element(1, 1, q),
                DVector::from_element(1, 1.0),
                DVector::from_element(1, r(0)),
            ),
            PoleGroup::Two(p1, p2) => (
                DMatrix::from_row_slice(2, 2, &[p1, 0.0, 1.0, p2]),
                DVector::from_vec(vec![1.0, 0.0]),
                DVector::from_vec(vec![r(1), r(0) + r(1) * p2]),
            ),
            PoleGroup::Pair(q) => (
                DMatrix::from_row_slice(2, 2, &[q.re, q.im, -q.im, q.re]),
                DVector::from_vec(vec![0.0, 1.0]),
                DVector::from_vec(vec![(r(0) + r(1) * q.re) / q.im, r(1)]),
            ),
        };
        ss = ss.then(&StateSpace {
            a: sa,
            b: sb,
            c: sc,
            d: sd,
        });
    }
    // The gain goes on the output side: the matrix exponential never sees it.
    ss.c *= gain;
    ss.d *= gain;
    Ok(ss)
}

#[cfg(test)]
mod tests;
