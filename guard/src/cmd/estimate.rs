//! `guard estimate`: score every estimator on one computation-time trace, on the evaluation
//! family, or in the closed loop.
//!
//! Each estimator states its bound before each sample and then observes it; coverage, mean and
//! p95 margin (bound - measured) and misses are reported per estimator (see
//! `guard::estimators::evaluate`). `--json` prints one JSON object, estimators keyed by name;
//! otherwise a table is printed and a PNG plot of measured values and bounds is written.
//!
//! `--family` runs the comparison of `guard::estimators::family` (every estimator at 1 % and
//! 5 % on the seeded trace family and the authors' logs: the tables of docs/influence.md);
//! `--sim SCENARIO` runs each estimator as the guard's bound in `guard sim`'s closed loop.

mod closed_loop;
mod family;

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context};
use guard::estimators::evaluate::{self, Run, DEFAULT_LINEUP};
use plant::compute_delay::{builtin, parse_trace, Synthetic};
use plotters::prelude::*;
use serde_json::json;

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["trace", "builtin", "synthetic", "family", "sim"])))]
pub struct Args {
    /// Trace file in seconds: one value per line, one comma-separated line, or columns.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Column holding the computation time (0-based), for files with several columns.
    #[arg(long)]
    pub column: Option<usize>,
    /// A trace bundled in the binary (gazebo_mpc_times, gazebo_mpc_measured, carla_mpc_measured).
    #[arg(long)]
    pub builtin: Option<String>,
    /// A seeded synthetic trace: stationary, step, drift, lognormal, bursts, bimodal, pareto or
    /// throttled.
    #[arg(long)]
    pub synthetic: Option<String>,
    /// The family comparison: every estimator at 1 % and 5 % on `--count` generated traces of
    /// `--family-seed` and the bundled real traces (Markdown tables; `--json`; `--plot`).
    #[arg(long)]
    pub family: bool,
    /// Traces generated for `--family`.
    #[arg(long, default_value_t = plant::compute_delay::DEFAULT_FAMILY_SIZE)]
    pub count: usize,
    /// Seed of the `--family` traces.
    #[arg(long, default_value_t = plant::compute_delay::DEFAULT_FAMILY_SEED)]
    pub family_seed: u64,
    /// The closed-loop comparison: each estimator (`-e`, default a lineup) as the guard's
    /// bound in `guard sim` on this scenario (Markdown table or `--json`).
    #[arg(long, value_name = "SCENARIO")]
    pub sim: Option<PathBuf>,
    /// Length of the synthetic trace.
    #[arg(long, default_value_t = 2000)]
    pub len: usize,
    /// Seed of the synthetic trace (with `--sim`: overrides the scenario's seed if given).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Estimator spec (repeatable), e.g. `-e influence -e calibrated:0.01 -e window_max:30`.
    /// Default: the full lineup. `constant_max` is the trace maximum (hindsight). With
    /// `--family`: the candidates compared against the baselines (default `conformal:{alpha}`;
    /// `{alpha}` is replaced by each target).
    #[arg(short = 'e', long = "estimator")]
    pub estimators: Vec<String>,
    /// Print one JSON object instead of the table (no plot).
    #[arg(long, conflicts_with = "markdown")]
    pub json: bool,
    /// Print the table as Markdown (for docs/influence.md).
    #[arg(long)]
    pub markdown: bool,
    /// Where to write the PNG plot (default: out/estimate-<trace>.png).
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Estimators drawn in the plot (repeatable; default: a readable subset of the lineup).
    #[arg(long = "plot-estimator")]
    pub plot_estimators: Vec<String>,
    /// Do not write the plot.
    #[arg(long)]
    pub no_plot: bool,
}

/// Estimators drawn by default, when they are in the lineup.
const DEFAULT_PLOT: [&str; 6] = [
    "influence",
    "calibrated:0.01",
    "conformal:0.01",
    "rfc6298",
    "window_max:30",
    "p2:0.99",
];

struct Trace {
    label: String,
    source: String,
    values: Vec<f64>,
}

fn load(args: &Args) -> anyhow::Result<Trace> {
    if let Some(path) = &args.trace {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read trace {}", path.display()))?;
        let values =
            parse_trace(&text, args.column).with_context(|| format!("trace {}", path.display()))?;
        if let Some(w) = plant::compute_delay::unit_warning(&values) {
            eprintln!("warning: trace {}: {w}", path.display());
        }
        let label = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "trace".into());
        let source = match args.column {
            Some(c) => format!("{} (column {c})", path.display()),
            None => path.display().to_string(),
        };
        return Ok(Trace {
            label,
            source,
            values,
        });
    }
    if args.column.is_some() {
        anyhow::bail!("--column applies to --trace files only");
    }
    if let Some(name) = &args.builtin {
        let values = builtin::values(name).ok_or_else(|| {
            anyhow!(
                "unknown builtin trace {name:?}; known: {}",
                builtin::names().join(", ")
            )
        })?;
        return Ok(Trace {
            label: name.clone(),
            source: format!("builtin:{name}"),
            values,
        });
    }
    let shape = args.synthetic.as_deref().unwrap_or_default();
    let spec = Synthetic::default_for(shape, args.len)?;
    let seed = args.seed.unwrap_or(1);
    let values = spec.generate(args.len, seed)?;
    Ok(Trace {
        label: format!("{shape}-seed{seed}"),
        source: format!("synthetic {spec}, seed {seed}"),
        values,
    })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.family {
        let plot = (!args.no_plot).then(|| {
            args.plot
                .clone()
                .unwrap_or_else(|| PathBuf::from("out/estimate-family.png"))
        });
        return family::run(
            args.count,
            args.family_seed,
            args.json,
            plot.as_deref(),
            &[0.01, 0.05],
            &args.estimators,
        );
    }
    if let Some(scenario) = &args.sim {
        let specs: Vec<String> = if args.estimators.is_empty() {
            closed_loop::DEFAULT_SIM_LINEUP
                .iter()
                .map(|s| s.to_string())
                .collect()
        } else {
            args.estimators.clone()
        };
        return closed_loop::run(scenario, &specs, args.seed, args.json);
    }
    let trace = load(&args)?;
    anyhow::ensure!(
        trace.values.len() >= 2,
        "the trace has {} sample(s); scoring needs at least 2 (the first initialises)",
        trace.values.len()
    );
    let lineup: Vec<String> = if args.estimators.is_empty() {
        DEFAULT_LINEUP.iter().map(|s| s.to_string()).collect()
    } else {
        args.estimators.clone()
    };
    let runs = evaluate::run_lineup(&lineup, &trace.values)?;

    if args.json {
        let mut estimators = serde_json::Map::new();
        for r in &runs {
            let mut v = serde_json::to_value(&r.score)?;
            v["final_internals"] = serde_json::to_value(r.final_internals)?;
            estimators.insert(r.name.clone(), v);
        }
        let out = json!({
            "trace": trace.source,
            "samples": trace.values.len(),
            "scored": trace.values.len() - 1,
            "estimators": estimators,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }

    if args.markdown {
        print_markdown(&trace, &runs);
    } else {
        print_table(&trace, &runs);
    }
    if !args.no_plot {
        let path = args
            .plot
            .clone()
            .unwrap_or_else(|| PathBuf::from(format!("out/estimate-{}.png", trace.label)));
        let wanted: Vec<String> = if args.plot_estimators.is_empty() {
            let defaults: Vec<String> = DEFAULT_PLOT
                .iter()
                .filter(|s| runs.iter().any(|r| r.name == **s))
                .map(|s| s.to_string())
                .collect();
            if defaults.is_empty() {
                runs.iter().take(5).map(|r| r.name.clone()).collect()
            } else {
                defaults
            }
        } else {
            args.plot_estimators.clone()
        };
        let chosen: Vec<&Run> = wanted
            .iter()
            .map(|w| {
                runs.iter().find(|r| &r.name == w).ok_or_else(|| {
                    anyhow!("--plot-estimator {w:?} is not in the lineup (add it with -e)")
                })
            })
            .collect::<anyhow::Result<_>>()?;
        plot(&path, &trace, &chosen)?;
        println!("plot: {}", path.display());
    }
    Ok(())
}

fn print_table(trace: &Trace, runs: &[Run]) {
    println!(
        "trace: {}  ({} samples; the first initialises, {} scored)",
        trace.source,
        trace.values.len(),
        trace.values.len() - 1
    );
    println!(
        "{:<28} {:>9} {:>7} {:>12} {:>12} {:>12} {:>10}",
        "estimator", "coverage", "misses", "mean margin", "p95 margin", "mean excess", "max bound"
    );
    println!(
        "{:<28} {:>9} {:>7} {:>12} {:>12} {:>12} {:>10}",
        "", "%", "", "ms", "ms", "ms (misses)", "ms"
    );
    for r in runs {
        let s = &r.score;
        println!(
            "{:<28} {:>9.2} {:>7} {:>12.2} {:>12.2} {:>12.2} {:>10.1}",
            r.name,
            100.0 * s.coverage,
            s.misses,
            1e3 * s.mean_margin_s,
            1e3 * s.p95_margin_s,
            1e3 * s.mean_excess_s,
            1e3 * s.max_bound_s
        );
    }
    if runs.iter().any(|r| r.name == "constant_max") {
        println!(
            "(constant_max is the trace maximum: a hindsight oracle, not an online estimator)"
        );
    }
}

fn print_markdown(trace: &Trace, runs: &[Run]) {
    println!(
        "{}: {} samples, {} scored\n",
        trace.source,
        trace.values.len(),
        trace.values.len() - 1
    );
    println!(
        "| estimator | coverage % | misses | mean margin ms | p95 margin ms | mean excess ms | max bound ms |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: |");
    for r in runs {
        let s = &r.score;
        println!(
            "| `{}` | {:.2} | {} | {:.2} | {:.2} | {:.2} | {:.1} |",
            r.name,
            100.0 * s.coverage,
            s.misses,
            1e3 * s.mean_margin_s,
            1e3 * s.p95_margin_s,
            1e3 * s.mean_excess_s,
            1e3 * s.max_bound_s
        );
    }
    println!();
}

fn plot(path: &Path, trace: &Trace, runs: &[&Run]) -> anyhow::Result<()> {
    super::register_plot_font()?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create plot directory {}", dir.display()))?;
    }
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let n = trace.values.len();
    let ms = |v: f64| 1e3 * v;
    let max_measured = trace.values.iter().copied().fold(0.0, f64::max);
    let min_measured = trace.values.iter().copied().fold(f64::INFINITY, f64::min);
    // Sample 0 is the prior bound, not a prediction; leave it out of the axis range.
    let max_bound = runs
        .iter()
        .flat_map(|r| r.bounds_s.iter().skip(1).copied())
        .fold(0.0, f64::max);
    let y_hi = ms(max_bound.min(3.0 * max_measured).max(max_measured)) * 1.05;
    let y_lo = ms(min_measured) * 0.9;

    let root = BitMapBackend::new(path, (1400, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("computation time and bounds: {}", trace.label),
            ("sans-serif", 26),
        )
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(70)
        .build_cartesian_2d(1f64..(n - 1).max(2) as f64, y_lo..y_hi)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("sample (the bound is made before the sample is seen)")
        .y_desc("computation time (ms)")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 20))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| err(&e))?;

    let palette = [
        RGBColor(214, 39, 40),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(23, 190, 207),
    ];
    let dot = if n > 3000 { 1 } else { 2 };
    chart
        .draw_series(
            trace
                .values
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, v)| Circle::new((i as f64, ms(*v)), dot, BLACK.mix(0.7).filled())),
        )
        .map_err(|e| err(&e))?
        .label("measured")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
    for (k, r) in runs.iter().enumerate() {
        let color = palette[k % palette.len()];
        let s = &r.score;
        chart
            .draw_series(LineSeries::new(
                r.bounds_s
                    .iter()
                    .enumerate()
                    .skip(1)
                    .map(|(i, b)| (i as f64, ms(*b))),
                color.stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(format!(
                "{}: {:.1}% covered, mean margin {:.1} ms",
                r.name,
                100.0 * s.coverage,
                ms(s.mean_margin_s)
            ))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
            });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 18))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
