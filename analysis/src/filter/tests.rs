use super::*;

const T: f64 = 1e-3;
const EQ19_NUM: [f64; 3] = [0.064, 2.56, 25.6];
const EQ19_DEN: [f64; 3] = [1.0, 160.0, 0.0];

/// Exact continuous step response of Eq. 19's H_z: partial fractions of
/// (0.064 s^2 + 2.56 s + 25.6) / (s^2 (s + 160)) = 0.015/s + 0.16/s^2 + 0.049/(s + 160).
fn eq19_step(t: f64) -> f64 {
    0.015 + 0.16 * t + 0.049 * (-160.0 * t).exp()
}

/// Continuous step response of n/d with distinct poles, none at the origin:
/// y(t) = H(0) + sum_i n(p_i) / (p_i d'(p_i)) exp(p_i t).
fn step_by_residues(n: &Poly, d: &Poly, t: f64) -> f64 {
    let dd = d.derivative();
    let h0 = n.coeff(0) / d.coeff(0);
    let sum: C64 = d
        .roots()
        .unwrap()
        .iter()
        .map(|&p| n.eval(p) / (p * dd.eval(p)) * (p * t).exp())
        .sum();
    h0 + sum.re
}

fn run_step(f: &mut SosFilter, samples: usize) -> Vec<f64> {
    (0..samples).map(|_| f.step(1.0)).collect()
}

fn c(re: f64, im: f64) -> C64 {
    C64::new(re, im)
}

/// The sixth-order test compensator: poles from 1 to 2000 rad/s, four zeros.
fn sixth_order() -> (Poly, Poly) {
    let poles = [
        c(-1.0, 0.0),
        c(-8.0, 0.0),
        c(-40.0, 60.0),
        c(-40.0, -60.0),
        c(-300.0, 0.0),
        c(-2000.0, 0.0),
    ];
    let zeros = [
        c(-3.0, 0.0),
        c(-25.0, 0.0),
        c(-150.0, 100.0),
        c(-150.0, -100.0),
    ];
    let d = Poly::from_roots(&poles).unwrap();
    // Scale for a DC gain of 1e-3 m/N-ish, like a force compensator.
    let n = Poly::from_roots(&zeros)
        .unwrap()
        .scale(1e-3 * d.coeff(0) / 3.0 / 25.0 / 32500.0);
    (n, d)
}

#[test]
fn discretization_serde_names_and_default() {
    assert_eq!(Discretization::default(), Discretization::Tustin);
    assert_eq!(
        serde_json::to_string(&Discretization::Zoh).unwrap(),
        "\"zoh\""
    );
    let m: Discretization = serde_json::from_str("\"tustin\"").unwrap();
    assert_eq!(m, Discretization::Tustin);
    assert!(serde_json::from_str::<Discretization>("\"euler\"").is_err());
}

#[test]
fn tustin_eq19_step_matches_continuous() {
    let mut f = SosFilter::design(&EQ19_NUM, &EQ19_DEN, T, Discretization::Tustin).unwrap();
    assert_eq!(f.order(), 2);
    assert!(!f.is_zero());
    assert_eq!(f.dc_gain(), f64::INFINITY);
    let y = run_step(&mut f, 1001);
    // Tustin treats the step as the trapezoid of its samples, so it reads the input as having
    // switched on at t = -T/2: compare with the continuous response half a sample later. What
    // remains is the bilinear map's own O((wT)^2) error on the fast 160 rad/s mode.
    let err_half = (0..1001)
        .map(|k| (y[k] - eq19_step((k as f64 + 0.5) * T)).abs())
        .fold(0.0, f64::max);
    let err_plain = (0..1001)
        .map(|k| (y[k] - eq19_step(k as f64 * T)).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "Tustin Eq.19 step over 1 s: max |err| {err_plain:.3e} vs y(kT), {err_half:.3e} vs y(kT + T/2); final {}",
        y[1000]
    );
    // Measured: 3.55e-3 vs y(kT) (all of it at the first samples: the feedthrough of the
    // discrete filter is H(2/T) = 0.0605, not H(inf) = 0.064), 1.38e-4 vs y(kT + T/2) (0.3 %
    // of the 0.049 amplitude of the fast mode: -160 rad/s maps to 0.85185, not e^-0.16 =
    // 0.85214). After the fast mode has gone (t >= 50 ms) the two agree to rounding.
    assert!(err_half < 2e-4, "{err_half}");
    assert!(err_plain < 4e-3, "{err_plain}");
    let err_late = (50..1001)
        .map(|k| (y[k] - eq19_step((k as f64 + 0.5) * T)).abs())
        .fold(0.0, f64::max);
    eprintln!("  after 50 ms: {err_late:.3e}");
    assert!(err_late < 1e-6, "{err_late}");
    // Direct feedthrough kept: the very first output answers the very first input.
    let s = H_at(&EQ19_NUM, &EQ19_DEN, c(2.0 / T, 0.0)).re;
    assert!((y[0] - s).abs() < 1e-12, "{} vs H(2/T) = {s}", y[0]);
}

#[allow(non_snake_case)]
fn H_at(num: &[f64], den: &[f64], s: C64) -> C64 {
    Poly::from_highest_first(num).eval(s) / Poly::from_highest_first(den).eval(s)
}

#[test]
fn zoh_eq19_step_equals_continuous_samples() {
    let mut f = SosFilter::design(&EQ19_NUM, &EQ19_DEN, T, Discretization::Zoh).unwrap();
    assert_eq!(f.order(), 2);
    let y = run_step(&mut f, 1001);
    let err = (0..1001)
        .map(|k| (y[k] - eq19_step(k as f64 * T)).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "ZOH Eq.19 step over 1 s: max |err| {err:.3e} (final {})",
        y[1000]
    );
    // ZOH is step invariant: equal at the samples up to rounding.
    assert!(err < 1e-12, "{err}");
    assert!((y[0] - 0.064).abs() < 1e-14, "feedthrough {}", y[0]);
}

#[test]
fn zoh_first_order_matches_textbook() {
    // 5 / (2 s + 100) = 2.5 / (s + 50), written with leading zeros and a non-monic den.
    let f = SosFilter::design(&[0.0, 0.0, 5.0], &[2.0, 100.0], T, Discretization::Zoh).unwrap();
    let (a, k) = (50.0f64, 2.5);
    let e = (-a * T).exp();
    // Textbook: Z{ZOH 1/(s+a)} = (1 - e^{-aT}) / a / (z - e^{-aT}).
    let s = f.sections();
    assert_eq!(s.len(), 1);
    let b1 = f.gain() * s[0].b[1];
    assert_eq!(f.gain() * s[0].b[0], 0.0);
    assert!((b1 - k * (1.0 - e) / a).abs() < 1e-15, "{b1}");
    assert!((s[0].a[0] + e).abs() < 1e-15);
    assert_eq!((s[0].a[1], s[0].b[2]), (0.0, 0.0));
    assert!((f.dc_gain() - k / a).abs() < 1e-15);
}

#[test]
fn zoh_third_order_step_invariant() {
    // Repeated pole and relative degree 3: 1 / (s + 5)^3, step response known in closed form.
    let mut f =
        SosFilter::design(&[1.0], &[1.0, 15.0, 75.0, 125.0], T, Discretization::Zoh).unwrap();
    let y = run_step(&mut f, 2000);
    let exact = |t: f64| (1.0 - (-5.0 * t).exp() * (1.0 + 5.0 * t + 12.5 * t * t)) / 125.0;
    let err = (0..2000)
        .map(|k| (y[k] - exact(k as f64 * T)).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "ZOH 1/(s+5)^3 step: max |err| {err:.3e} (final {:.6e})",
        y[1999]
    );
    assert!(err < 1e-14 / 125.0 * 1e3, "{err}");
}

#[test]
fn sixth_order_zoh_step_invariant() {
    let (n, d) = sixth_order();
    let mut f = SosFilter::design(
        &n.highest_first(),
        &d.highest_first(),
        T,
        Discretization::Zoh,
    )
    .unwrap();
    assert_eq!(f.order(), 6);
    assert_eq!(f.sections().len(), 3);
    let y = run_step(&mut f, 5000);
    let h0 = n.coeff(0) / d.coeff(0);
    let err = (0..5000)
        .map(|k| (y[k] - step_by_residues(&n, &d, k as f64 * T)).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "ZOH 6th order step over 5 s: max |err| {:.3e} relative to DC {h0:.3e}",
        err / h0
    );
    assert!(err < 1e-9 * h0, "{}", err / h0);
}

/// Multiplies the sections out into one numerator and one denominator in `w = z^-1`, as a
/// direct-form realization would store them.
fn direct_form(f: &SosFilter) -> (Poly, Poly) {
    let mut num = Poly::constant(f.gain());
    let mut den = Poly::constant(1.0);
    for s in f.sections() {
        num = num.mul(&Poly::from_ascending(s.b.to_vec()));
        den = den.mul(&Poly::from_ascending(vec![1.0, s.a[0], s.a[1]]));
    }
    (num, den)
}

#[test]
fn sixth_order_sos_keeps_digits_direct_form_loses() {
    let (n, d) = sixth_order();
    let f = SosFilter::design(
        &n.highest_first(),
        &d.highest_first(),
        T,
        Discretization::Tustin,
    )
    .unwrap();
    let (dnum, dden) = direct_form(&f);
    let mut worst_sos = 0.0f64;
    let mut worst_df = 0.0f64;
    for w in [0.0, 0.3, 1.0, 3.0, 10.0, 30.0] {
        // Tustin is exact at the pre-warped frequency: H_d(e^{jwT}) = H(j (2/T) tan(wT/2)).
        let wa = 2.0 / T * (0.5 * w * T).tan();
        let want = n.eval(c(0.0, wa)) / d.eval(c(0.0, wa));
        let sos = f.frequency_response(w);
        let zi = C64::from_polar(1.0, -w * T);
        let df = dnum.eval(zi) / dden.eval(zi);
        let (e_sos, e_df) = (
            (sos - want).norm() / want.norm(),
            (df - want).norm() / want.norm(),
        );
        // And against the unwarped continuous response: the warping error is ~(wT)^2/12.
        let cont = n.eval(c(0.0, w)) / d.eval(c(0.0, w));
        let e_cont = (sos - cont).norm() / cont.norm();
        eprintln!(
            "w = {w:5.1} rad/s: rel err SOS {e_sos:.2e}, direct form {e_df:.2e}, SOS vs H(jw) {e_cont:.2e}"
        );
        assert!(e_cont < 1e-3 * (w * T / 0.03).powi(2) + 1e-11, "{e_cont}");
        worst_sos = worst_sos.max(e_sos);
        worst_df = worst_df.max(e_df);
    }
    assert!(worst_sos < 1e-11, "SOS lost digits: {worst_sos}");
    // The direct form loses several digits at low frequency, where its denominator's
    // coefficients nearly cancel.
    assert!(
        worst_df > 1e3 * worst_sos,
        "direct form {worst_df} vs SOS {worst_sos}"
    );
}

#[test]
fn design_accepts_leading_zeros_and_normalizes() {
    let a = SosFilter::design(&EQ19_NUM, &EQ19_DEN, T, Discretization::Tustin).unwrap();
    let b = SosFilter::design(
        &[0.0, 0.128, 5.12, 51.2],
        &[0.0, 2.0, 320.0, 0.0],
        T,
        Discretization::Tustin,
    )
    .unwrap();
    for w in [0.5, 5.0, 50.0] {
        let (ra, rb) = (a.frequency_response(w), b.frequency_response(w));
        assert!((ra - rb).norm() < 1e-13 * ra.norm());
    }
}

#[test]
fn zero_numerator_is_h_zero() {
    for num in [&[0.0, 0.0][..], &[][..]] {
        let mut f = SosFilter::design(num, &[1.0, 160.0, 0.0], T, Discretization::Zoh).unwrap();
        assert!(f.is_zero());
        assert_eq!(f.order(), 0);
        assert_eq!(f.step(3.0), 0.0);
    }
    let mut z = SosFilter::zero();
    assert!(z.is_zero());
    assert_eq!(z.step(1.0), 0.0);
    assert_eq!(z.step(f64::NAN), 0.0);
    assert_eq!(z.dc_gain(), 0.0);
    assert_eq!(SosFilter::default(), SosFilter::zero());
}

#[test]
fn constant_h_is_a_gain() {
    let mut f = SosFilter::design(&[3.0], &[2.0], T, Discretization::Tustin).unwrap();
    assert_eq!(f.order(), 0);
    assert_eq!(f.step(2.0), 3.0);
    assert_eq!(f.dc_gain(), 1.5);
}

#[test]
fn reset_clears_state() {
    let mut f = SosFilter::design(&EQ19_NUM, &EQ19_DEN, T, Discretization::Tustin).unwrap();
    let first = f.step(1.0);
    for _ in 0..100 {
        f.step(1.0);
    }
    f.reset();
    assert_eq!(f.step(1.0), first);
    f.step(f64::NAN);
    assert!(!f.state_is_finite());
    f.reset();
    assert!(f.state_is_finite());
}

#[test]
fn position_mode_zero_at_origin_stays_exact() {
    // H = (s^2 + 10 s) / (s^2 + 30 s + 200): a zero at s = 0, DC gain 0.
    for method in [Discretization::Tustin, Discretization::Zoh] {
        let mut f = SosFilter::design(&[1.0, 10.0, 0.0], &[1.0, 30.0, 200.0], T, method).unwrap();
        assert_eq!(f.dc_gain(), 0.0);
        // The zero sits exactly at z = 1 (ZOH snaps the eigenvalue there), so the realized
        // DC gain is 0 up to the rounding of the section coefficients.
        assert!(f.eval_z(c(1.0, 0.0)).norm() < 1e-15, "{method:?}");
        // After 6 s the transients (slowest e^{-10 t}) are below 1e-26.
        let y = run_step(&mut f, 6000);
        eprintln!("{method:?}: step response after 6 s {:.2e}", y[5999]);
        // What is left is the rounding of the running recursion (measured 3.4e-14 for
        // Tustin), against a high-frequency gain of 1.
        assert!(y[5999].abs() < 1e-12, "{method:?}: {}", y[5999]);
    }
}

#[test]
fn rejects_empty_denominator() {
    let e = SosFilter::design(&[1.0], &[], T, Discretization::Tustin).unwrap_err();
    assert_eq!(e, FilterError::EmptyDenominator);
    assert!(e.to_string().contains("den = [1, 160, 0]"));
}

#[test]
fn rejects_zero_denominator() {
    let e = SosFilter::design(&[1.0], &[0.0, 0.0], T, Discretization::Tustin).unwrap_err();
    assert_eq!(e, FilterError::ZeroDenominator);
    assert!(e.to_string().contains("leading coefficient is 0"));
}

#[test]
fn rejects_improper() {
    let e = SosFilter::design(
        &[1.0, 2.0, 3.0, 4.0],
        &[1.0, 160.0, 0.0],
        T,
        Discretization::Zoh,
    )
    .unwrap_err();
    assert_eq!(e, FilterError::Improper { m: 3, k: 2 });
    assert!(
        e.to_string()
            .starts_with("H must be proper: numerator degree m=3 exceeds denominator degree k=2")
    );
}

#[test]
fn rejects_non_finite_coefficients() {
    let e =
        SosFilter::design(&[1.0, f64::NAN], &[1.0, 2.0], T, Discretization::Tustin).unwrap_err();
    assert!(matches!(
        e,
        FilterError::NonFinite {
            part: "numerator",
            index: 1,
            ..
        }
    ));
    let e =
        SosFilter::design(&[1.0], &[f64::INFINITY, 2.0], T, Discretization::Tustin).unwrap_err();
    assert!(matches!(
        e,
        FilterError::NonFinite {
            part: "denominator",
            index: 0,
            ..
        }
    ));
    assert!(e.to_string().contains("finite"));
}

#[test]
fn rejects_order_above_max() {
    let den = vec![1.0; MAX_FILTER_ORDER + 2];
    let e = SosFilter::design(&[1.0], &den, T, Discretization::Tustin).unwrap_err();
    assert_eq!(e, FilterError::OrderTooHigh { k: 13, max: 12 });
    // Leading zeros do not count towards the order.
    let mut den = vec![0.0; 3];
    den.extend(vec![1.0; MAX_FILTER_ORDER + 1]);
    let f = SosFilter::design(&[1.0], &den, T, Discretization::Tustin).unwrap();
    assert_eq!(f.order(), 12);
}

#[test]
fn rejects_bad_period() {
    for p in [0.0, -1e-3, f64::NAN, f64::INFINITY] {
        let e = SosFilter::design(&EQ19_NUM, &EQ19_DEN, p, Discretization::Tustin).unwrap_err();
        assert!(matches!(e, FilterError::BadPeriod { .. }), "{p}");
        assert!(e.to_string().contains("> 0 s"));
    }
}

#[test]
fn rejects_tustin_pole_at_two_over_t() {
    // 1 / (s - 2000) at T = 1 ms: the pole is exactly at 2/T.
    let e = SosFilter::design(&[1.0], &[1.0, -2000.0], T, Discretization::Tustin).unwrap_err();
    assert!(matches!(
        e,
        FilterError::TustinSingular { what: "pole", .. }
    ));
    assert!(SosFilter::design(&[1.0], &[1.0, -2000.0], T, Discretization::Zoh).is_ok());
}

#[test]
fn twelfth_order_designs_and_is_stable() {
    // Butterworth-like ring of 12 poles at 300 rad/s plus a pole at the origin would be 13;
    // 12 poles spread 1..3000 rad/s, both methods.
    let mut roots = Vec::new();
    for i in 0..6 {
        let wn = 1.0 * 3000f64.powf(i as f64 / 5.0);
        let th = 0.3 + 0.2 * i as f64;
        roots.push(c(-wn * th.cos(), wn * th.sin()));
        roots.push(c(-wn * th.cos(), -wn * th.sin()));
    }
    let d = Poly::from_roots(&roots).unwrap();
    let n = Poly::constant(d.coeff(0));
    for method in [Discretization::Tustin, Discretization::Zoh] {
        let mut f = SosFilter::design(&n.highest_first(), &d.highest_first(), T, method).unwrap();
        assert_eq!(f.order(), 12);
        assert_eq!(f.sections().len(), 6);
        assert!((f.eval_z(c(1.0, 0.0)).re - 1.0).abs() < 1e-9, "{method:?}");
        let y = run_step(&mut f, 20000);
        assert!((y[19999] - 1.0).abs() < 1e-6, "{method:?}: {}", y[19999]);
    }
}

#[test]
fn state_space_matches_running_filter() {
    let (n, d) = sixth_order();
    for method in [Discretization::Tustin, Discretization::Zoh] {
        let mut f = SosFilter::design(&n.highest_first(), &d.highest_first(), T, method).unwrap();
        let ss = f.state_space();
        assert_eq!(ss.a.nrows(), 6);
        let mut x = DVector::zeros(6);
        for k in 0..300 {
            let u = ((k as f64) * 0.05).sin();
            let y_ss = ss.c.dot(&x) + ss.d * u;
            x = &ss.a * &x + &ss.b * u;
            let y = f.step(u);
            assert!(
                (y - y_ss).abs() < 1e-12 * (1.0 + y.abs()),
                "{method:?} k={k}"
            );
        }
    }
    // First-order sections contribute one state, H = 0 none.
    let f = SosFilter::design(&[1.0], &[1.0, 3.0, 2.0, 0.0], T, Discretization::Tustin).unwrap();
    assert_eq!(f.state_space().a.nrows(), 3);
    assert_eq!(SosFilter::zero().state_space().a.nrows(), 0);
}
