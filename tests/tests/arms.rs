//! Arms from URDF files through `tdyn run`: the real controller and plant-sim processes over
//! real iceoryx2, in lockstep. The Panda (7 joints, null space) and the UR5 (6 joints) press
//! 20 N on a table, slide 0.2 m and lift off; the paper's two-link arm read from a URDF gives
//! the paper's figures. Each test prints the figures it checks.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;
use tdyn_tests::{Csv, Sandbox, run_with_timeout};

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../deploy/scenarios")
        .join(name)
}

/// `tdyn run --plant-clock lockstep` on `scenario` (`None`: the built-in paper scenario) into
/// `<sandbox>/<out>`; returns the folder and what tdyn run printed.
fn lockstep_run(sb: &Sandbox, scenario: Option<&Path>, out: &str) -> (PathBuf, String) {
    let dir = sb.dir.join(out);
    let mut cmd = sb.command("tdyn");
    cmd.arg("run")
        .arg("--quiet")
        .args(["--plant-clock", "lockstep"])
        .arg("--out")
        .arg(&dir)
        .args(["--prefix", &sb.prefix]);
    if let Some(s) = scenario {
        cmd.arg("--scenario").arg(s);
    }
    let o = run_with_timeout(cmd, Duration::from_secs(300));
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        o.status.success(),
        "tdyn run failed: {}\n{stdout}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    (dir, stdout)
}

fn summary(dir: &Path) -> Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not reported: {v:#}"))
}

/// The claims of the issue for a press run, from summary.json and, independently, from
/// run.csv; prints the figures.
fn check_press(name: &str, dir: &Path, stdout: &str, dof: usize, null_space: bool) {
    let s = summary(dir);
    let a = &s["arm"];
    eprintln!("{name}: {stdout}");
    assert_eq!(a["dof"], dof);
    assert_eq!(a["normal_axis"], "z");
    assert_eq!(a["slide_axis"], "x");
    let f_d = num(a, "f_d_n");
    assert_eq!(f_d, -20.0);
    assert!((num(a, "slide_length_m") - 0.2).abs() < 1e-12);

    // Force settled within 1 % of f_d before the slide.
    let before = num(a, "settled_error_before_rel");
    assert!(
        before < 0.01,
        "{name}: force error before the slide {:.3} % of f_d (>= 1 %)",
        before * 100.0
    );
    // The slide's worst force error and the tangential errors are reported (and the force
    // does not let go of the table while sliding).
    let slide = num(a, "slide_worst_error_n");
    assert!(
        slide < 0.1 * f_d.abs(),
        "{name}: worst force error in the slide {slide} N"
    );
    let tangential = num(a, "tangential_error_slide_m");
    let tangential_after = num(a, "tangential_error_after_m");
    // Tool orientation held within 1 mrad over the whole run (impact included).
    let rot = num(a, "orientation_error_max_rad");
    assert!(rot < 1e-3, "{name}: orientation error {rot} rad >= 1 mrad");
    // Back in free space after the lift-off.
    assert_eq!(
        num(a, "force_after_liftoff_n"),
        0.0,
        "{name}: force after lift-off"
    );
    if null_space {
        let drift_end = num(a, "null_space_drift_end_rad");
        let drift_max = num(a, "null_space_drift_max_rad");
        let own_end = num(a, "self_motion_end_rad");
        let own_max = num(a, "self_motion_max_rad");
        // The posture task brings the self-motion back once the tool is at rest.
        assert!(
            own_end < 1e-3,
            "{name}: null-space part of q - q_rest at the end {own_end} rad"
        );
        eprintln!(
            "{name}: null-space drift |q - q_rest| {drift_end:.4} rad at the end (max {drift_max:.4}); its null-space part {own_end:.2e} rad (max {own_max:.2e})"
        );
    } else {
        assert!(a["null_space_drift_end_rad"].is_null());
    }
    eprintln!(
        "{name}: contact {} s, impact {:.1} N, settled before {:.4} N ({:.3} %), worst in slide {slide:.4} N, settled after {:.4} N, tangential {:.4} mm in slide / {:.4} mm after, orientation max {:.4} mrad (slide {:.4} mrad), final z {:.4} m (desired {:.4})",
        num(a, "contact_s"),
        num(a, "impact_peak_n"),
        num(a, "settled_error_before_n"),
        before * 100.0,
        num(a, "settled_error_after_n"),
        tangential * 1e3,
        tangential_after * 1e3,
        rot * 1e3,
        num(a, "orientation_error_slide_rad") * 1e3,
        num(a, "final_height_m"),
        num(a, "final_height_d_m"),
    );
    let c = &s["controller"];
    assert_eq!(c["safe_entries"], 0, "{name}");
    assert_eq!(c["saturated"], 0, "{name}");
    assert_eq!(c["non_finite_torques"], 0, "{name}");
    assert_eq!(c["near_singular"], 0, "{name}");
    assert_eq!(c["completed_in_run"], true, "{name}");
    assert_eq!(s["plant"]["missed_torques"], 0, "{name}");

    // run.csv: the columns every arm has, one set per joint, and the same claims.
    let csv = Csv::read(&dir.join("run.csv"));
    for col in [
        "t_s",
        "x_m",
        "y_m",
        "z_m",
        "f_x_n",
        "f_y_n",
        "f_z_n",
        "f_d_z_n",
        "rot_err_rad",
    ] {
        csv.col(col);
    }
    for j in 1..=dof {
        for col in [
            format!("q{j}_rad"),
            format!("qd{j}_rad_s"),
            format!("tau{j}_nm"),
        ] {
            csv.col(&col);
        }
    }
    assert!(!csv.header.contains(&format!("q{}_rad", dof + 1)));
    let t = csv.column("t_s");
    assert_eq!(t.len(), 6000, "one row per 1 ms cycle over 6 s");
    let fz = csv.column("f_z_n");
    let fdz = csv.column("f_d_z_n");
    let rot_csv = csv.column("rot_err_rad").into_iter().fold(0.0, f64::max);
    assert!(
        rot_csv < 1e-3,
        "{name}: run.csv orientation error {rot_csv}"
    );
    let slide_csv = (0..t.len())
        .filter(|&i| (1.0..=3.5).contains(&t[i]))
        .map(|i| (fz[i] - fdz[i]).abs())
        .fold(0.0, f64::max);
    assert!(
        (slide_csv - slide).abs() < 2e-6,
        "{name}: run.csv's worst slide error {slide_csv} N, summary's {slide} N"
    );
    // The tool slid 0.2 m along x on the table and ended 5 cm above it, lifted off.
    let x = csv.column("x_m");
    let z = csv.column("z_m");
    let i_end_slide = t.iter().position(|&v| v >= 3.5).unwrap();
    assert!(
        ((x[i_end_slide] - x[0]).abs() - 0.2).abs() < 1e-4,
        "{name}: slid {} m",
        x[i_end_slide] - x[0]
    );
    assert!(
        (fz[i_end_slide] - f_d).abs() < 0.01 * f_d.abs(),
        "{name}: pressing {} N at the slide's end",
        fz[i_end_slide]
    );
    assert!(z[z.len() - 1] > z[i_end_slide] + 0.04, "{name}: lifted off");
    for png in ["force.png", "trajectory.png", "orientation.png"] {
        assert!(dir.join(png).exists(), "{name}: {png} missing");
    }
    assert_eq!(dir.join("null_space.png").exists(), null_space, "{name}");
}

/// The 7-joint Panda through real processes over iceoryx2: force, orientation and posture
/// held while it presses, slides and lifts off.
#[test]
fn panda_press_holds_force_and_orientation_in_lockstep() {
    let sb = Sandbox::new("panda_press");
    let (dir, out) = lockstep_run(&sb, Some(&scenario("panda_press.toml")), "out");
    check_press("panda", &dir, &out, 7, true);
}

/// The 6-joint UR5: the same task, no null space.
#[test]
fn ur5_press_holds_force_and_orientation_in_lockstep() {
    let sb = Sandbox::new("ur5_press");
    let (dir, out) = lockstep_run(&sb, Some(&scenario("ur5_press.toml")), "out");
    check_press("ur5", &dir, &out, 6, false);
}

/// Lockstep is deterministic for the 7-joint arm too: two runs give a byte-identical run.csv.
#[test]
fn panda_press_lockstep_twice_gives_byte_identical_csv() {
    let sb = Sandbox::new("panda_twice");
    let (a, _) = lockstep_run(&sb, Some(&scenario("panda_press.toml")), "a");
    let sb_b = Sandbox::new("panda_twice_b");
    let (b, _) = lockstep_run(&sb_b, Some(&scenario("panda_press.toml")), "b");
    let ca = std::fs::read(a.join("run.csv")).unwrap();
    let cb = std::fs::read(b.join("run.csv")).unwrap();
    assert!(ca.len() > 1_000_000, "run.csv has data: {} bytes", ca.len());
    assert!(ca == cb, "two lockstep Panda runs differ");
}

/// The paper's scenario with the arm read from a URDF (controller: the Cartesian law on y, z;
/// plant: the URDF arm against a table with the paper's profile) gives the paper's figures.
#[test]
fn paper_through_the_urdf_path_gives_the_papers_figures() {
    let sb = Sandbox::new("paper_urdf");
    let (paper, _) = lockstep_run(&sb, None, "paper");
    let (urdf, out) = lockstep_run(&sb, Some(&scenario("paper_urdf.toml")), "urdf");
    let p = summary(&paper)["physics"].clone();
    let u = summary(&urdf)["physics"].clone();
    eprintln!("paper as URDF: {out}");
    // Same sample of first contact; forces within 1 uN, heights within 1 nm.
    assert_eq!(p["contact_s"], u["contact_s"]);
    let mut worst = 0.0_f64;
    for (key, tol) in [
        ("impact_peak_n", 1e-6),
        ("settled_error_before_n", 1e-6),
        ("slope_worst_error_n", 1e-6),
        ("settled_error_after_n", 1e-6),
        ("force_after_liftoff_n", 1e-6),
        ("final_z_m", 1e-9),
        ("final_z_d_m", 1e-9),
        ("final_position_error_m", 1e-9),
    ] {
        let (a, b) = (num(&p, key), num(&u, key));
        eprintln!(
            "  {key:<26} paper {a:<22} URDF {b:<22} |diff| {:.2e}",
            (a - b).abs()
        );
        assert!(
            (a - b).abs() <= tol,
            "{key}: paper {a}, through the URDF path {b}"
        );
        worst = worst.max((a - b).abs());
    }
    // The paper's claims hold on the URDF path, too.
    assert!(num(&u, "settled_error_before_rel") < 0.005);
    assert!(num(&u, "slope_worst_error_rel") > 0.10);
    assert!(num(&u, "settled_error_after_rel") < 0.005);
    // And run.csv agrees row by row in the columns both have.
    let a = Csv::read(&paper.join("run.csv"));
    let b = Csv::read(&urdf.join("run.csv"));
    assert_eq!(a.rows.len(), b.rows.len());
    for (col, tol) in [
        ("t_s", 0.0),
        ("y_m", 2e-9),
        ("z_m", 2e-9),
        ("y_d_m", 0.0),
        ("z_d_m", 0.0),
        ("f_y_n", 2e-6),
        ("f_z_n", 2e-6),
        ("f_d_z_n", 0.0),
        ("q1_rad", 2e-9),
        ("q2_rad", 2e-9),
        ("tau1_nm", 2e-6),
        ("tau2_nm", 2e-6),
    ] {
        let diff = a
            .column(col)
            .iter()
            .zip(b.column(col))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        eprintln!("  run.csv {col:<8} max |diff| {diff:.2e}");
        assert!(diff <= tol, "run.csv {col}: differs by {diff}");
    }
    eprintln!("  worst figure difference {worst:.2e}");
}

/// A task written in the tool frame (tool z points down into the table, so pressing is
/// `f_d_z = +20 N` there): the run is the world-frame run's, and run.csv's world columns say
/// so (the set-point on the table at 0.400 m, the desired force -20 N along world z).
#[test]
fn a_tool_frame_task_is_reported_in_world_axes() {
    let sb = Sandbox::new("panda_tool");
    let urdf = scenario("../../models/panda/panda.urdf");
    let text = std::fs::read_to_string(scenario("panda_press.toml"))
        .unwrap()
        .replace("../../models/panda/panda.urdf", urdf.to_str().unwrap());
    let text = tdyn_tests::edit(
        &text,
        "frame = \"world\"             # task axes",
        "frame = \"tool\"             # task axes",
    );
    // Task coordinates: the tool's start origin, axes of the tool at the start (z down).
    let text = tdyn_tests::edit(
        &text,
        "start_x_m = [0.46348149798608523, 0.0, 0.400, 0.0, 0.0, 0.0]",
        "start_x_m = [0.0, 0.0, 0.00279331117187855, 0.0, 0.0, 0.0]",
    );
    let text = tdyn_tests::edit(
        &text,
        "start_f_n = [0.0, 0.0, -20.0, 0.0, 0.0, 0.0]",
        "start_f_n = [0.0, 0.0, 20.0, 0.0, 0.0, 0.0]",
    );
    let text = tdyn_tests::edit(&text, "to_m = 0.66348149798608523", "to_m = 0.2");
    let text = tdyn_tests::edit(&text, "to_m = 0.450", "to_m = -0.04720668882812145");
    let file = sb.write("panda_tool.toml", &text);
    let (dir, out) = lockstep_run(&sb, Some(&file), "out");
    eprintln!("{out}");
    let s = summary(&dir);
    let a = &s["arm"];
    assert_eq!(a["frame"], "tool");
    assert_eq!(num(a, "f_d_n"), 20.0);
    assert!(num(a, "settled_error_before_rel") < 0.01);
    assert!(num(a, "orientation_error_max_rad") < 1e-3);
    assert_eq!(s["controller"]["safe_entries"], 0);
    let csv = Csv::read(&dir.join("run.csv"));
    let row0 = |col: &str| csv.column(col)[0];
    assert_eq!(row0("f_d_z_n"), -20.0, "pressing down in world axes");
    assert!((row0("z_d_m") - 0.400).abs() < 1e-9, "{}", row0("z_d_m"));
    assert!((row0("x_d_m") - row0("x_m")).abs() < 1e-9);
    assert!((row0("task_z_d_m") - 0.002793311).abs() < 1e-9);
    let t = csv.column("t_s");
    let x = csv.column("x_m");
    let fz = csv.column("f_z_n");
    let i = t.iter().position(|&v| v >= 3.5).unwrap();
    assert!(
        ((x[i] - x[0]) - 0.2).abs() < 1e-4,
        "slid {} m along world x",
        x[i] - x[0]
    );
    assert!(
        (fz[i] + 20.0).abs() < 0.2,
        "pressing {} N along world z",
        fz[i]
    );
}
