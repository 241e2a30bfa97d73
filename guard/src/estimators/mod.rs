//! Computation-time estimators behind one object-safe trait: INFLUENCE (the paper's filter), its
//! coverage-calibrated mode, and the baselines it is compared against.
//!
//! Every estimator answers the same question: before the next computation time is measured, what
//! upper bound should the guard shift its state by? [`DelayEstimator::bound_s`] is that bound
//! (made before the sample is seen); [`DelayEstimator::observe`] takes the measured value.
//!
//! Build one from a config string with [`from_spec`]:
//!
//! | spec | estimator |
//! | --- | --- |
//! | `influence[:key=value,...]` | INFLUENCE, `x + beta sqrt(p)` (keys: `beta`, `n_q`, `n_r`, `n_theta`, `epsilon`, `f_max`, `prior`) |
//! | `influence_variance[:...]` | INFLUENCE with the paper's literal `x + beta p` |
//! | `calibrated:<alpha>[,eta=..,beta0=..,...]` | INFLUENCE with an online-calibrated multiplier ([`calibrated`]) |
//! | `conformal:<alpha>[,eta=..,window=..,level_window=..,memory=..]` | conformal mixture of three experts with an adaptive-conformal correction, target miss rate `alpha` ([`conformal`]) |
//! | `aci_quantile:<alpha>[,window=..,gamma=..]` | Gibbs & Candès ACI on a rolling window quantile (baseline, [`aci_quantile`]) |
//! | `constant:<seconds>` | a fixed bound |
//! | `window_max:<W>` | maximum of the last `W` samples |
//! | `ewma:<k>[,weight=..]` | EWMA mean + `k` EWMA standard deviations |
//! | `rfc6298` | Jacobson/Karels SRTT + 4 RTTVAR (RFC 6298) |
//! | `p2:<quantile>` | P-square streaming quantile |
//!
//! Every spec also takes `prior=<seconds>`: the bound before the first observation (default
//! [`DEFAULT_PRIOR_BOUND_S`]). All estimators reject a non-finite or negative observation with
//! an error and leave their state unchanged; none allocates per update.

pub mod aci_quantile;
pub mod calibrated;
pub mod conformal;
pub mod constant;
pub mod evaluate;
pub mod ewma;
pub mod family;
pub mod influence;
pub mod p2;
pub mod rfc6298;
pub mod tail_window;
pub mod window_max;

use serde::Serialize;

pub use crate::influence::ObservationError;
use crate::influence::{InfluenceParams, InfluenceSnapshot, ParamError, Spread};

/// The estimator the guard ships with (`GuardConfig::default().delay`, guard/config/default.toml):
/// the conformal mixture at a 1 % target miss rate. It keeps its stated coverage on runs of any
/// length, where the paper's `influence` bound decays (72 % after 200 000 samples), and spends
/// less margin than the calibrated mode on 242 of the 243 evaluation traces (docs/influence.md,
/// "The shipped default").
pub const DEFAULT_SPEC: &str = "conformal:0.01";

/// The bound every estimator reports before its first observation (s): the constant worst case
/// of the paper's Exp B.
pub const DEFAULT_PRIOR_BOUND_S: f64 = 0.2;

/// An estimator error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    /// The observation was rejected; the estimator's state is unchanged.
    #[error(transparent)]
    Observation(#[from] ObservationError),
    /// A spec string could not be understood.
    #[error("estimator spec {spec:?}: {reason}")]
    Spec { spec: String, reason: String },
    /// A parameter is out of range.
    #[error(transparent)]
    Param(#[from] ParamError),
}

/// What an estimator's bound is made of, for telemetry. Fields an estimator does not have are
/// `None`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Internals {
    /// The central estimate the bound is built on (prediction, mean, SRTT) (s).
    pub center_s: Option<f64>,
    /// The spread term (s; s^2 for the literal-variance INFLUENCE).
    pub spread: Option<f64>,
    /// The multiplier of the spread (beta, k, 4).
    pub multiplier: Option<f64>,
    /// Observations taken.
    pub observations: u64,
    /// INFLUENCE filter internals (prediction, p prior, q, r, gamma...).
    pub influence: Option<InfluenceSnapshot>,
    /// The expert whose bound is used (`conformal`: `level`, `influence` or `last`).
    pub expert: Option<&'static str>,
}

/// A local upper bound on the next computation time, updated one measurement at a time.
///
/// Object safe: the guard holds a `Box<dyn DelayEstimator + Send>`.
pub trait DelayEstimator {
    /// The canonical spec of this estimator (e.g. `ewma:3`), used as its name in reports.
    fn name(&self) -> &str;
    /// Upper bound for the NEXT measurement (s), made before it is seen.
    fn bound_s(&self) -> f64;
    /// Takes one measured computation time (s). Non-finite or negative values are rejected and
    /// leave the state unchanged.
    fn observe(&mut self, measured_s: f64) -> Result<(), EstimateError>;
    /// Internals for telemetry.
    fn internals(&self) -> Internals;
    /// Forgets all observations.
    fn reset(&mut self);
}

/// Options parsed from `name:positional,key=value,...`.
pub(crate) struct SpecArgs<'a> {
    spec: &'a str,
    positional: Option<&'a str>,
    pairs: Vec<(&'a str, &'a str, bool)>,
}

impl<'a> SpecArgs<'a> {
    fn parse(spec: &'a str, args: Option<&'a str>) -> Result<Self, EstimateError> {
        let mut out = SpecArgs {
            spec,
            positional: None,
            pairs: Vec::new(),
        };
        let Some(args) = args else { return Ok(out) };
        for (i, item) in args.split(',').map(str::trim).enumerate() {
            if item.is_empty() {
                return Err(out.err("empty argument".into()));
            }
            match item.split_once('=') {
                Some((k, v)) => out.pairs.push((k.trim(), v.trim(), false)),
                None if i == 0 => out.positional = Some(item),
                None => {
                    return Err(out.err(format!(
                        "argument {item:?} must be key=value (only the first may be bare)"
                    )))
                }
            }
        }
        Ok(out)
    }

    fn err(&self, reason: String) -> EstimateError {
        EstimateError::Spec {
            spec: self.spec.to_string(),
            reason,
        }
    }

    fn number<T: std::str::FromStr>(&self, what: &str, v: &str) -> Result<T, EstimateError> {
        v.parse()
            .map_err(|_| self.err(format!("{what}: cannot parse {v:?} as a number")))
    }

    /// The required positional argument.
    fn required<T: std::str::FromStr>(&self, what: &str) -> Result<T, EstimateError> {
        let v = self
            .positional
            .ok_or_else(|| self.err(format!("missing {what}, e.g. `{}:<{what}>`", self.spec)))?;
        self.number(what, v)
    }

    fn no_positional(&self) -> Result<(), EstimateError> {
        match self.positional {
            Some(p) => Err(self.err(format!("unexpected argument {p:?}"))),
            None => Ok(()),
        }
    }

    /// An optional `key=value`, marked as used.
    fn key<T: std::str::FromStr>(&mut self, key: &str) -> Result<Option<T>, EstimateError> {
        let mut found = None;
        for i in 0..self.pairs.len() {
            let (k, v, _) = self.pairs[i];
            if k == key {
                found = Some(self.number(key, v)?);
                self.pairs[i].2 = true;
            }
        }
        Ok(found)
    }

    /// An optional `key=word`, marked as used.
    fn key_str(&mut self, key: &str) -> Option<&'a str> {
        let mut found = None;
        for pair in &mut self.pairs {
            if pair.0 == key {
                found = Some(pair.1);
                pair.2 = true;
            }
        }
        found
    }

    fn prior(&mut self) -> Result<f64, EstimateError> {
        check_prior(self.key("prior")?.unwrap_or(DEFAULT_PRIOR_BOUND_S))
    }

    /// Fails on any `key=value` not consumed.
    fn finish(&self) -> Result<(), EstimateError> {
        match self.pairs.iter().find(|(_, _, used)| !used) {
            Some((k, _, _)) => Err(self.err(format!("unknown option {k:?}"))),
            None => Ok(()),
        }
    }

    fn influence_params(&mut self, spread: Spread) -> Result<InfluenceParams, EstimateError> {
        let d = InfluenceParams::default();
        let p = InfluenceParams {
            n_q: self.key("n_q")?.unwrap_or(d.n_q),
            n_r: self.key("n_r")?.unwrap_or(d.n_r),
            n_theta: self.key("n_theta")?.unwrap_or(d.n_theta),
            beta: self.key("beta")?.unwrap_or(d.beta),
            epsilon: self.key("epsilon")?.unwrap_or(d.epsilon),
            f_max: self.key("f_max")?.unwrap_or(d.f_max),
            prior_bound_s: self.prior()?,
            spread,
        };
        p.validate()?;
        Ok(p)
    }
}

/// The spec names [`from_spec`] understands.
pub const SPEC_NAMES: [&str; 11] = [
    "influence",
    "influence_variance",
    "influence_innovation",
    "calibrated",
    "conformal",
    "aci_quantile",
    "constant",
    "window_max",
    "ewma",
    "rfc6298",
    "p2",
];

/// Builds an estimator from a config string (see the module table).
pub fn from_spec(spec: &str) -> Result<Box<dyn DelayEstimator + Send>, EstimateError> {
    let spec = spec.trim();
    let (name, args) = match spec.split_once(':') {
        Some((n, a)) => (n.trim(), Some(a)),
        None => (spec, None),
    };
    let mut a = SpecArgs::parse(spec, args)?;
    let est: Box<dyn DelayEstimator + Send> = match name {
        "influence" | "influence_variance" | "influence_innovation" => {
            a.no_positional()?;
            let spread = match name {
                "influence" => Spread::StdDev,
                "influence_variance" => Spread::Variance,
                _ => Spread::Innovation,
            };
            let p = a.influence_params(spread)?;
            Box::new(influence::InfluenceEstimator::new(p)?)
        }
        "calibrated" => {
            let alpha: f64 = a.required("alpha")?;
            let d = calibrated::CalibratedParams::default();
            let eta = a.key("eta")?.unwrap_or(d.eta);
            let beta0 = a.key("beta0")?;
            let spread = match a.key_str("spread") {
                None | Some("innovation") => Spread::Innovation,
                Some("std") => Spread::StdDev,
                Some(other) => {
                    return Err(a.err(format!(
                        "spread: expected `std` or `innovation`, got {other:?}"
                    )))
                }
            };
            let filter = a.influence_params(spread)?;
            let p = calibrated::CalibratedParams {
                alpha,
                eta,
                beta0: beta0.unwrap_or_else(|| calibrated::CalibratedParams::default_beta0(alpha)),
                filter,
            };
            Box::new(calibrated::Calibrated::new(p)?)
        }
        "conformal" => {
            let d = conformal::ConformalParams::default();
            let p = conformal::ConformalParams {
                alpha: a.required("alpha")?,
                eta: a.key("eta")?.unwrap_or(d.eta),
                window: a.key("window")?.unwrap_or(d.window),
                level_window: a.key("level_window")?.unwrap_or(d.level_window),
                memory: a.key("memory")?.unwrap_or(d.memory),
                prior_bound_s: a.prior()?,
                experts: match a.key_str("experts") {
                    None => d.experts,
                    Some(list) => {
                        let mut on = [false; conformal::N_EXPERTS];
                        for name in list.split('+').map(str::trim) {
                            let k = conformal::EXPERTS.iter().position(|e| *e == name);
                            let Some(k) = k else {
                                return Err(a.err(format!(
                                    "experts: unknown expert {name:?}; expected a `+` list of {}",
                                    conformal::EXPERTS.join(", ")
                                )));
                            };
                            on[k] = true;
                        }
                        on
                    }
                },
            };
            Box::new(conformal::Conformal::new(p)?)
        }
        "aci_quantile" => {
            let alpha: f64 = a.required("alpha")?;
            let window = a.key("window")?.unwrap_or(200);
            let gamma = a.key("gamma")?.unwrap_or(0.005);
            let prior = a.prior()?;
            Box::new(aci_quantile::AciQuantile::new(alpha, window, gamma, prior)?)
        }
        "constant" => {
            let s: f64 = a.required("seconds")?;
            Box::new(constant::Constant::new(s)?)
        }
        "window_max" => {
            let w: usize = a.required("W")?;
            let prior = a.prior()?;
            Box::new(window_max::WindowMax::new(w, prior)?)
        }
        "ewma" => {
            let k: f64 = a.required("k")?;
            let weight = a.key("weight")?.unwrap_or(ewma::DEFAULT_WEIGHT);
            let prior = a.prior()?;
            Box::new(ewma::Ewma::new(k, weight, prior)?)
        }
        "rfc6298" => {
            a.no_positional()?;
            let prior = a.prior()?;
            Box::new(rfc6298::Rfc6298::new(prior)?)
        }
        "p2" => {
            let q: f64 = a.required("quantile")?;
            let prior = a.prior()?;
            Box::new(p2::P2Quantile::new(q, prior)?)
        }
        other => {
            return Err(EstimateError::Spec {
                spec: spec.to_string(),
                reason: format!(
                    "unknown estimator {other:?}; expected one of {}",
                    SPEC_NAMES.join(", ")
                ),
            })
        }
    };
    a.finish()?;
    Ok(est)
}

/// Validates an observation for any estimator.
pub(crate) fn check(measured_s: f64) -> Result<(), EstimateError> {
    Ok(crate::influence::check_observation(measured_s)?)
}

/// Validates a prior bound (finite, >= 0).
pub(crate) fn check_prior(prior_bound_s: f64) -> Result<f64, EstimateError> {
    if prior_bound_s.is_finite() && prior_bound_s >= 0.0 {
        Ok(prior_bound_s)
    } else {
        Err(param_err(
            "prior",
            format!("must be finite and >= 0, got {prior_bound_s}"),
        ))
    }
}

/// A spec-level parameter error.
pub(crate) fn param_err(field: &'static str, reason: String) -> EstimateError {
    EstimateError::Param(ParamError { field, reason })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spec_builds_and_names_itself() {
        for (spec, name) in [
            ("influence", "influence"),
            ("influence_variance", "influence_variance"),
            ("influence:beta=3", "influence:beta=3"),
            ("calibrated:0.01", "calibrated:0.01"),
            ("conformal:0.01", "conformal:0.01"),
            (
                "conformal:0.05,eta=0.2,window=128",
                "conformal:0.05,eta=0.2,window=128",
            ),
            (
                "conformal:0.05,experts=level+last",
                "conformal:0.05,experts=level+last",
            ),
            ("aci_quantile:0.01", "aci_quantile:0.01"),
            (
                "aci_quantile:0.05,window=100",
                "aci_quantile:0.05,window=100",
            ),
            ("constant:0.2", "constant:0.2"),
            ("window_max:30", "window_max:30"),
            ("ewma:3", "ewma:3"),
            ("rfc6298", "rfc6298"),
            ("p2:0.99", "p2:0.99"),
        ] {
            let e = from_spec(spec).unwrap_or_else(|e| panic!("{spec}: {e}"));
            assert_eq!(e.name(), name);
            assert_eq!(e.bound_s(), DEFAULT_PRIOR_BOUND_S, "{spec}");
        }
        assert_eq!(from_spec("rfc6298:prior=0.5").unwrap().bound_s(), 0.5);
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        let msg = |s: &str| match from_spec(s) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("{s} should fail"),
        };
        assert!(msg("kalman").contains("unknown estimator"));
        assert!(msg("window_max").contains("missing W"));
        assert!(msg("window_max:0").contains("W"));
        assert!(msg("window_max:abc").contains("cannot parse"));
        assert!(msg("ewma:3,wieght=0.1").contains("unknown option \"wieght\""));
        assert!(msg("influence:n_r=1").contains("n_r"));
        assert!(msg("influence:beta=-1").contains("beta"));
        assert!(msg("influence:5").contains("unexpected argument"));
        assert!(msg("calibrated:1.5").contains("alpha"));
        assert!(msg("calibrated:0.01,eta=0").contains("eta"));
        assert!(msg("conformal").contains("missing alpha"));
        assert!(msg("conformal:0.7").contains("alpha"));
        assert!(msg("conformal:0.01,window=2").contains("window"));
        assert!(msg("conformal:0.01,beta=3").contains("unknown option \"beta\""));
        assert!(msg("conformal:0.01,experts=level+kalman").contains("kalman"));
        assert!(msg("aci_quantile:0.01,gamma=-1").contains("gamma"));
        assert!(msg("p2:1").contains("quantile"));
        assert!(msg("constant:-1").contains("seconds"));
        assert!(msg("rfc6298:prior=-1").contains("prior"));
        assert!(msg("ewma:3,,").contains("empty argument"));
    }

    #[test]
    fn every_estimator_rejects_bad_observations_without_changing_state() {
        for spec in [
            "influence",
            "influence_variance",
            "calibrated:0.05",
            "conformal:0.05",
            "aci_quantile:0.05",
            "constant:0.2",
            "window_max:4",
            "ewma:3",
            "rfc6298",
            "p2:0.9",
        ] {
            let mut e = from_spec(spec).unwrap();
            for v in [0.02, 0.03, 0.025, 0.04, 0.021, 0.05, 0.02] {
                e.observe(v).unwrap();
            }
            let before = (e.bound_s(), e.internals());
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.001] {
                assert!(
                    matches!(e.observe(bad), Err(EstimateError::Observation(_))),
                    "{spec} {bad}"
                );
                assert_eq!(e.bound_s(), before.0, "{spec}");
                assert_eq!(format!("{:?}", e.internals()), format!("{:?}", before.1));
            }
            e.reset();
            assert_eq!(e.bound_s(), DEFAULT_PRIOR_BOUND_S, "{spec} after reset");
        }
    }

    #[test]
    fn estimators_are_send_boxes() {
        fn takes(_: Box<dyn DelayEstimator + Send>) {}
        takes(from_spec("influence").unwrap());
    }
}
