//! `guard demo`: the live closed-track run, as real processes over iceoryx2, the policy alone
//! and then behind the guard.
//!
//! It starts `plant`, `policy_example serve` and `guard run` from the directory this binary is
//! in (so `cargo build --release` of the workspace is all it needs), in a fresh domain per run,
//! for a bounded time (default 20 s of driving, then a controlled stop), shows progress from the
//! guard's telemetry and the plant's state, and prints the result: the plant's account (laps,
//! off-track and loss-of-control events, lateral error) and the guard's (fallbacks, `t_c` and
//! its bound, late plans, pre-compensator ticks). Two runs, the same plant, policy and delays:
//! first the unguarded baseline (the policy's own command forwarded uncompensated, through the
//! same processes), then the guarded one; `--guarded-only` skips the baseline. Both paths are
//! drawn in one plot.
//!
//! The scenario is the paper's closed track started 650 m into the lap
//! (`guard/scenarios/demo.toml`, bundled), so the policy alone meets the corner where it loses
//! control within the 20 s (from the start of the lap it comes 40 s in): the race car on Modena
//! at up to 75 m/s, `t_a` = 20 ms, steering lag 30 1/s. The guard's limits come from the
//! vehicle and the scenario's `[guard]` table exactly as in `guard sim`. The scenario's
//! computation time (uniform 20-40 ms per cycle) is emulated by the policy process: it adds the
//! per-cycle time, spread over the cycle's answers, to each answer (`--compute-s real` leaves
//! the machine's own).
//!
//! Everything lands in `--out` (default `<target dir>/demo`): per run the plant's CSV and JSON
//! summary, the guard's flight record (and its CSV), the processes' logs, and the plots
//! (`paths.png`, `lateral_error.png`, `compute_time.png`).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use guard::config::RunConfig;
use guard::core::PlanMode;
use guard::recorder::{write_csv, Replay};
use guard::sim::config::Mode;
use guard::sim::plots::write_plots;
use guard::sim::run::{CycleSample, EndReason, ModeRun, ModeSummary, TraceSample};
use indicatif::{ProgressBar, ProgressStyle};
use ipc_schema::transport::{DomainNode, Wake};
use ipc_schema::{Domain, GuardMode};
use plant::compute_delay::DelayModel;
use plant::scenario::Scenario;
use plant::track::Track;

/// The bundled scenario (also in the repository as guard/scenarios/demo.toml; on the simulated
/// clock guard/tests/demo_scenario.rs checks that it shows the failure within the default
/// driving time).
const DEMO_SCENARIO: &str = include_str!("../../scenarios/demo.toml");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Seconds of driving per run (then a controlled stop of a few seconds).
    #[arg(long, value_name = "S", default_value_t = 20.0)]
    pub duration_s: f64,
    /// Skip the unguarded baseline (the policy's own command, no compensation, run first for
    /// as long through the same processes): only the guarded run.
    #[arg(long)]
    pub guarded_only: bool,
    /// A scenario file (plant format, with optional [policy] and [guard] tables). Default: the
    /// bundled closed track from 650 m in (guard/scenarios/demo.toml).
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Computation time per guard cycle to emulate, "MIN:MAX" seconds (uniform), "scenario"
    /// (the scenario's uniform or constant compute_delay) or "real" (none added).
    #[arg(long, value_name = "MIN:MAX|scenario|real", default_value = "scenario")]
    pub compute_s: String,
    /// Output directory (default: <target dir>/demo next to this binary's directory).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Where the plant and policy_example binaries are (default: this binary's directory).
    #[arg(long, value_name = "DIR")]
    pub bin_dir: Option<PathBuf>,
}

/// One run of the demo: the guard in some mode, the same plant and policy.
struct Leg {
    name: &'static str,
    mode: Mode,
    plan: PlanMode,
    delay: &'static str,
}

struct Bins {
    plant: PathBuf,
    policy: PathBuf,
    guard: PathBuf,
}

fn find_bins(args: &Args) -> anyhow::Result<Bins> {
    let guard = std::env::current_exe().context("locating this binary")?;
    let dir = match &args.bin_dir {
        Some(d) => d.clone(),
        None => guard
            .parent()
            .map(Path::to_path_buf)
            .context("this binary has no directory")?,
    };
    let plant = dir.join("plant");
    let policy = dir.join("policy_example");
    for (p, pkg) in [(&plant, "plant"), (&policy, "policy_example")] {
        if !p.is_file() {
            bail!(
                "{} not found: build the workspace first (`cargo build --release` builds plant, \
                 policy_example and guard into target/release), or pass --bin-dir (package {pkg})",
                p.display()
            );
        }
    }
    Ok(Bins {
        plant,
        policy,
        guard,
    })
}

/// A child process killed (SIGKILL) if it still runs when dropped.
struct Proc {
    label: &'static str,
    child: Child,
    log: PathBuf,
}

impl Proc {
    fn spawn(
        label: &'static str,
        program: &Path,
        args: &[String],
        stdout: &Path,
        log: &Path,
    ) -> anyhow::Result<Self> {
        let file = |p: &Path| {
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))
        };
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file(stdout)?)
            .stderr(file(log)?)
            .spawn()
            .with_context(|| format!("starting {}", program.display()))?;
        Ok(Self {
            label,
            child,
            log: log.to_owned(),
        })
    }

    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// SIGINT (a clean stop), then up to `grace` to exit, then SIGKILL.
    fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        if let Some(s) = self.exited() {
            return Some(s);
        }
        let _ = Command::new("kill")
            .args(["-s", "INT", &self.child.id().to_string()])
            .status();
        let start = Instant::now();
        while start.elapsed() < grace {
            if let Some(s) = self.exited() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        self.child.wait().ok()
    }

    fn log_tail(&self, n: usize) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        format!(
            "--- {} log ({}) ---\n{}",
            self.label,
            self.log.display(),
            lines[lines.len().saturating_sub(n)..].join("\n")
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The per-cycle computation time to emulate, `(min, max)` seconds.
fn compute_range(spec: &str, sc: &Scenario) -> anyhow::Result<Option<(f64, f64)>> {
    let r = match spec {
        "real" => None,
        "scenario" => match sc.compute_delay_model() {
            DelayModel::Constant { seconds } if seconds > 0.0 => Some((seconds, seconds)),
            DelayModel::Uniform { min_s, max_s } => Some((min_s, max_s)),
            DelayModel::Constant { .. } => None,
            other => bail!(
                "--compute-s scenario: the scenario's compute_delay ({other:?}) cannot be \
                 emulated live; give MIN:MAX or real"
            ),
        },
        s => {
            let (a, b) = s
                .split_once(':')
                .context("--compute-s: use MIN:MAX (seconds), scenario or real")?;
            let a: f64 = a.trim().parse().context("--compute-s MIN")?;
            let b: f64 = b.trim().parse().context("--compute-s MAX")?;
            if !(a.is_finite() && b.is_finite() && 0.0 <= a && a <= b && b <= 0.5) {
                bail!("--compute-s: need 0 <= MIN <= MAX <= 0.5, got {a}:{b}");
            }
            Some((a, b))
        }
    };
    Ok(r)
}

fn track_arg(sc: &Scenario) -> anyhow::Result<String> {
    match (&sc.track.builtin, &sc.track.path) {
        (Some(b), _) => Ok(b.clone()),
        (None, Some(p)) => Ok(sc.resolve_path(p).display().to_string()),
        (None, None) => bail!("the scenario names no track"),
    }
}

fn weights_arg(sc: &Scenario) -> String {
    sc.policy
        .as_ref()
        .and_then(|t| t.get("weights"))
        .and_then(|v| v.as_str())
        .unwrap_or("mlp")
        .to_owned()
}

struct Setup {
    scenario_path: PathBuf,
    scenario: Scenario,
    track: Track,
    compute: Option<(f64, f64)>,
    bins: Bins,
    out: PathBuf,
    duration_s: f64,
}

/// What one leg produced.
struct LegResult {
    leg: &'static str,
    dir: PathBuf,
    plant: serde_json::Value,
    guard: serde_json::Value,
    run: ModeRun,
    wall_s: f64,
}

fn run_config(setup: &Setup, leg: &Leg, domain: &Domain, dir: &Path) -> anyhow::Result<RunConfig> {
    let vehicle = setup.scenario.vehicle_params()?;
    let (mut g, _) =
        guard::sim::config::guard_config(&setup.scenario, &vehicle, setup.scenario.guard.as_ref())?;
    g.plan = leg.plan;
    g.delay = leg.delay.to_owned();
    // Live deadlines: the emulated computation time plus room for a loaded machine.
    let queries = if leg.plan == PlanMode::PlanB {
        g.horizon
    } else {
        1
    };
    let (_, max_s) = setup.compute.unwrap_or((0.0, 0.0));
    g.query_deadline_s = (2.0 * max_s / queries as f64 + 0.025).max(g.query_deadline_s);
    g.cycle_deadline_s = (1.5 * max_s + 0.03)
        .max(g.cycle_deadline_s)
        .max(g.query_deadline_s + 0.01);
    g.buffer_history_s = g
        .buffer_history_s
        .max(2.0 * (g.t_a_s + g.stale_state_s + g.cycle_deadline_s));
    // The demo's deadlines are sized for its emulated computation time just above, and its
    // measured results (README) were taken with them as they are: no adaptive tightening.
    g.adaptive_deadlines.enabled = false;
    let mut cfg = RunConfig {
        guard: g,
        ..RunConfig::default()
    };
    cfg.ipc.domain = domain.to_string();
    cfg.ipc.wake = "event".into();
    cfg.policy.primary = Some("mlp".into());
    cfg.run.duration_s = setup.duration_s;
    cfg.run.wait_for_plant_s = 30.0;
    cfg.run.brake_on_exit_s = 20.0;
    cfg.recorder.path = Some(dir.join("guard.dgrec"));
    cfg.validate()?;
    Ok(cfg)
}

fn run_leg(setup: &Setup, leg: &Leg, interrupted: &AtomicBool) -> anyhow::Result<LegResult> {
    let dir = setup.out.join(leg.name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let domain = Domain::unique("demo");
    let cfg = run_config(setup, leg, &domain, &dir)?;
    let cfg_path = dir.join("guard.toml");
    std::fs::write(&cfg_path, cfg.to_toml_string())
        .with_context(|| format!("writing {}", cfg_path.display()))?;
    let s = |v: &str| v.to_owned();
    let started = Instant::now();

    // The plant runs longer than the guard; it is stopped once the guard has stopped the car.
    let plant_s = setup.duration_s + cfg.run.brake_on_exit_s + 60.0;
    let mut plant = Proc::spawn(
        "plant",
        &setup.bins.plant,
        &[
            s("--scenario"),
            setup.scenario_path.display().to_string(),
            s("--domain"),
            domain.to_string(),
            s("--duration-s"),
            format!("{plant_s}"),
            s("--record"),
            dir.join("plant").display().to_string(),
        ],
        &dir.join("plant.json"),
        &dir.join("plant.log"),
    )?;
    let mut policy_args = vec![
        s("serve"),
        s("--name"),
        s("mlp"),
        s("--track"),
        track_arg(&setup.scenario)?,
        s("--weights"),
        weights_arg(&setup.scenario),
        s("--domain"),
        domain.to_string(),
        s("--wake"),
        s("event"),
    ];
    if let Some((lo, hi)) = setup.compute {
        let queries = if leg.plan == PlanMode::PlanB {
            cfg.guard.horizon
        } else {
            1
        } as f64;
        policy_args.extend([
            s("--extra-latency"),
            format!("uniform:{}:{}", lo / queries, hi / queries),
            s("--latency-seed"),
            format!("{}", setup.scenario.seed),
        ]);
    }
    let policy_out = dir.join("policy.out");
    let mut policy = Proc::spawn(
        "policy",
        &setup.bins.policy,
        &policy_args,
        &policy_out,
        &dir.join("policy.log"),
    )?;
    let ready = Instant::now();
    loop {
        if std::fs::read_to_string(&policy_out)
            .unwrap_or_default()
            .contains("READY")
        {
            break;
        }
        if policy.exited().is_some() || ready.elapsed() > Duration::from_secs(30) {
            bail!("the policy did not start:\n{}", policy.log_tail(20));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut guard = Proc::spawn(
        "guard",
        &setup.bins.guard,
        &[
            s("run"),
            s("--config"),
            cfg_path.display().to_string(),
            s("--json"),
            s("--status-every-s"),
            s("1"),
        ],
        &dir.join("guard.json"),
        &dir.join("guard.log"),
    )?;

    let outcome = watch(
        setup,
        leg,
        &domain,
        &mut guard,
        &mut plant,
        &mut policy,
        interrupted,
    );
    let guard_status = guard.stop(Duration::from_secs(10));
    let _ = policy.stop(Duration::from_secs(5));
    let plant_status = plant.stop(Duration::from_secs(10));
    outcome?;
    if !guard_status.is_some_and(|s| s.success()) {
        bail!(
            "the guard failed ({guard_status:?}):\n{}",
            guard.log_tail(30)
        );
    }
    if !plant_status.is_some_and(|s| s.success()) {
        bail!(
            "the plant failed ({plant_status:?}):\n{}",
            plant.log_tail(30)
        );
    }
    let wall_s = started.elapsed().as_secs_f64();
    let read_json = |p: &Path| -> anyhow::Result<serde_json::Value> {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
    };
    let plant_json = read_json(&dir.join("plant").join("summary.json"))?;
    let guard_json = read_json(&dir.join("guard.json"))?;
    let replay = Replay::read(&dir.join("guard.dgrec"))?;
    let csv = dir.join("guard.csv");
    write_csv(
        &replay.records,
        std::fs::File::create(&csv).with_context(|| format!("creating {}", csv.display()))?,
    )
    .with_context(|| format!("writing {}", csv.display()))?;
    let run = mode_run(setup, leg, &dir, &plant_json, &replay)?;
    let _ = ipc_schema::transport::remove_domain_if_unused(&domain);
    Ok(LegResult {
        leg: leg.name,
        dir,
        plant: plant_json,
        guard: guard_json,
        run,
        wall_s,
    })
}

/// Shows progress until the guard exits (or something fails).
fn watch(
    setup: &Setup,
    leg: &Leg,
    domain: &Domain,
    guard: &mut Proc,
    plant: &mut Proc,
    policy: &mut Proc,
    interrupted: &AtomicBool,
) -> anyhow::Result<()> {
    let node = DomainNode::new(domain, "demo")?;
    let states = node.state_subscriber(Wake::BusyPoll)?;
    let telemetry = node.telemetry_subscriber(Wake::BusyPoll)?;
    let bar = ProgressBar::new((setup.duration_s * 10.0).round() as u64);
    bar.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:30}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(leg.name);
    bar.set_message("starting plant, policy and guard ...");
    let mut first_cycle: Option<Instant> = None;
    let mut last_t = None;
    let mut last_state = None;
    let mut off_track_seen = false;
    let limit = Duration::from_secs_f64(setup.duration_s + 90.0);
    let started = Instant::now();
    loop {
        if interrupted.load(Ordering::SeqCst) {
            bar.abandon_with_message("interrupted");
            bail!("interrupted");
        }
        while let Some(t) = telemetry.try_receive()? {
            first_cycle.get_or_insert_with(Instant::now);
            last_t = Some(t);
        }
        if let Some(s) = states.latest()? {
            off_track_seen |= s.flags & ipc_schema::VehicleState::FLAG_OFF_TRACK != 0;
            last_state = Some(s);
        }
        if let (Some(t), Some(s), Some(t0)) = (last_t, last_state, first_cycle) {
            let el = t0.elapsed().as_secs_f64();
            bar.set_position((el.min(setup.duration_s) * 10.0).round() as u64);
            let phase = if el > setup.duration_s {
                "stopping"
            } else {
                "driving"
            };
            bar.set_message(format!(
                "{phase} {:5.1} s  v {:5.1} m/s  {:<12} t_c bound {:5.1} ms  late {:4}  fallbacks {}{}",
                el.min(setup.duration_s),
                s.speed_mps,
                mode_label(t.mode),
                t.tc_estimate_s * 1e3,
                t.late_plans,
                t.fallback_count,
                if off_track_seen { "  OFF TRACK" } else { "" }
            ));
        }
        if let Some(status) = guard.exited() {
            bar.finish_with_message(format!("guard exited ({status})"));
            return Ok(());
        }
        if let Some(status) = plant.exited() {
            bar.abandon_with_message("plant exited early");
            bail!("the plant exited early ({status}):\n{}", plant.log_tail(20));
        }
        if let Some(status) = policy.exited() {
            bar.abandon_with_message("policy exited early");
            bail!(
                "the policy exited early ({status}):\n{}",
                policy.log_tail(20)
            );
        }
        if started.elapsed() > limit {
            bar.abandon_with_message("timed out");
            bail!("the guard did not finish in time:\n{}", guard.log_tail(20));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn mode_label(m: u32) -> &'static str {
    match GuardMode::from_u32(m) {
        Some(GuardMode::Primary) => "primary",
        Some(GuardMode::Backup) => "backup",
        Some(GuardMode::MinimumRisk) => "minimum-risk",
        Some(GuardMode::Passthrough) => "passthrough",
        None => "?",
    }
}

fn num(v: &serde_json::Value, k: &str) -> f64 {
    v.get(k).and_then(|x| x.as_f64()).unwrap_or(f64::NAN)
}

fn int(v: &serde_json::Value, k: &str) -> u64 {
    v.get(k).and_then(|x| x.as_u64()).unwrap_or(0)
}

/// The plant's CSV and the guard's record as a `guard sim` run, for its plots.
fn mode_run(
    setup: &Setup,
    leg: &Leg,
    dir: &Path,
    plant: &serde_json::Value,
    replay: &Replay,
) -> anyhow::Result<ModeRun> {
    let path = dir.join("plant").join("plant.csv");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .context("empty plant CSV")?
        .split(',')
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column {name}", path.display()))
    };
    let (ct, cx, cy, cs, ce, cslip, cv, cdelta) = (
        col("time_s")?,
        col("x_m")?,
        col("y_m")?,
        col("s_m")?,
        col("lateral_error_m")?,
        col("slip_angle_rad")?,
        col("speed_mps")?,
        col("steering_actual_rad")?,
    );
    let mut trace = Vec::new();
    let mut distance = 0.0;
    let mut prev_s: Option<f64> = None;
    let mut prev_delta: Option<(f64, f64)> = None;
    let mut effort = (0.0, 0usize);
    for line in lines {
        let f: Vec<f64> = line
            .split(',')
            .map(|v| v.parse().unwrap_or(f64::NAN))
            .collect();
        if f.len() < header.len() {
            continue;
        }
        if let Some(p) = prev_s {
            distance += setup.track.signed_s_difference_m(p, f[cs]);
        }
        prev_s = Some(f[cs]);
        if let Some((t0, d0)) = prev_delta {
            let dt = f[ct] - t0;
            if dt > 0.0 {
                let rate = (f[cdelta] - d0) / dt;
                effort.0 += rate * rate;
                effort.1 += 1;
            }
        }
        prev_delta = Some((f[ct], f[cdelta]));
        trace.push(TraceSample {
            time_s: f[ct],
            x_m: f[cx],
            y_m: f[cy],
            distance_m: distance,
            lateral_error_m: f[ce],
            slip_angle_rad: f[cslip],
            speed_mps: f[cv],
            steering_actual_rad: f[cdelta],
        });
    }
    let t0 = replay.records.first().map_or(0, |r| r.state_stamp_ns);
    let cycles: Vec<CycleSample> = replay
        .records
        .iter()
        .filter(|r| r.tc_measured_s.is_finite())
        .map(|r| CycleSample {
            time_s: r.state_stamp_ns.saturating_sub(t0) as f64 * 1e-9,
            tc_measured_s: r.tc_measured_s,
            tc_estimate_s: if leg.delay == "none" {
                f64::NAN
            } else {
                r.tc_estimate_s
            },
            late: r.late,
        })
        .collect();
    let s = guard::recorder::Summary::of(replay);
    let laps = int(plant, "laps_completed") as u32;
    let off = int(plant, "off_track_events") as u32;
    let loc = int(plant, "loss_of_control_events") as u32;
    let mean_tc = {
        let v: Vec<f64> = cycles.iter().map(|c| c.tc_measured_s).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let summary = ModeSummary {
        mode: leg.mode,
        laps,
        off_track_events: off,
        loss_of_control_events: loc,
        rms_lateral_error_m: num(plant, "rms_lateral_error_m"),
        max_lateral_error_m: num(plant, "max_abs_lateral_error_m"),
        max_slip_angle_rad: num(plant, "max_abs_slip_angle_rad"),
        max_kinematic_lateral_accel_mps2: f64::NAN,
        in_tube_rate: None,
        in_tube_checks: None,
        steering_effort_radps: (effort.0 / effort.1.max(1) as f64).sqrt(),
        late_plans: Some(s.late_plans),
        cycles: s.cycles as u64,
        plans_written: None,
        qp_paths: None,
        envelope_clamps: Some(s.clamped_commands),
        minimum_risk_ticks: None,
        mean_compute_s: mean_tc,
        max_compute_s: s.tc_max_s,
        mean_tc_estimate_s: None,
        tc_coverage: Some(s.tc_coverage),
        duration_s: num(plant, "duration_s"),
        distance_m: distance,
        mean_speed_mps: distance / num(plant, "duration_s").max(1e-9),
        max_speed_mps: trace.iter().map(|t| t.speed_mps).fold(0.0, f64::max),
        lap_times_s: Vec::new(),
        end: if loc > 0 {
            EndReason::LossOfControl
        } else {
            EndReason::Completed
        },
        first_failure: None,
        success: off == 0 && loc == 0,
        faults: Vec::new(),
        stopped_on_track: None,
        stop_time_s: None,
        max_lateral_error_after_fault_m: None,
        speed_at_fault_mps: None,
        lateral_accel_at_fault_mps2: None,
        reaction_s: None,
        recovered_s: None,
        world: None,
    };
    Ok(ModeRun {
        summary,
        trace,
        cycles,
        events: Vec::new(),
        csv: None,
        clearance: Vec::new(),
        regions: Vec::new(),
    })
}

/// The runs, in order: the policy alone first (unless skipped), so the failure is seen before
/// the guard's answer to it.
fn demo_legs(guarded_only: bool) -> Vec<Leg> {
    let unguarded = Leg {
        name: "unguarded",
        mode: Mode::Unguarded,
        plan: PlanMode::Passthrough,
        delay: "none",
    };
    let guarded = Leg {
        name: "guarded",
        mode: Mode::Influence,
        plan: PlanMode::PlanB,
        delay: "influence",
    };
    if guarded_only {
        vec![guarded]
    } else {
        vec![unguarded, guarded]
    }
}

/// The plant's first off-track or loss-of-control event: `(kind, plant time s, s_m)`.
fn first_failure(plant: &serde_json::Value) -> Option<(String, f64, f64)> {
    plant["events"].as_array()?.iter().find_map(|e| {
        let kind = e["kind"].as_str()?;
        matches!(kind, "off_track" | "loss_of_control").then(|| {
            (
                kind.replace('_', " "),
                e["time_ns"].as_u64().unwrap_or(0) as f64 * 1e-9,
                num(e, "s_m"),
            )
        })
    })
}

fn print_result(results: &[LegResult], plots: &[PathBuf], out: &Path) {
    println!();
    println!("live closed-track run (real processes over iceoryx2; plant time):");
    println!(
        "  {:<11} {:>6} {:>9} {:>9} {:>10} {:>10} {:>10} {:>9} {:>10} {:>8} {:>9}",
        "run",
        "laps",
        "off-track",
        "loss-ctl",
        "rms e (m)",
        "max e (m)",
        "driven (m)",
        "fallback",
        "t_c med ms",
        "late",
        "wall (s)"
    );
    for r in results {
        let g = &r.guard;
        println!(
            "  {:<11} {:>6} {:>9} {:>9} {:>10.3} {:>10.3} {:>10.0} {:>9} {:>10.2} {:>8} {:>9.1}",
            r.leg,
            int(&r.plant, "laps_completed"),
            int(&r.plant, "off_track_events"),
            int(&r.plant, "loss_of_control_events"),
            num(&r.plant, "rms_lateral_error_m"),
            num(&r.plant, "max_abs_lateral_error_m"),
            r.run.summary.distance_m,
            int(g, "fallbacks"),
            num(g, "tc_median_s") * 1e3,
            int(g, "late_plans"),
            r.wall_s,
        );
    }
    for r in results {
        let g = &r.guard;
        let pre = &g["precompensator"];
        let verdict = match first_failure(&r.plant) {
            Some((kind, t_s, s_m)) => format!(
                "LOST: {kind} at plant time {t_s:.1} s, {s_m:.0} m along the track, after {:.0} m of driving",
                r.run.summary.distance_m.min(
                    r.run
                        .trace
                        .iter()
                        .find(|p| p.time_s >= t_s)
                        .map_or(f64::INFINITY, |p| p.distance_m)
                )
            ),
            None if r.run.summary.success => format!(
                "kept control: no off-track, no loss of control over {:.0} m",
                r.run.summary.distance_m
            ),
            None => "LOST: left the track or lost control".to_owned(),
        };
        println!();
        println!("{}: {verdict}", r.leg);
        println!(
            "  guard: {} cycles, {} fallbacks, final mode {}, t_c median {:.2} ms / p99 {:.2} ms, {} late plans, {} commands clamped",
            int(g, "cycles"),
            int(g, "fallbacks"),
            g["final_mode"].as_str().unwrap_or("?"),
            num(g, "tc_median_s") * 1e3,
            num(g, "tc_p99_s") * 1e3,
            int(g, "late_plans"),
            int(g, "clamped_commands"),
        );
        println!(
            "  pre-compensator: {} commands sent, {} ticks missed, {} send errors; guard peak resident memory {:.1} MB",
            int(pre, "commands_sent"),
            int(pre, "missed_ticks"),
            int(pre, "sink_errors"),
            num(g, "peak_rss_mb"),
        );
        println!("  files: {}", r.dir.display());
        println!("    plant/plant.csv, plant/summary.json   the plant's account");
        println!(
            "    guard.dgrec, guard.csv                 the flight record (`guard replay {}`)",
            r.dir.join("guard.dgrec").display()
        );
        println!("    guard.toml, *.log                      the guard's configuration, the processes' logs");
    }
    println!();
    println!("plots:");
    for p in plots {
        println!("  {}", p.display());
    }
    println!("(everything under {})", out.display());
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.duration_s.is_finite() && args.duration_s > 0.0 && args.duration_s <= 3600.0) {
        bail!("--duration-s must be in (0, 3600], got {}", args.duration_s);
    }
    let bins = find_bins(&args)?;
    let out = match &args.out {
        Some(o) => o.clone(),
        None => bins
            .guard
            .parent()
            .and_then(Path::parent)
            .map(|t| t.join("demo"))
            .context("cannot derive the output directory; pass --out")?,
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let scenario_path = match &args.scenario {
        Some(p) => p.clone(),
        None => {
            let p = out.join("demo.toml");
            std::fs::write(&p, DEMO_SCENARIO)
                .with_context(|| format!("writing {}", p.display()))?;
            p
        }
    };
    let scenario = Scenario::load(&scenario_path)
        .with_context(|| format!("loading scenario {}", scenario_path.display()))?;
    let track = scenario.load_track()?;
    let compute = compute_range(&args.compute_s, &scenario)?;
    let setup = Setup {
        scenario_path,
        track,
        compute,
        bins,
        out: out.clone(),
        duration_s: args.duration_s,
        scenario,
    };
    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let i = interrupted.clone();
        ctrlc::set_handler(move || i.store(true, Ordering::SeqCst))
            .context("installing the SIGINT/SIGTERM handler")?;
    }
    println!(
        "delayguard demo: {} ({}), {} s of driving per run; computation time {}; output {}",
        setup.scenario.name.as_deref().unwrap_or("scenario"),
        setup.scenario_path.display(),
        args.duration_s,
        match setup.compute {
            Some((a, b)) => format!(
                "{:.0}-{:.0} ms per cycle (emulated by the policy)",
                a * 1e3,
                b * 1e3
            ),
            None => "the machine's own".into(),
        },
        out.display()
    );
    let legs = demo_legs(args.guarded_only);
    // Every run's configuration is checked before the first one starts.
    for leg in &legs {
        run_config(&setup, leg, &Domain::unique("demo"), &out)
            .with_context(|| format!("the {} run's guard configuration", leg.name))?;
    }
    let mut results = Vec::new();
    for leg in &legs {
        results.push(run_leg(&setup, leg, &interrupted)?);
    }
    super::register_plot_font()?;
    let runs: Vec<ModeRun> = results.iter().map(|r| r.run.clone()).collect();
    let plots = write_plots(&out.join("plots"), &setup.track, &runs)?;
    print_result(&results, &plots, &out);
    std::io::stdout().flush().ok();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_baseline_runs_first_unless_skipped() {
        let names = |v: Vec<Leg>| v.iter().map(|l| l.name).collect::<Vec<_>>();
        assert_eq!(names(demo_legs(false)), ["unguarded", "guarded"]);
        assert_eq!(names(demo_legs(true)), ["guarded"]);
    }

    #[test]
    fn the_first_failure_is_the_first_off_track_or_loss_of_control_event() {
        let plant = serde_json::json!({"events": [
            {"time_ns": 1_000_000_000u64, "kind": "lap_completed", "lap": 1, "lap_time_s": 1.0},
            {"time_ns": 12_500_000_000u64, "kind": "loss_of_control", "s_m": 905.0,
             "slip_angle_rad": 0.3, "heading_error_rad": 0.2},
            {"time_ns": 13_000_000_000u64, "kind": "off_track", "s_m": 920.0, "lateral_error_m": 6.0},
        ]});
        let (kind, t_s, s_m) = first_failure(&plant).unwrap();
        assert_eq!(kind, "loss of control");
        assert!((t_s - 12.5).abs() < 1e-12 && s_m == 905.0);
        assert!(first_failure(&serde_json::json!({"events": []})).is_none());
        assert!(first_failure(&serde_json::json!({})).is_none());
    }
}
