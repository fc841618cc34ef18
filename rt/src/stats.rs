//! Allocation-free latency histograms.

use hdrhistogram::Histogram;

/// Summary of a histogram [ns]: count, min, p50, p99, p99.9, max. The wire carries the same
/// six numbers (`tdyn_protocol::Figures::from_array`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Percentiles {
    /// Number of samples.
    pub count: u64,
    /// Smallest sample [ns].
    pub min_ns: u64,
    /// Median [ns].
    pub p50_ns: u64,
    /// 99th percentile [ns].
    pub p99_ns: u64,
    /// 99.9th percentile [ns].
    pub p999_ns: u64,
    /// Largest sample [ns].
    pub max_ns: u64,
}

impl Percentiles {
    /// `[count, min, p50, p99, p99.9, max]`.
    pub fn as_array(&self) -> [u64; 6] {
        [
            self.count,
            self.min_ns,
            self.p50_ns,
            self.p99_ns,
            self.p999_ns,
            self.max_ns,
        ]
    }
}

/// A histogram of nanosecond values from 1 ns to 10 s at 3 significant digits, allocated
/// once at construction. Recording saturates at the top instead of growing (growing would
/// allocate in the loop).
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
}

/// Largest value kept exactly [ns]; larger ones are recorded as this.
pub const MAX_TRACKED_NS: u64 = 10_000_000_000;

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram::new()
    }
}

impl LatencyHistogram {
    /// Allocates the buckets (start-up only).
    pub fn new() -> LatencyHistogram {
        let mut hist = Histogram::<u64>::new_with_bounds(1, MAX_TRACKED_NS, 3)
            .expect("constant bounds are valid");
        hist.auto(false);
        LatencyHistogram { hist }
    }

    /// Records one value [ns]. Never allocates.
    pub fn record(&mut self, ns: u64) {
        let _ = self.hist.record(ns.clamp(1, MAX_TRACKED_NS));
    }

    /// Number of values recorded.
    pub fn len(&self) -> u64 {
        self.hist.len()
    }

    /// True when nothing was recorded.
    pub fn is_empty(&self) -> bool {
        self.hist.is_empty()
    }

    /// Forgets all values (keeps the buckets).
    pub fn clear(&mut self) {
        self.hist.reset();
    }

    /// Value at quantile `q` in [0, 1] [ns].
    pub fn quantile_ns(&self, q: f64) -> u64 {
        self.hist.value_at_quantile(q)
    }

    /// Summary for status topics and reports. Never allocates.
    pub fn percentiles(&self) -> Percentiles {
        if self.hist.is_empty() {
            return Percentiles::default();
        }
        // One pass over the recorded buckets (a few hundred), instead of one scan of all
        // 20 000+ buckets per quantile: this runs in the loop at the status rate.
        let count = self.hist.len();
        let targets = [0.50, 0.99, 0.999].map(|q: f64| ((q * count as f64).ceil() as u64).max(1));
        let mut found = [0u64; 3];
        let mut seen = 0u64;
        let mut next = 0;
        for v in self.hist.iter_recorded() {
            seen += v.count_at_value();
            while next < 3 && seen >= targets[next] {
                found[next] = self.hist.highest_equivalent(v.value_iterated_to());
                next += 1;
            }
            if next == 3 {
                break;
            }
        }
        Percentiles {
            count,
            min_ns: self.hist.min(),
            p50_ns: found[0],
            p99_ns: found[1],
            p999_ns: found[2],
            max_ns: self.hist.max(),
        }
    }

    /// The underlying histogram (for reports and plots, outside the loop).
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_follow_the_recorded_values() {
        let mut h = LatencyHistogram::new();
        for v in 1..=1000u64 {
            h.record(v * 1000);
        }
        let f = h.percentiles();
        assert_eq!(f.count, 1000);
        assert!((f.p50_ns as f64 - 500_000.0).abs() < 1_000.0, "{f:?}");
        assert!((f.p99_ns as f64 - 990_000.0).abs() < 2_000.0, "{f:?}");
        assert!(f.max_ns >= 999_000);
        h.record(u64::MAX);
        assert!(h.percentiles().max_ns >= MAX_TRACKED_NS - MAX_TRACKED_NS / 500);
    }
}
