//! The minimum-risk manoeuvre (issue 9, item 1): what the guard does when neither the primary
//! nor a backup policy may drive (a dead, hung or invalid policy, a refused state, a failed QP).
//!
//! # What it does
//!
//! On every cycle in minimum-risk mode the core replaces the whole future of the buffer with a
//! braking plan ([`MinimumRiskPlanner::plan`]), so no part of a buffered plan that accelerates
//! is executed after the cycle that entered minimum risk. The plan:
//!
//! - **steers along the last verified path**: the predicted states `x̃_0..x̃_N` of the last
//!   plan the guard wrote for a healthy policy (primary or backup), continued by a circular arc
//!   with the curvature of that plan's last command. The path is followed by pure pursuit
//!   (curvature `κ = 2 sin α / l_d` towards the path point `l_d` ahead of the closest one,
//!   `l_d = max(min_lookahead_m, lookahead_s · v)`, steering `δ = atan(κ L / C_r)` of Eq. 1).
//!   A path driven at a lower speed is the same path: the manoeuvre follows the geometry the
//!   policy was about to drive, not its timing, so braking does not make the car cut a corner
//!   (holding the plan's steering *times* while braking would, and holding its last steering
//!   drives a circle of whatever curvature the policy happened to command last);
//! - **brakes at once, within the friction circle**: the deceleration at each step is
//!   `clamp(sqrt((m μ g)² - a_lat²), min_brake_mps2, safe_brake_mps2)` with
//!   `a_lat = v² |κ_path|` the lateral acceleration the path needs where the car is, at its
//!   current speed (at the first step at least the measured `|v r|`), `μ` = `friction_mu`, `m` = `friction_margin`.
//!   A car braking mid-corner at the limit first keeps its grip for the corner and brakes
//!   harder as it slows down; on a straight it brakes at `safe_brake_mps2`.
//!
//! The plan covers [`crate::rollout::MAX_HORIZON`] slots and is rebuilt every cycle from the
//! newest believed state (shifted through the buffer like any plan), so the path is followed in
//! closed loop. When no new state is believed the plan starts from the last believed one (shifted
//! through the buffer), and after the end of the buffer the pre-compensator holds the last
//! steering and the last braking of the plan ([`crate::plan_buffer`]).
//!
//! # What it does not guarantee
//!
//! - The path is the policy's: a policy that was already driving off the track before it failed
//!   leads the manoeuvre off it too (only the part of the path it had verified is used, but
//!   "verified" means "feasible for the model and inside the envelope", not "on the track": the
//!   guard knows no track).
//! - After the verified path (`N dt` of driving, 0.8 s in the headline scenario) the arc is an
//!   extrapolation: a stop that needs more road than the path covers ends on the arc, which
//!   leaves a track whose curvature changes within the stopping distance. A harder
//!   `safe_brake_mps2` shortens that part.
//! - The friction circle is the configured `μ`: a `friction_mu` above the road's lets the car
//!   slide; `min_brake_mps2` is used even where the circle leaves less (so that the car always
//!   stops), which can exceed the circle at the friction limit.
//! - It needs a verified path: before the first plan nothing is written, and the buffer's
//!   own minimum-risk command (steering held, braking at `safe_brake_mps2`) applies.
//!
//! # Sizing
//!
//! `friction_mu`: the tyre-road friction the braking may use (the vehicle's, not the envelope's
//! kinematic `guard.friction_mu`, which may be set above it to allow for slip); `friction_margin`
//! below 1 leaves room for model error (0.9: 10 % of the circle). `safe_brake_mps2`: the
//! braking on a straight; the stopping distance is `v² / (2 a)` (20 m/s at 6 m/s²: 33 m).
//! `min_brake_mps2`: at the limit in a corner the braking starts at this value.
//!
//! The strategy `hold_steering` is the manoeuvre before issue 9 (the rest of the buffer, which
//! may accelerate, then braking at `safe_brake_mps2` with the last steering held), kept only to
//! measure the difference (`guard killsweep`); it is not safe at speed.

use plant::kinematic::{step_with_lag, KinematicParams, KinematicState};
use plant::vehicle::GRAVITY_MPS2;
use serde::{Deserialize, Serialize};

use crate::plan_buffer::PlanCommand;
use crate::rollout::MAX_HORIZON;

/// How the minimum-risk manoeuvre steers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// Follow the last verified path, braking within the friction circle (the default).
    FollowPath,
    /// The pre-issue-9 manoeuvre: the rest of the buffer, then braking with the steering held.
    /// For comparison only.
    HoldSteering,
}

/// The `[guard.minimum_risk]` table (`[minimum_risk]` of a `GuardConfig` file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MinimumRiskConfig {
    pub strategy: Strategy,
    /// Braking on a straight (the most the manoeuvre brakes), m/s² (> 0). The old key
    /// `guard.mrm_decel_mps2` sets this value.
    pub safe_brake_mps2: f64,
    /// Braking never below this, even at the friction limit, m/s² (> 0, at most
    /// `safe_brake_mps2`).
    pub min_brake_mps2: f64,
    /// Tyre-road friction coefficient the braking may use.
    pub friction_mu: f64,
    /// Share of the friction circle the manoeuvre uses, in (0, 1].
    pub friction_margin: f64,
    /// Pure-pursuit preview time, s.
    pub lookahead_s: f64,
    /// Shortest pure-pursuit preview, m.
    pub min_lookahead_m: f64,
}

impl Default for MinimumRiskConfig {
    fn default() -> Self {
        Self {
            strategy: Strategy::FollowPath,
            // What `straight_brake_within_friction_mps2` derives from the defaults below and
            // the default envelope's braking (`GuardConfig`'s `accel_min_mps2 = -8`):
            // min(0.9 * 1.0 * 9.81, 8) (a test in guard::config keeps them equal).
            safe_brake_mps2: 8.0,
            min_brake_mps2: 1.0,
            friction_mu: 1.0,
            friction_margin: 0.9,
            lookahead_s: 0.4,
            min_lookahead_m: 4.0,
        }
    }
}

impl MinimumRiskConfig {
    /// The braking on a straight the friction allows, at most the vehicle's braking
    /// `brake_max_mps2`: `min(friction_margin * friction_mu * g, brake_max_mps2)`. The live
    /// guard's default for `safe_brake_mps2` (with the envelope's `-accel_min_mps2` as the
    /// vehicle's braking) and `guard sim`'s (with the vehicle's `brake_max_mps2`).
    pub fn straight_brake_within_friction_mps2(&self, brake_max_mps2: f64) -> f64 {
        (self.friction_margin * self.friction_mu * GRAVITY_MPS2).min(brake_max_mps2)
    }

    /// The braking the friction circle allows at lateral acceleration `a_lat_mps2`, within
    /// `[min_brake_mps2, safe_brake_mps2]`.
    pub fn brake_mps2(&self, a_lat_mps2: f64) -> f64 {
        let grip = self.friction_margin * self.friction_mu * GRAVITY_MPS2;
        let a_lat = if a_lat_mps2.is_finite() {
            a_lat_mps2.abs()
        } else {
            grip
        };
        let free = (grip * grip - a_lat * a_lat).max(0.0).sqrt();
        free.clamp(self.min_brake_mps2, self.safe_brake_mps2)
    }
}

/// Spacing of the resampled path, m.
pub const PATH_SPACING_M: f64 = 0.5;
/// Points of the resampled path (4 km at [`PATH_SPACING_M`]).
pub const PATH_CAPACITY: usize = 8192;

/// A plan's predicted path, as the core keeps it for the manoeuvre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerifiedPath {
    poses: [(f64, f64, f64); MAX_HORIZON + 1],
    len: usize,
    end_curvature_per_m: f64,
}

impl Default for VerifiedPath {
    fn default() -> Self {
        Self {
            poses: [(0.0, 0.0, 0.0); MAX_HORIZON + 1],
            len: 0,
            end_curvature_per_m: 0.0,
        }
    }
}

impl VerifiedPath {
    /// The path through `states` (the rollout's `x̃_0..x̃_N`), continued with curvature
    /// `end_curvature_per_m`. Non-finite states end it.
    pub fn set(&mut self, states: &[KinematicState], end_curvature_per_m: f64) {
        self.len = 0;
        for s in states.iter().take(MAX_HORIZON + 1) {
            if !(s.x_m.is_finite() && s.y_m.is_finite() && s.yaw_rad.is_finite()) {
                break;
            }
            self.poses[self.len] = (s.x_m, s.y_m, s.yaw_rad);
            self.len += 1;
        }
        self.end_curvature_per_m = if end_curvature_per_m.is_finite() {
            end_curvature_per_m
        } else {
            0.0
        };
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn poses(&self) -> &[(f64, f64, f64)] {
        &self.poses[..self.len]
    }

    pub fn end_curvature_per_m(&self) -> f64 {
        self.end_curvature_per_m
    }
}

/// One point of the resampled path.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct PathPoint {
    x_m: f64,
    y_m: f64,
    curvature_per_m: f64,
}

fn wrap_pi(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    a - two_pi * ((a + std::f64::consts::PI) / two_pi).floor()
}

/// The manoeuvre's planner: the resampled path (built once per verified path, allocated once)
/// and where on it the car was last.
#[derive(Debug, Clone)]
pub struct MinimumRiskPlanner {
    points: Vec<PathPoint>,
    /// Index of the closest path point at the last plan.
    hint: usize,
}

impl Default for MinimumRiskPlanner {
    fn default() -> Self {
        Self::new()
    }
}

impl MinimumRiskPlanner {
    pub fn new() -> Self {
        Self {
            points: Vec::with_capacity(PATH_CAPACITY),
            hint: 0,
        }
    }

    /// Resamples `path` every [`PATH_SPACING_M`] (the polyline through its poses, then its
    /// arc) for `length_m` (at most [`PATH_CAPACITY`] points).
    pub fn set_path(&mut self, path: &VerifiedPath, length_m: f64) {
        self.points.clear();
        self.hint = 0;
        let poses = path.poses();
        let Some(&first) = poses.first() else {
            return;
        };
        let want = ((length_m.max(0.0) / PATH_SPACING_M).ceil() as usize + 2).min(PATH_CAPACITY);
        // The polyline, resampled; each point carries its segment's curvature (heading change
        // over length).
        let mut carry = 0.0; // distance along the polyline since the last point
        self.points.push(PathPoint {
            x_m: first.0,
            y_m: first.1,
            curvature_per_m: 0.0,
        });
        for w in poses.windows(2) {
            let (a, b) = (w[0], w[1]);
            let seg = (b.0 - a.0).hypot(b.1 - a.1);
            if seg < 1e-9 {
                continue;
            }
            let kappa = wrap_pi(b.2 - a.2) / seg;
            let mut d = PATH_SPACING_M - carry;
            while d <= seg && self.points.len() < want {
                let f = d / seg;
                self.points.push(PathPoint {
                    x_m: a.0 + f * (b.0 - a.0),
                    y_m: a.1 + f * (b.1 - a.1),
                    curvature_per_m: kappa,
                });
                d += PATH_SPACING_M;
            }
            carry = seg - (d - PATH_SPACING_M);
        }
        // The arc, tangent to the last pose, its first point `spacing - carry` after it.
        let (lx, ly, lyaw) = poses[poses.len() - 1];
        let kappa = path.end_curvature_per_m();
        let mut s = PATH_SPACING_M - carry;
        while self.points.len() < want {
            let (px, py) = arc_point(lx, ly, lyaw, kappa, s);
            self.points.push(PathPoint {
                x_m: px,
                y_m: py,
                curvature_per_m: kappa,
            });
            s += PATH_SPACING_M;
        }
        let second = self.points.get(1).map_or(kappa, |p| p.curvature_per_m);
        self.points[0].curvature_per_m = second;
    }

    /// Whether a path is set.
    pub fn has_path(&self) -> bool {
        !self.points.is_empty()
    }

    /// Path length held, m.
    pub fn length_m(&self) -> f64 {
        self.points.len().saturating_sub(1) as f64 * PATH_SPACING_M
    }

    /// The closest path point to `(x, y)`, searched from the hint (10 m back, 200 m ahead).
    fn closest(&self, x: f64, y: f64, hint: usize) -> usize {
        let lo = hint.saturating_sub((10.0 / PATH_SPACING_M) as usize);
        let hi = (hint + (200.0 / PATH_SPACING_M) as usize).min(self.points.len());
        let mut best = (f64::INFINITY, hint.min(self.points.len().saturating_sub(1)));
        for (i, p) in self.points[lo..hi].iter().enumerate() {
            let d = (p.x_m - x).powi(2) + (p.y_m - y).powi(2);
            if d < best.0 {
                best = (d, lo + i);
            }
        }
        best.1
    }

    /// Fills `out` (up to its length) with the manoeuvre from `x0`, one command per slot of
    /// `dt_s`: pure pursuit on the path, braking within the friction circle (module docs). The
    /// speed of each command is the larger of the slot's predicted speeds. `measured_lat_mps2`
    /// is the measured lateral acceleration (`|v r|`), used for the first slot. Returns the
    /// number of commands (0 without a path).
    pub fn plan(
        &mut self,
        cfg: &MinimumRiskConfig,
        model: &KinematicParams,
        x0: &KinematicState,
        measured_lat_mps2: f64,
        dt_s: f64,
        out: &mut [PlanCommand],
    ) -> usize {
        if self.points.is_empty() || dt_s.is_nan() || dt_s <= 0.0 {
            return 0;
        }
        let mut x = *x0;
        x.v_mps = x.v_mps.max(0.0);
        let mut hint = self.closest(x.x_m, x.y_m, self.hint);
        self.hint = hint;
        let last = self.points.len() - 1;
        for (k, o) in out.iter_mut().enumerate() {
            hint = self.closest(x.x_m, x.y_m, hint);
            let v = x.v_mps;
            // The lateral acceleration the path needs here, at this speed (not ahead: braking
            // before a corner, while the tyres have grip to spare, is what shortens the part of
            // the stop spent in it).
            let kappa = self.points[hint].curvature_per_m.abs();
            let mut a_lat = v * v * kappa;
            if k == 0 && measured_lat_mps2.is_finite() {
                a_lat = a_lat.max(measured_lat_mps2.abs());
            }
            let brake = cfg.brake_mps2(a_lat);
            let ld = (cfg.lookahead_s * v).max(cfg.min_lookahead_m);
            let target = &self.points[(hint + (ld / PATH_SPACING_M).round() as usize).min(last)];
            let (dx, dy) = (target.x_m - x.x_m, target.y_m - x.y_m);
            let dist = dx.hypot(dy);
            let curvature = if dist > 1e-6 {
                let alpha = dy.atan2(dx) - x.yaw_rad;
                2.0 * alpha.sin() / dist
            } else {
                target.curvature_per_m
            };
            let steering = (curvature * model.wheelbase_m / model.c_r).atan();
            let accel = -brake;
            let next = step_with_lag(model, &x, steering, accel, dt_s);
            *o = PlanCommand {
                steering_rad: steering,
                accel_mps2: accel,
                speed_mps: v.max(next.v_mps),
            };
            x = next;
        }
        out.len()
    }
}

/// The point at arc length `s` from `(x, y)` heading `yaw` on a path of curvature `kappa`.
fn arc_point(x: f64, y: f64, yaw: f64, kappa: f64, s: f64) -> (f64, f64) {
    let half = 0.5 * kappa * s;
    let chord = s * plant::kinematic::sinc(half);
    let dir = yaw + half;
    (x + chord * dir.cos(), y + chord * dir.sin())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> KinematicParams {
        KinematicParams::default()
    }

    /// A verified path: `n` poses `step` apart on a circle of curvature `kappa` (0: a line)
    /// from the origin heading +x.
    fn circle_path(kappa: f64, step: f64, n: usize) -> VerifiedPath {
        let states: Vec<KinematicState> = (0..n)
            .map(|i| {
                let s = i as f64 * step;
                let (x, y) = arc_point(0.0, 0.0, 0.0, kappa, s);
                KinematicState {
                    x_m: x,
                    y_m: y,
                    yaw_rad: kappa * s,
                    v_mps: 20.0,
                    delta_a_rad: 0.0,
                }
            })
            .collect();
        let mut p = VerifiedPath::default();
        p.set(&states, kappa);
        p
    }

    #[test]
    fn braking_follows_the_friction_circle() {
        let c = MinimumRiskConfig {
            friction_mu: 1.0,
            friction_margin: 1.0,
            safe_brake_mps2: 8.0,
            min_brake_mps2: 0.5,
            ..Default::default()
        };
        let g = GRAVITY_MPS2;
        // Straight: the configured braking.
        assert_eq!(c.brake_mps2(0.0), 8.0);
        // a_lat = 0.8 g: sqrt(1 - 0.64) g = 0.6 g.
        assert!((c.brake_mps2(0.8 * g) - 0.6 * g).abs() < 1e-9);
        // At and beyond the limit: the floor.
        assert_eq!(c.brake_mps2(g), 0.5);
        assert_eq!(c.brake_mps2(2.0 * g), 0.5);
        assert_eq!(c.brake_mps2(f64::NAN), 0.5);
        // The margin shrinks the circle.
        let m = MinimumRiskConfig {
            friction_margin: 0.5,
            ..c
        };
        assert!((m.brake_mps2(0.3 * g) - 0.4 * g).abs() < 1e-9);
    }

    #[test]
    fn the_resampled_path_continues_the_verified_one_on_its_arc() {
        let kappa = 0.02;
        let vp = circle_path(kappa, 0.8, 9);
        let mut p = MinimumRiskPlanner::new();
        p.set_path(&vp, 300.0);
        assert!(p.length_m() >= 300.0);
        // Every point lies on the circle of radius 50 around (0, 50): exactly on the arc, within
        // the sagitta of the 0.8 m chords (0.8^2 / (8 * 50) = 1.6 mm) on the polyline.
        for (i, q) in p.points.iter().enumerate() {
            let r = q.x_m.hypot(q.y_m - 50.0);
            let tol = if i as f64 * PATH_SPACING_M > 6.4 {
                1e-6
            } else {
                1.7e-3
            };
            assert!((r - 50.0).abs() < tol, "point {i}: r = {r}");
        }
        // Evenly spaced (chord of 0.5 m of arc).
        for w in p.points.windows(2) {
            let d = (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m);
            assert!((d - PATH_SPACING_M).abs() < 1e-3, "{d}");
        }
    }

    /// Closes the loop on the kinematic model: plan, execute the first slot, repeat.
    fn drive(kappa: f64, v0: f64, y0: f64, cfg: &MinimumRiskConfig) -> (KinematicState, f64) {
        let m = model();
        let vp = circle_path(kappa, 1.0, 9);
        let mut p = MinimumRiskPlanner::new();
        p.set_path(&vp, 1000.0);
        let mut x = KinematicState {
            y_m: y0,
            v_mps: v0,
            delta_a_rad: (kappa * m.wheelbase_m).atan(),
            ..Default::default()
        };
        let mut out = [PlanCommand::default(); MAX_HORIZON];
        let mut max_err: f64 = 0.0;
        for _ in 0..500 {
            let n = p.plan(cfg, &m, &x, f64::NAN, 0.04, &mut out);
            assert_eq!(n, MAX_HORIZON);
            assert!(out.iter().all(|c| c.accel_mps2 < 0.0));
            for _ in 0..40 {
                x = step_with_lag(&m, &x, out[0].steering_rad, out[0].accel_mps2, 0.001);
            }
            let err = if kappa == 0.0 {
                x.y_m.abs()
            } else {
                (x.x_m.hypot(x.y_m - 1.0 / kappa) - (1.0 / kappa).abs()).abs()
            };
            max_err = max_err.max(err);
        }
        (x, max_err)
    }

    #[test]
    fn it_stops_on_a_curved_path_and_converges_from_an_offset() {
        let cfg = MinimumRiskConfig::default();
        for (kappa, v0, y0) in [(0.0, 30.0, 1.0), (0.02, 20.0, 0.0), (-0.01, 40.0, -0.5)] {
            let (x, max_err) = drive(kappa, v0, y0, &cfg);
            assert!(x.v_mps == 0.0, "kappa {kappa}: v = {}", x.v_mps);
            assert!(
                max_err <= y0.abs() + 0.3,
                "kappa {kappa}: max error {max_err}"
            );
        }
    }

    #[test]
    fn without_a_path_nothing_is_planned() {
        let mut p = MinimumRiskPlanner::new();
        let mut out = [PlanCommand::default(); 4];
        let n = p.plan(
            &MinimumRiskConfig::default(),
            &model(),
            &KinematicState::default(),
            0.0,
            0.04,
            &mut out,
        );
        assert_eq!(n, 0);
    }
}
