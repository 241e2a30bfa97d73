//! The planner stage of a guard cycle (issue 11, item 1): what turns the (shifted) start state
//! into the nominal commands of one plan.
//!
//! [`crate::core::GuardCore`] orchestrates every cycle in the same stages,
//!
//! ```text
//! estimate (t̂_c, t̂_d) -> check + shift (x̃_0 at t0 + t̂_d) -> [policy queries] -> plan -> envelope -> buffer
//! ```
//!
//! and only the *plan* stage differs between the guard's planners, behind the [`Planner`]
//! trait:
//!
//! - [`PlanB`] (paper, "Controller Plan B"): the policy's N-step rollout from the shifted state
//!   (done by the core, which owns the policies and the watchdog) corrected for the steering
//!   lag by the step-response QP, Eq. (5) ([`crate::step_response_qp`]);
//! - [`Passthrough`]: the unguarded baseline, the policy's one answer on the raw state;
//! - Plan A, the delay-aware robust tube MPC (paper, Eqs. 2-3; [`crate::plan_a`]), which asks
//!   no policy.
//!
//! A planner never writes the buffer and never applies the envelope: the core does both, the
//! same way for every planner, so the envelope, the late-plan accounting, the minimum-risk
//! manoeuvre and the telemetry do not depend on which planner made the plan.
//!
//! A plan's slot may carry a nominal state `x̄_k` and a feedback gain `K_k` (the tube MPC's
//! ancillary controller, paper Eq. 2: `u = ū + K (x - x̄)`), which the pre-compensator applies
//! at its own rate ([`crate::precompensator`]). Plan B and passthrough carry none.
//!
//! Planners are set up once and must not allocate per cycle on their normal path (the core's
//! no-allocation test covers Plan B).

use ipc_schema::VehicleState;
use plant::kinematic::{KinematicParams, KinematicState};

use crate::clock::Clock;
use crate::plan_buffer::PlanCommand;
use crate::policy::{Policy, PolicyAnswer, PolicyFault};
use crate::rollout::{Rollout, MAX_HORIZON};
use crate::step_response_qp::{QpError, QpParams, QpPath, QpReport, QpStatus, StepResponseQp};
use crate::watchdog::Fault;

/// Which planner a configuration selects (`plan = "..."`).
pub use crate::core::PlanMode;

/// How a planner uses the (black-box) policy. The core queries it, with the deadlines and the
/// validation of [`crate::rollout`], and hands the planner the answers of the policy in force
/// (primary or backup, as the watchdog decides).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyUse {
    /// No policy: the planner is the controller (Plan A).
    None,
    /// One query on the raw measured state (passthrough).
    OneQueryOnMeasured,
    /// The `N`-step rollout from the shifted state on the ideal model (Plan B).
    Rollout,
}

/// When the plan's first slot starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SlotTiming {
    /// At `t0 + t̂_c`, from the state shifted to `t0 + t̂_d` (the paper's delay-aware buffer
    /// fill; with `delay = "none"` at `t0`, unshifted).
    Shifted,
    /// From the moment the plan is committed, unshifted, the first command repeated for the
    /// horizon (passthrough: the policy's command is forwarded as soon as it exists).
    OnCommit,
}

/// The planner's inputs for one cycle (after the estimate and shift stages).
#[derive(Debug, Clone, Copy)]
pub struct PlanInput<'a> {
    /// The guard's Eq. (1).
    pub model: &'a KinematicParams,
    pub dt_s: f64,
    /// Horizon `N` of the configuration.
    pub horizon: usize,
    /// The measured state of this cycle (checked).
    pub measured: &'a VehicleState,
    /// The start state: `x̃_0 = x_{t̂_d|t}` when the delay is compensated, else the measured
    /// state.
    pub x0: &'a KinematicState,
    /// `t0`: when the cycle took its state (plant timebase, ns).
    pub started_ns: u64,
    /// Plant time of `x0` (`t0 + t̂_d` when shifted, else the state's stamp), ns: the time of
    /// the nominal `x̄_0`.
    pub x0_ns: u64,
    /// Start of the first slot (`t0 + t̂_c`), ns.
    pub first_slot_ns: u64,
    /// `t̂_c` and `t̂_d = t̂_c + t_a` of this cycle (0 without compensation), s.
    pub tc_hat_s: f64,
    pub td_hat_s: f64,
    /// The steering range the envelope allows in the first slot after the commands already in
    /// the buffer (`None`: no history, no bound).
    pub first_steering_range_rad: Option<(f64, f64)>,
    /// The policy's answers (for [`PolicyUse::Rollout`] and [`PolicyUse::OneQueryOnMeasured`]).
    pub rollout: Option<&'a Rollout>,
}

/// The nominal state and feedback gain of one slot (defined with the buffer that stores it).
pub use crate::plan_buffer::SlotFeedback;

/// A plan before the envelope: what a [`Planner`] produces.
#[derive(Debug, Clone)]
pub struct NominalPlan {
    /// `ū_1..ū_n` with the predicted speed of each slot (the envelope's friction limit).
    pub commands: [PlanCommand; MAX_HORIZON],
    /// Optional ancillary feedback per slot (Plan A).
    pub feedback: [Option<SlotFeedback>; MAX_HORIZON],
    pub len: usize,
    /// The predicted states `x̃_0..x̃_n` of the plan (the minimum-risk manoeuvre's path once the
    /// plan is written); `path_len == 0`: none.
    pub path: [KinematicState; MAX_HORIZON + 1],
    pub path_len: usize,
    /// Curvature at the end of the path, 1/m.
    pub end_curvature_per_m: f64,
    /// The step-response QP's report (Plan B).
    pub qp: Option<QpReport>,
}

impl Default for NominalPlan {
    fn default() -> Self {
        Self {
            commands: [PlanCommand::default(); MAX_HORIZON],
            feedback: [None; MAX_HORIZON],
            len: 0,
            path: [KinematicState::default(); MAX_HORIZON + 1],
            path_len: 0,
            end_curvature_per_m: 0.0,
            qp: None,
        }
    }
}

impl NominalPlan {
    /// Empties the plan (the core calls it before every [`Planner::plan`]).
    pub fn clear(&mut self) {
        self.len = 0;
        self.path_len = 0;
        self.end_curvature_per_m = 0.0;
        self.qp = None;
        self.feedback[..].fill(None);
    }

    pub fn commands(&self) -> &[PlanCommand] {
        &self.commands[..self.len]
    }

    pub fn path(&self) -> &[KinematicState] {
        &self.path[..self.path_len]
    }

    /// Sets the path to `states`.
    pub fn set_path(&mut self, states: &[KinematicState], end_curvature_per_m: f64) {
        let n = states.len().min(self.path.len());
        self.path[..n].copy_from_slice(&states[..n]);
        self.path_len = n;
        self.end_curvature_per_m = end_curvature_per_m;
    }
}

/// The plan stage of a guard cycle. See the module docs.
pub trait Planner: Send {
    /// The configuration value that selects this planner.
    fn mode(&self) -> PlanMode;

    /// What the core must ask the policy before [`Planner::plan`].
    fn policy_use(&self) -> PolicyUse;

    fn slot_timing(&self) -> SlotTiming;

    /// Fills `out` (cleared by the caller) from `input`. An error is a fault of this cycle: the
    /// core writes nothing of it and tells the watchdog (the rest of the last plan plays out,
    /// then the minimum-risk manoeuvre). `out.qp` may be set on an error too (telemetry).
    fn plan(&mut self, input: &PlanInput<'_>, out: &mut NominalPlan) -> Result<(), Fault>;

    /// The controlled stop at the end of a live run: brake at `decel_mps2` along the plan's
    /// own path. `true` if the planner does it itself (Plan A); `false`: the caller brakes
    /// through the policies' answers (Plan B, passthrough).
    fn begin_stop(&mut self, _decel_mps2: f64) -> bool {
        false
    }

    /// New Eq. (5) parameters (run-time weight changes); planners without that QP ignore them.
    fn set_qp_params(&mut self, _params: QpParams) -> Result<(), QpError> {
        Ok(())
    }

    /// The step-response QP, if this planner has one (tests, diagnostics).
    fn step_response_qp_mut(&mut self) -> Option<&mut StepResponseQp> {
        None
    }
}

/// Plan B: rollout (by the core) + the step-response QP, Eq. (5), with `u_0` = the predicted
/// actual steering at the shift time and `u_1` inside the range the envelope allows after the
/// commands already in the buffer; the acceleration channel comes from the rollout.
pub struct PlanB {
    qp: StepResponseQp,
    u_ref: [f64; MAX_HORIZON],
    /// `false`: the ablation without the QP (`guard.step_response_qp = false`).
    use_qp: bool,
}

impl PlanB {
    pub fn new(params: QpParams) -> Result<Self, QpError> {
        Ok(Self {
            qp: StepResponseQp::new(params)?,
            u_ref: [0.0; MAX_HORIZON],
            use_qp: true,
        })
    }

    /// The ablation without Eq. (5) (`guard sim` mode `no_qp`): the rollout's own steering,
    /// clipped into the steering and rate bounds slot by slot
    /// ([`StepResponseQp::feasible_fallback`]), is the plan. The shift and the rollout are
    /// unchanged, so what this removes is the steering-lag compensation alone.
    pub fn without_qp(params: QpParams) -> Result<Self, QpError> {
        Ok(Self {
            use_qp: false,
            ..Self::new(params)?
        })
    }

    /// The plan from the QP's commands (or the clipped `û`), the rollout's acceleration, and
    /// the rollout's states as the verified path.
    fn write_commands(&self, input: &PlanInput<'_>, rollout: &Rollout, out: &mut NominalPlan) {
        let n = rollout.len();
        let u = self.qp.solution();
        let states = rollout.states();
        let end_kappa = rollout
            .actions()
            .last()
            .map_or(0.0, |a| input.model.curvature_per_m(a.steering_rad));
        out.set_path(states, end_kappa);
        let measured_speed = input.measured.speed_mps.abs();
        for k in 0..n {
            out.commands[k] = PlanCommand {
                steering_rad: u[k],
                accel_mps2: rollout.actions()[k].accel_mps2,
                speed_mps: states[k].v_mps.max(states[k + 1].v_mps).max(measured_speed),
            };
        }
        out.len = n;
    }
}

/// The previous command the rate bound of `u_1` is centred on: the middle of the first slot's
/// range, or the actual steering when the range is open (start-up).
fn first_range_mid(lo: f64, hi: f64, u_start: f64) -> f64 {
    if lo.is_finite() && hi.is_finite() {
        0.5 * (lo + hi)
    } else {
        u_start
    }
}

impl Planner for PlanB {
    fn mode(&self) -> PlanMode {
        PlanMode::PlanB
    }

    fn policy_use(&self) -> PolicyUse {
        PolicyUse::Rollout
    }

    fn slot_timing(&self) -> SlotTiming {
        SlotTiming::Shifted
    }

    fn plan(&mut self, input: &PlanInput<'_>, out: &mut NominalPlan) -> Result<(), Fault> {
        let Some(rollout) = input.rollout else {
            // The core always passes the rollout for PolicyUse::Rollout.
            return Err(Fault::PlanFailed {
                planner: "b",
                why: "no rollout",
            });
        };
        let n = rollout.len();
        rollout.steering_into(&mut self.u_ref[..n]);
        let u_start = input.x0.delta_a_rad;
        // No history (start-up): no rate bound on the first slot.
        let (lo, hi) = input
            .first_steering_range_rad
            .unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
        if !self.use_qp {
            // The ablation: û clipped into the bounds, no QP run (none is reported).
            self.qp
                .feasible_fallback(&self.u_ref[..n], first_range_mid(lo, hi, u_start));
            out.qp = None;
            self.write_commands(input, rollout, out);
            return Ok(());
        }
        let report = match self
            .qp
            .solve_with_first_range(&self.u_ref[..n], u_start, lo, hi)
        {
            Ok(r) => r,
            Err(e) => {
                // Only a length mismatch can get here (n < N after a fault): keep û.
                tracing::error!(error = %e, "QP not run");
                self.qp
                    .feasible_fallback(&self.u_ref[..n], first_range_mid(lo, hi, u_start));
                QpReport {
                    status: QpStatus::Failed,
                    path: QpPath::Fallback,
                    iterations: 0,
                    active_bounds: 0,
                    solve_time_s: 0.0,
                    cost: f64::NAN,
                }
            }
        };
        out.qp = Some(report);
        if report.status == QpStatus::Failed {
            tracing::warn!(
                iterations = report.iterations,
                "Plan-B QP failed; nothing planned this cycle"
            );
            return Err(Fault::QpFailed {
                status: report.status,
            });
        }
        self.write_commands(input, rollout, out);
        Ok(())
    }

    fn set_qp_params(&mut self, params: QpParams) -> Result<(), QpError> {
        self.qp.set_params(params)
    }

    fn step_response_qp_mut(&mut self) -> Option<&mut StepResponseQp> {
        Some(&mut self.qp)
    }
}

/// The unguarded baseline: the policy's own command on the raw measured state, no shift, no
/// QP, valid from its commit and held for the horizon.
#[derive(Debug, Clone, Copy, Default)]
pub struct Passthrough;

impl Planner for Passthrough {
    fn mode(&self) -> PlanMode {
        PlanMode::Passthrough
    }

    fn policy_use(&self) -> PolicyUse {
        PolicyUse::OneQueryOnMeasured
    }

    fn slot_timing(&self) -> SlotTiming {
        SlotTiming::OnCommit
    }

    fn plan(&mut self, input: &PlanInput<'_>, out: &mut NominalPlan) -> Result<(), Fault> {
        let Some(a) = input.rollout.and_then(|r| r.actions().first()) else {
            return Err(Fault::PlanFailed {
                planner: "passthrough",
                why: "no answer",
            });
        };
        out.commands[0] = PlanCommand {
            steering_rad: a.steering_rad,
            accel_mps2: a.accel_mps2,
            speed_mps: input.measured.speed_mps.abs(),
        };
        out.len = 1;
        Ok(())
    }
}

/// The primary "policy" of a planner that asks none (Plan A): never queried by the core; a
/// query (e.g. a health check) answers [`PolicyFault::Dead`].
#[derive(Debug, Clone, Copy, Default)]
pub struct NoPolicy;

impl Policy for NoPolicy {
    fn name(&self) -> &str {
        "plan_a"
    }

    fn query(
        &mut self,
        _cycle_id: u64,
        _state: &VehicleState,
        _deadline_ns: u64,
        _clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault> {
        Err(PolicyFault::Dead)
    }
}
