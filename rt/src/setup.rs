//! Real-time setup of the calling thread. Each step that lacks the rights becomes a one-line
//! warning, and the loop runs anyway (non-real-time): a developer without privileges gets a
//! working tool, not a crash.

use serde::{Deserialize, Serialize};

/// What real-time treatment to ask for. All optional: the default asks for nothing.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// SCHED_FIFO priority 1-99 for the loop thread; `None` keeps the normal scheduler.
    pub priority: Option<i32>,
    /// Pin the loop thread to this CPU.
    pub cpu: Option<usize>,
    /// Lock all current and future memory (`mlockall`), so page faults never stall the loop.
    pub lock_memory: bool,
    /// Touch this much stack [KiB] before the loop, so its pages are resident.
    pub prefault_stack_kib: usize,
}

impl RtSettings {
    /// The settings a real-time deployment uses: SCHED_FIFO 80, memory locked, 256 KiB of
    /// stack prefaulted, no pinning (pinning depends on the machine).
    pub fn realtime(priority: i32) -> RtSettings {
        RtSettings {
            priority: Some(priority),
            cpu: None,
            lock_memory: true,
            prefault_stack_kib: 256,
        }
    }

    /// Checks the values, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(p) = self.priority
            && !(1..=99).contains(&p)
        {
            return Err(format!("rt.priority must be 1..=99 (SCHED_FIFO), got {p}"));
        }
        if self.prefault_stack_kib > 64 * 1024 {
            return Err(format!(
                "rt.prefault_stack_kib must be at most 65536 KiB, got {}",
                self.prefault_stack_kib
            ));
        }
        Ok(())
    }
}

/// What the setup obtained.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct RtReport {
    /// SCHED_FIFO priority obtained, if any.
    pub priority: Option<i32>,
    /// CPU the thread is pinned to, if any.
    pub cpu: Option<usize>,
    /// Whether memory is locked.
    pub memory_locked: bool,
    /// One line per request that could not be met.
    pub warnings: Vec<String>,
}

/// Applies `settings` to the calling thread (call it from the loop thread, before the loop).
pub fn apply(settings: &RtSettings) -> RtReport {
    let mut report = RtReport::default();
    if settings.lock_memory {
        // SAFETY: plain syscall with constant flags.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            report.memory_locked = true;
        } else {
            report.warnings.push(format!(
                "mlockall failed ({}): memory is not locked; raise RLIMIT_MEMLOCK (LimitMEMLOCK=infinity in systemd) or run with CAP_IPC_LOCK",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(cpu) = settings.cpu {
        // SAFETY: `set` is a zeroed cpu_set_t, CPU_SET writes inside it, and the syscall reads it.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = core::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc == 0 {
            report.cpu = Some(cpu);
        } else {
            report.warnings.push(format!(
                "cannot pin to CPU {cpu} ({}): running unpinned; check the CPU exists and is allowed (taskset -p $$)",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(priority) = settings.priority {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `param` is a valid sched_param; 0 means the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            report.priority = Some(priority);
        } else {
            report.warnings.push(format!(
                "SCHED_FIFO priority {priority} refused ({}): running on the normal scheduler, timing will suffer; grant LimitRTPRIO / CAP_SYS_NICE (see deploy/REALTIME.md)",
                std::io::Error::last_os_error()
            ));
        }
    }
    if settings.prefault_stack_kib > 0 {
        prefault_stack(settings.prefault_stack_kib);
    }
    report
}

/// Touches `kib` KiB of stack so the pages exist before the loop needs them.
#[inline(never)]
fn prefault_stack(kib: usize) {
    // Chunks of 16 KiB recursed into, so no single frame is huge.
    fn touch(left: usize) {
        let mut buf = [0u8; 16 * 1024];
        // Volatile writes: the optimizer must not remove the touch.
        for i in (0..buf.len()).step_by(4096) {
            // SAFETY: `i` is inside `buf`.
            unsafe { core::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
        }
        if left > 1 {
            touch(left - 1);
        }
        core::hint::black_box(&buf);
    }
    touch(kib.div_ceil(16));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_settings_ask_for_nothing_and_warn_about_nothing() {
        let r = apply(&RtSettings::default());
        assert_eq!(r, RtReport::default());
    }

    #[test]
    fn out_of_range_priority_names_the_key() {
        let s = RtSettings {
            priority: Some(120),
            ..RtSettings::default()
        };
        assert!(s.validate().unwrap_err().contains("rt.priority"));
    }

    #[test]
    fn prefault_and_affinity_to_cpu0_work_or_warn() {
        let r = apply(&RtSettings {
            cpu: Some(0),
            prefault_stack_kib: 64,
            ..RtSettings::default()
        });
        assert!(r.cpu == Some(0) || !r.warnings.is_empty());
    }
}
