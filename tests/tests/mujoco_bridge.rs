//! A bridge in Python closes the loop with the unmodified controller: `bridges/mujoco/
//! tdyn_mujoco.py` (MuJoCo integrates the arm, served through `bridges/python/tdyn_bridge.py`
//! over the C ABI) against the real `controller` binary. In lockstep, the paper's arm
//! reproduces plant-sim's figures within 2 % of f_d, 1 ms and 1 mm, from its MJCF and from
//! its URDF, with the bridge's stiff surface and with MuJoCo's own contact; MuJoCo's default
//! soft contact still lets the force settle at f_d; in real time the task runs to its end.
//! The Franka Panda from its URDF (7 joints, a 6-axis sensor) on `panda_press.toml` gives
//! plant-sim's lockstep arm figures to rounding (1e-6 N, 1e-9 m and rad).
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
    bridge_common::plant_sim_figures();
    // A Python plant on this shared 2-vCPU machine stalls now and then for tens of ms (seen:
    // 60-100 ms, in a clean CI run): the watchdog here waits 200 cycles before safe mode, so
    // the test asks what it means to (the loop closes and the task runs to its end) and the
    // stalls of the host are not read as a dead plant. The fault tests keep the default 5.
    let sb = Sandbox::new("mujoco_realtime_scenario");
    let scenario = sb.write(
        "s.toml",
        &tdyn_tests::edit(
            &tdyn_tests::paper_scenario(),
            "stale_cycles = 5",
            "stale_cycles = 200",
        ),
    );
    let (figures, summary) = run_on(
        &py,
        "mujoco_realtime",
        Some(&scenario),
        &["--clock", "realtime"],
    );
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

/// The Panda press figures compared with plant-sim's: (key, what, bound, unit). Both plants
/// integrate `M qdd + bias = tau - J^T w` with classical RK4 at the same step under the same
/// held torque, against the same plane, so they differ only by the rounding of two
/// implementations of the rigid-body terms (MuJoCo's and tdyn-model's, ~1e-15 relative): the
/// first run here agreed to 4e-10 N, 4e-15 m and 6e-14 rad. The bounds leave three orders of
/// magnitude of margin for other compilers and libms and still catch a small difference in
/// the physics: the URDF's 0.003 N m s/rad joint damping, left in MuJoCo, moved the impact
/// peak by 0.03 N, the slide's force error by 3e-3 N, its tangential error by 7e-6 m and its
/// orientation error by 2e-5 rad.
const PANDA_FIGURES: [(&str, &str, f64, &str); 12] = [
    ("contact_s", "first contact", 1e-9, "s"),
    ("impact_peak_n", "impact peak", 1e-6, "N"),
    (
        "settled_error_before_n",
        "settled force error before the slide",
        1e-6,
        "N",
    ),
    (
        "slide_worst_error_n",
        "worst force error on the slide",
        1e-6,
        "N",
    ),
    (
        "settled_error_after_n",
        "settled force error after the slide",
        1e-6,
        "N",
    ),
    ("force_after_liftoff_n", "force after lift-off", 1e-6, "N"),
    ("final_height_m", "final tool height", 1e-9, "m"),
    (
        "tangential_error_slide_m",
        "tangential error on the slide",
        1e-9,
        "m",
    ),
    (
        "orientation_error_max_rad",
        "largest orientation error",
        1e-9,
        "rad",
    ),
    (
        "orientation_error_slide_rad",
        "orientation error on the slide",
        1e-9,
        "rad",
    ),
    (
        "null_space_drift_end_rad",
        "null-space drift at the end",
        1e-9,
        "rad",
    ),
    ("self_motion_max_rad", "largest self-motion", 1e-9, "rad"),
];

#[test]
fn mujoco_bridge_runs_the_panda_press_from_its_urdf_as_plant_sim_does() {
    let Some(py) = python() else { return };
    let scenario = workspace().join("deploy/scenarios/panda_press.toml");
    let reference = bridge_common::plant_sim_summary("panda_reference", Some(&scenario));
    let reference = &reference["arm"];
    let (figures, summary) = run_on(
        &py,
        "mujoco_panda",
        Some(&scenario),
        &["--clock", "lockstep"],
    );
    assert_eq!(summary["missed_torques"], 0, "{summary}");
    assert_eq!(figures["rows"], 6000);
    assert_eq!(figures["completed_in_run"], true, "{figures}");
    assert_eq!(figures["safe_entries"], 0, "{figures}");
    let got = &figures["arm"];
    assert_eq!(got["dof"], 7, "{got}");
    eprintln!(
        "Panda press, lockstep: figure, plant-sim, MuJoCo (URDF, the bridge's plane), difference (bound)"
    );
    let mut failures = Vec::new();
    for (key, what, bound, unit) in PANDA_FIGURES {
        let r = reference[key]
            .as_f64()
            .unwrap_or_else(|| panic!("plant-sim has no {key}: {reference}"));
        let g = got[key]
            .as_f64()
            .unwrap_or_else(|| panic!("MuJoCo's run has no {key}: {got}"));
        let diff = (g - r).abs();
        eprintln!("  {what:38} {r:>16.9} {g:>16.9} {diff:>10.3e} ({bound} {unit})");
        if diff > bound {
            failures.push(format!(
                "{what}: {g} vs plant-sim's {r} ({unit}), off by {diff:e} > {bound}"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "the MuJoCo Panda does not reproduce plant-sim's figures:\n{}",
        failures.join("\n")
    );
    // The task was done: pressed with f_d and lifted back into free space.
    assert!(reference["settled_error_before_n"].as_f64().unwrap() < 0.02 * 20.0);
    assert_eq!(got["force_after_liftoff_n"].as_f64(), Some(0.0), "{got}");
}
