//! The real loop for one slice of `tdyn bench`: controller and plant-sim as two real-time
//! processes on the paper scenario, started and stopped by [`tdyn_launch::Pair`] (the same
//! launcher as `tdyn run`), their figures read from the controller's record and the plant's
//! summary.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, bail};
use tdyn_controller::RunRecord;
use tdyn_launch::{Binaries, ChildOutput, ControllerExit, Interrupted, Pair, PairSpec};
use tdyn_plant_sim::bridge::PlantSummary;
use tdyn_plant_sim::config::Clock;
use tdyn_protocol::{BusConfig, ControllerStatus, Figures};
use tdyn_rt::LockReport;

use crate::modes::LoopMode;
use crate::procfs::{self, ThreadDelta, ThreadInfo, ThreadSample};

/// What the real loop measured in one slice (from the controller's record and the plant's
/// summary, written at their exits, and from `/proc` while it ran).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoopFigures {
    /// Controller wake-up latency: actual minus scheduled release.
    pub wake_latency: Figures,
    /// Controller compute time: release to torque published.
    pub compute: Figures,
    /// Controller slack: deadline minus end of work.
    pub slack: Figures,
    /// Age of the newest joint state at use.
    pub sample_age: Figures,
    /// Plant stamp of state k to the plant holding the torque that answers k.
    pub end_to_end: Figures,
    /// Controller cycles run.
    pub cycles: u64,
    /// Cycles whose work ended after their deadline.
    pub deadline_misses: u64,
    /// Longest run of consecutive deadline misses.
    pub max_consecutive_misses: u64,
    /// SCHED_FIFO priority the controller loop obtained (`None`: normal scheduler).
    pub priority_obtained: Option<i32>,
    /// Releases and states after the start-up, from the record's rows.
    pub states: StateCounts,
    /// What the phase lock did (`tick = "locked"`).
    pub lock: Option<LockReport>,
    /// The controller's loop thread over the measured stretch (`/proc`).
    pub controller_thread: Option<ThreadDelta>,
    /// The plant's loop thread over the same stretch.
    pub plant_thread: Option<ThreadDelta>,
    /// The controller's threads, seen once the loop ran.
    pub controller_threads: Vec<ThreadInfo>,
    /// The plant's threads.
    pub plant_threads: Vec<ThreadInfo>,
}

/// Releases and the states they used, counted from the record's rows after the start-up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StateCounts {
    /// Releases counted.
    pub releases: u64,
    /// Releases that used the same state as the release before (no new state came).
    pub repeated: u64,
    /// States no release used (a newer one came first).
    pub unanswered: u64,
    /// Rows the record lost (its writer fell behind): the counts miss those.
    pub rows_dropped: u64,
}

impl StateCounts {
    /// Counts over `seqs` (the state seq of each release, in order) from index `from` on.
    pub fn of(seqs: &[u64], from: usize, rows_dropped: u64) -> StateCounts {
        let mut c = StateCounts {
            rows_dropped,
            ..StateCounts::default()
        };
        for w in seqs.get(from..).unwrap_or(&[]).windows(2) {
            c.releases += 1;
            match w[1].checked_sub(w[0]) {
                Some(0) => c.repeated += 1,
                Some(d) => c.unanswered += d - 1,
                // A new plant or a seq fault: counted by the controller, not here.
                None => {}
            }
        }
        c
    }

    /// Two slices' counts as one.
    pub fn add(&mut self, o: &StateCounts) {
        self.releases += o.releases;
        self.repeated += o.repeated;
        self.unanswered += o.unanswered;
        self.rows_dropped += o.rows_dropped;
    }
}

/// Controller cycles left out of the counts and the `/proc` stretch: the start-up (the lock
/// acquires in about 40 releases).
pub const WARM_UP_CYCLES: u64 = 200;

/// One slice of the loop to run.
#[derive(Debug, Clone)]
pub struct LoopRequest {
    /// How long the task lasts [s].
    pub duration_s: u64,
    /// What releases the controller's cycles and how it waits.
    pub mode: LoopMode,
    /// SCHED_FIFO priority for the controller loop (the plant one above).
    pub priority: i32,
    /// Scratch folder for the scenario, the record and the plant summary (exists).
    pub work_dir: PathBuf,
    /// Where both processes' output goes.
    pub log: PathBuf,
    /// iceoryx2 service prefix, unique to this slice.
    pub prefix: String,
    /// iceoryx2 root for both processes.
    pub iox_root: String,
}

/// The CPUs of the two loops: the controller on the last of the CPUs this process may use,
/// the plant on the one before (where an isolcpus= layout puts the real-time ones), `None`
/// with a single CPU. cyclictest runs on the controller's.
pub fn loop_cpus() -> (Option<usize>, Option<usize>) {
    match crate::transport::allowed_cpus().as_slice() {
        [.., a, b] => (Some(*b), Some(*a)),
        _ => (None, None),
    }
}

/// The paper scenario for a slice of `duration_s`: its task while it fits (after 6 s every
/// setpoint holds still, in free space; a shorter slice keeps the set-points and segments
/// that end within it, so a 2 s slice presses 100 N on the surface and holds), the
/// controller's tick and wait of `mode`, SCHED_FIFO `priority` for the controller and one
/// above for the plant (the default order), locked memory and a prefaulted stack for both
/// loops, and each loop on its own CPU where there are two.
pub fn scenario_text(duration_s: u64, priority: i32, mode: LoopMode) -> String {
    let mut doc: toml::Table = tdyn_controller::config::PAPER_SCENARIO
        .parse()
        .expect("the built-in scenario is valid TOML");
    let duration = duration_s.max(1) as f64;
    let table = |doc: &mut toml::Table, key: &str| -> toml::Table {
        doc.get(key)
            .and_then(|v| v.as_table())
            .cloned()
            .unwrap_or_default()
    };
    let mut scenario = table(&mut doc, "scenario");
    scenario.insert("duration_s".into(), duration.into());
    doc.insert("scenario".into(), scenario.into());
    let mut task = table(&mut doc, "task");
    for key in ["position", "force"] {
        if let Some(toml::Value::Array(segments)) = task.get_mut(key) {
            segments.retain(|s| {
                s.get("end_s")
                    .and_then(toml::Value::as_float)
                    .is_some_and(|e| e <= duration)
            });
        }
    }
    doc.insert("task".into(), task.into());
    let (ctrl_cpu, plant_cpu) = loop_cpus();
    let rt = |priority: i32, cpu: Option<usize>| {
        let mut t = toml::Table::new();
        t.insert("priority".into(), i64::from(priority).into());
        t.insert("lock_memory".into(), true.into());
        t.insert("prefault_stack_kib".into(), 256i64.into());
        if let Some(c) = cpu {
            t.insert("cpu".into(), (c as i64).into());
        }
        toml::Value::Table(t)
    };
    let mut controller = table(&mut doc, "controller");
    controller.insert("tick".into(), mode.tick.name().into());
    controller.insert("wait".into(), mode.wait.name().into());
    controller.insert("rt".into(), rt(priority, ctrl_cpu));
    doc.insert("controller".into(), controller.into());
    let mut plant = table(&mut doc, "plant");
    plant.insert("rt".into(), rt((priority + 1).min(99), plant_cpu));
    doc.insert("plant".into(), plant.into());
    format!(
        "# The paper scenario as tdyn bench runs one slice of mode {}\n{}",
        mode.name(),
        toml::to_string(&doc).expect("a TOML table serializes")
    )
}

/// Follows the two processes through `/proc` while they run: their threads once the loop ran
/// [`WARM_UP_CYCLES`] cycles, and the loop threads' counters from then to the last status.
struct Watch {
    pids: (u32, u32),
    first: Option<(u64, u64, ThreadSample, ThreadSample)>,
    last: Option<(u64, u64, ThreadSample, ThreadSample)>,
    threads: (Vec<ThreadInfo>, Vec<ThreadInfo>),
}

impl Watch {
    fn on_status(&mut self, s: &ControllerStatus) {
        if s.cycles < WARM_UP_CYCLES {
            return;
        }
        let (c, p) = self.pids;
        // The loops run on the processes' main threads.
        let (Some(cs), Some(ps)) = (procfs::sample(c, c), procfs::sample(p, p)) else {
            return;
        };
        let now = tdyn_rt::monotonic_ns();
        if self.first.is_none() {
            self.threads = (procfs::threads(c), procfs::threads(p));
            self.first = Some((now, s.cycles, cs, ps));
        } else {
            self.last = Some((now, s.cycles, cs, ps));
        }
    }

    fn deltas(&self) -> (Option<ThreadDelta>, Option<ThreadDelta>) {
        match (&self.first, &self.last) {
            (Some((t0, n0, c0, p0)), Some((t1, n1, c1, p1))) => {
                let wall = (t1 - t0) as f64 * 1e-9;
                let n = n1 - n0;
                (
                    Some(ThreadDelta::between(c0, c1, wall, n)),
                    Some(ThreadDelta::between(p0, p1, wall, n)),
                )
            }
            _ => (None, None),
        }
    }
}

/// The last lines of a log file, for an error message.
fn log_tail(path: &std::path::Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join(" / ")
}

/// Runs one slice: starts the pair, waits for the task to end, returns the figures. Ends
/// with [`Interrupted`] when `stop` is set (both processes are stopped first).
pub fn run_slice(
    req: &LoopRequest,
    binaries: &Binaries,
    stop: &AtomicBool,
) -> anyhow::Result<LoopFigures> {
    let scenario = req.work_dir.join(format!("scenario-{}.toml", req.prefix));
    std::fs::write(
        &scenario,
        scenario_text(req.duration_s, req.priority, req.mode),
    )
    .with_context(|| format!("cannot write {}", scenario.display()))?;
    let record = req.work_dir.join(format!("record-{}.bin", req.prefix));
    let plant_path = req.work_dir.join(format!("plant-{}.bin", req.prefix));
    let spec = PairSpec {
        binaries: binaries.clone(),
        scenario,
        bus: BusConfig::with_root(&req.prefix, &req.iox_root)
            .context("bench iceoryx2 prefix/root")?,
        plant_clock: Clock::Realtime,
        tick: req.mode.tick,
        record: Some(record.clone()),
        plant_summary: Some(plant_path.clone()),
        output: ChildOutput::File(req.log.clone()),
        stop_grace: Duration::from_secs(5),
        no_rt: false,
        log_filter: None,
    };
    let pair = Pair::start(&spec)?;
    let mut watch = Watch {
        pids: pair.pids(),
        first: None,
        last: None,
        threads: (Vec::new(), Vec::new()),
    };
    let exit = pair.supervise(stop, &mut |s| watch.on_status(s));
    if exit.stop_requested {
        return Err(Interrupted("stopped by ctrl-c during the real loop".into()).into());
    }
    if exit.controller != ControllerExit::Done || exit.plant_failed_first {
        bail!(
            "{}; log {}: {}",
            exit.describe(),
            req.log.display(),
            log_tail(&req.log, 3)
        );
    }
    let rec = RunRecord::read(&record).map_err(|e| anyhow::anyhow!("{e}"))?;
    if rec.summary.cycles == 0 {
        bail!(
            "the controller ran no cycle; log {}: {}",
            req.log.display(),
            log_tail(&req.log, 3)
        );
    }
    let plant: Option<PlantSummary> = std::fs::read(&plant_path).ok().and_then(|b| {
        bincode::serde::decode_from_slice(&b, bincode::config::standard())
            .ok()
            .map(|(s, _)| s)
    });
    let c = &rec.summary;
    let seqs: Vec<u64> = rec.rows.iter().map(|r| r.state_seq).collect();
    let (controller_thread, plant_thread) = watch.deltas();
    Ok(LoopFigures {
        wake_latency: c.wake_latency,
        compute: c.compute,
        slack: c.slack,
        sample_age: c.sample_age,
        end_to_end: plant.map(|p| p.end_to_end).unwrap_or_default(),
        cycles: c.cycles,
        deadline_misses: c.deadline_misses,
        max_consecutive_misses: c.max_consecutive_misses,
        priority_obtained: c.rt_priority,
        states: StateCounts::of(&seqs, WARM_UP_CYCLES as usize, rec.rows_dropped),
        lock: c.lock.clone(),
        controller_thread,
        plant_thread,
        controller_threads: watch.threads.0,
        plant_threads: watch.threads.1,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tdyn_controller::Tick;
    use tdyn_rt::WaitMode;

    #[test]
    fn bench_scenario_is_valid_for_both_processes_in_every_mode() {
        for mode in LoopMode::DEFAULT {
            let text = scenario_text(12, 80, mode);
            let c = tdyn_controller::Validated::from_text("bench", &text).unwrap();
            assert_eq!(c.task_cycles(), 12_000);
            assert_eq!(c.raw.rt.priority, Some(80));
            assert_eq!((c.raw.tick, c.raw.wait), (mode.tick, mode.wait));
            let p = tdyn_plant_sim::config::ValidatedPlant::from_text("bench", &text).unwrap();
            assert_eq!(p.raw.rt.lock_memory, Some(true));
            assert_eq!(
                p.raw.rt.priority,
                Some(81),
                "the plant runs above the controller"
            );
        }
        // A slice shorter than the paper task keeps only the segments that end within it.
        let short = scenario_text(2, 80, LoopMode::new(Tick::Locked, WaitMode::Hybrid));
        let c = tdyn_controller::Validated::from_text("bench", &short).unwrap();
        assert_eq!(c.task_cycles(), 2_000);
        assert!(!short.contains("to_m = 2.95"), "{short}");
    }

    #[test]
    fn state_counts_see_repeats_and_unanswered_states_after_the_start_up() {
        // Start-up rows are left out; then 10, 11, 11 (a repeat), 13 (12 unanswered), 14.
        let seqs = [0, 0, 5, 10, 11, 11, 13, 14];
        let c = StateCounts::of(&seqs, 3, 2);
        assert_eq!(
            c,
            StateCounts {
                releases: 4,
                repeated: 1,
                unanswered: 1,
                rows_dropped: 2
            }
        );
    }
}
