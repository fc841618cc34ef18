//! Child processes that never outlive their parent: killed when the guard drops (error paths
//! included) and, through `PR_SET_PDEATHSIG`, by the kernel when the parent dies, even by
//! SIGKILL.

use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

/// Owns a child process. Dropping it kills the child (its whole process group when it got
/// its own) and reaps it.
///
/// The kernel sends SIGKILL to the child when the *thread* that spawned it ends
/// (`PR_SET_PDEATHSIG` is tied to the forking thread, not the process): spawn from a thread
/// that outlives the child, such as the main thread.
#[derive(Debug)]
pub struct ChildGuard {
    child: Option<Child>,
    what: String,
    own_group: bool,
    /// Pid at spawn, which is also the process group id when `own_group`.
    pid: libc::pid_t,
    /// The exit status, once reaped.
    exited: Option<ExitStatus>,
}

/// How [`ChildGuard::stop`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stopped {
    /// The exit status (`None` only if reaping failed).
    pub status: Option<ExitStatus>,
    /// Whether it had to be killed after the grace period.
    pub killed: bool,
}

impl ChildGuard {
    /// Spawns `cmd`, naming it `what` in messages. With `own_group` the child leads a new
    /// process group, so that stopping it also reaches its own children (stress-ng's workers).
    pub fn spawn(cmd: &mut Command, what: &str, own_group: bool) -> std::io::Result<ChildGuard> {
        let parent_pid = std::process::id() as libc::pid_t;
        if own_group {
            cmd.process_group(0);
        }
        // SAFETY: the closure runs in the forked child before exec and only calls prctl,
        // getppid and _exit, which are async-signal-safe; it allocates nothing and touches no
        // lock.
        unsafe {
            cmd.pre_exec(move || {
                libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGKILL as libc::c_ulong,
                    0,
                    0,
                    0,
                );
                // The parent may have died between fork and prctl: then no signal would come,
                // and the child would run on as an orphan.
                if libc::getppid() != parent_pid {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = cmd.spawn()?;
        let pid = child.id() as libc::pid_t;
        Ok(ChildGuard {
            child: Some(child),
            what: what.to_string(),
            own_group,
            pid,
            exited: None,
        })
    }

    /// Process id.
    pub fn pid(&self) -> u32 {
        self.pid as u32
    }

    /// Name for messages.
    pub fn what(&self) -> &str {
        &self.what
    }

    /// The child, for its pipes (`None` once reaped).
    pub fn child_mut(&mut self) -> Option<&mut Child> {
        self.child.as_mut()
    }

    /// The exit status, if the child has exited (reaps it then). Never blocks.
    pub fn try_wait(&mut self) -> Option<ExitStatus> {
        if self.exited.is_none() {
            self.exited = self.reap_if_exited();
        }
        self.exited
    }

    /// Whether the child is still running.
    pub fn is_running(&mut self) -> bool {
        self.try_wait().is_none() && self.child.is_some()
    }

    /// Waits at most `timeout` for the child to exit by itself; `None` if it still runs.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let end = Instant::now() + timeout;
        loop {
            if let Some(status) = self.try_wait() {
                return Some(status);
            }
            if self.child.is_none() || Instant::now() >= end {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Sends `sig` (to the whole group when the child leads one). Does nothing once reaped.
    pub fn signal(&self, sig: libc::c_int) {
        if self.child.is_none() || self.exited.is_some() {
            return;
        }
        // SAFETY: plain syscall; the child (and the group it leads) is ours and not yet
        // reaped, so neither id can have been reused.
        unsafe {
            if self.own_group {
                libc::kill(-self.pid, sig);
            } else {
                libc::kill(self.pid, sig);
            }
        }
    }

    /// Sends `sig`, waits up to `grace`, then SIGKILL; reaps the child either way.
    pub fn stop(&mut self, sig: libc::c_int, grace: Duration) -> Stopped {
        if let Some(status) = self.try_wait() {
            return Stopped {
                status: Some(status),
                killed: false,
            };
        }
        self.signal(sig);
        if let Some(status) = self.wait_timeout(grace) {
            return Stopped {
                status: Some(status),
                killed: false,
            };
        }
        tracing::warn!(
            "{} did not stop within {grace:?} of signal {sig}: killing it",
            self.what
        );
        Stopped {
            status: self.kill(),
            killed: true,
        }
    }

    /// SIGKILL now (to the whole group when it has one) and reap.
    pub fn kill(&mut self) -> Option<ExitStatus> {
        if self.exited.is_none() {
            self.signal(libc::SIGKILL);
            if let Some(child) = self.child.as_mut() {
                self.exited = child.wait().ok();
            }
        }
        self.child = None;
        self.exited
    }

    /// Reaps the child if it has exited. For a group leader, first kills what is left of its
    /// group: while the leader is an unreaped zombie its pid, and so the group id, cannot be
    /// reused, so the group signal reaches only our processes.
    fn reap_if_exited(&mut self) -> Option<ExitStatus> {
        let child = self.child.as_mut()?;
        if self.own_group {
            // SAFETY: `info` is a zeroed, writable siginfo_t; WNOWAIT leaves the child
            // unreaped.
            let exited = unsafe {
                let mut info: libc::siginfo_t = core::mem::zeroed();
                let rc = libc::waitid(
                    libc::P_PID,
                    self.pid as libc::id_t,
                    &mut info,
                    libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
                );
                rc == 0 && info.si_pid() != 0
            };
            if !exited {
                return None;
            }
            // SAFETY: plain syscall on the group our unreaped child leads.
            unsafe { libc::kill(-self.pid, libc::SIGKILL) };
            return child.wait().ok();
        }
        child.try_wait().ok().flatten()
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.kill();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alive(pid: u32) -> bool {
        std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
            s.rsplit_once(')')
                .and_then(|(_, r)| r.split_whitespace().next())
                .is_some_and(|st| st != "Z" && st != "X")
        })
    }

    #[test]
    fn child_dies_when_the_spawning_thread_ends() {
        // PR_SET_PDEATHSIG fires when the forking thread ends, as it does when the parent
        // process is killed: spawn from a thread, let the guard leak, end the thread.
        let pid = std::thread::spawn(|| {
            let guard =
                ChildGuard::spawn(Command::new("sleep").arg("30"), "sleep", false).expect("sleep");
            let pid = guard.pid();
            std::mem::forget(guard);
            pid
        })
        .join()
        .unwrap();
        let t0 = Instant::now();
        while alive(pid) && t0.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(10));
        }
        // Reap the zombie (it is our child); a live process would block here, so check first.
        let gone = !alive(pid);
        // SAFETY: waitpid on our own child's pid.
        unsafe { libc::waitpid(pid as libc::pid_t, std::ptr::null_mut(), libc::WNOHANG) };
        assert!(gone, "the child outlived the thread that spawned it");
    }

    #[test]
    fn stop_reports_the_exit_status_and_kills_a_child_that_ignores_the_signal() {
        // A suite started in the background by a non-interactive shell (`cargo test &` in a
        // script) hands its children SIGINT (and SIGQUIT) as ignored, and exec keeps an
        // ignored signal ignored: give the polite child the default action back.
        let mut polite_cmd = Command::new("sleep");
        polite_cmd.arg("30");
        // SAFETY: signal(2) is async-signal-safe; it only resets dispositions before exec.
        unsafe {
            polite_cmd.pre_exec(|| {
                libc::signal(libc::SIGINT, libc::SIG_DFL);
                libc::signal(libc::SIGQUIT, libc::SIG_DFL);
                Ok(())
            });
        }
        let mut polite = ChildGuard::spawn(&mut polite_cmd, "sleep", false).unwrap();
        let s = polite.stop(libc::SIGINT, Duration::from_secs(10));
        assert!(!s.killed);
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(s.status.and_then(|st| st.signal()), Some(libc::SIGINT));

        let mut cmd = Command::new("sleep");
        cmd.arg("30");
        // SAFETY: signal(2) is async-signal-safe; the child ignores SIGINT from its start.
        unsafe {
            cmd.pre_exec(|| {
                libc::signal(libc::SIGINT, libc::SIG_IGN);
                Ok(())
            });
        }
        let mut stubborn = ChildGuard::spawn(&mut cmd, "sleep ignoring SIGINT", true).unwrap();
        let s = stubborn.stop(libc::SIGINT, Duration::from_millis(200));
        assert!(s.killed);
        assert_eq!(s.status.and_then(|st| st.signal()), Some(libc::SIGKILL));
    }
}
