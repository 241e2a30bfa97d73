//! The plot of `guard identify`: measured against fitted steering over time (with the
//! command), and the steady-state yaw gain over speed (measured windows and the fitted curve).
//!
//! Text needs a font registered under "sans-serif" (the binary registers the bundled one).

use std::path::Path;

use plotters::prelude::*;

use super::{DriveLog, Identification};

fn e<E: std::fmt::Debug>(err: E) -> String {
    format!("{err:?}")
}

/// Writes a PNG to `path`.
pub fn write_plot(path: &Path, log: &DriveLog, id: &Identification) -> Result<(), String> {
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (top, bottom) = root.split_vertically(520);
    let t0 = log.time_s[0];
    let t: Vec<f64> = log.time_s.iter().map(|x| x - t0).collect();
    let span = |v: &[f64]| {
        v.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            })
    };
    let (mut lo, mut hi) = span(&log.steering_rad);
    let (clo, chi) = span(&log.cmd_steering_rad);
    lo = lo.min(clo);
    hi = hi.max(chi);
    let pad = 0.05 * (hi - lo).max(1e-3);
    let mut chart = ChartBuilder::on(&top)
        .caption(
            "steering: command, measured, fitted model",
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t[t.len() - 1], (lo - pad)..(hi + pad))
        .map_err(e)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("steering (rad)")
        .draw()
        .map_err(e)?;
    let grey = RGBColor(150, 150, 150);
    chart
        .draw_series(LineSeries::new(
            t.iter().copied().zip(log.cmd_steering_rad.iter().copied()),
            grey,
        ))
        .map_err(e)?
        .label("command")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], grey));
    chart
        .draw_series(LineSeries::new(
            t.iter().copied().zip(log.steering_rad.iter().copied()),
            BLUE,
        ))
        .map_err(e)?
        .label("measured")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    if let Ok(f) = &id.steering {
        chart
            .draw_series(LineSeries::new(
                t.iter().copied().zip(f.fitted_rad.iter().copied()),
                RED,
            ))
            .map_err(e)?
            .label(format!(
                "fitted: t_a {:.4} s, K {:.2} 1/s ({:.1} % fit)",
                f.params.t_a_s, f.params.k_delta_per_s, f.fit_percent
            ))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;

    let caption = "steady-state yaw gain r / tan(delta) over speed";
    match &id.yaw {
        Ok(y) if !y.points.is_empty() => {
            let gains: Vec<(f64, f64)> = y
                .points
                .iter()
                .filter(|p| p.steering_rad.abs() > 0.005)
                .map(|p| (p.speed_mps, p.yaw_rate_radps / p.steering_rad.tan()))
                .collect();
            let (vlo, vhi) = span(&gains.iter().map(|g| g.0).collect::<Vec<_>>());
            let (glo, ghi) = span(&gains.iter().map(|g| g.1).collect::<Vec<_>>());
            let (vlo, vhi) = (0.0f64.max(vlo - 2.0), vhi + 2.0);
            let mut c = ChartBuilder::on(&bottom)
                .caption(caption, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(64)
                .build_cartesian_2d(vlo..vhi, (glo.min(0.0))..(ghi * 1.2 + 1e-3))
                .map_err(e)?;
            c.configure_mesh()
                .x_desc("speed (m/s)")
                .y_desc("yaw gain (1/s)")
                .draw()
                .map_err(e)?;
            c.draw_series(gains.iter().map(|&p| Circle::new(p, 3, BLUE.filled())))
                .map_err(e)?
                .label("steady windows")
                .legend(|(x, yy)| Circle::new((x + 10, yy), 3, BLUE.filled()));
            let k_us = y.understeer_rad_per_mps2.fitted().map_or(0.0, |u| u.value);
            let l = if y.understeer_rad_per_mps2.fitted().is_some() {
                y.l_eff_m.value
            } else {
                y.l_at_reference_m.value
            };
            let curve: Vec<(f64, f64)> = (0..=100)
                .map(|i| {
                    let v = vlo + (vhi - vlo) * i as f64 / 100.0;
                    (v, v / (l + k_us * v * v))
                })
                .collect();
            c.draw_series(LineSeries::new(curve, RED))
                .map_err(e)?
                .label(format!(
                    "v / (L_eff + K_us v^2): L_eff {l:.3} m, K_us {k_us:.2e}"
                ))
                .legend(|(x, yy)| PathElement::new(vec![(x, yy), (x + 20, yy)], RED));
            c.configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(e)?;
        }
        other => {
            let why = match other {
                Err(w) => w.clone(),
                _ => "no steady windows".into(),
            };
            bottom
                .draw(&Text::new(
                    format!("{caption}: {why}"),
                    (20, 40),
                    ("sans-serif", 16).into_font(),
                ))
                .map_err(e)?;
        }
    }
    root.present().map_err(e)?;
    Ok(())
}
