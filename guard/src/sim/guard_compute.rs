//! The guard's own computation in the simulated computation time (issue 13, item 9).
//!
//! A scenario's `compute_delay` draws the time the *policy's* computation takes per cycle. A
//! guarded cycle does more: the state check, the INFLUENCE bound, the shift, the N-step rollout
//! (the policy's queries are in the draw, the model steps between them are not), the Plan-B QP,
//! the envelope and the buffer write. The live guard measures all of it in its `t_c`; the
//! simulated `t_c` of a guarded cycle is the draw plus this cost
//! (`[guard.sim] guard_compute`):
//!
//! - `"model"` (default): a deterministic per-stage cost, so closed-loop runs stay a pure
//!   function of the scenario and the CI assertions reproducible:
//!   `fixed_s + per_rollout_step_s * N + per_active_set_step_s * (QP active-set steps)
//!   + clarabel_s` (the last only when the QP fell back to clarabel);
//! - `"measured"`: the wall-clock time of `GuardCore::plan` on this machine (not reproducible:
//!   it depends on the build, the machine and its load; for checking the model);
//! - `"none"`: the draw alone (the harness before issue 13).
//!
//! The model's default coefficients come from the guard-core benchmark
//! (`cargo bench -p guard --bench core`, BENCHMARKS.md, "The Plan-B QP's fast path", one run at
//! load average about 11 on the 2-core machine): a full cycle with the in-process MLP took
//! 31.1 us median at N = 8 and 36.0 us at N = 20, hence 0.41 us per rollout step and 27.8 us for
//! the rest (state check, estimator, the shift at that benchmark's `t̂_d`, an unconstrained QP
//! solve, envelope, buffer write); an active-set QP with 4 steps took 12.4 us against 2.8 us
//! unconstrained at N = 20, hence 2.4 us per active-set step; clarabel 95 us at N = 20. The
//! shift's cost is not separated from the fixed part (the benchmark has no case that varies
//! `t̂_d` alone). At the headline's 20-40 ms the whole model adds about 0.1 % to `t_c`.

use serde::{Deserialize, Serialize};

use crate::core::PendingPlan;
use crate::step_response_qp::QpPath;

/// How the guard's own computation enters the simulated `t_c` (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GuardCompute {
    /// The deterministic per-stage model ([`GuardComputeModel`]).
    #[default]
    Model,
    /// The wall-clock time of `GuardCore::plan` (not reproducible).
    Measured,
    /// Nothing: the scenario's draw alone.
    None,
}

/// Per-stage cost of a guarded cycle, seconds (module docs for where the defaults come from).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardComputeModel {
    /// Everything but the rollout's model steps and the QP's active-set work, s.
    pub fixed_s: f64,
    /// Per slot of the rollout, s.
    pub per_rollout_step_s: f64,
    /// Per step of the dual active-set method, s.
    pub per_active_set_step_s: f64,
    /// A solve that fell back to clarabel, s.
    pub clarabel_s: f64,
}

impl Default for GuardComputeModel {
    fn default() -> Self {
        Self {
            fixed_s: 27.8e-6,
            per_rollout_step_s: 0.41e-6,
            per_active_set_step_s: 2.4e-6,
            clarabel_s: 95.0e-6,
        }
    }
}

impl GuardComputeModel {
    /// The modelled cost of the cycle that produced `plan`, s.
    pub fn cost_s(&self, plan: &PendingPlan) -> f64 {
        let mut s = self.fixed_s + self.per_rollout_step_s * plan.commands().len() as f64;
        if let Some(qp) = plan.qp_report() {
            match qp.path {
                QpPath::ActiveSet => s += self.per_active_set_step_s * f64::from(qp.iterations),
                QpPath::Clarabel => s += self.clarabel_s,
                QpPath::Unconstrained | QpPath::Fallback => {}
            }
        }
        s
    }

    /// The coefficients with their `[guard.sim] guard_compute_model` keys (for range checks).
    pub fn fields(&self) -> [(&'static str, f64); 4] {
        [
            ("guard.sim.guard_compute_model.fixed_s", self.fixed_s),
            (
                "guard.sim.guard_compute_model.per_rollout_step_s",
                self.per_rollout_step_s,
            ),
            (
                "guard.sim.guard_compute_model.per_active_set_step_s",
                self.per_active_set_step_s,
            ),
            ("guard.sim.guard_compute_model.clarabel_s", self.clarabel_s),
        ]
    }
}
