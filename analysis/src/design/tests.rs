use super::*;
use crate::contact::{AxisSpec, ContactLoop, Tracking};

fn c(re: f64, im: f64) -> C64 {
    C64::new(re, im)
}

fn paper_request() -> DesignRequest {
    DesignRequest {
        kp: 400.0,
        kv: 40.0,
        env: Environment::spring(1e6),
        mode: DesignMode::Force,
        k: 2,
        m: 2,
        roots: vec![
            c(-20.0, 0.0),
            c(-20.0, 0.0),
            c(-80.0, 240.0),
            c(-80.0, -240.0),
        ],
    }
}

fn close(got: &[f64], want: &[f64], rel: f64) -> bool {
    got.len() == want.len()
        && got.iter().zip(want).all(|(g, w)| {
            (g - w).abs() <= rel * w.abs().max(1e-300) || (*w == 0.0 && g.abs() < 1e-300)
        })
}

#[test]
fn design_reproduces_eq19() {
    let d = design(&paper_request()).unwrap();
    eprintln!(
        "Eq. 19 design: num {:?} den {:?}, root error {:.2e}, coefficient residual {:.2e}",
        d.num, d.den, d.max_root_error, d.coefficient_residual
    );
    assert!(close(&d.num, &[0.064, 2.56, 25.6], 1e-9), "{:?}", d.num);
    assert_eq!(d.den.len(), 3);
    assert!(close(&d.den[..2], &[1.0, 160.0], 1e-9), "{:?}", d.den);
    assert_eq!(d.den[2], 0.0, "force mode: A_k is exactly 0");
    assert!(
        close(
            &d.characteristic,
            &[1.0, 200.0, 70800.0, 2_624_000.0, 25_600_000.0],
            1e-9
        ),
        "{:?}",
        d.characteristic
    );
    assert_eq!(d.lead, 1.0);
    assert!(d.max_root_error < 1e-6);
}

/// Designs, then checks the result independently through [`ContactLoop`].
fn check(req: &DesignRequest) -> f64 {
    let d = design(req).unwrap_or_else(|e| panic!("{req:?}: {e}"));
    let axis = AxisSpec::new(req.kp, req.kv, &d.num, &d.den);
    let l = ContactLoop::new(&axis, &req.env).unwrap();
    assert!(l.is_stable_continuous().unwrap());
    let want_mode = match req.mode {
        DesignMode::Force => Tracking::Force,
        DesignMode::Position => Tracking::Position,
    };
    assert_eq!(l.tracking(), want_mode);
    // Recompute the roots from scratch and match them against the request.
    let got = l.continuous_roots().unwrap();
    let (_, err, allowed) = match_roots(&req.roots, &got);
    assert!(err <= allowed, "{req:?}: {err}");
    err
}

#[test]
fn design_other_roots_orders_and_environments() {
    let envs = [
        Environment::spring(1e6),
        Environment::spring(2e3),
        Environment {
            me_kg: 0.0,
            ce_ns_per_m: 500.0,
            ke_n_per_m: 1e5,
        },
        Environment {
            me_kg: 2.0,
            ce_ns_per_m: 100.0,
            ke_n_per_m: 5e5,
        },
        Environment {
            me_kg: 0.3,
            ce_ns_per_m: 0.0,
            ke_n_per_m: 1e6,
        },
    ];
    // k + 2 roots drawn from a stable, distinct set.
    let pool = [
        c(-30.0, 0.0),
        c(-60.0, 80.0),
        c(-60.0, -80.0),
        c(-15.0, 0.0),
        c(-200.0, 0.0),
        c(-45.0, 20.0),
        c(-45.0, -20.0),
        c(-120.0, 0.0),
    ];
    let mut worst = 0.0f64;
    for env in envs {
        for mode in [DesignMode::Force, DesignMode::Position] {
            for k in 2..=6 {
                let roots = pool[..k + 2].to_vec();
                // Keep conjugates together when truncating.
                let roots = if roots.last().unwrap().im > 0.0 {
                    let mut r = pool[..k + 1].to_vec();
                    r.push(c(-300.0, 0.0));
                    r
                } else {
                    roots
                };
                let req = DesignRequest {
                    kp: 400.0,
                    kv: 40.0,
                    env,
                    mode,
                    k,
                    m: 2,
                    roots,
                };
                worst = worst.max(check(&req));
            }
        }
    }
    eprintln!(
        "worst recomputed-root error over 50 designs (k = 2..6, 5 environments, both modes): {worst:.2e}"
    );
    assert!(worst < 1e-6);
}

#[test]
fn design_position_mode_has_zero_at_origin() {
    let req = DesignRequest {
        mode: DesignMode::Position,
        roots: vec![
            c(-30.0, 0.0),
            c(-40.0, 0.0),
            c(-80.0, 240.0),
            c(-80.0, -240.0),
        ],
        ..paper_request()
    };
    let d = design(&req).unwrap();
    assert_eq!(*d.num.last().unwrap(), 0.0);
    assert!(d.den.last().unwrap().abs() > 0.0);
    eprintln!(
        "position-mode design for the paper's roots: num {:?} den {:?}",
        d.num, d.den
    );
    check(&req);
}

#[test]
fn design_with_mass_folds_leading_coefficient() {
    let req = DesignRequest {
        env: Environment {
            me_kg: 1.5,
            ce_ns_per_m: 50.0,
            ke_n_per_m: 1e6,
        },
        ..paper_request()
    };
    let d = design(&req).unwrap();
    assert!((d.lead - (1.0 + 1.5 * d.num[0])).abs() < 1e-12);
    assert!(d.lead != 1.0);
    check(&req);
}

#[test]
fn design_refuses_wrong_root_count() {
    let mut req = paper_request();
    req.roots.pop();
    let e = design(&req).unwrap_err();
    assert_eq!(
        e,
        DesignError::WrongRootCount {
            k: 2,
            m: 2,
            want: 4,
            got: 3
        }
    );
    assert!(e.to_string().contains("exactly 4 roots"));
}

#[test]
fn design_refuses_unpaired_complex_root() {
    let mut req = paper_request();
    req.roots[3] = c(-80.0, -200.0);
    let e = design(&req).unwrap_err();
    assert!(matches!(e, DesignError::UnpairedComplexRoot { .. }), "{e}");
    assert!(e.to_string().contains("conjugate"));
}

#[test]
fn design_refuses_unstable_roots() {
    for bad in [c(0.0, 0.0), c(5.0, 0.0)] {
        let mut req = paper_request();
        req.roots[0] = bad;
        let e = design(&req).unwrap_err();
        assert!(matches!(e, DesignError::UnstableRoot { .. }), "{e}");
    }
    let mut req = paper_request();
    req.roots[2] = c(0.0, 240.0);
    req.roots[3] = c(0.0, -240.0);
    assert!(matches!(
        design(&req),
        Err(DesignError::UnstableRoot { .. })
    ));
}

#[test]
fn design_refuses_improper() {
    let req = DesignRequest {
        k: 2,
        m: 3,
        ..paper_request()
    };
    let e = design(&req).unwrap_err();
    assert_eq!(e, DesignError::Improper { m: 3, k: 2 });
    assert!(e.to_string().contains("m <= k"));
}

#[test]
fn design_refuses_mode_the_orders_cannot_give() {
    let req = DesignRequest {
        mode: DesignMode::Position,
        k: 3,
        m: 0,
        roots: vec![c(-1.0, 0.0); 5],
        ..paper_request()
    };
    let e = design(&req).unwrap_err();
    assert!(matches!(e, DesignError::ModeImpossible { .. }), "{e}");
    let req = DesignRequest {
        mode: DesignMode::Force,
        k: 0,
        m: 0,
        roots: vec![c(-20.0, 0.0); 2],
        ..paper_request()
    };
    let e = design(&req).unwrap_err();
    assert!(matches!(e, DesignError::ModeImpossible { .. }), "{e}");
    assert!(e.to_string().contains("k >= 1"));
}

#[test]
fn design_refuses_order_mismatch_and_says_what_works() {
    for (k, m, kind) in [(3, 3, "underdetermined"), (3, 1, "overdetermined")] {
        let req = DesignRequest {
            k,
            m,
            roots: vec![
                c(-20.0, 0.0),
                c(-30.0, 0.0),
                c(-40.0, 0.0),
                c(-50.0, 0.0),
                c(-60.0, 0.0),
            ],
            ..paper_request()
        };
        let e = design(&req).unwrap_err();
        assert!(matches!(e, DesignError::OrderMismatch { .. }), "{e}");
        let msg = e.to_string();
        assert!(msg.contains(kind) && msg.contains("m = 2"), "{msg}");
    }
}

#[test]
fn design_refuses_singular_system() {
    // No environment stiffness at all: E = 0, the numerator cannot act.
    let req = DesignRequest {
        env: Environment::spring(0.0),
        ..paper_request()
    };
    let e = design(&req).unwrap_err();
    assert!(matches!(e, DesignError::Singular { .. }), "{e}");
    // Position mode without a position gain: G(0) = 0 and s E share the root 0.
    let req = DesignRequest {
        kp: 0.0,
        mode: DesignMode::Position,
        ..paper_request()
    };
    let e = design(&req).unwrap_err();
    assert!(matches!(e, DesignError::Singular { .. }), "{e}");
    assert!(e.to_string().contains("Kp = 0"));
}

#[test]
fn design_refuses_non_coprime_result() {
    // Q = (s + 50) (G s (s + 160) + K_E (0.5 s + 5)): the unique k = 3 solution is
    // D = (s + 50) s (s + 160), N = (s + 50)(0.5 s + 5), with a common root at -50.
    let g = Poly::from_highest_first(&[1.0, 40.0, 400.0]);
    let q1 = &(&g * &Poly::from_highest_first(&[1.0, 160.0, 0.0]))
        + &Poly::from_highest_first(&[0.5e6, 5e6]);
    let mut roots = q1.roots().unwrap();
    roots.push(c(-50.0, 0.0));
    let req = DesignRequest {
        k: 3,
        m: 2,
        roots,
        ..paper_request()
    };
    let e = design(&req).unwrap_err();
    let DesignError::NotCoprime { re, .. } = e else {
        panic!("{e}")
    };
    assert!((re + 50.0).abs() < 1e-6, "{re}");
    assert!(e.to_string().contains("not coprime"));
}

#[test]
fn design_refuses_bad_numbers() {
    let mut req = paper_request();
    req.roots[0] = c(f64::NAN, 0.0);
    assert!(matches!(
        design(&req),
        Err(DesignError::BadInput { what: "root", .. })
    ));
    let req = DesignRequest {
        env: Environment::spring(-1.0),
        ..paper_request()
    };
    assert!(matches!(
        design(&req),
        Err(DesignError::BadInput { what: "K_E", .. })
    ));
    let req = DesignRequest {
        kv: f64::INFINITY,
        ..paper_request()
    };
    assert!(matches!(
        design(&req),
        Err(DesignError::BadInput { what: "Kv", .. })
    ));
}

#[test]
fn parse_roots_reads_user_syntax() {
    let r = parse_roots("-20,-20,-80+240j,-80-240j").unwrap();
    assert_eq!(r, paper_request().roots);
    let r = parse_roots(" -1e2 , 3j, -j, -1.5e-1-2.5e+1i ").unwrap();
    assert_eq!(
        r,
        vec![c(-100.0, 0.0), c(0.0, 3.0), c(0.0, -1.0), c(-0.15, -25.0)]
    );
    assert!(parse_roots("-20,abc").unwrap_err().contains("abc"));
}

#[test]
fn design_refuses_vanishing_numerator() {
    // Position mode with the paper's roots: Q = G (s^2 + 160 s + 64000), so N = 0 solves it.
    let req = DesignRequest {
        mode: DesignMode::Position,
        ..paper_request()
    };
    let e = design(&req).unwrap_err();
    assert_eq!(e, DesignError::NumeratorVanishes);
    assert!(e.to_string().contains("H = 0"));
}

#[test]
fn design_serializes_roots_as_pairs() {
    let d = design(&paper_request()).unwrap();
    let v = serde_json::to_value(&d).unwrap();
    assert_eq!(v["roots"].as_array().unwrap().len(), 4);
    assert_eq!(v["roots"][0].as_array().unwrap().len(), 2);
    let req: DesignRequest =
        serde_json::from_str(&serde_json::to_string(&paper_request()).unwrap()).unwrap();
    assert_eq!(req, paper_request());
}
