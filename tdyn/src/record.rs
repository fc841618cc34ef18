//! `tdyn record`: a separate, normal-priority process that records every topic of a running
//! robot to MCAP and/or serves it live over the Foxglove WebSocket ([`tdyn_recorder`]).
//! ctrl-c closes the file cleanly and prints what was recorded, with the gaps per topic.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use tdyn_controller::Validated;
use tdyn_controller::config::ArmSpec;
use tdyn_launch::BadInput;
use tdyn_model::Arm;
use tdyn_protocol::BusConfig;
use tdyn_protocol::names::NameError;
use tdyn_recorder::layout::{LayoutFor, layout_text};
use tdyn_recorder::{ArmModel, LiveAddr, Recorder, RecordingOptions, RecordingSummary, TOPICS};

/// Arguments of `tdyn record`.
#[derive(Debug, Args, Clone)]
pub struct RecordArgs {
    /// Service prefix of the robot (default: $TDYN_PREFIX or "tdyn").
    #[arg(long)]
    pub prefix: Option<String>,
    /// MCAP file to write (must not exist).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Serve the Foxglove WebSocket protocol on ADDR:PORT (for example 127.0.0.1:8765; port
    /// 0 picks a free one), for the Foxglove app's live view.
    #[arg(long, value_name = "ADDR:PORT")]
    pub live: Option<LiveAddr>,
    /// The robot's scenario file: its arm's model gives the joint names, /tf, the links in 3D
    /// (/robot), the tool's pose and set-point; without it the recording has none of these.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Write a Foxglove layout made for the scenario's arm (its joint names, the task's axes)
    /// to FILE; with neither --out nor --live, only that.
    #[arg(long, value_name = "FILE")]
    pub layout: Option<PathBuf>,
    /// Joint names for /joint_states, comma-separated in chain order (default: the
    /// scenario's arm's, else q1, q2, ...).
    #[arg(long, value_delimiter = ',')]
    pub joint_names: Vec<String>,
    /// Stop after this many seconds (default: at ctrl-c).
    #[arg(long, value_parser = parse_duration_s)]
    pub duration: Option<f64>,
    /// Also write the summary (counts and gaps per topic, CPU) as JSON to this file.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Seconds to wait for the first sample of the robot: a prefix on which nothing is
    /// published by then is an error that names the prefixes in use (a mistyped --prefix).
    #[arg(long, value_name = "SECONDS", default_value = "5", value_parser = parse_duration_s)]
    pub wait_for_robot: f64,
    /// Print no progress line.
    #[arg(long)]
    pub quiet: bool,
}

/// `--duration`: finite, positive seconds, at most a day.
fn parse_duration_s(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if !v.is_finite() || v <= 0.0 || v > 86_400.0 {
        return Err(format!(
            "{text} s is out of range: give seconds above 0 and at most 86400"
        ));
    }
    Ok(v)
}

/// The summary as text: one line per topic, then the totals and the recorder's CPU.
pub fn summary_text(prefix: &str, s: &RecordingSummary) -> String {
    let mut out = match &s.file {
        Some(f) => format!(
            "recorded prefix {prefix:?} to {} ({:.1} MB) in {:.1} s\n",
            f.display(),
            s.file_bytes as f64 / 1e6,
            s.wall_s
        ),
        None => format!("served prefix {prefix:?} live for {:.1} s\n", s.wall_s),
    };
    out.push_str(&format!(
        "  {:<18} {:>9} {:>6} {:>8} {:>8} {:>9}  seq\n",
        "topic", "messages", "gaps", "skipped", "repeats", "restarts"
    ));
    for t in TOPICS {
        let c = s.topics.get(t).copied().unwrap_or_default();
        let range = match (c.first_seq, c.last_seq) {
            (Some(a), Some(b)) => format!("{a}..{b}"),
            _ => "-".to_string(),
        };
        out.push_str(&format!(
            "  {t:<18} {:>9} {:>6} {:>8} {:>8} {:>9}  {range}\n",
            c.written, c.gaps, c.skipped, c.repeats, c.restarts
        ));
    }
    let pct = |cpu: f64| {
        if s.wall_s > 0.0 {
            100.0 * cpu / s.wall_s
        } else {
            0.0
        }
    };
    let whole = if s.file.is_some() {
        " (every seq published is in the file)"
    } else {
        " (every seq published reached the recorder and was served)"
    };
    out.push_str(&format!(
        "  {} messages on {} channels, {} lost by the recorder{}{}\n  recorder CPU: {:.2} s in its threads ({:.1} % of one CPU), {:.2} s for the process ({:.1} %)",
        s.messages,
        s.channels.len(),
        s.gaps,
        if s.gaps == 0 {
            whole
        } else {
            " (its subscriber buffers overflowed: see gaps)"
        },
        if s.skipped > 0 {
            format!(
                "; {} seqs never sent (skipped: a plant catching up after its clock woke late)",
                s.skipped
            )
        } else {
            String::new()
        },
        s.threads_cpu_s,
        pct(s.threads_cpu_s),
        s.process_cpu_s,
        pct(s.process_cpu_s)
    ));
    out
}

/// The service prefixes with live iceoryx2 services under the bus's root, other than its own
/// (the recorder's subscribers make its own prefix look in use): the robots one could mean.
fn other_prefixes_in_use(bus: &BusConfig) -> Vec<String> {
    let mut prefixes: Vec<String> = tdyn_protocol::bus::prefixes_in_use(&bus.root)
        .iter()
        .flat_map(|p| p.services.iter())
        .filter_map(|s| s.rsplit_once('/').map(|(pre, _)| pre.to_string()))
        .filter(|p| *p != bus.prefix)
        .collect();
    prefixes.sort();
    prefixes.dedup();
    prefixes
}

/// The error of a prefix on which nothing was published within `waited_s`.
fn no_robot(bus: &BusConfig, waited_s: f64, others: &[String]) -> BadInput {
    const SHOWN: usize = 10;
    let running = if others.is_empty() {
        format!(
            "no robot is running under the iceoryx2 root {} (start one, e.g. `tdyn run`, or set TDYN_IOX_ROOT as it has it)",
            bus.root
        )
    } else {
        let mut named: Vec<String> = others
            .iter()
            .take(SHOWN)
            .map(|p| format!("{p:?}"))
            .collect();
        if others.len() > SHOWN {
            named.push(format!("and {} more", others.len() - SHOWN));
        }
        format!(
            "prefixes in use on this machine: {}; give one with --prefix",
            named.join(", ")
        )
    };
    BadInput(format!(
        "--prefix {:?}: nothing was published on it in {waited_s} s (no robot runs there); {running} (--wait-for-robot SECONDS waits longer for a robot still starting)",
        bus.prefix
    ))
}

/// The arm of a validated scenario as the recorder draws it.
pub fn arm_model(v: &Validated) -> ArmModel {
    let arm: std::sync::Arc<dyn Arm> = match &v.arm {
        ArmSpec::Planar { model, .. } => std::sync::Arc::new(*model),
        ArmSpec::Urdf { arm, .. } => std::sync::Arc::new((**arm).clone()),
    };
    ArmModel {
        arm,
        axes: v.axis_names.iter().map(|a| a.to_string()).collect(),
    }
}

/// What a layout for `model` shows (joint names: `joint_names` when given).
pub fn layout_for(model: &ArmModel, joint_names: &[String]) -> LayoutFor {
    LayoutFor {
        joints: if joint_names.is_empty() {
            model.arm.joint_names().to_vec()
        } else {
            joint_names.to_vec()
        },
        axes: model.axes.clone(),
    }
}

/// Writes the layout for `model` to `path`.
pub fn write_layout(
    path: &std::path::Path,
    model: &ArmModel,
    joint_names: &[String],
) -> Result<()> {
    std::fs::write(path, layout_text(&layout_for(model, joint_names)))
        .map_err(|e| BadInput(format!("--layout {}: {e}", path.display())).into())
}

/// Runs `tdyn record` until ctrl-c or `--duration`.
pub fn run(args: &RecordArgs, stop: &AtomicBool) -> Result<()> {
    if args.out.is_none() && args.live.is_none() && args.layout.is_none() {
        return Err(BadInput(
            "nothing to do: give --out FILE.mcap to record, --live ADDR:PORT to serve the Foxglove app, or both".into(),
        )
        .into());
    }
    let model = match &args.scenario {
        Some(path) => {
            let (file, text) = crate::scenario::read(Some(path))?;
            let v = Validated::from_text(&file, &text).map_err(|e| BadInput(e.to_string()))?;
            Some(arm_model(&v))
        }
        None => None,
    };
    if let Some(path) = &args.layout {
        let Some(m) = &model else {
            return Err(BadInput(
                "--layout needs --scenario FILE: the layout is made from the scenario's arm".into(),
            )
            .into());
        };
        write_layout(path, m, &args.joint_names)?;
        eprintln!("wrote the Foxglove layout {}", path.display());
        if args.out.is_none() && args.live.is_none() {
            return Ok(());
        }
    }
    let bus = BusConfig::from_flag_or_env(args.prefix.as_deref()).map_err(|e| match e {
        NameError::BadRoot(_) => BadInput(format!("TDYN_IOX_ROOT: {e}")),
        _ if args.prefix.is_some() => BadInput(format!("--prefix: {e}")),
        _ => BadInput(format!("TDYN_PREFIX: {e}")),
    })?;
    let mut metadata = std::collections::BTreeMap::new();
    metadata.insert("prefix".to_string(), bus.prefix.clone());
    let opts = RecordingOptions {
        out: args.out.clone(),
        live: args.live.clone(),
        joint_names: args.joint_names.clone(),
        arm: model,
        metadata,
        // A separate recorder does not know how the robot runs: never real-time priority.
        lockstep_drain_fifo: false,
    };
    let recorder = Recorder::start(&bus, &opts).map_err(|e| match e {
        tdyn_recorder::RecordError::Create { .. } => BadInput(format!("--out: {e}")).into(),
        tdyn_recorder::RecordError::Live { .. } => BadInput(format!("--live: {e}")).into(),
        other => anyhow::Error::from(other),
    })?;
    let mut what = Vec::new();
    if let Some(out) = &args.out {
        what.push(format!("to {}", out.display()));
    }
    if let (Some(addr), Some(port)) = (&args.live, recorder.live_port()) {
        what.push(format!(
            "live on ws://{}:{port} (Foxglove: open connection, Foxglove WebSocket)",
            addr.host
        ));
    }
    eprintln!(
        "recording prefix {:?} {}; ctrl-c to stop",
        bus.prefix,
        what.join(", ")
    );
    let t0 = Instant::now();
    let mut last_print = Instant::now();
    let bar = crate::console::Progress::start(args.quiet);
    loop {
        if recorder.received() == 0 && t0.elapsed().as_secs_f64() >= args.wait_for_robot {
            bar.finish();
            drop(recorder);
            // Nothing was recorded: leave no empty file behind.
            if let Some(out) = &args.out {
                let _ = std::fs::remove_file(out);
            }
            return Err(no_robot(&bus, args.wait_for_robot, &other_prefixes_in_use(&bus)).into());
        }
        if stop.load(Ordering::Relaxed)
            || args
                .duration
                .is_some_and(|d| t0.elapsed().as_secs_f64() >= d)
            || recorder.failed()
        {
            break;
        }
        if bar.shown() && last_print.elapsed() >= Duration::from_secs(1) {
            let p = recorder.progress();
            bar.set(|| {
                format!(
                    "{:6.0} s  {} samples, {} missing",
                    t0.elapsed().as_secs_f64(),
                    p.iter().map(|c| c.written).sum::<u64>(),
                    p.iter().map(|c| c.gaps).sum::<u64>()
                )
            });
            last_print = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    bar.finish();
    let summary = recorder.stop()?;
    println!("{}", summary_text(&bus.prefix, &summary));
    if let Some(path) = &args.summary {
        std::fs::write(path, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn duration_must_be_positive_finite_seconds() {
        assert_eq!(parse_duration_s("60"), Ok(60.0));
        for bad in ["0", "-1", "inf", "NaN", "1e9", "x"] {
            assert!(
                parse_duration_s(bad).unwrap_err().contains("seconds"),
                "{bad}"
            );
        }
    }

    #[test]
    fn summary_names_every_topic_and_says_whether_anything_is_missing() {
        let mut s = RecordingSummary {
            file: Some("r.mcap".into()),
            wall_s: 2.0,
            threads_cpu_s: 0.02,
            ..Default::default()
        };
        let mut counts = [tdyn_recorder::TopicCounts::default(); 6];
        counts[0].written = 2000;
        counts[0].first_seq = Some(0);
        counts[0].last_seq = Some(1999);
        tdyn_recorder::recording::fill_counts(&mut s, &counts);
        let text = summary_text("robot1", &s);
        for t in TOPICS {
            assert!(text.contains(t), "{t}: {text}");
        }
        assert!(text.contains("0..1999"), "{text}");
        assert!(
            text.contains("every seq published is in the file"),
            "{text}"
        );
        assert!(text.contains("1.0 % of one CPU"), "{text}");
        counts[2].gaps = 3;
        tdyn_recorder::recording::fill_counts(&mut s, &counts);
        assert!(summary_text("robot1", &s).contains("3 lost by the recorder"));
    }

    #[test]
    fn the_summary_speaks_of_a_file_only_when_there_is_one() {
        let mut s = RecordingSummary {
            wall_s: 1.0,
            channels: [
                ("/joint_states".to_string(), 10),
                ("/joint_state".to_string(), 10),
            ]
            .into_iter()
            .collect(),
            messages: 20,
            ..Default::default()
        };
        let live = summary_text("r", &s);
        assert!(!live.contains("file"), "{live}");
        assert!(live.contains("20 messages on 2 channels"), "{live}");
        s.file = Some("x.mcap".into());
        assert!(summary_text("r", &s).contains("is in the file"));
    }

    #[test]
    fn a_prefix_without_a_robot_names_the_prefixes_in_use() {
        let bus = BusConfig::new("nobody").unwrap();
        let e = no_robot(&bus, 5.0, &["tdyn".into(), "lab/arm1".into()]).0;
        assert!(e.contains("\"nobody\""), "{e}");
        assert!(e.contains("\"tdyn\", \"lab/arm1\""), "{e}");
        let e = no_robot(&bus, 5.0, &[]).0;
        assert!(e.contains("no robot is running"), "{e}");
    }
}
