//! `tdyn status` attaches to a running robot and reports both sides.

use std::process::Stdio;
use std::time::{Duration, Instant};

use tdyn_tests::{Sandbox, run_with_timeout};

#[test]
fn status_reports_mode_counters_and_timing_of_a_running_pair() {
    let sb = Sandbox::new("status");
    let mut plant = sb
        .command("plant-sim")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut ctrl = sb
        .command("controller")
        .args(["--forever", "--tick", "state"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Poll until the controller has reported a few hundred cycles (bounded, not timed).
    let t0 = Instant::now();
    let report = loop {
        let mut cmd = sb.command("tdyn");
        cmd.args(["status", "--json"]);
        let o = run_with_timeout(cmd, Duration::from_secs(30));
        if o.status.success() {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON object");
            if v["controller"]["cycles"].as_u64().unwrap_or(0) >= 300 && !v["plant"].is_null() {
                break v;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no status from the running pair"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    for child in [&mut ctrl, &mut plant] {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
        let _ = child.wait();
    }
    assert_eq!(report["prefix"], sb.prefix.as_str());
    assert_eq!(report["controller"]["mode"], "run");
    assert!(report["controller"]["compute"]["p50_us"].as_f64().unwrap() > 0.0);
    assert!(report["plant"]["cycles"].as_u64().unwrap() >= 300);
    assert_eq!(report["plant"]["simulated"], true);
    assert!(report["plant"]["end_to_end"]["p99_us"].as_f64().unwrap() > 0.0);

    // Nothing running on a prefix: a clear message, non-zero exit.
    let mut cmd = sb.command("tdyn");
    cmd.args([
        "status",
        "--prefix",
        &format!("{}-nobody", sb.prefix),
        "--wait-s",
        "0.3",
    ]);
    let o = run_with_timeout(cmd, Duration::from_secs(30));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("is a controller or plant running there"));
}
