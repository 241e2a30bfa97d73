//! `guard sweep`: the robustness sweep over a grid of scenario variations (`guard::sim::sweep`):
//! success rate per mode and group, cells in parallel, progress on standard error.

use std::path::PathBuf;

use anyhow::Context;
use guard::sim::sweep::{run_sweep, Grid};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Grid file (TOML; format in `guard::sim::sweep`, example `guard/scenarios/sweep.toml`).
    #[arg(long)]
    pub grid: PathBuf,
    /// Print one JSON object instead of the tables.
    #[arg(long)]
    pub json: bool,
    /// Also write the JSON object to this file (the tables still print).
    #[arg(long)]
    pub json_out: Option<PathBuf>,
    /// Print only the Markdown tables of README.md and docs/experiment.md (success counts,
    /// then mean max lateral error of the successful runs), no header, no per-cell tables.
    #[arg(long, conflicts_with = "json")]
    pub markdown: bool,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let grid = Grid::load(&args.grid).with_context(|| format!("grid {}", args.grid.display()))?;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(grid.runs() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} elapsed, eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let report = run_sweep(&grid, &|| bar.inc(1))?;
    bar.finish_and_clear();
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(p) = &args.json_out {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else if args.markdown && report.has_world() {
        print!("{}", report.collisions_markdown());
    } else if args.markdown {
        print!("{}", report.summary_markdown());
        println!();
        print!("{}", report.lateral_error_markdown());
    } else {
        println!(
            "sweep {} over {} ({} seeds: {:?})\n",
            report.grid.display(),
            report.base.display(),
            report.seeds.len(),
            report.seeds
        );
        println!("Successful runs (no off-track, no loss of control, all laps):\n");
        print!("{}", report.summary_markdown());
        println!("\nMean max lateral error of the successful runs (m):\n");
        print!("{}", report.lateral_error_markdown());
        println!();
        print!("{}", report.cells_markdown());
        if report.has_world() {
            println!("Collisions with the world's obstacles or lead:\n");
            print!("{}", report.collisions_markdown());
        }
    }
    Ok(())
}
