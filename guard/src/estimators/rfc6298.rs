//! RFC 6298 (Jacobson/Karels) retransmission-timeout estimator, used as a computation-time bound.
//!
//! RFC 6298 section 2: the first measurement `R` sets `SRTT = R`, `RTTVAR = R / 2`; each later
//! `R'` sets `RTTVAR = (1 - 1/4) RTTVAR + 1/4 |SRTT - R'|` (with the old SRTT), then
//! `SRTT = (1 - 1/8) SRTT + 1/8 R'`. The bound is `SRTT + 4 RTTVAR`. The clock-granularity term
//! `G` and the 1 s minimum RTO of the RFC are left out: they are about network timers, not about
//! estimating a compute time.

use super::{check, check_prior, DelayEstimator, EstimateError, Internals};

const ALPHA: f64 = 1.0 / 8.0;
const BETA: f64 = 1.0 / 4.0;
const K: f64 = 4.0;

/// SRTT + 4 RTTVAR.
#[derive(Debug, Clone)]
pub struct Rfc6298 {
    pub(crate) name: String,
    prior_bound_s: f64,
    srtt_s: f64,
    rttvar_s: f64,
    observations: u64,
}

impl Rfc6298 {
    /// The RFC's constants; `prior_bound_s` before the first sample.
    pub fn new(prior_bound_s: f64) -> Result<Self, EstimateError> {
        Ok(Rfc6298 {
            name: "rfc6298".into(),
            prior_bound_s: check_prior(prior_bound_s)?,
            srtt_s: 0.0,
            rttvar_s: 0.0,
            observations: 0,
        })
    }

    /// (SRTT, RTTVAR) in seconds; `None` before the first sample.
    pub fn srtt_rttvar(&self) -> Option<(f64, f64)> {
        (self.observations > 0).then_some((self.srtt_s, self.rttvar_s))
    }
}

impl DelayEstimator for Rfc6298 {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        match self.srtt_rttvar() {
            Some((s, v)) => s + K * v,
            None => self.prior_bound_s,
        }
    }

    fn observe(&mut self, r: f64) -> Result<(), EstimateError> {
        check(r)?;
        if self.observations == 0 {
            self.srtt_s = r;
            self.rttvar_s = r / 2.0;
        } else {
            self.rttvar_s = (1.0 - BETA) * self.rttvar_s + BETA * (self.srtt_s - r).abs();
            self.srtt_s = (1.0 - ALPHA) * self.srtt_s + ALPHA * r;
        }
        self.observations += 1;
        Ok(())
    }

    fn internals(&self) -> Internals {
        let sv = self.srtt_rttvar();
        Internals {
            center_s: sv.map(|(s, _)| s),
            spread: sv.map(|(_, v)| v),
            multiplier: Some(K),
            observations: self.observations,
            influence: None,
            expert: None,
        }
    }

    fn reset(&mut self) {
        self.observations = 0;
        self.srtt_s = 0.0;
        self.rttvar_s = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_hand_computed_rfc_6298_steps() {
        let mut e = Rfc6298::new(0.2).unwrap();
        assert_eq!(e.bound_s(), 0.2);
        // R = 0.1: SRTT = 0.1, RTTVAR = 0.05, bound = 0.1 + 4 * 0.05 = 0.3.
        e.observe(0.1).unwrap();
        assert!((e.bound_s() - 0.3).abs() < 1e-15);
        // R' = 0.2: RTTVAR = 0.75 * 0.05 + 0.25 * |0.1 - 0.2| = 0.0625,
        // SRTT = 0.875 * 0.1 + 0.125 * 0.2 = 0.1125, bound = 0.1125 + 0.25 = 0.3625.
        e.observe(0.2).unwrap();
        let (s, v) = e.srtt_rttvar().unwrap();
        assert!((s - 0.1125).abs() < 1e-15 && (v - 0.0625).abs() < 1e-15);
        assert!((e.bound_s() - 0.3625).abs() < 1e-15);
        // R' = 0.1: RTTVAR = 0.75 * 0.0625 + 0.25 * 0.0125 = 0.05 (uses the old SRTT),
        // SRTT = 0.875 * 0.1125 + 0.0125 = 0.1109375, bound = 0.3109375.
        e.observe(0.1).unwrap();
        let (s, v) = e.srtt_rttvar().unwrap();
        assert!((s - 0.1109375).abs() < 1e-15 && (v - 0.05).abs() < 1e-15);
        assert!((e.bound_s() - 0.3109375).abs() < 1e-15);
    }

    #[test]
    fn constant_input_decays_rttvar_geometrically() {
        // After the first sample RTTVAR = c/2 and |SRTT - R| = 0, so RTTVAR_n = (c/2) 0.75^n.
        let mut e = Rfc6298::new(0.2).unwrap();
        let c = 0.04;
        for _ in 0..11 {
            e.observe(c).unwrap();
        }
        let (s, v) = e.srtt_rttvar().unwrap();
        assert!((s - c).abs() < 1e-15);
        assert!((v - c / 2.0 * 0.75f64.powi(10)).abs() < 1e-15);
    }
}
