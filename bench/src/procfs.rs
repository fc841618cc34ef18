//! What `/proc` says about the loop's processes while they run: each thread's scheduling
//! policy, priority and allowed CPUs (is anything of the loop's at its priority on its CPU
//! that should not be?), and for the loop threads their CPU time, page faults and context
//! switches over the measured stretch (what the loop does that cyclictest does not).

use serde::Serialize;

/// One thread of a process, as `/proc/<pid>/task/<tid>/` shows it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ThreadInfo {
    /// Thread id.
    pub tid: u32,
    /// Thread name (`comm`).
    pub name: String,
    /// `SCHED_FIFO`, `SCHED_OTHER`, ...
    pub policy: String,
    /// Real-time priority (0 on the normal scheduler).
    pub rt_priority: u32,
    /// CPUs it may run on (`Cpus_allowed_list`).
    pub cpus: String,
}

/// Counters of one thread at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ThreadSample {
    /// CPU time so far [ns] (`schedstat`).
    pub cpu_ns: u64,
    /// Minor page faults so far.
    pub minor_faults: u64,
    /// Major page faults so far.
    pub major_faults: u64,
    /// Voluntary context switches (it slept).
    pub voluntary_switches: u64,
    /// Involuntary context switches (something took its CPU).
    pub involuntary_switches: u64,
}

/// What a thread did between two samples.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ThreadDelta {
    /// Wall time between the samples [s].
    pub wall_s: f64,
    /// Its CPU time [s].
    pub cpu_s: f64,
    /// Minor page faults.
    pub minor_faults: u64,
    /// Major page faults.
    pub major_faults: u64,
    /// Voluntary context switches.
    pub voluntary_switches: u64,
    /// Involuntary context switches (preemptions).
    pub involuntary_switches: u64,
    /// Controller cycles in between (from its status).
    pub cycles: u64,
}

impl ThreadDelta {
    /// `later - earlier`, over `wall_s` seconds and `cycles` cycles.
    pub fn between(earlier: &ThreadSample, later: &ThreadSample, wall_s: f64, cycles: u64) -> Self {
        ThreadDelta {
            wall_s,
            cpu_s: later.cpu_ns.saturating_sub(earlier.cpu_ns) as f64 * 1e-9,
            minor_faults: later.minor_faults.saturating_sub(earlier.minor_faults),
            major_faults: later.major_faults.saturating_sub(earlier.major_faults),
            voluntary_switches: later
                .voluntary_switches
                .saturating_sub(earlier.voluntary_switches),
            involuntary_switches: later
                .involuntary_switches
                .saturating_sub(earlier.involuntary_switches),
            cycles,
        }
    }

    /// Two stretches as one.
    pub fn add(&mut self, o: &ThreadDelta) {
        self.wall_s += o.wall_s;
        self.cpu_s += o.cpu_s;
        self.minor_faults += o.minor_faults;
        self.major_faults += o.major_faults;
        self.voluntary_switches += o.voluntary_switches;
        self.involuntary_switches += o.involuntary_switches;
        self.cycles += o.cycles;
    }

    /// Share of one CPU it used [%].
    pub fn cpu_percent(&self) -> Option<f64> {
        (self.wall_s > 0.0).then(|| 100.0 * self.cpu_s / self.wall_s)
    }

    /// `n` per 1000 cycles.
    pub fn per_1000_cycles(&self, n: u64) -> Option<f64> {
        (self.cycles > 0).then(|| 1000.0 * n as f64 / self.cycles as f64)
    }
}

fn task_dir(pid: u32, tid: u32) -> String {
    format!("/proc/{pid}/task/{tid}")
}

/// The fields of a `stat` line after the command name (field 3 first).
fn stat_fields(stat: &str) -> Option<(String, Vec<&str>)> {
    let open = stat.find('(')?;
    let close = stat.rfind(')')?;
    let name = stat.get(open + 1..close)?.to_string();
    Some((name, stat.get(close + 1..)?.split_whitespace().collect()))
}

/// `key:  value` of a `status` file.
fn status_value<'a>(status: &'a str, key: &str) -> Option<&'a str> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(':'))
        .map(str::trim)
}

fn policy_name(p: u32) -> String {
    match p {
        0 => "SCHED_OTHER".into(),
        1 => "SCHED_FIFO".into(),
        2 => "SCHED_RR".into(),
        3 => "SCHED_BATCH".into(),
        5 => "SCHED_IDLE".into(),
        6 => "SCHED_DEADLINE".into(),
        n => format!("policy {n}"),
    }
}

/// One thread's description, if it still exists.
pub fn thread_info(pid: u32, tid: u32) -> Option<ThreadInfo> {
    let dir = task_dir(pid, tid);
    let stat = std::fs::read_to_string(format!("{dir}/stat")).ok()?;
    let status = std::fs::read_to_string(format!("{dir}/status")).ok()?;
    let (name, f) = stat_fields(&stat)?;
    // Fields 40 (rt_priority) and 41 (policy), counted from 1 with the command as field 2.
    let field = |n: usize| f.get(n - 3).and_then(|v| v.parse::<u32>().ok());
    Some(ThreadInfo {
        tid,
        name,
        policy: policy_name(field(41)?),
        rt_priority: field(40)?,
        cpus: status_value(&status, "Cpus_allowed_list")
            .unwrap_or("?")
            .to_string(),
    })
}

/// All threads of `pid`, main thread first.
pub fn threads(pid: u32) -> Vec<ThreadInfo> {
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    let mut tids: Vec<u32> = dir
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse().ok())
        .collect();
    tids.sort_unstable();
    tids.into_iter()
        .filter_map(|t| thread_info(pid, t))
        .collect()
}

/// The counters of one thread now, if it still exists.
pub fn sample(pid: u32, tid: u32) -> Option<ThreadSample> {
    let dir = task_dir(pid, tid);
    let stat = std::fs::read_to_string(format!("{dir}/stat")).ok()?;
    let status = std::fs::read_to_string(format!("{dir}/status")).ok()?;
    let sched = std::fs::read_to_string(format!("{dir}/schedstat")).ok()?;
    let (_, f) = stat_fields(&stat)?;
    let field = |n: usize| f.get(n - 3).and_then(|v| v.parse::<u64>().ok());
    let num = |key: &str| status_value(&status, key).and_then(|v| v.parse::<u64>().ok());
    Some(ThreadSample {
        cpu_ns: sched.split_whitespace().next()?.parse().ok()?,
        minor_faults: field(10)?,
        major_faults: field(12)?,
        voluntary_switches: num("voluntary_ctxt_switches")?,
        involuntary_switches: num("nonvoluntary_ctxt_switches")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_threads_counters_and_policy_read_back() {
        let pid = std::process::id();
        // SAFETY: gettid has no preconditions.
        let tid = unsafe { libc::gettid() } as u32;
        let a = sample(pid, tid).unwrap();
        let mut x = 0u64;
        for i in 0..5_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = sample(pid, tid).unwrap();
        let d = ThreadDelta::between(&a, &b, 0.01, 10);
        assert!(
            d.cpu_s > 0.0 && b.voluntary_switches > a.voluntary_switches,
            "{d:?}"
        );
        let me = thread_info(pid, tid).unwrap();
        assert_eq!(me.policy, "SCHED_OTHER");
        assert!(!me.cpus.is_empty());
        assert!(threads(pid).iter().any(|t| t.tid == tid));
    }

    #[test]
    fn a_command_name_with_spaces_and_parentheses_does_not_shift_the_fields() {
        let (name, f) = stat_fields("42 (a (b) c) S 1 2 3").unwrap();
        assert_eq!(name, "a (b) c");
        assert_eq!(f[0], "S");
    }
}
