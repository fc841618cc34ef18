//! Facts about the machine the benchmark ran on, and the steal meter.
//!
//! Everything here reads `/proc` and `/sys` (plus `systemd-detect-virt` when installed) and
//! degrades to "unknown"/"unreadable" instead of failing: a report with a missing fact is
//! still a report.

use std::path::Path;
use std::process::Command;

use serde::Serialize;

/// What the report says about the machine.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MachineFacts {
    /// Kernel release (`uname -r`).
    pub kernel_release: String,
    /// Kernel version string (`uname -v`); contains `PREEMPT_RT` on a real-time kernel.
    pub kernel_version: String,
    /// Whether `/sys/kernel/realtime` exists (PREEMPT_RT kernels create it).
    pub realtime_file_exists: bool,
    /// Its content (`1` on PREEMPT_RT), when it exists.
    pub realtime_value: Option<String>,
    /// Whether the kernel is PREEMPT_RT (by `/sys/kernel/realtime` or `uname -v`).
    pub preempt_rt: bool,
    /// Online CPUs.
    pub cpu_count: usize,
    /// CPU model (`model name` of `/proc/cpuinfo`), or "unknown".
    pub cpu_model: String,
    /// cpufreq governor of CPU 0, or "unreadable" (VMs usually expose none).
    pub governor: String,
    /// Content of `/sys/hypervisor/type`, when present (Xen and some others).
    pub hypervisor_type: Option<String>,
    /// Whether `/proc/cpuinfo` carries the `hypervisor` flag (set by every x86 hypervisor).
    pub cpuinfo_hypervisor_flag: bool,
    /// Output of `systemd-detect-virt` (`none`, `kvm`, `docker`, ...), when installed.
    pub systemd_detect_virt: Option<String>,
    /// True when any of the three says this runs under a hypervisor.
    pub virtual_machine: bool,
}

/// Reads the machine facts. Never fails; missing facts read as unknown.
pub fn collect() -> MachineFacts {
    let kernel_release =
        read_trimmed("/proc/sys/kernel/osrelease").unwrap_or_else(|| "unknown".into());
    let kernel_version =
        read_trimmed("/proc/sys/kernel/version").unwrap_or_else(|| "unknown".into());
    let realtime_file_exists = Path::new("/sys/kernel/realtime").exists();
    let realtime_value = read_trimmed("/sys/kernel/realtime");
    let preempt_rt =
        realtime_value.as_deref() == Some("1") || kernel_version.contains("PREEMPT_RT");
    let cpu_count = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let cpu_model = cpu_model(&cpuinfo).unwrap_or_else(|| "unknown".into());
    let governor = read_trimmed("/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor")
        .unwrap_or_else(|| "unreadable".into());
    let hypervisor_type = read_trimmed("/sys/hypervisor/type").filter(|s| !s.is_empty());
    let cpuinfo_hypervisor_flag = has_hypervisor_flag(&cpuinfo);
    let systemd_detect_virt = Command::new("systemd-detect-virt")
        .arg("--vm")
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .filter(|s| !s.is_empty());
    // `--vm` ignores containers: a container on bare metal is not a VM, while a container in
    // a VM still reports the VM.
    let detect_says_vm = systemd_detect_virt.as_deref().is_some_and(|v| v != "none");
    let virtual_machine = hypervisor_type.is_some() || cpuinfo_hypervisor_flag || detect_says_vm;
    MachineFacts {
        kernel_release,
        kernel_version,
        realtime_file_exists,
        realtime_value,
        preempt_rt,
        cpu_count,
        cpu_model,
        governor,
        hypervisor_type,
        cpuinfo_hypervisor_flag,
        systemd_detect_virt,
        virtual_machine,
    }
}

fn read_trimmed(path: &str) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

/// The first `model name` of a `/proc/cpuinfo` text.
fn cpu_model(cpuinfo: &str) -> Option<String> {
    cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim().to_string())
}

/// Whether any `flags` line of a `/proc/cpuinfo` text has the `hypervisor` flag.
fn has_hypervisor_flag(cpuinfo: &str) -> bool {
    cpuinfo
        .lines()
        .filter(|l| l.starts_with("flags"))
        .any(|l| l.split_whitespace().any(|f| f == "hypervisor"))
}

/// Holds `/dev/cpu_dma_latency` at 0 us while alive, which keeps the CPUs out of deep idle
/// states (PM QoS). cyclictest does this itself by default; the benchmark holds it for the
/// whole run so that the loop and the transports are measured under the same idle policy
/// as their floor.
#[derive(Debug)]
pub struct DmaLatencyHold {
    _file: std::fs::File,
}

impl DmaLatencyHold {
    /// Opens `/dev/cpu_dma_latency` and writes 0. The request lasts until the file closes.
    pub fn zero() -> Result<DmaLatencyHold, String> {
        use std::io::Write;
        let mut file = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .map_err(|e| format!("cannot open /dev/cpu_dma_latency ({e}); run as root"))?;
        file.write_all(&0i32.to_ne_bytes())
            .map_err(|e| format!("cannot write /dev/cpu_dma_latency ({e})"))?;
        Ok(DmaLatencyHold { _file: file })
    }
}

/// The aggregate `cpu` line of `/proc/stat`, in clock ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CpuTimes {
    /// Sum of user, nice, system, idle, iowait, irq, softirq and steal (guest time is
    /// already inside user and nice, so it is not added again).
    pub total_ticks: u64,
    /// Time the hypervisor ran something else while this guest wanted the CPU.
    pub steal_ticks: u64,
}

impl CpuTimes {
    /// Reads `/proc/stat` now. `None` when it is unreadable (not Linux, or /proc missing).
    pub fn now() -> Option<CpuTimes> {
        std::fs::read_to_string("/proc/stat")
            .ok()
            .and_then(|s| parse_proc_stat(&s))
    }
}

/// Parses the aggregate `cpu ` line of a `/proc/stat` text. Kernels before 2.6.11 have no
/// steal column; those read as zero steal.
pub fn parse_proc_stat(text: &str) -> Option<CpuTimes> {
    let line = text.lines().find(|l| l.starts_with("cpu "))?;
    let fields: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .map_while(|f| f.parse().ok())
        .collect();
    if fields.len() < 4 {
        return None;
    }
    // user nice system idle iowait irq softirq steal [guest guest_nice]
    let total_ticks = fields.iter().take(8).sum();
    let steal_ticks = fields.get(7).copied().unwrap_or(0);
    Some(CpuTimes {
        total_ticks,
        steal_ticks,
    })
}

/// Steal between two readings, as percent of all CPU time in between (0 when no time passed).
pub fn steal_percent(before: CpuTimes, after: CpuTimes) -> f64 {
    let total = after.total_ticks.saturating_sub(before.total_ticks);
    let steal = after.steal_ticks.saturating_sub(before.steal_ticks);
    if total == 0 {
        0.0
    } else {
        100.0 * steal as f64 / total as f64
    }
}

/// Measures the steal during one part of the benchmark: start it before, read it after.
#[derive(Debug, Clone, Copy)]
pub struct StealMeter {
    before: Option<CpuTimes>,
}

impl StealMeter {
    /// Takes the first reading.
    pub fn start() -> StealMeter {
        StealMeter {
            before: CpuTimes::now(),
        }
    }

    /// Steal since [`StealMeter::start`] [% of all CPU time], `None` if /proc/stat was unreadable.
    pub fn percent(&self) -> Option<f64> {
        Some(steal_percent(self.before?, CpuTimes::now()?))
    }

    /// The ticks since [`StealMeter::start`], to add up over several intervals.
    pub fn ticks(&self) -> Option<CpuTimes> {
        let before = self.before?;
        let now = CpuTimes::now()?;
        Some(CpuTimes {
            total_ticks: now.total_ticks.saturating_sub(before.total_ticks),
            steal_ticks: now.steal_ticks.saturating_sub(before.steal_ticks),
        })
    }
}

/// Steal added up over several intervals (the slices of one sub-part).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StealSum {
    sum: Option<CpuTimes>,
}

impl StealSum {
    /// Adds the ticks of one interval (nothing when they were unreadable).
    pub fn add(&mut self, ticks: Option<CpuTimes>) {
        if let Some(t) = ticks {
            let s = self.sum.get_or_insert_with(CpuTimes::default);
            s.total_ticks += t.total_ticks;
            s.steal_ticks += t.steal_ticks;
        }
    }

    /// Steal over all intervals added [% of their CPU time], `None` if none was readable.
    pub fn percent(&self) -> Option<f64> {
        self.sum.map(|s| steal_percent(CpuTimes::default(), s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Captured on the development VM (2 vCPUs).
    const PROC_STAT: &str = "cpu  27730 0 2733 85411 819 0 89 14 0 0\n\
cpu0 13000 0 1400 42000 400 0 50 7 0 0\n\
cpu1 14730 0 1333 43411 419 0 39 7 0 0\n\
intr 123 0 0\n\
ctxt 456\n";

    #[test]
    fn proc_stat_parse_reads_the_aggregate_line() {
        let t = parse_proc_stat(PROC_STAT).unwrap();
        assert_eq!(t.steal_ticks, 14);
        assert_eq!(t.total_ticks, 27730 + 2733 + 85411 + 819 + 89 + 14);
    }

    #[test]
    fn proc_stat_parse_without_steal_column_reads_zero_steal() {
        let t = parse_proc_stat("cpu 10 0 5 100\n").unwrap();
        assert_eq!(
            t,
            CpuTimes {
                total_ticks: 115,
                steal_ticks: 0
            }
        );
        assert!(parse_proc_stat("intr 1 2\n").is_none());
    }

    #[test]
    fn steal_percent_is_share_of_all_ticks_in_between() {
        let a = CpuTimes {
            total_ticks: 1000,
            steal_ticks: 10,
        };
        let b = CpuTimes {
            total_ticks: 1200,
            steal_ticks: 50,
        };
        assert!((steal_percent(a, b) - 20.0).abs() < 1e-12);
        assert_eq!(steal_percent(a, a), 0.0);
    }

    #[test]
    fn steal_sum_weights_intervals_by_their_ticks() {
        let mut sum = StealSum::default();
        assert_eq!(sum.percent(), None);
        sum.add(Some(CpuTimes {
            total_ticks: 100,
            steal_ticks: 10,
        }));
        sum.add(None);
        sum.add(Some(CpuTimes {
            total_ticks: 300,
            steal_ticks: 0,
        }));
        assert!((sum.percent().unwrap() - 2.5).abs() < 1e-12);
    }

    #[test]
    fn cpuinfo_model_and_hypervisor_flag_are_found() {
        let info = "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Processor\nflags\t\t: fpu vme hypervisor lahf_lm\n";
        assert_eq!(
            cpu_model(info).as_deref(),
            Some("Intel(R) Xeon(R) Processor")
        );
        assert!(has_hypervisor_flag(info));
        assert!(!has_hypervisor_flag("flags\t\t: fpu vme hypervisorx\n"));
    }
}
