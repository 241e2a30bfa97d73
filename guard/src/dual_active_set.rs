//! The Plan-B QP's exact fast path: a dense dual active-set method (Goldfarb and Idnani, "A
//! numerically stable dual method for solving strictly convex quadratic programs", Math.
//! Programming 27, 1983) for
//!
//! ```text
//! min_u  ½ uᵀ H u + cᵀ u    s.t.  lo_1 <= u_1 <= hi_1,  |u_i| <= δ_max,  |u_i - u_{i-1}| <= ρ  (i >= 2)
//! ```
//!
//! with `H` symmetric positive definite (for Eq. 5, `H = Q_ac GᵀG + R_ac I`; `G` is lower
//! triangular with diagonal `1 - a > 0`, so `GᵀG` is positive definite and `H` is even when
//! `R_ac = 0`).
//!
//! # Why it is exact
//!
//! The problem is strictly convex, so the KKT conditions are necessary and sufficient and the
//! optimum is unique:
//!
//! - The unconstrained minimiser `u* = -H⁻¹ c` satisfies stationarity with every multiplier zero.
//!   If it also satisfies every bound, all KKT conditions hold (primal feasibility, `λ = 0 >= 0`,
//!   complementarity trivially), so it *is* the optimum: one cached Cholesky factor `H = L Lᵀ`,
//!   two triangular solves, one pass over the bounds.
//! - Otherwise the dual method keeps an active set `A` whose equality-constrained minimiser has
//!   non-negative multipliers (dual feasibility) and adds the most violated bound, dropping any
//!   active bound whose multiplier would turn negative on the way; each step strictly increases
//!   the dual objective, so no active set repeats and the method ends in finitely many steps at
//!   a point that is primal feasible too: the KKT point. It starts from `u*` (`A` empty) or, warm,
//!   from the previous solve's active set, reduced until its multipliers are non-negative (any
//!   such set is a valid dual-feasible start).
//!
//! The bounds' normals are `±e_i` and `±(e_i - e_{i-1})`. Active sets are held in range-space
//! form: `W = L⁻¹ N_A` (one column per active bound) and the Cholesky factor of
//! `K = N_Aᵀ H⁻¹ N_A = WᵀW`; adding a bound appends a row to that factor, dropping one
//! refactors the rows after it. All storage is allocated once for the horizon, so a solve
//! performs no heap allocation.
//!
//! A step that finds the bounds inconsistent, a non-finite number or more than
//! [`DualActiveSet::max_iterations`] steps returns an error; the caller then solves with
//! clarabel ([`crate::step_response_qp`]).

// Matrix code: index loops mirror the sums.
#![allow(clippy::needless_range_loop)]

/// Why the dual method gave up (the caller falls back to the interior-point solver).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ActiveSetError {
    #[error("the Hessian is not numerically positive definite")]
    NotPositiveDefinite,
    #[error("the Hessian's condition number is too large for the dense method")]
    IllConditioned,
    #[error("no feasible point (a violated bound is a combination of active ones)")]
    Infeasible,
    #[error("iteration limit reached")]
    IterationLimit,
    #[error("non-finite value during the solve")]
    NonFinite,
}

/// The bounds of one solve (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Range of `u_1`.
    pub first_lo: f64,
    pub first_hi: f64,
    /// `δ_max` for `u_2..u_N`.
    pub max: f64,
    /// `ρ`, the largest change between consecutive commands.
    pub step: f64,
}

/// A bound is violated when `nᵀu - b` exceeds this (radians). Well above rounding for a
/// Hessian whose condition number is below [`MAX_CONDITION`], and far below anything that
/// matters for a steering command.
const FEASIBILITY_TOL: f64 = 1e-11;

/// [`DualActiveSet::factor`] refuses a Hessian whose condition number, estimated from the
/// factor's diagonal (`(max L_ii / min L_ii)²`, a lower bound), exceeds this. Such Hessians
/// only occur at corners of the parameter ranges (e.g. `K_δ dt = 1e-4` with `R_ac = 0`);
/// there the caller solves with clarabel.
const MAX_CONDITION: f64 = 1e8;

/// A bound is a linear combination of the active ones when adding it would leave the
/// active-set factor this close to singular (relative to its own norm).
const DEPENDENCE_TOL: f64 = 1e-10;

/// Row kinds: `id = 4 i + kind` for slot `i` (0-based).
const UPPER: usize = 0;
const LOWER: usize = 1;
const RISE: usize = 2;
const FALL: usize = 3;

/// Solver storage for one horizon; see the module docs.
#[derive(Debug, Clone)]
pub struct DualActiveSet {
    n: usize,
    /// `L`, `H = L Lᵀ`, row-major `n x n`, lower triangle.
    chol: Vec<f64>,
    factored: bool,
    bounds: Bounds,
    x0: Vec<f64>,
    x: Vec<f64>,
    /// Active bound ids and their multipliers (for `½ uᵀHu + cᵀu`).
    active: Vec<usize>,
    lambda: Vec<f64>,
    m: usize,
    /// `W` column `a` at `[a n, (a + 1) n)`.
    w: Vec<f64>,
    /// `K = WᵀW`, row-major with stride `n`.
    gram: Vec<f64>,
    /// Cholesky factor of `K`, lower, stride `n`.
    kchol: Vec<f64>,
    /// The previous solve's active set (warm start).
    previous: Vec<usize>,
    previous_m: usize,
    wp: Vec<f64>,
    v: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    iterations: u32,
}

impl DualActiveSet {
    /// Storage for horizon `n` (no factor yet: call [`DualActiveSet::factor`]).
    pub fn new(n: usize) -> Self {
        let vec = |len| vec![0.0; len];
        Self {
            n,
            chol: vec(n * n),
            factored: false,
            bounds: Bounds {
                first_lo: 0.0,
                first_hi: 0.0,
                max: 0.0,
                step: 0.0,
            },
            x0: vec(n),
            x: vec(n),
            active: vec![0; n],
            lambda: vec(n),
            m: 0,
            w: vec(n * n),
            gram: vec(n * n),
            kchol: vec(n * n),
            previous: vec![0; n],
            previous_m: 0,
            wp: vec(n),
            v: vec(n),
            r: vec(n),
            z: vec(n),
            iterations: 0,
        }
    }

    /// Step limit per solve (each step adds or drops one bound).
    pub fn max_iterations(&self) -> u32 {
        10 * self.n as u32 + 50
    }

    /// Factors `H` (row-major `n x n`, symmetric). Only needed when `H` changes.
    pub fn factor(&mut self, h: &[f64]) -> Result<(), ActiveSetError> {
        let n = self.n;
        self.factored = false;
        self.previous_m = 0;
        for i in 0..n {
            for j in 0..=i {
                let mut s = h[i * n + j];
                for k in 0..j {
                    s -= self.chol[i * n + k] * self.chol[j * n + k];
                }
                if i == j {
                    if !(s.is_finite() && s > 0.0) {
                        return Err(ActiveSetError::NotPositiveDefinite);
                    }
                    self.chol[i * n + i] = s.sqrt();
                } else {
                    self.chol[i * n + j] = s / self.chol[j * n + j];
                }
            }
        }
        let diag = (0..n).map(|i| self.chol[i * n + i]);
        let (lo, hi) = diag.fold((f64::INFINITY, 0.0f64), |(lo, hi), d| {
            (lo.min(d), hi.max(d))
        });
        if (hi / lo).powi(2) > MAX_CONDITION {
            return Err(ActiveSetError::IllConditioned);
        }
        self.factored = true;
        Ok(())
    }

    /// Solves for the linear term `c`. On success the minimiser is in
    /// [`DualActiveSet::solution`] and the active bounds in [`DualActiveSet::active`].
    pub fn solve(&mut self, c: &[f64], bounds: Bounds) -> Result<(), ActiveSetError> {
        if !self.factored {
            return Err(ActiveSetError::NotPositiveDefinite);
        }
        self.bounds = bounds;
        self.iterations = 0;
        self.m = 0;
        let n = self.n;
        // x0 = -H⁻¹ c.
        for k in 0..n {
            self.x0[k] = -c[k];
        }
        forward(&self.chol, n, 0, &mut self.x0);
        backward(&self.chol, n, &mut self.x0);
        self.x.copy_from_slice(&self.x0);
        if self.x0.iter().any(|v| !v.is_finite()) {
            return Err(ActiveSetError::NonFinite);
        }
        // The fast path: no bound violated, so u* is the optimum (module docs).
        if self.most_violated().1 <= FEASIBILITY_TOL {
            self.previous_m = 0;
            return Ok(());
        }
        self.warm_start()?;
        let result = self.iterate();
        // Remember the set for the next solve (also after a failure: it is only a start).
        self.previous[..self.m].copy_from_slice(&self.active[..self.m]);
        self.previous_m = self.m;
        result
    }

    /// The minimiser of the last successful solve.
    pub fn solution(&self) -> &[f64] {
        &self.x
    }

    /// Active bound ids of the last solve: `4 i + kind` for slot `i` (0-based), kind 0:
    /// `u_i <= hi`, 1: `-u_i <= -lo`, 2: `u_i - u_{i-1} <= ρ`, 3: `u_{i-1} - u_i <= ρ`.
    pub fn active(&self) -> &[usize] {
        &self.active[..self.m]
    }

    /// Multipliers of [`DualActiveSet::active`] (for `½ uᵀHu + cᵀu`), all `>= 0`.
    pub fn multipliers(&self) -> &[f64] {
        &self.lambda[..self.m]
    }

    /// Add/drop steps of the last solve (0: the unconstrained minimiser was feasible).
    pub fn iterations(&self) -> u32 {
        self.iterations
    }

    /// The previous active set, reduced until its multipliers are non-negative.
    fn warm_start(&mut self) -> Result<(), ActiveSetError> {
        for q in 0..self.previous_m {
            let id = self.previous[q];
            if self.row_valid(id) {
                self.row_into_wp(id);
                // A dependent row (d² ≈ 0) is left out: the rest spans it.
                let _ = self.try_append(id, 0.0);
            }
        }
        while self.m > 0 {
            // K λ = s_A(x0).
            for a in 0..self.m {
                self.r[a] = self.slack(self.active[a], &self.x0);
            }
            chol_solve(&self.kchol, self.n, self.m, &mut self.r);
            let mut keep = 0;
            let mut first_dropped = self.m;
            for a in 0..self.m {
                if self.r[a] >= 0.0 {
                    self.move_entry(a, keep);
                    self.lambda[keep] = self.r[a];
                    keep += 1;
                } else {
                    first_dropped = first_dropped.min(a);
                }
            }
            if keep == self.m {
                break;
            }
            self.m = keep;
            self.refactor_from(first_dropped)?;
        }
        // x = x0 - L⁻ᵀ W λ.
        self.z.fill(0.0);
        for a in 0..self.m {
            let la = self.lambda[a];
            let col = &self.w[a * self.n..(a + 1) * self.n];
            for k in 0..self.n {
                self.z[k] += la * col[k];
            }
        }
        backward(&self.chol, self.n, &mut self.z);
        for k in 0..self.n {
            self.x[k] = self.x0[k] - self.z[k];
        }
        Ok(())
    }

    /// The dual method's main loop (module docs).
    fn iterate(&mut self) -> Result<(), ActiveSetError> {
        let n = self.n;
        let limit = self.max_iterations();
        loop {
            let (p, mut sp) = self.most_violated();
            if !sp.is_finite() {
                return Err(ActiveSetError::NonFinite);
            }
            if sp <= FEASIBILITY_TOL {
                return Ok(());
            }
            let mut lambda_p = 0.0;
            loop {
                self.iterations += 1;
                if self.iterations > limit {
                    return Err(ActiveSetError::IterationLimit);
                }
                self.row_into_wp(p);
                let m = self.m;
                let wp2 = dot(&self.wp, &self.wp);
                // v = Wᵀ w_p, then l = R_K⁻¹ v (kept in v), d² = |w_p|² - |l|², r = R_K⁻ᵀ l.
                for a in 0..m {
                    self.v[a] = dot(&self.w[a * n..(a + 1) * n], &self.wp);
                }
                forward(&self.kchol, n, 0, &mut self.v[..m]);
                let d2 = wp2 - dot(&self.v[..m], &self.v[..m]);
                self.r[..m].copy_from_slice(&self.v[..m]);
                backward(&self.kchol, n, &mut self.r[..m]);
                let independent = m < n && d2 > DEPENDENCE_TOL * wp2;
                let t_full = if independent { sp / d2 } else { f64::INFINITY };
                let mut t_drop = f64::INFINITY;
                let mut blocking = None;
                for a in 0..m {
                    if self.r[a] > 0.0 {
                        let t = self.lambda[a] / self.r[a];
                        if t < t_drop {
                            t_drop = t;
                            blocking = Some(a);
                        }
                    }
                }
                let t = t_full.min(t_drop);
                if !t.is_finite() {
                    return Err(if blocking.is_none() && !independent {
                        ActiveSetError::Infeasible
                    } else {
                        ActiveSetError::NonFinite
                    });
                }
                if independent {
                    // z = H⁻¹ (n_p - N_A r) = L⁻ᵀ (w_p - W r); the primal step is -t z.
                    self.z.copy_from_slice(&self.wp);
                    for a in 0..m {
                        let ra = self.r[a];
                        let col = &self.w[a * n..(a + 1) * n];
                        for k in 0..n {
                            self.z[k] -= ra * col[k];
                        }
                    }
                    backward(&self.chol, n, &mut self.z);
                    for k in 0..n {
                        self.x[k] -= t * self.z[k];
                    }
                    sp -= t * d2;
                }
                for a in 0..m {
                    self.lambda[a] -= t * self.r[a];
                }
                lambda_p += t;
                if t_full <= t_drop {
                    // Full step: p becomes active (its row of the K factor is l, sqrt(d²)).
                    self.append_computed(p, d2, lambda_p);
                    break;
                }
                // Partial step: the blocking bound's multiplier reached zero; drop it and try
                // p again from the new point.
                let j = blocking.expect("t_drop finite");
                self.drop_entry(j)?;
            }
        }
    }

    /// The most violated bound at `x`: `(id, nᵀx - b)`.
    fn most_violated(&self) -> (usize, f64) {
        let mut best = (0, f64::NEG_INFINITY);
        for id in 0..4 * self.n {
            if self.row_valid(id) {
                let s = self.slack(id, &self.x);
                // NaN sorts as the worst violation.
                if s > best.1 || s.is_nan() {
                    best = (id, s);
                    if s.is_nan() {
                        return best;
                    }
                }
            }
        }
        best
    }

    fn row_valid(&self, id: usize) -> bool {
        id < 4 * self.n && (id >= 4 || id % 4 < RISE)
    }

    /// `nᵀx - b` of bound `id`.
    fn slack(&self, id: usize, x: &[f64]) -> f64 {
        let i = id / 4;
        let b = &self.bounds;
        match id % 4 {
            UPPER => x[i] - if i == 0 { b.first_hi } else { b.max },
            LOWER => -x[i] - if i == 0 { -b.first_lo } else { b.max },
            RISE => x[i] - x[i - 1] - b.step,
            _ => x[i - 1] - x[i] - b.step,
        }
    }

    /// `wp = L⁻¹ n_id` (the normal has its first non-zero at `start`, so the solve starts there).
    fn row_into_wp(&mut self, id: usize) {
        let i = id / 4;
        self.wp.fill(0.0);
        let start = match id % 4 {
            UPPER => {
                self.wp[i] = 1.0;
                i
            }
            LOWER => {
                self.wp[i] = -1.0;
                i
            }
            RISE => {
                self.wp[i - 1] = -1.0;
                self.wp[i] = 1.0;
                i - 1
            }
            FALL => {
                self.wp[i - 1] = 1.0;
                self.wp[i] = -1.0;
                i - 1
            }
            _ => unreachable!(),
        };
        forward(&self.chol, self.n, start, &mut self.wp);
    }

    /// Appends bound `id` (its `L⁻¹ n` already in `wp`) with multiplier `lambda` unless it is
    /// a combination of the active bounds; returns whether it was appended.
    fn try_append(&mut self, id: usize, lambda: f64) -> bool {
        let n = self.n;
        let m = self.m;
        if m >= n {
            return false;
        }
        for a in 0..m {
            self.v[a] = dot(&self.w[a * n..(a + 1) * n], &self.wp);
        }
        forward(&self.kchol, n, 0, &mut self.v[..m]);
        let wp2 = dot(&self.wp, &self.wp);
        let d2 = wp2 - dot(&self.v[..m], &self.v[..m]);
        // NaN counts as dependent.
        let independent = d2 > DEPENDENCE_TOL * wp2;
        if !independent {
            return false;
        }
        self.append_computed(id, d2, lambda);
        true
    }

    /// Appends `id` with `wp` = its column of `W`, `v` = `R_K⁻¹ Wᵀ wp` (its row of the factor)
    /// and `d2` the square of the new diagonal.
    fn append_computed(&mut self, id: usize, d2: f64, lambda: f64) {
        let n = self.n;
        let m = self.m;
        self.w[m * n..(m + 1) * n].copy_from_slice(&self.wp);
        for a in 0..m {
            let g = dot(&self.w[a * n..(a + 1) * n], &self.wp);
            self.gram[m * n + a] = g;
            self.gram[a * n + m] = g;
            self.kchol[m * n + a] = self.v[a];
        }
        self.gram[m * n + m] = dot(&self.wp, &self.wp);
        self.kchol[m * n + m] = d2.sqrt();
        self.active[m] = id;
        self.lambda[m] = lambda;
        self.m = m + 1;
    }

    /// Removes active entry `j` and refactors `K` from row `j` (rows before it are unchanged:
    /// the Cholesky factor of a leading block is the leading block of the factor).
    fn drop_entry(&mut self, j: usize) -> Result<(), ActiveSetError> {
        for a in j + 1..self.m {
            self.move_entry(a, a - 1);
            self.lambda[a - 1] = self.lambda[a];
        }
        self.m -= 1;
        self.refactor_from(j)
    }

    /// Moves active entry `from` to position `to <= from`: its id and `W` column. `K` and its
    /// factor for the moved entries are rebuilt by [`DualActiveSet::refactor_from`]; the
    /// multiplier is the caller's.
    fn move_entry(&mut self, from: usize, to: usize) {
        if from == to {
            return;
        }
        let n = self.n;
        self.active[to] = self.active[from];
        self.w.copy_within(from * n..(from + 1) * n, to * n);
        // K is recomputed from W for the moved entries (refactor_from rebuilds their rows).
    }

    /// Rebuilds `K`'s rows and columns `j..m` from `W` and refactors them.
    fn refactor_from(&mut self, j: usize) -> Result<(), ActiveSetError> {
        let n = self.n;
        let m = self.m;
        for a in j..m {
            for b in 0..=a {
                let g = dot(&self.w[a * n..(a + 1) * n], &self.w[b * n..(b + 1) * n]);
                self.gram[a * n + b] = g;
                self.gram[b * n + a] = g;
            }
        }
        for a in j..m {
            for b in 0..=a {
                let mut s = self.gram[a * n + b];
                for c in 0..b {
                    s -= self.kchol[a * n + c] * self.kchol[b * n + c];
                }
                if a == b {
                    if !(s > 0.0 && s.is_finite()) {
                        return Err(ActiveSetError::NonFinite);
                    }
                    self.kchol[a * n + a] = s.sqrt();
                } else {
                    self.kchol[a * n + b] = s / self.kchol[b * n + b];
                }
            }
        }
        Ok(())
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves `L y = b` in place for lower-triangular `L` (stride `n`), `b` zero before `start`.
fn forward(l: &[f64], n: usize, start: usize, b: &mut [f64]) {
    for k in start..b.len() {
        let row = &l[k * n..k * n + k];
        let mut s = b[k];
        for j in start..k {
            s -= row[j] * b[j];
        }
        b[k] = s / l[k * n + k];
    }
}

/// Solves `Lᵀ x = b` in place for lower-triangular `L` (stride `n`).
fn backward(l: &[f64], n: usize, b: &mut [f64]) {
    for k in (0..b.len()).rev() {
        let mut s = b[k];
        for j in k + 1..b.len() {
            s -= l[j * n + k] * b[j];
        }
        b[k] = s / l[k * n + k];
    }
}

/// Solves `K x = b` in place from `K`'s Cholesky factor (size `m`, stride `n`).
fn chol_solve(l: &[f64], n: usize, m: usize, b: &mut [f64]) {
    forward(l, n, 0, &mut b[..m]);
    backward(l, n, &mut b[..m]);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small problem with a closed-form answer: H = I, so the optimum is the projection of
    /// -c onto the bounds when only box bounds bind.
    #[test]
    fn identity_hessian_projects_onto_the_box() {
        let n = 3;
        let mut s = DualActiveSet::new(n);
        let mut h = vec![0.0; 9];
        for i in 0..3 {
            h[i * 3 + i] = 1.0;
        }
        s.factor(&h).unwrap();
        let b = Bounds {
            first_lo: -1.0,
            first_hi: 1.0,
            max: 1.0,
            step: 10.0,
        };
        s.solve(&[-0.5, -3.0, 2.0], b).unwrap();
        assert_eq!(s.solution(), &[0.5, 1.0, -1.0]);
        assert_eq!(s.iterations(), 2);
        let mut act = s.active().to_vec();
        act.sort_unstable();
        assert_eq!(act, vec![4 + UPPER, 8 + LOWER]);
        // The multipliers are the gradient's push against the bounds: |c + x|.
        for (&id, &l) in s.active().iter().zip(s.multipliers()) {
            let want = if id == 4 { 2.0 } else { 1.0 };
            assert!((l - want).abs() < 1e-14, "{id}: {l}");
        }
        // Unconstrained case: no iteration, nothing active.
        s.solve(&[-0.5, 0.2, 0.1], b).unwrap();
        assert_eq!(s.iterations(), 0);
        assert!(s.active().is_empty());
        assert_eq!(s.solution(), &[0.5, -0.2, -0.1]);
    }

    #[test]
    fn a_rate_bound_splits_a_jump_evenly() {
        // H = I, target x = (0, 1): with |x_2 - x_1| <= 0.4 the optimum is (0.3, 0.7), the
        // rate bound active with multiplier 0.3.
        let mut s = DualActiveSet::new(2);
        s.factor(&[1.0, 0.0, 0.0, 1.0]).unwrap();
        let b = Bounds {
            first_lo: -5.0,
            first_hi: 5.0,
            max: 5.0,
            step: 0.4,
        };
        s.solve(&[0.0, -1.0], b).unwrap();
        let x = s.solution();
        assert!(
            (x[0] - 0.3).abs() < 1e-14 && (x[1] - 0.7).abs() < 1e-14,
            "{x:?}"
        );
        assert_eq!(s.active(), &[4 + RISE]);
        assert!((s.multipliers()[0] - 0.3).abs() < 1e-14);
    }

    #[test]
    fn inconsistent_bounds_are_reported() {
        // u_1 in [2, 3] but |u_2| <= 0.5 and |u_2 - u_1| <= 0.1: infeasible.
        let mut s = DualActiveSet::new(2);
        s.factor(&[1.0, 0.0, 0.0, 1.0]).unwrap();
        let b = Bounds {
            first_lo: 2.0,
            first_hi: 3.0,
            max: 0.5,
            step: 0.1,
        };
        assert_eq!(s.solve(&[0.0, 0.0], b), Err(ActiveSetError::Infeasible));
    }

    #[test]
    fn a_non_positive_definite_hessian_is_refused() {
        let mut s = DualActiveSet::new(2);
        assert_eq!(
            s.factor(&[1.0, 2.0, 2.0, 1.0]),
            Err(ActiveSetError::NotPositiveDefinite)
        );
        assert!(s
            .solve(
                &[0.0, 0.0],
                Bounds {
                    first_lo: -1.0,
                    first_hi: 1.0,
                    max: 1.0,
                    step: 1.0
                }
            )
            .is_err());
    }
}
