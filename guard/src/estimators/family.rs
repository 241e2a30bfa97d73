//! The estimator comparison on a family of traces (issue 18): per target miss rate, every
//! estimator's coverage error and mean margin on every trace, and its margin against the best
//! *other* baseline that reaches the same coverage.
//!
//! Definitions, per trace and target `alpha`:
//!
//! - **coverage error**: coverage minus `1 - alpha` (percentage points; negative: too many
//!   misses). The goal is `|error| <= 1` point on every trace of at least 500 samples.
//! - **reaching the same coverage**: a baseline reaches estimator E's coverage when its own
//!   coverage is at least `min(coverage of E, 1 - alpha)`: as much as E achieved, but never more
//!   than the target asks (over-covering E is not held against the baselines).
//! - **margin ratio**: E's mean margin over the smallest mean margin among the other baselines
//!   that reach its coverage, chosen per trace (a hindsight choice no online estimator can
//!   make). Below 1: E is tighter than every baseline that is as safe. When no other baseline
//!   reaches E's coverage the ratio is undefined and counts as a win (reported separately).
//!   An estimator whose mean margin is not positive (it misses about half the samples, like
//!   the paper's literal variance bound) is no bound: no ratio, no win.
//!
//! The *candidates* (`conformal`) are compared against the baselines only; a baseline is
//! compared against the other baselines.

use rayon::prelude::*;
use serde::Serialize;

use super::evaluate::{run, Score};
use super::{from_spec, EstimateError};
use plant::compute_delay::{builtin, family, FamilyMember};

/// Traces at least this long must meet the coverage goal.
pub const MIN_SAMPLES_FOR_COVERAGE: usize = 500;

/// The baselines compared at target `alpha`: the paper's INFLUENCE and its spreads, the
/// calibrated mode, the baselines of DESIGN.md, and ACI on a rolling quantile.
pub fn baselines(alpha: f64) -> Vec<String> {
    let mut v: Vec<String> = [
        "influence",
        "influence_variance",
        "influence_innovation",
        "constant:0.2",
        "window_max:30",
        "ewma:3",
        "rfc6298",
        "p2:0.99",
        "p2:0.95",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.push(format!("calibrated:{alpha}"));
    v.push(format!("aci_quantile:{alpha}"));
    v
}

/// The candidates at target `alpha`.
pub fn candidates(alpha: f64) -> Vec<String> {
    vec![format!("conformal:{alpha}")]
}

/// One trace of an evaluation.
#[derive(Debug, Clone)]
pub struct Trace {
    pub name: String,
    /// Load class (`stationary`, ..., or `real` for the authors' logs).
    pub class: String,
    pub values: Vec<f64>,
}

/// The family members `0..count` of `seed` and the three bundled real traces.
pub fn traces(count: usize, seed: u64) -> Result<Vec<Trace>, EstimateError> {
    let spec_err = |m: &FamilyMember, e: plant::compute_delay::SpecError| EstimateError::Spec {
        spec: m.name(),
        reason: e.to_string(),
    };
    let mut out = Vec::with_capacity(count + 3);
    for m in family(count, seed) {
        out.push(Trace {
            name: m.name(),
            class: m.class.to_string(),
            values: m.generate().map_err(|e| spec_err(&m, e))?,
        });
    }
    for name in builtin::names() {
        if let Some(values) = builtin::values(name) {
            out.push(Trace {
                name: name.to_string(),
                class: "real".into(),
                values,
            });
        }
    }
    Ok(out)
}

/// One estimator on one trace.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    pub estimator: String,
    pub score: Score,
    /// Coverage minus `1 - alpha`.
    pub coverage_error: f64,
    /// The best other baseline reaching this coverage and its mean margin (s).
    pub best_other: Option<(String, f64)>,
    /// Mean margin over the best other baseline's (`None` without one, or when this mean
    /// margin is not positive: an estimator that misses half the samples is no bound to
    /// compare).
    pub margin_ratio: Option<f64>,
}

impl Cell {
    /// A bound at all (positive mean margin), and tighter than (or as tight as) every other
    /// baseline that is as safe, or none is.
    pub fn wins(&self) -> bool {
        self.score.mean_margin_s > 0.0 && self.margin_ratio.is_none_or(|r| r <= 1.0)
    }
}

/// One trace at one target.
#[derive(Debug, Clone, Serialize)]
pub struct TraceResult {
    pub name: String,
    pub class: String,
    pub samples: usize,
    pub cells: Vec<Cell>,
}

/// Summary of one estimator over the family at one target.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub estimator: String,
    pub candidate: bool,
    pub traces: usize,
    /// Traces of at least [`MIN_SAMPLES_FOR_COVERAGE`] samples, and those within one point.
    pub long_traces: usize,
    pub within_one_point: usize,
    /// Largest and median `|coverage error|` over the long traces (fractions).
    pub worst_abs_coverage_error: f64,
    pub median_abs_coverage_error: f64,
    /// Median over traces of the mean margin (s).
    pub median_mean_margin_s: f64,
    /// Traces where it is a bound (positive mean margin) and needs at most the margin of the
    /// best other baseline reaching its coverage (or none does).
    pub wins: usize,
    /// Of those, traces where no other baseline reached its coverage.
    pub unmatched: usize,
    /// [`Summary::wins`] with the ACI rolling quantile left out of the comparators: against
    /// DESIGN.md's baselines, INFLUENCE and the calibrated mode only.
    pub wins_without_aci: usize,
    /// Per other baseline: traces where this estimator needs no more margin than it, or it
    /// does not reach this estimator's coverage (capped at the target).
    pub head_to_head: Vec<(String, usize)>,
    /// Median and 90th percentile of the margin ratio (traces with a ratio).
    pub median_ratio: f64,
    pub p90_ratio: f64,
}

/// The evaluation at one target.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub alpha: f64,
    pub traces: Vec<TraceResult>,
    pub summaries: Vec<Summary>,
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

/// Scores every baseline and the default candidates at target `alpha` on every trace (in
/// parallel).
pub fn evaluate(alpha: f64, traces: &[Trace]) -> Result<Report, EstimateError> {
    evaluate_with(alpha, traces, &candidates(alpha))
}

/// [`evaluate`] with other candidates; `{alpha}` in a spec is replaced by the target.
pub fn evaluate_with(
    alpha: f64,
    traces: &[Trace],
    candidates: &[String],
) -> Result<Report, EstimateError> {
    let base = baselines(alpha);
    let cand: Vec<String> = candidates
        .iter()
        .map(|c| c.replace("{alpha}", &alpha.to_string()))
        .collect();
    let results: Vec<TraceResult> = traces
        .par_iter()
        .map(|t| evaluate_trace(alpha, &base, &cand, t))
        .collect::<Result<_, _>>()?;
    let mut summaries = Vec::new();
    for (i, name) in base.iter().chain(&cand).enumerate() {
        let cells: Vec<(&TraceResult, &Cell)> = results.iter().map(|r| (r, &r.cells[i])).collect();
        let long: Vec<f64> = cells
            .iter()
            .filter(|(r, _)| r.samples >= MIN_SAMPLES_FOR_COVERAGE)
            .map(|(_, c)| c.coverage_error.abs())
            .collect();
        let mut long_sorted = long.clone();
        let mut margins: Vec<f64> = cells.iter().map(|(_, c)| c.score.mean_margin_s).collect();
        let mut ratios: Vec<f64> = cells.iter().filter_map(|(_, c)| c.margin_ratio).collect();
        let target = 1.0 - alpha;
        let as_good = |r: &TraceResult, j: usize| {
            let (me, other) = (&r.cells[i].score, &r.cells[j].score);
            me.mean_margin_s > 0.0
                && (other.coverage < me.coverage.min(target)
                    || me.mean_margin_s <= other.mean_margin_s)
        };
        let head_to_head = (0..base.len())
            .filter(|&j| j != i)
            .map(|j| {
                let n = results.iter().filter(|r| as_good(r, j)).count();
                (base[j].clone(), n)
            })
            .collect();
        let wins_without_aci = results
            .iter()
            .filter(|r| {
                (0..base.len())
                    .filter(|&j| j != i && !base[j].starts_with("aci_quantile"))
                    .all(|j| as_good(r, j))
            })
            .count();
        summaries.push(Summary {
            estimator: name.clone(),
            candidate: i >= base.len(),
            traces: cells.len(),
            long_traces: long.len(),
            within_one_point: long.iter().filter(|e| **e <= 0.01).count(),
            worst_abs_coverage_error: long.iter().copied().fold(0.0, f64::max),
            median_abs_coverage_error: quantile(&mut long_sorted, 0.5),
            median_mean_margin_s: quantile(&mut margins, 0.5),
            wins: cells.iter().filter(|(_, c)| c.wins()).count(),
            unmatched: cells
                .iter()
                .filter(|(_, c)| c.wins() && c.best_other.is_none())
                .count(),
            wins_without_aci,
            head_to_head,
            median_ratio: quantile(&mut ratios.clone(), 0.5),
            p90_ratio: quantile(&mut ratios, 0.9),
        });
    }
    Ok(Report {
        alpha,
        traces: results,
        summaries,
    })
}

/// The smallest mean margin among the baselines (`scores[..n_baselines]`) other than `i` whose
/// coverage is at least `min(coverage of i, target)`.
fn best_other(
    scores: &[(String, Score)],
    n_baselines: usize,
    i: usize,
    target: f64,
) -> Option<(String, f64)> {
    let need = scores[i].1.coverage.min(target);
    scores[..n_baselines]
        .iter()
        .enumerate()
        .filter(|(j, (_, b))| *j != i && b.coverage >= need)
        .map(|(_, (n, b))| (n.clone(), b.mean_margin_s))
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

fn evaluate_trace(
    alpha: f64,
    base: &[String],
    cand: &[String],
    t: &Trace,
) -> Result<TraceResult, EstimateError> {
    let mut scores = Vec::with_capacity(base.len() + cand.len());
    for spec in base.iter().chain(cand) {
        let mut e = from_spec(spec)?;
        scores.push((e.name().to_string(), run(e.as_mut(), &t.values)?.score));
    }
    let target = 1.0 - alpha;
    let cells = scores
        .iter()
        .enumerate()
        .map(|(i, (name, s))| {
            let best_other = best_other(&scores, base.len(), i, target);
            let margin_ratio =
                best_other
                    .as_ref()
                    .filter(|_| s.mean_margin_s > 0.0)
                    .map(|(_, m)| {
                        if *m > 0.0 {
                            s.mean_margin_s / m
                        } else {
                            f64::INFINITY
                        }
                    });
            Cell {
                estimator: name.clone(),
                score: s.clone(),
                coverage_error: s.coverage - target,
                best_other,
                margin_ratio,
            }
        })
        .collect();
    Ok(TraceResult {
        name: t.name.clone(),
        class: t.class.clone(),
        samples: t.values.len(),
        cells,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(cov: f64, margin: f64) -> Score {
        Score {
            scored: 100,
            covered: (cov * 100.0) as usize,
            misses: 100 - (cov * 100.0) as usize,
            coverage: cov,
            mean_margin_s: margin,
            p95_margin_s: margin,
            mean_excess_s: 0.0,
            max_bound_s: margin,
        }
    }

    #[test]
    fn the_best_other_baseline_must_reach_the_coverage_capped_at_the_target() {
        let named = |v: &[(f64, f64)]| -> Vec<(String, Score)> {
            v.iter()
                .enumerate()
                .map(|(i, (c, m))| (format!("e{i}"), cell(*c, *m)))
                .collect()
        };
        // Three baselines and a candidate (index 3).
        let s = named(&[(0.985, 2.0), (0.99, 1.5), (0.98, 1.0), (0.995, 1.2)]);
        // e0 (98.5 %): e2 does not reach it; e1 does.
        assert_eq!(best_other(&s, 3, 0, 0.99), Some(("e1".into(), 1.5)));
        // The candidate over-covers (99.5 %): baselines need only the target, 99 %: e1.
        assert_eq!(best_other(&s, 3, 3, 0.99), Some(("e1".into(), 1.5)));
        // e1 itself is not its own comparator, and nobody else reaches 99 %.
        assert_eq!(best_other(&s, 3, 1, 0.99), None);
        // A candidate is never a comparator: e2 (98 %) is beaten only by baselines.
        assert_eq!(best_other(&s, 3, 2, 0.99), Some(("e1".into(), 1.5)));
    }

    #[test]
    fn a_small_family_evaluates_every_estimator_on_every_trace() {
        let t = traces(6, 1).unwrap();
        assert_eq!(t.len(), 9); // one per class, plus the three real traces
        let r = evaluate(0.05, &t).unwrap();
        assert_eq!(r.traces.len(), 9);
        let n = baselines(0.05).len() + candidates(0.05).len();
        assert_eq!(r.summaries.len(), n);
        for tr in &r.traces {
            assert_eq!(tr.cells.len(), n);
            for c in &tr.cells {
                if let (Some((_, m)), Some(ratio)) = (&c.best_other, c.margin_ratio) {
                    assert!((ratio - c.score.mean_margin_s / m).abs() < 1e-12);
                }
            }
        }
        // constant:0.2 covers everything on these traces, so every estimator has a comparator.
        assert!(r.traces[0].cells.iter().all(|c| c.best_other.is_some()));
    }
}
