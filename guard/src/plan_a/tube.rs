//! The tube of Plan A over the operating range: the disturbance set `W` from measured model
//! residuals, a table of LQR gains and invariant sets over speed and steering (Theorem 1's
//! dependence on `(θ, v, δ)`), and the constraint tightening `X ⊖ Z`, `U ⊖ K Z`.
//!
//! # `W` from one-step residuals
//!
//! The paper assumes the linearisation and model error lie in `W` ("disturbance margin is large
//! enough") and does not size it; the authors use a box of ±0.01 per state per step.
//! [`measure_one_step_residuals`] drives the bundled plant ([`plant::sim::Plant`], the dynamic
//! single-track model with Pacejka tyres and the rate-limited actuator) with random smooth
//! commands and records `x_plant(t+Δt) - f(x_plant(t), u)`, with `f` the guard's Eq. (1)
//! ([`super::linear_model::step`]); the position residual is taken in the body frame at `t`.
//! [`ResidualStats::disturbance_set`] makes `W` the box of the chosen percentile of `|e_i|`
//! per state, with the position block a square of half-width the percentile of the planar
//! residual's length `r`: the square contains the disc of radius `r`, which contains every
//! rotation of that residual, so the same `W` covers every heading.
//!
//! # The table over speed and steering (Theorem 1)
//!
//! Theorem 1 takes `Z` as the union over `S_A = {A_K(θ, v, δ)}`. Heading is exact here: by the
//! rotation equivariance of Eq. (1) ([`super::linear_model`]), with a position weight
//! `q I₂` the LQR gain is `K(θ) = K(0) R̃(θ)ᵀ`, `A_K(θ) = R̃ A_K(0) R̃ᵀ`, and since `W` covers
//! every rotation of the planar residual, `Z(θ) = R̃(θ) Z(0)` is invariant for the closed loop at
//! heading `θ` ([`TubeTable::tube_at`]). Speed and steering are gridded: at each node
//! `(v_i, δ_j)` the model is linearised at the steady turn (`δ_a = δ = δ_j`, `a = 0`), `K` and
//! `Z` (Rakovic, [`super::invariant_set`]) computed. A query inside the cell
//! `[v_i, v_{i+1}] × [δ_j, δ_{j+1}]` is answered conservatively from the cell's four corners:
//! the tightening uses the largest of the corners' support values
//! ([`TubeTable::cell_support`]), i.e. the tightening of the convex hull of the corners' union
//! in those directions. **This is an approximation of the parameter-varying case**: it is
//! exact at the nodes, and between nodes it is checked by sampling (tests), not proven (a
//! common invariant set for a polytopic family would need the iteration
//! `Z⁺ = conv ∪_j A_j Z ⊕ W`).
//!
//! # Tightening by support values (Eq. 2)
//!
//! `X ⊖ Z = {x : a_iᵀx ≤ b_i - h_Z(a_i)}` for `X = {a_iᵀx ≤ b_i}` ([`tighten_halfspaces`]) and
//! `U ⊖ K Z = [u_min,j + h_Z(-Kᵀe_j), u_max,j - h_Z(Kᵀe_j)]` ([`tighten_box`]); both are
//! exact (the Pontryagin difference of a polytope by a compact convex set is the polytope with
//! every offset reduced by the support value).

use nalgebra::{DMatrix, DVector};
use plant::kinematic::KinematicParams;
use plant::sim::{InitialState, Plant, PlantConfig};
use plant::track::wrap_angle_rad;
use plant::vehicle::VehicleParams;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::invariant_set::{InvariantSetError, MinimalRpi};
use super::linear_model::{heading_rotation, jacobians, state_vector, step, NU, NX};
use super::lqr::{solve_dare, Lqr, LqrError};
use super::zonotope::{Zonotope, ZonotopeError};

/// Why a tube could not be built or a constraint tightened.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TubeError {
    #[error("tube {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error("tightening {field}: the bound {bound} minus support {support} leaves an empty set")]
    Empty {
        field: &'static str,
        bound: f64,
        support: f64,
    },
    #[error("tube node v = {v_mps} m/s, delta = {delta_rad} rad: {source}")]
    Lqr {
        v_mps: f64,
        delta_rad: f64,
        source: LqrError,
    },
    #[error("tube node v = {v_mps} m/s, delta = {delta_rad} rad: {source}")]
    Set {
        v_mps: f64,
        delta_rad: f64,
        source: InvariantSetError,
    },
    #[error(transparent)]
    Zonotope(#[from] ZonotopeError),
    #[error("plant: {0}")]
    Plant(String),
}

fn invalid(field: &'static str, why: impl Into<String>) -> TubeError {
    TubeError::Invalid {
        field,
        why: why.into(),
    }
}

/// Settings of the residual measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResidualExcitation {
    /// Model step `Δt`, s.
    pub dt_s: f64,
    /// Number of one-step residuals.
    pub steps: usize,
    /// Speed band the random accelerations keep the car in, m/s.
    pub speed_min_mps: f64,
    pub speed_max_mps: f64,
    /// Largest commanded steering, rad, and its largest change per step, rad.
    pub steering_max_rad: f64,
    pub steering_step_rad: f64,
    /// Largest commanded acceleration magnitude, m/s².
    pub accel_max_mps2: f64,
    pub seed: u64,
}

impl Default for ResidualExcitation {
    /// 200 s of driving at 0.1 s steps between 2 and 15 m/s, steering within ±0.3 rad moving
    /// at most 0.05 rad per step (0.5 rad/s), accelerations within ±2 m/s².
    fn default() -> Self {
        Self {
            dt_s: 0.1,
            steps: 2000,
            speed_min_mps: 2.0,
            speed_max_mps: 15.0,
            steering_max_rad: 0.3,
            steering_step_rad: 0.05,
            accel_max_mps2: 2.0,
            seed: 1,
        }
    }
}

/// Measured one-step residuals of Eq. (1) against the bundled plant.
#[derive(Debug, Clone, PartialEq)]
pub struct ResidualStats {
    /// Residuals `[e_x, e_y, e_θ, e_v, e_δ]`, position in the body frame, one per step.
    pub residuals: Vec<[f64; NX]>,
    pub dt_s: f64,
}

impl ResidualStats {
    /// The `q`-quantile (`0 < q ≤ 1`, nearest rank) of `|e_i|` per state, with the position
    /// entries both the quantile of `hypot(e_x, e_y)`.
    pub fn quantile_half_widths(&self, q: f64) -> Result<[f64; NX], TubeError> {
        if !(q > 0.0 && q <= 1.0) {
            return Err(invalid("quantile", format!("{q} is not in (0, 1]")));
        }
        if self.residuals.is_empty() {
            return Err(invalid("residuals", "none measured"));
        }
        let pick = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
            v[rank - 1]
        };
        let planar = pick(self.residuals.iter().map(|e| e[0].hypot(e[1])).collect());
        let mut out = [planar, planar, 0.0, 0.0, 0.0];
        for (i, o) in out.iter_mut().enumerate().skip(2) {
            *o = pick(self.residuals.iter().map(|e| e[i].abs()).collect());
        }
        Ok(out)
    }

    /// `W`: the box of [`Self::quantile_half_widths`] about 0, every half-width at least
    /// `floor` (so that `0` is interior, which Algorithm 1 needs).
    pub fn disturbance_set(&self, q: f64, floor: f64) -> Result<Zonotope, TubeError> {
        let hw = self.quantile_half_widths(q)?;
        let hw: Vec<f64> = hw.iter().map(|h| h.max(floor)).collect();
        Ok(Zonotope::from_box(&[0.0; NX], &hw)?)
    }
}

/// Drive the bundled plant with random smooth commands and record the one-step residuals of
/// the guard's model (module docs).
pub fn measure_one_step_residuals(
    vehicle: &VehicleParams,
    kin: &KinematicParams,
    ex: &ResidualExcitation,
) -> Result<ResidualStats, TubeError> {
    if !(ex.dt_s.is_finite() && ex.dt_s > 0.0) {
        return Err(invalid("dt_s", format!("{} is not > 0", ex.dt_s)));
    }
    if !(ex.speed_min_mps >= 0.0 && ex.speed_max_mps > ex.speed_min_mps) {
        return Err(invalid(
            "speed band",
            "need 0 <= speed_min_mps < speed_max_mps",
        ));
    }
    let mut plant = Plant::new(
        *vehicle,
        PlantConfig::default(),
        InitialState {
            speed_mps: 0.5 * (ex.speed_min_mps + ex.speed_max_mps),
            ..InitialState::default()
        },
    )
    .map_err(|e| TubeError::Plant(e.to_string()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(ex.seed);
    let mut steer = 0.0_f64;
    let mut residuals = Vec::with_capacity(ex.steps);
    for _ in 0..ex.steps {
        let before = plant.state();
        steer = (steer + rng.random_range(-ex.steering_step_rad..=ex.steering_step_rad))
            .clamp(-ex.steering_max_rad, ex.steering_max_rad);
        let mut accel = rng.random_range(-ex.accel_max_mps2..=ex.accel_max_mps2);
        if before.speed_mps < ex.speed_min_mps {
            accel = accel.abs();
        } else if before.speed_mps > ex.speed_max_mps {
            accel = -accel.abs();
        }
        plant
            .send_command(steer, accel)
            .map_err(|e| TubeError::Plant(e.to_string()))?;
        plant
            .advance(ex.dt_s)
            .map_err(|e| TubeError::Plant(e.to_string()))?;
        let after = plant.state();
        let x0 = state_vector(&before.kinematic_state());
        let x1 = state_vector(&after.kinematic_state());
        let pred = step(kin, &x0, &DVector::from_vec(vec![accel, steer]), ex.dt_s);
        let d = x1 - pred;
        let (s, c) = before.yaw_rad.sin_cos();
        residuals.push([
            c * d[0] + s * d[1],
            -s * d[0] + c * d[1],
            wrap_angle_rad(d[2]),
            d[3],
            d[4],
        ]);
    }
    Ok(ResidualStats {
        residuals,
        dt_s: ex.dt_s,
    })
}

/// Settings of the tube table.
#[derive(Debug, Clone, PartialEq)]
pub struct TubeParams {
    /// Model step `Δt`, s.
    pub dt_s: f64,
    /// LQR state weight (diagonal); the two position weights must be equal (rotation
    /// invariance).
    pub q_diag: [f64; NX],
    /// LQR input weight (diagonal), `[a, δ]`.
    pub r_diag: [f64; NU],
    /// Rakovic accuracy `ε`.
    pub epsilon: f64,
    /// Least number of terms of `Z` (`≥ N`, so the delay term is covered up to the horizon).
    pub min_terms: usize,
    /// Speed grid, m/s, increasing, all `> 0`.
    pub speeds_mps: Vec<f64>,
    /// Steering grid, rad, increasing.
    pub steerings_rad: Vec<f64>,
}

impl Default for TubeParams {
    /// The authors' weights (`Q = I`, `R = 0.1 I`), ε = 1e-2, `N = 20`, speeds 1-15 m/s and
    /// steering ±0.3 rad.
    fn default() -> Self {
        Self {
            dt_s: 0.1,
            q_diag: [1.0; NX],
            r_diag: [0.1; NU],
            epsilon: 1e-2,
            min_terms: 20,
            speeds_mps: vec![1.0, 2.5, 5.0, 7.5, 10.0, 15.0],
            steerings_rad: vec![-0.3, -0.15, 0.0, 0.15, 0.3],
        }
    }
}

/// One node of the table, in the body frame (heading 0).
#[derive(Debug, Clone, PartialEq)]
pub struct TubeNode {
    pub v_mps: f64,
    pub delta_rad: f64,
    pub lqr: Lqr,
    pub rpi: MinimalRpi,
}

/// Gains and invariant sets over the speed × steering grid (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct TubeTable {
    params: TubeParams,
    w: Zonotope,
    /// Row-major: `nodes[i * steerings + j]` is `(speeds[i], steerings[j])`.
    nodes: Vec<TubeNode>,
}

fn increasing(field: &'static str, v: &[f64]) -> Result<(), TubeError> {
    if v.is_empty() || v.iter().any(|x| !x.is_finite()) || v.windows(2).any(|w| w[1] <= w[0]) {
        return Err(invalid(
            field,
            "must be non-empty, finite and strictly increasing",
        ));
    }
    Ok(())
}

/// The cell `[g_i, g_{i+1}]` containing `x` as the two indices (one index twice on a node or
/// outside the grid, where the query is clamped to the border).
fn cell(grid: &[f64], x: f64) -> (usize, usize) {
    let n = grid.len();
    if x <= grid[0] {
        return (0, 0);
    }
    if x >= grid[n - 1] {
        return (n - 1, n - 1);
    }
    let k = grid.partition_point(|&g| g < x);
    if grid[k] == x {
        (k, k)
    } else {
        (k - 1, k)
    }
}

impl TubeTable {
    /// Linearise, solve the LQR and compute `Z` at every node.
    pub fn build(
        kin: &KinematicParams,
        w: &Zonotope,
        params: TubeParams,
    ) -> Result<Self, TubeError> {
        if w.dim() != NX {
            return Err(invalid("w", format!("dimension {} (need {NX})", w.dim())));
        }
        if !(params.dt_s.is_finite() && params.dt_s > 0.0) {
            return Err(invalid("dt_s", format!("{} is not > 0", params.dt_s)));
        }
        if params.q_diag[0] != params.q_diag[1] {
            return Err(invalid(
                "q_diag",
                "the two position weights must be equal (heading enters as a rotation)",
            ));
        }
        if params.q_diag.iter().any(|q| q.is_nan() || *q < 0.0)
            || params.r_diag.iter().any(|r| r.is_nan() || *r <= 0.0)
        {
            return Err(invalid("q_diag/r_diag", "need Q >= 0 and R > 0"));
        }
        increasing("speeds_mps", &params.speeds_mps)?;
        increasing("steerings_rad", &params.steerings_rad)?;
        if params.speeds_mps[0] <= 0.0 {
            return Err(invalid(
                "speeds_mps",
                "must be > 0 (at standstill the lateral position is not controllable)",
            ));
        }
        let q = DMatrix::from_diagonal(&DVector::from_column_slice(&params.q_diag));
        let r = DMatrix::from_diagonal(&DVector::from_column_slice(&params.r_diag));
        let mut nodes = Vec::new();
        for &v in &params.speeds_mps {
            for &d in &params.steerings_rad {
                let x = DVector::from_vec(vec![0.0, 0.0, 0.0, v, d]);
                let u = DVector::from_vec(vec![0.0, d]);
                let (a, b) = jacobians(kin, &x, &u, params.dt_s);
                let lqr = solve_dare(&a, &b, &q, &r).map_err(|source| TubeError::Lqr {
                    v_mps: v,
                    delta_rad: d,
                    source,
                })?;
                let rpi = MinimalRpi::compute(&lqr.a_k, w, params.epsilon, params.min_terms, 2000)
                    .map_err(|source| TubeError::Set {
                        v_mps: v,
                        delta_rad: d,
                        source,
                    })?;
                nodes.push(TubeNode {
                    v_mps: v,
                    delta_rad: d,
                    lqr,
                    rpi,
                });
            }
        }
        Ok(Self {
            params,
            w: w.clone(),
            nodes,
        })
    }

    pub fn params(&self) -> &TubeParams {
        &self.params
    }

    pub fn disturbance(&self) -> &Zonotope {
        &self.w
    }

    pub fn nodes(&self) -> &[TubeNode] {
        &self.nodes
    }

    fn node(&self, i: usize, j: usize) -> &TubeNode {
        &self.nodes[i * self.params.steerings_rad.len() + j]
    }

    /// The (up to four) corner nodes of the cell containing `(v, δ)` (clamped to the grid).
    pub fn cell_nodes(&self, v_mps: f64, delta_rad: f64) -> Vec<&TubeNode> {
        let (i0, i1) = cell(&self.params.speeds_mps, v_mps);
        let (j0, j1) = cell(&self.params.steerings_rad, delta_rad);
        let mut out = Vec::with_capacity(4);
        for i in [i0, i1] {
            for j in [j0, j1] {
                let n = self.node(i, j);
                if !out.iter().any(|m: &&TubeNode| std::ptr::eq(*m, n)) {
                    out.push(n);
                }
            }
        }
        out
    }

    /// The node nearest to `(v, δ)` (grid-normalised distance): its gain is the one applied.
    pub fn nearest(&self, v_mps: f64, delta_rad: f64) -> &TubeNode {
        let sv = self.params.speeds_mps.last().unwrap() - self.params.speeds_mps[0];
        let sd = self.params.steerings_rad.last().unwrap() - self.params.steerings_rad[0];
        let norm = |x: f64, s: f64| if s > 0.0 { x / s } else { x };
        self.nodes
            .iter()
            .min_by(|a, b| {
                let da = norm(a.v_mps - v_mps, sv).hypot(norm(a.delta_rad - delta_rad, sd));
                let db = norm(b.v_mps - v_mps, sv).hypot(norm(b.delta_rad - delta_rad, sd));
                da.total_cmp(&db)
            })
            .expect("the grids are non-empty")
    }

    /// The tube of the nearest node at heading `θ`: `R̃(θ) Z(0)`.
    pub fn tube_at(&self, yaw_rad: f64, v_mps: f64, delta_rad: f64) -> Result<Zonotope, TubeError> {
        Ok(self
            .nearest(v_mps, delta_rad)
            .rpi
            .set
            .linear_map(&heading_rotation(yaw_rad))?)
    }

    /// The gain of the nearest node at heading `θ`: `K(θ) = K(0) R̃(θ)ᵀ`.
    pub fn gain_at(&self, yaw_rad: f64, v_mps: f64, delta_rad: f64) -> DMatrix<f64> {
        &self.nearest(v_mps, delta_rad).lqr.k * heading_rotation(yaw_rad).transpose()
    }

    /// `max over the cell's corners of h_{R̃(θ) Z}(d)`: the support of the convex hull of the
    /// corners' tubes at heading `θ`, for tightening a state constraint with normal `d`.
    pub fn cell_support(&self, yaw_rad: f64, v_mps: f64, delta_rad: f64, d: &DVector<f64>) -> f64 {
        let body = heading_rotation(yaw_rad).transpose() * d;
        self.cell_nodes(v_mps, delta_rad)
            .iter()
            .map(|n| n.rpi.set.support(&body))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// `max over the cell's corners of h_{K Z}(±e_j)` per input (heading-invariant, since
    /// `K(θ) Z(θ) = K(0) Z(0)`): `(upper, lower)` amounts to take off `u_max` and add to `u_min`.
    pub fn cell_input_support(&self, v_mps: f64, delta_rad: f64) -> ([f64; NU], [f64; NU]) {
        let mut up = [f64::NEG_INFINITY; NU];
        let mut lo = [f64::NEG_INFINITY; NU];
        for n in self.cell_nodes(v_mps, delta_rad) {
            for j in 0..NU {
                let kt = n.lqr.k.row(j).transpose();
                up[j] = up[j].max(n.rpi.set.support(&kt));
                lo[j] = lo[j].max(n.rpi.set.support(&(-kt)));
            }
        }
        (up, lo)
    }
}

/// `X ⊖ Z` for `X = {x : a_iᵀ x ≤ b_i}` (rows of `a`): the offsets `b_i - h_Z(a_i)`. Whether
/// the result is empty is the caller's question (an LP in general); this refuses only
/// mismatched or non-finite data.
pub fn tighten_halfspaces(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    z: &Zonotope,
) -> Result<DVector<f64>, TubeError> {
    if a.ncols() != z.dim() || a.nrows() != b.len() {
        return Err(invalid("halfspaces", "dimension mismatch"));
    }
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(invalid("halfspaces", "non-finite entry"));
    }
    Ok(DVector::from_fn(b.len(), |i, _| {
        b[i] - z.support(&a.row(i).transpose())
    }))
}

/// `[lo, hi] ⊖ S` per coordinate, with `S`'s supports `up_j = h_S(e_j)`, `down_j = h_S(-e_j)`:
/// `[lo_j + down_j, hi_j - up_j]`; an empty interval is an error naming `field`.
pub fn tighten_box(
    field: &'static str,
    lo: &[f64],
    hi: &[f64],
    up: &[f64],
    down: &[f64],
) -> Result<(Vec<f64>, Vec<f64>), TubeError> {
    let mut l = Vec::with_capacity(lo.len());
    let mut h = Vec::with_capacity(hi.len());
    for j in 0..lo.len() {
        let (nl, nh) = (lo[j] + down[j], hi[j] - up[j]);
        if nl.is_nan() || nh.is_nan() || nl > nh {
            return Err(TubeError::Empty {
                field,
                bound: hi[j] - lo[j],
                support: up[j] + down[j],
            });
        }
        l.push(nl);
        h.push(nh);
    }
    Ok((l, h))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan_a::invariant_set::invariance_margin;
    use crate::plan_a::linear_model::jacobians;

    fn unit_dirs(n: usize, count: usize, seed: u64) -> Vec<DVector<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..count)
            .map(|_| DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0)).normalize())
            .collect()
    }

    fn prius_w() -> (ResidualStats, Zonotope) {
        let vehicle = VehicleParams::prius();
        let stats = measure_one_step_residuals(
            &vehicle,
            &vehicle.kinematic_params(),
            &ResidualExcitation::default(),
        )
        .unwrap();
        let w = stats.disturbance_set(0.99, 1e-6).unwrap();
        (stats, w)
    }

    #[test]
    fn residual_box_covers_its_percentile_and_the_kinematic_plant_is_closer() {
        let (stats, w) = prius_w();
        let hw = stats.quantile_half_widths(0.99).unwrap();
        eprintln!("prius p99 |e| (x/y planar, yaw, v, delta): {hw:?}");
        eprintln!("prius p50: {:?}", stats.quantile_half_widths(0.5).unwrap());
        eprintln!("prius max: {:?}", stats.quantile_half_widths(1.0).unwrap());
        assert_eq!(stats.residuals.len(), 2000);
        // At least 99% of the residuals lie in W per coordinate (nearest-rank quantile).
        for i in 0..NX {
            let inside = stats
                .residuals
                .iter()
                .filter(|e| {
                    let v = if i < 2 { e[0].hypot(e[1]) } else { e[i].abs() };
                    v <= w.support_axis(i, 1.0)
                })
                .count();
            assert!(inside >= 1980, "state {i}: {inside} of 2000");
        }
        // The dynamic plant departs from Eq. (1) (slip, tyres): the planar residual is not
        // negligible; the kinematic preset shares Eq. (1)'s geometry, so its planar residual
        // is smaller.
        let kin_vehicle = VehicleParams::kinematic();
        let kin = measure_one_step_residuals(
            &kin_vehicle,
            &kin_vehicle.kinematic_params(),
            &ResidualExcitation::default(),
        )
        .unwrap()
        .quantile_half_widths(0.99)
        .unwrap();
        eprintln!("kinematic p99: {kin:?}");
        assert!(hw[0] > 1e-4, "prius planar p99 {}", hw[0]);
        assert!(kin[0] < hw[0], "kinematic {} vs prius {}", kin[0], hw[0]);
    }

    #[test]
    fn table_nodes_are_stable_and_invariant_and_heading_is_a_rotation() {
        let (_, w) = prius_w();
        let kin = VehicleParams::prius().kinematic_params();
        let table = TubeTable::build(&kin, &w, TubeParams::default()).unwrap();
        let dirs = unit_dirs(NX, 300, 5);
        for n in table.nodes() {
            assert!(n.lqr.spectral_radius < 1.0);
            assert!(n.rpi.terms >= 20);
            for c in &dirs {
                assert!(n.rpi.invariance_margin(c) >= -1e-12);
            }
        }
        let n = table.nearest(5.0, 0.0);
        let hw = n.rpi.set.interval_half_widths();
        eprintln!(
            "node v 5 delta 0: s {} alpha {:.4} rho {:.4} Z half-widths {:?}",
            n.rpi.terms,
            n.rpi.alpha,
            n.lqr.spectral_radius,
            hw.as_slice()
        );
        // Heading: the LQR at heading θ has gain K(0) R̃ᵀ, and R̃ Z(0) is invariant for its
        // closed loop with the rotated W (which contains the disc the residuals lie in).
        let q = DMatrix::identity(NX, NX);
        let r = DMatrix::identity(NU, NU) * 0.1;
        for yaw in [0.7, -2.0, 3.1] {
            let x = DVector::from_vec(vec![3.0, -1.0, yaw, 5.0, 0.0]);
            let u = DVector::from_vec(vec![0.0, 0.0]);
            let (a, b) = jacobians(&kin, &x, &u, 0.1);
            let lqr = solve_dare(&a, &b, &q, &r).unwrap();
            assert!((&lqr.k - table.gain_at(yaw, 5.0, 0.0)).norm() < 1e-5 * lqr.k.norm());
            let z = table.tube_at(yaw, 5.0, 0.0).unwrap();
            let w_rot = w.linear_map(&heading_rotation(yaw)).unwrap();
            for c in &dirs {
                assert!(invariance_margin(&z, &lqr.a_k, &w_rot, c) >= -1e-8);
            }
        }
    }

    #[test]
    fn cell_supports_cover_sampled_parameters_inside_the_cell() {
        // The documented approximation: between nodes the tube is bounded by the largest
        // corner support. Sample parameters inside cells and compare their own tube's axis
        // supports and input tightening with the cell's.
        let (_, w) = prius_w();
        let kin = VehicleParams::prius().kinematic_params();
        let params = TubeParams::default();
        let table = TubeTable::build(&kin, &w, params.clone()).unwrap();
        let q = DMatrix::from_diagonal(&DVector::from_column_slice(&params.q_diag));
        let r = DMatrix::from_diagonal(&DVector::from_column_slice(&params.r_diag));
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut worst_ratio: f64 = 0.0;
        for _ in 0..20 {
            let v = rng.random_range(1.0..15.0);
            let d = rng.random_range(-0.3..0.3);
            let x = DVector::from_vec(vec![0.0, 0.0, 0.0, v, d]);
            let u = DVector::from_vec(vec![0.0, d]);
            let (a, b) = jacobians(&kin, &x, &u, params.dt_s);
            let lqr = solve_dare(&a, &b, &q, &r).unwrap();
            let rpi =
                MinimalRpi::compute(&lqr.a_k, &w, params.epsilon, params.min_terms, 2000).unwrap();
            for i in 0..NX {
                for sign in [1.0, -1.0] {
                    let mut e = DVector::zeros(NX);
                    e[i] = sign;
                    let own = rpi.set.support(&e);
                    let cellv = table.cell_support(0.0, v, d, &e);
                    worst_ratio = worst_ratio.max(own / cellv);
                }
            }
        }
        eprintln!("worst own/cell axis-support ratio over 20 samples: {worst_ratio:.4}");
        assert!(worst_ratio <= 1.0 + 1e-9, "ratio {worst_ratio}");
    }

    #[test]
    fn tightening_by_support_values_matches_the_closed_form() {
        let z = Zonotope::from_box(&[0.0, 0.0], &[0.1, 0.2]).unwrap();
        // X = {|x| <= 1, |y| <= 2, x + y <= 2}.
        let a =
            DMatrix::from_row_slice(5, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0, 1.0, 1.0]);
        let b = DVector::from_vec(vec![1.0, 1.0, 2.0, 2.0, 2.0]);
        let t = tighten_halfspaces(&a, &b, &z).unwrap();
        let expect = [0.9, 0.9, 1.8, 1.8, 1.7];
        for (ti, ei) in t.iter().zip(expect) {
            assert!((ti - ei).abs() < 1e-12);
        }
        let (lo, hi) =
            tighten_box("u", &[-4.0, -0.6], &[3.0, 0.6], &[0.5, 0.1], &[0.25, 0.1]).unwrap();
        assert_eq!(lo, vec![-3.75, -0.5]);
        assert_eq!(hi, vec![2.5, 0.5]);
        let e = tighten_box("u", &[-0.1], &[0.1], &[0.15], &[0.1]).unwrap_err();
        assert!(e.to_string().contains('u'), "{e}");
    }

    #[test]
    fn bad_table_parameters_are_refused_by_field() {
        let w = Zonotope::from_box(&[0.0; NX], &[0.01; NX]).unwrap();
        let kin = KinematicParams::default();
        let p = TubeParams {
            speeds_mps: vec![0.0, 1.0],
            ..TubeParams::default()
        };
        let e = TubeTable::build(&kin, &w, p).unwrap_err();
        assert!(e.to_string().contains("speeds_mps"), "{e}");
        let mut p = TubeParams::default();
        p.q_diag[1] = 2.0;
        let e = TubeTable::build(&kin, &w, p).unwrap_err();
        assert!(e.to_string().contains("q_diag"), "{e}");
        let p = TubeParams {
            steerings_rad: vec![0.1, 0.0],
            ..TubeParams::default()
        };
        let e = TubeTable::build(&kin, &w, p).unwrap_err();
        assert!(e.to_string().contains("steerings_rad"), "{e}");
        assert_eq!(cell(&[1.0, 2.0, 4.0], 3.0), (1, 2));
        assert_eq!(cell(&[1.0, 2.0, 4.0], 2.0), (1, 1));
        assert_eq!(cell(&[1.0, 2.0, 4.0], 9.0), (2, 2));
        assert_eq!(cell(&[1.0, 2.0, 4.0], -9.0), (0, 0));
    }
}
