//! The sweep's pictures. One key: `sweep.png`, each figure over the key (points coloured by
//! verdict, with a legend), with the analysis's predicted stability bound as a dashed line
//! (the analysis's own bound when the key is the stiffness, else where the prediction turns
//! from stable to unstable), readable log ticks and the figure on the y axis. Two keys:
//! `sweep_map.png`, a heat map of one figure over both keys (viridis, a perceptual colour map,
//! on a log scale with its colour bar; diverged cells crossed, refused ones grey), with the
//! predicted bound drawn between the cells predicted stable and the ones predicted unstable as
//! a black line on a white one, which shows on any cell.

use std::path::Path;

use plotters::coord::ranged1d::SegmentValue;
use plotters::prelude::*;

use super::Table;
use super::point::Verdict;
use crate::plots::{PlotResult, register_font};

/// Draws the pictures that fit the sweep's keys; returns the files written. A picture that
/// cannot be drawn is left out with a warning (the data files are the result).
pub fn pictures(t: &Table, figure: Option<&str>, dir: &Path) -> Vec<String> {
    let mut files = Vec::new();
    if t.rows.is_empty() {
        return files;
    }
    // Keys given one value are constants of the sweep, not axes.
    let varying: Vec<usize> = (0..t.sets.len())
        .filter(|&k| {
            t.rows
                .iter()
                .any(|(_, r)| r.values[k] != t.rows[0].1.values[k])
        })
        .collect();
    let numeric = |k: usize| t.rows.iter().all(|(_, r)| r.values[k].as_f64().is_some());
    match varying[..] {
        [k] if numeric(k) => match line_plots(t, k, &dir.join("sweep.png")) {
            Ok(()) => files.push("sweep.png".to_string()),
            Err(e) => tracing::warn!("sweep.png not drawn: {e}"),
        },
        [kx, ky] => {
            let name = figure
                .map(str::to_string)
                .or_else(|| {
                    t.figures
                        .iter()
                        .find(|f| *f == "slope_worst_error_n")
                        .cloned()
                })
                .or_else(|| t.figures.first().cloned());
            if let Some(name) = name.filter(|n| {
                let known = t.figures.contains(n);
                if !known {
                    tracing::warn!(
                        "--figure {n}: no such figure; sweep.csv has {}; sweep_map.png not drawn",
                        t.figures.join(", ")
                    );
                }
                known
            }) {
                match heat_map(t, kx, ky, &name, &dir.join("sweep_map.png")) {
                    Ok(()) => files.push("sweep_map.png".to_string()),
                    Err(e) => tracing::warn!("sweep_map.png not drawn: {e}"),
                }
            }
        }
        _ => {}
    }
    files
}

fn verdict_color(v: Verdict) -> RGBColor {
    match v {
        Verdict::Settled => RGBColor(30, 90, 200),
        Verdict::Diverged => RGBColor(210, 30, 30),
        Verdict::SafeMode => RGBColor(240, 140, 0),
        Verdict::Refused => RGBColor(130, 130, 130),
    }
}

/// The figures worth a panel: not the relative copies, not the desired height.
fn panel_figures(t: &Table) -> Vec<String> {
    t.figures
        .iter()
        .filter(|f| !f.ends_with("_rel") && !f.contains("final_z"))
        .filter(|f| {
            t.rows
                .iter()
                .any(|(_, r)| Table::figure(r, f).is_some_and(f64::is_finite))
        })
        .cloned()
        .collect()
}

fn line_plots(t: &Table, k: usize, path: &Path) -> PlotResult {
    register_font();
    let figs = panel_figures(t);
    let cols = 2usize;
    let rows_n = figs.len().div_ceil(cols).max(1);
    let root = BitMapBackend::new(path, (1400, 360 * rows_n as u32 + 60)).into_drawing_area();
    root.fill(&WHITE)?;
    let key = &t.sets[k].key;
    let log_x = t.sets[k].values.is_log();
    let root = root.titled(
        &format!("sweep over {key}: figures by verdict; dashed red: predicted stability bound"),
        ("sans-serif", 22),
    )?;
    let panels = root.split_evenly((rows_n, cols));
    let mut pts: Vec<(f64, &super::PointResult)> = t
        .rows
        .iter()
        .filter_map(|(_, r)| Some((r.values[k].as_f64()?, *r)))
        .collect();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (x_lo, x_hi) = (pts[0].0, pts[pts.len() - 1].0);
    let (x_lo, x_hi) = if x_hi > x_lo {
        (x_lo, x_hi)
    } else {
        (x_lo - 0.5, x_hi + 0.5)
    };
    // The analysis's bound itself when the key is the stiffness it bounds; else where the
    // prediction turns, between neighbours (geometric mean on a log axis).
    let stiffness_key = key.ends_with("stiffness_n_per_m");
    let mut analysis_bounds: Vec<f64> = pts
        .iter()
        .filter_map(|(_, r)| r.prediction?.ke_bound_n_per_m)
        .filter(|b| *b > 0.0 && (x_lo..=x_hi).contains(b))
        .collect();
    analysis_bounds.sort_by(f64::total_cmp);
    analysis_bounds.dedup_by(|a, b| (*a / *b - 1.0).abs() < 1e-6);
    let turns = pts.windows(2).filter_map(|w| {
        let (a, b) = (w[0].1.prediction?, w[1].1.prediction?);
        (a.stable != b.stable).then(|| {
            if log_x {
                (w[0].0 * w[1].0).sqrt()
            } else {
                0.5 * (w[0].0 + w[1].0)
            }
        })
    });
    let bounds: Vec<f64> = if stiffness_key && !analysis_bounds.is_empty() {
        analysis_bounds
    } else {
        turns.collect()
    };
    let verdicts: Vec<Verdict> = [
        Verdict::Settled,
        Verdict::Diverged,
        Verdict::SafeMode,
        Verdict::Refused,
    ]
    .into_iter()
    .filter(|v| pts.iter().any(|(_, r)| r.verdict == *v))
    .collect();
    for (panel, name) in panels.iter().zip(&figs) {
        let vals: Vec<(f64, f64, Verdict)> = pts
            .iter()
            .filter_map(|(x, r)| Some((*x, Table::figure(r, name)?, r.verdict)))
            .filter(|(_, y, _)| y.is_finite())
            .collect();
        let (lo, hi) = vals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                (l.min(v.1), h.max(v.1))
            });
        // A constant figure gets a readable band around it.
        let pad = if hi - lo > 1e-12 * hi.abs().max(1.0) {
            (hi - lo) * 0.08
        } else {
            (hi.abs() * 0.1).max(1.0)
        };
        let (lo, hi) = (lo - pad, hi + pad);
        let mut b = ChartBuilder::on(panel);
        b.caption(name, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(90);
        let y_desc = name.clone();
        macro_rules! draw {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc(key.as_str())
                    .y_desc(y_desc.as_str())
                    .x_label_formatter(&|x: &f64| tick(*x))
                    .y_label_formatter(&|y: &f64| tick(*y))
                    .label_style(("sans-serif", 14))
                    .axis_desc_style(("sans-serif", 15))
                    .draw()?;
                chart.draw_series(LineSeries::new(
                    vals.iter().map(|v| (v.0, v.1)),
                    BLACK.mix(0.4).stroke_width(1),
                ))?;
                for v in &verdicts {
                    let c = verdict_color(*v);
                    chart
                        .draw_series(
                            vals.iter()
                                .filter(|p| p.2 == *v)
                                .map(|p| Circle::new((p.0, p.1), 4, c.filled())),
                        )?
                        .label(v.name())
                        .legend(move |(x, y)| Circle::new((x + 8, y), 4, c.filled()));
                }
                for (n, x) in bounds.iter().enumerate() {
                    let series = chart.draw_series(DashedLineSeries::new(
                        [(*x, lo), (*x, hi)],
                        8,
                        5,
                        RED.stroke_width(2),
                    ))?;
                    if n == 0 {
                        series
                            .label(if stiffness_key {
                                format!("predicted bound {}", tick(*x))
                            } else {
                                "prediction turns unstable".to_string()
                            })
                            .legend(|(x, y)| {
                                PathElement::new(vec![(x, y), (x + 16, y)], RED.stroke_width(2))
                            });
                    }
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK.mix(0.3))
                    .label_font(("sans-serif", 13))
                    .position(SeriesLabelPosition::UpperLeft)
                    .draw()?;
            }};
        }
        if log_x {
            draw!(b.build_cartesian_2d((x_lo..x_hi).log_scale(), lo..hi)?);
        } else {
            draw!(b.build_cartesian_2d(x_lo..x_hi, lo..hi)?);
        }
    }
    root.present()?;
    Ok(())
}

fn heat_map(t: &Table, kx: usize, ky: usize, figure: &str, path: &Path) -> PlotResult {
    register_font();
    // The distinct values of each key, in sweep order (the grid's order).
    let distinct = |k: usize| {
        let mut v: Vec<super::spec::Value> = Vec::new();
        for (_, r) in t.rows {
            if !v.contains(&r.values[k]) {
                v.push(r.values[k].clone());
            }
        }
        if v.iter().all(|x| x.as_f64().is_some()) {
            v.sort_by(|a, b| {
                a.as_f64()
                    .unwrap_or(0.0)
                    .total_cmp(&b.as_f64().unwrap_or(0.0))
            });
        }
        v
    };
    let (xs, ys) = (distinct(kx), distinct(ky));
    let (nx, ny) = (xs.len() as i32, ys.len() as i32);
    let cell = |i: i32, j: i32| {
        t.rows
            .iter()
            .map(|(_, r)| *r)
            .find(|r| r.values[kx] == xs[i as usize] && r.values[ky] == ys[j as usize])
    };
    let finite: Vec<f64> = t
        .rows
        .iter()
        .filter_map(|(_, r)| Table::figure(r, figure))
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let (lo, hi) = finite
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v.log10()), h.max(v.log10()))
        });
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else if lo.is_finite() {
        (lo - 0.5, hi + 0.5)
    } else {
        (0.0, 1.0)
    };
    let span = hi - lo;
    let color = |v: f64| viridis((v.log10() - lo) / span);
    let height = 300 + 70 * ny.max(1) as u32;
    let root = BitMapBackend::new(path, (1500, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let (root, bar_area) = root.split_horizontally(1330);
    colour_bar(&bar_area, figure, lo, hi)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{figure} (colour bar: log scale); X did not settle, grey refused; black on white: predicted stability bound"
            ),
            ("sans-serif", 18),
        )
        .margin(20)
        .x_label_area_size(60)
        .y_label_area_size(110)
        .build_cartesian_2d(
            (0..nx - 1).into_segmented(),
            (0..ny - 1).into_segmented(),
        )?;
    let xs_l = xs.clone();
    let ys_l = ys.clone();
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(t.sets[kx].key.as_str())
        .y_desc(t.sets[ky].key.as_str())
        .x_labels(nx as usize)
        .y_labels(ny as usize)
        .x_label_formatter(&move |v| match v {
            SegmentValue::CenterOf(i) if (*i as usize) < xs_l.len() => short(&xs_l[*i as usize]),
            _ => String::new(),
        })
        .y_label_formatter(&move |v| match v {
            SegmentValue::CenterOf(i) if (*i as usize) < ys_l.len() => short(&ys_l[*i as usize]),
            _ => String::new(),
        })
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 18))
        .draw()?;
    let e = SegmentValue::Exact;
    for i in 0..nx {
        for j in 0..ny {
            let Some(r) = cell(i, j) else { continue };
            let fill: RGBAColor = match (r.verdict, Table::figure(r, figure)) {
                (Verdict::Refused, _) => RGBColor(170, 170, 170).to_rgba(),
                (_, Some(v)) if v.is_finite() && v > 0.0 => color(v).to_rgba(),
                _ => RGBColor(60, 60, 60).to_rgba(),
            };
            chart.draw_series(std::iter::once(Rectangle::new(
                [(e(i), e(j)), (e(i + 1), e(j + 1))],
                fill.filled(),
            )))?;
            if r.verdict == Verdict::Diverged || r.verdict == Verdict::SafeMode {
                chart.draw_series([
                    PathElement::new(
                        vec![(e(i), e(j)), (e(i + 1), e(j + 1))],
                        BLACK.stroke_width(2),
                    ),
                    PathElement::new(
                        vec![(e(i), e(j + 1)), (e(i + 1), e(j))],
                        BLACK.stroke_width(2),
                    ),
                ])?;
            }
        }
    }
    let stable = |i: i32, j: i32| cell(i, j).and_then(|r| r.prediction).map(|p| p.stable);
    // The bound: a black line on a wider white one, visible on every colour of the map.
    for style in [WHITE.stroke_width(9), BLACK.stroke_width(4)] {
        for i in 0..nx {
            for j in 0..ny {
                let Some(s) = stable(i, j) else { continue };
                if i + 1 < nx && stable(i + 1, j).is_some_and(|o| o != s) {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(e(i + 1), e(j)), (e(i + 1), e(j + 1))],
                        style,
                    )))?;
                }
                if j + 1 < ny && stable(i, j + 1).is_some_and(|o| o != s) {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(e(i), e(j + 1)), (e(i + 1), e(j + 1))],
                        style,
                    )))?;
                }
            }
        }
    }
    root.present()?;
    Ok(())
}

/// The colour bar of the heat map: `10^lo .. 10^hi` of `figure`, log scale.
fn colour_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    figure: &str,
    lo: f64,
    hi: f64,
) -> PlotResult
where
    DB::ErrorType: 'static,
{
    let (a, b) = (10f64.powf(lo), 10f64.powf(hi));
    let mut chart = ChartBuilder::on(area)
        .margin_top(60)
        .margin_bottom(80)
        .margin_right(10)
        .y_label_area_size(90)
        .build_cartesian_2d(0.0..1.0, (a..b).log_scale())?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc(figure)
        .y_label_formatter(&|y: &f64| tick(*y))
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .draw()?;
    let steps = 128;
    chart.draw_series((0..steps).map(|k| {
        let (s0, s1) = (k as f64 / steps as f64, (k + 1) as f64 / steps as f64);
        let (y0, y1) = (
            10f64.powf(lo + s0 * (hi - lo)),
            10f64.powf(lo + s1 * (hi - lo)),
        );
        Rectangle::new([(0.0, y0), (1.0, y1)], viridis(0.5 * (s0 + s1)).filled())
    }))?;
    Ok(())
}

/// Viridis (perceptually uniform, readable in grey and by the colour-blind) at `s` in
/// `[0, 1]`: linear between nine of its colours.
fn viridis(s: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 9] = [
        (68, 1, 84),
        (72, 40, 120),
        (62, 73, 137),
        (49, 104, 142),
        (38, 130, 142),
        (31, 158, 137),
        (53, 183, 121),
        (110, 206, 88),
        (253, 231, 37),
    ];
    let x = if s.is_finite() {
        s.clamp(0.0, 1.0)
    } else {
        0.0
    } * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + f * (f64::from(b) - f64::from(a))).round() as u8;
    let (p, q) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(p.0, q.0), mix(p.1, q.1), mix(p.2, q.2))
}

/// An axis tick: `1e5`, `3.2e7` for large or small magnitudes, else up to 3 decimals (never
/// `100000000.0`).
fn tick(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let a = x.abs();
    if (1e-3..1e4).contains(&a) {
        let r = (x * 1000.0).round() / 1000.0;
        return format!("{r}");
    }
    let e = a.log10().floor();
    let m = x / 10f64.powf(e);
    let m = (m * 100.0).round() / 100.0;
    if (m - m.round()).abs() < 1e-9 {
        format!("{}e{}", m.round(), e)
    } else {
        format!("{m}e{e}")
    }
}

/// A value as a short axis label (3 significant digits).
fn short(v: &super::spec::Value) -> String {
    match v.as_f64() {
        Some(x) if x != 0.0 && (x.abs() >= 1e4 || x.abs() < 1e-2) => format!("{x:.2e}"),
        Some(x) => format!("{}", (x * 1000.0).round() / 1000.0),
        None => v.text(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_ticks_read_as_powers_of_ten() {
        assert_eq!(tick(1e8), "1e8");
        assert_eq!(tick(3.16e6), "3.16e6");
        assert_eq!(tick(2.5e-5), "2.5e-5");
        assert_eq!(tick(250.0), "250");
        assert_eq!(tick(0.125), "0.125");
    }

    #[test]
    fn viridis_runs_from_purple_to_yellow_and_clamps() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(-3.0), viridis(0.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
        // Lightness rises monotonically (perceptual order).
        let lum = |c: RGBColor| {
            0.2126 * f64::from(c.0) + 0.7152 * f64::from(c.1) + 0.0722 * f64::from(c.2)
        };
        let mut last = -1.0;
        for k in 0..=20 {
            let l = lum(viridis(k as f64 / 20.0));
            assert!(l > last, "{k}: {l} after {last}");
            last = l;
        }
    }
}
