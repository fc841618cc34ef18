//! The stability analysis against the loop that runs (issue 7): lockstep `tdyn run`s of the
//! paper's task, with whole cycles of torque delay from the plant's study option, at
//! stiffnesses either side of the bound `tdyn analyze` predicts for that very scenario file.
//!
//! What counts (the task is shortened to the press before the slope, `f_d = -100 N` held):
//! - **settles**: the force is within 0.5 N of `f_d` over the last 0.3 s of the run (the
//!   impact transient is long gone; a stable run here ends within 0.1 N);
//! - **diverges**: a growing contact oscillation that does not die out: with a delay the
//!   linear loop grows at 5 to 7 % a cycle until the tip leaves the surface and bounces (the
//!   unilateral contact and the torque rate limit then bound it), so the force error over the
//!   last 0.3 s stays above 50 N, half of `f_d`. The thin resonance band of the delay-free
//!   loop grows ~1e-4 a cycle: there the criterion is that the error grows over seconds
//!   instead of settling.
//!
//! Measured on this machine (lockstep, the paper's H; `tdyn analyze`'s bounds): torque delay
//! 1: bound 1.967e7 N/m, settled to 0.005 N at 0.8x, 0.95x; sustained 88-310 N oscillation at
//! 1.0x, 1.05x, 1.1x, 1.25x. Torque delay 2: bound 6.38e6 N/m, settled at 0.8x, 0.9x, 0.95x;
//! 99-160 N at 1.0x and above. Torque delay 3: bound 3.04e6 N/m, same picture. No delay: the
//! first loss is the band just below a contact phase of pi per sample (6.70e7-6.81e7 N/m at
//! m_eff = 6.9 kg); at 6.75e7 the error grows from 1 N to 7 N over 3 s, while 3e7, 6e7, 1e8,
//! 3e8 and 1e9 settle (the stiffnesses of issue 7's sweep, which all fall between bands) and
//! 2.7e8 (the band around 2 pi) chatters at 100-300 N.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;
use tdyn_tests::{Csv, Sandbox, edit, paper_scenario, run_with_timeout};

/// Smallest effective tip mass of the paper arm (SPEC section 2 arm, stretched pose): the
/// plant needs `sqrt(K_E / m) h <= 0.1` for its RK4 step `h`.
const PAPER_MIN_TIP_MASS_KG: f64 = 35.0 / 12.0;

/// RK4 substeps per 1 ms period that resolve a contact of stiffness `ke` (the plant's own
/// rule, `omega h <= 0.1`, with 20 % margin), at least the paper's 10.
fn substeps_for(ke: f64) -> u32 {
    let omega = (ke / PAPER_MIN_TIP_MASS_KG).sqrt();
    ((1e-3 * omega / 0.1 * 1.2).ceil() as u32).max(10)
}

/// The paper scenario, lockstep, shortened to `duration_s` of pressing (no slide, no
/// lift-off), against stiffness `ke` with `torque_delay` cycles of the plant's study option;
/// the start-up check is told to let an unstable configuration run (that is the point).
fn scenario(ke: f64, torque_delay: u32, duration_s: f64) -> String {
    let mut text = paper_scenario();
    text = edit(
        &text,
        "duration_s = 6.0",
        &format!("duration_s = {duration_s:?}"),
    );
    text = edit(&text, "clock = \"realtime\"", "clock = \"lockstep\"");
    text = edit(
        &text,
        "substeps = 10 ",
        &format!("substeps = {} ", substeps_for(ke)),
    );
    text = edit(
        &text,
        "stiffness_n_per_m = 1.0e6   # K_E",
        &format!("stiffness_n_per_m = {ke:e}   # K_E"),
    );
    text = edit(
        &text,
        "[plant.arm]",
        &format!("torque_delay_cycles = {torque_delay}\n\n[plant.arm]"),
    );
    text = edit(
        &text,
        "status_every_cycles = 100   # controller_status",
        "allow_unstable = true\nstatus_every_cycles = 100   # controller_status",
    );
    // Keep the press before the slope: drop the slide and the lift-off segments.
    let cut = text
        .find("[[task.position]]")
        .expect("the paper task has position segments");
    text.truncate(cut);
    text
}

/// `tdyn analyze --scenario FILE --json`: exit code and the JSON.
fn analyze(sb: &Sandbox, path: &Path) -> (i32, Value) {
    let mut cmd = sb.command("tdyn");
    cmd.args(["analyze", "--json", "--scenario"]).arg(path);
    let o = run_with_timeout(cmd, Duration::from_secs(60));
    let code = o.status.code().unwrap_or(-1);
    assert!(
        code == 0 || code == 3,
        "tdyn analyze failed ({code}): {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v = serde_json::from_slice(&o.stdout).expect("tdyn analyze --json prints JSON");
    (code, v)
}

/// A lockstep `tdyn run` of `path`; returns its run.csv.
fn run(sb: &Sandbox, path: &Path, tag: &str) -> Csv {
    let out: PathBuf = sb.dir.join(format!("out-{tag}"));
    let mut cmd = sb.command("tdyn");
    cmd.args(["run", "--quiet", "--plant-clock", "lockstep", "--scenario"])
        .arg(path)
        .arg("--out")
        .arg(&out)
        .args(["--prefix", &sb.prefix]);
    let o = run_with_timeout(cmd, Duration::from_secs(300));
    assert!(
        o.status.success(),
        "tdyn run {tag} failed: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    Csv::read(&out.join("run.csv"))
}

/// Largest |f_z - f_d,z| for `from <= t < to` [N].
fn force_error(csv: &Csv, from: f64, to: f64) -> f64 {
    let t = csv.column("t_s");
    let f = csv.column("f_z_n");
    let fd = csv.column("f_d_z_n");
    (0..t.len())
        .filter(|&i| t[i] >= from && t[i] < to)
        .map(|i| (f[i] - fd[i]).abs())
        .fold(0.0, f64::max)
}

/// The z axis of a `tdyn analyze --json`: (stable sampled, bound, m_eff).
fn z_axis(v: &Value) -> (bool, Option<f64>, f64) {
    let z = &v["axes"]["z"];
    (
        z["stable_discrete"].as_bool().expect("stable_discrete"),
        z["max_stable_ke_discrete"].as_f64(),
        z["m_eff_kg"].as_f64().expect("m_eff_kg"),
    )
}

const SETTLED_N: f64 = 0.5;
const DIVERGED_N: f64 = 50.0;

/// With one and with two cycles of torque delay, lockstep runs at 0.8x the predicted bound
/// settle and runs at 1.25x diverge; `tdyn analyze` of each run's own scenario says so too
/// (exit 0 and 3).
#[test]
fn lockstep_with_torque_delay_settles_below_and_diverges_above_the_predicted_bound() {
    let sb = Sandbox::new("stability_delay");
    for delay in [1u32, 2] {
        let base = sb.write(&format!("base-{delay}.toml"), &scenario(1e6, delay, 1.0));
        let (_, v) = analyze(&sb, &base);
        assert_eq!(
            v["timing"]["torque_delay_cycles"], delay,
            "lockstep plus the plant's study option"
        );
        let (_, bound, _) = z_axis(&v);
        let bound = bound.expect("a finite bound with a torque delay");
        for (factor, want_stable) in [(0.8, true), (1.25, false)] {
            let ke = bound * factor;
            let tag = format!("d{delay}-{factor}");
            let path = sb.write(&format!("{tag}.toml"), &scenario(ke, delay, 1.0));
            let (code, v) = analyze(&sb, &path);
            assert_eq!(z_axis(&v).0, want_stable, "{tag}: the verdict at {ke:.4e}");
            assert_eq!(code, if want_stable { 0 } else { 3 }, "{tag}: exit code");
            let csv = run(&sb, &path, &tag);
            let late = force_error(&csv, 0.7, 1.0);
            eprintln!(
                "torque delay {delay}: bound {bound:.4e} N/m; K_E = {ke:.4e} ({factor}x): \
                 force error over the last 0.3 s {late:.4} N (impact transient {:.1} N)",
                force_error(&csv, 0.0, 0.3)
            );
            if want_stable {
                assert!(
                    late < SETTLED_N,
                    "{tag}: below the bound the force should settle, error {late} N"
                );
            } else {
                assert!(
                    late > DIVERGED_N,
                    "{tag}: above the bound the contact should oscillate, error {late} N"
                );
            }
        }
    }
}

/// Without delay: the first loss of stability is the thin band just below a contact phase of
/// pi per sample, where the force error grows slowly instead of settling; below it the runs
/// settle as predicted; above it the analysis reports unstable (the first bound, issue 20)
/// while the runs in the stable windows (up to 1e9 N/m) settle and those inside the band
/// around 2 pi diverge.
#[test]
fn lockstep_without_delay_matches_the_prediction_bands_included() {
    let sb = Sandbox::new("stability_no_delay");
    let base = sb.write("base.toml", &scenario(1e6, 0, 1.0));
    let (code, v) = analyze(&sb, &base);
    assert_eq!(code, 0);
    assert_eq!(v["timing"]["torque_delay_cycles"], 0);
    let (_, bound, m_eff) = z_axis(&v);
    let bound = bound.expect("no delay: a finite bound (a resonance band)");
    let k_pi = m_eff * (std::f64::consts::PI / 1e-3).powi(2);
    assert!(
        bound > 0.97 * k_pi && bound < k_pi,
        "bound {bound:.4e} just below phase pi ({k_pi:.4e})"
    );
    // (stiffness, duration, predicted stable, the run settles). Beyond the first bound the
    // analysis reports unstable even in the stable windows between the bands (issue 20: such
    // a window is no operating point, an impact sweeps the loop through the band), though a
    // lockstep run that starts there settles: the verdict is conservative there, on purpose.
    let band_pi = 0.5 * (bound + k_pi);
    let band_2pi = 4.0 * k_pi * 0.995;
    let cases = [
        ("0.8x", bound * 0.8, 1.0, true, true),
        ("pi-band", band_pi, 4.0, false, false),
        ("1.25x", bound * 1.25, 1.0, false, true),
        ("2pi-band", band_2pi, 1.0, false, false),
        ("1e9", 1e9, 1.0, false, true),
    ];
    for (tag, ke, duration, predicted, settles) in cases {
        let path = sb.write(&format!("{tag}.toml"), &scenario(ke, 0, duration));
        let (code, v) = analyze(&sb, &path);
        assert_eq!(z_axis(&v).0, predicted, "{tag}: the verdict at {ke:.4e}");
        assert_eq!(code, if predicted { 0 } else { 3 }, "{tag}: exit code");
        assert_eq!(
            v["axes"]["z"]["beyond_first_bound"].as_bool(),
            Some(ke > bound),
            "{tag}"
        );
        let want_stable = settles;
        let csv = run(&sb, &path, tag);
        let end = duration;
        let late = force_error(&csv, end - 0.3, end);
        eprintln!(
            "no delay, K_E = {ke:.4e} ({tag}): force error over the last 0.3 s {late:.4} N, \
             over 0.7..1.0 s {:.4} N",
            force_error(&csv, 0.7, 1.0)
        );
        match (want_stable, tag) {
            (true, _) => assert!(late < SETTLED_N, "{tag}: error {late} N, should settle"),
            (false, "pi-band") => {
                // Grows ~1.5e-4 a cycle: slow, but it does not settle and it grows.
                let early = force_error(&csv, 0.7, 1.0);
                assert!(
                    late > 1.0 && late > 2.0 * early,
                    "{tag}: error {early} N at 0.7-1.0 s, {late} N at the end: should grow"
                );
            }
            (false, _) => assert!(late > DIVERGED_N, "{tag}: error {late} N, should diverge"),
        }
    }
}
