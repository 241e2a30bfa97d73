//! `guard identify --log FILE`: the vehicle's figures for the guard from a drive log
//! (`guard::identify`; docs/identify.md).
//!
//! Prints the report (every figure with its 95 % interval, or why the log does not determine
//! it) to standard error and the config fragment to standard output (or `--out`); `--plot`
//! writes measured against fitted response as PNG. Exits with [`EXIT_NOT_IDENTIFIED`] when
//! the steering lag could not be identified, so a script does not take a refusal for a fit.

use std::path::PathBuf;

use anyhow::Context;
use guard::identify::{identify, DriveLog, IdentifyOptions};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The drive log: the plain CSV of docs/identify.md (time_s, cmd_steering_rad,
    /// steering_rad, speed_mps, yaw_rate_radps) or the plant's CSV (`plant --record DIR`).
    #[arg(long, value_name = "FILE")]
    pub log: PathBuf,
    /// Write the config fragment here instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Write a PNG of measured vs fitted steering and the yaw gain over speed.
    #[arg(long, value_name = "PNG")]
    pub plot: Option<PathBuf>,
    /// Bootstrap replicates for the intervals (0: linearised intervals only).
    #[arg(long, default_value_t = 40)]
    pub bootstrap: usize,
    /// Seed of the bootstrap.
    #[arg(long, default_value_t = 17)]
    pub seed: u64,
    /// Largest dead time searched, s.
    #[arg(long, default_value_t = 0.3)]
    pub max_t_a_s: f64,
    /// Refuse K_delta when its 95 % interval is wider than this fraction either side.
    #[arg(long, default_value_t = 0.1)]
    pub max_rel_uncertainty: f64,
    /// Refuse t_a when its 95 % interval is wider than this either side, s (default: one
    /// sample period of the log).
    #[arg(long)]
    pub max_t_a_uncertainty_s: Option<f64>,
    /// Leave steady windows below this speed out of the yaw fit, m/s.
    #[arg(long, default_value_t = 5.0)]
    pub min_speed_mps: f64,
    /// The vehicle's wheelbase, m: the fragment keeps it and fits c_r (default: the effective
    /// wheelbase with c_r = 1, the same model).
    #[arg(long)]
    pub wheelbase_m: Option<f64>,
    /// Speed at which the fragment matches the yaw gain, m/s (default: the log's median speed
    /// above --min-speed-mps).
    #[arg(long)]
    pub reference_speed_mps: Option<f64>,
}

/// Exit status when the steering lag (t_a or K_delta) could not be identified.
pub const EXIT_NOT_IDENTIFIED: u8 = 5;

fn positive(name: &str, v: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        v.is_finite() && v > 0.0,
        "--{name} must be a positive number, got {v}"
    );
    Ok(())
}

pub fn run(args: Args) -> anyhow::Result<()> {
    positive("max-t-a-s", args.max_t_a_s)?;
    positive("max-rel-uncertainty", args.max_rel_uncertainty)?;
    anyhow::ensure!(
        args.min_speed_mps.is_finite() && args.min_speed_mps >= 0.0,
        "--min-speed-mps must be a non-negative number, got {}",
        args.min_speed_mps
    );
    for (n, v) in [
        ("max-t-a-uncertainty-s", args.max_t_a_uncertainty_s),
        ("wheelbase-m", args.wheelbase_m),
        ("reference-speed-mps", args.reference_speed_mps),
    ] {
        if let Some(v) = v {
            positive(n, v)?;
        }
    }
    let log = DriveLog::read(&args.log)?;
    let opts = IdentifyOptions {
        max_t_a_s: args.max_t_a_s,
        bootstrap: args.bootstrap,
        seed: args.seed,
        max_rel_uncertainty: args.max_rel_uncertainty,
        max_t_a_uncertainty_s: args.max_t_a_uncertainty_s,
        min_speed_mps: args.min_speed_mps,
        wheelbase_m: args.wheelbase_m,
        reference_speed_mps: args.reference_speed_mps,
        ..IdentifyOptions::default()
    };
    let id = identify(&log, &opts);
    eprint!("{}", id.report());
    let fragment = id.config_fragment();
    // The fragment must be something the guard reads; a figure out of the guard's range would
    // make it fail to load, which is said here and not at `guard run`.
    guard::config::RunConfig::from_toml_str(&fragment)
        .context("the identified figures are outside what the guard's config accepts")?;
    match &args.out {
        Some(p) => {
            std::fs::write(p, &fragment).with_context(|| format!("writing {}", p.display()))?;
            eprintln!("config fragment: {}", p.display());
        }
        None => print!("{fragment}"),
    }
    if let Some(p) = &args.plot {
        super::register_plot_font()?;
        guard::identify::plot::write_plot(p, &log, &id)
            .map_err(|e| anyhow::anyhow!("plot {}: {e}", p.display()))?;
        eprintln!("plot: {}", p.display());
    }
    let lag_ok = id.steering.as_ref().is_ok_and(|f| {
        f.k_delta_per_s.fitted().is_some()
            && (f.t_a_s.fitted().is_some()
                || log.command_timing == guard::identify::CommandTiming::Applied)
    });
    if !lag_ok {
        return Err(super::Exit {
            code: EXIT_NOT_IDENTIFIED,
            message: "the steering lag was not identified from this log (see the report above)"
                .into(),
        }
        .into());
    }
    Ok(())
}
