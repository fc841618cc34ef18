//! A bridge in C closes the loop with the unmodified controller: `bridges/c/paper_plant.c`
//! (the paper's arm and surface written in C over the C ABI of tdyn-bridge-c) is compiled
//! with `cc` against the shared and the static library, then run against the real
//! `controller` binary: in lockstep it reproduces plant-sim's figures, in real time the task
//! runs to its end. The header also compiles as C++.

mod bridge_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use bridge_common::{
    RUN_TIMEOUT, assert_matches_plant_sim, bridge_lib_dir, record_figures, workspace,
};
use tdyn_tests::{Sandbox, run_with_timeout};

/// Compiles the C bridge into the sandbox, linked against the shared library (with an rpath)
/// or the static one.
fn compile(sb: &Sandbox, linkage: &str) -> PathBuf {
    let lib = bridge_lib_dir();
    let exe = sb.dir.join(format!("paper_plant_{linkage}"));
    let mut cc = Command::new("cc");
    cc.args([
        "-std=c11",
        "-O2",
        "-Wall",
        "-Wextra",
        "-Werror",
        "-pedantic",
    ])
    .arg("-I")
    .arg(workspace().join("bridge-c/include"))
    .arg(workspace().join("bridges/c/paper_plant.c"))
    .arg("-o")
    .arg(&exe);
    match linkage {
        "shared" => {
            cc.arg(format!("-L{}", lib.display()))
                .arg("-ltdyn_bridge_c")
                .arg(format!("-Wl,-rpath,{}", lib.display()));
        }
        _ => {
            // What Rust's std needs from the C library (rustc --print native-static-libs).
            cc.arg(lib.join("libtdyn_bridge_c.a")).args([
                "-lgcc_s",
                "-lutil",
                "-lrt",
                "-lpthread",
                "-ldl",
                "-lc",
            ]);
        }
    }
    cc.arg("-lm");
    let o = cc.output().expect("cc is on the machine");
    assert!(
        o.status.success(),
        "cc ({linkage}) failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    exe
}

/// Runs the C plant and the controller on the sandbox's prefix; returns the controller's
/// record path and both logs.
fn close_the_loop(
    sb: &Sandbox,
    exe: &Path,
    plant_args: &[&str],
    controller_args: &[&str],
) -> (PathBuf, String, String) {
    let _one = bridge_common::one_loop_at_a_time();
    let mut plant = Command::new(exe);
    plant
        .args(plant_args)
        .arg("--until-released")
        .env("TDYN_PREFIX", &sb.prefix)
        .env("TDYN_IOX_ROOT", tdyn_tests::TEST_ROOT)
        .env("RUST_LOG", "info")
        .current_dir(&sb.dir);
    let mut plant = sb.spawn("paper_plant", plant);
    let record = sb.dir.join("record.bin");
    let mut ctrl = sb.command("controller");
    ctrl.args(controller_args).arg("--record").arg(&record);
    let out = run_with_timeout(ctrl, RUN_TIMEOUT);
    let ctrl_log = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "controller failed ({}):\n{ctrl_log}\nplant:\n{}",
        out.status,
        plant.log()
    );
    let st = plant.wait(RUN_TIMEOUT);
    assert!(st.success(), "paper_plant failed ({st}):\n{}", plant.log());
    (record, ctrl_log, plant.log())
}

/// The counts the C plant prints at its end.
fn plant_counts(log: &str) -> Vec<(String, u64)> {
    let line = log
        .lines()
        .find(|l| l.starts_with("paper_plant: ") && l.contains(" cycles"))
        .unwrap_or_else(|| panic!("no summary line in the plant's log:\n{log}"));
    let words: Vec<&str> = line
        .split([' ', ',', ';'])
        .filter(|w| !w.is_empty())
        .collect();
    words
        .windows(2)
        .filter_map(|w| w[0].parse().ok().map(|n| (w[1].to_string(), n)))
        .collect()
}

fn count(counts: &[(String, u64)], what: &str) -> u64 {
    counts
        .iter()
        .find(|(w, _)| w == what)
        .unwrap_or_else(|| panic!("no {what} in {counts:?}"))
        .1
}

#[test]
fn c_bridge_in_lockstep_reproduces_plant_sims_figures() {
    let sb = Sandbox::new("c_bridge_lockstep");
    let exe = compile(&sb, "static");
    let (record, ctrl_log, plant_log) = close_the_loop(&sb, &exe, &["--lockstep"], &[]);
    assert!(ctrl_log.contains("lockstep"), "{ctrl_log}");
    let figures = record_figures(&sb, &record);
    assert_eq!(figures["rows"], 6000, "the whole 6 s task at 1 kHz");
    assert_matches_plant_sim("C bridge (static library), lockstep", &figures);
    let c = plant_counts(&plant_log);
    assert!(count(&c, "cycles") >= 6000, "{c:?}");
    assert_eq!(count(&c, "missed"), 0, "lockstep never misses: {c:?}");
    assert_eq!(
        count(&c, "braked"),
        0,
        "the controller commanded from the first state: {c:?}"
    );
    assert_eq!(count(&c, "foreign"), 0);
    assert_eq!(count(&c, "rejected"), 0);
    assert!(
        plant_log.contains("the controller stopped and released the arm"),
        "the endpoint logs the final command: {plant_log}"
    );
}

#[test]
fn c_bridge_in_real_time_runs_the_task_to_its_end() {
    let sb = Sandbox::new("c_bridge_realtime");
    let exe = compile(&sb, "shared");
    let (record, ctrl_log, plant_log) = close_the_loop(&sb, &exe, &[], &[]);
    assert!(ctrl_log.contains("real time"), "{ctrl_log}");
    let figures = record_figures(&sb, &record);
    // The task ran to its end in run mode (rows may be fewer than 6000: a release the
    // loaded machine skipped still counts as task time).
    assert_eq!(
        figures["completed_in_run"], true,
        "task ended in run mode: {ctrl_log}"
    );
    // The loop closed: the arm made contact and went back up into free space at the end.
    // (How well the force settles in real time depends on this machine's load: lockstep is
    // where the figures are compared.)
    let p = &figures["physics"];
    assert!(p["contact_s"].as_f64().is_some(), "{p}");
    assert!(p["final_z_m"].as_f64().unwrap() > 0.02, "{p}");
    let c = plant_counts(&plant_log);
    assert!(count(&c, "cycles") > count(&c, "braked"), "{c:?}");
    assert_eq!(count(&c, "foreign"), 0);
    assert_eq!(count(&c, "rejected"), 0);
}

#[test]
fn c_bridge_header_compiles_as_cpp() {
    let o = Command::new("c++")
        .args([
            "-std=c++17",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-fsyntax-only",
            "-x",
            "c++",
        ])
        .arg(workspace().join("bridge-c/include/tdyn_bridge.h"))
        .output()
        .expect("c++ is on the machine");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// docs/bridges.md shows the three minimal bridges verbatim: the files are what it shows, and each
/// builds and runs (without a controller the arm stays on its brakes, every period).
#[test]
fn readme_minimal_bridges_are_the_files_and_run() {
    let readme =
        std::fs::read_to_string(workspace().join("docs/bridges.md")).expect("docs/bridges.md");
    for file in [
        "bridges/c/minimal.c",
        "bridges/python/minimal.py",
        "bridges/rust/minimal.rs",
    ] {
        let text = std::fs::read_to_string(workspace().join(file)).expect(file);
        assert!(
            readme.contains(text.trim_end()),
            "docs/bridges.md does not show {file} as it is"
        );
    }
    let sb = Sandbox::new("minimal_bridges");
    let lib = bridge_lib_dir();
    let exe = sb.dir.join("minimal_c");
    let o = Command::new("cc")
        .args([
            "-std=c11",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
        ])
        .arg("-I")
        .arg(workspace().join("bridge-c/include"))
        .arg(workspace().join("bridges/c/minimal.c"))
        .arg(format!("-L{}", lib.display()))
        .arg("-ltdyn_bridge_c")
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .arg("-o")
        .arg(&exe)
        .output()
        .expect("cc");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rust = tdyn_tests::bin_dir().join("examples/minimal_rust_bridge");
    assert!(
        rust.exists(),
        "{} was not built (cargo test builds examples)",
        rust.display()
    );
    let mut python = Command::new("python3");
    python
        .arg(workspace().join("bridges/python/minimal.py"))
        .env("TDYN_BRIDGE_LIB", lib.join("libtdyn_bridge_c.so"));
    for (name, mut cmd) in [
        ("C", Command::new(&exe)),
        ("Rust", Command::new(&rust)),
        ("Python", python),
    ] {
        let own = Sandbox::new("minimal_bridge");
        cmd.arg("50")
            .env("TDYN_PREFIX", &own.prefix)
            .env("TDYN_IOX_ROOT", tdyn_tests::TEST_ROOT)
            .current_dir(&sb.dir);
        let o = run_with_timeout(cmd, RUN_TIMEOUT);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{name}: {}\n{}",
            o.status,
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            out.contains("minimal: 50 periods, 50 on the brakes"),
            "{name}: {out}"
        );
    }
}
