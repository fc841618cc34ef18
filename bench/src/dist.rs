//! Latency distributions of the report: exact ones (buckets: cyclictest's 1 us histogram,
//! the transports' HDR histograms) and ones known only by their percentiles (the loop: the
//! controller and the plant report min/p50/p99/p99.9/max per run, one run per slice).
//!
//! A series known by percentiles over several slices is pooled by mixing the slices'
//! distribution functions, each interpolated between its known points linearly in
//! log(latency). With one slice the pooled percentiles are that slice's, exactly; with more
//! they are an estimate that always lies between the slices' own values.

use tdyn_protocol::Figures;

/// What is known of one series' distribution.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Dist {
    /// Nothing measured.
    #[default]
    Unknown,
    /// Exact: `(value [ns], count)` buckets in increasing value.
    Buckets(Vec<(u64, u64)>),
    /// Only percentiles, one [`Figures`] per slice.
    Percentiles(Vec<Figures>),
}

/// Median, smallest and largest of a set of values.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Spread {
    /// Number of values.
    pub n: usize,
    /// Median (mean of the two middle ones for an even count).
    pub median: f64,
    /// Smallest.
    pub min: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    /// The spread of `values` (non-finite ones left out); `None` when none is left.
    pub fn of(values: &[f64]) -> Option<Spread> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            (v[n / 2 - 1] + v[n / 2]) / 2.0
        };
        Some(Spread {
            n,
            median,
            min: v[0],
            max: v[n - 1],
        })
    }
}

/// The known points `(value [ns], cumulative share)` of one slice's figures.
fn knots(f: &Figures) -> [(f64, f64); 5] {
    let v = |ns: u64| ns.max(1) as f64;
    [
        (v(f.min_ns), 0.0),
        (v(f.p50_ns), 0.5),
        (v(f.p99_ns), 0.99),
        (v(f.p999_ns), 0.999),
        (v(f.max_ns), 1.0),
    ]
}

/// Share of one slice's samples at or below `v_ns`, interpolated between its known points
/// linearly in log(latency).
fn slice_cdf(f: &Figures, v_ns: f64) -> f64 {
    let k = knots(f);
    if v_ns < k[0].0 {
        return 0.0;
    }
    if v_ns >= k[4].0 {
        return 1.0;
    }
    for w in k.windows(2) {
        let ((a, fa), (b, fb)) = (w[0], w[1]);
        if v_ns >= a && v_ns < b {
            return fa + (fb - fa) * (v_ns.ln() - a.ln()) / (b.ln() - a.ln());
        }
    }
    1.0
}

/// Share of all slices' samples at or below `v_ns` (slices weighted by their counts).
pub fn pooled_cdf(slices: &[Figures], v_ns: f64) -> f64 {
    let total: u64 = slices.iter().map(|f| f.count).sum();
    if total == 0 {
        return 0.0;
    }
    slices
        .iter()
        .map(|f| f.count as f64 * slice_cdf(f, v_ns))
        .sum::<f64>()
        / total as f64
}

/// The pooled figures of several slices: count added, extremes kept, percentiles from the
/// pooled distribution function (exact for one slice).
pub fn pooled_figures(slices: &[Figures]) -> Figures {
    let used: Vec<Figures> = slices.iter().copied().filter(|f| f.count > 0).collect();
    if used.is_empty() {
        return Figures::default();
    }
    if let [one] = used.as_slice() {
        return *one;
    }
    let lo = used.iter().map(|f| f.min_ns.max(1)).min().unwrap_or(1) as f64;
    let hi = used.iter().map(|f| f.max_ns.max(1)).max().unwrap_or(1) as f64;
    let quantile = |q: f64| -> u64 {
        // Smallest value whose pooled share reaches q: bisection on log(value).
        let (mut a, mut b) = (lo.ln(), hi.ln());
        if pooled_cdf(&used, lo) >= q {
            return lo.round() as u64;
        }
        for _ in 0..80 {
            let m = 0.5 * (a + b);
            if pooled_cdf(&used, m.exp()) >= q {
                b = m;
            } else {
                a = m;
            }
        }
        b.exp().round() as u64
    };
    Figures {
        count: used.iter().map(|f| f.count).sum(),
        min_ns: lo as u64,
        p50_ns: quantile(0.5),
        p99_ns: quantile(0.99),
        p999_ns: quantile(0.999),
        max_ns: hi as u64,
    }
}

/// "Nines" of a cumulative share: -log10(1 - share): p50 -> 0.3, p90 -> 1, p99 -> 2,
/// p99.9 -> 3. The plots' vertical axis.
pub fn nines(share: f64) -> f64 {
    -(1.0 - share).max(1e-12).log10()
}

/// The percentile curve `(latency [us], nines)` of a series, capped at log10(count) (the
/// maximum), from `figures` and what `dist` knows.
pub fn percentile_curve(dist: &Dist, figures: &Figures) -> Vec<(f64, f64)> {
    if figures.count == 0 {
        return Vec::new();
    }
    let max_nines = (figures.count as f64).log10().max(3.0);
    match dist {
        Dist::Unknown => Vec::new(),
        Dist::Buckets(buckets) => {
            // Samples beyond the buckets (cyclictest's overflows) count in the total and end
            // the curve at the maximum.
            let total = buckets.iter().map(|h| h.1).sum::<u64>().max(figures.count);
            let mut out = Vec::new();
            let mut seen = 0u64;
            for &(ns, n) in buckets {
                seen += n;
                let y = if seen >= total {
                    max_nines
                } else {
                    nines(seen as f64 / total as f64)
                };
                out.push((ns.max(1) as f64 / 1000.0, y.min(max_nines)));
            }
            if seen < total {
                out.push((figures.max_ns.max(1) as f64 / 1000.0, max_nines));
            }
            out
        }
        Dist::Percentiles(slices) => {
            let used: Vec<Figures> = slices.iter().copied().filter(|f| f.count > 0).collect();
            if used.is_empty() {
                return Vec::new();
            }
            let lo = used.iter().map(|f| f.min_ns.max(1)).min().unwrap_or(1) as f64;
            let hi = used.iter().map(|f| f.max_ns.max(1)).max().unwrap_or(1) as f64;
            const POINTS: usize = 400;
            // The grid stops short of the maximum, which closes the curve exactly below.
            let mut out: Vec<(f64, f64)> = (0..POINTS)
                .map(|i| {
                    let v = (lo.ln() + (hi.ln() - lo.ln()) * i as f64 / POINTS as f64).exp();
                    let share = pooled_cdf(&used, v);
                    let y = if share >= 1.0 {
                        max_nines
                    } else {
                        nines(share)
                    };
                    (v / 1000.0, y.min(max_nines))
                })
                .collect();
            // The maximum closes the curve at the top, as a bucketed series does.
            out.push((hi / 1000.0, max_nines));
            out
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fig(count: u64, us: [u64; 5]) -> Figures {
        Figures {
            count,
            min_ns: us[0] * 1000,
            p50_ns: us[1] * 1000,
            p99_ns: us[2] * 1000,
            p999_ns: us[3] * 1000,
            max_ns: us[4] * 1000,
        }
    }

    #[test]
    fn spread_gives_median_min_max() {
        let s = Spread::of(&[3.0, 1.0, f64::NAN, 2.0, 10.0]).unwrap();
        assert_eq!((s.n, s.median, s.min, s.max), (4, 2.5, 1.0, 10.0));
        assert_eq!(Spread::of(&[5.0]).unwrap().median, 5.0);
        assert!(Spread::of(&[]).is_none());
    }

    #[test]
    fn pooled_figures_of_one_slice_are_that_slice() {
        let f = fig(2000, [5, 20, 90, 190, 2900]);
        assert_eq!(pooled_figures(&[f]), f);
        assert_eq!(pooled_figures(&[f, Figures::default()]), f);
    }

    #[test]
    fn pooled_figures_of_equal_slices_keep_their_percentiles() {
        let f = fig(2000, [5, 20, 90, 190, 2900]);
        let p = pooled_figures(&[f, f, f]);
        assert_eq!(p.count, 6000);
        for (got, want) in [
            (p.p50_ns, f.p50_ns),
            (p.p99_ns, f.p99_ns),
            (p.p999_ns, f.p999_ns),
        ] {
            assert!(got.abs_diff(want) <= 1, "{got} vs {want}");
        }
    }

    #[test]
    fn pooled_percentiles_lie_between_the_slices_own() {
        let a = fig(2000, [5, 20, 90, 150, 300]);
        let b = fig(2000, [6, 30, 200, 2000, 9000]);
        let p = pooled_figures(&[a, b]);
        assert_eq!((p.min_ns, p.max_ns, p.count), (5000, 9_000_000, 4000));
        for (v, lo, hi) in [
            (p.p50_ns, a.p50_ns, b.p50_ns),
            (p.p99_ns, a.p99_ns, b.p99_ns),
            (p.p999_ns, a.p999_ns, b.p999_ns),
        ] {
            assert!(v >= lo && v <= hi, "{v} not in [{lo}, {hi}]");
        }
        // Half the samples are b's: the pooled p99.9 sits in b's tail, above a's maximum.
        assert!(p.p999_ns > a.max_ns);
    }

    #[test]
    fn percentile_curves_rise_to_the_maximum() {
        let f = fig(10_000, [5, 20, 90, 190, 2900]);
        for dist in [
            Dist::Percentiles(vec![f]),
            Dist::Buckets(vec![
                (5000, 5000),
                (20_000, 4900),
                (90_000, 90),
                (190_000, 9),
                (2_900_000, 1),
            ]),
        ] {
            let c = percentile_curve(&dist, &f);
            assert!(
                c.windows(2)
                    .all(|w| w[1].0 >= w[0].0 && w[1].1 >= w[0].1 - 1e-9),
                "{dist:?}"
            );
            let last = c.last().unwrap();
            assert!(
                (last.0 - 2900.0).abs() < 1e-6 && (last.1 - 4.0).abs() < 1e-9,
                "{last:?}"
            );
        }
        // Through the known points: at p99 the curve reads 2 nines.
        let c = percentile_curve(&Dist::Percentiles(vec![f]), &f);
        let at_p99 = c
            .iter()
            .min_by(|a, b| (a.0 - 90.0).abs().total_cmp(&(b.0 - 90.0).abs()))
            .unwrap();
        assert!((at_p99.1 - 2.0).abs() < 0.05, "{at_p99:?}");
    }
}
