//! `policy_example`: train the MLP driving policy, drive it delay-free, serve it over IPC.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use ipc_schema::transport::{remove_domain_if_unused, DomainNode, Wake};
use plant::track::Track;
use policy_example::delay_free::{drive, start_state, DriveConfig};
use policy_example::fault::{parse_latency, FaultConfig, FaultInjector, CRASH_EXIT_CODE};
use policy_example::serve::{precise_sleep, serve, ServeExit};
use policy_example::train::{train, TrainConfig, TrainEvent};
use policy_example::unguarded;
use policy_example::weights::{self, WeightsFile};
use policy_example::DrivingPolicy;

#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum Preset {
    /// The primary net (`weights/mlp.json`).
    Mlp,
    /// The second net with a longer look-ahead (`weights/mlp_smooth.json`).
    MlpSmooth,
}

#[derive(Subcommand)]
enum Command {
    /// Train a net in the delay-free kinematic world (imitation + DAgger, Adam).
    Train {
        /// Where to write the weights (JSON).
        #[arg(long)]
        out: PathBuf,
        /// Start from a preset configuration.
        #[arg(long, value_enum, default_value = "mlp")]
        preset: Preset,
        /// Or from a training configuration file (JSON, the `training` field of a weights file).
        #[arg(long, conflicts_with = "preset")]
        config: Option<PathBuf>,
        /// Override the seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Override the number of imitation epochs before DAgger.
        #[arg(long)]
        epochs: Option<usize>,
        /// Override the number of DAgger rounds.
        #[arg(long)]
        dagger_rounds: Option<usize>,
        /// Reduced budget (as the reproducibility test uses).
        #[arg(long)]
        quick: bool,
        /// Print the configuration and exit.
        #[arg(long)]
        print_config: bool,
    },
    /// Drive delay-free laps (ideal kinematic model) and print lateral errors.
    Eval {
        /// A weights file or a builtin name (mlp, mlp_smooth).
        #[arg(long, default_value = "mlp")]
        weights: String,
        /// A track file or a builtin track name.
        #[arg(long, default_value = "berlin_2018")]
        track: String,
        #[arg(long, default_value_t = 2.0)]
        laps: f64,
        /// Control and integration period, s.
        #[arg(long, default_value_t = 0.01)]
        dt: f64,
    },
    /// Serve the policy on `delayguard/<domain>/policy/<name>` until SIGINT or SIGTERM.
    Serve(ServeArgs),
    /// Print states near a track and the in-process answers to them, as f64 bit patterns
    /// (hex), one line each: x y yaw speed steering accel. For checking a served policy.
    Probe {
        #[arg(long, default_value = "mlp")]
        weights: String,
        #[arg(long, default_value = "berlin_2018")]
        track: String,
        #[arg(long, default_value_t = 20)]
        count: usize,
    },
    /// Run a scenario with the policy alone (no guard) on the plant with its delays.
    Unguarded {
        /// A plant scenario file (TOML; its optional `[policy]` table picks the weights).
        #[arg(long)]
        scenario: PathBuf,
        /// Override the scenario's actuator delay t_a, s.
        #[arg(long)]
        t_a: Option<f64>,
        /// Override the computation time with a constant, s.
        #[arg(long)]
        compute: Option<f64>,
    },
}

#[derive(clap::Args)]
struct ServeArgs {
    /// Service name of this policy (1-32 of [A-Za-z0-9_-]).
    #[arg(long)]
    name: String,
    /// A track file, a builtin track name, or generated:SEED[:R[:W]].
    #[arg(long)]
    track: String,
    /// A weights file or a builtin name (mlp, mlp_smooth).
    #[arg(long)]
    weights: String,
    /// The run's domain (the `<domain>` in every service name).
    #[arg(long)]
    domain: String,
    /// The plant's vehicle preset (prius, race_car, kinematic): the speed profile and the
    /// steering are fitted to it (`PolicyConfig::fit_to_vehicle`). Without it the net runs with
    /// the configuration stored in its weights file (tuned for the race car).
    #[arg(long)]
    vehicle: Option<String>,
    /// How to wait for queries: busy (lowest latency, one core at 100%) or event.
    #[arg(long, default_value = "busy")]
    wake: Wake,
    /// How often to check for SIGINT/SIGTERM and fault times while idle, ms.
    #[arg(long, default_value_t = 10)]
    poll_ms: u64,
    /// Extra compute latency per answer: constant:S, uniform:MIN:MAX, gaussian:MEAN:STD[:P:SPIKE_S]
    /// or trace:NAME_OR_PATH[:SCALE] (seconds).
    #[arg(long)]
    extra_latency: Option<String>,
    /// Seed of the extra-latency draws.
    #[arg(long, default_value_t = 0)]
    latency_seed: u64,
    /// Exit abruptly (status 70, no clean-up) T seconds after start.
    #[arg(long, value_name = "T")]
    crash_after: Option<f64>,
    /// Stop answering (but stay alive) T seconds after start.
    #[arg(long, value_name = "T")]
    hang_after: Option<f64>,
    /// Answer NaN T seconds after start.
    #[arg(long, value_name = "T")]
    nan_after: Option<f64>,
    /// Answer out-of-range commands (3 rad, 100 m/s^2) T seconds after start (0: always).
    #[arg(long, value_name = "T")]
    out_of_range_after: Option<f64>,
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy_example: error: {}", error_line(&e));
            std::process::ExitCode::FAILURE
        }
    }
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

fn run() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().command {
        Command::Train {
            out,
            preset,
            config,
            seed,
            epochs,
            dagger_rounds,
            quick,
            print_config,
        } => {
            let mut cfg = match config {
                Some(path) => {
                    let text = std::fs::read_to_string(&path)
                        .with_context(|| format!("reading {}", path.display()))?;
                    serde_json::from_str::<TrainConfig>(&text).with_context(|| {
                        format!("parsing training configuration {}", path.display())
                    })?
                }
                None => match preset {
                    Preset::Mlp => TrainConfig::primary(),
                    Preset::MlpSmooth => TrainConfig::smooth(),
                },
            };
            if quick {
                cfg = cfg.quick();
            }
            if let Some(s) = seed {
                cfg.seed = s;
            }
            if let Some(e) = epochs {
                cfg.epochs = e;
            }
            if let Some(r) = dagger_rounds {
                cfg.dagger_rounds = r;
            }
            if print_config {
                println!("{}", serde_json::to_string_pretty(&cfg)?);
                return Ok(());
            }
            run_train(&cfg, &out)
        }
        Command::Eval {
            weights,
            track,
            laps,
            dt,
        } => run_eval(&weights, &track, laps, dt),
        Command::Serve(args) => run_serve(args),
        Command::Probe {
            weights,
            track,
            count,
        } => run_probe(&weights, &track, count),
        Command::Unguarded {
            scenario,
            t_a,
            compute,
        } => run_unguarded(&scenario, t_a, compute),
    }
}

fn run_train(cfg: &TrainConfig, out: &Path) -> Result<()> {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} epochs {elapsed_precise} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let file = train(cfg, |event| {
        match event {
        TrainEvent::Start {
            total_epochs,
            train_samples,
            validation_samples,
        } => {
            bar.set_length(*total_epochs as u64);
            bar.println(format!(
                "training {}: {train_samples} sampled states, {validation_samples} validation states on held-out tracks",
                cfg.name
            ));
        }
        TrainEvent::Epoch {
            epoch,
            round,
            train_loss_rms_mps2,
            validation_loss_rms_mps2,
        } => {
            bar.set_position(*epoch as u64);
            bar.set_message(format!(
                "round {round} train {train_loss_rms_mps2:.4} val {validation_loss_rms_mps2:.4} m/s^2"
            ));
        }
        TrainEvent::Dagger {
            round,
            new_samples,
            total_samples,
            max_abs_lateral_error_m,
            departures,
        } => bar.println(format!(
            "DAgger round {round}: rollouts max |e| {max_abs_lateral_error_m:.3} m, {departures} departures; +{new_samples} states -> {total_samples}"
        )),
    }
    })?;
    bar.finish();
    if let Some(r) = &file.result {
        for round in &r.rounds {
            println!(
                "round {}: {} states, train loss {:.5} m/s^2, validation loss {:.5} m/s^2 (RMS lateral-acceleration error)",
                round.round, round.train_samples, round.train_loss_rms_mps2, round.validation_loss_rms_mps2
            );
        }
    }
    file.save(out)
        .with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

/// A weights file path, or a builtin name (optionally `builtin:NAME`).
fn load_weights(arg: &str) -> Result<WeightsFile> {
    let name = arg.strip_prefix("builtin:").unwrap_or(arg);
    if weights::BUILTIN_NAMES.contains(&name) && !Path::new(arg).exists() {
        return Ok(weights::builtin_file(name)?);
    }
    if Path::new(arg).exists() {
        return Ok(WeightsFile::load(Path::new(arg))?);
    }
    bail!(
        "weights {arg:?}: no such file and not a builtin (known: {})",
        weights::BUILTIN_NAMES.join(", ")
    )
}

/// A track file path, a builtin name (optionally `builtin:NAME`), or
/// `generated:SEED[:MEAN_RADIUS_M[:HALF_WIDTH_M]]` (see `policy_example::track_gen`).
fn load_track(arg: &str) -> Result<Track> {
    if let Some(rest) = arg.strip_prefix("generated:") {
        let parts: Vec<&str> = rest.split(':').collect();
        let seed: u64 = parts[0]
            .parse()
            .with_context(|| format!("track {arg:?}: seed {:?} is not an integer", parts[0]))?;
        let num = |i: usize, default: f64| -> Result<f64> {
            parts.get(i).map_or(Ok(default), |p| {
                p.parse()
                    .with_context(|| format!("track {arg:?}: {p:?} is not a number"))
            })
        };
        return Ok(policy_example::track_gen::generated_track(
            seed,
            num(1, 150.0)?,
            num(2, 6.0)?,
        )?);
    }
    let name = arg.strip_prefix("builtin:").unwrap_or(arg);
    if Track::builtin_names().contains(&name) && !Path::new(arg).exists() {
        return Ok(Track::builtin(name)?);
    }
    if Path::new(arg).exists() {
        return Ok(Track::load(Path::new(arg))?);
    }
    bail!(
        "track {arg:?}: no such file and not a builtin (known: {})",
        Track::builtin_names().join(", ")
    )
}

fn run_eval(weights_arg: &str, track_arg: &str, laps: f64, dt: f64) -> Result<()> {
    let file = load_weights(weights_arg)?;
    let track = load_track(track_arg)?;
    let vehicle = file
        .training
        .as_ref()
        .map(|t| t.vehicle)
        .unwrap_or_default();
    let policy = DrivingPolicy::try_new(file.mlp, track, file.policy)?;
    let course = policy.course();
    let (v0, _) = course.speed_ref(0.0);
    let start = start_state(course, 0.0, 0.0, 0.0, v0);
    let cfg = DriveConfig {
        vehicle,
        dt_s: dt,
        laps,
        max_time_s: 3600.0,
    };
    let r = drive(course, |s| policy.act(s), start, &cfg, |_| {});
    println!("{r:#?}");
    Ok(())
}

fn run_unguarded(path: &Path, t_a: Option<f64>, compute: Option<f64>) -> Result<()> {
    let mut sc = plant::scenario::Scenario::load(path)?;
    if let Some(t) = t_a {
        sc.t_a_s = t;
    }
    if let Some(c) = compute {
        sc.compute_delay = Some(plant::compute_delay::DelayModel::Constant { seconds: c });
    }
    sc.validate()?;
    if let Some(w) = sc
        .compute_delay
        .as_ref()
        .map(policy_example::fault::latency_unit_warning)
        .transpose()?
        .flatten()
    {
        eprintln!("warning: compute_delay: {w}");
    }
    let table = unguarded::PolicyTable::from_scenario(&sc)?;
    let policy = unguarded::policy_for(&sc, &table)?;
    let r = unguarded::run(&sc, &policy, table.control_period_s)?;
    println!(
        "{}: laps {}, progress {:.0} m, {:.2} s, {} cycles, mean compute {:.1} ms, max |e| {:.2} m, max |slip| {:.3} rad, max speed {:.1} m/s",
        path.display(),
        r.laps,
        r.progress_m,
        r.time_s,
        r.cycles,
        r.mean_compute_s * 1e3,
        r.max_abs_lateral_error_m,
        r.max_abs_slip_angle_rad,
        r.max_speed_mps
    );
    match r.failure {
        Some(e) => println!("FAILED at {:.2} s: {:?}", e.time_ns as f64 * 1e-9, e.kind),
        None => println!("no failure"),
    }
    Ok(())
}

fn run_serve(args: ServeArgs) -> Result<()> {
    let file = load_weights(&args.weights)?;
    let track = load_track(&args.track)?;
    let cfg = match &args.vehicle {
        Some(preset) => {
            let vehicle = plant::vehicle::VehicleParams::preset(preset)?;
            let trained = file
                .training
                .as_ref()
                .map(|t| t.vehicle)
                .unwrap_or_default();
            file.policy.fit_to_vehicle(&trained, &vehicle)
        }
        None => file.policy,
    };
    let policy = DrivingPolicy::try_new(file.mlp, track, cfg)
        .with_context(|| format!("weights {}", args.weights))?;
    let extra_latency = args
        .extra_latency
        .as_deref()
        .map(parse_latency)
        .transpose()?;
    let mut faults = FaultInjector::new(FaultConfig {
        extra_latency,
        latency_seed: args.latency_seed,
        crash_after_s: args.crash_after,
        hang_after_s: args.hang_after,
        nan_after_s: args.nan_after,
        out_of_range_after_s: args.out_of_range_after,
    })?;
    for w in faults.warnings() {
        tracing::warn!("{w}");
    }
    let domain = ipc_schema::Domain::new(&args.domain)?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, std::sync::atomic::Ordering::Relaxed))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    let node = DomainNode::new(&domain, &format!("policy-{}", args.name))
        .with_context(|| format!("joining domain {domain}"))?;
    let server = node
        .policy_server(&args.name, args.wake)
        .with_context(|| format!("serving policy {}", args.name))?;
    tracing::info!(service = server.service(), weights = %args.weights, track = %args.track, wake = %args.wake, faults = ?faults.config(), "serving");
    // The line tests and scripts wait for.
    {
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        writeln!(out, "READY {}", server.service())?;
        out.flush()?;
    }
    let start = std::time::Instant::now();
    let exit = serve(
        &server,
        &policy,
        &mut faults,
        || start.elapsed().as_secs_f64(),
        precise_sleep,
        &stop,
        std::time::Duration::from_millis(args.poll_ms.max(1)),
    )?;
    match exit {
        ServeExit::Crash { answered } => {
            tracing::warn!(answered, "injected crash");
            // No destructors: the node is left behind as a dead node, as after a real crash.
            std::process::exit(CRASH_EXIT_CODE);
        }
        ServeExit::Stopped { answered } => {
            tracing::info!(answered, "stopped by signal");
            drop(server);
            drop(node);
            if let Err(e) = remove_domain_if_unused(&domain) {
                tracing::debug!(%e, "domain clean-up");
            }
            Ok(())
        }
    }
}

fn run_probe(weights_arg: &str, track_arg: &str, count: usize) -> Result<()> {
    let file = load_weights(weights_arg)?;
    let track = load_track(track_arg)?;
    let policy = DrivingPolicy::try_new(file.mlp, track, file.policy)?;
    let len = policy.track().length_m();
    for i in 0..count {
        // Spread along the lap, off the centre line by up to 1 m, turned by up to 0.09 rad,
        // at 5-64 m/s: deterministic, so the same command always probes the same states.
        let s = i as f64 * len / count.max(1) as f64;
        let lateral = ((i * 7) % 11) as f64 * 0.2 - 1.0;
        let heading = ((i * 3) % 7) as f64 * 0.03 - 0.09;
        let speed = 5.0 + ((i * 13) % 60) as f64;
        let (x, y, th) = policy.track().point_at(s);
        let state = ipc_schema::VehicleState {
            x_m: x - lateral * th.sin(),
            y_m: y + lateral * th.cos(),
            yaw_rad: th + heading,
            speed_mps: speed,
            ..Default::default()
        };
        let a = policy.act(&state);
        println!(
            "{:016x} {:016x} {:016x} {:016x} {:016x} {:016x}",
            state.x_m.to_bits(),
            state.y_m.to_bits(),
            state.yaw_rad.to_bits(),
            state.speed_mps.to_bits(),
            a.steering_rad.to_bits(),
            a.accel_mps2.to_bits()
        );
    }
    Ok(())
}
