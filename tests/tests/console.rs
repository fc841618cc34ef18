//! The console of the real `tdyn` binary off a terminal (stderr a pipe, as in `tdyn run 2>&1 |
//! cat` or a CI log): whole lines only (no carriage return, no progress line), the children's
//! log lines passed through, `--quiet` leaving no INFO line, the lockstep table without the
//! timing rows that measure nothing there, and a top-level `--help` of one line per command.
//! The timeout is a safety net for a hung binary, not a timing assertion.

use std::time::Duration;

use tdyn_tests::{Sandbox, run_with_timeout};

const SAFETY: Duration = Duration::from_secs(180);

/// `tdyn run` in lockstep into a fresh folder; returns (stdout, stderr).
fn lockstep_run(sb: &Sandbox, name: &str, extra: &[&str]) -> (String, String) {
    let mut cmd = sb.command("tdyn");
    // The user's $RUST_LOG would win over --quiet's default: none here.
    cmd.env_remove("RUST_LOG")
        .args(["run", "--plant-clock", "lockstep"])
        .args(extra)
        .arg("--out")
        .arg(sb.dir.join(name));
    let o = run_with_timeout(cmd, SAFETY);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).to_string(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    );
    assert!(o.status.success(), "{out}\n{err}");
    (out, err)
}

#[test]
fn tdyn_run_off_a_terminal_prints_whole_lines_and_a_table_for_lockstep() {
    let sb = Sandbox::new("console_run");
    let (out, err) = lockstep_run(&sb, "plain", &[]);
    assert!(!out.contains('\r') && !err.contains('\r'), "{err}");
    assert!(
        !err.contains("t = "),
        "no progress line off a terminal: {err}"
    );
    // The children's lines come through, and tdyn's own are plain text.
    assert!(err.contains("a controller commands the arm"), "{err}");
    let own = err
        .lines()
        .find(|l| l.contains("plant clock lockstep"))
        .unwrap_or_else(|| panic!("{err}"));
    assert!(
        !own.contains('\u{1b}'),
        "no colour codes in a pipe: {own:?}"
    );
    // Lockstep: compute time only; no wake-up, sample-age or end-to-end rows.
    assert!(out.contains("  compute "), "{out}");
    for row in ["wake-up latency", "sample age at use", "end to end"] {
        assert!(!out.contains(row), "{row} in a lockstep table: {out}");
    }

    let (_, quiet) = lockstep_run(&sb, "quiet", &["--quiet"]);
    assert!(
        !quiet.contains("INFO"),
        "--quiet leaves warnings and errors only: {quiet}"
    );
}

#[test]
fn top_level_help_has_one_line_per_command_and_each_command_its_long_text() {
    let sb = Sandbox::new("console_help");
    let o = run_with_timeout(
        {
            let mut c = sb.command("tdyn");
            c.arg("--help");
            c
        },
        SAFETY,
    );
    let help = String::from_utf8_lossy(&o.stdout).to_string();
    let commands: Vec<&str> = help
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.is_empty())
        .collect();
    for c in [
        "run", "analyze", "design", "bench", "status", "record", "convert", "sweep",
    ] {
        let line = commands
            .iter()
            .find(|l| l.trim_start().starts_with(&format!("{c} ")))
            .unwrap_or_else(|| panic!("no {c} in {help}"));
        assert!(line.len() <= 100, "one short line for {c}: {line:?}");
    }
    assert_eq!(
        commands.len(),
        9,
        "eight commands and help, a line each: {help}"
    );
    let mut c = sb.command("tdyn");
    c.args(["run", "--help"]);
    let run_help = String::from_utf8_lossy(&run_with_timeout(c, SAFETY).stdout).to_string();
    assert!(run_help.contains("Exit codes"), "{run_help}");
}
