//! `tdyn sweep` (issue 15): the result does not depend on `--jobs`, a point is the lockstep
//! run of `tdyn run` to the byte, a diverging point is labelled so and agrees with the
//! analysis's prediction, and bad `--set` input is refused with exit 2 naming the key.

use std::path::{Path, PathBuf};
use std::time::Duration;

use tdyn_tests::{Sandbox, run_with_timeout};

const TIMEOUT: Duration = Duration::from_secs(300);

/// `tdyn sweep ARGS --out DIR --quiet` in `sb`; panics unless it exits 0.
fn sweep(sb: &Sandbox, out: &str, args: &[&str]) -> (PathBuf, String) {
    let dir = sb.dir.join(out);
    let mut cmd = sb.command("tdyn");
    cmd.arg("sweep")
        .args(args)
        .arg("--out")
        .arg(&dir)
        .arg("--quiet");
    let o = run_with_timeout(cmd, TIMEOUT);
    assert!(
        o.status.success(),
        "tdyn sweep {args:?} failed ({:?}):\n{}\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (dir, String::from_utf8_lossy(&o.stdout).to_string())
}

/// sweep.csv as (header, rows of cells).
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).expect("sweep.csv");
    let mut lines = text.lines();
    // RFC 4180 cells: a quoted cell may hold commas and doubled quotes (the reason column).
    let split = |l: &str| {
        let (mut cells, mut cur, mut quoted) = (Vec::new(), String::new(), false);
        let mut chars = l.chars().peekable();
        while let Some(c) = chars.next() {
            match (c, quoted) {
                ('"', true) if chars.peek() == Some(&'"') => {
                    cur.push('"');
                    chars.next();
                }
                ('"', _) => quoted = !quoted,
                (',', false) => cells.push(std::mem::take(&mut cur)),
                _ => cur.push(c),
            }
        }
        cells.push(cur);
        cells
    };
    let header = split(lines.next().expect("header"));
    (header, lines.map(split).collect())
}

fn cell<'a>(header: &[String], row: &'a [String], name: &str) -> &'a str {
    let i = header
        .iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    &row[i]
}

#[test]
fn the_result_is_the_same_bytes_with_one_or_two_jobs() {
    let sb = Sandbox::new("sweep-jobs");
    let args = [
        "--set",
        "plant.environment.stiffness_n_per_m=5e5..2e6:3:log",
        "--set",
        "plant.torque_delay_cycles=0,1",
    ];
    let (a, _) = sweep(&sb, "a", &[&args[..], &["--jobs", "1"]].concat());
    let (b, text) = sweep(&sb, "b", &[&args[..], &["--jobs", "2"]].concat());
    for f in ["sweep.csv", "sweep.json"] {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between --jobs 1 and --jobs 2");
    }
    let (header, rows) = read_csv(&a.join("sweep.csv"));
    assert_eq!(rows.len(), 6, "3 x 2 points");
    for r in &rows {
        assert_eq!(cell(&header, r, "verdict"), "settled", "{r:?}");
        assert_eq!(cell(&header, r, "predicted_stable"), "true", "{r:?}");
        let e: f64 = cell(&header, r, "settled_error_before_n").parse().unwrap();
        assert!(
            e < 1.0,
            "the paper's settled force error stays small: {r:?}"
        );
    }
    assert!(b.join("sweep_map.png").exists(), "{text}");
}

#[test]
fn a_point_is_the_lockstep_run_of_tdyn_run_to_the_byte() {
    let sb = Sandbox::new("sweep-same");
    let (dir, _) = sweep(
        &sb,
        "s",
        &[
            "--set",
            "plant.environment.stiffness_n_per_m=1e6",
            "--keep-runs",
        ],
    );
    let mut cmd = sb.command("tdyn");
    cmd.args(["run", "--plant-clock", "lockstep", "--quiet", "--out"])
        .arg(sb.dir.join("run"));
    let o = run_with_timeout(cmd, TIMEOUT);
    assert!(
        o.status.success(),
        "tdyn run: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let ours = std::fs::read(dir.join("points/0000/run.csv")).expect("the point's run.csv");
    let theirs = std::fs::read(sb.dir.join("run/run.csv")).expect("tdyn run's run.csv");
    assert!(
        ours == theirs,
        "the sweep's point differs from tdyn run --plant-clock lockstep ({} vs {} bytes)",
        ours.len(),
        theirs.len()
    );
}

#[test]
fn a_diverging_point_is_labelled_diverged_and_agrees_with_the_prediction() {
    let sb = Sandbox::new("sweep-diverge");
    // Two cycles of torque delay: the analysis puts the paper H's bound near 6.4e6 N/m
    // (tests/tests/stability.rs); 30 substeps resolve 1.2e7 N/m.
    let (dir, text) = sweep(
        &sb,
        "d",
        &[
            "--set",
            "plant.environment.stiffness_n_per_m=3e6,1.2e7",
            "--set",
            "plant.torque_delay_cycles=2",
            "--set",
            "plant.substeps=30",
        ],
    );
    let (header, rows) = read_csv(&dir.join("sweep.csv"));
    assert_eq!(rows.len(), 2, "{text}");
    let soft = &rows[0];
    let stiff = &rows[1];
    assert_eq!(cell(&header, soft, "verdict"), "settled", "{soft:?}");
    assert_eq!(cell(&header, soft, "predicted_stable"), "true", "{soft:?}");
    assert_eq!(cell(&header, stiff, "verdict"), "diverged", "{stiff:?}");
    assert_eq!(
        cell(&header, stiff, "predicted_stable"),
        "false",
        "{stiff:?}"
    );
    let margin: f64 = cell(&header, stiff, "predicted_margin").parse().unwrap();
    assert!(
        margin < 0.0,
        "an unstable point has a negative margin: {stiff:?}"
    );
    let bound: f64 = cell(&header, soft, "predicted_ke_bound_n_per_m")
        .parse()
        .unwrap();
    assert!(
        (3e6..1.2e7).contains(&bound),
        "the predicted bound lies between the two points: {bound}"
    );
}

#[test]
fn a_configuration_the_start_up_check_refuses_is_labelled_refused() {
    let sb = Sandbox::new("sweep-refused");
    // H designed for 1e6 N/m checked against an expected 1e7 N/m with two cycles of delay:
    // the controller refuses to start (its check uses controller.expected_environment); the
    // plant's own 1e6 N/m keeps the prediction stable.
    let (dir, _) = sweep(
        &sb,
        "r",
        &[
            "--set",
            "controller.expected_environment.stiffness_n_per_m=1e6,1e7",
            "--set",
            "plant.torque_delay_cycles=2",
        ],
    );
    let (header, rows) = read_csv(&dir.join("sweep.csv"));
    assert_eq!(
        cell(&header, &rows[0], "verdict"),
        "settled",
        "{:?}",
        rows[0]
    );
    let r = &rows[1];
    assert_eq!(cell(&header, r, "verdict"), "refused", "{r:?}");
    assert!(
        cell(&header, r, "reason").contains("controller.axes.z"),
        "the reason is the check's message: {r:?}"
    );
    assert_eq!(cell(&header, r, "settled_error_before_n"), "", "{r:?}");
    assert_eq!(cell(&header, r, "predicted_stable"), "true", "{r:?}");
}

#[test]
fn bad_set_input_exits_2_naming_the_key() {
    let sb = Sandbox::new("sweep-bad");
    for (args, needle) in [
        (
            vec!["--set", "plant.environment.stifness_n_per_m=1e6"],
            "stifness_n_per_m",
        ),
        (vec!["--set", "plant.substeps=1..5:3:lin"], "plant.substeps"),
        (vec!["--set", "plant.substeps=2.5"], "plant.substeps"),
        (vec!["--set", "nonsense"], "KEY=VALUES"),
        (vec!["--set", "controller.axes.z.kp_per_s2=-1"], "kp_per_s2"),
    ] {
        let mut cmd = sb.command("tdyn");
        cmd.arg("sweep")
            .args(&args)
            .arg("--out")
            .arg(sb.dir.join("bad"))
            .arg("--quiet");
        let o = run_with_timeout(cmd, TIMEOUT);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}
