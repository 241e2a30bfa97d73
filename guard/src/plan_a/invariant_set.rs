//! The tube's cross-section `Z`: the minimal robust positively invariant (mRPI) set of the
//! error dynamics `e⁺ = A_K e + w`, `w ∈ W`, and the delay term of Eq. (3).
//!
//! # Rakovic et al. (2005), Algorithm 1
//!
//! `F_s = ⊕_{i<s} A_K^i W` grows to the mRPI set `F_∞`, which is not finitely determined in
//! general. Algorithm 1 ("Invariant approximations of the minimal robust positively invariant
//! set", IEEE TAC 50(3)) picks the smallest `s` with `A_K^s W ⊆ α W` for an `α` small enough
//! and returns
//!
//! ```text
//! Z = (1 - α)⁻¹ F_s,          F_∞ ⊆ Z ⊆ F_∞ ⊕ B_∞(ε),
//! ```
//!
//! which is robust positively invariant (`A_K Z ⊕ W ⊆ Z`). With `W = {w : f_iᵀ w ≤ g_i}`
//! (`g_i > 0`, i.e. `0` in the interior):
//!
//! ```text
//! α°(s) = max_i h_W((A_K^s)ᵀ f_i) / g_i,
//! M(s)  = max_j max( Σ_{i<s} h_W((A_K^i)ᵀ e_j), Σ_{i<s} h_W(-(A_K^i)ᵀ e_j) ),
//! stop at the first s with α°(s) ≤ ε / (ε + M(s)), α = α°(s).
//! ```
//!
//! Here `W` is a zonotope that is a parallelotope (a box in practice), so its facets are known
//! ([`Zonotope::parallelotope_facets`]) and `F_s`, `Z` are zonotopes.
//!
//! # The delay term of Eq. (3) and Theorem 1
//!
//! Eq. (3) replaces the initial constraint `x ∈ x̄_0 ⊕ Z` by `x_{t_d|t} ∈ x̄_0 ⊕ Z ⊖ F_s`,
//! `s = ⌈t_d / Δt⌉`, where `F_s` ([`delay_term`]) is the error accumulated over the delay.
//! Theorem 1 needs `F_s ⊆ Z`; the paper gets it from a truncated sum (`Z = F_N`, see
//! [`truncated_sum`]), which contains `F_s` for `s ≤ N` but is not invariant. For the
//! Rakovic set `F_s ⊆ F_∞ ⊆ Z` for every `s` (when `0 ∈ W`). The difference `Z ⊖ F_s` is not a
//! zonotope in general; [`MinimalRpi::delay_tightened`] returns the inner zonotope
//!
//! ```text
//! Z ⊖ F_s  ⊇  Y_s = (1-α)⁻¹ A_K^s F_{S-s}  ⊕  α(1-α)⁻¹ F_s        (s ≤ S),
//! ```
//!
//! exact in the sense `Y_s ⊕ F_s = Z` (because `F_S = F_s ⊕ A_K^s F_{S-s}` and
//! `(1-α)⁻¹ F_s = F_s ⊕ α(1-α)⁻¹ F_s` for convex `F_s`). [`MinimalRpi::compute`] takes a
//! `min_terms` so that `S ≥ N` covers every delay up to the horizon.
//!
//! # The authors' baseline
//!
//! The authors' `inv_set_calc.py` uses `Z = W ⊕ A_K W ⊕ … ⊕ A_K^8 W` (9 terms, no
//! `(1-α)⁻¹`): [`truncated_sum`] with `terms = 9`. It is not invariant: in every direction `c`,
//! `h_{F_9}(A_Kᵀc) + h_W(c) = h_{F_9}(c) + h_W((A_K^9)ᵀc)`, which exceeds `h_{F_9}(c)` wherever
//! `A_K^9 W` has width (the tests show both the sampled-direction violation and trajectories
//! leaving it).

use nalgebra::{DMatrix, DVector};

use super::zonotope::{Zonotope, ZonotopeError};

/// Why no invariant set was returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InvariantSetError {
    #[error("invariant set {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error("Algorithm 1 did not stop within {max_terms} terms (alpha {alpha:e} > {bound:e}); is A_K Schur?")]
    NotConverged {
        max_terms: usize,
        alpha: f64,
        bound: f64,
    },
    #[error(transparent)]
    Zonotope(#[from] ZonotopeError),
}

fn invalid(field: &'static str, why: impl Into<String>) -> InvariantSetError {
    InvariantSetError::Invalid {
        field,
        why: why.into(),
    }
}

/// The result of Rakovic et al. (2005), Algorithm 1.
#[derive(Debug, Clone, PartialEq)]
pub struct MinimalRpi {
    /// `Z = (1 - α)⁻¹ F_s`.
    pub set: Zonotope,
    /// The number of terms `s` (called `S` in the module docs).
    pub terms: usize,
    /// `α = α°(s)`, with `A_K^s W ⊆ α W`.
    pub alpha: f64,
    /// The requested outer-approximation accuracy `ε` (∞-norm).
    pub epsilon: f64,
    /// `M(s)`: the largest axis extent of `F_s`.
    pub m_s: f64,
    a_k: DMatrix<f64>,
    w: Zonotope,
}

impl MinimalRpi {
    /// Algorithm 1 for `A_K` (Schur) and a parallelotope `W` with `0` in its interior, accuracy
    /// `epsilon > 0`; stops at the first `s ≥ min_terms` meeting the criterion, at most
    /// `max_terms`.
    pub fn compute(
        a_k: &DMatrix<f64>,
        w: &Zonotope,
        epsilon: f64,
        min_terms: usize,
        max_terms: usize,
    ) -> Result<Self, InvariantSetError> {
        let n = w.dim();
        if a_k.nrows() != n || a_k.ncols() != n {
            return Err(invalid(
                "a_k",
                format!("{}x{} for dimension {n}", a_k.nrows(), a_k.ncols()),
            ));
        }
        if a_k.iter().any(|v| !v.is_finite()) {
            return Err(invalid("a_k", "non-finite entry"));
        }
        if !(epsilon.is_finite() && epsilon > 0.0) {
            return Err(invalid("epsilon", format!("{epsilon} is not > 0")));
        }
        let (f, g) = w
            .parallelotope_facets()
            .ok_or_else(|| invalid("w", "not a parallelotope (square invertible generators)"))?;
        if let Some(gi) = g.iter().find(|gi| gi.is_nan() || **gi <= 1e-12) {
            return Err(invalid(
                "w",
                format!("0 is not in the interior (facet offset {gi})"),
            ));
        }
        let mut power = DMatrix::<f64>::identity(n, n); // A_K^s
                                                        // Running Σ_{i<s} h_W(±(A_K^i)ᵀ e_j): the axis supports of F_s.
        let mut upper = DVector::<f64>::zeros(n);
        let mut lower = DVector::<f64>::zeros(n);
        let mut last = (f64::NAN, f64::NAN);
        for s in 1..=max_terms {
            // Add the term i = s - 1 (power = A_K^{s-1}) to the axis sums.
            let term = w.linear_map(&power)?;
            for j in 0..n {
                upper[j] += term.support_axis(j, 1.0);
                lower[j] += term.support_axis(j, -1.0);
            }
            power = a_k * &power; // now A_K^s
            let mut alpha: f64 = 0.0;
            for i in 0..f.nrows() {
                let dir = power.transpose() * f.row(i).transpose();
                alpha = alpha.max(w.support(&dir) / g[i]);
            }
            let m_s = upper.max().max(lower.max());
            let bound = epsilon / (epsilon + m_s);
            last = (alpha, bound);
            if s >= min_terms && alpha <= bound {
                let f_s = truncated_sum(a_k, w, s)?;
                return Ok(Self {
                    set: f_s.scale(1.0 / (1.0 - alpha)),
                    terms: s,
                    alpha,
                    epsilon,
                    m_s,
                    a_k: a_k.clone(),
                    w: w.clone(),
                });
            }
        }
        Err(InvariantSetError::NotConverged {
            max_terms,
            alpha: last.0,
            bound: last.1,
        })
    }

    /// The closed loop `A_K` the set was computed for.
    pub fn a_k(&self) -> &DMatrix<f64> {
        &self.a_k
    }

    /// The disturbance set `W`.
    pub fn disturbance(&self) -> &Zonotope {
        &self.w
    }

    /// The invariance margin in direction `c`: `h_Z(c) - h_Z(A_Kᵀc) - h_W(c)`, which is `≥ 0`
    /// for every `c` exactly when `A_K Z ⊕ W ⊆ Z`.
    pub fn invariance_margin(&self, c: &DVector<f64>) -> f64 {
        invariance_margin(&self.set, &self.a_k, &self.w, c)
    }

    /// An inner zonotope `Y_s ⊆ Z ⊖ F_s` with `Y_s ⊕ F_s = Z` (module docs), for the initial
    /// constraint of Eq. (3) with a delay of `s ≤ terms` steps.
    pub fn delay_tightened(&self, s: usize) -> Result<Zonotope, InvariantSetError> {
        if s > self.terms {
            return Err(invalid(
                "delay steps",
                format!(
                    "{s} > {} terms of the set (compute it with min_terms >= {s})",
                    self.terms
                ),
            ));
        }
        let scale = 1.0 / (1.0 - self.alpha);
        let tail = truncated_sum(&self.a_k, &self.w, self.terms - s)?
            .linear_map(&self.a_k.pow(s as u32))?
            .scale(scale);
        let head = delay_term(&self.a_k, &self.w, s)?.scale(self.alpha * scale);
        Ok(tail.minkowski_sum(&head)?)
    }
}

/// `h_Z(c) - h_Z(A_Kᵀc) - h_W(c)`: non-negative in every direction iff `A_K Z ⊕ W ⊆ Z`.
pub fn invariance_margin(z: &Zonotope, a_k: &DMatrix<f64>, w: &Zonotope, c: &DVector<f64>) -> f64 {
    z.support(c) - z.support(&(a_k.transpose() * c)) - w.support(c)
}

/// `⊕_{j<terms} A_K^j W` (`{0}` for `terms = 0`): the authors' tube with `terms = 9`.
pub fn truncated_sum(
    a_k: &DMatrix<f64>,
    w: &Zonotope,
    terms: usize,
) -> Result<Zonotope, ZonotopeError> {
    let n = w.dim();
    let m = w.n_generators();
    let mut center = DVector::zeros(n);
    let mut gens = DMatrix::zeros(n, m * terms);
    let mut power = DMatrix::<f64>::identity(n, n);
    for j in 0..terms {
        center += &power * w.center();
        gens.columns_mut(j * m, m)
            .copy_from(&(&power * w.generators()));
        power = a_k * power;
    }
    Zonotope::new(center, gens)
}

/// The delay term of Eq. (3): `F_s = ⊕_{j<s} A_K^j W`, the error the disturbance can build up
/// over `s = ⌈t_d / Δt⌉` steps of delay.
pub fn delay_term(a_k: &DMatrix<f64>, w: &Zonotope, s: usize) -> Result<Zonotope, ZonotopeError> {
    truncated_sum(a_k, w, s)
}

/// `s = ⌈t_d / Δt⌉` of Eq. (3), with a relative tolerance so that `t_d = 3 Δt` computed in
/// floating point gives 3, not 4.
pub fn delay_steps(t_d_s: f64, dt_s: f64) -> Result<usize, InvariantSetError> {
    if !(t_d_s.is_finite() && t_d_s >= 0.0) {
        return Err(invalid("t_d_s", format!("{t_d_s} is not >= 0")));
    }
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(invalid("dt_s", format!("{dt_s} is not > 0")));
    }
    Ok((t_d_s / dt_s - 1e-9).ceil().max(0.0) as usize)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan_a::lqr::solve_dare;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The authors' tube model (`inv_set_calc.py`): PythonRobotics' linearised bicycle
    /// `[x, y, v, yaw]`, `dt = 0.1 s`, at `yaw = 0`, `v = 2 m/s`, `delta = 0`, their `WB = 4` m;
    /// LQR with `Q = I4`, `R = 0.1 I2`; `W` the box ±0.01 per state.
    fn authors_system() -> (DMatrix<f64>, Zonotope) {
        let dt = 0.1;
        let v = 2.0;
        let wb = 4.0;
        let mut a = DMatrix::<f64>::identity(4, 4);
        a[(0, 2)] = dt; // cos(0)
        a[(1, 3)] = dt * v; // v cos(0)
        let mut b = DMatrix::<f64>::zeros(4, 2);
        b[(2, 0)] = dt;
        b[(3, 1)] = dt * v / wb;
        let lqr = solve_dare(
            &a,
            &b,
            &DMatrix::identity(4, 4),
            &(DMatrix::identity(2, 2) * 0.1),
        )
        .unwrap();
        (lqr.a_k, Zonotope::from_box(&[0.0; 4], &[0.01; 4]).unwrap())
    }

    fn unit_directions(n: usize, count: usize, rng: &mut ChaCha8Rng) -> Vec<DVector<f64>> {
        (0..count)
            .map(|_| {
                let d = DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
                d.normalize()
            })
            .collect()
    }

    #[test]
    fn rakovic_set_is_invariant_in_sampled_directions_and_the_truncated_sum_is_not() {
        let (a_k, w) = authors_system();
        let rpi = MinimalRpi::compute(&a_k, &w, 1e-2, 0, 500).unwrap();
        let f9 = truncated_sum(&a_k, &w, 9).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut f9_violations = 0;
        let mut min_margin = f64::INFINITY;
        for c in unit_directions(4, 10_000, &mut rng) {
            let m = rpi.invariance_margin(&c);
            min_margin = min_margin.min(m);
            assert!(m >= -1e-12, "Z not invariant in {c}: margin {m}");
            if invariance_margin(&f9, &a_k, &w, &c) < -1e-9 {
                f9_violations += 1;
            }
        }
        // A_K^9 W is full-dimensional here, so the 9-term sum fails in every direction.
        assert_eq!(f9_violations, 10_000);
        assert!(min_margin.is_finite());
        // A_K^s W ⊆ α W on W's facets, the criterion of Algorithm 1.
        let (f, g) = w.parallelotope_facets().unwrap();
        let w_s = w.linear_map(&a_k.pow(rpi.terms as u32)).unwrap();
        for i in 0..f.nrows() {
            let fi = f.row(i).transpose();
            assert!(w_s.support(&fi) <= rpi.alpha * g[i] + 1e-15);
        }
        assert!(rpi.alpha <= rpi.epsilon / (rpi.epsilon + rpi.m_s));
    }

    #[test]
    fn rakovic_set_is_an_epsilon_outer_approximation_of_f_infinity() {
        let (a_k, w) = authors_system();
        let eps = 1e-2;
        let rpi = MinimalRpi::compute(&a_k, &w, eps, 0, 500).unwrap();
        // F_400 is F_∞ to machine precision here (ρ(A_K)^400 < 1e-30), from the inside.
        let f_inf = truncated_sum(&a_k, &w, 400).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for c in unit_directions(4, 2_000, &mut rng) {
            let hz = rpi.set.support(&c);
            let hf = f_inf.support(&c);
            // F_∞ ⊆ Z ⊆ F_∞ ⊕ B_∞(ε): h_F ≤ h_Z ≤ h_F + ε ‖c‖₁.
            assert!(hz >= hf - 1e-12, "{hz} < {hf}");
            assert!(hz <= hf + eps * c.lp_norm(1) + 1e-12, "{hz} > {hf} + eps");
        }
    }

    /// Worst-case disturbance runs: blocks of `block` steps, each aimed at a random direction
    /// `c` (the disturbance at step `i` of the block maximises `cᵀ A_K^{block-1-i} w` over the
    /// vertices of `W`, which drives `cᵀe` to the support of `F_block` at the block's end).
    /// Returns the largest violation of `cᵀe ≤ h_set(c)` over all steps and test directions,
    /// and the states at block ends.
    fn adversarial_run(
        a_k: &DMatrix<f64>,
        w: &Zonotope,
        set: &Zonotope,
        steps: usize,
        block: usize,
        seed: u64,
    ) -> (f64, Vec<DVector<f64>>) {
        let n = w.dim();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let tests = unit_directions(n, 64, &mut rng);
        let test_h: Vec<f64> = tests.iter().map(|c| set.support(c)).collect();
        let powers: Vec<DMatrix<f64>> = (0..block).map(|j| a_k.pow(j as u32)).collect();
        let mut e = DVector::<f64>::zeros(n);
        let mut worst = f64::NEG_INFINITY;
        let mut ends = Vec::new();
        let mut c = unit_directions(n, 1, &mut rng).remove(0);
        for k in 0..steps {
            let i = k % block;
            if i == 0 {
                c = unit_directions(n, 1, &mut rng).remove(0);
            }
            let dir = powers[block - 1 - i].transpose() * &c;
            let signs =
                (w.generators().transpose() * &dir).map(|v| if v >= 0.0 { 1.0 } else { -1.0 });
            let wk = w.center() + w.generators() * signs;
            e = a_k * &e + wk;
            for (t, h) in tests.iter().zip(&test_h) {
                worst = worst.max(t.dot(&e) - h);
            }
            worst = worst.max(c.dot(&e) - set.support(&c));
            if i == block - 1 {
                ends.push(e.clone());
            }
        }
        (worst, ends)
    }

    #[test]
    fn long_adversarial_runs_stay_in_the_rakovic_set_and_leave_the_truncated_sum() {
        let (a_k, w) = authors_system();
        let rpi = MinimalRpi::compute(&a_k, &w, 1e-2, 0, 500).unwrap();
        let (worst, ends) = adversarial_run(&a_k, &w, &rpi.set, 100_000, 60, 13);
        assert!(worst <= 1e-12, "left Z by {worst}");
        // Exact membership (LP) of the most extreme states: the block ends.
        for e in ends.iter().step_by(10) {
            let (inside, gauge) = rpi.set.contains(e, 1e-7).unwrap();
            assert!(inside, "block end outside Z (gauge {gauge})");
        }
        let f9 = truncated_sum(&a_k, &w, 9).unwrap();
        let (worst9, _) = adversarial_run(&a_k, &w, &f9, 100_000, 60, 13);
        assert!(worst9 > 1e-3, "the 9-term sum was left by only {worst9}");
    }

    #[test]
    fn delay_terms_lie_in_z_and_the_tightened_set_adds_back_to_z() {
        let (a_k, w) = authors_system();
        let horizon = 20;
        let rpi = MinimalRpi::compute(&a_k, &w, 1e-2, horizon, 500).unwrap();
        assert!(rpi.terms >= horizon);
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        let dirs = unit_directions(4, 500, &mut rng);
        for s in 0..=horizon {
            let f_s = delay_term(&a_k, &w, s).unwrap();
            let y_s = rpi.delay_tightened(s).unwrap();
            for c in &dirs {
                // F_s ⊆ Z (necessary condition per direction) and Y_s ⊕ F_s = Z.
                assert!(f_s.support(c) <= rpi.set.support(c) + 1e-12);
                let sum = y_s.support(c) + f_s.support(c);
                assert!((sum - rpi.set.support(c)).abs() <= 1e-12, "s {s}");
                // 0 ∈ Y_s: every support value of Y_s is >= 0.
                assert!(y_s.support(c) >= -1e-15);
            }
            // The extreme points of F_s in sampled directions are members of Z (LP).
            for c in dirs.iter().take(5) {
                let x = f_s.center()
                    + f_s.generators()
                        * (f_s.generators().transpose() * c)
                            .map(|v| if v >= 0.0 { 1.0 } else { -1.0 });
                assert!(rpi.set.contains(&x, 1e-7).unwrap().0, "s {s}");
            }
        }
        assert!(rpi.delay_tightened(rpi.terms + 1).is_err());
    }

    #[test]
    fn regression_against_an_independent_computation() {
        // ../shared/PLAN_A.md §2 (scipy DARE gain and Python, same A_K and W, ε = 1e-2): s = 36,
        // α ≈ 0.050, half-widths 0.181/0.190/0.149/0.110.
        let (a_k, w) = authors_system();
        let rpi = MinimalRpi::compute(&a_k, &w, 1e-2, 0, 500).unwrap();
        let hw = rpi.set.interval_half_widths();
        eprintln!(
            "s {} alpha {} half-widths {:?}",
            rpi.terms,
            rpi.alpha,
            hw.as_slice()
        );
        assert_eq!(rpi.terms, 36);
        assert!((rpi.alpha - 0.050).abs() < 0.001, "alpha {}", rpi.alpha);
        for (h, r) in hw.iter().zip([0.181, 0.190, 0.149, 0.110]) {
            assert!((h - r).abs() < 0.001, "{h} vs {r}");
        }
        // The authors' 9-term sum, same source: half-widths 0.093/0.111/0.067/0.054, about
        // half of Z's.
        let f9 = truncated_sum(&a_k, &w, 9).unwrap().interval_half_widths();
        for (h, r) in f9.iter().zip([0.093, 0.111, 0.067, 0.054]) {
            assert!((h - r).abs() < 0.001, "{h} vs {r}");
        }
    }

    #[test]
    fn delay_steps_is_a_ceiling_robust_to_rounding() {
        assert_eq!(delay_steps(0.0, 0.1).unwrap(), 0);
        assert_eq!(delay_steps(0.3, 0.1).unwrap(), 3);
        assert_eq!(delay_steps(0.30001, 0.1).unwrap(), 4);
        assert_eq!(delay_steps(0.05, 0.1).unwrap(), 1);
        assert!(delay_steps(f64::NAN, 0.1).is_err());
        assert!(delay_steps(0.1, 0.0).is_err());
    }

    #[test]
    fn bad_inputs_are_refused_by_field() {
        let (a_k, w) = authors_system();
        let e = MinimalRpi::compute(&a_k, &w, 0.0, 0, 10).unwrap_err();
        assert!(e.to_string().contains("epsilon"), "{e}");
        let off = Zonotope::from_box(&[0.02, 0.0, 0.0, 0.0], &[0.01; 4]).unwrap();
        let e = MinimalRpi::compute(&a_k, &off, 1e-2, 0, 10).unwrap_err();
        assert!(e.to_string().contains("interior"), "{e}");
        let unstable = DMatrix::<f64>::identity(4, 4) * 1.01;
        let e = MinimalRpi::compute(&unstable, &w, 1e-2, 0, 50).unwrap_err();
        assert!(matches!(e, InvariantSetError::NotConverged { .. }), "{e}");
    }
}
