//! `latency.png` of one part: percentile curves on a log latency axis, in three panels.
//!
//! - above, the wake-up latency of each loop mode with a schedule of its own beside the OS
//!   floor (cyclictest); the p99.9 of every slice as markers (cyclictest and the first
//!   sleeping mode), so a tail that is the loop's own stands apart from the host's noise;
//! - in the middle, end to end of each mode (state tick, free timer, phase-locked timer);
//! - below, the transport alone: the four round trips.
//!
//! Each panel's legend has its own column to the right of the data, never over it.

use std::path::Path;

use anyhow::anyhow;
use plotters::coord::Shift;
use plotters::prelude::*;

use tdyn_rt::WaitMode;

use super::{FiguresNs, PartReport, Row};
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
    label: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

/// Line colour of each loop mode, by its place in the run's list of modes.
pub fn mode_color(i: usize) -> RGBColor {
    const PALETTE: [RGBColor; 6] = [
        RGBColor(140, 40, 170),
        RGBColor(230, 130, 0),
        RGBColor(220, 20, 20),
        RGBColor(20, 60, 220),
        RGBColor(0, 150, 70),
        RGBColor(120, 120, 120),
    ];
    PALETTE[i % PALETTE.len()]
}

fn curve<'a>(row: &'a Row, label: String, color: RGBColor) -> Option<Curve<'a>> {
    let f: Figures = row.figures?.into();
    let points = percentile_curve(&row.dist, &f);
    (!points.is_empty()).then_some(Curve {
        row,
        label,
        color,
        points,
    })
}

/// Each loop mode's row `key` as a curve (modes without a schedule left out for the
/// wake-up latency).
fn mode_curves<'a>(part: &'a PartReport, key: &str) -> Vec<Curve<'a>> {
    part.loops
        .iter()
        .enumerate()
        .filter(|(_, l)| key != "loop_wake_latency" || l.has_schedule)
        .filter_map(|(i, l)| {
            let row = l.rows.iter().find(|r| r.key == key)?;
            curve(
                row,
                format!("{} {}", l.mode, row.label.trim_start_matches("loop ")),
                mode_color(i),
            )
        })
        .collect()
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
        .filter_map(|row| curve(row, row.label.to_string(), series_color(row.key)))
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

/// Draws one panel: `curves` (and `slice_marks`: (label, colour, p99.9 [us]) per slice, the
/// first cyclictest's) on the left, the legend in its own column on the right.
fn panel(
    area: &DrawingArea<BitMapBackend, Shift>,
    title: &str,
    curves: &[Curve],
    slice_marks: &[(String, RGBColor, Vec<f64>)],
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
        let color = c.color;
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
        legend.push((Swatch::Line(color), c.label.clone(), note));
    }
    for (i, (label, color, marks)) in slice_marks.iter().enumerate() {
        if marks.is_empty() {
            continue;
        }
        let color = *color;
        let is_cyclictest = i == 0;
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
            legend.push((Swatch::Cross(color), label.clone(), None));
        } else {
            chart
                .draw_series(
                    points
                        .iter()
                        .map(|&p| TriangleMarker::new(p, 6, color.filled())),
                )
                .map_err(plot_err)?;
            legend.push((Swatch::Triangle(color), label.clone(), None));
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
    let measured = |r: &Row| r.figures.is_some_and(|f| f.count > 0);
    if !part.rows.iter().any(measured) && !part.loops.iter().any(|l| l.rows.iter().any(measured)) {
        anyhow::bail!("no series measured in {}", part.name);
    }
    let root = BitMapBackend::new(path, (1200, 1400)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let title = format!("tdyn bench latency, {}", part.name);
    let root = root.titled(&title, ("sans-serif", 24)).map_err(plot_err)?;
    let (upper, rest) = root.split_vertically(460);
    let (middle, lower) = rest.split_vertically(460);

    let mut wake = curves(part, &["cyclictest"]);
    wake.extend(mode_curves(part, "loop_wake_latency"));
    let p999 = |f: Option<FiguresNs>| f.map(|x| x.p999_ns as f64 / 1000.0);
    let many = part.slices.len() >= 2;
    let mut slice_marks = vec![(
        "cyclictest p99.9 of each slice".to_string(),
        series_color("cyclictest"),
        if many {
            part.slices
                .iter()
                .filter_map(|s| p999(s.cyclictest))
                .collect()
        } else {
            Vec::new()
        },
    )];
    if let Some((i, lp)) = part
        .loops
        .iter()
        .enumerate()
        .find(|(_, l)| l.has_schedule && l.wait == WaitMode::Sleep)
    {
        slice_marks.push((
            format!("{} wake-up p99.9 of each slice", lp.mode),
            mode_color(i),
            if many {
                part.slices
                    .iter()
                    .filter_map(|s| p999(s.loop_of(&lp.mode).map(|l| l.wake_latency)))
                    .collect()
            } else {
                Vec::new()
            },
        ));
    }
    panel(
        &upper,
        "wake-up latency of the loop's modes beside the OS floor (cyclictest)",
        &wake,
        &slice_marks,
    )?;
    panel(
        &middle,
        "end to end (plant stamp of a state to the plant holding its answer)",
        &mode_curves(part, "end_to_end"),
        &[],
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
        // The loop's series are curves (through their percentiles), like cyclictest's; the
        // state tick has no wake-up curve (no schedule of its own).
        let wake: Vec<String> = mode_curves(&part, "loop_wake_latency")
            .into_iter()
            .map(|c| c.label)
            .collect();
        assert_eq!(wake, ["timer wake-up latency", "locked wake-up latency"]);
        let e2e = mode_curves(&part, "end_to_end");
        assert_eq!(e2e.len(), 3);
        assert!(e2e.iter().all(|c| c.points.len() >= 3));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
