//! The report of one bench run, in parts:
//! - this module: the data (rows, slices, ratios, parts, the whole report) and how it is
//!   assembled from the measurements;
//! - [`table`]: the text for the terminal,
//! - [`json`]: writing `bench.json`,
//! - [`plot`]: drawing `latency.png` per part,
//! - [`verdict`]: the targets, the host warning and the one-paragraph verdict;
//! - [`compare`]: every mode against the state tick (ratios, spread, CPU), the spinning
//!   state tick against its floor.
//!
//! All figures are kept in nanoseconds (JSON keys end in `_ns`); the terminal shows
//! microseconds.

pub mod compare;
pub mod json;
pub mod plot;
pub mod table;
pub mod verdict;

use std::collections::BTreeMap;

use serde::Serialize;
use tdyn_protocol::Figures;

use tdyn_rt::{LockReport, WaitMode};

use crate::cyclictest::CyclictestResult;
use crate::dist::{Dist, Spread, pooled_figures};
use crate::machine::MachineFacts;
use crate::modes::LoopMode;
use crate::procfs::{ThreadDelta, ThreadInfo};
use crate::real_loop::StateCounts;
use crate::transport::{Transport, TransportResult};
use crate::{BenchArgs, INTERVAL_US, LoopFigures, Tick};

pub use verdict::{
    E2E_LOCKED_OVER_STATE_TARGET, E2E_LOCKED_OVER_TIMER_TARGET, RTT_RATIO_TARGET,
    STEAL_LIMIT_PERCENT, WAKE_RATIO_TARGET, host_warning,
};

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

/// One slice of a part: cyclictest for a few seconds, then each mode of the real loop for
/// as long.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SliceReport {
    /// 0, 1, ...
    pub index: usize,
    /// Length of each of its runs [s].
    pub duration_s: u64,
    /// cyclictest's figures.
    pub cyclictest: Option<FiguresNs>,
    /// cyclictest's wake-ups late by a whole interval.
    pub cyclictest_late_by_a_period: Option<u64>,
    /// Each mode of the loop that ran in this slice, in the order they ran.
    pub loops: Vec<SliceLoop>,
    /// Steal during the slice [% of CPU time].
    pub steal_percent: Option<f64>,
    /// What failed in this slice.
    pub errors: Vec<String>,
}

/// One mode of the loop in one slice.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SliceLoop {
    /// The mode's name (`locked+hybrid`).
    pub mode: String,
    /// Its wake-up latency.
    pub wake_latency: FiguresNs,
    /// Its end to end.
    pub end_to_end: FiguresNs,
    /// Its deadline misses.
    pub deadline_misses: u64,
    /// Loop wake-up p99.9 / cyclictest p99.9 in this slice (modes with a schedule of their
    /// own only: the state tick's wake-up is 0 by definition).
    pub wake_p999_over_cyclictest_p999: Option<f64>,
}

impl SliceReport {
    /// A slice with nothing measured yet.
    pub fn new(index: usize, duration_s: u64) -> SliceReport {
        SliceReport {
            index,
            duration_s,
            cyclictest: None,
            cyclictest_late_by_a_period: None,
            loops: Vec::new(),
            steal_percent: None,
            errors: Vec::new(),
        }
    }

    /// Adds one mode's run.
    pub fn add_loop(&mut self, mode: LoopMode, f: &LoopFigures) {
        self.loops.push(SliceLoop {
            mode: mode.name(),
            wake_latency: f.wake_latency.into(),
            end_to_end: f.end_to_end.into(),
            deadline_misses: f.deadline_misses,
            wake_p999_over_cyclictest_p999: None,
        });
    }

    /// The run of `mode` in this slice.
    pub fn loop_of(&self, mode: &str) -> Option<&SliceLoop> {
        self.loops.iter().find(|l| l.mode == mode)
    }

    /// Computes the slice's ratios once all sides are in.
    pub fn finish(&mut self, modes: &[LoopMode]) {
        let cyc = self.cyclictest.map(|f| f.p999_ns);
        for l in &mut self.loops {
            let scheduled = modes
                .iter()
                .find(|m| m.name() == l.mode)
                .is_some_and(LoopMode::has_schedule);
            l.wake_p999_over_cyclictest_p999 = scheduled
                .then(|| ratio(Some(l.wake_latency.p999_ns), cyc))
                .flatten();
        }
    }
}

/// What the phase lock did in a mode's slices, added up.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LockSummary {
    /// Releases of all slices.
    pub releases: u64,
    /// Of those, made while locked.
    pub locked_releases: u64,
    /// Share of releases made while locked [%].
    pub locked_percent: f64,
    /// Slices in which it locked.
    pub slices_locked: usize,
    /// Slices.
    pub slices: usize,
    /// Longest start until the first lock [releases].
    pub first_lock_after_releases_max: Option<u64>,
    /// Locks lost.
    pub losses: u64,
    /// Late states waited for, and of those not come within the grace time.
    pub late_waited: u64,
    /// Late states that did not come within the grace time.
    pub late_missed: u64,
    /// Longest wait for a late state [ns].
    pub late_wait_max_ns: u64,
    /// The plant's clock rate against the controller's, per slice [ppm].
    pub plant_offset_ppm: Option<Spread>,
    /// Largest |phase error| p99 of a slice while locked [ns].
    pub abs_error_p99_ns_max: u64,
    /// Largest step of a release away from `previous + period` [ns].
    pub max_step_ns: u64,
    /// The learned wake-up lead at the end of each slice [ns].
    pub lead_ns: Option<Spread>,
}

impl LockSummary {
    /// The slices' lock reports as one; `None` when there are none.
    pub fn of(reports: &[&LockReport]) -> Option<LockSummary> {
        if reports.is_empty() {
            return None;
        }
        let sum = |f: fn(&LockReport) -> u64| reports.iter().map(|r| f(r)).sum::<u64>();
        let releases = sum(|r| r.releases);
        let locked = sum(|r| r.locked_releases);
        let ppm: Vec<f64> = reports
            .iter()
            .filter(|r| r.first_lock_after_releases.is_some())
            .map(|r| r.plant_offset_ppm)
            .collect();
        Some(LockSummary {
            releases,
            locked_releases: locked,
            locked_percent: if releases > 0 {
                100.0 * locked as f64 / releases as f64
            } else {
                0.0
            },
            slices_locked: ppm.len(),
            slices: reports.len(),
            first_lock_after_releases_max: reports
                .iter()
                .filter_map(|r| r.first_lock_after_releases)
                .max(),
            losses: sum(|r| r.losses),
            late_waited: sum(|r| r.late_waited),
            late_missed: sum(|r| r.late_missed),
            late_wait_max_ns: reports
                .iter()
                .map(|r| r.late_wait_max_ns)
                .max()
                .unwrap_or(0),
            plant_offset_ppm: Spread::of(&ppm),
            abs_error_p99_ns_max: reports.iter().map(|r| r.abs_error_ns[3]).max().unwrap_or(0),
            max_step_ns: reports.iter().map(|r| r.max_step_ns).max().unwrap_or(0),
            lead_ns: Spread::of(
                &reports
                    .iter()
                    .map(|r| r.lead_ns as f64)
                    .collect::<Vec<f64>>(),
            ),
        })
    }
}

/// One mode of the real loop over all slices of a part.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopPart {
    /// The mode's name (`state`, `timer`, `locked`, `locked+hybrid`, ...).
    pub mode: String,
    /// What released the controller's cycles.
    pub tick: Tick,
    /// How it waited.
    pub wait: WaitMode,
    /// Whether its wake-up latency is measured against a schedule of its own (not for the
    /// state tick, whose wake-up latency is 0 by definition).
    pub has_schedule: bool,
    /// Wake-up, compute, slack, sample age, end to end, over all slices.
    pub rows: Vec<Row>,
    /// Controller cycles, all slices.
    pub cycles: u64,
    /// Releases and the states they used, after each slice's start-up.
    pub states: StateCounts,
    /// What the phase lock did.
    pub lock: Option<LockSummary>,
    /// The controller's loop thread over the measured stretches (`/proc`).
    pub controller_thread: Option<ThreadDelta>,
    /// Its share of a CPU [%]: the CPU cost of the mode.
    pub controller_cpu_percent: Option<f64>,
    /// The plant's loop thread over the same stretches.
    pub plant_thread: Option<ThreadDelta>,
    /// Its share of a CPU [%].
    pub plant_cpu_percent: Option<f64>,
    /// The controller's threads as `/proc` showed them in the first slice.
    pub controller_threads: Vec<ThreadInfo>,
    /// The plant's threads.
    pub plant_threads: Vec<ThreadInfo>,
    /// SCHED_FIFO priority the controller loop obtained.
    pub priority_obtained: Option<i32>,
    /// Steal during this mode's runs [% of CPU time].
    pub steal_percent: Option<f64>,
    /// Loop wake-up p99.9 / cyclictest p99.9 over the whole part (target <= 1.5).
    pub wake_p999_over_cyclictest_p999: Option<f64>,
    /// The same ratio per slice: median, min, max over the slices where both ran.
    pub wake_p999_over_cyclictest_p999_per_slice: Option<Spread>,
    /// Slices this mode ran in.
    pub slices_run: usize,
    /// Failed slices, cut slices.
    pub notes: Vec<String>,
    /// Why no slice of it has figures.
    pub error: Option<String>,
}

impl LoopPart {
    /// A mode over its slices' figures (`slices` may be empty: then `error` or `skipped`
    /// says why).
    pub fn new(mode: LoopMode, slices: &[LoopFigures], steal_percent: Option<f64>) -> LoopPart {
        let mut thread: Option<ThreadDelta> = None;
        let mut plant: Option<ThreadDelta> = None;
        let mut states = StateCounts::default();
        for f in slices {
            states.add(&f.states);
            if let Some(d) = &f.controller_thread {
                thread.get_or_insert_with(ThreadDelta::default).add(d);
            }
            if let Some(d) = &f.plant_thread {
                plant.get_or_insert_with(ThreadDelta::default).add(d);
            }
        }
        let locks: Vec<&LockReport> = slices.iter().filter_map(|f| f.lock.as_ref()).collect();
        let first = slices.first();
        LoopPart {
            mode: mode.name(),
            tick: mode.tick,
            wait: mode.wait,
            has_schedule: mode.has_schedule(),
            rows: if slices.is_empty() {
                Vec::new()
            } else {
                Row::from_loop_slices(slices, steal_percent)
            },
            cycles: slices.iter().map(|f| f.cycles).sum(),
            states,
            lock: LockSummary::of(&locks),
            controller_cpu_percent: thread.and_then(|t| t.cpu_percent()),
            controller_thread: thread,
            plant_cpu_percent: plant.and_then(|t| t.cpu_percent()),
            plant_thread: plant,
            controller_threads: first
                .map(|f| f.controller_threads.clone())
                .unwrap_or_default(),
            plant_threads: first.map(|f| f.plant_threads.clone()).unwrap_or_default(),
            priority_obtained: slices.iter().find_map(|f| f.priority_obtained),
            steal_percent,
            wake_p999_over_cyclictest_p999: None,
            wake_p999_over_cyclictest_p999_per_slice: None,
            slices_run: slices.len(),
            notes: Vec::new(),
            error: None,
        }
    }

    /// The row with `key`, if measured.
    pub fn figures(&self, key: &str) -> Option<FiguresNs> {
        self.rows
            .iter()
            .find(|r| r.key == key)
            .and_then(|r| r.figures)
    }

    /// Deadline misses over all slices.
    pub fn misses(&self) -> Option<u64> {
        self.rows
            .iter()
            .find(|r| r.key == "loop_wake_latency")
            .and_then(|r| r.misses)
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

/// The transport ratios the targets are judged on (`None` where a side was not measured).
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
}

impl Ratios {
    /// The ratios from a part's rows.
    pub fn from_part(rows: &[Row]) -> Ratios {
        let fig = |key: &str| rows.iter().find(|r| r.key == key).and_then(|r| r.figures);
        let p99 = |key: &str| fig(key).map(|f| f.p99_ns);
        Ratios {
            uds_p99_over_iceoryx2_event_p99: ratio(p99("uds_rtt"), p99("iceoryx2_event_rtt")),
            udp_p99_over_iceoryx2_event_p99: ratio(p99("udp_rtt"), p99("iceoryx2_event_rtt")),
            uds_p99_over_iceoryx2_busy_p99: ratio(p99("uds_rtt"), p99("iceoryx2_busy_rtt")),
            udp_p99_over_iceoryx2_busy_p99: ratio(p99("udp_rtt"), p99("iceoryx2_busy_rtt")),
        }
    }
}

/// A phase-locked mode against the state tick and the free timer, in one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LockedComparison {
    /// The locked mode.
    pub mode: String,
    /// End to end p50, locked / state (target <= 1.3).
    pub e2e_p50_over_state: Option<f64>,
    /// End to end p99, locked / state (target <= 1.3).
    pub e2e_p99_over_state: Option<f64>,
    /// End to end p50, locked / timer (target about 0.1).
    pub e2e_p50_over_timer: Option<f64>,
    /// End to end p99, locked / timer.
    pub e2e_p99_over_timer: Option<f64>,
    /// Sample age p99.9 [ns] (target: below one period).
    pub sample_age_p999_ns: Option<u64>,
}

impl LockedComparison {
    /// Each locked mode of `loops` against the sleeping state tick and the sleeping timer.
    pub fn all(loops: &[LoopPart]) -> Vec<LockedComparison> {
        let find = |tick: Tick| {
            loops
                .iter()
                .find(|l| l.tick == tick && l.wait == WaitMode::Sleep)
                .or_else(|| loops.iter().find(|l| l.tick == tick))
        };
        let (state, timer) = (find(Tick::State), find(Tick::Timer));
        let e2e = |l: Option<&LoopPart>, f: fn(&FiguresNs) -> u64| {
            l.and_then(|l| l.figures("end_to_end")).map(|x| f(&x))
        };
        loops
            .iter()
            .filter(|l| l.tick == Tick::Locked && !l.rows.is_empty())
            .map(|l| {
                let p50 = e2e(Some(l), |f| f.p50_ns);
                let p99 = e2e(Some(l), |f| f.p99_ns);
                LockedComparison {
                    mode: l.mode.clone(),
                    e2e_p50_over_state: ratio(p50, e2e(state, |f| f.p50_ns)),
                    e2e_p99_over_state: ratio(p99, e2e(state, |f| f.p99_ns)),
                    e2e_p50_over_timer: ratio(p50, e2e(timer, |f| f.p50_ns)),
                    e2e_p99_over_timer: ratio(p99, e2e(timer, |f| f.p99_ns)),
                    sample_age_p999_ns: l.figures("loop_sample_age").map(|f| f.p999_ns),
                }
            })
            .collect()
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
    /// cyclictest and the transports over the whole part.
    pub rows: Vec<Row>,
    /// The real loop, one entry per mode, over the whole part.
    pub loops: Vec<LoopPart>,
    /// The locked modes against the state tick and the free timer.
    pub locked_comparisons: Vec<LockedComparison>,
    /// Every mode against the state tick: end to end, its spread, ratios, CPU.
    pub mode_comparisons: Vec<compare::ModeComparison>,
    /// One law step, timed in this process.
    pub law_step: Option<crate::law_part::LawStep>,
    /// The spinning state tick against the busy round trip plus the law step.
    pub spin_floor: Option<compare::SpinFloor>,
    /// The CPUs of the controller loop (and cyclictest) and of the plant loop.
    pub loop_cpus: (Option<usize>, Option<usize>),
    /// cyclictest and the loop's modes, slice by slice.
    pub slices: Vec<SliceReport>,
    /// Steal per sub-part (`cyclictest`, `loop`, each transport's row key) [% of CPU time].
    pub steal_percent: BTreeMap<String, f64>,
    /// Steal over the whole part [%].
    pub steal_percent_whole: Option<f64>,
    /// The targeted transport ratios.
    pub ratios: Ratios,
    /// Priorities asked for and obtained.
    pub priority: PriorityObtained,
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
            loops: Vec::new(),
            locked_comparisons: Vec::new(),
            mode_comparisons: Vec::new(),
            law_step: None,
            spin_floor: None,
            loop_cpus: (None, None),
            slices: Vec::new(),
            steal_percent: BTreeMap::new(),
            steal_percent_whole: None,
            ratios: Ratios::default(),
            priority: PriorityObtained::default(),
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

    /// Computes the ratios once all rows, modes and slices are in.
    pub fn finish(&mut self) {
        let modes: Vec<LoopMode> = self
            .loops
            .iter()
            .map(|l| LoopMode::new(l.tick, l.wait))
            .collect();
        for s in &mut self.slices {
            s.finish(&modes);
        }
        let cyc = self
            .rows
            .iter()
            .find(|r| r.key == "cyclictest")
            .and_then(|r| r.figures)
            .map(|f| f.p999_ns);
        for l in &mut self.loops {
            if !l.has_schedule {
                continue;
            }
            l.wake_p999_over_cyclictest_p999 =
                ratio(l.figures("loop_wake_latency").map(|f| f.p999_ns), cyc);
            let per: Vec<f64> = self
                .slices
                .iter()
                .filter_map(|s| s.loop_of(&l.mode)?.wake_p999_over_cyclictest_p999)
                .collect();
            l.wake_p999_over_cyclictest_p999_per_slice = Spread::of(&per);
        }
        self.ratios = Ratios::from_part(&self.rows);
        self.locked_comparisons = LockedComparison::all(&self.loops);
        self.mode_comparisons = compare::ModeComparison::all(&self.loops, &self.slices);
        let busy = self
            .rows
            .iter()
            .find(|r| r.key == transport_key(Transport::IoxBusy))
            .and_then(|r| r.figures)
            .map(|f| f.p50_ns);
        self.spin_floor = compare::SpinFloor::of(&self.loops, busy, self.law_step.as_ref());
    }

    /// The mode named `mode`.
    pub fn loop_part(&self, mode: &str) -> Option<&LoopPart> {
        self.loops.iter().find(|l| l.mode == mode)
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
    /// The loop's modes, in the order each slice starts them with (each slice rotates it).
    pub modes: Vec<String>,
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
            modes: args.modes().iter().map(LoopMode::name).collect(),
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
            for row in &part.rows {
                if let Some(e) = &row.error {
                    out.push(format!(
                        "{}/{}: {}",
                        part.name,
                        row.label,
                        table::first_line(e, 200)
                    ));
                }
            }
            for l in &part.loops {
                if let Some(e) = &l.error {
                    out.push(format!(
                        "{}/real loop {}: {}",
                        part.name,
                        l.mode,
                        table::first_line(e, 200)
                    ));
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

    fn wire(p50_us: u64, p99_us: u64, p999_us: u64) -> Figures {
        Figures {
            count: 5_000,
            ..figures(p50_us, p99_us, p999_us).into()
        }
    }

    /// One slice of one mode: wake-up p99.9 and end to end p50/p99/p99.9 [us].
    pub fn slice_figures(wake_p999_us: u64, e2e_us: [u64; 3], age_p999_us: u64) -> LoopFigures {
        LoopFigures {
            wake_latency: wire(20, 80, wake_p999_us),
            compute: wire(15, 30, 45),
            end_to_end: wire(e2e_us[0], e2e_us[1], e2e_us[2]),
            sample_age: wire(60, 150, age_p999_us),
            deadline_misses: 1,
            max_consecutive_misses: 1,
            cycles: 5_000,
            states: StateCounts {
                releases: 4_800,
                repeated: 3,
                unanswered: 2,
                rows_dropped: 0,
            },
            controller_thread: Some(ThreadDelta {
                wall_s: 4.0,
                cpu_s: 0.2,
                minor_faults: 0,
                major_faults: 0,
                voluntary_switches: 4_000,
                involuntary_switches: 8,
                cycles: 4_000,
            }),
            ..LoopFigures::default()
        }
    }

    pub const STATE: LoopMode = LoopMode::new(Tick::State, WaitMode::Sleep);
    pub const TIMER: LoopMode = LoopMode::new(Tick::Timer, WaitMode::Sleep);
    pub const LOCKED: LoopMode = LoopMode::new(Tick::Locked, WaitMode::Sleep);

    /// A part of two slices: cyclictest p99.9 2000 us in both; the state tick (end to end
    /// p50 100 us, p99 200 us), the free timer (600 / 950 us) and the locked timer (120 /
    /// 230 us, sample age p99.9 300 us; wake-up p99.9 2400 us in the first slice and 1000 us
    /// in the second).
    pub fn sample_part() -> PartReport {
        let mut part = PartReport::new("no load", None);
        part.loop_cpus = (Some(1), Some(0));
        let mut cyc = Row::empty("cyclictest", "cyclictest");
        cyc.figures = Some(figures(100, 800, 2000));
        cyc.misses = Some(3);
        cyc.steal_percent = Some(18.25);
        cyc.dist = Dist::Buckets(vec![(100_500, 9_000), (800_500, 990), (2_000_500, 10)]);
        part.rows.push(cyc);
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
        let per_mode: [(LoopMode, [LoopFigures; 2]); 3] = [
            (
                STATE,
                [
                    slice_figures(0, [100, 200, 300], 400),
                    slice_figures(0, [100, 200, 300], 400),
                ],
            ),
            (
                TIMER,
                [
                    slice_figures(1_500, [600, 950, 990], 1_900),
                    slice_figures(1_500, [600, 950, 990], 1_900),
                ],
            ),
            (
                LOCKED,
                [
                    slice_figures(2_400, [120, 230, 400], 300),
                    slice_figures(1_000, [120, 230, 400], 300),
                ],
            ),
        ];
        for i in 0..2 {
            let mut s = SliceReport::new(i, 5);
            s.cyclictest = Some(figures(100, 800, 2000));
            for (mode, figs) in &per_mode {
                s.add_loop(*mode, &figs[i]);
            }
            part.slices.push(s);
        }
        for (mode, figs) in &per_mode {
            part.loops.push(LoopPart::new(*mode, figs, Some(10.0)));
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
            modes: Vec::new(),
            tick: None,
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
        let part = sample_part();
        let r = part.ratios;
        assert_eq!(r.uds_p99_over_iceoryx2_event_p99, Some(4.0));
        assert_eq!(r.udp_p99_over_iceoryx2_event_p99, Some(2.0));
        assert_eq!(r.uds_p99_over_iceoryx2_busy_p99, Some(100.0));
        let locked = part.loop_part("locked").unwrap();
        let s = locked.wake_p999_over_cyclictest_p999_per_slice.unwrap();
        assert_eq!((s.n, s.min, s.max, s.median), (2, 0.5, 1.2, 0.85));
        // The whole-part ratio uses the pooled loop figures: between the two slices' ratios.
        let whole = locked.wake_p999_over_cyclictest_p999.unwrap();
        assert!((0.5..=1.2).contains(&whole), "{whole}");
        // The state tick has no schedule: no wake-up ratio.
        let state = part.loop_part("state").unwrap();
        assert_eq!(state.wake_p999_over_cyclictest_p999_per_slice, None);
        assert!(
            part.slices[0]
                .loop_of("state")
                .unwrap()
                .wake_p999_over_cyclictest_p999
                .is_none()
        );
    }

    #[test]
    fn locked_modes_are_compared_with_the_state_tick_and_the_free_timer() {
        let part = sample_part();
        let [c] = part.locked_comparisons.as_slice() else {
            panic!("{:?}", part.locked_comparisons)
        };
        assert_eq!(c.mode, "locked");
        assert_eq!(c.e2e_p50_over_state, Some(1.2));
        assert_eq!(c.e2e_p99_over_state, Some(1.15));
        assert_eq!(c.e2e_p50_over_timer, Some(0.2));
        assert_eq!(c.sample_age_p999_ns, Some(300_000));
    }

    #[test]
    fn loop_rows_add_misses_over_slices_and_say_how_they_were_pooled() {
        let part = sample_part();
        let lp = part.loop_part("locked").unwrap();
        let wake = lp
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
        // Counts and /proc deltas add up over the slices; the CPU share is of the sums.
        assert_eq!(
            (lp.cycles, lp.states.repeated, lp.states.unanswered),
            (10_000, 6, 4)
        );
        assert_eq!(lp.controller_thread.unwrap().involuntary_switches, 16);
        assert!((lp.controller_cpu_percent.unwrap() - 5.0).abs() < 1e-9);
    }

    #[test]
    fn lock_reports_of_the_slices_add_up() {
        let r = |releases, locked, first: Option<u64>, ppm| LockReport {
            releases,
            locked_releases: locked,
            first_lock_after_releases: first,
            late_waited: 5,
            plant_offset_ppm: ppm,
            abs_error_ns: [locked, 1, 10_000, 40_000, 60_000, 90_000],
            ..LockReport::default()
        };
        let a = r(5_000, 4_960, Some(40), 99.0);
        let b = r(5_000, 0, None, 0.0);
        let s = LockSummary::of(&[&a, &b]).unwrap();
        assert_eq!(
            (s.releases, s.locked_releases, s.late_waited),
            (10_000, 4_960, 10)
        );
        assert_eq!((s.slices_locked, s.slices), (1, 2));
        assert!((s.locked_percent - 49.6).abs() < 1e-9);
        // Only slices that locked estimate the plant's clock.
        assert_eq!(s.plant_offset_ppm.unwrap().median, 99.0);
        assert_eq!(s.abs_error_p99_ns_max, 40_000);
        assert!(LockSummary::of(&[]).is_none());
    }
}
