//! Experiments A and B in closed loop with Plan A's MPC: tables, plots and grids.
//!
//! ```text
//! cargo run --release -p guard --example exp_ab -- a [scale] [offset] [plot_dir]
//! cargo run --release -p guard --example exp_ab -- b [scale] [offset] [brake_at_s] [brake_gain] [plot_dir|-] [frenet_from_s]
//! cargo run --release -p guard --example exp_ab -- grid-a
//! cargo run --release -p guard --example exp_ab -- grid-b [frenet_from_s]
//! ```

use std::path::PathBuf;

use guard::experiments::closed_loop::LoopResult;
use guard::experiments::{exp_a, exp_b};
use guard::world::plot::{write_scene, write_series, Line};
use plotters::style::RGBColor;

const COLORS: [RGBColor; 5] = [
    RGBColor(220, 40, 40),
    RGBColor(240, 150, 20),
    RGBColor(150, 60, 200),
    RGBColor(30, 110, 220),
    RGBColor(20, 160, 80),
];

fn arg<T: std::str::FromStr>(args: &[String], i: usize, default: T) -> T {
    args.get(i).and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn register_font() -> anyhow::Result<()> {
    static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
    plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT)
        .map_err(|_| anyhow::anyhow!("the bundled font could not be loaded"))
}

fn path_lines(runs: &[&LoopResult]) -> Vec<Line> {
    runs.iter()
        .enumerate()
        .map(|(i, r)| Line {
            label: r.label.clone(),
            color: COLORS[i % COLORS.len()],
            points: r.trace.iter().map(|p| (p.pose.x_m, p.pose.y_m)).collect(),
        })
        .collect()
}

fn delay_plot(dir: &std::path::Path, name: &str, r: &LoopResult) -> anyhow::Result<()> {
    write_series(
        &dir.join(name),
        &format!("Computation time and its bound ({})", r.label),
        "t (s)",
        "s",
        &[
            Line {
                label: "measured t_c".into(),
                color: RGBColor(30, 30, 30),
                points: r.cycles.iter().map(|c| (c.t_s, c.compute_s)).collect(),
            },
            Line {
                label: format!("bound ({})", r.label),
                color: RGBColor(30, 110, 220),
                points: r.cycles.iter().map(|c| (c.t_s, c.compensation_s)).collect(),
            },
        ],
    )
    .map_err(anyhow::Error::msg)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map(String::as_str).unwrap_or("a");
    let times = exp_a::gazebo_compute_times_s().map_err(anyhow::Error::msg)?;
    let t0 = std::time::Instant::now();
    match which {
        "a" => {
            let scale = arg(&args, 2, 1.0);
            let offset = arg(&args, 3, 0usize);
            let exp = exp_a::ExpA::authors().map_err(anyhow::Error::msg)?;
            let runs = exp_a::run_modes(&exp, &times, scale, offset).map_err(anyhow::Error::msg)?;
            println!(
                "Experiment A, Gazebo times x{scale}, offset {offset} ({:.1} s wall)",
                t0.elapsed().as_secs_f64()
            );
            print!(
                "{}",
                exp_a::table(&runs.iter().map(|(_, m)| m.clone()).collect::<Vec<_>>())
            );
            if let Some(dir) = args.get(4).filter(|d| *d != "-") {
                register_font()?;
                let dir = PathBuf::from(dir);
                std::fs::create_dir_all(&dir)?;
                let mut lines = vec![Line {
                    label: "reference (authors' path)".into(),
                    color: RGBColor(0, 0, 0),
                    points: exp.reference_poses.iter().map(|p| (p.x_m, p.y_m)).collect(),
                }];
                lines.extend(path_lines(&runs.iter().map(|(r, _)| r).collect::<Vec<_>>()));
                write_scene(
                    &dir.join("exp_a_modes.png"),
                    &format!("Experiment A: paths per mode (Gazebo t_c x{scale})"),
                    exp.world.obstacles(),
                    &[],
                    &lines,
                )
                .map_err(anyhow::Error::msg)?;
                if let Some((r, _)) = runs.iter().find(|(r, _)| r.label == "influence") {
                    delay_plot(&dir, "exp_a_delay.png", r)?;
                }
                println!("plots in {}", dir.display());
            }
        }
        "b" => {
            let scale = arg(&args, 2, 1.0);
            let offset = arg(&args, 3, 0usize);
            let case = exp_b::ExpBCase {
                brake_at_s: arg(&args, 4, 4.0),
                brake_mps2_per_pedal: arg(&args, 5, 4.25),
                frenet_from_s: args.get(7).and_then(|s| s.parse().ok()),
            };
            let modes = exp_a::modes(0.8);
            let runs = exp_b::run_modes(&case, &times, scale, offset, &modes)
                .map_err(anyhow::Error::msg)?;
            println!(
                "Experiment B, {case:?}, Gazebo times x{scale}, offset {offset} ({:.1} s wall)",
                t0.elapsed().as_secs_f64()
            );
            print!(
                "{}",
                exp_b::table(&runs.iter().map(|(_, m)| m.clone()).collect::<Vec<_>>())
            );
            if let Some(dir) = args.get(6).filter(|d| *d != "-") {
                register_font()?;
                let dir = PathBuf::from(dir);
                std::fs::create_dir_all(&dir)?;
                let mut lines = path_lines(&runs.iter().map(|(r, _)| r).collect::<Vec<_>>());
                let lead: Vec<(f64, f64)> = runs[0]
                    .0
                    .log
                    .samples
                    .iter()
                    .filter_map(|s| Some((s.lead_x_m?, s.lead_y_m?)))
                    .collect();
                lines.push(Line {
                    label: "lead (rear axle)".into(),
                    color: RGBColor(0, 0, 0),
                    points: lead,
                });
                write_scene(
                    &dir.join("exp_b_modes.png"),
                    "Experiment B: ego paths per mode and the lead",
                    &[],
                    &[],
                    &lines,
                )
                .map_err(anyhow::Error::msg)?;
                let gaps: Vec<Line> = runs
                    .iter()
                    .enumerate()
                    .map(|(i, (r, _))| Line {
                        label: r.label.clone(),
                        color: COLORS[i % COLORS.len()],
                        points: r
                            .log
                            .samples
                            .iter()
                            .filter_map(|s| Some((s.t_s, s.lead_m?)))
                            .collect(),
                    })
                    .collect();
                write_series(
                    &dir.join("exp_b_gap.png"),
                    "Experiment B: outline distance to the lead",
                    "t (s)",
                    "m",
                    &gaps,
                )
                .map_err(anyhow::Error::msg)?;
                println!("plots in {}", dir.display());
            }
        }
        "grid-a" => {
            let exp = exp_a::ExpA::authors().map_err(anyhow::Error::msg)?;
            let scales = [1.0, 2.0, 3.0, 4.0, 6.0];
            let offsets = [0usize, 40, 80, 120];
            let mut coll = std::collections::BTreeMap::<String, (usize, usize)>::new();
            let mut order = Vec::new();
            for &s in &scales {
                for &o in &offsets {
                    let runs = exp_a::run_modes(&exp, &times, s, o).map_err(anyhow::Error::msg)?;
                    let row: Vec<String> = runs
                        .iter()
                        .map(|(_, m)| {
                            format!(
                                "{}{:.2}",
                                if m.collided { "X " } else { "" },
                                m.min_clearance_m
                            )
                        })
                        .collect();
                    println!("scale {s} offset {o}: {}", row.join(" | "));
                    for (_, m) in &runs {
                        if !order.contains(&m.label) {
                            order.push(m.label.clone());
                        }
                        let e = coll.entry(m.label.clone()).or_default();
                        e.1 += 1;
                        if m.collided {
                            e.0 += 1;
                        }
                    }
                }
            }
            for l in &order {
                let (c, n) = coll[l];
                println!("{l}: {c}/{n} collide");
            }
        }
        "grid-b" => {
            let scales = [1.0, 2.0, 4.0];
            let offsets = [0usize, 60];
            let brakes = [4.0, 4.5, 5.0];
            let gains = [2.0, 4.25, 8.0];
            // `grid-b [frenet_from_s]`: the planner's start (default: the brake time).
            let frenet_from: Option<f64> = args.get(2).and_then(|s| s.parse().ok());
            let modes = exp_a::modes(0.8);
            let mut coll = vec![(0usize, 0usize); modes.len()];
            for &s in &scales {
                for &o in &offsets {
                    for &b in &brakes {
                        for &g in &gains {
                            let case = exp_b::ExpBCase {
                                brake_at_s: b,
                                brake_mps2_per_pedal: g,
                                frenet_from_s: frenet_from,
                            };
                            let runs = exp_b::run_modes(&case, &times, s, o, &modes)
                                .map_err(anyhow::Error::msg)?;
                            let row: Vec<String> = runs
                                .iter()
                                .map(|(_, m)| {
                                    format!(
                                        "{}{:.2}",
                                        if m.collided { "X " } else { "" },
                                        m.closest_m
                                    )
                                })
                                .collect();
                            println!(
                                "scale {s} offset {o} brake {b} gain {g}: {}",
                                row.join(" | ")
                            );
                            for (i, (_, m)) in runs.iter().enumerate() {
                                coll[i].1 += 1;
                                if m.collided {
                                    coll[i].0 += 1;
                                }
                            }
                        }
                    }
                }
            }
            for (m, (c, n)) in modes.iter().zip(coll) {
                println!("{}: {c}/{n} collide", m.label());
            }
        }
        other => anyhow::bail!("unknown experiment {other:?}: a, b, grid-a or grid-b"),
    }
    Ok(())
}
