//! `guard sim`: the deterministic in-process closed-track comparison (`guard::sim`).
//!
//! Runs the scenario once per mode (ideal, unguarded, constant bound, INFLUENCE, calibrated
//! INFLUENCE by default), in parallel, on the simulated clock; prints one table row per mode (or
//! one JSON object with `--json`) and writes CSV files and PNG plots into `--out`.

use std::path::PathBuf;

use anyhow::Context;
use guard::sim::{plots, report, run_modes, Keep, Mode, SimSetup};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (TOML: the plant's format plus `[policy]` and `[guard]` tables).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Comma-separated modes: ideal, unguarded, constant, influence, calibrated, no_shift, horizon, no_qp
    /// [default: the scenario's `[guard.sim] modes`, else ideal,unguarded,constant,influence,calibrated]
    #[arg(long)]
    pub modes: Option<String>,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override `t̂_c` of the `constant` mode, s.
    #[arg(long)]
    pub constant_bound: Option<f64>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Print the Markdown table of README.md and docs/experiment.md instead of the text table
    /// (the committed copies are checked by `guard/tests/doc_tables.rs`).
    #[arg(long, conflicts_with = "json")]
    pub markdown: bool,
    /// Directory for the CSV files and PNG plots.
    #[arg(long, default_value = "out/sim")]
    pub out: PathBuf,
    /// Do not write CSV or PNG files.
    #[arg(long)]
    pub no_files: bool,
    /// Inject a fault into every mode: KIND@T_S, KIND one of crash, hang, nan, state-jump,
    /// plant-restart, at plant time T_S seconds (repeatable; guard::sim::fault). The JSON and
    /// the table then give stopped_on_track, stop_time_s and max_lateral_error_after_fault_m.
    #[arg(long = "fault", value_name = "KIND@T_S")]
    pub faults: Vec<guard::sim::fault::InjectedFault>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let modes = args
        .modes
        .as_deref()
        .map(|m| Mode::parse_list(m).context("--modes"))
        .transpose()?;
    let mut scenario = plant::scenario::Scenario::load(&args.scenario)
        .with_context(|| format!("loading scenario {}", args.scenario.display()))?;
    if let Some(seed) = args.seed {
        scenario.seed = seed;
    }
    let mut setup = SimSetup::from_scenario(scenario)
        .with_context(|| format!("scenario {}", args.scenario.display()))?;
    for w in &setup.warnings {
        eprintln!("warning: scenario {}: {w}", args.scenario.display());
    }
    if let Some(c) = args.constant_bound {
        setup.set_constant_bound_s(c)?;
    }
    setup.faults = args.faults.clone();
    let keep = Keep {
        traces: !args.no_files,
        csv: !args.no_files,
    };
    let modes = modes
        .or_else(|| setup.settings.modes.clone())
        .unwrap_or_else(|| Mode::DEFAULT.to_vec());
    let (mut rep, runs) = run_modes(&setup, &modes, keep)?;
    if !args.no_files {
        let mut files = report::write_csv(&args.out, &rep, &runs)?;
        super::register_plot_font()?;
        files.extend(if setup.world.is_some() {
            plots::write_world_plots(&args.out, &setup, &runs)?
        } else {
            plots::write_plots(&args.out, &setup.track, &runs)?
        });
        rep.files = files;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else if args.markdown {
        print!("{}", rep.markdown());
    } else {
        print!("{}", rep.table());
        if !args.no_files {
            println!("files: {}", args.out.display());
        }
    }
    Ok(())
}
