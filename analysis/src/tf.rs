//! Rational transfer functions `T(s) = num(s) / den(s)` of continuous time: frequency
//! response, poles and zeros, DC value, peak gain (H-infinity norm), and cancellation of
//! common roots.

use crate::poly::{C64, Poly, PolyError};
use serde::Serialize;
use thiserror::Error;

/// Why a transfer function could not be built.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TfError {
    /// The denominator is the zero polynomial.
    #[error("transfer function denominator is zero: give a non-zero denominator polynomial")]
    ZeroDenominator,
    /// A coefficient is NaN or infinite.
    #[error("transfer function coefficients must be finite numbers")]
    NonFinite,
}

/// A rational transfer function of `s`. Not necessarily coprime or proper; see
/// [`TransferFunction::reduce`] and [`TransferFunction::is_proper`].
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    /// Numerator.
    pub num: Poly,
    /// Denominator (never the zero polynomial).
    pub den: Poly,
}

/// Peak gain of `|T(jw)|` over `w >= 0`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PeakGain {
    /// The peak; `None` when unbounded (a pole on the imaginary axis, or an improper `T`
    /// whose gain grows without bound).
    pub value: Option<f64>,
    /// Where the peak is (rad/s); `None` when it is approached only as `w -> infinity`.
    pub peak_rad_s: Option<f64>,
}

impl TransferFunction {
    /// `num / den`; refuses a zero or non-finite denominator and a non-finite numerator.
    pub fn new(num: Poly, den: Poly) -> Result<TransferFunction, TfError> {
        if den.is_zero() {
            return Err(TfError::ZeroDenominator);
        }
        if !(num.is_finite() && den.is_finite()) {
            return Err(TfError::NonFinite);
        }
        Ok(TransferFunction { num, den })
    }

    /// From coefficient lists, highest power first.
    pub fn from_highest_first(num: &[f64], den: &[f64]) -> Result<TransferFunction, TfError> {
        TransferFunction::new(Poly::from_highest_first(num), Poly::from_highest_first(den))
    }

    /// Value at a complex `s`.
    pub fn eval(&self, s: C64) -> C64 {
        self.num.eval(s) / self.den.eval(s)
    }

    /// Frequency response `T(j w)`.
    pub fn freq_response(&self, w_rad_s: f64) -> C64 {
        self.eval(C64::new(0.0, w_rad_s))
    }

    /// Poles (roots of the denominator, with multiplicity; common roots with the numerator are
    /// not removed, use [`TransferFunction::reduce`] first for that).
    pub fn poles(&self) -> Result<Vec<C64>, PolyError> {
        self.den.roots()
    }

    /// Zeros (roots of the numerator); empty for `T = 0`.
    pub fn zeros(&self) -> Result<Vec<C64>, PolyError> {
        if self.num.is_zero() {
            return Ok(Vec::new());
        }
        self.num.roots()
    }

    /// `deg num <= deg den`.
    pub fn is_proper(&self) -> bool {
        self.num.degree().unwrap_or(0) <= self.den.degree().unwrap_or(0)
    }

    /// DC value `T(0)` as the limit `s -> 0`: `Some(0)` for a zero at the origin, `None` when
    /// unbounded (more poles than zeros at the origin). Roots at the origin are counted
    /// exactly, so a common factor `s` cancels.
    pub fn dc(&self) -> Option<f64> {
        let v = crate::filter::dc_value(&self.num, &self.den);
        v.is_finite().then_some(v)
    }

    /// Cancels roots common to numerator and denominator: exact roots at the origin always,
    /// other roots where a zero and a pole agree within `rel_tol` relative to their size
    /// (conjugate pairs are cancelled together). Returns the reduced function and the
    /// cancelled roots. The division by the common factor is polynomial long division, so
    /// the coefficients of the rest are kept rather than rebuilt from roots.
    pub fn reduce(&self, rel_tol: f64) -> Result<(TransferFunction, Vec<C64>), PolyError> {
        if self.num.is_zero() {
            return Ok((
                TransferFunction {
                    num: Poly::zero(),
                    den: Poly::constant(1.0),
                },
                Vec::new(),
            ));
        }
        let n0 = self.num.zeros_at_origin().min(self.den.zeros_at_origin());
        let (num, den) = (self.num.shift_down(n0), self.den.shift_down(n0));
        let mut cancelled = vec![C64::new(0.0, 0.0); n0];
        let common = common_roots(&num, &den, rel_tol)?;
        if common.is_empty() {
            return Ok((TransferFunction { num, den }, cancelled));
        }
        let factor = Poly::from_roots(&common)?;
        let (Some((qn, _)), Some((qd, _))) = (num.div_rem(&factor), den.div_rem(&factor)) else {
            return Ok((TransferFunction { num, den }, cancelled));
        };
        cancelled.extend(common);
        Ok((TransferFunction { num: qn, den: qd }, cancelled))
    }

    /// True when numerator and denominator share no root (within `rel_tol`, see
    /// [`TransferFunction::reduce`]).
    pub fn is_coprime(&self, rel_tol: f64) -> Result<bool, PolyError> {
        Ok(self.reduce(rel_tol)?.1.is_empty())
    }

    /// The H-infinity norm: the same as [`TransferFunction::peak_gain`].
    pub fn hinf(&self) -> Result<PeakGain, PolyError> {
        self.peak_gain()
    }

    /// Peak of `|T(jw)|` over `w >= 0` and where it is: the H-infinity norm when `T` is
    /// stable (for an unstable `T` this is the L-infinity norm; check stability separately).
    ///
    /// Search: removable singularities are cancelled first; an imaginary-axis pole makes the
    /// peak unbounded (reported at that pole's frequency), as does an improper `T` (at
    /// infinity). Otherwise `|T|` is sampled on a log grid (40 points per decade, from 1e-3
    /// times the smallest to 1e3 times the largest pole or zero magnitude) plus the
    /// frequencies `|Im p|` and `|p|` of every pole, where resonant peaks sit even when they
    /// are too narrow for the grid; the best local maxima are refined by golden-section
    /// search in `log w`, and `w = 0` and `w -> infinity` are compared too.
    pub fn peak_gain(&self) -> Result<PeakGain, PolyError> {
        if self.num.is_zero() {
            return Ok(PeakGain {
                value: Some(0.0),
                peak_rad_s: Some(0.0),
            });
        }
        let (t, _) = self.reduce(1e-9)?;
        if !t.is_proper() {
            return Ok(PeakGain {
                value: None,
                peak_rad_s: None,
            });
        }
        let poles = t.poles()?;
        let zeros = t.zeros()?;
        if let Some(p) = poles
            .iter()
            .find(|p| p.re.abs() <= 1e-12 * p.norm().max(1.0))
        {
            return Ok(PeakGain {
                value: None,
                peak_rad_s: Some(p.im.abs()),
            });
        }
        let mag = |w: f64| t.freq_response(w).norm();
        let sizes: Vec<f64> = poles
            .iter()
            .chain(&zeros)
            .map(|r| r.norm())
            .filter(|&m| m > 0.0)
            .collect();
        let lo = sizes.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = sizes.iter().copied().fold(0.0, f64::max);
        let (lo, hi) = if sizes.is_empty() {
            (1e-3, 1e3)
        } else {
            (lo * 1e-3, hi * 1e3)
        };
        let mut ws: Vec<f64> = Vec::new();
        let decades = (hi / lo).log10();
        let n = (decades * 40.0).ceil().max(2.0) as usize;
        for i in 0..=n {
            ws.push(lo * 10f64.powf(decades * i as f64 / n as f64));
        }
        for p in &poles {
            for w in [p.im.abs(), p.norm()] {
                if w > 0.0 {
                    ws.push(w);
                }
            }
        }
        ws.sort_by(f64::total_cmp);
        ws.dedup();
        let m: Vec<f64> = ws.iter().map(|&w| mag(w)).collect();
        // Local maxima on the grid, best first; refine the best few.
        let mut peaks: Vec<usize> = (0..ws.len())
            .filter(|&i| (i == 0 || m[i] >= m[i - 1]) && (i + 1 == ws.len() || m[i] >= m[i + 1]))
            .collect();
        peaks.sort_by(|&a, &b| m[b].total_cmp(&m[a]));
        peaks.truncate(8);
        let mut best_w = 0.0;
        let mut best = mag(0.0);
        for &i in &peaks {
            let a = ws[i.saturating_sub(1)];
            let b = ws[(i + 1).min(ws.len() - 1)];
            let (w, v) = golden_max(&mag, a, b);
            let (w, v) = if m[i] > v { (ws[i], m[i]) } else { (w, v) };
            if v > best {
                best = v;
                best_w = w;
            }
        }
        // The limit at infinity: |lead ratio| for equal degrees, else 0.
        let at_inf = if t.num.degree() == t.den.degree() {
            (t.num.leading() / t.den.leading()).abs()
        } else {
            0.0
        };
        if at_inf > best * (1.0 + 1e-12) {
            return Ok(PeakGain {
                value: Some(at_inf),
                peak_rad_s: None,
            });
        }
        Ok(PeakGain {
            value: Some(best),
            peak_rad_s: Some(best_w),
        })
    }
}

/// Maximizes `f` on `[a, b]` (positive frequencies) by golden-section search in `log w`.
fn golden_max(f: &impl Fn(f64) -> f64, a: f64, b: f64) -> (f64, f64) {
    if !(a > 0.0 && b > a) {
        return (a, f(a));
    }
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (a.ln(), b.ln());
    let mut x1 = hi - g * (hi - lo);
    let mut x2 = lo + g * (hi - lo);
    let (mut f1, mut f2) = (f(x1.exp()), f(x2.exp()));
    for _ in 0..80 {
        if f1 < f2 {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = f(x2.exp());
        } else {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = f(x1.exp());
        }
        if hi - lo < 1e-12 {
            break;
        }
    }
    if f1 > f2 {
        (x1.exp(), f1)
    } else {
        (x2.exp(), f2)
    }
}

/// Roots shared by `a` and `b` (neither has a root at the origin here), matched greedily
/// within `rel_tol` of their size, closed under conjugation.
fn common_roots(a: &Poly, b: &Poly, rel_tol: f64) -> Result<Vec<C64>, PolyError> {
    if a.degree().unwrap_or(0) == 0 || b.degree().unwrap_or(0) == 0 {
        return Ok(Vec::new());
    }
    let ra = a.roots()?;
    let mut rb = b.roots()?;
    let mut common = Vec::new();
    for z in ra {
        let best = rb
            .iter()
            .enumerate()
            .map(|(i, p)| (i, (z - p).norm()))
            .min_by(|x, y| x.1.total_cmp(&y.1));
        if let Some((i, d)) = best
            && d <= rel_tol * z.norm().max(rb[i].norm())
        {
            common.push(z);
            rb.swap_remove(i);
        }
    }
    // Keep only what pairs up, so the common factor has real coefficients. The zeros come
    // from one real eigenvalue problem, so conjugates among them are exact.
    let paired: Vec<C64> = common
        .iter()
        .copied()
        .filter(|z| z.im == 0.0 || common.contains(&z.conj()))
        .collect();
    Ok(paired)
}

/// Bode magnitude `(w, 20 log10 |T(jw)|)` at `n` log-spaced frequencies from `w_min` to
/// `w_max` (rad/s). Empty when `n == 0` or the range is not `0 < w_min <= w_max` (finite);
/// `n == 1` gives `w_min` only. An exact zero of `T` gives `-inf` dB.
pub fn bode(tf: &TransferFunction, w_min: f64, w_max: f64, n: usize) -> Vec<(f64, f64)> {
    if n == 0 || !(w_min > 0.0 && w_max >= w_min && w_max.is_finite()) {
        return Vec::new();
    }
    let ratio = (w_max / w_min).ln();
    (0..n)
        .map(|i| {
            let w = if n == 1 {
                w_min
            } else {
                w_min * (ratio * i as f64 / (n - 1) as f64).exp()
            };
            (w, 20.0 * tf.freq_response(w).norm().log10())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(num: &[f64], den: &[f64]) -> TransferFunction {
        TransferFunction::from_highest_first(num, den).unwrap()
    }

    #[test]
    fn tf_refuses_zero_denominator() {
        assert_eq!(
            TransferFunction::from_highest_first(&[1.0], &[0.0]),
            Err(TfError::ZeroDenominator)
        );
        assert_eq!(
            TransferFunction::from_highest_first(&[f64::NAN], &[1.0]),
            Err(TfError::NonFinite)
        );
    }

    #[test]
    fn tf_dc_values() {
        assert_eq!(tf(&[2.0], &[1.0, 4.0]).dc(), Some(0.5));
        assert_eq!(tf(&[1.0, 0.0], &[1.0, 4.0]).dc(), Some(0.0));
        assert_eq!(tf(&[1.0], &[1.0, 0.0]).dc(), None);
        // A common factor s cancels exactly.
        assert_eq!(tf(&[3.0, 0.0], &[1.0, 0.0]).dc(), Some(3.0));
        assert_eq!(tf(&[0.0], &[1.0, 0.0]).dc(), Some(0.0));
    }

    #[test]
    fn tf_peak_of_resonance() {
        // w_n = 100, zeta = 0.01: peak 1/(2 zeta sqrt(1 - zeta^2)) at w_n sqrt(1 - 2 zeta^2).
        let z: f64 = 0.01;
        let t = tf(&[1e4], &[1.0, 2.0 * z * 100.0, 1e4]);
        let p = t.peak_gain().unwrap();
        let want = 1.0 / (2.0 * z * (1.0 - z * z).sqrt());
        let want_w = 100.0 * (1.0 - 2.0 * z * z).sqrt();
        assert!((p.value.unwrap() - want).abs() < 1e-9 * want, "{p:?}");
        assert!((p.peak_rad_s.unwrap() - want_w).abs() < 1e-4, "{p:?}");
    }

    #[test]
    fn tf_peak_unbounded_cases() {
        let p = tf(&[1.0], &[1.0, 0.0]).peak_gain().unwrap();
        assert_eq!(
            p,
            PeakGain {
                value: None,
                peak_rad_s: Some(0.0)
            }
        );
        let p = tf(&[1.0], &[1.0, 0.0, 25.0]).peak_gain().unwrap();
        assert_eq!(p.value, None);
        assert!((p.peak_rad_s.unwrap() - 5.0).abs() < 1e-12);
        let p = tf(&[1.0, 0.0, 0.0], &[1.0, 1.0]).peak_gain().unwrap();
        assert_eq!(
            p,
            PeakGain {
                value: None,
                peak_rad_s: None
            }
        );
        // Biproper high-pass: sup at infinity.
        let p = tf(&[2.0, 0.0], &[1.0, 1.0]).peak_gain().unwrap();
        assert_eq!(
            p,
            PeakGain {
                value: Some(2.0),
                peak_rad_s: None
            }
        );
        // A removable pole on the axis does not count.
        let p = tf(&[1.0, 0.0], &[1.0, 3.0, 0.0]).peak_gain().unwrap();
        assert!((p.value.unwrap() - 1.0 / 3.0).abs() < 1e-12, "{p:?}");
        assert_eq!(p.peak_rad_s, Some(0.0));
    }

    #[test]
    fn tf_reduce_cancels_only_common_roots() {
        // (s+1)(s+2)(s^2+2s+5) / ((s+1)(s^2+2s+5)(s+7) s)
        let a = Poly::from_highest_first(&[1.0, 3.0, 2.0]);
        let q = Poly::from_highest_first(&[1.0, 2.0, 5.0]);
        let num = &a * &q;
        let den = &(&Poly::from_highest_first(&[1.0, 1.0]) * &q)
            * &Poly::from_highest_first(&[1.0, 7.0, 0.0]);
        let t = TransferFunction::new(num, den).unwrap();
        assert!(!t.is_coprime(1e-9).unwrap());
        let (r, cancelled) = t.reduce(1e-9).unwrap();
        assert_eq!(cancelled.len(), 3);
        let want = [1.0, 2.0];
        for (g, w) in r.num.highest_first().iter().zip(want) {
            assert!((g - w).abs() < 1e-12);
        }
        let want = [1.0, 7.0, 0.0];
        for (g, w) in r.den.highest_first().iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{:?}", r.den);
        }
        // Near but not within tolerance: kept.
        let t = tf(&[1.0, 1.0 + 1e-6], &[1.0, 1.0]);
        assert!(t.is_coprime(1e-9).unwrap());
        assert!(!t.is_coprime(1e-3).unwrap());
    }

    #[test]
    fn bode_shape_and_guards() {
        let t = tf(&[10.0], &[1.0, 10.0]);
        let b = bode(&t, 0.1, 1000.0, 5);
        assert_eq!(b.len(), 5);
        assert!((b[0].0 - 0.1).abs() < 1e-15 && (b[4].0 - 1000.0).abs() < 1e-9);
        assert!(b[0].1.abs() < 1e-3);
        assert!((b[2].1 + 3.0103).abs() < 1e-3, "{:?}", b[2]);
        assert!((b[4].1 + 40.0).abs() < 1e-2);
        assert!(bode(&t, 0.0, 1.0, 5).is_empty());
        assert!(bode(&t, 2.0, 1.0, 5).is_empty());
        assert_eq!(bode(&t, 1.0, 1.0, 1).len(), 1);
    }
}
