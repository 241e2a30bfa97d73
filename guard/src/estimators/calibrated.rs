//! Coverage-calibrated INFLUENCE: the user states a target miss rate `alpha` instead of `beta`,
//! and the multiplier is adapted online from observed misses.
//!
//! # Rule
//!
//! The INFLUENCE filter runs unchanged (Eq. 3a-3n); only the multiplier of its spread is learned.
//! With `b_n = x_{n|n-1} + beta_n s_n` the bound made before sample `n`, where the spread `s_n`
//! is the innovation standard deviation `sqrt(p_{n|n-1} + r_{n-1})` by default (or the paper's
//! `sqrt(p_{n|n-1})` with `spread=std`), and `err_n = 1` if `t_{c,n} > b_n` (a miss), else 0:
//!
//! ```text
//! ln beta_{n+1} = ln beta_n + eta (err_n - alpha)
//! ```
//!
//! i.e. after a miss the multiplier is raised by the factor `exp(eta (1 - alpha))`, otherwise
//! lowered by `exp(-eta alpha)`. This is the adaptive conformal inference update of Gibbs &
//! Candès (2021, "Adaptive conformal inference under distribution shift") in its
//! quantile-tracking form (Angelopoulos, Candès & Tibshirani 2023, "Conformal PID control"),
//! applied to the conformity score `ln((t_{c,n} - x_{n|n-1}) / s_n)`: a miss is exactly that
//! score exceeding `ln beta_n`. Working in log space keeps `beta > 0` (so the bound never falls
//! below the prediction) and makes the step size independent of the trace's time scale.
//!
//! # Guarantee
//!
//! Summing the update over `T` samples telescopes:
//!
//! ```text
//! (1/T) sum_n err_n - alpha = (ln beta_{T+1} - ln beta_1) / (eta T).
//! ```
//!
//! `ln beta` can only rise after a miss, which needs `beta_n < (t - x)/s_n`; so if the
//! normalised score is bounded by `S`, `ln beta_n <= max(ln beta_1, ln S) + eta (1 - alpha)` and
//!
//! ```text
//! miss rate over T samples <= alpha + (max(0, ln(S / beta_1)) + eta) / (eta T)
//! ```
//!
//! for every sequence, adversarial or not, with no distributional assumption. The multiplier is
//! floored at `BETA_MIN` (only reachable after a long stretch without misses, where the bound is
//! already above every sample); the floor can only lower the miss rate, so the upper bound above
//! still holds, and while the floor is not hit the identity gives the matching lower bound. On
//! finite traces the miss rate therefore converges to `alpha` at rate `1/T`; `docs/influence.md`
//! measures it on the bundled and synthetic traces.

use super::{check, param_err, DelayEstimator, EstimateError, Internals};
use crate::influence::{Influence, InfluenceParams, Spread};

/// The multiplier never goes below this (keeps `ln beta` finite).
pub const BETA_MIN: f64 = 1e-3;

/// Parameters of the calibrated mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibratedParams {
    /// Target miss rate, in (0, 1).
    pub alpha: f64,
    /// Step size of the log-multiplier update, > 0.
    pub eta: f64,
    /// Initial multiplier, > 0.
    pub beta0: f64,
    /// The INFLUENCE filter (its `beta` is ignored; the spread must be the standard deviation).
    pub filter: InfluenceParams,
}

impl CalibratedParams {
    /// The initial multiplier used when none is given: the paper's `beta = 5`.
    pub fn default_beta0(_alpha: f64) -> f64 {
        InfluenceParams::default().beta
    }
}

impl Default for CalibratedParams {
    fn default() -> Self {
        CalibratedParams {
            alpha: 0.01,
            eta: 0.5,
            beta0: InfluenceParams::default().beta,
            filter: InfluenceParams {
                spread: Spread::Innovation,
                ..InfluenceParams::default()
            },
        }
    }
}

/// INFLUENCE with an online-calibrated multiplier. Why the innovation spread is the default:
/// with `sqrt(p)` the multiplier climbs into the hundreds on long runs and single bounds reach
/// seconds after a burst (`docs/influence.md`).
#[derive(Debug, Clone)]
pub struct Calibrated {
    pub(crate) name: String,
    params: CalibratedParams,
    filter: Influence,
    ln_beta: f64,
    /// Samples scored (made with a filter-based bound) and misses among them.
    scored: u64,
    misses: u64,
}

impl Calibrated {
    /// Validates `alpha`, `eta`, `beta0` and the filter parameters.
    pub fn new(params: CalibratedParams) -> Result<Self, EstimateError> {
        if !(params.alpha > 0.0 && params.alpha < 1.0) {
            return Err(param_err(
                "alpha",
                format!("target miss rate must be in (0, 1), got {}", params.alpha),
            ));
        }
        if !(params.eta > 0.0 && params.eta.is_finite()) {
            return Err(param_err(
                "eta",
                format!("must be finite and > 0, got {}", params.eta),
            ));
        }
        if !(params.beta0 >= BETA_MIN && params.beta0.is_finite()) {
            return Err(param_err(
                "beta0",
                format!("must be finite and >= {BETA_MIN}, got {}", params.beta0),
            ));
        }
        if params.filter.spread == Spread::Variance {
            return Err(param_err(
                "spread",
                "the calibrated mode needs a spread in seconds (std or innovation)".into(),
            ));
        }
        let d = CalibratedParams::default();
        let mut name = format!("calibrated:{}", params.alpha);
        if params.eta != d.eta {
            name.push_str(&format!(",eta={}", params.eta));
        }
        if params.beta0 != d.beta0 {
            name.push_str(&format!(",beta0={}", params.beta0));
        }
        if params.filter.spread == Spread::StdDev {
            name.push_str(",spread=std");
        }
        Ok(Calibrated {
            name,
            filter: Influence::new(params.filter)?,
            ln_beta: params.beta0.ln(),
            params,
            scored: 0,
            misses: 0,
        })
    }

    /// The current multiplier.
    pub fn beta(&self) -> f64 {
        self.ln_beta.exp()
    }

    /// (scored samples, misses) so far.
    pub fn misses(&self) -> (u64, u64) {
        (self.scored, self.misses)
    }

    /// The underlying filter.
    pub fn filter(&self) -> &Influence {
        &self.filter
    }
}

impl DelayEstimator for Calibrated {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        self.filter.bound_with_beta_s(self.beta())
    }

    fn observe(&mut self, measured_s: f64) -> Result<(), EstimateError> {
        check(measured_s)?;
        if self.filter.observations() > 0 {
            // Only bounds the filter made count: the prior bound does not involve beta.
            let miss = measured_s > self.bound_s();
            let err = if miss { 1.0 } else { 0.0 };
            self.ln_beta =
                (self.ln_beta + self.params.eta * (err - self.params.alpha)).max(BETA_MIN.ln());
            self.scored += 1;
            self.misses += u64::from(miss);
        }
        self.filter.observe(measured_s)?;
        Ok(())
    }

    fn internals(&self) -> Internals {
        Internals {
            center_s: self.filter.prediction_s(),
            spread: self.filter.spread(),
            multiplier: Some(self.beta()),
            observations: self.filter.observations(),
            influence: Some(self.filter.snapshot()),
            expert: None,
        }
    }

    fn reset(&mut self) {
        self.filter.reset();
        self.ln_beta = self.params.beta0.ln();
        self.scored = 0;
        self.misses = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn multiplier_moves_by_the_stated_factors() {
        let mut c = Calibrated::new(CalibratedParams::default()).unwrap();
        c.observe(0.02).unwrap(); // initialises the filter; not scored
        assert_eq!(c.misses(), (0, 0));
        let b0 = c.beta();
        assert!((b0 - 5.0).abs() < 1e-12);
        c.observe(0.02).unwrap(); // covered: beta * exp(-eta alpha)
        assert!((c.beta() - b0 * (-0.5f64 * 0.01).exp()).abs() < 1e-12);
        let b1 = c.beta();
        c.observe(10.0).unwrap(); // a miss: beta * exp(eta (1 - alpha))
        assert!((c.beta() - b1 * (0.5f64 * 0.99).exp()).abs() < 1e-12);
        assert_eq!(c.misses(), (2, 1));
    }

    /// The telescoping identity behind the guarantee holds exactly while the floor is not hit:
    /// misses - alpha T = (ln beta_{T+1} - ln beta_1) / eta.
    #[test]
    fn miss_count_obeys_the_telescoping_identity() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let noise = Normal::new(0.03, 0.004).unwrap();
        for alpha in [0.01, 0.05, 0.2] {
            let p = CalibratedParams {
                alpha,
                ..CalibratedParams::default()
            };
            let mut c = Calibrated::new(p).unwrap();
            for _ in 0..3000 {
                let x: f64 = noise.sample(&mut rng);
                c.observe(x.max(0.0)).unwrap();
            }
            let (t, m) = c.misses();
            let lhs = m as f64 - alpha * t as f64;
            let rhs = (c.beta().ln() - p.beta0.ln()) / p.eta;
            assert!((lhs - rhs).abs() < 1e-6, "alpha {alpha}: {lhs} vs {rhs}");
        }
    }

    #[test]
    fn bad_parameters_are_named() {
        let d = CalibratedParams::default();
        for (p, field) in [
            (CalibratedParams { alpha: 0.0, ..d }, "alpha"),
            (CalibratedParams { alpha: 1.0, ..d }, "alpha"),
            (CalibratedParams { eta: 0.0, ..d }, "eta"),
            (CalibratedParams { beta0: 0.0, ..d }, "beta0"),
            (
                CalibratedParams {
                    filter: InfluenceParams {
                        spread: Spread::Variance,
                        ..d.filter
                    },
                    ..d
                },
                "spread",
            ),
        ] {
            let e = Calibrated::new(p).unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
    }

    #[test]
    fn bound_never_below_prediction() {
        let mut c = Calibrated::new(CalibratedParams::default()).unwrap();
        for i in 0..5000 {
            c.observe(0.02 + 0.001 * ((i * 7919) % 13) as f64).unwrap();
            let pred = c.filter().prediction_s().unwrap();
            assert!(c.bound_s() >= pred);
            assert!(c.beta() >= BETA_MIN);
        }
    }
}
