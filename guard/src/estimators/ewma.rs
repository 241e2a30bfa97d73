//! Exponentially weighted mean + `k` exponentially weighted standard deviations.
//!
//! With weight `a`: `d = t - m`, `m <- m + a d`, `v <- (1 - a)(v + a d^2)` (the incremental
//! exponentially weighted variance, Finch 2009, "Incremental calculation of weighted mean and
//! variance", Eq. 143). The first sample sets `m = t`, `v = 0`. Bound `m + k sqrt(v)`.

use super::{check, check_prior, param_err, DelayEstimator, EstimateError, Internals};

/// Default EWMA weight: 1/16, close to the `2 / (N + 1)` of a 30-sample window (INFLUENCE's
/// `N_r`), and exact in binary.
pub const DEFAULT_WEIGHT: f64 = 0.0625;

/// EWMA mean + `k` sigma.
#[derive(Debug, Clone)]
pub struct Ewma {
    pub(crate) name: String,
    k: f64,
    weight: f64,
    prior_bound_s: f64,
    mean_s: f64,
    var_s2: f64,
    observations: u64,
}

impl Ewma {
    /// `k >= 0` sigmas, weight in (0, 1].
    pub fn new(k: f64, weight: f64, prior_bound_s: f64) -> Result<Self, EstimateError> {
        if !k.is_finite() || k < 0.0 {
            return Err(param_err("k", format!("must be finite and >= 0, got {k}")));
        }
        if !(weight > 0.0 && weight <= 1.0) {
            return Err(param_err(
                "weight",
                format!("must be in (0, 1], got {weight}"),
            ));
        }
        let name = if weight == DEFAULT_WEIGHT {
            format!("ewma:{k}")
        } else {
            format!("ewma:{k},weight={weight}")
        };
        Ok(Ewma {
            name,
            k,
            weight,
            prior_bound_s: check_prior(prior_bound_s)?,
            mean_s: 0.0,
            var_s2: 0.0,
            observations: 0,
        })
    }

    /// Current EWMA mean (s) and variance (s^2); `None` before the first sample.
    pub fn mean_var(&self) -> Option<(f64, f64)> {
        (self.observations > 0).then_some((self.mean_s, self.var_s2))
    }
}

impl DelayEstimator for Ewma {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        match self.mean_var() {
            Some((m, v)) => m + self.k * v.sqrt(),
            None => self.prior_bound_s,
        }
    }

    fn observe(&mut self, t: f64) -> Result<(), EstimateError> {
        check(t)?;
        if self.observations == 0 {
            self.mean_s = t;
            self.var_s2 = 0.0;
        } else {
            let d = t - self.mean_s;
            let incr = self.weight * d;
            self.mean_s += incr;
            self.var_s2 = (1.0 - self.weight) * (self.var_s2 + d * incr);
        }
        self.observations += 1;
        Ok(())
    }

    fn internals(&self) -> Internals {
        let mv = self.mean_var();
        Internals {
            center_s: mv.map(|(m, _)| m),
            spread: mv.map(|(_, v)| v.sqrt()),
            multiplier: Some(self.k),
            observations: self.observations,
            influence: None,
            expert: None,
        }
    }

    fn reset(&mut self) {
        self.observations = 0;
        self.mean_s = 0.0;
        self.var_s2 = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_steps_by_hand() {
        let mut e = Ewma::new(2.0, DEFAULT_WEIGHT, 0.2).unwrap();
        assert_eq!(e.bound_s(), 0.2);
        e.observe(0.5).unwrap();
        assert_eq!(e.bound_s(), 0.5); // m = 0.5, v = 0
        e.observe(1.0).unwrap();
        // d = 0.5, m = 0.5 + 0.5/16 = 0.53125, v = (15/16)(0 + 0.5 * 0.03125) = 0.0146484375.
        let (m, v) = e.mean_var().unwrap();
        assert_eq!(m, 0.53125);
        assert_eq!(v, 0.0146484375);
        assert!((e.bound_s() - (0.53125 + 2.0 * 0.0146484375f64.sqrt())).abs() < 1e-15);
    }

    #[test]
    fn mean_follows_the_closed_form_after_a_step() {
        // From m = a, a constant input b gives m_n = b + (a - b)(1 - w)^n.
        let (a, b, w) = (0.02, 0.05, 0.1);
        let mut e = Ewma::new(3.0, w, 0.2).unwrap();
        e.observe(a).unwrap();
        for n in 1..=40 {
            e.observe(b).unwrap();
            let m = e.mean_var().unwrap().0;
            let expect = b + (a - b) * (1.0 - w).powi(n);
            assert!((m - expect).abs() < 1e-14, "n {n}: {m} vs {expect}");
        }
    }

    #[test]
    fn variance_of_an_alternating_input_converges_to_its_fixed_point() {
        // For x alternating +-1 around 0 with weight w, the stationary EW variance is the fixed
        // point of two update steps; check against a direct iteration of the closed form
        // v* = (1-w)(v* + w d^2) with the stationary |d| = 2 / (2 - w).
        let w = 0.0625;
        let mut e = Ewma::new(0.0, w, 0.2).unwrap();
        for i in 0..2000 {
            e.observe(if i % 2 == 0 { 2.0 } else { 0.0 }).unwrap();
        }
        let d = 2.0 / (2.0 - w);
        let v_star = (1.0 - w) * d * d;
        let v = e.mean_var().unwrap().1;
        assert!((v - v_star).abs() < 1e-12, "{v} vs {v_star}");
    }

    #[test]
    fn bad_parameters() {
        assert!(Ewma::new(-1.0, 0.1, 0.2).is_err());
        assert!(Ewma::new(3.0, 0.0, 0.2).is_err());
        assert!(Ewma::new(3.0, 1.5, 0.2).is_err());
        assert!(Ewma::new(3.0, 0.1, f64::NAN).is_err());
    }
}
