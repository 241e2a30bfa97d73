//! Baseline: adaptive conformal inference (Gibbs & Candès 2021, "Adaptive conformal inference
//! under distribution shift", NeurIPS) around a rolling empirical quantile of the raw times.
//!
//! The bound is the `ceil((1 - a_n)(m + 1))`-th smallest of the last `m <= W` samples (the
//! split-conformal quantile), the rank clamped to `1..=m` (a level beyond the sample is its
//! maximum, below it its minimum); the working level follows the misses,
//! `a_{n+1} = a_n + gamma (alpha - err_n)`, `a_1 = alpha`. Defaults `W = 200` and
//! `gamma = 0.005` (Gibbs & Candès' value): the "simple adaptive-conformal wrapper around a
//! rolling empirical quantile of the last 200 samples" of issue 18, kept as the strongest simple
//! baseline for `conformal`.
//!
//! The clamp makes its guarantee weaker than the paper's (a bound of `+infinity` when
//! `a_n <= 0`): the maximum of the window can be exceeded. Cost: a sorted window (every value
//! kept sorted), O(W) per update; fine for a baseline.

use super::tail_window::TailWindow;
use super::{check, check_prior, param_err, DelayEstimator, EstimateError, Internals};

/// Gibbs & Candès ACI on a rolling window quantile.
#[derive(Debug, Clone)]
pub struct AciQuantile {
    pub(crate) name: String,
    alpha: f64,
    gamma: f64,
    prior_bound_s: f64,
    level: f64,
    window: TailWindow,
    observations: u64,
}

impl AciQuantile {
    /// Target miss rate `alpha` in (0, 1), window `window >= 1`, step `gamma > 0`.
    pub fn new(
        alpha: f64,
        window: usize,
        gamma: f64,
        prior_bound_s: f64,
    ) -> Result<Self, EstimateError> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(param_err(
                "alpha",
                format!("target miss rate must be in (0, 1), got {alpha}"),
            ));
        }
        if window == 0 || window > 1 << 20 {
            return Err(param_err(
                "window",
                format!("must be in 1..=1048576 samples, got {window}"),
            ));
        }
        if !(gamma > 0.0 && gamma.is_finite()) {
            return Err(param_err(
                "gamma",
                format!("must be finite and > 0, got {gamma}"),
            ));
        }
        let mut name = format!("aci_quantile:{alpha}");
        if window != 200 {
            name.push_str(&format!(",window={window}"));
        }
        if gamma != 0.005 {
            name.push_str(&format!(",gamma={gamma}"));
        }
        Ok(AciQuantile {
            name,
            alpha,
            gamma,
            prior_bound_s: check_prior(prior_bound_s)?,
            level: alpha,
            window: TailWindow::new(window, window, window),
            observations: 0,
        })
    }

    /// The working miss level `a_n`.
    pub fn level(&self) -> f64 {
        self.level
    }
}

impl DelayEstimator for AciQuantile {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        let m = self.window.len();
        if m == 0 {
            return self.prior_bound_s;
        }
        let rank = ((1.0 - self.level) * (m as f64 + 1.0)).ceil();
        let k = if rank.is_finite() {
            rank.clamp(1.0, m as f64) as usize
        } else {
            m
        };
        self.window.largest(m - k + 1).unwrap_or(self.prior_bound_s)
    }

    fn observe(&mut self, measured_s: f64) -> Result<(), EstimateError> {
        check(measured_s)?;
        if self.observations > 0 {
            let err = if measured_s > self.bound_s() {
                1.0
            } else {
                0.0
            };
            self.level += self.gamma * (self.alpha - err);
        }
        self.window.push(measured_s);
        self.observations += 1;
        Ok(())
    }

    fn internals(&self) -> Internals {
        Internals {
            center_s: (self.observations > 0).then(|| self.bound_s()),
            multiplier: Some(self.level),
            observations: self.observations,
            ..Internals::default()
        }
    }

    fn reset(&mut self) {
        self.window.clear();
        self.level = self.alpha;
        self.observations = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bound_is_the_conformal_rank_of_the_window() {
        let mut a = AciQuantile::new(0.25, 4, 0.005, 0.2).unwrap();
        assert_eq!(a.bound_s(), 0.2);
        for x in [0.4, 0.1, 0.3, 0.2] {
            a.observe(x).unwrap();
        }
        // m = 4, level ~0.25: rank ceil(0.75 * 5) = 4 -> the maximum.
        assert_eq!(a.bound_s(), 0.4);
        a.observe(0.05).unwrap(); // 0.4 expires: window 0.1 0.3 0.2 0.05
        assert_eq!(a.bound_s(), 0.3);
    }

    #[test]
    fn the_level_moves_by_gamma() {
        let mut a = AciQuantile::new(0.1, 10, 0.01, 0.2).unwrap();
        a.observe(0.02).unwrap();
        a.observe(0.01).unwrap(); // covered: level + gamma alpha
        assert!((a.level() - (0.1 + 0.01 * 0.1)).abs() < 1e-15);
        a.observe(5.0).unwrap(); // a miss: level - gamma (1 - alpha)
        assert!((a.level() - (0.1 + 0.001 - 0.009)).abs() < 1e-15);
    }
}
