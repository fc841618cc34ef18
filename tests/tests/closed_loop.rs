//! The paper's scenario between the two real binaries over real iceoryx2.

use std::time::Duration;

use tdyn_tests::{Csv, Sandbox, edit, paper_scenario, run_with_timeout};

fn summary(dir: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

fn tdyn_run(sb: &Sandbox, extra: &[&str]) -> std::path::PathBuf {
    let out = sb
        .dir
        .join(format!("out-{}", extra.join("-").replace(['/', '.'], "_")));
    let mut cmd = sb.command("tdyn");
    cmd.arg("run")
        .arg("--quiet")
        .arg("--out")
        .arg(&out)
        .args(["--prefix", &sb.prefix])
        .args(extra);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "tdyn run failed: {}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// Lockstep on the paper scenario: the force settles within 0.5 % of f_d before the slope
/// and after it, departs by more than 10 % on the slope, and after lift-off is zero while
/// the tip rises towards z_d.
#[test]
fn lockstep_paper_scenario_reproduces_the_papers_force_tracking() {
    let sb = Sandbox::new("lockstep_paper");
    let out = tdyn_run(&sb, &["--plant-clock", "lockstep"]);
    let s = summary(&out);
    let p = &s["physics"];
    let before = p["settled_error_before_rel"]
        .as_f64()
        .expect("settled before");
    let after = p["settled_error_after_rel"]
        .as_f64()
        .expect("settled after");
    let slope = p["slope_worst_error_rel"].as_f64().expect("slope error");
    assert!(
        before < 0.005,
        "force error before the slope {:.3} % >= 0.5 %",
        before * 100.0
    );
    assert!(
        after < 0.005,
        "force error after the slope {:.3} % >= 0.5 %",
        after * 100.0
    );
    assert!(
        slope > 0.10,
        "on the slope the force departs only {:.1} %",
        slope * 100.0
    );

    // The same claims read straight from run.csv, so the CSV is what the summary says.
    let csv = Csv::read(&out.join("run.csv"));
    let t = csv.column("t_s");
    let y = csv.column("y_m");
    let z = csv.column("z_m");
    let fz = csv.column("f_z_n");
    let fdz = csv.column("f_d_z_n");
    assert_eq!(t.len(), 6000, "one row per 1 ms cycle over 6 s");
    let worst = |pred: &dyn Fn(usize) -> bool| {
        (0..t.len())
            .filter(|&i| pred(i))
            .map(|i| (fz[i] - fdz[i]).abs())
            .fold(0.0, f64::max)
    };
    assert!(
        worst(&|i| t[i] > 0.6 && y[i] < 2.25) < 0.5,
        "flat before the slope"
    );
    assert!(
        worst(&|i| (2.25..=2.75).contains(&y[i]) && t[i] < 4.5) > 10.0,
        "on the slope"
    );
    assert!(
        worst(&|i| t[i] > 3.6 && t[i] < 4.5) < 0.5,
        "flat after the slope"
    );
    // Lift-off: no force once f_d is back to zero, and the tip rises towards z_d = 0.05 m.
    let lift: Vec<usize> = (0..t.len()).filter(|&i| t[i] >= 5.0).collect();
    assert!(lift.iter().all(|&i| fz[i] == 0.0), "force after lift-off");
    let z_at_5 = z[lift[0]];
    let z_end = *z.last().unwrap();
    assert!(
        z_end > z_at_5 && z_end > 0.0,
        "tip rises into free space: z(5 s) = {z_at_5}, z(6 s) = {z_end}"
    );
    // Nothing went to safe mode, nothing was clipped.
    let c = &s["controller"];
    assert_eq!(c["safe_entries"], 0);
    assert_eq!(c["saturated"], 0);
    assert_eq!(c["non_finite_torques"], 0);
    assert_eq!(
        s["plant"]["missed_torques"], 0,
        "lockstep never misses a torque"
    );
}

/// Lockstep is deterministic: the same run twice gives a byte-identical run.csv.
#[test]
fn lockstep_run_twice_gives_byte_identical_csv() {
    let sb = Sandbox::new("determinism");
    let a = tdyn_run(&sb, &["--plant-clock", "lockstep", "--tick", "state"]);
    let b_sb = Sandbox::new("determinism_b");
    let b = tdyn_run(&b_sb, &["--plant-clock", "lockstep"]);
    let ca = std::fs::read(a.join("run.csv")).unwrap();
    let cb = std::fs::read(b.join("run.csv")).unwrap();
    assert!(ca.len() > 100_000, "run.csv has data");
    assert!(ca == cb, "run.csv differs between two lockstep runs");
}

/// Real time on a shortened scenario: the same physics with looser bounds, and every
/// release of the 1 kHz loop accounted for (run, or counted as a miss).
#[test]
fn realtime_short_scenario_tracks_force_and_runs_every_cycle() {
    let sb = Sandbox::new("realtime_short");
    // Every edit must apply: a silent no-op would test the unshortened task.
    let mut text = edit(&paper_scenario(), "duration_s = 6.0", "duration_s = 3.0");
    for (old, new) in [
        (
            "start_s = 1.0\nend_s = 4.0\nto_m = 2.95",
            "start_s = 0.6\nend_s = 2.0\nto_m = 2.95",
        ),
        (
            "start_s = 4.5\nend_s = 5.0\nto_m = 0.05",
            "start_s = 2.3\nend_s = 2.6\nto_m = 0.05",
        ),
        (
            "start_s = 4.5\nend_s = 5.0\nto_n = 0.0",
            "start_s = 2.3\nend_s = 2.6\nto_n = 0.0",
        ),
    ] {
        text = edit(&text, old, new);
    }
    // paper.toml's [task.spec] is written for the 6 s task (its lift-off ramp takes 0.5 s,
    // here 0.3 s); the shortened task is judged by this test's own bounds below.
    let spec = text.find("[task.spec]").expect("paper.toml states a spec");
    let end = text[spec + 1..]
        .find("\n[")
        .map_or(text.len(), |e| spec + 2 + e);
    text.replace_range(spec..end, "");
    let path = sb.write("short.toml", &text);
    let out = tdyn_run(
        &sb,
        &[
            "--scenario",
            path.to_str().unwrap(),
            "--plant-clock",
            "realtime",
            "--tick",
            "timer",
        ],
    );
    let s = summary(&out);
    let c = &s["controller"];
    let cycles = c["cycles"].as_u64().unwrap();
    let skipped = c["skipped_releases"].as_u64().unwrap();
    let misses = c["deadline_misses"].as_u64().unwrap();
    // Every release of the 3 s task either ran a cycle or was counted as skipped (and a miss).
    assert!(
        cycles + skipped >= 3000 && cycles <= 3000,
        "cycles {cycles} + skipped releases {skipped} account for the 3000 releases"
    );
    assert!(
        misses >= skipped,
        "skipped releases count as deadline misses"
    );
    assert!(cycles > 2000, "the loop ran: {cycles} cycles");
    let csv = Csv::read(&out.join("run.csv"));
    let t = csv.column("t_s");
    let y = csv.column("y_m");
    let fz = csv.column("f_z_n");
    let fdz = csv.column("f_d_z_n");
    let worst = |pred: &dyn Fn(usize) -> bool| {
        (0..t.len())
            .filter(|&i| pred(i))
            .map(|i| (fz[i] - fdz[i]).abs())
            .fold(0.0, f64::max)
    };
    // Looser than lockstep: real time here shares 2 vCPUs with the host.
    let before_slope = worst(&|i| t[i] > 0.45 && t[i] < 0.6 && y[i] < 2.25);
    assert!(
        before_slope < 5.0,
        "settled before the slope: worst force error {before_slope} N between 0.45 and 0.6 s ({misses} deadline misses, {skipped} skipped releases)"
    );
    assert!(
        worst(&|i| (2.25..=2.75).contains(&y[i]) && t[i] < 2.3) > 10.0,
        "departs on the slope"
    );
    let after_lift = (0..t.len()).filter(|&i| t[i] > 2.7).collect::<Vec<_>>();
    assert!(
        !after_lift.is_empty() && after_lift.iter().all(|&i| fz[i] == 0.0),
        "free after lift-off"
    );
}
