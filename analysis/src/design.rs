//! Pole-placement design of the compensator (paper Sec. 4, Eq. 16).
//!
//! Given `G = s^2 + Kv s + Kp`, `E = M_E s^2 + C_E s + K_E`, the orders `k` (of `D`) and `m`
//! (of `N`), a tracking mode and `k + 2` desired contact roots (monic `Q` with those roots),
//! solve the Diophantine equation
//!
//! ```text
//! G D + E N = c Q,   D = s^k + A_1 s^(k-1) + ... + A_k,   N = B_0 s^m + ... + B_m
//! ```
//!
//! for `A_1..A_k, B_0..B_m`, with `A_k = 0` (force tracking: a pole of `H` at 0) or `B_m = 0`
//! (position tracking: a zero at 0). `c` is the leading coefficient of `G D + E N`: 1, or
//! `1 + M_E B_0` when `m = k` and `M_E != 0`. Because `c` is linear in `B_0`, the whole
//! problem stays linear: one equation per coefficient `s^0 .. s^(k+1)` (the `s^(k+2)` one
//! holds by construction), `k + 2` equations for `k + m` unknowns, so the system is square
//! exactly when `m = 2` (any `k >= 2`). It is then uniquely solvable when `s G` and `E`
//! (force mode) or `G` and `s E` (position mode) are coprime, the classical Sylvester
//! condition; the solver detects the singular cases by SVD rank.
//!
//! The paper's printed Eq. 16 lists the powers as `s^(k-2), s^(k-1), s^k, s^(k-1), ...` and
//! the sum to `k - 2`; with `G D` of degree `k + 2` they must read `s^(k+2), s^(k+1), s^k,
//! s^(k-1), ...` and `sum_{i=0}^{k+2} Q_i s^i`. The coefficients printed for each power agree
//! with that reading, and that is what is solved here (by building the polynomials, not by
//! transcribing Eq. 16).

use crate::contact::Environment;
use crate::poly::{C64, Poly, PolyError, pair_conjugates};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Tracking mode requested from a design.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DesignMode {
    /// `H` gets a pole at the origin (`A_k = 0`): the force error vanishes (Fact 3.1b).
    Force,
    /// `H` gets a zero at the origin (`B_m = 0`): the position error vanishes (Fact 3.1a).
    Position,
}

/// What to design.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignRequest {
    /// Position gain `Kp` (1/s^2).
    pub kp: f64,
    /// Velocity gain `Kv` (1/s).
    pub kv: f64,
    /// The environment the roots are placed for.
    pub env: Environment,
    /// Tracking mode.
    pub mode: DesignMode,
    /// Order of `D` (number of poles of `H`).
    pub k: usize,
    /// Order of `N` (number of zeros of `H`), `m <= k`.
    pub m: usize,
    /// Desired contact roots (rad/s), `k + 2` of them, complex ones in conjugate pairs
    /// (serialized as `[[re, im], ...]`).
    #[serde(with = "crate::poly::pairs")]
    pub roots: Vec<C64>,
}

/// A compensator that meets the request, and the evidence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Design {
    /// Numerator of `H`, highest power first (`B_0 .. B_m`).
    pub num: Vec<f64>,
    /// Denominator of `H`, highest power first, monic (`1, A_1 .. A_k`).
    pub den: Vec<f64>,
    /// `G D + E N`, highest power first (its leading coefficient is `c`).
    pub characteristic: Vec<f64>,
    /// Leading coefficient `c` of `G D + E N` (`1 + M_E B_0` when `m = k`, else 1).
    pub lead: f64,
    /// Roots of `G D + E N` recomputed from the result (rad/s), in the order of the request
    /// (serialized as `[[re, im], ...]`).
    #[serde(with = "crate::poly::pairs")]
    pub roots: Vec<C64>,
    /// Worst `|recomputed - requested| / |requested|` over the roots.
    pub max_root_error: f64,
    /// Worst coefficient mismatch `|G D + E N - c Q|`, relative to the largest coefficient.
    pub coefficient_residual: f64,
}

/// Why a design request was refused. Each message says what to change.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DesignError {
    /// A gain, environment value or root is not a finite number, or the environment is
    /// negative.
    #[error("{what} = {value} is not allowed: {hint}")]
    BadInput {
        /// Which input.
        what: &'static str,
        /// The value.
        value: f64,
        /// What is expected.
        hint: &'static str,
    },
    /// `m > k`: `H` would be improper.
    #[error(
        "H must be proper: numerator order m={m} exceeds denominator order k={k}; choose m <= k"
    )]
    Improper {
        /// Numerator order.
        m: usize,
        /// Denominator order.
        k: usize,
    },
    /// The mode needs a coefficient the orders do not have.
    #[error("{mode:?} tracking needs {need}, which orders k={k}, m={m} cannot give; {fix}")]
    ModeImpossible {
        /// The mode.
        mode: DesignMode,
        /// Denominator order.
        k: usize,
        /// Numerator order.
        m: usize,
        /// What the mode needs.
        need: &'static str,
        /// What to do.
        fix: &'static str,
    },
    /// The number of roots is not `k + 2`.
    #[error(
        "orders k={k}, m={m} give a contact characteristic polynomial G D + E N of degree k+2 = {want}, \
         so give exactly {want} roots (got {got})"
    )]
    WrongRootCount {
        /// Denominator order.
        k: usize,
        /// Numerator order.
        m: usize,
        /// Roots needed.
        want: usize,
        /// Roots given.
        got: usize,
    },
    /// A complex root without its conjugate.
    #[error(
        "complex root {re}{im:+}j has no conjugate {re}{neg_im:+}j: the coefficients of H are real, so \
         complex roots come in conjugate pairs; add the conjugate"
    )]
    UnpairedComplexRoot {
        /// Real part.
        re: f64,
        /// Imaginary part.
        im: f64,
        /// Minus the imaginary part (for the message).
        neg_im: f64,
    },
    /// A root on or right of the imaginary axis.
    #[error(
        "root {re}{im:+}j is not in the open left half-plane: that contact loop would be unstable \
         (or marginally stable); give roots with negative real part"
    )]
    UnstableRoot {
        /// Real part.
        re: f64,
        /// Imaginary part.
        im: f64,
    },
    /// Unknowns and equations do not match for these orders.
    #[error(
        "orders k={k}, m={m} with {mode:?} tracking leave {unknowns} free coefficients for {equations} \
         equations (one per coefficient of G D + E N below the leading one), so the system is {kind}; \
         use m = 2 with any k >= 2 (e.g. k = {suggest_k}, m = 2)"
    )]
    OrderMismatch {
        /// Denominator order.
        k: usize,
        /// Numerator order.
        m: usize,
        /// Mode.
        mode: DesignMode,
        /// Free coefficients.
        unknowns: usize,
        /// Equations.
        equations: usize,
        /// "underdetermined" or "overdetermined".
        kind: &'static str,
        /// A `k` that works.
        suggest_k: usize,
    },
    /// The linear system is singular.
    #[error("the pole-placement equations are singular: {reason}")]
    Singular {
        /// Why, in terms of the inputs.
        reason: String,
    },
    /// `N` and `D` came out with a common root.
    #[error(
        "the solution has N and D sharing the root {re}{im:+}j, so H is not coprime (a hidden mode at a \
         requested root): the requested roots contain a lower-order design; drop that root and lower k, \
         or move it"
    )]
    NotCoprime {
        /// Real part.
        re: f64,
        /// Imaginary part.
        im: f64,
    },
    /// The solution is `N = 0`: the request is `G` times a `D`.
    #[error(
        "the requested roots are the free-motion roots of G plus k others, so the solution is N = 0 \
         (H = 0, a pure position axis) and the other k roots would belong to a filter whose output is \
         never used; move the requested roots off the roots of G, or use H = 0"
    )]
    NumeratorVanishes,
    /// The recomputed roots are not the requested ones.
    #[error(
        "the recomputed roots miss the request by {error:.3e} (relative, allowed {allowed:.1e}): the \
         problem is too ill-conditioned in f64; spread the roots or scale the gains"
    )]
    Verification {
        /// Worst relative error.
        error: f64,
        /// Allowed.
        allowed: f64,
    },
    /// Root finding failed.
    #[error("{0}")]
    Poly(#[from] PolyError),
}

/// Relative tolerance for a common root of `N` and `D`.
const COPRIME_TOL: f64 = 1e-6;

/// Solve Eq. 16 for `H = N / D`. See the module docs for the method.
pub fn design(req: &DesignRequest) -> Result<Design, DesignError> {
    let DesignRequest {
        kp,
        kv,
        env,
        mode,
        k,
        m,
        ..
    } = *req;
    for (what, value) in [("Kp", kp), ("Kv", kv)] {
        if !value.is_finite() {
            return Err(DesignError::BadInput {
                what,
                value,
                hint: "gains must be finite numbers",
            });
        }
    }
    for (what, value) in [
        ("M_E", env.me_kg),
        ("C_E", env.ce_ns_per_m),
        ("K_E", env.ke_n_per_m),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(DesignError::BadInput {
                what,
                value,
                hint: "the environment must be finite and >= 0",
            });
        }
    }
    for r in &req.roots {
        if !(r.re.is_finite() && r.im.is_finite()) {
            return Err(DesignError::BadInput {
                what: "root",
                value: if r.re.is_finite() { r.im } else { r.re },
                hint: "roots must be finite numbers",
            });
        }
    }
    if m > k {
        return Err(DesignError::Improper { m, k });
    }
    match mode {
        DesignMode::Force if k == 0 => {
            return Err(DesignError::ModeImpossible {
                mode,
                k,
                m,
                need: "a pole of H at the origin (A_k = 0)",
                fix: "use k >= 1 (k = 2, m = 2 as in the paper)",
            });
        }
        DesignMode::Position if m == 0 => {
            return Err(DesignError::ModeImpossible {
                mode,
                k,
                m,
                need: "a zero of H at the origin (B_m = 0), and with m = 0 that makes H = 0",
                fix: "use m >= 1 (m = 2)",
            });
        }
        _ => {}
    }
    if req.roots.len() != k + 2 {
        return Err(DesignError::WrongRootCount {
            k,
            m,
            want: k + 2,
            got: req.roots.len(),
        });
    }
    pair_conjugates(&req.roots, 1e-9).map_err(|e| match e {
        PolyError::UnpairedComplexRoot { re, im, neg_im } => {
            DesignError::UnpairedComplexRoot { re, im, neg_im }
        }
        other => DesignError::Poly(other),
    })?;
    if let Some(r) = req.roots.iter().find(|r| r.re >= 0.0) {
        return Err(DesignError::UnstableRoot { re: r.re, im: r.im });
    }
    let unknowns = k + m; // k + m + 1 coefficients minus the one the mode fixes
    let equations = k + 2;
    if unknowns != equations {
        return Err(DesignError::OrderMismatch {
            k,
            m,
            mode,
            unknowns,
            equations,
            kind: if unknowns > equations {
                "underdetermined"
            } else {
                "overdetermined"
            },
            suggest_k: k.max(2),
        });
    }

    let q = Poly::from_roots(&req.roots)?;
    let g = Poly::from_highest_first(&[1.0, kv, kp]);
    let e = env.poly();
    let fold_lead = m == k && env.me_kg != 0.0;
    // Unknown vector: A_1..A_k then B_0..B_m, minus the fixed one.
    let fixed = match mode {
        DesignMode::Force => k - 1,    // A_k
        DesignMode::Position => k + m, // B_m
    };
    let columns: Vec<usize> = (0..=k + m).filter(|&j| j != fixed).collect();
    // Column polynomials: A_i multiplies G s^(k-i); B_i multiplies E s^(m-i), and B_0 also
    // appears in c Q = (1 + M_E B_0) Q when the leading coefficient is folded.
    let column_poly = |j: usize| -> Poly {
        if j < k {
            g.shift_up(k - (j + 1))
        } else {
            let i = j - k;
            let p = e.shift_up(m - i);
            if i == 0 && fold_lead {
                p.sub(&q.scale(env.me_kg))
            } else {
                p
            }
        }
    };
    // Right side: Q - G s^k (the known part moved over), coefficients s^0..s^(k+1).
    let rhs_poly = q.sub(&g.shift_up(k));
    let mut a = DMatrix::<f64>::zeros(equations, unknowns);
    for (col, &j) in columns.iter().enumerate() {
        let p = column_poly(j);
        for row in 0..equations {
            a[(row, col)] = p.coeff(row);
        }
    }
    let b = DVector::<f64>::from_fn(equations, |row, _| rhs_poly.coeff(row));
    let x = solve_scaled(&a, &b, mode)?;

    let mut den_asc = vec![0.0; k + 1];
    den_asc[k] = 1.0;
    let mut num_asc = vec![0.0; m + 1];
    for (col, &j) in columns.iter().enumerate() {
        if j < k {
            den_asc[k - (j + 1)] = x[col];
        } else {
            num_asc[m - (j - k)] = x[col];
        }
    }
    let d = Poly::from_ascending(den_asc);
    let n = Poly::from_ascending(num_asc);

    let gd = &g * &d;
    let en = &e * &n;
    let size = |p: &Poly| p.ascending().iter().fold(0.0f64, |s, v| s.max(v.abs()));
    if size(&en) <= 1e-9 * size(&gd) {
        return Err(DesignError::NumeratorVanishes);
    }
    let char_poly = &gd + &en;
    let lead = char_poly.leading();
    if lead.abs() < 1e-9 {
        return Err(DesignError::Singular {
            reason: format!(
                "the leading coefficient 1 + M_E B_0 of G D + E N vanishes ({lead:.3e}); \
                 change M_E's value in the request or use m < k"
            ),
        });
    }
    check_coprime(&n, &d)?;

    // Verification, twice over: coefficients, then roots.
    let cq = q.scale(lead);
    let scale = cq.ascending().iter().fold(0.0f64, |s, v| s.max(v.abs()));
    let coefficient_residual = (0..=k + 2)
        .map(|i| (char_poly.coeff(i) - cq.coeff(i)).abs())
        .fold(0.0, f64::max)
        / scale;
    let got = char_poly.roots()?;
    let (roots, max_root_error, allowed) = match_roots(&req.roots, &got);
    if max_root_error > allowed || coefficient_residual > 1e-9 {
        return Err(DesignError::Verification {
            error: max_root_error.max(coefficient_residual),
            allowed,
        });
    }
    Ok(Design {
        num: n.highest_first(),
        den: d.highest_first(),
        characteristic: char_poly.highest_first(),
        lead,
        roots,
        max_root_error,
        coefficient_residual,
    })
}

/// Solves `a x = b` with row and column equilibration (the columns span `K_E`-sized and
/// 1-sized entries, the rows span the powers of the roots), refusing a numerically singular
/// system by SVD rank, then one step of iterative refinement.
fn solve_scaled(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    mode: DesignMode,
) -> Result<DVector<f64>, DesignError> {
    let (rows, cols) = a.shape();
    let mut s = a.clone();
    let mut rb = b.clone();
    let mut col_scale = vec![1.0; cols];
    for (j, cs) in col_scale.iter_mut().enumerate() {
        let nrm = s.column(j).norm();
        if nrm > 0.0 {
            *cs = 1.0 / nrm;
            s.column_mut(j).scale_mut(*cs);
        }
    }
    for i in 0..rows {
        let nrm = s.row(i).norm();
        if nrm > 0.0 {
            s.row_mut(i).scale_mut(1.0 / nrm);
            rb[i] /= nrm;
        }
    }
    let svd = s.clone().svd(true, true);
    let sv = &svd.singular_values;
    let (smax, smin) = (sv.max(), sv.min());
    if smin.is_nan() || smin <= 1e-12 * smax {
        let why = match mode {
            DesignMode::Force => {
                "s G and E share a root (e.g. K_E = 0, or G and E have a common root), so N and D \
                 cannot be chosen independently; change Kp/Kv or check the environment"
            }
            DesignMode::Position => {
                "G and s E share a root (e.g. Kp = 0, or G and E have a common root), so N and D \
                 cannot be chosen independently; change Kp/Kv or check the environment"
            }
        };
        return Err(DesignError::Singular {
            reason: format!(
                "{why} (condition number {:.1e})",
                smax / smin.max(f64::MIN_POSITIVE)
            ),
        });
    }
    let mut y = svd.solve(&rb, 0.0).map_err(|m| DesignError::Singular {
        reason: m.to_string(),
    })?;
    // One refinement step against the scaled system.
    let r = &rb - &s * &y;
    if let Ok(dy) = svd.solve(&r, 0.0) {
        y += dy;
    }
    Ok(DVector::from_fn(cols, |j, _| y[j] * col_scale[j]))
}

/// Refuses `N`, `D` with a common root (relative [`COPRIME_TOL`]). The root at the origin is
/// compared exactly.
fn check_coprime(n: &Poly, d: &Poly) -> Result<(), DesignError> {
    if n.zeros_at_origin() > 0 && d.zeros_at_origin() > 0 {
        return Err(DesignError::NotCoprime { re: 0.0, im: 0.0 });
    }
    if n.degree().unwrap_or(0) == 0 || d.degree().unwrap_or(0) == 0 {
        return Ok(());
    }
    let zn = n.roots()?;
    let zd = d.roots()?;
    for z in &zn {
        for p in &zd {
            if (z - p).norm() <= COPRIME_TOL * z.norm().max(p.norm()) {
                return Err(DesignError::NotCoprime { re: p.re, im: p.im });
            }
        }
    }
    Ok(())
}

/// Matches recomputed roots to the requested ones (greedy nearest). Returns them in request
/// order, the worst relative error, and the allowed error: `1e-6`, widened for roots of
/// multiplicity `mu >= 3` to `10 (16 eps)^(1/mu)`, the inherent sensitivity of a
/// `mu`-fold root to rounding of the coefficients (a double root is still within 1e-6).
fn match_roots(want: &[C64], got: &[C64]) -> (Vec<C64>, f64, f64) {
    let mut left = got.to_vec();
    let mut out = Vec::with_capacity(want.len());
    let mut worst = 0.0f64;
    let mut allowed = 1e-6f64;
    for w in want {
        let mu = want
            .iter()
            .filter(|v| (*v - w).norm() <= 1e-9 * w.norm())
            .count();
        let tol = if mu >= 3 {
            (10.0 * (16.0 * f64::EPSILON).powf(1.0 / mu as f64)).max(1e-6)
        } else {
            1e-6
        };
        allowed = allowed.max(tol);
        let best = left
            .iter()
            .enumerate()
            .map(|(i, g)| (i, (g - w).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((i, d)) => {
                out.push(left.swap_remove(i));
                worst = worst.max(d / w.norm());
            }
            None => worst = f64::INFINITY,
        }
    }
    (out, worst, allowed)
}

/// Parses a list of roots as users type them: `"-20,-20,-80+240j,-80-240j"` (also `i` for
/// the imaginary unit, spaces allowed, `j` alone means `1j`).
pub fn parse_roots(text: &str) -> Result<Vec<C64>, String> {
    text.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(parse_complex)
        .collect()
}

fn parse_complex(s: &str) -> Result<C64, String> {
    let t: String = s.chars().filter(|c| !c.is_whitespace()).collect();
    let bad = || format!("cannot read root {s:?}: write it like -20, -80+240j or -80-240j");
    let num = |x: &str| -> Result<f64, String> {
        match x {
            "" | "+" => Ok(1.0),
            "-" => Ok(-1.0),
            _ => x.parse::<f64>().map_err(|_| bad()),
        }
    };
    let Some(body) = t.strip_suffix(['j', 'i']) else {
        return t
            .parse::<f64>()
            .map(|re| C64::new(re, 0.0))
            .map_err(|_| bad());
    };
    // Split at the last sign that is not at the start and not an exponent's.
    let bytes = body.as_bytes();
    let split = (1..bytes.len())
        .rev()
        .find(|&i| (bytes[i] == b'+' || bytes[i] == b'-') && !matches!(bytes[i - 1], b'e' | b'E'));
    let (re, im) = match split {
        Some(i) => (
            body[..i].parse::<f64>().map_err(|_| bad())?,
            num(&body[i..])?,
        ),
        None => (0.0, num(body)?),
    };
    if re.is_finite() && im.is_finite() {
        Ok(C64::new(re, im))
    } else {
        Err(bad())
    }
}

#[cfg(test)]
mod tests;
