//! Bad input fails at start with the file, the key and what is expected; a controller
//! without a plant waits, says so, and gives up with a clear message.

use std::time::Duration;

use tdyn_tests::{Sandbox, paper_scenario, run_with_timeout};

fn stderr_of(sb: &Sandbox, bin: &str, args: &[&str]) -> (i32, String) {
    let mut cmd = sb.command(bin);
    cmd.args(args);
    let o = run_with_timeout(cmd, Duration::from_secs(60));
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

#[test]
fn malformed_scenario_names_file_line_and_problem() {
    let sb = Sandbox::new("malformed");
    let path = sb.write("bad.toml", "[scenario]\nname = \"x\"\nduration_s = = 6\n");
    for bin in ["controller", "plant-sim"] {
        let (code, err) = stderr_of(&sb, bin, &["--scenario", path.to_str().unwrap(), "--check"]);
        assert_eq!(code, 2, "{bin}: {err}");
        assert!(
            err.contains("bad.toml:3"),
            "{bin} names the file and line: {err}"
        );
        assert!(!err.contains("panicked"), "{bin}: {err}");
    }
    let (code, err) = stderr_of(&sb, "tdyn", &["run", "--scenario", path.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("bad.toml:3"), "{err}");
}

#[test]
fn incomplete_scenario_names_the_missing_key() {
    let sb = Sandbox::new("incomplete");
    let text = paper_scenario().replacen("kv_per_s = 40.0\nh_num = [0.0640", "h_num = [0.0640", 1);
    let path = sb.write("incomplete.toml", &text);
    let (code, err) = stderr_of(
        &sb,
        "controller",
        &["--scenario", path.to_str().unwrap(), "--check"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("incomplete.toml") && err.contains("missing field `kv_per_s`"),
        "{err}"
    );
}

#[test]
fn wrong_type_and_unknown_key_are_named() {
    let sb = Sandbox::new("wrongtype");
    let text = paper_scenario().replacen("substeps = 10", "substeps = \"ten\"", 1);
    let path = sb.write("wrongtype.toml", &text);
    let (code, err) = stderr_of(
        &sb,
        "plant-sim",
        &["--scenario", path.to_str().unwrap(), "--check"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("wrongtype.toml:18")
            && err.contains("substeps = \"ten\": give a whole number"),
        "{err}"
    );
    let text = paper_scenario().replacen("[plant.arm]", "[plant.arm]\nlenght_m = 2.0", 1);
    let path = sb.write("unknown.toml", &text);
    let (code, err) = stderr_of(
        &sb,
        "plant-sim",
        &["--scenario", path.to_str().unwrap(), "--check"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("unknown field `lenght_m`"), "{err}");
}

#[test]
fn inconsistent_values_name_the_key_and_the_fix() {
    let sb = Sandbox::new("inconsistent");
    let cases = [
        (
            "plant-sim",
            "stiffness_n_per_m = 1.0e6   # K_E",
            "stiffness_n_per_m = -1.0",
            "plant.environment.stiffness_n_per_m",
        ),
        (
            "plant-sim",
            "substeps = 10",
            "substeps = 1",
            "plant.substeps",
        ),
        (
            "plant-sim",
            "mass_kg = [10.0, 10.0]\ninertia_kgm2",
            "mass_kg = [-10.0, 10.0]\ninertia_kgm2",
            "plant.arm.mass_kg[0]",
        ),
        (
            "controller",
            "kv_per_s = 40.0",
            "kv_per_s = 0.0",
            "controller.axes.y.kv_per_s",
        ),
        (
            "controller",
            "h_den = [1.0, 160.0, 0.0]",
            "h_den = [160.0, 0.0]",
            "controller.axes.z.h_num / h_den",
        ),
    ];
    for (bin, old, new, key) in cases {
        let text = paper_scenario().replacen(old, new, 1);
        assert_ne!(text, paper_scenario(), "fixture {old:?}");
        let path = sb.write("case.toml", &text);
        let (code, err) = stderr_of(&sb, bin, &["--scenario", path.to_str().unwrap(), "--check"]);
        assert_eq!(code, 2, "{bin} {new}: {err}");
        assert!(
            err.contains(key),
            "{bin} {new}: message should name {key}: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn controller_without_plant_waits_says_so_and_gives_up() {
    let sb = Sandbox::new("noplant");
    let text = paper_scenario().replacen("wait_for_plant_s = 10.0", "wait_for_plant_s = 1.0", 1);
    let path = sb.write("noplant.toml", &text);
    let (code, err) = stderr_of(&sb, "controller", &["--scenario", path.to_str().unwrap()]);
    assert_eq!(code, 3, "{err}");
    assert!(
        err.contains("waiting for joint_state"),
        "says it waits: {err}"
    );
    assert!(
        err.contains("no joint_state arrived") && err.contains("start plant-sim"),
        "says what to do: {err}"
    );
}

#[test]
fn zero_length_link_names_the_key_in_both_processes() {
    let sb = Sandbox::new("zerolink");
    let cases = [
        (
            "plant-sim",
            "[plant.arm]                 # true arm (the paper's Fig. 3)\nlink_length_m = [2.0, 2.0]",
            "[plant.arm]\nlink_length_m = [2.0, 0.0]",
            "plant.arm.link_length_m[1]",
        ),
        (
            "controller",
            "[controller.model]          # the controller's estimate of the arm (here: exact)\nlink_length_m = [2.0, 2.0]",
            "[controller.model]\nlink_length_m = [0.0, 2.0]",
            "controller.model.link_length_m[0]",
        ),
    ];
    for (bin, old, new, key) in cases {
        let text = tdyn_tests::edit(&paper_scenario(), old, new);
        let path = sb.write("zerolink.toml", &text);
        let (code, err) = stderr_of(&sb, bin, &["--scenario", path.to_str().unwrap(), "--check"]);
        assert_eq!(code, 2, "{bin}: {err}");
        assert!(
            err.contains("zerolink.toml") && err.contains(key) && err.contains("must be > 0 m"),
            "{bin}: message should name the file, {key} and what is expected: {err}"
        );
        assert!(!err.contains("panicked"), "{err}");
        // `tdyn run` validates both sides before starting anything.
        let (code, err) = stderr_of(&sb, "tdyn", &["run", "--scenario", path.to_str().unwrap()]);
        assert_eq!(code, 2, "tdyn run: {err}");
        assert!(err.contains(key), "tdyn run names {key}: {err}");
    }
}

/// Ten times the numerator of Eq. 19: the contact loop is unstable against the expected
/// environment. The controller refuses to start (with or without `--check`) and prints the
/// roots; `--allow-unstable` lets it through.
#[test]
fn unstable_compensator_is_refused_with_its_roots_unless_allowed() {
    let sb = Sandbox::new("unstable");
    let text = tdyn_tests::edit(
        &paper_scenario(),
        "h_num = [0.0640, 2.5600, 25.600]",
        "h_num = [0.640, 25.600, 256.00]",
    );
    let path = sb.write("unstable.toml", &text);
    let p = path.to_str().unwrap();
    for args in [&["--scenario", p, "--check"][..], &["--scenario", p][..]] {
        let (code, err) = stderr_of(&sb, "controller", args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(
            err.contains("unstable.toml") && err.contains("controller.axes.z"),
            "names the file and the axis key: {err}"
        );
        assert!(
            err.contains("unstable")
                && err.contains("roots of G D + E N: [")
                && err.contains("largest |z|"),
            "gives the roots: {err}"
        );
        assert!(
            err.contains("allow_unstable"),
            "says how to override for a study: {err}"
        );
        assert!(
            !err.contains("waiting for joint_state"),
            "refused before touching the bus: {err}"
        );
    }
    let mut cmd = sb.command("controller");
    cmd.args(["--scenario", p, "--check", "--allow-unstable"]);
    let o = run_with_timeout(cmd, Duration::from_secs(60));
    assert!(
        o.status.success(),
        "--allow-unstable passes --check: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("configuration is valid"));
}

/// Values that each pass on their own but cannot work together, values that would hang or
/// exhaust a process, and paths that cannot work: every case is refused at start with exit 2
/// and a message naming the key (or the flag), by the binary that reads it. Each case runs
/// with a safety timeout only; what is asserted is the code and the message.
#[test]
fn bad_input_table_is_refused_at_start_with_exit_2_naming_the_key() {
    let sb = Sandbox::new("bad_table");
    let paper = paper_scenario();
    let fifo = sb.dir.join("fifo.toml");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let edit = |old: &str, new: &str| {
        assert!(paper.contains(old), "fixture: {old:?}");
        paper.replacen(old, new, 1)
    };
    // (name, binary, scenario text, extra args, what the message must contain)
    let cases: Vec<(&str, &str, String, Vec<String>, &str)> = vec![
        (
            "task out of reach",
            "controller",
            edit("to_m = 2.95", "to_m = 4.5"),
            vec![],
            "task.position",
        ),
        (
            "task starts out of reach",
            "controller",
            edit("start_x_m = [2.05, 0.0]", "start_x_m = [5.0, 0.0]"),
            vec![],
            "task.start_x_m",
        ),
        (
            "periods differ",
            "controller",
            edit(
                "period_s = 0.001            # state publish period",
                "period_s = 0.002            # state publish period",
            ),
            vec![],
            "plant.period_s",
        ),
        (
            "start pose beyond the watchdog",
            "controller",
            edit(
                "q_limit_rad = [6.2832, 6.2832]",
                "q_limit_rad = [6.2832, 1.0]",
            ),
            vec![],
            "plant.start.tip_m",
        ),
        (
            "segment past the end",
            "controller",
            edit("duration_s = 6.0", "duration_s = 4.8"),
            vec![],
            ".end_s",
        ),
        (
            "empty h_num",
            "controller",
            edit("h_num = [0.0640, 2.5600, 25.600]", "h_num = []"),
            vec![],
            "controller.axes.z.h_num",
        ),
        (
            "more values than joints",
            "controller",
            edit(
                "\ndamping_nms_per_rad = [60.0, 60.0]",
                "\ndamping_nms_per_rad = [60.0, 60.0, 60.0]",
            ),
            vec![],
            "controller.safe.damping_nms_per_rad",
        ),
        (
            "extreme stiffness",
            "controller",
            edit(
                "stiffness_n_per_m = 1.0e6\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
                "stiffness_n_per_m = 1.0e300\ndamping_ns_per_m = 0.0\nmass_kg = 0.0\n\n[controller.watchdog]",
            ),
            vec![],
            "controller.expected_environment.stiffness_n_per_m",
        ),
        (
            "endless task",
            "controller",
            edit("duration_s = 6.0", "duration_s = 1e300"),
            vec![],
            "scenario.duration_s",
        ),
        (
            "substeps in the billions",
            "plant-sim",
            edit("substeps = 10", "substeps = 4000000000"),
            vec![],
            "plant.substeps",
        ),
        (
            "plant limits per joint",
            "plant-sim",
            edit(
                "tau_max_nm = [1500.0, 1500.0]   # the plant's own",
                "tau_max_nm = [1500.0, 1500.0, 1.0]   # the plant's own",
            ),
            vec![],
            "plant.bridge.tau_max_nm",
        ),
        (
            "sensor values per axis",
            "plant-sim",
            edit(
                "force_bias_n = [0.0, 0.0]",
                "force_bias_n = [0.0, 0.0, 1.0]",
            ),
            vec![],
            "expected exactly 2 values",
        ),
    ];
    // (name, binary, scenario text or none, extra arguments, expected text)
    type Case<'a> = (&'a str, &'a str, Option<String>, Vec<String>, &'a str);
    let mut file_cases: Vec<Case> = cases
        .into_iter()
        .map(|(n, b, t, a, w)| (n, b, Some(t), a, w))
        .collect();
    for bin in ["controller", "plant-sim"] {
        file_cases.push((
            "scenario is /dev/zero",
            bin,
            None,
            vec!["--scenario".into(), "/dev/zero".into()],
            "not a regular file",
        ));
        file_cases.push((
            "scenario is a FIFO",
            bin,
            None,
            vec!["--scenario".into(), fifo.display().to_string()],
            "not a regular file",
        ));
        file_cases.push((
            "prefix too long for the root",
            bin,
            None,
            vec!["--prefix".into(), "p".repeat(60)],
            "at most",
        ));
    }
    file_cases.push((
        "record path unusable",
        "controller",
        None,
        vec![
            "--record".into(),
            sb.dir.join("no/such/dir/r.bin").display().to_string(),
        ],
        "no/such/dir/r.bin",
    ));
    for (i, (name, bin, text, extra, want)) in file_cases.iter().enumerate() {
        let mut args: Vec<String> = Vec::new();
        if let Some(text) = text {
            let path = sb.write(&format!("case{i}.toml"), text);
            args.extend([
                "--scenario".to_string(),
                path.display().to_string(),
                "--check".into(),
            ]);
        }
        args.extend(extra.iter().cloned());
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let t0 = std::time::Instant::now();
        let (code, err) = stderr_of(&sb, bin, &refs);
        eprintln!("{name} ({bin}): exit {code} after {:?}", t0.elapsed());
        assert_eq!(code, 2, "{name} ({bin}): {err}");
        assert!(
            err.contains(want),
            "{name} ({bin}) must name {want:?}: {err}"
        );
        assert!(!err.contains("panicked"), "{name}: {err}");
    }
}
