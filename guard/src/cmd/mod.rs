//! Subcommands of the `guard` binary.
//!
//! To add one: write `cmd/<name>.rs` with a clap `Args` struct and a
//! `pub fn run(args: Args) -> anyhow::Result<()>`, then add one variant to [`Command`] and one
//! arm to [`Command::run`].

pub mod ctl;
pub mod demo;
pub mod estimate;
pub mod identify;
pub mod ipc_layout;
pub mod killsweep;
pub mod replay;
pub mod run;
pub mod sim;
pub mod sweep;
pub mod synth;

use clap::{Parser, Subcommand};

/// An error that ends `guard` with its own exit status (docs/live.md lists them): the message
/// is printed like any error, the status is `code` instead of 1.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct Exit {
    pub code: u8,
    pub message: String,
}

/// delayguard: the delay-aware safety sidecar.
#[derive(Debug, Parser)]
#[command(name = "guard", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The live demo: plant, policy and guard as real processes over iceoryx2 on the closed
    /// track, for a bounded time; prints the result and where the plots and records are.
    Demo(demo::Args),
    /// Run the live guard between a plant and a policy over iceoryx2 (TOML config).
    Run(run::Args),
    /// Talk to a running guard: status, activate, backup, set, watch (exit codes in docs/live.md).
    Ctl(ctl::Args),
    /// Print the IPC contract (payload layouts, control-plane types) for other-language clients.
    IpcLayout(ipc_layout::Args),
    /// Summarise a flight record written by `guard run`, and export it as CSV.
    Replay(replay::Args),
    /// Score computation-time estimators (INFLUENCE, calibrated, baselines) on a trace.
    Estimate(estimate::Args),
    /// Write a seeded synthetic computation-time trace (one value per line).
    Synth(synth::Args),
    /// Simulate a scenario in-process per mode (ideal, unguarded, guard variants): table, CSV, plots.
    Sim(sim::Args),
    /// Fit t_a, K_delta, the steering limits and the yaw gain over speed to a drive log;
    /// print the guard's config fragment.
    Identify(identify::Args),
    /// Robustness sweep over a grid of scenario variations: success rate per mode and group.
    Sweep(sweep::Args),
    /// Kill the policy at times spread over a lap, on several tracks: how often the car stops
    /// on the track.
    Killsweep(killsweep::Args),
}

impl Command {
    pub fn run(self) -> anyhow::Result<()> {
        match self {
            Command::Demo(a) => demo::run(a),
            Command::Run(a) => run::run(a),
            Command::Replay(a) => replay::run(a),
            Command::Ctl(a) => ctl::run(a),
            Command::IpcLayout(a) => ipc_layout::run(a),
            Command::Estimate(a) => estimate::run(a),
            Command::Synth(a) => synth::run(a),
            Command::Sim(a) => sim::run(a),
            Command::Sweep(a) => sweep::run(a),
            Command::Identify(a) => identify::run(a),
            Command::Killsweep(a) => killsweep::run(a),
        }
    }
}

/// Registers the bundled DejaVu Sans as plotters' "sans-serif" (the `ab_glyph` backend has no
/// system fonts). Safe to call more than once.
pub fn register_plot_font() -> anyhow::Result<()> {
    static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| {
        plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT)
            .is_ok()
    });
    anyhow::ensure!(
        ok,
        "the bundled font guard/assets/DejaVuSans.ttf could not be loaded"
    );
    Ok(())
}
