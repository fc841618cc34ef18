//! `latency.png` of one part: percentile curves on a log latency axis, in two panels.
//!
//! - above, the loop beside the OS floor: cyclictest, the loop's wake-up latency, compute and
//!   end to end, each as a curve; the p99.9 of every slice as markers (cyclictest and the
//!   loop's wake-up), so a tail that is the loop's own stands apart from the host's noise;
//! - below, the transport alone: the four round trips.
//!
//! Each panel's legend has its own column to the right of the data, never over it.

use std::path::Path;

use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{PartReport, Row};
use crate::dist::{Dist, percentile_curve};
use tdyn_protocol::Figures;

/// Line colour of each series, fixed so that the two parts' plots match.
pub fn series_color(key: &str) -> RGBColor {
    match key {
        "cyclictest" => RGBColor(0, 0, 0),
        "loop_wake_latency" => RGBColor(220, 20, 20),
        "loop_compute" => RGBColor(230, 130, 0),
        "loop_slack" => RGBColor(150, 110, 60),
        "loop_sample_age" => RGBColor(120, 120, 120),
        "end_to_end" => RGBColor(140, 40, 170),
        "iceoryx2_event_rtt" => RGBColor(20, 60, 220),
        "iceoryx2_busy_rtt" => RGBColor(0, 160, 170),
        "uds_rtt" => RGBColor(0, 140, 0),
        _ => RGBColor(210, 0, 160),
    }
}

/// Registers DejaVu Sans as plotters' "sans-serif" (the machine may have no system fonts).
fn register_font() -> anyhow::Result<()> {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        )
        .is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded DejaVu font did not load"))
    }
}

fn plot_err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing the plot failed: {e}")
}

/// A series ready to draw.
struct Curve<'a> {
    row: &'a Row,
    points: Vec<(f64, f64)>,
}

/// One legend entry: a line sample or a marker, and up to two lines of text.
enum Swatch {
    Line(RGBColor),
    Cross(RGBColor),
    Triangle(RGBColor),
}

/// The rows of `part` with `keys`, measured, as curves.
fn curves<'a>(part: &'a PartReport, keys: &[&str]) -> Vec<Curve<'a>> {
    keys.iter()
        .filter_map(|k| part.rows.iter().find(|r| r.key == *k))
        .filter_map(|row| {
            let f: Figures = row.figures?.into();
            let points = percentile_curve(&row.dist, &f);
            (!points.is_empty()).then_some(Curve { row, points })
        })
        .collect()
}

/// Ticks at whole nines: 0, 90, 99, 99.9, ...
fn nines_label(y: &f64) -> String {
    let pct = 100.0 * (1.0 - 10f64.powf(-*y));
    format!("{pct:.4}")
        .trim_end_matches('0')
        .trim_end_matches('.')
        .to_string()
}

fn us_label(x: &f64) -> String {
    if *x >= 1.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.1}")
    }
}

/// Draws one panel: `curves` (and `slice_marks`: (key, p99.9 [us]) per slice) on the left,
/// the legend in its own column on the right.
fn panel(
    area: &DrawingArea<BitMapBackend, Shift>,
    title: &str,
    curves: &[Curve],
    slice_marks: &[(&str, Vec<f64>)],
) -> anyhow::Result<()> {
    let (chart_area, legend_area) = area.split_horizontally(area.dim_in_pixel().0 as i32 - 330);
    if curves.is_empty() {
        chart_area
            .draw(&Text::new(
                format!("{title}: nothing measured"),
                (80, 40),
                ("sans-serif", 18),
            ))
            .map_err(plot_err)?;
        return Ok(());
    }
    let (mut lo, mut hi) = (f64::MAX, 0f64);
    for c in curves {
        for p in &c.points {
            lo = lo.min(p.0);
            hi = hi.max(p.0);
        }
    }
    let (lo, hi) = ((lo / 1.5).max(0.05), (hi * 1.5).max(lo * 10.0));
    let top = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.1))
        .fold(3.0, f64::max)
        .ceil()
        + 0.2;
    let mut chart = ChartBuilder::on(&chart_area)
        .caption(title, ("sans-serif", 19))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(80)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..top)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("latency [us] (log)")
        .x_label_formatter(&us_label)
        .y_desc("percentile [%]")
        .y_labels(top.floor() as usize + 1)
        .y_max_light_lines(1)
        .y_label_formatter(&nines_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(plot_err)?;
    let mut legend: Vec<(Swatch, String, Option<String>)> = Vec::new();
    for c in curves {
        let color = series_color(c.row.key);
        chart
            .draw_series(LineSeries::new(
                c.points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(plot_err)?;
        let note = match &c.row.dist {
            Dist::Percentiles(s) if s.len() > 1 => Some(format!(
                "curve through the percentiles of {} slices",
                s.len()
            )),
            Dist::Percentiles(_) => Some("curve through min/p50/p99/p99.9/max".to_string()),
            _ => None,
        };
        legend.push((Swatch::Line(color), c.row.label.to_string(), note));
    }
    for (key, marks) in slice_marks {
        if marks.is_empty() {
            continue;
        }
        let color = series_color(key);
        let is_cyclictest = *key == "cyclictest";
        // Just below the p99.9 line (3 nines) for cyclictest, just above for the loop, so
        // that equal values stay visible.
        let y = if is_cyclictest { 2.9 } else { 3.1 };
        let points: Vec<(f64, f64)> = marks.iter().map(|&x| (x.clamp(lo, hi), y)).collect();
        if is_cyclictest {
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&p| Cross::new(p, 5, color.stroke_width(2))),
                )
                .map_err(plot_err)?;
            legend.push((
                Swatch::Cross(color),
                "cyclictest p99.9 of each slice".into(),
                None,
            ));
        } else {
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&p| TriangleMarker::new(p, 6, color.filled())),
                )
                .map_err(plot_err)?;
            legend.push((
                Swatch::Triangle(color),
                "loop wake-up p99.9 of each slice".into(),
                None,
            ));
        }
    }
    draw_legend(&legend_area, &legend)
}

fn draw_legend(
    area: &DrawingArea<BitMapBackend, Shift>,
    entries: &[(Swatch, String, Option<String>)],
) -> anyhow::Result<()> {
    let mut y = 40;
    for (swatch, label, note) in entries {
        let mid = y + 8;
        match swatch {
            Swatch::Line(c) => area
                .draw(&PathElement::new(
                    vec![(8, mid), (36, mid)],
                    c.stroke_width(3),
                ))
                .map_err(plot_err)?,
            Swatch::Cross(c) => area
                .draw(&Cross::new((22, mid), 5, c.stroke_width(2)))
                .map_err(plot_err)?,
            Swatch::Triangle(c) => area
                .draw(&TriangleMarker::new((22, mid), 6, c.filled()))
                .map_err(plot_err)?,
        }
        area.draw(&Text::new(label.clone(), (44, y), ("sans-serif", 15)))
            .map_err(plot_err)?;
        y += 20;
        if let Some(n) = note {
            area.draw(&Text::new(
                format!("({n})"),
                (44, y),
                ("sans-serif", 12).into_font().color(&RGBColor(90, 90, 90)),
            ))
            .map_err(plot_err)?;
            y += 18;
        }
        y += 6;
    }
    Ok(())
}

/// Draws the latency PNG of one part.
pub fn plot(part: &PartReport, path: &Path) -> anyhow::Result<()> {
    register_font()?;
    if !part
        .rows
        .iter()
        .any(|r| r.figures.is_some_and(|f| f.count > 0))
    {
        anyhow::bail!("no series measured in {}", part.name);
    }
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let title = format!("tdyn bench latency, {}", part.name);
    let root = root.titled(&title, ("sans-serif", 24)).map_err(plot_err)?;
    let (upper, lower) = root.split_vertically(490);

    let loop_curves = curves(
        part,
        &[
            "cyclictest",
            "loop_wake_latency",
            "loop_compute",
            "end_to_end",
        ],
    );
    let marks = |f: fn(&super::SliceReport) -> Option<super::FiguresNs>| -> Vec<f64> {
        if part.slices.len() < 2 {
            return Vec::new();
        }
        part.slices
            .iter()
            .filter_map(f)
            .map(|x| x.p999_ns as f64 / 1000.0)
            .collect()
    };
    let slice_marks = [
        ("cyclictest", marks(|s| s.cyclictest)),
        ("loop_wake_latency", marks(|s| s.loop_wake_latency)),
    ];
    panel(
        &upper,
        "the loop beside the OS floor (cyclictest)",
        &loop_curves,
        &slice_marks,
    )?;
    let transport_curves = curves(
        part,
        &[
            "iceoryx2_event_rtt",
            "iceoryx2_busy_rtt",
            "uds_rtt",
            "udp_rtt",
        ],
    );
    panel(
        &lower,
        "the transport alone: round trip of a state and its torque",
        &transport_curves,
        &[],
    )?;
    root.present().map_err(plot_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::tests::sample_part;
    use super::*;

    #[test]
    fn plot_writes_a_png_with_every_measured_series() {
        let dir = std::env::temp_dir().join(format!("tdyn-bench-plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("latency.png");
        let part = sample_part();
        plot(&part, &path).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
        // The loop's series are curves (through their percentiles), like cyclictest's.
        let drawn = curves(
            &part,
            &[
                "cyclictest",
                "loop_wake_latency",
                "loop_compute",
                "end_to_end",
            ],
        );
        let keys: Vec<&str> = drawn.iter().map(|c| c.row.key).collect();
        assert_eq!(
            keys,
            [
                "cyclictest",
                "loop_wake_latency",
                "loop_compute",
                "end_to_end"
            ]
        );
        assert!(drawn.iter().all(|c| c.points.len() >= 3));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
