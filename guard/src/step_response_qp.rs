//! The Plan-B actuator-dynamics compensator (paper, "Controller Plan B", Eq. 5): a QP that picks
//! steering commands `U = {u_1..u_N}` whose lagged response tracks the policy's rollout `Û`.
//!
//! Eq. (5):
//!
//! ```text
//! min_U  Σ_{k=1..N}  Q_ac (û_k - (u_0 + Σ_{i=1..k} (u_i - u_{i-1}) r_{k-i+1}))^2  +  R_ac u_k^2
//! s.t.   u_0 = u_start,
//! ```
//!
//! with the unit step response `r_i = 1 - e^{-K i dt}` of the steering actuator. Added here
//! (beyond the paper's Eq. 5): `|u_i| <= δ_max` and `|u_i - u_{i-1}| <= rate_max dt` for
//! `i = 2..N`, and for the first slot a range `lo <= u_1 <= hi` from the commands already
//! forwarded: the steering-rate bound is a bound on the forwarded command sequence, which the
//! safety envelope enforces too, so `u_1` must be within `rate_max dt` of every command in force
//! during the slot before it ([`crate::envelope::Envelope::steering_range_rad`];
//! [`StepResponseQp::solve`] takes a single previous command `u_prev` instead:
//! `|u_1 - u_prev| <= rate_max dt`). `u_start` is the *actual* steering, so it stays the
//! objective's `u_0` as in the paper.
//!
//! # As a QP
//!
//! Collecting terms, the predicted actual steering is `y = G u + g u_0` with
//! `G[k][j] = r_{k-j+1} - r_{k-j} = a^{k-j} (1 - a)` (`j <= k`, `r_0 = 0`, `a = e^{-K dt}`) and
//! `g_k = 1 - r_k = a^k`: the exact discrete first-order lag
//! `y_k = a y_{k-1} + (1 - a) u_k`, `y_0 = u_0`. The cost is
//! `Q_ac |y - û|^2 + R_ac |u|^2`.
//!
//! Clarabel gets it in lifted form, with `y` as variables and the lag recursion as `N` equality
//! rows: `x = [u_1..u_N, y_1..y_N]`, `½ xᵀ P x + qᵀ x` with `P = diag(R_ac I, Q_ac I)` and
//! `q = [0, -Q_ac û]`; equalities `y_k - a y_{k-1} - (1 - a) u_k = 0` (`= a u_0` for `k = 1`;
//! for the slot average below, the same rows for `ȳ`);
//! the bounds are `4N` rows of a nonnegative cone. This is the same problem as the dense
//! `min_u Q_ac |G u + g u_0 - û|^2 + R_ac |u|^2` (the tests check the solution against that
//! closed form), but its KKT system is banded instead of having a dense `N x N` block, which
//! makes each interior-point iteration cheaper (76 against 90 us median at `N = 20` in one
//! side-by-side comparison, see BENCHMARKS.md).
//!
//! # Alignment: the end of the slot, or the slot average (issue 13, item 2)
//!
//! Eq. (5) as printed compares `û_k` with the lagged steering at the *end* of slot `k`,
//! `y_k`. The steering acts on the car during the whole slot, and the rollout's `û_k` is the
//! policy's command for that slot, so matching the steering's slot *average* is the other
//! natural reading. For a first-order lag from `y_{k-1}` under a constant `u_k`,
//! `y(t) = u_k + (y_{k-1} - u_k) e^{-K t}`, so over the slot
//!
//! ```text
//! ȳ_k = (1/dt) ∫_0^dt y(t) dt = (1 - b) u_k + b y_{k-1},   b = (1 - a) / (K dt),
//! y_k =                         (1 - a) u_k + a y_{k-1},   a = e^{-K dt}.
//! ```
//!
//! Both are `o_k = (1 - c) u_k + c y_{k-1}` (`c = a` or `c = b`, `0 < a < b < 1`), so the
//! problem keeps its form: `G` stays lower triangular with diagonal `1 - c > 0` (so `H` stays
//! positive definite), and in the lifted form the compared steering obeys
//! `o_k - a o_{k-1} - (1 - c) u_k - (c - a) u_{k-1} = 0` (`o_1 - (1 - c) u_1 = c u_0`). The
//! option is `QpParams::alignment` (`guard.qp_alignment`); which tracks better in closed loop is
//! measured in docs/experiment.md.
//!
//! # Solving it: an exact fast path, clarabel as the reference and last resort
//!
//! The Hessian of the dense form, `H = Q_ac GᵀG + R_ac I`, depends only on the parameters
//! (`Q_ac`, `R_ac`, `K_δ`, `dt`), so it is Cholesky-factored once and re-factored only when one
//! of them changes. Each solve forms the linear term `c = Q_ac Gᵀ (g u_0 - û)` (`½ uᵀHu + cᵀu`
//! is half the Eq. 5 cost plus a constant) and hands it to [`crate::dual_active_set`]:
//!
//! 1. the unconstrained minimiser `-H⁻¹ c` (two triangular solves); if it satisfies every bound
//!    it is the optimum: the QP is strictly convex (`H` is positive definite, see below), so a
//!    point that is stationary with all multipliers zero and primal feasible satisfies the KKT
//!    conditions, which are sufficient (path [`QpPath::Unconstrained`]);
//! 2. otherwise a dense dual active-set method (Goldfarb-Idnani), warm started from the
//!    previous solve's active set, which ends at the exact KKT point (path
//!    [`QpPath::ActiveSet`]);
//! 3. if that gives up (inconsistent bounds, iteration limit, an ill-conditioned `H` at a
//!    corner of the parameter ranges), clarabel solves the lifted form below (path
//!    [`QpPath::Clarabel`]); if clarabel fails too the caller gets the feasible fallback and
//!    [`QpStatus::Failed`], which the guard core reports as `Fault::QpFailed`.
//!
//! `H` is positive definite even with `R_ac = 0`: `G` is lower triangular with diagonal
//! `1 - a > 0`, hence invertible, so `uᵀ GᵀG u = |G u|² > 0` for `u ≠ 0`.
//!
//! Neither path 1 nor path 2 allocates on the heap (all storage is sized for the horizon when the
//! QP is built). `guard/tests/qp_equivalence.rs` checks both against clarabel with tight
//! tolerances ([`StepResponseQp::reference`]) on 10,000 seeded random problems.
//!
//! # Clarabel, set up once
//!
//! The clarabel solver is set up once (presolve and zero-dropping off, so clarabel accepts data
//! updates; iterative refinement off, which halves the solve time at this size; tolerances 1e-6,
//! i.e. micro-radians). Per solve only `q` (from `û`) and `b` (from `u_start` and the first
//! range) change, written with clarabel's `update_q` / `update_b`. `P` and `A` are rewritten in
//! place (`update_P`, `update_A`, same sparsity) only when `Q_ac`, `R_ac`, `K` or `dt` change.
//! If the solver does not reach a solution the caller gets [`StepResponseQp::feasible_fallback`]:
//! `û` clipped into the bounds step by step.

// Matrix code: index loops mirror the sums of Eq. (5).
#![allow(clippy::needless_range_loop)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};

use crate::dual_active_set::{Bounds, DualActiveSet};
use crate::rollout::MAX_HORIZON;

/// Parameters of the Plan-B QP.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpParams {
    /// Horizon `N` (1..=[`MAX_HORIZON`]).
    pub horizon: usize,
    /// Slot length `dt`, seconds.
    pub dt_s: f64,
    /// Steering actuator `K_δ` of the guard's model, 1/s.
    pub k_delta_per_s: f64,
    /// Tracking weight `Q_ac` (> 0).
    pub q_ac: f64,
    /// Effort weight `R_ac` (>= 0).
    pub r_ac: f64,
    /// `δ_max`, radians (> 0).
    pub steering_max_rad: f64,
    /// Steering-rate bound, rad/s (> 0).
    pub rate_max_radps: f64,
    /// Which lagged steering the cost compares with `û_k` (module docs, "Alignment").
    pub alignment: Alignment,
}

/// Which value of the lagged steering in slot `k` Eq. (5)'s cost compares with the rollout's
/// `û_k` (module docs, "Alignment").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Alignment {
    /// The paper's Eq. (5): the steering at the end of the slot, `y_k`.
    #[default]
    EndOfSlot,
    /// The steering averaged over the slot, `ȳ_k` (issue 13, item 2).
    SlotAverage,
}

/// An invalid QP parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    #[error("QP parameter {field} = {value} is out of range: {why}")]
    Param {
        field: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error("clarabel refused the problem: {0}")]
    Setup(String),
    #[error("reference has {got} values, the horizon is {want}")]
    ReferenceLength { got: usize, want: usize },
}

/// Outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    Solved,
    /// Reduced accuracy, still used.
    AlmostSolved,
    /// No usable solution; the fallback was returned.
    Failed,
}

/// Which solver produced the answer (module docs, "Solving it").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpPath {
    /// The unconstrained minimiser satisfied every bound.
    Unconstrained,
    /// The dual active-set method.
    ActiveSet,
    /// Clarabel (the fast path gave up, or a reference solver).
    Clarabel,
    /// No solver ran or none succeeded: the feasible fallback.
    Fallback,
}

/// What a solve did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpReport {
    pub status: QpStatus,
    pub path: QpPath,
    /// Active-set steps ([`QpPath::ActiveSet`]), interior-point iterations
    /// ([`QpPath::Clarabel`]), else 0.
    pub iterations: u32,
    /// Bounds active at the answer (fast path only; 0 for clarabel and the fallback).
    pub active_bounds: u32,
    /// Wall time of the solve (the fast path's, measured around it; clarabel's, as clarabel
    /// measures it), seconds.
    pub solve_time_s: f64,
    /// The Eq. (5) cost of the returned `u`.
    pub cost: f64,
}

/// The Plan-B QP of one solve in the fast path's dense form ([`StepResponseQp::dense_problem`]):
/// `min_u ½ uᵀ H u + cᵀ u` subject to `lower <= A u <= upper`, with `H = Q_ac GᵀG + R_ac I` and
/// `c = Q_ac Gᵀ (g u_0 - û)` (module docs, "Solving it": half the Eq. 5 cost up to a constant, so
/// the same minimiser). The rows of `A` are `u_1..u_N` (`u_1` in the first slot's range, the
/// others in `±δ_max`), then `u_{i+1} - u_i` for `i = 1..N-1` in `±rate_max dt`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DenseQp {
    /// `N`.
    pub horizon: usize,
    /// `H`, row-major `N x N`.
    pub hessian: Vec<f64>,
    /// `c`, length `N`.
    pub linear: Vec<f64>,
    /// `A`, row-major `(2N - 1) x N`.
    pub constraints: Vec<f64>,
    /// Lower bounds of the rows of `A`, radians.
    pub lower: Vec<f64>,
    /// Upper bounds of the rows of `A`, radians.
    pub upper: Vec<f64>,
}

impl QpParams {
    pub fn validate(&self) -> Result<(), QpError> {
        let bad = |field, value: f64, why| Err(QpError::Param { field, value, why });
        if self.horizon == 0 || self.horizon > MAX_HORIZON {
            return bad("horizon", self.horizon as f64, "must be 1..=64");
        }
        let positive = [
            ("dt_s", self.dt_s),
            ("k_delta_per_s", self.k_delta_per_s),
            ("q_ac", self.q_ac),
            ("steering_max_rad", self.steering_max_rad),
            ("rate_max_radps", self.rate_max_radps),
        ];
        for (f, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, v, "must be finite and positive");
            }
        }
        if !(self.r_ac.is_finite() && self.r_ac >= 0.0) {
            return bad("r_ac", self.r_ac, "must be finite and non-negative");
        }
        Ok(())
    }

    /// `r_i = 1 - e^{-K i dt}`, `i = 0..=N` (Eq. 5).
    pub fn step_response(&self, i: usize) -> f64 {
        1.0 - (-self.k_delta_per_s * i as f64 * self.dt_s).exp()
    }

    /// Largest command change per slot, `rate_max dt`.
    pub fn max_step_rad(&self) -> f64 {
        self.rate_max_radps * self.dt_s
    }
}

/// The Plan-B QP with its solver set up once. See the module docs.
pub struct StepResponseQp {
    params: QpParams,
    /// `G` row-major, `N x N`, lower triangular.
    g_mat: Vec<f64>,
    /// `g_k = 1 - r_k`, `k = 1..N`.
    g_free: Vec<f64>,
    solver: DefaultSolver<f64>,
    /// The fast path; `None` when `H` could not be factored (clarabel solves everything).
    dual: Option<DualActiveSet>,
    /// Only clarabel (a reference solver, [`StepResponseQp::reference`]).
    clarabel_only: bool,
    /// Linear term `c` of the dense form, and `g u_0 - û`.
    c: Vec<f64>,
    resid: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    p_nz: Vec<f64>,
    a_nz: Vec<f64>,
    u: Vec<f64>,
    /// The solver's answer before [`StepResponseQp::project`] (for the tests of what the
    /// solvers themselves return).
    u_raw: Vec<f64>,
}

impl std::fmt::Debug for StepResponseQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StepResponseQp")
            .field("params", &self.params)
            .finish_non_exhaustive()
    }
}

impl StepResponseQp {
    /// The Plan-B QP: fast path first, clarabel (tolerance 1e-6) as the last resort.
    pub fn new(params: QpParams) -> Result<Self, QpError> {
        Self::build(params, 1e-6, false)
    }

    /// A clarabel-only solver with tolerance `tolerance` (gap and feasibility) and iterative
    /// refinement on: the reference the fast path is tested against.
    pub fn reference(params: QpParams, tolerance: f64) -> Result<Self, QpError> {
        Self::clarabel(params, tolerance, true)
    }

    /// A clarabel-only solver; `new`'s last resort is `clarabel(params, 1e-6, false)` (the
    /// configuration every solve used before the fast path; benchmarked side by side).
    pub fn clarabel(
        params: QpParams,
        tolerance: f64,
        iterative_refinement: bool,
    ) -> Result<Self, QpError> {
        if !(tolerance.is_finite() && tolerance > 0.0) {
            return Err(QpError::Param {
                field: "tolerance",
                value: tolerance,
                why: "must be finite and positive",
            });
        }
        let mut qp = Self::build(params, tolerance, iterative_refinement)?;
        qp.clarabel_only = true;
        qp.dual = None;
        Ok(qp)
    }

    fn build(params: QpParams, tolerance: f64, refinement: bool) -> Result<Self, QpError> {
        params.validate()?;
        let n = params.horizon;
        let mut g_mat = vec![0.0; n * n];
        let mut g_free = vec![0.0; n];
        fill_g(&params, &mut g_mat, &mut g_free);
        let mut p_nz = vec![0.0; 2 * n];
        fill_p(&params, &mut p_nz);
        let p = diagonal_csc(p_nz.clone());
        let a = constraint_matrix(n, lag_factor(&params), output_weight(&params));
        let q = vec![0.0; 2 * n];
        let mut b = vec![0.0; 5 * n];
        fill_b(
            &params,
            0.0,
            -params.max_step_rad(),
            params.max_step_rad(),
            &mut b,
        );

        let settings = DefaultSettings::<f64> {
            verbose: false,
            max_iter: if refinement { 200 } else { 50 },
            presolve_enable: false,
            input_sparse_dropzeros: false,
            tol_gap_abs: tolerance,
            tol_gap_rel: tolerance,
            tol_feas: tolerance,
            // Refinement re-solves the KKT system up to 10 times per step; at this size it
            // halves the speed without changing the answer (the termination test is on the
            // true residuals, so the returned accuracy is the same). A reference wants its
            // tight tolerance reached, so it keeps it.
            iterative_refinement_enable: refinement,
            ..DefaultSettings::default()
        };
        let cones = [ZeroConeT(n), NonnegativeConeT(4 * n)];
        let solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| QpError::Setup(format!("{e:?}")))?;
        let mut qp = Self {
            params,
            g_mat,
            g_free,
            solver,
            dual: None,
            clarabel_only: false,
            c: vec![0.0; n],
            resid: vec![0.0; n],
            q,
            b,
            p_nz,
            a_nz: a.nzval,
            u: vec![0.0; n],
            u_raw: vec![0.0; n],
        };
        qp.factor_hessian();
        Ok(qp)
    }

    /// Factors `H = Q_ac GᵀG + R_ac I` for the fast path (module docs); without a factor every
    /// solve goes to clarabel.
    fn factor_hessian(&mut self) {
        let n = self.params.horizon;
        let mut h = vec![0.0; n * n];
        fill_hessian(&self.params, &self.g_mat, &mut h);
        let mut dual = self.dual.take().unwrap_or_else(|| DualActiveSet::new(n));
        match dual.factor(&h) {
            Ok(()) => self.dual = Some(dual),
            Err(e) => {
                tracing::info!(error = %e, params = ?self.params, "Plan-B QP: clarabel only");
                self.dual = None;
            }
        }
    }

    /// Turns the fast path off (`false`: every solve goes to clarabel) or back on; for tests of
    /// what happens when the fast path gives up.
    #[cfg(test)]
    pub(crate) fn set_fast_path(&mut self, on: bool) {
        self.clarabel_only = !on;
    }

    pub fn params(&self) -> &QpParams {
        &self.params
    }

    /// Changes `Q_ac`, `R_ac`, `K_δ`, the bounds or `dt` (not the horizon: that needs a new
    /// solver). Rewrites `P` in place with `update_P`.
    pub fn set_params(&mut self, params: QpParams) -> Result<(), QpError> {
        params.validate()?;
        if params.horizon != self.params.horizon {
            return Err(QpError::Param {
                field: "horizon",
                value: params.horizon as f64,
                why: "cannot change on a set-up solver",
            });
        }
        let old = self.params;
        self.params = params;
        let hessian_changed = (
            old.q_ac,
            old.r_ac,
            old.k_delta_per_s,
            old.dt_s,
            old.alignment,
        ) != (
            params.q_ac,
            params.r_ac,
            params.k_delta_per_s,
            params.dt_s,
            params.alignment,
        );
        if !hessian_changed {
            // Only bounds changed: they enter through b on every solve.
            return Ok(());
        }
        fill_g(&self.params, &mut self.g_mat, &mut self.g_free);
        fill_p(&self.params, &mut self.p_nz);
        self.a_nz = constraint_matrix(
            params.horizon,
            lag_factor(&self.params),
            output_weight(&self.params),
        )
        .nzval;
        self.factor_hessian();
        self.solver
            .update_P(&self.p_nz)
            .and_then(|()| self.solver.update_A(&self.a_nz))
            .map_err(|e| QpError::Setup(e.to_string()))?;
        Ok(())
    }

    /// Solves Eq. (5) for the steering reference `u_ref = û_1..û_N`, the predicted actual
    /// steering `u_start` (= `u_0`) and the previous forwarded command `u_prev`
    /// (the rate bound's reference for `u_1`). The commands are in [`StepResponseQp::solution`].
    pub fn solve(
        &mut self,
        u_ref: &[f64],
        u_start_rad: f64,
        u_prev_rad: f64,
    ) -> Result<QpReport, QpError> {
        let step = self.params.max_step_rad();
        let u_prev = self.clamp_prev(u_prev_rad);
        self.solve_with_first_range(u_ref, u_start_rad, u_prev - step, u_prev + step)
    }

    /// [`StepResponseQp::solve`] with the rate bound of `u_1` given as a range
    /// `first_lo <= u_1 <= first_hi` (the safety envelope's range for the first slot, which
    /// accounts for every command in force during the slot before it). The range is
    /// intersected with the steering bounds; an empty or non-finite range becomes a feasible
    /// one (its clipped midpoint, or the whole steering range).
    pub fn solve_with_first_range(
        &mut self,
        u_ref: &[f64],
        u_start_rad: f64,
        first_lo_rad: f64,
        first_hi_rad: f64,
    ) -> Result<QpReport, QpError> {
        let n = self.params.horizon;
        let (lo, hi) = self.checked_first_range(u_ref, first_lo_rad, first_hi_rad)?;
        if !(u_start_rad.is_finite() && u_ref.iter().all(|v| v.is_finite())) {
            self.fallback_in_range(u_ref, lo, hi);
            return Ok(self.report(
                QpStatus::Failed,
                QpPath::Fallback,
                0,
                0.0,
                u_ref,
                u_start_rad,
            ));
        }
        if let Some(report) = self.solve_fast(u_ref, u_start_rad, lo, hi) {
            return Ok(report);
        }
        // q = [0, -Q û]; b carries u_0 (first lag row) and the first slot's range.
        for k in 0..n {
            self.q[n + k] = -self.params.q_ac * u_ref[k];
        }
        fill_b(&self.params, u_start_rad, lo, hi, &mut self.b);
        let updated = self
            .solver
            .update_q(&self.q)
            .and_then(|()| self.solver.update_b(&self.b));
        if let Err(e) = updated {
            return Err(QpError::Setup(e.to_string()));
        }
        self.solver.solve();
        let sol = &self.solver.solution;
        let status = match sol.status {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            _ => QpStatus::Failed,
        };
        let (iters, time) = (sol.iterations, sol.solve_time);
        if status == QpStatus::Failed || sol.x.iter().any(|v| !v.is_finite()) {
            self.fallback_in_range(u_ref, lo, hi);
            return Ok(self.report(
                QpStatus::Failed,
                QpPath::Fallback,
                iters,
                time,
                u_ref,
                u_start_rad,
            ));
        }
        // Interior-point iterates sit a tolerance inside or outside the bounds: project so the
        // returned commands satisfy them exactly.
        self.u.copy_from_slice(&sol.x[..n]);
        self.u_raw.copy_from_slice(&self.u);
        self.project(lo, hi);
        Ok(self.report(status, QpPath::Clarabel, iters, time, u_ref, u_start_rad))
    }

    /// Paths 1 and 2 of the module docs; `None` when the fast path is off or gave up.
    fn solve_fast(
        &mut self,
        u_ref: &[f64],
        u_start_rad: f64,
        lo: f64,
        hi: f64,
    ) -> Option<QpReport> {
        if self.clarabel_only {
            return None;
        }
        let started = std::time::Instant::now();
        fill_linear_term(
            &self.params,
            &self.g_mat,
            &self.g_free,
            u_ref,
            u_start_rad,
            &mut self.resid,
            &mut self.c,
        );
        let bounds = Bounds {
            first_lo: lo,
            first_hi: hi,
            max: self.params.steering_max_rad,
            step: self.params.max_step_rad(),
        };
        let dual = self.dual.as_mut()?;
        if let Err(e) = dual.solve(&self.c, bounds) {
            tracing::debug!(error = %e, "Plan-B QP fast path gave up; solving with clarabel");
            return None;
        }
        let (iterations, active) = (dual.iterations(), dual.active().len() as u32);
        self.u.copy_from_slice(dual.solution());
        self.u_raw.copy_from_slice(&self.u);
        // The answer meets every bound to 1e-11; make it exact.
        self.project(lo, hi);
        let path = if iterations == 0 {
            QpPath::Unconstrained
        } else {
            QpPath::ActiveSet
        };
        let time = started.elapsed().as_secs_f64();
        let mut report = self.report(QpStatus::Solved, path, iterations, time, u_ref, u_start_rad);
        report.active_bounds = active;
        Some(report)
    }

    /// Clips `u` into the bounds slot by slot, `u_1` into `[lo, hi]`.
    fn project(&mut self, lo: f64, hi: f64) {
        let max = self.params.steering_max_rad;
        let step = self.params.max_step_rad();
        let mut prev = 0.0;
        for k in 0..self.params.horizon {
            let v = if k == 0 {
                self.u[0].clamp(lo, hi)
            } else {
                self.u[k].clamp(prev - step, prev + step).clamp(-max, max)
            };
            self.u[k] = v;
            prev = v;
        }
    }

    /// The bounds active at the last fast-path answer with their Eq. (5) multipliers `μ >= 0`
    /// (`∇J(u) + Σ μ n = 0` for the Eq. 5 cost `J`): `(id, μ)` with `id = 4 i + kind` for slot
    /// `i` (0-based), kind 0: `u_i <= hi_i`, 1: `-u_i <= -lo_i`, 2: `u_i - u_{i-1} <= ρ`,
    /// 3: `u_{i-1} - u_i <= ρ` (`hi_0`, `lo_0` the first slot's range, else `±δ_max`). Empty after
    /// a clarabel or fallback answer.
    pub fn active_bounds(&self, report: &QpReport) -> impl Iterator<Item = (usize, f64)> + '_ {
        let fast = matches!(report.path, QpPath::Unconstrained | QpPath::ActiveSet);
        let (ids, lambdas): (&[usize], &[f64]) = match (&self.dual, fast) {
            (Some(d), true) => (d.active(), d.multipliers()),
            _ => (&[], &[]),
        };
        // ½uᵀHu + cᵀu is half of J.
        ids.iter().copied().zip(lambdas.iter().map(|l| 2.0 * l))
    }

    /// The commands `u_1..u_N` of the last solve.
    pub fn solution(&self) -> &[f64] {
        &self.u
    }

    /// The last solve's answer as the solver returned it, before the final projection onto
    /// the bounds (the fallback's own commands after a [`QpPath::Fallback`]).
    pub fn unprojected_solution(&self) -> &[f64] {
        &self.u_raw
    }

    /// The lagged response `y_k = u_0 + Σ_{i<=k} (u_i - u_{i-1}) r_{k-i+1}` of `u` (Eq. 5's inner
    /// term), written into `out`.
    pub fn predicted_response(&self, u_start_rad: f64, u: &[f64], out: &mut [f64]) {
        let n = self.params.horizon.min(u.len()).min(out.len());
        for k in 0..n {
            let mut y = self.g_free[k] * u_start_rad;
            for j in 0..=k {
                y += self.g_mat[k * self.params.horizon + j] * u[j];
            }
            out[k] = y;
        }
    }

    /// Eq. (5)'s cost of `u`.
    pub fn cost(&self, u_ref: &[f64], u_start_rad: f64, u: &[f64]) -> f64 {
        let n = self.params.horizon;
        let mut c = 0.0;
        for k in 0..n {
            let mut y = self.g_free[k] * u_start_rad;
            for j in 0..=k {
                y += self.g_mat[k * n + j] * u[j];
            }
            c += self.params.q_ac * (u_ref[k] - y).powi(2) + self.params.r_ac * u[k] * u[k];
        }
        c
    }

    /// The problem [`StepResponseQp::solve_with_first_range`] solves for these arguments, in the
    /// dense form of the fast path, for other solvers to solve the same problem
    /// (`cargo bench -p guard --bench core -- --export-qp FILE`, `bench/osqp_compare.py`).
    /// Same validation and first-range handling as the solve.
    pub fn dense_problem(
        &self,
        u_ref: &[f64],
        u_start_rad: f64,
        first_lo_rad: f64,
        first_hi_rad: f64,
    ) -> Result<DenseQp, QpError> {
        let n = self.params.horizon;
        let (lo, hi) = self.checked_first_range(u_ref, first_lo_rad, first_hi_rad)?;
        let mut hessian = vec![0.0; n * n];
        fill_hessian(&self.params, &self.g_mat, &mut hessian);
        let (mut resid, mut linear) = (vec![0.0; n], vec![0.0; n]);
        fill_linear_term(
            &self.params,
            &self.g_mat,
            &self.g_free,
            u_ref,
            u_start_rad,
            &mut resid,
            &mut linear,
        );
        let rows = 2 * n - 1;
        let (max, step) = (self.params.steering_max_rad, self.params.max_step_rad());
        let mut constraints = vec![0.0; rows * n];
        let (mut lower, mut upper) = (vec![0.0; rows], vec![0.0; rows]);
        for i in 0..n {
            constraints[i * n + i] = 1.0;
            (lower[i], upper[i]) = if i == 0 { (lo, hi) } else { (-max, max) };
        }
        for i in 1..n {
            let row = n + i - 1;
            constraints[row * n + i] = 1.0;
            constraints[row * n + i - 1] = -1.0;
            (lower[row], upper[row]) = (-step, step);
        }
        Ok(DenseQp {
            horizon: n,
            hessian,
            linear,
            constraints,
            lower,
            upper,
        })
    }

    /// `û` clipped into the steering and rate bounds slot by slot (a feasible point of the QP;
    /// used when the solver fails).
    pub fn feasible_fallback(&mut self, u_ref: &[f64], u_prev_rad: f64) {
        let step = self.params.max_step_rad();
        let u_prev = self.clamp_prev(u_prev_rad);
        let (lo, hi) = self.first_range(u_prev - step, u_prev + step);
        self.fallback_in_range(u_ref, lo, hi);
    }

    /// The fallback with `u_1` in `[lo, hi]` (already made feasible by `first_range`).
    fn fallback_in_range(&mut self, u_ref: &[f64], lo: f64, hi: f64) {
        let max = self.params.steering_max_rad;
        let step = self.params.max_step_rad();
        let mut prev = 0.5 * (lo + hi);
        for (k, &r) in u_ref.iter().enumerate().take(self.params.horizon) {
            let target = if r.is_finite() { r } else { prev };
            let v = if k == 0 {
                target.clamp(lo, hi)
            } else {
                target.clamp(prev - step, prev + step).clamp(-max, max)
            };
            self.u[k] = v;
            prev = v;
        }
        self.u_raw.copy_from_slice(&self.u);
    }

    /// The argument checks shared by the solve and [`StepResponseQp::dense_problem`]: the
    /// reference covers the horizon, and the first slot's range is made feasible.
    fn checked_first_range(
        &self,
        u_ref: &[f64],
        first_lo_rad: f64,
        first_hi_rad: f64,
    ) -> Result<(f64, f64), QpError> {
        let want = self.params.horizon;
        if u_ref.len() != want {
            return Err(QpError::ReferenceLength {
                got: u_ref.len(),
                want,
            });
        }
        Ok(self.first_range(first_lo_rad, first_hi_rad))
    }

    /// `[lo, hi]` intersected with the steering bounds; never empty, always finite.
    fn first_range(&self, lo: f64, hi: f64) -> (f64, f64) {
        let max = self.params.steering_max_rad;
        let lo = if lo.is_nan() { -max } else { lo.max(-max) };
        let hi = if hi.is_nan() { max } else { hi.min(max) };
        if lo <= hi {
            (lo, hi)
        } else {
            let mid = (0.5 * (lo + hi)).clamp(-max, max);
            (mid, mid)
        }
    }

    fn clamp_prev(&self, u_prev_rad: f64) -> f64 {
        // A previous command outside the bounds (or non-finite) would make the QP infeasible.
        let max = self.params.steering_max_rad;
        if u_prev_rad.is_finite() {
            u_prev_rad.clamp(-max, max)
        } else {
            0.0
        }
    }

    fn report(
        &self,
        status: QpStatus,
        path: QpPath,
        iterations: u32,
        solve_time_s: f64,
        u_ref: &[f64],
        u_start_rad: f64,
    ) -> QpReport {
        QpReport {
            status,
            path,
            iterations,
            active_bounds: 0,
            solve_time_s,
            cost: self.cost(u_ref, u_start_rad, &self.u),
        }
    }
}

/// `G` and `g` of the compared steering `o = G u + g u_0` (module docs, "Alignment"): with
/// `c` = [`output_weight`], `o_k = (1 - c) u_k + c y_{k-1}` and `y_{k-1}` the end-of-slot
/// steering (Eq. 5's step-response sum, `y_0 = u_0`), so `G[k][k] = 1 - c`,
/// `G[k][j] = c (r_{k-j} - r_{k-j-1})` for `j < k` and `g_k = c (1 - r_{k-1})` (0-based `k`,
/// `r_0 = 0`). For the end of the slot, `c = a` gives Eq. 5's
/// `G[k][j] = r_{k-j+1} - r_{k-j}`, `g_k = 1 - r_{k+1}`.
fn fill_g(p: &QpParams, g: &mut [f64], g_free: &mut [f64]) {
    let n = p.horizon;
    // End-of-slot response: y_i = Σ_{j<=i} (r_{i-j+1} - r_{i-j}) u_j + (1 - r_{i+1}) u_0 (Eq. 5).
    let end = |i: usize, j: usize| p.step_response(i - j + 1) - p.step_response(i - j);
    match p.alignment {
        Alignment::EndOfSlot => {
            for k in 0..n {
                g_free[k] = 1.0 - p.step_response(k + 1);
                for j in 0..n {
                    g[k * n + j] = if j <= k { end(k, j) } else { 0.0 };
                }
            }
        }
        Alignment::SlotAverage => {
            // ȳ_k = (1 - b) u_k + b y_{k-1}, y_{-1} = u_0.
            let c = output_weight(p);
            for k in 0..n {
                g_free[k] = c * (1.0 - p.step_response(k));
                for j in 0..n {
                    g[k * n + j] = match j.cmp(&k) {
                        std::cmp::Ordering::Equal => 1.0 - c,
                        std::cmp::Ordering::Less => c * end(k - 1, j),
                        std::cmp::Ordering::Greater => 0.0,
                    };
                }
            }
        }
    }
}

/// `c` of `o_k = (1 - c) u_k + c y_{k-1}`: `a = e^{-K dt}` for the end of the slot (the exact
/// lag step), `b = (1 - a) / (K dt)` for the slot average (module docs, "Alignment").
fn output_weight(p: &QpParams) -> f64 {
    let a = lag_factor(p);
    match p.alignment {
        Alignment::EndOfSlot => a,
        Alignment::SlotAverage => (1.0 - a) / (p.k_delta_per_s * p.dt_s),
    }
}

/// `H = Q_ac GᵀG + R_ac I` (row-major `N x N`) of the dense form.
fn fill_hessian(p: &QpParams, g_mat: &[f64], h: &mut [f64]) {
    let n = p.horizon;
    for i in 0..n {
        for j in 0..=i {
            // (GᵀG)_ij = Σ_k G_ki G_kj, G lower triangular: k >= max(i, j) = i.
            let mut s = 0.0;
            for k in i..n {
                s += g_mat[k * n + i] * g_mat[k * n + j];
            }
            let v = p.q_ac * s + if i == j { p.r_ac } else { 0.0 };
            h[i * n + j] = v;
            h[j * n + i] = v;
        }
    }
}

/// `c = Q_ac Gᵀ (g u_0 - û)` of the dense form; `resid` receives `g u_0 - û`.
fn fill_linear_term(
    p: &QpParams,
    g_mat: &[f64],
    g_free: &[f64],
    u_ref: &[f64],
    u_start_rad: f64,
    resid: &mut [f64],
    c: &mut [f64],
) {
    let n = p.horizon;
    for k in 0..n {
        resid[k] = g_free[k] * u_start_rad - u_ref[k];
    }
    for j in 0..n {
        let mut s = 0.0;
        for k in j..n {
            s += g_mat[k * n + j] * resid[k];
        }
        c[j] = p.q_ac * s;
    }
}

/// `a = e^{-K dt}`, the lag's decay per slot.
fn lag_factor(p: &QpParams) -> f64 {
    (-p.k_delta_per_s * p.dt_s).exp()
}

/// Diagonal of `P = diag(R_ac I, Q_ac I)` (structural zeros kept when `R_ac = 0`).
fn fill_p(p: &QpParams, p_nz: &mut [f64]) {
    let n = p.horizon;
    p_nz[..n].fill(p.r_ac);
    p_nz[n..].fill(p.q_ac);
}

fn diagonal_csc(nz: Vec<f64>) -> CscMatrix<f64> {
    let n = nz.len();
    CscMatrix::new(n, n, (0..=n).collect(), (0..n).collect(), nz)
}

/// Rows `[0,N)`: the lag of the compared steering, `o_k - a o_{k-1} - (1-c) u_k - (c-a) u_{k-1}
/// = b_k` (module docs, "Alignment"; for the end of the slot `c = a`: `y_k - a y_{k-1} -
/// (1-a) u_k`, and the `u_{k-1}` entry is a structural zero, so both alignments share one
/// sparsity pattern). Then, on the `u` columns:
/// `[N,2N)`: `u_i <= δ_max`; `[2N,3N)`: `-u_i <= δ_max`; `[3N,4N)`: `u_i - u_{i-1} <= ρ`;
/// `[4N,5N)`: `u_{i-1} - u_i <= ρ` (for `i = 1` the rows are `u_1 <= hi`, `-u_1 <= -lo`).
fn constraint_matrix(n: usize, a: f64, c_out: f64) -> CscMatrix<f64> {
    let mut cols: Vec<Vec<(usize, f64)>> = Vec::with_capacity(2 * n);
    for j in 0..n {
        let mut c = vec![(j, -(1.0 - c_out))];
        if j + 1 < n {
            c.push((j + 1, -(c_out - a)));
        }
        c.extend([(n + j, 1.0), (2 * n + j, -1.0), (3 * n + j, 1.0)]);
        if j + 1 < n {
            c.push((3 * n + j + 1, -1.0));
        }
        c.push((4 * n + j, -1.0));
        if j + 1 < n {
            c.push((4 * n + j + 1, 1.0));
        }
        cols.push(c);
    }
    for k in 0..n {
        let mut c = vec![(k, 1.0)];
        if k + 1 < n {
            c.push((k + 1, -a));
        }
        cols.push(c);
    }
    let mut colptr = vec![0];
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    for c in cols {
        for (r, v) in c {
            rowval.push(r);
            nzval.push(v);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(5 * n, 2 * n, colptr, rowval, nzval)
}

/// `b` with `u_1` in `[first_lo, first_hi]` (rows `3N` and `4N`).
fn fill_b(p: &QpParams, u_start: f64, first_lo: f64, first_hi: f64, b: &mut [f64]) {
    let n = p.horizon;
    let rho = p.max_step_rad();
    b[..n].fill(0.0);
    b[0] = output_weight(p) * u_start;
    for i in 0..n {
        b[n + i] = p.steering_max_rad;
        b[2 * n + i] = p.steering_max_rad;
        b[3 * n + i] = rho;
        b[4 * n + i] = rho;
    }
    b[3 * n] = first_hi;
    b[4 * n] = -first_lo;
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use plant::kinematic::lag_response;
    use proptest::prelude::*;

    fn params(n: usize) -> QpParams {
        QpParams {
            horizon: n,
            dt_s: 0.04,
            k_delta_per_s: 30.0,
            q_ac: 5.0,
            r_ac: 0.01,
            steering_max_rad: 40f64.to_radians(),
            rate_max_radps: 20.0,
            alignment: Alignment::EndOfSlot,
        }
    }

    /// Eq. (5)'s inner term written literally: `u_0 + Σ_{i=1..k} (u_i - u_{i-1}) r_{k-i+1}`.
    fn literal_response(p: &QpParams, u0: f64, u: &[f64], k: usize) -> f64 {
        let r = |i: usize| 1.0 - (-p.k_delta_per_s * i as f64 * p.dt_s).exp();
        let mut y = u0;
        for i in 1..=k {
            let prev = if i == 1 { u0 } else { u[i - 2] };
            y += (u[i - 1] - prev) * r(k - i + 1);
        }
        y
    }

    fn literal_cost(p: &QpParams, u_ref: &[f64], u0: f64, u: &[f64]) -> f64 {
        (1..=p.horizon)
            .map(|k| {
                p.q_ac * (u_ref[k - 1] - literal_response(p, u0, u, k)).powi(2)
                    + p.r_ac * u[k - 1].powi(2)
            })
            .sum()
    }

    /// Gradient of the literal Eq. (5) cost by central differences.
    fn literal_gradient(p: &QpParams, u_ref: &[f64], u0: f64, u: &[f64]) -> DVector<f64> {
        let h = 1e-6;
        DVector::from_fn(u.len(), |j, _| {
            let mut a = u.to_vec();
            let mut b = u.to_vec();
            a[j] += h;
            b[j] -= h;
            (literal_cost(p, u_ref, u0, &a) - literal_cost(p, u_ref, u0, &b)) / (2.0 * h)
        })
    }

    /// Closed-form unconstrained minimiser built from the r_i directly (not from the module's G).
    fn closed_form(p: &QpParams, u_ref: &[f64], u0: f64) -> DVector<f64> {
        let n = p.horizon;
        // y = M u + m u0, with M, m read off the literal response by unit inputs.
        let zeros = vec![0.0; n];
        let m = DVector::from_fn(n, |k, _| literal_response(p, 1.0, &zeros, k + 1));
        let mm = DMatrix::from_fn(n, n, |k, j| {
            let mut e = vec![0.0; n];
            e[j] = 1.0;
            literal_response(p, 0.0, &e, k + 1)
        });
        let h = mm.transpose() * &mm * p.q_ac + DMatrix::identity(n, n) * p.r_ac;
        let rhs = mm.transpose() * (DVector::from_column_slice(u_ref) - m * u0) * p.q_ac;
        h.lu().solve(&rhs).unwrap()
    }

    #[test]
    fn bad_parameters_are_named() {
        let mut p = params(8);
        p.q_ac = 0.0;
        assert!(matches!(
            StepResponseQp::new(p),
            Err(QpError::Param { field: "q_ac", .. })
        ));
        let mut p = params(8);
        p.horizon = 0;
        assert!(matches!(
            StepResponseQp::new(p),
            Err(QpError::Param {
                field: "horizon",
                ..
            })
        ));
        let mut p = params(8);
        p.r_ac = f64::NAN;
        assert!(StepResponseQp::new(p).is_err());
        let mut qp = StepResponseQp::new(params(8)).unwrap();
        assert!(matches!(
            qp.solve(&[0.0; 3], 0.0, 0.0),
            Err(QpError::ReferenceLength { got: 3, want: 8 })
        ));
    }

    #[test]
    fn the_dense_problem_is_eq5_up_to_half_and_a_constant_and_holds_the_solution() {
        let mut p = params(10);
        p.rate_max_radps = 1.0; // 0.04 rad per slot: the rate bound binds below
        let mut qp = StepResponseQp::new(p).unwrap();
        let u_ref: Vec<f64> = (0..10)
            .map(|k| 0.3 * (0.7 * k as f64).sin() + 0.1)
            .collect();
        let (u0, lo, hi) = (0.02, 0.0, 0.05);
        let d = qp.dense_problem(&u_ref, u0, lo, hi).unwrap();
        let n = d.horizon;
        assert_eq!((n, d.constraints.len(), d.lower.len()), (10, 19 * 10, 19));
        let dense = |u: &[f64]| {
            let mut j = 0.0;
            for i in 0..n {
                j += d.linear[i] * u[i];
                for k in 0..n {
                    j += 0.5 * u[i] * d.hessian[i * n + k] * u[k];
                }
            }
            j
        };
        // 2 J_dense(u) - J_eq5(u) is the same constant for any u.
        let zero = vec![0.0; n];
        let offset = 2.0 * dense(&zero) - literal_cost(&p, &u_ref, u0, &zero);
        for s in 0..5 {
            let u: Vec<f64> = (0..n).map(|k| 0.2 * ((s * 7 + k) as f64).cos()).collect();
            let diff = 2.0 * dense(&u) - literal_cost(&p, &u_ref, u0, &u);
            assert!((diff - offset).abs() < 1e-9, "{diff} vs {offset}");
        }
        // The solve's answer is feasible for the dense rows, with the rate rows active.
        let r = qp.solve_with_first_range(&u_ref, u0, lo, hi).unwrap();
        assert!(r.active_bounds > 0);
        let u = qp.solution();
        let mut tight = 0;
        for row in 0..2 * n - 1 {
            let au: f64 = (0..n).map(|k| d.constraints[row * n + k] * u[k]).sum();
            assert!(
                au >= d.lower[row] - 1e-12 && au <= d.upper[row] + 1e-12,
                "row {row}: {au}"
            );
            tight +=
                usize::from((au - d.upper[row]).abs() < 1e-9 || (au - d.lower[row]).abs() < 1e-9);
        }
        assert!(tight >= r.active_bounds as usize);
        // An empty first range is made feasible as in the solve.
        let e = qp.dense_problem(&u_ref, u0, 0.3, 0.1).unwrap();
        assert_eq!((e.lower[0], e.upper[0]), (0.2, 0.2));
        assert!(qp.dense_problem(&u_ref[..3], u0, lo, hi).is_err());
    }

    #[test]
    fn matrix_form_equals_the_literal_double_sum() {
        let p = params(12);
        let qp = StepResponseQp::new(p).unwrap();
        let u: Vec<f64> = (0..12).map(|k| (k as f64 * 0.7).sin() * 0.2).collect();
        let mut y = vec![0.0; 12];
        qp.predicted_response(0.05, &u, &mut y);
        for k in 1..=12 {
            assert!((y[k - 1] - literal_response(&p, 0.05, &u, k)).abs() < 1e-14);
        }
        // And it is the exact first-order lag of the held commands.
        let mut d = 0.05;
        for k in 0..12 {
            d = lag_response(u[k], d, p.k_delta_per_s, p.dt_s);
            assert!((y[k] - d).abs() < 1e-14);
        }
    }

    /// The slot average of the lagged steering under held commands, by integrating the exact
    /// lag (`plant::kinematic::lag_response`) over `m` sub-steps per slot (midpoint rule):
    /// independent of the module's closed form `ȳ_k = (1 - b) u_k + b y_{k-1}`.
    fn integrated_slot_average(p: &QpParams, u0: f64, u: &[f64], m: usize) -> Vec<f64> {
        let h = p.dt_s / m as f64;
        let mut y = u0;
        u.iter()
            .map(|&uk| {
                let mut sum = 0.0;
                for _ in 0..m {
                    sum += lag_response(uk, y, p.k_delta_per_s, 0.5 * h);
                    y = lag_response(uk, y, p.k_delta_per_s, h);
                }
                sum / m as f64
            })
            .collect()
    }

    #[test]
    fn the_slot_average_is_the_integral_of_the_lag_over_each_slot() {
        for k_delta in [5.0, 30.0, 200.0] {
            let p = QpParams {
                alignment: Alignment::SlotAverage,
                k_delta_per_s: k_delta,
                ..params(12)
            };
            let qp = StepResponseQp::new(p).unwrap();
            let u: Vec<f64> = (0..12).map(|k| (k as f64 * 0.7).sin() * 0.2).collect();
            let mut got = vec![0.0; 12];
            qp.predicted_response(0.05, &u, &mut got);
            let want = integrated_slot_average(&p, 0.05, &u, 20_000);
            for k in 0..12 {
                // Midpoint rule: error O(h^2 K^2), below 1e-9 here.
                assert!(
                    (got[k] - want[k]).abs() < 1e-9,
                    "K {k_delta} slot {k}: {} vs {}",
                    got[k],
                    want[k]
                );
            }
        }
    }

    #[test]
    fn the_slot_average_optimum_is_the_closed_form_of_its_cost() {
        // The unconstrained minimiser of Q |M u + m u0 - û|^2 + R |u|^2, with M, m read off
        // the integrated slot average by unit inputs (not from the module's G).
        for n in [4, 8, 20] {
            let p = QpParams {
                alignment: Alignment::SlotAverage,
                ..params(n)
            };
            let mut qp = StepResponseQp::new(p).unwrap();
            let u_ref: Vec<f64> = (0..n).map(|k| 0.05 * (k as f64 * 0.3).cos()).collect();
            let rep = qp.solve(&u_ref, 0.02, 0.03).unwrap();
            assert_eq!(rep.status, QpStatus::Solved);
            let zeros = vec![0.0; n];
            let m = DVector::from_column_slice(&integrated_slot_average(&p, 1.0, &zeros, 4000));
            let mut mm = DMatrix::zeros(n, n);
            for j in 0..n {
                let mut e = vec![0.0; n];
                e[j] = 1.0;
                let col = integrated_slot_average(&p, 0.0, &e, 4000);
                for k in 0..n {
                    mm[(k, j)] = col[k];
                }
            }
            let h = mm.transpose() * &mm * p.q_ac + DMatrix::identity(n, n) * p.r_ac;
            let rhs = mm.transpose() * (DVector::from_column_slice(&u_ref) - m * 0.02) * p.q_ac;
            let want = h.lu().solve(&rhs).unwrap();
            assert!(want.iter().all(|v| v.abs() < p.steering_max_rad));
            for k in 0..n {
                assert!(
                    (qp.solution()[k] - want[k]).abs() < 1e-5,
                    "n={n} k={k}: {} vs {}",
                    qp.solution()[k],
                    want[k]
                );
            }
        }
    }

    #[test]
    fn clarabel_solves_the_slot_average_like_the_fast_path() {
        // The lifted rows o_k - a o_{k-1} - (1-c) u_k - (c-a) u_{k-1} = 0 against the dense G,
        // with bounds active (a reference past the steering bound), and after switching the
        // alignment of a set-up solver with set_params.
        let p = QpParams {
            alignment: Alignment::SlotAverage,
            rate_max_radps: 1.0,
            ..params(10)
        };
        let u_ref: Vec<f64> = (0..10).map(|k| if k < 3 { 0.0 } else { 0.9 }).collect();
        let mut fast = StepResponseQp::new(p).unwrap();
        let mut reference = StepResponseQp::reference(p, 1e-10).unwrap();
        let mut switched = StepResponseQp::reference(params(10), 1e-10).unwrap();
        switched.set_params(p).unwrap();
        let rf = fast.solve(&u_ref, 0.1, 0.1).unwrap();
        assert!(rf.active_bounds > 0, "{rf:?}");
        for qp in [&mut reference, &mut switched] {
            let rc = qp.solve(&u_ref, 0.1, 0.1).unwrap();
            assert_eq!(rc.path, QpPath::Clarabel);
            for k in 0..10 {
                assert!(
                    (qp.solution()[k] - fast.solution()[k]).abs() < 1e-6,
                    "slot {k}: {} vs {}",
                    qp.solution()[k],
                    fast.solution()[k]
                );
            }
        }
    }

    #[test]
    fn equals_the_closed_form_when_no_bound_is_active() {
        for n in [4, 8, 20] {
            let p = params(n);
            let mut qp = StepResponseQp::new(p).unwrap();
            let u_ref: Vec<f64> = (0..n).map(|k| 0.05 * (k as f64 * 0.3).cos()).collect();
            let rep = qp.solve(&u_ref, 0.02, 0.03).unwrap();
            assert_eq!(rep.status, QpStatus::Solved);
            let want = closed_form(&p, &u_ref, 0.02);
            let got = qp.solution();
            // The closed form is well inside the bounds (checked), so it is the QP optimum.
            assert!(want.iter().all(|v| v.abs() < p.steering_max_rad));
            for k in 0..n {
                assert!(
                    (got[k] - want[k]).abs() < 1e-5,
                    "n={n} k={k}: {} vs {}",
                    got[k],
                    want[k]
                );
            }
            assert!((rep.cost - literal_cost(&p, &u_ref, 0.02, got)).abs() < 1e-12);
        }
    }

    #[test]
    fn satisfies_kkt_when_bounds_are_active() {
        // A big step with a tight rate bound and a reference past the steering bound.
        let mut p = params(10);
        p.rate_max_radps = 1.5; // 0.06 rad per slot
        let max = p.steering_max_rad;
        let mut qp = StepResponseQp::new(p).unwrap();
        let u_ref: Vec<f64> = (0..10).map(|k| if k < 6 { 0.3 } else { 0.9 }).collect();
        let (u0, u_prev) = (0.0, 0.02);
        let rep = qp.solve(&u_ref, u0, u_prev).unwrap();
        assert_eq!(rep.status, QpStatus::Solved);
        let u = qp.solution().to_vec();
        let step = p.max_step_rad();

        // Constraint rows a_i u <= b_i built here from the definitions.
        let mut rows: Vec<(DVector<f64>, f64)> = Vec::new();
        for i in 0..10 {
            let mut a = DVector::zeros(10);
            a[i] = 1.0;
            rows.push((a.clone(), max));
            rows.push((-a, max));
            let mut d = DVector::zeros(10);
            d[i] = 1.0;
            let b = if i == 0 {
                step + u_prev
            } else {
                d[i - 1] = -1.0;
                step
            };
            let b_neg = if i == 0 { step - u_prev } else { step };
            rows.push((d.clone(), b));
            rows.push((-d, b_neg));
        }
        let uv = DVector::from_column_slice(&u);
        // Primal feasibility.
        for (a, b) in &rows {
            assert!(a.dot(&uv) <= b + 1e-9);
        }
        let active: Vec<&(DVector<f64>, f64)> = rows
            .iter()
            .filter(|(a, b)| (a.dot(&uv) - b).abs() < 1e-6)
            .collect();
        assert!(!active.is_empty(), "the test must have active bounds");
        // Stationarity: -∇J = Σ λ_i a_i over the active set with λ >= 0 (complementary
        // slackness holds by construction: inactive rows get no multiplier).
        let grad = literal_gradient(&p, &u_ref, u0, &u);
        let a_act = DMatrix::from_fn(10, active.len(), |r, c| active[c].0[r]);
        let lambda = a_act
            .clone()
            .svd(true, true)
            .solve(&(-&grad), 1e-12)
            .unwrap();
        let resid = &a_act * &lambda + &grad;
        let scale = grad.norm().max(1.0);
        assert!(
            resid.norm() < 1e-4 * scale,
            "stationarity residual {}",
            resid.norm()
        );
        assert!(
            lambda.iter().all(|&l| l > -1e-4 * scale),
            "multipliers {lambda}"
        );
    }

    #[test]
    fn a_step_is_reached_sooner_than_by_the_raw_command() {
        let mut p = params(8);
        p.rate_max_radps = 3.0;
        let mut qp = StepResponseQp::new(p).unwrap();
        let target = 0.1;
        let u_ref = vec![target; 8];
        qp.solve(&u_ref, 0.0, 0.0).unwrap();
        let first_within = |cmds: &[f64]| {
            let mut d = 0.0;
            cmds.iter()
                .position(|&u| {
                    d = lag_response(u, d, p.k_delta_per_s, p.dt_s);
                    (d - target).abs() <= 0.05 * target
                })
                .unwrap_or(usize::MAX)
        };
        let planned = first_within(qp.solution());
        let raw = first_within(&u_ref);
        assert!(
            planned < raw,
            "plan reaches 95% at slot {planned}, raw at {raw}"
        );
        // It does so by leading: the first command overshoots the step.
        assert!(qp.solution()[0] > target);
    }

    #[test]
    fn data_updates_change_the_answer_like_a_fresh_solver() {
        let p = params(8);
        let mut reused = StepResponseQp::new(p).unwrap();
        let a: Vec<f64> = (0..8).map(|k| 0.02 * k as f64).collect();
        let b: Vec<f64> = (0..8).map(|k| -0.03 * k as f64).collect();
        reused.solve(&a, 0.0, 0.0).unwrap();
        reused.solve(&b, 0.01, -0.01).unwrap();
        let mut fresh = StepResponseQp::new(p).unwrap();
        fresh.solve(&b, 0.01, -0.01).unwrap();
        for k in 0..8 {
            assert!((reused.solution()[k] - fresh.solution()[k]).abs() < 1e-6);
        }
        // Changing weights through update_P matches a fresh solver with those weights.
        let mut p2 = p;
        p2.r_ac = 2.0;
        p2.k_delta_per_s = 12.0;
        reused.set_params(p2).unwrap();
        reused.solve(&b, 0.01, -0.01).unwrap();
        let mut fresh2 = StepResponseQp::new(p2).unwrap();
        fresh2.solve(&b, 0.01, -0.01).unwrap();
        for k in 0..8 {
            assert!((reused.solution()[k] - fresh2.solution()[k]).abs() < 1e-6);
        }
        let mut p3 = p2;
        p3.horizon = 9;
        assert!(reused.set_params(p3).is_err());
    }

    #[test]
    fn the_first_slot_range_is_honoured_and_made_feasible() {
        let p = params(6);
        let mut qp = StepResponseQp::new(p).unwrap();
        let u_ref = [0.3; 6];
        qp.solve_with_first_range(&u_ref, 0.0, -0.01, 0.05).unwrap();
        // Interior-point answers sit within the solver tolerance (1e-6) of an active bound.
        assert!(
            (qp.solution()[0] - 0.05).abs() < 1e-6,
            "{}",
            qp.solution()[0]
        );
        // An empty range becomes its midpoint; one outside the steering bound is clipped.
        qp.solve_with_first_range(&u_ref, 0.0, 0.2, 0.1).unwrap();
        assert!(
            (qp.solution()[0] - 0.15).abs() < 1e-9,
            "a one-point range is exact"
        );
        qp.solve_with_first_range(&u_ref, 0.0, 2.0, 3.0).unwrap();
        assert!(
            (qp.solution()[0] - p.steering_max_rad).abs() < 1e-9,
            "clipped to the bound"
        );
        let r = qp
            .solve_with_first_range(&u_ref, 0.0, f64::NEG_INFINITY, f64::INFINITY)
            .unwrap();
        assert_eq!(r.status, QpStatus::Solved);
        assert!(
            qp.solution()[0] > 0.3,
            "unbounded first slot leads the step"
        );
    }

    #[test]
    fn non_finite_input_gives_the_feasible_fallback() {
        let p = params(4);
        let mut qp = StepResponseQp::new(p).unwrap();
        let rep = qp.solve(&[0.1, f64::NAN, 0.1, 0.1], 0.0, 0.0).unwrap();
        assert_eq!(rep.status, QpStatus::Failed);
        assert!(qp.solution().iter().all(|v| v.is_finite()));
        let rep = qp.solve(&[0.1; 4], f64::INFINITY, 0.0).unwrap();
        assert_eq!(rep.status, QpStatus::Failed);
        assert!(qp.solution().iter().all(|v| v.is_finite()));
    }

    proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(ProptestConfig {
            cases: 96,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x0e95),
            ..ProptestConfig::default()
        })]
        #[test]
        fn bounds_always_hold(
            n in 1usize..24,
            u_ref in proptest::collection::vec(-2.0f64..2.0, 24),
            u_start in -1.0f64..1.0,
            u_prev in -1.5f64..1.5,
            rate in 0.1f64..30.0,
            max_deg in 5.0f64..60.0,
            r_ac in 0.0f64..1.0,
            k in 2.0f64..60.0,
            slot_average in any::<bool>(),
        ) {
            let alignment = if slot_average { Alignment::SlotAverage } else { Alignment::EndOfSlot };
            let p = QpParams {
                horizon: n, dt_s: 0.04, k_delta_per_s: k, q_ac: 5.0, r_ac,
                steering_max_rad: max_deg.to_radians(), rate_max_radps: rate, alignment,
            };
            let mut qp = StepResponseQp::new(p).unwrap();
            let rep = qp.solve(&u_ref[..n], u_start, u_prev).unwrap();
            prop_assert!(rep.status != QpStatus::Failed, "{:?}", rep);
            let step = p.max_step_rad();
            let start = u_prev.clamp(-p.steering_max_rad, p.steering_max_rad);
            // The solver's own answer, before the projection that makes the bounds exact: the
            // fast path meets them to 1e-11 (module docs), clarabel to its 1e-6 tolerance. A
            // solver that ignored a bound would be caught here, not hidden by the clipping.
            let tol = match rep.path {
                QpPath::Unconstrained | QpPath::ActiveSet => 1e-9,
                _ => 1e-5,
            };
            let raw = qp.unprojected_solution().to_vec();
            let mut prev = start;
            for &v in &raw {
                prop_assert!(v.is_finite());
                prop_assert!(v.abs() <= p.steering_max_rad + tol, "{:?} {:?}", rep.path, raw);
                prop_assert!((v - prev).abs() <= step + tol, "{:?} {:?}", rep.path, raw);
                prev = v;
            }
            // The projection only removes that residue.
            let u = qp.solution();
            for (&v, &w) in u.iter().zip(&raw) {
                prop_assert!((v - w).abs() <= 2.0 * tol * n as f64, "projection moved {} to {}", w, v);
            }
            let mut prev = start;
            for &v in u {
                prop_assert!(v.is_finite());
                prop_assert!(v.abs() <= p.steering_max_rad + 1e-12);
                prop_assert!((v - prev).abs() <= step + 1e-12);
                prev = v;
            }
            // Never worse than the feasible fallback, up to the solver's tolerance (gap 1e-6,
            // absolute plus relative, on ½xᵀPx + qᵀx, i.e. half the Eq. 5 cost plus a
            // constant; the final projection onto the bounds adds at most as much again).
            let c = rep.cost;
            let c_raw = qp.cost(&u_ref[..n], u_start, &raw);
            prop_assert!((c - c_raw).abs() <= 1e-6 * (1.0 + c_raw), "projection cost {} vs {}", c, c_raw);
            qp.feasible_fallback(&u_ref[..n], u_prev);
            let fb = qp.solution().to_vec();
            let c_fb = qp.cost(&u_ref[..n], u_start, &fb);
            prop_assert!(c <= c_fb + 1e-5 * (1.0 + c_fb), "qp {} vs fallback {}", c, c_fb);
        }
    }
}
