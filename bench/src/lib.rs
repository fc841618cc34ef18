//! `tdyn bench`: how good is the 1 kHz loop on this machine, next to the floor the
//! operating system allows (SPEC section 5).
//!
//! One run, one machine, in this order:
//! 1. machine facts ([`machine`]);
//! 2. cyclictest at the loop's interval and priority ([`cyclictest`]) and the real loop
//!    (controller and plant-sim processes through [`tdyn_launch::Pair`], [`real_loop`]),
//!    alternating in short slices (cyclictest, loop, cyclictest, loop, ...), so that both
//!    meet the same host over the same minutes and the tail ratio can be given with its
//!    spread over the slices;
//! 3. the transport alone: two-process round trips over iceoryx2 (event and busy-poll), a
//!    Unix datagram socket and UDP on loopback ([`transport`]);
//! 4. with `--load`, 2-3 again under `stress-ng` ([`stress`]).
//!
//! Then [`report`] prints the tables and writes `bench.json` and the latency PNGs; [`dist`]
//! holds the distribution arithmetic (merging slices). The steal column of `/proc/stat` is
//! read around every measurement; on a VM the report says that the figures measure the host.
//!
//! ctrl-c (the `stop` flag) ends the current measurement at once; the report is still
//! written with what was measured, and the run returns [`Interrupted`].
#![warn(missing_docs)]

pub mod cyclictest;
pub mod dist;
pub mod law_part;
pub mod machine;
pub mod modes;
pub mod procfs;
pub mod real_loop;
pub mod recorder_part;
pub mod report;
pub mod stress;
pub mod transport;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tdyn_launch::{BadInput, Binaries, Interrupted};

pub use modes::LoopMode;
pub use real_loop::LoopFigures;
pub use transport::{ECHO_SUBCOMMAND, EchoArgs, echo_main};

use machine::{StealMeter, StealSum};
use report::{PartReport, Row, SliceReport};
use transport::{Transport, TransportRequest};

/// The loop's period [us]: the 1 kHz of SPEC section 5. cyclictest runs at the same interval.
pub const INTERVAL_US: u64 = 1000;

/// cyclictest's histogram range [us] (1 us buckets). Maxima over 20 ms were seen on a VM;
/// anything beyond counts as an overflow and reads as the maximum.
const CYCLICTEST_HISTOGRAM_MAX_US: u64 = 100_000;

/// What releases the controller's cycles in the real loop (the controller's own setting).
pub use tdyn_controller::Tick;

/// `tdyn bench [--duration S] [--slices N] [--load] [--modes M,M,...] [--out DIR]`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Seconds of cyclictest and seconds of the real loop per part (split into slices), and
    /// of all transports together.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub duration: u64,
    /// Number of slices cyclictest and the loop alternate in [default: slices of 2 s up to
    /// 10 s, then of about 5 s; at least 5 from 10 s on]. Each slice is at least 1 s.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub slices: Option<u64>,
    /// Run everything a second time under stress-ng CPU and memory load.
    #[arg(long)]
    pub load: bool,
    /// The real loop's modes, each `tick` or `tick+wait` (ticks: state, timer, locked; waits:
    /// sleep, hybrid, spin): each slice runs cyclictest, then every mode for the slice's
    /// length [default: state,locked,locked+hybrid,state+spin,timer].
    #[arg(long, value_delimiter = ',', conflicts_with = "tick")]
    pub modes: Vec<LoopMode>,
    /// Only this tick, sleeping (the same as `--modes <tick>`).
    #[arg(long)]
    pub tick: Option<Tick>,
    /// Directory for bench.json, the latency PNGs and the loop's logs (created if missing).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// SCHED_FIFO priority of the loop, cyclictest and the blocking transports.
    #[arg(long, default_value_t = 80, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub priority: i32,
    /// Leave out the real loop (debugging).
    #[arg(long)]
    pub skip_loop: bool,
    /// Leave out cyclictest (debugging).
    #[arg(long)]
    pub skip_cyclictest: bool,
    /// Leave out the transport round trips (debugging).
    #[arg(long)]
    pub skip_transports: bool,
    /// Untimed round trips per transport before the timed ones.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(0..=10_000_000))]
    pub warmup: u64,
    /// Timed round trips per transport [default: as many as fit in a quarter of --duration].
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub round_trips: Option<u64>,
    /// Also run the recorder part: the loop in the same slices once without and once with a
    /// `tdyn record` process on its topics, the wake-up latency of both side by side, and what
    /// the recorder wrote and cost (recorder.json). Add --skip-cyclictest --skip-loop
    /// --skip-transports to run this part alone.
    #[arg(long)]
    pub recorder: bool,
}

impl BenchArgs {
    /// The loop's modes this run compares.
    pub fn modes(&self) -> Vec<LoopMode> {
        match (self.tick, self.modes.is_empty()) {
            (Some(t), _) => vec![LoopMode::new(t, tdyn_rt::WaitMode::Sleep)],
            (None, true) => LoopMode::DEFAULT.to_vec(),
            (None, false) => self.modes.clone(),
        }
    }
}

/// The default number of slices for `duration_s`: slices of 2 s up to 10 s (one slice
/// below 2 s), then at least 5 slices of at most about 5 s, so that the spread has enough
/// slices and the start-up of each loop run stays small next to its length.
pub fn default_slices(duration_s: u64) -> u64 {
    if duration_s >= 10 {
        (duration_s / 5).max(5)
    } else {
        (duration_s / 2).max(1)
    }
}

/// The lengths of the slices [s]: `--slices` (or the default) whole seconds adding up to
/// `--duration`, the longer ones first.
pub fn slice_plan(duration_s: u64, slices: Option<u64>) -> Result<Vec<u64>, BadInput> {
    let n = slices.unwrap_or_else(|| default_slices(duration_s));
    if n == 0 || n > duration_s {
        return Err(BadInput(format!(
            "--slices {n} with --duration {duration_s}: each slice needs at least 1 s of cyclictest and 1 s of the loop; use --slices 1 to {duration_s}, or a longer --duration"
        )));
    }
    let base = duration_s / n;
    let extra = duration_s % n;
    Ok((0..n).map(|i| base + u64::from(i < extra)).collect())
}

/// Runs the benchmark, prints the table and writes `bench.json` and the PNGs into
/// `args.out`. A measurement that fails is reported as failed and the others still run; the
/// function then returns an error naming the failed ones (after writing the report). When
/// `stop` is set, the current measurement ends, the report is written with what was
/// measured, and the result is [`Interrupted`].
pub fn run(args: &BenchArgs, stop: Arc<AtomicBool>) -> anyhow::Result<()> {
    let plan = slice_plan(args.duration, args.slices)?;
    if args.out.exists() && !args.out.is_dir() {
        return Err(BadInput(format!(
            "--out {}: exists and is not a folder; pass a folder for bench.json and the plots",
            args.out.display()
        ))
        .into());
    }
    std::fs::create_dir_all(&args.out).map_err(|e| {
        BadInput(format!(
            "--out {}: cannot create it ({e}); pass a writable folder",
            args.out.display()
        ))
    })?;
    let run_id = format!("tdyn-bench-{}", std::process::id());
    let scratch = Scratch::new(&run_id);
    std::fs::create_dir_all(&scratch.dir)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", scratch.dir.display()))?;
    let binaries = Binaries::locate().map_err(|e| e.to_string());
    let whole_run = StealMeter::start();
    let dma_hold = machine::DmaLatencyHold::zero();
    let facts = machine::collect();
    eprintln!(
        "tdyn bench: {} ({} CPUs, {}), kernel {}{}; {} s of cyclictest and of the loop in {} slice(s), then {} s of transports{}",
        facts.cpu_model,
        facts.cpu_count,
        if facts.virtual_machine {
            "virtual machine"
        } else {
            "no hypervisor detected"
        },
        facts.kernel_release,
        if facts.preempt_rt { " PREEMPT_RT" } else { "" },
        args.duration,
        plan.len(),
        args.duration,
        if args.load {
            "; then again under load"
        } else {
            ""
        },
    );

    let ctx = PartContext {
        args,
        plan: &plan,
        binaries: &binaries,
        scratch: &scratch,
        stop: &stop,
    };
    let mut parts = vec![run_part(&ctx, None)];
    if args.load && !stop.load(Ordering::Relaxed) {
        // Long enough for the loaded part plus start-ups; it is stopped right after.
        let timeout_s = 3 * args.duration + 2 * plan.len() as u64 + 60;
        match stress::Stress::start(facts.cpu_count, timeout_s) {
            Ok(stress) => {
                eprintln!("tdyn bench: load on: {}", stress.command);
                let part = run_part(&ctx, Some(stress.command.clone()));
                stress.stop();
                parts.push(part);
            }
            Err(e) => parts.push(PartReport::failed_to_start(
                "stress-ng load",
                &format!("{e:#}"),
            )),
        }
    }
    let recorder = if args.recorder && !stop.load(Ordering::Relaxed) {
        run_recorder_part(&ctx)
    } else {
        None
    };
    drop(scratch);
    let dma_latency = dma_hold.map(drop);

    let report = report::BenchReport::assemble(
        args,
        plan.clone(),
        facts,
        parts,
        whole_run.percent(),
        dma_latency,
    );
    println!("{}", report.render_terminal());
    let json = report.write_json(&args.out)?;
    let mut written = vec![json.display().to_string()];
    for (i, part) in report.parts.iter().enumerate() {
        let path = args.out.join(if i == 0 {
            "latency.png".to_string()
        } else {
            "latency-load.png".to_string()
        });
        match report::plot::plot(part, &path) {
            Ok(()) => written.push(path.display().to_string()),
            Err(e) => eprintln!("tdyn bench: no plot for {}: {e:#}", part.name),
        }
    }
    if let Some(r) = &recorder {
        println!("{}", r.render());
        let path = args.out.join("recorder.json");
        let saved = serde_json::to_string_pretty(r)
            .ok()
            .is_some_and(|text| std::fs::write(&path, text).is_ok());
        if saved {
            written.push(path.display().to_string());
        } else {
            eprintln!("tdyn bench: cannot write {}", path.display());
        }
    }
    println!("wrote {}", written.join(", "));
    if stop.load(Ordering::Relaxed) {
        return Err(Interrupted(
            "tdyn bench stopped by ctrl-c: the report above covers what was measured before".into(),
        )
        .into());
    }
    let failed = report.failed_rows();
    if failed.is_empty() {
        Ok(())
    } else {
        anyhow::bail!(
            "{} measurement(s) failed (the table above and bench.json have the rest): {}",
            failed.len(),
            failed.join("; ")
        )
    }
}

/// Scratch space of one bench run: sockets and the iceoryx2 root under `/tmp`, and the
/// iceoryx2 files of the run's prefixes in `/dev/shm`. Removed on drop, error paths included.
#[derive(Debug)]
struct Scratch {
    run_id: String,
    dir: PathBuf,
    iox_root: String,
}

impl Scratch {
    fn new(run_id: &str) -> Scratch {
        let dir = PathBuf::from(format!("/tmp/{run_id}"));
        remove_stale_runs();
        Scratch {
            run_id: run_id.to_string(),
            iox_root: format!("{}/iox/", dir.display()),
            dir,
        }
    }

    /// A unique iceoryx2 prefix for one part of the run.
    fn prefix(&self, part: &str) -> String {
        format!("{}-{part}", self.run_id)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
        // Every prefix of this run starts with the run id: `iox2_tdyn-bench-<pid>-...`.
        remove_shm_files(Path::new("/dev/shm"), &format!("iox2_{}-", self.run_id));
    }
}

/// The pid of a bench run's scratch name: `tdyn-bench-<pid>` or `iox2_tdyn-bench-<pid>-...`.
fn run_pid(name: &str) -> Option<u32> {
    let rest = name
        .strip_prefix("iox2_")
        .unwrap_or(name)
        .strip_prefix("tdyn-bench-")?;
    let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
    let after = &rest[digits.len()..];
    if !(after.is_empty() || after.starts_with('-')) {
        return None;
    }
    digits.parse().ok()
}

/// Removes what earlier bench runs that were killed (`kill -9`, a crash) left in `/tmp` and
/// `/dev/shm`: only names of this scheme whose process no longer exists.
fn remove_stale_runs() {
    let dead =
        |name: &str| run_pid(name).is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists());
    for (dir, is_dir) in [("/tmp", true), ("/dev/shm", false)] {
        let Ok(entries) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            if !dead(&name) {
                continue;
            }
            let _ = if is_dir {
                std::fs::remove_dir_all(entry.path())
            } else {
                std::fs::remove_file(entry.path())
            };
        }
    }
}

/// Removes the files of `dir` whose names start with `prefix` (iceoryx2 leaves one
/// `global_mgmt` file per prefix even after a clean exit).
fn remove_shm_files(dir: &Path, prefix: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        if entry.file_name().to_string_lossy().starts_with(prefix) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Removes the slice logs (`slice-<n>.log`, `slice-<n>-<mode>.log`) of an earlier run from
/// `dir`, so that a log of a run with more slices is not mistaken for this run's. Nothing else
/// there is touched: the folder is under the user's `--out`.
fn remove_slice_logs(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let is_log = name
            .strip_prefix("slice-")
            .and_then(|r| r.strip_suffix(".log"))
            .is_some_and(|r| {
                let (n, mode) = r.split_once('-').unwrap_or((r, "x"));
                !n.is_empty()
                    && n.chars().all(|c| c.is_ascii_digit())
                    && !mode.is_empty()
                    && mode.chars().all(|c| c.is_ascii_lowercase() || c == '+')
            });
        if is_log && e.file_type().is_ok_and(|t| t.is_file()) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// What every part of one run shares.
struct PartContext<'a> {
    args: &'a BenchArgs,
    plan: &'a [u64],
    binaries: &'a Result<Binaries, String>,
    scratch: &'a Scratch,
    stop: &'a Arc<AtomicBool>,
}

/// The recorder part ([`recorder_part`]) on the same slice plan; `None` when the binaries
/// are missing (said on stderr).
fn run_recorder_part(ctx: &PartContext) -> Option<recorder_part::RecorderReport> {
    let bins = match ctx.binaries {
        Ok(b) => b,
        Err(e) => {
            eprintln!("tdyn bench: no recorder part: {e}");
            return None;
        }
    };
    let tdyn = match std::env::current_exe() {
        Ok(p) => p,
        Err(e) => {
            eprintln!("tdyn bench: no recorder part: cannot find the tdyn executable: {e}");
            return None;
        }
    };
    let req = recorder_part::RecorderRequest {
        plan: ctx.plan,
        base: real_loop::LoopRequest {
            duration_s: 1,
            // The recorder rides on the first of the run's loop modes.
            mode: ctx.args.modes()[0],
            priority: ctx.args.priority,
            work_dir: ctx.scratch.dir.clone(),
            log: ctx.scratch.dir.join("unused.log"),
            prefix: ctx.scratch.prefix("rec"),
            iox_root: ctx.scratch.iox_root.clone(),
        },
        tdyn,
        log_dir: ctx.args.out.join("recorder"),
    };
    Some(recorder_part::run(&req, bins, ctx.stop))
}

/// Whether an error is the ctrl-c stop.
fn interrupted(e: &anyhow::Error) -> bool {
    e.downcast_ref::<Interrupted>().is_some()
}

const STOPPED: &str = "stopped by ctrl-c";

/// cyclictest and the loop in alternating slices, then the transports; `load` names the
/// stress-ng command when one runs.
fn run_part(ctx: &PartContext, load: Option<String>) -> PartReport {
    let args = ctx.args;
    let under_load = load.is_some();
    let tag = if under_load { "-load" } else { "" };
    let mut part = PartReport::new(
        if under_load {
            "stress-ng load"
        } else {
            "no load"
        },
        load,
    );
    part.priority.requested = args.priority;
    let whole = StealMeter::start();
    let stopped = || ctx.stop.load(Ordering::Relaxed);

    let log_dir = args.out.join(format!("loop{tag}"));
    if !args.skip_loop {
        if let Err(e) = std::fs::create_dir_all(&log_dir) {
            part.notes
                .push(format!("cannot create {}: {e}", log_dir.display()));
        }
        remove_slice_logs(&log_dir);
    }
    let modes = args.modes();
    let (ctrl_cpu, plant_cpu) = real_loop::loop_cpus();
    part.loop_cpus = (ctrl_cpu, plant_cpu);
    let mut cyc_results = Vec::new();
    let mut cyc_errors = Vec::new();
    let mut cyc_steal = StealSum::default();
    // Per mode: its slices' figures, errors and steal.
    let mut loop_results: Vec<Vec<LoopFigures>> = vec![Vec::new(); modes.len()];
    let mut loop_errors: Vec<Vec<String>> = vec![Vec::new(); modes.len()];
    let mut loop_steal: Vec<StealSum> = vec![StealSum::default(); modes.len()];
    let n = ctx.plan.len();
    let mut interrupted_here = false;
    for (i, &slice_s) in ctx.plan.iter().enumerate() {
        if stopped() || interrupted_here {
            break;
        }
        let mut slice = SliceReport::new(i, slice_s);
        let slice_meter = StealMeter::start();
        if !args.skip_cyclictest {
            eprintln!(
                "tdyn bench: slice {}/{n}: cyclictest, {slice_s} s{}",
                i + 1,
                if under_load { " under load" } else { "" }
            );
            let steal = StealMeter::start();
            let req = cyclictest::CyclictestRequest {
                interval_us: INTERVAL_US,
                priority: args.priority,
                duration_s: slice_s,
                histogram_max_us: CYCLICTEST_HISTOGRAM_MAX_US,
                cpu: ctrl_cpu,
            };
            let result = cyclictest::run(&req, ctx.stop);
            cyc_steal.add(steal.ticks());
            match result {
                Ok(r) => {
                    part.priority.cyclictest = part.priority.cyclictest.or(r.priority_obtained);
                    slice.cyclictest = Some(r.figures.into());
                    slice.cyclictest_late_by_a_period = Some(r.late_by_a_period);
                    cyc_results.push(r);
                }
                Err(e) if interrupted(&e) => interrupted_here = true,
                Err(e) => {
                    slice.errors.push(format!("cyclictest: {e:#}"));
                    cyc_errors.push(format!("{e:#}"));
                }
            }
        }
        // Each slice starts with the next mode, so that no mode always follows cyclictest
        // (or always runs last) on a host whose load drifts.
        for k in 0..modes.len() {
            if args.skip_loop || interrupted_here {
                break;
            }
            let m = (i + k) % modes.len();
            let mode = modes[m];
            eprintln!(
                "tdyn bench: slice {}/{n}: the real loop, {slice_s} s, {}",
                i + 1,
                mode.name()
            );
            let steal = StealMeter::start();
            let result = match ctx.binaries {
                Ok(bins) => real_loop::run_slice(
                    &real_loop::LoopRequest {
                        duration_s: slice_s,
                        mode,
                        priority: args.priority,
                        work_dir: ctx.scratch.dir.clone(),
                        log: log_dir.join(format!("slice-{}-{}.log", i + 1, mode.name())),
                        prefix: ctx.scratch.prefix(&format!("loop{tag}-{i}-{m}")),
                        iox_root: ctx.scratch.iox_root.clone(),
                    },
                    bins,
                    ctx.stop,
                ),
                Err(e) => Err(anyhow::anyhow!("{e}")),
            };
            loop_steal[m].add(steal.ticks());
            match result {
                Ok(figures) => {
                    part.priority.controller_loop =
                        part.priority.controller_loop.or(figures.priority_obtained);
                    slice.add_loop(mode, &figures);
                    loop_results[m].push(figures);
                }
                Err(e) if interrupted(&e) => interrupted_here = true,
                Err(e) => {
                    slice
                        .errors
                        .push(format!("real loop {}: {e:#}", mode.name()));
                    loop_errors[m].push(format!("{e:#}"));
                }
            }
        }
        slice.steal_percent = slice_meter.percent();
        // A slice cut by ctrl-c before anything in it finished is left out.
        if slice.cyclictest.is_some() || !slice.loops.is_empty() || !slice.errors.is_empty() {
            part.slices.push(slice);
        }
    }
    // A sub-part ran `done` of its `n` slices (the rest were cut by ctrl-c).
    let cut_short = |what: &str, errors: &[String], ok: usize| -> Option<String> {
        let done = ok + errors.len();
        if done < n && ok > 0 {
            Some(format!(
                "{what}: {STOPPED} after {done} of {n} slices; its figures cover those"
            ))
        } else if !errors.is_empty() && ok > 0 {
            Some(format!(
                "{what}: {} of {n} slices failed (first: {}); its figures cover the others",
                errors.len(),
                report::table::first_line(&errors[0], 160)
            ))
        } else {
            None
        }
    };

    if args.skip_cyclictest {
        part.rows.push(Row::skipped(
            "cyclictest",
            "cyclictest",
            "--skip-cyclictest",
        ));
    } else {
        let steal = cyc_steal.percent();
        part.note_steal("cyclictest", steal);
        match cyclictest::merge(&cyc_results) {
            Some(r) => {
                part.rows.push(Row::from_cyclictest(&r, steal));
                part.notes
                    .extend(cut_short("cyclictest", &cyc_errors, cyc_results.len()));
            }
            None => part.rows.push(match cyc_errors.first() {
                Some(e) => Row::failed("cyclictest", "cyclictest", e),
                None => Row::skipped("cyclictest", "cyclictest", STOPPED),
            }),
        }
    }
    if args.skip_loop {
        part.notes
            .push("the real loop was left out (--skip-loop)".into());
    } else {
        for (m, mode) in modes.iter().enumerate() {
            let steal = loop_steal[m].percent();
            part.note_steal(&format!("loop {}", mode.name()), steal);
            let mut lp = report::LoopPart::new(*mode, &loop_results[m], steal);
            if loop_results[m].is_empty() {
                lp.error = Some(
                    loop_errors[m]
                        .first()
                        .cloned()
                        .unwrap_or_else(|| STOPPED.to_string()),
                );
            }
            lp.notes.extend(cut_short(
                &format!("real loop {}", mode.name()),
                &loop_errors[m],
                loop_results[m].len(),
            ));
            if !loop_errors[m].is_empty() {
                lp.notes
                    .push(format!("the loop's logs are in {}", log_dir.display()));
            }
            part.loops.push(lp);
        }
    }

    // All transports together take about one --duration.
    let budget = Duration::from_secs_f64(args.duration as f64 / Transport::ALL.len() as f64);
    for t in Transport::ALL {
        let key = report::transport_key(t);
        if args.skip_transports {
            part.rows
                .push(Row::skipped(key, t.label(), "--skip-transports"));
            continue;
        }
        if stopped() {
            part.rows.push(Row::skipped(key, t.label(), STOPPED));
            continue;
        }
        eprintln!("tdyn bench: {}, {:.1} s", t.label(), budget.as_secs_f64());
        let req = TransportRequest {
            transport: t,
            warmup: args.warmup,
            round_trips: args.round_trips,
            budget,
            priority: Some(args.priority),
            work_dir: ctx.scratch.dir.clone(),
            iox_prefix: ctx.scratch.prefix(&format!("{}{tag}", t.cli_name())),
            iox_root: ctx.scratch.iox_root.clone(),
            stop: ctx.stop.clone(),
        };
        let steal = StealMeter::start();
        let result = transport::measure(&req);
        let steal = steal.percent();
        part.note_steal(key, steal);
        match result {
            Ok(r) => {
                if t.blocking() {
                    part.priority.transport_plant =
                        part.priority.transport_plant.or(r.plant_priority);
                    part.priority.transport_echo = part.priority.transport_echo.or(r.echo_priority);
                }
                part.notes.extend(r.notes.iter().cloned());
                part.rows.push(Row::from_transport(&r, steal));
            }
            Err(e) if interrupted(&e) => part.rows.push(Row::skipped(key, t.label(), STOPPED)),
            Err(e) => part
                .rows
                .push(Row::failed(key, t.label(), &format!("{e:#}"))),
        }
    }
    part.steal_percent_whole = whole.percent();
    if !args.skip_loop && !stopped() {
        part.law_step = law_part::measure(200);
    }
    part.finish();
    part
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_pid_reads_only_bench_scratch_names() {
        assert_eq!(run_pid("tdyn-bench-1271"), Some(1271));
        assert_eq!(
            run_pid("iox2_tdyn-bench-1271-iox-event_0354a2.data"),
            Some(1271)
        );
        assert_eq!(run_pid("tdyn-bench-plot-test-5"), None);
        assert_eq!(run_pid("tdyn-bench-12x"), None);
        assert_eq!(run_pid("iox2_tdyn_9204dd.global_mgmt"), None);
    }

    #[test]
    fn slice_plan_adds_up_to_the_duration() {
        assert_eq!(slice_plan(10, None).unwrap(), vec![2; 5]);
        assert_eq!(slice_plan(60, None).unwrap(), vec![5; 12]);
        assert_eq!(slice_plan(1, None).unwrap(), vec![1]);
        assert_eq!(slice_plan(3, None).unwrap(), vec![3]);
        assert_eq!(slice_plan(11, Some(3)).unwrap(), vec![4, 4, 3]);
        assert_eq!(slice_plan(10, Some(1)).unwrap(), vec![10]);
        for d in 1..200 {
            let p = slice_plan(d, None).unwrap();
            assert_eq!(p.iter().sum::<u64>(), d);
            assert!(
                p.iter().all(|&s| (1..=6).contains(&s)) || p.len() == 1,
                "{d}: {p:?}"
            );
        }
    }

    #[test]
    fn only_old_slice_logs_are_removed_from_the_users_folder() {
        let dir = std::env::temp_dir().join(format!("tdyn-slice-logs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("slice-3.log.d")).unwrap();
        for f in [
            "slice-1.log",
            "slice-12.log",
            "slice-3-locked+hybrid.log",
            "slice-x.log",
            "notes.txt",
            "slice-.log",
            "slice-2-.log",
        ] {
            std::fs::write(dir.join(f), "x").unwrap();
        }
        remove_slice_logs(&dir);
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().to_string())
            .collect();
        left.sort();
        assert_eq!(
            left,
            [
                "notes.txt",
                "slice-.log",
                "slice-2-.log",
                "slice-3.log.d",
                "slice-x.log"
            ]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn slice_plan_refuses_slices_shorter_than_a_second() {
        let e = slice_plan(10, Some(11)).unwrap_err();
        assert!(
            e.0.contains("--slices 11") && e.0.contains("--slices 1 to 10"),
            "{}",
            e.0
        );
        assert!(slice_plan(10, Some(0)).is_err());
    }
}
