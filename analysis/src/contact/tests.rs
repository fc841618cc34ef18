use super::*;

const T: f64 = 1e-3;

fn paper_axis() -> AxisSpec {
    AxisSpec::new(400.0, 40.0, &[0.064, 2.56, 25.6], &[1.0, 160.0, 0.0])
}

fn paper_loop() -> ContactLoop {
    ContactLoop::new(&paper_axis(), &Environment::spring(1e6)).unwrap()
}

fn c(re: f64, im: f64) -> C64 {
    C64::new(re, im)
}

fn paper_roots() -> Vec<C64> {
    vec![
        c(-20.0, 0.0),
        c(-20.0, 0.0),
        c(-80.0, 240.0),
        c(-80.0, -240.0),
    ]
}

/// Greedy nearest matching; returns the worst |got - want| / |want|.
fn worst_match(got: &[C64], want: &[C64]) -> f64 {
    assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
    let mut left = got.to_vec();
    want.iter()
        .map(|w| {
            let (i, d) = left
                .iter()
                .enumerate()
                .map(|(i, g)| (i, (g - w).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            left.swap_remove(i);
            d / w.norm().max(1e-300)
        })
        .fold(0.0, f64::max)
}

#[test]
fn paper_characteristic_polynomial_and_roots() {
    let l = paper_loop();
    let q = l.characteristic().highest_first();
    let want = [1.0, 200.0, 70800.0, 2_624_000.0, 25_600_000.0];
    for (a, b) in q.iter().zip(want) {
        assert!((a - b).abs() <= 1e-12 * b, "{q:?}");
    }
    let err = worst_match(&l.continuous_roots().unwrap(), &paper_roots());
    eprintln!("paper contact roots: worst relative error {err:.2e}");
    assert!(err < 1e-6);
    let free = l.free_roots().unwrap();
    assert!(worst_match(&free, &[c(-20.0, 0.0), c(-20.0, 0.0)]) < 1e-6);
    assert!(l.is_stable_continuous().unwrap());
    assert!(l.is_stable_free().unwrap());
    assert_eq!(l.tracking(), Tracking::Force);
}

#[test]
fn sensitivities_fact_3_1_force_pole_at_origin() {
    let s = paper_loop().sensitivities();
    assert_eq!(s.s_fx.dc(), Some(0.0));
    assert_eq!(s.s_ff.dc(), Some(0.0));
    // The position errors do not vanish: x_e settles at -fd / K_E-ish values.
    assert!((s.s_xx.dc().unwrap() - 1.0).abs() < 1e-12);
    assert!((s.s_xf.dc().unwrap() + 1e-6).abs() < 1e-15);
}

#[test]
fn sensitivities_fact_3_1_position_zero_at_origin() {
    // H = 0.01 s / (s + 100): a zero at the origin.
    let axis = AxisSpec::new(400.0, 40.0, &[0.01, 0.0], &[1.0, 100.0]);
    let l = ContactLoop::new(&axis, &Environment::spring(1e4)).unwrap();
    assert_eq!(l.tracking(), Tracking::Position);
    let s = l.sensitivities();
    assert_eq!(s.s_xx.dc(), Some(0.0));
    assert_eq!(s.s_xf.dc(), Some(0.0));
    assert!(s.s_ff.dc().unwrap() > 0.0);
    assert!(s.s_fx.dc().unwrap() < 0.0);
    assert!(l.is_stable_continuous().unwrap());
}

#[test]
fn sensitivities_satisfy_eq7() {
    // Eq. 7: f_e = E x_e - E (xd - x0) + (fd - f0), so S_fx = E (S_xx - 1) and
    // S_ff = 1 + E S_xf; and Eq. 2: G x_e = -H f_e, so G S_xx = -H S_fx, G S_xf = -H S_ff.
    let env = Environment {
        me_kg: 2.0,
        ce_ns_per_m: 300.0,
        ke_n_per_m: 5e4,
    };
    let l = ContactLoop::new(&paper_axis(), &env).unwrap();
    let s = l.sensitivities();
    for p in [c(0.3, 1.0), c(-5.0, 50.0), c(0.0, 700.0)] {
        let (e, g, h) = (l.e().eval(p), l.g().eval(p), l.h().eval(p));
        let (xx, xf, fx, ff) = (
            s.s_xx.eval(p),
            s.s_xf.eval(p),
            s.s_fx.eval(p),
            s.s_ff.eval(p),
        );
        let tol = 1e-12 * (1.0 + fx.norm());
        assert!((fx - e * (xx - 1.0)).norm() < tol, "{p}");
        assert!(
            (ff - (e * xf + 1.0)).norm() < 1e-12 * (1.0 + ff.norm()),
            "{p}"
        );
        assert!((g * xx + h * fx).norm() < 1e-9 * (g * xx).norm(), "{p}");
        assert!((g * xf + h * ff).norm() < 1e-9 * (g * xf).norm(), "{p}");
    }
}

#[test]
fn tracking_none_and_position_axis() {
    let axis = AxisSpec::new(400.0, 40.0, &[0.05], &[1.0, 100.0]);
    let l = ContactLoop::new(&axis, &Environment::spring(1e5)).unwrap();
    assert_eq!(l.tracking(), Tracking::None);
    // Common factor s cancels before counting.
    let axis = AxisSpec::new(400.0, 40.0, &[0.05, 0.0], &[1.0, 100.0, 0.0]);
    let l = ContactLoop::new(&axis, &Environment::spring(1e5)).unwrap();
    assert_eq!(l.tracking(), Tracking::None);
    // H = 0: pure position axis.
    let l = ContactLoop::new(
        &AxisSpec::position_only(400.0, 40.0),
        &Environment::spring(1e6),
    )
    .unwrap();
    assert!(l.is_position_axis());
    assert_eq!(l.tracking(), Tracking::Position);
    assert_eq!(l.characteristic(), *l.g());
    let s = l.sensitivities();
    assert!(s.s_xx.num.is_zero() && s.s_xf.num.is_zero());
}

#[test]
fn discrete_paper_loop_near_continuous_and_stable() {
    let l = paper_loop();
    for method in [Discretization::Tustin, Discretization::Zoh] {
        let z = l.discrete_poles(T, method, 0).unwrap();
        assert_eq!(z.len(), 4);
        let want: Vec<C64> = paper_roots().iter().map(|s| (s * T).exp()).collect();
        let err = worst_match(&z, &want);
        let mags: Vec<f64> = z.iter().map(|p| p.norm()).collect();
        eprintln!(
            "{method:?} 1 kHz: poles {z:?}, |z| {mags:?}, worst rel. distance to exp(sT) {err:.2e}"
        );
        assert!(err < 0.03, "{err}");
        assert!(l.is_stable_discrete(T, method, 0).unwrap());
        // One extra sample of delay adds a pole near the origin and stays stable.
        let z = l.discrete_poles(T, method, 1).unwrap();
        assert_eq!(z.len(), 5);
        let small = z.iter().map(|p| p.norm()).fold(f64::INFINITY, f64::min);
        eprintln!("{method:?} 1 kHz + 1 sample: smallest |z| {small:.3e}");
        assert!(small < 0.1);
        assert!(l.is_stable_discrete(T, method, 1).unwrap());
        // At 100 Hz the stiff contact is far beyond the sample rate.
        let z = l.discrete_poles(1e-2, method, 0).unwrap();
        let rho = z.iter().map(|p| p.norm()).fold(0.0, f64::max);
        eprintln!("{method:?} 100 Hz: spectral radius {rho:.3}");
        assert!(!l.is_stable_discrete(1e-2, method, 0).unwrap());
    }
}

#[test]
fn discrete_loop_converges_to_continuous() {
    // With mass and damping too: as T -> 0 the sampled loop's poles approach exp(s T) of the
    // roots of G D + E N, plus the M_E state's pole near z = -M_E D_h.
    let env = Environment {
        me_kg: 0.5,
        ce_ns_per_m: 200.0,
        ke_n_per_m: 2e5,
    };
    // Kv = 50 so that no root is double: a double root splits by O(sqrt(T)) under any
    // perturbation of order T (with the paper's G it splits -20 into -19.98 +- 0.61j at
    // T = 10 us), which would hide the convergence.
    let axis = AxisSpec {
        kv: 50.0,
        ..paper_axis()
    };
    let l = ContactLoop::new(&axis, &env).unwrap();
    let s = l.continuous_roots().unwrap();
    let err_at = |t: f64| {
        let z = l.discrete_poles(t, Discretization::Zoh, 0).unwrap();
        assert_eq!(z.len(), 5);
        // Map back s = ln(z) / T, dropping the pole of the held acceleration (z near -M_E D_h).
        let mut back: Vec<C64> = z.iter().map(|p| p.ln() / t).collect();
        back.sort_by(|a, b| a.norm().total_cmp(&b.norm()));
        back.pop();
        worst_match(&back, &s)
    };
    let (e5, e6) = (err_at(1e-5), err_at(1e-6));
    eprintln!(
        "M_E = 0.5 kg, C_E = 200: worst relative root error {e5:.2e} at T = 10 us, {e6:.2e} at 1 us"
    );
    // First order in T, as a one-sample delay should be.
    assert!(e5 < 2e-3 && e6 < 2e-4 && e6 < e5 / 5.0, "{e5} {e6}");
}

#[test]
fn stiffness_bounds() {
    let l = paper_loop();
    let kc = l.max_stable_ke_continuous().unwrap();
    eprintln!("paper continuous K_E bound: {kc:?}");
    assert_eq!(kc, StiffnessBound::Unbounded);
    let kd = l
        .max_stable_ke_discrete(T, Discretization::Tustin, 0)
        .unwrap();
    eprintln!("paper discrete K_E bound at 1 kHz (Tustin): {kd:?}");
    let StiffnessBound::Max(k) = kd else {
        panic!("{kd:?}")
    };
    assert!(k > 1e6);
    assert!(
        l.with_ke(k * 0.999)
            .is_stable_discrete(T, Discretization::Tustin, 0)
            .unwrap()
    );
    assert!(
        !l.with_ke(k * 1.001)
            .is_stable_discrete(T, Discretization::Tustin, 0)
            .unwrap()
    );
    // From an unstable start the search walks down to the stable range.
    let kd2 = l
        .with_ke(1e10)
        .max_stable_ke_discrete(T, Discretization::Tustin, 0)
        .unwrap();
    let StiffnessBound::Max(k2) = kd2 else {
        panic!("{kd2:?}")
    };
    assert!((k2 / k - 1.0).abs() < 1e-6, "{k2} vs {k}");
    // A position axis does not care about the environment.
    let p = ContactLoop::new(
        &AxisSpec::position_only(400.0, 40.0),
        &Environment::spring(1e6),
    )
    .unwrap();
    assert_eq!(
        p.max_stable_ke_discrete(T, Discretization::Tustin, 0)
            .unwrap(),
        StiffnessBound::Unbounded
    );
    assert_eq!(StiffnessBound::Unbounded.as_option(), None);
    assert_eq!(StiffnessBound::NeverStable.as_option(), Some(0.0));
}

#[test]
fn step_response_matches_closed_form() {
    // x / fd = N / Q = 0.064 / (s^2 + 160 s + 64000) after the (s + 20)^2 cancels.
    let l = paper_loop();
    let r = l
        .step_response(StepInput::ForceDesired, -100.0, 0.2, 2001)
        .unwrap();
    let wd = 240.0;
    let exact = |t: f64| {
        -100.0 * 0.064 / 64000.0
            * (1.0 - (-80.0 * t).exp() * ((wd * t).cos() + 80.0 / wd * (wd * t).sin()))
    };
    let err = r
        .t_s
        .iter()
        .zip(&r.x_m)
        .map(|(&t, &x)| (x - exact(t)).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "contact step x(t): max |err| {err:.2e} m (final {:.6e})",
        r.x_m[2000]
    );
    assert!(err < 1e-12, "{err}");
    // Force tracking: fs -> fd.
    // (the last of the e^{-80 t} transient: 1e-5 N at 0.2 s)
    assert!((r.f_n[2000] + 100.0).abs() < 1e-4, "{}", r.f_n[2000]);
    assert_eq!(r.f_n[0], 0.0);
    // A step of the surface: the force error returns to zero (S_fx(0) = 0).
    let r = l
        .step_response(StepInput::SurfacePosition, 1e-3, 1.0, 1001)
        .unwrap();
    assert!(r.f_n[1000].abs() < 1e-3, "{}", r.f_n[1000]);
    assert!((r.x_m[1000] - 1e-3).abs() < 1e-9);
    assert!(
        l.step_response(StepInput::ForceDesired, 1.0, 0.0, 10)
            .is_err()
    );
}

#[test]
fn contact_loop_refuses_bad_input() {
    let e = ContactLoop::new(
        &AxisSpec::position_only(f64::NAN, 1.0),
        &Environment::default(),
    )
    .unwrap_err();
    assert!(matches!(e, AnalysisError::NonFiniteGain { name: "Kp", .. }));
    let e = ContactLoop::new(&paper_axis(), &Environment::spring(-1.0)).unwrap_err();
    assert!(matches!(
        e,
        AnalysisError::BadEnvironment { name: "K_E", .. }
    ));
    assert!(e.to_string().contains(">= 0"));
    let bad = AxisSpec::new(1.0, 1.0, &[1.0, 0.0, 0.0], &[1.0, 1.0]);
    let e = ContactLoop::new(&bad, &Environment::default()).unwrap_err();
    assert_eq!(
        e,
        AnalysisError::Filter(FilterError::Improper { m: 2, k: 1 })
    );
    let e = paper_loop()
        .discrete_poles(0.0, Discretization::Tustin, 0)
        .unwrap_err();
    assert!(matches!(
        e,
        AnalysisError::Filter(FilterError::BadPeriod { .. })
    ));
}
