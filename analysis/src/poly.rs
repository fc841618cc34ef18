//! Real polynomials in one variable (`s` or `z`).
//!
//! Storage is **ascending**: `c[i]` multiplies `s^i`. That makes addition, multiplication and
//! the exact handling of roots at the origin (low-order zero coefficients) index-aligned.
//! Users write coefficients highest power first (`[1, 160, 0]` is `s^2 + 160 s`), so the public
//! constructors and accessors that face users say so in their names:
//! [`Poly::from_highest_first`] and [`Poly::highest_first`].
//!
//! A `Poly` is always trimmed of exact zero high-order coefficients, so [`Poly::degree`] is the
//! true degree; the zero polynomial has no coefficients and degree `None`.

use nalgebra::{Complex, DMatrix};
use std::fmt;
use std::ops::{Add, Mul, Neg, Sub};
use thiserror::Error;

/// Complex number type used throughout the crate (nalgebra's re-export of `num_complex`).
pub type C64 = Complex<f64>;

/// Errors from polynomial operations.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PolyError {
    /// A coefficient or root is NaN or infinite.
    #[error("coefficient {index} is {value}: every coefficient must be a finite number")]
    NonFinite {
        /// Index in the order the caller gave (highest power first for user input).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The zero polynomial has every number as a root.
    #[error(
        "the zero polynomial has no well-defined roots: give at least one non-zero coefficient"
    )]
    ZeroPolynomial,
    /// The eigenvalue iteration on the companion matrix did not converge.
    #[error(
        "root finding did not converge for a degree-{degree} polynomial (companion-matrix eigenvalues); \
         check the coefficients for extreme scaling or non-finite values"
    )]
    NoConvergence {
        /// Degree of the polynomial.
        degree: usize,
    },
    /// A complex root was given without its conjugate, so no real polynomial has these roots.
    #[error(
        "complex root {re}{im:+}j has no conjugate {re}{neg_im:+}j in the list: \
         real-coefficient polynomials need complex roots in conjugate pairs"
    )]
    UnpairedComplexRoot {
        /// Real part of the root.
        re: f64,
        /// Imaginary part of the root.
        im: f64,
        /// Minus the imaginary part (for the message).
        neg_im: f64,
    },
}

/// A real polynomial. See the module docs for the coefficient order.
#[derive(Clone, PartialEq, Default)]
pub struct Poly {
    /// Ascending coefficients, trimmed: empty, or the last entry is non-zero.
    c: Vec<f64>,
}

impl fmt::Debug for Poly {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Poly(highest first {:?})", self.highest_first())
    }
}

impl Poly {
    /// The zero polynomial.
    pub fn zero() -> Poly {
        Poly { c: Vec::new() }
    }

    /// The constant polynomial `value`.
    pub fn constant(value: f64) -> Poly {
        Poly::from_ascending(vec![value])
    }

    /// The polynomial `s`.
    pub fn s() -> Poly {
        Poly::from_ascending(vec![0.0, 1.0])
    }

    /// From coefficients highest power first, as users write them: `[1, 160, 0]` is
    /// `s^2 + 160 s`. Leading zeros are dropped. Does not check finiteness; see
    /// [`Poly::try_from_highest_first`].
    pub fn from_highest_first(coeffs: &[f64]) -> Poly {
        Poly::from_ascending(coeffs.iter().rev().copied().collect())
    }

    /// Like [`Poly::from_highest_first`], but refuses NaN and infinite coefficients.
    pub fn try_from_highest_first(coeffs: &[f64]) -> Result<Poly, PolyError> {
        if let Some((index, &value)) = coeffs.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PolyError::NonFinite { index, value });
        }
        Ok(Poly::from_highest_first(coeffs))
    }

    /// From ascending coefficients (`c[i]` multiplies `s^i`). Trailing (high-order) exact
    /// zeros are dropped.
    pub fn from_ascending(mut c: Vec<f64>) -> Poly {
        while c.last() == Some(&0.0) {
            c.pop();
        }
        Poly { c }
    }

    /// Ascending coefficients (`[i]` multiplies `s^i`); empty for the zero polynomial.
    pub fn ascending(&self) -> &[f64] {
        &self.c
    }

    /// Coefficients highest power first, as users write them; `[0.0]` for the zero polynomial
    /// (so the result is never empty and can be written back into a config file).
    pub fn highest_first(&self) -> Vec<f64> {
        if self.c.is_empty() {
            return vec![0.0];
        }
        self.c.iter().rev().copied().collect()
    }

    /// Degree; `None` for the zero polynomial.
    pub fn degree(&self) -> Option<usize> {
        self.c.len().checked_sub(1)
    }

    /// True for the zero polynomial.
    pub fn is_zero(&self) -> bool {
        self.c.is_empty()
    }

    /// Leading (highest-power) coefficient; 0 for the zero polynomial.
    pub fn leading(&self) -> f64 {
        self.c.last().copied().unwrap_or(0.0)
    }

    /// Coefficient of `s^i` (0 beyond the degree).
    pub fn coeff(&self, i: usize) -> f64 {
        self.c.get(i).copied().unwrap_or(0.0)
    }

    /// True when every coefficient is finite.
    pub fn is_finite(&self) -> bool {
        self.c.iter().all(|v| v.is_finite())
    }

    /// Multiplicity of the root at the origin, counted exactly from the zero low-order
    /// coefficients (0 for the zero polynomial by convention).
    pub fn zeros_at_origin(&self) -> usize {
        if self.c.is_empty() {
            return 0;
        }
        self.c.iter().take_while(|&&v| v == 0.0).count()
    }

    /// The polynomial divided by `s^n` (drops the `n` lowest coefficients). Exact when those
    /// are zero, which is how it is used (removing roots at the origin).
    pub fn shift_down(&self, n: usize) -> Poly {
        Poly::from_ascending(self.c.iter().skip(n).copied().collect())
    }

    /// The polynomial times `s^n`.
    pub fn shift_up(&self, n: usize) -> Poly {
        if self.c.is_empty() {
            return Poly::zero();
        }
        let mut c = vec![0.0; n];
        c.extend_from_slice(&self.c);
        Poly { c }
    }

    /// `k * p`.
    pub fn scale(&self, k: f64) -> Poly {
        Poly::from_ascending(self.c.iter().map(|v| v * k).collect())
    }

    /// The monic polynomial `p / leading(p)`; the zero polynomial stays zero.
    pub fn monic(&self) -> Poly {
        if self.c.is_empty() {
            return Poly::zero();
        }
        self.scale(1.0 / self.leading())
    }

    /// `p + q`.
    pub fn add(&self, q: &Poly) -> Poly {
        let n = self.c.len().max(q.c.len());
        Poly::from_ascending((0..n).map(|i| self.coeff(i) + q.coeff(i)).collect())
    }

    /// `p - q`.
    pub fn sub(&self, q: &Poly) -> Poly {
        let n = self.c.len().max(q.c.len());
        Poly::from_ascending((0..n).map(|i| self.coeff(i) - q.coeff(i)).collect())
    }

    /// `p * q`.
    pub fn mul(&self, q: &Poly) -> Poly {
        if self.c.is_empty() || q.c.is_empty() {
            return Poly::zero();
        }
        let mut c = vec![0.0; self.c.len() + q.c.len() - 1];
        for (i, a) in self.c.iter().enumerate() {
            for (j, b) in q.c.iter().enumerate() {
                c[i + j] += a * b;
            }
        }
        Poly::from_ascending(c)
    }

    /// Derivative `dp/ds`.
    pub fn derivative(&self) -> Poly {
        Poly::from_ascending(
            self.c
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, v)| v * i as f64)
                .collect(),
        )
    }

    /// Quotient and remainder of `self / d` (long division from the highest power). `None`
    /// when `d` is the zero polynomial.
    pub fn div_rem(&self, d: &Poly) -> Option<(Poly, Poly)> {
        let dn = d.degree()?;
        let Some(n) = self.degree() else {
            return Some((Poly::zero(), Poly::zero()));
        };
        if n < dn {
            return Some((Poly::zero(), self.clone()));
        }
        let mut r = self.c.clone();
        let mut q = vec![0.0; n - dn + 1];
        let lead = d.leading();
        for i in (0..=n - dn).rev() {
            let f = r[i + dn] / lead;
            q[i] = f;
            for (j, dj) in d.c.iter().enumerate() {
                r[i + j] -= f * dj;
            }
            // The leading term cancels by construction; make it exact.
            r[i + dn] = 0.0;
        }
        r.truncate(dn);
        Some((Poly::from_ascending(q), Poly::from_ascending(r)))
    }

    /// Value at a complex point (Horner).
    pub fn eval(&self, s: C64) -> C64 {
        self.c
            .iter()
            .rev()
            .fold(C64::new(0.0, 0.0), |acc, &v| acc * s + v)
    }

    /// Value at a real point (Horner).
    pub fn eval_real(&self, s: f64) -> f64 {
        self.c.iter().rev().fold(0.0, |acc, &v| acc * s + v)
    }

    /// Drops high-order coefficients whose magnitude is at most `rel_tol` times the largest
    /// coefficient. Use it on results of cancellation (e.g. `G D + E N` when `1 + M_E B_0` is
    /// meant to vanish); exact zeros are always dropped anyway.
    pub fn trimmed(&self, rel_tol: f64) -> Poly {
        let max = self.c.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut c = self.c.clone();
        while let Some(&last) = c.last() {
            if last.abs() <= rel_tol * max {
                c.pop();
            } else {
                break;
            }
        }
        Poly { c }
    }

    /// All roots, with multiplicity, as complex numbers. Complex roots come in exact
    /// conjugate pairs; real roots have an imaginary part of exactly 0.
    ///
    /// Method: roots at the origin are counted exactly from zero low-order coefficients; the
    /// rest are the eigenvalues of the companion matrix of the remaining polynomial, after
    /// rescaling `s = alpha t` so that the root magnitudes are near 1 (alpha = geometric mean
    /// of the root magnitudes, `|c_0 / c_n|^(1/n)`) and after Parlett-Reinsch balancing. Both
    /// steps matter here: characteristic polynomials such as
    /// `s^4 + 200 s^3 + 70800 s^2 + 2624000 s + 25600000` span 7 decades, and an unbalanced
    /// companion matrix would lose digits in the eigenvalue iteration. Multiple roots have the
    /// usual sensitivity (about `eps^(1/multiplicity)` relative).
    pub fn roots(&self) -> Result<Vec<C64>, PolyError> {
        if self.c.is_empty() {
            return Err(PolyError::ZeroPolynomial);
        }
        if let Some((i, &value)) = self.c.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PolyError::NonFinite {
                index: self.c.len() - 1 - i,
                value,
            });
        }
        let n0 = self.zeros_at_origin();
        let mut roots = vec![C64::new(0.0, 0.0); n0];
        let p = self.shift_down(n0);
        let n = p.c.len() - 1;
        match n {
            0 => {}
            1 => roots.push(C64::new(-p.c[0] / p.c[1], 0.0)),
            _ => {
                let cn = p.c[n];
                let alpha = (p.c[0] / cn).abs().powf(1.0 / n as f64);
                // q(t) = p(alpha t) / (cn alpha^n), monic; q_i = (c_i / cn) alpha^(i - n).
                let q: Vec<f64> = (0..n)
                    .map(|i| p.c[i] / cn * alpha.powi(i as i32 - n as i32))
                    .collect();
                let mut m = DMatrix::<f64>::zeros(n, n);
                for j in 0..n {
                    m[(0, j)] = -q[n - 1 - j];
                }
                for i in 1..n {
                    m[(i, i - 1)] = 1.0;
                }
                let eig = eigenvalues(m).ok_or(PolyError::NoConvergence { degree: n })?;
                roots.extend(eig.into_iter().map(|z| z * alpha));
            }
        }
        Ok(roots)
    }

    /// The monic polynomial with exactly these roots. Complex roots must come in conjugate
    /// pairs (matched within `1e-9` relative); the result has real coefficients because each
    /// pair is multiplied in as `s^2 - 2 Re(r) s + |r|^2`.
    pub fn from_roots(roots: &[C64]) -> Result<Poly, PolyError> {
        let groups = pair_conjugates(roots, 1e-9)?;
        let mut p = Poly::constant(1.0);
        for g in groups {
            p = match g {
                RootFactor::Real(r) => p.mul(&Poly::from_ascending(vec![-r, 1.0])),
                RootFactor::Pair(r) => {
                    p.mul(&Poly::from_ascending(vec![r.norm_sqr(), -2.0 * r.re, 1.0]))
                }
            };
        }
        Ok(p)
    }
}

/// Serde adapter for lists of complex numbers as `[[re, im], ...]`, the shape tdyn's JSON
/// uses for roots and poles: `#[serde(with = "tdyn_analysis::poly::pairs")]`.
pub mod pairs {
    use super::C64;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Writes `[[re, im], ...]`.
    pub fn serialize<S: Serializer>(v: &[C64], s: S) -> Result<S::Ok, S::Error> {
        to_pairs(v).serialize(s)
    }

    /// Reads `[[re, im], ...]`.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<C64>, D::Error> {
        let v: Vec<[f64; 2]> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|[re, im]| C64::new(re, im)).collect())
    }

    /// `[[re, im], ...]` from complex numbers.
    pub fn to_pairs(v: &[C64]) -> Vec<[f64; 2]> {
        v.iter().map(|z| [z.re, z.im]).collect()
    }
}

/// A real root or a complex-conjugate pair (represented by its member with positive
/// imaginary part).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum RootFactor {
    Real(f64),
    Pair(C64),
}

/// Splits roots into real roots and conjugate pairs. A root counts as real when its imaginary
/// part is at most `rel_tol * |r|` (then the imaginary part is dropped); every other root
/// needs a partner within `rel_tol * |r|` of its conjugate.
pub(crate) fn pair_conjugates(roots: &[C64], rel_tol: f64) -> Result<Vec<RootFactor>, PolyError> {
    let mut out = Vec::new();
    let mut lower: Vec<C64> = Vec::new();
    for &r in roots {
        if !(r.re.is_finite() && r.im.is_finite()) {
            return Err(PolyError::NonFinite {
                index: 0,
                value: if r.re.is_finite() { r.im } else { r.re },
            });
        }
        if r.im.abs() <= rel_tol * r.norm() {
            out.push(RootFactor::Real(r.re));
        } else if r.im < 0.0 {
            lower.push(r);
        }
    }
    for &r in roots {
        if r.im.abs() > rel_tol * r.norm() && r.im > 0.0 {
            let tol = rel_tol * r.norm();
            let found = lower
                .iter()
                .enumerate()
                .filter(|(_, l)| (**l - r.conj()).norm() <= tol.max(f64::MIN_POSITIVE))
                .min_by(|a, b| {
                    let da = (*a.1 - r.conj()).norm();
                    let db = (*b.1 - r.conj()).norm();
                    da.total_cmp(&db)
                })
                .map(|(i, _)| i);
            match found {
                Some(i) => {
                    lower.swap_remove(i);
                    out.push(RootFactor::Pair(r));
                }
                None => {
                    return Err(PolyError::UnpairedComplexRoot {
                        re: r.re,
                        im: r.im,
                        neg_im: -r.im,
                    });
                }
            }
        }
    }
    if let Some(r) = lower.first() {
        return Err(PolyError::UnpairedComplexRoot {
            re: r.re,
            im: r.im,
            neg_im: -r.im,
        });
    }
    Ok(out)
}

/// Eigenvalues of a real square matrix: Parlett-Reinsch balancing, then nalgebra's real
/// Schur form (implicit double-shift QR). Returns `None` when the matrix holds non-finite
/// values or the iteration does not converge, instead of panicking or looping.
pub(crate) fn eigenvalues(mut m: DMatrix<f64>) -> Option<Vec<C64>> {
    let n = m.nrows();
    if n == 0 {
        return Some(Vec::new());
    }
    if m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    if n == 1 {
        return Some(vec![C64::new(m[(0, 0)], 0.0)]);
    }
    let _ = balance(&mut m);
    let schur = nalgebra::linalg::Schur::try_new(m, f64::EPSILON, 1000 * n)?;
    let (_, t) = schur.unpack();
    // Read the eigenvalues off the quasi-triangular factor ourselves: nalgebra's
    // `complex_eigenvalues` assumes every remaining 2x2 block has a negative discriminant and
    // returns NaN when rounding leaves one slightly positive; here such a block gives two real
    // eigenvalues, and conjugate pairs stay exact conjugates.
    let mut ev = Vec::with_capacity(n);
    let mut i = 0;
    while i < n {
        if i + 1 < n && t[(i + 1, i)] != 0.0 {
            let (a, b, c, d) = (t[(i, i)], t[(i, i + 1)], t[(i + 1, i)], t[(i + 1, i + 1)]);
            let half_tr = 0.5 * (a + d);
            let half_diff = 0.5 * (a - d);
            let discr = half_diff * half_diff + b * c;
            if discr >= 0.0 {
                let r = discr.sqrt();
                ev.push(C64::new(half_tr + r, 0.0));
                ev.push(C64::new(half_tr - r, 0.0));
            } else {
                let w = (-discr).sqrt();
                ev.push(C64::new(half_tr, w));
                ev.push(C64::new(half_tr, -w));
            }
            i += 2;
        } else {
            ev.push(C64::new(t[(i, i)], 0.0));
            i += 1;
        }
    }
    if ev.iter().all(|z| z.re.is_finite() && z.im.is_finite()) {
        Some(ev)
    } else {
        None
    }
}

/// Parlett-Reinsch balancing in place (a diagonal similarity by powers of 2, so the
/// eigenvalues are unchanged and no rounding is introduced): scales row and column `i` until
/// their norms are within a factor of 2 of each other.
///
/// Why not nalgebra's `balance_parlett_reinsch`: it squares the norms, so an entry near 1e160
/// (or a subnormal one) overflows or underflows them, and its `while` loops then never end
/// (`inf / 2 = inf`): `tdyn analyze --ke 1e300` spun forever in it. Here the norms are not
/// squared, each scaling is a bounded number of steps, and the sweeps are capped: a matrix
/// that would need more is left as balanced as it got (balancing only improves accuracy; the
/// eigenvalues are the same either way).
///
/// Returns the diagonal `d` of the similarity: the result is `D^-1 A D` (entry `(i, j)`
/// multiplied by `d_j / d_i`), exactly, since every factor is a power of 2.
pub(crate) fn balance(m: &mut DMatrix<f64>) -> Vec<f64> {
    const RADIX: f64 = 2.0;
    // 2^±1100 covers every ratio of finite doubles; 100 sweeps is far more than real
    // matrices need (LAPACK's gebal typically converges in a handful).
    const MAX_STEPS: usize = 1100;
    const MAX_SWEEPS: usize = 100;
    const MAX_SCALE: f64 = 2.037035976334486e90; // 2^300
    const MIN_SCALE: f64 = 1.0 / MAX_SCALE;
    let n = m.nrows();
    let mut d = vec![1.0; n];
    for _ in 0..MAX_SWEEPS {
        let mut converged = true;
        for i in 0..n {
            // Off-diagonal 1-norms (the diagonal is invariant under the similarity).
            let (mut c, mut r) = (0.0f64, 0.0f64);
            for j in 0..n {
                if j != i {
                    c += m[(j, i)].abs();
                    r += m[(i, j)].abs();
                }
            }
            if !(c.is_finite() && r.is_finite()) || c == 0.0 || r == 0.0 {
                continue;
            }
            let sum = c + r;
            let mut f = 1.0f64;
            let mut steps = 0;
            while c < r / RADIX && steps < MAX_STEPS {
                c *= RADIX;
                r /= RADIX;
                f *= RADIX;
                steps += 1;
            }
            while c >= r * RADIX && steps < MAX_STEPS {
                c /= RADIX;
                r *= RADIX;
                f /= RADIX;
                steps += 1;
            }
            // Keep every accumulated factor within 2^±300: a matrix that needs more (entries
            // 1e180 apart) gains nothing from balancing, and a scale beyond that could
            // overflow when a caller undoes the similarity.
            let total = d[i] * f;
            if c + r < 0.95 * sum && (MIN_SCALE..=MAX_SCALE).contains(&total) {
                converged = false;
                d[i] *= f;
                for j in 0..n {
                    m[(j, i)] *= f;
                    m[(i, j)] /= f;
                }
            }
        }
        if converged {
            break;
        }
    }
    d
}

impl Add for &Poly {
    type Output = Poly;
    fn add(self, q: &Poly) -> Poly {
        Poly::add(self, q)
    }
}

impl Sub for &Poly {
    type Output = Poly;
    fn sub(self, q: &Poly) -> Poly {
        Poly::sub(self, q)
    }
}

impl Mul for &Poly {
    type Output = Poly;
    fn mul(self, q: &Poly) -> Poly {
        Poly::mul(self, q)
    }
}

impl Neg for &Poly {
    type Output = Poly;
    fn neg(self) -> Poly {
        self.scale(-1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sorted(mut r: Vec<C64>) -> Vec<C64> {
        r.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
        r
    }

    #[test]
    fn poly_order_conventions_round_trip() {
        let p = Poly::from_highest_first(&[0.0, 1.0, 160.0, 0.0]);
        assert_eq!(p.degree(), Some(2));
        assert_eq!(p.ascending(), &[0.0, 160.0, 1.0]);
        assert_eq!(p.highest_first(), vec![1.0, 160.0, 0.0]);
        assert_eq!(p.zeros_at_origin(), 1);
        assert_eq!(Poly::zero().highest_first(), vec![0.0]);
        assert_eq!(Poly::zero().degree(), None);
    }

    #[test]
    fn poly_arithmetic_matches_hand_results() {
        let g = Poly::from_highest_first(&[1.0, 40.0, 400.0]);
        let d = Poly::from_highest_first(&[1.0, 160.0, 0.0]);
        let n = Poly::from_highest_first(&[0.064, 2.56, 25.6]);
        let q = &(&g * &d) + &n.scale(1e6);
        let want = [1.0, 200.0, 70800.0, 2_624_000.0, 25_600_000.0];
        for (a, b) in q.highest_first().iter().zip(want) {
            assert!((a - b).abs() <= 1e-9 * b.abs(), "{a} vs {b}");
        }
        assert_eq!(g.derivative().highest_first(), vec![2.0, 40.0]);
        assert_eq!((&g - &g).degree(), None);
        assert_eq!((-&g).leading(), -1.0);
        let v = g.eval(C64::new(0.0, 20.0));
        assert!((v - C64::new(0.0, 800.0)).norm() < 1e-12);
        assert_eq!(g.eval_real(-20.0), 0.0);
    }

    #[test]
    fn roots_of_paper_characteristic_polynomial() {
        let q = Poly::from_highest_first(&[1.0, 200.0, 70800.0, 2_624_000.0, 25_600_000.0]);
        let r = sorted(q.roots().unwrap());
        let want = sorted(vec![
            C64::new(-20.0, 0.0),
            C64::new(-20.0, 0.0),
            C64::new(-80.0, 240.0),
            C64::new(-80.0, -240.0),
        ]);
        for (a, b) in r.iter().zip(&want) {
            // The double root at -20 is sensitive (~sqrt(eps)); the pair is not.
            assert!((a - b).norm() <= 1e-6 * b.norm(), "{a} vs {b}");
        }
    }

    #[test]
    fn roots_at_origin_are_exact() {
        let p = Poly::from_highest_first(&[2.0, 6.0, 0.0, 0.0]);
        let r = sorted(p.roots().unwrap());
        assert_eq!(r.iter().filter(|z| **z == C64::new(0.0, 0.0)).count(), 2);
        assert_eq!(r[0], C64::new(-3.0, 0.0));
        assert_eq!(Poly::constant(3.0).roots().unwrap(), vec![]);
        assert_eq!(Poly::zero().roots(), Err(PolyError::ZeroPolynomial));
    }

    #[test]
    fn roots_spread_over_many_decades() {
        let want = [-0.01, -1.0, -100.0, -1e4, -1e6];
        let roots: Vec<C64> = want.iter().map(|&r| C64::new(r, 0.0)).collect();
        let p = Poly::from_roots(&roots).unwrap();
        let got = sorted(p.roots().unwrap());
        for (g, w) in got.iter().rev().zip(want) {
            assert!((g.re - w).abs() <= 1e-9 * w.abs(), "{g} vs {w}");
        }
    }

    #[test]
    fn from_roots_needs_conjugates() {
        let p = Poly::from_roots(&[C64::new(-80.0, 240.0), C64::new(-80.0, -240.0)]).unwrap();
        assert_eq!(p.highest_first(), vec![1.0, 160.0, 64000.0]);
        let e = Poly::from_roots(&[C64::new(-80.0, 240.0)]).unwrap_err();
        assert!(matches!(e, PolyError::UnpairedComplexRoot { .. }));
        assert!(e.to_string().contains("conjugate"));
    }

    #[test]
    fn non_finite_coefficients_are_refused() {
        let e = Poly::try_from_highest_first(&[1.0, f64::NAN]).unwrap_err();
        assert!(e.to_string().contains("coefficient 1"));
        let p = Poly::from_highest_first(&[1.0, f64::INFINITY]);
        assert!(matches!(p.roots(), Err(PolyError::NonFinite { .. })));
    }

    #[test]
    fn div_rem_recovers_factors() {
        let a = Poly::from_highest_first(&[1.0, 3.0, 2.0]);
        let b = Poly::from_highest_first(&[2.0, 0.0, 5.0, 1.0]);
        let (q, r) = (&a * &b).add(&Poly::constant(7.0)).div_rem(&a).unwrap();
        assert_eq!(q, b);
        assert_eq!(r.highest_first(), vec![7.0]);
        assert!(a.div_rem(&Poly::zero()).is_none());
        let (q, r) = Poly::constant(3.0).div_rem(&a).unwrap();
        assert!(q.is_zero());
        assert_eq!(r, Poly::constant(3.0));
    }

    /// Regression: nalgebra's balancing squared the norms and looped forever once they
    /// overflowed (`tdyn analyze --ke 1e300`, `tdyn design --kp 1e-300` never returned).
    #[test]
    fn eigenvalues_of_extreme_matrices_return() {
        for scale in [1e300, 1e-300, 1e160, 1e-170] {
            let m =
                DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -scale, -1.0, -2.0]);
            let _ = eigenvalues(m);
            let p = Poly::from_highest_first(&[1.0, 200.0, 70800.0, 2_624_000.0, scale]);
            let _ = p.roots();
        }
        // Balancing keeps the eigenvalues of an ordinary badly scaled matrix.
        let m = DMatrix::from_row_slice(2, 2, &[0.0, 1e-6, -1e6, 0.0]);
        let mut ev = eigenvalues(m).unwrap();
        ev.sort_by(|a, b| a.im.total_cmp(&b.im));
        assert!((ev[0] - C64::new(0.0, -1.0)).norm() < 1e-12, "{ev:?}");
        assert!((ev[1] - C64::new(0.0, 1.0)).norm() < 1e-12, "{ev:?}");
    }

    #[test]
    fn trimmed_drops_negligible_leading_terms() {
        let p = Poly::from_highest_first(&[1e-20, 1.0, 2.0]);
        assert_eq!(p.degree(), Some(2));
        assert_eq!(p.trimmed(1e-12).degree(), Some(1));
    }
}
