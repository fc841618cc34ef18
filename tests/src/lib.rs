//! Helpers of the process-level tests: locate the real binaries, give each test its own
//! iceoryx2 prefix (so parallel tests never share services or `/dev/shm` files) and clean up.
#![warn(missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Short iceoryx2 root for tests (Unix socket paths are limited to 108 bytes).
pub const TEST_ROOT: &str = "/tmp/tdyn-t/";

/// Folder of the workspace's binaries for the profile the tests were built with.
pub fn bin_dir() -> PathBuf {
    // target/<profile>/deps/<test-binary>
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>")
        .to_path_buf()
}

/// Path of binary `name`; panics with what to do when it was not built.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} is missing: run the tests with `cargo test --release --workspace` (which builds every binary), or `cargo build --release` first",
        p.display()
    );
    p
}

/// A test's own robot: a unique prefix and a scratch folder, removed on drop.
#[derive(Debug)]
pub struct Sandbox {
    /// Service prefix.
    pub prefix: String,
    /// Scratch folder.
    pub dir: PathBuf,
}

impl Sandbox {
    /// A fresh sandbox named after the test.
    pub fn new(test: &str) -> Sandbox {
        static N: AtomicUsize = AtomicUsize::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let prefix = format!("t{}-{n}", std::process::id());
        let dir = std::env::temp_dir().join(format!("tdyn-test-{test}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        std::fs::create_dir_all(TEST_ROOT).expect("iceoryx2 test root");
        Sandbox { prefix, dir }
    }

    /// A command for binary `name` with this sandbox's prefix and root in its environment.
    pub fn command(&self, name: &str) -> Command {
        let mut c = Command::new(bin(name));
        c.env("TDYN_PREFIX", &self.prefix)
            .env("TDYN_IOX_ROOT", TEST_ROOT)
            .env("TDYN_BIN_DIR", bin_dir())
            .env("RUST_LOG", "info")
            .current_dir(&self.dir)
            .stdin(Stdio::null());
        c
    }

    /// Writes a file into the sandbox and returns its path.
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.dir.join(name);
        std::fs::write(&p, text).expect("write test file");
        p
    }
}

impl Drop for Sandbox {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
        // iceoryx2 leaves one small file per prefix in /dev/shm; remove this test's.
        let mark = format!("iox2_{}_", self.prefix);
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                if e.file_name().to_string_lossy().starts_with(&mark) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

/// Runs a command to completion with a generous safety timeout (a hung child must not hang
/// the suite; this is not a timing assertion). Returns its output.
pub fn run_with_timeout(mut cmd: Command, timeout: Duration) -> Output {
    let child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    wait_output(child, timeout)
}

/// Waits for `child` (stdout/stderr piped) with a safety timeout, killing it after.
pub fn wait_output(mut child: Child, timeout: Duration) -> Output {
    let t0 = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => break,
            Ok(None) if t0.elapsed() > timeout => {
                let _ = child.kill();
                break;
            }
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    child.wait_with_output().expect("child output")
}

/// The built-in paper scenario's text.
pub fn paper_scenario() -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios/paper.toml"),
    )
    .expect("deploy/scenarios/paper.toml")
}

/// One row of run.csv, by column name.
#[derive(Debug, Clone)]
pub struct Csv {
    /// Column names.
    pub header: Vec<String>,
    /// Rows of numbers (non-numeric cells read as NaN).
    pub rows: Vec<Vec<f64>>,
}

impl Csv {
    /// Reads a CSV file.
    pub fn read(path: &Path) -> Csv {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .expect("header")
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .map(|l| {
                l.split(',')
                    .map(|v| v.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        Csv { header, rows }
    }

    /// Index of a column.
    pub fn col(&self, name: &str) -> usize {
        self.header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.header))
    }

    /// All values of a column.
    pub fn column(&self, name: &str) -> Vec<f64> {
        let i = self.col(name);
        self.rows.iter().map(|r| r[i]).collect()
    }
}

// ---- helpers of the fault and permission tests ------------------------------------------

/// A long-running child whose stderr goes to a file in the sandbox (a pipe could fill up
/// and block it). Killed on drop if still running, so a failing test leaks no process.
#[derive(Debug)]
pub struct Proc {
    /// The child.
    pub child: Child,
    /// Where its stderr goes.
    pub log_path: PathBuf,
    /// Name for messages.
    pub name: String,
}

impl Sandbox {
    /// Starts `cmd` with stdout and stderr in `<dir>/<name>.log`.
    pub fn spawn(&self, name: &str, mut cmd: Command) -> Proc {
        let log_path = self.dir.join(format!("{name}.log"));
        let log = std::fs::File::create(&log_path).expect("log file");
        let out = log.try_clone().expect("log file");
        let child = cmd
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(log))
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Proc {
            child,
            log_path,
            name: name.to_string(),
        }
    }
}

impl Proc {
    /// Process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Sends signal `sig` (e.g. `libc::SIGINT`, `libc::SIGKILL`).
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own, not yet reaped child.
        let r = unsafe { libc::kill(self.pid(), sig) };
        assert_eq!(r, 0, "kill({}, {sig}) failed", self.name);
    }

    /// Whether it still runs.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Waits for the exit, with a generous safety timeout (not a timing assertion): after
    /// it the child is killed and the test fails with its log.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.child.try_wait().expect("try_wait") {
                return st;
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                let _ = self.child.wait();
                panic!(
                    "{} did not exit within the safety timeout of {timeout:?}; its log:\n{}",
                    self.name,
                    self.log()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// What it wrote so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log_path).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Polls `cond` until it holds; panics naming `what` after the safety `timeout` (a hung
/// peer must not hang the suite; this is not a timing assertion).
pub fn wait_until(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(
            t0.elapsed() < timeout,
            "gave up waiting for {what} after the safety timeout of {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Applies `replacen(old, new, 1)` to `text`, panicking if `old` is not there (a scenario
/// edit that silently does nothing would make a test pass for the wrong reason).
pub fn edit(text: &str, old: &str, new: &str) -> String {
    assert!(text.contains(old), "scenario edit: {old:?} not found");
    text.replacen(old, new, 1)
}

/// The bus of a test's robot, for a test acting as a peer.
pub fn test_bus(sb: &Sandbox, node: &str) -> tdyn_protocol::Bus {
    let cfg = tdyn_protocol::BusConfig::with_root(&sb.prefix, TEST_ROOT).expect("bus config");
    tdyn_protocol::Bus::open(node, &cfg).expect("test peer bus")
}

/// Reads a `plant-sim --summary` file.
pub fn read_plant_summary(path: &Path) -> tdyn_plant_sim::bridge::PlantSummary {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    bincode::serde::decode_from_slice(&bytes, bincode::config::standard())
        .unwrap_or_else(|e| panic!("{}: not a plant summary: {e}", path.display()))
        .0
}

/// Joint positions of the paper arm's start pose (what the real plant publishes first).
pub fn paper_start_q() -> [f64; 2] {
    let sim = tdyn_plant_sim::physics::Sim::new(&tdyn_plant_sim::physics::SimConfig::paper())
        .expect("paper simulator");
    let q = sim.q_rad();
    [q[0], q[1]]
}

/// Whether process `pid` still exists and is not a zombie.
pub fn pid_alive(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // Field 3 (after the parenthesised name) is the state; Z = zombie, X = dead.
        Ok(stat) => stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().next())
            .is_some_and(|s| s != "Z" && s != "X"),
        Err(_) => false,
    }
}

/// Direct children of `pid` (from /proc), with their command names.
pub fn children_of(pid: i32) -> Vec<(i32, String)> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in entries.flatten() {
        let Ok(child) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{child}/stat")) else {
            continue;
        };
        let Some((head, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        let name = head.split_once('(').map_or("", |(_, n)| n).to_string();
        let ppid = rest.split_whitespace().nth(1).and_then(|p| p.parse().ok());
        if ppid == Some(pid) {
            out.push((child, name));
        }
    }
    out
}
