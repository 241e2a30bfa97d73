//! A fixed bound: the constant worst case (e.g. 0.2 s in the paper's Exp B, or a trace maximum).

use super::{check, param_err, DelayEstimator, EstimateError, Internals};

/// Always the same bound.
#[derive(Debug, Clone)]
pub struct Constant {
    pub(crate) name: String,
    seconds: f64,
    observations: u64,
}

impl Constant {
    /// A bound of `seconds` (finite, >= 0). It is also the bound before any observation.
    pub fn new(seconds: f64) -> Result<Self, EstimateError> {
        if !seconds.is_finite() || seconds < 0.0 {
            return Err(param_err(
                "seconds",
                format!("must be finite and >= 0, got {seconds}"),
            ));
        }
        Ok(Constant {
            name: format!("constant:{seconds}"),
            seconds,
            observations: 0,
        })
    }
}

impl DelayEstimator for Constant {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        self.seconds
    }

    fn observe(&mut self, measured_s: f64) -> Result<(), EstimateError> {
        check(measured_s)?;
        self.observations += 1;
        Ok(())
    }

    fn internals(&self) -> Internals {
        Internals {
            center_s: Some(self.seconds),
            observations: self.observations,
            ..Internals::default()
        }
    }

    fn reset(&mut self) {
        self.observations = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_constant_and_validated() {
        let mut c = Constant::new(0.2).unwrap();
        for x in [0.01, 0.5, 0.0] {
            c.observe(x).unwrap();
            assert_eq!(c.bound_s(), 0.2);
        }
        assert_eq!(c.internals().observations, 3);
        assert!(Constant::new(-0.1).is_err());
        assert!(Constant::new(f64::INFINITY).is_err());
    }
}
