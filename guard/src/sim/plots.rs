//! PNG plots of a `guard sim` run (plotters, bitmap backend):
//!
//! - `paths.png`: the track (centre line and bounds) with every mode's path;
//! - `lateral_error.png`: lateral error over the distance driven, per mode;
//! - with a `[world]` ([`write_world_plots`]): `paths.png` with the obstacles, the reference,
//!   the lead and the IRIS regions at chosen instants, and `clearance.png`;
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
use crate::plan_a::polygon::ConvexPolygon;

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

/// One polyline of a scene or series plot; an empty label has no legend entry.
pub struct Line {
    pub label: String,
    pub color: RGBColor,
    pub width: u32,
    pub points: Vec<(f64, f64)>,
}

impl Line {
    pub fn new(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            color,
            width: 2,
            points,
        }
    }
}

/// A polygon drawn without a legend entry (IRIS regions, car outlines), filled translucent or
/// as an outline.
pub struct Outline {
    pub polygon: ConvexPolygon,
    pub color: RGBColor,
    pub filled: bool,
}

/// What [`write_scene`] draws: obstacles (filled grey), outlines, lines, crosses; axes at
/// equal scales framing everything given.
pub struct Scene<'a> {
    pub title: &'a str,
    pub obstacles: &'a [ConvexPolygon],
    pub outlines: &'a [Outline],
    pub lines: &'a [Line],
    pub crosses: &'a [((f64, f64), RGBColor)],
    pub size_px: (u32, u32),
}

/// The world-frame scene plot of every path plot here (the paper's Figs. 5 and 7 style).
pub fn write_scene(path: &Path, scene: &Scene<'_>) -> Result<(), String> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let all = scene
        .obstacles
        .iter()
        .flat_map(|o| o.vertices().iter().map(|v| (v.x, v.y)))
        .chain(scene.lines.iter().flat_map(|l| l.points.iter().copied()));
    for (x, y) in all.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        return Err("nothing to plot".into());
    }
    // Equal scales on both axes: widen the narrower range.
    let pad = 0.03 * (x1 - x0).max(y1 - y0) + 1.0;
    let (w_px, h_px) = scene.size_px;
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
        .caption(scene.title, ("sans-serif", 24))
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
    let closed = |p: &ConvexPolygon| -> Vec<(f64, f64)> {
        let mut v: Vec<(f64, f64)> = p.vertices().iter().map(|q| (q.x, q.y)).collect();
        if let Some(f) = v.first().copied() {
            v.push(f);
        }
        v
    };
    for o in scene.obstacles {
        chart
            .draw_series(std::iter::once(Polygon::new(
                closed(o),
                RGBColor(120, 120, 120).filled(),
            )))
            .map_err(e)?;
    }
    for o in scene.outlines {
        if o.filled {
            chart
                .draw_series(std::iter::once(Polygon::new(
                    closed(&o.polygon),
                    o.color.mix(0.2).filled(),
                )))
                .map_err(e)?;
        }
        chart
            .draw_series(std::iter::once(PathElement::new(
                closed(&o.polygon),
                o.color.stroke_width(1),
            )))
            .map_err(e)?;
    }
    for l in scene.lines {
        let (c, wd) = (l.color, l.width);
        let s = chart
            .draw_series(LineSeries::new(l.points.clone(), c.stroke_width(wd)))
            .map_err(e)?;
        if !l.label.is_empty() {
            s.label(l.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
            });
        }
    }
    for &(p, c) in scene.crosses {
        chart
            .draw_series(std::iter::once(Cross::new(p, 8, c.stroke_width(3))))
            .map_err(e)?;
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

/// A PNG of labelled series (`lines[i].points` as `(x, value)`).
pub fn write_series(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    lines: &[Line],
) -> Result<(), String> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in lines
        .iter()
        .flat_map(|l| l.points.iter().copied())
        .filter(|(x, y)| x.is_finite() && y.is_finite())
    {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 >= x1 {
        return Err("nothing to plot".into());
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    let root = BitMapBackend::new(path, (1400, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 26))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()
        .map_err(e)?;
    for l in lines {
        let (c, wd) = (l.color, l.width);
        let s = chart
            .draw_series(LineSeries::new(l.points.clone(), c.stroke_width(wd)))
            .map_err(e)?;
        if !l.label.is_empty() {
            s.label(l.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
            });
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

fn paths(path: &Path, track: &Track, runs: &[ModeRun]) -> Result<(), String> {
    let (left, right) = bounds(track);
    let grey = RGBColor(150, 150, 150);
    let mut lines = vec![
        Line::new("track bounds", grey, left),
        Line::new("", grey, right),
    ];
    let mut crosses = Vec::new();
    for r in runs {
        let c = mode_color(r.summary.mode);
        let mut l = Line::new(
            label(r),
            c,
            r.trace.iter().map(|s| (s.x_m, s.y_m)).collect(),
        );
        l.width = 1;
        lines.push(l);
        // Mark where a failed run ended.
        if r.summary.first_failure.is_some() {
            if let Some(last) = r.trace.last() {
                crosses.push(((last.x_m, last.y_m), c));
            }
        }
    }
    write_scene(
        path,
        &Scene {
            title: "Paths on the track",
            obstacles: &[],
            outlines: &[],
            lines: &lines,
            crosses: &crosses,
            size_px: (1400, 1100),
        },
    )
}

/// The plots of a scenario with a `[world]` (Experiments A and B): `paths.png` (the world's
/// obstacles, Plan A's reference path, every mode's path of the reference point, the lead's
/// path, the IRIS regions of the constant and INFLUENCE modes kept at `[guard.sim] iris_at_s`
/// with their seeds, a cross where a run collided), `clearance.png` (signed distance of the outline to the nearest obstacle or
/// the lead over time), and `compute_time.png` as for any scenario. Returns their paths.
pub fn write_world_plots(
    dir: &Path,
    setup: &super::SimSetup,
    runs: &[ModeRun],
) -> Result<Vec<PathBuf>, SimError> {
    std::fs::create_dir_all(dir).map_err(|source| SimError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let world = setup
        .world
        .as_ref()
        .map(|w| w.build())
        .transpose()
        .map_err(|err| plot_err("paths.png")(err.to_string()))?;
    let obstacles: Vec<ConvexPolygon> = world
        .as_ref()
        .map(|w| w.obstacles().to_vec())
        .unwrap_or_default();
    let mut lines = Vec::new();
    if setup.settings.frenet.is_none() {
        if let Ok(r) = setup.plan_a_reference() {
            let pts = r.points().iter().map(|p| (p.x, p.y)).collect();
            lines.push(Line::new("reference path", RGBColor(0, 0, 0), pts));
        }
    }
    let mut outlines = Vec::new();
    let mut crosses = Vec::new();
    for r in runs {
        let c = mode_color(r.summary.mode);
        let collided = r.summary.world.as_ref().and_then(|w| w.first_collision_s);
        let name = match collided {
            Some(t) => format!("{} (collision at {t:.2} s)", r.summary.mode),
            None => r.summary.mode.to_string(),
        };
        lines.push(Line::new(
            name,
            c,
            r.trace.iter().map(|s| (s.x_m, s.y_m)).collect(),
        ));
        if collided.is_some() {
            if let Some(last) = r.trace.last() {
                crosses.push(((last.x_m, last.y_m), c));
            }
        }
        // The regions of the two modes the paper's Fig. 5 compares, as outlines (filled they
        // hide each other), with their seeds.
        if matches!(r.summary.mode, Mode::Constant | Mode::Influence) {
            for k in &r.regions {
                outlines.push(Outline {
                    polygon: k.region.clone(),
                    color: c,
                    filled: false,
                });
                crosses.push(((k.seed.x, k.seed.y), c));
            }
        }
    }
    // The lead of the longest run (the lead is scripted: the same in every mode).
    if let Some(r) = runs.iter().max_by_key(|r| r.clearance.len()) {
        let lead: Vec<(f64, f64)> = r
            .clearance
            .iter()
            .filter_map(|s| Some((s.lead_x_m?, s.lead_y_m?)))
            .collect();
        if !lead.is_empty() {
            lines.push(Line::new(
                "lead vehicle (rear axle)",
                RGBColor(90, 90, 90),
                lead,
            ));
        }
    }
    let mut out = Vec::new();
    let p = dir.join("paths.png");
    let title = format!(
        "{}: paths per mode{}",
        setup.scenario.name.as_deref().unwrap_or("scenario"),
        if setup.settings.iris_at_s.is_empty() {
            String::new()
        } else {
            format!(
                ", constant and INFLUENCE IRIS regions (tightened; x: seed) at t = {:?} s",
                setup.settings.iris_at_s
            )
        }
    );
    write_scene(
        &p,
        &Scene {
            title: &title,
            obstacles: &obstacles,
            outlines: &outlines,
            lines: &lines,
            crosses: &crosses,
            size_px: (1400, 900),
        },
    )
    .map_err(plot_err("paths.png"))?;
    out.push(p);
    let series: Vec<Line> = runs
        .iter()
        .map(|r| {
            Line::new(
                r.summary.mode.to_string(),
                mode_color(r.summary.mode),
                r.clearance
                    .iter()
                    .filter_map(|s| {
                        let d = match (s.obstacle_m, s.lead_m) {
                            (Some(a), Some(b)) => a.min(b),
                            (a, b) => a.or(b)?,
                        };
                        Some((s.t_s, d))
                    })
                    .collect(),
            )
        })
        .collect();
    if series.iter().any(|l| !l.points.is_empty()) {
        let p = dir.join("clearance.png");
        write_series(
            &p,
            "Signed distance of the outline to the nearest obstacle or the lead",
            "time (s)",
            "m (negative: overlap)",
            &series,
        )
        .map_err(plot_err("clearance.png"))?;
        out.push(p);
    }
    if runs.iter().any(|r| !r.cycles.is_empty()) {
        let p = dir.join("compute_time.png");
        compute_time(&p, runs).map_err(plot_err("compute_time.png"))?;
        out.push(p);
    }
    Ok(out)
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
