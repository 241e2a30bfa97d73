//! Plan A: the paper's delay-aware robust tube MPC (Eqs. 1-3, Theorem 1), as library modules.
//!
//! - [`zonotope`]: the set representation (support function, linear map, Minkowski sum).
//! - [`lqr`]: the tube's feedback gain `K` by the discrete Riccati equation, `ρ(A + BK) < 1`.
//! - [`invariant_set`]: the tube `Z` by Rakovic et al. (2005) Algorithm 1, the delay term
//!   `F_s` of Eq. (3), the authors' truncated sum as a baseline.
//! - [`linear_model`]: Eq. (1) with the steering-lag state, linearised; heading as a rotation.
//! - [`tube`]: `W` from measured residuals, the tube table over speed and steering, and the
//!   tightening `X ⊖ Z`, `U ⊖ K Z`.
//! - [`mpc`]: the nominal MPC of Eq. (2) as a clarabel QP over the LTV model, tightened.
//! - [`polygon`]: convex polygons (hull, Minkowski sum, clipping, separating axes).
//! - [`mvie`]: the maximum-volume inscribed ellipse of a 2D polygon as an SOCP (clarabel).
//! - [`iris`]: IRIS free-space regions (Deits and Tedrake 2015) with inflated obstacles.
//! - [`reference`]: the reference path (track centre line or a path CSV) with its speed
//!   profile, and the obstacle input ([`reference::ObstacleSource`]).
//! - [`planner`]: Plan A as a [`crate::planner::Planner`] of the guard core (`plan = "a"`).
//!
//! Design notes and the departures from the paper and from the authors' code are collected in
//! `docs/plan_a.md`.

pub mod invariant_set;
pub mod iris;
pub mod linear_model;
pub mod lqr;
pub mod mpc;
pub mod mvie;
pub mod planner;
pub mod polygon;
pub mod reference;
pub mod tube;
pub mod zonotope;
