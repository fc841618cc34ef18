//! A bridge in Python closes the loop with the unmodified controller: `bridges/mujoco/
//! tdyn_mujoco.py` (MuJoCo integrates the arm, served through `bridges/python/tdyn_bridge.py`
//! over the C ABI) against the real `controller` binary. In lockstep, the paper's arm
//! reproduces plant-sim's figures within 2 % of f_d, 1 ms and 1 mm, from its MJCF and from
//! its URDF, with the bridge's stiff surface and with MuJoCo's own contact; MuJoCo's default
//! soft contact still lets the force settle at f_d; in real time the task runs to its end.
//!
//! Needs a Python with `mujoco` and `numpy`: `$TDYN_BRIDGE_PYTHON`, else the virtual
//! environment `.ci/run` makes in `target/bridges-venv`. Without one the tests say so and
//! pass, unless `$TDYN_REQUIRE_BRIDGE_VENV` is set (as `.ci/run` does): then they fail.

mod bridge_common;

use std::path::{Path, PathBuf};
use std::process::Command;

use bridge_common::{
    F_D_N, RUN_TIMEOUT, assert_matches_plant_sim, bridge_lib_dir, record_figures,
    record_figures_of, workspace,
};
use serde_json::Value;
use tdyn_tests::{Sandbox, run_with_timeout};

/// The Python to run the bridge with, or `None` (with the reason printed) to skip.
fn python() -> Option<PathBuf> {
    let candidate = std::env::var_os("TDYN_BRIDGE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("target/bridges-venv/bin/python"));
    let ok = Command::new(&candidate)
        .args(["-c", "import mujoco, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(candidate);
    }
    let why = format!(
        "{} cannot import mujoco and numpy: create it with `python3 -m venv target/bridges-venv && target/bridges-venv/bin/pip install mujoco numpy` (as .ci/run does), or set $TDYN_BRIDGE_PYTHON",
        candidate.display()
    );
    assert!(
        std::env::var_os("TDYN_REQUIRE_BRIDGE_VENV").is_none(),
        "the MuJoCo bridge tests must run here: {why}"
    );
    eprintln!("skipped: {why}");
    None
}

/// Runs the MuJoCo bridge with `args` and the controller on the paper scenario; returns the
/// figures of the controller's record and the bridge's summary.
fn run(py: &Path, test: &str, args: &[&str]) -> (Value, Value) {
    // The reference first: it runs a loop of its own.
    bridge_common::plant_sim_figures();
    run_on(py, test, None, args)
}

/// [`run`] on `scenario` (bridge, controller and figures; default: the paper scenario).
fn run_on(py: &Path, test: &str, scenario: Option<&Path>, args: &[&str]) -> (Value, Value) {
    let _one = bridge_common::one_loop_at_a_time();
    let sb = Sandbox::new(test);
    let summary = sb.dir.join("bridge.json");
    let mut bridge = Command::new(py);
    bridge.arg(workspace().join("bridges/mujoco/tdyn_mujoco.py"));
    if let Some(s) = scenario {
        bridge.arg("--scenario").arg(s);
    }
    bridge
        .args(args)
        .arg("--until-released")
        .arg("--summary")
        .arg(&summary)
        .env("TDYN_PREFIX", &sb.prefix)
        .env("TDYN_IOX_ROOT", tdyn_tests::TEST_ROOT)
        .env(
            "TDYN_BRIDGE_LIB",
            bridge_lib_dir().join("libtdyn_bridge_c.so"),
        )
        .env("RUST_LOG", "info")
        .current_dir(&sb.dir);
    let mut bridge = sb.spawn("tdyn_mujoco", bridge);
    let record = sb.dir.join("record.bin");
    let mut ctrl = sb.command("controller");
    ctrl.arg("--record").arg(&record);
    if let Some(s) = scenario {
        ctrl.arg("--scenario").arg(s);
    }
    let out = run_with_timeout(ctrl, RUN_TIMEOUT);
    assert!(
        out.status.success(),
        "controller failed ({}):\n{}\nbridge:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr),
        bridge.log()
    );
    let st = bridge.wait(RUN_TIMEOUT);
    assert!(st.success(), "tdyn_mujoco failed ({st}):\n{}", bridge.log());
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("bridge summary"))
            .expect("bridge summary is JSON");
    assert_eq!(summary["foreign_torques"], 0, "{summary}");
    assert_eq!(summary["rejected_torques"], 0, "{summary}");
    assert_eq!(
        summary["controller_released"], true,
        "the final command came: {summary}"
    );
    let figures = match scenario {
        None => record_figures(&sb, &record),
        Some(_) => record_figures_of(&sb, &record, scenario),
    };
    (figures, summary)
}

#[test]
fn mujoco_bridge_surface_reproduces_plant_sims_lockstep_figures() {
    let Some(py) = python() else { return };
    let (figures, summary) = run(&py, "mujoco_surface", &["--clock", "lockstep"]);
    assert_eq!(summary["missed_torques"], 0, "{summary}");
    assert_eq!(figures["rows"], 6000);
    assert_matches_plant_sim("MuJoCo, MJCF, the bridge's surface, lockstep", &figures);
}

#[test]
fn mujoco_own_contact_reproduces_plant_sims_lockstep_figures() {
    let Some(py) = python() else { return };
    let (figures, _) = run(
        &py,
        "mujoco_contact",
        &["--clock", "lockstep", "--contact", "mujoco"],
    );
    assert_matches_plant_sim("MuJoCo, MJCF, MuJoCo's contact at K_E, lockstep", &figures);
}

#[test]
fn mujoco_bridge_runs_the_paper_arm_from_its_urdf() {
    let Some(py) = python() else { return };
    let urdf = workspace().join("models/paper_two_link/two_link.urdf");
    let (figures, _) = run(
        &py,
        "mujoco_urdf",
        &[
            "--clock",
            "lockstep",
            "--model",
            urdf.to_str().unwrap(),
            "--tool",
            "tip",
        ],
    );
    assert_matches_plant_sim("MuJoCo, URDF, the bridge's surface, lockstep", &figures);
}

#[test]
fn mujoco_default_soft_contact_still_settles_the_force_at_f_d() {
    // MuJoCo's default soft contact (solref 0.02 1) is another environment than the paper's
    // spring: the impact differs, but H's pole at 0 still drives the force error to zero
    // (Fact 3.1b), before and after the slope.
    let Some(py) = python() else { return };
    let (figures, _) = run(
        &py,
        "mujoco_soft",
        &[
            "--clock",
            "lockstep",
            "--contact",
            "mujoco",
            "--solref",
            "0.02,1",
        ],
    );
    let p = &figures["physics"];
    eprintln!("MuJoCo's default soft contact, lockstep: {p}");
    assert_eq!(figures["completed_in_run"], true);
    for key in ["settled_error_before_n", "settled_error_after_n"] {
        let e = p[key].as_f64().unwrap_or_else(|| panic!("no {key}: {p}"));
        assert!(
            e < 0.02 * F_D_N,
            "{key} = {e} N: the force did not settle at f_d"
        );
    }
    let peak = p["impact_peak_n"].as_f64().unwrap();
    let reference = bridge_common::plant_sim_figures()["impact_peak_n"]
        .as_f64()
        .unwrap();
    assert!(
        (peak - reference).abs() > 0.02 * F_D_N,
        "a softer, damped contact changes the impact ({peak} N vs the spring's {reference} N): the option took no effect"
    );
}

#[test]
fn mujoco_bridge_in_real_time_runs_the_task_to_its_end() {
    let Some(py) = python() else { return };
    let (figures, summary) = run(&py, "mujoco_realtime", &["--clock", "realtime"]);
    assert_eq!(summary["clock"], "realtime");
    // The task ran to its end in run mode, and the arm did the task: contact, the force at
    // f_d, and back up in free space.
    assert_eq!(figures["completed_in_run"], true, "{figures}");
    let p = &figures["physics"];
    assert!(p["contact_s"].as_f64().is_some(), "{p}");
    assert!(p["final_z_m"].as_f64().unwrap() > 0.02, "{p}");
    assert!(
        summary["controller_commands"].as_u64().unwrap() > 0,
        "{summary}"
    );
}
