//! Conformal mixture: the tightest bound at a stated miss rate `alpha`, from three conformal
//! experts, an online choice between them, and an adaptive-conformal correction on top.
//!
//! # Rule
//!
//! Each *expert* `k` has a centre `c_k` known before the sample and keeps the last `W_k` of its
//! residuals `t - c_k` in a sliding window; its bound is the centre plus the empirical
//! `1 - alpha` quantile of those residuals (split-conformal prediction on a rolling calibration
//! set):
//!
//! | expert | centre `c_k` | window | what it is good at |
//! | --- | --- | --- | --- |
//! | `level` | 0 (the bound is a quantile of the times themselves) | `level_window` (1024) | i.i.d. load: stationary, bimodal, heavy tails |
//! | `influence` | INFLUENCE's prediction `x_{n|n-1}` (Eq. 3b) | `window` (256) | drifts and steps |
//! | `last` | the previous sample `t_{n-1}` | `window` (256) | persistent regimes: bursts, throttling |
//!
//! The quantile is the type-6 order statistic interpolation at rank `h = (1 - alpha)(m + 1)` of
//! the `m` residuals (which has expected coverage `1 - alpha` for exchangeable residuals).
//! While `h > m` (fewer than `1/alpha - 1` residuals: the first 99 samples at 1 %) it lies
//! beyond the largest residual and is extrapolated with an exponential tail fitted to the upper
//! half of the window: `max + b ln(1 / (alpha (m + 1)))`, `b` the mean upper spacing (the
//! maximum-likelihood exponential scale from the top order statistics). That is what keeps the
//! first hundred bounds tight without giving up the miss rate.
//!
//! The *choice*: every expert is scored on every sample by the pinball (quantile) loss at level
//! `1 - alpha` of its bound, `rho(u) = (1 - alpha) u` for `u = t - b > 0`, `alpha (b - t)`
//! otherwise, discounted with memory `memory` samples; the bound of the expert with the
//! smallest discounted loss is used. Minimising the expected pinball loss is what a `1 - alpha`
//! quantile does, so this picks, per stretch of the trace, the expert whose bounds are closest
//! to the true conditional quantile: tight where it covers, not short where it misses.
//!
//! The *correction*: adaptive conformal inference (Gibbs & Candès 2021) in its quantile-tracking
//! form (Angelopoulos, Candès & Tibshirani 2023), additive and in units of the running mean
//! absolute innovation `s_n` (EWMA over 64 samples of `|t - x_{n|n-1}|`):
//!
//! ```text
//! b_n            = max(0, b_sel,n + theta_n s_n)
//! theta_{n+1}    = theta_n + eta (err_n - alpha),     err_n = 1 if t_n > b_n else 0,   eta = 0.1
//! ```
//!
//! # Guarantee and its assumptions
//!
//! Summing the update telescopes, for every `T` and every input sequence:
//!
//! ```text
//! misses over T samples - alpha T = (theta_{T+1} - theta_1) / eta.
//! ```
//!
//! `theta` rises only after a miss, which needs `theta_n < (t_n - b_sel,n) / s_n`; with
//! `S_T = max(0, max_{n <= T} (t_n - b_sel,n) / s_n)` the largest normalised exceedance of the
//! chosen expert's bound (reported by [`Conformal::max_normalised_exceedance`]),
//! `theta_n <= max(theta_1, S_T) + 2 eta (1 - alpha)` (`theta_1 = 0`; the second `eta` is the
//! one sample scored before `s` exists), so
//!
//! ```text
//! miss rate over T samples <= alpha + (S_T + 2 eta) / (eta T)
//! ```
//!
//! with no distributional assumption (adversarial sequences included): the form of the
//! `calibrated` mode's finite-sample guarantee, with a constant linear in the normalised score
//! `S_T` where the calibrated mode's (a log-multiplier update) is logarithmic in it: on bursty
//! load `S_T` reaches about 55, so the bound is loose below tens of thousands of samples.
//! The lower side (over-coverage) has the matching form with the largest normalised margin. The
//! experts and the choice only decide *how much margin* the bound spends; the miss rate is held
//! by the correction alone, whatever they do. What the guarantee does not give: the rate is
//! over the whole run, so misses may cluster (after a step up in load the first samples miss,
//! then `theta` and the windows catch up); and the constant is data-dependent, so on short
//! runs the measured rate, not the bound, is the useful figure (`docs/influence.md`: within one
//! percentage point on every trace of 500 samples or more in the evaluation family).
//!
//! # Cost
//!
//! Three [`TailWindow`]s (exact upper order statistics of a sliding window, O(1) typical per
//! update), the INFLUENCE filter, and a few multiplications: no allocation after
//! construction, no growth with history.

use super::tail_window::TailWindow;
use super::{check, check_prior, param_err, DelayEstimator, EstimateError, Internals};
use crate::influence::{Influence, InfluenceParams, Spread};

/// Expert names, in their index order (telemetry `Internals::expert`).
pub const EXPERTS: [&str; N_EXPERTS] = ["level", "influence", "last"];

/// Number of experts.
pub const N_EXPERTS: usize = 3;

/// Weight of the running mean absolute innovation that scales the correction (64 samples).
const SCALE_WEIGHT: f64 = 1.0 / 64.0;

/// Residuals kept per window before an expert gives a bound (the tail fit needs three).
const MIN_RESIDUALS: usize = 3;

/// Parameters of the conformal mixture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConformalParams {
    /// Target miss rate, in (0, 0.5].
    pub alpha: f64,
    /// Step of the correction `theta` (units of the mean absolute innovation), > 0.
    pub eta: f64,
    /// Residual window of the `influence` and `last` experts, samples (>= 8).
    pub window: usize,
    /// Window of the `level` expert, samples (>= 8).
    pub level_window: usize,
    /// Memory of the discounted pinball loss that chooses the expert, samples (>= 1).
    pub memory: f64,
    /// The bound before the first observation (s).
    pub prior_bound_s: f64,
    /// Which experts take part (index as [`EXPERTS`]; at least one; all by default).
    pub experts: [bool; N_EXPERTS],
}

impl Default for ConformalParams {
    fn default() -> Self {
        ConformalParams {
            alpha: 0.01,
            eta: 0.1,
            window: 256,
            level_window: 1024,
            memory: 200.0,
            prior_bound_s: super::DEFAULT_PRIOR_BOUND_S,
            experts: [true; N_EXPERTS],
        }
    }
}

impl ConformalParams {
    /// Checks every parameter; the error names the field.
    pub fn validate(&self) -> Result<(), EstimateError> {
        if !(self.alpha > 0.0 && self.alpha <= 0.5) {
            return Err(param_err(
                "alpha",
                format!("target miss rate must be in (0, 0.5], got {}", self.alpha),
            ));
        }
        if !(self.eta > 0.0 && self.eta.is_finite()) {
            return Err(param_err(
                "eta",
                format!("must be finite and > 0, got {}", self.eta),
            ));
        }
        for (field, w) in [("window", self.window), ("level_window", self.level_window)] {
            if !(8..=1 << 20).contains(&w) {
                return Err(param_err(
                    field,
                    format!("must be in 8..=1048576 samples, got {w}"),
                ));
            }
        }
        if !(self.memory >= 1.0 && self.memory.is_finite()) {
            return Err(param_err(
                "memory",
                format!("must be finite and >= 1 sample, got {}", self.memory),
            ));
        }
        check_prior(self.prior_bound_s)?;
        if !self.experts.iter().any(|&on| on) {
            return Err(param_err(
                "experts",
                "at least one expert must take part".into(),
            ));
        }
        Ok(())
    }

    fn first_expert(&self) -> usize {
        self.experts.iter().position(|&on| on).unwrap_or(0)
    }

    /// A window of `w` residuals needs its `alpha (w + 1) + 2` largest sorted (the two order
    /// statistics the quantile interpolates between); keep some slack above that so expiries
    /// rarely force a rebuild.
    fn tail_window(&self, w: usize) -> TailWindow {
        let need = ((self.alpha * (w as f64 + 1.0)).floor() as usize + 2).min(w);
        // Slack: after a load drop the largest values expire one per sample and `top` is
        // rebuilt every `cap - need` samples; 4 need + 64 keeps that rare and inserts cheap.
        let cap = (4 * need + 64).min(w);
        TailWindow::new(w, cap, need)
    }
}

#[derive(Debug, Clone)]
struct Expert {
    window: TailWindow,
    /// Discounted pinball loss.
    loss: f64,
    /// Bound for the next sample, if the expert has one.
    bound_s: Option<f64>,
}

/// The conformal mixture estimator (module docs).
#[derive(Debug, Clone)]
pub struct Conformal {
    pub(crate) name: String,
    params: ConformalParams,
    filter: Influence,
    experts: [Expert; N_EXPERTS],
    selected: usize,
    /// Whether every expert has produced bounds since the losses started counting.
    choosing: bool,
    theta: f64,
    /// Running mean absolute innovation (s); 0 until the first innovation.
    scale_s: f64,
    last_s: f64,
    observations: u64,
    scored: u64,
    misses: u64,
    max_exceedance: f64,
    /// The bound the correction applies to (the chosen expert's), and the final bound, for
    /// the next sample (computed once per observation).
    base_s: f64,
    next_bound_s: f64,
}

/// `H_k = 1 + 1/2 + ... + 1/k` (exact up to 16, then the asymptotic series, error < 1e-8).
fn harmonic(k: usize) -> f64 {
    if k <= 16 {
        (1..=k).map(|j| 1.0 / j as f64).sum()
    } else {
        let x = k as f64;
        let x2 = x * x;
        x.ln() + 0.577_215_664_901_532_9 + 1.0 / (2.0 * x) - 1.0 / (12.0 * x2)
            + 1.0 / (120.0 * x2 * x2)
    }
}

/// The `1 - alpha` quantile of a window (module docs): type-6 interpolation inside the sample,
/// an exponential tail beyond its maximum. `None` below [`MIN_RESIDUALS`] values.
fn upper_quantile(w: &TailWindow, alpha: f64) -> Option<f64> {
    let m = w.len();
    if m < MIN_RESIDUALS {
        return None;
    }
    let h = (1.0 - alpha) * (m as f64 + 1.0);
    let k = h.floor() as usize;
    if k >= m {
        // Beyond the largest: P(next > max + d) ~ exp(-d / b) / (m + 1) for an exponential tail
        // of scale b, estimated from the spacing of the top kx + 1 order statistics
        // (E[X_(m) - X_(m-kx)] = b H_kx).
        let kx = (m / 2).min(w.top_len() - 1).max(1);
        let max = w.largest(1)?;
        let lower = w.largest(kx + 1)?;
        let b = (max - lower) / harmonic(kx);
        let d = b * (1.0 / (alpha * (m as f64 + 1.0))).ln().max(0.0);
        return Some(max + d);
    }
    // alpha <= 0.5 and m >= 3 make k >= 2, so both ranks are inside the kept top.
    let j = m - k + 1; // X_(k) is the j-th largest, X_(k+1) the (j-1)-th
    let lo = w.largest(j)?;
    let hi = w.largest(j - 1)?;
    Some(lo + (h - k as f64) * (hi - lo))
}

impl Conformal {
    /// Validates the parameters and builds the estimator (all buffers allocated here).
    pub fn new(params: ConformalParams) -> Result<Self, EstimateError> {
        params.validate()?;
        let d = ConformalParams::default();
        let mut name = format!("conformal:{}", params.alpha);
        if params.eta != d.eta {
            name.push_str(&format!(",eta={}", params.eta));
        }
        if params.window != d.window {
            name.push_str(&format!(",window={}", params.window));
        }
        if params.level_window != d.level_window {
            name.push_str(&format!(",level_window={}", params.level_window));
        }
        if params.memory != d.memory {
            name.push_str(&format!(",memory={}", params.memory));
        }
        if params.experts != d.experts {
            let on: Vec<&str> = (0..N_EXPERTS)
                .filter(|&k| params.experts[k])
                .map(|k| EXPERTS[k])
                .collect();
            name.push_str(&format!(",experts={}", on.join("+")));
        }
        let expert = |w: usize| Expert {
            window: params.tail_window(w),
            loss: 0.0,
            bound_s: None,
        };
        let filter = Influence::new(InfluenceParams {
            spread: Spread::Innovation,
            prior_bound_s: params.prior_bound_s,
            ..InfluenceParams::default()
        })?;
        Ok(Conformal {
            name,
            experts: [
                expert(params.level_window),
                expert(params.window),
                expert(params.window),
            ],
            filter,
            params,
            selected: params.first_expert(),
            choosing: false,
            theta: 0.0,
            scale_s: 0.0,
            last_s: 0.0,
            observations: 0,
            scored: 0,
            misses: 0,
            max_exceedance: 0.0,
            base_s: params.prior_bound_s,
            next_bound_s: params.prior_bound_s,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &ConformalParams {
        &self.params
    }

    /// (scored samples, misses) so far.
    pub fn misses(&self) -> (u64, u64) {
        (self.scored, self.misses)
    }

    /// The correction `theta` (units of the mean absolute innovation).
    pub fn theta(&self) -> f64 {
        self.theta
    }

    /// The expert whose bound is used next (one of [`EXPERTS`]).
    pub fn selected_expert(&self) -> &'static str {
        EXPERTS[self.selected]
    }

    /// `S_T` of the guarantee: the largest `(t - b_sel) / s` seen so far (0 if none positive).
    pub fn max_normalised_exceedance(&self) -> f64 {
        self.max_exceedance
    }

    /// The guarantee's bound on the miss rate after the samples scored so far:
    /// `alpha + (S_T + 2 eta) / (eta T)` (infinite before the first).
    pub fn miss_rate_bound(&self) -> f64 {
        let p = &self.params;
        if self.scored == 0 {
            return f64::INFINITY;
        }
        p.alpha + (self.max_exceedance + 2.0 * p.eta) / (p.eta * self.scored as f64)
    }

    fn centre(&self, k: usize) -> Option<f64> {
        match k {
            0 => Some(0.0),
            1 => self.filter.prediction_s(),
            _ => (self.observations > 0).then_some(self.last_s),
        }
    }

    fn push_residual(&mut self, k: usize, t: f64, c: f64) {
        if self.params.experts[k] {
            self.experts[k].window.push(t - c);
        }
    }

    /// Recomputes every expert's bound and the final one, for the next sample.
    fn refresh(&mut self) {
        let alpha = self.params.alpha;
        for k in 0..N_EXPERTS {
            if !self.params.experts[k] {
                continue;
            }
            let b = match (
                self.centre(k),
                upper_quantile(&self.experts[k].window, alpha),
            ) {
                (Some(c), Some(q)) => Some(c + q),
                _ => None,
            };
            self.experts[k].bound_s = b;
        }
        if !self.choosing
            && (0..N_EXPERTS).all(|k| !self.params.experts[k] || self.experts[k].bound_s.is_some())
        {
            // Losses count from the first sample every expert bounds, so they compare alike.
            self.choosing = true;
        }
        let base = match self.experts[self.selected].bound_s {
            Some(b) => b,
            // Before the chosen expert has three residuals: INFLUENCE with the innovation
            // spread and the paper's beta = 5 (the first three samples only).
            None => self
                .filter
                .bound_with_beta_s(InfluenceParams::default().beta),
        };
        self.base_s = base;
        self.next_bound_s = (base + self.theta * self.scale_s).max(0.0);
    }
}

impl DelayEstimator for Conformal {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        self.next_bound_s
    }

    fn observe(&mut self, measured_s: f64) -> Result<(), EstimateError> {
        check(measured_s)?;
        let t = measured_s;
        let alpha = self.params.alpha;
        let prediction = self.filter.prediction_s();
        if self.observations > 0 {
            // Correction (ACI) on the bound that was stated.
            let miss = t > self.next_bound_s;
            self.theta += self.params.eta * (f64::from(u8::from(miss)) - alpha);
            self.scored += 1;
            self.misses += u64::from(miss);
            if self.scale_s > 0.0 {
                let score = (t - self.base_s) / self.scale_s;
                self.max_exceedance = self.max_exceedance.max(score);
            }
            // Choice: discounted pinball loss of every expert's bound.
            if self.choosing {
                let keep = 1.0 - 1.0 / self.params.memory;
                for e in &mut self.experts {
                    if let Some(b) = e.bound_s {
                        let u = t - b;
                        let loss = if u > 0.0 {
                            (1.0 - alpha) * u
                        } else {
                            -alpha * u
                        };
                        e.loss = keep * e.loss + loss;
                    }
                }
                let mut best = self.selected;
                for k in 0..N_EXPERTS {
                    if self.params.experts[k] && self.experts[k].loss < self.experts[best].loss {
                        best = k;
                    }
                }
                self.selected = best;
            }
            // Residuals of the centres stated before this sample.
            if let Some(x) = prediction {
                self.push_residual(1, t, x);
                let innovation = (t - x).abs();
                self.scale_s = if self.scale_s == 0.0 {
                    innovation
                } else {
                    self.scale_s + SCALE_WEIGHT * (innovation - self.scale_s)
                };
            }
            self.push_residual(2, t, self.last_s);
        }
        if self.params.experts[0] {
            self.experts[0].window.push(t);
        }
        self.filter.observe(t)?;
        self.last_s = t;
        self.observations += 1;
        self.refresh();
        Ok(())
    }

    fn internals(&self) -> Internals {
        Internals {
            center_s: self.centre(self.selected),
            spread: Some(self.scale_s),
            multiplier: Some(self.theta),
            observations: self.observations,
            influence: Some(self.filter.snapshot()),
            expert: (self.observations > 0).then(|| EXPERTS[self.selected]),
        }
    }

    fn reset(&mut self) {
        for e in &mut self.experts {
            e.window.clear();
            e.loss = 0.0;
            e.bound_s = None;
        }
        self.filter.reset();
        self.selected = self.params.first_expert();
        self.choosing = false;
        self.theta = 0.0;
        self.scale_s = 0.0;
        self.last_s = 0.0;
        self.observations = 0;
        self.scored = 0;
        self.misses = 0;
        self.max_exceedance = 0.0;
        self.base_s = self.params.prior_bound_s;
        self.next_bound_s = self.params.prior_bound_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn gaussian(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let d = Normal::new(0.03f64, 0.004).unwrap();
        (0..n).map(|_| d.sample(&mut rng).max(0.0f64)).collect()
    }

    #[test]
    fn the_prior_stands_until_the_first_sample() {
        let c = Conformal::new(ConformalParams {
            prior_bound_s: 0.5,
            ..ConformalParams::default()
        })
        .unwrap();
        assert_eq!(c.bound_s(), 0.5);
        assert_eq!(c.misses(), (0, 0));
    }

    /// The telescoping identity behind the guarantee holds exactly, and the bound it implies
    /// holds, for every target.
    #[test]
    fn miss_count_obeys_the_telescoping_identity_and_the_bound() {
        for alpha in [0.01, 0.05, 0.2] {
            let p = ConformalParams {
                alpha,
                ..ConformalParams::default()
            };
            let mut c = Conformal::new(p).unwrap();
            for x in gaussian(5000, 3) {
                c.observe(x).unwrap();
            }
            let (t, m) = c.misses();
            let lhs = m as f64 - alpha * t as f64;
            let rhs = c.theta() / p.eta;
            assert!((lhs - rhs).abs() < 1e-6, "alpha {alpha}: {lhs} vs {rhs}");
            let rate = m as f64 / t as f64;
            assert!(
                rate <= c.miss_rate_bound(),
                "{rate} > {}",
                c.miss_rate_bound()
            );
        }
    }

    /// The interpolated quantile against its definition on a window small enough to check by
    /// hand, and the tail extrapolation beyond the maximum.
    #[test]
    fn upper_quantile_matches_type_6_interpolation_and_extrapolates_past_the_max() {
        let mut w = TailWindow::new(9, 9, 9);
        for x in [5.0, 1.0, 9.0, 3.0, 7.0, 2.0, 8.0, 4.0, 6.0] {
            w.push(x);
        }
        // m = 9, alpha = 0.25: h = 0.75 * 10 = 7.5, between the 7th (7) and 8th (8) smallest.
        assert!((upper_quantile(&w, 0.25).unwrap() - 7.5).abs() < 1e-12);
        // alpha = 0.05: h = 9.5 > m: max 9 + b ln(1 / (0.05 * 10)), b = (9 - 5) / H_4.
        let b = 4.0 / (1.0 + 0.5 + 1.0 / 3.0 + 0.25);
        let want = 9.0 + b * 2f64.ln();
        assert!((upper_quantile(&w, 0.05).unwrap() - want).abs() < 1e-12);
        let mut tiny = TailWindow::new(4, 4, 4);
        tiny.push(1.0);
        tiny.push(2.0);
        assert_eq!(upper_quantile(&tiny, 0.1), None);
    }

    #[test]
    fn harmonic_numbers_are_accurate() {
        let exact = |k: usize| (1..=k).map(|j| 1.0 / j as f64).sum::<f64>();
        for k in [1, 2, 16, 17, 100, 1000] {
            assert!((harmonic(k) - exact(k)).abs() < 1e-8, "H_{k}");
        }
    }

    /// After a persistent doubling of the load, the bound catches up within a few samples (the
    /// `last` or `influence` expert takes over from a quantile of the old level) and the run
    /// keeps its miss rate.
    #[test]
    fn a_load_step_is_followed_and_the_rate_kept() {
        let mut c = Conformal::new(ConformalParams::default()).unwrap();
        let before = gaussian(2000, 7);
        for &x in &before {
            c.observe(x).unwrap();
        }
        let after: Vec<f64> = gaussian(3000, 8).iter().map(|x| 2.0 * x).collect();
        let mut late = Vec::new();
        let mut chosen_after_50 = "";
        for (i, &x) in after.iter().enumerate() {
            if i < 50 {
                late.push(x > c.bound_s());
            }
            c.observe(x).unwrap();
            if i == 49 {
                chosen_after_50 = c.selected_expert();
            }
        }
        // The level window still holds the old load then: a quantile of it cannot bound.
        assert_ne!(chosen_after_50, "level");
        let first_misses = late.iter().filter(|m| **m).count();
        assert!(
            first_misses <= 10,
            "{first_misses} of the first 50 after the step missed"
        );
        assert!(late[20..].iter().filter(|m| **m).count() <= 2);
        let (t, m) = c.misses();
        let rate = m as f64 / t as f64;
        assert!((rate - 0.01).abs() < 0.005, "miss rate {rate}");
    }

    #[test]
    fn bad_parameters_are_named() {
        let d = ConformalParams::default();
        for (p, field) in [
            (ConformalParams { alpha: 0.0, ..d }, "alpha"),
            (ConformalParams { alpha: 0.6, ..d }, "alpha"),
            (ConformalParams { eta: 0.0, ..d }, "eta"),
            (ConformalParams { window: 4, ..d }, "window"),
            (
                ConformalParams {
                    level_window: 2,
                    ..d
                },
                "level_window",
            ),
            (ConformalParams { memory: 0.5, ..d }, "memory"),
            (
                ConformalParams {
                    prior_bound_s: f64::NAN,
                    ..d
                },
                "prior",
            ),
        ] {
            let e = Conformal::new(p).unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
    }

    #[test]
    fn reset_forgets_everything() {
        let mut c = Conformal::new(ConformalParams::default()).unwrap();
        let fresh = c.clone();
        for x in gaussian(500, 1) {
            c.observe(x).unwrap();
        }
        c.reset();
        assert_eq!(c.bound_s(), fresh.bound_s());
        assert_eq!(c.misses(), (0, 0));
        for x in gaussian(300, 2) {
            c.observe(x).unwrap();
        }
        let mut f = fresh;
        for x in gaussian(300, 2) {
            f.observe(x).unwrap();
        }
        assert_eq!(c.bound_s(), f.bound_s());
    }
}
