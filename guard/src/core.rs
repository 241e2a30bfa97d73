//! The guard's per-cycle core: Plan B (paper, "Controller Plan B") on top of the delay-aware
//! initial-state shift and buffer (paper, "Delay-aware robust tube MPC"), behind a watchdog.
//! Transport-agnostic: it takes a state and a clock, calls a [`Policy`], and writes a
//! time-stamped plan into the buffer it shares with the pre-compensator.
//!
//! # One cycle (issue 5, part 1)
//!
//! From the state `x_t` measured at plant time `t` (`state.stamp_ns`), taken by the guard at
//! `t0 = clock.now_ns()`:
//!
//! 1. check the state ([`crate::state_check`]: finite, of the same plant epoch as the last one,
//!    not stamped in the future, plausible after the last one, not older than `stale_state_s`);
//! 2. `t̂_c` from the delay estimator (INFLUENCE or a baseline), `t̂_d = t̂_c + t_a`;
//! 3. shift: predict `x̃_0 = x_{t̂_d|t}` at `t0 + t̂_d` by integrating Eq. (1) from `t` through the
//!    commands already in the buffer ([`crate::shift`]);
//! 4. roll the policy out `N` steps on the ideal no-lag model ([`crate::rollout`]);
//! 5. solve the Plan-B QP, Eq. (5), with `u_0` = the predicted actual steering at the shift
//!    time and `u_1` inside the steering-rate range the envelope allows after the commands
//!    already in the buffer ([`crate::step_response_qp`]); the acceleration channel comes from
//!    the rollout;
//! 6. fill the buffer slots `[t0 + t̂_c + (k-1) dt, t0 + t̂_c + k dt)`, `k = 1..N`, each passed
//!    through the safety envelope ([`crate::plan_buffer`], [`crate::envelope`]);
//! 7. measure `t_c` (from `t0` to when the plan is in the buffer) and update the estimator.
//!
//! Steps 4-5 are the plan stage, behind the [`crate::planner::Planner`] trait (Plan B above;
//! passthrough; Plan A, the tube MPC, which asks no policy): `plan` runs the stages estimate ->
//! state check -> shift -> policy queries -> plan -> envelope, `commit` the buffer (see
//! docs/architecture.md).
//!
//! The watchdog ([`crate::watchdog`]) decides whose plan is written: the primary's, the
//! backup's, or none (minimum-risk manoeuvre: the pre-compensator plays out the buffer and then
//! brakes with the steering held).
//!
//! # Timing, and how a harness drives it
//!
//! Every time (state stamps, `clock`, buffer slots) is on the plant's timebase, in nanoseconds.
//! A cycle is split in two so that the moment the plan becomes available is explicit:
//!
//! - [`GuardCore::plan`] (steps 1-5) computes a [`PendingPlan`] from the state and the clock
//!   at the cycle's start; it reads the buffer (shift) but does not write it;
//! - [`GuardCore::commit`] (steps 6-7) writes it into the buffer at `available_ns` and takes
//!   `t_c = available_ns - t0` as the measured computation time.
//!
//! Live, [`GuardCore::cycle`] does both, with `available_ns = clock.now_ns()` after planning,
//! so `t_c` is the measured compute. A pre-compensator thread ([`crate::precompensator::spawn`])
//! ticks at 1 kHz on the same clock and forwards the buffer's current command.
//!
//! In an in-process simulation the harness owns the time (a [`crate::clock::SimClock`]):
//!
//! ```text
//! every plant step (e.g. 1 ms) at plant time t:
//!     if no plan is pending and a cycle is due:          // every dt_s, or right after a commit
//!         clock.set(t); pending = core.plan(&plant.state(), &clock)
//!         ready_at = t + t_c   // t_c from the scenario's delay model (optionally plus
//!                              // pending.compute_ns(), the compute measured on the clock)
//!     if pending and t >= ready_at: core.commit(pending, ready_at)
//!     cmd = pre.tick(t)        // Precompensator::tick: the slot containing t, enveloped
//!     plant.receive(cmd)       // the plant applies it t_a later (its transport queue)
//!     plant.step()
//! ```
//!
//! Between `plan` and `commit` the pre-compensator keeps executing the old buffer, which is
//! exactly what the shift assumed. If `t_c > t̂_c` the plan is late: the buffer takes only its
//! part still in the future, and the late plan is counted. Deadlines are checked on the clock
//! passed to `plan`, so a simulated policy only times out if it advances the `SimClock`.
//!
//! # Modes
//!
//! - plan `b`: steps 1-7 as above. Plan `passthrough` (the unguarded baseline): one query on
//!   the raw measured state, the answer forwarded without shift or QP, valid from the moment it
//!   is committed (held until the next plan; after `N dt` the buffer's minimum-risk command).
//! - delay: any estimator spec (`influence`, `calibrated:<alpha>`, `constant:<s>`, ...; see
//!   [`crate::estimators`]) or `none`: no delay compensation at all (`t̂_c = t̂_d = 0`, no shift,
//!   plans start at `t0` and are always late by `t_c`): Plan B compensates only the steering lag.
//!
//! The estimator observes `t_c` only for cycles that wrote a plan: a cycle cut short by a fault
//! measures the fault, not the computation.

use std::sync::Arc;

use ipc_schema::{CommandSource, GuardMode, GuardTelemetry, VehicleState};
use plant::kinematic::{KinematicParams, KinematicState};
use serde::{Deserialize, Serialize};

use crate::answer_time::{derive, AdaptiveDeadlineConfig, AnswerTime, EffectiveDeadlines};
use crate::clock::{diff_s, secs_to_ns, Clock};
use crate::envelope::{Envelope, EnvelopeCommand, EnvelopeLimits};
use crate::estimators::{from_spec, DelayEstimator, EstimateError};
use crate::minimum_risk::{
    Continuation, MinimumRiskConfig, MinimumRiskPlanner, Strategy, VerifiedPath,
};
use crate::plan_a::reference::ReferencePath;
use crate::plan_buffer::{PlanBuffer, PlanCommand, SlotFeedback};
use crate::planner::{NominalPlan, Passthrough, PlanB, PlanInput, Planner, PolicyUse, SlotTiming};
use crate::policy::{Plausibility, Policy, PolicyAnswer};
use crate::precompensator::{CommandSink, Precompensator, SharedPlan};
use crate::rollout::{
    kinematic_from_state, query_observed, Deadlines, Rollout, RolloutSpec, MAX_HORIZON,
};
use crate::shift::shift_state;
use crate::state_check::{StateCheck, StateCheckConfig, StateCheckCounters};
use crate::step_response_qp::{Alignment, QpError, QpParams, QpPath, QpReport, QpStatus};
use crate::watchdog::{CycleHealth, Fault, Transition, Watchdog, WatchdogParams};

/// What the primary's plan is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PlanMode {
    /// Plan B: shift, rollout, step-response QP.
    #[serde(rename = "b")]
    PlanB,
    /// The unguarded baseline: the policy's own command, no compensation.
    #[serde(rename = "passthrough")]
    Passthrough,
    /// Plan A: the delay-aware robust tube MPC (`guard::plan_a`), no policy. Needs a reference
    /// path and obstacles: build the core with [`GuardCore::with_planner`] and
    /// [`crate::plan_a::planner::PlanA`].
    #[serde(rename = "a")]
    PlanA,
}

/// The guard's own prediction model (Eq. 1), which may differ from the plant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// `L` of Eq. (1), metres.
    pub wheelbase_m: f64,
    /// `C_r` of Eq. (1).
    pub c_r: f64,
    /// `K_δ` of the steering lag the guard compensates, 1/s.
    pub k_delta_per_s: f64,
}

impl Default for ModelConfig {
    fn default() -> Self {
        let p = KinematicParams::default();
        Self {
            wheelbase_m: p.wheelbase_m,
            c_r: p.c_r,
            k_delta_per_s: p.k_delta_per_s,
        }
    }
}

impl ModelConfig {
    pub fn params(&self) -> KinematicParams {
        KinematicParams {
            wheelbase_m: self.wheelbase_m,
            c_r: self.c_r,
            k_delta_per_s: self.k_delta_per_s,
        }
    }
}

/// The core's configuration. Every field has a default (the paper's and the authors' numbers
/// where they exist); a TOML file sets any subset. Unknown keys are errors.
///
/// ```toml
/// dt_s = 0.04                    # planning period and slot length (authors: 0.04 s)
/// horizon = 8                    # N (authors: 8; up to 64)
/// plan = "b"                     # "b" | "passthrough"
/// delay = "conformal:0.01"       # estimator spec (see guard::estimators) or "none"
/// t_a_s = 0.0                    # actuator command-processing delay t_a
/// q_ac = 5.0                     # Eq. (5) tracking weight (authors: 5)
/// r_ac = 0.001                   # Eq. (5) effort weight (authors: 0)
/// qp_alignment = "end_of_slot"   # or "slot_average" (guard::step_response_qp, "Alignment")
/// step_response_qp = true        # false: Plan B without Eq. (5), an ablation only
/// steering_max_rad = 0.6981      # 40 degrees (authors' bound)
/// steering_rate_max_radps = 2.0
/// accel_min_mps2 = -8.0
/// accel_max_mps2 = 4.0
/// friction_mu = 1.0              # envelope: |delta| <= atan(mu g L / (C_r v^2)) + U_lim
/// understeer_at_limit_rad = 0.0  # U_lim, the vehicle's understeer angle at mu g (guard::envelope)
/// query_deadline_s = 0.005       # per policy query (a hard limit: see [adaptive_deadlines])
/// cycle_deadline_s = 0.03        # per cycle (all queries; a hard limit too)
/// stale_state_s = 0.1            # a state older than this is stale
/// healthy_cycles_to_recover = 5  # K healthy primary cycles before switching back
/// shift_substep_s = 0.001        # integration sub-step of the shift
/// buffer_history_s = 1.0         # past commands kept for the shift
/// [model]                        # the guard's Eq. (1)
/// wheelbase_m = 3.0
/// c_r = 1.0
/// k_delta_per_s = 30.0
/// [plausibility]                 # answers outside these are invalid (not clamped)
/// max_abs_steering_rad = 1.5708
/// max_abs_accel_mps2 = 50.0
/// [state_check]                  # states outside these are refused (guard::state_check)
/// future_tolerance_s = 0.05
/// max_speed_mps = 150.0
/// max_abs_position_m = 1e7
/// max_accel_mps2 = 30.0
/// max_yaw_rate_radps = 6.0
/// position_tolerance_m = 1.0
/// speed_tolerance_mps = 1.0
/// yaw_tolerance_rad = 0.2
/// [adaptive_deadlines]           # deadlines from each policy's answer time (guard::answer_time)
/// enabled = true
/// estimator = "window_max:2000"  # on the query round trips
/// multiplier = 3.0               # query deadline = k x the learned bound ...
/// query_floor_s = 0.01           # ... at least this, at most query_deadline_s
/// cycle_margin_s = 0.01          # cycle deadline = N b + query deadline + this, at most cycle_deadline_s
/// warmup_queries = 100           # round trips before the bound is used
/// [minimum_risk]                 # the manoeuvre without a policy (guard::minimum_risk)
/// strategy = "follow_path"       # or "hold_steering" (pre-issue-9, for comparison only)
/// safe_brake_mps2 = 8.0          # braking on a straight (old key: mrm_decel_mps2; the live file derives it)
/// min_brake_mps2 = 1.0           # braking at least this, even at the friction limit
/// friction_mu = 1.0              # tyre-road friction the braking may use
/// friction_margin = 0.9          # share of the friction circle used
/// lookahead_s = 0.4              # pure-pursuit preview time
/// min_lookahead_m = 4.0          # shortest preview
/// # map_csv = "track.csv"        # a map to follow after the verified path (x_m,y_m per line)
/// map_closed = true              # map_csv is a loop
/// # map_track = "modena_2019"    # or a bundled track's centre line as the map
/// map_max_offset_m = 10.0        # the map is used only this close to the verified path's end
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    pub dt_s: f64,
    pub horizon: usize,
    pub plan: PlanMode,
    pub delay: String,
    pub t_a_s: f64,
    pub q_ac: f64,
    pub r_ac: f64,
    /// Which lagged steering Eq. (5) compares with the rollout (`"end_of_slot"`, the paper's,
    /// or `"slot_average"`; `guard::step_response_qp`, "Alignment").
    pub qp_alignment: Alignment,
    /// `false`: Plan B without the step-response QP, the rollout's steering forwarded as it is
    /// (clipped into the bounds): an ablation (`guard sim` mode `no_qp`), not for driving.
    pub step_response_qp: bool,
    pub steering_max_rad: f64,
    pub steering_rate_max_radps: f64,
    pub accel_min_mps2: f64,
    pub accel_max_mps2: f64,
    pub friction_mu: f64,
    /// The understeer angle of a steady turn at the friction limit (`guard::envelope`); 0 is
    /// Eq. (1)'s kinematic bound.
    pub understeer_at_limit_rad: f64,
    /// The old name of `minimum_risk.safe_brake_mps2` (still read; giving both is an error).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mrm_decel_mps2: Option<f64>,
    /// Per query: the hard limit of the effective deadline ([`crate::answer_time`]).
    pub query_deadline_s: f64,
    /// Per cycle: the hard limit of the effective deadline.
    pub cycle_deadline_s: f64,
    /// Deadlines derived from each policy's measured answer time ([`crate::answer_time`]).
    pub adaptive_deadlines: AdaptiveDeadlineConfig,
    pub stale_state_s: f64,
    pub healthy_cycles_to_recover: u32,
    pub shift_substep_s: f64,
    pub buffer_history_s: f64,
    pub model: ModelConfig,
    pub plausibility: Plausibility,
    pub state_check: StateCheckConfig,
    pub minimum_risk: MinimumRiskConfig,
    /// Plan A's settings (used with `plan = "a"`; `guard::plan_a::planner::PlanAConfig`).
    pub plan_a: crate::plan_a::planner::PlanAConfig,
}

impl Default for GuardConfig {
    fn default() -> Self {
        Self {
            dt_s: 0.04,
            horizon: 8,
            plan: PlanMode::PlanB,
            delay: crate::estimators::DEFAULT_SPEC.into(),
            t_a_s: 0.0,
            q_ac: 5.0,
            r_ac: 1e-3,
            qp_alignment: Alignment::EndOfSlot,
            step_response_qp: true,
            steering_max_rad: 40f64.to_radians(),
            steering_rate_max_radps: 2.0,
            accel_min_mps2: -8.0,
            accel_max_mps2: 4.0,
            friction_mu: 1.0,
            understeer_at_limit_rad: 0.0,
            mrm_decel_mps2: None,
            query_deadline_s: 0.005,
            cycle_deadline_s: 0.03,
            adaptive_deadlines: AdaptiveDeadlineConfig::default(),
            stale_state_s: 0.1,
            healthy_cycles_to_recover: 5,
            shift_substep_s: 0.001,
            buffer_history_s: 1.0,
            model: ModelConfig::default(),
            plausibility: Plausibility::default(),
            state_check: StateCheckConfig::default(),
            minimum_risk: MinimumRiskConfig::default(),
            plan_a: Default::default(),
        }
    }
}

/// A configuration error; names the field (or the TOML line).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("guard config: {0}")]
    Toml(#[from] toml::de::Error),
    #[error("guard config: {field} = {value}: {why}")]
    Field {
        field: &'static str,
        value: String,
        why: &'static str,
    },
    #[error("guard config: delay: {0}")]
    Delay(#[from] EstimateError),
    #[error("guard config: {0}")]
    Qp(#[from] QpError),
    #[error("guard config: {0}")]
    Range(#[from] crate::ranges::RangeError),
    #[error("{0}")]
    PlanA(String),
    #[error("guard config: {0}")]
    Map(#[from] crate::minimum_risk::MapError),
}

fn field_err(field: &'static str, value: impl ToString, why: &'static str) -> ConfigError {
    ConfigError::Field {
        field,
        value: value.to_string(),
        why,
    }
}

impl GuardConfig {
    /// Parses TOML (any subset of the fields) and validates it.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = toml::from_str(text)?;
        check_alias(&table)?;
        let mut cfg: GuardConfig = toml::from_str(text)?;
        cfg.validate()?;
        cfg.resolve_aliases();
        Ok(cfg)
    }

    /// Moves the old key `mrm_decel_mps2` into `minimum_risk.safe_brake_mps2`.
    pub fn resolve_aliases(&mut self) {
        if let Some(v) = self.mrm_decel_mps2.take() {
            self.minimum_risk.safe_brake_mps2 = v;
        }
    }

    /// The braking of the minimum-risk manoeuvre on a straight (after the alias), m/s².
    pub fn safe_brake_mps2(&self) -> f64 {
        self.mrm_decel_mps2
            .unwrap_or(self.minimum_risk.safe_brake_mps2)
    }

    /// The configuration as TOML (every field).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Every field in range ([`crate::ranges::GUARD`]) and consistent with the others; the
    /// error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let sc = &self.state_check;
        let mr = &self.minimum_risk;
        crate::ranges::check_all(
            crate::ranges::GUARD,
            &[
                ("dt_s", self.dt_s),
                ("horizon", self.horizon as f64),
                ("t_a_s", self.t_a_s),
                ("q_ac", self.q_ac),
                ("r_ac", self.r_ac),
                ("steering_max_rad", self.steering_max_rad),
                ("steering_rate_max_radps", self.steering_rate_max_radps),
                ("accel_min_mps2", self.accel_min_mps2),
                ("accel_max_mps2", self.accel_max_mps2),
                ("friction_mu", self.friction_mu),
                ("understeer_at_limit_rad", self.understeer_at_limit_rad),
                // The old key when given (so the error names what the file says).
                (
                    if self.mrm_decel_mps2.is_some() {
                        "mrm_decel_mps2"
                    } else {
                        "minimum_risk.safe_brake_mps2"
                    },
                    self.safe_brake_mps2(),
                ),
                ("query_deadline_s", self.query_deadline_s),
                ("cycle_deadline_s", self.cycle_deadline_s),
                ("stale_state_s", self.stale_state_s),
                (
                    "adaptive_deadlines.multiplier",
                    self.adaptive_deadlines.multiplier,
                ),
                (
                    "adaptive_deadlines.query_floor_s",
                    self.adaptive_deadlines.query_floor_s,
                ),
                (
                    "adaptive_deadlines.cycle_margin_s",
                    self.adaptive_deadlines.cycle_margin_s,
                ),
                (
                    "adaptive_deadlines.warmup_queries",
                    f64::from(self.adaptive_deadlines.warmup_queries),
                ),
                (
                    "healthy_cycles_to_recover",
                    f64::from(self.healthy_cycles_to_recover),
                ),
                ("shift_substep_s", self.shift_substep_s),
                ("buffer_history_s", self.buffer_history_s),
                ("model.wheelbase_m", self.model.wheelbase_m),
                ("model.c_r", self.model.c_r),
                ("model.k_delta_per_s", self.model.k_delta_per_s),
                (
                    "plausibility.max_abs_steering_rad",
                    self.plausibility.max_abs_steering_rad,
                ),
                (
                    "plausibility.max_abs_accel_mps2",
                    self.plausibility.max_abs_accel_mps2,
                ),
                ("state_check.future_tolerance_s", sc.future_tolerance_s),
                ("state_check.max_speed_mps", sc.max_speed_mps),
                ("state_check.max_abs_position_m", sc.max_abs_position_m),
                ("state_check.max_accel_mps2", sc.max_accel_mps2),
                ("state_check.max_yaw_rate_radps", sc.max_yaw_rate_radps),
                ("state_check.position_tolerance_m", sc.position_tolerance_m),
                ("state_check.speed_tolerance_mps", sc.speed_tolerance_mps),
                ("state_check.yaw_tolerance_rad", sc.yaw_tolerance_rad),
                ("minimum_risk.min_brake_mps2", mr.min_brake_mps2),
                ("minimum_risk.friction_mu", mr.friction_mu),
                ("minimum_risk.friction_margin", mr.friction_margin),
                ("minimum_risk.lookahead_s", mr.lookahead_s),
                ("minimum_risk.min_lookahead_m", mr.min_lookahead_m),
                ("minimum_risk.map_max_offset_m", mr.map_max_offset_m),
            ],
        )?;
        let brake_key = if self.mrm_decel_mps2.is_some() {
            "mrm_decel_mps2"
        } else {
            "minimum_risk.safe_brake_mps2"
        };
        if self.safe_brake_mps2() > -self.accel_min_mps2 {
            return Err(field_err(
                brake_key,
                self.safe_brake_mps2(),
                "must not exceed -accel_min_mps2",
            ));
        }
        if mr.min_brake_mps2 > self.safe_brake_mps2() {
            return Err(field_err(
                "minimum_risk.min_brake_mps2",
                mr.min_brake_mps2,
                "must not exceed minimum_risk.safe_brake_mps2",
            ));
        }
        if self.query_deadline_s > self.cycle_deadline_s {
            return Err(field_err(
                "query_deadline_s",
                self.query_deadline_s,
                "must not exceed cycle_deadline_s",
            ));
        }
        if self.buffer_history_s < self.t_a_s + self.stale_state_s + self.cycle_deadline_s {
            return Err(field_err(
                "buffer_history_s",
                self.buffer_history_s,
                "must cover t_a_s + stale_state_s + cycle_deadline_s (the shift reads that far back)",
            ));
        }
        if self.steering_max_rad > self.plausibility.max_abs_steering_rad {
            return Err(field_err(
                "steering_max_rad",
                self.steering_max_rad,
                "must not exceed plausibility.max_abs_steering_rad",
            ));
        }
        mr.check_map_keys()?;
        build_estimator(&self.delay)?;
        AnswerTime::new(&self.adaptive_deadlines).map_err(|e| ConfigError::Field {
            field: "adaptive_deadlines.estimator",
            value: self.adaptive_deadlines.estimator.clone(),
            why: match e {
                EstimateError::Spec { .. } => "is not an estimator spec (see guard::estimators)",
                _ => "has a parameter out of range (see guard::estimators)",
            },
        })?;
        self.qp_params().validate()?;
        if self.plan == PlanMode::PlanA {
            self.plan_a
                .validate(self.horizon)
                .map_err(|e| ConfigError::PlanA(e.to_string()))?;
        }
        Ok(())
    }

    pub fn qp_params(&self) -> QpParams {
        QpParams {
            horizon: self.horizon,
            dt_s: self.dt_s,
            k_delta_per_s: self.model.k_delta_per_s,
            q_ac: self.q_ac,
            r_ac: self.r_ac,
            steering_max_rad: self.steering_max_rad,
            rate_max_radps: self.steering_rate_max_radps,
            alignment: self.qp_alignment,
        }
    }

    pub fn envelope_limits(&self) -> EnvelopeLimits {
        EnvelopeLimits {
            steering_max_rad: self.steering_max_rad,
            rate_max_radps: self.steering_rate_max_radps,
            accel_min_mps2: self.accel_min_mps2,
            accel_max_mps2: self.accel_max_mps2,
            friction_mu: self.friction_mu,
            wheelbase_m: self.model.wheelbase_m,
            c_r: self.model.c_r,
            understeer_at_limit_rad: self.understeer_at_limit_rad,
            safe_brake_mps2: self.safe_brake_mps2(),
        }
    }
}

/// `mrm_decel_mps2` and `minimum_risk.safe_brake_mps2` are one setting: giving both is an
/// error (which would win is not obvious).
pub fn check_alias(table: &toml::Table) -> Result<(), ConfigError> {
    let new = table
        .get("minimum_risk")
        .and_then(|t| t.as_table())
        .is_some_and(|t| t.contains_key("safe_brake_mps2"));
    match table.get("mrm_decel_mps2") {
        Some(v) if new => Err(ConfigError::Field {
            field: "mrm_decel_mps2",
            value: v.to_string(),
            why: "is the old name of minimum_risk.safe_brake_mps2: give one of them",
        }),
        _ => Ok(()),
    }
}

/// `None` for `delay = "none"`.
fn build_estimator(spec: &str) -> Result<Option<Box<dyn DelayEstimator + Send>>, EstimateError> {
    if spec.trim() == "none" {
        Ok(None)
    } else {
        from_spec(spec).map(Some)
    }
}

/// When a pending plan's first slot starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FirstSlot {
    At(u64),
    OnCommit,
}

/// Estimator values at planning time, for telemetry.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FilterView {
    prediction_s: f64,
    p_s2: f64,
    q_s2: f64,
    r_s2: f64,
    gamma: [f64; 2],
}

impl FilterView {
    const NONE: Self = Self {
        prediction_s: f64::NAN,
        p_s2: f64::NAN,
        q_s2: f64::NAN,
        r_s2: f64::NAN,
        gamma: [f64::NAN; 2],
    };
}

/// Stage 1's result.
#[derive(Debug, Clone, Copy)]
struct Estimate {
    compensate: bool,
    tc_hat_s: f64,
    td_hat_s: f64,
    filter: FilterView,
}

/// Stage 2's result.
#[derive(Debug, Clone, Copy)]
struct Start {
    /// `x̃_0` (the measured state without compensation).
    x0: KinematicState,
    first_slot_ns: u64,
    /// Plant time of `x0`.
    shift_to_ns: u64,
    /// The envelope's steering range in the first slot.
    first_range: Option<(f64, f64)>,
}

/// A plan computed by [`GuardCore::plan`], not yet in the buffer.
#[derive(Debug, Clone)]
pub struct PendingPlan {
    cycle_id: u64,
    started_ns: u64,
    planned_ns: u64,
    state_stamp_ns: u64,
    first_slot: FirstSlot,
    commands: [PlanCommand; MAX_HORIZON],
    /// Plan A's ancillary feedback per slot (none for Plan B).
    feedback: [Option<SlotFeedback>; MAX_HORIZON],
    len: usize,
    source: CommandSource,
    mode: GuardMode,
    active_policy: [u8; ipc_schema::POLICY_NAME_CAPACITY],
    tc_estimate_s: f64,
    td_estimate_s: f64,
    filter: FilterView,
    qp: Option<QpReport>,
    fault: Option<Fault>,
    transition: Option<Transition>,
    plan_clamps: u32,
    shifted: Option<KinematicState>,
}

impl PendingPlan {
    pub fn cycle_id(&self) -> u64 {
        self.cycle_id
    }
    /// `t0`: when the cycle took its state (clock time).
    pub fn started_ns(&self) -> u64 {
        self.started_ns
    }
    /// Compute time measured on the clock by [`GuardCore::plan`] (0 on a simulated clock that
    /// nothing advanced).
    pub fn compute_ns(&self) -> u64 {
        self.planned_ns.saturating_sub(self.started_ns)
    }
    /// Whether committing writes anything (not in minimum-risk mode).
    pub fn has_plan(&self) -> bool {
        self.len > 0
    }
    /// Start of the first slot (`None`: at commit, passthrough).
    pub fn first_slot_ns(&self) -> Option<u64> {
        match self.first_slot {
            FirstSlot::At(t) => Some(t),
            FirstSlot::OnCommit => None,
        }
    }
    /// The commands to be written (after the envelope).
    pub fn commands(&self) -> &[PlanCommand] {
        &self.commands[..self.len]
    }
    pub fn mode(&self) -> GuardMode {
        self.mode
    }
    /// The shifted state `x̃_0` (Plan B with a delay estimate only).
    pub fn shifted_state(&self) -> Option<KinematicState> {
        self.shifted
    }
    pub fn tc_estimate_s(&self) -> f64 {
        self.tc_estimate_s
    }
    /// The Plan-B QP's report (Plan B with a plan only).
    pub fn qp_report(&self) -> Option<&QpReport> {
        self.qp.as_ref()
    }
}

/// What one cycle did.
#[derive(Debug, Clone)]
pub struct CycleReport {
    /// The per-cycle record (`ipc_schema::GuardTelemetry`).
    pub telemetry: GuardTelemetry,
    /// This cycle's measured computation time `t_c` (s).
    pub tc_measured_s: f64,
    pub mode: GuardMode,
    /// The first fault seen this cycle (state, or the policy planned with / probed).
    pub fault: Option<Fault>,
    /// A mode switch this cycle.
    pub transition: Option<Transition>,
    /// The plan arrived after its first slot had started.
    pub late: bool,
    pub slots_written: usize,
    /// Slots of this plan the envelope clamped.
    pub plan_clamps: u32,
    /// The plan's first command (after the envelope).
    pub first_command: Option<PlanCommand>,
    /// The QP's report (Plan B with a plan only).
    pub qp: Option<QpReport>,
}

/// Running totals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CoreCounters {
    pub cycles: u64,
    pub plans_written: u64,
    pub plan_clamps: u64,
    pub qp_failures: u64,
    pub estimator_rejections: u64,
    /// Minimum-risk plans written (a braking plan along the last verified path).
    pub minimum_risk_plans: u64,
    /// Plan-B QP solves by path (issue 14: how often bounds are active): the unconstrained
    /// minimiser was feasible / the dual active-set method / clarabel as the last resort.
    pub qp_unconstrained: u64,
    pub qp_active_set: u64,
    pub qp_clarabel: u64,
}

/// The guard core. See the module docs.
pub struct GuardCore {
    cfg: GuardConfig,
    model: KinematicParams,
    primary: Box<dyn Policy>,
    backup: Option<Box<dyn Policy>>,
    estimator: Option<Box<dyn DelayEstimator + Send>>,
    /// The plan stage ([`crate::planner`]): Plan B, passthrough or Plan A.
    planner: Box<dyn Planner>,
    /// The planner's output of the current cycle (allocated once).
    nominal: Box<NominalPlan>,
    rollout: Rollout,
    backup_rollout: Rollout,
    /// The primary's and the backup's query round-trip bounds ([`crate::answer_time`]).
    primary_time: AnswerTime,
    backup_time: AnswerTime,
    watchdog: Watchdog,
    state_check: StateCheck,
    shared: Arc<SharedPlan>,
    fill_envelope: Envelope,
    /// The path of the plan being computed (promoted to `verified_path` when written).
    candidate_path: (u64, VerifiedPath),
    /// The path of the last plan written for a healthy policy (the minimum-risk manoeuvre's).
    verified_path: VerifiedPath,
    /// `verified_path` changed since the planner resampled it.
    path_changed: bool,
    mrm: MinimumRiskPlanner,
    /// The last state the state check believed (the manoeuvre's start when a state is refused).
    last_good: Option<VehicleState>,
    cycle_id: u64,
    prev_tc_s: f64,
    counters: CoreCounters,
    dt_ns: u64,
    t_a_ns: u64,
}

impl std::fmt::Debug for GuardCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GuardCore")
            .field("primary", &self.primary.name())
            .field(
                "backup",
                &self.backup.as_ref().map(|b| b.name().to_string()),
            )
            .field("mode", &self.watchdog.mode())
            .field("cycle_id", &self.cycle_id)
            .finish_non_exhaustive()
    }
}

impl GuardCore {
    /// A core for `primary` (and an optional backup) with a validated `cfg`.
    pub fn new(
        cfg: GuardConfig,
        primary: Box<dyn Policy>,
        backup: Option<Box<dyn Policy>>,
    ) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let planner: Box<dyn Planner> = match cfg.plan {
            PlanMode::PlanB if cfg.step_response_qp => Box::new(PlanB::new(cfg.qp_params())?),
            PlanMode::PlanB => Box::new(PlanB::without_qp(cfg.qp_params())?),
            PlanMode::Passthrough => Box::new(Passthrough),
            PlanMode::PlanA => {
                return Err(field_err(
                    "plan",
                    "a",
                    "needs a reference path: build the core with GuardCore::with_planner and plan_a::planner::PlanA",
                ))
            }
        };
        Self::with_planner(cfg, planner, primary, backup)
    }

    /// A core with its own `planner` (e.g. Plan A with its reference path and obstacles, which
    /// a configuration alone cannot give). `cfg.plan` must name the planner's mode.
    pub fn with_planner(
        cfg: GuardConfig,
        planner: Box<dyn Planner>,
        primary: Box<dyn Policy>,
        backup: Option<Box<dyn Policy>>,
    ) -> Result<Self, ConfigError> {
        cfg.validate()?;
        if planner.mode() != cfg.plan {
            return Err(field_err(
                "plan",
                format!("{:?}", cfg.plan),
                "does not name the planner given",
            ));
        }
        let mut cfg = cfg;
        cfg.resolve_aliases();
        let estimator = build_estimator(&cfg.delay)?;
        let mut mrm = MinimumRiskPlanner::new();
        mrm.set_map(
            cfg.minimum_risk.load_map()?.map(Arc::new),
            cfg.minimum_risk.map_max_offset_m,
        );
        let answer_time = || {
            AnswerTime::new(&cfg.adaptive_deadlines).map_err(|_| {
                field_err(
                    "adaptive_deadlines.estimator",
                    &cfg.adaptive_deadlines.estimator,
                    "is not an estimator spec",
                )
            })
        };
        let (primary_time, backup_time) = (answer_time()?, answer_time()?);
        let dt_ns = secs_to_ns(cfg.dt_s);
        let history_ns = secs_to_ns(cfg.buffer_history_s);
        // Each plan leaves at most one cut slot behind; plans come at most once per cycle.
        let capacity =
            (4 * history_ns.div_ceil(dt_ns.max(1)) as usize + 2 * cfg.horizon + 16).max(1024);
        let shared = SharedPlan::new(PlanBuffer::new(capacity, history_ns, cfg.safe_brake_mps2()));
        // The pre-compensator's envelope bounds the steering rate per planning slot too.
        shared.set_rate_window_ns(dt_ns);
        Ok(Self {
            model: cfg.model.params(),
            watchdog: Watchdog::new(WatchdogParams {
                healthy_cycles_to_recover: cfg.healthy_cycles_to_recover,
            }),
            state_check: StateCheck::new(cfg.state_check, cfg.stale_state_s),
            fill_envelope: Envelope::with_rate_window(cfg.envelope_limits(), dt_ns),
            t_a_ns: secs_to_ns(cfg.t_a_s),
            dt_ns,
            cfg,
            primary,
            backup,
            estimator,
            planner,
            nominal: Box::default(),
            rollout: Rollout::default(),
            backup_rollout: Rollout::default(),
            primary_time,
            backup_time,
            shared,
            candidate_path: (0, VerifiedPath::default()),
            verified_path: VerifiedPath::default(),
            path_changed: false,
            mrm,
            last_good: None,
            cycle_id: 0,
            prev_tc_s: f64::NAN,
            counters: CoreCounters::default(),
        })
    }

    pub fn config(&self) -> &GuardConfig {
        &self.cfg
    }

    /// Replaces the minimum-risk manoeuvre's map (`minimum_risk.map_csv` or `map_track` load
    /// one at construction; `guard sim` gives the scenario's track centre line this way).
    /// `None`: no map, the verified path's arc.
    pub fn set_minimum_risk_map(&mut self, map: Option<Arc<ReferencePath>>) {
        self.mrm
            .set_map(map, self.cfg.minimum_risk.map_max_offset_m);
        self.path_changed = true;
    }

    /// The minimum-risk manoeuvre's map, if any.
    pub fn minimum_risk_map(&self) -> Option<&Arc<ReferencePath>> {
        self.mrm.map()
    }

    /// How the minimum-risk path set last goes on after the verified path (diagnostics).
    pub fn minimum_risk_continuation(&self) -> crate::minimum_risk::Continuation {
        self.mrm.continuation()
    }

    /// The buffer shared with the pre-compensator.
    pub fn shared_plan(&self) -> Arc<SharedPlan> {
        self.shared.clone()
    }

    /// A pre-compensator on this core's buffer and envelope limits.
    pub fn precompensator<S: CommandSink>(&self, sink: S) -> Precompensator<S> {
        Precompensator::new(self.shared.clone(), self.cfg.envelope_limits(), sink)
    }

    pub fn mode(&self) -> GuardMode {
        self.display_mode(self.watchdog.mode())
    }

    pub fn watchdog(&self) -> &Watchdog {
        &self.watchdog
    }

    pub fn counters(&self) -> CoreCounters {
        self.counters
    }

    /// Refused plant states so far, by kind.
    pub fn state_check_counters(&self) -> StateCheckCounters {
        self.state_check.counters()
    }

    /// Moves every time the core holds on the plant timebase (the buffer's slots, and through
    /// the shared plan the pre-compensator's rate history) by `shift_ns`. For the owner of the
    /// clock when it resynchronises on a new plant epoch (live: the plant clock after a plant
    /// restart or a persistent jump of the plant's time): the rest of the safe buffer then
    /// plays out on the new timebase instead of lying hours in the past or the future. Call
    /// between cycles, right after the clock changed.
    pub fn rebase_time(&mut self, shift_ns: i64) {
        if shift_ns != 0 {
            tracing::warn!(shift_ns, "plant timebase moved; buffer rebased");
            self.shared.rebase(shift_ns);
            if let Some(s) = &mut self.last_good {
                s.stamp_ns = s.stamp_ns.saturating_add_signed(shift_ns);
            }
        }
    }

    pub fn primary_name(&self) -> &str {
        self.primary.name()
    }

    pub fn backup_name(&self) -> Option<&str> {
        self.backup.as_deref().map(|b| b.name())
    }

    /// The current `t̂_c` (s).
    pub fn tc_estimate_s(&self) -> f64 {
        self.tc_bound_s()
    }

    /// The delay spec in use.
    pub fn delay_spec(&self) -> &str {
        &self.cfg.delay
    }

    /// A snapshot for the control plane's `GetStatus`.
    pub fn status(&self) -> ipc_schema::GuardStatus {
        let d = self.primary_deadlines();
        ipc_schema::GuardStatus {
            active_policy: self.primary.name().to_string(),
            backup_policy: self.backup_name().map(str::to_string),
            mode: self.mode(),
            cycles: self.counters.cycles,
            fallback_count: u64::from(self.watchdog.counters().fallbacks),
            late_plans: self.shared.buffer().late_plans(),
            clamped_commands: self.counters.plan_clamps + self.shared.stats().clamped,
            tc_estimate_s: self.tc_bound_s(),
            estimator: self.cfg.delay.clone(),
            query_deadline_s: d.query_s,
            cycle_deadline_s: d.cycle_s,
            answer_bound_s: d.bound_s.unwrap_or(f64::NAN),
        }
    }

    /// Replaces the primary policy (call between cycles: after a `commit`, before the next
    /// `plan`). Returns the old one. The watchdog keeps its state: a guard in fallback still
    /// needs `K` healthy cycles of the new primary. Check a candidate first with
    /// [`GuardCore::check_policy`].
    pub fn replace_primary(&mut self, policy: Box<dyn Policy>) -> Box<dyn Policy> {
        let fresh = self.new_answer_time();
        self.replace_primary_timed(policy, fresh)
    }

    /// [`GuardCore::replace_primary`] with the round trips its health probes measured
    /// ([`GuardCore::check_policy_timed`]): the new primary's deadlines start from them.
    pub fn replace_primary_timed(
        &mut self,
        policy: Box<dyn Policy>,
        time: AnswerTime,
    ) -> Box<dyn Policy> {
        tracing::info!(
            from = self.primary.name(),
            to = policy.name(),
            "primary policy replaced"
        );
        self.primary_time = time;
        std::mem::replace(&mut self.primary, policy)
    }

    /// The controlled stop at the end of a live run, if the planner does it itself
    /// ([`Planner::begin_stop`]: Plan A brakes along its reference); `false` otherwise.
    pub fn begin_planner_stop(&mut self, decel_mps2: f64) -> bool {
        self.planner.begin_stop(decel_mps2)
    }

    /// The configured planner's mode.
    pub fn plan_mode(&self) -> PlanMode {
        self.planner.mode()
    }

    /// Sets or clears the backup policy; returns the old one.
    pub fn set_backup(&mut self, backup: Option<Box<dyn Policy>>) -> Option<Box<dyn Policy>> {
        let fresh = self.new_answer_time();
        self.set_backup_timed(backup, fresh)
    }

    /// [`GuardCore::set_backup`] with the round trips its health probes measured.
    pub fn set_backup_timed(
        &mut self,
        backup: Option<Box<dyn Policy>>,
        time: AnswerTime,
    ) -> Option<Box<dyn Policy>> {
        self.backup_time = time;
        std::mem::replace(&mut self.backup, backup)
    }

    /// A fresh round-trip tracker with this core's settings (for a swap candidate's probes).
    pub fn new_answer_time(&self) -> AnswerTime {
        // The spec was validated with the configuration.
        AnswerTime::new(&self.cfg.adaptive_deadlines).unwrap_or_else(|_| {
            AnswerTime::new(&AdaptiveDeadlineConfig::default()).expect("the default spec parses")
        })
    }

    /// The primary's round-trip tracker.
    pub fn primary_answer_time(&self) -> &AnswerTime {
        &self.primary_time
    }

    /// The backup's round-trip tracker (meaningless without a backup).
    pub fn backup_answer_time(&self) -> &AnswerTime {
        &self.backup_time
    }

    /// The deadlines in force for the primary's queries ([`crate::answer_time`]).
    pub fn primary_deadlines(&self) -> EffectiveDeadlines {
        self.deadlines_for(&self.primary_time)
    }

    /// The deadlines in force for the backup's queries (its cycle deadline includes the
    /// primary's part: it is queried after the primary in the same cycle).
    pub fn backup_deadlines(&self) -> EffectiveDeadlines {
        let p = self.primary_deadlines();
        let mut b = self.deadlines_for(&self.backup_time);
        if p.bound_s.is_some() && b.bound_s.is_some() {
            b.cycle_s =
                (p.policy_part_s + b.policy_part_s + self.cfg.adaptive_deadlines.cycle_margin_s)
                    .min(self.cfg.cycle_deadline_s);
        } else {
            b.cycle_s = self.cfg.cycle_deadline_s;
        }
        b
    }

    fn deadlines_for(&self, t: &AnswerTime) -> EffectiveDeadlines {
        let horizon = match self.planner.policy_use() {
            PolicyUse::Rollout => self.cfg.horizon,
            _ => 1,
        };
        derive(
            &self.cfg.adaptive_deadlines,
            t.bound_s(),
            horizon,
            self.cfg.query_deadline_s,
            self.cfg.cycle_deadline_s,
        )
    }

    /// Health check of a policy (e.g. a swap candidate): one query on `state` with this
    /// core's per-query deadline and validation.
    pub fn check_policy(
        &self,
        policy: &mut dyn Policy,
        state: &VehicleState,
        clock: &dyn Clock,
    ) -> Result<PolicyAnswer, Fault> {
        let mut scratch = self.new_answer_time();
        self.check_policy_timed(policy, state, clock, &mut scratch)
    }

    /// [`GuardCore::check_policy`], its round trip into `time` (a candidate's tracker, handed
    /// to [`GuardCore::replace_primary_timed`] when it is activated). The check uses the
    /// configured (hard) deadlines: a candidate has no bound yet.
    pub fn check_policy_timed(
        &self,
        policy: &mut dyn Policy,
        state: &VehicleState,
        clock: &dyn Clock,
        time: &mut AnswerTime,
    ) -> Result<PolicyAnswer, Fault> {
        if !state.is_finite() {
            return Err(Fault::InvalidState);
        }
        let now = clock.now_ns();
        let spec = RolloutSpec {
            params: &self.model,
            dt_s: self.cfg.dt_s,
            horizon: 1,
            start_ns: state.stamp_ns,
            measured: state,
            plausibility: &self.cfg.plausibility,
            deadlines: Deadlines {
                per_query_ns: secs_to_ns(self.cfg.query_deadline_s),
                cycle_deadline_ns: now.saturating_add(secs_to_ns(self.cfg.cycle_deadline_s)),
            },
            cycle_id: self.cycle_id,
        };
        query_observed(
            policy,
            self.cycle_id,
            state,
            &spec,
            clock,
            &mut |ns, out| time.observe_ns(ns, out),
        )
    }

    /// Changes the Eq. (5) weights at run time (rewrites the QP's `P`).
    pub fn set_qp_weights(&mut self, q_ac: f64, r_ac: f64) -> Result<(), ConfigError> {
        let mut cfg = self.cfg.clone();
        cfg.q_ac = q_ac;
        cfg.r_ac = r_ac;
        cfg.validate()?;
        self.planner.set_qp_params(cfg.qp_params())?;
        self.cfg = cfg;
        Ok(())
    }

    /// Changes the delay estimator at run time (it starts without observations).
    pub fn set_delay(&mut self, spec: &str) -> Result<(), ConfigError> {
        self.estimator = build_estimator(spec)?;
        self.cfg.delay = spec.to_string();
        Ok(())
    }

    /// Live: [`GuardCore::plan`] then [`GuardCore::commit`] at `clock.now_ns()`.
    pub fn cycle(&mut self, state: &VehicleState, clock: &dyn Clock) -> CycleReport {
        let p = self.plan(state, clock);
        let available = clock.now_ns();
        self.commit(p, available)
    }

    /// Steps 1-5: the plan for `state`, computed at `clock.now_ns()`. Reads the buffer, does
    /// not write it. See the module docs.
    pub fn plan(&mut self, state: &VehicleState, clock: &dyn Clock) -> PendingPlan {
        let t0 = clock.now_ns();
        self.cycle_id += 1;
        self.counters.cycles += 1;
        let span = tracing::debug_span!("cycle", id = self.cycle_id);
        let _enter = span.enter();

        // Stage 1, estimate: t̂_c and t̂_d (0 without compensation).
        let est = self.estimate();
        let mut pending = PendingPlan {
            cycle_id: self.cycle_id,
            started_ns: t0,
            planned_ns: t0,
            state_stamp_ns: state.stamp_ns,
            first_slot: FirstSlot::OnCommit,
            commands: [PlanCommand::default(); MAX_HORIZON],
            feedback: [None; MAX_HORIZON],
            len: 0,
            source: CommandSource::MinimumRisk,
            mode: GuardMode::MinimumRisk,
            active_policy: [0; ipc_schema::POLICY_NAME_CAPACITY],
            tc_estimate_s: est.tc_hat_s,
            td_estimate_s: est.td_hat_s,
            filter: est.filter,
            qp: None,
            fault: None,
            transition: None,
            plan_clamps: 0,
            shifted: None,
        };
        let before = self.watchdog.counters().transitions;

        // The state check: a refused state is planned on by nobody.
        if let Err(f) = self.state_check.check(state, t0) {
            tracing::warn!(fault = %f, "state refused");
            pending.fault = Some(f.clone());
            let mode = self.watchdog.observe(&CycleHealth {
                state: Some(f),
                primary: None,
                backup: None,
            });
            pending.mode = self.display_mode(mode);
            pending.transition = self.new_transition(before);
            if mode == GuardMode::MinimumRisk {
                self.plan_minimum_risk(&mut pending, None, t0);
            }
            pending.planned_ns = clock.now_ns();
            return pending;
        }
        self.last_good = Some(*state);
        self.shared.set_measured_speed_mps(state.speed_mps);
        self.shared.set_measured_state(state);

        // Stage 2, shift: where the plan starts and the state it starts from.
        let start = self.shift(state, t0, &est, &mut pending);

        // The policy queries the planner needs (primary always: plan or recovery probe; backup
        // when the watchdog wants it), and the watchdog's verdict on them.
        let mode = self.query_policies(state, t0, &start, clock, &mut pending, before);

        // Stage 3, plan: the planner of the mode in force.
        let (source, use_backup) = match mode {
            GuardMode::Primary | GuardMode::Passthrough => (
                if self.planner.policy_use() == PolicyUse::OneQueryOnMeasured {
                    CommandSource::Passthrough
                } else {
                    CommandSource::Primary
                },
                false,
            ),
            GuardMode::Backup => (CommandSource::Backup, true),
            GuardMode::MinimumRisk => {
                self.plan_minimum_risk(&mut pending, Some(state), t0);
                pending.planned_ns = clock.now_ns();
                return pending;
            }
        };
        let name = if use_backup {
            self.backup.as_deref().map_or("", |b| b.name())
        } else {
            self.primary.name()
        };
        pending.active_policy = ipc_schema::payload::name_to_bytes(name).unwrap_or_else(|| {
            let mut b = [0u8; ipc_schema::POLICY_NAME_CAPACITY];
            let n = name.len().min(b.len());
            b[..n].copy_from_slice(&name.as_bytes()[..n]);
            b
        });
        pending.source = source;
        let rollout = match self.planner.policy_use() {
            PolicyUse::None => None,
            _ if use_backup => Some(&self.backup_rollout),
            _ => Some(&self.rollout),
        };
        let input = PlanInput {
            model: &self.model,
            dt_s: self.cfg.dt_s,
            horizon: self.cfg.horizon,
            measured: state,
            x0: &start.x0,
            started_ns: t0,
            x0_ns: start.shift_to_ns,
            first_slot_ns: start.first_slot_ns,
            tc_hat_s: est.tc_hat_s,
            td_hat_s: est.td_hat_s,
            first_steering_range_rad: start.first_range,
            rollout,
        };
        self.nominal.clear();
        let planned = self.planner.plan(&input, &mut self.nominal);
        pending.qp = self.nominal.qp;
        if let Some(report) = self.nominal.qp {
            match report.path {
                QpPath::Unconstrained => self.counters.qp_unconstrained += 1,
                QpPath::ActiveSet => self.counters.qp_active_set += 1,
                QpPath::Clarabel => self.counters.qp_clarabel += 1,
                QpPath::Fallback => {}
            }
        }
        if let Err(fault) = planned {
            // Counted, logged, flagged, and never executed: the cycle is faulty and writes
            // nothing, so the rest of the last verified plan plays out (bounded by the buffer's
            // end), then the minimum-risk manoeuvre.
            self.counters.qp_failures += 1;
            tracing::warn!(failures = self.counters.qp_failures, fault = %fault, "no plan this cycle");
            let mode = self.watchdog.plan_failed(fault.clone());
            pending.fault.get_or_insert(fault);
            pending.mode = self.display_mode(mode);
            pending.transition = self.new_transition(before);
            pending.active_policy = [0; ipc_schema::POLICY_NAME_CAPACITY];
            pending.source = CommandSource::MinimumRisk;
            if mode == GuardMode::MinimumRisk {
                self.plan_minimum_risk(&mut pending, Some(state), t0);
            }
            pending.planned_ns = clock.now_ns();
            return pending;
        }
        if self.nominal.path_len > 0 {
            self.candidate_path.0 = self.cycle_id;
            self.candidate_path
                .1
                .set(self.nominal.path(), self.nominal.end_curvature_per_m);
        }

        // Stage 4, envelope: every command through the safety envelope at its slot's time
        // (stage 5, the buffer, is [`GuardCore::commit`]).
        self.envelope_into(&mut pending, start.first_slot_ns);
        pending.planned_ns = clock.now_ns();
        pending
    }

    /// Stage 1: `t̂_c` from the estimator, `t̂_d = t̂_c + t_a`; both 0 when the planner does
    /// not shift or there is no estimator (`delay = "none"`).
    fn estimate(&self) -> Estimate {
        let compensate =
            self.planner.slot_timing() == SlotTiming::Shifted && self.estimator.is_some();
        let tc_hat_s = if compensate { self.tc_bound_s() } else { 0.0 };
        Estimate {
            compensate,
            tc_hat_s,
            td_hat_s: if compensate {
                tc_hat_s + self.cfg.t_a_s
            } else {
                0.0
            },
            filter: self.filter_view(),
        }
    }

    /// Stage 2: the first slot `t0 + t̂_c`, the state shifted to `t0 + t̂_d` through the
    /// buffer (the measured state without compensation), and the envelope's rate history
    /// before the first slot.
    fn shift(
        &mut self,
        state: &VehicleState,
        t0: u64,
        est: &Estimate,
        pending: &mut PendingPlan,
    ) -> Start {
        let first_slot_ns = t0.saturating_add(secs_to_ns(est.tc_hat_s));
        let shift_to_ns = if est.compensate {
            first_slot_ns.saturating_add(self.t_a_ns)
        } else {
            state.stamp_ns
        };
        let measured = kinematic_from_state(state);
        let buf = self.shared.buffer();
        let x0 = if est.compensate {
            let s = shift_state(
                &self.model,
                &measured,
                state.stamp_ns,
                shift_to_ns,
                self.t_a_ns,
                &buf,
                self.cfg.shift_substep_s,
            );
            pending.shifted = Some(s.state);
            s.state
        } else {
            measured
        };
        // The envelope's rate history: what the buffer forwards during the slot before this
        // plan's first (without compensation the first slot is `t0`, the earliest a command
        // can be valid).
        self.fill_envelope.seed_history(
            buf.steering_changes(first_slot_ns.saturating_sub(self.dt_ns), first_slot_ns),
        );
        Start {
            x0,
            first_slot_ns,
            shift_to_ns,
            first_range: self.fill_envelope.steering_range_rad(first_slot_ns),
        }
    }

    /// The policy queries of [`Planner::policy_use`] and the watchdog's mode after them.
    fn query_policies(
        &mut self,
        state: &VehicleState,
        t0: u64,
        start: &Start,
        clock: &dyn Clock,
        pending: &mut PendingPlan,
        before: u64,
    ) -> GuardMode {
        let use_ = self.planner.policy_use();
        let (primary_res, backup_res) = if use_ == PolicyUse::None {
            // No policy: the planner itself is the primary; its failures reach the watchdog
            // through `plan_failed`.
            (Ok(()), None)
        } else {
            let pd = self.primary_deadlines();
            let deadlines = Deadlines {
                per_query_ns: pd.query_ns(),
                cycle_deadline_ns: t0.saturating_add(secs_to_ns(pd.cycle_s)),
            };
            let bd = self.backup_deadlines();
            let backup_deadlines = Deadlines {
                per_query_ns: bd.query_ns(),
                cycle_deadline_ns: t0.saturating_add(secs_to_ns(bd.cycle_s)),
            };
            let spec = RolloutSpec {
                params: &self.model,
                dt_s: self.cfg.dt_s,
                horizon: if use_ == PolicyUse::Rollout {
                    self.cfg.horizon
                } else {
                    1
                },
                start_ns: start.shift_to_ns,
                measured: state,
                plausibility: &self.cfg.plausibility,
                deadlines,
                cycle_id: self.cycle_id,
            };
            let primary_time = &mut self.primary_time;
            let primary_res = run_policy(
                use_,
                &mut self.rollout,
                &spec,
                &start.x0,
                state,
                &mut *self.primary,
                clock,
                &mut |ns, out| primary_time.observe_ns(ns, out),
            );
            let has_backup = self.backup.is_some();
            let backup_res = if self.watchdog.wants_backup(primary_res.is_ok(), has_backup) {
                let backup_time = &mut self.backup_time;
                let spec = RolloutSpec {
                    deadlines: backup_deadlines,
                    ..spec
                };
                self.backup.as_deref_mut().map(|b| {
                    run_policy(
                        use_,
                        &mut self.backup_rollout,
                        &spec,
                        &start.x0,
                        state,
                        b,
                        clock,
                        &mut |ns, out| backup_time.observe_ns(ns, out),
                    )
                })
            } else {
                None
            };
            (primary_res, backup_res)
        };
        pending.fault = primary_res
            .as_ref()
            .err()
            .cloned()
            .or_else(|| backup_res.as_ref().and_then(|r| r.as_ref().err().cloned()));
        if let Some(f) = &pending.fault {
            tracing::debug!(fault = %f, "policy fault");
        }
        let mode = self.watchdog.observe(&CycleHealth {
            state: None,
            primary: Some(primary_res),
            backup: backup_res,
        });
        pending.mode = self.display_mode(mode);
        pending.transition = self.new_transition(before);
        mode
    }

    /// Stage 4: the nominal plan through the fill envelope into `pending`, slot `k` valid from
    /// `first_slot_ns + k dt`; a [`SlotTiming::OnCommit`] plan's one command repeated for the
    /// horizon and valid from its commit.
    fn envelope_into(&mut self, pending: &mut PendingPlan, first_slot_ns: u64) {
        let n = self.nominal.len;
        for k in 0..n {
            let c = self.nominal.commands[k];
            let valid_from = first_slot_ns.saturating_add(self.dt_ns.saturating_mul(k as u64));
            let v = self.fill_envelope.apply(
                EnvelopeCommand {
                    steering_rad: c.steering_rad,
                    accel_mps2: c.accel_mps2,
                },
                valid_from,
                c.speed_mps,
            );
            pending.plan_clamps += u32::from(v.clamped);
            pending.commands[k] = PlanCommand {
                steering_rad: v.command.steering_rad,
                accel_mps2: v.command.accel_mps2,
                speed_mps: c.speed_mps,
            };
        }
        match self.planner.slot_timing() {
            SlotTiming::Shifted => {
                pending.feedback[..n].copy_from_slice(&self.nominal.feedback[..n]);
                pending.len = n;
                pending.first_slot = FirstSlot::At(first_slot_ns);
            }
            SlotTiming::OnCommit => {
                let c = pending.commands[0];
                pending.commands[..self.cfg.horizon].fill(c);
                pending.len = self.cfg.horizon;
                pending.first_slot = FirstSlot::OnCommit;
            }
        }
    }
    /// Steps 6-7: writes `plan` into the buffer as available at `available_ns`, takes
    /// `t_c = available_ns - t0`, updates the estimator, returns the cycle's record.
    pub fn commit(&mut self, plan: PendingPlan, available_ns: u64) -> CycleReport {
        let span = tracing::debug_span!("cycle", id = plan.cycle_id);
        let _enter = span.enter();
        let tc_s = diff_s(available_ns, plan.started_ns).max(0.0);
        let mut late = false;
        let mut slots_written = 0;
        if plan.has_plan() {
            let first = match plan.first_slot {
                FirstSlot::At(t) => t,
                FirstSlot::OnCommit => available_ns,
            };
            let outcome = self.shared.buffer().write_plan_with_feedback(
                first,
                self.dt_ns,
                plan.commands(),
                &plan.feedback[..plan.len],
                plan.source,
                available_ns,
            );
            match outcome {
                Ok(o) => {
                    late = o.late;
                    slots_written = o.slots_written;
                    self.counters.plans_written += 1;
                    if plan.source == CommandSource::MinimumRisk {
                        self.counters.minimum_risk_plans += 1;
                    } else if self.candidate_path.0 == plan.cycle_id {
                        self.verified_path = self.candidate_path.1;
                        self.path_changed = true;
                    }
                    if late {
                        tracing::debug!(tc_s, tc_hat_s = plan.tc_estimate_s, "late plan");
                    }
                }
                // The envelope made every command finite, so this is a bug, not an input.
                Err(e) => tracing::error!(error = %e, "plan not written"),
            }
            // A minimum-risk plan asks no policy: its time is not the computation time.
            if let Some(est) = self
                .estimator
                .as_mut()
                .filter(|_| plan.source != CommandSource::MinimumRisk)
            {
                if let Err(e) = est.observe(tc_s) {
                    self.counters.estimator_rejections += 1;
                    tracing::warn!(error = %e, "estimator refused t_c");
                }
            }
        }
        self.counters.plan_clamps += u64::from(plan.plan_clamps);

        let wd = self.watchdog.counters();
        let tick = self.shared.stats();
        let late_plans = self.shared.buffer().late_plans();
        let qp = plan.qp;
        let telemetry = GuardTelemetry {
            cycle_id: plan.cycle_id,
            state_stamp_ns: plan.state_stamp_ns,
            tc_observed_s: self.prev_tc_s,
            tc_estimate_s: plan.tc_estimate_s,
            td_estimate_s: plan.td_estimate_s,
            filter_prediction_s: plan.filter.prediction_s,
            filter_p_s2: plan.filter.p_s2,
            filter_q_s2: plan.filter.q_s2,
            filter_r_s2: plan.filter.r_s2,
            filter_gamma: plan.filter.gamma,
            qp_solve_time_s: qp.map_or(0.0, |r| r.solve_time_s),
            qp_iterations: qp.map_or(0, |r| r.iterations),
            qp_status: match qp.map(|r| r.status) {
                Some(QpStatus::Solved) => GuardTelemetry::QP_SOLVED,
                Some(QpStatus::AlmostSolved) => GuardTelemetry::QP_ALMOST_SOLVED,
                _ => GuardTelemetry::QP_FAILED,
            },
            mode: plan.mode as u32,
            fallback_count: wd.fallbacks,
            late_plans,
            clamped_commands: self.counters.plan_clamps + tick.clamped,
            active_policy: plan.active_policy,
            faults: plan.fault.as_ref().map_or(0, Fault::telemetry_flag)
                | if qp.is_some_and(|r| r.status == QpStatus::Failed) {
                    GuardTelemetry::FAULT_QP_FAILED
                } else {
                    0
                },
            _pad: 0,
        };
        self.prev_tc_s = tc_s;
        tracing::trace!(
            tc_s,
            tc_hat_s = plan.tc_estimate_s,
            mode = ?plan.mode,
            late,
            "cycle committed"
        );
        CycleReport {
            telemetry,
            tc_measured_s: tc_s,
            mode: plan.mode,
            fault: plan.fault.clone(),
            transition: plan.transition.clone(),
            late,
            slots_written,
            plan_clamps: plan.plan_clamps,
            first_command: plan.commands().first().copied(),
            qp,
        }
    }

    /// The minimum-risk plan ([`crate::minimum_risk`]) into `pending`: from `state` (or, when
    /// it was refused, the last believed state), shifted through the buffer to the plan's first
    /// slot like any plan, along the last verified path. Nothing without a path, with the
    /// `hold_steering` strategy, or when the last believed state is older than the buffer's
    /// history (the shift could not reach it).
    fn plan_minimum_risk(
        &mut self,
        pending: &mut PendingPlan,
        state: Option<&VehicleState>,
        t0: u64,
    ) {
        if self.cfg.minimum_risk.strategy != Strategy::FollowPath {
            return;
        }
        // Without a verified path, a map alone will do (from where the car is).
        if self.verified_path.is_empty() && self.mrm.map().is_none() {
            return;
        }
        let Some(st) = state.copied().or(self.last_good) else {
            return;
        };
        if st.stamp_ns > t0.saturating_add(self.dt_ns)
            || diff_s(t0, st.stamp_ns) > self.cfg.buffer_history_s
        {
            return;
        }
        if self.verified_path.is_empty() && !self.mrm.has_path() {
            // The map from the car's pose: a path of one pose.
            let here = kinematic_from_state(&st);
            self.verified_path.set(&[here], 0.0);
            self.path_changed = true;
        }
        if self.path_changed {
            self.mrm.set_path(
                &self.verified_path,
                crate::minimum_risk::PATH_CAPACITY as f64 * crate::minimum_risk::PATH_SPACING_M,
                &self.cfg.minimum_risk,
            );
            self.path_changed = false;
            match self.mrm.continuation() {
                Continuation::MapTooFar { offset_m } => tracing::warn!(
                    offset_m,
                    max_offset_m = self.cfg.minimum_risk.map_max_offset_m,
                    "minimum risk: the verified path ends off the map, following its arc"
                ),
                c => tracing::debug!(continuation = ?c, "minimum-risk path set"),
            }
        }
        let first_slot_ns = t0.saturating_add(secs_to_ns(pending.tc_estimate_s));
        let x0 = {
            let buf = self.shared.buffer();
            let s = shift_state(
                &self.model,
                &kinematic_from_state(&st),
                st.stamp_ns,
                first_slot_ns.saturating_add(self.t_a_ns),
                self.t_a_ns,
                &buf,
                self.cfg.shift_substep_s,
            );
            self.fill_envelope.seed_history(
                buf.steering_changes(first_slot_ns.saturating_sub(self.dt_ns), first_slot_ns),
            );
            s.state
        };
        let n = self.mrm.plan(
            &self.cfg.minimum_risk,
            &self.model,
            &x0,
            st.speed_mps * st.yaw_rate_radps,
            self.cfg.dt_s,
            &mut pending.commands,
        );
        for k in 0..n {
            let c = pending.commands[k];
            let valid_from = first_slot_ns.saturating_add(self.dt_ns.saturating_mul(k as u64));
            let v = self.fill_envelope.apply(
                EnvelopeCommand {
                    steering_rad: c.steering_rad,
                    accel_mps2: c.accel_mps2,
                },
                valid_from,
                c.speed_mps.max(st.speed_mps.abs()),
            );
            pending.plan_clamps += u32::from(v.clamped);
            pending.commands[k] = PlanCommand {
                steering_rad: v.command.steering_rad,
                accel_mps2: v.command.accel_mps2,
                speed_mps: c.speed_mps.max(st.speed_mps.abs()),
            };
        }
        pending.len = n;
        pending.first_slot = FirstSlot::At(first_slot_ns);
        pending.source = CommandSource::MinimumRisk;
        pending.shifted = Some(x0);
    }

    fn tc_bound_s(&self) -> f64 {
        match &self.estimator {
            Some(e) => {
                let b = e.bound_s();
                // A broken estimator must not make the plan start in the past or never: fall
                // back to the cycle deadline, the longest a cycle may take.
                if b.is_finite() && b >= 0.0 {
                    b
                } else {
                    self.cfg.cycle_deadline_s
                }
            }
            None => 0.0,
        }
    }

    fn filter_view(&self) -> FilterView {
        let Some(e) = &self.estimator else {
            return FilterView::NONE;
        };
        match e.internals().influence {
            Some(s) => FilterView {
                prediction_s: s.prediction_s.unwrap_or(f64::NAN),
                p_s2: s.p_prior.unwrap_or(f64::NAN),
                q_s2: s.q,
                r_s2: s.r,
                gamma: s.gamma,
            },
            None => FilterView::NONE,
        }
    }

    /// The transition made since the watchdog had made `before` transitions.
    fn new_transition(&self, before: u64) -> Option<Transition> {
        if self.watchdog.counters().transitions > before {
            self.watchdog.last_transition().cloned()
        } else {
            None
        }
    }

    fn display_mode(&self, m: GuardMode) -> GuardMode {
        match (m, self.cfg.plan) {
            (GuardMode::Primary, PlanMode::Passthrough) => GuardMode::Passthrough,
            (GuardMode::Passthrough, PlanMode::PlanB | PlanMode::PlanA) => GuardMode::Primary,
            (m, _) => m,
        }
    }
}

/// Plan B: the N-step rollout from the shifted state. Passthrough: one query on the raw
/// measured state (stored as a one-step rollout).
#[allow(clippy::too_many_arguments)]
fn run_policy(
    use_: PolicyUse,
    rollout: &mut Rollout,
    spec: &RolloutSpec<'_>,
    x0: &KinematicState,
    raw: &VehicleState,
    policy: &mut dyn Policy,
    clock: &dyn Clock,
    round_trip: &mut dyn FnMut(u64, bool),
) -> Result<(), Fault> {
    if use_ == PolicyUse::Rollout {
        rollout.run_observed(spec, x0, policy, clock, round_trip)
    } else {
        let a = query_observed(policy, spec.cycle_id, raw, spec, clock, round_trip)?;
        rollout.set_single(kinematic_from_state(raw), a, spec.params, spec.dt_s);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;
    use crate::policy::{Behaviour, InProcess, PolicyFault, ScriptedPolicy};
    use crate::precompensator::RecordingSink;
    use plant::kinematic::step_with_lag;
    use std::collections::VecDeque;

    const MS: u64 = 1_000_000;

    /// Lane keeping towards y = 0 on a straight road, speed hold.
    fn lane_keep(s: &VehicleState) -> PolicyAnswer {
        PolicyAnswer {
            steering_rad: (-0.04 * s.y_m - 0.5 * s.yaw_rad.sin()).clamp(-0.3, 0.3),
            accel_mps2: 0.5 * (20.0 - s.speed_mps),
        }
    }

    fn state_at(k: &KinematicState, t_ns: u64) -> VehicleState {
        VehicleState {
            stamp_ns: t_ns,
            seq: t_ns / MS,
            x_m: k.x_m,
            y_m: k.y_m,
            yaw_rad: k.yaw_rad,
            speed_mps: k.v_mps,
            steering_actual_rad: k.delta_a_rad,
            ..Default::default()
        }
    }

    fn cfg(delay: &str) -> GuardConfig {
        GuardConfig {
            delay: delay.into(),
            t_a_s: 0.02,
            ..GuardConfig::default()
        }
    }

    /// A kinematic plant (Eq. 1 with lag, 1 ms steps, `t_a` transport queue), the guard core and
    /// a 1 kHz pre-compensator on one simulated clock, planning every 40 ms with `t_c` drawn
    /// from `tc_of_cycle`.
    struct Loop {
        clock: SimClock,
        core: GuardCore,
        pre: Precompensator<RecordingSink>,
        plant: KinematicState,
        queue: VecDeque<(u64, f64, f64)>,
        applied: (f64, f64),
        t_ns: u64,
        pending: Option<(PendingPlan, u64)>,
        reports: Vec<CycleReport>,
        /// (time of x̃_0, x̃_0) for every Plan-B cycle.
        predictions: Vec<(u64, KinematicState)>,
        /// Largest |plant - prediction| position error at the predicted time, m.
        max_prediction_error_m: f64,
        /// Predictions compared with the plant (each at its own time, not only on whole ms).
        compared: usize,
    }

    impl Loop {
        fn new(core: GuardCore, y0_m: f64) -> Self {
            let pre = core.precompensator(RecordingSink::default());
            Self {
                clock: SimClock::new(0),
                core,
                pre,
                plant: KinematicState {
                    y_m: y0_m,
                    v_mps: 20.0,
                    ..Default::default()
                },
                queue: VecDeque::new(),
                applied: (0.0, 0.0),
                t_ns: 0,
                pending: None,
                reports: Vec::new(),
                predictions: Vec::new(),
                max_prediction_error_m: 0.0,
                compared: 0,
            }
        }

        fn run(&mut self, steps_ms: u64, tc_of_cycle: &mut dyn FnMut(u64) -> u64) {
            let p = self.core.config().model.params();
            let t_a = secs_to_ns(self.core.config().t_a_s);
            for _ in 0..steps_ms {
                let t = self.t_ns;
                self.clock.set_ns(t);
                if self.pending.is_none() && t.is_multiple_of(40 * MS) {
                    let plan = self.core.plan(&state_at(&self.plant, t), &self.clock);
                    if let (Some(x0), Some(first)) = (plan.shifted_state(), plan.first_slot_ns()) {
                        self.predictions.push((first + t_a, x0));
                    }
                    let tc = tc_of_cycle(plan.cycle_id());
                    self.pending = Some((plan, t + tc));
                }
                if let Some((_, ready)) = &self.pending {
                    if t >= *ready {
                        let (plan, ready) = self.pending.take().unwrap();
                        self.reports.push(self.core.commit(plan, ready));
                    }
                }
                if let Some(c) = self.pre.tick(t) {
                    self.queue
                        .push_back((t + t_a, c.steering_rad, c.accel_mps2));
                }
                while self.queue.front().is_some_and(|q| q.0 <= t) {
                    let (_, s, a) = self.queue.pop_front().unwrap();
                    self.applied = (s, a);
                }
                // Every prediction whose time falls in [t, t + 1 ms): the applied command is
                // constant over the step (commands change on whole milliseconds only), so the
                // plant's state at that instant is one partial step away.
                for &(tp, x0) in self
                    .predictions
                    .iter()
                    .filter(|(tp, _)| (t..t + MS).contains(tp))
                {
                    let at = step_with_lag(
                        &p,
                        &self.plant,
                        self.applied.0,
                        self.applied.1,
                        (tp - t) as f64 * 1e-9,
                    );
                    let e = (x0.x_m - at.x_m).hypot(x0.y_m - at.y_m);
                    self.max_prediction_error_m = self.max_prediction_error_m.max(e);
                    self.compared += 1;
                }
                self.plant = step_with_lag(&p, &self.plant, self.applied.0, self.applied.1, 0.001);
                self.t_ns += MS;
            }
        }
    }

    fn core_with(cfg: GuardConfig, primary: Box<dyn Policy>) -> GuardCore {
        GuardCore::new(cfg, primary, None).unwrap()
    }

    #[test]
    fn default_config_is_valid_and_round_trips_through_toml() {
        let c = GuardConfig::default();
        c.validate().unwrap();
        let text = c.to_toml_string();
        assert_eq!(GuardConfig::from_toml_str(&text).unwrap(), c);
        let partial = GuardConfig::from_toml_str(
            "horizon = 20\nplan = \"passthrough\"\ndelay = \"constant:0.05\"\n[model]\nk_delta_per_s = 12.0\n",
        )
        .unwrap();
        assert_eq!(partial.horizon, 20);
        assert_eq!(partial.plan, PlanMode::Passthrough);
        assert_eq!(partial.model.k_delta_per_s, 12.0);
        assert_eq!(partial.model.wheelbase_m, 3.0);
    }

    #[test]
    fn the_documented_toml_example_is_the_default() {
        // The block in GuardConfig's docs must parse and equal the defaults (up to the rounded
        // steering bound), so the documentation cannot drift from the code.
        let src = include_str!("core.rs");
        let start = src.find("/// ```toml\n").unwrap() + "/// ```toml\n".len();
        let end = start + src[start..].find("/// ```\n").unwrap();
        let text: String = src[start..end]
            .lines()
            .map(|l| l.trim_start().trim_start_matches("///").trim_start())
            .map(|l| format!("{l}\n"))
            .collect();
        let parsed = GuardConfig::from_toml_str(&text).unwrap();
        let mut want = GuardConfig::default();
        assert!((parsed.steering_max_rad - want.steering_max_rad).abs() < 1e-4);
        want.steering_max_rad = parsed.steering_max_rad;
        assert!(
            (parsed.plausibility.max_abs_steering_rad - want.plausibility.max_abs_steering_rad)
                .abs()
                < 1e-4
        );
        want.plausibility.max_abs_steering_rad = parsed.plausibility.max_abs_steering_rad;
        assert_eq!(parsed, want);
    }

    #[test]
    fn config_errors_name_the_field_or_line() {
        let e = GuardConfig::from_toml_str("dt_s = 0.04\nhorizn = 8\n").unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("horizn") && msg.contains("line 2"), "{msg}");
        let e = GuardConfig::from_toml_str("q_ac = -1.0").unwrap_err();
        assert!(e.to_string().contains("q_ac"), "{e}");
        let e = GuardConfig::from_toml_str("horizon = 0").unwrap_err();
        assert!(e.to_string().contains("horizon"), "{e}");
        let e = GuardConfig::from_toml_str("delay = \"influenza\"").unwrap_err();
        assert!(e.to_string().contains("delay"), "{e}");
        let e = GuardConfig::from_toml_str("plan = \"c\"").unwrap_err();
        assert!(e.to_string().contains("plan"), "{e}");
        let e = GuardConfig::from_toml_str("[model]\nk_delta_per_s = 0.0").unwrap_err();
        assert!(e.to_string().contains("model.k_delta_per_s"), "{e}");
        let e = GuardConfig::from_toml_str("mrm_decel_mps2 = 9.0").unwrap_err();
        assert!(e.to_string().contains("mrm_decel_mps2"), "{e}");
    }

    #[test]
    fn shifted_state_predicts_the_plant_at_t_plus_td() {
        // The guard's model is the plant's, t_c equals its bound: x̃_0 must be where the plant
        // is at t0 + t̂_c + t_a (up to the integrators' sub-step difference).
        let core = core_with(
            cfg("constant:0.01"),
            Box::new(InProcess::new("lk", lane_keep)),
        );
        let mut l = Loop::new(core, 1.0);
        l.run(3_000, &mut |_| 10 * MS);
        assert!(l.predictions.len() > 70);
        let due = l.predictions.iter().filter(|(tp, _)| *tp < l.t_ns).count();
        assert_eq!(l.compared, due, "every prediction compared");
        assert!(
            l.max_prediction_error_m < 2e-3,
            "prediction error {} m",
            l.max_prediction_error_m
        );
        assert!(l.reports.iter().all(|r| !r.late), "t_c = t̂_c is on time");
        // The closed loop converges to the lane centre.
        assert!(l.plant.y_m.abs() < 0.05, "y = {}", l.plant.y_m);
        let r = l.reports.last().unwrap();
        assert_eq!(r.mode, GuardMode::Primary);
        assert_eq!(r.telemetry.qp_status, GuardTelemetry::QP_SOLVED);
        assert!((r.telemetry.tc_estimate_s - 0.01).abs() < 1e-12);
        assert!((r.telemetry.td_estimate_s - 0.03).abs() < 1e-12);
        assert!((r.telemetry.tc_observed_s - 0.01).abs() < 1e-12);
        assert_eq!(r.telemetry.active_policy_name(), "lk");
        assert_eq!(r.telemetry.late_plans, 0);
    }

    #[test]
    fn plans_later_than_the_bound_are_late_and_counted() {
        let core = core_with(
            cfg("constant:0.01"),
            Box::new(InProcess::new("lk", lane_keep)),
        );
        let mut l = Loop::new(core, 1.0);
        // Every third cycle takes 25 ms against a 10 ms bound.
        l.run(1_200, &mut |c| if c % 3 == 0 { 25 * MS } else { 10 * MS });
        let late: Vec<bool> = l.reports.iter().map(|r| r.late).collect();
        assert_eq!(late.iter().filter(|&&x| x).count(), l.reports.len() / 3);
        for r in &l.reports {
            assert_eq!(r.late, r.telemetry.cycle_id % 3 == 0);
        }
        assert_eq!(
            l.reports.last().unwrap().telemetry.late_plans,
            (l.reports.len() / 3) as u64
        );
        // Late plans lose only their past: 15 ms of the first slot.
        let r = l.reports.iter().find(|r| r.late).unwrap();
        assert_eq!(r.slots_written, 8);
    }

    #[test]
    fn influence_tracks_the_measured_compute_time() {
        let core = core_with(cfg("influence"), Box::new(InProcess::new("lk", lane_keep)));
        let mut l = Loop::new(core, 0.5);
        l.run(8_000, &mut |c| (8 + c % 3) * MS);
        // Every cycle's prediction was compared (INFLUENCE's bound is not a whole number of
        // milliseconds, so the predicted times almost never fall on the plant's 1 ms grid),
        // except those still in the future when the run ended.
        let due = l.predictions.iter().filter(|(tp, _)| *tp < l.t_ns).count();
        assert!(due >= 190, "{due} predictions");
        assert_eq!(l.compared, due);
        let r = l.reports.last().unwrap();
        // A bound above the samples it has seen, far below the 0.2 s prior.
        assert!(
            r.telemetry.tc_estimate_s >= 0.008,
            "{}",
            r.telemetry.tc_estimate_s
        );
        assert!(
            r.telemetry.tc_estimate_s < 0.05,
            "{}",
            r.telemetry.tc_estimate_s
        );
        assert!(r.telemetry.filter_prediction_s.is_finite());
        assert!(
            l.max_prediction_error_m < 0.05,
            "{}",
            l.max_prediction_error_m
        );
    }

    #[test]
    fn a_minimum_risk_map_is_checked_naming_its_key_and_loaded_by_the_core() {
        let e = GuardConfig::from_toml_str("[minimum_risk]\nmap_track = \"nope\"").unwrap_err();
        assert!(e.to_string().contains("minimum_risk.map_track"), "{e}");
        let e = GuardConfig::from_toml_str("[minimum_risk]\nmap_max_offset_m = 0").unwrap_err();
        assert!(
            e.to_string().contains("minimum_risk.map_max_offset_m"),
            "{e}"
        );
        // The file is read when the core is built.
        let c = GuardConfig::from_toml_str("[minimum_risk]\nmap_csv = \"/nonexistent/map.csv\"")
            .unwrap();
        let e = GuardCore::new(c, Box::new(InProcess::new("lk", lane_keep)), None).unwrap_err();
        assert!(e.to_string().contains("minimum_risk.map_csv"), "{e}");
        let c =
            GuardConfig::from_toml_str("[minimum_risk]\nmap_track = \"speedway_oval\"").unwrap();
        let core = core_with(c, Box::new(InProcess::new("lk", lane_keep)));
        assert!(core.minimum_risk_map().is_some_and(|m| m.is_closed()));
    }

    #[test]
    fn with_a_map_the_manoeuvre_needs_no_verified_path() {
        // The policy is dead from the first cycle: no plan was ever verified. Without a map
        // nothing is written (the buffer's own braking, steering held); with one (a straight
        // along y = 0) the manoeuvre follows it from where the car is, 1 m beside it.
        let dead = || {
            Box::new(ScriptedPolicy::new("lk", lane_keep).during(
                0,
                u64::MAX,
                Behaviour::Fault(PolicyFault::Dead),
            ))
        };
        let mut l = Loop::new(core_with(cfg("constant:0.01"), dead()), 1.0);
        l.run(400, &mut |_| 10 * MS);
        assert!(l.reports.iter().all(|r| r.slots_written == 0));
        let mut core = core_with(cfg("constant:0.01"), dead());
        let map = crate::minimum_risk::map_from_points(
            &[(-100.0, 0.0), (2000.0, 0.0)],
            false,
            "test",
            "line",
        )
        .unwrap();
        core.set_minimum_risk_map(Some(Arc::new(map)));
        let mut l = Loop::new(core, 1.0);
        l.run(8000, &mut |_| 10 * MS);
        assert!(l.reports.iter().all(|r| r.mode == GuardMode::MinimumRisk));
        assert!(l.reports.iter().all(|r| r.slots_written == MAX_HORIZON));
        assert!(matches!(
            l.core.minimum_risk_continuation(),
            Continuation::Map { offset_m } if (offset_m - 1.0).abs() < 0.05
        ));
        // 20 m/s at 8 m/s^2: stopped after 2.5 s, 25 m on; the 1 m offset fades over 99 m
        // (MAP_BLEND_CURVATURE_PER_M), to 0.85 m 25 m on.
        assert_eq!(l.plant.v_mps, 0.0);
        assert!((l.plant.y_m - 0.85).abs() < 0.1, "y = {}", l.plant.y_m);
        assert!((l.plant.x_m - 25.0).abs() < 3.0, "x = {}", l.plant.x_m);
    }

    #[test]
    fn a_dead_primary_without_backup_brakes_to_a_stop_and_recovers_after_k_cycles() {
        let mut c = cfg("constant:0.01");
        c.healthy_cycles_to_recover = 3;
        let pol = ScriptedPolicy::new("lk", lane_keep).during(
            10,
            40,
            Behaviour::Fault(PolicyFault::Dead),
        );
        let core = core_with(c, Box::new(pol));
        let mut l = Loop::new(core, 0.2);
        l.run(9 * 40, &mut |_| 10 * MS);
        let safe_end = l.core.shared_plan().buffer().safe_end_ns();
        l.run(31 * 40, &mut |_| 10 * MS);
        let r10 = &l.reports[9];
        assert_eq!(r10.telemetry.cycle_id, 10);
        assert_eq!(
            r10.mode,
            GuardMode::MinimumRisk,
            "fallback in the faulty cycle"
        );
        assert_eq!(r10.fault, Some(Fault::Policy(PolicyFault::Dead)));
        assert_eq!(r10.telemetry.fallback_count, 1);
        // The faulty cycle replaced the rest of the primary's plan by a braking plan (issue 9:
        // nothing of a plan that may accelerate is executed after entering minimum risk)...
        assert_eq!(r10.slots_written, MAX_HORIZON);
        let first = r10.first_command.unwrap();
        assert!(first.accel_mps2 < 0.0, "{first:?}");
        {
            let shared = l.core.shared_plan();
            let buf = shared.buffer();
            assert!(buf.safe_end_ns() > safe_end);
            let now = l.t_ns;
            let future: Vec<_> = buf.slots().iter().filter(|s| s.end_ns > now).collect();
            assert!(!future.is_empty());
            assert!(future
                .iter()
                .all(|s| s.source == CommandSource::MinimumRisk && s.command.accel_mps2 < 0.0));
        }
        assert!(l.core.counters().minimum_risk_plans >= 30);
        // ...and the car comes to a stop on its lane (31 cycles = 1.24 s: 20 m/s at the
        // default 6 m/s^2 needs 3.3 s, so check the deceleration and the path instead).
        assert!(l.plant.v_mps < 20.0 - 5.0 * 1.0, "v = {}", l.plant.v_mps);
        assert!(l.plant.y_m.abs() < 0.3, "y = {}", l.plant.y_m);
        let stats = l.core.shared_plan().stats();
        assert!(stats.minimum_risk_ticks > 800);
        // Recovery: healthy from cycle 41, primary again at cycle 43 (K = 3).
        l.run(6 * 40, &mut |_| 10 * MS);
        let mode_of = |id: u64| {
            l.reports
                .iter()
                .find(|r| r.telemetry.cycle_id == id)
                .unwrap()
                .mode
        };
        assert_eq!(mode_of(42), GuardMode::MinimumRisk);
        assert_eq!(mode_of(43), GuardMode::Primary);
        let t = l
            .reports
            .iter()
            .find(|r| r.telemetry.cycle_id == 43)
            .unwrap()
            .transition
            .clone()
            .unwrap();
        assert_eq!(
            (t.from, t.to, t.cause),
            (GuardMode::MinimumRisk, GuardMode::Primary, None)
        );
    }

    #[test]
    fn a_slow_primary_hands_over_to_the_backup() {
        let clock_shared = SimClock::new(0);
        let mut c = cfg("constant:0.01");
        c.query_deadline_s = 0.001;
        c.healthy_cycles_to_recover = 2;
        // 2 ms per query in cycles 5..=8 (the loop's clock is re-set every step, so the latency
        // only shows inside a cycle).
        let primary = ScriptedPolicy::new("primary", lane_keep)
            .with_clock(clock_shared.clone(), 0)
            .during(
                5,
                8,
                Behaviour::Slow {
                    per_query_ns: 2 * MS,
                },
            );
        let backup = InProcess::new("backup", |s: &VehicleState| PolicyAnswer {
            steering_rad: (-0.02 * s.y_m).clamp(-0.1, 0.1),
            accel_mps2: 0.0,
        });
        let core = GuardCore::new(c, Box::new(primary), Some(Box::new(backup))).unwrap();
        let mut l = Loop::new(core, 0.5);
        l.clock = clock_shared;
        l.run(14 * 40, &mut |_| 10 * MS);
        let modes: Vec<GuardMode> = l.reports.iter().map(|r| r.mode).collect();
        assert_eq!(modes[3], GuardMode::Primary);
        assert_eq!(modes[4], GuardMode::Backup);
        assert_eq!(
            l.reports[4].fault,
            Some(Fault::Policy(PolicyFault::Timeout))
        );
        assert_eq!(l.reports[4].telemetry.active_policy_name(), "backup");
        assert!(modes[4..=7].iter().all(|&m| m == GuardMode::Backup));
        assert_eq!(
            modes[8],
            GuardMode::Backup,
            "one healthy cycle is not enough"
        );
        assert_eq!(modes[9], GuardMode::Primary);
        assert_eq!(l.reports[9].telemetry.fallback_count, 1);
        // The backup's plan was executed.
        let log = l.pre.sink().commands.lock().unwrap();
        assert!(log.iter().any(|c| c.source == CommandSource::Backup as u32));
    }

    #[test]
    fn a_cycle_over_its_deadline_is_a_fault() {
        let clock = SimClock::new(0);
        let mut c = cfg("constant:0.01");
        c.cycle_deadline_s = 0.01;
        c.query_deadline_s = 0.005;
        let pol = ScriptedPolicy::new("p", lane_keep).with_clock(clock.clone(), 2 * MS);
        let mut core = core_with(c, Box::new(pol));
        let s = state_at(&KinematicState::default(), 0);
        let r = core.cycle(&s, &clock);
        assert_eq!(r.fault, Some(Fault::CycleOverrun));
        assert_eq!(r.mode, GuardMode::MinimumRisk);
        assert!(r.tc_measured_s > 0.01);
    }

    /// A car driving straight at 20 m/s, sampled every 40 ms: the state of cycle `k` of plant
    /// epoch `epoch_start_ns`.
    fn straight(k: u64, epoch_start_ns: u64) -> VehicleState {
        VehicleState {
            stamp_ns: epoch_start_ns + k * 40 * MS,
            seq: k,
            x_m: 0.8 * k as f64,
            speed_mps: 20.0,
            ..Default::default()
        }
    }

    #[test]
    fn a_plant_restart_is_a_named_fault_and_the_guard_resynchronises_and_keeps_cycling() {
        let mut c = cfg("constant:0.01");
        c.healthy_cycles_to_recover = 3;
        let mut core = core_with(c, Box::new(InProcess::new("lk", lane_keep)));
        let clock = SimClock::new(0);
        let pre_shared = core.shared_plan();
        for k in 0..200 {
            let s = straight(k, 0);
            clock.set_ns(s.stamp_ns + MS);
            assert_eq!(core.cycle(&s, &clock).mode, GuardMode::Primary, "k = {k}");
        }
        let end_before = pre_shared.buffer().safe_end_ns().unwrap();
        // The plant restarts 8 s in: its stamps and sequence numbers start again at 0. The
        // clock's owner follows the new epoch and moves the buffer with it.
        let old_now = clock.now_ns();
        let s = straight(0, 0);
        clock.set_ns(s.stamp_ns + MS);
        core.rebase_time(clock.now_ns() as i64 - old_now as i64);
        let r = core.cycle(&s, &clock);
        assert!(
            matches!(
                r.fault,
                Some(Fault::PlantEpochChange {
                    seq_from: 199,
                    seq_to: 0,
                    ..
                })
            ),
            "{:?}",
            r.fault
        );
        assert_eq!(r.mode, GuardMode::MinimumRisk);
        // The buffer is on the new timebase, and its future is the minimum-risk plan from the
        // last believed state (rebased with it) from the plan's first slot on.
        assert_eq!(r.slots_written, MAX_HORIZON);
        let end_after = pre_shared.buffer().safe_end_ns().unwrap();
        assert!(end_after > clock.now_ns(), "{end_after}");
        let slots = pre_shared.buffer().slots().to_vec();
        let mrm_from = slots
            .iter()
            .find(|s| s.source == CommandSource::MinimumRisk)
            .unwrap()
            .start_ns;
        assert!(mrm_from <= clock.now_ns() + 20 * MS, "{mrm_from}");
        let _ = end_before;
        let mut pre = core.precompensator(RecordingSink::default());
        let cmd = pre.tick(mrm_from).unwrap();
        assert_eq!(cmd.source, CommandSource::MinimumRisk as u32);
        assert!(cmd.accel_mps2 < 0.0);
        // Cycling goes on in the new epoch; K healthy cycles later the primary is back.
        let modes: Vec<GuardMode> = (1..=3)
            .map(|k| {
                let s = straight(k, 0);
                clock.set_ns(s.stamp_ns + MS);
                core.cycle(&s, &clock).mode
            })
            .collect();
        assert_eq!(
            modes,
            [
                GuardMode::MinimumRisk,
                GuardMode::MinimumRisk,
                GuardMode::Primary
            ]
        );
        assert_eq!(core.state_check_counters().epoch_changes, 1);
    }

    #[test]
    fn a_clock_that_does_not_follow_a_restart_still_never_stops_the_cycles() {
        let mut core = core_with(
            cfg("constant:0.01"),
            Box::new(InProcess::new("lk", lane_keep)),
        );
        let clock = SimClock::new(0);
        for k in 0..100 {
            let s = straight(k, 0);
            clock.set_ns(s.stamp_ns + MS);
            core.cycle(&s, &clock);
        }
        // The harness keeps its clock; the restarted plant's states look 4 s old: refused
        // (epoch change, then stale) every cycle, never planned on, never a panic.
        for k in 0..50 {
            clock.set_ns(clock.now_ns() + 40 * MS);
            let r = core.cycle(&straight(k, 0), &clock);
            assert_eq!(r.mode, GuardMode::MinimumRisk);
            assert!(r.fault.as_ref().is_some_and(Fault::is_state_fault));
        }
        assert_eq!(core.counters().cycles, 150);
    }

    #[test]
    fn a_state_stamped_in_the_future_is_refused_and_the_next_ones_are_planned_on() {
        let mut c = cfg("constant:0.01");
        c.healthy_cycles_to_recover = 1;
        let mut core = core_with(c, Box::new(InProcess::new("lk", lane_keep)));
        let clock = SimClock::new(0);
        for k in 0..20 {
            let s = straight(k, 0);
            clock.set_ns(s.stamp_ns + MS);
            core.cycle(&s, &clock);
        }
        let mut s = straight(20, 0);
        s.stamp_ns += 60_000 * MS;
        clock.set_ns(straight(20, 0).stamp_ns + MS);
        let r = core.cycle(&s, &clock);
        assert!(
            matches!(r.fault, Some(Fault::FutureState { ahead_s }) if ahead_s > 59.9),
            "{:?}",
            r.fault
        );
        assert_eq!(r.mode, GuardMode::MinimumRisk);
        // Not planned on: the minimum-risk plan starts from the last believed state (straight
        // ahead, so no steering), braking.
        assert_eq!(r.slots_written, MAX_HORIZON);
        let c = r.first_command.unwrap();
        assert!(c.accel_mps2 < 0.0 && c.steering_rad.abs() < 0.01, "{c:?}");
        let s = straight(21, 0);
        clock.set_ns(s.stamp_ns + MS);
        let r = core.cycle(&s, &clock);
        assert_eq!((r.mode, r.fault), (GuardMode::Primary, None));
    }

    #[test]
    fn an_implausible_jump_is_never_planned_on() {
        let mut core = core_with(
            cfg("constant:0.01"),
            Box::new(InProcess::new("lk", lane_keep)),
        );
        let clock = SimClock::new(0);
        for k in 0..20 {
            let s = straight(k, 0);
            clock.set_ns(s.stamp_ns + MS);
            core.cycle(&s, &clock);
        }
        let mut s = straight(20, 0);
        s.x_m += 1e6;
        clock.set_ns(s.stamp_ns + MS);
        let r = core.cycle(&s, &clock);
        assert!(
            matches!(r.fault, Some(Fault::ImplausibleState { quantity, .. }) if quantity.starts_with("position jump")),
            "{:?}",
            r.fault
        );
        assert_eq!(r.mode, GuardMode::MinimumRisk);
        // Not planned on: the minimum-risk plan starts from the last believed state (straight
        // ahead, so no steering), braking.
        assert_eq!(r.slots_written, MAX_HORIZON);
        let c = r.first_command.unwrap();
        assert!(c.accel_mps2 < 0.0 && c.steering_rad.abs() < 0.01, "{c:?}");
        assert_eq!(core.state_check_counters().implausible, 1);
    }

    #[test]
    fn a_qp_failure_is_a_counted_flagged_fault_that_writes_only_braking_and_never_reads_primary() {
        let mut c = cfg("constant:0.01");
        c.healthy_cycles_to_recover = 2;
        let mut core = core_with(c, Box::new(InProcess::new("lk", lane_keep)));
        let clock = SimClock::new(0);
        for k in 0..10 {
            let s = straight(k, 0);
            clock.set_ns(s.stamp_ns + MS);
            assert_eq!(core.cycle(&s, &clock).mode, GuardMode::Primary);
        }
        let end = core.shared_plan().buffer().safe_end_ns();
        // A weight no valid configuration allows (the ranges refuse it): clarabel fails on
        // every QP. (The fast path solves it, u = 0 to rounding: it is switched off here, as
        // if it had given up.)
        let mut p = core.config().qp_params();
        p.r_ac = 1e300;
        core.planner
            .step_response_qp_mut()
            .unwrap()
            .set_params(p)
            .unwrap();
        core.planner
            .step_response_qp_mut()
            .unwrap()
            .set_fast_path(false);
        for k in 10..20 {
            let s = straight(k, 0);
            clock.set_ns(s.stamp_ns + MS);
            let r = core.cycle(&s, &clock);
            assert_eq!(r.mode, GuardMode::MinimumRisk, "k = {k}");
            // Only the minimum-risk plan is written (braking along the last verified path).
            if let Some(c) = r.first_command {
                assert!(c.accel_mps2 < 0.0, "k = {k}: {c:?}");
            }
            if r.qp.is_some() {
                assert!(
                    matches!(r.fault, Some(Fault::QpFailed { .. })),
                    "{:?}",
                    r.fault
                );
                assert_ne!(r.telemetry.faults & GuardTelemetry::FAULT_QP_FAILED, 0);
                assert_eq!(r.telemetry.qp_status, GuardTelemetry::QP_FAILED);
            }
        }
        // Nothing of a failed plan was written: the buffer's future is the minimum-risk plan.
        assert!(core.shared_plan().buffer().safe_end_ns() > end);
        let now = clock.now_ns();
        assert!(core
            .shared_plan()
            .buffer()
            .slots()
            .iter()
            .filter(|s| s.start_ns > now + 40 * MS)
            .all(|s| s.source == CommandSource::MinimumRisk));
        let failures = core.counters().qp_failures;
        assert!(failures >= 3, "{failures}");
        // Valid weights again: back to the primary after K = 2 cycles with a solved QP.
        let p = core.config().qp_params();
        core.planner
            .step_response_qp_mut()
            .unwrap()
            .set_params(p)
            .unwrap();
        core.planner
            .step_response_qp_mut()
            .unwrap()
            .set_fast_path(true);
        let modes: Vec<GuardMode> = (20..24)
            .map(|k| {
                let s = straight(k, 0);
                clock.set_ns(s.stamp_ns + MS);
                core.cycle(&s, &clock).mode
            })
            .collect();
        assert!(modes.ends_with(&[GuardMode::Primary]), "{modes:?}");
        assert_eq!(core.counters().qp_failures, failures);
    }

    #[test]
    fn a_stale_or_broken_state_is_minimum_risk() {
        let clock = SimClock::new(500 * MS);
        let mut core = core_with(
            cfg("constant:0.01"),
            Box::new(InProcess::new("lk", lane_keep)),
        );
        let s = state_at(&KinematicState::default(), 300 * MS);
        let r = core.cycle(&s, &clock);
        assert!(
            matches!(r.fault, Some(Fault::StaleState { .. })),
            "{:?}",
            r.fault
        );
        assert_eq!(r.mode, GuardMode::MinimumRisk);
        assert_eq!(r.slots_written, 0);
        let mut bad = state_at(&KinematicState::default(), 500 * MS);
        bad.yaw_rad = f64::NAN;
        assert_eq!(core.cycle(&bad, &clock).fault, Some(Fault::InvalidState));
    }

    #[test]
    fn invalid_answers_never_reach_the_buffer() {
        let clock = SimClock::new(0);
        let pol = ScriptedPolicy::new("p", lane_keep).during(
            2,
            2,
            Behaviour::Answer(PolicyAnswer {
                steering_rad: f64::NAN,
                accel_mps2: 0.0,
            }),
        );
        let mut core = core_with(cfg("constant:0.01"), Box::new(pol));
        let s = state_at(
            &KinematicState {
                v_mps: 10.0,
                ..Default::default()
            },
            0,
        );
        assert_eq!(core.cycle(&s, &clock).mode, GuardMode::Primary);
        let r = core.cycle(&s, &clock);
        assert!(matches!(
            r.fault,
            Some(Fault::Policy(PolicyFault::Invalid(_)))
        ));
        assert!(core
            .shared_plan()
            .buffer()
            .slots()
            .iter()
            .all(|s| s.command.steering_rad.is_finite()));
    }

    #[test]
    fn passthrough_forwards_the_raw_command_from_the_commit() {
        let mut c = cfg("constant:0.01");
        c.plan = PlanMode::Passthrough;
        let core = core_with(c, Box::new(InProcess::new("lk", lane_keep)));
        let mut l = Loop::new(core, 1.0);
        l.run(41, &mut |_| 15 * MS);
        let r = &l.reports[0];
        assert_eq!(r.mode, GuardMode::Passthrough);
        assert!(r.qp.is_none());
        // The policy's answer on the measured state at t = 0, valid from t_c = 15 ms.
        let want = lane_keep(&state_at(
            &KinematicState {
                y_m: 1.0,
                v_mps: 20.0,
                ..Default::default()
            },
            0,
        ));
        let first = r.first_command.unwrap();
        assert!((first.steering_rad - want.steering_rad).abs() < 1e-15);
        let log = l.pre.sink().commands.lock().unwrap();
        assert_eq!(log.len(), 41 - 15);
        assert_eq!(log[0].valid_from_ns, 15 * MS);
        assert_eq!(log[0].source, CommandSource::Passthrough as u32);
        assert!(!r.late, "passthrough plans start at their commit");
    }

    #[test]
    fn delay_none_neither_shifts_nor_waits() {
        let core = core_with(cfg("none"), Box::new(InProcess::new("lk", lane_keep)));
        let mut l = Loop::new(core, 1.0);
        l.run(200, &mut |_| 10 * MS);
        assert!(l.predictions.is_empty(), "no shift");
        let r = &l.reports[0];
        assert_eq!(r.telemetry.tc_estimate_s, 0.0);
        assert_eq!(r.telemetry.td_estimate_s, 0.0);
        assert!(r.late, "plans start at t0, so they are late by t_c");
        assert!(r.telemetry.filter_prediction_s.is_nan());
        assert_eq!(r.telemetry.qp_status, GuardTelemetry::QP_SOLVED);
    }

    #[test]
    fn plan_b_keeps_a_loop_stable_that_delays_make_oscillate() {
        // A lane-keeping policy that is well damped without delays (poles at about -4 and -9
        // rad/s at 20 m/s) meets t_c = 30 ms, t_a = 30 ms and the 30 1/s steering lag. Passed
        // through unguarded it ends in a limit cycle (bounded only by the envelope's friction
        // limit); behind Plan B it settles. Same policy, same delays.
        let late_rms = |plan: PlanMode| {
            let mut c = cfg("constant:0.03");
            c.plan = plan;
            c.t_a_s = 0.03;
            c.steering_rate_max_radps = 10.0;
            let stiff = |s: &VehicleState| PolicyAnswer {
                steering_rad: (-0.3 * s.y_m - 2.0 * s.yaw_rad.sin()).clamp(-0.4, 0.4),
                accel_mps2: 0.0,
            };
            let core = core_with(c, Box::new(InProcess::new("stiff", stiff)));
            let mut l = Loop::new(core, 2.0);
            l.run(2_000, &mut |_| 30 * MS);
            let mut sum_sq = 0.0;
            for _ in 0..50 {
                l.run(40, &mut |_| 30 * MS);
                sum_sq += l.plant.y_m * l.plant.y_m;
            }
            (sum_sq / 50.0).sqrt()
        };
        let b = late_rms(PlanMode::PlanB);
        let raw = late_rms(PlanMode::Passthrough);
        assert!(raw > 0.02, "passthrough should oscillate: RMS {raw} m");
        assert!(
            b < 0.1 * raw,
            "RMS lateral error over 2-4 s: plan B {b} m, passthrough {raw} m"
        );
    }

    #[test]
    fn swap_checks_and_replaces_at_a_cycle_boundary() {
        let clock = SimClock::new(0);
        let mut core = core_with(
            cfg("constant:0.01"),
            Box::new(InProcess::new("a", lane_keep)),
        );
        let s = state_at(
            &KinematicState {
                v_mps: 5.0,
                ..Default::default()
            },
            0,
        );
        let mut bad = ScriptedPolicy::new("bad", lane_keep).during(
            0,
            u64::MAX,
            Behaviour::Fault(PolicyFault::CannotAct),
        );
        assert_eq!(
            core.check_policy(&mut bad, &s, &clock),
            Err(Fault::Policy(PolicyFault::CannotAct))
        );
        let mut good = InProcess::new("b", lane_keep);
        assert!(core.check_policy(&mut good, &s, &clock).is_ok());
        core.cycle(&s, &clock);
        let old = core.replace_primary(Box::new(good));
        assert_eq!(old.name(), "a");
        let r = core.cycle(&s, &clock);
        assert_eq!(r.telemetry.active_policy_name(), "b");
        let st = core.status();
        assert_eq!(st.active_policy, "b");
        assert_eq!(st.cycles, 2);
        assert_eq!(st.mode, GuardMode::Primary);
        assert_eq!(st.estimator, "constant:0.01");
        assert!((st.tc_estimate_s - 0.01).abs() < 1e-12);
        core.set_qp_weights(3.0, 0.1).unwrap();
        assert!(core.set_qp_weights(-1.0, 0.1).is_err());
        assert_eq!(core.config().q_ac, 3.0);
        core.set_delay("rfc6298").unwrap();
        assert_eq!(core.delay_spec(), "rfc6298");
        assert!(core.set_delay("nope").is_err());
    }

    fn behaviour_strategy() -> impl proptest::strategy::Strategy<Value = Behaviour> {
        use proptest::prelude::*;
        prop_oneof![
            6 => Just(Behaviour::Normal),
            1 => Just(Behaviour::Fault(PolicyFault::Dead)),
            1 => Just(Behaviour::Fault(PolicyFault::Timeout)),
            1 => Just(Behaviour::Fault(PolicyFault::CannotAct)),
            1 => Just(Behaviour::Answer(PolicyAnswer { steering_rad: f64::NAN, accel_mps2: 0.0 })),
            1 => Just(Behaviour::Answer(PolicyAnswer { steering_rad: 0.0, accel_mps2: 1e9 })),
            1 => (-1.5f64..1.5, -20.0f64..10.0).prop_map(|(s, a)| Behaviour::Answer(PolicyAnswer { steering_rad: s, accel_mps2: a })),
        ]
    }

    proptest::proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(proptest::prelude::ProptestConfig {
            cases: 24,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0xc07e),
            ..Default::default()
        })]
        /// Whatever the policy does and however long cycles take: every forwarded command is
        /// finite and within the envelope, commands never go back in time (the past is never
        /// overwritten), a faulty cycle never executes the primary, and the primary comes back
        /// only after K healthy cycles.
        #[test]
        fn the_core_keeps_its_invariants_under_random_faults_and_delays(
            script in proptest::collection::vec(behaviour_strategy(), 30),
            tcs_ms in proptest::collection::vec(1u64..45, 30),
            passthrough in proptest::bool::ANY,
            k in 1u32..4,
        ) {
            let mut c = cfg("influence");
            c.healthy_cycles_to_recover = k;
            if passthrough {
                c.plan = PlanMode::Passthrough;
            }
            let mut pol = ScriptedPolicy::new("p", lane_keep);
            for (i, b) in script.iter().enumerate() {
                pol = pol.during(i as u64 + 1, i as u64 + 1, b.clone());
            }
            let limits = c.envelope_limits();
            let core = core_with(c, Box::new(pol));
            let mut l = Loop::new(core, 0.5);
            let tcs = tcs_ms.clone();
            l.run(30 * 40 + 50, &mut |id| tcs[((id - 1) as usize).min(29)] * MS);
            let log = l.pre.sink().commands.lock().unwrap();
            let mut last_valid_from = 0;
            for cmd in log.iter() {
                proptest::prop_assert!(cmd.is_finite());
                proptest::prop_assert!(cmd.steering_rad.abs() <= limits.steering_max_rad + 1e-12);
                proptest::prop_assert!(cmd.accel_mps2 >= limits.accel_min_mps2 && cmd.accel_mps2 <= limits.accel_max_mps2);
                proptest::prop_assert!(cmd.valid_from_ns >= last_valid_from);
                last_valid_from = cmd.valid_from_ns;
            }
            let mut streak = 0u32;
            let mut in_fallback = false;
            for r in &l.reports {
                if r.fault.is_some() {
                    streak = 0;
                    proptest::prop_assert!(r.mode == GuardMode::MinimumRisk, "{:?} {:?}", r.mode, r.fault);
                    in_fallback = true;
                } else {
                    streak += 1;
                    if in_fallback {
                        let back = r.mode != GuardMode::MinimumRisk;
                        proptest::prop_assert_eq!(back, streak >= k);
                        in_fallback = !back;
                    }
                }
            }
        }
    }

    #[test]
    fn the_core_is_send() {
        fn is_send<T: Send>() {}
        is_send::<GuardCore>();
        is_send::<PendingPlan>();
    }
}
