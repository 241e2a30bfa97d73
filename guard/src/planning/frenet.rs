//! The Frenet-frame trajectory planner of Experiment B (Werling, Ziegler, Kammel, Thrun 2010,
//! "Optimal trajectory generation for dynamic street scenarios in a Frenét frame"), in the
//! structure of PythonRobotics' `FrenetOptimalTrajectory/frenet_optimal_trajectory.py` with
//! the authors' settings (their copy of it drives Experiment B).
//!
//! Each cycle, from the Frenet state `(s, ṡ, s̈, d, ḋ, d̈)` on a reference line:
//! - **lateral** candidates: for each end offset `d_i` and duration `T_j`, the quintic
//!   `d(t)` from `(d, ḋ, d̈)` to `(d_i, 0, 0)` (the jerk-optimal connection, Werling Eq. 3-4);
//! - **longitudinal** candidates: for each target speed `v_k`, the quartic `s(t)` from
//!   `(s, ṡ, s̈)` to `(ṡ = v_k, s̈ = 0)` at `T_j` (velocity keeping, Werling Sec. IV-B);
//! - **cost** `K_lat·(K_J·Σ d⃛² + K_T·T + K_D·d(T)²) + K_lon·(K_J·Σ s⃛² + K_T·T + K_D·(v_k − ṡ(T))²)`
//!   plus the authors' `K_obs / min distance to the predicted lead`;
//! - **limits**: speed, |s̈| and the curvature of the Cartesian path;
//! - **collision**: the lead predicted at constant velocity, the authors' test
//!   `(Δx_lead/3)² + Δy_lead² ≤ 2.2²` in the lead's frame, at every sample time.
//!
//! The cheapest admissible candidate is the plan; [`FrenetPlan::state_at`] gives the next
//! cycle's initial state on it (replanning each cycle, as PythonRobotics does).

use crate::world::geometry::Pose2;
use crate::world::path::Polyline;

/// A quintic `a0 + a1 t + … + a5 t⁵` or quartic (`a5 = 0`) in time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Poly {
    pub a: [f64; 6],
}

impl Poly {
    /// The quintic from `(x0, v0, a0)` to `(x1, v1, a1)` in `t_s` (Werling Eq. 4: the three
    /// end conditions solved in closed form for `a3, a4, a5`).
    pub fn quintic(x0: f64, v0: f64, a0: f64, x1: f64, v1: f64, a1: f64, t_s: f64) -> Self {
        let (t, t2, t3) = (t_s, t_s * t_s, t_s * t_s * t_s);
        let c0 = x0;
        let c1 = v0;
        let c2 = a0 / 2.0;
        // Residuals of the end conditions after the known terms.
        let r0 = x1 - (c0 + c1 * t + c2 * t2);
        let r1 = v1 - (c1 + 2.0 * c2 * t);
        let r2 = a1 - 2.0 * c2;
        // Inverse of [[t³, t⁴, t⁵], [3t², 4t³, 5t⁴], [6t, 12t², 20t³]] applied to r.
        let c3 = (10.0 * r0 - 4.0 * r1 * t + 0.5 * r2 * t2) / t3;
        let c4 = (-15.0 * r0 + 7.0 * r1 * t - r2 * t2) / (t3 * t);
        let c5 = (6.0 * r0 - 3.0 * r1 * t + 0.5 * r2 * t2) / (t3 * t2);
        Self {
            a: [c0, c1, c2, c3, c4, c5],
        }
    }

    /// The quartic from `(x0, v0, a0)` to velocity `v1` and acceleration `a1` at `t_s`.
    pub fn quartic(x0: f64, v0: f64, a0: f64, v1: f64, a1: f64, t_s: f64) -> Self {
        let (t, t2) = (t_s, t_s * t_s);
        let c2 = a0 / 2.0;
        let r1 = v1 - (v0 + 2.0 * c2 * t);
        let r2 = a1 - 2.0 * c2;
        // [[3t², 4t³], [6t, 12t²]] [c3, c4] = [r1, r2], by elimination.
        let c3 = (3.0 * r1 - r2 * t) / (3.0 * t2);
        let c4 = (r2 * t - 2.0 * r1) / (4.0 * t2 * t);
        Self {
            a: [x0, v0, c2, c3, c4, 0.0],
        }
    }

    pub fn x(&self, t: f64) -> f64 {
        self.a.iter().rev().fold(0.0, |acc, c| acc * t + c)
    }
    pub fn dx(&self, t: f64) -> f64 {
        let a = &self.a;
        a[1] + t * (2.0 * a[2] + t * (3.0 * a[3] + t * (4.0 * a[4] + t * 5.0 * a[5])))
    }
    pub fn ddx(&self, t: f64) -> f64 {
        let a = &self.a;
        2.0 * a[2] + t * (6.0 * a[3] + t * (12.0 * a[4] + t * 20.0 * a[5]))
    }
    pub fn dddx(&self, t: f64) -> f64 {
        let a = &self.a;
        6.0 * a[3] + t * (24.0 * a[4] + t * 60.0 * a[5])
    }
}

/// The planner's settings; defaults are the authors' Experiment B values.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrenetConfig {
    pub lateral_offsets_m: Vec<f64>,
    pub durations_s: Vec<f64>,
    pub target_speeds_mps: Vec<f64>,
    pub sample_dt_s: f64,
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    pub max_curvature_per_m: f64,
    pub k_jerk: f64,
    pub k_time: f64,
    pub k_deviation: f64,
    pub k_lateral: f64,
    pub k_longitudinal: f64,
    /// The authors' `50 / min distance` term.
    pub k_obstacle_m: f64,
    /// The authors' collision ellipse: `(Δx/semi_x)² + Δy² ≤ radius²` in the lead's frame.
    pub collision_semi_x: f64,
    pub collision_radius_m: f64,
}

impl Default for FrenetConfig {
    fn default() -> Self {
        Self {
            lateral_offsets_m: (0..10).map(|i| 2.0 * i as f64).collect(),
            durations_s: vec![4.0, 4.2, 4.4, 4.6, 4.8],
            target_speeds_mps: vec![9.72, 10.0],
            sample_dt_s: 0.2,
            max_speed_mps: 50.0 / 3.6,
            max_accel_mps2: 5.0,
            max_curvature_per_m: 5.0,
            k_jerk: 0.1,
            k_time: 0.1,
            k_deviation: 1.0,
            k_lateral: 1.0,
            k_longitudinal: 1.0,
            k_obstacle_m: 50.0,
            collision_semi_x: 3.0,
            collision_radius_m: 2.2,
        }
    }
}

/// The state in the Frenet frame of the reference line.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrenetState {
    pub s_m: f64,
    pub s_dot_mps: f64,
    pub s_ddot_mps2: f64,
    pub d_m: f64,
    pub d_dot_mps: f64,
    pub d_ddot_mps2: f64,
}

impl FrenetState {
    /// From a Cartesian pose and speed: projection on the line, velocity split along and
    /// across it, accelerations taken as zero (for a first plan or after a reset).
    pub fn from_pose(line: &Polyline, pose: &Pose2, v_mps: f64) -> Self {
        let pr = line.project(&pose.position());
        let dyaw = pose.yaw_rad - pr.yaw_rad;
        Self {
            s_m: pr.s_m,
            s_dot_mps: v_mps * dyaw.cos(),
            s_ddot_mps2: 0.0,
            d_m: pr.lateral_m,
            d_dot_mps: v_mps * dyaw.sin(),
            d_ddot_mps2: 0.0,
        }
    }
}

/// A predicted obstacle: where the lead is now and its speed along its heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingObstacle {
    pub pose: Pose2,
    pub v_mps: f64,
}

impl MovingObstacle {
    /// Constant-velocity prediction `t_s` ahead (the authors').
    pub fn at(&self, t_s: f64) -> (f64, f64) {
        (
            self.pose.x_m + self.v_mps * t_s * self.pose.yaw_rad.cos(),
            self.pose.y_m + self.v_mps * t_s * self.pose.yaw_rad.sin(),
        )
    }
}

/// One sample of a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanPoint {
    pub t_s: f64,
    pub pose: Pose2,
    pub v_mps: f64,
    pub curvature_per_m: f64,
}

/// The chosen trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct FrenetPlan {
    pub lateral: Poly,
    pub longitudinal: Poly,
    pub duration_s: f64,
    pub end_offset_m: f64,
    pub target_speed_mps: f64,
    pub cost: f64,
    pub points: Vec<PlanPoint>,
    /// Candidates evaluated and admitted.
    pub candidates: usize,
    pub admissible: usize,
}

impl FrenetPlan {
    /// The Frenet state `t_s` after the plan's start (the next cycle's initial state).
    pub fn state_at(&self, t_s: f64) -> FrenetState {
        let t = t_s.min(self.duration_s);
        FrenetState {
            s_m: self.longitudinal.x(t),
            s_dot_mps: self.longitudinal.dx(t),
            s_ddot_mps2: self.longitudinal.ddx(t),
            d_m: self.lateral.x(t),
            d_dot_mps: self.lateral.dx(t),
            d_ddot_mps2: self.lateral.ddx(t),
        }
    }
}

/// Why no plan came back.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrenetError {
    #[error("frenet {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error("frenet: none of {candidates} candidates is within the limits and collision-free")]
    NoAdmissible { candidates: usize },
}

fn validate(cfg: &FrenetConfig, x0: &FrenetState) -> Result<(), FrenetError> {
    let bad = |field, why: String| Err(FrenetError::Invalid { field, why });
    if cfg.lateral_offsets_m.is_empty() || cfg.lateral_offsets_m.iter().any(|v| !v.is_finite()) {
        return bad("lateral_offsets_m", "empty or not finite".into());
    }
    if cfg.durations_s.is_empty() || cfg.durations_s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return bad("durations_s", "empty or not positive".into());
    }
    if cfg.target_speeds_mps.is_empty()
        || cfg
            .target_speeds_mps
            .iter()
            .any(|v| !(v.is_finite() && *v >= 0.0))
    {
        return bad("target_speeds_mps", "empty or negative".into());
    }
    for (f, v) in [
        ("sample_dt_s", cfg.sample_dt_s),
        ("max_speed_mps", cfg.max_speed_mps),
        ("max_accel_mps2", cfg.max_accel_mps2),
        ("max_curvature_per_m", cfg.max_curvature_per_m),
        ("collision_semi_x", cfg.collision_semi_x),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return bad(f, format!("{v} not positive"));
        }
    }
    let s = [
        x0.s_m,
        x0.s_dot_mps,
        x0.s_ddot_mps2,
        x0.d_m,
        x0.d_dot_mps,
        x0.d_ddot_mps2,
    ];
    if s.iter().any(|v| !v.is_finite()) {
        return bad("state", format!("{s:?} not finite"));
    }
    Ok(())
}

/// Plan one cycle from `x0` on `line` among `obstacles` (their predictions start now).
pub fn plan(
    cfg: &FrenetConfig,
    line: &Polyline,
    x0: &FrenetState,
    obstacles: &[MovingObstacle],
) -> Result<FrenetPlan, FrenetError> {
    validate(cfg, x0)?;
    let mut best: Option<FrenetPlan> = None;
    let mut candidates = 0;
    let mut admissible = 0;
    for &d_end in &cfg.lateral_offsets_m {
        for &t_end in &cfg.durations_s {
            let lat = Poly::quintic(x0.d_m, x0.d_dot_mps, x0.d_ddot_mps2, d_end, 0.0, 0.0, t_end);
            let n = (t_end / cfg.sample_dt_s).round().max(1.0) as usize;
            let times: Vec<f64> = (0..=n)
                .map(|k| (k as f64 * cfg.sample_dt_s).min(t_end))
                .collect();
            let jerk_d: f64 = times.iter().map(|&t| lat.dddx(t).powi(2)).sum();
            for &v_t in &cfg.target_speeds_mps {
                candidates += 1;
                let lon = Poly::quartic(x0.s_m, x0.s_dot_mps, x0.s_ddot_mps2, v_t, 0.0, t_end);
                if times.iter().any(|&t| {
                    lon.dx(t) > cfg.max_speed_mps || lon.ddx(t).abs() > cfg.max_accel_mps2
                }) {
                    continue;
                }
                let Some(points) = cartesian(line, &lat, &lon, &times) else {
                    continue;
                };
                if points
                    .iter()
                    .any(|p| p.curvature_per_m.abs() > cfg.max_curvature_per_m)
                {
                    continue;
                }
                // Collision and the closest predicted distance.
                let mut min_dist = f64::INFINITY;
                let mut hit = false;
                for p in &points {
                    for o in obstacles {
                        let (ox, oy) = o.at(p.t_s);
                        let (c, s) = (o.pose.yaw_rad.cos(), o.pose.yaw_rad.sin());
                        let (dx, dy) = (p.pose.x_m - ox, p.pose.y_m - oy);
                        let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
                        if (lx / cfg.collision_semi_x).powi(2) + ly * ly
                            <= cfg.collision_radius_m.powi(2)
                        {
                            hit = true;
                        }
                        min_dist = min_dist.min(dx.hypot(dy));
                    }
                }
                if hit {
                    continue;
                }
                admissible += 1;
                let jerk_s: f64 = times.iter().map(|&t| lon.dddx(t).powi(2)).sum();
                let dv = v_t - lon.dx(t_end);
                let c_lat =
                    cfg.k_jerk * jerk_d + cfg.k_time * t_end + cfg.k_deviation * d_end * d_end;
                let c_lon = cfg.k_jerk * jerk_s + cfg.k_time * t_end + cfg.k_deviation * dv * dv;
                let c_obs = if obstacles.is_empty() {
                    0.0
                } else {
                    cfg.k_obstacle_m / min_dist.max(1e-3)
                };
                let cost = cfg.k_lateral * c_lat + cfg.k_longitudinal * c_lon + c_obs;
                if best.as_ref().is_none_or(|b| cost < b.cost) {
                    best = Some(FrenetPlan {
                        lateral: lat,
                        longitudinal: lon,
                        duration_s: t_end,
                        end_offset_m: d_end,
                        target_speed_mps: v_t,
                        cost,
                        points,
                        candidates: 0,
                        admissible: 0,
                    });
                }
            }
        }
    }
    match best {
        Some(mut b) => {
            b.candidates = candidates;
            b.admissible = admissible;
            Ok(b)
        }
        None => Err(FrenetError::NoAdmissible { candidates }),
    }
}

/// The Cartesian samples of `(s(t), d(t))`: position `r(s) + d·n(s)`, heading and curvature
/// from the sampled points (PythonRobotics' `calc_global_paths`), speed `|ṙ|` exactly.
fn cartesian(line: &Polyline, lat: &Poly, lon: &Poly, times: &[f64]) -> Option<Vec<PlanPoint>> {
    let mut pts: Vec<PlanPoint> = times
        .iter()
        .map(|&t| {
            let s = lon.x(t);
            let r = line.pose_at(s);
            let d = lat.x(t);
            let (sn, cs) = r.yaw_rad.sin_cos();
            // Speed: on a locally straight reference, ṙ = (ṡ, ḋ) in the line's frame.
            let v = lon.dx(t).hypot(lat.dx(t));
            PlanPoint {
                t_s: t,
                pose: Pose2::new(r.x_m - d * sn, r.y_m + d * cs, r.yaw_rad),
                v_mps: v,
                curvature_per_m: 0.0,
            }
        })
        .collect();
    let n = pts.len();
    if n < 2 {
        return None;
    }
    for i in 0..n - 1 {
        let (a, b) = (pts[i].pose, pts[i + 1].pose);
        pts[i].pose.yaw_rad = (b.y_m - a.y_m).atan2(b.x_m - a.x_m);
    }
    pts[n - 1].pose.yaw_rad = pts[n - 2].pose.yaw_rad;
    for i in 0..n - 1 {
        let (a, b) = (pts[i].pose, pts[i + 1].pose);
        let ds = (b.x_m - a.x_m).hypot(b.y_m - a.y_m);
        let dyaw = (b.yaw_rad - a.yaw_rad + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        pts[i].curvature_per_m = if ds > 1e-9 { dyaw / ds } else { 0.0 };
    }
    pts[n - 1].curvature_per_m = pts[n - 2].curvature_per_m;
    Some(pts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn road() -> Polyline {
        Polyline::new(&[[-81.0, -12.0], [100.0, -12.0]]).unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0xf7e7),
            cases: 256,
            ..ProptestConfig::default()
        })]
        /// Werling's boundary conditions hold exactly at both ends.
        #[test]
        fn polynomials_meet_their_boundary_conditions(
            x0 in -20.0..20.0f64, v0 in -5.0..15.0f64, a0 in -5.0..5.0f64,
            x1 in -20.0..20.0f64, v1 in -5.0..15.0f64, a1 in -5.0..5.0f64,
            t in 0.5..8.0f64,
        ) {
            let q = Poly::quintic(x0, v0, a0, x1, v1, a1, t);
            let tol = 1e-9 * (1.0 + x0.abs() + x1.abs() + 10.0 * t);
            prop_assert!((q.x(0.0) - x0).abs() < tol && (q.dx(0.0) - v0).abs() < tol && (q.ddx(0.0) - a0).abs() < tol);
            prop_assert!((q.x(t) - x1).abs() < tol, "{} vs {x1}", q.x(t));
            prop_assert!((q.dx(t) - v1).abs() < tol && (q.ddx(t) - a1).abs() < tol);
            let r = Poly::quartic(x0, v0, a0, v1, a1, t);
            prop_assert!((r.x(0.0) - x0).abs() < tol && (r.dx(0.0) - v0).abs() < tol && (r.ddx(0.0) - a0).abs() < tol);
            prop_assert!((r.dx(t) - v1).abs() < tol && (r.ddx(t) - a1).abs() < tol);
            // Derivatives agree with finite differences.
            let h = 1e-5;
            let tm = 0.37 * t;
            prop_assert!(((q.x(tm + h) - q.x(tm - h)) / (2.0 * h) - q.dx(tm)).abs() < 1e-4 * (1.0 + q.dx(tm).abs()));
            prop_assert!(((q.ddx(tm + h) - q.ddx(tm - h)) / (2.0 * h) - q.dddx(tm)).abs() < 1e-3 * (1.0 + q.dddx(tm).abs()));
        }
    }

    #[test]
    fn free_road_keeps_the_lane_and_reaches_the_speed() {
        let x0 = FrenetState {
            s_m: 9.3,
            s_dot_mps: 5.0,
            ..FrenetState::default()
        };
        let p = plan(&FrenetConfig::default(), &road(), &x0, &[]).unwrap();
        assert_eq!(p.end_offset_m, 0.0);
        assert_eq!(p.candidates, 10 * 5 * 2);
        assert!((p.longitudinal.dx(p.duration_s) - p.target_speed_mps).abs() < 1e-9);
        assert!(p.points.iter().all(|q| (q.pose.y_m + 12.0).abs() < 1e-9));
        let next = p.state_at(0.1);
        assert!((next.s_m - p.longitudinal.x(0.1)).abs() < 1e-12);
    }

    /// A slow lead 31.7 m ahead in the lane: every admitted plan is outside the authors' ellipse
    /// at every sample, so the chosen one leaves the lane; replanned every 0.1 s along its own
    /// plan, the ego passes a lead at 1 m/s without entering the ellipse.
    #[test]
    fn overtakes_a_slow_lead_replanning_each_cycle() {
        let cfg = FrenetConfig::default();
        let line = road();
        let lead0 = Pose2::new(-40.0, -12.0, 0.0);
        let lead_v = 1.0;
        let mut x = FrenetState::from_pose(&line, &Pose2::new(-71.7, -12.0, 0.0), 7.0);
        let mut min_ellipse = f64::INFINITY;
        let mut max_d: f64 = 0.0;
        for k in 0..80 {
            let t = k as f64 * 0.1;
            let lead = MovingObstacle {
                pose: Pose2::new(lead0.x_m + lead_v * t, lead0.y_m, 0.0),
                v_mps: lead_v,
            };
            let p = plan(&cfg, &line, &x, &[lead]).unwrap();
            for q in &p.points {
                let (ox, oy) = lead.at(q.t_s);
                let e = ((q.pose.x_m - ox) / 3.0).powi(2) + (q.pose.y_m - oy).powi(2);
                assert!(e > 2.2f64.powi(2));
            }
            x = p.state_at(0.1);
            let now = line.pose_at(x.s_m);
            let (lx, ly) = lead.at(0.1);
            let e = ((now.x_m - lx) / 3.0).powi(2) + (now.y_m + x.d_m - ly).powi(2);
            min_ellipse = min_ellipse.min(e.sqrt());
            max_d = max_d.max(x.d_m);
        }
        assert!(min_ellipse > 2.2, "{min_ellipse}");
        assert!(max_d >= 2.0, "{max_d}");
        // Passed it: the ego's s is beyond the lead's.
        assert!(
            line.pose_at(x.s_m).x_m > lead0.x_m + lead_v * 8.0,
            "{}",
            x.s_m
        );
    }

    #[test]
    fn limits_and_bad_input() {
        let line = road();
        // From 30 m/s to at most 10 m/s in 4-4.8 s needs more than 5 m/s² somewhere.
        let x0 = FrenetState {
            s_dot_mps: 30.0,
            ..FrenetState::default()
        };
        let e = plan(&FrenetConfig::default(), &line, &x0, &[]).unwrap_err();
        assert_eq!(e, FrenetError::NoAdmissible { candidates: 100 });
        let e = plan(
            &FrenetConfig::default(),
            &line,
            &FrenetState {
                d_m: f64::NAN,
                ..FrenetState::default()
            },
            &[],
        )
        .unwrap_err();
        assert!(e.to_string().contains("state"));
        let cfg = FrenetConfig {
            durations_s: vec![],
            ..FrenetConfig::default()
        };
        assert!(plan(&cfg, &line, &FrenetState::default(), &[])
            .unwrap_err()
            .to_string()
            .contains("durations_s"));
    }
}
