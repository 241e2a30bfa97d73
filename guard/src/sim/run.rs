//! One mode on the simulated clock: the plant, the policy and (for guarded modes) the guard
//! core and its pre-compensator, stepped through integer-nanosecond event times.
//!
//! # Timeline (every mode)
//!
//! Time starts at 0 with the car at the scenario's initial state, holding its initial command.
//! Events, in this order when they coincide at a time `t`:
//!
//! 1. **a computed command becomes available** (`t = t_k + t_c,k`): unguarded, the policy's
//!    command is sent to the plant; guarded, the pending plan is committed into the buffer
//!    (`GuardCore::commit` at exactly `t_k + t_c,k`, so the guard measures `t_c,k`);
//! 2. **a pre-compensator tick** (guarded only, every `precompensator_period_s` from 0): the
//!    buffer's command for `t`, through the envelope, is sent to the plant;
//! 3. **a cycle starts** (no cycle computing and at least the cycle period since the last
//!    start): the state is measured (with the scenario's seeded sensor noise) and the policy
//!    (unguarded, ideal) or `GuardCore::plan` (guarded) computes; its computation time `t_c,k`
//!    is the next draw of the scenario's delay model (0 in the ideal mode), for the guard plus
//!    its own work (`[guard.sim] guard_compute`, by default a deterministic per-stage cost:
//!    [`super::guard_compute`]);
//! 4. **a sample** (every 1 ms): the true state is projected on the track for the events and
//!    statistics; every `record_period_s` it is also kept for the CSV and the plots.
//!
//! The plant applies every command it receives `t_a` later (its transport queue) through its
//! steering lag. All draws come from ChaCha streams seeded by the scenario's `seed` (sensor
//! noise) and a fixed function of it (computation times), so a run is a pure function of the
//! scenario: same seed, same numbers, on any machine with IEEE-754 doubles. Every mode draws the
//! same sequence of computation times (common random numbers), cycle by cycle.
//!
//! # When a run ends
//!
//! When the scenario is done (its `laps` or `duration_s`), at the first loss of control (a spin
//! or slide: nothing after it means anything), when the car is more than `runoff_m` beyond a
//! track bound (it would have hit the barrier), or if the state stops being finite. Leaving the
//! track by less is an off-track event; the car may come back and carry on.

use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

use ipc_schema::ActuatorCommand;
use plant::events::{Event, EventDetector, EventKind};
use plant::record::CsvWriter;
use plant::sim::{Plant, PlantConfig, PlantState};
use policy_example::unguarded::vehicle_state;
use policy_example::DrivingPolicy;
use serde::Serialize;

use crate::clock::{secs_to_ns, Clock, SimClock};
use crate::core::{GuardCore, PendingPlan, PlanMode};
use crate::mlp_policy::MlpPolicy;
use crate::plan_a::tube::TubeTable;
use crate::plan_buffer::SlotFeedback;
use crate::planner::NoPolicy;
use crate::policy::{Policy, PolicyAnswer, PolicyFault};
use crate::precompensator::{Precompensator, SinkError};

use super::config::{Mode, SimError, SimSetup};
use super::fault::{FaultKind, InjectedFault, STATE_JUMP_M};
use super::guard_compute::GuardCompute;
use super::scene::{Scene, WorldSummary};
use crate::plan_a::planner::{KeptRegion, RegionLog};
use crate::planning::frenet_reference::FrenetStats;
use crate::world::ClearanceSample;

/// Detection and statistics sampling period (the plant's 1 kHz).
const SAMPLE_NS: u64 = 1_000_000;

/// Plan A: how often the pre-compensator gets a measured state for its feedback (100 Hz).
const FEEDBACK_STATE_NS: u64 = 10_000_000;

/// The computation-time stream's seed, derived from the scenario seed so that it is not the
/// sensor-noise stream (both are ChaCha8 seeded from a u64: equal seeds would correlate them).
pub fn compute_delay_seed(seed: u64) -> u64 {
    // splitmix64 finaliser of (seed + golden ratio): a bijection, so distinct scenario seeds
    // keep distinct streams.
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EndReason {
    /// The scenario's laps or duration.
    Completed,
    LossOfControl,
    /// Beyond a track bound by more than `runoff_m`.
    Crashed,
    /// Standing still for [`STOPPED_FOR_NS`] (e.g. after the guard's minimum-risk stop): the
    /// laps will never come.
    Stopped,
    /// The ego's outline touched an obstacle or the lead (`[world]`, unless
    /// `stop_on_collision = false`).
    Collision,
    NonFinite,
}

/// A car below [`STOPPED_SPEED_MPS`] for this long has stopped for good.
pub const STOPPED_FOR_NS: u64 = 5_000_000_000;
/// Below this speed the car counts as standing still.
pub const STOPPED_SPEED_MPS: f64 = 0.1;

/// The first off-track or loss-of-control event.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Failure {
    /// `off_track` or `loss_of_control`.
    pub kind: &'static str,
    pub time_s: f64,
    /// Net progress along the track when it happened, m.
    pub distance_m: f64,
    /// Within which lap (1-based).
    pub lap: u32,
}

/// Plan-B QP solves of a run by [`crate::step_response_qp::QpPath`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct QpPathCounts {
    /// No bound active at the optimum.
    pub unconstrained: u64,
    /// Bounds active, solved by the dual active-set method.
    pub active_set: u64,
    /// The fast path gave up; clarabel solved.
    pub clarabel: u64,
}

/// One mode's result: the table row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModeSummary {
    pub mode: Mode,
    pub laps: u32,
    pub off_track_events: u32,
    pub loss_of_control_events: u32,
    pub rms_lateral_error_m: f64,
    pub max_lateral_error_m: f64,
    pub max_slip_angle_rad: f64,
    /// Largest kinematic lateral acceleration `v^2 tan|delta_a| C_r / L` of the actual steering
    /// (Eq. 1's curvature), m/s^2: what the envelope's friction bound must allow for the car to
    /// drive as it did (above `mu g` when the tyres slip).
    pub max_kinematic_lateral_accel_mps2: f64,
    /// RMS rate of the actual road-wheel steering angle, rad/s: how hard the actuator works.
    pub steering_effort_radps: f64,
    /// Plans committed after their first slot had started (guarded modes; `None` otherwise).
    pub late_plans: Option<u64>,
    /// Cycles run (policy cycles or guard cycles).
    pub cycles: u64,
    pub plans_written: Option<u64>,
    /// Commands the envelope changed (at planning or at a tick), guarded modes.
    pub envelope_clamps: Option<u64>,
    /// Ticks spent in the minimum-risk command (after the end of the safe buffer).
    pub minimum_risk_ticks: Option<u64>,
    /// Plan-B QP solves by path (guarded modes): how often bounds were active.
    pub qp_paths: Option<QpPathCounts>,
    /// Plan A: the share of nominal slots at whose start the true state `x` was inside the
    /// tube `x̄ ⊕ Z` (Eq. 2; `Z` of the table node at `x̄`, LP membership), and how many slots
    /// were checked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub in_tube_rate: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub in_tube_checks: Option<u64>,
    pub mean_compute_s: f64,
    pub max_compute_s: f64,
    /// Mean `t̂_c` (guarded modes with a delay estimate).
    pub mean_tc_estimate_s: Option<f64>,
    /// Share of cycles with `t_c <= t̂_c`.
    pub tc_coverage: Option<f64>,
    pub duration_s: f64,
    pub distance_m: f64,
    pub mean_speed_mps: f64,
    /// Highest true speed of the run, m/s (whether a speed cap binds).
    pub max_speed_mps: f64,
    pub lap_times_s: Vec<f64>,
    pub end: EndReason,
    pub first_failure: Option<Failure>,
    /// No off-track, no loss of control, and the scenario's laps (if it sets any) completed.
    pub success: bool,
    /// The faults injected (`guard sim --fault`, [`super::fault`]); the fields below are
    /// measured from the first of them (`None` without faults).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<InjectedFault>,
    /// The car came to a standstill after the first fault (and stood for the run's
    /// [`STOPPED_FOR_NS`]) with no off-track event or loss of control after the fault.
    pub stopped_on_track: Option<bool>,
    /// From the first fault to standstill, s (`None`: it did not stop).
    pub stop_time_s: Option<f64>,
    /// Largest |lateral error| from the first fault to the end of the run, m.
    pub max_lateral_error_after_fault_m: Option<f64>,
    /// True speed when the first fault happened, m/s.
    pub speed_at_fault_mps: Option<f64>,
    /// True lateral acceleration `|v r|` when the first fault happened, m/s².
    pub lateral_accel_at_fault_mps2: Option<f64>,
    /// From the first fault to the first guard cycle not in primary mode, s (guarded modes;
    /// `None`: the guard never left primary).
    pub reaction_s: Option<f64>,
    /// From the first fault to the first primary cycle after the reaction, s (`None`: never).
    pub recovered_s: Option<f64>,
    /// With a `[world]`: collision, clearances, deviation from the reference
    /// ([`super::scene`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub world: Option<WorldSummary>,
}

/// A recorded sample (every `record_period_s`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceSample {
    pub time_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    /// Net progress along the track since the start, m.
    pub distance_m: f64,
    pub lateral_error_m: f64,
    pub slip_angle_rad: f64,
    pub speed_mps: f64,
    pub steering_actual_rad: f64,
}

/// One guard cycle's computation time and its bound.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleSample {
    pub time_s: f64,
    pub tc_measured_s: f64,
    /// `t̂_c` the cycle planned with (NaN without a delay estimate).
    pub tc_estimate_s: f64,
    pub late: bool,
}

/// Everything one mode produced.
#[derive(Debug, Clone)]
pub struct ModeRun {
    pub summary: ModeSummary,
    pub trace: Vec<TraceSample>,
    pub cycles: Vec<CycleSample>,
    pub events: Vec<Event>,
    /// The per-sample CSV (`plant::record` columns), when asked for.
    pub csv: Option<Vec<u8>>,
    /// With a `[world]`: the decimated clearance samples (ego and lead poses, distances).
    pub clearance: Vec<ClearanceSample>,
    /// Plan A's IRIS regions kept at `[guard.sim] iris_at_s`.
    pub regions: Vec<KeptRegion>,
}

/// What to keep besides the summary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Keep {
    /// Samples and cycles for the plots.
    pub traces: bool,
    /// The CSV text.
    pub csv: bool,
}

/// The simulation's pre-compensator: its commands go straight to the plant, not to a sink.
type SimPrecompensator = Precompensator<fn(&ActuatorCommand) -> Result<(), SinkError>>;

/// Who computes the commands.
enum Driver {
    /// The policy alone.
    Direct { policy: Arc<DrivingPolicy> },
    Guard {
        core: Box<GuardCore>,
        pre: Box<SimPrecompensator>,
        clock: SimClock,
        /// Plan A's tube table (the in-tube check), when `plan = "a"`.
        tube: Option<Box<TubeTable>>,
    },
}

/// What is computing.
enum Pending {
    None,
    Command {
        at_ns: u64,
        steering: f64,
        accel: f64,
    },
    Plan {
        at_ns: u64,
        plan: Box<PendingPlan>,
    },
}

impl Pending {
    fn at_ns(&self) -> Option<u64> {
        match self {
            Pending::None => None,
            Pending::Command { at_ns, .. } | Pending::Plan { at_ns, .. } => Some(*at_ns),
        }
    }
}

fn no_sink(_: &ActuatorCommand) -> Result<(), SinkError> {
    Ok(())
}

/// The policy fault in force (`0`: none), shared by the harness and [`FaultyPolicy`].
const HEALTHY: u8 = 0;

fn policy_fault_code(k: FaultKind) -> u8 {
    match k {
        FaultKind::Crash => 1,
        FaultKind::Hang => 2,
        FaultKind::Nan => 3,
        FaultKind::StateJump | FaultKind::PlantRestart => HEALTHY,
    }
}

/// The guard's primary with the injected policy faults: dead, hung (a timeout: the harness
/// makes the cycle last its deadline) or answering NaN once the harness says so.
struct FaultyPolicy {
    inner: MlpPolicy,
    fault: Arc<AtomicU8>,
}

impl Policy for FaultyPolicy {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn query(
        &mut self,
        cycle_id: u64,
        state: &ipc_schema::VehicleState,
        deadline_ns: u64,
        clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault> {
        match self.fault.load(Ordering::Relaxed) {
            1 => Err(PolicyFault::Dead),
            2 => Err(PolicyFault::Timeout),
            3 => Ok(PolicyAnswer {
                steering_rad: f64::NAN,
                accel_mps2: f64::NAN,
            }),
            _ => self.inner.query(cycle_id, state, deadline_ns, clock),
        }
    }
}

/// Running statistics at the sample rate.
#[derive(Default)]
struct Stats {
    samples: u64,
    sum_sq_lat: f64,
    max_lat: f64,
    max_slip: f64,
    max_kin_lat: f64,
    sum_speed: f64,
    max_speed: f64,
    sum_sq_steer_rate: f64,
    steer_rate_samples: u64,
    last_steer: Option<(u64, f64)>,
}

fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// Runs one mode of the scenario. See the module docs.
pub fn run_mode(setup: &SimSetup, mode: Mode, keep: Keep) -> Result<ModeRun, SimError> {
    let sc = &setup.scenario;
    let track = &setup.track;
    let mut vehicle = setup.vehicle;
    let mut plant_cfg: PlantConfig = sc.plant_config();
    let ideal = mode == Mode::Ideal;
    if ideal {
        vehicle.k_delta_per_s = vehicle
            .k_delta_per_s
            .max(setup.settings.ideal_k_delta_per_s);
        vehicle.steering_rate_max_radps = vehicle
            .steering_rate_max_radps
            .max(setup.settings.ideal_steering_rate_max_radps);
        plant_cfg.t_a_s = 0.0;
    }
    let mut plant = Plant::new(vehicle, plant_cfg, sc.initial_state(track))?;
    let mut delays = setup.delay_model.sampler(compute_delay_seed(sc.seed))?;

    let policy = Arc::new(setup.policy.clone());
    let policy_fault = Arc::new(AtomicU8::new(HEALTHY));
    let mut faults: Vec<InjectedFault> = setup.faults.clone();
    faults.sort_by_key(InjectedFault::at_ns);
    let first_fault_ns = faults.first().map(InjectedFault::at_ns);
    // Faults not yet happened (from the back: the next is last).
    let mut to_come: Vec<InjectedFault> = faults.iter().rev().copied().collect();
    let mut jump_due = false;
    let mut restart_due = false;
    // The plant's current epoch (plant-restart): its start, and the sequence number there.
    let (mut epoch_ns, mut epoch_seq) = (0u64, 0u64);
    let mut cycle_deadline_ns = 0u64;
    let (mut lead_feed, mut frenet_stats, mut region_log) = (None, None, None);
    let mut driver = if mode.is_guarded() {
        let cfg = setup.guard_config(mode)?;
        cycle_deadline_ns = secs_to_ns(cfg.cycle_deadline_s);
        let primary: Box<dyn Policy> = Box::new(FaultyPolicy {
            inner: MlpPolicy::new("policy_example", (*policy).clone()),
            fault: policy_fault.clone(),
        });
        let (mut core, tube) = if cfg.plan == PlanMode::PlanA {
            let parts = setup.plan_a_planner(&cfg)?;
            let tube = Box::new(parts.planner.table().clone());
            lead_feed = parts.lead_feed;
            frenet_stats = parts.frenet_stats;
            region_log = parts.regions;
            let core =
                GuardCore::with_planner(cfg, Box::new(parts.planner), Box::new(NoPolicy), None)?;
            (core, Some(tube))
        } else {
            (GuardCore::new(cfg, primary, None)?, None)
        };
        if let Some(map) = &setup.track_map {
            core.set_minimum_risk_map(Some(map.clone()));
        }
        let pre = core.precompensator(no_sink as fn(&ActuatorCommand) -> Result<(), SinkError>);
        Driver::Guard {
            core: Box::new(core),
            pre: Box::new(pre),
            clock: SimClock::new(0),
            tube,
        }
    } else {
        Driver::Direct {
            policy: policy.clone(),
        }
    };

    let period_ns = secs_to_ns(if mode.is_guarded() {
        setup.cycle_period_s()
    } else {
        setup.control_period_s
    })
    .max(1);
    let tick_ns = secs_to_ns(setup.settings.precompensator_period_s).max(1);
    let record_ns = secs_to_ns(setup.settings.record_period_s).max(1);
    let runoff_m = setup.settings.runoff_m;
    let c_r_over_l = vehicle.c_r / vehicle.wheelbase_m();

    // The world, deviations measured against Plan A's fixed reference path.
    let mut scene = match &setup.world {
        Some(w) => {
            let reference =
                if setup.guard.plan == PlanMode::PlanA && setup.settings.frenet.is_none() {
                    Some(setup.plan_a_reference()?)
                } else {
                    None
                };
            Some(Scene::new(w, reference).map_err(|e| SimError::Field {
                field: "world".into(),
                reason: e,
            })?)
        }
        None => None,
    };
    let mut world_ns = 0u64;
    let mut detector = EventDetector::new(sc.events);
    let mut events: Vec<Event> = Vec::new();
    let mut csv = if keep.csv {
        Some(CsvWriter::new(Vec::new()).map_err(record_err)?)
    } else {
        None
    };
    let mut trace = Vec::new();
    let mut cycle_log = Vec::new();
    let mut stats = Stats::default();

    let mut now_ns = 0u64;
    let mut next_cycle_ns = 0u64;
    let mut next_tick_ns = 0u64;
    let mut next_sample_ns = 0u64;
    let mut next_record_ns = 0u64;
    let mut pending = Pending::None;
    let mut cycles = 0u64;
    let (mut tc_sum, mut tc_max) = (0.0f64, 0.0f64);
    let (mut est_sum, mut est_n, mut covered) = (0.0f64, 0u64, 0u64);
    let mut seq = 0u64;
    let mut first_failure = None;
    let mut moving_ns = 0u64;
    let mut max_lat_after_fault = 0.0f64;
    let mut speed_at_fault = None;
    let mut lat_at_fault = None;
    let (mut reaction_ns, mut recovered_ns) = (None::<u64>, None::<u64>);
    // Plan A: the in-tube check (slots checked, inside) and the last slot checked.
    let (mut tube_checks, mut tube_inside, mut tube_last) = (0u64, 0u64, None::<u64>);
    let end;

    loop {
        // Faults due by now.
        while to_come.last().is_some_and(|f| f.at_ns() <= now_ns) {
            let Some(f) = to_come.pop() else { break };
            tracing::debug!(fault = %f, "fault injected");
            if speed_at_fault.is_none() {
                let st = plant.state();
                speed_at_fault = Some(st.speed_mps);
                lat_at_fault = Some((st.speed_mps * st.yaw_rate_radps).abs());
            }
            match f.kind {
                k if k.is_policy_fault() => {
                    policy_fault.store(policy_fault_code(k), Ordering::Relaxed)
                }
                FaultKind::StateJump => jump_due = true,
                _ => restart_due = true,
            }
        }
        let guard_ns = |t: u64| t.saturating_sub(epoch_ns);
        // 1. A computed command becomes available.
        if pending.at_ns().is_some_and(|t| t <= now_ns) {
            match std::mem::replace(&mut pending, Pending::None) {
                Pending::Command {
                    steering, accel, ..
                } => plant.send_command(steering, accel)?,
                Pending::Plan { at_ns, plan } => {
                    if let Driver::Guard { core, .. } = &mut driver {
                        let report = core.commit(*plan, guard_ns(at_ns));
                        if let Some(f) = first_fault_ns.filter(|&f| at_ns >= f) {
                            let primary = report.mode == ipc_schema::GuardMode::Primary;
                            if reaction_ns.is_none() && !primary {
                                reaction_ns = Some(at_ns - f);
                            } else if reaction_ns.is_some() && recovered_ns.is_none() && primary {
                                recovered_ns = Some(at_ns - f);
                            }
                        }
                        let est = report.telemetry.tc_estimate_s;
                        if est.is_finite() && core.delay_spec() != "none" {
                            est_sum += est;
                            est_n += 1;
                            covered += u64::from(report.tc_measured_s <= est + 1e-12);
                        }
                        if keep.traces {
                            cycle_log.push(CycleSample {
                                time_s: at_ns as f64 * 1e-9,
                                tc_measured_s: report.tc_measured_s,
                                tc_estimate_s: if core.delay_spec() == "none" {
                                    f64::NAN
                                } else {
                                    est
                                },
                                late: report.late,
                            });
                        }
                    }
                }
                Pending::None => {}
            }
        }
        // 2. Pre-compensator tick.
        if let Driver::Guard { pre, .. } = &mut driver {
            if now_ns >= next_tick_ns {
                if let Some(cmd) = pre.tick(guard_ns(now_ns)) {
                    plant.send_command(cmd.steering_rad, cmd.accel_mps2)?;
                }
                next_tick_ns = now_ns + tick_ns;
            }
        }
        // 3. A cycle starts.
        if matches!(pending, Pending::None) && now_ns >= next_cycle_ns {
            if std::mem::take(&mut restart_due) {
                // The plant's time and sequence start again; the guard's clock follows (as the
                // live plant clock does on a new epoch) and its buffer moves with it.
                let shift = -(now_ns.saturating_sub(epoch_ns) as i64);
                epoch_ns = now_ns;
                epoch_seq = seq;
                if let Driver::Guard { core, .. } = &mut driver {
                    core.rebase_time(shift);
                }
            }
            let guard_ns = |t: u64| t.saturating_sub(epoch_ns);
            let measured = plant.measure();
            let mut state = vehicle_state(&measured, seq - epoch_seq);
            state.stamp_ns = guard_ns(state.stamp_ns);
            if std::mem::take(&mut jump_due) {
                state.x_m -= STATE_JUMP_M * state.yaw_rad.sin();
                state.y_m += STATE_JUMP_M * state.yaw_rad.cos();
            }
            seq += 1;
            let fault_now = policy_fault.load(Ordering::Relaxed);
            if !mode.is_guarded() && (fault_now == 1 || fault_now == 2) {
                // A dead or hung policy sends nothing: the plant holds its last command.
                next_cycle_ns = now_ns + period_ns;
                continue;
            }
            let mut tc_s = if ideal { 0.0 } else { delays.next_s() };
            if fault_now == 2 {
                // A hung policy: the cycle waits for it until its deadline.
                tc_s = tc_s.max(cycle_deadline_ns as f64 * 1e-9);
            }
            let mut tc_ns = secs_to_ns(tc_s);
            cycles += 1;
            match &mut driver {
                Driver::Direct { policy } => {
                    let mut a = policy.act(&state);
                    if fault_now == 3 {
                        a.steering_rad = f64::NAN;
                    }
                    // A non-finite answer is not sent; the plant holds the previous command.
                    if a.is_finite() {
                        if tc_ns == 0 {
                            plant.send_command(a.steering_rad, a.accel_mps2)?;
                        } else {
                            pending = Pending::Command {
                                at_ns: now_ns + tc_ns,
                                steering: a.steering_rad,
                                accel: a.accel_mps2,
                            };
                        }
                    }
                }
                Driver::Guard { core, clock, .. } => {
                    // What the ego's sensors see of the lead at the cycle's start.
                    if let (Some(feed), Some(sc)) = (&lead_feed, &scene) {
                        *feed.lock().unwrap_or_else(|e| e.into_inner()) =
                            sc.lead_observation(now_ns as f64 * 1e-9);
                    }
                    clock.set_ns(guard_ns(now_ns));
                    let started = std::time::Instant::now();
                    let plan = core.plan(&state, clock);
                    // The guard's own work is part of the cycle's t_c (super::guard_compute).
                    let own_s = match setup.settings.guard_compute {
                        GuardCompute::Model => setup.settings.guard_compute_model.cost_s(&plan),
                        GuardCompute::Measured => started.elapsed().as_secs_f64(),
                        GuardCompute::None => 0.0,
                    };
                    tc_ns += secs_to_ns(own_s);
                    tc_s += own_s;
                    pending = Pending::Plan {
                        at_ns: now_ns + tc_ns,
                        plan: Box::new(plan),
                    };
                }
            }
            tc_sum += tc_s;
            tc_max = tc_max.max(tc_s);
            next_cycle_ns = now_ns + period_ns;
            // A zero computation time commits at once, before anything else happens.
            if tc_ns == 0 && matches!(pending, Pending::Plan { .. }) {
                continue;
            }
        }
        // 4. A sample.
        if now_ns >= next_sample_ns {
            next_sample_ns = now_ns + SAMPLE_NS;
            if let Driver::Guard {
                core,
                tube: Some(tube),
                ..
            } = &driver
            {
                let t = now_ns.saturating_sub(epoch_ns);
                // The pre-compensator's state for u = ū + K (x - x̄): a measurement (with the
                // scenario's noise) every FEEDBACK_STATE_NS.
                if now_ns.is_multiple_of(FEEDBACK_STATE_NS) {
                    let mut st = vehicle_state(&plant.measure(), seq - epoch_seq);
                    st.stamp_ns = st.stamp_ns.saturating_sub(epoch_ns);
                    core.shared_plan().set_measured_state(&st);
                }
                let f = core.shared_plan().buffer().feedback_at(t);
                if let Some(f) = f.filter(|f| tube_last != Some(f.nominal_start_ns)) {
                    tube_last = Some(f.nominal_start_ns);
                    if let Some(inside) = in_tube(tube, &f, &plant.state(), t) {
                        tube_checks += 1;
                        tube_inside += u64::from(inside);
                    }
                }
            }
            let truth = plant.state();
            if let Some(sc) = &mut scene {
                sc.step(
                    world_ns as f64 * 1e-9,
                    now_ns.saturating_sub(world_ns) as f64 * 1e-9,
                );
                world_ns = now_ns;
                let v = sc.observe(&truth);
                if v.collided && sc.stops_on_collision() {
                    end = EndReason::Collision;
                    break;
                }
                if v.at_goal {
                    end = EndReason::Completed;
                    break;
                }
            }
            let before = events.len();
            let p = detector.observe(track, &truth, &mut events);
            observe_stats(&mut stats, &truth, p.lateral_error_m, c_r_over_l);
            if first_fault_ns.is_some_and(|f| now_ns >= f) {
                max_lat_after_fault = nan_max(max_lat_after_fault, p.lateral_error_m.abs());
            }
            if first_failure.is_none() {
                if let Some(e) = events[before..].iter().find(|e| {
                    matches!(
                        e.kind,
                        EventKind::OffTrack { .. } | EventKind::LossOfControl { .. }
                    )
                }) {
                    first_failure = Some(Failure {
                        kind: if matches!(e.kind, EventKind::OffTrack { .. }) {
                            "off_track"
                        } else {
                            "loss_of_control"
                        },
                        time_s: e.time_ns as f64 * 1e-9,
                        distance_m: detector.progress_m(),
                        lap: detector.laps() + 1,
                    });
                }
            }
            if now_ns >= next_record_ns {
                next_record_ns = now_ns + record_ns;
                if let Some(w) = &mut csv {
                    w.write_row(&truth, &p, detector.is_off_track())
                        .map_err(record_err)?;
                }
                if keep.traces {
                    trace.push(TraceSample {
                        time_s: now_ns as f64 * 1e-9,
                        x_m: truth.x_m,
                        y_m: truth.y_m,
                        distance_m: detector.progress_m(),
                        lateral_error_m: p.lateral_error_m,
                        slip_angle_rad: truth.slip_angle_rad,
                        speed_mps: truth.speed_mps,
                        steering_actual_rad: truth.steering_actual_rad,
                    });
                }
            }
            let finite = truth.x_m.is_finite()
                && truth.y_m.is_finite()
                && truth.speed_mps.is_finite()
                && p.lateral_error_m.is_finite();
            if !finite {
                end = EndReason::NonFinite;
                break;
            }
            if events[before..]
                .iter()
                .any(|e| matches!(e.kind, EventKind::LossOfControl { .. }))
            {
                end = EndReason::LossOfControl;
                break;
            }
            let beyond_m = (p.lateral_error_m - p.half_width_left_m)
                .max(-p.lateral_error_m - p.half_width_right_m);
            if beyond_m > runoff_m {
                end = EndReason::Crashed;
                break;
            }
            if sc.is_done(now_ns as f64 * 1e-9, detector.laps()) {
                end = EndReason::Completed;
                break;
            }
            if truth.speed_mps > STOPPED_SPEED_MPS {
                moving_ns = now_ns;
            } else if now_ns - moving_ns >= STOPPED_FOR_NS {
                end = EndReason::Stopped;
                break;
            }
        }
        // Advance to the next event.
        let mut to = next_sample_ns;
        if let Some(t) = pending.at_ns() {
            to = to.min(t);
        } else {
            to = to.min(next_cycle_ns);
        }
        if matches!(driver, Driver::Guard { .. }) {
            to = to.min(next_tick_ns);
        }
        let to = to.max(now_ns + 1);
        plant.advance_to(to)?;
        now_ns = to;
    }

    let (late_plans, plans_written, envelope_clamps, minimum_risk_ticks, qp_paths) = match &driver {
        Driver::Guard { core, .. } => {
            let shared = core.shared_plan();
            let tick = shared.stats();
            let late = shared.buffer().late_plans();
            let c = core.counters();
            (
                Some(late),
                Some(c.plans_written),
                Some(c.plan_clamps + tick.clamped),
                Some(tick.minimum_risk_ticks),
                Some(QpPathCounts {
                    unconstrained: c.qp_unconstrained,
                    active_set: c.qp_active_set,
                    clarabel: c.qp_clarabel,
                }),
            )
        }
        Driver::Direct { .. } => (None, None, None, None, None),
    };

    let mut lap_times_s = Vec::new();
    let (mut off, mut loc) = (0u32, 0u32);
    for e in &events {
        match e.kind {
            EventKind::LapCompleted { lap_time_s, .. } => lap_times_s.push(lap_time_s),
            EventKind::OffTrack { .. } => off += 1,
            EventKind::LossOfControl { .. } => loc += 1,
            EventKind::BackOnTrack { .. } => {}
        }
    }
    let laps = detector.laps();
    let frenet = frenet_stats
        .as_ref()
        .map(|f: &std::sync::Arc<FrenetStats>| {
            (
                f.plans.load(Ordering::Relaxed),
                f.failures.load(Ordering::Relaxed),
            )
        });
    let world = scene.as_ref().map(|w| w.summary(frenet));
    let success = off == 0
        && loc == 0
        && end == EndReason::Completed
        && sc.laps.is_none_or(|l| laps >= l)
        && world.as_ref().is_none_or(|w| !w.collision);
    let failed_after_fault = |f_ns: u64| {
        events.iter().any(|e| {
            e.time_ns >= f_ns
                && matches!(
                    e.kind,
                    EventKind::OffTrack { .. } | EventKind::LossOfControl { .. }
                )
        })
    };
    let stopped = end == EndReason::Stopped;
    let stop_time_s = first_fault_ns
        .filter(|_| stopped)
        .map(|f| moving_ns.saturating_sub(f) as f64 * 1e-9);
    let n = stats.samples.max(1) as f64;
    let summary = ModeSummary {
        mode,
        laps,
        off_track_events: off,
        loss_of_control_events: loc,
        rms_lateral_error_m: (stats.sum_sq_lat / n).sqrt(),
        max_lateral_error_m: stats.max_lat,
        max_slip_angle_rad: stats.max_slip,
        max_kinematic_lateral_accel_mps2: stats.max_kin_lat,
        in_tube_rate: (tube_checks > 0).then(|| tube_inside as f64 / tube_checks as f64),
        in_tube_checks: matches!(driver, Driver::Guard { tube: Some(_), .. })
            .then_some(tube_checks),
        steering_effort_radps: (stats.sum_sq_steer_rate / stats.steer_rate_samples.max(1) as f64)
            .sqrt(),
        late_plans,
        cycles,
        plans_written,
        qp_paths,
        envelope_clamps,
        minimum_risk_ticks,
        mean_compute_s: if cycles > 0 {
            tc_sum / cycles as f64
        } else {
            0.0
        },
        max_compute_s: tc_max,
        mean_tc_estimate_s: (est_n > 0).then(|| est_sum / est_n as f64),
        tc_coverage: (est_n > 0).then(|| covered as f64 / est_n as f64),
        duration_s: now_ns as f64 * 1e-9,
        distance_m: detector.progress_m(),
        mean_speed_mps: stats.sum_speed / n,
        max_speed_mps: stats.max_speed,
        lap_times_s,
        end,
        first_failure,
        success,
        stopped_on_track: first_fault_ns.map(|f| stopped && !failed_after_fault(f)),
        stop_time_s,
        max_lateral_error_after_fault_m: first_fault_ns.map(|_| max_lat_after_fault),
        speed_at_fault_mps: first_fault_ns.and(speed_at_fault),
        lateral_accel_at_fault_mps2: first_fault_ns.and(lat_at_fault),
        reaction_s: reaction_ns.map(|n| n as f64 * 1e-9),
        recovered_s: recovered_ns.map(|n| n as f64 * 1e-9),
        faults,
        world,
    };
    Ok(ModeRun {
        summary,
        trace,
        cycles: cycle_log,
        events,
        csv: csv.map(CsvWriter::into_inner),
        clearance: match (keep.traces, scene) {
            (true, Some(w)) => w.log.samples,
            _ => Vec::new(),
        },
        regions: region_log
            .map(|l: RegionLog| l.regions())
            .unwrap_or_default(),
    })
}

/// Whether the true state is inside `x̄(t) ⊕ Z` (`Z` of the table node nearest `x̄`, rotated to
/// its heading; LP membership with a 1e-9 tolerance); `None` if the LP failed.
fn in_tube(tube: &TubeTable, f: &SlotFeedback, truth: &PlantState, t_ns: u64) -> Option<bool> {
    let xb = f.x_bar_at(t_ns);
    let z = tube.tube_at(xb.yaw_rad, xb.v_mps, xb.delta_a_rad).ok()?;
    let e = nalgebra::DVector::from_vec(vec![
        truth.x_m - xb.x_m,
        truth.y_m - xb.y_m,
        plant::track::wrap_angle_rad(truth.yaw_rad - xb.yaw_rad),
        truth.speed_mps - xb.v_mps,
        truth.steering_actual_rad - xb.delta_a_rad,
    ]);
    z.contains(&e, 1e-9).ok().map(|(inside, _)| inside)
}

fn observe_stats(stats: &mut Stats, s: &PlantState, lateral_error_m: f64, curvature_per_rad: f64) {
    stats.samples += 1;
    stats.sum_sq_lat += lateral_error_m * lateral_error_m;
    stats.max_lat = nan_max(stats.max_lat, lateral_error_m.abs());
    stats.max_slip = nan_max(stats.max_slip, s.slip_angle_rad.abs());
    stats.max_kin_lat = nan_max(
        stats.max_kin_lat,
        s.speed_mps * s.speed_mps * s.steering_actual_rad.abs().tan() * curvature_per_rad,
    );
    stats.sum_speed += s.speed_mps;
    stats.max_speed = nan_max(stats.max_speed, s.speed_mps);
    if let Some((t_prev, d_prev)) = stats.last_steer {
        let dt_s = s.time_ns.saturating_sub(t_prev) as f64 * 1e-9;
        if dt_s > 0.0 {
            let rate = (s.steering_actual_rad - d_prev) / dt_s;
            stats.sum_sq_steer_rate += rate * rate;
            stats.steer_rate_samples += 1;
        }
    }
    stats.last_steer = Some((s.time_ns, s.steering_actual_rad));
}

fn record_err(e: plant::record::RecordError) -> SimError {
    SimError::Io {
        path: "<csv buffer>".into(),
        source: std::io::Error::other(e.to_string()),
    }
}
