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
