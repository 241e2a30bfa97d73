//! `guard estimate --family`: the issue-18 comparison on the seeded trace family and the
//! authors' logs, as Markdown tables (pasted into docs/influence.md) and a plot.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{anyhow, Context};
use guard::estimators::family::{self, Report, Summary, MIN_SAMPLES_FOR_COVERAGE};
use plotters::prelude::*;

/// Runs the evaluation at both targets; prints Markdown (or JSON) and writes the plot.
pub fn run(
    count: usize,
    seed: u64,
    json: bool,
    plot: Option<&Path>,
    targets: &[f64],
    candidates: &[String],
) -> anyhow::Result<()> {
    let traces = family::traces(count, seed)?;
    let reports: Vec<Report> = targets
        .iter()
        .map(|&a| {
            if candidates.is_empty() {
                family::evaluate(a, &traces)
            } else {
                family::evaluate_with(a, &traces, candidates)
            }
        })
        .collect::<Result<_, _>>()?;
    if json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        let long = traces
            .iter()
            .filter(|t| t.values.len() >= MIN_SAMPLES_FOR_COVERAGE)
            .count();
        println!(
            "Family: {count} generated traces (seed {seed}, `plant::compute_delay::family`) + the \
             3 bundled real traces = {} traces, {long} of them with >= {MIN_SAMPLES_FOR_COVERAGE} \
             samples.\n",
            traces.len()
        );
        for r in &reports {
            print_report(r);
        }
    }
    if let Some(path) = plot {
        draw(path, &reports)?;
        if !json {
            println!("plot: {}", path.display());
        }
    }
    Ok(())
}

fn pp(x: f64) -> String {
    format!("{:.2}", 100.0 * x)
}

fn ratio(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.3}")
    } else {
        "-".into()
    }
}

fn summary_row(s: &Summary) -> String {
    format!(
        "| `{}` | {}/{} | {} | {} | {:.2} | {}/{} ({}) | {}/{} | {} | {} |",
        s.estimator,
        s.within_one_point,
        s.long_traces,
        pp(s.worst_abs_coverage_error),
        pp(s.median_abs_coverage_error),
        1e3 * s.median_mean_margin_s,
        s.wins,
        s.traces,
        s.unmatched,
        s.wins_without_aci,
        s.traces,
        ratio(s.median_ratio),
        ratio(s.p90_ratio),
    )
}

fn print_report(r: &Report) {
    let a = r.alpha;
    println!(
        "### Target miss rate {} % (coverage {} %)\n",
        100.0 * a,
        100.0 * (1.0 - a)
    );
    println!(
        "| estimator | within 1 pp (traces >= {MIN_SAMPLES_FOR_COVERAGE}) | worst coverage error pp | \
         median coverage error pp | median mean margin ms | no more margin than the best other \
         baseline (none reaching) | same, `aci_quantile` left out | median margin ratio | p90 \
         margin ratio |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    for s in &r.summaries {
        println!("{}", summary_row(s));
    }
    println!();

    // Head to head, for the candidates.
    for s in r.summaries.iter().filter(|s| s.candidate) {
        let row: Vec<String> = s
            .head_to_head
            .iter()
            .map(|(n, k)| format!("`{n}` {k}"))
            .collect();
        println!(
            "`{}` head to head (traces, of {}, where it needs no more margin than the baseline or \
             the baseline does not reach its coverage): {}.\n",
            s.estimator,
            s.traces,
            row.join(", ")
        );
    }

    // Per class, for the candidates.
    for (ci, s) in r.summaries.iter().enumerate().filter(|(_, s)| s.candidate) {
        println!("`{}` per load class:\n", s.estimator);
        println!(
            "| class | traces | within 1 pp | worst coverage error pp | no more margin than the \
             best other baseline | median margin ratio | best other baseline where it loses |"
        );
        println!("| --- | ---: | ---: | ---: | ---: | ---: | --- |");
        let mut classes: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
        for (ti, t) in r.traces.iter().enumerate() {
            classes.entry(t.class.as_str()).or_default().push(ti);
        }
        for (class, idx) in &classes {
            let cells: Vec<_> = idx
                .iter()
                .map(|&ti| (&r.traces[ti], &r.traces[ti].cells[ci]))
                .collect();
            let long: Vec<f64> = cells
                .iter()
                .filter(|(t, _)| t.samples >= MIN_SAMPLES_FOR_COVERAGE)
                .map(|(_, c)| c.coverage_error.abs())
                .collect();
            let mut ratios: Vec<f64> = cells.iter().filter_map(|(_, c)| c.margin_ratio).collect();
            ratios.sort_by(f64::total_cmp);
            let med = ratios
                .get(ratios.len().saturating_sub(1) / 2)
                .copied()
                .unwrap_or(f64::NAN);
            let mut losers: BTreeMap<String, usize> = BTreeMap::new();
            for (_, c) in &cells {
                if !c.wins() {
                    if let Some((n, _)) = &c.best_other {
                        *losers.entry(n.clone()).or_default() += 1;
                    }
                }
            }
            let mut losers: Vec<(String, usize)> = losers.into_iter().collect();
            losers.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
            let losers: Vec<String> = losers.iter().map(|(n, k)| format!("`{n}` {k}")).collect();
            println!(
                "| {class} | {} | {}/{} | {} | {}/{} | {} | {} |",
                cells.len(),
                long.iter().filter(|e| **e <= 0.01).count(),
                long.len(),
                pp(long.iter().copied().fold(0.0, f64::max)),
                cells.iter().filter(|(_, c)| c.wins()).count(),
                cells.len(),
                ratio(med),
                if losers.is_empty() {
                    "-".into()
                } else {
                    losers.join(", ")
                },
            );
        }
        println!();
    }

    // The real traces, every estimator.
    let real: Vec<_> = r.traces.iter().filter(|t| t.class == "real").collect();
    if !real.is_empty() {
        println!("The authors' logs (coverage % / mean margin ms; ratio to the best other baseline reaching the coverage):\n");
        let mut head = "| estimator |".to_string();
        let mut rule = "| --- |".to_string();
        for t in &real {
            head.push_str(&format!(" {} ({} samples) |", t.name, t.samples));
            rule.push_str(" ---: |");
        }
        println!("{head}\n{rule}");
        for (ci, s) in r.summaries.iter().enumerate() {
            let mut row = format!("| `{}` |", s.estimator);
            for t in &real {
                let c = &t.cells[ci];
                row.push_str(&format!(
                    " {:.2} / {:.2} ({}) |",
                    100.0 * c.score.coverage,
                    1e3 * c.score.mean_margin_s,
                    c.margin_ratio.map_or("-".into(), ratio)
                ));
            }
            println!("{row}");
        }
        println!();
    }
}

/// One panel per target: every trace's margin ratio, sorted, for a few estimators.
fn draw(path: &Path, reports: &[Report]) -> anyhow::Result<()> {
    super::super::register_plot_font()?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create plot directory {}", dir.display()))?;
    }
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let root = BitMapBackend::new(path, (1400, 600 * reports.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((reports.len(), 1));
    let palette = [
        RGBColor(214, 39, 40),
        RGBColor(31, 119, 180),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
    ];
    for (panel, r) in panels.iter().zip(reports) {
        let a = r.alpha;
        let wanted = [
            format!("conformal:{a}"),
            format!("calibrated:{a}"),
            format!("aci_quantile:{a}"),
            "rfc6298".to_string(),
            "ewma:3".to_string(),
        ];
        let n = r.traces.len();
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!(
                    "target miss rate {} %: mean margin / best other baseline reaching the same coverage ({} traces, sorted)",
                    100.0 * a,
                    n
                ),
                ("sans-serif", 22),
            )
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(64)
            .build_cartesian_2d(0f64..n as f64, (0.25f64..4.0f64).log_scale())
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("trace (sorted by ratio, per estimator)")
            .y_desc("margin ratio (log)")
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(&e))?;
        chart
            .draw_series(LineSeries::new(
                [(0.0, 1.0), (n as f64, 1.0)],
                BLACK.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
        for (k, name) in wanted.iter().enumerate() {
            let Some(ci) = r.summaries.iter().position(|s| &s.estimator == name) else {
                continue;
            };
            let mut ratios: Vec<f64> = r
                .traces
                .iter()
                .map(|t| t.cells[ci].margin_ratio.unwrap_or(0.25).clamp(0.25, 4.0))
                .collect();
            ratios.sort_by(f64::total_cmp);
            let s = &r.summaries[ci];
            let color = palette[k % palette.len()];
            chart
                .draw_series(LineSeries::new(
                    ratios.iter().enumerate().map(|(i, v)| (i as f64, *v)),
                    color.stroke_width(3),
                ))
                .map_err(|e| err(&e))?
                .label(format!(
                    "{name}: <= 1 on {}/{} traces, {}/{} within 1 pp",
                    s.wins, s.traces, s.within_one_point, s.long_traces
                ))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3))
                });
        }
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 16))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
