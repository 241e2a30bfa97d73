//! `plant`: the bundled vehicle simulator as a live process.
//!
//! Runs a scenario's [`plant::sim::Plant`] in real time on the monotonic clock, publishes its
//! measured state over iceoryx2 on a fixed grid of plant times, feeds received actuator
//! commands into the plant (which applies them `t_a` after receipt and holds them), and brakes
//! to a stop on its own when the commands stop coming. See `plant/README.md`, "Live process".

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Parser;
use serde::Serialize;

use ipc_schema::transport::{DomainNode, Wake};
use ipc_schema::{Domain, VehicleState};
use plant::events::EventDetector;
use plant::record::{Recorder, Summary};
use plant::scenario::Scenario;
use plant::sim::PlantState;
use plant::track::Track;

/// Runs a plant scenario live: publishes the vehicle state over shared memory, applies the
/// actuator commands it receives after the scenario's t_a, and brakes to a stop by itself
/// when no command arrives within the timeout.
///
/// Prints a JSON summary of the run to stdout when it ends (duration or laps reached,
/// SIGINT or SIGTERM). Logs go to stderr (RUST_LOG=debug for more).
#[derive(Debug, Parser)]
#[command(name = "plant", version)]
struct Args {
    /// Scenario file (TOML; see plant/README.md): track, vehicle, initial state, t_a, noise, length.
    #[arg(long, value_name = "FILE")]
    scenario: PathBuf,

    /// Domain: the namespace of this run's services (delayguard/<domain>/...). The guard and
    /// the tools must use the same one. 1-48 characters from [A-Za-z0-9_-].
    #[arg(long, value_name = "NAME")]
    domain: String,

    /// State publish rate, Hz. States are stamped on the grid k / rate of plant time.
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    rate_hz: f64,

    /// Safe stop (full braking, steering command held, FLAG_SAFE_STOP) when no command has
    /// arrived for this long, ms. Counted from the start until the first command. A later
    /// command ends the safe stop once it takes effect.
    #[arg(long, value_name = "MS", default_value_t = 250)]
    command_timeout_ms: u64,

    /// Run length in plant seconds, overriding the scenario's duration_s (the scenario's laps
    /// still end the run if reached first).
    #[arg(long, value_name = "S")]
    duration_s: Option<f64>,

    /// Write plant.csv (one row per published state, exact state) and summary.json into DIR
    /// (created if missing).
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,

    /// How the plant waits between publishes for commands: `event` sleeps on an iceoryx2
    /// event (no CPU while idle), `busy` spins (a command is seen within microseconds, one
    /// core stays busy).
    #[arg(long, value_name = "busy|event", default_value_t = Wake::Event)]
    wake: Wake,
}

/// What the live process adds to the run summary.
#[derive(Debug, Default, Serialize)]
struct LiveStats {
    domain: String,
    wake: String,
    rate_hz: f64,
    command_timeout_ms: u64,
    states_published: u64,
    /// Publish slots skipped because the process was late by more than a period.
    publish_slots_skipped: u64,
    commands_received: u64,
    /// Commands with non-finite values, dropped.
    commands_rejected: u64,
    /// Commands whose `seq` did not increase (a restarted publisher, say); applied anyway.
    commands_out_of_order: u64,
    safe_stops: u64,
    wall_time_s: f64,
    /// `duration`, `laps` or `signal`.
    end_reason: String,
}

#[derive(Debug, Serialize)]
struct LiveSummary {
    #[serde(flatten)]
    run: Summary,
    live: LiveStats,
}

/// The error and its causes on one line, each said once: library errors that embed their
/// source in their own message would otherwise print it twice (`{:#}` appends every cause).
fn error_line(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        let text = text.trim();
        if text.is_empty() || out.contains(text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(text);
    }
    out
}

fn main() {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    if let Err(e) = run(&args) {
        eprintln!("plant: error: {}", error_line(&e));
        std::process::exit(1);
    }
}

fn validate(args: &Args) -> Result<()> {
    if !(args.rate_hz.is_finite() && args.rate_hz >= 1.0 && args.rate_hz <= 10_000.0) {
        bail!("--rate-hz must be in [1, 10000], got {}", args.rate_hz);
    }
    if args.command_timeout_ms == 0 {
        bail!("--command-timeout-ms must be at least 1");
    }
    if let Some(d) = args.duration_s {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration-s must be a positive number of seconds, got {d}");
        }
    }
    Ok(())
}

/// Loss of control by the detector's own rule (its thresholds, its slip net of the geometric
/// body slip), for the published flag.
fn loss_of_control(det: &EventDetector, track: &Track, s: &PlantState) -> bool {
    let cfg = det.config();
    if s.speed_mps <= cfg.min_speed_mps {
        return false;
    }
    let p = track.project(s.x_m, s.y_m, s.yaw_rad);
    det.sliding_slip_rad(s).abs() > cfg.max_slip_angle_rad
        || p.heading_error_rad.abs() > cfg.max_heading_error_rad
}

fn to_message(m: &PlantState, seq: u64, flags: u32) -> VehicleState {
    VehicleState {
        stamp_ns: m.time_ns,
        seq,
        x_m: m.x_m,
        y_m: m.y_m,
        yaw_rad: m.yaw_rad,
        speed_mps: m.vx_mps,
        lateral_velocity_mps: m.vy_mps,
        yaw_rate_radps: m.yaw_rate_radps,
        steering_actual_rad: m.steering_actual_rad,
        flags,
        _pad: 0,
    }
}

fn run(args: &Args) -> Result<()> {
    validate(args)?;
    let mut scenario = Scenario::load(&args.scenario)
        .with_context(|| format!("loading scenario {}", args.scenario.display()))?;
    if let Some(d) = args.duration_s {
        scenario.duration_s = Some(d);
    }
    let track = scenario
        .load_track()
        .with_context(|| format!("loading the track of {}", args.scenario.display()))?;
    let mut plant = scenario
        .build_plant(&track)
        .with_context(|| format!("building the plant of {}", args.scenario.display()))?;
    let domain = Domain::new(&args.domain).context("--domain")?;

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("installing the SIGINT/SIGTERM handler")?;
    }

    let csv = match &args.record {
        Some(dir) => {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating the record directory {}", dir.display()))?;
            let path = dir.join("plant.csv");
            let f = std::fs::File::create(&path)
                .with_context(|| format!("creating {}", path.display()))?;
            Some(std::io::BufWriter::new(f))
        }
        None => None,
    };
    let mut recorder = Recorder::new(scenario.events, csv)?.with_vehicle(plant.vehicle());

    let node = DomainNode::new(&domain, "plant")?;
    let dead = node.cleanup_dead_nodes()?;
    if dead.dead > 0 {
        tracing::warn!(
            dead = dead.dead,
            cleaned = dead.cleaned,
            "removed stale nodes of a previous run"
        );
    }
    let states = node.state_publisher()?;
    let commands = node.command_subscriber(args.wake)?;
    tracing::info!(
        domain = %domain,
        state = %domain.services().plant_state(),
        command = %domain.services().plant_command(),
        rate_hz = args.rate_hz,
        wake = %args.wake,
        "plant running"
    );

    let mut live = LiveStats {
        domain: domain.to_string(),
        wake: args.wake.to_string(),
        rate_hz: args.rate_hz,
        command_timeout_ms: args.command_timeout_ms,
        ..Default::default()
    };
    let period_ns = (1e9 / args.rate_hz).round() as u64;
    let timeout_ns = args.command_timeout_ms * 1_000_000;
    let start = Instant::now();
    let elapsed_ns = || start.elapsed().as_nanos() as u64;

    let mut next_publish_ns = 0u64;
    let mut seq = 0u64;
    // The start counts as the last contact: without a guard the plant stops after the timeout.
    let mut last_command_ns = 0u64;
    let mut stopped_for_silence = false;
    let mut last_command_seq: Option<u64> = None;

    live.end_reason = loop {
        if stop.load(Ordering::SeqCst) {
            break "signal".into();
        }
        let now_ns = elapsed_ns();

        if now_ns >= next_publish_ns {
            // Publish the latest grid point; if the process was held up, skip the missed ones
            // rather than publishing a burst of stale states.
            let t_ns = now_ns / period_ns * period_ns;
            live.publish_slots_skipped += (t_ns - next_publish_ns) / period_ns;
            plant.advance_to(t_ns)?;
            let truth = plant.state();
            recorder.step(&track, &truth)?;
            let mut flags = 0;
            if plant.is_safe_stopped() {
                flags |= VehicleState::FLAG_SAFE_STOP;
            }
            if recorder.detector().is_off_track() {
                flags |= VehicleState::FLAG_OFF_TRACK;
            }
            if loss_of_control(recorder.detector(), &track, &truth) {
                flags |= VehicleState::FLAG_LOSS_OF_CONTROL;
            }
            seq += 1;
            states.publish(&to_message(&plant.measure(), seq, flags))?;
            live.states_published += 1;
            next_publish_ns = t_ns + period_ns;
            let laps = recorder.detector().laps();
            if scenario.is_done(t_ns as f64 * 1e-9, laps) {
                break if scenario.laps.is_some_and(|l| laps >= l) {
                    "laps".into()
                } else {
                    "duration".into()
                };
            }
        }

        // Commands count as received now: bring the plant to now first, so `t_a` runs from here.
        plant.advance_to(now_ns.max(plant.time_ns()))?;
        while let Some(c) = commands.try_receive()? {
            if !c.is_finite() {
                live.commands_rejected += 1;
                tracing::warn!(seq = c.seq, "dropped a command with non-finite values");
                continue;
            }
            if last_command_seq.is_some_and(|s| c.seq <= s) {
                live.commands_out_of_order += 1;
            }
            last_command_seq = Some(c.seq);
            plant.send_command(c.steering_rad, c.accel_mps2)?;
            live.commands_received += 1;
            last_command_ns = plant.time_ns();
            stopped_for_silence = false;
        }

        let silence_deadline_ns = last_command_ns + timeout_ns;
        if !stopped_for_silence && plant.time_ns() > silence_deadline_ns {
            plant.safe_stop();
            stopped_for_silence = true;
            live.safe_stops += 1;
            tracing::warn!(
                plant_time_s = plant.time_ns() as f64 * 1e-9,
                timeout_ms = args.command_timeout_ms,
                "no command within the timeout: safe stop"
            );
        }

        // Sleep (or spin) until the next publish or watchdog deadline, or a command.
        let mut deadline_ns = next_publish_ns;
        if !stopped_for_silence {
            deadline_ns = deadline_ns.min(silence_deadline_ns + 1);
        }
        let now_ns = elapsed_ns();
        if deadline_ns > now_ns {
            commands.wait_ready(Duration::from_nanos(deadline_ns - now_ns))?;
        }
    };

    live.wall_time_s = start.elapsed().as_secs_f64();
    // Release the shared memory before writing the report: nothing is published any more.
    drop(commands);
    drop(states);
    drop(node);
    match ipc_schema::transport::remove_domain_if_unused(&domain) {
        Ok(true) => tracing::debug!("last process of the domain: removed its files"),
        Ok(false) => tracing::debug!("other processes still use the domain"),
        Err(e) => tracing::warn!("could not check the domain for removal: {e}"),
    }
    let summary = recorder.finish()?;
    tracing::info!(reason = %live.end_reason, states = live.states_published, "plant stopped");
    let report = LiveSummary { run: summary, live };
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(dir) = &args.record {
        write_file(&dir.join("summary.json"), &json)?;
    }
    println!("{json}");
    Ok(())
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, format!("{text}\n")).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn arguments_are_consistent() {
        Args::command().debug_assert();
    }

    #[test]
    fn bad_numbers_are_refused_with_the_option_named() {
        let parse = |extra: &[&str]| {
            let mut v = vec!["plant", "--scenario", "s.toml", "--domain", "d"];
            v.extend_from_slice(extra);
            Args::try_parse_from(v).unwrap()
        };
        for (extra, option) in [
            (&["--rate-hz", "0"][..], "--rate-hz"),
            (&["--rate-hz", "NaN"][..], "--rate-hz"),
            (&["--command-timeout-ms", "0"][..], "--command-timeout-ms"),
            (&["--duration-s=-1"][..], "--duration-s"),
        ] {
            let err = validate(&parse(extra)).unwrap_err().to_string();
            assert!(err.contains(option), "{err}");
        }
        assert!(validate(&parse(&[])).is_ok());
        assert!(Args::try_parse_from([
            "plant",
            "--scenario",
            "s",
            "--domain",
            "d",
            "--wake",
            "nap"
        ])
        .is_err());
    }
}
