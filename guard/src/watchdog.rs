//! The guard's Simplex switch (issue 5, part 3): which controller's plan is executed.
//!
//! - **Primary**: plans from the primary policy (Plan B or passthrough).
//! - **Backup**: the primary failed and a backup policy is configured: plans from the backup.
//! - **MinimumRisk**: no usable policy (or no usable state): the planner writes nothing, so the
//!   pre-compensator plays out the rest of the safe buffer and then brakes to a stop with the
//!   steering held (see `plan_buffer`).
//!
//! A cycle's faults: a query timeout, a dead policy, an invalid answer, the policy refusing to
//! act, the cycle overrunning its deadline (all from the policy being planned with), or a plant
//! state the core refused (stale, non-finite, from another plant epoch, stamped in the future,
//! implausible: [`crate::state_check`]). A refused state sends the guard to `MinimumRisk`
//! directly, backup or not: a backup policy would plan from the same state.
//!
//! While in a fallback the core still probes the primary every cycle (a full rollout on the
//! current state, so "healthy" means the same thing in every mode). The primary is restored only
//! after `healthy_cycles_to_recover` consecutive healthy probes. From `MinimumRisk` a backup
//! that is healthy for as many cycles takes over if the primary has not recovered.
//!
//! The watchdog has no clock of its own: deadlines are checked by the rollout on the clock the
//! core is given, and the state's age is measured against the time the core passes in. Every
//! transition is logged with `tracing` and counted.

use std::fmt;

use ipc_schema::GuardMode;

use crate::policy::PolicyFault;

/// Why a cycle could not use a policy's plan.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Fault {
    #[error(transparent)]
    Policy(#[from] PolicyFault),
    #[error("cycle overran its deadline")]
    CycleOverrun,
    #[error("plant state is stale ({age_s:.4} s old)")]
    StaleState { age_s: f64 },
    #[error("plant state is not finite")]
    InvalidState,
    #[error(
        "plant epoch changed (stamp went back {stamp_back_s:.3} s, seq {seq_from} -> {seq_to}): resynchronised on the new epoch"
    )]
    PlantEpochChange {
        stamp_back_s: f64,
        seq_from: u64,
        seq_to: u64,
    },
    #[error("plant state is stamped {ahead_s:.3} s in the future (beyond the tolerance)")]
    FutureState { ahead_s: f64 },
    #[error("Plan-B QP found no solution (status {status:?}); nothing planned this cycle")]
    QpFailed {
        status: crate::step_response_qp::QpStatus,
    },
    /// A planner other than Plan B found no plan (Plan A: the tube MPC's QP failed or its
    /// inputs were unusable).
    #[error("planner {planner} found no plan ({why}); nothing planned this cycle")]
    PlanFailed {
        planner: &'static str,
        why: &'static str,
    },
    #[error("implausible plant state: {quantity} {value:.4} beyond the bound {bound:.4} over {dt_s:.3} s")]
    ImplausibleState {
        quantity: &'static str,
        value: f64,
        bound: f64,
        dt_s: f64,
    },
}

impl Fault {
    /// The fault's bit in `ipc_schema::GuardTelemetry::faults`.
    pub fn telemetry_flag(&self) -> u32 {
        use ipc_schema::GuardTelemetry as T;
        match self {
            Fault::Policy(_) => T::FAULT_POLICY,
            Fault::CycleOverrun => T::FAULT_CYCLE_OVERRUN,
            Fault::StaleState { .. } => T::FAULT_STALE_STATE,
            Fault::InvalidState => T::FAULT_INVALID_STATE,
            Fault::PlantEpochChange { .. } => T::FAULT_PLANT_EPOCH,
            Fault::FutureState { .. } => T::FAULT_FUTURE_STATE,
            Fault::QpFailed { .. } | Fault::PlanFailed { .. } => T::FAULT_QP_FAILED,
            Fault::ImplausibleState { .. } => T::FAULT_IMPLAUSIBLE_STATE,
        }
    }

    /// A fault of the plant state (the core refused it before querying any policy).
    pub fn is_state_fault(&self) -> bool {
        matches!(
            self,
            Fault::StaleState { .. }
                | Fault::InvalidState
                | Fault::PlantEpochChange { .. }
                | Fault::FutureState { .. }
                | Fault::ImplausibleState { .. }
        )
    }
}

/// Watchdog parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchdogParams {
    /// Consecutive healthy primary cycles needed to switch back (`K` >= 1).
    pub healthy_cycles_to_recover: u32,
}

/// One switch between modes.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub from: GuardMode,
    pub to: GuardMode,
    /// The fault that caused it (`None` for a recovery).
    pub cause: Option<Fault>,
}

impl fmt::Display for Transition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.cause {
            Some(c) => write!(f, "{:?} -> {:?} ({c})", self.from, self.to),
            None => write!(f, "{:?} -> {:?} (recovered)", self.from, self.to),
        }
    }
}

/// Health of the policies this cycle, as the core observed it.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleHealth {
    /// The state's fault, if any (stale, non-finite). When set, no policy was queried.
    pub state: Option<Fault>,
    /// The primary's rollout result (`None` if not run).
    pub primary: Option<Result<(), Fault>>,
    /// The backup's rollout result (`None` if not run or none configured).
    pub backup: Option<Result<(), Fault>>,
}

/// Counters for telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WatchdogCounters {
    /// Transitions into Backup or MinimumRisk.
    pub fallbacks: u32,
    /// Transitions back to Primary.
    pub recoveries: u32,
    /// Cycles with any fault.
    pub faulty_cycles: u64,
    /// All mode switches.
    pub transitions: u64,
}

/// The Simplex switch. See the module docs.
#[derive(Debug, Clone)]
pub struct Watchdog {
    params: WatchdogParams,
    /// `Primary` also stands for passthrough (the plan mode decides what Primary executes).
    mode: GuardMode,
    primary_streak: u32,
    backup_streak: u32,
    counters: WatchdogCounters,
    last_transition: Option<Transition>,
}

impl Watchdog {
    pub fn new(params: WatchdogParams) -> Self {
        Self {
            params: WatchdogParams {
                healthy_cycles_to_recover: params.healthy_cycles_to_recover.max(1),
            },
            mode: GuardMode::Primary,
            primary_streak: 0,
            backup_streak: 0,
            counters: WatchdogCounters::default(),
            last_transition: None,
        }
    }

    pub fn mode(&self) -> GuardMode {
        self.mode
    }

    pub fn counters(&self) -> WatchdogCounters {
        self.counters
    }

    pub fn params(&self) -> &WatchdogParams {
        &self.params
    }

    /// Consecutive healthy primary cycles so far.
    pub fn primary_streak(&self) -> u32 {
        self.primary_streak
    }

    pub fn last_transition(&self) -> Option<&Transition> {
        self.last_transition.as_ref()
    }

    /// Whether the primary must be probed this cycle (always: in Primary mode it is the plan,
    /// in a fallback it is the recovery probe).
    pub fn wants_primary(&self) -> bool {
        true
    }

    /// Whether the backup should be rolled out this cycle, given the primary's result.
    pub fn wants_backup(&self, primary_ok: bool, has_backup: bool) -> bool {
        if !has_backup {
            return false;
        }
        let recovers =
            primary_ok && self.primary_streak + 1 >= self.params.healthy_cycles_to_recover;
        match self.mode {
            GuardMode::Primary | GuardMode::Passthrough => !primary_ok,
            GuardMode::Backup | GuardMode::MinimumRisk => !recovers,
        }
    }

    /// Takes this cycle's health and returns the mode to execute.
    pub fn observe(&mut self, h: &CycleHealth) -> GuardMode {
        let from = self.mode;
        let mut cause = None;

        if let Some(f) = &h.state {
            self.primary_streak = 0;
            self.backup_streak = 0;
            self.counters.faulty_cycles += 1;
            return self.switch(from, GuardMode::MinimumRisk, Some(f.clone()));
        }
        match &h.primary {
            Some(Ok(())) => self.primary_streak = self.primary_streak.saturating_add(1),
            Some(Err(f)) => {
                self.primary_streak = 0;
                cause = Some(f.clone());
            }
            None => self.primary_streak = 0,
        }
        match &h.backup {
            Some(Ok(())) => self.backup_streak = self.backup_streak.saturating_add(1),
            Some(Err(f)) => {
                self.backup_streak = 0;
                if cause.is_none() {
                    cause = Some(f.clone());
                }
            }
            None => {}
        }
        if cause.is_some() {
            self.counters.faulty_cycles += 1;
        }
        let primary_ok = matches!(h.primary, Some(Ok(())));
        let backup_ok = matches!(h.backup, Some(Ok(())));
        let k = self.params.healthy_cycles_to_recover;

        let to = match from {
            GuardMode::Primary | GuardMode::Passthrough => {
                if primary_ok {
                    from
                } else if backup_ok {
                    GuardMode::Backup
                } else {
                    GuardMode::MinimumRisk
                }
            }
            GuardMode::Backup => {
                if primary_ok && self.primary_streak >= k {
                    GuardMode::Primary
                } else if backup_ok {
                    GuardMode::Backup
                } else {
                    GuardMode::MinimumRisk
                }
            }
            GuardMode::MinimumRisk => {
                if primary_ok && self.primary_streak >= k {
                    GuardMode::Primary
                } else if backup_ok && self.backup_streak >= k {
                    GuardMode::Backup
                } else {
                    GuardMode::MinimumRisk
                }
            }
        };
        // A recovery carries no cause; a degradation carries the first fault seen.
        let cause = if rank(to) > rank(from) { cause } else { None };
        self.switch(from, to, cause)
    }

    /// The plan of the mode in force could not be made (the QP failed): this cycle is faulty
    /// after all. Goes to `MinimumRisk` (nothing is planned; the rest of the safe buffer plays
    /// out, then the minimum-risk manoeuvre) and restarts the recovery count, so the primary
    /// comes back only after `K` cycles whose plans can be made again.
    pub fn plan_failed(&mut self, fault: Fault) -> GuardMode {
        self.primary_streak = 0;
        self.backup_streak = 0;
        self.counters.faulty_cycles += 1;
        let from = self.mode;
        self.switch(from, GuardMode::MinimumRisk, Some(fault))
    }

    fn switch(&mut self, from: GuardMode, to: GuardMode, cause: Option<Fault>) -> GuardMode {
        let from_n = normal(from);
        let to_n = normal(to);
        if from_n == to_n {
            return from;
        }
        if rank(to_n) > rank(from_n) {
            self.counters.fallbacks += 1;
            let cause = cause.as_ref().map_or_else(String::new, ToString::to_string);
            tracing::warn!(from = ?from, to = ?to, %cause, "guard falls back");
        } else {
            tracing::info!(from = ?from, to = ?to, "guard recovers");
            if to_n == GuardMode::Primary {
                self.counters.recoveries += 1;
            }
        }
        self.counters.transitions += 1;
        self.last_transition = Some(Transition { from, to, cause });
        self.mode = to;
        to
    }
}

/// Passthrough is the primary's mode of execution, not a separate Simplex state.
fn normal(m: GuardMode) -> GuardMode {
    match m {
        GuardMode::Passthrough => GuardMode::Primary,
        other => other,
    }
}

/// Degradation order.
fn rank(m: GuardMode) -> u8 {
    match normal(m) {
        GuardMode::Primary | GuardMode::Passthrough => 0,
        GuardMode::Backup => 1,
        GuardMode::MinimumRisk => 2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wd(k: u32) -> Watchdog {
        Watchdog::new(WatchdogParams {
            healthy_cycles_to_recover: k,
        })
    }

    fn health(p: Option<Result<(), Fault>>, b: Option<Result<(), Fault>>) -> CycleHealth {
        CycleHealth {
            state: None,
            primary: p,
            backup: b,
        }
    }

    const OK: Option<Result<(), Fault>> = Some(Ok(()));

    fn timeout() -> Option<Result<(), Fault>> {
        Some(Err(Fault::Policy(PolicyFault::Timeout)))
    }

    #[test]
    fn primary_fault_without_backup_is_minimum_risk_and_recovery_needs_k_cycles() {
        let mut w = wd(3);
        assert_eq!(w.observe(&health(OK, None)), GuardMode::Primary);
        assert_eq!(w.observe(&health(timeout(), None)), GuardMode::MinimumRisk);
        assert_eq!(w.counters().fallbacks, 1);
        let t = w.last_transition().unwrap();
        assert_eq!(t.cause, Some(Fault::Policy(PolicyFault::Timeout)));
        assert_eq!(w.observe(&health(OK, None)), GuardMode::MinimumRisk);
        assert_eq!(w.observe(&health(OK, None)), GuardMode::MinimumRisk);
        // A fault resets the streak.
        assert_eq!(w.observe(&health(timeout(), None)), GuardMode::MinimumRisk);
        assert_eq!(w.observe(&health(OK, None)), GuardMode::MinimumRisk);
        assert_eq!(w.observe(&health(OK, None)), GuardMode::MinimumRisk);
        assert_eq!(w.observe(&health(OK, None)), GuardMode::Primary);
        assert_eq!(w.counters().recoveries, 1);
        assert_eq!(w.counters().fallbacks, 1);
        assert_eq!(w.counters().faulty_cycles, 2);
        assert_eq!(w.last_transition().unwrap().cause, None);
    }

    #[test]
    fn backup_takes_over_then_hands_back() {
        let mut w = wd(2);
        assert!(!w.wants_backup(true, true));
        assert!(w.wants_backup(false, true));
        assert!(!w.wants_backup(false, false));
        assert_eq!(
            w.observe(&health(Some(Err(Fault::Policy(PolicyFault::Dead))), OK)),
            GuardMode::Backup
        );
        // In backup, the backup is still needed while the primary has not recovered.
        assert!(w.wants_backup(true, true));
        assert_eq!(w.observe(&health(OK, OK)), GuardMode::Backup);
        // The next healthy probe completes the streak: no backup rollout needed.
        assert!(!w.wants_backup(true, true));
        assert_eq!(w.observe(&health(OK, None)), GuardMode::Primary);
    }

    #[test]
    fn backup_failing_too_goes_to_minimum_risk_then_backup_can_recover_first() {
        let mut w = wd(2);
        w.observe(&health(timeout(), OK));
        assert_eq!(w.mode(), GuardMode::Backup);
        assert_eq!(
            w.observe(&health(timeout(), Some(Err(Fault::CycleOverrun)))),
            GuardMode::MinimumRisk
        );
        assert_eq!(w.counters().fallbacks, 2);
        assert_eq!(w.observe(&health(timeout(), OK)), GuardMode::MinimumRisk);
        assert_eq!(w.observe(&health(timeout(), OK)), GuardMode::Backup);
        assert_eq!(w.observe(&health(OK, OK)), GuardMode::Backup);
        assert_eq!(w.observe(&health(OK, None)), GuardMode::Primary);
    }

    #[test]
    fn a_refused_state_is_minimum_risk_even_with_a_backup() {
        let mut w = wd(1);
        let h = CycleHealth {
            state: Some(Fault::StaleState { age_s: 0.2 }),
            primary: None,
            backup: None,
        };
        assert_eq!(w.observe(&h), GuardMode::MinimumRisk);
        // K = 1: one healthy cycle restores the primary.
        assert_eq!(w.observe(&health(OK, None)), GuardMode::Primary);
    }

    #[test]
    fn passthrough_counts_as_primary() {
        let mut w = wd(1);
        w.mode = GuardMode::Passthrough;
        assert_eq!(w.observe(&health(OK, None)), GuardMode::Passthrough);
        assert_eq!(w.observe(&health(timeout(), None)), GuardMode::MinimumRisk);
        assert_eq!(w.observe(&health(OK, None)), GuardMode::Primary);
    }
}
