//! The report of one bench run: the side-by-side table for the terminal, `bench.json`, and
//! a latency PNG per part.
//!
//! All figures are kept in nanoseconds (JSON keys end in `_ns`); the terminal shows
//! microseconds. The ratios are the ones issue 5 targets: iceoryx2 RTT p99 against the UDS
//! and UDP ones (target: at least 3x lower), and the loop's wake-up p99.9 against
//! cyclictest's (target: within 1.5x).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow};
use serde::Serialize;
use tdyn_protocol::Figures;

use super::cyclictest::CyclictestResult;
use super::machine::MachineFacts;
use super::transport::{Transport, TransportResult};
use super::{BenchArgs, INTERVAL_US, LoopFigures, Tick};

/// Steal above this share of CPU time [%] makes the run measure the host.
pub const STEAL_LIMIT_PERCENT: f64 = 2.0;

/// Target of issue 5: iceoryx2 RTT p99 at least this many times lower than UDS and UDP.
pub const RTT_RATIO_TARGET: f64 = 3.0;

/// Target of issue 5: loop wake-up p99.9 within this factor of cyclictest's.
pub const WAKE_RATIO_TARGET: f64 = 1.5;

/// [`Figures`] in a serializable form [ns].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FiguresNs {
    /// Number of samples.
    pub count: u64,
    /// Smallest [ns].
    pub min_ns: u64,
    /// Median [ns].
    pub p50_ns: u64,
    /// 99th percentile [ns].
    pub p99_ns: u64,
    /// 99.9th percentile [ns].
    pub p999_ns: u64,
    /// Largest [ns].
    pub max_ns: u64,
}

impl From<Figures> for FiguresNs {
    fn from(f: Figures) -> Self {
        FiguresNs {
            count: f.count,
            min_ns: f.min_ns,
            p50_ns: f.p50_ns,
            p99_ns: f.p99_ns,
            p999_ns: f.p999_ns,
            max_ns: f.max_ns,
        }
    }
}

/// One series of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// Stable key (`cyclictest`, `loop_wake_latency`, `iceoryx2_event_rtt`, ...).
    pub key: &'static str,
    /// Label in the table and the plot.
    pub label: &'static str,
    /// Shown in the terminal table (all rows are in the JSON).
    #[serde(skip)]
    pub in_table: bool,
    /// The figures [ns], when measured.
    pub figures: Option<FiguresNs>,
    /// Mean [ns], where the source gives one.
    pub avg_ns: Option<u64>,
    /// Misses, where they apply (see `misses_meaning`).
    pub misses: Option<u64>,
    /// What `misses` counts for this row.
    pub misses_meaning: Option<&'static str>,
    /// Longest run of consecutive misses (the loop only).
    pub max_consecutive_misses: Option<u64>,
    /// Untimed round trips before the timed ones (transports only).
    pub warmup_round_trips: Option<u64>,
    /// Steal during the sub-part that measured this row [% of CPU time].
    pub steal_percent: Option<f64>,
    /// Why the row was not measured (a `--skip-*` flag).
    pub skipped: Option<String>,
    /// Why the measurement failed.
    pub error: Option<String>,
    /// Histogram `(value [ns], count)`, for the plot.
    #[serde(skip)]
    pub histogram: Vec<(u64, u64)>,
}

/// JSON key of a transport's row.
pub fn transport_key(t: Transport) -> &'static str {
    match t {
        Transport::IoxEvent => "iceoryx2_event_rtt",
        Transport::IoxBusy => "iceoryx2_busy_rtt",
        Transport::Uds => "uds_rtt",
        Transport::Udp => "udp_rtt",
    }
}

/// The loop's rows: (key, label, in the table).
const LOOP_ROWS: [(&str, &str, bool); 5] = [
    ("loop_wake_latency", "loop wake-up latency", true),
    ("loop_compute", "loop compute", true),
    ("loop_slack", "loop slack", false),
    ("loop_sample_age", "loop sample age", false),
    ("end_to_end", "end-to-end", true),
];

impl Row {
    fn empty(key: &'static str, label: &'static str) -> Row {
        Row {
            key,
            label,
            in_table: true,
            figures: None,
            avg_ns: None,
            misses: None,
            misses_meaning: None,
            max_consecutive_misses: None,
            warmup_round_trips: None,
            steal_percent: None,
            skipped: None,
            error: None,
            histogram: Vec::new(),
        }
    }

    /// A row left out by a `--skip-*` flag.
    pub fn skipped(key: &'static str, label: &'static str, why: &str) -> Row {
        Row {
            skipped: Some(why.to_string()),
            ..Row::empty(key, label)
        }
    }

    /// A row whose measurement failed.
    pub fn failed(key: &'static str, label: &'static str, error: &str) -> Row {
        Row {
            error: Some(error.to_string()),
            ..Row::empty(key, label)
        }
    }

    /// The cyclictest row.
    pub fn from_cyclictest(r: &CyclictestResult, steal_percent: Option<f64>) -> Row {
        Row {
            figures: Some(r.figures.into()),
            avg_ns: r.avg_ns,
            misses: Some(r.late_by_a_period),
            misses_meaning: Some("wake-ups late by at least one 1000 us interval"),
            steal_percent,
            // Bucket i holds [i, i+1) us: plot it at its middle.
            histogram: r
                .histogram_us
                .iter()
                .map(|&(us, n)| (us * 1000 + 500, n))
                .collect(),
            ..Row::empty("cyclictest", "cyclictest")
        }
    }

    /// The loop's rows (wake-up, compute, slack, sample age, end-to-end).
    pub fn from_loop(f: &LoopFigures, steal_percent: Option<f64>) -> Vec<Row> {
        let figures = [
            f.wake_latency,
            f.compute,
            f.slack,
            f.sample_age,
            f.end_to_end,
        ];
        LOOP_ROWS
            .iter()
            .zip(figures)
            .map(|(&(key, label, in_table), fig)| {
                let mut row = Row {
                    in_table,
                    figures: Some(fig.into()),
                    steal_percent,
                    ..Row::empty(key, label)
                };
                if key == "loop_wake_latency" {
                    row.misses = Some(f.deadline_misses);
                    row.max_consecutive_misses = Some(f.max_consecutive_misses);
                    row.misses_meaning =
                        Some("controller cycles whose work ended after their deadline");
                }
                row
            })
            .collect()
    }

    /// The loop's rows, all skipped.
    pub fn loop_skipped(why: &str) -> Vec<Row> {
        LOOP_ROWS
            .iter()
            .map(|&(k, l, t)| Row {
                in_table: t,
                ..Row::skipped(k, l, why)
            })
            .collect()
    }

    /// The loop's rows, all failed with `error`.
    pub fn loop_failed(error: &str) -> Vec<Row> {
        LOOP_ROWS
            .iter()
            .map(|&(k, l, t)| Row {
                in_table: t,
                ..Row::failed(k, l, error)
            })
            .collect()
    }

    /// A transport's row.
    pub fn from_transport(r: &TransportResult, steal_percent: Option<f64>) -> Row {
        Row {
            figures: Some(Figures::from_array(r.rtt.percentiles().as_array()).into()),
            avg_ns: (!r.rtt.is_empty()).then(|| r.rtt.histogram().mean().round() as u64),
            misses: Some(r.lost),
            misses_meaning: Some("round trips without an answer within 1 s"),
            warmup_round_trips: Some(r.warmup),
            steal_percent,
            histogram: r
                .rtt
                .histogram()
                .iter_recorded()
                .map(|v| (v.value_iterated_to(), v.count_at_value()))
                .collect(),
            ..Row::empty(transport_key(r.transport), r.transport.label())
        }
    }
}

/// SCHED_FIFO priorities asked for and obtained (`None`: the normal scheduler).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PriorityObtained {
    /// What `--priority` asked for.
    pub requested: i32,
    /// cyclictest's.
    pub cyclictest: Option<i32>,
    /// The controller loop's, as the loop reported it.
    pub controller_loop: Option<i32>,
    /// The measuring (plant) side of the blocking transports.
    pub transport_plant: Option<i32>,
    /// The echo (controller) side of the blocking transports.
    pub transport_echo: Option<i32>,
}

/// The ratios issue 5 targets (`None` where a side was not measured).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Ratios {
    /// UDS RTT p99 / iceoryx2 event RTT p99 (target >= 3).
    pub uds_p99_over_iceoryx2_event_p99: Option<f64>,
    /// UDP RTT p99 / iceoryx2 event RTT p99 (target >= 3).
    pub udp_p99_over_iceoryx2_event_p99: Option<f64>,
    /// UDS RTT p99 / iceoryx2 busy-poll RTT p99.
    pub uds_p99_over_iceoryx2_busy_p99: Option<f64>,
    /// UDP RTT p99 / iceoryx2 busy-poll RTT p99.
    pub udp_p99_over_iceoryx2_busy_p99: Option<f64>,
    /// Loop wake-up p99.9 / cyclictest p99.9 (target <= 1.5).
    pub loop_wake_p999_over_cyclictest_p999: Option<f64>,
}

impl Ratios {
    /// The ratios from a part's rows.
    pub fn from_rows(rows: &[Row]) -> Ratios {
        let fig = |key: &str| rows.iter().find(|r| r.key == key).and_then(|r| r.figures);
        let ratio = |a: Option<u64>, b: Option<u64>| match (a, b) {
            (Some(a), Some(b)) if a > 0 && b > 0 => Some(a as f64 / b as f64),
            _ => None,
        };
        let p99 = |key: &str| fig(key).map(|f| f.p99_ns);
        let p999 = |key: &str| fig(key).map(|f| f.p999_ns);
        Ratios {
            uds_p99_over_iceoryx2_event_p99: ratio(p99("uds_rtt"), p99("iceoryx2_event_rtt")),
            udp_p99_over_iceoryx2_event_p99: ratio(p99("udp_rtt"), p99("iceoryx2_event_rtt")),
            uds_p99_over_iceoryx2_busy_p99: ratio(p99("uds_rtt"), p99("iceoryx2_busy_rtt")),
            udp_p99_over_iceoryx2_busy_p99: ratio(p99("udp_rtt"), p99("iceoryx2_busy_rtt")),
            loop_wake_p999_over_cyclictest_p999: ratio(
                p999("loop_wake_latency"),
                p999("cyclictest"),
            ),
        }
    }
}

/// One part of the run: everything without load, or everything under stress-ng.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PartReport {
    /// `no load` or `stress-ng load`.
    pub name: String,
    /// Whether stress-ng ran.
    pub under_load: bool,
    /// The stress-ng command line, under load.
    pub stress_command: Option<String>,
    /// The series.
    pub rows: Vec<Row>,
    /// Steal per sub-part (`cyclictest`, `loop`, each transport's row key) [% of CPU time].
    pub steal_percent: BTreeMap<String, f64>,
    /// Steal over the whole part [%].
    pub steal_percent_whole: Option<f64>,
    /// The targeted ratios.
    pub ratios: Ratios,
    /// Priorities asked for and obtained.
    pub priority: PriorityObtained,
    /// Controller cycles of the loop, when it ran.
    pub loop_cycles: Option<u64>,
    /// Warnings (missing rights, killed helpers).
    pub notes: Vec<String>,
    /// Why the part did not run at all.
    pub error: Option<String>,
}

impl PartReport {
    /// An empty part.
    pub fn new(name: &str, stress_command: Option<String>) -> PartReport {
        PartReport {
            name: name.to_string(),
            under_load: stress_command.is_some(),
            stress_command,
            rows: Vec::new(),
            steal_percent: BTreeMap::new(),
            steal_percent_whole: None,
            ratios: Ratios::default(),
            priority: PriorityObtained::default(),
            loop_cycles: None,
            notes: Vec::new(),
            error: None,
        }
    }

    /// A part that could not start (stress-ng missing).
    pub fn failed_to_start(name: &str, error: &str) -> PartReport {
        PartReport {
            under_load: true,
            error: Some(error.to_string()),
            ..PartReport::new(name, None)
        }
    }

    /// Records the steal of one sub-part.
    pub fn note_steal(&mut self, what: &str, percent: Option<f64>) {
        if let Some(p) = percent {
            self.steal_percent.insert(what.to_string(), p);
        }
    }

    /// Computes the ratios once all rows are in.
    pub fn finish(&mut self) {
        self.ratios = Ratios::from_rows(&self.rows);
    }

    /// Largest steal of any sub-part or the whole part [%].
    pub fn max_steal_percent(&self) -> f64 {
        self.steal_percent
            .values()
            .copied()
            .chain(self.steal_percent_whole)
            .fold(0.0, f64::max)
    }

    /// The table of this part, in microseconds.
    pub fn render_table(&self) -> String {
        let mut s = String::new();
        let steal = self
            .steal_percent_whole
            .map_or("?".to_string(), |p| format!("{p:.1}"));
        let _ = writeln!(s, "== {} (steal {steal} %) ==", self.name);
        if let Some(cmd) = &self.stress_command {
            let _ = writeln!(s, "load: {cmd}");
        }
        if let Some(e) = &self.error {
            let _ = writeln!(s, "not run: {e}");
            return s;
        }
        let _ = writeln!(
            s,
            "{:<22} {:>9} {:>9} {:>9} {:>9} {:>9}  {:<16} {:>7}",
            "[us]", "min", "p50", "p99", "p99.9", "max", "misses", "steal %"
        );
        for row in self.rows.iter().filter(|r| r.in_table) {
            let _ = write!(s, "{:<22} ", row.label);
            if let Some(why) = &row.skipped {
                let _ = writeln!(s, "skipped ({why})");
                continue;
            }
            if let Some(e) = &row.error {
                let _ = writeln!(s, "FAILED: {}", first_line(e, 100));
                continue;
            }
            let Some(f) = row.figures else {
                let _ = writeln!(s, "no data");
                continue;
            };
            for v in [f.min_ns, f.p50_ns, f.p99_ns, f.p999_ns, f.max_ns] {
                let _ = write!(s, "{:>9} ", us(v));
            }
            let misses = match (row.key, row.misses, row.max_consecutive_misses) {
                (_, None, _) => "-".to_string(),
                ("cyclictest", Some(n), _) => format!("{n} late>=1 period"),
                (_, Some(n), Some(run)) => format!("{n} (max run {run})"),
                (_, Some(n), None) => format!("{n} lost"),
            };
            let steal = row
                .steal_percent
                .map_or("?".to_string(), |p| format!("{p:.1}"));
            let _ = writeln!(s, " {misses:<16} {steal:>7}");
        }
        if let Some(cycles) = self.loop_cycles {
            let _ = writeln!(s, "loop: {cycles} controller cycles");
        }
        let _ = writeln!(s, "{}", self.render_ratios());
        for note in &self.notes {
            let _ = writeln!(s, "note: {note}");
        }
        s
    }

    /// The targeted ratios, one per line.
    pub fn render_ratios(&self) -> String {
        let r = &self.ratios;
        let mut s = String::from("ratios (issue 5 targets):");
        let lower = |name: &str, v: Option<f64>, target: Option<f64>| {
            let value = v.map_or("not measured".to_string(), |v| format!("{v:.2}x"));
            let verdict = match (v, target) {
                (Some(v), Some(t)) if v >= t => format!("  (target >= {t}x: met)"),
                (Some(_), Some(t)) => format!("  (target >= {t}x: NOT met)"),
                _ => String::new(),
            };
            format!("\n  {name:<44} {value}{verdict}")
        };
        s += &lower(
            "UDS RTT p99 / iceoryx2 event RTT p99",
            r.uds_p99_over_iceoryx2_event_p99,
            Some(RTT_RATIO_TARGET),
        );
        s += &lower(
            "UDP RTT p99 / iceoryx2 event RTT p99",
            r.udp_p99_over_iceoryx2_event_p99,
            Some(RTT_RATIO_TARGET),
        );
        s += &lower(
            "UDS RTT p99 / iceoryx2 busy RTT p99",
            r.uds_p99_over_iceoryx2_busy_p99,
            Some(RTT_RATIO_TARGET),
        );
        s += &lower(
            "UDP RTT p99 / iceoryx2 busy RTT p99",
            r.udp_p99_over_iceoryx2_busy_p99,
            Some(RTT_RATIO_TARGET),
        );
        let wake = r.loop_wake_p999_over_cyclictest_p999;
        let value = wake.map_or("not measured".to_string(), |v| format!("{v:.2}x"));
        let verdict = match wake {
            Some(v) if v <= WAKE_RATIO_TARGET => format!("  (target <= {WAKE_RATIO_TARGET}x: met)"),
            Some(_) => format!("  (target <= {WAKE_RATIO_TARGET}x: NOT met)"),
            None => String::new(),
        };
        let _ = write!(
            s,
            "\n  {:<44} {value}{verdict}",
            "loop wake-up p99.9 / cyclictest p99.9"
        );
        s
    }
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

fn first_line(s: &str, max_chars: usize) -> String {
    let line = s.lines().next().unwrap_or("");
    if line.chars().count() > max_chars {
        format!("{}...", line.chars().take(max_chars).collect::<String>())
    } else {
        line.to_string()
    }
}

/// The whole report, as written to `bench.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchReport {
    /// tdyn's version.
    pub tdyn_version: &'static str,
    /// Start of the report assembly [s since the Unix epoch].
    pub written_unix_s: u64,
    /// All figures are in nanoseconds.
    pub units: &'static str,
    /// Length of each part [s].
    pub duration_s: u64,
    /// Loop and cyclictest interval [us].
    pub interval_us: u64,
    /// cyclictest histogram bucket width [us]: its percentiles are exact to this.
    pub cyclictest_resolution_us: u64,
    /// Tick of the real loop.
    pub tick: Tick,
    /// SCHED_FIFO priority asked for.
    pub priority_requested: i32,
    /// Whether `/dev/cpu_dma_latency` was held at 0 us during the whole run (as cyclictest
    /// does for itself), keeping the CPUs out of deep idle states for every part.
    pub cpu_dma_latency_zero: bool,
    /// The machine.
    pub machine: MachineFacts,
    /// Steal over the whole run [% of CPU time].
    pub steal_percent_run: Option<f64>,
    /// Largest steal over the run or any part [%].
    pub steal_percent_max: f64,
    /// True when the figures measure the host rather than tdyn (steal or a hypervisor).
    pub host_bound: bool,
    /// The plain statement of that, when it holds.
    pub host_warning: Option<String>,
    /// The parts: no load, and with `--load` under stress-ng.
    pub parts: Vec<PartReport>,
    /// Things the reader should know (kernel not PREEMPT_RT, missing rights).
    pub notes: Vec<String>,
    /// One-paragraph reading of the run: host-bound or not, and each target met or not.
    pub verdict: String,
}

impl BenchReport {
    /// Puts the report together and computes the host warning and the verdict.
    pub fn assemble(
        args: &BenchArgs,
        machine: MachineFacts,
        parts: Vec<PartReport>,
        steal_percent_run: Option<f64>,
        dma_latency: Result<(), String>,
    ) -> BenchReport {
        let steal_percent_max = parts
            .iter()
            .map(PartReport::max_steal_percent)
            .chain(steal_percent_run)
            .fold(0.0, f64::max);
        let host_warning = host_warning(&machine, steal_percent_run, steal_percent_max);
        let mut notes = Vec::new();
        if let Err(e) = &dma_latency {
            notes.push(format!(
                "{e}: the loop and the transports ran with the default idle states, while cyclictest held /dev/cpu_dma_latency at 0 for itself, so its floor is optimistic"
            ));
        }
        if !machine.preempt_rt {
            notes.push(format!(
                "the kernel ({}) is not PREEMPT_RT: expect wake-up tails in the ms range; see deploy/REALTIME.md",
                machine.kernel_release
            ));
        }
        if machine.governor != "performance" && machine.governor != "unreadable" {
            notes.push(format!(
                "CPU governor is {:?}, not \"performance\": frequency changes add latency",
                machine.governor
            ));
        }
        let written_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let verdict = verdict(&parts, host_warning.as_deref(), args.duration);
        BenchReport {
            tdyn_version: env!("CARGO_PKG_VERSION"),
            written_unix_s,
            units: "ns",
            duration_s: args.duration,
            interval_us: INTERVAL_US,
            cyclictest_resolution_us: 1,
            tick: args.tick,
            priority_requested: args.priority,
            cpu_dma_latency_zero: dma_latency.is_ok(),
            machine,
            steal_percent_run,
            steal_percent_max,
            host_bound: host_warning.is_some(),
            host_warning,
            parts,
            notes,
            verdict,
        }
    }

    /// Everything for the terminal: machine line, each part's table and ratios, the host
    /// warning and the verdict.
    pub fn render_terminal(&self) -> String {
        let m = &self.machine;
        let mut s = format!(
            "tdyn bench: {} x {}, kernel {} ({}), governor {}, {}\n",
            m.cpu_count,
            m.cpu_model,
            m.kernel_release,
            if m.preempt_rt {
                "PREEMPT_RT"
            } else {
                "not PREEMPT_RT"
            },
            m.governor,
            if m.virtual_machine {
                format!(
                    "virtual machine ({})",
                    m.systemd_detect_virt
                        .as_deref()
                        .unwrap_or("hypervisor flag")
                )
            } else {
                "no hypervisor detected".to_string()
            },
        );
        let _ = writeln!(
            s,
            "{} s per part, interval {} us, SCHED_FIFO {} requested, /dev/cpu_dma_latency {}; cyclictest percentiles at 1 us resolution\n",
            self.duration_s,
            self.interval_us,
            self.priority_requested,
            if self.cpu_dma_latency_zero {
                "held at 0 us"
            } else {
                "not held"
            }
        );
        for part in &self.parts {
            let p = &part.priority;
            let show = |v: Option<i32>| v.map_or("none".to_string(), |v| v.to_string());
            let _ = writeln!(
                s,
                "{}priority obtained: cyclictest {}, loop {}, transports {}/{}\n",
                part.render_table(),
                show(p.cyclictest),
                show(p.controller_loop),
                show(p.transport_plant),
                show(p.transport_echo)
            );
        }
        for note in &self.notes {
            let _ = writeln!(s, "note: {note}");
        }
        if let Some(w) = &self.host_warning {
            let _ = writeln!(s, "\n!!! {w}");
        }
        let _ = write!(s, "\nverdict: {}", self.verdict);
        s
    }

    /// Writes `bench.json` into `dir`.
    pub fn write_json(&self, dir: &Path) -> anyhow::Result<PathBuf> {
        let path = dir.join("bench.json");
        let text = serde_json::to_string_pretty(self).context("cannot serialize the report")?;
        std::fs::write(&path, text + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(path)
    }

    /// `part/label: error` of every row or part that failed.
    pub fn failed_rows(&self) -> Vec<String> {
        let mut out = Vec::new();
        for part in &self.parts {
            if let Some(e) = &part.error {
                out.push(format!("{}: {}", part.name, first_line(e, 200)));
            }
            let mut seen_loop_error = false;
            for row in &part.rows {
                if let Some(e) = &row.error {
                    // The loop's five rows share one error: name it once.
                    if row.key.starts_with("loop_") || row.key == "end_to_end" {
                        if seen_loop_error {
                            continue;
                        }
                        seen_loop_error = true;
                        out.push(format!("{}/real loop: {}", part.name, first_line(e, 200)));
                    } else {
                        out.push(format!(
                            "{}/{}: {}",
                            part.name,
                            row.label,
                            first_line(e, 200)
                        ));
                    }
                }
            }
        }
        out
    }
}

/// The statement that the figures measure the host, when steal exceeds
/// [`STEAL_LIMIT_PERCENT`] or a hypervisor is detected.
pub fn host_warning(
    machine: &MachineFacts,
    steal_run: Option<f64>,
    steal_max: f64,
) -> Option<String> {
    let mut reasons = Vec::new();
    if machine.virtual_machine {
        let how = machine
            .systemd_detect_virt
            .clone()
            .or(machine.hypervisor_type.clone())
            .unwrap_or_else(|| "the hypervisor flag of /proc/cpuinfo".to_string());
        reasons.push(format!("this is a virtual machine ({how})"));
    }
    if steal_max > STEAL_LIMIT_PERCENT {
        reasons.push(format!(
            "the hypervisor stole {:.1} % of the CPU time during the run (up to {steal_max:.1} % in one part)",
            steal_run.unwrap_or(steal_max)
        ));
    }
    if reasons.is_empty() {
        return None;
    }
    Some(format!(
        "THESE FIGURES MEASURE THE HOST, NOT TDYN: {}. Wake-up and round-trip tails are set by when the host runs this machine's virtual CPUs; measure tdyn on bare metal with a PREEMPT_RT kernel (deploy/REALTIME.md).",
        reasons.join(" and ")
    ))
}

/// One paragraph: host-bound or not, then each target of issue 5, met or not, on the part
/// without load.
pub fn verdict(parts: &[PartReport], host_warning: Option<&str>, duration_s: u64) -> String {
    let mut out = Vec::new();
    if host_warning.is_some() {
        out.push("host-bound: these figures are the host's, not tdyn's".to_string());
    }
    let Some(part) = parts.iter().find(|p| !p.under_load && p.error.is_none()) else {
        out.push("nothing measured".to_string());
        return out.join("; ");
    };
    let r = &part.ratios;
    let rtt = match (
        r.uds_p99_over_iceoryx2_event_p99,
        r.udp_p99_over_iceoryx2_event_p99,
    ) {
        (Some(uds), Some(udp)) => {
            let met = uds >= RTT_RATIO_TARGET && udp >= RTT_RATIO_TARGET;
            format!(
                "iceoryx2 event RTT p99 is {} UDS and {} UDP (target {RTT_RATIO_TARGET}x lower: {})",
                times_lower(uds),
                times_lower(udp),
                if met { "met" } else { "not met" }
            )
        }
        _ => "iceoryx2 vs socket RTT: not measured".to_string(),
    };
    out.push(rtt);
    if let (Some(uds), Some(udp)) = (
        r.uds_p99_over_iceoryx2_busy_p99,
        r.udp_p99_over_iceoryx2_busy_p99,
    ) {
        out.push(format!(
            "busy-polled iceoryx2 RTT p99 is {} UDS and {} UDP",
            times_lower(uds),
            times_lower(udp)
        ));
    }
    out.push(match r.loop_wake_p999_over_cyclictest_p999 {
        Some(v) => format!(
            "loop wake-up p99.9 is {v:.2}x cyclictest's (target <= {WAKE_RATIO_TARGET}x: {})",
            if v <= WAKE_RATIO_TARGET {
                "met"
            } else {
                "not met"
            }
        ),
        None => "loop wake-up vs cyclictest: not measured".to_string(),
    });
    let misses = part
        .rows
        .iter()
        .find(|r| r.key == "loop_wake_latency")
        .and_then(|r| r.misses);
    out.push(match misses {
        Some(0) => format!("0 deadline misses in {duration_s} s without load (target: 0 in 60 s)"),
        Some(n) => format!(
            "{n} deadline misses in {duration_s} s without load (target: 0 in 60 s: not met)"
        ),
        None => "deadline misses: not measured".to_string(),
    });
    out.join("; ")
}

/// "2.5x lower than" for a ratio other/iceoryx2 of 2.5, "1.4x higher than" for 0.7.
fn times_lower(other_over_iox: f64) -> String {
    if other_over_iox >= 1.0 {
        format!("{other_over_iox:.1}x lower than")
    } else {
        format!("{:.1}x higher than", 1.0 / other_over_iox)
    }
}

/// Line colour of each series, fixed so that the two parts' plots match.
fn series_color(key: &str) -> plotters::style::RGBColor {
    use plotters::style::RGBColor;
    match key {
        "cyclictest" => RGBColor(0, 0, 0),
        "loop_wake_latency" => RGBColor(220, 20, 20),
        "loop_compute" => RGBColor(230, 130, 0),
        "loop_slack" => RGBColor(150, 110, 60),
        "loop_sample_age" => RGBColor(120, 120, 120),
        "end_to_end" => RGBColor(140, 40, 170),
        "iceoryx2_event_rtt" => RGBColor(20, 60, 220),
        "iceoryx2_busy_rtt" => RGBColor(0, 160, 170),
        "uds_rtt" => RGBColor(0, 140, 0),
        _ => RGBColor(210, 0, 160),
    }
}

/// Registers DejaVu Sans as plotters' "sans-serif" (the machine may have no system fonts).
fn register_font() -> anyhow::Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        )
        .is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded DejaVu font did not load"))
    }
}

/// Log-spaced bins per decade of the plotted histograms.
const BINS_PER_DECADE: f64 = 10.0;

/// Re-bins `(value [ns], count)` into log-spaced bins: `(bin index, bin centre [us], share
/// [%])`, empty bins left out (consecutive indices are neighbouring bins).
pub fn log_bins(hist: &[(u64, u64)]) -> Vec<(i64, f64, f64)> {
    let total: u64 = hist.iter().map(|h| h.1).sum();
    if total == 0 {
        return Vec::new();
    }
    let mut bins: BTreeMap<i64, u64> = BTreeMap::new();
    for &(ns, n) in hist {
        let us = (ns.max(1) as f64) / 1000.0;
        *bins
            .entry((us.log10() * BINS_PER_DECADE).floor() as i64)
            .or_default() += n;
    }
    bins.into_iter()
        .map(|(k, n)| {
            (
                k,
                10f64.powf((k as f64 + 0.5) / BINS_PER_DECADE),
                100.0 * n as f64 / total as f64,
            )
        })
        .collect()
}

/// Splits log bins into runs of neighbouring bins, so that the plot does not draw a line
/// across empty bins (which a log axis cannot show as zero).
fn contiguous_runs(bins: &[(i64, f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut last = None;
    for &(k, x, y) in bins {
        match (last, runs.last_mut()) {
            (Some(prev), Some(run)) if k == prev + 1 => run.push((x, y)),
            _ => runs.push(vec![(x, y)]),
        }
        last = Some(k);
    }
    runs
}

/// Percentile curve for the lower panel: `(latency [us], nines)` where nines =
/// -log10(1 - q): p50 -> 0.3, p90 -> 1, p99 -> 2, p99.9 -> 3; the maximum sits at
/// log10(count).
pub fn percentile_curve(row: &Row) -> Vec<(f64, f64)> {
    let Some(f) = row.figures else {
        return Vec::new();
    };
    if f.count == 0 {
        return Vec::new();
    }
    let max_nines = (f.count as f64).log10().max(3.0);
    if row.histogram.is_empty() {
        // Only the summary is known (the loop's figures come from its status topics).
        return vec![
            (f.p50_ns as f64 / 1000.0, 0.5f64.log10().abs()),
            (f.p99_ns as f64 / 1000.0, 2.0),
            (f.p999_ns as f64 / 1000.0, 3.0),
            (f.max_ns as f64 / 1000.0, max_nines),
        ];
    }
    // Samples beyond the histogram's range (cyclictest's overflows) count in the total and
    // end the curve at the maximum.
    let total = row.histogram.iter().map(|h| h.1).sum::<u64>().max(f.count);
    let mut out = Vec::new();
    let mut seen = 0u64;
    for &(ns, n) in &row.histogram {
        seen += n;
        let q = seen as f64 / total as f64;
        let nines = if seen >= total {
            max_nines
        } else {
            -(1.0 - q).log10()
        };
        out.push((ns.max(1) as f64 / 1000.0, nines.min(max_nines)));
    }
    if seen < total {
        out.push((f.max_ns.max(1) as f64 / 1000.0, max_nines));
    }
    out
}

/// A series with its log bins.
type Binned<'a> = (&'a Row, Vec<(i64, f64, f64)>);

fn plot_err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing the plot failed: {e}")
}

/// Draws the latency PNG of one part: above, histograms of every series that has one
/// (cyclictest and the transports); below, percentile curves of every series (the loop's
/// series, known only by their percentiles, as markers).
pub fn plot(part: &PartReport, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    register_font()?;
    let rows: Vec<&Row> = part
        .rows
        .iter()
        .filter(|r| r.figures.is_some_and(|f| f.count > 0))
        .collect();
    if rows.is_empty() {
        anyhow::bail!("no series measured in {}", part.name);
    }
    let (mut lo_us, mut hi_us) = (f64::MAX, 0f64);
    for r in &rows {
        if let Some(f) = r.figures {
            lo_us = lo_us.min(f.min_ns.max(100) as f64 / 1000.0);
            hi_us = hi_us.max(f.max_ns.max(1) as f64 / 1000.0);
        }
    }
    let (lo_us, hi_us) = (lo_us / 1.5, (hi_us * 1.5).max(lo_us * 10.0));

    let us_label = |x: &f64| {
        if *x >= 1.0 {
            format!("{x:.0}")
        } else {
            format!("{x:.1}")
        }
    };
    let share_label = |y: &f64| format!("{y}");
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let title = format!("tdyn bench latency, {}", part.name);
    let root = root.titled(&title, ("sans-serif", 24)).map_err(plot_err)?;
    let (upper, lower) = root.split_vertically(470);

    let binned: Vec<Binned> = rows
        .iter()
        .filter(|r| !r.histogram.is_empty())
        .map(|r| (*r, log_bins(&r.histogram)))
        .collect();
    let min_share = binned
        .iter()
        .flat_map(|(_, b)| b.iter().map(|p| p.2))
        .fold(100.0, f64::min);
    let mut hist_chart = ChartBuilder::on(&upper)
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (lo_us..hi_us).log_scale(),
            ((min_share / 2.0).max(1e-6)..100.0).log_scale(),
        )
        .map_err(plot_err)?;
    hist_chart
        .configure_mesh()
        .x_desc("latency [us] (log)")
        .x_label_formatter(&us_label)
        .y_desc("share of samples per bin [%] (log)")
        .y_label_formatter(&share_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(plot_err)?;
    let color_of = series_color;
    for (row, bins) in &binned {
        let c = color_of(row.key);
        for (i, run) in contiguous_runs(bins).into_iter().enumerate() {
            // A lone bin would be an invisible zero-length line: mark it with a dot.
            let dots = if run.len() == 1 {
                run.clone()
            } else {
                Vec::new()
            };
            hist_chart
                .draw_series(dots.into_iter().map(|p| Circle::new(p, 3, c.filled())))
                .map_err(plot_err)?;
            let series = hist_chart
                .draw_series(LineSeries::new(run, c.stroke_width(2)))
                .map_err(plot_err)?;
            if i == 0 {
                series.label(row.label).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            }
        }
    }
    hist_chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(plot_err)?;

    let curves: Vec<(&Row, Vec<(f64, f64)>)> =
        rows.iter().map(|r| (*r, percentile_curve(r))).collect();
    let top = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.1))
        .fold(3.0, f64::max)
        .ceil()
        + 0.2;
    // Ticks at whole nines: 0, 90, 99, 99.9, ...
    let nines_label = |y: &f64| {
        let pct = 100.0 * (1.0 - 10f64.powf(-*y));
        format!("{pct:.4}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    };
    let mut pct_chart = ChartBuilder::on(&lower)
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(70)
        .build_cartesian_2d((lo_us..hi_us).log_scale(), 0.0..top)
        .map_err(plot_err)?;
    pct_chart
        .configure_mesh()
        .x_desc("latency [us] (log)")
        .x_label_formatter(&us_label)
        .y_desc("percentile [%]")
        .y_labels(top.floor() as usize + 1)
        .y_max_light_lines(1)
        .y_label_formatter(&nines_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(plot_err)?;
    for (row, curve) in &curves {
        let c = color_of(row.key);
        if row.histogram.is_empty() {
            // Percentile markers only: p50, p99, p99.9, max.
            pct_chart
                .draw_series(curve.iter().map(|&p| Circle::new(p, 5, c.filled())))
                .map_err(plot_err)?
                .label(format!("{} (p50/p99/p99.9/max)", row.label))
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, c.filled()));
        } else {
            pct_chart
                .draw_series(LineSeries::new(curve.iter().copied(), c.stroke_width(2)))
                .map_err(plot_err)?
                .label(row.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
    }
    pct_chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figures(p50_us: u64, p99_us: u64, p999_us: u64) -> FiguresNs {
        FiguresNs {
            count: 10_000,
            min_ns: 1_000,
            p50_ns: p50_us * 1000,
            p99_ns: p99_us * 1000,
            p999_ns: p999_us * 1000,
            max_ns: p999_us * 2000,
        }
    }

    fn sample_part() -> PartReport {
        let mut part = PartReport::new("no load", None);
        let mut cyc = Row::empty("cyclictest", "cyclictest");
        cyc.figures = Some(figures(100, 800, 2000));
        cyc.misses = Some(3);
        cyc.steal_percent = Some(18.25);
        cyc.histogram = vec![(100_500, 9_000), (800_500, 990), (2_000_500, 10)];
        part.rows.push(cyc);
        let lf = LoopFigures {
            wake_latency: Figures {
                count: 10_000,
                min_ns: 1,
                p50_ns: 1,
                p99_ns: 1,
                p999_ns: 2_400_000,
                max_ns: 3_000_000,
            },
            deadline_misses: 2,
            max_consecutive_misses: 1,
            cycles: 10_000,
            ..LoopFigures::default()
        };
        part.rows.extend(Row::from_loop(&lf, Some(10.0)));
        for (t, p99) in [
            (Transport::IoxEvent, 100),
            (Transport::IoxBusy, 4),
            (Transport::Uds, 400),
            (Transport::Udp, 200),
        ] {
            let mut row = Row::empty(transport_key(t), t.label());
            row.figures = Some(figures(p99 / 2, p99, p99 * 2));
            row.misses = Some(0);
            part.rows.push(row);
        }
        part.steal_percent_whole = Some(12.0);
        part.finish();
        part
    }

    fn vm() -> MachineFacts {
        MachineFacts {
            kernel_release: "6.1.0".into(),
            kernel_version: "#1 SMP PREEMPT_DYNAMIC".into(),
            realtime_file_exists: false,
            realtime_value: None,
            preempt_rt: false,
            cpu_count: 2,
            cpu_model: "Xeon".into(),
            governor: "unreadable".into(),
            hypervisor_type: None,
            cpuinfo_hypervisor_flag: true,
            systemd_detect_virt: Some("kvm".into()),
            virtual_machine: true,
        }
    }

    #[test]
    fn ratios_follow_the_issue_targets() {
        let r = sample_part().ratios;
        assert_eq!(r.uds_p99_over_iceoryx2_event_p99, Some(4.0));
        assert_eq!(r.udp_p99_over_iceoryx2_event_p99, Some(2.0));
        assert_eq!(r.uds_p99_over_iceoryx2_busy_p99, Some(100.0));
        assert_eq!(r.loop_wake_p999_over_cyclictest_p999, Some(1.2));
    }

    #[test]
    fn table_has_the_rows_and_columns_of_the_issue() {
        let t = sample_part().render_table();
        let rows: Vec<&str> = t.lines().collect();
        assert!(
            rows[1].contains("min")
                && rows[1].contains("p99.9")
                && rows[1].contains("misses")
                && rows[1].contains("steal %")
        );
        for label in [
            "cyclictest",
            "loop wake-up latency",
            "loop compute",
            "end-to-end",
            "iceoryx2 event RTT",
            "iceoryx2 busy RTT",
            "UDS RTT",
            "UDP RTT",
        ] {
            assert!(
                t.lines().any(|l| l.starts_with(label)),
                "missing row {label}:\n{t}"
            );
        }
        assert!(!t.contains("loop slack"), "slack is JSON only");
        let cyc = t.lines().find(|l| l.starts_with("cyclictest")).unwrap();
        assert!(
            cyc.contains("100.0")
                && cyc.contains("800.0")
                && cyc.contains("3 late")
                && cyc.contains("18.2"),
            "{cyc}"
        );
        let wake = t.lines().find(|l| l.starts_with("loop wake-up")).unwrap();
        assert!(wake.contains("2 (max run 1)"), "{wake}");
        assert!(t.contains("UDP RTT p99 / iceoryx2 event RTT p99") && t.contains("NOT met"));
    }

    #[test]
    fn skipped_and_failed_rows_say_why() {
        let mut part = PartReport::new("no load", None);
        part.rows.extend(Row::loop_skipped("--skip-loop"));
        part.rows.push(Row::failed(
            "cyclictest",
            "cyclictest",
            "cyclictest is not installed: install rt-tests\nmore",
        ));
        let t = part.render_table();
        assert!(t.contains("skipped (--skip-loop)"));
        assert!(
            t.contains("FAILED: cyclictest is not installed: install rt-tests")
                && !t.contains("more")
        );
    }

    #[test]
    fn json_carries_figures_in_ns_machine_and_host_warning() {
        let args = BenchArgs {
            duration: 10,
            load: false,
            tick: Tick::Timer,
            out: PathBuf::from("out/bench"),
            priority: 80,
            skip_loop: false,
            skip_cyclictest: false,
            skip_transports: false,
            warmup: 1000,
            round_trips: None,
        };
        let report = BenchReport::assemble(&args, vm(), vec![sample_part()], Some(18.3), Ok(()));
        let v: serde_json::Value = serde_json::to_value(&report).unwrap();
        assert_eq!(v["units"], "ns");
        assert_eq!(v["machine"]["virtual_machine"], true);
        assert_eq!(v["host_bound"], true);
        assert!(
            v["host_warning"]
                .as_str()
                .unwrap()
                .contains("MEASURE THE HOST, NOT TDYN")
        );
        assert!(v["verdict"].as_str().unwrap().starts_with("host-bound"));
        let part = &v["parts"][0];
        assert_eq!(part["rows"][0]["key"], "cyclictest");
        assert_eq!(part["rows"][0]["figures"]["p99_ns"], 800_000);
        assert!(
            part["rows"][0].get("histogram").is_none(),
            "histograms stay out of the JSON"
        );
        assert_eq!(part["ratios"]["uds_p99_over_iceoryx2_event_p99"], 4.0);
        assert_eq!(part["priority"]["requested"], 0);
        assert!(
            report
                .render_terminal()
                .contains("!!! THESE FIGURES MEASURE THE HOST")
        );
    }

    #[test]
    fn host_warning_needs_steal_or_a_hypervisor() {
        let mut bare = vm();
        bare.virtual_machine = false;
        assert_eq!(host_warning(&bare, Some(0.5), 1.9), None);
        let w = host_warning(&bare, Some(3.0), 5.0).unwrap();
        assert!(w.contains("stole 3.0 %") && !w.contains("virtual machine"));
        assert!(
            host_warning(&vm(), Some(0.0), 0.0)
                .unwrap()
                .contains("virtual machine (kvm)")
        );
    }

    #[test]
    fn log_bins_and_percentiles_cover_all_samples() {
        let bins = log_bins(&[(1_000, 50), (1_100, 40), (1_400, 1), (100_000, 9)]);
        let total: f64 = bins.iter().map(|b| b.2).sum();
        assert!((total - 100.0).abs() < 1e-9);
        assert_eq!(bins.len(), 3);
        let runs = contiguous_runs(&bins);
        assert_eq!(
            runs.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![2, 1],
            "{bins:?}"
        );
        let part = sample_part();
        let curve = percentile_curve(&part.rows[0]);
        assert_eq!(curve.len(), 3, "{curve:?}");
        assert!(
            (curve[0].1 - 1.0).abs() < 1e-9,
            "90 % at the first bucket: {curve:?}"
        );
        let markers = percentile_curve(
            part.rows
                .iter()
                .find(|r| r.key == "loop_wake_latency")
                .unwrap(),
        );
        assert_eq!(markers.len(), 4);
    }

    #[test]
    fn plot_writes_a_png() {
        let dir = std::env::temp_dir().join(format!("tdyn-bench-plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("latency.png");
        plot(&sample_part(), &path).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
