//! The optional recorder part of `tdyn bench` (`--recorder`): does a running `tdyn record`
//! move the controller's wake-up latency? The real loop runs in slices, each once without and
//! once with a `tdyn record` process subscribed to every topic (the order alternating from
//! slice to slice, so that a drift of the host does not favour one side), and the report puts
//! both wake-up distributions side by side with what the recorder wrote (messages and gaps
//! per topic) and the CPU it used. The default bench never runs it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde::Serialize;
use tdyn_launch::{Binaries, ChildGuard};
use tdyn_protocol::Figures;
use tdyn_recorder::RecordingSummary;

use crate::dist::pooled_figures;
use crate::real_loop::{LoopFigures, LoopRequest, run_slice};
use crate::report::FiguresNs;

/// One slice of the part: the loop without and with the recorder.
#[derive(Debug, Clone, Serialize)]
pub struct RecorderSlice {
    /// Slice number, from 1.
    pub slice: usize,
    /// Seconds of each run.
    pub seconds: u64,
    /// Which ran first.
    pub recorder_first: bool,
    /// Wake-up latency without the recorder.
    pub wake_without: FiguresNs,
    /// Wake-up latency with the recorder.
    pub wake_with: FiguresNs,
    /// Deadline misses without / with.
    pub misses: [u64; 2],
    /// What the recorder wrote in the run with it.
    pub recording: RecordingSummary,
}

/// The whole part.
#[derive(Debug, Clone, Serialize)]
pub struct RecorderReport {
    /// The slices.
    pub slices: Vec<RecorderSlice>,
    /// Wake-up latency without the recorder, pooled over the slices.
    pub wake_without: FiguresNs,
    /// With the recorder, pooled.
    pub wake_with: FiguresNs,
    /// Messages written per topic, summed over the slices.
    pub messages: std::collections::BTreeMap<String, u64>,
    /// Samples the recorder lost, summed (0 expected).
    pub gaps: u64,
    /// Seqs the publishers skipped (a late plant catching up), summed.
    pub skipped: u64,
    /// The recorder process's CPU time over its wall time [%], over all slices.
    pub recorder_cpu_percent: f64,
    /// Errors of slices that failed.
    pub errors: Vec<String>,
}

/// What the part needs from the bench run.
#[derive(Debug)]
pub struct RecorderRequest<'a> {
    /// Slice lengths [s].
    pub plan: &'a [u64],
    /// The loop's settings (tick, priority, scratch folder, root); `prefix` and `log` are
    /// replaced per run.
    pub base: LoopRequest,
    /// The `tdyn` executable that runs `tdyn record`.
    pub tdyn: PathBuf,
    /// Folder for the recordings' logs.
    pub log_dir: PathBuf,
}

/// A `tdyn record` child on `prefix`, subscribed when this returns.
fn start_recorder(
    req: &RecorderRequest,
    prefix: &str,
    out: &Path,
    summary: &Path,
    log: &Path,
) -> anyhow::Result<ChildGuard> {
    let file = std::fs::File::create(log).with_context(|| format!("{}", log.display()))?;
    let mut cmd = Command::new(&req.tdyn);
    cmd.args(["record", "--quiet", "--prefix", prefix, "--out"])
        .arg(out)
        .arg("--summary")
        .arg(summary)
        .env("TDYN_IOX_ROOT", &req.base.iox_root)
        .stdin(Stdio::null())
        .stdout(Stdio::from(file.try_clone()?))
        .stderr(Stdio::from(file));
    let child = ChildGuard::spawn(&mut cmd, "tdyn record", false)?;
    let t0 = Instant::now();
    while !std::fs::read_to_string(log)
        .unwrap_or_default()
        .contains("recording prefix")
    {
        if t0.elapsed() > Duration::from_secs(30) {
            bail!(
                "tdyn record did not start: {}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(child)
}

/// Runs one slice's two loop runs.
fn run_pair(
    req: &RecorderRequest,
    binaries: &Binaries,
    i: usize,
    seconds: u64,
    stop: &AtomicBool,
) -> anyhow::Result<RecorderSlice> {
    let recorder_first = i % 2 == 1;
    let mut without: Option<LoopFigures> = None;
    let mut with: Option<(LoopFigures, RecordingSummary)> = None;
    for recorded in [recorder_first, !recorder_first] {
        let tag = if recorded { "with" } else { "without" };
        let prefix = format!("{}-rec{i}-{tag}", req.base.prefix);
        let loop_req = LoopRequest {
            duration_s: seconds,
            prefix: prefix.clone(),
            log: req.log_dir.join(format!("slice-{}-{tag}.log", i + 1)),
            ..req.base.clone()
        };
        if recorded {
            let out = req.base.work_dir.join(format!("{prefix}.mcap"));
            let summary = req.base.work_dir.join(format!("{prefix}.json"));
            let log = req.log_dir.join(format!("slice-{}-recorder.log", i + 1));
            let mut rec = start_recorder(req, &prefix, &out, &summary, &log)?;
            let figures = run_slice(&loop_req, binaries, stop);
            rec.signal(libc::SIGINT);
            let end = rec.wait_timeout(Duration::from_secs(30));
            let figures = figures?;
            if !end.is_some_and(|s| s.success()) {
                bail!(
                    "tdyn record did not end cleanly ({end:?}): {}",
                    std::fs::read_to_string(&log).unwrap_or_default()
                );
            }
            let s: RecordingSummary =
                serde_json::from_slice(&std::fs::read(&summary).context("recorder summary")?)?;
            let _ = std::fs::remove_file(&out);
            with = Some((figures, s));
        } else {
            without = Some(run_slice(&loop_req, binaries, stop)?);
        }
        if stop.load(Ordering::Relaxed) {
            bail!("stopped by ctrl-c");
        }
    }
    let (w, (r, recording)) = (without.unwrap(), with.unwrap());
    Ok(RecorderSlice {
        slice: i + 1,
        seconds,
        recorder_first,
        wake_without: w.wake_latency.into(),
        wake_with: r.wake_latency.into(),
        misses: [w.deadline_misses, r.deadline_misses],
        recording,
    })
}

/// Runs the part: every slice of `req.plan`, without and with the recorder.
pub fn run(req: &RecorderRequest, binaries: &Binaries, stop: &AtomicBool) -> RecorderReport {
    let _ = std::fs::create_dir_all(&req.log_dir);
    let mut slices = Vec::new();
    let mut errors = Vec::new();
    for (i, &seconds) in req.plan.iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        eprintln!(
            "tdyn bench: recorder part, slice {}/{}: the loop without and with tdyn record, {seconds} s each",
            i + 1,
            req.plan.len()
        );
        match run_pair(req, binaries, i, seconds, stop) {
            Ok(s) => slices.push(s),
            Err(e) => errors.push(format!("slice {}: {e:#}", i + 1)),
        }
    }
    let pool = |pick: fn(&RecorderSlice) -> FiguresNs| -> FiguresNs {
        let v: Vec<Figures> = slices.iter().map(|s| pick(s).into()).collect();
        pooled_figures(&v).into()
    };
    let mut messages = std::collections::BTreeMap::new();
    for s in &slices {
        for (t, c) in &s.recording.topics {
            *messages.entry(t.clone()).or_insert(0) += c.written;
        }
    }
    let wall: f64 = slices.iter().map(|s| s.recording.wall_s).sum();
    let cpu: f64 = slices.iter().map(|s| s.recording.process_cpu_s).sum();
    RecorderReport {
        wake_without: pool(|s| s.wake_without),
        wake_with: pool(|s| s.wake_with),
        messages,
        gaps: slices.iter().map(|s| s.recording.gaps).sum(),
        skipped: slices.iter().map(|s| s.recording.skipped).sum(),
        recorder_cpu_percent: if wall > 0.0 { 100.0 * cpu / wall } else { 0.0 },
        slices,
        errors,
    }
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

fn row(label: &str, f: &FiguresNs) -> String {
    format!(
        "  {label:<28} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>9.1}   (n = {})\n",
        us(f.min_ns),
        us(f.p50_ns),
        us(f.p99_ns),
        us(f.p999_ns),
        us(f.max_ns),
        f.count
    )
}

impl RecorderReport {
    /// The part as text for the terminal.
    pub fn render(&self) -> String {
        let mut out = String::from(
            "Recorder part: the loop's wake-up latency without and with `tdyn record` running\n",
        );
        out.push_str(&format!(
            "  {:<28} {:>8} {:>8} {:>8} {:>8} {:>9}  [us]\n",
            "", "min", "p50", "p99", "p99.9", "max"
        ));
        out.push_str(&row("wake-up without recorder", &self.wake_without));
        out.push_str(&row("wake-up with recorder", &self.wake_with));
        out.push_str("  per slice (p99.9 without / with [us], misses without / with):\n");
        for s in &self.slices {
            out.push_str(&format!(
                "    {:>2}. {:>3} s{}  {:>8.1} / {:<8.1}  {} / {}\n",
                s.slice,
                s.seconds,
                if s.recorder_first {
                    " (recorder first)"
                } else {
                    "                 "
                },
                us(s.wake_without.p999_ns),
                us(s.wake_with.p999_ns),
                s.misses[0],
                s.misses[1]
            ));
        }
        let msgs: Vec<String> = self
            .messages
            .iter()
            .map(|(t, n)| format!("{t} {n}"))
            .collect();
        out.push_str(&format!(
            "  recorded: {}\n  lost by the recorder: {}; seqs the plant skipped (late wake-ups, caught up): {}; recorder process CPU {:.1} % of one CPU\n",
            msgs.join(", "),
            self.gaps,
            self.skipped,
            self.recorder_cpu_percent
        ));
        for e in &self.errors {
            out.push_str(&format!("  failed: {e}\n"));
        }
        out
    }
}
