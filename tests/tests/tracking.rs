//! Position tracking and the cooperation of the two inputs (paper Sec. 4, issue 3), with the
//! real binaries in lockstep.

use std::path::{Path, PathBuf};
use std::time::Duration;

use tdyn_tests::{Csv, Sandbox, run_with_timeout};

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/scenarios")
        .join(name)
}

fn run(sb: &Sandbox, scenario: &Path, tag: &str) -> PathBuf {
    let out = sb.dir.join(tag);
    let mut cmd = sb.command("tdyn");
    cmd.args([
        "run",
        "--quiet",
        "--plant-clock",
        "lockstep",
        "--prefix",
        &format!("{}-{tag}", sb.prefix),
    ])
    .arg("--scenario")
    .arg(scenario)
    .arg("--out")
    .arg(&out);
    let o = run_with_timeout(cmd, Duration::from_secs(120));
    assert!(
        o.status.success(),
        "tdyn run {tag}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// H with a zero at the origin (Fact 3.1a): under a constant 40 N force disturbance the
/// position error vanishes in steady state. The paper's force-tracking H under the same
/// disturbance drifts away instead, which shows the test can tell the two apart.
#[test]
fn position_tracking_design_holds_zero_position_error_under_constant_force() {
    let sb = Sandbox::new("position_tracking");
    let path = scenario("position_tracking.toml");
    let out = run(&sb, &path, "position");
    let csv = Csv::read(&out.join("run.csv"));
    let (t, z, zd, fz) = (
        csv.column("t_s"),
        csv.column("z_m"),
        csv.column("z_d_m"),
        csv.column("f_z_n"),
    );
    let (y, yd) = (csv.column("y_m"), csv.column("y_d_m"));
    let n = t.len();
    assert!(
        fz.iter().all(|f| (f + 40.0).abs() < 1e-9),
        "the disturbance is on throughout"
    );
    let steady: Vec<usize> = (0..n).filter(|&i| t[i] >= 2.5).collect();
    let worst = steady
        .iter()
        .map(|&i| (zd[i] - z[i]).abs().max((yd[i] - y[i]).abs()))
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "steady-state position error {worst:e} m");

    // Contrast: the same disturbance with the paper's force-tracking H (pole at 0).
    let text = std::fs::read_to_string(&path).unwrap().replacen(
        "h_num = [-0.12360000000000004, -3.0840000000000005, 0.0]   # highest power of s first\nh_den = [1.0, 190.0, 192000.00000000003]",
        "h_num = [0.0640, 2.5600, 25.600]\nh_den = [1.0, 160.0, 0.0]",
        1,
    );
    assert!(
        text.contains("h_den = [1.0, 160.0, 0.0]"),
        "scenario edit applied"
    );
    // The contrast drifts away by design: the scenario's spec (which the position-tracking
    // H meets) would rightly judge it out of spec (exit 6).
    let text = tdyn_tests::edit(&text, "max_final_position_error_m = 0.005\n", "");
    let force_h = sb.write("force_h.toml", &text);
    let out = run(&sb, &force_h, "force_h");
    let csv = Csv::read(&out.join("run.csv"));
    let (z, zd) = (csv.column("z_m"), csv.column("z_d_m"));
    let drift = (zd.last().unwrap() - z.last().unwrap()).abs();
    assert!(
        drift > 1e-2,
        "a force-tracking H integrates the force error: drift {drift} m"
    );
}

/// Feeding the known surface forward as the normal position input (z_d = z_s(y_d) + f_d/K_E)
/// all but removes the force error on the slope: measured 44.5 N without, 0.04 N with (lockstep,
/// the same on every machine); the bounds leave room for a change of integrator, not of law.
#[test]
fn cooperation_removes_the_force_error_on_the_slope() {
    let sb = Sandbox::new("cooperation");
    let worst = |out: &Path| {
        let csv = Csv::read(&out.join("run.csv"));
        let (t, y, fz, fdz) = (
            csv.column("t_s"),
            csv.column("y_m"),
            csv.column("f_z_n"),
            csv.column("f_d_z_n"),
        );
        (0..t.len())
            .filter(|&i| (2.25..=2.75).contains(&y[i]) && t[i] < 4.5)
            .map(|i| (fz[i] - fdz[i]).abs())
            .fold(0.0, f64::max)
    };
    let plain = worst(&run(&sb, &scenario("paper.toml"), "plain"));
    let coop = worst(&run(&sb, &scenario("paper_cooperation.toml"), "coop"));
    assert!(
        plain > 30.0,
        "without cooperation the slope costs {plain} N"
    );
    assert!(
        coop < 0.5 && coop <= 0.02 * plain,
        "with cooperation {coop} N (at most 0.5 N, 2 % of the {plain} N without)"
    );
}
