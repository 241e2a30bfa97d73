//! `guard killsweep`: the policy killed at times spread over a lap of a scenario, on several
//! bundled tracks; how often the minimum-risk manoeuvre stops the car on the track
//! (`guard::sim::killsweep`).

use std::path::PathBuf;

use anyhow::Context;
use guard::minimum_risk::Strategy;
use guard::sim::killsweep::{run_killsweep, KillSweep, DEFAULT_TRACKS};
use guard::sim::Mode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario file (its track is replaced by each of --tracks).
    #[arg(long, default_value = "guard/scenarios/closed_track.toml")]
    pub scenario: PathBuf,
    /// Comma-separated builtin tracks.
    #[arg(long, default_value_t = DEFAULT_TRACKS.join(","))]
    pub tracks: String,
    /// Kills per lap, at (i + 1/2) T / n for a lap of T seconds.
    #[arg(long, default_value_t = 50)]
    pub kills: usize,
    /// Comma-separated minimum-risk strategies: follow_path, hold_steering (the pre-issue-9
    /// manoeuvre, for comparison).
    #[arg(long, default_value = "follow_path,hold_steering")]
    pub strategies: String,
    /// The guarded mode (constant, influence, calibrated, no_shift).
    #[arg(long, default_value = "influence")]
    pub mode: String,
    /// Override the scenario's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override the manoeuvre's braking on a straight (`minimum_risk.safe_brake_mps2`; the
    /// scenario derives it from the vehicle), e.g. 4 for the pre-issue-9 default.
    #[arg(long)]
    pub safe_brake_mps2: Option<f64>,
    /// Run only these kills (comma-separated indices i of (i + 1/2) T / n, from 0), e.g. 34 for
    /// the kill at 42.45 s of a 50-kill sweep over the 61.5 s oval lap.
    #[arg(long, value_delimiter = ',')]
    pub only: Option<Vec<usize>>,
    /// Give the minimum-risk manoeuvre each track's centre line as its map (`[guard.sim]
    /// minimum_risk_track_map = true`): after the verified path it follows the track.
    #[arg(long)]
    pub map: bool,
    /// Print one JSON object (every kill) instead of the table.
    #[arg(long)]
    pub json: bool,
}

fn parse_strategy(s: &str) -> anyhow::Result<Strategy> {
    match s.trim() {
        "follow_path" => Ok(Strategy::FollowPath),
        "hold_steering" => Ok(Strategy::HoldSteering),
        other => anyhow::bail!("--strategies: unknown {other:?} (follow_path, hold_steering)"),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut scenario = plant::scenario::Scenario::load(&args.scenario)
        .with_context(|| format!("loading scenario {}", args.scenario.display()))?;
    if let Some(seed) = args.seed {
        scenario.seed = seed;
    }
    let mode = Mode::parse(&args.mode).context("--mode")?;
    anyhow::ensure!(
        mode.is_guarded(),
        "--mode {mode}: the sweep needs a guarded mode"
    );
    let tracks: Vec<String> = args
        .tracks
        .split(',')
        .map(|t| t.trim().to_string())
        .filter(|t| !t.is_empty())
        .collect();
    anyhow::ensure!(!tracks.is_empty(), "--tracks: none given");
    let strategies = args
        .strategies
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(parse_strategy)
        .collect::<anyhow::Result<Vec<_>>>()?;
    anyhow::ensure!(!strategies.is_empty(), "--strategies: none given");
    let sweep = KillSweep {
        scenario,
        tracks,
        kills: args.kills,
        strategies,
        mode,
        safe_brake_mps2: args.safe_brake_mps2,
        map: args.map,
        only: args.only,
    };
    let rep = run_killsweep(&sweep).context("kill sweep")?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        println!(
            "kill sweep: scenario {}, mode {}, {} kills per lap, minimum-risk map: {}",
            rep.scenario,
            rep.mode,
            args.kills,
            if rep.map {
                "the track's centre line"
            } else {
                "none"
            }
        );
        print!("{}", rep.table());
        for r in rep.failures() {
            println!(
                "not stopped on the track: {} {:?} kill at {:.2} s, {:.1} m/s, |a_lat| {:.1} m/s^2: max |e_y| {:.2} m, end {:?}",
                r.track,
                r.strategy,
                r.kill_s,
                r.speed_at_kill_mps,
                r.lateral_accel_at_kill_mps2,
                r.max_lateral_error_after_kill_m,
                r.end
            );
        }
    }
    Ok(())
}
