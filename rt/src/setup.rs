//! Real-time setup of the calling thread. Real time is the default where the rights allow
//! (root, CAP_SYS_NICE / CAP_IPC_LOCK, or the rtprio / memlock limits): a loop that sleeps on
//! the normal scheduler misses deadlines whenever anything else runs (six `tdyn run`s on a
//! quiet machine had 12-96 misses each in 6 s without it), and the anchors ask for it too
//! (ros2_control's controller manager takes SCHED_FIFO 50; libfranka refuses to run without
//! real time unless told to ignore it). Where a right is missing the loop prints one warning
//! and runs anyway on the normal scheduler: a developer without privileges gets a working
//! tool, not a crash. `realtime = false` (`--no-rt`) asks for nothing, for shared machines.

use serde::{Deserialize, Serialize};

/// The controller's default SCHED_FIFO priority.
pub const DEFAULT_CONTROLLER_PRIORITY: i32 = 80;

/// The plant's (or bridge's) default SCHED_FIFO priority: above the controller, since the
/// plant stands for the drives and their bus, whose cycle a controller that overruns must
/// never delay; both below 99 (the kernel's migration and watchdog threads) and above 50 (the
/// interrupt threads of PREEMPT_RT).
pub const DEFAULT_PLANT_PRIORITY: i32 = 81;

/// Stack prefaulted by default [KiB]: the loops' deepest call chains stay far below.
pub const DEFAULT_PREFAULT_STACK_KIB: usize = 256;

/// What real-time treatment to ask for (`[controller.rt]`, `[plant.rt]`). Keys left out take
/// the defaults of [`RtSettings::resolve`]: SCHED_FIFO at the role's priority, memory locked,
/// 256 KiB of stack prefaulted, not pinned, wherever the rights allow and the loop is timed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// `false`: the normal scheduler and nothing locked, whatever else is set (shared
    /// machines; the `--no-rt` flag does the same). Pinning (`cpu`) still applies.
    pub realtime: bool,
    /// SCHED_FIFO priority 1-99 for the loop thread (default: the role's, where allowed).
    pub priority: Option<i32>,
    /// Pin the loop thread to this CPU.
    pub cpu: Option<usize>,
    /// Lock all current and future memory (`mlockall`), so page faults never stall the loop
    /// (default: yes where the memlock right allows all of it).
    pub lock_memory: Option<bool>,
    /// Touch this much stack [KiB] before the loop, so its pages are resident (default 256).
    pub prefault_stack_kib: Option<usize>,
}

impl Default for RtSettings {
    /// Real time allowed, nothing set: [`apply`] asks for nothing, [`RtSettings::resolve`]
    /// fills in the defaults.
    fn default() -> Self {
        RtSettings {
            realtime: true,
            priority: None,
            cpu: None,
            lock_memory: None,
            prefault_stack_kib: None,
        }
    }
}

impl RtSettings {
    /// The settings a real-time deployment uses: SCHED_FIFO `priority`, memory locked, 256
    /// KiB of stack prefaulted, no pinning (pinning depends on the machine).
    pub fn realtime(priority: i32) -> RtSettings {
        RtSettings {
            realtime: true,
            priority: Some(priority),
            cpu: None,
            lock_memory: Some(true),
            prefault_stack_kib: Some(DEFAULT_PREFAULT_STACK_KIB),
        }
    }

    /// Nothing real-time (the `--no-rt` opt-out); a pinning is kept.
    pub fn off(&self) -> RtSettings {
        RtSettings {
            realtime: false,
            priority: None,
            lock_memory: None,
            prefault_stack_kib: None,
            cpu: self.cpu,
        }
    }

    /// What [`apply`] gets: the keys given, and for the keys left out the defaults, when the
    /// loop is `timed` (a real-time clock; a lockstep loop is not timed, and SCHED_FIFO would
    /// only let it starve its CPUs) and the process has the right. A right missing for a
    /// priority left out is still asked for, so that [`apply`] warns about it (once).
    pub fn resolve(&self, default_priority: i32, timed: bool) -> RtSettings {
        if !self.realtime {
            return self.off();
        }
        let default = |v: Option<usize>| v.or(timed.then_some(DEFAULT_PREFAULT_STACK_KIB));
        RtSettings {
            realtime: true,
            priority: self.priority.or(timed.then_some(default_priority)),
            cpu: self.cpu,
            // mlockall(MCL_FUTURE) under a finite memlock limit would make later allocations
            // fail, so the default locks only where all memory may be locked.
            lock_memory: self
                .lock_memory
                .or((timed && may_lock_all_memory()).then_some(true)),
            prefault_stack_kib: default(self.prefault_stack_kib),
        }
    }

    /// Checks the values, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        if let Some(p) = self.priority
            && !(1..=99).contains(&p)
        {
            return Err(format!("rt.priority must be 1..=99 (SCHED_FIFO), got {p}"));
        }
        if !self.realtime && (self.priority.is_some() || self.lock_memory == Some(true)) {
            return Err(
                "rt.realtime = false asks for the normal scheduler and no locked memory: remove rt.priority and rt.lock_memory, or realtime = false"
                    .to_string(),
            );
        }
        if let Some(kib) = self.prefault_stack_kib
            && kib > 64 * 1024
        {
            return Err(format!(
                "rt.prefault_stack_kib must be at most 65536 KiB, got {kib}"
            ));
        }
        Ok(())
    }
}

/// Whether this process may lock all its memory: CAP_IPC_LOCK, or an unlimited memlock limit.
pub fn may_lock_all_memory() -> bool {
    has_capability(CAP_IPC_LOCK) || {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: `lim` is a valid, writable rlimit.
        let rc = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) };
        rc == 0 && lim.rlim_cur == libc::RLIM_INFINITY
    }
}

const CAP_IPC_LOCK: u32 = 14;

/// Whether capability `cap` is in this process's effective set (`CapEff` of
/// /proc/self/status). Read once, at start-up.
fn has_capability(cap: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << cap) != 0)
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

/// Applies `settings` to the calling thread (call it from the loop thread, before the
/// loop): exactly what is set, nothing for what is left out (see [`RtSettings::resolve`]).
/// Whatever cannot be had is gathered into one warning line in the report.
pub fn apply(settings: &RtSettings) -> RtReport {
    let mut report = RtReport::default();
    let mut missing = Vec::new();
    if settings.realtime && settings.lock_memory == Some(true) {
        // SAFETY: plain syscall with constant flags.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            report.memory_locked = true;
        } else {
            missing.push(format!(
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
            missing.push(format!(
                "cannot pin to CPU {cpu} ({}): running unpinned; check the CPU exists and is allowed (taskset -p $$)",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(priority) = settings.priority.filter(|_| settings.realtime) {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: `param` is a valid sched_param; 0 means the calling thread.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            report.priority = Some(priority);
        } else {
            missing.push(format!(
                "SCHED_FIFO priority {priority} refused ({}): running on the normal scheduler, timing will suffer; grant LimitRTPRIO / CAP_SYS_NICE (see deploy/REALTIME.md)",
                std::io::Error::last_os_error()
            ));
        }
    }
    if let Some(kib) = settings.prefault_stack_kib.filter(|&k| k > 0) {
        prefault_stack(kib);
    }
    if !missing.is_empty() {
        report.warnings.push(format!(
            "real-time setup incomplete: {}; on a shared machine, ask for none with --no-rt (or rt.realtime = false)",
            missing.join("; ")
        ));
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
    fn left_out_keys_resolve_to_real_time_for_timed_loops_only() {
        let timed = RtSettings::default().resolve(DEFAULT_CONTROLLER_PRIORITY, true);
        assert_eq!(timed.priority, Some(80));
        assert_eq!(timed.prefault_stack_kib, Some(256));
        assert_eq!(timed.lock_memory, may_lock_all_memory().then_some(true));
        // Lockstep: nothing is timed, so nothing is asked for unless the scenario says so.
        let lockstep = RtSettings::default().resolve(DEFAULT_PLANT_PRIORITY, false);
        assert_eq!(lockstep, RtSettings::default());
        let asked = RtSettings {
            priority: Some(60),
            ..RtSettings::default()
        };
        assert_eq!(asked.resolve(80, false).priority, Some(60));
        // The opt-out wins over every default and keeps only a pinning.
        let off = RtSettings {
            realtime: false,
            cpu: Some(1),
            ..RtSettings::default()
        }
        .resolve(80, true);
        assert_eq!(
            (off.priority, off.lock_memory, off.cpu),
            (None, None, Some(1))
        );
        assert_eq!(apply(&off.clone().off()).priority, None);
    }

    #[test]
    fn the_plant_runs_above_the_controller_and_both_between_irq_threads_and_the_kernels() {
        const { assert!(DEFAULT_PLANT_PRIORITY > DEFAULT_CONTROLLER_PRIORITY) };
        const { assert!(DEFAULT_CONTROLLER_PRIORITY > 50 && DEFAULT_PLANT_PRIORITY < 99) };
    }

    #[test]
    fn out_of_range_priority_and_a_contradictory_opt_out_name_the_key() {
        let s = RtSettings {
            priority: Some(120),
            ..RtSettings::default()
        };
        assert!(s.validate().unwrap_err().contains("rt.priority"));
        let s = RtSettings {
            realtime: false,
            priority: Some(80),
            ..RtSettings::default()
        };
        assert!(s.validate().unwrap_err().contains("rt.realtime = false"));
    }

    #[test]
    fn prefault_and_affinity_to_cpu0_work_or_warn_once() {
        let r = apply(&RtSettings {
            cpu: Some(0),
            prefault_stack_kib: Some(64),
            ..RtSettings::default()
        });
        assert!(r.cpu == Some(0) || r.warnings.len() == 1);
    }
}
