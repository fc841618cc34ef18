//! The report of one bench run, in parts:
//! - this module: the data (rows, slices, ratios, parts, the whole report) and how it is
//!   assembled from the measurements;
//! - [`table`]: the text for the terminal,
//! - [`json`]: writing `bench.json`,
//! - [`plot`]: drawing `latency.png` per part,
//! - [`verdict`]: the targets, the host warning and the one-paragraph verdict.
//!
//! All figures are kept in nanoseconds (JSON keys end in `_ns`); the terminal shows
//! microseconds.

pub mod json;
pub mod plot;
pub mod table;
pub mod verdict;

use std::collections::BTreeMap;

use serde::Serialize;
use tdyn_protocol::Figures;

use crate::cyclictest::CyclictestResult;
use crate::dist::{Dist, Spread, pooled_figures};
use crate::machine::MachineFacts;
use crate::transport::{Transport, TransportResult};
use crate::{BenchArgs, INTERVAL_US, LoopFigures, Tick};

pub use verdict::{RTT_RATIO_TARGET, STEAL_LIMIT_PERCENT, WAKE_RATIO_TARGET, host_warning};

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

impl From<FiguresNs> for Figures {
    fn from(f: FiguresNs) -> Self {
        Figures {
            count: f.count,
            min_ns: f.min_ns,
            p50_ns: f.p50_ns,
            p99_ns: f.p99_ns,
            p999_ns: f.p999_ns,
            max_ns: f.max_ns,
        }
    }
}

/// One series of the report, over the whole part (all slices).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// Stable key (`cyclictest`, `loop_wake_latency`, `iceoryx2_event_rtt`, ...).
    pub key: &'static str,
    /// Label in the table and the plot.
    pub label: &'static str,
    /// Shown in the terminal table and the plot (all rows are in the JSON).
    #[serde(skip)]
    pub in_table: bool,
    /// The figures [ns], when measured.
    pub figures: Option<FiguresNs>,
    /// How the figures were obtained: `exact` (from a histogram) or `pooled from N slices'
    /// percentiles` (the loop's series, see [`crate::dist`]).
    pub figures_from: Option<String>,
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
    /// Why the row was not measured (a `--skip-*` flag, ctrl-c).
    pub skipped: Option<String>,
    /// Why the measurement failed.
    pub error: Option<String>,
    /// What is known of the distribution, for the plot.
    #[serde(skip)]
    pub dist: Dist,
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
pub const LOOP_ROWS: [(&str, &str, bool); 5] = [
    ("loop_wake_latency", "loop wake-up latency", true),
    ("loop_compute", "loop compute", true),
    ("loop_slack", "loop slack", false),
    ("loop_sample_age", "loop sample age", false),
    ("end_to_end", "end-to-end", true),
];

impl Row {
    /// A row with nothing in it yet.
    pub fn empty(key: &'static str, label: &'static str) -> Row {
        Row {
            key,
            label,
            in_table: true,
            figures: None,
            figures_from: None,
            avg_ns: None,
            misses: None,
            misses_meaning: None,
            max_consecutive_misses: None,
            warmup_round_trips: None,
            steal_percent: None,
            skipped: None,
            error: None,
            dist: Dist::Unknown,
        }
    }

    /// A row left out by a `--skip-*` flag (or by ctrl-c).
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

    /// The cyclictest row (of one run, or of the slices merged).
    pub fn from_cyclictest(r: &CyclictestResult, steal_percent: Option<f64>) -> Row {
        Row {
            figures: Some(r.figures.into()),
            figures_from: Some("exact (1 us histogram)".into()),
            avg_ns: r.avg_ns,
            misses: Some(r.late_by_a_period),
            misses_meaning: Some("wake-ups late by at least one 1000 us interval"),
            steal_percent,
            // Bucket i holds [i, i+1) us: plot it at its middle.
            dist: Dist::Buckets(
                r.histogram_us
                    .iter()
                    .map(|&(us, n)| (us * 1000 + 500, n))
                    .collect(),
            ),
            ..Row::empty("cyclictest", "cyclictest")
        }
    }

    /// The loop's rows (wake-up, compute, slack, sample age, end-to-end) from the slices'
    /// figures, pooled (see [`crate::dist`]); misses added, the longest run kept.
    pub fn from_loop_slices(slices: &[LoopFigures], steal_percent: Option<f64>) -> Vec<Row> {
        let pick: [fn(&LoopFigures) -> Figures; 5] = [
            |f| f.wake_latency,
            |f| f.compute,
            |f| f.slack,
            |f| f.sample_age,
            |f| f.end_to_end,
        ];
        let from = if slices.len() == 1 {
            "exact (one run's percentiles)".to_string()
        } else {
            format!(
                "pooled from {} slices' percentiles (the controller and the plant report percentiles, not histograms)",
                slices.len()
            )
        };
        LOOP_ROWS
            .iter()
            .zip(pick)
            .map(|(&(key, label, in_table), pick)| {
                let per_slice: Vec<Figures> = slices.iter().map(pick).collect();
                let mut row = Row {
                    in_table,
                    figures: Some(pooled_figures(&per_slice).into()),
                    figures_from: Some(from.clone()),
                    steal_percent,
                    dist: Dist::Percentiles(per_slice),
                    ..Row::empty(key, label)
                };
                if key == "loop_wake_latency" {
                    row.misses = Some(slices.iter().map(|f| f.deadline_misses).sum());
                    row.max_consecutive_misses =
                        slices.iter().map(|f| f.max_consecutive_misses).max();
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
            figures_from: Some("exact (HDR histogram, 3 significant digits)".into()),
            avg_ns: (!r.rtt.is_empty()).then(|| r.rtt.histogram().mean().round() as u64),
            misses: Some(r.lost),
            misses_meaning: Some("round trips without an answer within 1 s"),
            warmup_round_trips: Some(r.warmup),
            steal_percent,
            dist: Dist::Buckets(
                r.rtt
                    .histogram()
                    .iter_recorded()
                    .map(|v| (v.value_iterated_to(), v.count_at_value()))
                    .collect(),
            ),
            ..Row::empty(transport_key(r.transport), r.transport.label())
        }
    }
}

/// One slice of a part: cyclictest for a few seconds, then the real loop for as long.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SliceReport {
    /// 0, 1, ...
    pub index: usize,
    /// Length of each of its two runs [s].
    pub duration_s: u64,
    /// cyclictest's figures.
    pub cyclictest: Option<FiguresNs>,
    /// cyclictest's wake-ups late by a whole interval.
    pub cyclictest_late_by_a_period: Option<u64>,
    /// The loop's wake-up latency.
    pub loop_wake_latency: Option<FiguresNs>,
    /// The loop's deadline misses.
    pub loop_deadline_misses: Option<u64>,
    /// Loop wake-up p99.9 / cyclictest p99.9 in this slice.
    pub loop_wake_p999_over_cyclictest_p999: Option<f64>,
    /// Steal during the slice [% of CPU time].
    pub steal_percent: Option<f64>,
    /// What failed in this slice.
    pub errors: Vec<String>,
}

impl SliceReport {
    /// A slice with nothing measured yet.
    pub fn new(index: usize, duration_s: u64) -> SliceReport {
        SliceReport {
            index,
            duration_s,
            cyclictest: None,
            cyclictest_late_by_a_period: None,
            loop_wake_latency: None,
            loop_deadline_misses: None,
            loop_wake_p999_over_cyclictest_p999: None,
            steal_percent: None,
            errors: Vec::new(),
        }
    }

    /// Computes the slice's ratio once both sides are in.
    pub fn finish(&mut self) {
        self.loop_wake_p999_over_cyclictest_p999 = ratio(
            self.loop_wake_latency.map(|f| f.p999_ns),
            self.cyclictest.map(|f| f.p999_ns),
        );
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

/// `a / b` when both are known and positive.
fn ratio(a: Option<u64>, b: Option<u64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if a > 0 && b > 0 => Some(a as f64 / b as f64),
        _ => None,
    }
}

/// The ratios the targets are judged on (`None` where a side was not measured).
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
    /// Loop wake-up p99.9 / cyclictest p99.9 over the whole part (target <= 1.5).
    pub loop_wake_p999_over_cyclictest_p999: Option<f64>,
    /// The same ratio per slice: median, min, max over the slices where both ran.
    pub loop_wake_p999_over_cyclictest_p999_per_slice: Option<Spread>,
}

impl Ratios {
    /// The ratios from a part's rows and slices.
    pub fn from_part(rows: &[Row], slices: &[SliceReport]) -> Ratios {
        let fig = |key: &str| rows.iter().find(|r| r.key == key).and_then(|r| r.figures);
        let p99 = |key: &str| fig(key).map(|f| f.p99_ns);
        let p999 = |key: &str| fig(key).map(|f| f.p999_ns);
        let per_slice: Vec<f64> = slices
            .iter()
            .filter_map(|s| s.loop_wake_p999_over_cyclictest_p999)
            .collect();
        Ratios {
            uds_p99_over_iceoryx2_event_p99: ratio(p99("uds_rtt"), p99("iceoryx2_event_rtt")),
            udp_p99_over_iceoryx2_event_p99: ratio(p99("udp_rtt"), p99("iceoryx2_event_rtt")),
            uds_p99_over_iceoryx2_busy_p99: ratio(p99("uds_rtt"), p99("iceoryx2_busy_rtt")),
            udp_p99_over_iceoryx2_busy_p99: ratio(p99("udp_rtt"), p99("iceoryx2_busy_rtt")),
            loop_wake_p999_over_cyclictest_p999: ratio(
                p999("loop_wake_latency"),
                p999("cyclictest"),
            ),
            loop_wake_p999_over_cyclictest_p999_per_slice: Spread::of(&per_slice),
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
    /// The series over the whole part.
    pub rows: Vec<Row>,
    /// cyclictest and the loop, slice by slice.
    pub slices: Vec<SliceReport>,
    /// Steal per sub-part (`cyclictest`, `loop`, each transport's row key) [% of CPU time].
    pub steal_percent: BTreeMap<String, f64>,
    /// Steal over the whole part [%].
    pub steal_percent_whole: Option<f64>,
    /// The targeted ratios.
    pub ratios: Ratios,
    /// Priorities asked for and obtained.
    pub priority: PriorityObtained,
    /// Controller cycles of the loop, all slices.
    pub loop_cycles: Option<u64>,
    /// Warnings (missing rights, killed helpers, failed slices).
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
            slices: Vec::new(),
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

    /// Computes the ratios once all rows and slices are in.
    pub fn finish(&mut self) {
        for s in &mut self.slices {
            s.finish();
        }
        self.ratios = Ratios::from_part(&self.rows, &self.slices);
    }

    /// Largest steal of any sub-part or the whole part [%].
    pub fn max_steal_percent(&self) -> f64 {
        self.steal_percent
            .values()
            .copied()
            .chain(self.steal_percent_whole)
            .fold(0.0, f64::max)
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
    /// Total length of cyclictest, and of the loop, in each part [s].
    pub duration_s: u64,
    /// Length of each slice [s] (cyclictest and the loop alternate slice by slice).
    pub slice_s: Vec<u64>,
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
        slice_s: Vec<u64>,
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
        let verdict = verdict::verdict(&parts, host_warning.as_deref(), args.duration);
        BenchReport {
            tdyn_version: env!("CARGO_PKG_VERSION"),
            written_unix_s,
            units: "ns",
            duration_s: args.duration,
            slice_s,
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

    /// `part/label: error` of every row or part that failed.
    pub fn failed_rows(&self) -> Vec<String> {
        let mut out = Vec::new();
        for part in &self.parts {
            if let Some(e) = &part.error {
                out.push(format!("{}: {}", part.name, table::first_line(e, 200)));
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
                        out.push(format!(
                            "{}/real loop: {}",
                            part.name,
                            table::first_line(e, 200)
                        ));
                    } else {
                        out.push(format!(
                            "{}/{}: {}",
                            part.name,
                            row.label,
                            table::first_line(e, 200)
                        ));
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::path::PathBuf;

    pub fn figures(p50_us: u64, p99_us: u64, p999_us: u64) -> FiguresNs {
        FiguresNs {
            count: 10_000,
            min_ns: 1_000,
            p50_ns: p50_us * 1000,
            p99_ns: p99_us * 1000,
            p999_ns: p999_us * 1000,
            max_ns: p999_us * 2000,
        }
    }

    /// A part of two slices: cyclictest p99.9 2000 us in both; the loop's wake-up p99.9
    /// 2400 us in the first and 1000 us in the second.
    pub fn sample_part() -> PartReport {
        let mut part = PartReport::new("no load", None);
        let mut cyc = Row::empty("cyclictest", "cyclictest");
        cyc.figures = Some(figures(100, 800, 2000));
        cyc.misses = Some(3);
        cyc.steal_percent = Some(18.25);
        cyc.dist = Dist::Buckets(vec![(100_500, 9_000), (800_500, 990), (2_000_500, 10)]);
        part.rows.push(cyc);
        let slice = |p999_ns: u64| LoopFigures {
            wake_latency: Figures {
                count: 5_000,
                min_ns: 1,
                p50_ns: 1,
                p99_ns: 1,
                p999_ns,
                max_ns: 3_000_000,
            },
            compute: Figures {
                count: 5_000,
                min_ns: 2_000,
                p50_ns: 15_000,
                p99_ns: 30_000,
                p999_ns: 45_000,
                max_ns: 120_000,
            },
            end_to_end: Figures {
                count: 5_000,
                min_ns: 500_000,
                p50_ns: 680_000,
                p99_ns: 720_000,
                p999_ns: 820_000,
                max_ns: 970_000,
            },
            deadline_misses: 1,
            max_consecutive_misses: 1,
            cycles: 5_000,
            ..LoopFigures::default()
        };
        part.rows.extend(Row::from_loop_slices(
            &[slice(2_400_000), slice(1_000_000)],
            Some(10.0),
        ));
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
        for (i, loop_p999) in [2_400_000, 1_000_000].into_iter().enumerate() {
            let mut s = SliceReport::new(i, 5);
            s.cyclictest = Some(figures(100, 800, 2000));
            s.loop_wake_latency = Some(FiguresNs {
                p999_ns: loop_p999,
                ..figures(1, 1, 1)
            });
            part.slices.push(s);
        }
        part.steal_percent_whole = Some(12.0);
        part.finish();
        part
    }

    pub fn vm() -> MachineFacts {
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

    pub fn args() -> BenchArgs {
        BenchArgs {
            duration: 10,
            slices: Some(2),
            load: false,
            tick: Tick::Timer,
            out: PathBuf::from("out/bench"),
            priority: 80,
            skip_loop: false,
            skip_cyclictest: false,
            skip_transports: false,
            warmup: 1000,
            round_trips: None,
            recorder: false,
        }
    }

    #[test]
    fn ratios_follow_the_targets_whole_part_and_per_slice() {
        let r = sample_part().ratios;
        assert_eq!(r.uds_p99_over_iceoryx2_event_p99, Some(4.0));
        assert_eq!(r.udp_p99_over_iceoryx2_event_p99, Some(2.0));
        assert_eq!(r.uds_p99_over_iceoryx2_busy_p99, Some(100.0));
        let s = r.loop_wake_p999_over_cyclictest_p999_per_slice.unwrap();
        assert_eq!((s.n, s.min, s.max, s.median), (2, 0.5, 1.2, 0.85));
        // The whole-part ratio uses the pooled loop figures: between the two slices' ratios.
        let whole = r.loop_wake_p999_over_cyclictest_p999.unwrap();
        assert!((0.5..=1.2).contains(&whole), "{whole}");
    }

    #[test]
    fn loop_rows_add_misses_over_slices_and_say_how_they_were_pooled() {
        let part = sample_part();
        let wake = part
            .rows
            .iter()
            .find(|r| r.key == "loop_wake_latency")
            .unwrap();
        assert_eq!(wake.misses, Some(2));
        assert_eq!(wake.max_consecutive_misses, Some(1));
        assert_eq!(wake.figures.unwrap().count, 10_000);
        assert!(
            wake.figures_from
                .as_deref()
                .unwrap()
                .contains("pooled from 2 slices")
        );
    }
}
