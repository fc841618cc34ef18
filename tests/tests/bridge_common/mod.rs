//! What the bridge tests share: the C library as `cargo test` built it, plant-sim's lockstep
//! figures (the reference), the figures of a controller record, and their comparison with
//! the bounds of issue "Bridges in any language" (2 % of f_d for forces, 1 ms for times,
//! 1 mm for heights).

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Duration;

use serde_json::Value;
use tdyn_tests::{Sandbox, bin_dir, run_with_timeout};

/// Safety timeout of a whole run (not a timing assertion).
pub const RUN_TIMEOUT: Duration = Duration::from_secs(120);

/// One closed loop at a time in a test binary: two processes of a lockstep run poll at full
/// speed, and on a 2-core machine a real-time run beside them would miss its periods. (Not a
/// timing assertion: the lockstep figures do not depend on it; the real-time run's health does.)
pub fn one_loop_at_a_time() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The folder of the newest `libtdyn_bridge_c.so` of this profile: `cargo build` puts it in
/// `target/<profile>`, `cargo test` (as a dependency of this crate) only in its `deps/`.
pub fn bridge_lib_dir() -> PathBuf {
    let dir = bin_dir();
    [dir.clone(), dir.join("deps")]
        .into_iter()
        .filter_map(|d| {
            let t = std::fs::metadata(d.join("libtdyn_bridge_c.so")).ok()?.modified().ok()?;
            Some((t, d))
        })
        .max()
        .map(|(_, d)| d)
        .unwrap_or_else(|| {
            panic!(
                "libtdyn_bridge_c.so is missing in {} and its deps/: build with `cargo test --release --workspace`",
                dir.display()
            )
        })
}

/// plant-sim's figures of the paper scenario in lockstep, as `tdyn run` reports them
/// (computed once per test binary; call it without holding [`one_loop_at_a_time`]).
pub fn plant_sim_figures() -> &'static Value {
    static FIGURES: OnceLock<Value> = OnceLock::new();
    FIGURES.get_or_init(|| plant_sim_summary("bridge_reference", None)["physics"].clone())
}

/// The `summary.json` of `tdyn run` in lockstep on `scenario` (default: the paper's), the
/// reference a bridge's run is held against; call it without holding [`one_loop_at_a_time`].
pub fn plant_sim_summary(test: &str, scenario: Option<&Path>) -> Value {
    let _one = one_loop_at_a_time();
    let sb = Sandbox::new(test);
    let out = sb.dir.join("out");
    let mut cmd = sb.command("tdyn");
    cmd.args(["run", "--plant-clock", "lockstep", "--quiet", "--out"])
        .arg(&out);
    if let Some(s) = scenario {
        cmd.arg("--scenario").arg(s);
    }
    let o = run_with_timeout(cmd, RUN_TIMEOUT);
    assert!(
        o.status.success(),
        "tdyn run: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// `tdyn record-figures` of a controller record: `{physics, rows, completed_in_run, ...}`.
pub fn record_figures(sb: &Sandbox, record: &Path) -> Value {
    record_figures_of(sb, record, None)
}

/// [`record_figures`] of a run on `scenario` (default: the built-in paper scenario).
pub fn record_figures_of(sb: &Sandbox, record: &Path, scenario: Option<&Path>) -> Value {
    let mut cmd = sb.command("tdyn");
    cmd.args(["record-figures", "--record"]).arg(record);
    if let Some(s) = scenario {
        cmd.arg("--scenario").arg(s);
    }
    let o = run_with_timeout(cmd, RUN_TIMEOUT);
    assert!(
        o.status.success(),
        "tdyn record-figures: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("record-figures prints JSON")
}

/// The desired contact force of the paper scenario [N].
pub const F_D_N: f64 = 100.0;

/// The figures compared: (key, what, bound, unit).
pub const FIGURES: [(&str, &str, f64, &str); 7] = [
    ("contact_s", "first contact", 0.001, "s"),
    ("impact_peak_n", "impact peak", 0.02 * F_D_N, "N"),
    (
        "settled_error_before_n",
        "settled error before the slope",
        0.02 * F_D_N,
        "N",
    ),
    (
        "slope_worst_error_n",
        "worst error on the slope",
        0.02 * F_D_N,
        "N",
    ),
    (
        "settled_error_after_n",
        "settled error after the slope",
        0.02 * F_D_N,
        "N",
    ),
    (
        "force_after_liftoff_n",
        "force after lift-off",
        0.02 * F_D_N,
        "N",
    ),
    ("final_z_m", "final tip height", 0.001, "m"),
];

/// Prints the figures next to plant-sim's and asserts each within its bound.
pub fn assert_matches_plant_sim(label: &str, got: &Value) {
    let reference = plant_sim_figures();
    let physics = &got["physics"];
    eprintln!("{label}: figure, plant-sim lockstep, this run, difference (bound)");
    let mut failures = Vec::new();
    for (key, what, bound, unit) in FIGURES {
        let r = reference[key]
            .as_f64()
            .unwrap_or_else(|| panic!("plant-sim has no {key}"));
        let g = physics[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{label}: no {key} in {physics}"));
        let diff = (g - r).abs();
        eprintln!("  {what:32} {r:>12.6} {g:>12.6} {diff:>10.6} ({bound} {unit})");
        // The times are multiples of the period: compare with a rounding margin.
        if diff > bound * (1.0 + 1e-9) {
            failures.push(format!(
                "{what}: {g} vs plant-sim's {r} ({unit}), off by {diff} > {bound}"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{label} does not reproduce plant-sim's figures:\n{}",
        failures.join("\n")
    );
    assert_eq!(
        got["completed_in_run"],
        Value::Bool(true),
        "{label}: the task did not end in run mode"
    );
}
