//! The pictures of a run as PNG. The paper's: Fig. 5 (contact force over time, with the
//! desired force) and Fig. 4 (tip path over the surface profile). An arm's: the normal force
//! over time, the tool's path along the slide over the table, the orientation error and the
//! null-space drift over time.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use tdyn_controller::RunRecord;
use tdyn_plant_sim::physics::EnvironmentConfig;

use crate::arm_report::{self, ArmTrack};
use crate::report::RunKind;

/// Registers the bundled DejaVu font once (no system fonts are needed).
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}

fn range(vals: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
        (l.min(v), h.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-9);
    (lo - pad * span, hi + pad * span)
}

/// Result of drawing a picture.
pub type PlotResult = Result<(), Box<dyn std::error::Error>>;

/// Draws `points` as a labelled line of `color` and `width` px (with its legend entry).
pub fn line<'a, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    points: impl IntoIterator<Item = (f64, f64)>,
    color: RGBColor,
    width: u32,
    label: &str,
) -> PlotResult
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .draw_series(LineSeries::new(points, color.stroke_width(width)))?
        .label(label)
        .legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(width))
        });
    Ok(())
}

/// Draws the legend of `chart` at `position` in `font_px` text.
pub fn legend<'a, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    position: SeriesLabelPosition,
    font_px: u32,
) -> PlotResult
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    chart
        .configure_series_labels()
        .position(position)
        .label_font(("sans-serif", font_px))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// Task-time spans a force picture shades: safe mode (orange) and lost contact (grey).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Shading {
    /// Spans in safe mode [s].
    pub safe: Vec<[f64; 2]>,
    /// Spans without contact while a contact force was commanded [s].
    pub lost_contact: Vec<[f64; 2]>,
}

/// Shades `sh`'s spans over the full height `lo..hi` of `chart`, each kind with a legend entry.
fn shade<'a, DB>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    sh: &Shading,
    lo: f64,
    hi: f64,
) -> PlotResult
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
{
    let safe = RGBColor(255, 165, 0).mix(0.25);
    let lost = RGBColor(120, 120, 120).mix(0.25);
    for (spans, color, label) in [
        (&sh.safe, safe, "safe mode"),
        (&sh.lost_contact, lost, "lost contact"),
    ] {
        if spans.is_empty() {
            continue;
        }
        chart
            .draw_series(spans.iter().map(move |s| {
                // A one-row span still shows: at least a millisecond wide.
                let end = s[1].max(s[0] + 1e-3);
                Rectangle::new([(s[0], lo), (end, hi)], color.filled())
            }))?
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], color.filled()));
    }
    Ok(())
}

/// `force.png`: f_z and f_d_z over time.
pub fn force_plot(rec: &RunRecord, sh: &Shading, path: &Path) -> PlotResult {
    register_font();
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let t_max = rec.rows.last().map_or(1.0, |r| r.t_s);
    let (lo, hi) = range(rec.rows.iter().flat_map(|r| [r.f_n[1], r.f_d_n[1]]), 0.05);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Contact force in z ({}; cf. paper Fig. 5)", rec.scenario),
            ("sans-serif", 28),
        )
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..t_max, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("time t [s]")
        .y_desc("force f_z [N] (tool on surface; push < 0)")
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 20))
        .draw()?;
    shade(&mut chart, sh, lo, hi)?;
    line(
        &mut chart,
        rec.rows.iter().map(|r| (r.t_s, r.f_d_n[1])),
        RED,
        2,
        "desired f_d,z",
    )?;
    line(
        &mut chart,
        rec.rows.iter().map(|r| (r.t_s, r.f_n[1])),
        BLUE,
        2,
        "sensed f_z",
    )?;
    legend(&mut chart, SeriesLabelPosition::LowerRight, 18)?;
    root.present()?;
    Ok(())
}

/// `trajectory.png`: tip path z(y) with the desired path and the surface profile.
pub fn trajectory_plot(rec: &RunRecord, env: &EnvironmentConfig, path: &Path) -> PlotResult {
    register_font();
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mm = 1000.0;
    let (y_lo, y_hi) = range(
        rec.rows
            .iter()
            .map(|r| r.x_m[0])
            .chain([env.y_min_m, env.y_max_m]),
        0.03,
    );
    let (z_lo, z_hi) = range(
        rec.rows.iter().map(|r| r.x_m[1] * mm).chain([
            env.surface.base_z_m * mm,
            (env.surface.base_z_m - env.surface.step_depth_m) * mm,
        ]),
        0.08,
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Tip trajectory ({}; cf. paper Fig. 4)", rec.scenario),
            ("sans-serif", 28),
        )
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(y_lo..y_hi, z_lo..z_hi)?;
    chart
        .configure_mesh()
        .x_desc("tip y [m]")
        .y_desc("tip z [mm]")
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 20))
        .draw()?;
    let n = 400;
    let surface: Vec<(f64, f64)> = (0..=n)
        .map(|i| env.y_min_m + (env.y_max_m - env.y_min_m) * i as f64 / n as f64)
        .map(|y| (y, env.surface.height_m(y) * mm))
        .collect();
    line(&mut chart, surface, BLACK, 3, "surface z_s(y)")?;
    line(
        &mut chart,
        rec.rows.iter().map(|r| (r.x_d_m[0], r.x_d_m[1] * mm)),
        RED,
        1,
        "desired (y_d, z_d)",
    )?;
    line(
        &mut chart,
        rec.rows.iter().map(|r| (r.x_m[0], r.x_m[1] * mm)),
        BLUE,
        2,
        "tip (y, z)",
    )?;
    legend(&mut chart, SeriesLabelPosition::LowerLeft, 18)?;
    root.present()?;
    Ok(())
}

/// One line of a picture.
struct Series {
    label: String,
    color: RGBColor,
    width: u32,
    points: Vec<(f64, f64)>,
}

/// Text of one picture: caption and axis descriptions.
struct Labels<'a> {
    caption: String,
    x_desc: &'a str,
    y_desc: &'a str,
}

/// A picture of `series` over ranges that hold them all (padded by `pad` of the span).
fn series_plot(
    path: &Path,
    labels: &Labels<'_>,
    series: &[Series],
    pad: (f64, f64),
    legend_at: SeriesLabelPosition,
    shading: Option<&Shading>,
) -> PlotResult {
    register_font();
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    panel(&root, labels, series, pad, legend_at, shading)?;
    root.present()?;
    Ok(())
}

/// Draws `series` into `area` (one chart with its caption, axes and legend).
fn panel<DB>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    labels: &Labels<'_>,
    series: &[Series],
    pad: (f64, f64),
    legend_at: SeriesLabelPosition,
    shading: Option<&Shading>,
) -> PlotResult
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
{
    let xs = series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let ys = series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let (x_lo, x_hi) = range(xs.filter(|v| v.is_finite()), pad.0);
    let (y_lo, y_hi) = range(ys.filter(|v| v.is_finite()), pad.1);
    let mut chart = ChartBuilder::on(area)
        .caption(&labels.caption, ("sans-serif", 26))
        .margin(20)
        .x_label_area_size(50)
        .y_label_area_size(90)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)?;
    chart
        .configure_mesh()
        .x_desc(labels.x_desc)
        .y_desc(labels.y_desc)
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 20))
        .draw()?;
    if let Some(sh) = shading {
        shade(&mut chart, sh, y_lo, y_hi)?;
    }
    for s in series {
        line(
            &mut chart,
            s.points.iter().copied(),
            s.color,
            s.width,
            &s.label,
        )?;
    }
    legend(&mut chart, legend_at, 18)?;
    Ok(())
}

/// An arm's `force.png`: the normal axis's sensed and desired force over time.
fn arm_force_plot(tr: &ArmTrack, scenario: &str, sh: &Shading, path: &Path) -> PlotResult {
    let axis = tr.normal_axis.as_deref().unwrap_or("-");
    let t = &tr.t_s;
    series_plot(
        path,
        &Labels {
            caption: format!("Contact force along {axis} ({scenario})"),
            x_desc: "time t [s]",
            y_desc: &format!("force f_{axis} [N] (tool on surface; push < 0 on a table)"),
        },
        &[
            Series {
                label: format!("desired f_d,{axis}"),
                color: RED,
                width: 2,
                points: t.iter().zip(&tr.f_n).map(|(t, f)| (*t, f.1)).collect(),
            },
            Series {
                label: format!("sensed f_{axis}"),
                color: BLUE,
                width: 2,
                points: t.iter().zip(&tr.f_n).map(|(t, f)| (*t, f.0)).collect(),
            },
        ],
        (0.0, 0.05),
        SeriesLabelPosition::LowerRight,
        Some(sh),
    )
}

/// An arm's `trajectory.png`: the tool's path along the slide direction against its height,
/// with the set-point's path and the table under the tool (heights in mm).
fn arm_path_plot(tr: &ArmTrack, scenario: &str, path: &Path) -> PlotResult {
    let mm = 1000.0;
    // The table as a line over the tool's positions, in order along the path.
    let mut table: Vec<(f64, f64)> = tr
        .along_m
        .iter()
        .zip(&tr.level_m)
        .filter_map(|(a, l)| l.map(|l| (a.0, l * mm)))
        .collect();
    table.sort_by(|a, b| a.0.total_cmp(&b.0));
    table.dedup_by(|a, b| a.0 == b.0);
    let mut series = Vec::new();
    if !table.is_empty() {
        series.push(Series {
            label: "table under the tool".into(),
            color: BLACK,
            width: 3,
            points: table,
        });
    }
    series.push(Series {
        label: "set-point".into(),
        color: RED,
        width: 1,
        points: tr
            .along_m
            .iter()
            .zip(&tr.height_m)
            .map(|(a, h)| (a.1, h.1 * mm))
            .collect(),
    });
    series.push(Series {
        label: "tool".into(),
        color: BLUE,
        width: 2,
        points: tr
            .along_m
            .iter()
            .zip(&tr.height_m)
            .map(|(a, h)| (a.0, h.0 * mm))
            .collect(),
    });
    let along = &tr.along_axis;
    series_plot(
        path,
        &Labels {
            caption: format!("Tool path over the table ({scenario})"),
            x_desc: &format!("tool position along {along} [m]"),
            y_desc: "tool height [mm]",
        },
        &series,
        (0.03, 0.08),
        SeriesLabelPosition::UpperLeft,
        None,
    )
}

/// `orientation.png`: the orientation error over the task's rotation axes, in mrad.
fn orientation_plot(t_s: &[f64], err_rad: &[f64], scenario: &str, path: &Path) -> PlotResult {
    series_plot(
        path,
        &Labels {
            caption: format!("Tool orientation error ({scenario})"),
            x_desc: "time t [s]",
            y_desc: "|log(R_d R^T)| [mrad]",
        },
        &[Series {
            label: "orientation error".into(),
            color: BLUE,
            width: 2,
            points: t_s
                .iter()
                .zip(err_rad)
                .map(|(t, e)| (*t, e * 1000.0))
                .collect(),
        }],
        (0.0, 0.05),
        SeriesLabelPosition::UpperRight,
        None,
    )
}

/// `null_space.png`: above, the posture's distance from the rest posture, |q - q_rest| (the
/// task's own motion included); below, its part in the task's null space, which the posture
/// task acts on.
fn null_space_plot(tr: &ArmTrack, scenario: &str, path: &Path) -> PlotResult {
    let (Some(drift), Some(own)) = (&tr.drift_rad, &tr.self_motion_rad) else {
        return Ok(());
    };
    register_font();
    let root = BitMapBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let halves = root.split_evenly((2, 1));
    let pts =
        |v: &[f64]| -> Vec<(f64, f64)> { tr.t_s.iter().copied().zip(v.iter().copied()).collect() };
    panel(
        &halves[0],
        &Labels {
            caption: format!("Posture away from q_rest ({scenario})"),
            x_desc: "time t [s]",
            y_desc: "|q - q_rest| [rad]",
        },
        &[Series {
            label: "|q - q_rest| (with the task's own motion)".into(),
            color: BLUE,
            width: 2,
            points: pts(drift),
        }],
        (0.0, 0.05),
        SeriesLabelPosition::UpperLeft,
        None,
    )?;
    panel(
        &halves[1],
        &Labels {
            caption: "Its part in the task's null space (what the posture task acts on)".into(),
            x_desc: "time t [s]",
            y_desc: "|N (q - q_rest)| [rad]",
        },
        &[Series {
            label: "null-space drift".into(),
            color: RED,
            width: 2,
            points: pts(own),
        }],
        (0.0, 0.05),
        SeriesLabelPosition::UpperLeft,
        None,
    )?;
    root.present()?;
    Ok(())
}

/// Draws a run's pictures into `dir` and returns the names of those written; one that
/// cannot be drawn is skipped with a warning (the run's data is in run.csv either way).
pub fn pictures(kind: &RunKind, rec: &RunRecord, sh: &Shading, dir: &Path) -> Vec<&'static str> {
    let mut written = Vec::new();
    let mut draw = |name: &'static str, r: PlotResult| match r {
        Ok(()) => written.push(name),
        Err(e) => tracing::warn!("{name} not written: {e}"),
    };
    match kind {
        RunKind::Paper { env, .. } => {
            draw("force.png", force_plot(rec, sh, &dir.join("force.png")));
            draw(
                "trajectory.png",
                trajectory_plot(rec, env, &dir.join("trajectory.png")),
            );
        }
        RunKind::Arm(ctx) => {
            let tr = arm_report::track(ctx, rec);
            let name = &rec.scenario;
            if tr.normal_axis.is_some() {
                draw(
                    "force.png",
                    arm_force_plot(&tr, name, sh, &dir.join("force.png")),
                );
            }
            draw(
                "trajectory.png",
                arm_path_plot(&tr, name, &dir.join("trajectory.png")),
            );
            if let Some(e) = &tr.rot_err_rad {
                draw(
                    "orientation.png",
                    orientation_plot(&tr.t_s, e, name, &dir.join("orientation.png")),
                );
            }
            if tr.drift_rad.is_some() && tr.self_motion_rad.is_some() {
                draw(
                    "null_space.png",
                    null_space_plot(&tr, name, &dir.join("null_space.png")),
                );
            }
        }
    }
    written
}
