//! `tdyn status` attaches to a running robot and reports both sides.

use std::process::Stdio;
use std::time::{Duration, Instant};

use tdyn_tests::{Sandbox, run_with_timeout, wait_until};

/// Safety timeout of the waits (a hung process must not hang the suite; not a timing bound).
const SAFETY: Duration = Duration::from_secs(30);

/// Whether process `pid` has a handler installed for SIGINT (bit 2 of `SigCgt`), i.e. it
/// is past its start-up and a SIGINT now reaches its own code, not the default action.
fn catches_sigint(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("SigCgt:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|mask| mask & (1 << (libc::SIGINT - 1)) != 0)
}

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
    // --watch follows the robot until ctrl-c, which ends it cleanly (exit 0).
    let mut cmd = sb.command("tdyn");
    cmd.args(["status", "--watch"]);
    let mut watch = sb.spawn("tdyn-status-watch", cmd);
    wait_until("two reports of tdyn status --watch", SAFETY, || {
        watch.log().matches("robot ").count() >= 2
    });
    watch.signal(libc::SIGINT);
    let st = watch.wait(SAFETY);
    assert_eq!(
        st.code(),
        Some(0),
        "ctrl-c ends --watch: {st}\n{}",
        watch.log()
    );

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

#[test]
fn status_ends_at_ctrl_c_while_it_waits_for_a_robot() {
    let sb = Sandbox::new("status_ctrl_c");
    let mut cmd = sb.command("tdyn");
    // Nobody runs on this prefix, and the wait is 10 minutes: only ctrl-c can end it in time.
    cmd.args([
        "status",
        "--prefix",
        &format!("{}-nobody", sb.prefix),
        "--wait-s",
        "600",
    ]);
    let mut status = sb.spawn("tdyn-status", cmd);
    wait_until("the ctrl-c handler of tdyn status", SAFETY, || {
        catches_sigint(status.pid())
    });
    status.signal(libc::SIGINT);
    let st = status.wait(SAFETY);
    assert_eq!(st.code(), Some(130), "{st}\n{}", status.log());
    assert!(
        status
            .log()
            .contains("stopped by ctrl-c before any status arrived"),
        "{}",
        status.log()
    );
}
