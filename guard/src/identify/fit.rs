//! The steering fit: `t_a`, `K_delta`, the rate and angle limits, each with a 95 % interval,
//! or a refusal that says why (a log that does not excite the actuator enough).
//!
//! Procedure (docs/identify.md):
//!
//! 1. Measurement noise `sigma` from the second differences of the measured steering (robust:
//!    median absolute deviation), for the limits' tolerances.
//! 2. Angle limit: where the command stays beyond every measured angle by more than the noise
//!    for at least [`SATURATION_HOLD_S`], the measured plateau (the mean over the second half of
//!    each such run) is the limit. Otherwise "not reached".
//! 3. Output error: the model of [`super::lag`] is simulated from the first measured angle and
//!    `sum (delta_meas - delta_model)^2` is minimised: a grid over `t_a` with a golden-section
//!    search over `ln K_delta` at each point, then a golden refinement of `t_a`. The rate limit
//!    is searched with `t_a`, `K_delta` fixed and kept only if it explains the data
//!    significantly better (an F statistic above [`RATE_LIMIT_F`]); then `t_a`, `K_delta` are
//!    refitted under it.
//! 4. Uncertainty: a seeded moving-block bootstrap of the residuals (blocks of three time
//!    constants, so correlated model error is resampled as it is) refitted locally, and the
//!    linearised (Gauss-Newton) standard errors; the reported 95 % interval is the union of
//!    the bootstrap percentile interval and `estimate +- 1.96 se`. The linearised errors are
//!    what catches a log that does not move the actuator: the fit is then flat in the
//!    parameters and their information matrix singular, however the bootstrap happens to land.
//! 5. Refusal: `K_delta` whose interval is wider than `max_rel_uncertainty` of the estimate,
//!    `t_a` whose interval is wider than `max_t_a_uncertainty_s` either side, an estimate on
//!    a search bound, or a singular information matrix.

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::lag::{golden, nelder_mead, peak_rate_demand_radps, simulate, LagParams};
use super::log::CommandTiming;
use super::{Estimate, IdentifyOptions, Outcome};

/// A command beyond every measured angle for this long (s) shows the angle limit.
pub const SATURATION_HOLD_S: f64 = 0.3;
/// F statistic above which the rate limit is kept (a 1-parameter nested model; 25 is far
/// beyond any usual significance level, so noise alone does not invent a limit).
pub const RATE_LIMIT_F: f64 = 25.0;
/// Samples of the first this-many seconds are left out of the cost (the model starts from a
/// noisy measurement).
const WARM_UP_S: f64 = 0.1;

/// The steering fit.
#[derive(Debug, Clone)]
pub struct LagFit {
    pub t_a_s: Outcome<Estimate>,
    pub k_delta_per_s: Outcome<Estimate>,
    pub steering_rate_max_radps: Outcome<Estimate>,
    pub steering_max_rad: Outcome<Estimate>,
    /// Root mean square of measured minus fitted steering, rad.
    pub rms_residual_rad: f64,
    /// `100 (1 - |y - y_fit| / |y - mean y|)`, percent (100: perfect, 0: no better than the mean).
    pub fit_percent: f64,
    /// The measurement noise estimated from the log alone, rad.
    pub noise_rad: f64,
    /// The fitted steering at every sample, for the plot.
    pub fitted_rad: Vec<f64>,
    /// The point estimates the fitted curve uses.
    pub params: LagParams,
}

struct Problem<'a> {
    time: &'a [f64],
    cmd: &'a [f64],
    start: usize,
    angle_max: f64,
    scratch: Vec<f64>,
}

impl Problem<'_> {
    fn model(&mut self, t_a: f64, k: f64, r: f64) -> LagParams {
        LagParams {
            t_a_s: t_a,
            k_delta_per_s: k,
            rate_max_radps: r,
            angle_max_rad: self.angle_max,
        }
    }

    fn sse_of(&mut self, target: &[f64], t_a: f64, k: f64, r: f64) -> f64 {
        let p = self.model(t_a, k, r);
        let mut y = std::mem::take(&mut self.scratch);
        simulate(self.time, self.cmd, target[0], &p, &mut y);
        let s = y[self.start..]
            .iter()
            .zip(&target[self.start..])
            .map(|(a, b)| (a - b) * (a - b))
            .sum();
        self.scratch = y;
        s
    }

    /// Best `ln K` in `[lo, hi]` at `t_a`: `(K, sse)`.
    fn best_k(
        &mut self,
        target: &[f64],
        t_a: f64,
        r: f64,
        lo: f64,
        hi: f64,
        iters: usize,
    ) -> (f64, f64) {
        let (lk, s) = golden(lo, hi, iters, |lk| self.sse_of(target, t_a, lk.exp(), r));
        (lk.exp(), s)
    }

    /// `(t_a, K, sse)` on a grid of `t_a` in `[ta_lo, ta_hi]`, then refined.
    #[allow(clippy::too_many_arguments)]
    fn fit_ta_k(
        &mut self,
        target: &[f64],
        r: f64,
        ta_lo: f64,
        ta_hi: f64,
        step: f64,
        k_lo: f64,
        k_hi: f64,
    ) -> (f64, f64, f64) {
        let (lk_lo, lk_hi) = (k_lo.ln(), k_hi.ln());
        let mut best = (ta_lo, k_lo, f64::INFINITY);
        let n = ((ta_hi - ta_lo) / step).round().max(0.0) as usize;
        for i in 0..=n {
            let ta = ta_lo + i as f64 * step;
            let (k, s) = self.best_k(target, ta, r, lk_lo, lk_hi, 20);
            if s < best.2 {
                best = (ta, k, s);
            }
        }
        if n == 0 {
            return best;
        }
        let (b_lo, b_hi) = ((best.0 - step).max(ta_lo), (best.0 + step).min(ta_hi));
        let (klo2, khi2) = (
            (best.1 * 0.7).ln().max(lk_lo),
            (best.1 * 1.4).ln().min(lk_hi),
        );
        let (ta, s) = golden(b_lo, b_hi, 18, |ta| {
            self.best_k(target, ta, r, klo2, khi2, 22).1
        });
        let (k, s2) = self.best_k(target, ta, r, klo2, khi2, 30);
        if s2.min(s) < best.2 {
            (ta, k, s2)
        } else {
            best
        }
    }

    /// Joint refinement of `(t_a, K[, R])` by Nelder-Mead from a start, in coordinates scaled
    /// to a grid step of `t_a` and 5 % of `K` and `R`: `(t_a, K, R, sse)`.
    #[allow(clippy::too_many_arguments)]
    fn polish(
        &mut self,
        target: &[f64],
        start: (f64, f64, f64),
        ta_hi: f64,
        step: f64,
        k_range: (f64, f64),
        evals: usize,
    ) -> (f64, f64, f64, f64) {
        let (ta, k, r) = start;
        let (with_ta, with_r) = (ta_hi > 0.0, r.is_finite());
        let mut x0 = Vec::new();
        if with_ta {
            x0.push(ta / step);
        }
        x0.push(k.ln() / 0.05);
        if with_r {
            x0.push(r.ln() / 0.05);
        }
        let decode = |x: &[f64]| {
            let mut i = 0;
            let ta = if with_ta {
                i = 1;
                (x[0] * step).clamp(0.0, ta_hi)
            } else {
                0.0
            };
            let k = (x[i] * 0.05).exp().clamp(k_range.0, k_range.1);
            let r = if with_r {
                (x[i + 1] * 0.05).exp()
            } else {
                f64::INFINITY
            };
            (ta, k, r)
        };
        let scale = vec![1.0; x0.len()];
        let (x, s) = nelder_mead(&x0, &scale, evals, 1e-9, |x| {
            let (a, b, c) = decode(x);
            self.sse_of(target, a, b, c)
        });
        let (a, b, c) = decode(&x);
        (a, b, c, s)
    }

    fn best_r(&mut self, target: &[f64], t_a: f64, k: f64, lo: f64, hi: f64) -> (f64, f64) {
        let (lr, s) = golden(lo.ln(), hi.ln(), 30, |lr| {
            self.sse_of(target, t_a, k, lr.exp())
        });
        (lr.exp(), s)
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Noise of a signal from its second differences (robust to the signal's own curvature).
pub fn noise_from_second_differences(y: &[f64]) -> f64 {
    let mut d: Vec<f64> = y.windows(3).map(|w| w[2] - 2.0 * w[1] + w[0]).collect();
    let m = median(&mut d.clone());
    let mut dev: Vec<f64> = d.iter_mut().map(|x| (*x - m).abs()).collect();
    1.4826 * median(&mut dev) / 6f64.sqrt()
}

/// The angle limit from command saturation (module docs, step 2).
fn angle_limit(time: &[f64], cmd: &[f64], meas: &[f64], noise: f64) -> Outcome<Estimate> {
    let peak = meas.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let margin = (5.0 * noise).max(0.003).max(0.02 * peak);
    let mut plateau = Vec::new();
    let mut runs = 0;
    let mut i = 0;
    while i < cmd.len() {
        let s = cmd[i].signum();
        if cmd[i].abs() <= peak + margin {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < cmd.len() && cmd[j].signum() == s && cmd[j].abs() > peak + margin {
            j += 1;
        }
        if time[j - 1] - time[i] >= SATURATION_HOLD_S {
            let mid = time[i] + 0.5 * (time[j - 1] - time[i]);
            let vals: Vec<f64> = (i..j)
                .filter(|&k| time[k] >= mid)
                .map(|k| meas[k].abs())
                .collect();
            // A run whose measured angle still moves is a slow actuator, not a limit.
            let (lo, hi) = vals
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
            if hi - lo <= 8.0 * noise.max(1e-4) {
                plateau.extend(vals);
                runs += 1;
            }
        }
        i = j;
    }
    if plateau.is_empty() {
        return Outcome::Refused(format!(
            "not reached: the command never stayed beyond the largest measured angle ({peak:.4} rad) \
             for {SATURATION_HOLD_S} s"
        ));
    }
    let n = plateau.len() as f64;
    let mean = plateau.iter().sum::<f64>() / n;
    let sd =
        (plateau.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    // The plateau's mean is known to sd / sqrt(n); quantisation of the sensor is not noise the
    // mean averages out, so the interval is at least the noise itself.
    let half = (1.96 * sd / n.sqrt()).max(noise).max(1e-5);
    Outcome::Fitted(Estimate {
        value: mean,
        lo: mean - half,
        hi: mean + half,
        note: format!("{runs} saturated run(s)"),
    })
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (a, b) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[a] + (sorted[b] - sorted[a]) * (pos - a as f64)
}

/// Fits the steering model to `meas` driven by `cmd`.
pub fn fit_lag(
    time: &[f64],
    cmd: &[f64],
    meas: &[f64],
    timing: CommandTiming,
    opts: &IdentifyOptions,
) -> Result<LagFit, String> {
    let n = time.len();
    let dt = {
        let mut d: Vec<f64> = time.windows(2).map(|w| w[1] - w[0]).collect();
        median(&mut d)
    };
    let noise = noise_from_second_differences(meas);
    let cmd_span = cmd.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x))
        - cmd.iter().fold(f64::INFINITY, |m, &x| m.min(x));
    if cmd_span <= 2.0 * noise.max(1e-6) {
        return Err(format!(
            "not enough excitation: the commanded steering spans {cmd_span:.2e} rad, within the \
             measurement noise ({noise:.2e} rad); steer (docs/identify.md, \"Excitation\")"
        ));
    }
    let angle = angle_limit(time, cmd, meas, noise);
    let angle_max = match &angle {
        Outcome::Fitted(e) => e.value,
        Outcome::Refused(_) => f64::INFINITY,
    };
    let start = time
        .iter()
        .position(|&t| t - time[0] >= WARM_UP_S)
        .unwrap_or(0);
    let mut pb = Problem {
        time,
        cmd,
        start,
        angle_max,
        scratch: Vec::with_capacity(n),
    };
    let (k_lo, k_hi) = opts.k_delta_range_per_s;
    let observable = timing == CommandTiming::Sent;
    let ta_hi = if observable { opts.max_t_a_s } else { 0.0 };
    // The grid's step; Nelder-Mead refines far below it.
    let step = (dt / 2.0).clamp(1e-3, 1e-2);
    let sse_floor = |s: f64| s.max(1e-30);

    // Round 1: no rate limit.
    let (mut ta, mut k, mut sse) = pb.fit_ta_k(meas, f64::INFINITY, 0.0, ta_hi, step, k_lo, k_hi);
    let sse_free = sse;
    // The rate limit, searched from far below to far above anything the log asks for.
    let jump = cmd
        .windows(2)
        .fold(0.0f64, |m, w| m.max((w[1] - w[0]).abs()))
        .max(cmd_span);
    let r_hi = (k_hi * jump).max(1.0);
    let (r_try, sse_r) = pb.best_r(meas, ta, k, 1e-3, r_hi);
    let m = (n - start) as f64;
    let f_stat = (sse_free - sse_r) / (sse_floor(sse_r) / (m - 3.0).max(1.0));
    let mut rate = f64::INFINITY;
    if f_stat > RATE_LIMIT_F {
        rate = r_try;
        for _ in 0..2 {
            let (a, b, _) = pb.fit_ta_k(meas, rate, 0.0, ta_hi, step, k_lo, k_hi);
            ta = a;
            k = b;
            let (r2, s2) = pb.best_r(meas, ta, k, rate * 0.5, rate * 2.0);
            rate = r2;
            sse = s2;
        }
    }
    let (a, b, c, s) = pb.polish(meas, (ta, k, rate), ta_hi, step, (k_lo, k_hi), 600);
    if s < sse {
        (ta, k, rate, sse) = (a, b, c, s);
    }
    let rate_found = rate.is_finite();
    let p_hat = pb.model(ta, k, rate);
    let mut fitted = Vec::new();
    simulate(time, cmd, meas[0], &p_hat, &mut fitted);
    let resid: Vec<f64> = meas.iter().zip(&fitted).map(|(a, b)| a - b).collect();
    let used = &resid[start..];
    let rms = (used.iter().map(|r| r * r).sum::<f64>() / m).sqrt();
    let mean_y = meas[start..].iter().sum::<f64>() / m;
    let spread = meas[start..]
        .iter()
        .map(|y| (y - mean_y) * (y - mean_y))
        .sum::<f64>()
        .sqrt();
    let fit_percent = 100.0 * (1.0 - (rms * m.sqrt()) / spread.max(1e-300));

    // Linearised standard errors of (t_a, ln K, ln R).
    let mut cols: Vec<Vec<f64>> = Vec::new();
    let mut pert = |dta: f64, dlk: f64, dlr: f64, out: &mut Vec<f64>| {
        let p = pb.model(ta + dta, k * dlk.exp(), rate * dlr.exp());
        simulate(time, cmd, meas[0], &p, out);
    };
    let (mut yp, mut ym) = (Vec::new(), Vec::new());
    let h_ta = (step / 2.0).min(ta.max(step / 2.0));
    let mut params = vec![(h_ta, 0.0, 0.0), (0.0, 0.01, 0.0)];
    if !observable {
        params.remove(0);
    }
    if rate_found {
        params.push((0.0, 0.0, 0.01));
    }
    for &(a, b, c) in &params {
        pert(a, b, c, &mut yp);
        pert(-a, -b, -c, &mut ym);
        let h = if a != 0.0 {
            2.0 * a
        } else if b != 0.0 {
            2.0 * b
        } else {
            2.0 * c
        };
        cols.push((start..n).map(|i| (yp[i] - ym[i]) / h).collect());
    }
    let pn = cols.len();
    let jac = DMatrix::from_fn(n - start, pn, |i, j| cols[j][i]);
    let info = jac.transpose() * &jac;
    let sigma2 = (sse / (m - pn as f64).max(1.0)).max((noise * noise).max(1e-14));
    let scale: Vec<f64> = (0..pn).map(|j| info[(j, j)].sqrt().max(1e-300)).collect();
    let scaled = DMatrix::from_fn(pn, pn, |i, j| info[(i, j)] / (scale[i] * scale[j]));
    let se: Option<Vec<f64>> = scaled
        .clone()
        .try_inverse()
        .filter(|_| {
            let ev = scaled.clone().symmetric_eigen().eigenvalues;
            let (lo, hi) = ev
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
            lo > 1e-9 * hi
                && info.iter().all(|x| x.is_finite())
                && (0..pn).all(|j| info[(j, j)] > 0.0)
        })
        .map(|inv| {
            (0..pn)
                .map(|j| (sigma2 * inv[(j, j)]).sqrt() / scale[j])
                .collect()
        });
    let Some(se) = se else {
        return Err(format!(
            "not enough excitation: the measured steering does not depend on {} in this log \
             (singular information matrix); steer with steps (docs/identify.md, \"Excitation\")",
            if observable {
                "t_a and K_delta"
            } else {
                "K_delta"
            }
        ));
    };
    let se_ta = if observable { se[0] } else { 0.0 };
    let se_lk = se[usize::from(observable)];
    let se_lr = if rate_found { se[pn - 1] } else { 0.0 };

    // Moving-block residual bootstrap, refitted locally.
    let block = ((3.0 / k / dt).ceil() as usize).clamp(5, (used.len() / 4).max(5));
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let (mut bt, mut bk, mut br) = (Vec::new(), Vec::new(), Vec::new());
    let mut target = meas.to_vec();
    for _ in 0..opts.bootstrap {
        let mut i = start;
        while i < n {
            let from = start + rng.random_range(0..used.len().saturating_sub(block).max(1));
            for b in 0..block {
                if i >= n {
                    break;
                }
                target[i] = fitted[i] + resid[(from + b).min(n - 1)];
                i += 1;
            }
        }
        target[..start].copy_from_slice(&meas[..start]);
        let (a, b, c, _) = pb.polish(&target, (ta, k, rate), ta_hi, step, (k_lo, k_hi), 100);
        bt.push(a);
        bk.push(b);
        br.push(c);
    }
    let interval = |v: f64, boot: &mut Vec<f64>, half_lin: f64, relative: bool| -> (f64, f64) {
        let (mut lo, mut hi) = if relative {
            (v * (-half_lin).exp(), v * half_lin.exp())
        } else {
            (v - half_lin, v + half_lin)
        };
        if boot.len() >= 10 {
            boot.sort_by(f64::total_cmp);
            lo = lo.min(percentile(boot, 0.025));
            hi = hi.max(percentile(boot, 0.975));
        }
        (lo, hi)
    };
    let t_a = if !observable {
        Outcome::Refused(
            "not observable: this log's commanded steering is the one in effect (after t_a), \
             as in the plant's CSV; log the command as sent (docs/identify.md)"
                .into(),
        )
    } else {
        let (lo, hi) = interval(ta, &mut bt, 1.96 * se_ta, false);
        let lo = lo.max(0.0);
        let half = 0.5 * (hi - lo);
        let tol = opts.max_t_a_uncertainty_s.unwrap_or(dt);
        let e = Estimate {
            value: ta,
            lo,
            hi,
            note: String::new(),
        };
        if ta >= ta_hi - step {
            Outcome::Refused(format!("at the search bound {ta_hi} s (--max-t-a-s): the dead time is longer or the log does not show it"))
        } else if half > tol {
            Outcome::Refused(format!(
                "not enough excitation: 95 % interval [{lo:.4}, {hi:.4}] s is wider than +-{tol:.4} s"
            ))
        } else {
            Outcome::Fitted(e)
        }
    };
    let k_delta = {
        let (lo, hi) = interval(k, &mut bk, 1.96 * se_lk, true);
        let rel = 0.5 * (hi - lo) / k;
        if k <= k_lo * 1.01 || k >= k_hi * 0.99 {
            Outcome::Refused(format!("at the search bound [{k_lo}, {k_hi}] 1/s"))
        } else if rel > opts.max_rel_uncertainty {
            Outcome::Refused(format!(
                "not enough excitation: 95 % interval [{lo:.2}, {hi:.2}] 1/s is wider than +-{:.0} % of {k:.2}",
                100.0 * opts.max_rel_uncertainty
            ))
        } else {
            Outcome::Fitted(Estimate {
                value: k,
                lo,
                hi,
                note: String::new(),
            })
        }
    };
    let rate_out = if rate_found {
        let (lo, hi) = interval(rate, &mut br, 1.96 * se_lr, true);
        Outcome::Fitted(Estimate {
            value: rate,
            lo,
            hi,
            note: format!("F = {f_stat:.0}"),
        })
    } else {
        let demand = peak_rate_demand_radps(time, cmd, meas[0], &p_hat);
        Outcome::Refused(format!(
            "not reached: no rate limit explains the log better (F = {:.1}); the log asked for up to {demand:.3} rad/s",
            f_stat.max(0.0)
        ))
    };
    Ok(LagFit {
        t_a_s: t_a,
        k_delta_per_s: k_delta,
        steering_rate_max_radps: rate_out,
        steering_max_rad: angle,
        rms_residual_rad: rms,
        fit_percent,
        noise_rad: noise,
        fitted_rad: fitted,
        params: p_hat,
    })
}
