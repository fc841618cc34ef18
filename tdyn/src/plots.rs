//! The paper's figures as PNG: Fig. 5 (contact force over time, with the desired force) and
//! Fig. 4 (tip path over the surface profile).

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use tdyn_controller::RunRecord;
use tdyn_plant_sim::physics::EnvironmentConfig;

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

/// `force.png`: f_z and f_d_z over time.
pub fn force_plot(rec: &RunRecord, path: &Path) -> PlotResult {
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
