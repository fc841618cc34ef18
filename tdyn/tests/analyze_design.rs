//! `tdyn analyze` and `tdyn design` as a user runs them: the real binary, its stdout, its
//! exit code, the files it writes.

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;
use tdyn_analysis::{C64, Poly};

/// The paper scenario as shipped (the same text the binaries compile in).
fn paper_text() -> String {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml");
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A fresh folder per test, so parallel tests never share files.
fn temp_dir(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("analyze_design_{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

struct Out {
    code: i32,
    stdout: String,
    stderr: String,
}

fn tdyn(args: &[&str]) -> Out {
    let out = Command::new(env!("CARGO_BIN_EXE_tdyn"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    Out {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// Runs and parses stdout as exactly one JSON value; exit code must be 0.
fn tdyn_json(args: &[&str]) -> Value {
    let out = tdyn(args);
    assert_eq!(out.code, 0, "tdyn {args:?}: {}{}", out.stdout, out.stderr);
    serde_json::from_str(&out.stdout)
        .unwrap_or_else(|e| panic!("stdout is not one JSON value ({e}):\n{}", out.stdout))
}

fn pairs(v: &Value) -> Vec<C64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a root list: {v}"))
        .iter()
        .map(|p| {
            let p = p.as_array().unwrap();
            assert_eq!(p.len(), 2, "root is not [re, im]: {p:?}");
            C64::new(p[0].as_f64().unwrap(), p[1].as_f64().unwrap())
        })
        .collect()
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a list: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Every wanted root is matched by a distinct recomputed one within `rel` (relative).
fn assert_roots_match(got: &[C64], want: &[C64], rel: f64) {
    assert_eq!(got.len(), want.len(), "got {got:?}, want {want:?}");
    let mut left = got.to_vec();
    for w in want {
        let (i, d) = left
            .iter()
            .enumerate()
            .map(|(i, g)| (i, (g - w).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        assert!(
            d <= rel * w.norm(),
            "root {w} missed by {:.2e} relative (got {got:?})",
            d / w.norm()
        );
        left.swap_remove(i);
    }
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

fn assert_rel(got: &[f64], want: &[f64], rel: f64) {
    assert_eq!(got.len(), want.len(), "got {got:?}, want {want:?}");
    let scale = want.iter().fold(0.0f64, |s, v| s.max(v.abs()));
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() <= rel * w.abs().max(1e-12 * scale),
            "got {got:?}, want {want:?}"
        );
    }
}

// ---------------------------------------------------------------------------------------
// analyze

#[test]
fn analyze_paper_reports_eq19_roots_force_tracking_and_stable() {
    // The timer's cycle of delay, as these figures were taken with (the paper ships locked).
    let v = tdyn_json(&["analyze", "--json", "--tick", "timer"]);
    let z = &v["axes"]["z"];
    assert_roots_match(&pairs(&z["continuous_roots"]), &paper_roots(), 1e-6);
    assert_roots_match(
        &pairs(&z["free_roots"]),
        &[c(-20.0, 0.0), c(-20.0, 0.0)],
        1e-6,
    );
    assert_eq!(z["tracking"], "force");
    assert_eq!(z["stable_continuous"], true);
    assert_eq!(z["stable_discrete"], true);
    let poles = pairs(&z["discrete_poles"]);
    // The paper scenario's timing (real-time plant, timer tick) is assumed to cost a cycle.
    assert_eq!(v["timing"]["torque_delay_cycles"], 1);
    assert_eq!(
        poles.len(),
        5,
        "2 contact mode + order 2 of H + 1 cycle of torque delay"
    );
    for p in &poles {
        assert!(p.norm() < 1.0, "pole {p} outside the unit circle");
    }
    // The y axis (H = 0) is reported too: its contact roots are G's.
    let y = &v["axes"]["y"];
    assert_eq!(y["tracking"], "position");
    assert_roots_match(
        &pairs(&y["continuous_roots"]),
        &[c(-20.0, 0.0), c(-20.0, 0.0)],
        1e-6,
    );
    assert_eq!(v["environment"]["ke_n_per_m"], 1e6);
    assert_eq!(v["period_s"], 0.001);
}

#[test]
fn analyze_json_has_the_issue_shape() {
    let v = tdyn_json(&["analyze", "--json"]);
    let axes = v["axes"].as_object().expect("axes is an object");
    assert_eq!(
        axes.keys().collect::<Vec<_>>(),
        ["y", "z"],
        "axes named as in the config"
    );
    let num_or_null = |x: &Value| x.is_number() || x.is_null();
    for (name, a) in axes {
        for key in ["continuous_roots", "free_roots", "discrete_poles"] {
            let list = a[key].as_array().unwrap_or_else(|| panic!("{name}.{key}"));
            assert!(!list.is_empty(), "{name}.{key} empty");
            for r in list {
                let r = r.as_array().unwrap_or_else(|| panic!("{name}.{key}: {r}"));
                assert!(
                    r.len() == 2 && r.iter().all(Value::is_number),
                    "{name}.{key}"
                );
            }
        }
        for key in ["stable_continuous", "stable_discrete"] {
            assert!(a[key].is_boolean(), "{name}.{key} = {}", a[key]);
        }
        assert!(
            ["force", "position", "none"].contains(&a["tracking"].as_str().unwrap()),
            "{name}.tracking"
        );
        let s = a["sensitivity"].as_object().expect("sensitivity object");
        for f in ["S_xx", "S_xf", "S_fx", "S_ff"] {
            let o = s
                .get(f)
                .and_then(Value::as_object)
                .unwrap_or_else(|| panic!("{name}.sensitivity.{f}"));
            for k in ["dc", "hinf", "peak_rad_s"] {
                assert!(
                    o.get(k).is_some_and(num_or_null),
                    "{name}.sensitivity.{f}.{k}"
                );
            }
        }
        for key in ["max_stable_ke_continuous", "max_stable_ke_discrete"] {
            assert!(a.get(key).is_some_and(num_or_null), "{name}.{key}");
        }
    }
    // Unbounded is null: the paper loop is stable for every stiffness in continuous time.
    assert!(v["axes"]["z"]["max_stable_ke_continuous"].is_null());
    assert!(v["axes"]["z"]["max_stable_ke_discrete"].as_f64().unwrap() > 1e6);
}

#[test]
fn analyze_paper_text_names_roots_tracking_and_verdict() {
    let out = tdyn(&["analyze"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let t = &out.stdout;
    for want in [
        "axis y:",
        "axis z:",
        "-20, -20, -80 ± 240j",
        "inside unit circle: yes",
        "tracking: force: H has a pole at s = 0",
        "S_xx [m/m]",
        "unbounded",
        "verdict: stable",
    ] {
        assert!(t.contains(want), "missing {want:?} in:\n{t}");
    }
}

#[test]
fn analyze_stiff_environment_is_unstable_sampled_and_exits_3() {
    let out = tdyn(&["analyze", "--ke", "1e8", "--json", "--tick", "timer"]);
    assert_eq!(out.code, 3, "{}", out.stderr);
    let v: Value = serde_json::from_str(&out.stdout).expect("still one JSON object");
    let z = &v["axes"]["z"];
    assert_eq!(z["stable_discrete"], false);
    assert_eq!(z["stable_continuous"], true);
    assert_eq!(v["stable"], false);
    assert!(pairs(&z["discrete_poles"]).iter().any(|p| p.norm() > 1.0));
    let bound = z["max_stable_ke_discrete"].as_f64().unwrap();
    assert!(bound > 1e6 && bound < 1e8, "{bound}");
    let out = tdyn(&["analyze", "--ke", "1e8", "--tick", "timer"]);
    assert_eq!(out.code, 3, "{}", out.stderr);
    assert!(out.stdout.contains("verdict: UNSTABLE"), "{}", out.stdout);
    assert!(out.stdout.contains("exit code 3"), "{}", out.stdout);
    assert!(
        out.stdout.contains("inside unit circle: NO"),
        "{}",
        out.stdout
    );
}

#[test]
fn analyze_plots_writes_bode_and_step_png_for_axes_with_h() {
    let dir = temp_dir("plots");
    let out = tdyn(&["analyze", "--plots", dir.to_str().unwrap()]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    for f in ["bode_z.png", "step_z.png"] {
        let path = dir.join(f);
        let len = std::fs::metadata(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .len();
        assert!(len > 20_000, "{f} is only {len} bytes");
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{f} is not a PNG");
    }
    // y has H = 0: no sensitivity worth plotting, no files.
    assert!(!dir.join("bode_y.png").exists());
    // With --json the plots are still written and stdout stays one JSON object.
    let dir2 = temp_dir("plots_json");
    let v = tdyn_json(&["analyze", "--json", "--plots", dir2.to_str().unwrap()]);
    assert!(v["axes"]["z"].is_object());
    assert!(dir2.join("bode_z.png").exists());
}

#[test]
fn analyze_environment_comes_from_scenario_then_config_then_expected_environment() {
    let dir = temp_dir("env_source");
    let paper = paper_text();
    let stiff = paper.replacen(
        "stiffness_n_per_m = 1.0e6   # K_E",
        "stiffness_n_per_m = 2.0e6   # K_E",
        1,
    );
    assert_ne!(stiff, paper, "fixture: K_E line not found");
    let stiff_path = dir.join("stiff.toml");
    std::fs::write(&stiff_path, &stiff).unwrap();
    // Only the [controller] tables, expected environment changed.
    let start = paper.find("[controller]\n").unwrap();
    let end = paper.find("[task]\n").unwrap();
    let ctrl = paper[start..end].replacen(
        "[controller.expected_environment]  # what H was designed for; checked at start-up\nstiffness_n_per_m = 1.0e6",
        "[controller.expected_environment]\nstiffness_n_per_m = 3.0e6",
        1,
    );
    assert!(
        ctrl.contains("3.0e6"),
        "fixture: expected_environment not found"
    );
    let ctrl_path = dir.join("controller.toml");
    std::fs::write(&ctrl_path, &ctrl).unwrap();
    let (stiff_s, ctrl_s) = (stiff_path.to_str().unwrap(), ctrl_path.to_str().unwrap());

    let ke = |v: &Value| v["environment"]["ke_n_per_m"].as_f64().unwrap();
    // The config file's own [plant.environment].
    assert_eq!(
        ke(&tdyn_json(&["analyze", "--config", stiff_s, "--json"])),
        2e6
    );
    // No [plant]: [controller.expected_environment].
    let v = tdyn_json(&["analyze", "--config", ctrl_s, "--json"]);
    assert_eq!(ke(&v), 3e6);
    assert!(
        v["environment_source"]
            .as_str()
            .unwrap()
            .contains("expected_environment")
    );
    // --scenario wins over the config file; flags win over both.
    let both = [
        "analyze",
        "--config",
        ctrl_s,
        "--scenario",
        stiff_s,
        "--json",
    ];
    assert_eq!(ke(&tdyn_json(&both)), 2e6);
    let v = tdyn_json(&[&both[..], &["--ke", "5e5", "--ce", "100", "--me", "0.5"]].concat());
    assert_eq!(ke(&v), 5e5);
    assert_eq!(v["environment"]["ce_ns_per_m"], 100.0);
    assert_eq!(v["environment"]["me_kg"], 0.5);
}

#[test]
fn analyze_scenario_alone_analyses_its_own_controller() {
    let dir = temp_dir("scenario_controller");
    // H without a pole or zero at 0: tracking "none".
    let text = paper_text().replacen(
        "h_den = [1.0, 160.0, 0.0]",
        "h_den = [1.0, 160.0, 100.0]",
        1,
    );
    let path = dir.join("s.toml");
    std::fs::write(&path, text).unwrap();
    let v = tdyn_json(&["analyze", "--scenario", path.to_str().unwrap(), "--json"]);
    assert_eq!(v["axes"]["z"]["tracking"], "none");
}

#[test]
fn analyze_bad_input_exits_2_naming_the_problem() {
    let dir = temp_dir("analyze_bad");
    let missing = dir.join("nope.toml");
    let out = tdyn(&["analyze", "--config", missing.to_str().unwrap()]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("nope.toml"), "{}", out.stderr);

    let no_ctrl = dir.join("no_controller.toml");
    std::fs::write(&no_ctrl, "[scenario]\nname = \"x\"\n").unwrap();
    let out = tdyn(&["analyze", "--config", no_ctrl.to_str().unwrap()]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(
        out.stderr.contains("no [controller] table"),
        "{}",
        out.stderr
    );

    let bad_key = dir.join("bad_key.toml");
    std::fs::write(
        &bad_key,
        paper_text().replacen("kp_per_s2 = 400.0", "kp_per_s2 = \"fast\"", 1),
    )
    .unwrap();
    let out = tdyn(&["analyze", "--config", bad_key.to_str().unwrap()]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(
        out.stderr.contains("bad_key.toml:") && out.stderr.contains("[controller]"),
        "{}",
        out.stderr
    );

    let improper = dir.join("improper.toml");
    std::fs::write(
        &improper,
        paper_text().replacen(
            "h_num = [0.0640, 2.5600, 25.600]",
            "h_num = [1.0, 0.0640, 2.5600, 25.600]",
            1,
        ),
    )
    .unwrap();
    let out = tdyn(&["analyze", "--config", improper.to_str().unwrap()]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(
        out.stderr.contains("controller.axes.z") && out.stderr.contains("proper"),
        "{}",
        out.stderr
    );

    let out = tdyn(&["analyze", "--ke", "-5"]);
    assert_eq!(out.code, 2, "{}", out.stderr);
    assert!(out.stderr.contains("--ke -5"), "{}", out.stderr);
}

// ---------------------------------------------------------------------------------------
// design

const PAPER_DESIGN: [&str; 15] = [
    "design",
    "--kp",
    "400",
    "--kv",
    "40",
    "--ke",
    "1e6",
    "--mode",
    "force",
    "--k",
    "2",
    "--m",
    "2",
    "--roots",
    "-20,-20,-80+240j,-80-240j",
];

/// The `# tdyn design` comment and the table after it, from the human output.
fn snippet_of(stdout: &str) -> String {
    let start = stdout
        .find("# tdyn design")
        .unwrap_or_else(|| panic!("no snippet in:\n{stdout}"));
    stdout[start..].to_string()
}

fn axis_table<'a>(t: &'a toml::Table, axis: &str) -> &'a toml::Table {
    t["controller"]["axes"][axis].as_table().unwrap()
}

fn toml_floats(v: &toml::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_float().unwrap())
        .collect()
}

#[test]
fn design_paper_request_returns_eq19() {
    let v = tdyn_json(&[&PAPER_DESIGN[..], &["--json"]].concat());
    // Eq. 19: H = (0.064 s^2 + 2.56 s + 25.6) / (s^2 + 160 s).
    assert_rel(&floats(&v["num"]), &[0.064, 2.56, 25.6], 1e-9);
    assert_rel(&floats(&v["den"]), &[1.0, 160.0, 0.0], 1e-9);
    assert_roots_match(&pairs(&v["roots"]), &paper_roots(), 1e-6);
    assert_eq!(v["sampled"]["stable_discrete"], true);

    // The snippet the user pastes reads back as exactly the same numbers.
    let out = tdyn(&PAPER_DESIGN);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let snippet = snippet_of(&out.stdout);
    assert!(snippet.contains("force"), "{snippet}");
    assert!(snippet.contains("-80+240j"), "{snippet}");
    let t: toml::Table = snippet
        .parse()
        .unwrap_or_else(|e| panic!("snippet is not TOML ({e}):\n{snippet}"));
    let z = axis_table(&t, "z");
    assert_eq!(z["kp_per_s2"].as_float(), Some(400.0));
    assert_eq!(z["kv_per_s"].as_float(), Some(40.0));
    // serde_json (without its float_roundtrip feature) may read the last bit of a float
    // differently; the snippet itself round-trips bit for bit (design.rs unit test).
    assert_rel(&toml_floats(&z["h_num"]), &floats(&v["num"]), 1e-15);
    assert_rel(&toml_floats(&z["h_den"]), &floats(&v["den"]), 1e-15);
    assert_rel(&toml_floats(&z["h_num"]), &[0.064, 2.56, 25.6], 1e-9);
    assert_eq!(v["toml"].as_str(), Some(snippet.as_str()));
}

/// Designs `args`, pastes the snippet into the paper controller as the z axis, analyses it
/// against the same environment, and checks the contact roots against `want`.
fn design_round_trip(name: &str, args: &[&str], env: [&str; 3], want: &[C64]) {
    let [ke, ce, me] = env;
    let full = [&["design"][..], args, &["--ke", ke, "--ce", ce, "--me", me]].concat();
    let out = tdyn(&full);
    assert_eq!(out.code, 0, "{full:?}: {}{}", out.stdout, out.stderr);
    let snippet = snippet_of(&out.stdout);
    // Replace the paper's [controller.axes.z] table (up to the blank line after it) by the
    // snippet's table, as a user pasting it would.
    let table = &snippet[snippet.find("[controller.axes.z]").unwrap()..];
    let paper = paper_text();
    let start = paper.find("[controller.axes.z]").unwrap();
    let end = start + paper[start..].find("\n\n").unwrap();
    let config = format!("{}{}{}", &paper[..start], table.trim_end(), &paper[end..]);
    let dir = temp_dir(name);
    let path = dir.join("designed.toml");
    std::fs::write(&path, &config).unwrap();
    let v = tdyn_json(&[
        "analyze",
        "--config",
        path.to_str().unwrap(),
        "--ke",
        ke,
        "--ce",
        ce,
        "--me",
        me,
        "--json",
    ]);
    let z = &v["axes"]["z"];
    assert_roots_match(&pairs(&z["continuous_roots"]), want, 1e-6);
    assert_eq!(z["stable_continuous"], true);
}

#[test]
fn design_higher_orders_with_mass_and_damping_round_trip_through_analyze() {
    let r = |v: &[f64]| v.iter().map(|x| c(*x, 0.0)).collect::<Vec<_>>();
    // k = 4, force tracking, environment with mass and damping.
    design_round_trip(
        "k4_force",
        &[
            "--kp",
            "400",
            "--kv",
            "40",
            "--mode",
            "force",
            "--k",
            "4",
            "--m",
            "2",
            "--roots",
            "-20,-20,-80,-80,-100,-120",
        ],
        ["1e6", "200", "2"],
        &r(&[-20.0, -20.0, -80.0, -80.0, -100.0, -120.0]),
    );
    // k = 6, the largest order the issue asks for.
    design_round_trip(
        "k6_force",
        &[
            "--kp",
            "400",
            "--kv",
            "40",
            "--mode",
            "force",
            "--k",
            "6",
            "--m",
            "2",
            "--roots",
            "-20,-20,-80+240j,-80-240j,-150,-200,-250,-300",
        ],
        ["1e6", "100", "1"],
        &[
            c(-20.0, 0.0),
            c(-20.0, 0.0),
            c(-80.0, 240.0),
            c(-80.0, -240.0),
            c(-150.0, 0.0),
            c(-200.0, 0.0),
            c(-250.0, 0.0),
            c(-300.0, 0.0),
        ],
    );
    // k = m = 2 with mass: the leading coefficient 1 + M_E B_0 is not 1.
    design_round_trip(
        "k2_mass",
        &[
            "--kp",
            "400",
            "--kv",
            "40",
            "--mode",
            "force",
            "--k",
            "2",
            "--m",
            "2",
            "--roots",
            "-30,-40,-60+90j,-60-90j",
        ],
        ["5e5", "50", "1.5"],
        &[
            c(-30.0, 0.0),
            c(-40.0, 0.0),
            c(-60.0, 90.0),
            c(-60.0, -90.0),
        ],
    );
    // Position tracking, k = 3, other gains.
    design_round_trip(
        "k3_position",
        &[
            "--kp",
            "900",
            "--kv",
            "60",
            "--mode",
            "position",
            "--k",
            "3",
            "--m",
            "2",
            "--roots",
            "-25,-50+50j,-50-50j,-150,-200",
        ],
        ["2e5", "300", "0.5"],
        &[
            c(-25.0, 0.0),
            c(-50.0, 50.0),
            c(-50.0, -50.0),
            c(-150.0, 0.0),
            c(-200.0, 0.0),
        ],
    );
}

/// `tdyn design` with `changes` applied to the paper request must exit 2 and say `needle`.
fn assert_refused(changes: &[(&str, &str)], needle: &str) {
    let mut args: Vec<String> = PAPER_DESIGN.iter().map(|s| s.to_string()).collect();
    for (flag, value) in changes {
        match args.iter().position(|a| a == flag) {
            Some(i) => args[i + 1] = value.to_string(),
            None => args.extend([flag.to_string(), value.to_string()]),
        }
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = tdyn(&refs);
    assert_eq!(out.code, 2, "{args:?}: {}{}", out.stdout, out.stderr);
    assert!(
        out.stderr.contains(needle),
        "{args:?}: stderr does not name {needle:?}:\n{}",
        out.stderr
    );
    assert!(
        out.stdout.is_empty(),
        "refusal printed on stdout: {}",
        out.stdout
    );
}

#[test]
fn design_refuses_wrong_number_of_roots() {
    assert_refused(
        &[("--roots", "-20,-20,-80")],
        "give exactly 4 roots (got 3)",
    );
}

#[test]
fn design_refuses_complex_root_without_conjugate() {
    assert_refused(
        &[("--roots", "-20,-20,-80+240j,-80-200j")],
        "has no conjugate",
    );
}

#[test]
fn design_refuses_unstable_root() {
    assert_refused(
        &[("--roots", "-20,10,-80+240j,-80-240j")],
        "not in the open left half-plane",
    );
}

#[test]
fn design_refuses_mode_the_orders_cannot_give() {
    assert_refused(
        &[("--mode", "position"), ("--m", "0")],
        "Position tracking needs a zero of H at the origin",
    );
    assert_refused(
        &[("--k", "0"), ("--m", "0"), ("--roots", "-20,-30")],
        "Force tracking needs a pole of H at the origin",
    );
}

#[test]
fn design_refuses_orders_that_leave_the_system_non_square() {
    assert_refused(
        &[
            ("--k", "3"),
            ("--m", "1"),
            ("--roots", "-20,-20,-80+240j,-80-240j,-300"),
        ],
        "overdetermined",
    );
    assert_refused(
        &[
            ("--k", "3"),
            ("--m", "3"),
            ("--roots", "-20,-20,-80+240j,-80-240j,-300"),
        ],
        "underdetermined",
    );
}

#[test]
fn design_refuses_improper_compensator() {
    assert_refused(&[("--m", "3")], "H must be proper");
}

#[test]
fn design_refuses_a_non_coprime_result() {
    // A k = 2, m = 0 force design exists for these roots: D' = s (s + 100), N' = 0.1, so
    // G D' + K_E N' = s^4 + 140 s^3 + 4400 s^2 + 40000 s + 1e5. Asking k = 3, m = 2 for
    // those roots plus -50 has the unique answer D = D' (s + 50), N = N' (s + 50).
    let q = Poly::from_highest_first(&[1.0, 140.0, 4400.0, 40000.0, 1e5]);
    let mut roots = q.roots().unwrap();
    roots.push(c(-50.0, 0.0));
    let text = roots
        .iter()
        .map(|z| format!("{}{:+}j", z.re, z.im))
        .collect::<Vec<_>>()
        .join(",");
    assert_refused(
        &[("--k", "3"), ("--m", "2"), ("--roots", &text)],
        "H is not coprime",
    );
}

#[test]
fn design_refuses_a_vanishing_numerator() {
    // G's own roots plus two more: the position design is N = 0, D = (s + 50)(s + 60).
    assert_refused(
        &[("--mode", "position"), ("--roots", "-20,-20,-50,-60")],
        "the solution is N = 0",
    );
}

#[test]
fn design_refuses_singular_equations() {
    // No environment (E = 0): N does not enter G D + E N at all.
    assert_refused(&[("--ke", "0")], "singular");
}

#[test]
fn design_refuses_bad_numbers_and_names() {
    assert_refused(&[("--ke", "-1e6")], "--ke -1000000.0: out of range");
    assert_refused(
        &[("--roots", "-20,-20,-80+240j,abc")],
        "cannot read root \"abc\"",
    );
    assert_refused(&[("--axis", "x")], "the planar arm has axes y and z");
}

// ---------------------------------------------------------------------------------------
// the loop as it runs: effective mass, the timing's delay, exit codes, bad numbers

/// A copy of the paper scenario with `edits` applied (each must apply), written to `dir`.
fn scenario_with(dir: &std::path::Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = paper_text();
    for (old, new) in edits {
        assert!(
            text.contains(old),
            "fixture: {old:?} not in the paper scenario"
        );
        text = text.replacen(old, new, 1);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn bounds_by_delay(z: &Value) -> Vec<(u64, f64)> {
    z["max_stable_ke_by_extra_delay"]
        .as_array()
        .expect("bound table")
        .iter()
        .map(|b| {
            (
                b["torque_delay_cycles"].as_u64().unwrap(),
                b["max_stable_ke"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// The verdict assumes the delay the timing produces and says why: 1 cycle for the paper's
/// timer tick against a real-time plant, 0 for lockstep or tick = state, plus the plant's
/// study option; the effective mass is the controller model's at the lightest pose of the
/// task's path (issue 20: the paper's slide ends at y = 2.95 m, where the arm is lighter than
/// at the start, 6.90 kg).
#[test]
fn analyze_assumes_the_timings_delay_and_the_arms_effective_mass() {
    // The paper scenario ships the locked tick (no delay cycle): the timer's cycle is asked for.
    let v = tdyn_json(&["analyze", "--json", "--tick", "timer"]);
    let t = &v["timing"];
    assert_eq!(
        (t["plant_clock"].as_str(), t["tick"].as_str()),
        (Some("realtime"), Some("timer"))
    );
    assert_eq!(t["timing_delay_cycles"], 1);
    assert!(t["reason"].as_str().unwrap().contains("phase"), "{t}");
    assert_eq!(v["contact_pose_m"][0], 2.95);
    let z = &v["axes"]["z"];
    let m = z["m_eff_kg"].as_f64().unwrap();
    assert!((5.0..5.1).contains(&m), "m_eff {m}");
    assert_eq!(z["sampled_model"], "contact_mode");
    assert_eq!(z["environment_along_axis"], true);
    assert_eq!(v["axes"]["y"]["environment_along_axis"], false);
    // Bounds for torque delay 1, 2, 3 (issue 20: a lockstep run at 1.47e7 with one cycle
    // diverges; the start pose's mass put the bound at 1.97e7).
    let b = bounds_by_delay(z);
    assert_eq!(b.iter().map(|x| x.0).collect::<Vec<_>>(), [1, 2, 3]);
    assert!((1.3e7..1.47e7).contains(&b[0].1), "{b:?}");
    assert!(b[0].1 > b[1].1 && b[1].1 > b[2].1 && b[2].1 > 1e6, "{b:?}");
    assert_eq!(z["max_stable_ke_discrete"].as_f64(), Some(b[0].1));

    // Lockstep and tick = state: no delay; the bound is the thin band below phase = pi (at
    // the lightest pose's 5.05 kg).
    for flags in [&["--plant-clock", "lockstep"][..], &["--tick", "state"][..]] {
        let v = tdyn_json(&[&["analyze", "--json"][..], flags].concat());
        assert_eq!(v["timing"]["torque_delay_cycles"], 0, "{flags:?}");
        let b = bounds_by_delay(&v["axes"]["z"]);
        assert_eq!(b[0].0, 0);
        assert!((4.8e7..5.0e7).contains(&b[0].1), "{flags:?}: {b:?}");
    }

    // The plant's study options from the scenario, and the flags over them.
    let dir = temp_dir("timing");
    let path = scenario_with(
        &dir,
        "delayed.toml",
        &[
            ("clock = \"realtime\"", "clock = \"lockstep\""),
            (
                "[plant.arm]",
                "torque_delay_cycles = 2\nsensor_delay_cycles = 1\n\n[plant.arm]",
            ),
        ],
    );
    let p = path.to_str().unwrap();
    let v = tdyn_json(&["analyze", "--scenario", p, "--json"]);
    let t = &v["timing"];
    assert_eq!(t["timing_delay_cycles"], 0);
    assert_eq!(t["torque_delay_cycles"], 2);
    assert_eq!(t["sensor_delay_cycles"], 1);
    assert!(
        t["source"]
            .as_str()
            .unwrap()
            .contains("plant.torque_delay_cycles"),
        "{t}"
    );
    let v = tdyn_json(&[
        "analyze",
        "--scenario",
        p,
        "--torque-delay",
        "0",
        "--sensor-delay",
        "0",
        "--json",
    ]);
    assert_eq!(v["timing"]["torque_delay_cycles"], 0);
    assert_eq!(v["timing"]["sensor_delay_cycles"], 0);
    let text = tdyn(&["analyze", "--scenario", p]).stdout;
    assert!(
        text.contains("delay assumed: torque 2 cycles, sensor 1 cycle"),
        "{text}"
    );
    assert!(text.contains("m_eff = 5.05321 kg"), "{text}");
}

#[test]
fn analyze_help_documents_exit_code_3() {
    let out = tdyn(&["analyze", "--help"]);
    assert_eq!(out.code, 0);
    assert!(
        out.stdout.contains("3 a loop is unstable"),
        "{}",
        out.stdout
    );
    assert!(out.stdout.contains("--torque-delay"), "{}", out.stdout);
}

/// Extreme or non-finite numbers are refused at once with exit 2 and the option's or key's
/// name (they used to spin the eigenvalue iteration forever).
#[test]
fn analyze_and_design_refuse_extreme_numbers_naming_them() {
    for (args, needle) in [
        (&["--ke", "1e300"][..], "--ke 1e300"),
        (&["--ke", "nan"][..], "--ke NaN"),
        (&["--ke", "inf"][..], "--ke inf"),
        (&["--ce", "1e30"][..], "--ce 1e30"),
        (&["--me", "-1"][..], "--me -1.0"),
        (&["--ce", "1e-300"][..], "--ce 1e-300"),
        (&["--torque-delay", "17"][..], "--torque-delay = 17"),
        (
            &["--sensor-delay", "1000000"][..],
            "--sensor-delay = 1000000",
        ),
    ] {
        let out = tdyn(&[&["analyze"][..], args].concat());
        assert_eq!(out.code, 2, "{args:?}: {}{}", out.stdout, out.stderr);
        assert!(out.stderr.contains(needle), "{args:?}: {}", out.stderr);
    }
    let dir = temp_dir("extreme");
    for (old, new, needle) in [
        (
            "kp_per_s2 = 400.0\nkv_per_s = 40.0\nh_num = [0.0640",
            "kp_per_s2 = 1e300\nkv_per_s = 40.0\nh_num = [0.0640",
            "Kp = 1e300",
        ),
        (
            "kp_per_s2 = 400.0\nkv_per_s = 40.0\nh_num = [0.0640",
            "kp_per_s2 = 1e-300\nkv_per_s = 40.0\nh_num = [0.0640",
            "controller.axes.z",
        ),
        (
            "period_s = 0.001            # 1 kHz",
            "period_s = 1e-300",
            "period_s = 1e-300",
        ),
        (
            "stiffness_n_per_m = 1.0e6   # K_E",
            "stiffness_n_per_m = 1.0e300   # K_E",
            "plant.environment.stiffness_n_per_m = 1e300",
        ),
        (
            "[plant.arm]",
            "torque_delay_cycles = 99\n[plant.arm]",
            "plant.torque_delay_cycles = 99",
        ),
    ] {
        let path = scenario_with(&dir, "x.toml", &[(old, new)]);
        let out = tdyn(&["analyze", "--config", path.to_str().unwrap()]);
        let stable_or_refused = out.code == 2 && out.stderr.contains(needle);
        // A tiny Kp is a valid (if useless) gain: then the answer must still come back.
        let answered = needle == "controller.axes.z" && (out.code == 0 || out.code == 3);
        assert!(
            stable_or_refused || answered,
            "{new}: {}{}",
            out.stdout,
            out.stderr
        );
    }
    for (changes, needle) in [
        (&[("--kp", "1e-300")][..], "--kp 1e-300"),
        (&[("--kp", "1e300")][..], "--kp 1e300"),
        (&[("--kv", "nan")][..], "--kv NaN"),
        (&[("--ke", "1e300")][..], "--ke 1e300"),
        (&[("--me", "inf")][..], "--me inf"),
        (&[("--period-s", "1e-300")][..], "--period-s 1e-300"),
        (&[("--period-s", "nan")][..], "--period-s NaN"),
        (&[("--m-eff", "-3")][..], "--m-eff -3.0"),
        (&[("--torque-delay", "40")][..], "--torque-delay 40"),
        (&[("--k", "13")][..], "--k 13"),
        (
            &[("--roots", "-1e200,-20,-80+240j,-80-240j")][..],
            "out of range",
        ),
    ] {
        assert_refused(changes, needle);
    }
}

/// `tdyn design` checks the designed loop as it runs: the paper arm's effective mass by
/// default, one cycle of torque delay by default, bounds for one and two cycles more.
#[test]
fn design_checks_the_sampled_loop_with_m_eff_and_delay() {
    let v = tdyn_json(&[&PAPER_DESIGN[..], &["--json"]].concat());
    let s = &v["sampled"];
    assert!(
        (s["m_eff_kg"].as_f64().unwrap() - 6.900511176195853).abs() < 1e-9,
        "{s}"
    );
    assert_eq!(s["torque_delay_cycles"], 1);
    let k1 = s["max_stable_ke_discrete"].as_f64().unwrap();
    assert!((1.8e7..3e7).contains(&k1), "{s}");
    let v0 = tdyn_json(&[&PAPER_DESIGN[..], &["--torque-delay", "0", "--json"]].concat());
    let k0 = v0["sampled"]["max_stable_ke_discrete"].as_f64().unwrap();
    assert!(k0 > 3.0 * k1, "no delay {k0} vs one cycle {k1}");
    let heavy = tdyn_json(&[&PAPER_DESIGN[..], &["--m-eff", "1e6", "--json"]].concat());
    // A very heavy arm is the rigid-arm limit: the held J^T f_s cancels the contact force.
    let kh = heavy["sampled"]["max_stable_ke_discrete"].as_f64().unwrap();
    assert!(kh < k1, "heavy arm {kh} vs 6.9 kg {k1}");
    let out = tdyn(&PAPER_DESIGN);
    assert!(
        out.stdout.contains("m_eff = 6.90051 kg, torque delay 1"),
        "{}",
        out.stdout
    );
}
