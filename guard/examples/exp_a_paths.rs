//! Experiment A's reference: the project's hybrid A* path against the authors' (decoded from
//! their `dummypath.pkl`), with the box; prints the comparison and writes a PNG.
//!
//! `cargo run --release -p guard --example exp_a_paths -- [out.png]`

use std::path::{Path, PathBuf};

use guard::planning::compare_paths;
use guard::planning::hybrid_astar::{plan, HybridAStarConfig};
use guard::sim::plots::{write_scene, Line, Outline, Scene};
use guard::world::exp_a_box;
use guard::world::geometry::{signed_distance_m, Footprint, Pose2};
use guard::world::path::{read_path_csv, Polyline};
use plotters::style::RGBColor;

fn main() -> anyhow::Result<()> {
    // plotters' ab_glyph backend has no system fonts: the bundled one, as the binary does.
    static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
    plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT)
        .map_err(|_| anyhow::anyhow!("the bundled font could not be loaded"))?;
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("exp_a_paths.png"));
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/exp_a/reference_path.csv");
    let authors = read_path_csv(&data)?;
    let obstacles = vec![exp_a_box().polygon().map_err(|e| anyhow::anyhow!("{e}"))?];
    let fp = Footprint::authors_prius();
    let cfg = HybridAStarConfig {
        bounds_m: [-5.0, -30.0, 60.0, 10.0],
        ..HybridAStarConfig::default()
    };
    // The authors' start (launch file) and the end pose of their path.
    let start = Pose2::new(3.0, -12.0, 0.0);
    let goal = *authors.last().expect("91 points");
    let t0 = std::time::Instant::now();
    let planned = plan(&cfg, &obstacles, &fp, &start, &goal)?;
    let dt = t0.elapsed();
    let resampled = Polyline::new(
        &planned
            .poses
            .iter()
            .map(|p| [p.x_m, p.y_m])
            .collect::<Vec<_>>(),
    )?
    .resampled(0.5);
    let theirs = Polyline::new(&authors.iter().map(|p| [p.x_m, p.y_m]).collect::<Vec<_>>())?;
    let cmp = compare_paths(&resampled, &theirs).expect("two paths");
    let clear = |ps: &[Pose2]| {
        let point = ps
            .iter()
            .map(|p| obstacles[0].nearest_point(&p.position()).1)
            .fold(f64::INFINITY, f64::min);
        let outline = ps
            .iter()
            .map(|p| signed_distance_m(&fp.at(p), &obstacles[0]))
            .fold(f64::INFINITY, f64::min);
        (point, outline)
    };
    let (ours_pt, ours_fp) = clear(&resampled);
    let (their_pt, their_fp) = clear(&authors);
    println!(
        "hybrid A*: {} expansions, {:.1} ms, analytic tail {:.1} m",
        planned.expansions,
        dt.as_secs_f64() * 1e3,
        planned.analytic_length_m
    );
    println!("| path | length m | min point clearance m | min outline clearance m |");
    println!("| --- | ---: | ---: | ---: |");
    println!(
        "| hybrid A* (here) | {:.1} | {:.2} | {:.2} |",
        cmp.length_a_m, ours_pt, ours_fp
    );
    println!(
        "| authors | {:.1} | {:.2} | {:.2} |",
        cmp.length_b_m, their_pt, their_fp
    );
    println!(
        "distance from ours to theirs: max {:.2} m, mean {:.2} m",
        cmp.max_m, cmp.mean_m
    );
    let outlines: Vec<Outline> = resampled
        .iter()
        .step_by(12)
        .map(|p| Outline {
            polygon: fp.at(p),
            color: RGBColor(30, 90, 200),
            filled: false,
        })
        .collect();
    let lines = [
        Line::new(
            "authors' hybrid A* path (dummypath.pkl)",
            RGBColor(220, 60, 30),
            authors.iter().map(|p| (p.x_m, p.y_m)).collect(),
        ),
        Line::new(
            format!("hybrid A* here (clearance {} m)", cfg.clearance_m),
            RGBColor(30, 90, 200),
            resampled.iter().map(|p| (p.x_m, p.y_m)).collect(),
        ),
    ];
    write_scene(
        &out,
        &Scene {
            title: "Experiment A: reference paths around the box",
            obstacles: &obstacles,
            outlines: &outlines,
            lines: &lines,
            crosses: &[],
            size_px: (1400, 900),
        },
    )
    .map_err(|e| anyhow::anyhow!("plot: {e}"))?;
    println!("wrote {}", out.display());
    Ok(())
}
