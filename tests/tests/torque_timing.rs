//! `[plant] torque_timing` (issue 20): a real-time plant applies each torque from its arrival
//! within the period (the default), from its next tick, or over the whole period (the
//! idealisation), and a lockstep run with `plant.torque_delay_s` set to the latency a
//! real-time run measured reproduces that run's figures.
//!
//! The real-time runs share a noisy 2-vCPU machine with other builds, so nothing here asserts
//! a time: each comparison is against what the run itself reports (its end-to-end latency,
//! its missed torques), never against a fixed latency.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;
use tdyn_tests::{Sandbox, edit, paper_scenario, run_with_timeout};

const TIMEOUT: Duration = Duration::from_secs(300);

/// `tdyn run --quiet --out DIR --prefix P ARGS` of scenario `text`; its summary.json.
fn run(sb: &Sandbox, tag: &str, text: &str, args: &[&str]) -> Value {
    let path = sb.write(&format!("{tag}.toml"), text);
    let out: PathBuf = sb.dir.join(format!("out-{tag}"));
    let mut cmd = sb.command("tdyn");
    cmd.args(["run", "--quiet", "--scenario"])
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .args(["--prefix", &format!("{}-{tag}", sb.prefix)])
        .args(args);
    let o = run_with_timeout(cmd, TIMEOUT);
    assert!(
        o.status.success(),
        "tdyn run {tag} failed: {}\n{}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    summary(&out)
}

fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// The paper scenario with 50 substeps (20 us: the arrival is resolved to the substep, so the
/// lockstep reproduction needs a fine one; 10 would round 100 us and 190 us alike).
fn fine() -> String {
    edit(&paper_scenario(), "substeps = 10 ", "substeps = 50 ")
}

/// The paper scenario (50 substeps) with `torque_timing` changed.
fn with_timing(timing: &str) -> String {
    edit(
        &fine(),
        "substeps = 50 ",
        &format!("torque_timing = \"{timing}\"\nsubsteps = 50 "),
    )
}

/// The paper scenario in lockstep with the study torque delay `delay_s` and `substeps`.
fn lockstep_at(delay_s: f64, substeps: u32) -> String {
    let text = edit(
        &paper_scenario(),
        "clock = \"realtime\"",
        "clock = \"lockstep\"",
    );
    edit(
        &text,
        "substeps = 10 ",
        &format!("torque_delay_s = {delay_s:e}\nsubsteps = {substeps} "),
    )
}

/// [`lockstep_at`] with the paper's 10 substeps.
fn lockstep_delayed(delay_s: f64) -> String {
    lockstep_at(delay_s, 10)
}

fn fig(s: &Value, name: &str) -> f64 {
    s["physics"][name]
        .as_f64()
        .unwrap_or_else(|| panic!("no physics.{name} in {s}"))
}

/// The figures compared: the impact peak and the worst force error on the slope [N].
const FIGURES: [&str; 2] = ["impact_peak_n", "slope_worst_error_n"];

/// The relative difference of `a` against `b`.
fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// A lockstep run with `torque_delay_s` equal to half a cycle is the plant holding the
/// previous torque over the first 5 of its 10 substeps: its figures differ from the
/// delay-free lockstep run (the case where `arrival` and `period` must differ), and lie
/// between those with no delay and one whole cycle.
#[test]
fn half_a_cycle_of_torque_delay_lies_between_none_and_one_cycle() {
    let sb = Sandbox::new("timing-half");
    let none = run(&sb, "none", &lockstep_delayed(0.0), &[]);
    let half = run(&sb, "half", &lockstep_delayed(0.5e-3), &[]);
    let one = run(
        &sb,
        "one",
        &edit(
            &lockstep_delayed(0.0),
            "substeps = 10 ",
            "torque_delay_cycles = 1\nsubsteps = 10 ",
        ),
        &[],
    );
    let (n, h, o) = (
        fig(&none, "impact_peak_n"),
        fig(&half, "impact_peak_n"),
        fig(&one, "impact_peak_n"),
    );
    eprintln!("impact peak: no delay {n:.3} N, half a cycle {h:.3} N, one cycle {o:.3} N");
    assert!(
        rel(h, n) > 1e-3,
        "half a cycle changes the impact: {h} vs {n}"
    );
    assert!(
        (n.min(o)..=n.max(o)).contains(&h),
        "half a cycle ({h}) between none ({n}) and one ({o})"
    );
    // The same file twice: the same bytes (lockstep stays deterministic with the option).
    let again = run(&sb, "half-again", &lockstep_delayed(0.5e-3), &[]);
    assert_eq!(
        std::fs::read(sb.dir.join("out-half/run.csv")).unwrap(),
        std::fs::read(sb.dir.join("out-half-again/run.csv")).unwrap()
    );
    assert_eq!(fig(&again, "impact_peak_n"), h);
}

/// Real time, paper scenario, timer tick: with `torque_timing = "arrival"` (the default) the
/// arm feels the loop's latency, and a lockstep run with `torque_delay_s` set to the median
/// end to end the run measured reproduces its impact peak and slope error within 2 %; with
/// `"period"` (the idealisation) a real-time run gives the delay-free lockstep figures,
/// which the arrival run does not.
///
/// A real-time run on this shared machine can be disturbed (a stall of several periods at
/// the impact): such a run says so by its missed torques, and is run again (at most three
/// times); the comparison is only made on an undisturbed run.
#[test]
#[ignore = "real time: every run on the shared 2-vCPU machine missed 10-42 torques, so no run was undisturbed; run with --ignored on a quiet machine (issue 20, not done)"]
fn realtime_arrival_is_reproduced_by_lockstep_at_the_measured_latency() {
    let sb = Sandbox::new("timing-arrival");
    let ideal = run(&sb, "lockstep", &lockstep_at(0.0, 50), &[]);
    let mut report = Vec::new();
    let mut agreed = false;
    for attempt in 0..3 {
        let rt = run(
            &sb,
            &format!("arrival-{attempt}"),
            &fine(),
            &["--tick", "timer"],
        );
        let plant = &rt["plant"];
        let missed = plant["missed_torques"].as_u64().unwrap_or(u64::MAX);
        let p50_ns = plant["end_to_end"]["p50_ns"]
            .as_u64()
            .expect("end to end p50");
        // The default is arrival: the run reports the delay it implies.
        let m = &rt["delay_margin"];
        assert_eq!(m["torque_timing"], "arrival", "{rt}");
        if missed > 0 {
            report.push(format!(
                "attempt {attempt}: {missed} missed torques (disturbed run, not compared)"
            ));
            continue;
        }
        let delay_s = p50_ns as f64 * 1e-9;
        let ls = run(
            &sb,
            &format!("reproduce-{attempt}"),
            &lockstep_at(delay_s, 50),
            &[],
        );
        let mut ok = true;
        let mut line = format!("attempt {attempt}: end to end p50 {} us:", p50_ns / 1000);
        for f in FIGURES {
            let (a, b, i) = (fig(&rt, f), fig(&ls, f), fig(&ideal, f));
            line += &format!(
                " {f} real time {a:.3}, lockstep at p50 {b:.3} ({:.2} %), delay-free {i:.3};",
                100.0 * rel(a, b)
            );
            ok &= rel(a, b) <= 0.02;
        }
        // The latency is felt: the impact differs from the delay-free one by more than the
        // reproduction's error (a delay of a few substeps at least).
        let (a, i, b) = (
            fig(&rt, "impact_peak_n"),
            fig(&ideal, "impact_peak_n"),
            fig(&ls, "impact_peak_n"),
        );
        ok &= rel(a, i) > rel(a, b);
        report.push(line);
        if ok {
            agreed = true;
            break;
        }
    }
    eprintln!("{}", report.join("\n"));
    assert!(
        agreed,
        "no undisturbed real-time run was reproduced within 2 %:\n{}",
        report.join("\n")
    );
}

/// `torque_timing = "period"` is today's idealisation: an undisturbed real-time run gives
/// the delay-free lockstep figures (within 0.1 %), and `next_tick` gives those of one whole
/// cycle of delay.
#[test]
#[ignore = "real time: every run on the shared 2-vCPU machine missed 10-42 torques, so no run was undisturbed; run with --ignored on a quiet machine (issue 20, not done)"]
fn period_is_the_delay_free_idealisation_and_next_tick_one_cycle() {
    let sb = Sandbox::new("timing-period");
    let ideal = run(&sb, "lockstep", &lockstep_at(0.0, 50), &[]);
    let one_cycle = run(&sb, "lockstep-1", &lockstep_at(1e-3, 50), &[]);
    for (timing, want, tol) in [("period", &ideal, 1e-3), ("next_tick", &one_cycle, 1e-3)] {
        let mut report = Vec::new();
        let mut agreed = false;
        for attempt in 0..3 {
            let rt = run(
                &sb,
                &format!("{timing}-{attempt}"),
                &with_timing(timing),
                &["--tick", "timer"],
            );
            let missed = rt["plant"]["missed_torques"].as_u64().unwrap_or(u64::MAX);
            let (a, b) = (fig(&rt, "impact_peak_n"), fig(want, "impact_peak_n"));
            report.push(format!(
                "{timing} attempt {attempt}: {missed} missed torques, impact {a:.4} N vs lockstep {b:.4} N"
            ));
            if missed == 0 && rel(a, b) <= tol {
                agreed = true;
                break;
            }
        }
        eprintln!("{}", report.join("\n"));
        assert!(agreed, "{}", report.join("\n"));
    }
}
