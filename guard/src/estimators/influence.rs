//! [`crate::influence::Influence`] behind the [`DelayEstimator`] trait.

use super::{DelayEstimator, EstimateError, Internals};
use crate::influence::{Influence, InfluenceParams, ParamError, Spread};

/// INFLUENCE with a fixed multiplier `beta` (paper, Eq. 3a-3n and the bound after them).
#[derive(Debug, Clone)]
pub struct InfluenceEstimator {
    pub(crate) name: String,
    filter: Influence,
}

impl InfluenceEstimator {
    /// Named `influence` (standard-deviation spread) or `influence_variance` (the paper's
    /// literal variance), with `:beta=..` etc. when the parameters differ from the defaults.
    pub fn new(params: InfluenceParams) -> Result<Self, ParamError> {
        let base = match params.spread {
            Spread::StdDev => "influence",
            Spread::Variance => "influence_variance",
            Spread::Innovation => "influence_innovation",
        };
        let d = InfluenceParams::default();
        let mut opts = Vec::new();
        if params.beta != d.beta {
            opts.push(format!("beta={}", params.beta));
        }
        for (k, v, dv) in [
            ("n_q", params.n_q, d.n_q),
            ("n_r", params.n_r, d.n_r),
            ("n_theta", params.n_theta, d.n_theta),
        ] {
            if v != dv {
                opts.push(format!("{k}={v}"));
            }
        }
        if params.epsilon != d.epsilon {
            opts.push(format!("epsilon={}", params.epsilon));
        }
        let name = if opts.is_empty() {
            base.to_string()
        } else {
            format!("{base}:{}", opts.join(","))
        };
        Ok(InfluenceEstimator {
            name,
            filter: Influence::new(params)?,
        })
    }

    /// The underlying filter.
    pub fn filter(&self) -> &Influence {
        &self.filter
    }
}

impl DelayEstimator for InfluenceEstimator {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        self.filter.bound_s()
    }

    fn observe(&mut self, measured_s: f64) -> Result<(), EstimateError> {
        Ok(self.filter.observe(measured_s)?)
    }

    fn internals(&self) -> Internals {
        Internals {
            center_s: self.filter.prediction_s(),
            spread: self.filter.spread(),
            multiplier: Some(self.filter.params().beta),
            observations: self.filter.observations(),
            influence: Some(self.filter.snapshot()),
            expert: None,
        }
    }

    fn reset(&mut self) {
        self.filter.reset();
    }
}
