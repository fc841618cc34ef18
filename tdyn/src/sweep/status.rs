//! `tdyn sweep status DIR...`: the finished points of a sharded sweep, counted from the
//! partial results while the shards run (each shard appends a line per finished point).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::Result;
use clap::Args;

use super::SweepOutcome;
use super::shard::{Partial, find_partials, read_partial};

/// Arguments of `tdyn sweep status`.
#[derive(Debug, Args, Clone)]
pub struct StatusArgs {
    /// The shards' --out folders (their shards/ subfolder is read), folders of partial
    /// results, or partial files.
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
}

/// Runs `tdyn sweep status`: one line per shard, then the total.
pub fn run(args: &StatusArgs) -> Result<SweepOutcome> {
    let mut text = String::new();
    let mut paths = Vec::new();
    for d in &args.dirs {
        match find_partials(std::slice::from_ref(d)) {
            Ok(p) => paths.extend(p),
            // A sweep folder whose shards wait in the queue: nothing written yet.
            Err(_) if d.is_dir() => {
                let _ = writeln!(
                    text,
                    "{}: no shard has started yet (no shards/shard-I-of-N.jsonl)",
                    d.display()
                );
            }
            Err(e) => return Err(e.into()),
        }
    }
    let mut partials: Vec<Partial> = Vec::new();
    for p in &paths {
        match read_partial(p) {
            Ok(x) => partials.push(x),
            Err(e) => {
                let _ = writeln!(text, "  {e}");
            }
        }
    }
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    // One block per sweep found (normally one).
    let mut ids: Vec<&str> = Vec::new();
    for p in &partials {
        if !ids.contains(&p.header.sweep_id.as_str()) {
            ids.push(&p.header.sweep_id);
        }
    }
    for id in ids {
        let mut of: Vec<&Partial> = partials
            .iter()
            .filter(|p| p.header.sweep_id == id)
            .collect();
        of.sort_by_key(|p| (p.header.shards, p.header.shard));
        let h = &of[0].header;
        let _ = writeln!(
            text,
            "sweep {id} of {} ({} points, --set {}):",
            h.identity.scenario,
            h.points_total,
            h.identity.sets.join(" ")
        );
        let (mut points, mut done_shards) = (0, 0);
        let mut left_s: f64 = 0.0;
        for p in &of {
            let ph = &p.header;
            let got = p.points.len();
            points += got;
            let state = match &p.done {
                Some(d) => {
                    done_shards += 1;
                    format!("done in {:.1} s", d.wall_s)
                }
                None => {
                    // The pace so far (seconds since the shard's start at its last point).
                    let pace = p
                        .points
                        .iter()
                        .map(|l| l.t_s)
                        .fold(0.0, f64::max)
                        .max(f64::MIN_POSITIVE)
                        / got.max(1) as f64;
                    let left = ph.points_in_shard.saturating_sub(got) as f64 * pace;
                    if got > 0 {
                        left_s = left_s.max(left);
                    }
                    format!(
                        "running (or stopped: no end mark yet), started {} s ago{}",
                        now.saturating_sub(ph.started_unix_s),
                        if got > 0 {
                            format!(", about {left:.0} s left at its pace")
                        } else {
                            String::new()
                        }
                    )
                }
            };
            let _ = writeln!(
                text,
                "  shard {}: {got} of {} points, {state}{}",
                ph.spec(),
                ph.points_in_shard,
                ph.slurm_job
                    .as_ref()
                    .map_or(String::new(), |j| format!(" (Slurm job {j})"))
            );
        }
        let shards = h.shards;
        let present: Vec<usize> = of
            .iter()
            .filter(|p| p.header.shards == shards)
            .map(|p| p.header.shard)
            .collect();
        let missing: Vec<String> = (0..shards)
            .filter(|i| !present.contains(i))
            .map(|i| format!("{i}/{shards}"))
            .collect();
        if !missing.is_empty() {
            let _ = writeln!(text, "  not started: shard {}", missing.join(", "));
        }
        let _ = writeln!(
            text,
            "  {points} of {} points finished ({:.0} %), {done_shards} of {shards} shards done{}",
            h.points_total,
            100.0 * points as f64 / h.points_total.max(1) as f64,
            if done_shards == shards {
                format!(
                    "; merge them: tdyn sweep merge {}",
                    args.dirs
                        .iter()
                        .map(|d| d.display().to_string())
                        .collect::<Vec<_>>()
                        .join(" ")
                )
            } else if left_s > 0.0 {
                format!("; the running shards end in about {left_s:.0} s")
            } else {
                String::new()
            }
        );
    }
    Ok(SweepOutcome { text, code: 0 })
}
