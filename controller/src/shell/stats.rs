//! Loop statistics (SPEC section 5): wake-up latency, compute time, slack, sample age, deadline
//! misses and their longest run. Preallocated histograms; recording never allocates.

use tdyn_protocol::Figures;
use tdyn_rt::LatencyHistogram;

/// Timing of one cycle, as the shell measured it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleTiming {
    /// When the cycle was scheduled to start [ns].
    pub scheduled_ns: u64,
    /// When it started.
    pub actual_ns: u64,
    /// Its deadline.
    pub deadline_ns: u64,
    /// Releases skipped before it.
    pub skipped: u64,
    /// When its work (the torque's publish) ended.
    pub end_ns: u64,
    /// Age of the state used, when it is a real-time stamp (not in lockstep).
    pub sample_age_ns: Option<u64>,
}

/// Counts and histograms of the loop.
#[derive(Debug, Clone)]
pub struct LoopStats {
    wake: LatencyHistogram,
    compute: LatencyHistogram,
    slack: LatencyHistogram,
    age: LatencyHistogram,
    cycles: u64,
    misses: u64,
    consecutive: u64,
    max_consecutive: u64,
    seen_flags: u32,
}

impl Default for LoopStats {
    fn default() -> Self {
        LoopStats::new()
    }
}

impl LoopStats {
    /// Allocates the histograms (start-up only).
    pub fn new() -> LoopStats {
        LoopStats {
            wake: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
            slack: LatencyHistogram::new(),
            age: LatencyHistogram::new(),
            cycles: 0,
            misses: 0,
            consecutive: 0,
            max_consecutive: 0,
            seen_flags: 0,
        }
    }

    /// Counts one cycle; `wire_flags` are the command flags it published.
    pub fn count(&mut self, t: &CycleTiming, wire_flags: u32) {
        let missed = t.end_ns > t.deadline_ns || t.skipped > 0;
        if missed {
            self.misses += 1 + t.skipped;
            self.consecutive += 1 + t.skipped;
            self.max_consecutive = self.max_consecutive.max(self.consecutive);
        } else {
            self.consecutive = 0;
        }
        self.wake.record(t.actual_ns - t.scheduled_ns);
        self.compute.record(t.end_ns - t.actual_ns);
        self.slack.record(t.deadline_ns.saturating_sub(t.end_ns));
        if let Some(age) = t.sample_age_ns {
            self.age.record(age);
        }
        self.seen_flags |= wire_flags;
        self.cycles += 1;
    }

    /// Cycles counted.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// Deadline misses (skipped releases included).
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// Longest run of misses.
    pub fn max_consecutive(&self) -> u64 {
        self.max_consecutive
    }

    /// Command flags seen since start (OR-ed).
    pub fn seen_flags(&self) -> u32 {
        self.seen_flags
    }

    /// Wake-up, compute, slack and sample-age figures. Never allocates.
    pub fn figures(&self) -> [Figures; 4] {
        [&self.wake, &self.compute, &self.slack, &self.age]
            .map(|h| Figures::from_array(h.percentiles().as_array()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(scheduled: u64, actual: u64, end: u64, skipped: u64) -> CycleTiming {
        CycleTiming {
            scheduled_ns: scheduled,
            actual_ns: actual,
            deadline_ns: scheduled + 1_000_000,
            skipped,
            end_ns: end,
            sample_age_ns: None,
        }
    }

    #[test]
    fn misses_count_late_ends_and_skipped_releases_with_their_longest_run() {
        let mut s = LoopStats::new();
        s.count(&t(0, 10_000, 50_000, 0), 0);
        s.count(&t(1_000_000, 1_100_000, 2_100_000, 0), 0);
        s.count(&t(3_000_000, 3_050_000, 3_100_000, 1), 0);
        s.count(&t(4_000_000, 4_010_000, 4_020_000, 0), 0);
        assert_eq!((s.cycles(), s.misses(), s.max_consecutive()), (4, 3, 3));
        let [wake, compute, _, age] = s.figures();
        assert_eq!(wake.count, 4);
        assert!(compute.max_ns >= 1_000_000 - 1_000);
        assert_eq!(age.count, 0);
    }
}
