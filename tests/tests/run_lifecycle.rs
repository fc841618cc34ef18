//! `tdyn run` cannot leave a mess: killed (SIGKILL, SIGTERM) it leaves no controller or
//! plant running; its output folder is replaced whole or not at all; a second run on a
//! folder in use is refused; a failed re-run keeps the previous results. Real binaries over
//! real iceoryx2; every wait has a safety timeout (not a timing assertion).

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use tdyn_protocol::ControllerStatus;
use tdyn_tests::{
    Proc, Sandbox, bin, children_of, paper_scenario, pid_alive, run_with_timeout, test_bus,
    wait_until,
};

const SAFETY: Duration = Duration::from_secs(60);

/// A realtime `tdyn run` (6 s) into `out`, on the sandbox's prefix.
fn spawn_run(sb: &Sandbox, out: &Path) -> Proc {
    let mut cmd = sb.command("tdyn");
    cmd.arg("run").arg("--quiet").arg("--out").arg(out).args([
        "--prefix",
        &sb.prefix,
        "--plant-clock",
        "realtime",
    ]);
    sb.spawn("tdyn", cmd)
}

/// Waits until the controller of the sandbox's robot has run `cycles` cycles.
fn wait_cycles(sb: &Sandbox, run: &mut Proc, cycles: u64) {
    let bus = test_bus(sb, "test-watch");
    let sub = bus.subscriber::<ControllerStatus>().unwrap();
    let mut seen = 0;
    wait_until(&format!("{cycles} controller cycles"), SAFETY, || {
        assert!(run.running(), "tdyn run ended early:\n{}", run.log());
        if let Ok(Some(s)) = sub.take_latest() {
            seen = s.cycles;
        }
        seen >= cycles
    });
}

/// The pids of the controller and plant-sim children of `pid`.
fn pair_children(pid: i32) -> Vec<(i32, String)> {
    let kids = children_of(pid);
    let names: Vec<&str> = kids.iter().map(|(_, n)| n.as_str()).collect();
    assert!(
        names.contains(&"controller") && names.contains(&"plant-sim"),
        "children of tdyn run: {kids:?}"
    );
    kids
}

/// A quick lockstep `tdyn run` into `out`; returns (exit code, stderr).
fn lockstep_run(
    sb: &Sandbox,
    out: &Path,
    extra: &[&str],
    bin_dir: Option<&Path>,
) -> (Option<i32>, String) {
    let mut cmd = sb.command("tdyn");
    cmd.arg("run")
        .arg("--quiet")
        .arg("--out")
        .arg(out)
        .args([
            "--prefix",
            &format!("{}-ls", sb.prefix),
            "--plant-clock",
            "lockstep",
        ])
        .args(extra);
    if let Some(d) = bin_dir {
        cmd.env("TDYN_BIN_DIR", d);
    }
    let o = run_with_timeout(cmd, SAFETY);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

/// Names in `dir` starting with '.' (the lock file, temporary and old folders).
fn hidden_entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with('.'))
        .collect()
}

#[test]
fn run_killed_with_sigkill_leaves_no_child_and_no_output() {
    let sb = Sandbox::new("run_sigkill");
    let out = sb.dir.join("out");
    let mut run = spawn_run(&sb, &out);
    wait_cycles(&sb, &mut run, 300);
    let kids = pair_children(run.pid());
    run.signal(libc::SIGKILL);
    let _ = run.wait(SAFETY);
    // The kernel kills both (PR_SET_PDEATHSIG); give it a few seconds at most.
    wait_until(
        "both children gone after kill -9 of tdyn run",
        Duration::from_secs(10),
        || kids.iter().all(|(pid, _)| !pid_alive(*pid)),
    );
    assert!(
        !out.exists(),
        "a killed run must not leave a partial output folder"
    );
    // The next run on the same folder cleans what the killed one left beside it.
    let (code, err) = lockstep_run(&sb, &out, &[], None);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.join("run.csv").exists() && out.join("summary.json").exists());
    assert_eq!(
        hidden_entries(&sb.dir),
        Vec::<String>::new(),
        "leftovers beside {}",
        out.display()
    );
}

#[test]
fn run_refuses_a_folder_in_use_and_sigterm_still_writes_the_outputs() {
    let sb = Sandbox::new("run_in_use");
    let out = sb.dir.join("out");
    let mut first = spawn_run(&sb, &out);
    wait_cycles(&sb, &mut first, 300);
    let (code, err) = lockstep_run(&sb, &out, &[], None);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains(&format!("in use by another tdyn run (pid {})", first.pid())),
        "the refusal names the other run's pid: {err}"
    );
    // SIGTERM to tdyn run alone (not to its process group): it stops both children itself.
    let kids = pair_children(first.pid());
    first.signal(libc::SIGTERM);
    let st = first.wait(SAFETY);
    assert!(
        st.success(),
        "tdyn run after SIGTERM: {st}\n{}",
        first.log()
    );
    for (pid, name) in &kids {
        assert!(
            !pid_alive(*pid),
            "{name} (pid {pid}) still runs after tdyn run exited"
        );
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["exit"]["stopped_by_request"], true);
    assert_eq!(summary["exit"]["controller"], "done");
    let rows = summary["rows"].as_u64().unwrap();
    assert!(
        (300..6000).contains(&rows),
        "the outputs cover the cycles run: {rows}"
    );
    assert_eq!(hidden_entries(&sb.dir), Vec::<String>::new());
}

/// A folder with the real controller and a fake plant-sim (or the other way round).
fn fake_bin_dir(sb: &Sandbox, name: &str, fake: &str, script: &str) -> PathBuf {
    let dir = sb.dir.join(name);
    std::fs::create_dir(&dir).unwrap();
    for real in ["controller", "plant-sim"] {
        let p = dir.join(real);
        if real == fake {
            std::fs::write(&p, script).unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
        } else {
            std::os::unix::fs::symlink(bin(real), &p).unwrap();
        }
    }
    dir
}

#[test]
fn failed_rerun_keeps_the_previous_results_and_passes_the_exit_code_on() {
    let sb = Sandbox::new("run_rerun");
    let out = sb.dir.join("out");
    let first = sb.write(
        "first.toml",
        &paper_scenario().replacen("description = \"", "description = \"FIRST ", 1),
    );
    let (code, err) = lockstep_run(&sb, &out, &["--scenario", first.to_str().unwrap()], None);
    assert_eq!(code, Some(0), "{err}");
    let before: Vec<(String, Vec<u8>)> = {
        let mut v: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .flatten()
            .map(|e| {
                (
                    e.file_name().to_string_lossy().to_string(),
                    std::fs::read(e.path()).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    assert!(
        String::from_utf8_lossy(&std::fs::read(out.join("scenario.toml")).unwrap())
            .contains("FIRST")
    );
    let second = sb.write(
        "second.toml",
        &paper_scenario().replacen("description = \"", "description = \"SECOND ", 1),
    );
    let second = second.to_str().unwrap();

    // The plant fails at start (exit 4, a bus error): tdyn run exits 4.
    let plant_fails = fake_bin_dir(
        &sb,
        "bin-plant-fails",
        "plant-sim",
        "#!/bin/sh\necho 'fake plant-sim: bus error' >&2\nexit 4\n",
    );
    let (code, err) = lockstep_run(&sb, &out, &["--scenario", second], Some(&plant_fails));
    assert_eq!(code, Some(4), "{err}");
    assert!(
        err.contains("plant-sim ended before the controller") && err.contains("is as it was"),
        "{err}"
    );

    // The controller ends with 5 (the task did not complete in run mode): passed on as 5.
    let ctrl_5 = fake_bin_dir(&sb, "bin-ctrl-5", "controller", "#!/bin/sh\nexit 5\n");
    let (code, err) = lockstep_run(&sb, &out, &["--scenario", second], Some(&ctrl_5));
    assert_eq!(code, Some(5), "{err}");
    assert!(err.contains("exit 5") && err.contains("safe mode"), "{err}");

    let after: Vec<(String, Vec<u8>)> = {
        let mut v: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .flatten()
            .map(|e| {
                (
                    e.file_name().to_string_lossy().to_string(),
                    std::fs::read(e.path()).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    assert!(
        before == after,
        "the failed re-runs changed {}",
        out.display()
    );
    assert_eq!(hidden_entries(&sb.dir), Vec::<String>::new());
}
