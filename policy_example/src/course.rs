//! What the policy sees of the world: the track, the look-ahead target waypoint and the speed
//! reference along the track.
//!
//! # Features (paper, Experiment C)
//!
//! The net's inputs are `[dx, dy, dtheta]`, "the relative position and heading with a target
//! waypoint". The target waypoint is the centre-line point a look-ahead distance
//! `d = d0 + T v` ahead (in arc length) of the vehicle's projection on the centre line, and
//! `dx, dy, dtheta` are its position and heading in the vehicle frame (x forward, y left). A
//! look-ahead that grows with speed is what makes one net usable from a standstill to the
//! friction limit: the time to reach the target stays about `T`.
//!
//! # Speed reference (a decision; the paper tracks a constant 75 m/s)
//!
//! The bundled tracks have corners of 8-50 m radius, where no car holds 75 m/s. The reference
//! is therefore the configured target speed lowered to the friction-limited cornering speed
//! `v <= sqrt(a_lat_max / |kappa(s)|)` (with `a_lat_max = mu g` times a margin, from
//! [`PolicyConfig::lateral_accel_limit_mps2`]), and then made reachable with the configured
//! acceleration and braking limits by a backward and a forward pass around the closed loop
//! (the usual forward-backward profile). Set the limit to `None` for the paper's constant
//! speed. The profile is computed once, when the policy is built; looking it up is a pure
//! function of `s`.

use plant::track::{wrap_angle_rad, Track};

use crate::mlp::Features;
use crate::policy::PolicyConfig;

/// Spacing of the speed profile samples, m (rounded so an integer number fits in a lap).
const PROFILE_SPACING_M: f64 = 1.0;

/// Curvature magnitude below which a track counts as straight for the profile, 1/m.
const STRAIGHT_CURVATURE_PER_M: f64 = 1e-9;

/// Everything the policy derives from one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// `[dx_m, dy_m, dtheta_rad]` of the target waypoint in the vehicle frame.
    pub features: Features,
    /// Arc length of the vehicle's projection on the centre line, m.
    pub s_m: f64,
    /// Signed distance to the centre line, positive left, m.
    pub lateral_error_m: f64,
    /// The look-ahead distance used, m.
    pub lookahead_m: f64,
    /// Speed reference at `s_m`, m/s.
    pub speed_ref_mps: f64,
    /// Slope of the speed reference along the track at `s_m`, (m/s)/m.
    pub speed_ref_slope_per_s: f64,
}

/// A track with the policy's look-ahead and speed profile.
#[derive(Clone, Debug)]
pub struct Course {
    track: Track,
    cfg: PolicyConfig,
    /// Speed reference at `s = i * spacing`, one value per sample (the loop closes).
    profile_mps: Vec<f64>,
    spacing_m: f64,
}

impl Course {
    /// Builds the speed profile. `cfg` must be valid ([`PolicyConfig::validate`]).
    pub fn new(track: Track, cfg: PolicyConfig) -> Self {
        let n = ((track.length_m() / PROFILE_SPACING_M).round() as usize).max(8);
        let spacing_m = track.length_m() / n as f64;
        let profile_mps = speed_profile(&track, &cfg, n, spacing_m);
        Self {
            track,
            cfg,
            profile_mps,
            spacing_m,
        }
    }

    pub fn track(&self) -> &Track {
        &self.track
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }

    /// Look-ahead distance `d = d0 + T max(v, 0)`, m.
    pub fn lookahead_m(&self, speed_mps: f64) -> f64 {
        self.cfg.lookahead_base_m + self.cfg.lookahead_time_s * speed_mps.max(0.0)
    }

    /// Speed reference and its slope along the track at `s_m`: linear between samples.
    pub fn speed_ref(&self, s_m: f64) -> (f64, f64) {
        let n = self.profile_mps.len();
        let u = self.track.wrap_s(s_m) / self.spacing_m;
        let u = if u.is_finite() { u } else { 0.0 };
        let i = (u.floor() as usize).min(n - 1);
        let t = u - i as f64;
        let a = self.profile_mps[i];
        let b = self.profile_mps[(i + 1) % n];
        (a + (b - a) * t, (b - a) / self.spacing_m)
    }

    /// The speed profile samples (`s = i * spacing`), m/s.
    pub fn profile_mps(&self) -> &[f64] {
        &self.profile_mps
    }

    /// Features and references for a pose. Non-finite input gives non-finite features.
    pub fn observe(&self, x_m: f64, y_m: f64, yaw_rad: f64, speed_mps: f64) -> Observation {
        let proj = self.track.project(x_m, y_m, yaw_rad);
        let lookahead_m = self.lookahead_m(speed_mps);
        let (tx, ty, th) = self.track.point_at(proj.s_m + lookahead_m);
        let (ex, ey) = (tx - x_m, ty - y_m);
        let (sin, cos) = yaw_rad.sin_cos();
        let features = Features::new(
            cos * ex + sin * ey,
            -sin * ex + cos * ey,
            wrap_angle_rad(th - yaw_rad),
        );
        let (speed_ref_mps, speed_ref_slope_per_s) = self.speed_ref(proj.s_m);
        Observation {
            features,
            s_m: proj.s_m,
            lateral_error_m: proj.lateral_error_m,
            lookahead_m,
            speed_ref_mps,
            speed_ref_slope_per_s,
        }
    }
}

/// The track with the profile's own curvature window: wide enough that the rounding noise of
/// real track files does not put a speed dip at every point.
fn smoothed_track(track: &Track, cfg: &PolicyConfig) -> Track {
    track
        .clone()
        .with_curvature_half_window_m(
            cfg.profile_curvature_half_window_m
                .min(track.length_m() / 2.0),
        )
        .unwrap_or_else(|_| track.clone())
}

/// The forward-backward friction-limited profile (module docs).
fn speed_profile(track: &Track, cfg: &PolicyConfig, n: usize, spacing_m: f64) -> Vec<f64> {
    let cap = cfg.target_speed_mps;
    let kappa: Vec<f64> = match cfg.lateral_accel_limit_mps2 {
        Some(_) => {
            let smoothed = smoothed_track(track, cfg);
            (0..n)
                .map(|i| smoothed.curvature_at(i as f64 * spacing_m).abs())
                .collect()
        }
        None => vec![0.0; n],
    };
    let mut v: Vec<f64> = kappa
        .iter()
        .map(|&k| match cfg.lateral_accel_limit_mps2 {
            Some(a_lat) if k >= STRAIGHT_CURVATURE_PER_M => (a_lat / k).sqrt().min(cap),
            _ => cap,
        })
        .collect();
    // Braking and accelerating share the tyres' grip with cornering (a friction ellipse):
    // with `a_lat = v^2 |kappa|` in use, `a_long_max sqrt(1 - (a_lat / a_lat_max)^2)` is left,
    // but never less than FLOOR of it (at the apex the ellipse leaves nothing, and a zero limit
    // would pin the exit speed to the apex speed).
    const FLOOR: f64 = 0.2;
    let share = |v: f64, k: f64| -> f64 {
        match cfg.lateral_accel_limit_mps2 {
            Some(a_lat) => {
                let used = (v * v * k / a_lat).min(1.0);
                (1.0 - used * used).sqrt().max(FLOOR)
            }
            None => 1.0,
        }
    };
    // Braking: v[i]^2 <= v[i+1]^2 + 2 a_dec ds. Twice round the loop so the wrap settles.
    for k in (0..2 * n).rev() {
        let i = k % n;
        let j = (i + 1) % n;
        let next = v[j];
        let dec = 2.0 * cfg.decel_limit_mps2 * share(next, kappa[j]) * spacing_m;
        v[i] = v[i].min((next * next + dec).sqrt());
    }
    // Accelerating: v[i]^2 <= v[i-1]^2 + 2 a_acc ds. Lowering a value here never breaks the
    // braking bound (the lowered value is at least its predecessor).
    for k in 0..2 * n {
        let i = k % n;
        let j = (i + n - 1) % n;
        let prev = v[j];
        let acc = 2.0 * cfg.accel_limit_mps2 * share(prev, kappa[j]) * spacing_m;
        v[i] = v[i].min((prev * prev + acc).sqrt());
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::PolicyConfig;

    fn cfg() -> PolicyConfig {
        PolicyConfig {
            target_speed_mps: 40.0,
            lateral_accel_limit_mps2: Some(10.0),
            accel_limit_mps2: 5.0,
            decel_limit_mps2: 8.0,
            ..PolicyConfig::default()
        }
    }

    #[test]
    fn features_on_a_circle_match_closed_form() {
        // On the centre line of a circle of radius R, heading tangent, the target at arc
        // length d ahead is at (R sin(d/R), R (1 - cos(d/R))) in the vehicle frame, heading d/R.
        let r = 100.0;
        let track = Track::circle(r, 3600, 5.0).unwrap();
        let course = Course::new(track, cfg());
        let v = 20.0;
        let o = course.observe(r, 0.0, std::f64::consts::FRAC_PI_2, v);
        let d = course.lookahead_m(v);
        let phi = d / r;
        let sag = r * (1.0 - (std::f64::consts::PI / 3600.0).cos());
        assert!((o.features[0] - r * phi.sin()).abs() < 1e-3, "{o:?}");
        assert!((o.features[1] - r * (1.0 - phi.cos())).abs() < sag + 1e-3);
        assert!((o.features[2] - phi).abs() < 1e-3);
    }

    #[test]
    fn profile_respects_friction_and_longitudinal_limits() {
        let c = cfg();
        let course = Course::new(Track::builtin("handling_track").unwrap(), c.clone());
        let smoothed = course
            .track()
            .clone()
            .with_curvature_half_window_m(c.profile_curvature_half_window_m)
            .unwrap();
        let p = course.profile_mps();
        let ds = course.track().length_m() / p.len() as f64;
        let a_lat = c.lateral_accel_limit_mps2.unwrap();
        for i in 0..p.len() {
            let kappa = smoothed.curvature_at(i as f64 * ds).abs();
            assert!(p[i] * p[i] * kappa <= a_lat * (1.0 + 1e-9));
            assert!(p[i] <= c.target_speed_mps);
            let next = p[(i + 1) % p.len()];
            // Acceleration and braking between samples within the limits.
            let a = (next * next - p[i] * p[i]) / (2.0 * ds);
            assert!(a <= c.accel_limit_mps2 + 1e-9, "i {i} a {a}");
            assert!(a >= -c.decel_limit_mps2 - 1e-9, "i {i} a {a}");
        }
        // A tight course cannot be driven at the cap everywhere, but the straights reach it.
        let min = p.iter().copied().fold(f64::INFINITY, f64::min);
        assert!(min < 15.0, "{min}");
    }

    #[test]
    fn constant_profile_without_friction_limit() {
        let c = PolicyConfig {
            lateral_accel_limit_mps2: None,
            ..cfg()
        };
        let course = Course::new(Track::builtin("handling_track").unwrap(), c);
        assert!(course.profile_mps().iter().all(|&v| v == 40.0));
        assert_eq!(course.speed_ref(123.4), (40.0, 0.0));
    }
}
