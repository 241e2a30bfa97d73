//! The nominal MPC of Plan A (paper, Eq. 2): a clarabel QP over Eq. (1) (kinematic bicycle with
//! the steering-lag state) linearised along a guess trajectory (LTV), with the tube's tightened
//! constraints and IRIS half-planes on position.
//!
//! ```text
//! min  Σ_{k<N} (x̄_k - r_k)ᵀQ(x̄_k - r_k) + ū_kᵀRū_k + (x̄_N - r_N)ᵀQ_N(x̄_N - r_N)
//! s.t. x̄_0 = x_0 (the state shifted by the delay, as the authors fix it),
//!      x̄_{k+1} = f(x̂_k, û_k) + A_k (x̄_k - x̂_k) + B_k (ū_k - û_k),
//!      ū_k ∈ U ⊖ K Z,  v̄_k ∈ [v_min, v_max] ⊖ Z,  (p̄_x, p̄_y)_k ∈ region ⊖ Z_xy   (k ≥ 1),
//! ```
//!
//! `(x̂, û)` is the linearisation trajectory: the previous solution shifted by one step (LTV,
//! what the issue asks), or `x_0` and a constant input held (the authors' "linearise at the
//! current state and hold it time-invariant" is the special case of one Jacobian for all `k`,
//! [`Linearisation::CurrentState`]). The tightening values (support values of `Z`, `K Z`) are
//! passed in ([`Tightening`]), so this module does not depend on how `Z` was built. Decision
//! vector `[x̄_0..x̄_N, ū_0..ū_{N-1}]`; the dynamics are equality rows (sparse, banded KKT).
//! The solver is set up anew each call (see BENCHMARKS.md for what that costs).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use nalgebra::{DMatrix, DVector};
use plant::kinematic::KinematicParams;

use super::linear_model::{jacobians, step, NU, NX};
use super::polygon::HalfPlane;
use super::zonotope::csc_from_triplets;

/// Largest horizon accepted.
pub const MAX_HORIZON: usize = 50;

/// Weights and bounds of the nominal MPC.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcParams {
    pub horizon: usize,
    pub dt_s: f64,
    /// Tracking weight on `[p_x, p_y, θ, v, δ_a]` (diagonal, `≥ 0`).
    pub q_diag: [f64; NX],
    /// Input weight on `[a, δ]` (diagonal, `> 0`).
    pub r_diag: [f64; NU],
    /// `Q_N = terminal_scale · Q`.
    pub terminal_scale: f64,
    /// Input box `U`: `[a_min, δ_min]`, `[a_max, δ_max]`.
    pub u_min: [f64; NU],
    pub u_max: [f64; NU],
    /// Speed bounds of `X`, m/s.
    pub v_min_mps: f64,
    pub v_max_mps: f64,
}

impl Default for MpcParams {
    /// `N = 20`, `Δt = 0.1 s`; weights in the spirit of the authors' cost (position 5, speed
    /// 10, inputs 1); the Prius' input limits (accel -8..3 m/s², steering ±0.6 rad).
    fn default() -> Self {
        Self {
            horizon: 20,
            dt_s: 0.1,
            q_diag: [5.0, 5.0, 1.0, 10.0, 0.0],
            r_diag: [1.0, 1.0],
            terminal_scale: 1.0,
            u_min: [-8.0, -0.6],
            u_max: [3.0, 0.6],
            v_min_mps: 0.0,
            v_max_mps: 30.0,
        }
    }
}

/// The tube's support values that tighten the nominal constraints (Eq. 2): subtract from
/// upper bounds, add to lower bounds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Tightening {
    /// `h_{KZ}(e_j)` and `h_{KZ}(-e_j)` per input.
    pub u_up: [f64; NU],
    pub u_down: [f64; NU],
    /// `h_Z(e_v)`, `h_Z(-e_v)`.
    pub v_up: f64,
    pub v_down: f64,
    /// `h_{Z_xy}(a_i)` per region half-plane (same order as the planes); empty = no tightening.
    pub planes: Vec<f64>,
}

/// How the model is linearised over the horizon.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Linearisation {
    /// Along the guess trajectory, one Jacobian per step (LTV).
    Trajectory,
    /// One Jacobian at `(x_0, û_0)` for every step (the authors' per-cycle LTI); the affine
    /// term still follows the guess.
    CurrentState,
}

/// A solved horizon.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcSolution {
    /// `x̄_0..x̄_N`.
    pub states: Vec<DVector<f64>>,
    /// `ū_0..ū_{N-1}`.
    pub inputs: Vec<DVector<f64>>,
    pub cost: f64,
    pub iterations: u32,
}

impl MpcSolution {
    /// The solution shifted by one step (`x̄_1..x̄_N, x̄_N`; `ū_1..ū_{N-1}, ū_{N-1}`): the next
    /// cycle's linearisation trajectory.
    pub fn shifted(&self) -> OwnedTrajectory {
        let mut xs: Vec<_> = self.states[1..].to_vec();
        xs.push(self.states.last().expect("N >= 1").clone());
        let mut us: Vec<_> = self.inputs[1..].to_vec();
        us.push(self.inputs.last().expect("N >= 1").clone());
        (xs, us)
    }
}

/// Why no plan was returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    #[error("MPC {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error("MPC tightened {field} is empty ({lo} > {hi})")]
    EmptyBound {
        field: &'static str,
        lo: f64,
        hi: f64,
    },
    #[error("MPC solver status {0}")]
    Solver(String),
}

fn invalid(field: &'static str, why: impl Into<String>) -> MpcError {
    MpcError::Invalid {
        field,
        why: why.into(),
    }
}

impl MpcParams {
    /// Check every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), MpcError> {
        if !(1..=MAX_HORIZON).contains(&self.horizon) {
            return Err(invalid(
                "horizon",
                format!("{} not in 1..={MAX_HORIZON}", self.horizon),
            ));
        }
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return Err(invalid("dt_s", format!("{} is not > 0", self.dt_s)));
        }
        if self.q_diag.iter().any(|q| !q.is_finite() || *q < 0.0) {
            return Err(invalid("q_diag", "entries must be finite and >= 0"));
        }
        if self.r_diag.iter().any(|r| !r.is_finite() || *r <= 0.0) {
            return Err(invalid("r_diag", "entries must be finite and > 0"));
        }
        if !(self.terminal_scale.is_finite() && self.terminal_scale >= 0.0) {
            return Err(invalid("terminal_scale", "must be finite and >= 0"));
        }
        for j in 0..NU {
            if !(self.u_min[j].is_finite()
                && self.u_max[j].is_finite()
                && self.u_min[j] < self.u_max[j])
            {
                return Err(invalid(
                    "u_min/u_max",
                    format!("input {j}: need u_min < u_max"),
                ));
            }
        }
        if !(self.v_min_mps.is_finite()
            && self.v_max_mps.is_finite()
            && self.v_min_mps < self.v_max_mps)
        {
            return Err(invalid("v_min_mps/v_max_mps", "need v_min < v_max"));
        }
        Ok(())
    }
}

/// A linearisation trajectory: states `x̂_0..x̂_N` and inputs `û_0..û_{N-1}`.
pub type Trajectory<'a> = (&'a [DVector<f64>], &'a [DVector<f64>]);

/// An owned trajectory (e.g. [`MpcSolution::shifted`]).
pub type OwnedTrajectory = (Vec<DVector<f64>>, Vec<DVector<f64>>);

/// The QP's inputs for one cycle.
#[derive(Debug, Clone)]
pub struct MpcInput<'a> {
    /// The shifted state `x_{t_d|t}` (`x̄_0` is fixed to it).
    pub x0: &'a DVector<f64>,
    /// Reference states `r_0..r_N` (heading already unwrapped near `x0`'s).
    pub reference: &'a [DVector<f64>],
    /// Linearisation trajectory `x̂_0..x̂_N`, `û_0..û_{N-1}`; `None`: `x0` propagated with
    /// zero acceleration and the steering held at `δ_a`.
    pub guess: Option<Trajectory<'a>>,
    /// Free region on position (IRIS half-planes), may be empty.
    pub planes: &'a [HalfPlane],
    pub tightening: &'a Tightening,
    pub linearisation: Linearisation,
}

/// Solve one horizon (module docs).
pub fn solve(
    p: &MpcParams,
    kin: &KinematicParams,
    input: &MpcInput,
) -> Result<MpcSolution, MpcError> {
    p.validate()?;
    let n = p.horizon;
    let x0 = input.x0;
    if x0.len() != NX || x0.iter().any(|v| !v.is_finite()) {
        return Err(invalid("x0", "must be 5 finite numbers"));
    }
    if input.reference.len() != n + 1
        || input
            .reference
            .iter()
            .any(|r| r.len() != NX || r.iter().any(|v| !v.is_finite()))
    {
        return Err(invalid(
            "reference",
            format!("need {} finite states", n + 1),
        ));
    }
    if !input.tightening.planes.is_empty() && input.tightening.planes.len() != input.planes.len() {
        return Err(invalid(
            "tightening.planes",
            "one value per region half-plane",
        ));
    }
    // Linearisation trajectory.
    let (xs, us): (Vec<DVector<f64>>, Vec<DVector<f64>>) = match input.guess {
        Some((gx, gu)) => {
            if gx.len() != n + 1 || gu.len() != n {
                return Err(invalid(
                    "guess",
                    format!("need {} states and {n} inputs", n + 1),
                ));
            }
            (gx.to_vec(), gu.to_vec())
        }
        None => {
            let u = DVector::from_vec(vec![0.0, x0[4]]);
            let mut xs = vec![x0.clone()];
            for k in 0..n {
                let next = step(kin, &xs[k], &u, p.dt_s);
                xs.push(next);
            }
            (xs, vec![u; n])
        }
    };
    // Tightened bounds.
    let t = input.tightening;
    let mut u_lo = [0.0; NU];
    let mut u_hi = [0.0; NU];
    for j in 0..NU {
        u_lo[j] = p.u_min[j] + t.u_down[j];
        u_hi[j] = p.u_max[j] - t.u_up[j];
        if u_lo[j] > u_hi[j] {
            return Err(MpcError::EmptyBound {
                field: "input",
                lo: u_lo[j],
                hi: u_hi[j],
            });
        }
    }
    let (v_lo, v_hi) = (p.v_min_mps + t.v_down, p.v_max_mps - t.v_up);
    if v_lo > v_hi {
        return Err(MpcError::EmptyBound {
            field: "speed",
            lo: v_lo,
            hi: v_hi,
        });
    }

    let nxv = NX * (n + 1);
    let nv = nxv + NU * n;
    let xi = |k: usize, i: usize| k * NX + i;
    let ui = |k: usize, j: usize| nxv + k * NU + j;

    // Cost ½ zᵀPz + qᵀz with P = 2 blockdiag(Q, .., Q_N, R, ..).
    let mut pdiag = vec![0.0; nv];
    let mut q = vec![0.0; nv];
    for k in 0..=n {
        let scale = if k == n { p.terminal_scale } else { 1.0 };
        for i in 0..NX {
            let w = 2.0 * scale * p.q_diag[i];
            pdiag[xi(k, i)] = w;
            q[xi(k, i)] = -w * input.reference[k][i];
        }
    }
    for k in 0..n {
        for j in 0..NU {
            pdiag[ui(k, j)] = 2.0 * p.r_diag[j];
        }
    }
    let p_mat = CscMatrix::new(nv, nv, (0..=nv).collect(), (0..nv).collect(), pdiag);

    // Constraints A z + s = b.
    let mut tr: Vec<(usize, usize, f64)> = Vec::new();
    let mut b: Vec<f64> = Vec::new();
    // x̄_0 = x0.
    for i in 0..NX {
        tr.push((b.len(), xi(0, i), 1.0));
        b.push(x0[i]);
    }
    // Dynamics: x_{k+1} - A_k x_k - B_k u_k = f(x̂, û) - A x̂ - B û.
    let (a_cur, b_cur) = jacobians(kin, &xs[0], &us[0], p.dt_s);
    for k in 0..n {
        let (ak, bk) = match input.linearisation {
            Linearisation::Trajectory => jacobians(kin, &xs[k], &us[k], p.dt_s),
            Linearisation::CurrentState => (a_cur.clone(), b_cur.clone()),
        };
        let c = step(kin, &xs[k], &us[k], p.dt_s) - &ak * &xs[k] - &bk * &us[k];
        for i in 0..NX {
            let row = b.len();
            tr.push((row, xi(k + 1, i), 1.0));
            for j in 0..NX {
                if ak[(i, j)] != 0.0 {
                    tr.push((row, xi(k, j), -ak[(i, j)]));
                }
            }
            for j in 0..NU {
                if bk[(i, j)] != 0.0 {
                    tr.push((row, ui(k, j), -bk[(i, j)]));
                }
            }
            b.push(c[i]);
        }
    }
    let n_eq = b.len();
    // Inputs: u ≤ hi, -u ≤ -lo.
    for k in 0..n {
        for j in 0..NU {
            tr.push((b.len(), ui(k, j), 1.0));
            b.push(u_hi[j]);
            tr.push((b.len(), ui(k, j), -1.0));
            b.push(-u_lo[j]);
        }
    }
    // Speed and region for k = 1..N (x̄_0 is fixed).
    for k in 1..=n {
        tr.push((b.len(), xi(k, 3), 1.0));
        b.push(v_hi);
        tr.push((b.len(), xi(k, 3), -1.0));
        b.push(-v_lo);
        for (i, h) in input.planes.iter().enumerate() {
            let tight = t.planes.get(i).copied().unwrap_or(0.0);
            tr.push((b.len(), xi(k, 0), h.a.x));
            tr.push((b.len(), xi(k, 1), h.a.y));
            b.push(h.b - tight);
        }
    }
    let rows = b.len();
    let a_mat = csc_from_triplets(rows, nv, &tr);
    let cones = [ZeroConeT(n_eq), NonnegativeConeT(rows - n_eq)];
    let settings = DefaultSettings::<f64> {
        verbose: false,
        presolve_enable: false,
        iterative_refinement_enable: false,
        tol_gap_abs: 1e-6,
        tol_gap_rel: 1e-6,
        tol_feas: 1e-6,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p_mat, &q, &a_mat, &b, &cones, settings)
        .map_err(|e| MpcError::Solver(format!("set-up: {e:?}")))?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {}
        s => return Err(MpcError::Solver(format!("{s:?}"))),
    }
    let z = &solver.solution.x;
    let states = (0..=n)
        .map(|k| DVector::from_fn(NX, |i, _| z[xi(k, i)]))
        .collect();
    let inputs = (0..n)
        .map(|k| DVector::from_fn(NU, |j, _| z[ui(k, j)]))
        .collect();
    // The constant part of the cost, so `cost` is the Eq. (2) value.
    let mut constant = 0.0;
    for k in 0..=n {
        let scale = if k == n { p.terminal_scale } else { 1.0 };
        for i in 0..NX {
            constant += scale * p.q_diag[i] * input.reference[k][i].powi(2);
        }
    }
    Ok(MpcSolution {
        states,
        inputs,
        cost: solver.solution.obj_val + constant,
        iterations: solver.solution.iterations,
    })
}

/// The linear-model matrices of the LTV system at step `k` of a trajectory (for tests and for
/// the tube's error dynamics).
pub fn ltv_matrices(
    kin: &KinematicParams,
    xs: &[DVector<f64>],
    us: &[DVector<f64>],
    dt_s: f64,
) -> Vec<(DMatrix<f64>, DMatrix<f64>)> {
    xs.iter()
        .zip(us)
        .map(|(x, u)| jacobians(kin, x, u, dt_s))
        .collect()
}

#[cfg(test)]
mod tests {
    // Index loops mirror the horizon's k.
    #![allow(clippy::needless_range_loop)]

    use super::*;
    use nalgebra::Vector2;

    fn straight_reference(n: usize, v: f64, dt: f64, x_start: f64) -> Vec<DVector<f64>> {
        (0..=n)
            .map(|k| DVector::from_vec(vec![x_start + v * dt * k as f64, 0.0, 0.0, v, 0.0]))
            .collect()
    }

    #[test]
    fn nominal_trajectory_satisfies_the_tightened_constraints_and_the_ltv_model() {
        let p = MpcParams::default();
        let kin = KinematicParams::default();
        let x0 = DVector::from_vec(vec![0.0, 1.0, 0.1, 5.0, 0.0]);
        let reference = straight_reference(p.horizon, 6.0, p.dt_s, 0.5);
        // Region: y ≤ 1.2 and y ≥ -3 (a lane), tightened by 0.1 m; inputs and speed tightened.
        let planes = [
            HalfPlane {
                a: Vector2::new(0.0, 1.0),
                b: 1.2,
            },
            HalfPlane {
                a: Vector2::new(0.0, -1.0),
                b: 3.0,
            },
        ];
        let tightening = Tightening {
            u_up: [0.5, 0.1],
            u_down: [0.5, 0.1],
            v_up: 0.3,
            v_down: 0.3,
            planes: vec![0.1, 0.1],
        };
        let input = MpcInput {
            x0: &x0,
            reference: &reference,
            guess: None,
            planes: &planes,
            tightening: &tightening,
            linearisation: Linearisation::Trajectory,
        };
        let sol = solve(&p, &kin, &input).unwrap();
        let tol = 1e-5;
        assert!((&sol.states[0] - &x0).norm() < tol);
        for (k, u) in sol.inputs.iter().enumerate() {
            assert!(
                u[0] <= p.u_max[0] - 0.5 + tol && u[0] >= p.u_min[0] + 0.5 - tol,
                "k {k}"
            );
            assert!(
                u[1] <= p.u_max[1] - 0.1 + tol && u[1] >= p.u_min[1] + 0.1 - tol,
                "k {k}"
            );
        }
        for x in &sol.states[1..] {
            assert!(x[3] <= p.v_max_mps - 0.3 + tol && x[3] >= p.v_min_mps + 0.3 - tol);
            assert!(
                x[1] <= 1.2 - 0.1 + tol && x[1] >= -3.0 + 0.1 - tol,
                "y {}",
                x[1]
            );
        }
        // The states follow the LTV model they were optimised over.
        let u_hold = DVector::from_vec(vec![0.0, 0.0]);
        let mut guess_x = vec![x0.clone()];
        for k in 0..p.horizon {
            let next = step(&kin, &guess_x[k], &u_hold, p.dt_s);
            guess_x.push(next);
        }
        for k in 0..p.horizon {
            let (a, b) = jacobians(&kin, &guess_x[k], &u_hold, p.dt_s);
            let pred = step(&kin, &guess_x[k], &u_hold, p.dt_s)
                + &a * (&sol.states[k] - &guess_x[k])
                + &b * &sol.inputs[k];
            assert!((pred - &sol.states[k + 1]).norm() < 1e-5, "k {k}");
        }
        // The y bound is active at the start: the car at y = 1 heading up must be held below
        // the tightened 1.1.
        let y_max = sol
            .states
            .iter()
            .map(|x| x[1])
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(y_max <= 1.1 + tol && y_max > 1.0, "{y_max}");
    }

    #[test]
    fn closed_loop_on_the_nonlinear_model_converges_to_the_reference() {
        // No disturbance: apply ū_0 on Eq. (1) itself, re-linearise along the shifted
        // solution each cycle. A 1 m lateral offset and 1 m/s speed error vanish.
        let p = MpcParams::default();
        let kin = KinematicParams::default();
        let v_ref = 8.0;
        let mut x = DVector::from_vec(vec![0.0, 1.0, 0.0, 7.0, 0.0]);
        let tightening = Tightening::default();
        let mut guess: Option<OwnedTrajectory> = None;
        for _ in 0..60 {
            // Reference: the line y = 0 from the car's current x.
            let reference = straight_reference(p.horizon, v_ref, p.dt_s, x[0]);
            let input = MpcInput {
                x0: &x,
                reference: &reference,
                guess: guess.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())),
                planes: &[],
                tightening: &tightening,
                linearisation: Linearisation::Trajectory,
            };
            let sol = solve(&p, &kin, &input).unwrap();
            x = step(&kin, &x, &sol.inputs[0], p.dt_s);
            let (mut gx, gu) = sol.shifted();
            gx[0] = x.clone();
            guess = Some((gx, gu));
        }
        assert!(x[1].abs() < 0.05, "lateral error {}", x[1]);
        assert!((x[3] - v_ref).abs() < 0.05, "speed error {}", x[3] - v_ref);
        assert!(x[2].abs() < 0.02, "heading {}", x[2]);
    }

    #[test]
    fn bad_inputs_are_refused_by_field() {
        let kin = KinematicParams::default();
        let p = MpcParams {
            horizon: 0,
            ..MpcParams::default()
        };
        assert!(p.validate().unwrap_err().to_string().contains("horizon"));
        let p = MpcParams::default();
        let x0 = DVector::from_vec(vec![0.0, f64::NAN, 0.0, 5.0, 0.0]);
        let reference = straight_reference(p.horizon, 5.0, p.dt_s, 0.0);
        let t = Tightening::default();
        let input = MpcInput {
            x0: &x0,
            reference: &reference,
            guess: None,
            planes: &[],
            tightening: &t,
            linearisation: Linearisation::Trajectory,
        };
        assert!(solve(&p, &kin, &input)
            .unwrap_err()
            .to_string()
            .contains("x0"));
        let x0 = DVector::from_vec(vec![0.0, 0.0, 0.0, 5.0, 0.0]);
        let t = Tightening {
            u_up: [6.0, 0.0],
            u_down: [6.0, 0.0],
            ..Tightening::default()
        };
        let input = MpcInput {
            x0: &x0,
            reference: &reference,
            guess: None,
            planes: &[],
            tightening: &t,
            linearisation: Linearisation::Trajectory,
        };
        assert!(matches!(
            solve(&p, &kin, &input),
            Err(MpcError::EmptyBound { .. })
        ));
    }

    #[test]
    fn true_state_of_the_linearised_plant_stays_in_the_tube_around_the_nominal() {
        // Eq. (2)'s claim in closed loop: the MPC plans the nominal x̄ (one Jacobian, the
        // node's), the plant is the same affine model plus w ∈ W, and u = ū + K(x - x̄) is
        // applied. Then e = x - x̄ follows e⁺ = A_K e + w, so x ∈ x̄ ⊕ Z at every tick.
        use crate::plan_a::invariant_set::MinimalRpi;
        use crate::plan_a::lqr::solve_dare;
        use rand::{Rng, SeedableRng};
        use rand_chacha::ChaCha8Rng;
        let p = MpcParams::default();
        let kin = KinematicParams::default();
        let x0 = DVector::from_vec(vec![0.0, 0.0, 0.0, 5.0, 0.0]);
        let u_lin = DVector::from_vec(vec![0.0, 0.0]);
        let (a, b) = jacobians(&kin, &x0, &u_lin, p.dt_s);
        let lqr = solve_dare(
            &a,
            &b,
            &DMatrix::identity(NX, NX),
            &(DMatrix::identity(NU, NU) * 0.1),
        )
        .unwrap();
        let w = crate::plan_a::zonotope::Zonotope::from_box(
            &[0.0; NX],
            &[0.08, 0.08, 0.005, 0.03, 1e-4],
        )
        .unwrap();
        let rpi = MinimalRpi::compute(&lqr.a_k, &w, 1e-2, p.horizon, 2000).unwrap();
        let reference: Vec<_> = (0..=p.horizon)
            .map(|k| DVector::from_vec(vec![0.5 * k as f64, 0.5, 0.0, 5.0, 0.0]))
            .collect();
        let tightening = Tightening::default();
        let sol = solve(
            &p,
            &kin,
            &MpcInput {
                x0: &x0,
                reference: &reference,
                guess: None,
                planes: &[],
                tightening: &tightening,
                linearisation: Linearisation::CurrentState,
            },
        )
        .unwrap();
        // The guess the QP linearised about (x0 propagated with the steering held).
        let mut gx = vec![x0.clone()];
        for k in 0..p.horizon {
            let next = step(&kin, &gx[k], &u_lin, p.dt_s);
            gx.push(next);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut worst_gauge: f64 = 0.0;
        for run in 0..8 {
            let mut x = x0.clone();
            for k in 0..p.horizon {
                let u = &sol.inputs[k] + &lqr.k * (&x - &sol.states[k]);
                // Vertex disturbances on even runs (worst case), uniform on odd runs.
                let xi = DVector::from_fn(NX, |_, _| {
                    if run % 2 == 0 {
                        if rng.random_bool(0.5) {
                            1.0
                        } else {
                            -1.0
                        }
                    } else {
                        rng.random_range(-1.0..1.0)
                    }
                });
                let wk = w.center() + w.generators() * xi;
                x = step(&kin, &gx[k], &u_lin, p.dt_s)
                    + &a * (&x - &gx[k])
                    + &b * (&u - &u_lin)
                    + wk;
                let e = &x - &sol.states[k + 1];
                let (inside, gauge) = rpi.set.contains(&e, 1e-7).unwrap();
                worst_gauge = worst_gauge.max(gauge);
                assert!(inside, "run {run} tick {k}: x left x̄ ⊕ Z (gauge {gauge})");
            }
        }
        // The disturbances used a real share of the tube (the check is not vacuous).
        assert!(worst_gauge > 0.3, "largest gauge {worst_gauge}");
    }
}
