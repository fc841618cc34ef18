//! Every mode of the loop against the sleeping state tick, in one run: end to end p50 and
//! p99 over the whole part and their spread over the slices, the ratios to the state tick
//! (whole part, and per slice against the state tick of the same slice), what each mode
//! costs in CPU, and the floor of the spinning state tick (the transport's busy round trip
//! plus the law's compute).

use serde::Serialize;
use tdyn_rt::WaitMode;

use super::{FiguresNs, LoopPart, SliceReport, ratio};
use crate::Tick;
use crate::dist::Spread;
use crate::law_part::LawStep;

/// The spinning state tick's end to end p50 within this many times its floor.
pub const E2E_SPIN_OVER_FLOOR_TARGET: f64 = 3.0;

/// One mode against the state tick.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModeComparison {
    /// The mode's name.
    pub mode: String,
    /// End to end over the whole part.
    pub end_to_end: Option<FiguresNs>,
    /// End to end p50 per slice.
    pub e2e_p50_per_slice_ns: Option<Spread>,
    /// End to end p99 per slice.
    pub e2e_p99_per_slice_ns: Option<Spread>,
    /// End to end p50 / the state tick's, whole part.
    pub p50_over_state: Option<f64>,
    /// End to end p99 / the state tick's, whole part.
    pub p99_over_state: Option<f64>,
    /// The same, per slice against the state tick of the slice.
    pub p50_over_state_per_slice: Option<Spread>,
    /// The same for p99.
    pub p99_over_state_per_slice: Option<Spread>,
    /// The controller's loop thread: CPU time per second of loop [% of one CPU].
    pub controller_cpu_percent: Option<f64>,
    /// The plant's loop thread [%].
    pub plant_cpu_percent: Option<f64>,
}

/// The floor of the spinning state tick and where it stands.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SpinFloor {
    /// The mode judged (`state+spin`).
    pub mode: &'static str,
    /// iceoryx2 busy-polled round trip p50 [ns].
    pub busy_rtt_p50_ns: u64,
    /// One law step, median of the blocks [ns].
    pub law_step_ns: f64,
    /// The mode's end to end p50 [ns].
    pub e2e_p50_ns: u64,
    /// End to end p50 / (round trip + law step) (target <= 3).
    pub over_floor: f64,
}

/// The sleeping state tick of `loops` (the reference of every ratio).
fn state_of(loops: &[LoopPart]) -> Option<&LoopPart> {
    loops
        .iter()
        .find(|l| l.tick == Tick::State && l.wait == WaitMode::Sleep && !l.rows.is_empty())
}

impl ModeComparison {
    /// Every mode with figures, in the run's order.
    pub fn all(loops: &[LoopPart], slices: &[SliceReport]) -> Vec<ModeComparison> {
        let state = state_of(loops);
        let e2e = |l: &LoopPart| l.figures("end_to_end");
        let per_slice = |mode: &str, f: fn(&FiguresNs) -> u64| -> Option<Spread> {
            let v: Vec<f64> = slices
                .iter()
                .filter_map(|s| s.loop_of(mode))
                .map(|l| f(&l.end_to_end) as f64)
                .filter(|&x| x > 0.0)
                .collect();
            Spread::of(&v)
        };
        let ratio_per_slice = |mode: &str, f: fn(&FiguresNs) -> u64| -> Option<Spread> {
            let s = state?;
            let v: Vec<f64> = slices
                .iter()
                .filter_map(|sl| {
                    let a = sl.loop_of(mode)?;
                    let b = sl.loop_of(&s.mode)?;
                    ratio(Some(f(&a.end_to_end)), Some(f(&b.end_to_end)))
                })
                .collect();
            Spread::of(&v)
        };
        loops
            .iter()
            .filter(|l| !l.rows.is_empty())
            .map(|l| {
                let mine = e2e(l);
                let st = state.and_then(e2e);
                ModeComparison {
                    mode: l.mode.clone(),
                    end_to_end: mine,
                    e2e_p50_per_slice_ns: per_slice(&l.mode, |f| f.p50_ns),
                    e2e_p99_per_slice_ns: per_slice(&l.mode, |f| f.p99_ns),
                    p50_over_state: ratio(mine.map(|f| f.p50_ns), st.map(|f| f.p50_ns)),
                    p99_over_state: ratio(mine.map(|f| f.p99_ns), st.map(|f| f.p99_ns)),
                    p50_over_state_per_slice: ratio_per_slice(&l.mode, |f| f.p50_ns),
                    p99_over_state_per_slice: ratio_per_slice(&l.mode, |f| f.p99_ns),
                    controller_cpu_percent: l.controller_cpu_percent,
                    plant_cpu_percent: l.plant_cpu_percent,
                }
            })
            .collect()
    }
}

impl SpinFloor {
    /// The spinning state tick against the busy round trip (`busy_rtt_p50_ns`) plus one law
    /// step; `None` unless all three were measured.
    pub fn of(
        loops: &[LoopPart],
        busy_rtt_p50_ns: Option<u64>,
        law: Option<&LawStep>,
    ) -> Option<SpinFloor> {
        let spin = loops
            .iter()
            .find(|l| l.tick == Tick::State && l.wait == WaitMode::Spin)?;
        let e2e = spin.figures("end_to_end")?.p50_ns;
        let rtt = busy_rtt_p50_ns?;
        let law = law?.p50_ns;
        let floor = rtt as f64 + law;
        (floor > 0.0 && e2e > 0).then(|| SpinFloor {
            mode: "state+spin",
            busy_rtt_p50_ns: rtt,
            law_step_ns: law,
            e2e_p50_ns: e2e,
            over_floor: e2e as f64 / floor,
        })
    }
}

/// `median (min-max)` of a spread, in microseconds or as a ratio.
fn spread_text(s: Option<Spread>, us: bool) -> String {
    s.map_or("-".to_string(), |s| {
        if us {
            format!(
                "{:.1} ({:.1}-{:.1})",
                s.median / 1000.0,
                s.min / 1000.0,
                s.max / 1000.0
            )
        } else {
            format!("{:.2}x ({:.2}-{:.2})", s.median, s.min, s.max)
        }
    })
}

/// The comparison as a table for the terminal.
pub fn render(rows: &[ModeComparison], floor: Option<&SpinFloor>) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    if rows.is_empty() {
        return s;
    }
    let _ = writeln!(
        s,
        "end to end by mode (whole part; per slice: median (min-max) over the slices; x: over tick = state, sleeping)"
    );
    let _ = writeln!(
        s,
        "  {:<14} {:>8} {:>8} {:>20} {:>20} {:>7} {:>7} {:>20} {:>20} {:>7} {:>7}",
        "mode",
        "p50 us",
        "p99 us",
        "p50 per slice",
        "p99 per slice",
        "p50 x",
        "p99 x",
        "p50 x per slice",
        "p99 x per slice",
        "CPU %",
        "plant %"
    );
    let x = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}x"));
    let pct = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
    for r in rows {
        let f = |g: fn(&FiguresNs) -> u64| {
            r.end_to_end
                .map_or("-".to_string(), |e| format!("{:.1}", g(&e) as f64 / 1000.0))
        };
        let _ = writeln!(
            s,
            "  {:<14} {:>8} {:>8} {:>20} {:>20} {:>7} {:>7} {:>20} {:>20} {:>7} {:>7}",
            r.mode,
            f(|e| e.p50_ns),
            f(|e| e.p99_ns),
            spread_text(r.e2e_p50_per_slice_ns, true),
            spread_text(r.e2e_p99_per_slice_ns, true),
            x(r.p50_over_state),
            x(r.p99_over_state),
            spread_text(r.p50_over_state_per_slice, false),
            spread_text(r.p99_over_state_per_slice, false),
            pct(r.controller_cpu_percent),
            pct(r.plant_cpu_percent),
        );
    }
    let _ = writeln!(
        s,
        "  (CPU %: CPU time of the controller's loop thread per second of loop, from /proc; plant %: the plant's)"
    );
    let find = |m: &str| rows.iter().find(|r| r.mode == m);
    let shipped = crate::LoopMode::shipped().map(|m| m.name());
    if let (Some(before), Some(after)) = (find("timer"), shipped.as_deref().and_then(find))
        && before.mode != after.mode
        && let (Some(b), Some(a)) = (before.end_to_end, after.end_to_end)
    {
        let _ = writeln!(
            s,
            "  README main command (the paper scenario in real time): end to end p50 / p99 before (tick = timer) {:.1} / {:.1} us, after ({}, the shipped default) {:.1} / {:.1} us: {:.2}x / {:.2}x",
            b.p50_ns as f64 / 1000.0,
            b.p99_ns as f64 / 1000.0,
            after.mode,
            a.p50_ns as f64 / 1000.0,
            a.p99_ns as f64 / 1000.0,
            a.p50_ns as f64 / b.p50_ns.max(1) as f64,
            a.p99_ns as f64 / b.p99_ns.max(1) as f64,
        );
    }
    if let Some(fl) = floor {
        let _ = writeln!(
            s,
            "  {}: end to end p50 {:.1} us over its floor {:.1} us (iceoryx2 busy round trip p50 {:.1} us + one law step {:.2} us) = {:.2}x (target <= {E2E_SPIN_OVER_FLOOR_TARGET}x: {})",
            fl.mode,
            fl.e2e_p50_ns as f64 / 1000.0,
            (fl.busy_rtt_p50_ns as f64 + fl.law_step_ns) / 1000.0,
            fl.busy_rtt_p50_ns as f64 / 1000.0,
            fl.law_step_ns / 1000.0,
            fl.over_floor,
            if fl.over_floor <= E2E_SPIN_OVER_FLOOR_TARGET {
                "met"
            } else {
                "NOT met"
            }
        );
    }
    s
}
