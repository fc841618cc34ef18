//! Bad input to the real `tdyn` binary: every case exits with 2, names the flag, key or file
//! to fix, creates nothing, and returns at once (a FIFO or `/dev/zero` as scenario must not
//! hang). The timeout is a safety net for a hung binary, not a timing assertion.

use std::path::Path;
use std::time::Duration;

use tdyn_tests::{Sandbox, paper_scenario, run_with_timeout};

/// Far above what a refusal takes; only there so that a hang fails instead of blocking.
const SAFETY: Duration = Duration::from_secs(30);

/// Runs `tdyn args` in the sandbox; returns (exit code, stderr).
fn tdyn(sb: &Sandbox, args: &[&str]) -> (Option<i32>, String) {
    let mut cmd = sb.command("tdyn");
    cmd.args(args);
    let o = run_with_timeout(cmd, SAFETY);
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

fn mkfifo(path: &Path) {
    let c = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
    // SAFETY: `c` is a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
}

#[test]
fn bad_input_exits_2_naming_what_to_fix_and_creates_nothing() {
    let sb = Sandbox::new("cli_input");
    let d = |name: &str| sb.dir.join(name).to_str().unwrap().to_string();
    std::fs::write(sb.dir.join("a_file"), "not a folder").unwrap();
    std::fs::create_dir(sb.dir.join("thesis")).unwrap();
    std::fs::write(sb.dir.join("thesis/thesis.tex"), "precious").unwrap();
    mkfifo(&sb.dir.join("pipe.toml"));
    std::fs::write(sb.dir.join("big.toml"), vec![b'#'; 5 * 1024 * 1024]).unwrap();
    let escape = paper_scenario().replacen("name = \"paper\"", "name = \"../escape\"", 1);
    assert!(escape.contains("../escape"), "scenario edit applied");
    let escape_path = sb.write("escape.toml", &escape);
    let missing = paper_scenario().replacen("duration_s = 6.0\n", "", 1);
    let missing_path = sb.write("missing_key.toml", &missing);

    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec![
                "run".into(),
                "--plant-clock".into(),
                "lockstep".into(),
                "--tick".into(),
                "timer".into(),
            ],
            vec!["--tick timer", "lockstep"],
        ),
        (
            vec!["run".into(), "--tick".into(), "sometimes".into()],
            vec!["--tick"],
        ),
        (
            vec!["run".into(), "--prefix".into(), "a b".into()],
            vec!["--prefix", "\"a b\""],
        ),
        (
            vec!["run".into(), "--out".into(), d("a_file")],
            vec!["--out", "a_file", "not a folder"],
        ),
        (
            vec!["run".into(), "--out".into(), d("thesis")],
            vec!["--out", "thesis.tex"],
        ),
        (
            vec!["run".into(), "--out".into(), format!("{}/..", d("x"))],
            vec!["--out", "does not name a folder"],
        ),
        (
            vec!["run".into(), "--scenario".into(), "/dev/zero".into()],
            vec!["--scenario", "/dev/zero", "not a regular file"],
        ),
        (
            vec!["run".into(), "--scenario".into(), d("pipe.toml")],
            vec!["--scenario", "pipe.toml", "FIFO"],
        ),
        (
            vec!["run".into(), "--scenario".into(), d("big.toml")],
            vec!["--scenario", "big.toml", "larger than"],
        ),
        (
            vec!["run".into(), "--scenario".into(), d("nowhere.toml")],
            vec!["--scenario", "nowhere.toml", "cannot open"],
        ),
        (
            vec![
                "run".into(),
                "--scenario".into(),
                escape_path.to_str().unwrap().into(),
            ],
            vec!["scenario.name", "../escape", "--out"],
        ),
        (
            vec![
                "run".into(),
                "--scenario".into(),
                missing_path.to_str().unwrap().into(),
            ],
            vec!["duration_s"],
        ),
        (
            vec!["status".into(), "--wait-s".into(), "inf".into()],
            vec!["--wait-s", "inf"],
        ),
        (
            vec!["status".into(), "--wait-s".into(), "NaN".into()],
            vec!["--wait-s"],
        ),
        (
            vec!["status".into(), "--wait-s".into(), "1e308".into()],
            vec!["--wait-s"],
        ),
        (
            vec!["status".into(), "--wait-s".into(), "-1".into()],
            vec!["--wait-s"],
        ),
        (
            vec!["status".into(), "--prefix".into(), "x y".into()],
            vec!["--prefix", "\"x y\""],
        ),
        (
            vec![
                "bench".into(),
                "--duration".into(),
                "10".into(),
                "--slices".into(),
                "11".into(),
            ],
            vec!["--slices 11", "--duration 10"],
        ),
        (
            vec!["bench".into(), "--slices".into(), "0".into()],
            vec!["--slices"],
        ),
        (
            vec!["bench".into(), "--duration".into(), "0".into()],
            vec!["--duration"],
        ),
        (
            vec!["bench".into(), "--priority".into(), "100".into()],
            vec!["--priority"],
        ),
        (
            vec!["bench".into(), "--out".into(), d("a_file")],
            vec!["--out", "a_file"],
        ),
    ];
    let mut failures = Vec::new();
    for (args, wanted) in &cases {
        let argv: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, err) = tdyn(&sb, &argv);
        let missing: Vec<&&str> = wanted.iter().filter(|w| !err.contains(**w)).collect();
        if code != Some(2) || !missing.is_empty() {
            failures.push(format!(
                "tdyn {}: exit {code:?}, missing {missing:?} in:\n{err}",
                argv.join(" ")
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    // Nothing was created: no default output folder, nothing outside the sandbox's files.
    assert!(!sb.dir.join("out").exists(), "an output folder was created");
    assert!(
        !sb.dir.join("escape").exists(),
        "scenario.name escaped out/"
    );
    assert!(!sb.dir.join("x").exists());
    assert_eq!(
        std::fs::read_to_string(sb.dir.join("thesis/thesis.tex")).unwrap(),
        "precious"
    );
}
