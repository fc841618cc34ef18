//! `cyclictest` (Debian `rt-tests`): the wake-up latency floor the operating system allows,
//! measured with the loop's own interval, priority and duration.
//!
//! cyclictest measures exactly what the loop's "wake-up latency" row measures: actual minus
//! scheduled release of a thread sleeping on absolute `clock_nanosleep` deadlines. Its
//! histogram (`-h`) has a bucket resolution of 1 us, so its percentiles here are exact to
//! 1 us (rounded down); samples beyond the histogram's range count as overflows and read as
//! the maximum.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tdyn_launch::{ChildGuard, Interrupted};
use tdyn_protocol::Figures;

/// Commands the benchmark runs, and the Debian package that provides each.
const PACKAGES: &[(&str, &str)] = &[("cyclictest", "rt-tests"), ("stress-ng", "stress-ng")];

/// Finds `command` on `PATH` (and in the sbin directories that a non-login root shell may
/// lack).
pub fn find_command(command: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path)
        .chain(["/usr/sbin", "/sbin", "/usr/bin", "/usr/local/bin"].map(PathBuf::from))
        .map(|dir| dir.join(command))
        .find(|p| {
            use std::os::unix::fs::PermissionsExt;
            p.metadata()
                .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        })
}

/// Returns the path of `command`, installing `rt-tests` and `stress-ng` with apt-get when it
/// is missing and this process runs as root. A non-root user gets an error that says what to
/// install.
pub fn ensure_installed(command: &str) -> anyhow::Result<PathBuf> {
    if let Some(p) = find_command(command) {
        return Ok(p);
    }
    let package = PACKAGES
        .iter()
        .find(|(c, _)| *c == command)
        .map(|(_, p)| *p)
        .unwrap_or(command);
    // SAFETY: geteuid has no preconditions and cannot fail.
    let root = unsafe { libc::geteuid() } == 0;
    if !root {
        bail!(
            "{command} is not installed: install it with `sudo apt-get install -y {package}` (Debian/Ubuntu; `dnf install {package}` on Fedora), or run tdyn bench as root to let it install it"
        );
    }
    if find_command("apt-get").is_none() {
        bail!(
            "{command} is not installed and apt-get is missing: install the {package} package with this system's package manager"
        );
    }
    let all: Vec<&str> = PACKAGES.iter().map(|(_, p)| *p).collect();
    eprintln!(
        "tdyn bench: {command} is missing; installing {} with apt-get",
        all.join(" ")
    );
    if let Err(first) = apt_get(&["install", "-y"], &all) {
        eprintln!(
            "tdyn bench: apt-get install failed ({first}); running apt-get update and trying again"
        );
        apt_get(&["update"], &[])
            .context("apt-get update failed: check the network and /etc/apt/sources.list")?;
        apt_get(&["install", "-y"], &all).with_context(|| {
            format!(
                "apt-get install {} failed after apt-get update",
                all.join(" ")
            )
        })?;
    }
    find_command(command)
        .with_context(|| format!("{package} was installed but {command} is still not on PATH"))
}

fn apt_get(args: &[&str], packages: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("apt-get")
        .args(args)
        .args(packages)
        .env("DEBIAN_FRONTEND", "noninteractive")
        .stdin(Stdio::null())
        .output()
        .context("cannot run apt-get")?;
    if out.status.success() {
        return Ok(());
    }
    let stderr = String::from_utf8_lossy(&out.stderr);
    let tail: Vec<&str> = stderr.lines().rev().take(3).collect();
    bail!(
        "{}: {}",
        out.status,
        tail.into_iter().rev().collect::<Vec<_>>().join(" / ")
    )
}

/// What to run cyclictest with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CyclictestRequest {
    /// Wake-up interval [us]; the loop's period (1000 us at 1 kHz).
    pub interval_us: u64,
    /// SCHED_FIFO priority, the loop's.
    pub priority: i32,
    /// How long [s].
    pub duration_s: u64,
    /// Histogram range [us] (1 us buckets); latencies above count as overflows.
    pub histogram_max_us: u64,
    /// Pin the thread to this CPU (`-a`): the controller loop's, so that the floor is
    /// measured where the loop runs.
    pub cpu: Option<usize>,
}

impl CyclictestRequest {
    /// cyclictest's arguments: memory locked like the loop (`-m`), one thread, quiet with
    /// the histogram and summary at the end, pinned to the loop's CPU where it has one.
    pub fn args(&self) -> Vec<String> {
        let pin = self
            .cpu
            .map(|c| vec!["-a".to_string(), c.to_string()])
            .unwrap_or_default();
        pin.into_iter()
            .chain([
                "-m".into(),
                "-q".into(),
                "-t".into(),
                "1".into(),
                "-p".into(),
                self.priority.to_string(),
                "-i".into(),
                self.interval_us.to_string(),
                "-D".into(),
                self.duration_s.to_string(),
                "-h".into(),
                self.histogram_max_us.to_string(),
            ])
            .collect()
    }
}

/// cyclictest's figures, parsed from its output.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclictestResult {
    /// min/p50/p99/p99.9/max [ns]; percentiles at 1 us resolution (bucket floor).
    pub figures: Figures,
    /// Mean [ns] (cyclictest prints it in whole us).
    pub avg_ns: Option<u64>,
    /// Samples beyond the histogram's range.
    pub overflows: u64,
    /// Samples at or above one interval: wake-ups late by a whole period, which a loop with
    /// zero compute time would already have missed. Comparable to the loop's misses.
    pub late_by_a_period: u64,
    /// Non-empty buckets, `(latency [us], count)` in increasing latency.
    pub histogram_us: Vec<(u64, u64)>,
    /// SCHED_FIFO priority cyclictest ran at (`None` when it could not set it).
    pub priority_obtained: Option<i32>,
    /// The command line that ran.
    pub command: String,
}

/// What went wrong reading cyclictest's output.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ParseError {
    /// No `# Total:` line or histogram: not the output of `cyclictest -q -h`.
    #[error(
        "cyclictest printed no histogram (no '# Total:' line): is it rt-tests 1.x or newer, and did it run to the end?"
    )]
    NoHistogram,
    /// The histogram is empty.
    #[error("cyclictest recorded no samples")]
    NoSamples,
}

/// Parses the output of `cyclictest -q -h N -t 1`: the histogram lines `NNNNNN CCCCCC`, then
/// `# Total:`, `# Min Latencies:`, `# Avg Latencies:`, `# Max Latencies:` and
/// `# Histogram Overflows:` (all in us), and, when present, the final `T: 0 ...` status line.
pub fn parse_output(text: &str, interval_us: u64) -> Result<CyclictestResult, ParseError> {
    let mut buckets: Vec<(u64, u64)> = Vec::new();
    let mut total = None;
    let mut min_us = None;
    let mut avg_us = None;
    let mut max_us = None;
    let mut overflows = 0;
    // cyclictest prints every bucket, empty ones too: the last index + 1 is the range [us].
    let mut range_us = 0;
    let first_number = |rest: &str| {
        rest.split_whitespace()
            .next()
            .and_then(|v| v.parse::<u64>().ok())
    };
    for line in text.lines() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix('#') {
            let rest = rest.trim();
            if let Some(v) = rest.strip_prefix("Total:") {
                total = first_number(v);
            } else if let Some(v) = rest.strip_prefix("Min Latencies:") {
                min_us = first_number(v);
            } else if let Some(v) = rest.strip_prefix("Avg Latencies:") {
                avg_us = first_number(v);
            } else if let Some(v) = rest.strip_prefix("Max Latencies:") {
                max_us = first_number(v);
            } else if let Some(v) = rest.strip_prefix("Histogram Overflows:") {
                overflows = first_number(v).unwrap_or(0);
            }
            continue;
        }
        if let Some(status) = line.strip_prefix("T:") {
            // `T: 0 ( 1234) P:80 I:1000 C:   9999 Min:     58 Act:   78 Avg:   92 Max:   1322`
            let field = |name: &str| status.split_once(name).and_then(|(_, r)| first_number(r));
            min_us = min_us.or(field("Min:"));
            avg_us = avg_us.or(field("Avg:"));
            max_us = max_us.or(field("Max:"));
            continue;
        }
        let mut parts = line.split_whitespace();
        if let (Some(a), Some(b), None) = (parts.next(), parts.next(), parts.next())
            && let (Ok(us), Ok(count)) = (a.parse::<u64>(), b.parse::<u64>())
        {
            range_us = range_us.max(us + 1);
            if count > 0 {
                buckets.push((us, count));
            }
        }
    }
    if total.is_none() && buckets.is_empty() {
        return Err(ParseError::NoHistogram);
    }
    buckets.sort_unstable();
    let in_hist: u64 = buckets.iter().map(|(_, c)| c).sum();
    let count = total
        .unwrap_or(in_hist + overflows)
        .max(in_hist + overflows);
    if count == 0 {
        return Err(ParseError::NoSamples);
    }
    let max_us = max_us.or(buckets.last().map(|b| b.0)).unwrap_or(0);
    let min_us = min_us.or(buckets.first().map(|b| b.0)).unwrap_or(0);
    // Overflows lie beyond the range: all late when the range covers an interval; otherwise
    // only the maximum's sample is known to be.
    let late_overflows = if range_us >= interval_us {
        overflows
    } else {
        u64::from(overflows > 0 && max_us >= interval_us)
    };
    let late_by_a_period = buckets
        .iter()
        .filter(|(us, _)| *us >= interval_us)
        .map(|(_, c)| c)
        .sum::<u64>()
        + late_overflows;
    Ok(CyclictestResult {
        figures: figures_of(&buckets, count, min_us, max_us),
        avg_ns: avg_us.map(|a| a * 1000),
        overflows,
        late_by_a_period,
        histogram_us: buckets,
        priority_obtained: None,
        command: String::new(),
    })
}

/// min/p50/p99/p99.9/max [ns] of 1 us buckets holding `count` samples in all (the ones
/// beyond the buckets are overflows, above `max_us`). A percentile is its bucket's floor; one
/// whose rank lies among the overflows reads as the maximum, the best value known.
fn figures_of(buckets: &[(u64, u64)], count: u64, min_us: u64, max_us: u64) -> Figures {
    let quantile_us = |q: f64| -> u64 {
        let rank = ((q * count as f64).ceil() as u64).clamp(1, count.max(1));
        let mut seen = 0;
        for &(us, c) in buckets {
            seen += c;
            if seen >= rank {
                return us;
            }
        }
        max_us
    };
    Figures {
        count,
        min_ns: min_us * 1000,
        p50_ns: quantile_us(0.50) * 1000,
        p99_ns: quantile_us(0.99) * 1000,
        p999_ns: quantile_us(0.999) * 1000,
        max_ns: max_us * 1000,
    }
}

/// The results of several runs (the slices of one bench part) as one: buckets, overflows
/// and late wake-ups added, extremes kept, the mean weighted by count, the percentiles taken
/// from the merged buckets (so they are as exact as one long run's). `None` for no results.
pub fn merge(results: &[CyclictestResult]) -> Option<CyclictestResult> {
    let first = results.first()?;
    let mut buckets: std::collections::BTreeMap<u64, u64> = std::collections::BTreeMap::new();
    for r in results {
        for &(us, c) in &r.histogram_us {
            *buckets.entry(us).or_default() += c;
        }
    }
    let buckets: Vec<(u64, u64)> = buckets.into_iter().collect();
    let count: u64 = results.iter().map(|r| r.figures.count).sum();
    let min_us = results
        .iter()
        .map(|r| r.figures.min_ns / 1000)
        .min()
        .unwrap_or(0);
    let max_us = results
        .iter()
        .map(|r| r.figures.max_ns / 1000)
        .max()
        .unwrap_or(0);
    let avg_ns = results
        .iter()
        .map(|r| r.avg_ns.map(|a| (a as f64, r.figures.count as f64)))
        .collect::<Option<Vec<_>>>()
        .filter(|v| v.iter().map(|x| x.1).sum::<f64>() > 0.0)
        .map(|v| {
            let n: f64 = v.iter().map(|x| x.1).sum();
            (v.iter().map(|(a, c)| a * c).sum::<f64>() / n).round() as u64
        });
    Some(CyclictestResult {
        figures: figures_of(&buckets, count, min_us, max_us),
        avg_ns,
        overflows: results.iter().map(|r| r.overflows).sum(),
        late_by_a_period: results.iter().map(|r| r.late_by_a_period).sum(),
        histogram_us: buckets,
        priority_obtained: results.iter().find_map(|r| r.priority_obtained),
        command: first.command.clone(),
    })
}

/// Runs cyclictest (installing it first where possible) and parses its output. Bounded:
/// killed if it runs 30 s past its duration. When `stop` is set (ctrl-c), cyclictest is
/// stopped and the run ends with [`Interrupted`].
pub fn run(req: &CyclictestRequest, stop: &AtomicBool) -> anyhow::Result<CyclictestResult> {
    let exe = ensure_installed("cyclictest")?;
    let args = req.args();
    let command = format!("{} {}", exe.display(), args.join(" "));
    let mut cmd = Command::new(&exe);
    cmd.args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut guard = ChildGuard::spawn(&mut cmd, "cyclictest", false)
        .with_context(|| format!("cannot start {}", exe.display()))?;
    // The histogram is large (one line per us of range): read both pipes while it runs, or
    // cyclictest blocks on a full pipe at the end.
    let child = guard
        .child_mut()
        .context("cyclictest vanished right after start")?;
    let readers = [
        child.stdout.take().map(drain),
        child.stderr.take().map(drain),
    ];
    let end = Instant::now() + Duration::from_secs(req.duration_s + 30);
    let status = loop {
        if let Some(status) = guard.wait_timeout(Duration::from_millis(50)) {
            break status;
        }
        if stop.load(Ordering::Relaxed) {
            guard.stop(libc::SIGINT, Duration::from_secs(2));
            return Err(Interrupted("stopped by ctrl-c during cyclictest".into()).into());
        }
        if Instant::now() >= end {
            guard.kill();
            bail!("cyclictest did not finish within 30 s of its duration; killed it");
        }
    };
    let [stdout, stderr] = readers.map(|r| r.and_then(|h| h.join().ok()).unwrap_or_default());
    if !status.success() {
        let hint = if stderr.contains("ermission") || stderr.contains("nable to change scheduling")
        {
            "; SCHED_FIFO needs root or an rtprio limit (see deploy/REALTIME.md)"
        } else {
            ""
        };
        bail!("{command} failed with {status}: {}{hint}", stderr.trim());
    }
    let mut result = parse_output(&stdout, req.interval_us)
        .with_context(|| format!("reading the output of {command}"))?;
    // cyclictest warns and runs on when it cannot change its scheduling policy.
    result.priority_obtained =
        (!stderr.contains("nable to change scheduling")).then_some(req.priority);
    result.command = command;
    Ok(result)
}

fn drain(mut pipe: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let mut s = String::new();
        let _ = pipe.read_to_string(&mut s);
        s
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    // Captured from `cyclictest -m -q -t 1 -p 80 -i 1000 -D 2 -h 30` (rt-tests 2.4) on the
    // development VM; the histogram is cut to 30 us so that some samples overflow.
    const SAMPLE: &str = "\
# /dev/cpu_dma_latency set to 0us
# Histogram
000000 000000
000001 000000
000002 000000
000003 000000
000004 000002
000005 000035
000006 000063
000007 000061
000008 000088
000009 000090
000010 000120
000011 000149
000012 000184
000013 000188
000014 000153
000015 000148
000016 000166
000017 000167
000018 000115
000019 000090
000020 000065
000021 000041
000022 000017
000023 000015
000024 000010
000025 000003
000026 000007
000027 000005
000028 000004
000029 000003
# Total: 000001989
# Min Latencies: 00004
# Avg Latencies: 00014
# Max Latencies: 00231
# Histogram Overflows: 00011
# Histogram Overflow at cycle number:
# Thread 0: 00054 00152 00506 00779 00969 01243 01287 01321 01324 01341 01771
";

    #[test]
    fn cyclictest_parse_reads_summary_and_percentiles() {
        let r = parse_output(SAMPLE, 1000).unwrap();
        // `# Total:` counts the histogram only; the 11 overflows come on top.
        assert_eq!(r.figures.count, 2000);
        assert_eq!(r.figures.min_ns, 4_000);
        assert_eq!(r.avg_ns, Some(14_000));
        assert_eq!(r.figures.max_ns, 231_000);
        // Cumulative 980 at 13 us, 1133 at 14 us: rank 1000 is at 14 us.
        assert_eq!(r.figures.p50_ns, 14_000);
        // Rank 1980: cumulative 1977 at 26 us, 1982 at 27 us.
        assert_eq!(r.figures.p99_ns, 27_000);
        // Rank 1998 is among the overflows: the maximum.
        assert_eq!(r.figures.p999_ns, 231_000);
        assert_eq!(r.overflows, 11);
        // The range (30 us) is below one interval and the maximum (231 us) too: none late.
        assert_eq!(r.late_by_a_period, 0);
        assert_eq!(r.histogram_us.first(), Some(&(4, 2)));
        assert_eq!(r.histogram_us.len(), 26);
    }

    #[test]
    fn cyclictest_parse_counts_late_wakeups_and_overflows() {
        let text = "000999 000005\n001000 000002\n001001 000001\n# Total: 000000008\n# Max Latencies: 05000\n# Histogram Overflows: 00003\n";
        let r = parse_output(text, 1000).unwrap();
        assert_eq!(r.figures.count, 11);
        assert_eq!(r.late_by_a_period, 2 + 1 + 3);
    }

    #[test]
    fn cyclictest_parse_falls_back_to_the_status_line() {
        let text = "000010 000003\n000011 000001\n# Total: 000000004\nT: 0 ( 4242) P:80 I:1000 C:      4 Min:     10 Act:   11 Avg:   10 Max:      11\n";
        let r = parse_output(text, 1000).unwrap();
        assert_eq!(
            (r.figures.min_ns, r.figures.max_ns, r.avg_ns),
            (10_000, 11_000, Some(10_000))
        );
        assert_eq!(r.figures.p50_ns, 10_000);
        assert_eq!(r.late_by_a_period, 0);
    }

    #[test]
    fn cyclictest_parse_refuses_output_without_histogram() {
        assert_eq!(
            parse_output("cyclictest: unknown option\n", 1000),
            Err(ParseError::NoHistogram)
        );
        assert_eq!(
            parse_output("# Total: 000000000\n", 1000),
            Err(ParseError::NoSamples)
        );
    }

    #[test]
    fn cyclictest_merge_of_slices_equals_one_long_run() {
        let a = parse_output(
            "000010 000990\n000020 000009\n001500 000001\n# Total: 000001000\n# Min Latencies: 00010\n# Avg Latencies: 00012\n# Max Latencies: 01500\n",
            1000,
        )
        .unwrap();
        let b = parse_output(
            "000012 000998\n000300 000002\n# Total: 000001000\n# Min Latencies: 00012\n# Avg Latencies: 00016\n# Max Latencies: 00300\n",
            1000,
        )
        .unwrap();
        let whole = parse_output(
            "000010 000990\n000012 000998\n000020 000009\n000300 000002\n001500 000001\n# Total: 000002000\n# Min Latencies: 00010\n# Max Latencies: 01500\n",
            1000,
        )
        .unwrap();
        let m = merge(&[a, b]).unwrap();
        assert_eq!(m.figures, whole.figures);
        assert_eq!(m.histogram_us, whole.histogram_us);
        assert_eq!(m.late_by_a_period, 1);
        assert_eq!(m.avg_ns, Some(14_000));
        // Rank 1998 of 2000: 1997 samples lie at or below 20 us, so it is in the 300 us bucket.
        assert_eq!(m.figures.p999_ns, 300_000);
        assert!(merge(&[]).is_none());
    }

    #[test]
    fn cyclictest_args_match_the_loop() {
        let req = CyclictestRequest {
            interval_us: 1000,
            priority: 80,
            duration_s: 10,
            histogram_max_us: 100_000,
            cpu: None,
        };
        assert_eq!(
            req.args().join(" "),
            "-m -q -t 1 -p 80 -i 1000 -D 10 -h 100000"
        );
        let pinned = CyclictestRequest {
            cpu: Some(1),
            ..req
        };
        assert!(pinned.args().join(" ").starts_with("-a 1 -m"));
    }
}
