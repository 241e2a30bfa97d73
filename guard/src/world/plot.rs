//! Plots of a world scene: obstacles (filled), labelled paths, optional outlines, equal axis
//! scales (the paper's Figs. 5 and 7 style: paths with the obstacle).

use std::path::Path;

use plotters::prelude::*;

use crate::plan_a::polygon::ConvexPolygon;

/// One labelled polyline.
pub struct Line {
    pub label: String,
    pub color: RGBColor,
    pub points: Vec<(f64, f64)>,
}

/// An outline drawn without a legend entry (e.g. IRIS regions, car outlines).
pub struct Outline {
    pub polygon: ConvexPolygon,
    pub color: RGBColor,
    pub filled: bool,
}

fn e<E: std::fmt::Debug>(err: E) -> String {
    format!("{err:?}")
}

/// Write a PNG of `obstacles`, `outlines` and `lines` to `path`.
pub fn write_scene(
    path: &Path,
    title: &str,
    obstacles: &[ConvexPolygon],
    outlines: &[Outline],
    lines: &[Line],
) -> Result<(), String> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let all = obstacles
        .iter()
        .flat_map(|o| o.vertices().iter().map(|v| (v.x, v.y)))
        .chain(lines.iter().flat_map(|l| l.points.iter().copied()));
    for (x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        return Err("nothing to plot".into());
    }
    let pad = 0.05 * (x1 - x0).max(y1 - y0) + 1.0;
    let (w_px, h_px) = (1400u32, 900u32);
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
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(cx - 0.5 * w..cx + 0.5 * w, cy - 0.5 * h..cy + 0.5 * h)
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .light_line_style(WHITE)
        .draw()
        .map_err(e)?;
    let poly_pts = |p: &ConvexPolygon| -> Vec<(f64, f64)> {
        let mut v: Vec<(f64, f64)> = p.vertices().iter().map(|q| (q.x, q.y)).collect();
        if let Some(f) = v.first().copied() {
            v.push(f);
        }
        v
    };
    for o in obstacles {
        chart
            .draw_series(std::iter::once(Polygon::new(
                poly_pts(o),
                RGBColor(120, 120, 120).filled(),
            )))
            .map_err(e)?;
    }
    for o in outlines {
        let style = if o.filled {
            o.color.mix(0.25).filled()
        } else {
            o.color.stroke_width(1)
        };
        if o.filled {
            chart
                .draw_series(std::iter::once(Polygon::new(poly_pts(&o.polygon), style)))
                .map_err(e)?;
        } else {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    poly_pts(&o.polygon),
                    style,
                )))
                .map_err(e)?;
        }
    }
    for l in lines {
        let c = l.color;
        chart
            .draw_series(LineSeries::new(l.points.clone(), c.stroke_width(2)))
            .map_err(e)?
            .label(l.label.clone())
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

/// Write a PNG of labelled time series (`lines[i].points` as `(t, value)`).
pub fn write_series(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    lines: &[Line],
) -> Result<(), String> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in lines.iter().flat_map(|l| l.points.iter().copied()) {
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
    let root = BitMapBackend::new(path, (1400, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .light_line_style(WHITE)
        .draw()
        .map_err(e)?;
    for l in lines {
        let c = l.color;
        chart
            .draw_series(LineSeries::new(l.points.clone(), c.stroke_width(2)))
            .map_err(e)?
            .label(l.label.clone())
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
