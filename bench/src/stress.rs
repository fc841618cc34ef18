//! Background load for `tdyn bench --load`: `stress-ng` CPU and memory workers.

use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::Context;
use tdyn_launch::ChildGuard;

use crate::cyclictest::ensure_installed;

/// A running stress-ng. Stopped (with all its workers) by [`Stress::stop`] or on drop; it
/// also ends by itself after its timeout, and dies with the benchmark (`PR_SET_PDEATHSIG`).
#[derive(Debug)]
pub struct Stress {
    guard: ChildGuard,
    /// The command line that runs.
    pub command: String,
}

/// stress-ng's arguments: one CPU worker per CPU (all CPUs busy, as on a loaded machine)
/// and one memory worker touching 256 MiB (cache and TLB pressure), for `timeout_s`.
pub fn args(cpus: usize, timeout_s: u64) -> Vec<String> {
    vec![
        "--cpu".into(),
        cpus.max(1).to_string(),
        "--vm".into(),
        "1".into(),
        "--vm-bytes".into(),
        "256M".into(),
        "--timeout".into(),
        format!("{timeout_s}s"),
        "--quiet".into(),
    ]
}

impl Stress {
    /// Starts stress-ng for at most `timeout_s` (installing it where possible). Spawn it
    /// from the thread that outlives it (the benchmark's main thread).
    pub fn start(cpus: usize, timeout_s: u64) -> anyhow::Result<Stress> {
        let exe = ensure_installed("stress-ng")?;
        let args = args(cpus, timeout_s);
        let command = format!("{} {}", exe.display(), args.join(" "));
        let mut cmd = Command::new(&exe);
        cmd.args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        // Its own process group: stress-ng forks its workers, and stopping must reach them.
        let mut guard = ChildGuard::spawn(&mut cmd, "stress-ng", true)
            .with_context(|| format!("cannot start {}", exe.display()))?;
        // Let the workers start and the memory worker fault its pages in.
        std::thread::sleep(Duration::from_secs(1));
        if !guard.is_running() {
            anyhow::bail!("{command} exited right after start: run it by hand to see why");
        }
        Ok(Stress { guard, command })
    }

    /// Stops stress-ng and its workers: SIGTERM, then SIGKILL after 2 s.
    pub fn stop(mut self) {
        self.guard.stop(libc::SIGTERM, Duration::from_secs(2));
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn stress_args_load_every_cpu_and_bound_the_time() {
        assert_eq!(
            super::args(2, 40).join(" "),
            "--cpu 2 --vm 1 --vm-bytes 256M --timeout 40s --quiet"
        );
    }
}
