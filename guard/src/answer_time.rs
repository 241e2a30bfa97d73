//! Deadlines that fit the policy (issue 10, item 4): a bound on each policy's query round trip,
//! learned online like the computation-time bound, and the deadlines derived from it.
//!
//! For every policy the guard queries (primary, backup, and a swap candidate from its health
//! probes on) an [`AnswerTime`] runs one of the project's estimators ([`crate::estimators`],
//! `[guard.adaptive_deadlines] estimator`, default [`DEFAULT_ESTIMATOR`]) on the round trips of
//! its queries, measured on the clock passed in (send to answer). A query that timed out is
//! observed as the time it was waited for: its answer time is at least that (a censored
//! sample), so a policy that became slower for good raises its own bound instead of timing out
//! forever. Until [`AdaptiveDeadlineConfig::warmup_queries`] round trips are seen the bound is
//! unknown and the configured deadlines are used.
//!
//! With the bound `b` (s), the multiplier `k`, horizon `N`:
//!
//! ```text
//! query deadline  q = min(query_deadline_s, max(query_floor_s, k b))
//! policy part     P = N b + q        (N queries at the bound, one of them as slow as allowed)
//! cycle deadline  c = min(cycle_deadline_s, P + cycle_margin_s)
//! ```
//!
//! the same rule `guard ctl probe` sizes deadlines by (docs/live.md, "Sizing the deadlines"),
//! with the learned bound in place of the probe's percentiles. A cycle that also queries the
//! backup (the primary failed) may take both policies' parts: the backup's cycle deadline is
//! `min(cycle_deadline_s, P_primary + P_backup + cycle_margin_s)`. The configured deadlines are
//! hard upper limits: the effective ones never exceed them (so this is on by default), and a
//! policy that hangs times out at the effective query deadline, at the latest at the
//! configured one. A sudden slowdown beyond `k b` (and the floor) is a timeout fault.

use serde::{Deserialize, Serialize};

use crate::clock::secs_to_ns;
use crate::estimators::{from_spec, DelayEstimator, EstimateError};

/// The estimator of the round-trip bound by default: the largest of the last 2000 round trips
/// (about 10 s of an 8-query horizon at 25 Hz). A scheduling hiccup on a loaded machine is a
/// rare, large round trip that a quantile tracker at 1 % does not see; the window maximum
/// keeps it for the window's length.
pub const DEFAULT_ESTIMATOR: &str = "window_max:2000";

/// `[guard.adaptive_deadlines]`.
///
/// ```toml
/// [adaptive_deadlines]
/// enabled = true                  # derive the deadlines from each policy's answer time
/// estimator = "window_max:2000"   # any guard::estimators spec, on the query round trips
/// multiplier = 3.0                # k: query deadline = k x the bound
/// query_floor_s = 0.01            # the query deadline is never shorter (scheduling allowance)
/// cycle_margin_s = 0.01           # QP, shift and bookkeeping on top of the queries
/// warmup_queries = 100            # round trips seen before the bound is used
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptiveDeadlineConfig {
    pub enabled: bool,
    pub estimator: String,
    pub multiplier: f64,
    pub query_floor_s: f64,
    pub cycle_margin_s: f64,
    pub warmup_queries: u32,
}

impl Default for AdaptiveDeadlineConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            estimator: DEFAULT_ESTIMATOR.into(),
            multiplier: 3.0,
            query_floor_s: 0.01,
            cycle_margin_s: 0.01,
            warmup_queries: 100,
        }
    }
}

/// The deadlines in force for one policy (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EffectiveDeadlines {
    /// Per query.
    pub query_s: f64,
    /// From the cycle's start to the end of this policy's queries.
    pub cycle_s: f64,
    /// The policy's share of a cycle, `N b + q` (the configured cycle deadline while unknown).
    pub policy_part_s: f64,
    /// The learned round-trip bound (`None`: still warming up, or adaptive deadlines off).
    pub bound_s: Option<f64>,
}

impl EffectiveDeadlines {
    /// The configured deadlines, as they are.
    pub fn configured(query_s: f64, cycle_s: f64) -> Self {
        Self {
            query_s,
            cycle_s,
            policy_part_s: cycle_s,
            bound_s: None,
        }
    }

    pub fn query_ns(&self) -> u64 {
        secs_to_ns(self.query_s)
    }
}

/// The rule of the module docs: deadlines for a policy whose round trips are bounded by
/// `bound_s`, within the hard limits `query_limit_s` / `cycle_limit_s`.
pub fn derive(
    cfg: &AdaptiveDeadlineConfig,
    bound_s: Option<f64>,
    horizon: usize,
    query_limit_s: f64,
    cycle_limit_s: f64,
) -> EffectiveDeadlines {
    match bound_s.filter(|b| cfg.enabled && b.is_finite() && *b >= 0.0) {
        None => EffectiveDeadlines::configured(query_limit_s, cycle_limit_s),
        Some(b) => {
            let query_s = (cfg.multiplier * b)
                .max(cfg.query_floor_s)
                .min(query_limit_s);
            let policy_part_s = horizon as f64 * b + query_s;
            EffectiveDeadlines {
                query_s,
                cycle_s: (policy_part_s + cfg.cycle_margin_s).min(cycle_limit_s),
                policy_part_s,
                bound_s: Some(b),
            }
        }
    }
}

/// A bound on one policy's query round trip, learned online.
pub struct AnswerTime {
    estimator: Box<dyn DelayEstimator + Send>,
    warmup: u64,
    observations: u64,
    timeouts: u64,
    max_s: f64,
}

impl std::fmt::Debug for AnswerTime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AnswerTime")
            .field("estimator", &self.estimator.name())
            .field("observations", &self.observations)
            .field("bound_s", &self.bound_s())
            .finish_non_exhaustive()
    }
}

impl AnswerTime {
    /// A fresh tracker (no observations) with `cfg`'s estimator.
    pub fn new(cfg: &AdaptiveDeadlineConfig) -> Result<Self, EstimateError> {
        Ok(Self {
            estimator: from_spec(&cfg.estimator)?,
            warmup: u64::from(cfg.warmup_queries),
            observations: 0,
            timeouts: 0,
            max_s: 0.0,
        })
    }

    /// One query's round trip, ns (answered, or waited for until it timed out: `timed_out`).
    pub fn observe_ns(&mut self, round_trip_ns: u64, timed_out: bool) {
        let s = round_trip_ns as f64 * 1e-9;
        if self.estimator.observe(s).is_ok() {
            self.observations += 1;
            self.timeouts += u64::from(timed_out);
            self.max_s = self.max_s.max(s);
        }
    }

    /// The bound once warmed up.
    pub fn bound_s(&self) -> Option<f64> {
        (self.observations >= self.warmup.max(1))
            .then(|| self.estimator.bound_s())
            .filter(|b| b.is_finite() && *b >= 0.0)
    }

    /// Round trips observed.
    pub fn observations(&self) -> u64 {
        self.observations
    }

    /// Of them, timed out.
    pub fn timeouts(&self) -> u64 {
        self.timeouts
    }

    /// The largest round trip observed (s; 0 before the first).
    pub fn max_s(&self) -> f64 {
        self.max_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> AdaptiveDeadlineConfig {
        AdaptiveDeadlineConfig {
            warmup_queries: 10,
            ..Default::default()
        }
    }

    #[test]
    fn the_rule_clamps_between_the_floor_and_the_configured_limits() {
        let c = cfg();
        // Unknown bound: the configured values as they are.
        assert_eq!(
            derive(&c, None, 8, 0.05, 0.1),
            EffectiveDeadlines::configured(0.05, 0.1)
        );
        // A fast policy: the floor, and N b + q + margin.
        let d = derive(&c, Some(0.0002), 8, 0.05, 0.1);
        assert_eq!(d.query_s, 0.01);
        assert!((d.cycle_s - (8.0 * 0.0002 + 0.01 + 0.01)).abs() < 1e-15);
        // k b between the floor and the limit.
        let d = derive(&c, Some(0.005), 8, 0.05, 0.1);
        assert!((d.query_s - 0.015).abs() < 1e-15);
        assert!((d.cycle_s - (0.04 + 0.015 + 0.01)).abs() < 1e-15);
        // A slow policy: never beyond the configured limits.
        let d = derive(&c, Some(0.04), 8, 0.05, 0.1);
        assert_eq!((d.query_s, d.cycle_s), (0.05, 0.1));
        // A floor above the limit: the limit.
        assert_eq!(derive(&c, Some(0.0), 8, 0.005, 0.03).query_s, 0.005);
        // Off: the configured values.
        let off = AdaptiveDeadlineConfig {
            enabled: false,
            ..c
        };
        assert_eq!(
            derive(&off, Some(0.001), 8, 0.05, 0.1),
            EffectiveDeadlines::configured(0.05, 0.1)
        );
    }

    #[test]
    fn the_bound_is_unknown_until_warmed_up() {
        let mut a = AnswerTime::new(&cfg()).unwrap();
        for k in 0..9 {
            a.observe_ns(1_000_000 + k, false);
            assert_eq!(a.bound_s(), None);
        }
        a.observe_ns(2_000_000, true);
        assert_eq!(a.bound_s(), Some(0.002));
        assert_eq!((a.observations(), a.timeouts()), (10, 1));
        assert_eq!(a.max_s(), 0.002);
    }

    proptest::proptest! {
        /// Whatever the bound, the effective deadlines stay within the floor (or the limit
        /// below it) and the configured limits, and the query deadline fits in the cycle's.
        #[test]
        fn never_beyond_the_configured_limits(
            b in 0.0f64..2.0, q in 0.0001f64..1.0, extra in 0.0f64..1.0, n in 1usize..64,
        ) {
            let c = cfg();
            let cyc = (q + extra).min(1.0);
            let d = derive(&c, Some(b), n, q, cyc);
            proptest::prop_assert!(d.query_s <= q && d.cycle_s <= cyc);
            proptest::prop_assert!(d.query_s >= c.query_floor_s.min(q));
            proptest::prop_assert!(d.query_s <= d.cycle_s);
        }
    }
}
