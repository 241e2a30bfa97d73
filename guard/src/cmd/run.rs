//! `guard run --config FILE`: the live guard between a plant and a policy, over iceoryx2.
//!
//! The config format is `guard/config/default.toml` (every key documented there). A few keys
//! can be overridden on the command line, so one file serves several runs. SIGINT or SIGTERM
//! ends the run cleanly: the guard stops planning, the pre-compensator plays out the buffer and
//! brakes (`run.brake_on_exit_s`), the flight record is flushed, and the summary is printed. A
//! second signal exits at once.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Arc;

use anyhow::Context;
use guard::config::RunConfig;
use guard::live::{LiveGuard, RunSummary, StopReason};
use ipc_schema::GuardMode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The TOML configuration (see guard/config/default.toml).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Override `ipc.domain`.
    #[arg(long, value_name = "NAME")]
    pub domain: Option<String>,
    /// Override `policy.primary`.
    #[arg(long, value_name = "NAME")]
    pub primary: Option<String>,
    /// Override `policy.backup`.
    #[arg(long, value_name = "NAME")]
    pub backup: Option<String>,
    /// Override `run.duration_s` (0: until SIGINT/SIGTERM).
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
    /// Override `recorder.path`.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Override `guard.delay` (e.g. influence, constant:0.2, none).
    #[arg(long, value_name = "SPEC")]
    pub delay: Option<String>,
    /// Override `guard.plan` (b, passthrough, or a: the tube MPC, no policy process).
    #[arg(long, value_name = "b|passthrough|a")]
    pub plan: Option<String>,
    /// A status line on stderr every this many seconds (0: none).
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub status_every_s: f64,
    /// Print the end-of-run summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The file with the command-line overrides applied, validated.
pub fn load_config(args: &Args) -> anyhow::Result<RunConfig> {
    let mut cfg = RunConfig::load(&args.config)?;
    if let Some(d) = &args.domain {
        cfg.ipc.domain = d.clone();
    }
    if let Some(p) = &args.primary {
        cfg.policy.primary = Some(p.clone());
    }
    if let Some(b) = &args.backup {
        cfg.policy.backup = Some(b.clone());
    }
    if let Some(d) = args.duration_s {
        cfg.run.duration_s = d;
    }
    if let Some(r) = &args.record {
        cfg.recorder.path = Some(r.clone());
    }
    if let Some(d) = &args.delay {
        cfg.guard.delay = d.clone();
    }
    if let Some(p) = &args.plan {
        cfg.guard.plan = match p.as_str() {
            "b" => guard::core::PlanMode::PlanB,
            "passthrough" => guard::core::PlanMode::Passthrough,
            "a" => guard::core::PlanMode::PlanA,
            other => anyhow::bail!("--plan {other:?}: use \"b\", \"passthrough\" or \"a\""),
        };
    }
    cfg.validate()
        .with_context(|| format!("{} with the command-line overrides", args.config.display()))?;
    Ok(cfg)
}

/// SIGINT/SIGTERM set the flag; a second one exits at once.
pub fn install_signal_handler() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let count = AtomicU32::new(0);
    let s = stop.clone();
    ctrlc::set_handler(move || {
        if count.fetch_add(1, Ordering::SeqCst) > 0 {
            eprintln!("guard: second signal, exiting now");
            std::process::exit(130);
        }
        s.store(true, Ordering::SeqCst);
    })
    .context("installing the SIGINT/SIGTERM handler")?;
    Ok(stop)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.status_every_s.is_finite() && args.status_every_s >= 0.0) {
        anyhow::bail!(
            "--status-every-s must be a number >= 0, got {}",
            args.status_every_s
        );
    }
    let cfg = load_config(&args)?;
    let stop = install_signal_handler()?;
    eprintln!(
        "guard: domain {}, primary {:?}, backup {:?}, plan {:?}, delay {}, dt {} s, N {}",
        cfg.ipc.domain,
        if cfg.guard.plan == guard::core::PlanMode::PlanA {
            "none (plan a)"
        } else {
            cfg.policy.primary_name()
        },
        cfg.policy.backup,
        cfg.guard.plan,
        cfg.guard.delay,
        cfg.guard.dt_s,
        cfg.guard.horizon
    );
    let domain = cfg.domain()?;
    let guard = match LiveGuard::start(cfg, &stop) {
        Ok(g) => g,
        Err(e) => {
            // Leave nothing behind in the domain (other processes' files stay: they are live).
            guard::live::release_domain(&domain);
            let _ = ipc_schema::transport::remove_domain_if_unused(&domain);
            return Err(anyhow::Error::new(e).context("starting the guard"));
        }
    };
    eprintln!("guard: running (SIGINT or SIGTERM to stop)");
    let every = args.status_every_s;
    let mut next_status = every;
    let summary = guard.run(&stop, |v| {
        if every > 0.0 && v.elapsed_s >= next_status {
            next_status += every;
            let t = &v.report.telemetry;
            eprintln!(
                "guard: t {:6.1} s  cycle {:6}  {:?} ({})  v {:5.1} m/s  t_c {:5.2} ms  t̂_c {:5.2} ms  late {}  fallbacks {}  ticks {} (missed {})",
                v.elapsed_s,
                t.cycle_id,
                v.report.mode,
                t.active_policy_name(),
                v.state.speed_mps,
                v.report.tc_measured_s * 1e3,
                t.tc_estimate_s * 1e3,
                t.late_plans,
                t.fallback_count,
                v.ticks.ticks,
                v.ticks.missed_ticks,
            );
        }
    })?;
    // The guard's ports are gone; if it was the last process of the domain, leave nothing.
    if let Err(e) = ipc_schema::transport::remove_domain_if_unused(&domain) {
        tracing::warn!(error = %e, "could not check the domain for removal");
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary_json(&summary))?);
    } else {
        print_summary(&summary);
    }
    if summary.reason == StopReason::PlantLost {
        return Err(super::Exit {
            code: guard::live::service::EXIT_PLANT_LOST,
            message: format!(
                "the plant is lost: no new state for run.plant_timeout_s = {} s (set run.on_plant_lost = \"wait\" to keep waiting)",
                summary.plant_timeout_s
            ),
        }
        .into());
    }
    Ok(())
}

fn mode_name(m: GuardMode) -> &'static str {
    match m {
        GuardMode::Primary => "primary",
        GuardMode::Backup => "backup",
        GuardMode::MinimumRisk => "minimum_risk",
        GuardMode::Passthrough => "passthrough",
    }
}

/// A `kB` field of `/proc/self/status` (e.g. `VmHWM`, the peak resident set), in MB.
fn proc_status_mb(field: &str) -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// The summary as JSON (the demo and the end-to-end tests read it).
pub fn summary_json(s: &RunSummary) -> serde_json::Value {
    serde_json::json!({
        "peak_rss_mb": proc_status_mb("VmHWM:"),
        "reason": match s.reason {
            StopReason::Requested => "signal",
            StopReason::Duration => "duration",
            StopReason::PlantLost => "plant_lost",
        },
        "clock_resyncs": s.clock_resyncs,
        "plant_lost": s.plant_lost,
        "state_faults": {
            "invalid": s.state_faults.invalid,
            "epoch_changes": s.state_faults.epoch_changes,
            "future": s.state_faults.future,
            "implausible": s.state_faults.implausible,
            "stale": s.state_faults.stale,
        },
        "cycles": s.cycles,
        "fallbacks": s.fallbacks,
        "final_mode": mode_name(s.final_mode),
        "primary_policy": s.primary_policy,
        "late_plans": s.late_plans,
        "clamped_commands": s.clamped_commands,
        "qp_failures": s.qp_failures,
        "overrun_cycles": s.overrun_cycles,
        "tc_median_s": s.tc_median_s,
        "tc_p99_s": s.tc_p99_s,
        "final_speed_mps": s.final_speed_mps,
        "primary_answer": {
            "queries": s.primary_answer.queries,
            "timeouts": s.primary_answer.timeouts,
            "max_round_trip_s": s.primary_answer.max_s,
            "bound_s": s.primary_answer.bound_s,
            "query_deadline_s": s.primary_answer.query_deadline_s,
            "cycle_deadline_s": s.primary_answer.cycle_deadline_s,
        },
        "control_requests": s.control_requests,
        "precompensator": {
            "ticks": s.ticks.ticks,
            "commands_sent": s.ticks.commands_sent,
            "clamped": s.ticks.clamped,
            "non_finite": s.ticks.non_finite,
            "missed_ticks": s.ticks.missed_ticks,
            "sink_errors": s.ticks.sink_errors,
            "minimum_risk_ticks": s.ticks.minimum_risk_ticks,
        },
        "record": s.record.as_ref().map(|(p, n)| serde_json::json!({"path": p, "cycles": n})),
    })
}

fn print_summary(s: &RunSummary) {
    println!("guard run ended ({:?})", s.reason);
    println!(
        "  cycles {}, fallbacks {}, final mode {}, primary {:?}",
        s.cycles,
        s.fallbacks,
        mode_name(s.final_mode),
        s.primary_policy
    );
    println!(
        "  t_c median {:.3} ms, p99 {:.3} ms; late plans {}; clamped {}; QP failures {}; overrun cycles {}",
        s.tc_median_s * 1e3,
        s.tc_p99_s * 1e3,
        s.late_plans,
        s.clamped_commands,
        s.qp_failures,
        s.overrun_cycles
    );
    let a = &s.primary_answer;
    println!(
        "  primary's answer time: {} queries, {} timed out, slowest {:.3} ms, bound {:.3} ms; deadlines in force {:.2} ms per query, {:.2} ms per cycle",
        a.queries,
        a.timeouts,
        a.max_s * 1e3,
        a.bound_s * 1e3,
        a.query_deadline_s * 1e3,
        a.cycle_deadline_s * 1e3
    );
    let f = &s.state_faults;
    if f.invalid + f.epoch_changes + f.future + f.implausible + f.stale + s.clock_resyncs > 0 {
        println!(
            "  refused plant states: {} stale, {} not finite, {} epoch changes, {} stamped in the future, {} implausible; clock resynchronised {} times",
            f.stale, f.invalid, f.epoch_changes, f.future, f.implausible, s.clock_resyncs
        );
    }
    println!(
        "  pre-compensator: {} ticks, {} commands sent, {} missed, {} non-finite replaced, {} send errors",
        s.ticks.ticks, s.ticks.commands_sent, s.ticks.missed_ticks, s.ticks.non_finite, s.ticks.sink_errors
    );
    if let Some((p, n)) = &s.record {
        println!(
            "  flight record: {} ({n} cycles; `guard replay {}`)",
            p.display(),
            p.display()
        );
    }
}
