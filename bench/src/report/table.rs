//! The report as text for the terminal: per part the whole-part table, the slices, the
//! targets; then the machine, the notes, the host warning and the verdict.

use std::fmt::Write as _;

use super::verdict::{WAKE_RATIO_TARGET, transport_targets, wake_judgement};
use super::{BenchReport, PartReport};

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
        s.push_str(&self.render_slices());
        if let Some(cycles) = self.loop_cycles {
            let _ = writeln!(s, "loop: {cycles} controller cycles");
        }
        let _ = writeln!(s, "{}", self.render_targets());
        for note in &self.notes {
            let _ = writeln!(s, "note: {note}");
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
        let pooled = self
            .rows
            .iter()
            .find(|r| r.key == "loop_wake_latency")
            .and_then(|r| r.figures_from.as_deref())
            .is_some_and(|f| f.starts_with("pooled"));
        if n == 1 {
            let _ = writeln!(
                s,
                "cyclictest for {0} s, then the loop for {0} s (one slice: no spread; see --slices)",
                lens[0]
            );
        } else {
            let _ = writeln!(
                s,
                "cyclictest and the loop alternated in {n} slices of {} s each (cyclictest, loop, cyclictest, ...){}",
                if same {
                    lens[0].to_string()
                } else {
                    lens.iter()
                        .map(u64::to_string)
                        .collect::<Vec<_>>()
                        .join("/")
                },
                if pooled {
                    "; the loop rows are pooled from the slices' percentiles"
                } else {
                    ""
                }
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
            line(&mut s, "loop wake-up p99.9", &|sl| {
                sl.loop_wake_latency.map_or("-".into(), |f| us(f.p999_ns))
            });
            line(&mut s, "loop / cyclictest", &|sl| {
                sl.loop_wake_p999_over_cyclictest_p999
                    .map_or("-".into(), |r| format!("{r:.2}x"))
            });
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
        let _ = write!(
            s,
            "\n  the loop's wake-up tail stays near the OS floor: p99.9 within {WAKE_RATIO_TARGET}x of cyclictest's\n      "
        );
        s.push_str(&wake_judgement(self).map_or("not measured".to_string(), |j| j.text));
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
    fn table_has_the_rows_columns_slices_and_targets() {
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
        let cyc = t.lines().find(|l| l.starts_with("cyclictest ")).unwrap();
        assert!(
            cyc.contains("100.0")
                && cyc.contains("800.0")
                && cyc.contains("3 late")
                && cyc.contains("18.2"),
            "{cyc}"
        );
        let wake = t.lines().find(|l| l.starts_with("loop wake-up")).unwrap();
        assert!(wake.contains("2 (max run 1)"), "{wake}");
        assert!(t.contains("alternated in 2 slices of 5 s each"), "{t}");
        let ratio_line = t.lines().find(|l| l.contains("loop / cyclictest")).unwrap();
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
            t.contains("p99.9 within 1.5x of cyclictest's\n      median 0.85x"),
            "{t}"
        );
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
