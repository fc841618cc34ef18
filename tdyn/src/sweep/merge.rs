//! `tdyn sweep merge DIR...`: the partial results of a sweep's shards ([`super::shard`])
//! joined into the sweep.csv, sweep.json and pictures that one `tdyn sweep` of the same
//! arguments writes, byte for byte. Refused, each named: a shard of another sweep, a shard
//! split another number of ways, a shard given twice, a missing shard, an unfinished one.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use tdyn_launch::BadInput;

use super::point::Verdict;
use super::shard::{Partial, find_partials, read_partial};
use super::spec::{self, SetSpec};
use super::{PointResult, SweepOutcome, Table};

/// Arguments of `tdyn sweep merge`.
#[derive(Debug, Args, Clone)]
pub struct MergeArgs {
    /// The shards' --out folders (their shards/ subfolder is read), folders of partial
    /// results, or partial files (shard-I-of-N.jsonl).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Output folder of sweep.csv, sweep.json and the pictures (default: the first DIR).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The heat map's figure (default: the shards' --figure).
    #[arg(long)]
    pub figure: Option<String>,
}

/// "a settled, b diverged, c safe-mode, d refused" of some results.
pub fn verdict_counts<'a>(results: impl Iterator<Item = &'a PointResult> + Clone) -> String {
    let count = |v: Verdict| results.clone().filter(|r| r.verdict == v).count();
    format!(
        "{} settled, {} diverged, {} safe-mode, {} refused",
        count(Verdict::Settled),
        count(Verdict::Diverged),
        count(Verdict::SafeMode),
        count(Verdict::Refused)
    )
}

/// The shards of one sweep, checked: one per index `0..N`, each finished, holding exactly its
/// own points.
#[derive(Debug)]
pub struct Checked {
    /// The shards, by index.
    pub shards: Vec<Partial>,
    /// Every point's result, by index.
    pub results: Vec<PointResult>,
}

/// A partial of the sweep and split most of the partials belong to (ties: the first file's).
fn main_sweep(partials: &[Partial]) -> Option<&Partial> {
    partials.iter().max_by_key(|p| {
        let same = partials
            .iter()
            .filter(|q| {
                (&q.header.sweep_id, q.header.shards) == (&p.header.sweep_id, p.header.shards)
            })
            .count();
        // max_by_key keeps the last maximum; prefer the earliest file.
        (
            same,
            std::cmp::Reverse(partials.iter().position(|q| q.path == p.path)),
        )
    })
}

/// Checks that `partials` are all the shards of one sweep, each once and finished; every
/// problem is one line naming the shard and its file.
pub fn check(partials: Vec<Partial>) -> Result<Checked, Vec<String>> {
    let Some(main) = main_sweep(&partials).cloned() else {
        return Err(vec!["no partial results given".into()]);
    };
    let mut problems = Vec::new();
    let (id, n) = (&main.header.sweep_id, main.header.shards);
    let mut by_index: Vec<Vec<Partial>> = vec![Vec::new(); n];
    for p in partials {
        let h = &p.header;
        let name = p.path.display();
        if h.sweep_id != *id {
            problems.push(format!(
                "{name}: shard {} of another sweep (id {}; it differs in {}) than {} (id {id}): merge only the shards of one sweep",
                h.spec(),
                h.sweep_id,
                main.header.identity.differences(&h.identity).join(", "),
                main.path.display()
            ));
        } else if h.shards != n {
            problems.push(format!(
                "{name}: shard {} of the same sweep split into {} shards, not {n} like {}: merge one split (remove the other's files)",
                h.spec(),
                h.shards,
                main.path.display()
            ));
        } else {
            by_index[h.shard].push(p);
        }
    }
    let dir = main
        .path
        .parent()
        .map_or_else(String::new, |d| format!("{}/", d.display()));
    let mut shards = Vec::new();
    for (i, mut got) in by_index.into_iter().enumerate() {
        let label = format!("{i}/{n}");
        match got.len() {
            0 => problems.push(format!(
                "shard {label} is missing (no {dir}shard-{i}-of-{n}.jsonl): run it (`tdyn sweep ... --shard {label}`), or wait for it"
            )),
            1 => {
                let p = got.pop().expect("one");
                let h = &p.header;
                let owned = own_points(h.points_total, i, n);
                let indices: Vec<usize> = p.points.iter().map(|l| l.point).collect();
                if p.done.is_none() {
                    problems.push(format!(
                        "shard {label} ({}) is unfinished: {} of {} points and no end mark (still running, stopped or failed): wait for it or rerun it",
                        p.path.display(),
                        p.points.len(),
                        h.points_in_shard
                    ));
                } else if h.points_total != main.header.points_total || indices != owned {
                    problems.push(format!(
                        "shard {label} ({}) holds points {indices:?}, not its own {owned:?} of {}: it was edited or cut; rerun it",
                        p.path.display(),
                        main.header.points_total
                    ));
                } else {
                    shards.push(p);
                }
            }
            _ => problems.push(format!(
                "shard {label} is given {} times: {}: keep one",
                got.len(),
                got.iter()
                    .map(|p| p.path.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" and ")
            )),
        }
    }
    if !problems.is_empty() {
        return Err(problems);
    }
    let total = main.header.points_total;
    let mut results: Vec<Option<PointResult>> = vec![None; total];
    for s in &shards {
        for l in &s.points {
            match l.result() {
                Ok(r) => results[l.point] = Some(r),
                Err(e) => problems.push(format!("{}: {e}", s.path.display())),
            }
        }
    }
    if !problems.is_empty() {
        return Err(problems);
    }
    Ok(Checked {
        shards,
        results: results
            .into_iter()
            .map(|r| r.expect("every point checked above"))
            .collect(),
    })
}

/// Shard `i` of `n`'s points of a sweep of `total`, in order (a shard on several workers
/// writes them as they finish: [`run`] sorts them before the check).
fn own_points(total: usize, i: usize, n: usize) -> Vec<usize> {
    (i..total).step_by(n).collect()
}

/// Runs `tdyn sweep merge`.
pub fn run(args: &MergeArgs) -> Result<SweepOutcome> {
    let paths = find_partials(&args.dirs)?;
    let mut partials = Vec::new();
    let mut unreadable = Vec::new();
    for p in &paths {
        match read_partial(p) {
            Ok(mut x) => {
                x.points.sort_by_key(|l| l.point);
                partials.push(x);
            }
            Err(e) => unreadable.push(e),
        }
    }
    let checked = match (unreadable.is_empty(), check(partials)) {
        (true, Ok(c)) => c,
        (_, r) => {
            let mut all = unreadable;
            if let Err(more) = r {
                all.extend(more);
            }
            return Err(BadInput(format!(
                "cannot merge the shards:\n  - {}",
                all.join("\n  - ")
            ))
            .into());
        }
    };
    let h = &checked.shards[0].header;
    let sets: Vec<SetSpec> = h
        .identity
        .sets
        .iter()
        .map(|s| spec::parse_set(s))
        .collect::<Result<_, _>>()?;
    let out_dir = match &args.out {
        Some(o) => o.clone(),
        None => {
            let first = &args.dirs[0];
            if first.is_file() {
                first
                    .parent()
                    .and_then(|d| d.parent())
                    .unwrap_or(std::path::Path::new("."))
                    .to_path_buf()
            } else if first
                .file_name()
                .is_some_and(|n| n == super::shard::SHARDS_DIR)
            {
                first.parent().unwrap_or(first).to_path_buf()
            } else {
                first.clone()
            }
        }
    };
    std::fs::create_dir_all(&out_dir).map_err(|e| {
        BadInput(format!(
            "--out {}: cannot create it: {e}",
            out_dir.display()
        ))
    })?;
    let finished: Vec<(usize, &PointResult)> = checked.results.iter().enumerate().collect();
    let n = finished.len();
    let file = &h.identity.scenario;
    // As `tdyn sweep` writes them (tdyn/src/sweep/mod.rs, `run`).
    let table = Table::new(&sets, &finished);
    super::write(&out_dir.join("sweep.csv"), table.csv().as_bytes())?;
    let json = table.json(file, false, n);
    super::write(
        &out_dir.join("sweep.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    let figure = args.figure.as_deref().or(h.figure.as_deref());
    let pictures = super::plot::pictures(&table, figure, &out_dir);

    let mut text = String::new();
    let _ = writeln!(
        text,
        "\nSweep of {file} merged from {} shards (sweep {}, {n} points): {}",
        checked.shards.len(),
        h.sweep_id,
        verdict_counts(checked.results.iter())
    );
    let agree: Vec<bool> = checked
        .results
        .iter()
        .filter_map(|r| {
            let p = r.prediction?;
            (r.verdict != Verdict::Refused).then_some(p.stable == (r.verdict == Verdict::Settled))
        })
        .collect();
    if !agree.is_empty() {
        let _ = writeln!(
            text,
            "  prediction (stable or not) agrees with the run at {} of {} points that ran",
            agree.iter().filter(|a| **a).count(),
            agree.len()
        );
    }
    text.push_str(&table.bounds_text());
    let done: Vec<_> = checked
        .shards
        .iter()
        .filter_map(|s| s.done.as_ref())
        .collect();
    let sim_s: f64 = done.iter().map(|d| d.sim_s).sum();
    let worker_s: f64 = done.iter().map(|d| d.wall_s * d.jobs as f64).sum();
    let slowest = done.iter().map(|d| d.wall_s).fold(0.0, f64::max);
    let _ = writeln!(
        text,
        "  speed: {sim_s:.1} s simulated in {worker_s:.1} worker-seconds over the shards ({:.0}x real time per worker, {:.3} s per point per worker); slowest shard {slowest:.1} s wall",
        sim_s / worker_s.max(f64::MIN_POSITIVE),
        worker_s / n.max(1) as f64
    );
    super::files_line(&mut text, &out_dir, pictures);
    Ok(SweepOutcome { text, code: 0 })
}

#[cfg(test)]
mod tests {
    use super::super::shard::{Header, Identity, PointLine, ShardSpec, fnv64};
    use super::*;
    use crate::sweep::spec::Value;

    fn identity(seed: u64) -> Identity {
        Identity {
            tdyn_version: "t".into(),
            scenario: "s.toml".into(),
            scenario_hash: fnv64(b"scenario"),
            sets: vec!["a.b=1..8:8".into()],
            sample: None,
            seed,
        }
    }

    /// Shard `i` of `n` of an 8-point sweep, finished or not.
    fn partial(dir: &str, seed: u64, i: usize, n: usize, done: bool) -> Partial {
        let id = identity(seed);
        let spec = ShardSpec { index: i, count: n };
        let points: Vec<PointLine> = spec
            .indices(8)
            .into_iter()
            .map(|p| {
                let r = PointResult {
                    values: vec![Value::Float(p as f64 + 1.0)],
                    figures: vec![("f".into(), Some(p as f64))],
                    verdict: Verdict::Settled,
                    reason: None,
                    prediction: None,
                    sim_s: 6.0,
                };
                PointLine::new(p, &r, 0.0)
            })
            .collect();
        Partial {
            path: PathBuf::from(format!("{dir}/shards/{}", spec.file_name())),
            header: Header {
                format: super::super::shard::FORMAT,
                sweep_id: id.id(),
                identity: id,
                shard: i,
                shards: n,
                points_total: 8,
                points_in_shard: points.len(),
                figure: None,
                slurm_job: None,
                started_unix_s: 0,
            },
            done: done.then_some(super::super::shard::Done {
                points: points.len(),
                wall_s: 1.0,
                sim_s: 6.0 * points.len() as f64,
                jobs: 1,
            }),
            points,
        }
    }

    fn four(dir: &str) -> Vec<Partial> {
        (0..4).map(|i| partial(dir, 1, i, 4, true)).collect()
    }

    fn refused(p: Vec<Partial>) -> String {
        check(p).map(|_| ()).unwrap_err().join("\n")
    }

    #[test]
    fn four_finished_shards_give_every_point_in_order() {
        let c = check(four("d")).unwrap();
        assert_eq!(c.results.len(), 8);
        for (i, r) in c.results.iter().enumerate() {
            assert_eq!(r.values, vec![Value::Float(i as f64 + 1.0)]);
        }
    }

    #[test]
    fn a_missing_shard_is_named() {
        let mut p = four("d");
        p.remove(2);
        let e = refused(p);
        assert!(e.contains("shard 2/4 is missing"), "{e}");
        assert!(e.contains("d/shards/shard-2-of-4.jsonl"), "{e}");
    }

    #[test]
    fn a_duplicated_shard_is_named_with_both_files() {
        let mut p = four("d");
        p.push(partial("e", 1, 1, 4, true));
        let e = refused(p);
        assert!(e.contains("shard 1/4 is given 2 times"), "{e}");
        assert!(
            e.contains("d/shards/shard-1-of-4.jsonl and e/shards/shard-1-of-4.jsonl"),
            "{e}"
        );
    }

    #[test]
    fn a_shard_of_another_sweep_is_named_with_what_differs() {
        let mut p = four("d");
        p[3] = partial("x", 2, 3, 4, true);
        let e = refused(p);
        assert!(
            e.contains("x/shards/shard-3-of-4.jsonl: shard 3/4 of another sweep"),
            "{e}"
        );
        assert!(e.contains("--seed 2 vs 1"), "{e}");
        // The other sweep's shard leaves its place empty.
        assert!(e.contains("shard 3/4 is missing"), "{e}");
    }

    #[test]
    fn an_unfinished_shard_and_another_split_are_named() {
        let mut p = four("d");
        p[0] = partial("d", 1, 0, 4, false);
        p.push(partial("d", 1, 0, 3, true));
        let e = refused(p);
        assert!(
            e.contains("shard 0/4 (d/shards/shard-0-of-4.jsonl) is unfinished"),
            "{e}"
        );
        assert!(
            e.contains("shard-0-of-3.jsonl: shard 0/3 of the same sweep split into 3"),
            "{e}"
        );
    }

    #[test]
    fn a_shard_with_points_not_its_own_is_named() {
        let mut p = four("d");
        p[1].points.pop();
        let e = refused(p);
        assert!(
            e.contains("shard 1/4 (d/shards/shard-1-of-4.jsonl) holds points [1]"),
            "{e}"
        );
    }
}
