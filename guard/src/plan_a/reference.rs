//! What Plan A tracks and what it must avoid: the reference path ([`ReferencePath`]) and the
//! obstacles ([`ObstacleSource`]).
//!
//! The paper's Plan A tracks a reference from a higher-level planner (hybrid A* in its
//! Experiment A, a Frenet planner in B) and keeps the car in an IRIS region free of obstacles.
//! Here a reference is a polyline of `(x, y)` points, open (a planned path) or closed (a
//! track's centre line), with a speed profile limited by a lateral-acceleration bound in the
//! curves and by braking and acceleration between them. Obstacles come from an
//! [`ObstacleSource`] asked once per cycle for the obstacles at the plan's first slot, so a
//! scenario's static boxes ([`StaticObstacles`]) and a scripted or predicted moving vehicle (a
//! world simulation's own implementation) plug in the same way.

use std::path::Path;

use nalgebra::{DVector, Vector2};
use plant::track::{wrap_angle_rad, Track};

use super::polygon::ConvexPolygon;

/// Why a reference could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReferenceError {
    #[error("reference path: {0}")]
    Invalid(String),
    #[error("reference path {path}: line {line}: {why}")]
    Line {
        path: String,
        line: usize,
        why: String,
    },
    #[error("reference path {path}: {why}")]
    Read { path: String, why: String },
}

/// Limits of the reference speed profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpeedProfile {
    /// Cruise speed on straights, m/s.
    pub max_speed_mps: f64,
    /// `v² |κ| ≤` this in the curves, m/s².
    pub lateral_accel_mps2: f64,
    /// Acceleration and braking between speed changes, m/s².
    pub accel_mps2: f64,
    pub brake_mps2: f64,
}

impl Default for SpeedProfile {
    fn default() -> Self {
        Self {
            max_speed_mps: 8.0,
            lateral_accel_mps2: 3.0,
            accel_mps2: 1.5,
            brake_mps2: 3.0,
        }
    }
}

/// A reference path with its speed profile (module docs).
#[derive(Debug, Clone)]
pub struct ReferencePath {
    /// Resampled points, `spacing_m` apart (a closed path does not repeat its first point).
    xy: Vec<Vector2<f64>>,
    /// Unwrapped heading of the segment from each point to the next.
    heading: Vec<f64>,
    curvature: Vec<f64>,
    speed: Vec<f64>,
    spacing_m: f64,
    closed: bool,
}

/// Spacing of the resampled points, m.
pub const SPACING_M: f64 = 0.5;

impl ReferencePath {
    /// A path through `points` (at least 2, consecutive points distinct), resampled every
    /// [`SPACING_M`] by arc length; `closed`: the last point joins the first.
    pub fn from_points(
        points: &[(f64, f64)],
        closed: bool,
        profile: SpeedProfile,
    ) -> Result<Self, ReferenceError> {
        let bad = |why: String| Err(ReferenceError::Invalid(why));
        if points.len() < 2 {
            return bad(format!("need at least 2 points, got {}", points.len()));
        }
        if let Some(i) = points
            .iter()
            .position(|p| !(p.0.is_finite() && p.1.is_finite()))
        {
            return bad(format!("point {i} is not finite"));
        }
        let limits = [
            ("max_speed_mps", profile.max_speed_mps),
            ("lateral_accel_mps2", profile.lateral_accel_mps2),
            ("accel_mps2", profile.accel_mps2),
            ("brake_mps2", profile.brake_mps2),
        ];
        if let Some((k, v)) = limits.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return bad(format!("speed profile {k} = {v} must be finite and > 0"));
        }
        let mut pts: Vec<Vector2<f64>> = points.iter().map(|p| Vector2::new(p.0, p.1)).collect();
        if closed && (pts[0] - pts[pts.len() - 1]).norm() < 1e-9 {
            pts.pop();
        }
        if closed {
            pts.push(pts[0]);
        }
        // Cumulative arc length of the input polyline.
        let mut s = vec![0.0];
        for (i, w) in pts.windows(2).enumerate() {
            let d = (w[1] - w[0]).norm();
            if d < 1e-9 {
                return bad(format!("points {i} and {} coincide", i + 1));
            }
            s.push(s[i] + d);
        }
        let length = *s.last().unwrap();
        let n = ((length / SPACING_M).round() as usize).max(1);
        let spacing = length / n as f64;
        let count = if closed { n } else { n + 1 };
        let mut xy = Vec::with_capacity(count);
        let mut seg = 0;
        for k in 0..count {
            let sk = k as f64 * spacing;
            while seg + 2 < s.len() && s[seg + 1] < sk {
                seg += 1;
            }
            let t = ((sk - s[seg]) / (s[seg + 1] - s[seg])).clamp(0.0, 1.0);
            xy.push(pts[seg] + (pts[seg + 1] - pts[seg]) * t);
        }
        let m = xy.len();
        let segments = if closed { m } else { m - 1 };
        let mut heading = Vec::with_capacity(m);
        for i in 0..segments {
            let d = xy[(i + 1) % m] - xy[i];
            let h = d.y.atan2(d.x);
            heading.push(match heading.last() {
                Some(&prev) => prev + wrap_angle_rad(h - prev),
                None => h,
            });
        }
        if !closed {
            let last = *heading.last().unwrap();
            heading.push(last);
        }
        // Curvature: heading change over a ±2 m window (smooths the polyline's corners).
        let half = ((2.0 / spacing).round() as usize).max(1);
        let curvature: Vec<f64> = (0..m)
            .map(|i| {
                let (a, b) = if closed {
                    let a = (i + m - half % m) % m;
                    let b = (i + half) % m;
                    (a, b)
                } else {
                    (i.saturating_sub(half), (i + half).min(m - 1))
                };
                if a == b {
                    return 0.0;
                }
                let steps = if closed { 2 * half } else { b - a };
                wrap_angle_rad(heading[b] - heading[a]) / (steps as f64 * spacing)
            })
            .collect();
        let mut speed: Vec<f64> = curvature
            .iter()
            .map(|k| {
                let lim = (profile.lateral_accel_mps2 / k.abs().max(1e-9)).sqrt();
                lim.min(profile.max_speed_mps)
            })
            .collect();
        // Forward (acceleration) and backward (braking) passes; twice round a closed path.
        let passes = if closed { 2 } else { 1 };
        for _ in 0..passes {
            for i in 1..(if closed { m + 1 } else { m }) {
                let (p, c) = ((i - 1) % m, i % m);
                let reach = (speed[p].powi(2) + 2.0 * profile.accel_mps2 * spacing).sqrt();
                speed[c] = speed[c].min(reach);
            }
            for i in (0..(if closed { m } else { m - 1 })).rev() {
                let nx = (i + 1) % m;
                let reach = (speed[nx].powi(2) + 2.0 * profile.brake_mps2 * spacing).sqrt();
                speed[i] = speed[i].min(reach);
            }
        }
        Ok(Self {
            xy,
            heading,
            curvature,
            speed,
            spacing_m: spacing,
            closed,
        })
    }

    /// A track's centre line (closed).
    pub fn from_track(track: &Track, profile: SpeedProfile) -> Result<Self, ReferenceError> {
        let n = ((track.length_m() / SPACING_M).ceil() as usize).max(3);
        let points: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let (x, y, _) = track.point_at(i as f64 * track.length_m() / n as f64);
                (x, y)
            })
            .collect();
        Self::from_points(&points, true, profile)
    }

    /// A path CSV: one `x_m,y_m` pair per line (a header line and `#` comments allowed);
    /// open unless `closed`.
    pub fn from_csv(
        path: &Path,
        closed: bool,
        profile: SpeedProfile,
    ) -> Result<Self, ReferenceError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ReferenceError::Read {
            path: name.clone(),
            why: e.to_string(),
        })?;
        Self::from_csv_str(&text, &name, closed, profile)
    }

    /// [`ReferencePath::from_csv`] on text (`name` for the errors).
    pub fn from_csv_str(
        text: &str,
        name: &str,
        closed: bool,
        profile: SpeedProfile,
    ) -> Result<Self, ReferenceError> {
        let mut points = Vec::new();
        let mut first = true;
        for (i, line) in text.lines().enumerate() {
            let l = line.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            let header_allowed = std::mem::replace(&mut first, false);
            let fields: Vec<&str> = l.split(',').map(str::trim).collect();
            let parsed: Option<Vec<f64>> = fields.iter().map(|f| f.parse::<f64>().ok()).collect();
            match parsed {
                Some(v) if v.len() >= 2 && v[0].is_finite() && v[1].is_finite() => {
                    points.push((v[0], v[1]))
                }
                // A header (first data line only).
                None if header_allowed => {}
                _ => {
                    return Err(ReferenceError::Line {
                        path: name.to_string(),
                        line: i + 1,
                        why: format!("expected `x_m,y_m` (finite numbers), got {l:?}"),
                    })
                }
            }
        }
        Self::from_points(&points, closed, profile).map_err(|e| match e {
            ReferenceError::Invalid(w) => ReferenceError::Read {
                path: name.to_string(),
                why: w,
            },
            e => e,
        })
    }

    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Length, m (a closed path's lap).
    pub fn length_m(&self) -> f64 {
        let segs = if self.closed {
            self.xy.len()
        } else {
            self.xy.len() - 1
        };
        segs as f64 * self.spacing_m
    }

    pub fn points(&self) -> &[Vector2<f64>] {
        &self.xy
    }

    /// The arc length of the point of the path nearest to `(x, y)`. With `near_s_m`, only
    /// within `window_m` of it (a path that comes back near itself is not confused), else the
    /// whole path.
    pub fn project(&self, x_m: f64, y_m: f64, near_s_m: Option<f64>, window_m: f64) -> f64 {
        let p = Vector2::new(x_m, y_m);
        let m = self.xy.len();
        let segs = if self.closed { m } else { m - 1 };
        let (start, count) = match near_s_m {
            Some(s) if window_m.is_finite() => {
                let c = (s / self.spacing_m).floor() as i64;
                let w = (window_m / self.spacing_m).ceil() as i64;
                let lo = if self.closed { c - w } else { (c - w).max(0) };
                let hi = if self.closed {
                    c + w
                } else {
                    (c + w).min(segs as i64 - 1)
                };
                (lo, (hi - lo + 1).clamp(1, segs as i64) as usize)
            }
            _ => (0, segs),
        };
        let mut best = (f64::INFINITY, 0.0);
        for k in 0..count {
            let i = (start + k as i64).rem_euclid(segs as i64) as usize;
            let a = self.xy[i];
            let b = self.xy[(i + 1) % m];
            let d = b - a;
            let t = ((p - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
            let dist = (a + d * t - p).norm_squared();
            if dist < best.0 {
                best = (dist, (i as f64 + t) * self.spacing_m);
            }
        }
        best.1
    }

    /// `(x, y, heading, curvature, speed)` at arc length `s_m` (wrapped on a closed path,
    /// clamped to the ends of an open one, where the speed is 0 at the end).
    pub fn sample(&self, s_m: f64) -> (f64, f64, f64, f64, f64) {
        let m = self.xy.len();
        let len = self.length_m();
        let s = if self.closed {
            s_m.rem_euclid(len)
        } else {
            s_m.clamp(0.0, len)
        };
        let f = s / self.spacing_m;
        let i = (f.floor() as usize).min(if self.closed { m - 1 } else { m - 2 });
        let t = f - i as f64;
        let j = (i + 1) % m;
        let p = self.xy[i] + (self.xy[j] - self.xy[i]) * t;
        let lerp = |a: f64, b: f64| a + (b - a) * t;
        let speed = if !self.closed && s >= len {
            0.0
        } else {
            lerp(self.speed[i], self.speed[j])
        };
        (
            p.x,
            p.y,
            wrap_angle_rad(self.heading[i]),
            lerp(self.curvature[i], self.curvature[j]),
            speed,
        )
    }

    /// The reference states `r_0..r_N` of Eq. (2), `[p_x, p_y, θ, v, δ_a]`, from arc length
    /// `s0_m` advancing by the profile speed (at least `min_advance_mps`, so a car at rest still
    /// gets a reference ahead) each `dt_s`; heading unwrapped near `yaw_near_rad`; steering the
    /// steady-turn `atan(κ L / C_r)`.
    pub fn reference_states(
        &self,
        s0_m: f64,
        horizon: usize,
        dt_s: f64,
        yaw_near_rad: f64,
        steering_of_curvature: impl Fn(f64) -> f64,
        min_advance_mps: f64,
    ) -> Vec<DVector<f64>> {
        let mut out = Vec::with_capacity(horizon + 1);
        let mut s = s0_m;
        let mut yaw_prev = yaw_near_rad;
        for _ in 0..=horizon {
            let (x, y, h, k, v) = self.sample(s);
            let yaw = yaw_prev + wrap_angle_rad(h - yaw_prev);
            yaw_prev = yaw;
            out.push(DVector::from_vec(vec![
                x,
                y,
                yaw,
                v,
                steering_of_curvature(k),
            ]));
            s += v.max(min_advance_mps) * dt_s;
        }
        out
    }
}

/// Where Plan A's reference states come from when they are not a fixed path: a planner
/// replanned every cycle (Experiment B's Frenet planner, `guard::planning::frenet_reference`).
pub trait ReferenceProvider: Send {
    /// The reference states `r_0..r_N` (`[p_x, p_y, θ, v, δ_a]`, `horizon + 1` of them, `dt_s`
    /// apart) for a plan whose first slot starts at plant time `t_ns` from the shifted state
    /// `x0`; `steering_of_curvature` is the model's steady-turn steering.
    fn reference_states(
        &mut self,
        t_ns: u64,
        x0: &plant::kinematic::KinematicState,
        horizon: usize,
        dt_s: f64,
        steering_of_curvature: &dyn Fn(f64) -> f64,
    ) -> Vec<DVector<f64>>;
}

/// Where Plan A's obstacles come from (module docs).
pub trait ObstacleSource: Send {
    /// The obstacles (convex, world frame) at plant time `t_ns`, written into `out` (cleared
    /// by the caller).
    fn obstacles_at(&mut self, t_ns: u64, out: &mut Vec<ConvexPolygon>);
}

/// Obstacles that do not move (a scenario's boxes; may be empty).
#[derive(Debug, Clone, Default)]
pub struct StaticObstacles(pub Vec<ConvexPolygon>);

impl ObstacleSource for StaticObstacles {
    fn obstacles_at(&mut self, _t_ns: u64, out: &mut Vec<ConvexPolygon>) {
        out.extend(self.0.iter().cloned());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_circle_gives_its_radius_curvature_and_the_lateral_speed_limit() {
        let r = 20.0;
        let pts: Vec<(f64, f64)> = (0..400)
            .map(|i| {
                let a = i as f64 / 400.0 * std::f64::consts::TAU;
                (r * a.cos(), r * a.sin())
            })
            .collect();
        let p = ReferencePath::from_points(&pts, true, SpeedProfile::default()).unwrap();
        assert!((p.length_m() - std::f64::consts::TAU * r).abs() < 0.05);
        for s in [0.0, 10.0, 77.7, 120.0] {
            let (x, y, h, k, v) = p.sample(s);
            assert!(((x * x + y * y).sqrt() - r).abs() < 0.01, "{s}");
            assert!((k - 1.0 / r).abs() < 2e-3, "{s}: {k}");
            // v = sqrt(3 * 20) = 7.75 < 8.
            assert!((v - (3.0f64 * r).sqrt()).abs() < 0.05, "{s}: {v}");
            // Counter-clockwise: heading = angle + pi/2.
            let want = wrap_angle_rad(y.atan2(x) + std::f64::consts::FRAC_PI_2);
            assert!(wrap_angle_rad(h - want).abs() < 0.02, "{s}: {h} vs {want}");
        }
        // Projection finds the arc length, with and without a window, across the seam.
        let s = p.project(0.0, 25.0, None, f64::INFINITY);
        assert!((s - std::f64::consts::FRAC_PI_2 * r).abs() < 0.05, "{s}");
        let s = p.project(25.0, -0.1, Some(0.5), 5.0);
        assert!((s - p.length_m()).abs() < 0.1 || s < 0.1, "{s}");
    }

    #[test]
    fn an_open_path_brakes_to_its_end_and_refuses_bad_input() {
        let pts = [(0.0, 0.0), (50.0, 0.0)];
        let p = ReferencePath::from_points(&pts, false, SpeedProfile::default()).unwrap();
        assert!((p.sample(25.0).4 - 8.0).abs() < 1e-9);
        // The last point's speed is the profile's (a straight) but beyond the end it is 0.
        assert_eq!(p.sample(60.0).4, 0.0);
        // Starts at the accelerating profile from the profile's own first value.
        assert!(ReferencePath::from_points(&[(0.0, 0.0)], false, SpeedProfile::default()).is_err());
        let e = ReferencePath::from_points(
            &[(0.0, 0.0), (f64::NAN, 1.0)],
            false,
            SpeedProfile::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("point 1"), "{e}");
        let e = ReferencePath::from_csv_str(
            "x_m,y_m\n0,0\n1,oops\n",
            "p.csv",
            false,
            SpeedProfile::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
        let p = ReferencePath::from_csv_str(
            "# a path\nx_m,y_m\n0,0\n10,0\n10,10\n",
            "p.csv",
            false,
            SpeedProfile::default(),
        )
        .unwrap();
        assert!((p.length_m() - 20.0).abs() < 1e-9);
        let r = p.reference_states(0.0, 4, 0.1, 0.0, |_| 0.0, 1.0);
        assert_eq!(r.len(), 5);
        assert!(r.windows(2).all(|w| w[1][0] >= w[0][0]));
    }

    #[test]
    fn the_track_centre_line_is_a_closed_reference() {
        let t = Track::builtin("handling_track").unwrap();
        let p = ReferencePath::from_track(&t, SpeedProfile::default()).unwrap();
        assert!(p.is_closed());
        assert!((p.length_m() - t.length_m()).abs() < 0.02 * t.length_m());
        for s in [0.0, 100.0, 333.0] {
            let (x, y, _, _, _) = p.sample(s);
            let pr = t.project(x, y, 0.0);
            assert!(
                pr.lateral_error_m.abs() < 0.05,
                "{s}: {}",
                pr.lateral_error_m
            );
        }
    }
}
