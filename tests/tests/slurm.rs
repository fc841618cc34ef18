//! Sharded sweeps (issue 25): `tdyn sweep --shard I/N` partial results merged by
//! `tdyn sweep merge` are the single run's files to the byte, locally and through the Slurm
//! recipe of deploy/slurm/ on a real Slurm (CI starts one with deploy/slurm/ci-start.sh and
//! sets TDYN_REQUIRE_SLURM=1; elsewhere that test skips and says why); bad shards (missing,
//! duplicated, of another sweep, unfinished) are refused naming the shard; `tdyn sweep
//! status` counts the points of running shards.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use tdyn_tests::{Sandbox, bin, run_with_timeout};

const TIMEOUT: Duration = Duration::from_secs(600);

/// An 8-point grid of the paper scenario (4 stiffnesses x 2 torque delays), every point
/// settling.
const GRID: [&str; 4] = [
    "--set",
    "plant.environment.stiffness_n_per_m=5e5..2e6:4:log",
    "--set",
    "plant.torque_delay_cycles=0,1",
];

/// The files a sweep of GRID writes (one key varies per axis: the heat map).
const FILES: [&str; 3] = ["sweep.csv", "sweep.json", "sweep_map.png"];

fn text(o: &Output) -> String {
    format!(
        "exit {:?}\n{}\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `tdyn sweep ARGS` in `sb`.
fn tdyn(sb: &Sandbox, args: &[&str]) -> Output {
    let mut cmd = sb.command("tdyn");
    cmd.arg("sweep").args(args);
    run_with_timeout(cmd, TIMEOUT)
}

fn ok(sb: &Sandbox, args: &[&str]) -> String {
    let o = tdyn(sb, args);
    assert!(o.status.success(), "tdyn sweep {args:?}: {}", text(&o));
    String::from_utf8_lossy(&o.stdout).to_string()
}

/// `tdyn sweep merge ARGS`, which must fail with exit 2; its stderr.
fn refused(sb: &Sandbox, args: &[&str]) -> String {
    let o = tdyn(sb, &[&["merge"], args].concat());
    assert_eq!(o.status.code(), Some(2), "merge {args:?}: {}", text(&o));
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// The single-process sweep of GRID into `sb/single`.
fn single(sb: &Sandbox) -> PathBuf {
    let dir = sb.dir.join("single");
    ok(
        sb,
        &[&GRID[..], &["--quiet", "--out", dir.to_str().unwrap()]].concat(),
    );
    dir
}

fn same_files(a: &Path, b: &Path) {
    for f in FILES {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap_or_else(|e| panic!("{}/{f}: {e}", a.display())),
            std::fs::read(b.join(f)).unwrap_or_else(|e| panic!("{}/{f}: {e}", b.display())),
        );
        assert!(
            x == y,
            "{f} of the merged shards ({}) differs from the single run's ({}): {} vs {} bytes",
            a.display(),
            b.display(),
            x.len(),
            y.len()
        );
    }
}

/// Runs shard `i/n` of GRID (plus `extra`) into `out`.
fn shard(sb: &Sandbox, out: &Path, i: usize, n: usize, extra: &[&str]) {
    let s = format!("{i}/{n}");
    ok(
        sb,
        &[
            &GRID[..],
            extra,
            &["--shard", &s, "--jobs", "1", "--quiet", "--out"],
            &[out.to_str().unwrap()],
        ]
        .concat(),
    );
}

#[test]
fn sweep_shards_merge_to_the_single_runs_bytes_and_bad_shards_are_named() {
    let sb = Sandbox::new("shards");
    let want = single(&sb);
    let out = sb.dir.join("sharded");
    std::fs::create_dir_all(&out).unwrap();
    let status = ok(&sb, &["status", out.to_str().unwrap()]);
    assert!(status.contains("no shard has started yet"), "{status}");
    for i in 0..4 {
        shard(&sb, &out, i, 4, &[]);
    }
    let p = |x: &Path| x.to_str().unwrap().to_string();
    let merged = ok(&sb, &["merge", &p(&out)]);
    assert!(merged.contains("merged from 4 shards"), "{merged}");
    assert!(merged.contains("8 settled"), "{merged}");
    same_files(&out, &want);

    let shards = out.join("shards");
    let file = |i: usize| shards.join(format!("shard-{i}-of-4.jsonl"));

    // Status of the finished shards, then of one "still running": its partial cut after its
    // first point, as a reader sees it while the shard writes the second.
    let status = ok(&sb, &["status", &p(&out)]);
    assert!(status.contains("8 of 8 points finished"), "{status}");
    assert!(status.contains("4 of 4 shards done"), "{status}");
    let full = std::fs::read_to_string(file(1)).unwrap();
    let lines: Vec<&str> = full.lines().collect();
    assert_eq!(lines.len(), 4, "header, 2 points, end mark: {full}");
    let running = format!("{}\n{}\n{}", lines[0], lines[1], &lines[2][..20]);
    std::fs::write(file(1), running).unwrap();
    let status = ok(&sb, &["status", &p(&out)]);
    assert!(
        status.contains("shard 1/4: 1 of 2 points, running"),
        "{status}"
    );
    assert!(status.contains("7 of 8 points finished"), "{status}");
    let e = refused(&sb, &[&p(&out)]);
    assert!(
        e.contains("shard 1/4") && e.contains("is unfinished: 1 of 2 points"),
        "{e}"
    );
    std::fs::write(file(1), &full).unwrap();

    // Missing: shard 2 gone.
    let moved = sb.dir.join("shard-2-of-4.jsonl");
    std::fs::rename(file(2), &moved).unwrap();
    let e = refused(&sb, &[&p(&out)]);
    assert!(e.contains("shard 2/4 is missing"), "{e}");
    std::fs::rename(&moved, file(2)).unwrap();

    // Duplicated: shard 3 also in a second folder.
    let twice = sb.dir.join("twice");
    std::fs::create_dir_all(&twice).unwrap();
    std::fs::copy(file(3), twice.join("shard-3-of-4.jsonl")).unwrap();
    let e = refused(&sb, &[&p(&out), &p(&twice)]);
    assert!(e.contains("shard 3/4 is given 2 times"), "{e}");
    assert!(e.contains(&p(&twice.join("shard-3-of-4.jsonl"))), "{e}");

    // Of another sweep: shard 0 of the same grid with one more (constant) key.
    let other = sb.dir.join("other");
    shard(&sb, &other, 0, 4, &["--set", "plant.substeps=12"]);
    std::fs::remove_file(file(0)).unwrap();
    let e = refused(&sb, &[&p(&out), &p(&other)]);
    let theirs = p(&other.join("shards/shard-0-of-4.jsonl"));
    assert!(
        e.contains(&format!("{theirs}: shard 0/4 of another sweep")),
        "{e}"
    );
    assert!(
        e.contains("plant.substeps=12"),
        "the message says what differs: {e}"
    );
}

/// Whether a Slurm cluster answers here (`sinfo` lists a node that takes jobs).
fn slurm_up() -> Result<(), String> {
    let o = Command::new("sinfo")
        .args(["-h", "-o", "%T"])
        .output()
        .map_err(|e| format!("no sinfo ({e})"))?;
    let states = String::from_utf8_lossy(&o.stdout).to_string();
    if !o.status.success() {
        return Err(format!(
            "sinfo failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        ));
    }
    if !states.lines().any(|s| {
        ["idle", "mixed", "allocated"]
            .iter()
            .any(|t| s.starts_with(t))
    }) {
        return Err(format!("no node takes jobs (states: {})", states.trim()));
    }
    Ok(())
}

#[test]
fn slurm_job_array_of_four_shards_merges_to_the_single_runs_bytes() {
    let require = std::env::var("TDYN_REQUIRE_SLURM").is_ok_and(|v| v == "1");
    if let Err(why) = slurm_up() {
        assert!(
            !require,
            "TDYN_REQUIRE_SLURM=1 but no Slurm here: {why} (start one: deploy/slurm/ci-start.sh, then export SLURM_CONF=/var/spool/tdyn-slurm/slurm.conf)"
        );
        eprintln!(
            "skipped: no Slurm here ({why}); deploy/slurm/ci-start.sh starts a single-node one (root), and TDYN_REQUIRE_SLURM=1 makes this test fail without it"
        );
        return;
    }
    let sb = Sandbox::new("slurm");
    let want = single(&sb);
    // The jobs run on this machine as this user: the sandbox is the shared file system.
    let out = sb.dir.join("slurm-sweep");
    let submit = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm/submit.sh");
    let mut cmd = Command::new("bash");
    cmd.arg(submit)
        .args([
            "--shards", "4", "--cpus", "1", "--time", "20", "--wait", "--bin",
        ])
        .arg(bin("tdyn"))
        .arg("--out")
        .arg(&out)
        .arg("--")
        .args(GRID)
        .current_dir(&sb.dir);
    let o = run_with_timeout(cmd, TIMEOUT);
    let logs = || {
        std::fs::read_dir(out.join("slurm"))
            .map(|d| {
                d.flatten()
                    .map(|e| {
                        format!(
                            "--- {}\n{}",
                            e.path().display(),
                            std::fs::read_to_string(e.path()).unwrap_or_default()
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("\n")
            })
            .unwrap_or_default()
    };
    assert!(
        o.status.success(),
        "submit.sh --wait: {}\njob logs:\n{}",
        text(&o),
        logs()
    );
    let so = String::from_utf8_lossy(&o.stdout);
    assert!(so.contains("8 points in 4 shards"), "{so}");
    // Each shard ran as an array task of its own (its header keeps SLURM_JOB_ID).
    let status = ok(&sb, &["status", out.to_str().unwrap()]);
    assert!(status.contains("4 of 4 shards done"), "{status}");
    assert_eq!(status.matches("(Slurm job ").count(), 4, "{status}");
    same_files(&out, &want);
}
