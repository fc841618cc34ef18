//! What the terminal view of `tdyn status --watch` shows, as plain lines: one block per robot
//! with its mode, counters and timing percentiles, and sparklines of the normal force against
//! its set-point and of the wake-up latency. Pure (no terminal, no bus), so it is tested as
//! text.

use std::collections::VecDeque;

use tdyn_controller::core::safety::SafeReason;
use tdyn_protocol::{
    ControllerMode, ControllerStatus, ControllerTrace, Figures, PlantStatus, plant_flags,
};

/// Samples each history keeps: wider than any terminal line.
pub const HISTORY: usize = 400;

/// Everything known about one robot.
#[derive(Debug, Clone, Default)]
pub struct RobotView {
    /// Service prefix.
    pub prefix: String,
    /// Newest controller status.
    pub controller: Option<ControllerStatus>,
    /// Newest plant status.
    pub plant: Option<PlantStatus>,
    /// Newest trace (set-points and what the controller saw).
    pub trace: Option<ControllerTrace>,
    /// Sensed force on the normal axis, one sample per tick [N].
    pub force_n: VecDeque<f64>,
    /// Its set-point, same ticks [N].
    pub force_d_n: VecDeque<f64>,
    /// Task axis shown as the normal one.
    pub force_axis: Option<usize>,
    /// Wake-up latency p99 over the run so far (the controller's status carries percentiles
    /// since its start), one sample per new status [us].
    pub wake_p99_us: VecDeque<f64>,
    /// Why the robot cannot be followed, if it cannot (its ports did not open).
    pub problem: Option<String>,
    /// Cycles of the last status that went into `wake_p99_us`.
    last_status_cycles: Option<u64>,
}

fn push(h: &mut VecDeque<f64>, v: f64) {
    if h.len() == HISTORY {
        h.pop_front();
    }
    h.push_back(v);
}

impl RobotView {
    /// A robot seen for the first time.
    pub fn new(prefix: &str) -> RobotView {
        RobotView {
            prefix: prefix.to_string(),
            ..RobotView::default()
        }
    }

    /// Takes what arrived since the last tick and adds one sample to the force histories.
    pub fn update(
        &mut self,
        c: Option<ControllerStatus>,
        p: Option<PlantStatus>,
        t: Option<ControllerTrace>,
    ) {
        if let Some(c) = c {
            if self.last_status_cycles != Some(c.cycles) && c.wake_latency.count > 0 {
                push(&mut self.wake_p99_us, c.wake_latency.p99_ns as f64 / 1e3);
                self.last_status_cycles = Some(c.cycles);
            }
            self.controller = Some(c);
        }
        if p.is_some() {
            self.plant = p;
        }
        if let Some(t) = t {
            let axes = (t.axes as usize).min(6);
            // The normal axis: where a force is commanded (the largest set-point), else
            // where the largest force is sensed. Kept once chosen, so a plot never jumps.
            if self.force_axis.is_none_or(|a| a >= axes) && axes > 0 {
                let by =
                    |v: &[f64; 6]| (0..axes).max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs()));
                let commanded = (0..axes).any(|i| t.f_d[i] != 0.0);
                self.force_axis = if commanded { by(&t.f_d) } else { by(&t.f) };
            }
            self.trace = Some(t);
        }
        if let (Some(t), Some(a)) = (&self.trace, self.force_axis) {
            push(&mut self.force_n, t.f[a]);
            push(&mut self.force_d_n, t.f_d[a]);
        }
    }
}

const BARS: [char; 8] = ['▁', '▂', '▃', '▄', '▅', '▆', '▇', '█'];

/// The last `width` values as a sparkline on the scale `lo..hi` (a flat line when the scale is
/// empty).
pub fn sparkline(values: &VecDeque<f64>, width: usize, lo: f64, hi: f64) -> String {
    let skip = values.len().saturating_sub(width);
    values
        .iter()
        .skip(skip)
        .map(|&v| {
            if !v.is_finite() {
                return ' ';
            }
            let x = if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
            BARS[((x * 7.0).round().clamp(0.0, 7.0)) as usize]
        })
        .collect()
}

/// Smallest and largest finite value of the last `width` of each history.
fn range(width: usize, hs: &[&VecDeque<f64>]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for h in hs {
        for &v in h.iter().skip(h.len().saturating_sub(width)) {
            if v.is_finite() {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    (lo, hi)
}

fn figures(name: &str, f: &Figures) -> String {
    if f.count == 0 {
        return format!("{name:<9} -");
    }
    let us = |ns: u64| ns as f64 / 1e3;
    format!(
        "{name:<9} p50 {:>7.1}  p99 {:>7.1}  p99.9 {:>7.1}  max {:>8.1} us",
        us(f.p50_ns),
        us(f.p99_ns),
        us(f.p999_ns),
        us(f.max_ns)
    )
}

/// Cuts `s` to `width` characters.
fn fit(s: String, width: usize) -> String {
    if s.chars().count() <= width {
        s
    } else {
        s.chars().take(width).collect()
    }
}

/// The screen: a header and one block per robot, each line at most `width` characters,
/// at most `height` lines.
pub fn render(
    robots: &[RobotView],
    root: &str,
    clock: &str,
    width: usize,
    height: usize,
) -> Vec<String> {
    let width = width.max(40);
    let mut lines = vec![
        format!(
            "tdyn status  {} robot{} under {root}  {clock}  (q quits)",
            robots.len(),
            if robots.len() == 1 { "" } else { "s" }
        ),
        "─".repeat(width),
    ];
    if robots.is_empty() {
        lines.push(format!(
            "no robot is running under {root} (a controller or plant claims its prefix there); waiting"
        ));
    }
    const LABEL: usize = 30;
    let spark_w = width.saturating_sub(LABEL + 2).max(8);
    for r in robots {
        lines.push(robot_line(r));
        if let Some(p) = &r.problem {
            lines.push(format!("  cannot follow it: {p}"));
        }
        if let Some(c) = &r.controller {
            lines.push(format!("  {}", figures("wake-up", &c.wake_latency)));
            lines.push(format!("  {}", figures("compute", &c.compute)));
        }
        if let Some(p) = &r.plant {
            lines.push(plant_line(p));
            lines.push(format!("  {}", figures("end2end", &p.end_to_end)));
        }
        if let (Some(t), Some(a)) = (&r.trace, r.force_axis) {
            let (lo, hi) = range(spark_w, &[&r.force_n, &r.force_d_n]);
            lines.push(format!(
                "  normal force (task axis {} of {}): {:.2} N, set-point {:.2} N   scale {:.1} .. {:.1} N",
                a + 1,
                t.axes,
                t.f[a],
                t.f_d[a],
                lo,
                hi
            ));
            lines.push(format!(
                "  {:<LABEL$}{}",
                "force",
                sparkline(&r.force_n, spark_w, lo, hi)
            ));
            lines.push(format!(
                "  {:<LABEL$}{}",
                "set-point",
                sparkline(&r.force_d_n, spark_w, lo, hi)
            ));
        }
        if !r.wake_p99_us.is_empty() {
            let (lo, hi) = range(spark_w, &[&r.wake_p99_us]);
            lines.push(format!(
                "  {:<LABEL$}{}",
                // The controller reports percentiles over its whole run, not per window.
                format!("wake-up p99 so far {lo:.0}..{hi:.0} us"),
                sparkline(&r.wake_p99_us, spark_w, lo, hi)
            ));
        }
        lines.push(String::new());
    }
    lines.truncate(height.max(3));
    lines.into_iter().map(|l| fit(l, width)).collect()
}

fn robot_line(r: &RobotView) -> String {
    match &r.controller {
        None => format!("{}  controller: no status", r.prefix),
        Some(c) => {
            let task = if c.task_duration_ns == u64::MAX {
                "until stopped".to_string()
            } else {
                format!("of {:.1} s", c.task_duration_ns as f64 * 1e-9)
            };
            format!(
                "{}  {}  t {:.2} s {task}  cycles {}  misses {} (longest {})  stale {}  safe entries {}{}",
                r.prefix,
                ControllerMode::from_wire(c.mode).name().to_uppercase(),
                c.task_time_ns as f64 * 1e-9,
                c.cycles,
                c.deadline_misses,
                c.max_consecutive_misses,
                c.stale_cycles,
                c.safe_entries,
                SafeReason::from_code(c.safe_reason)
                    .map_or(String::new(), |r| format!(" (last: {})", r.describe()))
            )
        }
    }
}

fn plant_line(p: &PlantStatus) -> String {
    let state = if p.flags & plant_flags::SAFE_TORQUE != 0 {
        "SAFE TORQUE"
    } else if p.flags & plant_flags::HOLDING_TORQUE != 0 {
        "holding"
    } else if p.flags & plant_flags::BRAKED != 0 {
        "braked"
    } else {
        "applying"
    };
    format!(
        "  plant {state}{}  cycles {}  missed torques {} (longest {})  safe cycles {}  rejected {}",
        if p.flags & plant_flags::LOCKSTEP != 0 {
            ", lockstep"
        } else {
            ""
        },
        p.cycles,
        p.missed_torques,
        p.max_consecutive_missed,
        p.safe_cycles,
        p.rejected_torques
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sparkline_spans_the_scale_and_keeps_the_newest() {
        let h: VecDeque<f64> = (0..10).map(f64::from).collect();
        assert_eq!(sparkline(&h, 8, 2.0, 9.0), "▁▂▃▄▅▆▇█");
        assert_eq!(sparkline(&h, 100, 0.0, 9.0).chars().count(), 10);
        let flat: VecDeque<f64> = [5.0, 5.0, f64::NAN].into();
        assert_eq!(sparkline(&flat, 8, 5.0, 5.0), "▁▁ ");
    }

    fn trace(f: f64, f_d: f64) -> ControllerTrace {
        let mut t = ControllerTrace {
            axes: 2,
            ..ControllerTrace::default()
        };
        t.f = [0.0, f, 0.0, 0.0, 0.0, 0.0];
        t.f_d = [0.0, f_d, 0.0, 0.0, 0.0, 0.0];
        t
    }

    #[test]
    fn the_normal_axis_is_where_a_force_is_commanded_and_each_tick_adds_a_sample() {
        let mut r = RobotView::new("robot1");
        r.update(None, None, Some(trace(0.0, 0.0)));
        r.update(None, None, Some(trace(-95.0, -100.0)));
        // No new trace: the tick still adds the newest values (the plot moves on in time).
        r.update(None, None, None);
        assert_eq!(r.force_axis, Some(1));
        assert_eq!(r.force_n, [0.0, -95.0, -95.0]);
        assert_eq!(r.force_d_n, [0.0, -100.0, -100.0]);
        for _ in 0..2 * HISTORY {
            r.update(None, None, None);
        }
        assert_eq!(r.force_n.len(), HISTORY);
    }

    #[test]
    fn a_robot_block_shows_mode_counters_timing_and_both_sparklines() {
        let mut r = RobotView::new("robot1");
        let c = ControllerStatus {
            mode: ControllerMode::Run as u32,
            cycles: 4321,
            deadline_misses: 2,
            task_duration_ns: u64::MAX,
            wake_latency: Figures {
                count: 4321,
                p50_ns: 30_000,
                p99_ns: 80_000,
                p999_ns: 300_000,
                max_ns: 900_000,
                min_ns: 5_000,
            },
            ..ControllerStatus::default()
        };
        r.update(
            Some(c),
            Some(PlantStatus::default()),
            Some(trace(-99.0, -100.0)),
        );
        let lines = render(&[r], "/tmp/iceoryx2/", "12:00:00", 100, 40);
        let text = lines.join("\n");
        for want in [
            "1 robot under /tmp/iceoryx2/",
            "robot1  RUN",
            "cycles 4321",
            "misses 2",
            "p99    80.0",
            "normal force (task axis 2 of 2): -99.00 N, set-point -100.00 N",
            "wake-up p99 so far 80..80 us",
            "plant applying",
        ] {
            assert!(text.contains(want), "{want:?} not in:\n{text}");
        }
        assert!(lines.iter().all(|l| l.chars().count() <= 100));
        assert!(render(&[], "/r/", "t", 80, 3).len() <= 3);
        assert!(render(&[], "/r/", "t", 80, 10)[2].contains("no robot is running"));
    }
}
