//! `tdyn bench`: how good is the 1 kHz loop on this machine, next to the floor the
//! operating system allows (SPEC section 5, issue 5).
//!
//! One run, one machine, parts in this order, each part taking `--duration` seconds:
//! 1. machine facts ([`machine`]);
//! 2. `cyclictest` at the loop's interval and priority ([`cyclictest`]);
//! 3. the real loop: controller and plant processes, started by the caller's closure;
//! 4. the transport alone: two-process round trips over iceoryx2 (event and busy-poll), a
//!    Unix datagram socket and UDP on loopback ([`transport`]);
//! 5. with `--load`, parts 2-4 again under `stress-ng` ([`stress`]).
//!
//! Then [`report`] prints the side-by-side table and writes `bench.json` and the latency
//! PNGs. The steal column of `/proc/stat` is read around every part; on a VM whose host
//! steals CPU the report says that the figures measure the host, not tdyn.

pub mod child;
pub mod cyclictest;
pub mod machine;
pub mod report;
pub mod stress;
pub mod transport;

use std::path::{Path, PathBuf};
use std::time::Duration;

use tdyn_protocol::Figures;

pub use transport::{ECHO_SUBCOMMAND, EchoArgs, echo_main};

use machine::StealMeter;
use report::{PartReport, Row};
use transport::{Transport, TransportRequest};

/// The loop's period [us]: the 1 kHz of SPEC section 5. cyclictest runs at the same interval.
pub const INTERVAL_US: u64 = 1000;

/// cyclictest's histogram range [us] (1 us buckets). Maxima over 20 ms were seen on a VM;
/// anything beyond counts as an overflow and reads as the maximum.
const CYCLICTEST_HISTOGRAM_MAX_US: u64 = 100_000;

/// What releases the controller's cycles in the real loop (the controller's own setting).
pub use tdyn_controller::Tick;

/// `tdyn bench [--duration S] [--load] [--tick timer|state] [--out DIR]`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Length of each part [s]: cyclictest, the real loop, and all transports together.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
    pub duration: u64,
    /// Run everything a second time under stress-ng CPU and memory load.
    #[arg(long)]
    pub load: bool,
    /// What releases the controller's cycle in the real loop.
    #[arg(long, default_value = "timer")]
    pub tick: Tick,
    /// Directory for bench.json and the latency PNGs (created if missing).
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
    #[arg(long, default_value_t = 1000)]
    pub warmup: u64,
    /// Timed round trips per transport [default: as many as fit in a quarter of --duration].
    #[arg(long)]
    pub round_trips: Option<u64>,
}

/// What the real-loop closure is asked to run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoopRequest {
    /// How long to run the loop [s] (measure for this long after start-up).
    pub duration_s: u64,
    /// What releases the controller's cycles.
    pub tick: Tick,
    /// SCHED_FIFO priority for the controller and plant loops.
    pub priority: i32,
    /// A directory of this part for the loop's logs, if it keeps any (created).
    pub out_dir: PathBuf,
    /// Whether stress-ng is running.
    pub under_load: bool,
    /// iceoryx2 service prefix to run the controller and plant on (unique to this part).
    pub prefix: String,
    /// iceoryx2 root for both processes (pass it as `TDYN_IOX_ROOT`); the bench removes it,
    /// and the prefix's `/dev/shm` files, when it ends.
    pub iox_root: String,
}

/// What the real loop measured (its controller_status and plant_status at the end).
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

/// Runs the benchmark, prints the table and writes `bench.json` and the PNGs into
/// `args.out`. `real_loop` runs the real controller and plant for one part. A part that
/// fails is reported as failed and the others still run; the function then returns an
/// error naming the failed parts (after writing the report).
pub fn run(
    args: &BenchArgs,
    real_loop: &mut dyn FnMut(&LoopRequest) -> anyhow::Result<LoopFigures>,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out).map_err(|e| {
        anyhow::anyhow!(
            "cannot create {}: {e}; pass a writable --out",
            args.out.display()
        )
    })?;
    let run_id = format!("tdyn-bench-{}", std::process::id());
    let scratch = Scratch::new(&run_id);
    let whole_run = StealMeter::start();
    let dma_hold = machine::DmaLatencyHold::zero();
    let facts = machine::collect();
    eprintln!(
        "tdyn bench: {} ({} CPUs, {}), kernel {}{}; {} s per part{}",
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
        if args.load {
            ", then again under load"
        } else {
            ""
        },
    );

    let mut parts = vec![run_part(args, real_loop, &scratch, None)];
    if args.load {
        // Long enough for the three loaded parts plus warm-ups; it is stopped right after.
        let timeout_s = 3 * args.duration + 60;
        match stress::Stress::start(facts.cpu_count, timeout_s) {
            Ok(stress) => {
                eprintln!("tdyn bench: load on: {}", stress.command);
                let part = run_part(args, real_loop, &scratch, Some(stress.command.clone()));
                stress.stop();
                parts.push(part);
            }
            Err(e) => parts.push(PartReport::failed_to_start(
                "stress-ng load",
                &format!("{e:#}"),
            )),
        }
    }
    drop(scratch);
    let dma_latency = dma_hold.map(drop);

    let report =
        report::BenchReport::assemble(args, facts, parts, whole_run.percent(), dma_latency);
    println!("{}", report.render_terminal());
    let json = report.write_json(&args.out)?;
    let mut written = vec![json.display().to_string()];
    for (i, part) in report.parts.iter().enumerate() {
        let path = args.out.join(if i == 0 {
            "latency.png".to_string()
        } else {
            "latency-load.png".to_string()
        });
        match report::plot(part, &path) {
            Ok(()) => written.push(path.display().to_string()),
            Err(e) => eprintln!("tdyn bench: no plot for {}: {e:#}", part.name),
        }
    }
    println!("wrote {}", written.join(", "));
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

/// cyclictest, the loop and the transports, with `load` naming the stress-ng command when
/// one runs.
fn run_part(
    args: &BenchArgs,
    real_loop: &mut dyn FnMut(&LoopRequest) -> anyhow::Result<LoopFigures>,
    scratch: &Scratch,
    load: Option<String>,
) -> PartReport {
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

    if args.skip_cyclictest {
        part.rows.push(Row::skipped(
            "cyclictest",
            "cyclictest",
            "--skip-cyclictest",
        ));
    } else {
        eprintln!(
            "tdyn bench: cyclictest, {} s{}",
            args.duration,
            if under_load { " under load" } else { "" }
        );
        let steal = StealMeter::start();
        let req = cyclictest::CyclictestRequest {
            interval_us: INTERVAL_US,
            priority: args.priority,
            duration_s: args.duration,
            histogram_max_us: CYCLICTEST_HISTOGRAM_MAX_US,
        };
        let result = cyclictest::run(&req);
        let steal = steal.percent();
        part.note_steal("cyclictest", steal);
        match result {
            Ok(r) => {
                part.priority.cyclictest = r.priority_obtained;
                part.rows.push(Row::from_cyclictest(&r, steal));
            }
            Err(e) => part
                .rows
                .push(Row::failed("cyclictest", "cyclictest", &format!("{e:#}"))),
        }
    }

    if args.skip_loop {
        part.rows.extend(Row::loop_skipped("--skip-loop"));
    } else {
        eprintln!(
            "tdyn bench: the real loop, {} s, tick {}",
            args.duration,
            args.tick.name()
        );
        let req = LoopRequest {
            duration_s: args.duration,
            tick: args.tick,
            priority: args.priority,
            out_dir: args.out.join(format!("loop{tag}")),
            under_load,
            prefix: scratch.prefix(&format!("loop{tag}")),
            iox_root: scratch.iox_root.clone(),
        };
        let steal = StealMeter::start();
        let result = std::fs::create_dir_all(&req.out_dir)
            .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", req.out_dir.display()))
            .and_then(|()| real_loop(&req));
        let steal = steal.percent();
        part.note_steal("loop", steal);
        match result {
            Ok(figures) => {
                part.priority.controller_loop = figures.priority_obtained;
                part.loop_cycles = Some(figures.cycles);
                part.rows.extend(Row::from_loop(&figures, steal));
            }
            Err(e) => part.rows.extend(Row::loop_failed(&format!("{e:#}"))),
        }
    }

    // All transports together take about one --duration.
    let budget = Duration::from_secs_f64(args.duration as f64 / Transport::ALL.len() as f64);
    for t in Transport::ALL {
        if args.skip_transports {
            part.rows.push(Row::skipped(
                report::transport_key(t),
                t.label(),
                "--skip-transports",
            ));
            continue;
        }
        eprintln!("tdyn bench: {}, {:.1} s", t.label(), budget.as_secs_f64());
        let req = TransportRequest {
            transport: t,
            warmup: args.warmup,
            round_trips: args.round_trips,
            budget,
            priority: Some(args.priority),
            work_dir: scratch.dir.clone(),
            iox_prefix: scratch.prefix(&format!("{}{tag}", t.cli_name())),
            iox_root: scratch.iox_root.clone(),
        };
        let steal = StealMeter::start();
        let result = transport::measure(&req);
        let steal = steal.percent();
        part.note_steal(report::transport_key(t), steal);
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
            Err(e) => part.rows.push(Row::failed(
                report::transport_key(t),
                t.label(),
                &format!("{e:#}"),
            )),
        }
    }
    part.steal_percent_whole = whole.percent();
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
}
