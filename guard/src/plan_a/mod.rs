//! Plan A: the paper's delay-aware robust tube MPC (Eqs. 1-3, Theorem 1), as library modules.
//!
//! - [`zonotope`]: the set representation (support function, linear map, Minkowski sum).
//! - [`invariant_set`]: the tube `Z` by Rakovic et al. (2005) Algorithm 1, the delay term
//!   `F_s` of Eq. (3), the authors' truncated sum as a baseline.
//! - [`lqr`]: the tube's feedback gain `K` by the discrete Riccati equation, `ρ(A + BK) < 1`.
//!
//! Design notes and the departures from the paper and from the authors' code are collected in
//! `docs/plan_a.md`.

pub mod invariant_set;
pub mod lqr;
pub mod zonotope;
