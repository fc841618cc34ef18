//! The targets, judged: how close the loop's wake-up tail stays to the OS floor, how the
//! phase-locked timer's end to end compares with the state tick's and the free timer's, what
//! the spinning tails buy and cost, how much faster iceoryx2 is than sockets, deadline
//! misses; the host warning; the verdict.

use tdyn_rt::WaitMode;

use super::table::us;
use super::{FiguresNs, LoopPart, PartReport, Ratios};
use crate::INTERVAL_US;
use crate::machine::MachineFacts;

/// Steal above this share of CPU time [%] makes the run measure the host.
pub const STEAL_LIMIT_PERCENT: f64 = 2.0;

/// Target: iceoryx2 RTT p99 at least this many times lower than a Unix socket's and UDP's.
pub const RTT_RATIO_TARGET: f64 = 3.0;

/// Target: the loop's wake-up p99.9 within this factor of cyclictest's (the OS floor).
pub const WAKE_RATIO_TARGET: f64 = 1.5;

/// Target: the phase-locked timer's end to end (p50 and p99) within this factor of the
/// state tick's.
pub const E2E_LOCKED_OVER_STATE_TARGET: f64 = 1.3;

/// Target: the phase-locked timer's end to end about an order of magnitude below the free
/// timer's (whose phase against the plant falls anywhere in a period, slice by slice).
pub const E2E_LOCKED_OVER_TIMER_TARGET: f64 = 0.1;

/// What the wake-up target reads on one mode of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct WakeJudgement {
    /// Whether it is met: on the median over the slices (one slice's tail ratio is noise on
    /// a shared host), or on the whole part when no slice has both sides.
    pub met: bool,
    /// The figures and the judgement in words.
    pub text: String,
}

/// Judges the wake-up target of mode `lp` of `part`; `None` when it or cyclictest was not
/// measured, or the mode has no schedule of its own (the state tick).
pub fn wake_judgement(part: &PartReport, lp: &LoopPart) -> Option<WakeJudgement> {
    if !lp.has_schedule {
        return None;
    }
    let whole = lp.wake_p999_over_cyclictest_p999;
    let spread = lp.wake_p999_over_cyclictest_p999_per_slice;
    let t = WAKE_RATIO_TARGET;
    match (spread, whole) {
        (Some(s), _) if s.n > 1 => {
            let above = part
                .slices
                .iter()
                .filter_map(|x| x.loop_of(&lp.mode)?.wake_p999_over_cyclictest_p999)
                .filter(|&v| v > t)
                .count();
            let met = s.median <= t;
            let how = if met && above == 0 {
                "met in every slice".to_string()
            } else if met {
                format!("met on the median; {above} of {} slices above {t}x", s.n)
            } else if s.min > t {
                "NOT met in any slice: a tail of the loop's own, not the host's (see deploy/REALTIME.md)"
                    .to_string()
            } else {
                format!(
                    "NOT met on the median; {above} of {} slices above {t}x",
                    s.n
                )
            };
            Some(WakeJudgement {
                met,
                text: format!(
                    "median {:.2}x over {} slices (min {:.2}x, max {:.2}x){}: {how}",
                    s.median,
                    s.n,
                    s.min,
                    s.max,
                    whole.map_or(String::new(), |w| format!("; whole part {w:.2}x"))
                ),
            })
        }
        (_, Some(w)) => Some(WakeJudgement {
            met: w <= t,
            text: format!(
                "{w:.2}x (one slice: a single tail ratio is noisy, use more --slices): {}",
                if w <= t { "met" } else { "NOT met" }
            ),
        }),
        _ => None,
    }
}

/// `"1.12x: met"` / `"1.45x: NOT met"` for `value` against an upper bound `target`.
fn at_most(value: Option<f64>, target: f64) -> String {
    match value {
        Some(v) if v <= target => format!("{v:.2}x: met"),
        Some(v) => format!("{v:.2}x: NOT met"),
        None => "not measured".to_string(),
    }
}

/// The loop's targets, one `(what it means, judgement)` per line: the wake-up tail near the
/// floor (modes with a schedule of their own, sleeping), the locked modes against the state
/// tick and the free timer, their sample age, and what the spinning tails cost.
pub fn loop_targets(part: &PartReport) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for lp in part.loops.iter().filter(|l| l.wait == WaitMode::Sleep) {
        if let Some(j) = wake_judgement(part, lp) {
            out.push((
                format!(
                    "{}: the loop's wake-up tail stays near the OS floor: p99.9 within {WAKE_RATIO_TARGET}x of cyclictest's",
                    lp.mode
                ),
                j.text,
            ));
        }
    }
    let period_ns = INTERVAL_US * 1000;
    for c in &part.locked_comparisons {
        out.push((
            format!(
                "{}: end to end within {E2E_LOCKED_OVER_STATE_TARGET}x of tick = state's, p50 / p99",
                c.mode
            ),
            format!(
                "{} / {}",
                at_most(c.e2e_p50_over_state, E2E_LOCKED_OVER_STATE_TARGET),
                at_most(c.e2e_p99_over_state, E2E_LOCKED_OVER_STATE_TARGET)
            ),
        ));
        out.push((
            format!(
                "{}: end to end about an order of magnitude below the free timer's ({E2E_LOCKED_OVER_TIMER_TARGET}x), p50 / p99",
                c.mode
            ),
            format!(
                "{} / {}",
                at_most(c.e2e_p50_over_timer, E2E_LOCKED_OVER_TIMER_TARGET),
                at_most(c.e2e_p99_over_timer, E2E_LOCKED_OVER_TIMER_TARGET)
            ),
        ));
        out.push((
            format!("{}: sample age p99.9 below one period", c.mode),
            match c.sample_age_p999_ns {
                Some(a) if a < period_ns => format!("{:.1} us: met", a as f64 / 1000.0),
                Some(a) => format!("{:.1} us: NOT met", a as f64 / 1000.0),
                None => "not measured".to_string(),
            },
        ));
    }
    let cyc = part
        .rows
        .iter()
        .find(|r| r.key == "cyclictest")
        .and_then(|r| r.figures);
    for lp in part
        .loops
        .iter()
        .filter(|l| l.wait != WaitMode::Sleep && l.has_schedule)
    {
        let sleeping = part
            .loops
            .iter()
            .find(|l| l.tick == lp.tick && l.wait == WaitMode::Sleep);
        let wake = |l: &LoopPart| l.figures("loop_wake_latency");
        let pair = |f: Option<FiguresNs>| {
            f.map_or("-".to_string(), |f| {
                format!("{} / {}", us(f.p99_ns), us(f.p999_ns))
            })
        };
        let cpu = |l: Option<&LoopPart>| {
            l.and_then(|l| l.controller_cpu_percent)
                .map_or("?".to_string(), |c| format!("{c:.1} %"))
        };
        out.push((
            format!(
                "{}: wake-up p99 / p99.9 [us] beside sleeping and cyclictest, and the CPU cost of the controller's loop thread",
                lp.mode
            ),
            format!(
                "{} (sleeping {}, cyclictest {}); CPU {} (sleeping {})",
                pair(wake(lp)),
                pair(sleeping.and_then(wake)),
                pair(cyc),
                cpu(Some(lp)),
                cpu(sleeping)
            ),
        ));
    }
    out
}

/// The transport targets, one `(what it means, ratio, target)` per line.
pub fn transport_targets(r: &Ratios) -> [(&'static str, Option<f64>, Option<f64>); 4] {
    [
        (
            "iceoryx2 (event-driven, as the loop uses it) 3x faster than a Unix socket, RTT p99",
            r.uds_p99_over_iceoryx2_event_p99,
            Some(RTT_RATIO_TARGET),
        ),
        (
            "iceoryx2 (event-driven, as the loop uses it) 3x faster than UDP, RTT p99",
            r.udp_p99_over_iceoryx2_event_p99,
            Some(RTT_RATIO_TARGET),
        ),
        (
            "iceoryx2 (busy-polled, the shared-memory floor) vs a Unix socket, RTT p99",
            r.uds_p99_over_iceoryx2_busy_p99,
            Some(RTT_RATIO_TARGET),
        ),
        (
            "iceoryx2 (busy-polled, the shared-memory floor) vs UDP, RTT p99",
            r.udp_p99_over_iceoryx2_busy_p99,
            Some(RTT_RATIO_TARGET),
        ),
    ]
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

/// One paragraph: host-bound or not, then each target, met or not, on the part without load.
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
    let wake: Vec<String> = part
        .loops
        .iter()
        .filter(|l| l.wait == WaitMode::Sleep)
        .filter_map(|l| Some(format!("{}: {}", l.mode, wake_judgement(part, l)?.text)))
        .collect();
    out.push(if wake.is_empty() {
        "loop wake-up vs cyclictest: not measured".to_string()
    } else {
        format!(
            "loop wake-up p99.9 against cyclictest's (target <= {WAKE_RATIO_TARGET}x): {}",
            wake.join("; ")
        )
    });
    for c in &part.locked_comparisons {
        out.push(format!(
            "{} end to end over tick = state's p50 {} p99 {} (target <= {E2E_LOCKED_OVER_STATE_TARGET}x), over the free timer's p50 {} p99 {} (target about {E2E_LOCKED_OVER_TIMER_TARGET}x)",
            c.mode,
            at_most(c.e2e_p50_over_state, E2E_LOCKED_OVER_STATE_TARGET),
            at_most(c.e2e_p99_over_state, E2E_LOCKED_OVER_STATE_TARGET),
            at_most(c.e2e_p50_over_timer, E2E_LOCKED_OVER_TIMER_TARGET),
            at_most(c.e2e_p99_over_timer, E2E_LOCKED_OVER_TIMER_TARGET),
        ));
    }
    let rtt = match (
        r.uds_p99_over_iceoryx2_event_p99,
        r.udp_p99_over_iceoryx2_event_p99,
    ) {
        (Some(uds), Some(udp)) => {
            let met = uds >= RTT_RATIO_TARGET && udp >= RTT_RATIO_TARGET;
            format!(
                "iceoryx2 event RTT p99 is {} a Unix socket and {} UDP (target {RTT_RATIO_TARGET}x lower: {})",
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
            "busy-polled iceoryx2 RTT p99 is {} a Unix socket and {} UDP",
            times_lower(uds),
            times_lower(udp)
        ));
    }
    let misses: Vec<String> = part
        .loops
        .iter()
        .filter_map(|l| {
            // The seconds the mode actually ran (fewer than asked when ctrl-c cut it short).
            let s: u64 = part
                .slices
                .iter()
                .filter(|s| s.loop_of(&l.mode).is_some())
                .map(|s| s.duration_s)
                .sum();
            let s = if part.slices.is_empty() {
                duration_s
            } else {
                s
            };
            Some(format!("{} {} in {s} s", l.mode, l.misses()?))
        })
        .collect();
    out.push(if misses.is_empty() {
        "deadline misses: not measured".to_string()
    } else {
        format!(
            "deadline misses without load (target: 0 in 60 s): {}",
            misses.join(", ")
        )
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

#[cfg(test)]
mod tests {
    use super::super::tests::{sample_part, vm};
    use super::*;

    #[test]
    fn wake_target_is_judged_on_the_median_of_the_slices() {
        let part = sample_part();
        let lp = part.loop_part("locked").unwrap();
        let j = wake_judgement(&part, lp).unwrap();
        // Slices 1.2x and 0.5x: median 0.85x <= 1.5x.
        assert!(j.met, "{}", j.text);
        assert!(
            j.text
                .contains("median 0.85x over 2 slices (min 0.50x, max 1.20x)"),
            "{}",
            j.text
        );
        assert!(j.text.contains("met in every slice"), "{}", j.text);
        assert!(wake_judgement(&part, part.loop_part("state").unwrap()).is_none());

        let mut bad = sample_part();
        for s in &mut bad.slices {
            for l in &mut s.loops {
                l.wake_latency.p999_ns = 4_000_000;
            }
        }
        bad.finish();
        let j = wake_judgement(&bad, bad.loop_part("locked").unwrap()).unwrap();
        assert!(
            !j.met && j.text.contains("NOT met in any slice"),
            "{}",
            j.text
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
    fn verdict_names_each_target() {
        let v = verdict(&[sample_part()], Some("x"), 10);
        assert!(v.starts_with("host-bound"), "{v}");
        assert!(
            v.contains("loop wake-up p99.9 against cyclictest's (target <= 1.5x): timer: median"),
            "{v}"
        );
        assert!(
            v.contains("locked end to end over tick = state's p50 1.20x: met p99 1.15x: met (target <= 1.3x), over the free timer's p50 0.20x: NOT met"),
            "{v}"
        );
        assert!(
            v.contains(
                "4.0x lower than a Unix socket and 2.0x lower than UDP (target 3x lower: not met)"
            ),
            "{v}"
        );
        assert!(
            v.contains("state 2 in 10 s, timer 2 in 10 s, locked 2 in 10 s"),
            "{v}"
        );
    }

    #[test]
    fn spinning_tails_are_shown_beside_sleeping_and_cyclictest_with_their_cpu_cost() {
        let mut part = sample_part();
        let mut hybrid = part.loop_part("locked").unwrap().clone();
        hybrid.mode = "locked+hybrid".into();
        hybrid.wait = WaitMode::Hybrid;
        hybrid.controller_cpu_percent = Some(11.0);
        part.loops.push(hybrid);
        let t = loop_targets(&part);
        let (what, j) = t
            .iter()
            .find(|(w, _)| w.starts_with("locked+hybrid: wake-up"))
            .unwrap();
        assert!(what.contains("CPU cost"), "{what}");
        assert!(
            j.contains("sleeping") && j.contains("cyclictest 800.0 / 2000.0"),
            "{j}"
        );
        assert!(j.contains("CPU 11.0 % (sleeping 5.0 %)"), "{j}");
    }
}
