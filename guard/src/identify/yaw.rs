//! The steady-state yaw response over speed: the understeer gradient.
//!
//! In a steady turn the single-track model gives `delta = L / R + K_us a_y` (Gillespie,
//! *Fundamentals of Vehicle Dynamics*, Eq. 6-19; Rajamani, Eq. 3.16), with `1/R = r / v` and
//! `a_y = v r`. With the tangent of the kinematic model (paper, Eq. 1: `kappa =
//! tan(delta) C_r / L`) and a steering offset `delta_0`:
//!
//! ```text
//! tan(delta) = delta_0 + L_eff (r / v) + K_us (v r)
//! ```
//!
//! `L_eff = L / C_r` is the kinematic model's effective wheelbase and `K_us` (rad per m/s^2)
//! the understeer gradient (0 for the kinematic model). The steady-state yaw-rate gain is
//! `r / tan(delta) = v / (L_eff + K_us v^2)`. Steady windows of the log (steering and speed
//! held, speed above `min_speed_mps`) give one point each; the three coefficients are a least
//! squares fit, with a seeded case-resampling bootstrap over the windows for the intervals.

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Estimate, IdentifyOptions, Outcome};

/// Length of a steady window, seconds; the steering and speed must also have been held for as
/// long before it (the yaw rate settles).
pub const WINDOW_S: f64 = 0.5;

/// One steady window's means.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyPoint {
    pub speed_mps: f64,
    pub steering_rad: f64,
    pub yaw_rate_radps: f64,
}

/// The steady-state fit.
#[derive(Debug, Clone)]
pub struct YawFit {
    pub points: Vec<SteadyPoint>,
    pub l_eff_m: Estimate,
    pub understeer_rad_per_mps2: Outcome<Estimate>,
    pub steering_offset_rad: f64,
    /// `L_eff + K_us v_ref^2` at `reference_speed_mps`, m: the wheelbase over `C_r` the guard's
    /// kinematic model needs to match the vehicle's yaw gain there.
    pub l_at_reference_m: Estimate,
    pub reference_speed_mps: f64,
    /// RMS of the fit's residual in `tan(delta)`.
    pub rms_residual_rad: f64,
    /// `100 (1 - |res| / |tan(delta) - mean|)`, percent.
    pub fit_percent: f64,
}

/// The steady windows of a log.
pub fn steady_points(
    time: &[f64],
    steering: &[f64],
    speed: &[f64],
    yaw_rate: &[f64],
    noise_rad: f64,
    min_speed_mps: f64,
) -> Vec<SteadyPoint> {
    let mut out = Vec::new();
    let n = time.len();
    let mut a = 0;
    // Windows [a, b): the steering and speed stay within tolerance from a' (WINDOW_S before a)
    // to b.
    while a < n {
        let mut b = a;
        while b < n && time[b] - time[a] < WINDOW_S {
            b += 1;
        }
        if b >= n {
            break;
        }
        let mut a0 = a;
        while a0 > 0 && time[a] - time[a0 - 1] <= WINDOW_S {
            a0 -= 1;
        }
        if time[a] - time[a0] < WINDOW_S * 0.95 {
            a = b;
            continue;
        }
        // Steady: the means of the four quarters of [a0, b) agree to within the noise of a
        // quarter's mean (a range test would need a tolerance of several noise widths, which
        // lets the tail of a step in).
        let quarter_spread = |v: &[f64]| {
            let q = v.len() / 4;
            let means: Vec<f64> = (0..4)
                .map(|i| v[i * q..(i + 1) * q].iter().sum::<f64>() / q.max(1) as f64)
                .collect();
            means.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(x))
                - means.iter().fold(f64::INFINITY, |m, &x| m.min(x))
        };
        let q = ((b - a0) / 4).max(1) as f64;
        let tol_d = (5.0 * noise_rad / q.sqrt()).max(0.001);
        let m = (b - a) as f64;
        let v = speed[a..b].iter().sum::<f64>() / m;
        if b - a0 >= 8
            && quarter_spread(&steering[a0..b]) <= tol_d
            && quarter_spread(&speed[a0..b]) <= (0.02 * v).max(0.1)
            && v >= min_speed_mps
        {
            out.push(SteadyPoint {
                speed_mps: v,
                steering_rad: steering[a..b].iter().sum::<f64>() / m,
                yaw_rate_radps: yaw_rate[a..b].iter().sum::<f64>() / m,
            });
        }
        a = b;
    }
    out
}

/// Least squares of `tan(delta) = c0 + c1 (r/v) + c2 (v r)`; `with_us = false` drops `c2`.
fn solve(points: &[SteadyPoint], with_us: bool) -> Option<Vector3<f64>> {
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for p in points {
        let row = Vector3::new(
            1.0,
            p.yaw_rate_radps / p.speed_mps,
            if with_us {
                p.speed_mps * p.yaw_rate_radps
            } else {
                0.0
            },
        );
        ata += row * row.transpose();
        atb += row * p.steering_rad.tan();
    }
    if !with_us {
        ata[(2, 2)] = 1.0;
    }
    let sol = ata.try_inverse()? * atb;
    sol.iter().all(|x| x.is_finite()).then_some(sol)
}

fn pct(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (a, b) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[a] + (sorted[b] - sorted[a]) * (pos - a as f64)
}

/// Fits the steady-state response. `reference_speed_mps`: where `l_at_reference_m` is given
/// (the caller's choice; [`super::identify`] takes the log's median moving speed).
pub fn fit_yaw(
    points: Vec<SteadyPoint>,
    reference_speed_mps: f64,
    opts: &IdentifyOptions,
) -> Result<YawFit, String> {
    let turning: Vec<&SteadyPoint> = points
        .iter()
        .filter(|p| p.steering_rad.abs() > 0.005)
        .collect();
    if points.len() < 6 || turning.len() < 4 {
        return Err(format!(
            "not enough excitation: {} steady window(s) of {WINDOW_S} s above {} m/s, {} of them turning; \
             at least 6 with 4 turning are needed (hold the steering in turns at several speeds)",
            points.len(),
            opts.min_speed_mps,
            turning.len()
        ));
    }
    let v2: Vec<f64> = turning.iter().map(|p| p.speed_mps * p.speed_mps).collect();
    let (v2lo, v2hi) = v2
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    let with_us = v2hi > 1.3 * v2lo;
    let sol = solve(&points, with_us)
        .ok_or("the steady windows do not determine the yaw gain (singular)")?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x9e37_79b9);
    let (mut bl, mut bu, mut bref) = (Vec::new(), Vec::new(), Vec::new());
    let vr2 = reference_speed_mps * reference_speed_mps;
    for _ in 0..opts.bootstrap.max(if opts.bootstrap > 0 { 50 } else { 0 }) {
        let sample: Vec<SteadyPoint> = (0..points.len())
            .map(|_| points[rng.random_range(0..points.len())])
            .collect();
        if let Some(s) = solve(&sample, with_us) {
            bl.push(s[1]);
            bu.push(s[2]);
            bref.push(s[1] + s[2] * vr2);
        }
    }
    let est = |v: f64, b: &mut Vec<f64>| {
        if b.len() >= 10 {
            b.sort_by(f64::total_cmp);
            Estimate {
                value: v,
                lo: pct(b, 0.025).min(v),
                hi: pct(b, 0.975).max(v),
                note: String::new(),
            }
        } else {
            Estimate {
                value: v,
                lo: f64::NAN,
                hi: f64::NAN,
                note: "no bootstrap".into(),
            }
        }
    };
    let l_eff = est(sol[1], &mut bl);
    let l_ref = est(sol[1] + sol[2] * vr2, &mut bref);
    let understeer = if !with_us {
        Outcome::Refused(format!(
            "not identified: the steady turns were all near {:.1} m/s; turns at two speeds at \
             least 15 % apart are needed (the yaw gain at that speed is kept)",
            v2lo.sqrt()
        ))
    } else {
        let e = est(sol[2], &mut bu);
        // Known well enough if it fixes the yaw gain over the logged speeds to 5 %.
        let effect = 0.5 * (e.hi - e.lo) * (v2hi - v2lo);
        if effect.is_nan() || effect > 0.05 * sol[1].abs() {
            Outcome::Refused(format!(
                "not enough excitation: 95 % interval [{:.2e}, {:.2e}] rad/(m/s^2) leaves the yaw gain \
                 between {:.1} and {:.1} m/s uncertain by more than 5 %",
                e.lo,
                e.hi,
                v2lo.sqrt(),
                v2hi.sqrt()
            ))
        } else {
            Outcome::Fitted(e)
        }
    };
    let y: Vec<f64> = points.iter().map(|p| p.steering_rad.tan()).collect();
    let pred: Vec<f64> = points
        .iter()
        .map(|p| {
            sol[0]
                + sol[1] * p.yaw_rate_radps / p.speed_mps
                + sol[2] * p.speed_mps * p.yaw_rate_radps
        })
        .collect();
    let m = y.len() as f64;
    let mean = y.iter().sum::<f64>() / m;
    let res = y
        .iter()
        .zip(&pred)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>();
    let tot = y.iter().map(|a| (a - mean) * (a - mean)).sum::<f64>();
    Ok(YawFit {
        points,
        l_eff_m: l_eff,
        understeer_rad_per_mps2: understeer,
        steering_offset_rad: sol[0],
        l_at_reference_m: l_ref,
        reference_speed_mps,
        rms_residual_rad: (res / m).sqrt(),
        fit_percent: 100.0 * (1.0 - (res / tot.max(1e-300)).sqrt()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_closed_form_steady_state_is_recovered() {
        // Points exactly on tan(delta) = 0.002 + 2.7 r/v + 1.2e-3 v r.
        let (d0, l, k) = (0.002, 2.7, 1.2e-3);
        let mut pts = Vec::new();
        for v in [6.0, 10.0, 15.0, 20.0] {
            for d in [-0.05, -0.02, 0.03, 0.06] {
                // Solve for r: tan d - d0 = r (l / v + k v).
                let r = (f64::tan(d) - d0) / (l / v + k * v);
                pts.push(SteadyPoint {
                    speed_mps: v,
                    steering_rad: d,
                    yaw_rate_radps: r,
                });
            }
        }
        let fit = fit_yaw(pts, 12.0, &IdentifyOptions::default()).unwrap();
        assert!((fit.l_eff_m.value - l).abs() < 1e-9);
        assert!((fit.steering_offset_rad - d0).abs() < 1e-12);
        let Outcome::Fitted(us) = fit.understeer_rad_per_mps2 else {
            panic!()
        };
        assert!((us.value - k).abs() < 1e-12);
        assert!((fit.l_at_reference_m.value - (l + k * 144.0)).abs() < 1e-9);
    }

    #[test]
    fn one_speed_keeps_the_gain_and_refuses_the_gradient() {
        let mut pts = Vec::new();
        for d in [-0.05f64, -0.03, -0.01, 0.02, 0.04, 0.06] {
            let r = d.tan() / (3.0 / 10.0);
            pts.push(SteadyPoint {
                speed_mps: 10.0,
                steering_rad: d,
                yaw_rate_radps: r,
            });
        }
        let fit = fit_yaw(pts, 10.0, &IdentifyOptions::default()).unwrap();
        assert!(matches!(fit.understeer_rad_per_mps2, Outcome::Refused(_)));
        assert!((fit.l_at_reference_m.value - 3.0).abs() < 1e-9);
    }
}
