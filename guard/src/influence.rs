//! INFLUENCE: the adaptive Kalman filter that estimates a local upper bound on computation time
//! (paper, section "Estimating computation time", Eq. (3a)-(3n)).
//!
//! The state is the computation time itself, observed directly (measurement matrix 1). The
//! process model `x_n = gamma_0 x_{n-1} + gamma_1`, the process-noise variance `q` and the
//! measurement-noise variance `r` are all unknown and identified online: `q` and `r` by
//! exponential moving averages of the correction and the innovation (Eq. 3d-3l), `gamma` by
//! recursive least squares with forgetting factor `lambda = (N_theta - 1) / N_theta` (Eq. 3m-3n).
//!
//! The local upper bound on the next computation time, made before it is seen, is
//! `x_{n|n-1} + beta * spread`, with `spread = sqrt(p_{n|n-1})` (a standard deviation, the
//! default: it has the units of time, and it is what the authors' code uses) or, as an option,
//! the paper's literal `spread = p_{n|n-1}` (a variance in s^2; see `docs/influence.md`), or
//! `spread = sqrt(p_{n|n-1} + r)`, the innovation standard deviation (not in the paper: the
//! spread of the next *measurement*, which stays calibrated on long runs where `p` shrinks far
//! below the measurement noise).
//!
//! Decisions the paper leaves open:
//!
//! - **Before the first observation** Eq. (3a) has no state (`x_{0|0} = t_{c,0}` *is* the first
//!   observation), so [`Influence::bound_s`] returns the configured `prior_bound_s` (default
//!   0.2 s, the constant worst case of the paper's Exp B). The guard should set it to whatever
//!   it would use without an estimator.
//! - **Numerical guards** (none changes the equations while they are well defined):
//!   the Kalman gain (3g) is taken as 0 when `p_{n|n-1} + r_n = 0` (a 0/0); and the RLS gain
//!   matrix `F` of (3m) is rescaled to trace `f_max` whenever its trace exceeds it. Without that
//!   cap, a constant (non-exciting) input makes `F` grow like `lambda^-n` in the direction
//!   orthogonal to `phi` (classic RLS wind-up), reaching infinity after about 21 000 samples
//!   with `N_theta = 30`. The default `f_max = 1e12` is above every value met on the bundled
//!   traces (at most 8.7e4) and on the 2000-sample synthetic traces (at most 1.7e8), so there the
//!   filter is Eq. (3a)-(3n) exactly; it binds on long quiet or slowly varying runs (it is
//!   reached on 200 000-sample drift and burst traces). A valid observation that would still
//!   make the state non-finite (values near `f64::MAX`) restarts the filter from it.
//!
//! Every update is a fixed number of floating-point operations on a fixed-size state: no
//! allocation, no history.

use serde::{Deserialize, Serialize};

/// How the spread term of the bound is formed from the prior variance `p_{n|n-1}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Spread {
    /// `sqrt(p_{n|n-1})`, a standard deviation in seconds (the authors' code; the default).
    StdDev,
    /// `p_{n|n-1}` itself, the paper's literal form (a variance in s^2).
    Variance,
    /// `sqrt(p_{n|n-1} + r_{n-1})`: the standard deviation of the innovation, i.e. of the next
    /// *measurement* around the prediction (state uncertainty plus measurement noise). Not in
    /// the paper; see `docs/influence.md` for why it matters on long runs.
    Innovation,
}

/// INFLUENCE parameters. Defaults are the authors' (`../shared/DESIGN.md`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InfluenceParams {
    /// Window of the process-noise moving average, Eq. (3j)-(3l). At least 2.
    pub n_q: u32,
    /// Window of the measurement-noise moving average, Eq. (3d)-(3f). At least 2.
    pub n_r: u32,
    /// RLS buffer size: forgetting factor `lambda = (N_theta - 1) / N_theta`, Eq. (3m). At least 2.
    pub n_theta: u32,
    /// Multiplier of the spread in the bound. Finite and >= 0.
    pub beta: f64,
    /// Initial noise variances `q_0 = r_0 = epsilon`, Eq. (3a). Finite and > 0.
    pub epsilon: f64,
    /// Standard deviation (default) or the paper's literal variance.
    pub spread: Spread,
    /// The bound before any observation, in seconds. Finite and >= 0.
    pub prior_bound_s: f64,
    /// Cap on the trace of the RLS gain matrix `F` (wind-up guard, default 1e12). Finite and
    /// >= 2 (the trace of `F_0 = I_2`).
    pub f_max: f64,
}

impl Default for InfluenceParams {
    fn default() -> Self {
        InfluenceParams {
            n_q: 30,
            n_r: 30,
            n_theta: 30,
            beta: 5.0,
            epsilon: 1e-5,
            spread: Spread::StdDev,
            prior_bound_s: 0.2,
            f_max: 1e12,
        }
    }
}

/// An invalid INFLUENCE parameter; the message names it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("influence parameter {field}: {reason}")]
pub struct ParamError {
    pub field: &'static str,
    pub reason: String,
}

impl InfluenceParams {
    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), ParamError> {
        for (field, n) in [
            ("n_q", self.n_q),
            ("n_r", self.n_r),
            ("n_theta", self.n_theta),
        ] {
            if n < 2 {
                return Err(ParamError {
                    field,
                    reason: format!("must be >= 2 (it divides by {field} - 1), got {n}"),
                });
            }
        }
        if !self.beta.is_finite() || self.beta < 0.0 {
            return Err(ParamError {
                field: "beta",
                reason: format!("must be finite and >= 0, got {}", self.beta),
            });
        }
        if !self.epsilon.is_finite() || self.epsilon <= 0.0 {
            return Err(ParamError {
                field: "epsilon",
                reason: format!("must be finite and > 0, got {}", self.epsilon),
            });
        }
        if !self.prior_bound_s.is_finite() || self.prior_bound_s < 0.0 {
            return Err(ParamError {
                field: "prior_bound_s",
                reason: format!("must be finite and >= 0, got {}", self.prior_bound_s),
            });
        }
        if !self.f_max.is_finite() || self.f_max < 2.0 {
            return Err(ParamError {
                field: "f_max",
                reason: format!("must be finite and >= 2, got {}", self.f_max),
            });
        }
        Ok(())
    }
}

/// An observation the filter refuses; the state is left unchanged.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ObservationError {
    #[error("computation time {0} s is not finite")]
    NonFinite(f64),
    #[error("computation time {0} s is negative")]
    Negative(f64),
}

/// Checks that a measured computation time is usable (finite and >= 0).
pub fn check_observation(measured_s: f64) -> Result<(), ObservationError> {
    if !measured_s.is_finite() {
        Err(ObservationError::NonFinite(measured_s))
    } else if measured_s < 0.0 {
        Err(ObservationError::Negative(measured_s))
    } else {
        Ok(())
    }
}

/// A snapshot of the filter for telemetry, after the last observation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct InfluenceSnapshot {
    /// Observations taken so far.
    pub observations: u64,
    /// Prediction of the next computation time, `x_{n+1|n}` (s), Eq. (3b); `None` before the
    /// first observation.
    pub prediction_s: Option<f64>,
    /// Prior variance of that prediction, `p_{n+1|n}` (s^2), Eq. (3c).
    pub p_prior: Option<f64>,
    /// Posterior `x_{n|n}` (s), Eq. (3h).
    pub posterior_s: f64,
    /// Posterior variance `p_{n|n}` (s^2), Eq. (3i).
    pub p_posterior: f64,
    /// Process-noise variance `q_n` (s^2), Eq. (3l).
    pub q: f64,
    /// Measurement-noise variance `r_n` (s^2), Eq. (3f).
    pub r: f64,
    /// Last Kalman gain `K_n`, Eq. (3g).
    pub gain: f64,
    /// Process model `gamma_n = [gamma_0, gamma_1]`, Eq. (3n).
    pub gamma: [f64; 2],
    /// Trace of the RLS gain matrix `F_n`, Eq. (3m).
    pub f_trace: f64,
}

/// The INFLUENCE filter.
#[derive(Debug, Clone)]
pub struct Influence {
    params: InfluenceParams,
    /// Observations taken; 0 means Eq. (3a) has not happened yet.
    n: u64,
    /// `x_{n|n}` and `p_{n|n}`.
    x_post: f64,
    p_post: f64,
    q: f64,
    r: f64,
    /// `e_n` (3d) and `w_n` (3j).
    e: f64,
    w: f64,
    /// `F_n`, symmetric 2x2, row-major.
    f: [[f64; 2]; 2],
    gamma: [f64; 2],
    gain: f64,
}

impl Influence {
    /// A filter with the given parameters, before any observation.
    pub fn new(params: InfluenceParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Influence {
            params,
            n: 0,
            x_post: 0.0,
            p_post: 0.0,
            q: params.epsilon,
            r: params.epsilon,
            e: 0.0,
            w: 0.0,
            f: [[1.0, 0.0], [0.0, 1.0]],
            gamma: [1.0, 0.0],
            gain: 0.0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &InfluenceParams {
        &self.params
    }

    /// Observations taken so far.
    pub fn observations(&self) -> u64 {
        self.n
    }

    /// Forgets every observation (back to the state before Eq. 3a).
    pub fn reset(&mut self) {
        // Params were validated at construction.
        *self = Influence {
            params: self.params,
            n: 0,
            x_post: 0.0,
            p_post: 0.0,
            q: self.params.epsilon,
            r: self.params.epsilon,
            e: 0.0,
            w: 0.0,
            f: [[1.0, 0.0], [0.0, 1.0]],
            gamma: [1.0, 0.0],
            gain: 0.0,
        };
    }

    /// The prediction `x_{n+1|n}` of the next computation time, Eq. (3b); `None` before the
    /// first observation.
    pub fn prediction_s(&self) -> Option<f64> {
        (self.n > 0).then(|| self.gamma[0] * self.x_post + self.gamma[1])
    }

    /// The prior variance `p_{n+1|n}` of the next prediction, Eq. (3c); `None` before the first
    /// observation.
    pub fn prior_variance(&self) -> Option<f64> {
        (self.n > 0).then(|| self.gamma[0] * self.gamma[0] * self.p_post + self.q)
    }

    /// The spread term of the bound: `sqrt(p_{n+1|n})` or `p_{n+1|n}` per [`Spread`].
    pub fn spread(&self) -> Option<f64> {
        let p = self.prior_variance()?;
        Some(match self.params.spread {
            Spread::StdDev => p.sqrt(),
            Spread::Variance => p,
            Spread::Innovation => (p + self.r).sqrt(),
        })
    }

    /// The bound with an explicit multiplier, `x_{n+1|n} + beta * spread` (the calibrated mode
    /// supplies its own multiplier); the prior bound before the first observation.
    pub fn bound_with_beta_s(&self, beta: f64) -> f64 {
        match (self.prediction_s(), self.spread()) {
            (Some(x), Some(s)) => x + beta * s,
            _ => self.params.prior_bound_s,
        }
    }

    /// The local upper bound on the next computation time, made before it is seen.
    pub fn bound_s(&self) -> f64 {
        self.bound_with_beta_s(self.params.beta)
    }

    /// Takes one measured computation time `t_{c,n}` (s). A non-finite or negative value is
    /// rejected and the state is left as it was.
    pub fn observe(&mut self, tc: f64) -> Result<(), ObservationError> {
        check_observation(tc)?;
        if self.n == 0 {
            // Eq. (3a): x_{0|0} = t_{c,0}, p_{0|0} = 0; q, r, e, w, F, gamma as constructed.
            self.x_post = tc;
            self.p_post = 0.0;
            self.n = 1;
            return Ok(());
        }
        let nr = f64::from(self.params.n_r);
        let nq = f64::from(self.params.n_q);
        let nth = f64::from(self.params.n_theta);
        let g0 = self.gamma[0];
        let x_prev = self.x_post;
        let p_prev = self.p_post;

        // (3b) prediction and (3c) prior variance.
        let x_pred = g0 * x_prev + self.gamma[1];
        let p_pred = g0 * g0 * p_prev + self.q;

        // (3d)-(3f): measurement-noise identification from the innovation.
        let innov = tc - x_pred;
        let e = (nr - 1.0) / nr * self.e + innov / nr;
        let d_r = (innov - e) * (innov - e) / (nr - 1.0) - p_pred / nr;
        let r = ((nr - 1.0) / nr * self.r + d_r).abs();

        // (3g)-(3i): Kalman update. A 0/0 gain (both variances exactly 0) keeps the prediction.
        let denom = p_pred + r;
        let k = if denom > 0.0 { p_pred / denom } else { 0.0 };
        let x_post = x_pred + k * innov;
        let p_post = (1.0 - k) * p_pred;

        // (3j)-(3l): process-noise identification from the correction.
        let corr = x_post - x_pred;
        let w = (nq - 1.0) / nq * self.w + corr / nq;
        let d_q = (p_post - g0 * g0 * p_prev) / nq + (corr - w) * (corr - w) / (nq - 1.0);
        let q = ((nq - 1.0) / nq * self.q + d_q).abs();

        // (3m): RLS gain with forgetting, phi = [x_{n-1|n-1}, 1] (the paper's regressor).
        let lambda = (nth - 1.0) / nth;
        let phi = [x_prev, 1.0];
        let f = self.f;
        let f_phi = [
            f[0][0] * phi[0] + f[0][1] * phi[1],
            f[1][0] * phi[0] + f[1][1] * phi[1],
        ];
        let phi_f_phi = phi[0] * f_phi[0] + phi[1] * f_phi[1];
        let s = lambda + phi_f_phi;
        // F is symmetric, so F phi phi^T F = f_phi f_phi^T.
        let mut f_new = [
            [
                (f[0][0] - f_phi[0] * f_phi[0] / s) / lambda,
                (f[0][1] - f_phi[0] * f_phi[1] / s) / lambda,
            ],
            [
                (f[1][0] - f_phi[1] * f_phi[0] / s) / lambda,
                (f[1][1] - f_phi[1] * f_phi[1] / s) / lambda,
            ],
        ];
        let tr = f_new[0][0] + f_new[1][1];
        if tr > self.params.f_max {
            let scale = self.params.f_max / tr;
            for row in &mut f_new {
                for v in row {
                    *v *= scale;
                }
            }
        }

        // (3n): gamma_n = gamma_{n-1} + F_n phi (x_{n|n} - x_{n|n-1}).
        let gamma = [
            self.gamma[0] + (f_new[0][0] * phi[0] + f_new[0][1] * phi[1]) * corr,
            self.gamma[1] + (f_new[1][0] * phi[0] + f_new[1][1] * phi[1]) * corr,
        ];

        // Commit only a fully finite state, so one pathological step cannot poison the filter.
        let all_finite = [x_post, p_post, q, r, e, w, gamma[0], gamma[1]]
            .iter()
            .chain(f_new.iter().flatten())
            .all(|v| v.is_finite());
        if !all_finite {
            // Observations are finite and >= 0, so this needs values near f64::MAX; treat it as
            // a restart from this observation rather than poisoning the state.
            self.reset();
            self.x_post = tc;
            self.n = 1;
            return Ok(());
        }
        self.x_post = x_post;
        self.p_post = p_post;
        self.q = q;
        self.r = r;
        self.e = e;
        self.w = w;
        self.f = f_new;
        self.gamma = gamma;
        self.gain = k;
        self.n += 1;
        Ok(())
    }

    /// Filter internals after the last observation (for telemetry).
    pub fn snapshot(&self) -> InfluenceSnapshot {
        InfluenceSnapshot {
            observations: self.n,
            prediction_s: self.prediction_s(),
            p_prior: self.prior_variance(),
            posterior_s: self.x_post,
            p_posterior: self.p_post,
            q: self.q,
            r: self.r,
            gain: self.gain,
            gamma: self.gamma,
            f_trace: self.f[0][0] + self.f[1][1],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, what: &str) {
        let tol = 1e-12 * b.abs().max(1e-300);
        assert!((a - b).abs() <= tol, "{what}: got {a:e}, expected {b:e}");
    }

    /// Expected values computed independently in exact rational arithmetic from Eq. (3a)-(3n)
    /// (Python `fractions`), defaults N = 30, epsilon = 1e-5, inputs 0.04, 0.05, 0.045, 0.06.
    ///
    /// Step 1 by hand (t_{c,0} = 0.04, t_{c,1} = 0.05):
    /// - (3a) x_{0|0} = 0.04, p_{0|0} = 0, q_0 = r_0 = 1e-5, gamma_0 = [1, 0], F_0 = I
    /// - (3b) x_{1|0} = 1 * 0.04 + 0 = 0.04;  (3c) p_{1|0} = 1 * 0 + 1e-5 = 1e-5
    /// - (3d) e_1 = 0.01 / 30 = 3.3333e-4
    /// - (3e) dr = (0.01 - 3.3333e-4)^2 / 29 - 1e-5 / 30 = 2.88889e-6
    /// - (3f) r_1 = 29/30 * 1e-5 + 2.88889e-6 = 1.255556e-5
    /// - (3g) K_1 = 1e-5 / (1e-5 + 1.255556e-5) = 0.4433498
    /// - (3h) x_{1|1} = 0.04 + 0.4433498 * 0.01 = 0.04443350;  (3i) p_{1|1} = 5.566502e-6
    /// - (3j) w_1 = 0.00443350 / 30 = 1.477833e-4
    /// - (3k) dq = 5.566502e-6 / 30 + (0.00443350 - 1.477833e-4)^2 / 29 = 8.18907e-7
    /// - (3l) q_1 = 29/30 * 1e-5 + 8.18907e-7 = 1.0485574e-5
    /// - (3m) phi = [0.04, 1]: F_1 = 30/29 (I - phi phi^T / (29/30 + 1.0016))
    /// - (3n) gamma_1 = [1, 0] + F_1 phi * 0.00443350 = [1.0000901, 0.0022525]
    #[test]
    fn first_three_steps_match_hand_computation() {
        let mut f = Influence::new(InfluenceParams::default()).unwrap();
        assert_eq!(f.bound_s(), 0.2, "prior bound before Eq. (3a)");
        f.observe(0.04).unwrap();
        // (3a)-(3c): x_{1|0} = t_{c,0}, p_{1|0} = epsilon, bound = t_{c,0} + 5 sqrt(epsilon).
        close(f.prediction_s().unwrap(), 0.04, "x_{1|0}");
        close(f.prior_variance().unwrap(), 1e-5, "p_{1|0}");
        close(f.bound_s(), 0.04 + 5.0 * 1e-5f64.sqrt(), "bound_1");

        struct Step {
            r: f64,
            k: f64,
            x_post: f64,
            p_post: f64,
            q: f64,
            gamma: [f64; 2],
            next_pred: f64,
            next_p: f64,
        }
        let steps = [
            (
                0.05,
                Step {
                    r: 1.2555555555555555e-05,
                    k: 0.4433497536945813,
                    x_post: 0.04443349753694581,
                    p_post: 5.566502463054187e-06,
                    q: 1.0485573539760732e-05,
                    gamma: [1.0000900995299473, 0.0022524882486853813],
                    next_pred: 0.04668998922287319,
                    next_p: 1.6053079126514115e-05,
                },
            ),
            (
                0.045,
                Step {
                    r: 1.1733846833738977e-05,
                    k: 0.5777205851945164,
                    x_post: 0.045713647660062466,
                    p_post: 6.778884859370505e-06,
                    q: 1.0217151554554634e-05,
                    gamma: [1.0000736224671825, 0.0019164196601865547],
                    next_pred: 0.04763343287177367,
                    next_p: 1.6997034607124695e-05,
                },
            ),
            (
                0.06,
                Step {
                    r: 1.549433495191043e-05,
                    k: 0.5231245970177394,
                    x_post: 0.05410268831721989,
                    p_post: 8.10546772777602e-06,
                    q: 1.1223708807592226e-05,
                    gamma: [1.000163606055738, 0.003613901785486309],
                    next_pred: 0.0577254416301466,
                    next_p: 1.933182895953653e-05,
                },
            ),
        ];
        for (n, (t, s)) in steps.iter().enumerate() {
            f.observe(*t).unwrap();
            let snap = f.snapshot();
            let n = n + 1;
            close(snap.r, s.r, &format!("(3f) r_{n}"));
            close(snap.gain, s.k, &format!("(3g) K_{n}"));
            close(snap.posterior_s, s.x_post, &format!("(3h) x_{{{n}|{n}}}"));
            close(snap.p_posterior, s.p_post, &format!("(3i) p_{{{n}|{n}}}"));
            close(snap.q, s.q, &format!("(3l) q_{n}"));
            close(snap.gamma[0], s.gamma[0], &format!("(3n) gamma_{n},0"));
            close(snap.gamma[1], s.gamma[1], &format!("(3n) gamma_{n},1"));
            close(
                snap.prediction_s.unwrap(),
                s.next_pred,
                "(3b) next prediction",
            );
            close(snap.p_prior.unwrap(), s.next_p, "(3c) next prior variance");
            close(
                f.bound_s(),
                s.next_pred + 5.0 * s.next_p.sqrt(),
                "bound = x + beta sqrt(p)",
            );
        }
    }

    #[test]
    fn literal_variance_bound_is_prediction_plus_beta_p() {
        let params = InfluenceParams {
            spread: Spread::Variance,
            ..InfluenceParams::default()
        };
        let mut f = Influence::new(params).unwrap();
        for t in [0.04, 0.05, 0.045] {
            f.observe(t).unwrap();
        }
        let (x, p) = (f.prediction_s().unwrap(), f.prior_variance().unwrap());
        assert_eq!(f.bound_s(), x + 5.0 * p);
        let innovation = Influence::new(InfluenceParams {
            spread: Spread::Innovation,
            ..params
        });
        let mut g = innovation.unwrap();
        for t in [0.04, 0.05, 0.045] {
            g.observe(t).unwrap();
        }
        let r = g.snapshot().r;
        assert_eq!(g.bound_s(), x + 5.0 * (p + r).sqrt());
    }

    #[test]
    fn constant_input_converges_and_variance_shrinks() {
        let mut f = Influence::new(InfluenceParams::default()).unwrap();
        let c = 0.03;
        let mut p_at = Vec::new();
        for _ in 0..600 {
            f.observe(c).unwrap();
            p_at.push(f.prior_variance().unwrap());
        }
        assert!((f.prediction_s().unwrap() - c).abs() < 1e-12);
        // p_{n|n-1} rises once while q adapts (n = 2), then never grows again on a constant
        // input, and falls by many orders of magnitude.
        for (n, w) in p_at.windows(2).enumerate().skip(2) {
            assert!(w[1] <= w[0], "n = {n}: {} then {}", w[0], w[1]);
        }
        assert!(p_at[599] < 1e-6 * p_at[0], "{} vs {}", p_at[599], p_at[0]);
        assert!(f.bound_s() - c < 1e-6);
    }

    /// Noise-free step from 20 ms to 40 ms after 30 samples at 20 ms: the prediction is within
    /// 2 ms (10% of the step) of the new level within 5 samples and stays there (it overshoots
    /// by less than 1.8 ms, as the RLS model briefly over-corrects). After a long quiet stretch
    /// the filter is much slower: see `tests/influence_step.rs`.
    #[test]
    fn step_change_is_tracked_within_5_samples() {
        let mut f = Influence::new(InfluenceParams::default()).unwrap();
        for _ in 0..30 {
            f.observe(0.020).unwrap();
        }
        let mut settled_at = None;
        let mut overshoot: f64 = 0.0;
        for i in 0..200 {
            f.observe(0.040).unwrap();
            let pred = f.prediction_s().unwrap();
            overshoot = overshoot.max(pred - 0.040);
            let err = (pred - 0.040).abs();
            match settled_at {
                None if err < 0.002 => settled_at = Some(i + 1),
                Some(_) => assert!(err < 0.002, "left the band at {i}: {err}"),
                None => {}
            }
        }
        let k = settled_at.expect("never settled");
        assert!(overshoot < 0.0018, "overshoot {overshoot}");
        assert!(k <= 5, "took {k} samples");
    }

    #[test]
    fn bad_observation_is_rejected_and_state_unchanged() {
        let mut f = Influence::new(InfluenceParams::default()).unwrap();
        assert!(f.observe(-0.01).is_err());
        assert_eq!(f.observations(), 0);
        for t in [0.04, 0.05, 0.045] {
            f.observe(t).unwrap();
        }
        let before = f.snapshot();
        for bad in [f64::NAN, f64::INFINITY, -1e-9] {
            let e = f.observe(bad).unwrap_err();
            assert!(e.to_string().contains("computation time"), "{e}");
            assert_eq!(f.snapshot(), before);
        }
        assert_eq!(
            f.observe(f64::NEG_INFINITY),
            Err(ObservationError::NonFinite(f64::NEG_INFINITY))
        );
        assert_eq!(f.observe(-2.0), Err(ObservationError::Negative(-2.0)));
    }

    #[test]
    fn parameters_are_validated_by_name() {
        let d = InfluenceParams::default();
        let cases: [(InfluenceParams, &str); 8] = [
            (InfluenceParams { n_r: 1, ..d }, "n_r"),
            (InfluenceParams { n_q: 0, ..d }, "n_q"),
            (InfluenceParams { n_theta: 1, ..d }, "n_theta"),
            (InfluenceParams { beta: -1.0, ..d }, "beta"),
            (
                InfluenceParams {
                    beta: f64::NAN,
                    ..d
                },
                "beta",
            ),
            (InfluenceParams { epsilon: 0.0, ..d }, "epsilon"),
            (
                InfluenceParams {
                    prior_bound_s: -0.1,
                    ..d
                },
                "prior_bound_s",
            ),
            (InfluenceParams { f_max: 1.0, ..d }, "f_max"),
        ];
        for (p, field) in cases {
            let e = Influence::new(p).unwrap_err();
            assert_eq!(e.field, field);
            assert!(e.to_string().contains(field));
        }
        assert!(Influence::new(d).is_ok());
    }

    /// Without the cap, F grows like (30/29)^n on a constant input and overflows after about
    /// 21 000 samples; with it the state stays finite and the prediction exact.
    #[test]
    fn rls_gain_is_capped_on_a_non_exciting_input() {
        let mut f = Influence::new(InfluenceParams::default()).unwrap();
        for _ in 0..30_000 {
            f.observe(0.025).unwrap();
        }
        let s = f.snapshot();
        assert!(s.f_trace <= 1e12 * (1.0 + 1e-12), "{}", s.f_trace);
        assert!(s.f_trace > 1e11, "cap should be active: {}", s.f_trace);
        assert_eq!(s.observations, 30_000);
        assert!((s.prediction_s.unwrap() - 0.025).abs() < 1e-12);
    }

    #[test]
    fn reset_returns_to_the_prior() {
        let mut f = Influence::new(InfluenceParams::default()).unwrap();
        let fresh = f.snapshot();
        for t in [0.04, 0.05] {
            f.observe(t).unwrap();
        }
        f.reset();
        assert_eq!(f.snapshot(), fresh);
        assert_eq!(f.bound_s(), 0.2);
    }

    mod props {
        use super::super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

            /// For any finite positive input sequence (1 us .. 100 s, arbitrary jumps):
            /// p, q, r stay non-negative and finite, and the bound is finite and >= the
            /// prediction, for every spread form.
            #[test]
            fn state_stays_finite_and_bound_above_prediction(
                xs in proptest::collection::vec(1e-6f64..100.0, 1..400),
                spread in prop_oneof![Just(Spread::StdDev), Just(Spread::Variance), Just(Spread::Innovation)],
                beta in 0.0f64..20.0,
            ) {
                let mut f = Influence::new(InfluenceParams { spread, beta, ..InfluenceParams::default() }).unwrap();
                for x in xs {
                    f.observe(x).unwrap();
                    let s = f.snapshot();
                    let p = s.p_prior.unwrap();
                    prop_assert!(p.is_finite() && p >= 0.0, "p {}", p);
                    prop_assert!(s.p_posterior.is_finite() && s.p_posterior >= 0.0);
                    prop_assert!(s.q.is_finite() && s.q >= 0.0, "q {}", s.q);
                    prop_assert!(s.r.is_finite() && s.r >= 0.0, "r {}", s.r);
                    let b = f.bound_s();
                    let x_pred = s.prediction_s.unwrap();
                    prop_assert!(b.is_finite(), "bound {}", b);
                    prop_assert!(b >= x_pred, "bound {} < prediction {}", b, x_pred);
                }
            }
        }
    }
}
