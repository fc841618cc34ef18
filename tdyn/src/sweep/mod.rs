//! `tdyn sweep`: a grid (or a seeded random sample) over any scenario keys, every point run in
//! lockstep on the controller's and the plant's own code ([`point`]), beside the analysis's
//! prediction for the same point ([`predict`]); sweep.csv, sweep.json and the pictures
//! ([`plot`]).
//!
//! Speed: the points run on `--jobs` worker threads (default: every core). A point costs its
//! configuration's parse and check and the loop itself; there is no process, bus or file per
//! point. Results are kept by point index, so the outputs are the same bytes whatever
//! `--jobs` is and whichever worker ran which point.
//!
//! Beyond one machine: `--shard I/N` runs one shard and writes a partial result ([`shard`]),
//! `tdyn sweep merge` joins the shards into the same files ([`merge`]), `tdyn sweep status`
//! counts their finished points ([`status`]); deploy/slurm/ runs them as a Slurm job array.

pub mod merge;
pub mod plot;
pub mod point;
pub mod predict;
pub mod shard;
pub mod spec;
pub mod status;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use tdyn_controller::Validated;
use tdyn_launch::BadInput;
use tdyn_plant_sim::config::ValidatedPlant;

use crate::report::RunKind;
use crate::scenario;
use point::Verdict;
use predict::Prediction;
use spec::{SetSpec, Value};

/// Arguments of `tdyn sweep`.
#[derive(Debug, Args, Clone)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    /// `merge` or `status` of a sharded sweep.
    #[command(subcommand)]
    pub command: Option<shard::SweepCmd>,
    /// Scenario file (default: the paper scenario, built in).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// A key of the scenario file and its values: KEY=a,b,c (a list), KEY=a..b:n (n points,
    /// linear) or KEY=a..b:n:log. KEY is a dotted path (plant.environment.stiffness_n_per_m);
    /// an array key gets the value in every element, KEY[i] in element i. Repeat for a grid.
    #[arg(long = "set", value_name = "KEY=VALUES", required = true)]
    pub sets: Vec<String>,
    /// Output folder (default: out/sweep-<scenario name>/): sweep.csv, sweep.json and the
    /// pictures are written into it (replacing the files of an earlier sweep).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Instead of the grid, this many points drawn at random from the keys' ranges (uniform,
    /// or uniform in the logarithm for a log range; a list's values with equal chance).
    #[arg(long)]
    pub sample: Option<usize>,
    /// Seed of --sample (the same seed draws the same points).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The figure of the two-key heat map (a column of sweep.csv; default:
    /// slope_worst_error_n, or the first figure).
    #[arg(long)]
    pub figure: Option<String>,
    /// Also write each point's run.csv (as `tdyn run` writes it) into points/<index>/.
    #[arg(long)]
    pub keep_runs: bool,
    /// Print no progress line.
    #[arg(long)]
    pub quiet: bool,
    /// Run only shard I of N (I from 0): the points i with i % N == I, written as a partial
    /// result into <out>/shards/ for `tdyn sweep merge` (docs/slurm.md).
    #[arg(long, value_name = "I/N", value_parser = shard::ShardSpec::parse)]
    pub shard: Option<shard::ShardSpec>,
    /// Run nothing: print the number of points (and --shard's share) and the sweep's id.
    #[arg(long)]
    pub plan: bool,
}

/// Exit code of a sweep stopped by ctrl-c (it still writes the points that finished).
pub const EXIT_INTERRUPTED: u8 = 130;

/// A settled force error beyond this fraction of `|f_d|` marks a run as diverged.
pub const UNSETTLED_REL: f64 = 0.5;

/// One point's result.
#[derive(Debug, Clone)]
pub struct PointResult {
    /// The keys' values.
    pub values: Vec<Value>,
    /// The figures of the run's result table, by name (`None`: not defined for this run).
    pub figures: Vec<(String, Option<f64>)>,
    /// How the run went.
    pub verdict: Verdict,
    /// Why it did not settle.
    pub reason: Option<String>,
    /// The analysis's prediction (`None` where it has none).
    pub prediction: Option<Prediction>,
    /// Simulated seconds.
    pub sim_s: f64,
}

impl PointResult {
    /// A point the plant's or the controller's configuration checks refuse, with their message.
    fn refused(values: Vec<Value>, reason: String) -> PointResult {
        PointResult {
            values,
            figures: Vec::new(),
            verdict: Verdict::Refused,
            reason: Some(reason),
            prediction: None,
            sim_s: 0.0,
        }
    }
}

/// What the sweep printed at the end, and its exit code.
#[derive(Debug)]
pub struct SweepOutcome {
    /// Lines for stdout.
    pub text: String,
    /// 0, or [`EXIT_INTERRUPTED`].
    pub code: u8,
}

/// A point's text with `--set` values written in, plus the sweep's fixed lockstep timing.
fn point_text(base: &toml::Table, sets: &[SetSpec], values: &[Value]) -> Result<String, String> {
    let mut doc = base.clone();
    for (s, v) in sets.iter().zip(values) {
        spec::apply(&mut doc, s, v)?;
    }
    toml::to_string(&doc).map_err(|e| format!("cannot write the scenario back: {e}"))
}

/// The sweep always runs in lockstep with a state tick: say so in the file, so that the
/// controller's start-up check judges the timing that runs (no timing delay).
fn lockstep_base(doc: &mut toml::Table) {
    if let Some(p) = doc.get_mut("plant").and_then(toml::Value::as_table_mut) {
        p.insert("clock".into(), "lockstep".into());
    }
    if let Some(c) = doc
        .get_mut("controller")
        .and_then(toml::Value::as_table_mut)
    {
        c.insert("tick".into(), "state".into());
    }
}

/// Parses a point's text as both sides read it (unknown keys, wrong types), without the
/// checks of the values.
fn parse_both(file: &str, text: &str) -> Result<(), tdyn_controller::ConfigError> {
    tdyn_scenario::parse_toml::<tdyn_controller::config::schema::ControllerFile>(file, text)?;
    tdyn_scenario::parse_toml::<tdyn_plant_sim::config::PlantFile>(file, text)?;
    Ok(())
}

/// Both sides' configurations of a point, or why the start-up check refuses it (with the
/// configurations as they would be without the check, for the prediction).
type Configured = Result<(Validated, ValidatedPlant), (String, (Validated, ValidatedPlant))>;

/// Both sides' configurations of a point, or why it cannot run: `Err(BadInput)` for a
/// configuration the scenario's own checks refuse (named by the key), `Ok(Err(..))` for one
/// only the start-up stability check refuses (a verdict).
fn configure(file: &str, text: &str) -> Result<Configured, String> {
    let plant = ValidatedPlant::from_text(file, text).map_err(|e| e.to_string())?;
    match Validated::from_text(file, text) {
        Ok(c) => Ok(Ok((c, plant))),
        Err(e) => {
            // Refused by the stability check alone if it passes without it.
            let mut doc: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
            if let Some(c) = doc
                .get_mut("controller")
                .and_then(toml::Value::as_table_mut)
            {
                c.insert("allow_unstable".into(), true.into());
            }
            let lenient = toml::to_string(&doc).map_err(|e| e.to_string())?;
            match Validated::from_text(file, &lenient) {
                Ok(c) => Ok(Err((e.to_string(), (c, plant)))),
                Err(_) => Err(e.to_string()),
            }
        }
    }
}

/// Numeric leaves of a JSON object as (dotted name, value).
fn flatten(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, Option<f64>)>) {
    if let serde_json::Value::Object(m) = v {
        for (k, x) in m {
            let name = format!("{prefix}{k}");
            match x {
                serde_json::Value::Number(n) => out.push((name, n.as_f64())),
                serde_json::Value::Null => out.push((name, None)),
                serde_json::Value::Object(_) => flatten(&format!("{name}."), x, out),
                _ => {}
            }
        }
    }
}

/// Runs one point from its text.
fn run_point(
    file: &str,
    text: &str,
    values: Vec<Value>,
    keep: Option<&Path>,
) -> Result<PointResult, String> {
    let (ctrl, plant) = match configure(file, text)? {
        Ok(p) => p,
        Err((why, (ctrl, plant))) => {
            return Ok(PointResult {
                values,
                figures: vec![("substeps".into(), Some(f64::from(plant.substeps)))],
                verdict: Verdict::Refused,
                reason: Some(why),
                prediction: predict::predict(&ctrl, &plant)?,
                sim_s: 0.0,
            });
        }
    };
    let prediction = predict::predict(&ctrl, &plant)?;
    let ran = point::run(&ctrl, &plant)?;
    let mut figures = Vec::new();
    if ran.verdict != Verdict::Refused {
        let kind = RunKind::of(&ctrl, &plant);
        if let Some(dir) = keep {
            std::fs::create_dir_all(dir)
                .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
            kind.write_csv(&ran.record, &dir.join("run.csv"))
                .map_err(|e| format!("cannot write {}/run.csv: {e}", dir.display()))?;
        }
        let (physics, arm) = kind.figures(&ran.record);
        if let Some(p) = physics {
            flatten(
                "",
                &serde_json::to_value(p).unwrap_or_default(),
                &mut figures,
            );
        }
        if let Some(a) = arm {
            flatten(
                "arm.",
                &serde_json::to_value(a).unwrap_or_default(),
                &mut figures,
            );
        }
        figures.push((
            "safe_entries".into(),
            Some(ran.record.summary.safe_entries as f64),
        ));
    }
    // The RK4 substeps the point ran with (`plant.substeps = "auto"` picks them per point).
    figures.push(("substeps".into(), Some(f64::from(plant.substeps))));
    let (mut verdict, mut reason) = (ran.verdict, ran.reason);
    // An unstable contact loop need not leave the watchdog's envelope: with a delay it grows
    // until the tip bounces off the surface, and the unilateral contact and the torque rate
    // limit then bound it at 100-300 N (tests/tests/stability.rs). A force that never settles
    // to within half of f_d where the task holds it is that oscillation.
    if verdict == Verdict::Settled
        && let Some((name, rel)) = figures
            .iter()
            .filter(|(n, _)| {
                n.ends_with("settled_error_before_rel") || n.ends_with("settled_error_after_rel")
            })
            .filter_map(|(n, v)| Some((n, (*v)?)))
            .find(|(_, v)| *v > UNSETTLED_REL)
    {
        verdict = Verdict::Diverged;
        reason = Some(format!(
            "the contact force never settled: {name} = {rel:.3} (beyond {UNSETTLED_REL} of f_d): a sustained oscillation"
        ));
    }
    Ok(PointResult {
        values,
        figures,
        verdict,
        reason,
        prediction,
        sim_s: ran.record.rows.len() as f64 * ran.record.period_s,
    })
}

/// Runs `tdyn sweep`. `stop` is the ctrl-c flag.
pub fn run(args: &SweepArgs, stop: Arc<AtomicBool>) -> Result<SweepOutcome> {
    if let Some(c) = &args.command {
        return c.run();
    }
    let t0 = Instant::now();
    let (file, text) = scenario::read(args.scenario.as_deref())?;
    let sets: Vec<SetSpec> = args
        .sets
        .iter()
        .map(|s| spec::parse_set(s))
        .collect::<Result<_, _>>()?;
    for (i, s) in sets.iter().enumerate() {
        if sets[..i].iter().any(|o| o.key == s.key) {
            return Err(BadInput(format!("--set {}: the key is given twice", s.key)).into());
        }
    }
    let jobs = match args.jobs {
        Some(0) => return Err(BadInput("--jobs must be 1 or more".into()).into()),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let sample = match args.sample {
        Some(0) => return Err(BadInput("--sample must be 1 or more points".into()).into()),
        Some(n) if n > spec::MAX_POINTS => {
            return Err(BadInput(format!("--sample: at most {} points", spec::MAX_POINTS)).into());
        }
        Some(n) => Some((n, args.seed)),
        None => None,
    };
    let mut base: toml::Table =
        toml::from_str(&text).map_err(|e| BadInput(format!("{file}: {e}")))?;
    lockstep_base(&mut base);
    // Each key alone, with each of its grid's values: an unknown key or a wrong type is named
    // here by the scenario's own parse message, before anything runs. (Values the checks
    // refuse, which may depend on other keys, are found at their point.)
    for s in &sets {
        for v in s.values.grid() {
            let t = point_text(&base, std::slice::from_ref(s), std::slice::from_ref(&v))
                .map_err(|m| BadInput(format!("--set {}: {m}", s.key)))?;
            parse_both(&file, &t).map_err(|e| BadInput(format!("--set {}: {e}", s.key)))?;
        }
    }
    let points = spec::points(&sets, sample)?;
    let plan = shard::Plan::new(args, &file, &text, points.len());
    if args.plan {
        return Ok(plan.outcome());
    }
    let todo = plan.indices();
    let out_dir = match &args.out {
        Some(p) => p.clone(),
        None => {
            let name = base
                .get("scenario")
                .and_then(|s| s.get("name"))
                .and_then(toml::Value::as_str)
                .unwrap_or("scenario");
            PathBuf::from("out").join(format!("sweep-{name}"))
        }
    };
    std::fs::create_dir_all(&out_dir).map_err(|e| {
        BadInput(format!(
            "--out {}: cannot create it: {e}",
            out_dir.display()
        ))
    })?;

    let partial = plan.open(&out_dir)?;
    let n = todo.len();
    let results: Mutex<Vec<Option<PointResult>>> = Mutex::new(vec![None; points.len()]);
    let failure: Mutex<Option<(usize, String)>> = Mutex::new(None);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let refused = AtomicUsize::new(0);
    let keep = args.keep_runs.then(|| out_dir.join("points"));
    std::thread::scope(|s| {
        for _ in 0..jobs.min(n) {
            s.spawn(|| {
                loop {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let Some(&i) = todo.get(next.fetch_add(1, Ordering::Relaxed)) else {
                        break;
                    };
                    let dir = keep.as_ref().map(|d| d.join(format!("{i:04}")));
                    let r = point_text(&base, &sets, &points[i])
                        .and_then(|t| run_point(&file, &t, points[i].clone(), dir.as_deref()));
                    // A point the plant or the controller refuses is a row with its reason; the
                    // sweep goes on (it fails only when every point is refused so).
                    let r = r.unwrap_or_else(|m| {
                        let mut f = failure.lock().expect("no worker panics");
                        if f.as_ref().is_none_or(|(j, _)| i < *j) {
                            *f = Some((i, m.clone()));
                        }
                        refused.fetch_add(1, Ordering::Relaxed);
                        PointResult::refused(points[i].clone(), m)
                    });
                    if let Some(p) = &partial {
                        p.append(i, &r);
                    }
                    results.lock().expect("no worker panics")[i] = Some(r);
                    done.fetch_add(1, Ordering::Relaxed);
                }
            });
        }
        let mut last = Instant::now();
        let bar = crate::console::Progress::start(args.quiet);
        while done.load(Ordering::Relaxed) < n && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(2));
            if bar.shown() && last.elapsed() > Duration::from_millis(250) {
                bar.set(|| {
                    format!(
                        "sweep: {} of {n} points, wall {:.1} s",
                        done.load(Ordering::Relaxed),
                        t0.elapsed().as_secs_f64()
                    )
                });
                last = Instant::now();
            }
        }
        if stop.load(Ordering::Relaxed) {
            crate::console::line(
                "stopping: finishing the points under way, then writing what finished ...",
            );
        }
        bar.finish();
    });
    if !args.quiet {
        crate::console::line(&format!(
            "  sweep: {} of {n} points, wall {:.1} s",
            done.load(Ordering::Relaxed),
            t0.elapsed().as_secs_f64()
        ));
    }
    if let Some((i, m)) = failure.into_inner().expect("no worker panics")
        && refused.load(Ordering::Relaxed) == n
    {
        let desc = sets
            .iter()
            .zip(&points[i])
            .map(|(s, v)| format!("{}={}", s.key, v.text()))
            .collect::<Vec<_>>()
            .join(" ");
        return Err(BadInput(format!("point {i} ({desc}): {m}")).into());
    }
    let results: Vec<Option<PointResult>> = results.into_inner().expect("no worker panics");
    let finished: Vec<(usize, &PointResult)> = results
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.as_ref().map(|r| (i, r)))
        .collect();
    let interrupted = finished.len() < n;
    let wall_s = t0.elapsed().as_secs_f64();
    if let Some(p) = partial {
        return p.finish(&finished, interrupted, wall_s, jobs.min(n.max(1)));
    }
    let table = Table::new(&sets, &finished);
    let csv = table.csv();
    write(&out_dir.join("sweep.csv"), csv.as_bytes())?;
    let json = table.json(&file, interrupted, n);
    write(
        &out_dir.join("sweep.json"),
        serde_json::to_string_pretty(&json)?.as_bytes(),
    )?;
    let pictures = plot::pictures(&table, args.figure.as_deref(), &out_dir);
    let mut text = String::new();
    let sim_s: f64 = finished.iter().map(|(_, r)| r.sim_s).sum();
    let counts = |v: Verdict| finished.iter().filter(|(_, r)| r.verdict == v).count();
    let _ = writeln!(
        text,
        "\nSweep of {} ({} of {n} points{}): {} settled, {} diverged, {} safe-mode, {} refused",
        file,
        finished.len(),
        if interrupted {
            ", stopped by ctrl-c"
        } else {
            ""
        },
        counts(Verdict::Settled),
        counts(Verdict::Diverged),
        counts(Verdict::SafeMode),
        counts(Verdict::Refused),
    );
    let agree = finished
        .iter()
        .filter_map(|(_, r)| {
            let p = r.prediction?;
            (r.verdict != Verdict::Refused).then_some(p.stable == (r.verdict == Verdict::Settled))
        })
        .collect::<Vec<_>>();
    if !agree.is_empty() {
        let _ = writeln!(
            text,
            "  prediction (stable or not) agrees with the run at {} of {} points that ran",
            agree.iter().filter(|a| **a).count(),
            agree.len()
        );
    }
    text.push_str(&table.bounds_text());
    let _ = writeln!(
        text,
        "  speed: {:.1} s simulated in {wall_s:.2} s wall on {jobs} worker(s): {:.0}x real time, {:.0}x per worker ({:.1} points/s)",
        sim_s,
        sim_s / wall_s,
        sim_s / wall_s / jobs.min(n.max(1)) as f64,
        finished.len() as f64 / wall_s
    );
    files_line(&mut text, &out_dir, pictures);
    Ok(SweepOutcome {
        text,
        code: if interrupted { EXIT_INTERRUPTED } else { 0 },
    })
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("cannot write {}", path.display()))
}

/// The finished points as columns.
#[derive(Debug)]
pub struct Table<'a> {
    /// The keys.
    pub sets: &'a [SetSpec],
    /// The points that finished, with their index.
    pub rows: &'a [(usize, &'a PointResult)],
    /// Figure columns, in the order first seen.
    pub figures: Vec<String>,
}

fn num(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v}"))
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

impl<'a> Table<'a> {
    fn new(sets: &'a [SetSpec], rows: &'a [(usize, &'a PointResult)]) -> Table<'a> {
        let mut figures: Vec<String> = Vec::new();
        for (_, r) in rows {
            for (name, _) in &r.figures {
                if !figures.contains(name) {
                    figures.push(name.clone());
                }
            }
        }
        Table {
            sets,
            rows,
            figures,
        }
    }

    /// A point's figure by name.
    pub fn figure(r: &PointResult, name: &str) -> Option<f64> {
        r.figures
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, v)| *v)
    }

    fn csv(&self) -> String {
        let mut head = vec!["point".to_string()];
        head.extend(self.sets.iter().map(|s| s.key.clone()));
        head.extend(self.figures.iter().cloned());
        head.extend(
            [
                "verdict",
                "reason",
                "predicted_stable",
                "predicted_margin",
                "predicted_ke_bound_n_per_m",
            ]
            .map(String::from),
        );
        let mut out = head
            .iter()
            .map(|h| csv_field(h))
            .collect::<Vec<_>>()
            .join(",");
        out.push('\n');
        for (i, r) in self.rows {
            let mut f = vec![i.to_string()];
            f.extend(r.values.iter().map(|v| csv_field(&v.text())));
            f.extend(self.figures.iter().map(|n| num(Self::figure(r, n))));
            f.push(r.verdict.name().to_string());
            f.push(csv_field(r.reason.as_deref().unwrap_or("")));
            match &r.prediction {
                Some(p) => {
                    f.push(p.stable.to_string());
                    f.push(num(Some(p.margin)));
                    f.push(num(p.ke_bound_n_per_m));
                }
                None => f.extend([String::new(), String::new(), String::new()]),
            }
            out.push_str(&f.join(","));
            out.push('\n');
        }
        out
    }

    fn json(&self, file: &str, interrupted: bool, total: usize) -> serde_json::Value {
        let points: Vec<serde_json::Value> = self
            .rows
            .iter()
            .map(|(i, r)| {
                let values: serde_json::Map<String, serde_json::Value> = self
                    .sets
                    .iter()
                    .zip(&r.values)
                    .map(|(s, v)| (s.key.clone(), v.json()))
                    .collect();
                let figures: serde_json::Map<String, serde_json::Value> = r
                    .figures
                    .iter()
                    .map(|(n, v)| (n.clone(), serde_json::json!(v)))
                    .collect();
                serde_json::json!({
                    "point": i,
                    "values": values,
                    "figures": figures,
                    "verdict": r.verdict.name(),
                    "reason": r.reason,
                    "prediction": r.prediction.map(|p| serde_json::json!({
                        "stable": p.stable,
                        "margin": p.margin,
                        "ke_bound_n_per_m": p.ke_bound_n_per_m,
                    })),
                })
            })
            .collect();
        serde_json::json!({
            "scenario": file,
            "keys": self.sets.iter().map(|s| s.key.clone()).collect::<Vec<_>>(),
            "points_total": total,
            "interrupted": interrupted,
            "points": points,
        })
    }

    /// For each value of the other keys: the last point of the first key the analysis
    /// predicts stable, and the first that did not settle (the first key's values in order).
    fn bounds_text(&self) -> String {
        let Some(first) = self.sets.first() else {
            return String::new();
        };
        let mut groups: Vec<(Vec<Value>, Vec<&PointResult>)> = Vec::new();
        for (_, r) in self.rows {
            let rest = r.values[1..].to_vec();
            match groups.iter_mut().find(|(k, _)| *k == rest) {
                Some((_, g)) => g.push(r),
                None => groups.push((rest, vec![r])),
            }
        }
        let mut out = String::new();
        for (rest, mut g) in groups {
            g.sort_by(|a, b| {
                let (x, y) = (a.values[0].as_f64(), b.values[0].as_f64());
                x.partial_cmp(&y).unwrap_or(std::cmp::Ordering::Equal)
            });
            let last_stable = g
                .iter()
                .take_while(|r| r.prediction.is_some_and(|p| p.stable))
                .last()
                .map(|r| r.values[0].text());
            let first_bad = g
                .iter()
                .find(|r| r.verdict != Verdict::Settled)
                .map(|r| format!("{} ({})", r.values[0].text(), r.verdict.name()));
            let bound = g
                .first()
                .and_then(|r| r.prediction)
                .and_then(|p| p.ke_bound_n_per_m);
            let label = self.sets[1..]
                .iter()
                .zip(&rest)
                .map(|(s, v)| format!("{}={}", s.key, v.text()))
                .collect::<Vec<_>>()
                .join(" ");
            let _ = writeln!(
                out,
                "  {}predicted stable up to {} = {}{}; first run not settled at {}",
                if label.is_empty() {
                    String::new()
                } else {
                    format!("{label}: ")
                },
                first.key,
                last_stable.unwrap_or_else(|| "(none)".into()),
                bound.map_or(String::new(), |b| format!(
                    " (analysis's K_E bound {b:.3e} N/m)"
                )),
                first_bad.unwrap_or_else(|| "(none: all settled)".into()),
            );
        }
        out
    }
}

/// The closing `files:` line of a sweep's text: sweep.csv, sweep.json and the pictures, under
/// `out_dir` (one run and a merge of shards print the same).
fn files_line(text: &mut String, out_dir: &Path, pictures: Vec<String>) {
    let d = out_dir.display();
    let files = ["sweep.csv".to_string(), "sweep.json".to_string()]
        .into_iter()
        .chain(pictures)
        .map(|f| format!("{d}/{f}"))
        .collect::<Vec<_>>();
    let _ = writeln!(text, "  files: {}", files.join(", "));
}
