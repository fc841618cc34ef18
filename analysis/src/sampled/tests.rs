use std::collections::VecDeque;

use super::*;
use crate::contact::{AxisSpec, StiffnessBound};

const T: f64 = 1e-3;

fn paper_axis() -> AxisSpec {
    AxisSpec::new(400.0, 40.0, &[0.064, 2.56, 25.6], &[1.0, 160.0, 0.0])
}

/// `1 / (J M^-1 J^T)_zz` of the paper arm (links 2 m, centroids at 1 m, 10 kg, m l^2 / 12)
/// at the task's contact pose (2.05, 0), elbow up, written out from the textbook two-link
/// formulas here rather than taken from the model crate.
fn paper_m_eff() -> f64 {
    let (l, lc, m, i) = (2.0f64, 1.0f64, 10.0f64, 10.0 * 4.0 / 12.0);
    let (y, z) = (2.05f64, 0.0f64);
    let c2 = (y * y + z * z - 2.0 * l * l) / (2.0 * l * l);
    let q2 = -c2.acos();
    let q1 = z.atan2(y) - (l * q2.sin()).atan2(l + l * q2.cos());
    let m11 = m * lc * lc + i + m * (l * l + lc * lc + 2.0 * l * lc * q2.cos()) + i;
    let m12 = m * (lc * lc + l * lc * q2.cos()) + i;
    let m22 = m * lc * lc + i;
    let det = m11 * m22 - m12 * m12;
    let (mi11, mi12, mi22) = (m22 / det, -m12 / det, m11 / det);
    // Row z of J: d/dq of l sin q1 + l sin(q1 + q2).
    let jz = [l * q1.cos() + l * (q1 + q2).cos(), l * (q1 + q2).cos()];
    let mob = jz[0] * (mi11 * jz[0] + mi12 * jz[1]) + jz[1] * (mi12 * jz[0] + mi22 * jz[1]);
    1.0 / mob
}

fn paper_loop(ke: f64) -> ContactLoop {
    ContactLoop::new(&paper_axis(), &Environment::spring(ke)).unwrap()
}

fn lockstep() -> SampledLoop {
    SampledLoop::new(T, Discretization::Tustin, paper_m_eff())
}

fn bound(l: &ContactLoop, lp: &SampledLoop) -> f64 {
    match l.max_stable_ke_sampled(lp, None).unwrap().bound {
        StiffnessBound::Max(k) => k,
        other => panic!("expected a finite bound, got {other:?}"),
    }
}

fn radius(l: &ContactLoop, lp: &SampledLoop) -> f64 {
    l.sampled_verdict(lp).unwrap().spectral_radius
}

#[test]
fn paper_effective_mass_is_6_9_kg() {
    // Independent check of the test's own formula: numpy gave 6.900511176195853 kg.
    assert!(
        (paper_m_eff() - 6.900511176195853).abs() < 1e-9,
        "{}",
        paper_m_eff()
    );
}

/// The bounds the tool reports for the paper's H (issue 7's numbers: the loop is stable at
/// 3e7 N/m without delay, at 1.8e7 but not 3e7 with one sample of torque delay, at 1e6 with
/// two and three).
#[test]
fn paper_bounds_by_torque_and_sensor_delay() {
    let l = paper_loop(1e6);
    let mut by_delay = Vec::new();
    for d in 0..=3 {
        let kt = bound(&l, &lockstep().with_delays(d, 0));
        let ks = bound(&l, &lockstep().with_delays(0, d));
        eprintln!("paper H, delay {d}: torque {kt:.4e} N/m, sensor {ks:.4e} N/m");
        by_delay.push((kt, ks));
    }
    let (k0, _) = by_delay[0];
    // Without delay: the first loss is the thin band below phase = pi (6.70e7..6.81e7).
    let phase0 = (k0 / paper_m_eff()).sqrt() * T;
    assert!(
        (3.10..std::f64::consts::PI).contains(&phase0),
        "phase {phase0} at {k0}"
    );
    assert!(l.with_ke(3e7).sampled_verdict(&lockstep()).unwrap().stable);
    let one = lockstep().with_delays(1, 0);
    assert!(l.with_ke(1.8e7).sampled_verdict(&one).unwrap().stable);
    assert!(!l.with_ke(3e7).sampled_verdict(&one).unwrap().stable);
    for d in [2, 3] {
        assert!(
            l.sampled_verdict(&lockstep().with_delays(d, 0))
                .unwrap()
                .stable
        );
    }
    // Each extra sample lowers the bound; a sensor delay hurts a little less than a torque
    // delay (the position feedback stays fresh).
    for d in 1..=3 {
        assert!(by_delay[d].0 < by_delay[d - 1].0);
        assert!(by_delay[d].1 > by_delay[d].0 && by_delay[d].1 < by_delay[d - 1].1);
    }
    // The bisection brackets the loss: just below is stable, just above is not.
    for (d, &(k, _)) in by_delay.iter().enumerate() {
        let lp = lockstep().with_delays(d, 0);
        assert!(
            l.with_ke(k * (1.0 - 1e-5))
                .sampled_verdict(&lp)
                .unwrap()
                .stable
        );
        assert!(
            !l.with_ke(k * (1.0 + 1e-5))
                .sampled_verdict(&lp)
                .unwrap()
                .stable
        );
    }
}

/// The rigid-arm model of `ContactLoop::discrete_poles` is this model's limit of an infinite
/// effective mass (two independent implementations agree there).
#[test]
fn infinite_effective_mass_is_the_rigid_arm_model() {
    let env = Environment {
        me_kg: 0.5,
        ce_ns_per_m: 150.0,
        ke_n_per_m: 2e6,
    };
    let l = ContactLoop::new(&paper_axis(), &env).unwrap();
    for method in [Discretization::Tustin, Discretization::Zoh] {
        for d in [0, 2] {
            let lp = SampledLoop::new(T, method, f64::INFINITY).with_delays(d, 0);
            let mut new = l.sampled_poles(&lp).unwrap();
            let mut old = l.discrete_poles(T, method, d).unwrap();
            let key = |a: &C64, b: &C64| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im));
            new.sort_by(key);
            old.sort_by(key);
            assert_eq!(new.len(), old.len());
            for (a, b) in new.iter().zip(&old) {
                assert!((a - b).norm() < 1e-9, "{method:?} d={d}: {a} vs {b}");
            }
        }
    }
    // And a huge finite mass approaches it.
    let heavy = SampledLoop::new(T, Discretization::Tustin, 1e9);
    let rigid = SampledLoop::new(T, Discretization::Tustin, f64::INFINITY);
    assert!((radius(&l, &heavy) - radius(&l, &rigid)).abs() < 1e-6);
    // The rigid model's bound for the paper (4.9e6, the number issue 7 disputes) is far below
    // the loop that runs.
    let k_rigid = bound(&paper_loop(1e6), &rigid);
    let k_real = bound(&paper_loop(1e6), &lockstep());
    eprintln!("paper bound: rigid arm {k_rigid:.4e}, m_eff = 6.9 kg {k_real:.4e}");
    assert!((4.8e6..5.0e6).contains(&k_rigid), "{k_rigid}");
    assert!(k_real > 10.0 * k_rigid);
}

/// Between samples the plant is sampled exactly: the transition matrix of the undamped
/// contact mode matches the closed form even at 60 turns per sample.
#[test]
fn contact_mode_sampling_is_exact_at_high_phase() {
    let m = paper_m_eff();
    let l = ContactLoop::new(
        &AxisSpec::position_only(400.0, 40.0),
        &Environment::spring(1.0),
    )
    .unwrap();
    for phase in [0.38, 3.1, 40.0, 380.0] {
        let w = phase / T;
        let ke = m * w * w;
        let model = Model::new(&l, &SampledLoop::new(T, Discretization::Tustin, m)).unwrap();
        let (phi, gamma) = model.plant(&Environment::spring(ke)).unwrap();
        let (s, c) = phase.sin_cos();
        let want_phi = [[c, s / w], [-w * s, c]];
        let want_gamma = [(1.0 - c) / (w * w), s / w];
        for i in 0..2 {
            for j in 0..2 {
                let scale = want_phi[i][j]
                    .abs()
                    .max(if i == 1 && j == 0 { w } else { 1.0 / w });
                assert!(
                    (phi[(i, j)] - want_phi[i][j]).abs() < 1e-9 * scale,
                    "phase {phase}: phi[{i}][{j}] = {} vs {}",
                    phi[(i, j)],
                    want_phi[i][j]
                );
            }
            let scale = if i == 0 { 1.0 / (w * w) } else { 1.0 / w };
            assert!(
                (gamma[i] - want_gamma[i]).abs() < 1e-9 * scale,
                "phase {phase}: gamma[{i}] = {} vs {}",
                gamma[i],
                want_gamma[i]
            );
        }
    }
}

/// An independent time simulation of the loop: fine RK4 of the contact oscillator (with a
/// continuous low-pass when asked) under the held input, the controller's own `SosFilter`
/// stepping `H` (and a force filter), and delay lines as queues. Starts from a 1 um
/// penetration and returns the growth of the state over `samples` periods: max |state|
/// over the last tenth divided by max |state| over the second tenth.
struct TimeSim {
    m: f64,
    env: Environment,
    axis: AxisSpec,
    torque_delay: usize,
    sensor_delay: usize,
    filter: ForceFilter,
    /// Substeps of each period, from its start, over which the previous input is still held
    /// (a torque that takes effect within the period); `None`: the input of the period
    /// throughout.
    switch_substep: Option<usize>,
    /// RK4 substeps per period (`None`: 0.01 rad of the fastest mode, at least 20).
    substeps: Option<usize>,
}

impl TimeSim {
    fn growth(&self, samples: usize) -> f64 {
        let Environment {
            me_kg: me,
            ce_ns_per_m: ce,
            ke_n_per_m: ke,
        } = self.env;
        let m = self.m;
        let mt = m + me;
        let w = (ke / mt).sqrt().max(self.axis.kv);
        let lp_w = match self.filter {
            ForceFilter::FirstOrder { cutoff_rad_s } => cutoff_rad_s,
            ForceFilter::SecondOrder { cutoff_rad_s, .. } => cutoff_rad_s,
            _ => 0.0,
        };
        // RK4 step: 0.01 rad of the fastest mode.
        let substeps = self
            .substeps
            .unwrap_or(((w.max(lp_w) * T / 0.01).ceil() as usize).max(20));
        let h = T / substeps as f64;
        let mut hf =
            SosFilter::design(&self.axis.num, &self.axis.den, T, Discretization::Tustin).unwrap();
        let mut ff = match self.filter {
            ForceFilter::Discrete { filter, .. } => Some(filter),
            _ => None,
        };
        let compensator_only = matches!(
            self.filter,
            ForceFilter::Discrete {
                compensator_only: true,
                ..
            }
        );
        // State: z, zd, l1, l2 (low-pass).
        let mut x = [-1e-6, 0.0, 0.0, 0.0];
        let force = |x: &[f64; 4], r: f64| {
            let zdd = (m * r - ce * x[1] - ke * x[0]) / mt;
            (ke * x[0] + ce * x[1] + me * zdd, zdd)
        };
        let deriv = |x: &[f64; 4], r: f64| -> [f64; 4] {
            let (f, zdd) = force(x, r);
            match self.filter {
                ForceFilter::FirstOrder { cutoff_rad_s: wc } => [x[1], zdd, wc * (f - x[2]), 0.0],
                ForceFilter::SecondOrder {
                    cutoff_rad_s: wc,
                    damping: zeta,
                } => [
                    x[1],
                    zdd,
                    x[3],
                    wc * wc * (f - x[2]) - 2.0 * zeta * wc * x[3],
                ],
                _ => [x[1], zdd, 0.0, 0.0],
            }
        };
        let continuous_lp = matches!(
            self.filter,
            ForceFilter::FirstOrder { .. } | ForceFilter::SecondOrder { .. }
        );
        // Start with steady readings of the initial state.
        let mut r_applied = 0.0;
        let mut r_before: Option<f64> = None;
        let mut sensor: VecDeque<f64> = VecDeque::new();
        let mut torque: VecDeque<f64> = VecDeque::new();
        let mut amp = vec![0.0f64; samples];
        for (k, a_k) in amp.iter_mut().enumerate() {
            let reading = if continuous_lp {
                x[2]
            } else {
                force(&x, r_applied).0
            };
            sensor.push_back(reading);
            let published = if sensor.len() > self.sensor_delay {
                sensor.pop_front().unwrap()
            } else {
                *sensor.front().unwrap()
            };
            let filtered = match &mut ff {
                Some(f) => f.step(published),
                None => published,
            };
            let feed = if compensator_only {
                published
            } else {
                filtered
            };
            let a = -self.axis.kp * x[0] - self.axis.kv * x[1] - hf.step(filtered);
            let r = a + feed / m;
            torque.push_back(r);
            let r_now = if torque.len() > self.torque_delay {
                torque.pop_front().unwrap()
            } else {
                *torque.front().unwrap()
            };
            let switch = self.switch_substep.unwrap_or(0);
            let before = r_before.unwrap_or(r_now);
            for step in 0..substeps {
                let r_now = if step < switch { before } else { r_now };
                let k1 = deriv(&x, r_now);
                let add = |x: &[f64; 4], k: &[f64; 4], s: f64| {
                    [
                        x[0] + s * k[0],
                        x[1] + s * k[1],
                        x[2] + s * k[2],
                        x[3] + s * k[3],
                    ]
                };
                let k2 = deriv(&add(&x, &k1, 0.5 * h), r_now);
                let k3 = deriv(&add(&x, &k2, 0.5 * h), r_now);
                let k4 = deriv(&add(&x, &k3, h), r_now);
                for i in 0..4 {
                    x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
            }
            r_applied = r_now;
            r_before = Some(r_now);
            // Position and velocity in comparable units: z and zd / w.
            *a_k = x[0].abs().max(x[1].abs() / w) + (x[2].abs() / ke.max(1.0));
            let _ = k;
        }
        let tenth = samples / 10;
        let early = amp[tenth..2 * tenth].iter().fold(0.0f64, |a, &b| a.max(b));
        let late = amp[samples - tenth..].iter().fold(0.0f64, |a, &b| a.max(b));
        late / early
    }
}

/// The prediction against the independent time simulation on both sides of each predicted
/// bound: below it the disturbance dies out, above it it grows, and the growth matches the
/// predicted spectral radius.
#[test]
fn time_simulation_agrees_either_side_of_the_bound() {
    let m = paper_m_eff();
    let h2 = SosFilter::design(&[1.0], &[1.0 / 300.0, 1.0], T, Discretization::Tustin).unwrap();
    let cases: Vec<(&str, Environment, usize, usize, ForceFilter)> = vec![
        (
            "torque delay 1",
            Environment::spring(1e6),
            1,
            0,
            ForceFilter::None,
        ),
        (
            "torque delay 2",
            Environment::spring(1e6),
            2,
            0,
            ForceFilter::None,
        ),
        (
            "sensor delay 1",
            Environment::spring(1e6),
            0,
            1,
            ForceFilter::None,
        ),
        (
            "mass and damping, torque delay 1",
            Environment {
                me_kg: 1.0,
                ce_ns_per_m: 200.0,
                ke_n_per_m: 1e6,
            },
            1,
            0,
            ForceFilter::None,
        ),
        (
            "continuous 2nd-order low-pass 2000 rad/s",
            Environment::spring(1e6),
            0,
            0,
            ForceFilter::SecondOrder {
                cutoff_rad_s: 2000.0,
                damping: 0.707,
            },
        ),
        (
            "continuous 1st-order low-pass 3000 rad/s, torque delay 1",
            Environment::spring(1e6),
            1,
            0,
            ForceFilter::FirstOrder {
                cutoff_rad_s: 3000.0,
            },
        ),
        (
            "discrete low-pass 300 rad/s before H only, torque delay 1",
            Environment::spring(1e6),
            1,
            0,
            ForceFilter::Discrete {
                filter: h2,
                compensator_only: true,
            },
        ),
        (
            "discrete low-pass 300 rad/s on the whole law, torque delay 1",
            Environment::spring(1e6),
            1,
            0,
            ForceFilter::Discrete {
                filter: h2,
                compensator_only: false,
            },
        ),
    ];
    let samples = 1500;
    for (name, env, dt, ds, filter) in cases {
        let lp = SampledLoop {
            force_filter: filter,
            ..lockstep().with_delays(dt, ds)
        };
        let l = ContactLoop::new(&paper_axis(), &env).unwrap();
        let b = l.max_stable_ke_sampled(&lp, None).unwrap();
        let StiffnessBound::Max(k) = b.bound else {
            panic!("{name}: expected a finite bound, got {b:?}")
        };
        for (factor, want_stable) in [(0.8, true), (1.25, false)] {
            let ke = k * factor;
            let env_k = Environment {
                ke_n_per_m: ke,
                ..env
            };
            let lk = ContactLoop::new(&paper_axis(), &env_k).unwrap();
            let v = lk.sampled_verdict(&lp).unwrap();
            assert_eq!(v.stable, want_stable, "{name} at {factor} x {k:.4e}");
            let growth = TimeSim {
                m,
                env: env_k,
                axis: paper_axis(),
                torque_delay: dt,
                sensor_delay: ds,
                filter,
                switch_substep: None,
                substeps: None,
            }
            .growth(samples);
            // The ratio of the late to the early window spans 8/10 of the samples.
            let predicted = v.spectral_radius.powf(0.8 * samples as f64);
            eprintln!(
                "{name}: K_E = {ke:.4e} ({factor} x bound {k:.4e}): |z| = {:.5}, \
                 simulated growth {growth:.3e}, predicted {predicted:.3e}",
                v.spectral_radius
            );
            if want_stable {
                assert!(
                    growth < 0.5,
                    "{name}: simulated growth {growth} below the bound"
                );
            } else {
                assert!(
                    growth > 2.0,
                    "{name}: simulated growth {growth} above the bound"
                );
                // Same rate: the per-sample growth agrees within 0.5 % of |z|.
                let per_sample = growth.ln() / (0.8 * samples as f64);
                assert!(
                    (per_sample - v.spectral_radius.ln()).abs() < 5e-3,
                    "{name}: simulated {per_sample} per sample vs ln|z| {}",
                    v.spectral_radius.ln()
                );
            }
        }
    }
}

/// Without delay the first loss of stability is a thin band just below phase = pi where the
/// loop grows by only ~1.5e-4 per sample; the even bands (around 2 pi) grow faster; the
/// simulation sees the growth inside the 2 pi band and none between the bands.
#[test]
fn delay_free_loop_is_unstable_only_in_thin_resonance_bands() {
    let m = paper_m_eff();
    let k_pi = m * (std::f64::consts::PI / T).powi(2);
    let k_2pi = 4.0 * k_pi;
    let l = paper_loop(1e6);
    let at = |ke: f64| l.with_ke(ke).sampled_verdict(&lockstep()).unwrap();
    let below_pi = at(k_pi * 0.99);
    assert!(
        !below_pi.stable && below_pi.spectral_radius < 1.0005,
        "{below_pi:?}"
    );
    assert!(at(k_pi * 1.05).stable);
    let in_2pi = at(k_2pi * 0.995);
    assert!(
        !in_2pi.stable && in_2pi.spectral_radius > 1.001,
        "{in_2pi:?}"
    );
    assert!(at(k_2pi * 1.1).stable && at(1e9).stable);
    for (ke, want_growth) in [(k_2pi * 0.995, true), (k_2pi * 1.1, false)] {
        let growth = TimeSim {
            m,
            env: Environment::spring(ke),
            axis: paper_axis(),
            torque_delay: 0,
            sensor_delay: 0,
            filter: ForceFilter::None,
            switch_substep: None,
            substeps: None,
        }
        .growth(3000);
        eprintln!("no delay, K_E = {ke:.4e}: simulated growth {growth:.3e}");
        assert_eq!(growth > 1.0, want_growth, "K_E = {ke}: growth {growth}");
    }
}

#[test]
fn sampled_loop_refuses_out_of_range_values_naming_them() {
    let l = paper_loop(1e6);
    let cases: Vec<(SampledLoop, &str)> = vec![
        (
            SampledLoop::new(0.0, Discretization::Tustin, 6.9),
            "period_s",
        ),
        (
            SampledLoop::new(f64::NAN, Discretization::Tustin, 6.9),
            "period_s",
        ),
        (
            SampledLoop::new(1e-300, Discretization::Tustin, 6.9),
            "period_s",
        ),
        (
            SampledLoop::new(T, Discretization::Tustin, -1.0),
            "m_eff_kg",
        ),
        (
            SampledLoop::new(T, Discretization::Tustin, f64::NAN),
            "m_eff_kg",
        ),
        (
            SampledLoop::new(T, Discretization::Tustin, 1e-300),
            "m_eff_kg",
        ),
        (lockstep().with_delays(33, 0), "torque_delay_cycles"),
        (lockstep().with_delays(0, 1000), "sensor_delay_cycles"),
        (
            SampledLoop {
                force_filter: ForceFilter::FirstOrder {
                    cutoff_rad_s: f64::INFINITY,
                },
                ..lockstep()
            },
            "cutoff_rad_s",
        ),
        (
            SampledLoop {
                force_filter: ForceFilter::SecondOrder {
                    cutoff_rad_s: 100.0,
                    damping: 0.0,
                },
                ..lockstep()
            },
            "damping",
        ),
    ];
    for (lp, name) in cases {
        let e = l.sampled_verdict(&lp).unwrap_err();
        assert!(e.to_string().contains(name), "{name}: {e}");
        assert!(l.max_stable_ke_sampled(&lp, None).is_err());
    }
    let huge = ContactLoop::new(
        &AxisSpec::position_only(1e300, 40.0),
        &Environment::spring(1e6),
    )
    .unwrap();
    let e = huge.sampled_verdict(&lockstep()).unwrap_err();
    assert!(e.to_string().contains("Kp = 1e300"), "{e}");
}

#[test]
fn stiffness_search_stops_on_the_flag_and_reports_its_limit() {
    let l = paper_loop(1e6);
    let stop = AtomicBool::new(true);
    assert_eq!(
        l.max_stable_ke_sampled(&lockstep(), Some(&stop)),
        Err(AnalysisError::Cancelled)
    );
    // A damped environment: no resonance bands, stable up to the search limit.
    let damped = ContactLoop::new(
        &paper_axis(),
        &Environment {
            ce_ns_per_m: 2000.0,
            ..Environment::spring(1e6)
        },
    )
    .unwrap();
    let t0 = std::time::Instant::now();
    let b = damped.max_stable_ke_sampled(&lockstep(), None).unwrap();
    eprintln!(
        "damped, no delay: {b:?} ({} ms for the full scan)",
        t0.elapsed().as_millis()
    );
    assert_eq!(b.bound, StiffnessBound::Unbounded);
    let k_phase = paper_m_eff() * (MAX_CONTACT_PHASE_RAD / T).powi(2);
    assert_eq!(b.search_max_n_per_m, k_phase.min(KE_SEARCH_MAX));
    // From an unstable start the search walks down to the stable range below.
    let one = lockstep().with_delays(1, 0);
    let k = bound(&l, &one);
    let from_above = bound(&paper_loop(1e8), &one);
    assert!(from_above < 1e8);
    assert!((from_above / k - 1.0).abs() < 1e-5, "{from_above} vs {k}");
}

/// A torque that takes effect within the period (the plant's `arrival` timing, or the
/// lockstep `torque_delay_s`): the exact sampled model with the switch inside the period
/// against the independent time simulation holding the previous input over the first
/// substeps, either side of the bound, at 0.3, 0.5 and 1.5 cycles.
#[test]
fn fractional_torque_delay_agrees_with_time_simulation_either_side_of_the_bound() {
    let m = paper_m_eff();
    let substeps = 400;
    let samples = 1500;
    for (whole, switch) in [(0usize, 120usize), (0, 200), (1, 200)] {
        let delay = whole as f64 + switch as f64 / substeps as f64;
        let lp = lockstep().with_torque_delay(delay);
        assert_eq!(lp.torque_delay_cycles, whole);
        assert!((lp.torque_delay() - delay).abs() < 1e-12);
        let k = bound(&paper_loop(1e6), &lp);
        for (factor, want_stable) in [(0.8, true), (1.25, false)] {
            let ke = k * factor;
            let v = paper_loop(ke).sampled_verdict(&lp).unwrap();
            assert_eq!(v.stable, want_stable, "delay {delay} at {factor} x {k:.4e}");
            let growth = TimeSim {
                m,
                env: Environment::spring(ke),
                axis: paper_axis(),
                torque_delay: whole,
                sensor_delay: 0,
                filter: ForceFilter::None,
                switch_substep: Some(switch),
                substeps: Some(substeps),
            }
            .growth(samples);
            eprintln!(
                "torque delay {delay} cycles: K_E = {ke:.4e} ({factor} x bound {k:.4e}): |z| = {:.5}, simulated growth {growth:.3e}",
                v.spectral_radius
            );
            if want_stable {
                assert!(
                    growth < 0.5,
                    "delay {delay}: growth {growth} below the bound"
                );
            } else {
                assert!(
                    growth > 2.0,
                    "delay {delay}: growth {growth} above the bound"
                );
                let per_sample = growth.ln() / (0.8 * samples as f64);
                assert!(
                    (per_sample - v.spectral_radius.ln()).abs() < 5e-3,
                    "delay {delay}: simulated {per_sample} per sample vs ln|z| {}",
                    v.spectral_radius.ln()
                );
            }
        }
    }
}

/// The fractional model joins the whole-cycle ones: a fraction near 0 is the loop without
/// it, a fraction near 1 the loop with one more whole cycle; the bound falls as the delay
/// grows from 0 to 2 cycles; a fraction out of [0, 1) is refused by name.
#[test]
fn fractional_torque_delay_joins_whole_cycles_and_lowers_the_bound() {
    let l = paper_loop(1.5e7);
    for d in 0..3usize {
        let whole = radius(&l, &lockstep().with_delays(d, 0));
        let just_after = radius(&l, &lockstep().with_torque_delay(d as f64 + 1e-7));
        let next = radius(&l, &lockstep().with_delays(d + 1, 0));
        let just_before = radius(&l, &lockstep().with_torque_delay(d as f64 + 1.0 - 1e-7));
        assert!(
            (whole - just_after).abs() < 1e-5,
            "{d}: {whole} vs {just_after}"
        );
        assert!(
            (next - just_before).abs() < 1e-5,
            "{d}: {next} vs {just_before}"
        );
    }
    let mut last = f64::INFINITY;
    for delay in [0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0] {
        let k = bound(&paper_loop(1e6), &lockstep().with_torque_delay(delay));
        eprintln!("paper H, torque delay {delay} cycles: bound {k:.4e} N/m");
        assert!(k < last, "bound {k:.4e} at {delay} not below {last:.4e}");
        last = k;
    }
    assert_eq!(split_cycles(2.0 - 1e-12), (2, 0.0));
    let bad = SampledLoop {
        torque_delay_fraction: 1.0,
        ..lockstep()
    };
    let err = paper_loop(1e6)
        .sampled_verdict(&bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("torque_delay_fraction"), "{err}");
    let err = paper_loop(1e6)
        .sampled_verdict(&lockstep().with_torque_delay(-0.5))
        .unwrap_err()
        .to_string();
    assert!(err.contains("torque_delay_fraction"), "{err}");
}

/// The sampled step of the desired force: the paper loop settles at f_d (H's integrator)
/// with the delay's lag visible at the start (the force does not move until the torque
/// acts); beyond the bound it grows.
#[test]
fn sampled_step_response_settles_at_the_desired_force_or_grows_beyond_the_bound() {
    let l = paper_loop(1e6);
    for delay in [0.0, 0.5, 1.0, 2.0] {
        let lp = lockstep().with_torque_delay(delay);
        let s = l.sampled_step_response(&lp, -100.0, 1500).unwrap();
        assert_eq!(s.f_n.len(), 1500);
        assert_eq!(s.f_n[0], 0.0, "nothing before the step acts");
        let last = *s.f_n.last().unwrap();
        assert!((last + 100.0).abs() < 0.5, "delay {delay}: ends at {last}");
        // Whole cycles of delay: the force cannot move before the torque acts.
        for k in 0..=(delay.floor() as usize) {
            assert!(
                s.f_n[k].abs() < 1e-9,
                "delay {delay}: f[{k}] = {}",
                s.f_n[k]
            );
        }
    }
    let lp = lockstep().with_torque_delay(1.0);
    let k = bound(&l, &lp);
    let s = paper_loop(1.25 * k)
        .sampled_step_response(&lp, -100.0, 1500)
        .unwrap();
    let late = s.f_n[1400..].iter().fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(late > 1e3, "beyond the bound the step grows: {late}");
}
