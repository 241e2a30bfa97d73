//! Scoring estimators on a trace: coverage, margins, misses.
//!
//! Each estimator walks the trace once: before sample `n` it states its bound, then observes the
//! sample. Sample 0 initialises every estimator (INFLUENCE's Eq. 3a has no bound before it), so
//! scoring starts at sample 1 and every estimator is scored on the same `len - 1` samples.

use serde::Serialize;

use super::{constant::Constant, from_spec, DelayEstimator, EstimateError, Internals};

/// The estimators `guard estimate` compares by default. `constant_max` is the trace maximum, a
/// hindsight oracle no online estimator can know.
pub const DEFAULT_LINEUP: [&str; 16] = [
    "influence",
    "influence_variance",
    "influence_innovation",
    "calibrated:0.01",
    "calibrated:0.05",
    "conformal:0.01",
    "conformal:0.05",
    "aci_quantile:0.01",
    "aci_quantile:0.05",
    "constant:0.2",
    "constant_max",
    "window_max:30",
    "ewma:3",
    "rfc6298",
    "p2:0.99",
    "p2:0.95",
];

/// One estimator's score on one trace.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Score {
    /// Samples scored (all but the first).
    pub scored: usize,
    /// Samples at or under the bound made before they were seen.
    pub covered: usize,
    /// Samples above the bound.
    pub misses: usize,
    /// `covered / scored`.
    pub coverage: f64,
    /// Mean of `bound - measured` (s), over all scored samples (negative on misses).
    pub mean_margin_s: f64,
    /// 95th percentile (nearest rank) of `bound - measured` (s).
    pub p95_margin_s: f64,
    /// Mean of `measured - bound` over the misses (s); 0 without misses.
    pub mean_excess_s: f64,
    /// The largest bound stated on a scored sample (s): how far one bad bound can throw the
    /// guard's state shift.
    pub max_bound_s: f64,
}

/// A score with the bounds it came from.
#[derive(Debug, Clone)]
pub struct Run {
    pub name: String,
    pub score: Score,
    /// The bound stated before each sample (index-aligned with the trace; entry 0 is the prior).
    pub bounds_s: Vec<f64>,
    /// The estimator's internals after the last sample.
    pub final_internals: Internals,
}

/// Builds an estimator for a trace: `constant_max` becomes a constant at the trace maximum
/// (hindsight), anything else goes to [`from_spec`].
pub fn for_trace(
    spec: &str,
    trace: &[f64],
) -> Result<Box<dyn DelayEstimator + Send>, EstimateError> {
    if spec.trim() == "constant_max" {
        let max = trace.iter().copied().fold(0.0, f64::max);
        let mut c = Constant::new(max)?;
        c.name = "constant_max".into();
        return Ok(Box::new(c));
    }
    from_spec(spec)
}

/// Runs `est` over `trace` and scores it.
pub fn run(est: &mut dyn DelayEstimator, trace: &[f64]) -> Result<Run, EstimateError> {
    let mut bounds_s = Vec::with_capacity(trace.len());
    for &t in trace {
        bounds_s.push(est.bound_s());
        est.observe(t)?;
    }
    Ok(Run {
        name: est.name().to_string(),
        score: score(&bounds_s, trace),
        bounds_s,
        final_internals: est.internals(),
    })
}

/// Scores `bounds_s[n]` against `trace[n]` for `n >= 1`.
pub fn score(bounds_s: &[f64], trace: &[f64]) -> Score {
    let max_bound_s = bounds_s.iter().skip(1).copied().fold(f64::NAN, f64::max);
    let pairs = bounds_s.iter().zip(trace).skip(1);
    let mut margins: Vec<f64> = pairs.map(|(b, t)| b - t).collect();
    let scored = margins.len();
    let misses = margins.iter().filter(|m| **m < 0.0).count();
    let covered = scored - misses;
    let sum: f64 = margins.iter().sum();
    let excess: f64 = margins.iter().filter(|m| **m < 0.0).map(|m| -m).sum();
    margins.sort_by(f64::total_cmp);
    let p95 = if scored == 0 {
        f64::NAN
    } else {
        let rank = ((0.95 * scored as f64).ceil() as usize).clamp(1, scored);
        margins[rank - 1]
    };
    let div = |a: f64, n: usize| if n == 0 { f64::NAN } else { a / n as f64 };
    Score {
        scored,
        covered,
        misses,
        coverage: div(covered as f64, scored),
        mean_margin_s: div(sum, scored),
        p95_margin_s: p95,
        mean_excess_s: if misses == 0 {
            0.0
        } else {
            excess / misses as f64
        },
        max_bound_s,
    }
}

/// Runs every spec of `lineup` on `trace`.
pub fn run_lineup<S: AsRef<str>>(lineup: &[S], trace: &[f64]) -> Result<Vec<Run>, EstimateError> {
    lineup
        .iter()
        .map(|spec| {
            let mut est = for_trace(spec.as_ref(), trace)?;
            run(est.as_mut(), trace)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn score_counts_and_margins_by_hand() {
        // Sample 0 is not scored. Margins: 0.1-0.05 = 0.05, 0.1-0.2 = -0.1, 0.3-0.3 = 0 (covered).
        let s = score(&[9.0, 0.1, 0.1, 0.3], &[0.0, 0.05, 0.2, 0.3]);
        assert_eq!((s.scored, s.covered, s.misses), (3, 2, 1));
        assert!((s.coverage - 2.0 / 3.0).abs() < 1e-15);
        assert!((s.mean_margin_s - (0.05 - 0.1 + 0.0) / 3.0).abs() < 1e-15);
        assert!((s.mean_excess_s - 0.1).abs() < 1e-15);
        // Nearest rank ceil(0.95 * 3) = 3rd smallest = 0.05.
        assert!((s.p95_margin_s - 0.05).abs() < 1e-15);
        assert_eq!(s.max_bound_s, 0.3); // the prior (9.0) is not scored
    }

    #[test]
    fn constant_max_is_the_trace_maximum_and_covers_everything() {
        let trace = [0.01, 0.05, 0.02, 0.04];
        let mut e = for_trace("constant_max", &trace).unwrap();
        assert_eq!(e.name(), "constant_max");
        let r = run(e.as_mut(), &trace).unwrap();
        assert_eq!(r.score.misses, 0);
        assert_eq!(r.bounds_s, vec![0.05; 4]);
    }

    #[test]
    fn bounds_are_made_before_the_sample() {
        // window_max:1 bounds sample n by sample n-1 exactly.
        let trace = [0.03, 0.01, 0.02, 0.05, 0.04];
        let mut e = from_spec("window_max:1").unwrap();
        let r = run(e.as_mut(), &trace).unwrap();
        assert_eq!(&r.bounds_s[1..], &trace[..4]);
        assert_eq!(r.score.misses, 2); // 0.02 > 0.01 and 0.05 > 0.02
    }
}
