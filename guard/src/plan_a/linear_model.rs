//! The LTV model of the tube MPC: Eq. (1) (kinematic bicycle with the steering-lag state)
//! linearised about a state and input, `x⁺ ≈ f(x̄, ū) + A (x - x̄) + B (u - ū)`.
//!
//! State `x = [p_x, p_y, θ, v, δ_a]`, input `u = [a, δ]` (the paper's order). The Jacobians are
//! central differences of [`plant::kinematic::step_with_lag`], the guard's prediction model, so
//! the linearisation is of exactly the function the rest of the guard integrates (including
//! the exact lag of the corrected Eq. 1e and the `sinc` form at zero curvature). Steps of
//! `1e-6` in each coordinate give Jacobians accurate to about `1e-9` (the model is smooth for
//! `v > 0`; at `v = 0` the standstill clamp makes it one-sided, and the tube table starts at a
//! positive speed).
//!
//! # Heading enters as a rotation
//!
//! The model is equivariant under rotating the plane: with `R̃(φ) = blockdiag(R(φ), I₃)`,
//! `f(R̃x + φ e_θ, u) = R̃ f(x, u) + φ e_θ`, so `A(θ) = R̃(θ) A(0) R̃(θ)ᵀ` and
//! `B(θ) = R̃(θ) B(0)`. With a rotation-invariant position weight the LQR gain is
//! `K(θ) = K(0) R̃(θ)ᵀ` and the tube is `R̃(θ) Z(0)` (see [`super::tube`]).

use nalgebra::{DMatrix, DVector, Matrix2};
use plant::kinematic::{step_with_lag, KinematicParams, KinematicState};

/// State dimension of Eq. (1).
pub const NX: usize = 5;
/// Input dimension of Eq. (1).
pub const NU: usize = 2;

/// Finite-difference step for the Jacobians.
const FD_STEP: f64 = 1e-6;

/// `[p_x, p_y, θ, v, δ_a]` as a vector.
pub fn state_vector(s: &KinematicState) -> DVector<f64> {
    DVector::from_vec(vec![s.x_m, s.y_m, s.yaw_rad, s.v_mps, s.delta_a_rad])
}

/// The state of a vector `[p_x, p_y, θ, v, δ_a]` (panics on a wrong length: a programming
/// error).
pub fn state_of(x: &DVector<f64>) -> KinematicState {
    assert_eq!(x.len(), NX, "state dimension");
    KinematicState {
        x_m: x[0],
        y_m: x[1],
        yaw_rad: x[2],
        v_mps: x[3],
        delta_a_rad: x[4],
    }
}

/// One step of Eq. (1) in vector form, input `u = [a, δ]`.
pub fn step(p: &KinematicParams, x: &DVector<f64>, u: &DVector<f64>, dt_s: f64) -> DVector<f64> {
    state_vector(&step_with_lag(p, &state_of(x), u[1], u[0], dt_s))
}

/// Discrete Jacobians `(A, B)` of [`step`] at `(x, u)`.
pub fn jacobians(
    p: &KinematicParams,
    x: &DVector<f64>,
    u: &DVector<f64>,
    dt_s: f64,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let mut a = DMatrix::zeros(NX, NX);
    let mut b = DMatrix::zeros(NX, NU);
    for j in 0..NX {
        let mut hi = x.clone();
        let mut lo = x.clone();
        hi[j] += FD_STEP;
        lo[j] -= FD_STEP;
        let col = (step(p, &hi, u, dt_s) - step(p, &lo, u, dt_s)) / (2.0 * FD_STEP);
        a.set_column(j, &col);
    }
    for j in 0..NU {
        let mut hi = u.clone();
        let mut lo = u.clone();
        hi[j] += FD_STEP;
        lo[j] -= FD_STEP;
        let col = (step(p, x, &hi, dt_s) - step(p, x, &lo, dt_s)) / (2.0 * FD_STEP);
        b.set_column(j, &col);
    }
    (a, b)
}

/// `R̃(θ) = blockdiag(R(θ), I₃)`: rotates the position block, leaves `θ, v, δ_a`.
pub fn heading_rotation(yaw_rad: f64) -> DMatrix<f64> {
    let mut r = DMatrix::identity(NX, NX);
    let rot = Matrix2::new(yaw_rad.cos(), -yaw_rad.sin(), yaw_rad.sin(), yaw_rad.cos());
    r.view_mut((0, 0), (2, 2)).copy_from(&rot);
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn params() -> KinematicParams {
        KinematicParams::default()
    }

    proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x11a3),
            ..ProptestConfig::default()
        })]
        #[test]
        fn jacobians_predict_small_perturbations(
            yaw in -3.0..3.0f64, v in 0.5..20.0f64, da in -0.5..0.5f64,
            a in -3.0..3.0f64, d in -0.5..0.5f64,
            dx in proptest::collection::vec(-1e-3..1e-3f64, NX),
            du in proptest::collection::vec(-1e-3..1e-3f64, NU),
        ) {
            let p = params();
            let x = DVector::from_vec(vec![1.0, -2.0, yaw, v, da]);
            let u = DVector::from_vec(vec![a, d]);
            let (ja, jb) = jacobians(&p, &x, &u, 0.1);
            let dx = DVector::from_vec(dx);
            let du = DVector::from_vec(du);
            let exact = step(&p, &(&x + &dx), &(&u + &du), 0.1) - step(&p, &x, &u, 0.1);
            let lin = &ja * &dx + &jb * &du;
            // Second-order remainder: |dx|² scale 1e-6 times the curvature of f.
            prop_assert!((exact - lin).norm() < 1e-5, "{}", (step(&p, &(&x + &dx), &(&u + &du), 0.1) - step(&p, &x, &u, 0.1) - &ja * &dx - &jb * &du).norm());
        }

        #[test]
        fn heading_enters_as_a_rotation(
            yaw in -3.0..3.0f64, v in 0.5..20.0f64, da in -0.5..0.5f64, d in -0.5..0.5f64,
        ) {
            let p = params();
            let u = DVector::from_vec(vec![0.5, d]);
            let x0 = DVector::from_vec(vec![0.0, 0.0, 0.0, v, da]);
            let xt = DVector::from_vec(vec![0.0, 0.0, yaw, v, da]);
            let (a0, b0) = jacobians(&p, &x0, &u, 0.1);
            let (at, bt) = jacobians(&p, &xt, &u, 0.1);
            let r = heading_rotation(yaw);
            prop_assert!((&at - &r * &a0 * r.transpose()).norm() < 1e-7);
            prop_assert!((&bt - &r * &b0).norm() < 1e-7);
        }
    }

    #[test]
    fn straight_driving_jacobian_matches_the_hand_derivation() {
        // At θ = 0, δ_a = 0, a = 0: p_x⁺ = p_x + v dt, p_y⁺ = p_y + v dt θ (first order),
        // θ⁺ = θ + v dt δ_a / L, δ_a⁺ = δ - (δ - δ_a) e^{-K dt}.
        let p = params();
        let (dt, v) = (0.1, 4.0);
        let x = DVector::from_vec(vec![0.0, 0.0, 0.0, v, 0.0]);
        let u = DVector::from_vec(vec![0.0, 0.0]);
        let (a, b) = jacobians(&p, &x, &u, dt);
        let e = (-p.k_delta_per_s * dt).exp();
        assert!((a[(0, 3)] - dt).abs() < 1e-8);
        assert!((a[(1, 2)] - v * dt).abs() < 1e-8);
        assert!((a[(2, 4)] - v * dt / p.wheelbase_m).abs() < 1e-8);
        assert!((a[(4, 4)] - e).abs() < 1e-8);
        assert!((b[(4, 1)] - (1.0 - e)).abs() < 1e-8);
        assert!((b[(3, 0)] - dt).abs() < 1e-8);
        assert!((b[(0, 0)] - 0.5 * dt * dt).abs() < 1e-8);
    }
}
