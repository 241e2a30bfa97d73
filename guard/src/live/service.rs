//! The live guard: the core in front of real processes over iceoryx2.
//!
//! ```text
//!  main thread (planner)                                  pre-compensator thread
//!  every dt_s on the plant clock:                         every 1/rate_hz:
//!    latest plant state (latest-value subscriber)           command of the current slot
//!    GuardCore::cycle (shift, rollouts over IPC, QP)   ──▶   through the envelope
//!    telemetry, flight record                               published on plant/command
//!  between cycles: control requests (swap at a
//!  cycle boundary), sleeping on the control event
//! ```
//!
//! Start-up: take the command service's only publisher (so nobody else can command the plant),
//! wait for the plant's first state (it sets the clock), wait for the primary to pass a health
//! probe (or time out: the watchdog then holds the minimum-risk manoeuvre until it answers),
//! start the pre-compensator, then plan. At the end (a stop request or the configured
//! duration) the guard brings the car to a controlled stop: it keeps planning with the
//! policies' steering but brakes at `guard.minimum_risk.safe_brake_mps2` instead of their acceleration, until
//! the car stands or `run.brake_on_exit_s` has passed (control requests other than `GetStatus`
//! are refused meanwhile); then it stops the pre-compensator (the plant's own timeout brakes
//! whatever is left).
//!
//! # What cannot stop the loop (issue 9, items 2 and 3)
//!
//! - Cycles are paced on the local monotonic clock, never on the plant clock, and no wait is
//!   longer than one period: a plant clock that stands still or jumps changes what is planned,
//!   never whether cycles happen, and a stop request is seen within one cycle.
//! - The plant clock resynchronises on a plant restart or a persistent jump of the plant's
//!   time ([`super::plant_clock`]); the loop then moves the core's buffer with it
//!   ([`GuardCore::rebase_time`]), logs it, and flags it in telemetry (`FAULT_CLOCK_RESYNC`) and
//!   the flight record. The core refuses the states that do not fit (`guard::state_check`).
//! - **A dead plant is an alarm.** No new state for `run.plant_timeout_s`: the plant is lost
//!   (`FAULT_PLANT_LOST` in telemetry, a `plant lost` fault and event in the flight record, an
//!   error in the log). With `run.on_plant_lost = "exit"` (the default) the run ends at once
//!   with [`StopReason::PlantLost`] (`guard run` exits with [`EXIT_PLANT_LOST`]); with `"wait"`
//!   the guard keeps cycling in the minimum-risk manoeuvre until the plant is back. A stop
//!   request while the plant is lost ends the run without waiting out `brake_on_exit_s`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ipc_schema::transport::{
    ControlServer, StateSubscriber, TelemetryPublisher, TransportError, Wake,
};
use ipc_schema::{Domain, GuardMode, GuardTelemetry, VehicleState};

use super::command_sink::IpcCommandSink;
use super::control::{self, Connector};
use super::plant_clock::{ClockEvent, PlantClock};
use super::policy_client::IpcPolicy;
use super::ports;
use crate::clock::{Clock, MonotonicClock};
use crate::config::{ConfigError, OnPlantLost, RunConfig};
use crate::core::{CycleReport, GuardCore, PlanMode};
use crate::plan_a::planner::PlanA;
use crate::planner::NoPolicy;
use crate::policy::Policy;
use crate::precompensator::{
    self, PrecompensatorHandle, SinkError, SpawnError, TickStats, TickTiming,
};
use crate::recorder::{CycleRecord, RecordHeader, Recorder, RecorderError};

/// Why the live guard could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("guard core: {0}")]
    Core(#[from] crate::core::ConfigError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(
        "no plant state on {service} within {waited_s} s: is the plant running in domain {domain}?"
    )]
    NoPlant {
        service: String,
        domain: String,
        waited_s: f64,
    },
    #[error("pre-compensator: {0}")]
    Precompensator(#[from] SpawnError),
    #[error("stopped by a signal while starting")]
    Interrupted,
    #[error(transparent)]
    Recorder(#[from] RecorderError),
    #[error("plan A: {0}")]
    PlanA(#[from] crate::plan_a::planner::PlanASetupError),
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The stop flag was set (SIGINT, SIGTERM, or the caller).
    Requested,
    /// `run.duration_s` elapsed.
    Duration,
    /// No new plant state for `run.plant_timeout_s` (and `run.on_plant_lost = "exit"`).
    PlantLost,
}

/// `guard run`'s exit status when the run ended because the plant was lost.
pub const EXIT_PLANT_LOST: u8 = 3;

/// A finished run.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub reason: StopReason,
    pub cycles: u64,
    pub fallbacks: u32,
    pub final_mode: GuardMode,
    pub primary_policy: String,
    pub late_plans: u64,
    pub clamped_commands: u64,
    pub qp_failures: u64,
    /// Pre-compensator counters at the end (after the exit braking).
    pub ticks: TickStats,
    /// Cycles that started more than one period late (the planner was starved).
    pub overrun_cycles: u64,
    pub tc_median_s: f64,
    pub tc_p99_s: f64,
    /// Speed of the last state seen.
    pub final_speed_mps: f64,
    pub control_requests: u64,
    /// Times the plant clock resynchronised on a new plant timebase.
    pub clock_resyncs: u64,
    /// Times the plant was lost (no new state for `run.plant_timeout_s`).
    pub plant_lost: u64,
    /// `run.plant_timeout_s`.
    pub plant_timeout_s: f64,
    /// Refused plant states, by kind.
    pub state_faults: crate::state_check::StateCheckCounters,
    /// The primary's answer time and the deadlines in force for it at the end
    /// ([`crate::answer_time`]).
    pub primary_answer: AnswerSummary,
    pub record: Option<(std::path::PathBuf, u64)>,
}

/// A policy's measured answer time and its deadlines (since it became the primary).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnswerSummary {
    /// Round trips observed (health probes included).
    pub queries: u64,
    /// Of them, timed out.
    pub timeouts: u64,
    /// The slowest round trip, s.
    pub max_s: f64,
    /// The learned bound, s (NaN while warming up).
    pub bound_s: f64,
    pub query_deadline_s: f64,
    pub cycle_deadline_s: f64,
}

impl AnswerSummary {
    pub fn of(core: &GuardCore) -> Self {
        let t = core.primary_answer_time();
        let d = core.primary_deadlines();
        Self {
            queries: t.observations(),
            timeouts: t.timeouts(),
            max_s: t.max_s(),
            bound_s: d.bound_s.unwrap_or(f64::NAN),
            query_deadline_s: d.query_s,
            cycle_deadline_s: d.cycle_s,
        }
    }
}

/// What an observer sees after each cycle.
#[derive(Debug)]
pub struct CycleView<'a> {
    pub report: &'a CycleReport,
    pub state: &'a VehicleState,
    pub ticks: TickStats,
    /// Seconds since planning started (local clock).
    pub elapsed_s: f64,
}

struct IpcConnector {
    domain: Domain,
    wake: Wake,
}

impl Connector for IpcConnector {
    fn connect(&mut self, name: &str) -> Result<Box<dyn Policy>, String> {
        IpcPolicy::connect(&self.domain, name, self.wake)
            .map(|p| Box::new(p) as Box<dyn Policy>)
            .map_err(|e| e.to_string())
    }
}

/// The running guard. Build it with [`LiveGuard::start`], drive it with [`LiveGuard::run`].
pub struct LiveGuard {
    cfg: RunConfig,
    domain: Domain,
    core: GuardCore,
    clock: PlantClock<MonotonicClock>,
    state_sub: StateSubscriber,
    telemetry: TelemetryPublisher,
    control: ControlServer,
    connector: IpcConnector,
    pre: Option<PrecompensatorHandle>,
    recorder: Option<Recorder>,
    latest: VehicleState,
    resyncs: u64,
}

impl LiveGuard {
    /// Connects to the plant and the primary policy and starts the pre-compensator. Returns
    /// early (with an error) if `stop` is set while waiting.
    pub fn start(cfg: RunConfig, stop: &AtomicBool) -> Result<Self, LiveError> {
        cfg.validate()?;
        // Plan A's reference, obstacles and tube table first: a bad path fails before any IPC.
        let plan_a = match cfg.guard.plan {
            PlanMode::PlanA => Some(PlanA::from_config(&cfg.guard, None, None)?),
            _ => None,
        };
        let domain = cfg.domain()?;
        let wake = cfg.wake()?;
        let report = ports::with_node(&domain, |n| n.cleanup_dead_nodes())?;
        if report.dead > 0 {
            tracing::info!(
                dead = report.dead,
                cleaned = report.cleaned,
                "removed stale nodes"
            );
        }

        // Claim the plant's command input first: refuse to start if someone else holds it,
        // and hold it while waiting for the plant. The claim moves to the pre-compensator
        // thread below (iceoryx2 ports cannot cross threads).
        let claim = ports::next_key();
        ports::open_command_publisher(claim, &domain)?;
        let release_claim = Claim(claim);

        let (state_sub, telemetry, control) = ports::with_node(&domain, |n| {
            Ok((
                n.state_subscriber(Wake::BusyPoll)?,
                n.telemetry_publisher()?,
                n.control_server(Wake::Event)?,
            ))
        })?;
        let connector = IpcConnector {
            domain: domain.clone(),
            wake,
        };
        let core = if let Some(planner) = plan_a {
            // The tube MPC is the controller: no policy process (the config refuses one).
            GuardCore::with_planner(
                cfg.guard.clone(),
                Box::new(planner),
                Box::new(NoPolicy),
                None,
            )?
        } else {
            let primary = IpcPolicy::connect(&domain, cfg.policy.primary_name(), wake)?;
            let backup = match &cfg.policy.backup {
                Some(b) => Some(Box::new(IpcPolicy::connect(&domain, b, wake)?) as Box<dyn Policy>),
                None => None,
            };
            GuardCore::new(cfg.guard.clone(), Box::new(primary), backup)?
        };
        // Samples ahead of the clock by more than the core's future tolerance are not used,
        // and samples as far behind as a stale state are followed after one window.
        let clock = PlantClock::with_tolerances(
            MonotonicClock::new(),
            cfg.run.clock_window_s,
            cfg.guard.state_check.future_tolerance_s,
            cfg.guard.stale_state_s,
        );

        // The first state sets the clock.
        let service = domain.services().plant_state();
        let waited = Instant::now();
        let first = loop {
            if let Some(s) = state_sub.latest()? {
                break s;
            }
            if stop.load(Ordering::Acquire) {
                return Err(LiveError::Interrupted);
            }
            if waited.elapsed().as_secs_f64() > cfg.run.wait_for_plant_s {
                return Err(LiveError::NoPlant {
                    service,
                    domain: domain.to_string(),
                    waited_s: cfg.run.wait_for_plant_s,
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        clock.observe_state(first.stamp_ns, first.seq);
        tracing::info!(stamp_ns = first.stamp_ns, "plant found; clock set");

        let mut guard = Self {
            recorder: match &cfg.recorder.path {
                Some(p) => Some(Recorder::create(
                    p,
                    &RecordHeader::new(domain.as_str(), cfg.to_toml_string()),
                )?),
                None => None,
            },
            cfg,
            domain,
            core,
            clock,
            state_sub,
            telemetry,
            control,
            connector,
            pre: None,
            latest: first,
            resyncs: 0,
        };
        if guard.core.plan_mode() != PlanMode::PlanA {
            guard.wait_for_primary(stop)?;
        }

        drop(release_claim);
        let domain = guard.domain.clone();
        let pre = precompensator::spawn_with(
            guard.core.shared_plan(),
            guard.core.config().envelope_limits(),
            move || IpcCommandSink::open(&domain).map_err(|e| SinkError(e.to_string())),
            guard.clock.clone(),
            TickTiming {
                period_ns: guard.cfg.tick_period_ns(),
                spin_ns: (guard.cfg.precompensator.spin_us * 1e3) as u64,
            },
        )?;
        guard.pre = Some(pre);
        Ok(guard)
    }

    fn wait_for_primary(&mut self, stop: &AtomicBool) -> Result<(), LiveError> {
        let started = Instant::now();
        let mut last_fault = None;
        while started.elapsed().as_secs_f64() <= self.cfg.policy.wait_for_primary_s
            && !stop.load(Ordering::Acquire)
        {
            self.take_latest_state(&mut None)?;
            let state = self.latest;
            match self.probe_primary(&state) {
                Ok(()) => {
                    tracing::info!(policy = %self.cfg.policy.primary_name(), "primary answers");
                    return Ok(());
                }
                Err(f) => last_fault = Some(f),
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        if stop.load(Ordering::Acquire) {
            return Err(LiveError::Interrupted);
        }
        tracing::warn!(
            policy = %self.cfg.policy.primary_name(),
            fault = last_fault.as_deref().unwrap_or("none"),
            "primary did not answer at start-up; planning anyway (the watchdog falls back)"
        );
        Ok(())
    }

    /// One health query of the primary through a fresh client (the core's own client is used
    /// for planning only).
    fn probe_primary(&mut self, state: &VehicleState) -> Result<(), String> {
        let mut p = self.connector.connect(self.cfg.policy.primary_name())?;
        self.core
            .check_policy(&mut *p, state, &self.clock)
            .map(|_| ())
            .map_err(|f| f.to_string())
    }

    /// Takes the newest plant state, if a new one came; feeds the clock and follows a
    /// resynchronisation (the event goes to `event` for the flight record).
    fn take_latest_state(&mut self, event: &mut Option<String>) -> Result<Fresh, LiveError> {
        let Some(s) = self.state_sub.latest()? else {
            return Ok(Fresh::No);
        };
        let e = self.clock.observe_state(s.stamp_ns, s.seq);
        self.latest = s;
        match e {
            ClockEvent::Resynced { shift_ns, cause } => {
                self.core.rebase_time(shift_ns);
                self.resyncs += 1;
                let line = format!(
                    "clock resynchronised: {cause}, plant time moved {:+.3} s",
                    shift_ns as f64 * 1e-9
                );
                tracing::warn!(seq = s.seq, stamp_ns = s.stamp_ns, "{line}");
                append(event, line);
                Ok(Fresh::Resynced)
            }
            ClockEvent::Ahead { ahead_ns } => {
                tracing::debug!(ahead_ns, "plant state ahead of the clock; not used for it");
                Ok(Fresh::Yes)
            }
            ClockEvent::Behind { behind_ns } => {
                tracing::debug!(behind_ns, "plant state behind the clock; not used for it");
                Ok(Fresh::Yes)
            }
            ClockEvent::Synced | ClockEvent::Tracked => Ok(Fresh::Yes),
        }
    }

    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    pub fn core(&self) -> &GuardCore {
        &self.core
    }

    /// Plans until `stop` is set or `run.duration_s` has passed, then brakes and stops the
    /// pre-compensator. `observer` sees every cycle.
    pub fn run(
        mut self,
        stop: &AtomicBool,
        mut observer: impl FnMut(&CycleView<'_>),
    ) -> Result<RunSummary, LiveError> {
        let dt = Duration::from_secs_f64(self.cfg.guard.dt_s);
        let duration = Duration::from_secs_f64(self.cfg.run.duration_s);
        let plant_timeout = Duration::from_secs_f64(self.cfg.run.plant_timeout_s);
        let exit_on_plant_lost = self.cfg.run.on_plant_lost == OnPlantLost::Exit;
        let started = Instant::now();
        let mut next_cycle = started;
        let mut pending_event: Option<String> = None;
        let mut tc = Vec::with_capacity(4096);
        let mut overruns = 0u64;
        let mut requests = 0u64;
        let flush_every = ((1.0 / self.cfg.guard.dt_s).ceil() as u64).max(1);
        let mut since_flush = 0u64;
        let brake_limit = Duration::from_secs_f64(self.cfg.run.brake_on_exit_s);
        let mut stopping: Option<(StopReason, Instant)> = None;
        let mut last_fresh = Instant::now();
        let mut lost = false;
        let mut lost_count = 0u64;
        let reason = loop {
            match stopping {
                None => {
                    let why = if stop.load(Ordering::Acquire) {
                        Some(StopReason::Requested)
                    } else if !duration.is_zero() && started.elapsed() >= duration {
                        Some(StopReason::Duration)
                    } else {
                        None
                    };
                    if let Some(why) = why {
                        if brake_limit.is_zero() || lost {
                            break why;
                        }
                        self.begin_stop(&mut pending_event);
                        stopping = Some((why, Instant::now()));
                    }
                }
                Some((why, since)) => {
                    if self.latest.speed_mps.abs() < STANDSTILL_MPS {
                        tracing::info!("the vehicle stands");
                        break why;
                    }
                    if lost {
                        tracing::warn!("the plant is lost; not waiting for the vehicle to stand");
                        break why;
                    }
                    if since.elapsed() >= brake_limit {
                        tracing::warn!(
                            speed_mps = self.latest.speed_mps,
                            "brake_on_exit_s over before the vehicle stood; the plant's own safe stop takes over"
                        );
                        break why;
                    }
                }
            }
            // Between cycles: serve the control plane until the next cycle is due (local time:
            // never longer than one period, whatever the plant clock does).
            loop {
                requests += self.serve_control(&mut pending_event, stopping.is_some())? as u64;
                let now = Instant::now();
                if now >= next_cycle || (stopping.is_none() && stop.load(Ordering::Acquire)) {
                    break;
                }
                self.control
                    .wait((next_cycle - now).min(Duration::from_millis(5)))?;
            }
            if stopping.is_none() && stop.load(Ordering::Acquire) {
                continue;
            }
            let fresh = self.take_latest_state(&mut pending_event)?;
            if fresh != Fresh::No {
                last_fresh = Instant::now();
                if lost {
                    lost = false;
                    let line = "plant back: a new state arrived".to_string();
                    tracing::warn!("{line}");
                    append(&mut pending_event, line);
                }
            } else if !lost && last_fresh.elapsed() >= plant_timeout {
                lost = true;
                lost_count += 1;
                let line = format!(
                    "plant lost: no new plant state for {:.2} s (run.plant_timeout_s = {})",
                    last_fresh.elapsed().as_secs_f64(),
                    self.cfg.run.plant_timeout_s
                );
                tracing::error!("{line}");
                append(&mut pending_event, line);
            }
            let cycle_start = self.clock.now_ns();
            let mut report = self.core.cycle(&self.latest, &self.clock);
            if lost {
                report.telemetry.faults |= GuardTelemetry::FAULT_PLANT_LOST;
            }
            if fresh == Fresh::Resynced {
                report.telemetry.faults |= GuardTelemetry::FAULT_CLOCK_RESYNC;
            }
            if let Err(e) = self.telemetry.publish(&report.telemetry) {
                tracing::warn!(error = %e, "telemetry not published");
            }
            if let Some(t) = &report.transition {
                match t.cause {
                    Some(_) => {
                        tracing::warn!(transition = %t, cycle = report.telemetry.cycle_id, "fallback")
                    }
                    None => {
                        tracing::info!(transition = %t, cycle = report.telemetry.cycle_id, "recovered")
                    }
                }
            }
            if report.tc_measured_s.is_finite() {
                tc.push(report.tc_measured_s);
            }
            let ticks = self.ticks();
            if let Some(rec) = self.recorder.as_mut() {
                let mut record = cycle_record(
                    cycle_start,
                    &self.latest,
                    &report,
                    self.core.primary_name(),
                    &ticks,
                    pending_event.take(),
                );
                if lost {
                    let why = format!(
                        "plant lost (no new state for {:.2} s)",
                        last_fresh.elapsed().as_secs_f64()
                    );
                    record.fault = Some(match record.fault.take() {
                        Some(f) => format!("{why}; {f}"),
                        None => why,
                    });
                }
                // Flushed about once a second (and when the plant is lost), so a killed guard
                // loses at most that much.
                since_flush += 1;
                let flush = since_flush >= flush_every || lost;
                if flush {
                    since_flush = 0;
                }
                let written = rec
                    .write(&record)
                    .and_then(|()| if flush { rec.flush() } else { Ok(()) });
                if let Err(e) = written {
                    tracing::error!(error = %e, "flight record write failed; recording stopped");
                    self.recorder = None;
                }
            } else {
                pending_event = None;
            }
            observer(&CycleView {
                report: &report,
                state: &self.latest,
                ticks,
                elapsed_s: started.elapsed().as_secs_f64(),
            });
            if lost && exit_on_plant_lost {
                break StopReason::PlantLost;
            }
            next_cycle += dt;
            let now = Instant::now();
            if now > next_cycle + dt {
                // More than a period behind: skip the missed cycles instead of bunching them.
                overruns += 1;
                next_cycle = now;
            }
        };
        if let Some(pre) = self.pre.take() {
            let st = pre.stop();
            tracing::info!(?reason, ?st, "stopped; pre-compensator stopped");
        }
        tc.sort_by(f64::total_cmp);
        let q = |p: f64| {
            if tc.is_empty() {
                f64::NAN
            } else {
                tc[((p * tc.len() as f64).ceil() as usize).clamp(1, tc.len()) - 1]
            }
        };
        let shared = self.core.shared_plan();
        let ticks = shared.stats();
        let late_plans = shared.buffer().late_plans();
        let counters = self.core.counters();
        let record = self.recorder.take().map(|mut r| {
            if let Err(e) = r.flush() {
                tracing::error!(error = %e, "flight record not flushed");
            }
            (r.path().to_owned(), r.records())
        });
        Ok(RunSummary {
            reason,
            cycles: counters.cycles,
            fallbacks: self.core.watchdog().counters().fallbacks,
            final_mode: self.core.mode(),
            primary_policy: self.core.primary_name().to_owned(),
            late_plans,
            clamped_commands: counters.plan_clamps + ticks.clamped,
            qp_failures: counters.qp_failures,
            ticks,
            overrun_cycles: overruns,
            tc_median_s: q(0.5),
            tc_p99_s: q(0.99),
            final_speed_mps: self.latest.speed_mps,
            control_requests: requests,
            clock_resyncs: self.resyncs,
            plant_lost: lost_count,
            plant_timeout_s: self.cfg.run.plant_timeout_s,
            state_faults: self.core.state_check_counters(),
            primary_answer: AnswerSummary::of(&self.core),
            record,
        })
    }

    fn ticks(&self) -> TickStats {
        self.pre
            .as_ref()
            .map_or_else(|| self.core.shared_plan().stats(), |p| p.stats())
    }

    /// Answers waiting control requests; while `stopping`, everything but `GetStatus` is refused.
    fn serve_control(
        &mut self,
        event: &mut Option<String>,
        stopping: bool,
    ) -> Result<usize, LiveError> {
        let Self {
            control,
            core,
            connector,
            latest,
            clock,
            cfg,
            ..
        } = self;
        let probes = cfg.policy.health_probes;
        let served = control.serve_pending(|req| {
            if stopping && req != ipc_schema::ControlRequest::GetStatus {
                return ipc_schema::ControlReply::Refused {
                    reason: "the guard is stopping".into(),
                };
            }
            let o = control::handle(req, core, connector, Some(latest), clock, probes);
            if let Some(e) = o.event {
                *event = Some(match event.take() {
                    Some(prev) => format!("{prev}; {e}"),
                    None => e,
                });
            }
            o.reply
        })?;
        Ok(served)
    }

    /// From now on the policies' steering is planned with as before, but their acceleration is
    /// replaced by braking at `guard.minimum_risk.safe_brake_mps2`: a stop under control, on the track. A dead
    /// policy still sends the watchdog to the minimum-risk manoeuvre (which brakes as well).
    fn begin_stop(&mut self, event: &mut Option<String>) {
        let decel = self.cfg.guard.safe_brake_mps2();
        if self.core.begin_planner_stop(decel) {
            // Plan A: the MPC brakes along its reference path.
            let e = format!("stopping: braking at {decel} m/s^2 along the reference path");
            tracing::info!("{e}");
            *event = Some(e);
            return;
        }
        let old = self
            .core
            .replace_primary(Box::new(StoppingPolicy::placeholder()));
        self.core
            .replace_primary(Box::new(StoppingPolicy::new(old, decel)));
        if let Some(b) = self.core.set_backup(None) {
            self.core
                .set_backup(Some(Box::new(StoppingPolicy::new(b, decel))));
        }
        let e = format!("stopping: braking at {decel} m/s^2 with the policy's steering");
        tracing::info!("{e}");
        *event = Some(e);
    }
}

/// Below this speed the vehicle stands, m/s.
const STANDSTILL_MPS: f64 = 0.1;

/// Whether [`LiveGuard::take_latest_state`] found a new state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fresh {
    No,
    Yes,
    /// A new state, on which the clock resynchronised.
    Resynced,
}

/// Appends a line to a pending flight-record event.
fn append(event: &mut Option<String>, line: String) {
    *event = Some(match event.take() {
        Some(prev) => format!("{prev}; {line}"),
        None => line,
    });
}

/// A policy's steering with braking instead of its acceleration (the controlled stop at the
/// end of a run).
struct StoppingPolicy {
    inner: Option<Box<dyn Policy>>,
    decel_mps2: f64,
}

impl StoppingPolicy {
    fn placeholder() -> Self {
        Self {
            inner: None,
            decel_mps2: 0.0,
        }
    }

    fn new(inner: Box<dyn Policy>, decel_mps2: f64) -> Self {
        Self {
            inner: Some(inner),
            decel_mps2: decel_mps2.abs(),
        }
    }
}

impl Policy for StoppingPolicy {
    fn name(&self) -> &str {
        self.inner.as_ref().map_or("stopping", |p| p.name())
    }

    fn query(
        &mut self,
        cycle_id: u64,
        state: &VehicleState,
        deadline_ns: u64,
        clock: &dyn Clock,
    ) -> Result<crate::policy::PolicyAnswer, crate::policy::PolicyFault> {
        let inner = self
            .inner
            .as_mut()
            .ok_or(crate::policy::PolicyFault::Dead)?;
        let mut a = inner.query(cycle_id, state, deadline_ns, clock)?;
        // Brake, but never reverse: at a standstill the predicted speed stays at zero.
        a.accel_mps2 = if state.speed_mps > 0.0 {
            -self.decel_mps2
        } else {
            0.0
        };
        Ok(a)
    }
}

impl Drop for LiveGuard {
    fn drop(&mut self) {
        if let Some(pre) = self.pre.take() {
            pre.stop();
        }
        // The ports in this struct hold their node until they drop right after this.
        ports::release_domain(&self.domain);
    }
}

/// Releases the start-up claim on the command service when dropped.
struct Claim(u64);

impl Drop for Claim {
    fn drop(&mut self) {
        ports::close_command_publisher(self.0);
    }
}

fn cycle_record(
    t_ns: u64,
    s: &VehicleState,
    r: &CycleReport,
    primary: &str,
    ticks: &TickStats,
    event: Option<String>,
) -> CycleRecord {
    let t = &r.telemetry;
    CycleRecord {
        cycle_id: t.cycle_id,
        t_ns,
        state_stamp_ns: s.stamp_ns,
        state_seq: s.seq,
        x_m: s.x_m,
        y_m: s.y_m,
        yaw_rad: s.yaw_rad,
        speed_mps: s.speed_mps,
        steering_actual_rad: s.steering_actual_rad,
        state_flags: s.flags,
        mode: r.mode,
        active_policy: t.active_policy_name(),
        primary_policy: primary.to_owned(),
        tc_measured_s: r.tc_measured_s,
        tc_estimate_s: t.tc_estimate_s,
        td_estimate_s: t.td_estimate_s,
        qp_ran: r.qp.is_some(),
        qp_status: t.qp_status,
        qp_iterations: t.qp_iterations,
        qp_solve_time_s: t.qp_solve_time_s,
        plan_steering_rad: r.first_command.map_or(f64::NAN, |c| c.steering_rad),
        plan_accel_mps2: r.first_command.map_or(f64::NAN, |c| c.accel_mps2),
        late: r.late,
        late_plans: t.late_plans,
        clamped_commands: t.clamped_commands,
        fallback_count: t.fallback_count,
        pre_ticks: ticks.ticks,
        pre_commands_sent: ticks.commands_sent,
        pre_missed_ticks: ticks.missed_ticks,
        pre_minimum_risk_ticks: ticks.minimum_risk_ticks,
        pre_sink_errors: ticks.sink_errors,
        fault: r.fault.as_ref().map(|f| f.to_string()),
        transition: r.transition.as_ref().map(|t| t.to_string()),
        event,
    }
}
