//! The real loop for `tdyn bench`: controller and plant-sim as two real-time processes on
//! the paper scenario, through the same path as `tdyn run`.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Result;

use crate::bench::{LoopFigures, LoopRequest};
use crate::run::{self, RunArgs};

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

/// Runs one part of the bench and returns the loop's figures.
pub fn run_real_loop(req: &LoopRequest, stop: Arc<AtomicBool>) -> Result<LoopFigures> {
    let path = req.out_dir.join("scenario.toml");
    std::fs::write(&path, scenario_text(req.duration_s, req.priority))?;
    let args = RunArgs {
        scenario: Some(path),
        out: Some(req.out_dir.clone()),
        plant_clock: Some(tdyn_plant_sim::config::Clock::Realtime),
        tick: Some(req.tick),
        prefix: Some(req.prefix.clone()),
        quiet: true,
        iox_root: Some(req.iox_root.clone()),
    };
    let outcome = run::run(&args, stop)?;
    let c = &outcome.summary.controller;
    Ok(LoopFigures {
        wake_latency: c.wake_latency,
        compute: c.compute,
        slack: c.slack,
        sample_age: c.sample_age,
        end_to_end: outcome
            .summary
            .plant
            .as_ref()
            .map(|p| p.end_to_end)
            .unwrap_or_default(),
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
        assert!(p.raw.rt.lock_memory);
    }
}
