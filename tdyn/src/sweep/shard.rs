//! `tdyn sweep ... --shard I/N`: one shard of a sweep, written as a partial result that
//! `tdyn sweep merge` ([`super::merge`]) joins into the files one `tdyn sweep` writes, byte for
//! byte, and that `tdyn sweep status` ([`super::status`]) counts while the shards run.
//!
//! The split: shard `I` of `N` runs the points whose index `i` has `i % N == I` (the grid's or
//! the seeded sample's index, so the points are the ones the whole sweep runs). Round robin,
//! not blocks: a grid runs its first key outermost, and neighbouring points cost alike (the
//! substeps, a diverging corner), so blocks would give one shard all the slow points.
//!
//! The partial result is `<out>/shards/shard-I-of-N.jsonl`, one JSON object per line: a
//! header (the sweep's identity and the split), then one line per finished point, appended
//! as each finishes, then an end mark. Every number that reaches sweep.csv is kept as the
//! text of Rust's shortest round-trip form (`{:?}`), so the merge rebuilds each result to the
//! bit, whatever JSON float parser the binary was built with.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::Result;
use serde::{Deserialize, Serialize};
use tdyn_launch::BadInput;

use super::point::Verdict;
use super::predict::Prediction;
use super::spec::Value;
use super::{EXIT_INTERRUPTED, PointResult, SweepArgs, SweepOutcome};

/// `tdyn sweep merge` and `tdyn sweep status`, beside the sweep's own arguments.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum SweepCmd {
    /// Join the partial results of `tdyn sweep ... --shard I/N` (every shard of one sweep)
    /// into the sweep.csv, sweep.json and pictures one `tdyn sweep` writes; refuses a shard
    /// of another sweep, a missing, duplicated or unfinished shard, naming it.
    Merge(super::merge::MergeArgs),
    /// Count the finished points of a sharded sweep from its partial results (while the
    /// shards run, too).
    Status(super::status::StatusArgs),
}

impl SweepCmd {
    /// Runs the subcommand.
    pub fn run(&self) -> Result<SweepOutcome> {
        match self {
            SweepCmd::Merge(a) => super::merge::run(a),
            SweepCmd::Status(a) => super::status::run(a),
        }
    }
}

/// Version of the partial-result format (the header's `format`).
pub const FORMAT: u32 = 1;

/// The folder of the partial results inside a sweep's output folder.
pub const SHARDS_DIR: &str = "shards";

/// `--shard I/N`: shard `index` (from 0) of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShardSpec {
    /// This shard, `0..count`.
    pub index: usize,
    /// Shards of the sweep.
    pub count: usize,
}

impl ShardSpec {
    /// Parses `I/N` (clap's value parser of `--shard`).
    pub fn parse(s: &str) -> Result<ShardSpec, String> {
        let form = "expected I/N, shard I (from 0) of N shards, e.g. 0/4 .. 3/4 (in a Slurm array: $SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT with --array=0-3)";
        let (i, n) = s.split_once('/').ok_or(format!("{s:?}: {form}"))?;
        let num = |t: &str| {
            t.trim()
                .parse::<usize>()
                .map_err(|_| format!("{s:?}: {form}"))
        };
        let (index, count) = (num(i)?, num(n)?);
        if count == 0 || count > super::spec::MAX_POINTS {
            return Err(format!(
                "{s:?}: the number of shards must be 1 to {}",
                super::spec::MAX_POINTS
            ));
        }
        if index >= count {
            return Err(format!(
                "{s:?}: shards are numbered from 0, so shard {index} of {count} does not exist (use 0/{count} .. {}/{count})",
                count - 1
            ));
        }
        Ok(ShardSpec { index, count })
    }

    /// This shard's points of a sweep of `total`.
    pub fn indices(&self, total: usize) -> Vec<usize> {
        (self.index..total).step_by(self.count).collect()
    }

    /// The partial result's file name.
    pub fn file_name(&self) -> String {
        format!("shard-{}-of-{}.jsonl", self.index, self.count)
    }
}

impl std::fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What makes shards parts of one sweep: everything that decides its points and their
/// results, and the scenario's name that sweep.json carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identity {
    /// The tdyn that ran it (another version may compute other figures).
    pub tdyn_version: String,
    /// The scenario as `tdyn sweep` names it (`--scenario`'s path as given, or the built-in).
    pub scenario: String,
    /// FNV-1a 64 of the scenario's text.
    pub scenario_hash: String,
    /// The `--set` arguments as given.
    pub sets: Vec<String>,
    /// `--sample`.
    pub sample: Option<usize>,
    /// `--seed`.
    pub seed: u64,
}

/// FNV-1a 64 as 16 hex digits: fixed by its definition, so the same on every machine and
/// with every Rust (the identity must match across a cluster's nodes).
pub fn fnv64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

impl Identity {
    /// The sweep id: the hash of every field.
    pub fn id(&self) -> String {
        let mut s = String::new();
        // Lengths before each text, so no two field lists give the same bytes.
        let mut field = |t: &str| {
            let _ = write!(s, "{}:{t};", t.len());
        };
        field(&self.tdyn_version);
        field(&self.scenario);
        field(&self.scenario_hash);
        for set in &self.sets {
            field(set);
        }
        field(&format!("{:?}", self.sample));
        field(&self.seed.to_string());
        fnv64(s.as_bytes())
    }

    /// The fields in which `other` differs from this, as words for a message.
    pub fn differences(&self, other: &Identity) -> Vec<String> {
        let mut d = Vec::new();
        if self.tdyn_version != other.tdyn_version {
            d.push(format!(
                "tdyn {} vs {}",
                other.tdyn_version, self.tdyn_version
            ));
        }
        if self.scenario != other.scenario {
            d.push(format!("scenario {} vs {}", other.scenario, self.scenario));
        }
        if self.scenario_hash != other.scenario_hash {
            d.push("the scenario's text".into());
        }
        if self.sets != other.sets {
            d.push(format!(
                "--set {} vs {}",
                other.sets.join(" "),
                self.sets.join(" ")
            ));
        }
        if self.sample != other.sample {
            d.push(format!("--sample {:?} vs {:?}", other.sample, self.sample));
        }
        if self.seed != other.seed {
            d.push(format!("--seed {} vs {}", other.seed, self.seed));
        }
        d
    }
}

/// The first line of a partial result.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    /// [`FORMAT`].
    pub format: u32,
    /// [`Identity::id`].
    pub sweep_id: String,
    /// What the id is made of.
    pub identity: Identity,
    /// This shard (from 0).
    pub shard: usize,
    /// Shards of the sweep.
    pub shards: usize,
    /// Points of the whole sweep.
    pub points_total: usize,
    /// Points of this shard.
    pub points_in_shard: usize,
    /// `--figure` (the heat map's figure; the merge draws with it).
    pub figure: Option<String>,
    /// The Slurm job that ran it (`<array job>_<task>` of an array task), if any.
    pub slurm_job: Option<String>,
    /// When the shard started (Unix seconds).
    pub started_unix_s: u64,
}

impl Header {
    /// The shard as `I/N`.
    pub fn spec(&self) -> ShardSpec {
        ShardSpec {
            index: self.shard,
            count: self.shards,
        }
    }
}

/// A value of a key, with its type (`1` and `1.0` are different cells of sweep.csv).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum ValueLine {
    Int(i64),
    Float(String),
    Bool(bool),
    Str(String),
}

/// The analysis's prediction of a point.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PredictionLine {
    stable: bool,
    margin: String,
    ke_bound_n_per_m: Option<String>,
}

/// One finished point.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PointLine {
    /// Its index in the sweep.
    pub point: usize,
    /// Seconds since the shard started (progress only).
    pub t_s: f64,
    values: Vec<ValueLine>,
    figures: Vec<(String, Option<String>)>,
    verdict: String,
    reason: Option<String>,
    prediction: Option<PredictionLine>,
    sim_s: String,
}

/// The end mark: the shard ran all its points.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Done {
    /// Points written.
    pub points: usize,
    /// Wall time of the shard's run [s].
    pub wall_s: f64,
    /// Simulated time of its points [s].
    pub sim_s: f64,
    /// Worker threads it ran on.
    pub jobs: usize,
}

/// One line of a partial result.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum Line {
    Header(Header),
    Point(PointLine),
    Done(Done),
}

/// A number as the text that parses back to the same bits (`NaN` and `inf` included).
fn f64_text(v: f64) -> String {
    format!("{v:?}")
}

fn f64_parse(s: &str, what: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .map_err(|_| format!("{what}: {s:?} is not a number"))
}

/// Every verdict, by name (the match makes a new verdict a compile error here, so that the
/// partial format learns it).
fn verdict_named(name: &str) -> Option<Verdict> {
    const ALL: [Verdict; 4] = [
        Verdict::Settled,
        Verdict::Diverged,
        Verdict::SafeMode,
        Verdict::Refused,
    ];
    let _every_verdict_is_listed = |v: Verdict| match v {
        Verdict::Settled | Verdict::Diverged | Verdict::SafeMode | Verdict::Refused => (),
    };
    ALL.into_iter().find(|v| v.name() == name)
}

impl PointLine {
    /// The line of point `i`'s result.
    pub fn new(i: usize, r: &PointResult, t_s: f64) -> PointLine {
        // Every field, so that a field added to PointResult is a compile error here.
        let PointResult {
            values,
            figures,
            verdict,
            reason,
            prediction,
            sim_s,
        } = r;
        PointLine {
            point: i,
            t_s,
            values: values
                .iter()
                .map(|v| match v {
                    Value::Int(i) => ValueLine::Int(*i),
                    Value::Float(f) => ValueLine::Float(f64_text(*f)),
                    Value::Bool(b) => ValueLine::Bool(*b),
                    Value::Str(s) => ValueLine::Str(s.clone()),
                })
                .collect(),
            figures: figures
                .iter()
                .map(|(n, v)| (n.clone(), v.map(f64_text)))
                .collect(),
            verdict: verdict.name().to_string(),
            reason: reason.clone(),
            prediction: prediction.map(|p| {
                let Prediction {
                    stable,
                    margin,
                    ke_bound_n_per_m,
                } = p;
                PredictionLine {
                    stable,
                    margin: f64_text(margin),
                    ke_bound_n_per_m: ke_bound_n_per_m.map(f64_text),
                }
            }),
            sim_s: f64_text(*sim_s),
        }
    }

    /// The result back, to the bit.
    pub fn result(&self) -> Result<PointResult, String> {
        let what = format!("point {}", self.point);
        Ok(PointResult {
            values: self
                .values
                .iter()
                .map(|v| {
                    Ok(match v {
                        ValueLine::Int(i) => Value::Int(*i),
                        ValueLine::Float(f) => Value::Float(f64_parse(f, &what)?),
                        ValueLine::Bool(b) => Value::Bool(*b),
                        ValueLine::Str(s) => Value::Str(s.clone()),
                    })
                })
                .collect::<Result<_, String>>()?,
            figures: self
                .figures
                .iter()
                .map(|(n, v)| {
                    Ok((
                        n.clone(),
                        v.as_deref().map(|v| f64_parse(v, &what)).transpose()?,
                    ))
                })
                .collect::<Result<_, String>>()?,
            verdict: verdict_named(&self.verdict)
                .ok_or(format!("{what}: unknown verdict {:?}", self.verdict))?,
            reason: self.reason.clone(),
            prediction: self
                .prediction
                .as_ref()
                .map(|p| {
                    Ok::<_, String>(Prediction {
                        stable: p.stable,
                        margin: f64_parse(&p.margin, &what)?,
                        ke_bound_n_per_m: p
                            .ke_bound_n_per_m
                            .as_deref()
                            .map(|v| f64_parse(v, &what))
                            .transpose()?,
                    })
                })
                .transpose()?,
            sim_s: f64_parse(&self.sim_s, &what)?,
        })
    }
}

/// The sweep's split, known before anything runs: which points this process runs and what
/// its partial result says about the sweep.
#[derive(Debug)]
pub struct Plan {
    /// `--shard`, if given.
    pub shard: Option<ShardSpec>,
    /// The sweep's identity.
    pub identity: Identity,
    /// Points of the whole sweep.
    pub total: usize,
    figure: Option<String>,
}

impl Plan {
    /// The plan of `args` over a sweep of `total` points of scenario `file` (text `text`).
    pub fn new(args: &SweepArgs, file: &str, text: &str, total: usize) -> Plan {
        Plan {
            shard: args.shard,
            identity: Identity {
                tdyn_version: env!("CARGO_PKG_VERSION").to_string(),
                scenario: file.to_string(),
                scenario_hash: fnv64(text.as_bytes()),
                sets: args.sets.clone(),
                sample: args.sample,
                seed: args.seed,
            },
            total,
            figure: args.figure.clone(),
        }
    }

    /// The points this process runs (every point without `--shard`).
    pub fn indices(&self) -> Vec<usize> {
        match self.shard {
            Some(s) => s.indices(self.total),
            None => (0..self.total).collect(),
        }
    }

    /// `--plan`: the points and the sweep's id, for a submit script (key=value words).
    pub fn outcome(&self) -> SweepOutcome {
        let mut text = format!("points={} sweep_id={}", self.total, self.identity.id());
        if let Some(s) = self.shard {
            let _ = write!(
                text,
                " shard={s} shard_points={} max_shard_points={}",
                s.indices(self.total).len(),
                self.total.div_ceil(s.count)
            );
        }
        text.push('\n');
        SweepOutcome { text, code: 0 }
    }

    /// With `--shard`: creates the partial result in `out_dir` (replacing an earlier one of
    /// the same shard) and writes its header.
    pub fn open(&self, out_dir: &Path) -> Result<Option<ShardWriter>> {
        let Some(spec) = self.shard else {
            return Ok(None);
        };
        let dir = out_dir.join(SHARDS_DIR);
        std::fs::create_dir_all(&dir)
            .map_err(|e| BadInput(format!("--out: cannot create {}: {e}", dir.display())))?;
        let path = dir.join(spec.file_name());
        let header = Header {
            format: FORMAT,
            sweep_id: self.identity.id(),
            identity: self.identity.clone(),
            shard: spec.index,
            shards: spec.count,
            points_total: self.total,
            points_in_shard: spec.indices(self.total).len(),
            figure: self.figure.clone(),
            // An array task as squeue names it (<array job>_<task>), else the job's id.
            slurm_job: match (
                std::env::var("SLURM_ARRAY_JOB_ID"),
                std::env::var("SLURM_ARRAY_TASK_ID"),
            ) {
                (Ok(a), Ok(t)) => Some(format!("{a}_{t}")),
                _ => std::env::var("SLURM_JOB_ID").ok(),
            },
            started_unix_s: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
        };
        let mut file = std::fs::File::create(&path)
            .map_err(|e| BadInput(format!("--out: cannot create {}: {e}", path.display())))?;
        file.write_all(line_text(&Line::Header(header.clone())).as_bytes())
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
        Ok(Some(ShardWriter {
            path,
            header,
            file: Mutex::new(file),
            error: Mutex::new(None),
            t0: Instant::now(),
        }))
    }
}

fn line_text(line: &Line) -> String {
    let mut s = serde_json::to_string(line).expect("a partial line is plain data");
    s.push('\n');
    s
}

/// An open partial result: the workers append each finished point.
#[derive(Debug)]
pub struct ShardWriter {
    path: PathBuf,
    header: Header,
    file: Mutex<std::fs::File>,
    error: Mutex<Option<String>>,
    t0: Instant,
}

impl ShardWriter {
    /// Appends point `i`'s result: one line in one write, so a reader (status, merge) sees
    /// whole lines, and a shard killed mid-write leaves at most one torn last line. The first
    /// write error is kept for [`ShardWriter::finish`].
    pub fn append(&self, i: usize, r: &PointResult) {
        let text = line_text(&Line::Point(PointLine::new(
            i,
            r,
            self.t0.elapsed().as_secs_f64(),
        )));
        let wrote = self
            .file
            .lock()
            .expect("no worker panics")
            .write_all(text.as_bytes());
        if let Err(e) = wrote {
            let mut first = self.error.lock().expect("no worker panics");
            first.get_or_insert(format!("cannot write {}: {e}", self.path.display()));
        }
    }

    /// Writes the end mark (unless the shard was interrupted) and says what the shard did.
    pub fn finish(
        self,
        finished: &[(usize, &PointResult)],
        interrupted: bool,
        wall_s: f64,
        jobs: usize,
    ) -> Result<SweepOutcome> {
        if let Some(e) = self.error.into_inner().expect("no worker panics") {
            anyhow::bail!("{e}");
        }
        let sim_s: f64 = finished.iter().map(|(_, r)| r.sim_s).sum();
        let h = &self.header;
        if !interrupted {
            let done = Line::Done(Done {
                points: finished.len(),
                wall_s,
                sim_s,
                jobs,
            });
            let mut file = self.file.into_inner().expect("no worker panics");
            file.write_all(line_text(&done).as_bytes())
                .and_then(|()| file.sync_all())
                .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", self.path.display()))?;
        }
        let counts = super::merge::verdict_counts(finished.iter().map(|(_, r)| *r));
        let mut text = format!(
            "\nShard {} of sweep {} ({} of {} points{}): {counts}\n",
            h.spec(),
            h.sweep_id,
            finished.len(),
            h.points_in_shard,
            if interrupted {
                ", stopped: the partial result has no end mark, rerun the shard"
            } else {
                ""
            },
        );
        let _ = writeln!(
            text,
            "  speed: {sim_s:.1} s simulated in {wall_s:.2} s wall on {jobs} worker(s): {:.0}x real time per worker, {:.3} s per point per worker",
            sim_s / wall_s / jobs as f64,
            wall_s * jobs as f64 / finished.len().max(1) as f64
        );
        let _ = writeln!(
            text,
            "  partial result: {} (join the shards with `tdyn sweep merge {}`)",
            self.path.display(),
            self.path
                .parent()
                .and_then(Path::parent)
                .unwrap_or(Path::new("."))
                .display()
        );
        Ok(SweepOutcome {
            text,
            code: if interrupted { EXIT_INTERRUPTED } else { 0 },
        })
    }
}

/// A partial result as read back.
#[derive(Debug, Clone)]
pub struct Partial {
    /// Its file.
    pub path: PathBuf,
    /// Its header.
    pub header: Header,
    /// The points it holds, in the order written.
    pub points: Vec<PointLine>,
    /// The end mark, if the shard finished.
    pub done: Option<Done>,
}

/// Reads a partial result. A last line without its newline is a write under way (or cut by a
/// kill) and is left out; any other line that does not parse is an error naming the line.
pub fn read_partial(path: &Path) -> Result<Partial, String> {
    let name = path.display();
    let text = std::fs::read_to_string(path).map_err(|e| format!("{name}: cannot read it: {e}"))?;
    let whole = text.rfind('\n').map_or("", |end| &text[..=end]);
    let mut lines = whole.lines().enumerate();
    let not_ours = || {
        format!(
            "{name}: not a partial result of `tdyn sweep --shard` (its first line is no shard header of format {FORMAT}): remove it from the folder"
        )
    };
    let header = match lines.next() {
        Some((_, l)) => match serde_json::from_str::<Line>(l) {
            Ok(Line::Header(h)) if h.format == FORMAT => h,
            _ => return Err(not_ours()),
        },
        None if text.is_empty() => {
            return Err(format!(
                "{name}: empty: the shard never started writing; rerun it"
            ));
        }
        None => return Err(not_ours()),
    };
    let mut points = Vec::new();
    let mut done = None;
    for (n, l) in lines {
        let at = || format!("{name} line {}", n + 1);
        if done.is_some() {
            return Err(format!("{}: a line after the end mark", at()));
        }
        match serde_json::from_str::<Line>(l) {
            Ok(Line::Point(p)) => points.push(p),
            Ok(Line::Done(d)) => done = Some(d),
            Ok(Line::Header(_)) => return Err(format!("{}: a second header", at())),
            Err(e) => return Err(format!("{}: not a point of a partial result: {e}", at())),
        }
    }
    Ok(Partial {
        path: path.to_path_buf(),
        header,
        points,
        done,
    })
}

/// Whether a file name is a partial result's (`shard-I-of-N.jsonl`).
fn is_partial_name(name: &str) -> bool {
    name.strip_prefix("shard-")
        .and_then(|r| r.strip_suffix(".jsonl"))
        .and_then(|r| r.split_once("-of-"))
        .is_some_and(|(i, n)| i.parse::<usize>().is_ok() && n.parse::<usize>().is_ok())
}

/// The partial results in `args`: a folder's `shards/` (a shard's `--out`), a folder of
/// partial files itself, or a partial file; sorted by path within each folder.
pub fn find_partials(args: &[PathBuf]) -> Result<Vec<PathBuf>, BadInput> {
    let mut out = Vec::new();
    for a in args {
        if a.is_file() {
            out.push(a.clone());
            continue;
        }
        if !a.is_dir() {
            return Err(BadInput(format!(
                "{}: no such folder (give the --out folder of the shards)",
                a.display()
            )));
        }
        let sub = a.join(SHARDS_DIR);
        let dir = if sub.is_dir() { sub } else { a.clone() };
        let entries = std::fs::read_dir(&dir)
            .map_err(|e| BadInput(format!("{}: cannot read it: {e}", dir.display())))?;
        let mut found: Vec<PathBuf> = entries
            .flatten()
            .filter(|e| is_partial_name(&e.file_name().to_string_lossy()))
            .map(|e| e.path())
            .collect();
        if found.is_empty() {
            return Err(BadInput(format!(
                "{}: no partial results (shards/shard-I-of-N.jsonl) in it: run the shards with `tdyn sweep ... --shard I/N --out {}` first",
                a.display(),
                a.display()
            )));
        }
        found.sort();
        out.extend(found);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shard_specs_parse_and_split_every_point_once() {
        let s = ShardSpec::parse("1/3").unwrap();
        assert_eq!(s.indices(8), vec![1, 4, 7]);
        assert_eq!(s.file_name(), "shard-1-of-3.jsonl");
        let mut all: Vec<usize> = (0..3)
            .flat_map(|i| ShardSpec { index: i, count: 3 }.indices(8))
            .collect();
        all.sort_unstable();
        assert_eq!(all, (0..8).collect::<Vec<_>>());
        assert_eq!(
            ShardSpec::parse("5/8").unwrap().indices(3),
            Vec::<usize>::new()
        );
        for (bad, part) in [
            ("4/4", "numbered from 0"),
            ("1/0", "1 to"),
            ("1", "expected I/N"),
            ("a/4", "expected I/N"),
            ("-1/4", "expected I/N"),
        ] {
            let e = ShardSpec::parse(bad).unwrap_err();
            assert!(e.contains(part), "{bad}: {e}");
        }
    }

    #[test]
    fn a_point_survives_its_line_to_the_bit() {
        let r = PointResult {
            values: vec![
                Value::Float(0.1 + 0.2),
                Value::Int(3),
                Value::Str("zoh, \"x\"".into()),
                Value::Bool(true),
                Value::Float(1e-300),
            ],
            figures: vec![
                ("b".into(), Some(std::f64::consts::PI * 1e7)),
                ("a".into(), None),
                ("c".into(), Some(-0.0)),
                ("d".into(), Some(f64::INFINITY)),
            ],
            verdict: Verdict::Diverged,
            reason: Some("it, grew".into()),
            prediction: Some(Prediction {
                stable: false,
                margin: f64::NAN,
                ke_bound_n_per_m: Some(6.382_913_456_123e6),
            }),
            sim_s: 5.999_999_999_999,
        };
        let text = line_text(&Line::Point(PointLine::new(7, &r, 1.5)));
        let Line::Point(p) = serde_json::from_str::<Line>(&text).unwrap() else {
            panic!("{text}");
        };
        let back = p.result().unwrap();
        assert_eq!(p.point, 7);
        assert_eq!(back.values, r.values);
        assert_eq!(back.figures.len(), 4);
        for ((n, v), (m, w)) in back.figures.iter().zip(&r.figures) {
            assert_eq!(n, m);
            assert_eq!(v.map(f64::to_bits), w.map(f64::to_bits), "{n}");
        }
        assert_eq!(back.verdict, r.verdict);
        assert_eq!(back.reason, r.reason);
        let (p, q) = (back.prediction.unwrap(), r.prediction.unwrap());
        assert_eq!(p.margin.to_bits(), q.margin.to_bits());
        assert_eq!(p.ke_bound_n_per_m, q.ke_bound_n_per_m);
        assert_eq!(back.sim_s.to_bits(), r.sim_s.to_bits());
    }

    #[test]
    fn the_sweep_id_changes_with_every_part_of_the_identity() {
        let base = Identity {
            tdyn_version: "1".into(),
            scenario: "s.toml".into(),
            scenario_hash: fnv64(b"x"),
            sets: vec!["a.b=1,2".into()],
            sample: None,
            seed: 1,
        };
        let mut others = vec![base.clone(); 6];
        others[0].tdyn_version = "2".into();
        others[1].scenario = "t.toml".into();
        others[2].scenario_hash = fnv64(b"y");
        others[3].sets = vec!["a.b=1,3".into()];
        others[4].sample = Some(2);
        others[5].seed = 2;
        for o in &others {
            assert_ne!(o.id(), base.id(), "{o:?}");
            assert_eq!(base.differences(o).len(), 1, "{o:?}");
        }
        assert_eq!(base.id(), base.clone().id());
        // FNV-1a 64's published test vector.
        assert_eq!(fnv64(b"a"), "af63dc4c8601ec8c");
    }
}
