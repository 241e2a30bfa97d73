//! The tube's feedback gain: infinite-horizon discrete LQR by the Riccati equation.
//!
//! The tube MPC (paper, Eq. 2) applies `u = ū + K (x - x̄)` and needs `A_K = A + B K` stable
//! (Schur) for a bounded disturbance-invariant set `Z` to exist. The paper does not say how `K`
//! is chosen; the authors' `inv_set_calc.py` iterates the Riccati recursion 150 times. Here the
//! discrete algebraic Riccati equation (DARE)
//!
//! ```text
//! P = Q + AᵀPA - AᵀPB (R + BᵀPB)⁻¹ BᵀPA,     K = -(R + BᵀPB)⁻¹ BᵀPA
//! ```
//!
//! is solved by the structure-preserving doubling algorithm (Chu, Fan, Lin 2005), which
//! converges quadratically: with `A₀ = A`, `G₀ = B R⁻¹ Bᵀ`, `H₀ = Q` and `W = (I + G H)⁻¹`,
//!
//! ```text
//! A⁺ = A W A,    G⁺ = G + A W G Aᵀ,    H⁺ = H + Aᵀ H W A,     H → P.
//! ```
//!
//! The doubling result is refined by Newton-Kleinman steps (exact Stein solves), which restore
//! the digits doubling loses on ill-conditioned pairs. The result is accepted only if the DARE residual is small relative to `P` and the
//! closed-loop spectral radius `ρ(A_K)` (eigenvalues by nalgebra's real Schur form) is below 1.

use nalgebra::{DMatrix, DVector};

/// Why no stabilising gain was returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LqrError {
    #[error("LQR {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error(
        "Riccati doubling did not converge in {iterations} iterations (relative step {step:e})"
    )]
    NotConverged { iterations: usize, step: f64 },
    #[error(
        "DARE residual {residual:e} relative to |P| too large (pair not stabilisable/detectable?)"
    )]
    Residual { residual: f64 },
    #[error("closed loop not stable: spectral radius {rho}")]
    Unstable { rho: f64 },
}

/// A solved LQR: the Riccati solution, the gain (`u = K x`) and the closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Lqr {
    /// Stabilising DARE solution `P` (symmetric, positive semidefinite).
    pub p: DMatrix<f64>,
    /// Gain `K` (`m × n`), sign convention `u = K x`, so `A_K = A + B K`.
    pub k: DMatrix<f64>,
    /// `A_K = A + B K`.
    pub a_k: DMatrix<f64>,
    /// `ρ(A_K) < 1`.
    pub spectral_radius: f64,
    /// DARE residual `‖Q + AᵀPA - AᵀPB(R+BᵀPB)⁻¹BᵀPA - P‖_F` over [`dare_scale`].
    pub relative_residual: f64,
    /// Doubling iterations used.
    pub iterations: usize,
}

/// Maximum doubling steps: each squares the convergence factor, so 60 is far beyond any
/// stabilisable pair with `ρ` not within 1e-15 of 1.
const MAX_DOUBLING: usize = 60;

/// Solve the DARE for `(A, B, Q, R)` and return the stabilising gain. `Q` symmetric PSD,
/// `R` symmetric positive definite.
pub fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Lqr, LqrError> {
    let n = a.nrows();
    let check = |field: &'static str, m: &DMatrix<f64>, rows: usize, cols: usize| {
        if m.nrows() != rows || m.ncols() != cols {
            return Err(LqrError::Invalid {
                field,
                why: format!("{}x{}, expected {rows}x{cols}", m.nrows(), m.ncols()),
            });
        }
        if m.iter().any(|v| !v.is_finite()) {
            return Err(LqrError::Invalid {
                field,
                why: "non-finite entry".into(),
            });
        }
        Ok(())
    };
    if n == 0 {
        return Err(LqrError::Invalid {
            field: "a",
            why: "dimension 0".into(),
        });
    }
    let m = b.ncols();
    check("a", a, n, n)?;
    check("b", b, n, m)?;
    check("q", q, n, n)?;
    check("r", r, m, m)?;
    let r_inv = r.clone().try_inverse().ok_or(LqrError::Invalid {
        field: "r",
        why: "singular".into(),
    })?;
    let eye = DMatrix::<f64>::identity(n, n);
    let mut ak = a.clone();
    let mut gk = b * &r_inv * b.transpose();
    let mut hk = q.clone();
    let mut iterations = 0;
    loop {
        if iterations >= MAX_DOUBLING {
            return Err(LqrError::NotConverged {
                iterations,
                step: f64::NAN,
            });
        }
        iterations += 1;
        let w = (&eye + &gk * &hk)
            .try_inverse()
            .ok_or(LqrError::NotConverged {
                iterations,
                step: f64::INFINITY,
            })?;
        let awa = &ak * &w;
        let a_next = &awa * &ak;
        let g_next = &gk + &awa * &gk * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &w * &ak;
        let step = (&h_next - &hk).norm() / h_next.norm().max(1.0);
        ak = a_next;
        gk = (&g_next + g_next.transpose()) * 0.5;
        hk = (&h_next + h_next.transpose()) * 0.5;
        if !step.is_finite() {
            return Err(LqrError::NotConverged { iterations, step });
        }
        if step < 1e-14 {
            break;
        }
    }
    let p = newton_polish(a, b, q, r, hk);
    let s = r + b.transpose() * &p * b;
    let s_inv = s.try_inverse().ok_or(LqrError::Invalid {
        field: "r",
        why: "R + BᵀPB singular".into(),
    })?;
    let k = -(&s_inv * b.transpose() * &p * a);
    let relative_residual = dare_residual(a, b, q, r, &p) / dare_scale(a, q, &p);
    if relative_residual.is_nan() || relative_residual >= 1e-8 {
        return Err(LqrError::Residual {
            residual: relative_residual,
        });
    }
    let a_k = a + b * &k;
    let spectral_radius = spectral_radius(&a_k);
    if spectral_radius.is_nan() || spectral_radius >= 1.0 {
        return Err(LqrError::Unstable {
            rho: spectral_radius,
        });
    }
    Ok(Lqr {
        p,
        k,
        a_k,
        spectral_radius,
        relative_residual,
        iterations,
    })
}

/// Newton-Kleinman refinement of a DARE solution: with `K` from `P`, solve the Stein equation
/// `P = A_KᵀPA_K + Q + KᵀRK` exactly (Kronecker form, `n² × n²`, fine for the tube's `n = 5`)
/// and repeat while the residual falls. Doubling is fast but loses digits when `I + GH` is
/// ill-conditioned; Newton's quadratic convergence restores them. Returns the best `P` seen.
fn newton_polish(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p0: DMatrix<f64>,
) -> DMatrix<f64> {
    let n = a.nrows();
    if n > 12 {
        return p0;
    }
    let mut best_res = dare_residual(a, b, q, r, &p0);
    let mut best = p0;
    for _ in 0..6 {
        let Some(s_inv) = (r + b.transpose() * &best * b).try_inverse() else {
            break;
        };
        let k = -(&s_inv * b.transpose() * &best * a);
        let a_k = a + b * &k;
        if spectral_radius(&a_k).is_nan() || spectral_radius(&a_k) >= 1.0 {
            break;
        }
        let rhs = q + k.transpose() * r * &k;
        // vec(A_Kᵀ P A_K) = (A_Kᵀ ⊗ A_Kᵀ) vec(P), column-major vec.
        let kron = a_k.transpose().kronecker(&a_k.transpose());
        let lhs = DMatrix::<f64>::identity(n * n, n * n) - kron;
        let Some(sol) = lhs.lu().solve(&DVector::from_column_slice(rhs.as_slice())) else {
            break;
        };
        let p = DMatrix::from_column_slice(n, n, sol.as_slice());
        let p = (&p + p.transpose()) * 0.5;
        let res = dare_residual(a, b, q, r, &p);
        if res.is_nan() || res >= best_res {
            break;
        }
        best_res = res;
        best = p;
    }
    best
}

/// The size of the DARE's terms, `max(1, ‖Q‖ + ‖AᵀPA‖ + ‖P‖)` (Frobenius): the residual is
/// judged against it, since rounding in the terms is relative to their size, not to `‖P‖`.
pub fn dare_scale(a: &DMatrix<f64>, q: &DMatrix<f64>, p: &DMatrix<f64>) -> f64 {
    (q.norm() + (a.transpose() * p * a).norm() + p.norm()).max(1.0)
}

/// Frobenius norm of the DARE residual `Q + AᵀPA - AᵀPB(R+BᵀPB)⁻¹BᵀPA - P`.
pub fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> f64 {
    let bt_p = b.transpose() * p;
    let s = r + &bt_p * b;
    let Some(s_inv) = s.try_inverse() else {
        return f64::INFINITY;
    };
    let at_p_b = a.transpose() * p * b;
    let res = q + a.transpose() * p * a - &at_p_b * s_inv * at_p_b.transpose() - p;
    res.norm()
}

/// Largest eigenvalue modulus, from the real Schur form (NaN if it does not converge).
pub fn spectral_radius(m: &DMatrix<f64>) -> f64 {
    match m.clone().try_schur(1e-14, 10_000) {
        Some(schur) => schur
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max),
        None => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn scalar(v: f64) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, v)
    }

    /// Scalar DARE `p = q + a²p - a²b²p²/(r + b²p)`, i.e.
    /// `b²p² + (r(1-a²) - qb²)p - qr = 0`, positive root.
    fn scalar_closed_form(a: f64, b: f64, q: f64, r: f64) -> f64 {
        let bb = b * b;
        let lin = r * (1.0 - a * a) - q * bb;
        (-lin + (lin * lin + 4.0 * bb * q * r).sqrt()) / (2.0 * bb)
    }

    proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x11a1),
            ..ProptestConfig::default()
        })]
        #[test]
        fn scalar_riccati_matches_the_closed_form(
            a in -3.0..3.0f64, b in prop_oneof![-2.0..-0.1f64, 0.1..2.0f64],
            q in 0.01..10.0f64, r in 0.01..10.0f64,
        ) {
            let lqr = solve_dare(&scalar(a), &scalar(b), &scalar(q), &scalar(r)).unwrap();
            let p = scalar_closed_form(a, b, q, r);
            prop_assert!((lqr.p[(0, 0)] - p).abs() <= 1e-9 * p.max(1.0), "{} vs {p}", lqr.p[(0, 0)]);
            // k = -abp/(r + b²p) and |a + bk| < 1.
            let k = -a * b * p / (r + b * b * p);
            prop_assert!((lqr.k[(0, 0)] - k).abs() <= 1e-9 * k.abs().max(1.0));
            prop_assert!(lqr.spectral_radius < 1.0);
            prop_assert!(((a + b * k).abs() - lqr.spectral_radius).abs() < 1e-12);
        }

        #[test]
        fn random_systems_satisfy_the_dare_and_are_stabilised(
            (n, m, a, b) in (1usize..=5, 1usize..=2).prop_flat_map(|(n, m)| (
                Just(n), Just(m),
                proptest::collection::vec(-1.5..1.5f64, n * n),
                proptest::collection::vec(-1.0..1.0f64, n * m),
            ))
        ) {
            let a = DMatrix::from_vec(n, n, a);
            let b = DMatrix::from_vec(n, m, b);
            let q = DMatrix::identity(n, n);
            let r = DMatrix::identity(m, m) * 0.5;
            // A random pair is controllable with probability 1; skip the rare nearly
            // uncontrollable draw (smallest singular value of [B AB .. A^{n-1}B] tiny).
            let mut ctrb = DMatrix::zeros(n, n * m);
            let mut blk = b.clone();
            for i in 0..n {
                ctrb.columns_mut(i * m, m).copy_from(&blk);
                blk = &a * blk;
            }
            let sv = ctrb.singular_values();
            prop_assume!(sv.min() > 1e-2 * sv.max());
            let lqr = solve_dare(&a, &b, &q, &r).unwrap();
            {
                prop_assert!(dare_residual(&a, &b, &q, &r, &lqr.p) <= 1e-8 * dare_scale(&a, &q, &lqr.p));
                prop_assert!(lqr.spectral_radius < 1.0);
                prop_assert!(spectral_radius(&(&a + &b * &lqr.k)) < 1.0);
                // P symmetric positive semidefinite (Q = I makes it definite).
                let eig = lqr.p.clone().symmetric_eigen().eigenvalues;
                prop_assert!(eig.iter().all(|&e| e > 0.0));
            }
        }
    }

    #[test]
    fn double_integrator_gain_is_stabilising() {
        let dt = 0.1;
        let a = DMatrix::from_row_slice(2, 2, &[1.0, dt, 0.0, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5 * dt * dt, dt]);
        let lqr = solve_dare(&a, &b, &DMatrix::identity(2, 2), &scalar(1.0)).unwrap();
        assert!(
            lqr.spectral_radius < 1.0 && lqr.spectral_radius > 0.5,
            "{}",
            lqr.spectral_radius
        );
        assert!(lqr.relative_residual < 1e-10, "{}", lqr.relative_residual);
        // Open loop is marginally stable: rho(A) = 1.
        assert!((spectral_radius(&a) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn uncontrollable_unstable_mode_is_refused() {
        // x2 is unstable (2.0) and B does not reach it: no stabilising gain exists.
        let a = DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 0.0, 2.0]);
        let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
        let e = solve_dare(&a, &b, &DMatrix::identity(2, 2), &scalar(1.0)).unwrap_err();
        assert!(
            matches!(
                e,
                LqrError::NotConverged { .. }
                    | LqrError::Residual { .. }
                    | LqrError::Unstable { .. }
            ),
            "{e}"
        );
        let e = solve_dare(&a, &b, &DMatrix::identity(3, 3), &scalar(1.0)).unwrap_err();
        assert!(e.to_string().contains("q"), "{e}");
    }
}
