//! `tdyn status`: attach to a running robot's bus and print the latest controller and plant
//! status (mode, counters, timing percentiles), once or continuously.
//!
//! `--watch` on a terminal is a live view redrawn in place ([`tui`], [`view`]): every robot
//! running on the machine (or the one of `--prefix`), with sparklines of the normal force
//! against its set-point and of the wake-up latency. Piped, it prints a plain block every
//! 0.5 s as before.

mod tui;
mod view;

use std::io::IsTerminal;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use serde_json::json;
use tdyn_controller::core::safety::SafeReason;
use tdyn_launch::{BadInput, Interrupted};
use tdyn_protocol::names::NameError;
use tdyn_protocol::{
    Bus, BusConfig, ControllerMode, ControllerStatus, Figures, PlantStatus, plant_flags,
};

/// Arguments of `tdyn status`.
#[derive(Debug, Args, Clone)]
pub struct StatusArgs {
    /// Service prefix of the robot (default: $TDYN_PREFIX or "tdyn").
    #[arg(long)]
    pub prefix: Option<String>,
    /// Print one JSON object per report.
    #[arg(long)]
    pub json: bool,
    /// Follow until ctrl-c: on a terminal, a view redrawn in place (every robot running here,
    /// unless --prefix or $TDYN_PREFIX names one; q quits); piped, a report every 0.5 s.
    #[arg(long)]
    pub watch: bool,
    /// How long to wait for the first status [s] (0 to 600).
    #[arg(long, default_value_t = 2.0, value_parser = parse_wait_s, allow_negative_numbers = true)]
    pub wait_s: f64,
}

/// Longest `--wait-s` [s]: a status comes at 10 Hz, so anything longer is a typo.
const MAX_WAIT_S: f64 = 600.0;

/// `--wait-s`: a finite number of seconds in 0..=600.
fn parse_wait_s(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if !v.is_finite() || !(0.0..=MAX_WAIT_S).contains(&v) {
        return Err(format!(
            "{text} s is out of range: give a finite number of seconds from 0 to {MAX_WAIT_S}"
        ));
    }
    Ok(v)
}

/// Granularity of the waits, so that ctrl-c ends them at once.
const POLL: Duration = Duration::from_millis(20);

fn figures_json(f: &Figures) -> serde_json::Value {
    if f.count == 0 {
        return serde_json::Value::Null;
    }
    json!({"count": f.count, "min_us": f.min_ns as f64 / 1e3, "p50_us": f.p50_ns as f64 / 1e3,
           "p99_us": f.p99_ns as f64 / 1e3, "p999_us": f.p999_ns as f64 / 1e3, "max_us": f.max_ns as f64 / 1e3})
}

fn figures_line(name: &str, f: &Figures) -> String {
    if f.count == 0 {
        return format!("    {name:<18} -\n");
    }
    format!(
        "    {name:<18} p50 {:>8.1}  p99 {:>8.1}  p99.9 {:>8.1}  max {:>9.1} us  (n = {})\n",
        f.p50_ns as f64 / 1e3,
        f.p99_ns as f64 / 1e3,
        f.p999_ns as f64 / 1e3,
        f.max_ns as f64 / 1e3,
        f.count
    )
}

/// The report as JSON.
pub fn to_json(
    prefix: &str,
    c: Option<&ControllerStatus>,
    p: Option<&PlantStatus>,
) -> serde_json::Value {
    json!({
        "prefix": prefix,
        "controller": c.map(|c| json!({
            "mode": ControllerMode::from_wire(c.mode).name(),
            "cycles": c.cycles,
            "deadline_misses": c.deadline_misses,
            "max_consecutive_misses": c.max_consecutive_misses,
            "stale_cycles": c.stale_cycles,
            "safe_entries": c.safe_entries,
            "safe_cycles": c.safe_cycles,
            "last_safe_reason": SafeReason::from_code(c.safe_reason).map(SafeReason::describe),
            "torque_interventions": c.torque_interventions,
            "flags": c.flags,
            "wake_latency": figures_json(&c.wake_latency),
            "compute": figures_json(&c.compute),
            "slack": figures_json(&c.slack),
            "sample_age": figures_json(&c.sample_age),
        })),
        "plant": p.map(|p| json!({
            "cycles": p.cycles,
            "holding_torque": p.flags & plant_flags::HOLDING_TORQUE != 0,
            "safe_torque": p.flags & plant_flags::SAFE_TORQUE != 0,
            "simulated": p.flags & plant_flags::SIMULATED != 0,
            "lockstep": p.flags & plant_flags::LOCKSTEP != 0,
            "missed_torques": p.missed_torques,
            "max_consecutive_missed": p.max_consecutive_missed,
            "safe_cycles": p.safe_cycles,
            "rejected_torques": p.rejected_torques,
            "end_to_end": figures_json(&p.end_to_end),
            "wake_latency": figures_json(&p.wake_latency),
        })),
    })
}

/// The report as text.
pub fn to_text(prefix: &str, c: Option<&ControllerStatus>, p: Option<&PlantStatus>) -> String {
    let mut out = format!("robot {prefix}\n");
    match c {
        None => out.push_str("  controller: no status (not running on this prefix?)\n"),
        Some(c) => {
            out.push_str(&format!(
                "  controller: {} after {} cycles; misses {} (longest run {}), stale cycles {}, safe entries {}{}\n",
                ControllerMode::from_wire(c.mode).name(),
                c.cycles,
                c.deadline_misses,
                c.max_consecutive_misses,
                c.stale_cycles,
                c.safe_entries,
                SafeReason::from_code(c.safe_reason).map_or(String::new(), |r| format!(" (last: {})", r.describe()))
            ));
            out.push_str(&figures_line("wake-up latency", &c.wake_latency));
            out.push_str(&figures_line("compute", &c.compute));
            out.push_str(&figures_line("slack", &c.slack));
            out.push_str(&figures_line("sample age", &c.sample_age));
        }
    }
    match p {
        None => out.push_str("  plant: no status (not running on this prefix?)\n"),
        Some(p) => {
            let state = if p.flags & plant_flags::SAFE_TORQUE != 0 {
                "SAFE TORQUE"
            } else if p.flags & plant_flags::HOLDING_TORQUE != 0 {
                "holding the last torque"
            } else {
                "applying torques"
            };
            out.push_str(&format!(
                "  plant: {state} after {} cycles; missed torques {} (longest run {}), safe cycles {}, rejected {}\n",
                p.cycles, p.missed_torques, p.max_consecutive_missed, p.safe_cycles, p.rejected_torques
            ));
            out.push_str(&figures_line("end to end", &p.end_to_end));
            out.push_str(&figures_line("plant wake-up", &p.wake_latency));
        }
    }
    out
}

/// Runs `tdyn status`. ctrl-c ends `--watch` (exit 0), or the wait for a first status
/// ([`Interrupted`]).
pub fn run(args: &StatusArgs, stop: &AtomicBool) -> Result<()> {
    let cfg = BusConfig::from_flag_or_env(args.prefix.as_deref()).map_err(|e| match e {
        NameError::BadPrefix(_) | NameError::PrefixTooLong { .. } if args.prefix.is_some() => {
            BadInput(format!("--prefix: {e}"))
        }
        NameError::BadPrefix(_) | NameError::PrefixTooLong { .. } => {
            BadInput(format!("TDYN_PREFIX: {e}"))
        }
        NameError::BadRoot(_) => BadInput(format!("TDYN_IOX_ROOT: {e}")),
    })?;
    if args.watch && !args.json && std::io::stdout().is_terminal() {
        let named =
            args.prefix.is_some() || std::env::var_os(tdyn_protocol::names::PREFIX_ENV).is_some();
        return tui::run(&cfg.root, named.then_some(&cfg), stop);
    }
    let bus = Bus::open("tdyn-status", &cfg)?;
    let c_sub = bus.subscriber::<ControllerStatus>()?;
    let p_sub = bus.subscriber::<PlantStatus>()?;
    let mut c_last = None;
    let mut p_last = None;
    let wait = Duration::from_secs_f64(args.wait_s);
    let t0 = Instant::now();
    loop {
        if let Some(c) = c_sub.take_latest()? {
            c_last = Some(c);
        }
        if let Some(p) = p_sub.take_latest()? {
            p_last = Some(p);
        }
        if (c_last.is_some() && p_last.is_some()) || t0.elapsed() >= wait {
            break;
        }
        if stop.load(Ordering::Relaxed) {
            if c_last.is_none() && p_last.is_none() {
                return Err(Interrupted(format!(
                    "stopped by ctrl-c before any status arrived on prefix {:?}",
                    cfg.prefix
                ))
                .into());
            }
            break;
        }
        std::thread::sleep(POLL);
    }
    if c_last.is_none() && p_last.is_none() && !args.watch {
        bail!(
            "no controller_status or plant_status on prefix {:?} within {} s: is a controller or plant running there? (tdyn run uses a fresh prefix per run: pass --prefix to it)",
            cfg.prefix,
            args.wait_s
        );
    }
    loop {
        if args.json {
            println!("{}", to_json(&cfg.prefix, c_last.as_ref(), p_last.as_ref()));
        } else {
            print!("{}", to_text(&cfg.prefix, c_last.as_ref(), p_last.as_ref()));
        }
        if !args.watch {
            return Ok(());
        }
        let next = Instant::now() + Duration::from_millis(500);
        while Instant::now() < next {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            std::thread::sleep(POLL);
        }
        if let Some(c) = c_sub.take_latest()? {
            c_last = Some(c);
        }
        if let Some(p) = p_sub.take_latest()? {
            p_last = Some(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wait_s_accepts_finite_seconds_up_to_ten_minutes() {
        assert_eq!(parse_wait_s("0"), Ok(0.0));
        assert_eq!(parse_wait_s("2.5"), Ok(2.5));
        assert_eq!(parse_wait_s("600"), Ok(600.0));
        for bad in ["inf", "-inf", "NaN", "1e308", "-1", "600.1", "abc", ""] {
            let e = parse_wait_s(bad).unwrap_err();
            assert!(e.contains("seconds"), "{bad}: {e}");
        }
    }
}
