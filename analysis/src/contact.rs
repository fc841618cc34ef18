//! Analysis of one task axis in contact (paper Secs. 3-4): characteristic polynomial (Eq. 10),
//! sensitivity functions (Eq. 9), tracking mode (Theorem 3.1, Fact 3.1), continuous and
//! discrete stability, the stiffest stable environment, and the contact step response.
//!
//! One axis, all scalars (the paper's `G`, `H`, `E` are diagonal, so axes decouple):
//!
//! ```text
//! G(s) = s^2 + Kv s + Kp        target dynamics, G xc = H fc,  xc = xd - x,  fc = fs - fd
//! H(s) = N(s) / D(s)            compensator, D monic after normalization
//! E(s) = M_E s^2 + C_E s + K_E  environment, fs = E (x - x0) + f0
//! Q(s) = G D + E N              contact characteristic polynomial (Eq. 10 times G D)
//! ```
//!
//! Free motion (no contact, `fs = fd = 0`) has characteristic polynomial `G` alone.

use crate::filter::{
    Discretization, FilterError, SosFilter, StateSpace, continuous_cascade, sample_zoh, validate_h,
};
use crate::poly::{C64, Poly, PolyError};
use crate::tf::TransferFunction;
use nalgebra::{DMatrix, RowDVector};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The stiffest environment the stiffness searches look at (N/m).
pub const KE_SEARCH_MAX: f64 = 1e12;

/// Most extra samples of delay the discrete model accepts.
pub const MAX_EXTRA_DELAY: usize = 100;

/// Why an axis could not be analysed. Each message says what to fix.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AnalysisError {
    /// A gain is NaN or infinite.
    #[error("{name} = {value} is not a finite number: give finite gains")]
    NonFiniteGain {
        /// Which gain.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// An environment parameter is negative or not finite.
    #[error(
        "environment {name} = {value} must be a finite number >= 0 (the paper's environment is passive)"
    )]
    BadEnvironment {
        /// Which parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The compensator `H` is malformed, or cannot be discretized.
    #[error("compensator H: {0}")]
    Filter(#[from] FilterError),
    /// Root finding failed.
    #[error("{0}")]
    Poly(#[from] PolyError),
    /// Bad arguments to a sampled response.
    #[error("{0}")]
    BadArgument(&'static str),
    /// A parameter of the sampled model outside the range the model accepts.
    #[error("{name} = {value:?} is out of range: give {expected}")]
    OutOfRange {
        /// Which parameter.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is accepted.
        expected: &'static str,
    },
    /// A search was stopped from outside (ctrl-c).
    #[error("stopped before the stiffness search finished (ctrl-c)")]
    Cancelled,
}

/// One task axis of the controller: `G = s^2 + kv s + kp` and `H = num/den`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisSpec {
    /// Position gain `Kp` (1/s^2).
    pub kp: f64,
    /// Velocity gain `Kv` (1/s).
    pub kv: f64,
    /// Numerator of `H` (m/s^2 per N), highest power first; empty or all zeros for `H = 0`.
    #[serde(default)]
    pub num: Vec<f64>,
    /// Denominator of `H`, highest power first.
    #[serde(default = "one")]
    pub den: Vec<f64>,
}

fn one() -> Vec<f64> {
    vec![1.0]
}

impl AxisSpec {
    /// An axis with compensator `num/den`.
    pub fn new(kp: f64, kv: f64, num: &[f64], den: &[f64]) -> AxisSpec {
        AxisSpec {
            kp,
            kv,
            num: num.to_vec(),
            den: den.to_vec(),
        }
    }

    /// A pure position axis (`H = 0`).
    pub fn position_only(kp: f64, kv: f64) -> AxisSpec {
        AxisSpec::new(kp, kv, &[], &[1.0])
    }
}

/// The environment `E(s) = M_E s^2 + C_E s + K_E` along one axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Environment {
    /// Inertia `M_E` (kg).
    #[serde(default)]
    pub me_kg: f64,
    /// Damping `C_E` (N s/m).
    #[serde(default)]
    pub ce_ns_per_m: f64,
    /// Stiffness `K_E` (N/m).
    #[serde(default)]
    pub ke_n_per_m: f64,
}

impl Environment {
    /// A pure spring.
    pub fn spring(ke_n_per_m: f64) -> Environment {
        Environment {
            ke_n_per_m,
            ..Environment::default()
        }
    }

    /// `E(s)` as a polynomial.
    pub fn poly(&self) -> Poly {
        Poly::from_highest_first(&[self.me_kg, self.ce_ns_per_m, self.ke_n_per_m])
    }
}

/// Which error Theorem 3.1 drives to zero for step inputs (given a stable loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Tracking {
    /// `H` has a pole at the origin: `S_fx(0) = S_ff(0) = 0`, the force error vanishes.
    Force,
    /// `H` has a zero at the origin (or `H = 0`): `S_xx(0) = S_xf(0) = 0`, the position
    /// error vanishes.
    Position,
    /// Neither: both errors settle at non-zero values in general.
    None,
}

/// The four sensitivity functions of Eq. 9 for one axis.
///
/// With `Q = G D + E N` (and `x_e = xd - x`, `f_e = fd - fs` as in Eq. 7):
///
/// ```text
/// [x_e]   [S_xx S_xf] [xd - x0]      S_xx =  E N / Q      S_xf = -N / Q
/// [f_e] = [S_fx S_ff] [fd - f0],     S_fx = -E G D / Q    S_ff =  G D / Q
/// ```
///
/// Derivation (scalar): Eq. 2 gives `G x_e = -H f_e`; Eq. 7 gives
/// `f_e = E x_e - E (xd - x0) + (fd - f0)`. Eliminating `x_e`:
/// `(1 + E H/G) f_e = -E (xd - x0) + (fd - f0)`, so `S_fx = -E / (1 + E H / G)`. The paper's
/// Eq. 9 prints `+E` in that slot; the sign follows from its own Eq. 7 (pushing the desired
/// position further into the environment raises `fs` and so lowers `f_e`). Magnitudes, DC
/// values being zero or not, and norms are the same either way.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensitivities {
    /// Position error per position disturbance `xd - x0`.
    pub s_xx: TransferFunction,
    /// Position error per force disturbance `fd - f0`.
    pub s_xf: TransferFunction,
    /// Force error per position disturbance `xd - x0`.
    pub s_fx: TransferFunction,
    /// Force error per force disturbance `fd - f0`.
    pub s_ff: TransferFunction,
}

/// How far the environment may stiffen before the loop loses stability.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StiffnessBound {
    /// Stable for every stiffness from the given one up to [`KE_SEARCH_MAX`].
    Unbounded,
    /// The largest stable stiffness (N/m): stable on `[K, this]` where `K` is the given
    /// stiffness, or, when the given stiffness is unstable, the top of the nearest stable
    /// range below it.
    Max(f64),
    /// No stable stiffness found at or below the given one (down to 1e-9 of it).
    NeverStable,
}

impl StiffnessBound {
    /// The value for a report: `None` (JSON `null`) for unbounded, 0 for never stable.
    pub fn as_option(&self) -> Option<f64> {
        match *self {
            StiffnessBound::Unbounded => None,
            StiffnessBound::Max(k) => Some(k),
            StiffnessBound::NeverStable => Some(0.0),
        }
    }
}

/// What steps in [`ContactLoop::step_response`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepInput {
    /// The desired force `f_d` (N).
    ForceDesired,
    /// The environment position `x0` (m): the surface moves, or its geometry is off.
    SurfacePosition,
}

/// A sampled response of the continuous contact loop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepResponse {
    /// Sample times (s), from 0.
    pub t_s: Vec<f64>,
    /// Tool position `x` (m) relative to the operating point (`xd = x0 = 0` before the step).
    pub x_m: Vec<f64>,
    /// Sensed force `fs = E (x - x0)` (N): the force the tool exerts on the environment.
    pub f_n: Vec<f64>,
}

/// One axis in contact with its environment, validated and ready to analyse.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactLoop {
    axis: AxisSpec,
    env: Environment,
    g: Poly,
    /// `N` scaled by `1 / lead(D)`; zero for `H = 0`.
    n: Poly,
    /// `D`, monic; 1 for `H = 0`.
    d: Poly,
    e: Poly,
}

impl ContactLoop {
    /// Checks the gains, `H` (as [`SosFilter::design`] would) and the environment.
    pub fn new(axis: &AxisSpec, env: &Environment) -> Result<ContactLoop, AnalysisError> {
        for (name, value) in [("Kp", axis.kp), ("Kv", axis.kv)] {
            if !value.is_finite() {
                return Err(AnalysisError::NonFiniteGain { name, value });
            }
        }
        for (name, value) in [
            ("M_E", env.me_kg),
            ("C_E", env.ce_ns_per_m),
            ("K_E", env.ke_n_per_m),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(AnalysisError::BadEnvironment { name, value });
            }
        }
        let (n, d) =
            validate_h(&axis.num, &axis.den)?.unwrap_or((Poly::zero(), Poly::constant(1.0)));
        Ok(ContactLoop {
            axis: axis.clone(),
            env: *env,
            g: Poly::from_highest_first(&[1.0, axis.kv, axis.kp]),
            n,
            d,
            e: env.poly(),
        })
    }

    /// The same loop against an environment of stiffness `ke_n_per_m`.
    pub fn with_ke(&self, ke_n_per_m: f64) -> ContactLoop {
        let env = Environment {
            ke_n_per_m,
            ..self.env
        };
        ContactLoop {
            e: env.poly(),
            env,
            ..self.clone()
        }
    }

    /// The axis.
    pub fn axis(&self) -> &AxisSpec {
        &self.axis
    }

    /// The environment.
    pub fn environment(&self) -> &Environment {
        &self.env
    }

    /// `G(s) = s^2 + Kv s + Kp`.
    pub fn g(&self) -> &Poly {
        &self.g
    }

    /// `H = N / D` with `D` monic (`0 / 1` for `H = 0`).
    pub fn h(&self) -> TransferFunction {
        TransferFunction {
            num: self.n.clone(),
            den: self.d.clone(),
        }
    }

    /// `E(s)`.
    pub fn e(&self) -> &Poly {
        &self.e
    }

    /// True for `H = 0` (a pure position axis).
    pub fn is_position_axis(&self) -> bool {
        self.n.is_zero()
    }

    /// The contact characteristic polynomial `Q = G D + E N` (Eq. 10 multiplied by `G D`).
    /// Its degree is `k + 2` for `m <= k`; its leading coefficient is `1 + M_E B_0` when
    /// `m = k` (and 1 otherwise). If that vanishes the degree drops: the inertial force of the
    /// environment, fed back through `H`'s direct feedthrough, cancels the tool's own inertia.
    /// For `H = 0` it is `G`.
    pub fn characteristic(&self) -> Poly {
        &(&self.g * &self.d) + &(&self.e * &self.n)
    }

    /// Roots of the contact characteristic polynomial (rad/s).
    pub fn continuous_roots(&self) -> Result<Vec<C64>, AnalysisError> {
        Ok(self.characteristic().roots()?)
    }

    /// Free-motion roots: roots of `G` (rad/s).
    pub fn free_roots(&self) -> Result<Vec<C64>, AnalysisError> {
        Ok(self.g.roots()?)
    }

    /// Contact loop stable: every root of `Q` strictly in the left half-plane (real part below
    /// `-1e-10` times the largest root magnitude, at least 1; a root at 0 is not stable).
    /// Hidden modes count: a pole of `H` cancelled by a zero of `H` is still a root of `Q`.
    pub fn is_stable_continuous(&self) -> Result<bool, AnalysisError> {
        Ok(all_in_lhp(&self.continuous_roots()?))
    }

    /// Free motion stable: roots of `G` strictly in the left half-plane.
    pub fn is_stable_free(&self) -> Result<bool, AnalysisError> {
        Ok(all_in_lhp(&self.free_roots()?))
    }

    /// The four sensitivity functions of Eq. 9 (see [`Sensitivities`] for the formulas and the
    /// sign of `S_fx`).
    pub fn sensitivities(&self) -> Sensitivities {
        let q = self.characteristic();
        let gd = &self.g * &self.d;
        let tf = |num: Poly| TransferFunction {
            num,
            den: q.clone(),
        };
        Sensitivities {
            s_xx: tf(&self.e * &self.n),
            s_xf: tf(-&self.n),
            s_fx: tf(-&(&self.e * &gd)),
            s_ff: tf(gd),
        }
    }

    /// Tracking mode from Theorem 3.1 and Fact 3.1, read off `H` (roots at the origin counted
    /// exactly, after cancelling common factors `s`): a pole at the origin gives
    /// [`Tracking::Force`], a zero at the origin [`Tracking::Position`], neither
    /// [`Tracking::None`].
    ///
    /// `H = 0` reports [`Tracking::Position`]: then `S_xx = S_xf = 0` identically, so the
    /// position error is zero for any input (the force error simply never enters the law,
    /// the axis is a pure position axis), which is the strongest form of position tracking.
    /// The theorem assumes a stable loop; check [`ContactLoop::is_stable_continuous`] too.
    pub fn tracking(&self) -> Tracking {
        if self.n.is_zero() {
            return Tracking::Position;
        }
        let (z0, p0) = (self.n.zeros_at_origin(), self.d.zeros_at_origin());
        match z0.cmp(&p0) {
            std::cmp::Ordering::Less => Tracking::Force,
            std::cmp::Ordering::Greater => Tracking::Position,
            std::cmp::Ordering::Equal => Tracking::None,
        }
    }

    /// State-transition matrix of the sampled closed loop (see
    /// [`ContactLoop::discrete_poles`] for the model).
    pub fn discrete_loop_matrix(
        &self,
        period_s: f64,
        method: Discretization,
        extra_delay_samples: usize,
    ) -> Result<DMatrix<f64>, AnalysisError> {
        if extra_delay_samples > MAX_EXTRA_DELAY {
            return Err(AnalysisError::BadArgument(
                "extra delay is limited to 100 samples; a longer delay is a different loop",
            ));
        }
        let filter = SosFilter::design(&self.axis.num, &self.axis.den, period_s, method)?;
        let h = filter.state_space();
        let t = period_s;
        let (kp, kv) = (self.axis.kp, self.axis.kv);
        let Environment {
            me_kg: me,
            ce_ns_per_m: ce,
            ke_n_per_m: ke,
        } = self.env;
        let nh = h.a.nrows();
        let nd = extra_delay_samples;
        let has_mass = me != 0.0;
        let n = 2 + nh + nd + usize::from(has_mass);
        let (ix, iv, iw, iq, ia) = (0, 1, 2, 2 + nh, 2 + nh + nd);
        let e = |i: usize| {
            let mut r = RowDVector::<f64>::zeros(n);
            r[i] = 1.0;
            r
        };
        // Sensed force error at sample k (fd = 0, x0 = 0 for the homogeneous loop):
        // fc = K_E x + C_E v + M_E a_prev, with a_prev the acceleration held over [k-1, k].
        let mut fc = RowDVector::<f64>::zeros(n);
        fc[ix] = ke;
        fc[iv] = ce;
        if has_mass {
            fc[ia] = me;
        }
        // Law: u = -Kp x - Kv v - (C_h w + D_h fc).
        let mut u = &fc * (-h.d);
        u[ix] -= kp;
        u[iv] -= kv;
        for j in 0..nh {
            u[iw + j] -= h.c[j];
        }
        let applied = if nd == 0 { u.clone() } else { e(iq + nd - 1) };
        let mut m = DMatrix::<f64>::zeros(n, n);
        // Plant xdd = u_applied, held over the period: exact ZOH of the double integrator.
        m.set_row(ix, &(&e(ix) + &e(iv) * t + &applied * (0.5 * t * t)));
        m.set_row(iv, &(&e(iv) + &applied * t));
        for i in 0..nh {
            let mut r = &fc * h.b[i];
            for j in 0..nh {
                r[iw + j] += h.a[(i, j)];
            }
            m.set_row(iw + i, &r);
        }
        if nd > 0 {
            m.set_row(iq, &u);
            for i in 1..nd {
                m.set_row(iq + i, &e(iq + i - 1));
            }
        }
        if has_mass {
            m.set_row(ia, &applied);
        }
        Ok(m)
    }

    /// Poles (z-plane) of the sampled loop in the **rigid-arm model**, sampled at `period_s`
    /// with `H` discretized by `method`.
    ///
    /// This is the limit `m_eff -> infinity` of the model of the loop that runs
    /// ([`ContactLoop::sampled_poles`] in [`crate::sampled`]): right when the contact is soft
    /// against the arm (`K_E T^2 / m_eff` small), wrong by a factor of 4 and more at the
    /// paper's values (it puts the paper's bound at 4.9e6 N/m; the loop that runs holds to
    /// 6.7e7). Kept because it needs no arm (no `m_eff`), as a cross-check of the new model
    /// in that limit (see the tests), and for callers not yet moved to the new model.
    ///
    /// Model, per task axis: the arm with its computed-torque inner loop is a double integrator
    /// `xdd = u`. At the start of cycle `k` the controller samples `x(k)`, `xd(k)` and `f(k)`,
    /// computes `u(k) = xdd_d + Kv xcd(k) + Kp xc(k) - (H_d * fc)(k)` (the discretized `H`,
    /// with its direct feedthrough), and the plant holds `u(k)` over `[k, k+1]` (exact ZOH
    /// discretization of the double integrator). That is the one sample of delay: a
    /// measurement taken at `k` first shows in the measurement at `k+1`, which is what the
    /// lockstep plant does (it publishes state `k`, waits for the torque answering `k`, and
    /// applies it for one period). `extra_delay_samples` adds whole samples between
    /// computing `u(k)` and applying it (1 models a free-running plant that picks the torque
    /// up only at its next tick).
    ///
    /// Environment: `f = K_E (x - x0) + C_E xd + M_E xdd`, sampled with the plant. The
    /// sensed acceleration at instant `k` is the one held over `[k-1, k]` (the new command
    /// does not exist yet when the force is sampled), which adds one state when `M_E != 0`.
    /// We do not fold `M_E` into the plant mass: the computed-torque law adds back the
    /// sensed force (`+J^T f_s`), so the arm sees `xdd = u` and the environment's inertia
    /// acts only through the sensed force; this is the model whose limit `T -> 0` is exactly
    /// `G D + E N`. Neglected: the force change within a period that the held `+J^T f_s`
    /// term does not cancel (it scales with `K_E T^2` over the arm's task-space mass, which
    /// this axis model does not know).
    ///
    /// Poles: 2 (plant) + the order of `H` + `extra_delay_samples` + 1 if `M_E != 0`.
    pub fn discrete_poles(
        &self,
        period_s: f64,
        method: Discretization,
        extra_delay_samples: usize,
    ) -> Result<Vec<C64>, AnalysisError> {
        let m = self.discrete_loop_matrix(period_s, method, extra_delay_samples)?;
        crate::poly::eigenvalues(m).ok_or(AnalysisError::BadArgument(
            "the eigenvalues of the sampled loop did not converge: check the gains, H and the \
             environment for extreme or non-finite values",
        ))
    }

    /// Sampled loop stable: every pole strictly inside the unit circle (`|z| < 1 - 1e-10`).
    pub fn is_stable_discrete(
        &self,
        period_s: f64,
        method: Discretization,
        extra_delay_samples: usize,
    ) -> Result<bool, AnalysisError> {
        Ok(all_in_unit_disc(&self.discrete_poles(
            period_s,
            method,
            extra_delay_samples,
        )?))
    }

    /// Largest stable stiffness of the continuous loop, `M_E` and `C_E` held (see
    /// [`StiffnessBound`] and [`max_stable_ke`] for the search).
    pub fn max_stable_ke_continuous(&self) -> Result<StiffnessBound, AnalysisError> {
        max_stable_ke(self.env.ke_n_per_m, |ke| {
            self.with_ke(ke).is_stable_continuous()
        })
    }

    /// Largest stable stiffness of the sampled loop in the rigid-arm model (same model as
    /// [`ContactLoop::discrete_poles`]; the loop that runs: [`ContactLoop::max_stable_ke_sampled`]).
    pub fn max_stable_ke_discrete(
        &self,
        period_s: f64,
        method: Discretization,
        extra_delay_samples: usize,
    ) -> Result<StiffnessBound, AnalysisError> {
        // Fail early (bad period, bad H) rather than inside the search.
        self.discrete_poles(period_s, method, extra_delay_samples)?;
        max_stable_ke(self.env.ke_n_per_m, |ke| {
            self.with_ke(ke)
                .is_stable_discrete(period_s, method, extra_delay_samples)
        })
    }

    /// Response of the continuous contact loop to a step of size `amplitude` in `input`,
    /// sampled at `n_samples` instants from 0 to `t_end_s`, exactly (each transfer function
    /// is realized as a cascade of first/second-order blocks and sampled with the matrix
    /// exponential; a step input is constant between samples, so ZOH sampling is exact).
    ///
    /// Transfer functions (from [`Sensitivities`]): a step in `f_d` moves `x = N/Q f_d` and
    /// `fs = E N/Q f_d`; a step in `x0` moves `x = E N/Q x0` and `fs = -E G D/Q x0`. When
    /// one of them is improper (`fs` for an `x0` step with `M_E` or `C_E` non-zero) the
    /// impulses at `t = 0` are left out and the samples are the regular part for `t >= 0+`.
    pub fn step_response(
        &self,
        input: StepInput,
        amplitude: f64,
        t_end_s: f64,
        n_samples: usize,
    ) -> Result<StepResponse, AnalysisError> {
        if !(t_end_s.is_finite() && t_end_s > 0.0) || n_samples < 2 || !amplitude.is_finite() {
            return Err(AnalysisError::BadArgument(
                "step response needs t_end_s > 0, n_samples >= 2 and a finite amplitude",
            ));
        }
        let q = self.characteristic();
        let (x_num, f_num) = match input {
            StepInput::ForceDesired => (self.n.clone(), &self.e * &self.n),
            StepInput::SurfacePosition => (&self.e * &self.n, -&(&(&self.e * &self.g) * &self.d)),
        };
        let dt = t_end_s / (n_samples - 1) as f64;
        let x = sampled_step(&x_num, &q, dt, n_samples)?;
        let f = sampled_step(&f_num, &q, dt, n_samples)?;
        Ok(StepResponse {
            t_s: (0..n_samples).map(|i| i as f64 * dt).collect(),
            x_m: x.iter().map(|v| v * amplitude).collect(),
            f_n: f.iter().map(|v| v * amplitude).collect(),
        })
    }
}

/// Step response samples `y(i dt)`, `i = 0..n`, of `num/den`, without impulses at `t = 0`.
fn sampled_step(num: &Poly, den: &Poly, dt: f64, n: usize) -> Result<Vec<f64>, AnalysisError> {
    let Some((p, r)) = num.div_rem(den) else {
        return Err(AnalysisError::BadArgument("zero denominator"));
    };
    // num/den = p + r/den: the polynomial part contributes p(0) for t > 0 (its derivative
    // terms are impulses at t = 0).
    let offset = p.coeff(0);
    if r.is_zero() {
        return Ok(vec![offset; n]);
    }
    let poles = den.roots()?;
    let zeros = r.roots()?;
    let ss: StateSpace = continuous_cascade(&poles, &zeros, r.leading() / den.leading())?;
    let (phi, gamma) = sample_zoh(&ss, dt)?;
    let mut x = nalgebra::DVector::<f64>::zeros(phi.nrows());
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        out.push(offset + ss.c.dot(&x) + ss.d);
        x = &phi * &x + &gamma;
    }
    Ok(out)
}

/// Every root strictly in the left half-plane (margin `1e-10` times the largest magnitude,
/// at least 1), so a root at the origin, as a bare integrator gives, is not stable.
pub fn all_in_lhp(roots: &[C64]) -> bool {
    let scale = roots.iter().map(|r| r.norm()).fold(1.0, f64::max);
    roots.iter().all(|r| r.re < -1e-10 * scale)
}

/// Every pole strictly inside the unit circle (`|z| < 1 - 1e-10`).
pub fn all_in_unit_disc(poles: &[C64]) -> bool {
    poles.iter().all(|z| z.norm() < 1.0 - 1e-10)
}

/// Largest stiffness for which `stable(K)` holds on the whole range from `ke_start`
/// (1 N/m when `ke_start` is 0): factor-2 bracketing up to [`KE_SEARCH_MAX`], then bisection
/// in `log K` to 1e-9 relative. When `ke_start` itself is unstable the search walks down by
/// factors of 2 (to 1e-9 of it) for a stable stiffness and returns the top of that stable
/// range. A stability band thinner than a factor of 2 can be stepped over; the bracketing
/// reports the first loss it sees.
pub fn max_stable_ke(
    ke_start: f64,
    stable: impl Fn(f64) -> Result<bool, AnalysisError>,
) -> Result<StiffnessBound, AnalysisError> {
    let start = if ke_start > 0.0 { ke_start } else { 1.0 };
    let mut lo: f64;
    let mut hi: f64;
    if stable(start)? {
        lo = start;
        loop {
            let next = (lo * 2.0).min(KE_SEARCH_MAX);
            if !stable(next)? {
                hi = next;
                break;
            }
            if next >= KE_SEARCH_MAX {
                return Ok(StiffnessBound::Unbounded);
            }
            lo = next;
        }
    } else {
        hi = start;
        loop {
            let next = hi / 2.0;
            if next < start * 1e-9 {
                return Ok(StiffnessBound::NeverStable);
            }
            if stable(next)? {
                lo = next;
                break;
            }
            hi = next;
        }
    }
    while hi / lo > 1.0 + 1e-9 {
        let mid = (lo * hi).sqrt();
        if stable(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(StiffnessBound::Max(lo))
}

#[cfg(test)]
mod tests;
