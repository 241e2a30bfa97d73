//! The steering actuator's model and its output-error fit: a dead time `t_a`, then the
//! first-order lag `d(delta_a)/dt = K_delta (delta(t - t_a) - delta_a)` (the paper's steering
//! model, "System dynamics", solved exactly as in `plant::kinematic::lag_response`), its rate
//! limited to `R` and the command clamped to the angle limit `S` (as `plant::actuator`).
//!
//! The commanded steering is held between samples (zero-order hold). [`simulate`] integrates
//! the model exactly between the sample times and the instants the delayed command changes,
//! so its prediction depends on `t_a` continuously, not in steps of the sample period.

/// The parameters of [`simulate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagParams {
    pub t_a_s: f64,
    pub k_delta_per_s: f64,
    /// Rate limit, rad/s (`f64::INFINITY`: none).
    pub rate_max_radps: f64,
    /// Angle limit the command is clamped to, rad (`f64::INFINITY`: none).
    pub angle_max_rad: f64,
}

/// Exact solution over `h_s` of the rate-limited lag towards the held command `u`: a ramp at
/// the rate limit while `K |u - delta| > R`, then the exponential `u - (u - delta) e^{-K h}`.
pub fn advance(delta_rad: f64, u_rad: f64, k: f64, rate_max: f64, h_s: f64) -> f64 {
    let mut delta = delta_rad;
    let mut h = h_s;
    let e = u_rad - delta;
    if rate_max.is_finite() && k * e.abs() > rate_max {
        let ramp_s = (e.abs() - rate_max / k) / rate_max;
        if h <= ramp_s {
            return delta + rate_max * h * e.signum();
        }
        delta += rate_max * ramp_s * e.signum();
        h -= ramp_s;
    }
    u_rad - (u_rad - delta) * (-k * h).exp()
}

/// The model's steering at every sample time, from `delta_0` at the first one. `cmd[i]` is the
/// command sent at `time[i]` and held until `time[i + 1]`; before `time[0] + t_a` the command
/// `cmd[0]` is taken as already in effect.
pub fn simulate(time_s: &[f64], cmd_rad: &[f64], delta_0: f64, p: &LagParams, out: &mut Vec<f64>) {
    out.clear();
    let n = time_s.len();
    if n == 0 {
        return;
    }
    let clamp = |u: f64| u.clamp(-p.angle_max_rad, p.angle_max_rad);
    let mut delta = delta_0;
    out.push(delta);
    // j: the command in effect at `tau`; it changes at time[j + 1] + t_a.
    let mut j = 0usize;
    let mut tau = time_s[0];
    while j + 1 < n && time_s[j + 1] + p.t_a_s <= tau {
        j += 1;
    }
    for &t_next in &time_s[1..] {
        while j + 1 < n && time_s[j + 1] + p.t_a_s < t_next {
            let brk = time_s[j + 1] + p.t_a_s;
            if brk > tau {
                delta = advance(
                    delta,
                    clamp(cmd_rad[j]),
                    p.k_delta_per_s,
                    p.rate_max_radps,
                    brk - tau,
                );
                tau = brk;
            }
            j += 1;
        }
        delta = advance(
            delta,
            clamp(cmd_rad[j]),
            p.k_delta_per_s,
            p.rate_max_radps,
            t_next - tau,
        );
        tau = t_next;
        out.push(delta);
    }
}

/// The largest rate the unlimited model asks for anywhere in the log under `p` (rate limit
/// ignored), rad/s.
pub fn peak_rate_demand_radps(time_s: &[f64], cmd_rad: &[f64], delta_0: f64, p: &LagParams) -> f64 {
    let mut free = *p;
    free.rate_max_radps = f64::INFINITY;
    let mut y = Vec::new();
    simulate(time_s, cmd_rad, delta_0, &free, &mut y);
    // The demand is largest just after the delayed command changes: K |u_new - delta|.
    let mut peak: f64 = 0.0;
    for i in 0..time_s.len() {
        let u = cmd_rad[i].clamp(-p.angle_max_rad, p.angle_max_rad);
        peak = peak.max(p.k_delta_per_s * (u - y[i]).abs());
    }
    peak
}

/// Golden-section minimum of `f` on `[lo, hi]` after `iters` steps: `(argmin, min)`.
pub fn golden(mut lo: f64, mut hi: f64, iters: usize, mut f: impl FnMut(f64) -> f64) -> (f64, f64) {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut a = hi - g * (hi - lo);
    let mut b = lo + g * (hi - lo);
    let (mut fa, mut fb) = (f(a), f(b));
    for _ in 0..iters {
        if fa <= fb {
            hi = b;
            b = a;
            fb = fa;
            a = hi - g * (hi - lo);
            fa = f(a);
        } else {
            lo = a;
            a = b;
            fa = fb;
            b = lo + g * (hi - lo);
            fb = f(b);
        }
    }
    if fa <= fb {
        (a, fa)
    } else {
        (b, fb)
    }
}

/// Nelder-Mead minimum of `f` from `x0` with initial simplex steps `scale`, after at most
/// `max_evals` evaluations or when the simplex's values agree to `f_tol`: `(argmin, min)`.
pub fn nelder_mead(
    x0: &[f64],
    scale: &[f64],
    max_evals: usize,
    f_tol: f64,
    mut f: impl FnMut(&[f64]) -> f64,
) -> (Vec<f64>, f64) {
    let n = x0.len();
    let mut pts: Vec<Vec<f64>> = vec![x0.to_vec()];
    for i in 0..n {
        let mut p = x0.to_vec();
        p[i] += scale[i];
        pts.push(p);
    }
    let mut vals: Vec<f64> = pts.iter().map(|p| f(p)).collect();
    let mut evals = n + 1;
    while evals < max_evals {
        let mut order: Vec<usize> = (0..=n).collect();
        order.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
        pts = order.iter().map(|&i| pts[i].clone()).collect();
        vals = order.iter().map(|&i| vals[i]).collect();
        if (vals[n] - vals[0]).abs() <= f_tol * (vals[0].abs() + 1e-300) {
            break;
        }
        let centroid: Vec<f64> = (0..n)
            .map(|j| pts[..n].iter().map(|p| p[j]).sum::<f64>() / n as f64)
            .collect();
        let along = |t: f64| -> Vec<f64> {
            (0..n)
                .map(|j| centroid[j] + t * (pts[n][j] - centroid[j]))
                .collect()
        };
        let xr = along(-1.0);
        let fr = f(&xr);
        evals += 1;
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            evals += 1;
            if fe < fr {
                pts[n] = xe;
                vals[n] = fe;
            } else {
                pts[n] = xr;
                vals[n] = fr;
            }
        } else if fr < vals[n - 1] {
            pts[n] = xr;
            vals[n] = fr;
        } else {
            let (xc, fc) = if fr < vals[n] {
                let x = along(-0.5);
                let v = f(&x);
                (x, v)
            } else {
                let x = along(0.5);
                let v = f(&x);
                (x, v)
            };
            evals += 1;
            if fc < vals[n].min(fr) {
                pts[n] = xc;
                vals[n] = fc;
            } else {
                for i in 1..=n {
                    pts[i] = (0..n)
                        .map(|j| pts[0][j] + 0.5 * (pts[i][j] - pts[0][j]))
                        .collect();
                    vals[i] = f(&pts[i]);
                }
                evals += n;
            }
        }
    }
    let best = (0..=n)
        .min_by(|&a, &b| vals[a].total_cmp(&vals[b]))
        .unwrap_or(0);
    (pts[best].clone(), vals[best])
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant::actuator::ActuatorLimits;
    use plant::kinematic::lag_response;
    use plant::vehicle::VehicleParams;

    fn p(t_a: f64, k: f64) -> LagParams {
        LagParams {
            t_a_s: t_a,
            k_delta_per_s: k,
            rate_max_radps: f64::INFINITY,
            angle_max_rad: f64::INFINITY,
        }
    }

    #[test]
    fn without_limits_advance_is_the_exact_lag() {
        for (d, u, k, h) in [
            (0.0, 0.3, 30.0, 0.01),
            (0.2, -0.1, 5.0, 0.3),
            (0.1, 0.1, 30.0, 1.0),
        ] {
            let want = lag_response(u, d, k, h);
            assert!((advance(d, u, k, f64::INFINITY, h) - want).abs() < 1e-15);
        }
    }

    #[test]
    fn the_rate_limited_lag_matches_a_fine_euler_integration() {
        let lim = ActuatorLimits::of(&VehicleParams::prius());
        let (k, r) = (lim.k_delta_per_s, lim.steering_rate_max_radps);
        for (d0, u, h) in [
            (0.0f64, 0.5f64, 0.05f64),
            (0.0, 0.5, 0.5),
            (0.3, -0.2, 0.2),
            (0.0, 0.02, 0.2),
        ] {
            let mut d = d0;
            let dt: f64 = 1e-6;
            for _ in 0..(h / dt).round() as usize {
                d += dt * (k * (u - d)).clamp(-r, r);
            }
            let got = advance(d0, u, k, r, h);
            assert!((got - d).abs() < 1e-5, "{d0} {u} {h}: {got} vs {d}");
        }
    }

    #[test]
    fn a_step_responds_after_exactly_the_dead_time() {
        // A step sent at t = 0.1 s, sampled every 10 ms, dead time 25 ms: flat until 0.125 s,
        // then 1 - e^{-K (t - 0.125)}.
        let time: Vec<f64> = (0..40).map(|i| i as f64 * 0.01).collect();
        let cmd: Vec<f64> = time
            .iter()
            .map(|&t| if t >= 0.1 - 1e-12 { 0.2 } else { 0.0 })
            .collect();
        let mut y = Vec::new();
        simulate(&time, &cmd, 0.0, &p(0.025, 20.0), &mut y);
        for (t, yi) in time.iter().zip(&y) {
            let want = if *t <= 0.125 {
                0.0
            } else {
                0.2 * (1.0 - (-20.0 * (t - 0.125)).exp())
            };
            assert!((yi - want).abs() < 1e-12, "t {t}: {yi} vs {want}");
        }
    }

    #[test]
    fn nelder_mead_finds_a_rosenbrock_minimum() {
        let (x, fx) = nelder_mead(&[-1.2, 1.0], &[0.5, 0.5], 4000, 1e-14, |x| {
            100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2)
        });
        assert!(
            (x[0] - 1.0).abs() < 1e-3 && (x[1] - 1.0).abs() < 1e-3 && fx < 1e-6,
            "{x:?} {fx}"
        );
    }

    #[test]
    fn golden_finds_a_parabola_minimum() {
        // The minimum's location is found to about sqrt(machine epsilon): f is flat below.
        let (x, fx) = golden(-3.0, 5.0, 60, |x| (x - 1.25) * (x - 1.25) + 2.0);
        assert!(
            (x - 1.25).abs() < 1e-7 && (fx - 2.0).abs() < 1e-12,
            "{x} {fx}"
        );
    }
}
