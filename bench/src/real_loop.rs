//! The real loop for one slice of `tdyn bench`: controller and plant-sim as two real-time
//! processes on the paper scenario, started and stopped by [`tdyn_launch::Pair`] (the same
//! launcher as `tdyn run`), their figures read from the controller's record and the plant's
//! summary.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::{Context, bail};
use tdyn_controller::{RunRecord, Tick};
use tdyn_launch::{Binaries, ChildOutput, ControllerExit, Interrupted, Pair, PairSpec};
use tdyn_plant_sim::bridge::PlantSummary;
use tdyn_plant_sim::config::Clock;
use tdyn_protocol::{BusConfig, Figures};

/// What the real loop measured in one slice (from the controller's record and the plant's
/// summary, written at their exits).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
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
}

/// One slice of the loop to run.
#[derive(Debug, Clone)]
pub struct LoopRequest {
    /// How long the task lasts [s].
    pub duration_s: u64,
    /// What releases the controller's cycles.
    pub tick: Tick,
    /// SCHED_FIFO priority for the controller and plant loops.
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

/// The paper scenario stretched to `duration_s` (after 6 s every setpoint holds still, in
/// free space), with SCHED_FIFO `priority`, locked memory and a prefaulted stack for both
/// loops, and each loop on its own CPU where there are two.
pub fn scenario_text(duration_s: u64, priority: i32) -> String {
    let base = tdyn_controller::config::PAPER_SCENARIO.replacen(
        "duration_s = 6.0",
        &format!("duration_s = {}.0", duration_s.max(1)),
        1,
    );
    let two_cpus = std::thread::available_parallelism().map_or(1, |n| n.get()) >= 2;
    let pin = |cpu: usize| {
        if two_cpus {
            format!("cpu = {cpu}\n")
        } else {
            String::new()
        }
    };
    format!(
        "{base}\n[controller.rt]   # added by tdyn bench\npriority = {priority}\nlock_memory = true\nprefault_stack_kib = 256\n{}\n[plant.rt]        # added by tdyn bench\npriority = {priority}\nlock_memory = true\nprefault_stack_kib = 256\n{}",
        pin(1),
        pin(0)
    )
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
    std::fs::write(&scenario, scenario_text(req.duration_s, req.priority))
        .with_context(|| format!("cannot write {}", scenario.display()))?;
    let record = req.work_dir.join(format!("record-{}.bin", req.prefix));
    let plant_path = req.work_dir.join(format!("plant-{}.bin", req.prefix));
    let spec = PairSpec {
        binaries: binaries.clone(),
        scenario,
        bus: BusConfig::with_root(&req.prefix, &req.iox_root)
            .context("bench iceoryx2 prefix/root")?,
        plant_clock: Clock::Realtime,
        tick: req.tick,
        record: Some(record.clone()),
        plant_summary: Some(plant_path.clone()),
        output: ChildOutput::File(req.log.clone()),
        stop_grace: Duration::from_secs(5),
        no_rt: false,
    };
    let pair = Pair::start(&spec)?;
    let exit = pair.supervise(stop, &mut |_| {});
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
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_scenario_is_valid_for_both_processes() {
        let text = scenario_text(12, 80);
        let c = tdyn_controller::Validated::from_text("bench", &text).unwrap();
        assert_eq!(c.task_cycles(), 12_000);
        assert_eq!(c.raw.rt.priority, Some(80));
        let p = tdyn_plant_sim::config::ValidatedPlant::from_text("bench", &text).unwrap();
        assert_eq!(p.raw.rt.lock_memory, Some(true));
    }
}
