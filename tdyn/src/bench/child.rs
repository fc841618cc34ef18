//! Child processes that never outlive the benchmark: killed when the guard drops (error
//! paths included) and, through `PR_SET_PDEATHSIG`, when the benchmark itself dies.

use std::os::unix::process::CommandExt;
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::Context;

/// Owns a child process. Dropping it kills the child (its whole process group when it got
/// its own) and reaps it.
#[derive(Debug)]
pub struct ChildGuard {
    child: Option<Child>,
    what: String,
    own_group: bool,
    /// Pid at spawn, which is also the process group id when `own_group`.
    spawned_pid: libc::pid_t,
}

impl ChildGuard {
    /// Spawns `cmd`. With `own_group` the child leads a new process group, so that
    /// [`ChildGuard::stop`] also reaches its own children (stress-ng's workers).
    ///
    /// The kernel sends SIGKILL to the child when the *thread* that spawned it ends
    /// (`PR_SET_PDEATHSIG` is tied to the forking thread): spawn from a thread that outlives
    /// the child, which every caller in this module tree does.
    pub fn spawn(cmd: &mut Command, what: &str, own_group: bool) -> anyhow::Result<ChildGuard> {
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
                // The parent may have died between fork and prctl: then nobody would kill us.
                if libc::getppid() != parent_pid {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .with_context(|| format!("cannot start {what}: is it installed and on PATH?"))?;
        let spawned_pid = child.id() as libc::pid_t;
        Ok(ChildGuard {
            child: Some(child),
            what: what.to_string(),
            own_group,
            spawned_pid,
        })
    }

    /// The child, for its pipes.
    pub fn child_mut(&mut self) -> Option<&mut Child> {
        self.child.as_mut()
    }

    /// Whether the child is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.reap_if_exited(), Ok(None)) && self.child.is_some()
    }

    /// Waits at most `timeout` for the child to exit by itself. `Ok(None)` when it is still
    /// running afterwards.
    pub fn wait_timeout(&mut self, timeout: Duration) -> anyhow::Result<Option<ExitStatus>> {
        let end = Instant::now() + timeout;
        loop {
            if self.child.is_none() {
                return Ok(None);
            }
            if let Some(status) = self.reap_if_exited()? {
                return Ok(Some(status));
            }
            if Instant::now() >= end {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends SIGTERM, waits up to `grace`, then SIGKILL; reaps the child either way.
    pub fn stop(&mut self, grace: Duration) {
        if self.child.is_none() {
            return;
        }
        self.signal(libc::SIGTERM);
        if matches!(self.wait_timeout(grace), Ok(Some(_))) {
            return;
        }
        self.kill();
    }

    /// SIGKILL now (to the whole group when it has one) and reap.
    pub fn kill(&mut self) {
        self.signal(libc::SIGKILL);
        if let Some(mut child) = self.child.take() {
            let _ = child.wait();
        }
    }

    /// Reaps the child if it has exited. For a group leader, first kills what is left of its
    /// group: while the leader is an unreaped zombie its pid, and so the group id, cannot be
    /// reused, so the group signal reaches only our processes.
    fn reap_if_exited(&mut self) -> anyhow::Result<Option<ExitStatus>> {
        let Some(child) = self.child.as_mut() else {
            return Ok(None);
        };
        if self.own_group {
            // SAFETY: `info` is a zeroed, writable siginfo_t; WNOWAIT leaves the child
            // unreaped.
            let exited = unsafe {
                let mut info: libc::siginfo_t = core::mem::zeroed();
                let rc = libc::waitid(
                    libc::P_PID,
                    self.spawned_pid as libc::id_t,
                    &mut info,
                    libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
                );
                rc == 0 && info.si_pid() != 0
            };
            if !exited {
                return Ok(None);
            }
            // SAFETY: plain syscall on the group our unreaped child leads.
            unsafe { libc::kill(-self.spawned_pid, libc::SIGKILL) };
            let status = child
                .wait()
                .with_context(|| format!("cannot reap {}", self.what))?;
            self.child = None;
            return Ok(Some(status));
        }
        match child
            .try_wait()
            .with_context(|| format!("cannot wait for {}", self.what))?
        {
            Some(status) => {
                self.child = None;
                Ok(Some(status))
            }
            None => Ok(None),
        }
    }

    fn signal(&self, sig: libc::c_int) {
        if self.child.is_none() {
            return;
        }
        // SAFETY: plain syscall; the child (and the group it leads) is ours and not yet
        // reaped, so neither id can have been reused.
        unsafe {
            if self.own_group {
                libc::kill(-self.spawned_pid, sig);
            } else {
                libc::kill(self.spawned_pid, sig);
            }
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.kill();
    }
}
