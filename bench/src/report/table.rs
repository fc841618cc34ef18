//! The report as text for the terminal: per part the whole-part table, the slices, the
//! targets; then the machine, the notes, the host warning and the verdict.

use std::fmt::Write as _;

use super::verdict::{loop_targets, transport_targets};
use super::{BenchReport, PartReport, Row};

/// Microseconds with one decimal.
pub fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

/// The first line of `s`, cut to `max_chars`.
pub fn first_line(s: &str, max_chars: usize) -> String {
    let line = s.lines().next().unwrap_or("");
    if line.chars().count() > max_chars {
        format!("{}...", line.chars().take(max_chars).collect::<String>())
    } else {
        line.to_string()
    }
}

/// Per-slice columns are printed up to this many slices (beyond, only their spread).
const MAX_SLICE_COLUMNS: usize = 12;

/// One line of figures: `label`, min/p50/p99/p99.9/max, misses, steal.
fn figures_line(s: &mut String, label: &str, row: &Row) {
    let _ = write!(s, "{label:<24} ");
    if let Some(why) = &row.skipped {
        let _ = writeln!(s, "skipped ({why})");
        return;
    }
    if let Some(e) = &row.error {
        let _ = writeln!(s, "FAILED: {}", first_line(e, 100));
        return;
    }
    let Some(f) = row.figures else {
        let _ = writeln!(s, "no data");
        return;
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

/// `x.x` or `-`.
fn opt1(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.1}"))
}

impl PartReport {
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
            "{:<24} {:>9} {:>9} {:>9} {:>9} {:>9}  {:<16} {:>7}",
            "[us]", "min", "p50", "p99", "p99.9", "max", "misses", "steal %"
        );
        let cpu = |c: Option<usize>| c.map_or("any CPU".to_string(), |c| format!("CPU {c}"));
        for row in self.rows.iter().filter(|r| r.in_table) {
            let label = if row.key == "cyclictest" {
                format!("cyclictest ({})", cpu(self.loop_cpus.0))
            } else {
                row.label.to_string()
            };
            figures_line(&mut s, &label, row);
        }
        if !self.loops.is_empty() {
            let _ = writeln!(
                s,
                "the real loop by mode (controller on {}, plant on {}):",
                cpu(self.loop_cpus.0),
                cpu(self.loop_cpus.1)
            );
        }
        for (key, title) in [
            ("loop_wake_latency", "wake-up latency"),
            ("loop_compute", "compute"),
            ("end_to_end", "end to end"),
            ("loop_sample_age", "sample age"),
        ] {
            if self.loops.is_empty() {
                break;
            }
            let _ = writeln!(s, "{title}");
            for lp in &self.loops {
                if key == "loop_wake_latency" && !lp.has_schedule {
                    let _ = writeln!(
                        s,
                        "  {:<22} (released by each state: no schedule of its own, 0 by definition; misses {})",
                        lp.mode,
                        lp.misses().map_or("-".to_string(), |m| m.to_string())
                    );
                    continue;
                }
                match (&lp.error, lp.rows.iter().find(|r| r.key == key)) {
                    (_, Some(row)) => figures_line(&mut s, &format!("  {}", lp.mode), row),
                    (Some(e), None) => {
                        let _ = writeln!(s, "  {:<22} FAILED: {}", lp.mode, first_line(e, 100));
                    }
                    (None, None) => {
                        let _ = writeln!(s, "  {:<22} no data", lp.mode);
                    }
                }
            }
        }
        s.push_str(&self.render_modes());
        s.push_str(&super::compare::render(
            &self.mode_comparisons,
            self.spin_floor.as_ref(),
        ));
        s.push_str(&self.render_slices());
        let _ = writeln!(s, "{}", self.render_targets());
        for lp in &self.loops {
            for note in &lp.notes {
                let _ = writeln!(s, "note: {note}");
            }
        }
        for note in &self.notes {
            let _ = writeln!(s, "note: {note}");
        }
        s
    }

    /// Per mode: cycles, what it cost (CPU of both loop threads), the states it used, what
    /// `/proc` saw of its loop thread, and the lock.
    pub fn render_modes(&self) -> String {
        let mut s = String::new();
        if self.loops.iter().all(|l| l.rows.is_empty()) {
            return s;
        }
        let _ = writeln!(
            s,
            "  {:<14} {:>7} {:>9} {:>9} {:>9} {:>11} {:>12} {:>12}",
            "per mode",
            "cycles",
            "CPU %",
            "plant %",
            "repeated",
            "unanswered",
            "faults/1k",
            "preempt/1k"
        );
        for lp in self.loops.iter().filter(|l| !l.rows.is_empty()) {
            let t = lp.controller_thread.as_ref();
            let per = |n: fn(&crate::procfs::ThreadDelta) -> u64| {
                opt1(t.and_then(|t| t.per_1000_cycles(n(t))))
            };
            let _ = writeln!(
                s,
                "  {:<14} {:>7} {:>9} {:>9} {:>9} {:>11} {:>12} {:>12}",
                lp.mode,
                lp.cycles,
                opt1(lp.controller_cpu_percent),
                opt1(lp.plant_cpu_percent),
                lp.states.repeated,
                lp.states.unanswered,
                per(|t| t.minor_faults + t.major_faults),
                per(|t| t.involuntary_switches),
            );
        }
        let _ = writeln!(
            s,
            "  (CPU %: the loop threads' share of one CPU; repeated: releases that found no new state; unanswered: states no release used; faults and preemptions of the controller's loop thread per 1000 cycles, from /proc)"
        );
        for lp in &self.loops {
            if let Some(l) = &lp.lock {
                let _ = writeln!(
                    s,
                    "  {} lock: locked in {:.1} % of {} releases ({} of {} slices, first lock after at most {} releases), {} lost; plant clock {}; late states waited for {} (not come {}, longest wait {} us); |phase error| p99 at most {} us; largest step {} us",
                    lp.mode,
                    l.locked_percent,
                    l.releases,
                    l.slices_locked,
                    l.slices,
                    l.first_lock_after_releases_max
                        .map_or("-".to_string(), |n| n.to_string()),
                    l.losses,
                    l.plant_offset_ppm.map_or("?".to_string(), |p| format!(
                        "{:+.1} ppm (median of the slices)",
                        p.median
                    )),
                    l.late_waited,
                    l.late_missed,
                    us(l.late_wait_max_ns),
                    us(l.abs_error_p99_ns_max),
                    us(l.max_step_ns),
                );
            }
        }
        if let Some(lp) = self.loops.iter().find(|l| !l.controller_threads.is_empty()) {
            let list = |ts: &[crate::procfs::ThreadInfo]| {
                ts.iter()
                    .map(|t| {
                        format!(
                            "{} {}{} on {}",
                            t.name,
                            t.policy,
                            if t.rt_priority > 0 {
                                format!(" {}", t.rt_priority)
                            } else {
                                String::new()
                            },
                            t.cpus
                        )
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let _ = writeln!(
                s,
                "  threads (/proc, {}): controller: {}; plant: {}",
                lp.mode,
                list(&lp.controller_threads),
                list(&lp.plant_threads)
            );
        }
        s
    }

    /// How cyclictest and the loop alternated, and the wake-up tails slice by slice.
    pub fn render_slices(&self) -> String {
        let mut s = String::new();
        let n = self.slices.len();
        if n == 0 {
            return s;
        }
        let lens: Vec<u64> = self.slices.iter().map(|x| x.duration_s).collect();
        let same = lens.windows(2).all(|w| w[0] == w[1]);
        let modes = self.loops.len();
        if n == 1 {
            let _ = writeln!(
                s,
                "cyclictest for {0} s, then each of {modes} loop mode(s) for {0} s (one slice: no spread; see --slices)",
                lens[0]
            );
        } else {
            let _ = writeln!(
                s,
                "cyclictest and the loop's {modes} mode(s) alternated in {n} slices of {} s each (cyclictest, then each mode, starting with the next one every slice); the loop rows are pooled from the slices' percentiles",
                if same {
                    lens[0].to_string()
                } else {
                    lens.iter()
                        .map(u64::to_string)
                        .collect::<Vec<_>>()
                        .join("/")
                },
            );
        }
        if n > 1 && n <= MAX_SLICE_COLUMNS {
            let _ = write!(s, "  {:<30}", "per slice [us]");
            for sl in &self.slices {
                let _ = write!(s, " {:>8}", sl.index + 1);
            }
            s.push('\n');
            let line = |s: &mut String, name: &str, v: &dyn Fn(&super::SliceReport) -> String| {
                let _ = write!(s, "  {name:<30}");
                for sl in &self.slices {
                    let _ = write!(s, " {:>8}", v(sl));
                }
                s.push('\n');
            };
            line(&mut s, "cyclictest p99.9", &|sl| {
                sl.cyclictest.map_or("-".into(), |f| us(f.p999_ns))
            });
            for lp in self.loops.iter().filter(|l| l.has_schedule) {
                let m = lp.mode.as_str();
                line(&mut s, &format!("{m} wake-up p99.9"), &|sl| {
                    sl.loop_of(m)
                        .map_or("-".into(), |l| us(l.wake_latency.p999_ns))
                });
                line(&mut s, &format!("{m} / cyclictest"), &|sl| {
                    sl.loop_of(m)
                        .and_then(|l| l.wake_p999_over_cyclictest_p999)
                        .map_or("-".into(), |r| format!("{r:.2}x"))
                });
            }
            for lp in &self.loops {
                let m = lp.mode.as_str();
                line(&mut s, &format!("{m} end to end p50"), &|sl| {
                    sl.loop_of(m)
                        .map_or("-".into(), |l| us(l.end_to_end.p50_ns))
                });
                line(&mut s, &format!("{m} end to end p99"), &|sl| {
                    sl.loop_of(m)
                        .map_or("-".into(), |l| us(l.end_to_end.p99_ns))
                });
            }
        }
        for sl in &self.slices {
            for e in &sl.errors {
                let _ = writeln!(s, "  slice {}: {}", sl.index + 1, first_line(e, 160));
            }
        }
        s
    }

    /// The targets, named by what they mean, each with its figure and whether it is met.
    pub fn render_targets(&self) -> String {
        let mut s = String::from("targets:");
        for (what, judgement) in loop_targets(self) {
            let _ = write!(s, "\n  {what}\n      {judgement}");
        }
        for (what, v, target) in transport_targets(&self.ratios) {
            let value = v.map_or("not measured".to_string(), |v| format!("{v:.2}x"));
            let verdict = match (v, target) {
                (Some(v), Some(t)) if v >= t => ": met",
                (Some(_), Some(_)) => ": NOT met",
                _ => "",
            };
            let _ = write!(s, "\n  {what}\n      {value}{verdict}");
        }
        s
    }
}

impl BenchReport {
    /// Everything for the terminal: machine line, each part's table, slices and targets, the
    /// host warning and the verdict.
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
            "{} s of cyclictest and {} s of the loop per part, interval {} us, SCHED_FIFO {} requested, /dev/cpu_dma_latency {}; cyclictest percentiles at 1 us resolution\n",
            self.duration_s,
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
}

#[cfg(test)]
mod tests {
    use super::super::tests::{args, sample_part, vm};
    use super::super::{BenchReport, PartReport, Row};

    #[test]
    fn table_has_the_rows_modes_columns_slices_and_targets() {
        let t = sample_part().render_table();
        let rows: Vec<&str> = t.lines().collect();
        assert!(
            rows[1].contains("min")
                && rows[1].contains("p99.9")
                && rows[1].contains("misses")
                && rows[1].contains("steal %")
        );
        for label in [
            "cyclictest (CPU 1)",
            "iceoryx2 event RTT",
            "iceoryx2 busy RTT",
            "UDS RTT",
            "UDP RTT",
            "wake-up latency",
            "compute",
            "end to end",
            "sample age",
        ] {
            assert!(
                t.lines().any(|l| l.starts_with(label)),
                "missing row {label}:\n{t}"
            );
        }
        assert!(t.contains("controller on CPU 1, plant on CPU 0"), "{t}");
        let cyc = t.lines().find(|l| l.starts_with("cyclictest ")).unwrap();
        assert!(
            cyc.contains("100.0")
                && cyc.contains("800.0")
                && cyc.contains("3 late")
                && cyc.contains("18.2"),
            "{cyc}"
        );
        // Under each measure, one line per mode; the state tick has no wake-up schedule.
        let wake_at = t.lines().position(|l| l == "wake-up latency").unwrap();
        assert!(
            rows[wake_at + 1].starts_with("  state") && rows[wake_at + 1].contains("no schedule")
        );
        assert!(
            rows[wake_at + 3].starts_with("  locked")
                && rows[wake_at + 3].contains("2 (max run 1)")
        );
        let e2e_at = t.lines().position(|l| l == "end to end").unwrap();
        assert!(rows[e2e_at + 1].starts_with("  state") && rows[e2e_at + 1].contains("100.0"));
        // Per mode: cycles, CPU share, states, /proc.
        let per = t
            .lines()
            .find(|l| l.trim_start().starts_with("locked ") && l.contains("10000"))
            .unwrap();
        let cols: Vec<&str> = per.split_whitespace().collect();
        assert_eq!(
            cols,
            ["locked", "10000", "5.0", "-", "6", "4", "0.0", "2.0"],
            "{per}"
        );
        assert!(t.contains("alternated in 2 slices of 5 s each"), "{t}");
        let ratio_line = t
            .lines()
            .find(|l| l.contains("locked / cyclictest"))
            .unwrap();
        assert!(
            ratio_line.contains("1.20x") && ratio_line.contains("0.50x"),
            "{ratio_line}"
        );
        assert!(
            !t.contains("issue"),
            "the report speaks to users, not to the project's history:\n{t}"
        );
        assert!(
            t.contains("3x faster than UDP, RTT p99\n      2.00x: NOT met"),
            "{t}"
        );
        assert!(
            t.contains("locked: the loop's wake-up tail stays near the OS floor: p99.9 within 1.5x of cyclictest's\n      median 0.85x"),
            "{t}"
        );
        assert!(
            t.contains("locked: end to end within 1.3x of tick = state's, p50 / p99\n      1.20x: met / 1.15x: met"),
            "{t}"
        );
        assert!(
            t.contains("locked: sample age p99.9 below one period\n      300.0 us: met"),
            "{t}"
        );
    }

    #[test]
    #[ignore = "prints the sample table (cargo test -- --ignored --nocapture)"]
    fn print_sample_table() {
        println!("{}", sample_part().render_table());
    }

    #[test]
    fn skipped_and_failed_rows_say_why() {
        let mut part = PartReport::new("no load", None);
        part.rows.push(Row::failed(
            "cyclictest",
            "cyclictest",
            "cyclictest is not installed: install rt-tests\nmore",
        ));
        let mut lp = super::super::LoopPart::new(super::super::tests::LOCKED, &[], None);
        lp.error = Some("the controller ran no cycle\nlog".into());
        part.loops.push(lp);
        let t = part.render_table();
        assert!(
            t.contains("FAILED: cyclictest is not installed: install rt-tests")
                && !t.contains("more")
        );
        assert!(
            t.contains("  locked                 FAILED: the controller ran no cycle"),
            "{t}"
        );
    }

    #[test]
    fn terminal_report_carries_the_host_warning_and_verdict() {
        let report = BenchReport::assemble(
            &args(),
            vec![5, 5],
            vm(),
            vec![sample_part()],
            Some(18.3),
            Ok(()),
        );
        let t = report.render_terminal();
        assert!(t.contains("!!! THESE FIGURES MEASURE THE HOST"), "{t}");
        assert!(t.contains("\nverdict: host-bound"), "{t}");
    }
}
