//! PNG plots of a `guard sim` run (plotters, bitmap backend):
//!
//! - `paths.png`: the track (centre line and bounds) with every mode's path;
//! - `lateral_error.png`: lateral error over the distance driven, per mode;
//! - `compute_time.png`: per guard cycle, the computation time `t_c` that was drawn (the
//!   "measured" one, shared by every mode) and each guarded mode's bound `t̂_c`.
//!
//! Text needs a font registered under "sans-serif" (plotters' `ab_glyph` backend has no system
//! fonts); the binary registers the bundled DejaVu Sans before calling these.

use std::path::{Path, PathBuf};

use plant::track::Track;
use plotters::prelude::*;

use super::config::{Mode, SimError};
use super::run::ModeRun;

fn plot_err(what: &str) -> impl Fn(String) -> SimError + '_ {
    move |reason| SimError::Plot {
        what: what.to_string(),
        reason,
    }
}

/// A fixed colour per mode, so every plot agrees.
pub fn mode_color(m: Mode) -> RGBColor {
    match m {
        Mode::Ideal => RGBColor(0, 0, 0),
        Mode::Unguarded => RGBColor(214, 39, 40),
        Mode::Constant => RGBColor(255, 127, 14),
        Mode::Influence => RGBColor(31, 119, 180),
        Mode::Calibrated => RGBColor(44, 160, 44),
        Mode::NoShift => RGBColor(148, 103, 189),
        Mode::Horizon => RGBColor(140, 86, 75),
        Mode::NoQp => RGBColor(227, 119, 194),
    }
}

/// Writes the three plots into `dir`; returns their paths.
pub fn write_plots(dir: &Path, track: &Track, runs: &[ModeRun]) -> Result<Vec<PathBuf>, SimError> {
    std::fs::create_dir_all(dir).map_err(|source| SimError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out = Vec::new();
    let p = dir.join("paths.png");
    paths(&p, track, runs).map_err(plot_err("paths.png"))?;
    out.push(p);
    let p = dir.join("lateral_error.png");
    lateral_error(&p, runs).map_err(plot_err("lateral_error.png"))?;
    out.push(p);
    if runs.iter().any(|r| !r.cycles.is_empty()) {
        let p = dir.join("compute_time.png");
        compute_time(&p, runs).map_err(plot_err("compute_time.png"))?;
        out.push(p);
    }
    Ok(out)
}

fn e<E: std::fmt::Debug>(err: E) -> String {
    format!("{err:?}")
}

/// The left and right bounds of the track as closed polylines.
/// A polyline in world coordinates, m.
type Polyline = Vec<(f64, f64)>;

fn bounds(track: &Track) -> (Polyline, Polyline) {
    let pts = track.points();
    let n = pts.len();
    let mut left = Vec::with_capacity(n + 1);
    let mut right = Vec::with_capacity(n + 1);
    for i in 0..n {
        let a = &pts[(i + n - 1) % n];
        let b = &pts[(i + 1) % n];
        let h = (b.y_m - a.y_m).atan2(b.x_m - a.x_m);
        let (s, c) = h.sin_cos();
        let p = &pts[i];
        left.push((p.x_m - p.w_left_m * s, p.y_m + p.w_left_m * c));
        right.push((p.x_m + p.w_right_m * s, p.y_m - p.w_right_m * c));
    }
    if let (Some(&l), Some(&r)) = (left.first(), right.first()) {
        left.push(l);
        right.push(r);
    }
    (left, right)
}

fn paths(path: &Path, track: &Track, runs: &[ModeRun]) -> Result<(), String> {
    let (left, right) = bounds(track);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in left.iter().chain(&right) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    // Equal scales on both axes: widen the narrower range.
    let pad = 0.03 * (x1 - x0).max(y1 - y0);
    let (w_px, h_px) = (1400u32, 1100u32);
    let (mut w, mut h) = (x1 - x0 + 2.0 * pad, y1 - y0 + 2.0 * pad);
    let aspect = (w_px - 90) as f64 / (h_px - 110) as f64;
    if w / h < aspect {
        w = h * aspect;
    } else {
        h = w / aspect;
    }
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let root = BitMapBackend::new(path, (w_px, h_px)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Paths on the track", ("sans-serif", 26))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(cx - 0.5 * w..cx + 0.5 * w, cy - 0.5 * h..cy + 0.5 * h)
        .map_err(e)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()
        .map_err(e)?;
    let grey = RGBColor(150, 150, 150);
    chart
        .draw_series(LineSeries::new(left, grey.stroke_width(2)))
        .map_err(e)?
        .label("track bounds")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], grey.stroke_width(2)));
    chart
        .draw_series(LineSeries::new(right, grey.stroke_width(2)))
        .map_err(e)?;
    for r in runs {
        let c = mode_color(r.summary.mode);
        let pts: Vec<(f64, f64)> = r.trace.iter().map(|s| (s.x_m, s.y_m)).collect();
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(1)))
            .map_err(e)?
            .label(label(r))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
        // Mark where a failed run ended.
        if r.summary.first_failure.is_some() {
            if let Some(last) = r.trace.last() {
                chart
                    .draw_series(std::iter::once(Cross::new(
                        (last.x_m, last.y_m),
                        8,
                        c.stroke_width(3),
                    )))
                    .map_err(e)?;
            }
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 18))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

fn label(r: &ModeRun) -> String {
    let s = &r.summary;
    match &s.first_failure {
        Some(f) => format!("{} ({} in lap {})", s.mode, f.kind.replace('_', " "), f.lap),
        None => format!("{} ({} laps)", s.mode, s.laps),
    }
}

fn lateral_error(path: &Path, runs: &[ModeRun]) -> Result<(), String> {
    let d_max = runs
        .iter()
        .filter_map(|r| r.trace.last().map(|s| s.distance_m))
        .fold(1.0, f64::max);
    let e_max = runs
        .iter()
        .flat_map(|r| r.trace.iter().map(|s| s.lateral_error_m.abs()))
        .filter(|v| v.is_finite())
        .fold(0.1, f64::max)
        * 1.05;
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Lateral error over distance", ("sans-serif", 26))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..d_max, -e_max..e_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("distance along the track (m)")
        .y_desc("lateral error (m, + left)")
        .draw()
        .map_err(e)?;
    for r in runs {
        let c = mode_color(r.summary.mode);
        let pts: Vec<(f64, f64)> = r
            .trace
            .iter()
            .filter(|s| s.lateral_error_m.is_finite())
            .map(|s| (s.distance_m, s.lateral_error_m.clamp(-e_max, e_max)))
            .collect();
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(1)))
            .map_err(e)?
            .label(label(r))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 18))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}

fn compute_time(path: &Path, runs: &[ModeRun]) -> Result<(), String> {
    let guarded: Vec<&ModeRun> = runs.iter().filter(|r| !r.cycles.is_empty()).collect();
    let t_max = guarded
        .iter()
        .filter_map(|r| r.cycles.last().map(|c| c.time_s))
        .fold(1.0, f64::max);
    // Scale to the measured times: a far larger constant bound (the paper's 0.2 s) is drawn
    // at the top edge and labelled with its value instead of squashing everything else.
    let measured_max = guarded
        .iter()
        .flat_map(|r| r.cycles.iter().map(|c| c.tc_measured_s))
        .filter(|v| v.is_finite())
        .fold(0.01, f64::max);
    let y_max = measured_max * 1e3 * 1.6;
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Computation time per guard cycle: measured and estimated bound",
            ("sans-serif", 26),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("ms")
        .draw()
        .map_err(e)?;
    // The measured times are the same draws in every mode (common random numbers); plot the
    // longest-running mode's.
    if let Some(r) = guarded.iter().max_by_key(|r| r.cycles.len()) {
        let pts: Vec<(f64, f64)> = r
            .cycles
            .iter()
            .map(|c| (c.time_s, c.tc_measured_s * 1e3))
            .collect();
        let grey = RGBColor(120, 120, 120);
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 2, grey.filled())))
            .map_err(e)?
            .label("measured t_c")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
    }
    for r in &guarded {
        let c = mode_color(r.summary.mode);
        let pts: Vec<(f64, f64)> = r
            .cycles
            .iter()
            .filter(|c| c.tc_estimate_s.is_finite())
            .map(|c| (c.time_s, (c.tc_estimate_s * 1e3).min(y_max)))
            .collect();
        if pts.is_empty() {
            continue;
        }
        let peak_ms = r
            .cycles
            .iter()
            .map(|c| c.tc_estimate_s * 1e3)
            .filter(|v| v.is_finite())
            .fold(0.0, f64::max);
        let name = if peak_ms > y_max {
            format!(
                "{} bound (up to {:.0} ms, clipped)",
                r.summary.mode, peak_ms
            )
        } else {
            format!("{} bound", r.summary.mode)
        };
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(e)?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 18))
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(())
}
