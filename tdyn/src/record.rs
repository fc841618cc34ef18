//! `tdyn record`: a separate, normal-priority process that records every topic of a running
//! robot to MCAP and/or serves it live over the Foxglove WebSocket ([`tdyn_recorder`]).
//! ctrl-c closes the file cleanly and prints what was recorded, with the gaps per topic.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use tdyn_launch::BadInput;
use tdyn_protocol::BusConfig;
use tdyn_protocol::names::NameError;
use tdyn_recorder::{LiveAddr, Recorder, RecordingOptions, RecordingSummary, TOPICS};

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
    /// Joint names for /joint_states, comma-separated in chain order (default q1, q2, ...);
    /// give the URDF's names to drive Foxglove's 3D panel.
    #[arg(long, value_delimiter = ',')]
    pub joint_names: Vec<String>,
    /// Stop after this many seconds (default: at ctrl-c).
    #[arg(long, value_parser = parse_duration_s)]
    pub duration: Option<f64>,
    /// Also write the summary (counts and gaps per topic, CPU) as JSON to this file.
    #[arg(long)]
    pub summary: Option<PathBuf>,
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
    out.push_str(&format!(
        "  {} messages, {} lost by the recorder{}{}\n  recorder CPU: {:.2} s in its threads ({:.1} % of one CPU), {:.2} s for the process ({:.1} %)",
        s.messages,
        s.gaps,
        if s.gaps == 0 {
            " (every seq published is in the file)"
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

/// Runs `tdyn record` until ctrl-c or `--duration`.
pub fn run(args: &RecordArgs, stop: &AtomicBool) -> Result<()> {
    if args.out.is_none() && args.live.is_none() {
        return Err(BadInput(
            "nothing to do: give --out FILE.mcap to record, --live ADDR:PORT to serve the Foxglove app, or both".into(),
        )
        .into());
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
    loop {
        if stop.load(Ordering::Relaxed)
            || args
                .duration
                .is_some_and(|d| t0.elapsed().as_secs_f64() >= d)
            || recorder.failed()
        {
            break;
        }
        if !args.quiet && last_print.elapsed() >= Duration::from_secs(1) {
            let p = recorder.progress();
            eprint!(
                "\r  {:6.0} s  {} messages, {} missing   ",
                t0.elapsed().as_secs_f64(),
                p.iter().map(|c| c.written).sum::<u64>(),
                p.iter().map(|c| c.gaps).sum::<u64>()
            );
            last_print = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if !args.quiet {
        eprintln!();
    }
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
}
