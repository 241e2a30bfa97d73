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
//!   plan the guard wrote for a healthy policy (primary or backup), continued by **the map**
//!   when one is given (below), else by a circular arc with the curvature of that plan's last
//!   command. The path is followed by pure pursuit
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
//!   harder as it slows down; on a straight it brakes at `safe_brake_mps2`;
//! - **looks ahead within its stopping distance**: every path point `j` within `v² / (2 a)`
//!   of the car (`a` the braking above) whose curvature the car would reach too fast for the
//!   circle, `v² |κ_j| > m μ g`, asks for the constant deceleration
//!   `(v² - m μ g / |κ_j|) / (2 d_j)` that would bring it there at the circle's speed. If the
//!   largest of these exceeds the braking above, the car brakes that much, at most the tyres'
//!   whole circle here `sqrt((μ g)² - a_lat²)` (the margin is spent now rather than in the
//!   sharper curve) and at most `safe_brake_mps2`. On a straight the braking is already
//!   `safe_brake_mps2`, the most it may be: braking as hard as the circle allows at every
//!   point is the fastest way to slow down for every point ahead, so what a car killed before a
//!   turn needs is the turn's *geometry* (the map), not more braking; the look-ahead matters in
//!   a curve that tightens.
//!
//! # The map
//!
//! Optional (`map_csv`: a CSV of `x_m,y_m` centre-line points, `map_closed` for a loop;
//! `map_track`: a bundled track's centre line; `guard sim`: `[guard.sim]
//! minimum_risk_track_map = true`, the scenario's own track), shared with Plan A as a
//! [`ReferencePath`] and checked when loaded (finite, at least 2 points, 3 for a loop, no two
//! consecutive points equal, at least [`MAP_MIN_LENGTH_M`] long, no curvature sharper than
//! [`MAP_MAX_CURVATURE_PER_M`]; errors name the key). Where the verified path ends, the path
//! goes on along the map, from the projection of the verified path's end, in the direction
//! the car drives, at the lateral offset the verified path ends at, fading to the centre line
//! over a half cosine whose added curvature is at most [`MAP_BLEND_CURVATURE_PER_M`] (5 m of
//! offset fade over 222 m); the curvature the braking uses is the appended path's own
//! geometry. Past the end of an open map the path goes straight on. A verified path that
//! ends more than `map_max_offset_m` from the map does not use it (the arc instead, logged).
//! Without any verified path (a policy dead from the start) the map is followed from where
//! the car is.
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
//!   "verified" means "feasible for the model and inside the envelope", not "on the track").
//! - **Without a map** the guard knows no track: after the verified path (`N dt` of driving,
//!   0.8 s in the headline scenario) the arc is an extrapolation, and a stop that needs more
//!   road than the path covers ends on the arc, which leaves a track whose curvature changes
//!   within the stopping distance (the kill late on a straight at 72 m/s, docs/live.md). A
//!   harder `safe_brake_mps2` shortens that part.
//! - **With a map** the stop follows the map, and it is only as good as the map: a map that
//!   is not the road (another track, an old survey, a map offset from the localisation) leads
//!   the car where it says. Only its distance from the verified path's end is checked
//!   (`map_max_offset_m`); its width is not known, so the fade to the centre line is the only
//!   lateral margin it adds. A curve too sharp to take at the speed the braking reaches there
//!   is still too sharp: the look-ahead brakes up to the tyres' whole circle, no more.
//! - The friction circle is the configured `μ`: a `friction_mu` above the road's lets the car
//!   slide; `min_brake_mps2` is used even where the circle leaves less (so that the car always
//!   stops), which can exceed the circle at the friction limit.
//! - Without a map it needs a verified path: before the first plan nothing is written, and the
//!   buffer's own minimum-risk command (steering held, braking at `safe_brake_mps2`) applies.
//!
//! # Sizing
//!
//! `friction_mu`: the tyre-road friction the braking may use (the vehicle's, not the envelope's
//! kinematic `guard.friction_mu`, which may be set above it to allow for slip); `friction_margin`
//! below 1 leaves room for model error (0.9: 10 % of the circle). `safe_brake_mps2`: the
//! braking on a straight; the stopping distance is `v² / (2 a)` (20 m/s at 6 m/s²: 33 m).
//! `min_brake_mps2`: at the limit in a corner the braking starts at this value.
//! `map_max_offset_m`: more than the localisation error, less than the distance to a
//! neighbouring road (10 m: half a track's width and more).
//!
//! The strategy `hold_steering` is the manoeuvre before issue 9 (the rest of the buffer, which
//! may accelerate, then braking at `safe_brake_mps2` with the last steering held), kept only to
//! measure the difference (`guard killsweep`); it is not safe at speed.

use std::path::PathBuf;
use std::sync::Arc;

use plant::kinematic::{step_with_lag, KinematicParams, KinematicState};
use plant::track::Track;
use plant::vehicle::GRAVITY_MPS2;
use serde::{Deserialize, Serialize};

use crate::plan_a::reference::{ReferencePath, SpeedProfile};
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
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// The map: a route to follow after the verified path (module docs), a CSV of `x_m,y_m`
    /// centre-line points (a header line and `#` comments allowed). At most one of `map_csv`
    /// and `map_track`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map_csv: Option<PathBuf>,
    /// Whether `map_csv` is a loop (a track's centre line; the default) or an open route.
    pub map_closed: bool,
    /// The map: a bundled track's centre line (`plant::track::Track::builtin_names`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub map_track: Option<String>,
    /// The map is followed only when the verified path ends within this distance of it, m (a
    /// map that is not where the car is would lead it anywhere).
    pub map_max_offset_m: f64,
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
            map_csv: None,
            map_closed: true,
            map_track: None,
            map_max_offset_m: 10.0,
        }
    }
}

/// Why the map could not be built; names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: {why}")]
pub struct MapError {
    pub key: &'static str,
    pub value: String,
    pub why: String,
}

/// The sharpest curvature a map may have, 1/m (a radius of 2 m: a point doubling back, a
/// spike or a reversal of a closed polyline of collinear points is an error, not a road).
pub const MAP_MAX_CURVATURE_PER_M: f64 = 0.5;
/// The shortest map, m.
pub const MAP_MIN_LENGTH_M: f64 = 10.0;

/// A map for the manoeuvre: `points` (a route or a track's centre line, `closed` for a loop),
/// checked: finite, at least 2 points (3 for a loop), no two consecutive points equal, at least
/// [`MAP_MIN_LENGTH_M`] long, nowhere sharper than [`MAP_MAX_CURVATURE_PER_M`]. `key` and
/// `value` name the setting in the errors.
pub fn map_from_points(
    points: &[(f64, f64)],
    closed: bool,
    key: &'static str,
    value: &str,
) -> Result<ReferencePath, MapError> {
    let err = |why: String| MapError {
        key,
        value: value.to_string(),
        why,
    };
    if closed && points.len() < 3 {
        return Err(err(format!(
            "a closed map needs at least 3 points, got {}",
            points.len()
        )));
    }
    let map = ReferencePath::from_points(points, closed, SpeedProfile::default())
        .map_err(|e| err(e.to_string()))?;
    check_map(map, &err)
}

fn check_map(
    map: ReferencePath,
    err: &dyn Fn(String) -> MapError,
) -> Result<ReferencePath, MapError> {
    if map.length_m().is_nan() || map.length_m() < MAP_MIN_LENGTH_M {
        return Err(err(format!(
            "the map is {:.2} m long, at least {MAP_MIN_LENGTH_M} m needed",
            map.length_m()
        )));
    }
    let n = map.points().len();
    let spacing = map.length_m() / if map.is_closed() { n } else { n - 1 } as f64;
    for i in 0..n {
        let (x, y, _, k, _) = map.sample(i as f64 * spacing);
        if k.is_nan() || k.abs() > MAP_MAX_CURVATURE_PER_M {
            return Err(err(format!(
                "curvature {k:.3} /m at ({x:.2}, {y:.2}) (s = {:.1} m) is sharper than {MAP_MAX_CURVATURE_PER_M} /m (a spike or a reversal)",
                i as f64 * spacing
            )));
        }
    }
    Ok(map)
}

/// A track's centre line as a map (closed), checked as [`map_from_points`] does; `key` names
/// the setting in the errors.
pub fn map_from_track(track: &Track, key: &'static str) -> Result<ReferencePath, MapError> {
    let err = |why: String| MapError {
        key,
        value: "the track".into(),
        why,
    };
    let map = ReferencePath::from_track(track, SpeedProfile::default())
        .map_err(|e| err(e.to_string()))?;
    check_map(map, &err)
}

impl MinimumRiskConfig {
    /// The configured map (`map_csv` or `map_track`; `None` without either), checked as
    /// [`map_from_points`] does; a relative `map_csv` is read from the current directory (the
    /// caller resolves it first when it means another, e.g. a scenario's directory).
    pub fn load_map(&self) -> Result<Option<ReferencePath>, MapError> {
        self.check_map_keys()?;
        match (&self.map_csv, &self.map_track) {
            (None, None) => Ok(None),
            (None, Some(t)) => {
                let key = "minimum_risk.map_track";
                let value = format!("{t:?}");
                let err = |why: String| MapError {
                    key,
                    value: value.clone(),
                    why,
                };
                let track = Track::builtin(t).map_err(|e| err(e.to_string()))?;
                let map = ReferencePath::from_track(&track, SpeedProfile::default())
                    .map_err(|e| err(e.to_string()))?;
                check_map(map, &err).map(Some)
            }
            (Some(p), _) => {
                let key = "minimum_risk.map_csv";
                let value = format!("{:?}", p.display().to_string());
                let err = |why: String| MapError {
                    key,
                    value: value.clone(),
                    why,
                };
                let map = ReferencePath::from_csv(p, self.map_closed, SpeedProfile::default())
                    .map_err(|e| err(e.to_string()))?;
                if self.map_closed && map.points().len() < 3 {
                    return Err(err("a closed map needs at least 3 points".into()));
                }
                check_map(map, &err).map(Some)
            }
        }
    }

    /// The map keys without reading a file: at most one map, a known bundled track.
    pub fn check_map_keys(&self) -> Result<(), MapError> {
        if let (Some(p), Some(t)) = (&self.map_csv, &self.map_track) {
            return Err(MapError {
                key: "minimum_risk.map_track",
                value: format!("{t:?}"),
                why: format!(
                    "minimum_risk.map_csv = {:?} is also given: give one map",
                    p.display()
                ),
            });
        }
        if let Some(t) = &self.map_track {
            if !Track::builtin_names().contains(&t.as_str()) {
                return Err(MapError {
                    key: "minimum_risk.map_track",
                    value: format!("{t:?}"),
                    why: format!(
                        "not a bundled track (known: {})",
                        Track::builtin_names().join(", ")
                    ),
                });
            }
        }
        Ok(())
    }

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

/// The curvature at point `i` of `points` (spaced [`PATH_SPACING_M`]): the heading change
/// over `half` segments either side, 1/m.
fn window_curvature_per_m(points: &[PathPoint], i: usize, half: usize) -> f64 {
    let n = points.len();
    if n < 2 {
        return 0.0;
    }
    let heading =
        |j: usize| (points[j + 1].y_m - points[j].y_m).atan2(points[j + 1].x_m - points[j].x_m);
    let (a, b) = (i.saturating_sub(half), (i + half).min(n - 2));
    if b > a {
        wrap_pi(heading(b) - heading(a)) / ((b - a) as f64 * PATH_SPACING_M)
    } else {
        0.0
    }
}

/// The added curvature of the blend from the verified path's lateral offset on the map to the
/// map's centre line, at most, 1/m (module docs: the offset fades over a half cosine of
/// length `pi sqrt(|e0| / (2 this))`; 5 m fade over 222 m, 2.5 m/s^2 at 70 m/s).
pub const MAP_BLEND_CURVATURE_PER_M: f64 = 5e-4;
/// The shortest blend, m.
pub const MAP_MIN_BLEND_M: f64 = 20.0;

/// How the resampled path goes on after the verified path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Continuation {
    /// No path set.
    None,
    /// The arc of the verified path's last curvature (no map).
    Arc,
    /// The map, from where the verified path ends, `offset_m` to the left of it there
    /// (fading to its centre line).
    Map { offset_m: f64 },
    /// A map is set but the verified path ends `offset_m` away from it (more than
    /// `map_max_offset_m`): the arc instead.
    MapTooFar { offset_m: f64 },
}

/// The manoeuvre's planner: the resampled path (built once per verified path, allocated once),
/// the map (optional) and where on the path the car was last.
#[derive(Debug, Clone)]
pub struct MinimumRiskPlanner {
    points: Vec<PathPoint>,
    /// `friction_margin * friction_mu * g / |kappa|` of each point: the squared speed at which
    /// the point takes the whole (margin's) circle laterally, m²/s² (infinite on a straight).
    v_limit_sq: Vec<f64>,
    /// Index of the closest path point at the last plan.
    hint: usize,
    map: Option<Arc<ReferencePath>>,
    map_max_offset_m: f64,
    continuation: Continuation,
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
            v_limit_sq: Vec::with_capacity(PATH_CAPACITY),
            hint: 0,
            map: None,
            map_max_offset_m: 10.0,
            continuation: Continuation::None,
        }
    }

    /// The map followed after the verified path (`None`: the arc), used by the next
    /// [`MinimumRiskPlanner::set_path`] when the verified path ends within `max_offset_m` of it.
    pub fn set_map(&mut self, map: Option<Arc<ReferencePath>>, max_offset_m: f64) {
        self.map = map;
        self.map_max_offset_m = max_offset_m;
    }

    pub fn map(&self) -> Option<&Arc<ReferencePath>> {
        self.map.as_ref()
    }

    /// How the path set last goes on after the verified path.
    pub fn continuation(&self) -> Continuation {
        self.continuation
    }

    /// Resamples `path` every [`PATH_SPACING_M`] (the polyline through its poses, then the map
    /// or else its arc) for `length_m` (at most [`PATH_CAPACITY`] points); the speed limits of
    /// the braking ahead use `cfg`'s friction circle.
    pub fn set_path(&mut self, path: &VerifiedPath, length_m: f64, cfg: &MinimumRiskConfig) {
        self.points.clear();
        self.v_limit_sq.clear();
        self.hint = 0;
        self.continuation = Continuation::None;
        let poses = path.poses();
        let Some(&first) = poses.first() else {
            return;
        };
        let want = ((length_m.max(0.0) / PATH_SPACING_M).ceil() as usize + 2).min(PATH_CAPACITY);
        // The polyline, resampled; each point carries its segment's curvature (heading change
        // over length).
        let mut carry = 0.0; // distance along the polyline since the last point
        let mut polyline_m = 0.0;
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
            polyline_m += seg;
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
        let last = poses[poses.len() - 1];
        self.continuation = Continuation::Arc;
        if let Some(map) = self.map.clone() {
            self.continuation = self.continue_on_map(&map, first, last, polyline_m, carry, want);
        }
        if !matches!(self.continuation, Continuation::Map { .. }) {
            // The arc, tangent to the last pose, its first point `spacing - carry` after it.
            let (lx, ly, lyaw) = last;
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
        }
        let second = self
            .points
            .get(1)
            .map_or(path.end_curvature_per_m(), |p| p.curvature_per_m);
        self.points[0].curvature_per_m = second;
        let grip = cfg.friction_margin * cfg.friction_mu * GRAVITY_MPS2;
        self.v_limit_sq.extend(self.points.iter().map(|p| {
            let k = p.curvature_per_m.abs();
            if k > 0.0 {
                grip / k
            } else {
                f64::INFINITY
            }
        }));
    }

    /// Appends the map after the polyline (which ends at `last`, `carry` after its last point):
    /// from the projection of `last` on the map, in the direction the path drives, at the
    /// path's lateral offset fading to the centre line; after the end of an open map, a
    /// straight line. Appends nothing when `last` is farther than `map_max_offset_m` from it.
    fn continue_on_map(
        &mut self,
        map: &ReferencePath,
        first: (f64, f64, f64),
        last: (f64, f64, f64),
        polyline_m: f64,
        carry: f64,
        want: usize,
    ) -> Continuation {
        // Where the path starts, then where it ends near that (a track that comes back near
        // itself is not confused).
        let s_first = map.project(first.0, first.1, None, f64::INFINITY);
        let s_end = map.project(last.0, last.1, Some(s_first), polyline_m + 20.0);
        let (mx, my, mh, _, _) = map.sample(s_end);
        let (nx, ny) = (-mh.sin(), mh.cos());
        let offset = (last.0 - mx) * nx + (last.1 - my) * ny;
        let dist = (last.0 - mx).hypot(last.1 - my);
        if dist.is_nan() || dist > self.map_max_offset_m {
            return Continuation::MapTooFar {
                offset_m: if dist.is_finite() { offset } else { f64::NAN },
            };
        }
        let dir = if wrap_pi(last.2 - mh).cos() >= 0.0 {
            1.0
        } else {
            -1.0
        };
        let blend_m = (std::f64::consts::PI
            * (offset.abs() / (2.0 * MAP_BLEND_CURVATURE_PER_M)).sqrt())
        .max(MAP_MIN_BLEND_M);
        let from = self.points.len();
        let len = map.length_m();
        let mut d = PATH_SPACING_M - carry;
        let mut ended = false;
        while self.points.len() < want {
            let s = s_end + dir * d;
            if !map.is_closed() && !(0.0..=len).contains(&s) {
                ended = true;
                break;
            }
            let e = if d < blend_m {
                0.5 * offset * (1.0 + (std::f64::consts::PI * d / blend_m).cos())
            } else {
                0.0
            };
            let (x, y, h, _, _) = map.sample(s);
            self.points.push(PathPoint {
                x_m: x - e * h.sin(),
                y_m: y + e * h.cos(),
                curvature_per_m: 0.0,
            });
            d += PATH_SPACING_M;
        }
        // Beyond an open map's end: straight on.
        if ended {
            let n = self.points.len();
            let (a, b) = if n >= 2 {
                (self.points[n - 2], self.points[n - 1])
            } else {
                let p = PathPoint {
                    x_m: last.0,
                    y_m: last.1,
                    curvature_per_m: 0.0,
                };
                (
                    p,
                    PathPoint {
                        x_m: last.0 + last.2.cos(),
                        ..p
                    },
                )
            };
            let h = (b.y_m - a.y_m).atan2(b.x_m - a.x_m);
            let mut k = 1.0;
            while self.points.len() < want {
                self.points.push(PathPoint {
                    x_m: b.x_m + k * PATH_SPACING_M * h.cos(),
                    y_m: b.y_m + k * PATH_SPACING_M * h.sin(),
                    curvature_per_m: 0.0,
                });
                k += 1.0;
            }
        }
        // The curvature of what was appended, from its geometry: the heading change over a
        // window of +-2 m (the map's sampling corners smoothed, the blend and the direction of
        // travel included).
        let half = (2.0 / PATH_SPACING_M).round() as usize;
        let n = self.points.len();
        for i in from..n {
            let k = window_curvature_per_m(&self.points, i, half);
            self.points[i].curvature_per_m = k;
        }
        Continuation::Map { offset_m: offset }
    }

    /// Whether a path is set.
    pub fn has_path(&self) -> bool {
        !self.points.is_empty()
    }

    /// Path length held, m.
    pub fn length_m(&self) -> f64 {
        self.points.len().saturating_sub(1) as f64 * PATH_SPACING_M
    }

    /// The resampled path's points `(x, y, curvature)`.
    pub fn path_points(&self) -> impl Iterator<Item = (f64, f64, f64)> + '_ {
        self.points
            .iter()
            .map(|p| (p.x_m, p.y_m, p.curvature_per_m))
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

    /// The braking the path ahead of point `at` asks for at speed `v`: the least constant
    /// deceleration that brings the car to every point within its stopping distance
    /// `v² / (2 brake_now)` slowly enough to take that point's curvature within the circle,
    /// `max_j (v² - v_lim,j²) / (2 d_j)` (0 if none asks), m/s².
    fn brake_needed_ahead(&self, at: usize, v: f64, brake_now: f64) -> f64 {
        let v2 = v * v;
        let reach = (v2 / (2.0 * brake_now.max(1e-3)) / PATH_SPACING_M).ceil() as usize;
        let end = at.saturating_add(reach).min(self.points.len() - 1);
        let mut need: f64 = 0.0;
        for j in at + 1..=end {
            let lim = self.v_limit_sq[j];
            if lim < v2 {
                let d = (j - at) as f64 * PATH_SPACING_M;
                need = need.max((v2 - lim) / (2.0 * d));
            }
        }
        need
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
        let full_grip = cfg.friction_mu * GRAVITY_MPS2;
        for (k, o) in out.iter_mut().enumerate() {
            hint = self.closest(x.x_m, x.y_m, hint);
            let v = x.v_mps;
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
            // The lateral acceleration the path needs where the car is, at this speed (at the
            // first slot at least the measured one). Not the pursuit's curvature: off the path
            // on the outside of a curve it is sharper than the path's, and braking less there
            // keeps the car longer in the curve (the kill sweep at 72 m/s lost two mid-corner
            // kills with it).
            let kappa = self.points[hint].curvature_per_m.abs();
            let mut a_lat = v * v * kappa;
            if k == 0 && measured_lat_mps2.is_finite() {
                a_lat = a_lat.max(measured_lat_mps2.abs());
            }
            let mut brake = cfg.brake_mps2(a_lat);
            // The curvature ahead, within the stopping distance: if braking within the
            // (margin's) circle here is too little for a curve ahead, brake up to the tyres'
            // whole circle here (the margin is spent now, where the car is not at the limit,
            // rather than in the curve) and never above safe_brake_mps2.
            if brake < cfg.safe_brake_mps2 {
                let need = self.brake_needed_ahead(hint, v, brake);
                if need > brake {
                    let whole = (full_grip * full_grip - a_lat * a_lat).max(0.0).sqrt();
                    brake = need.min(whole).min(cfg.safe_brake_mps2).max(brake);
                }
            }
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
        p.set_path(&vp, 300.0, &MinimumRiskConfig::default());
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
        p.set_path(&vp, 1000.0, cfg);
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

    /// An open route: 200 m straight along +x to the origin, a left quarter circle of radius
    /// 100 m (centre (0, 100)), then 300 m straight along +y.
    fn route() -> Vec<(f64, f64)> {
        let mut p: Vec<(f64, f64)> = (0..200).map(|i| (-200.0 + i as f64, 0.0)).collect();
        p.extend((0..157).map(|i| {
            let a = i as f64 / 100.0;
            (100.0 * a.sin(), 100.0 - 100.0 * a.cos())
        }));
        p.extend((0..300).map(|i| (100.0, 100.0 + i as f64)));
        p
    }

    fn route_map() -> Arc<ReferencePath> {
        Arc::new(map_from_points(&route(), false, "test", "route").unwrap())
    }

    /// Distance of `(x, y)` from the route's centre line.
    fn off_route_m(map: &ReferencePath, x: f64, y: f64) -> f64 {
        let s = map.project(x, y, None, f64::INFINITY);
        let (mx, my, _, _, _) = map.sample(s);
        (x - mx).hypot(y - my)
    }

    /// `n` poses 1 m apart on the route's first straight from `x0`, at `y0`, heading `yaw`.
    fn straight_path(x0: f64, y0: f64, yaw: f64, n: usize) -> VerifiedPath {
        let states: Vec<KinematicState> = (0..n)
            .map(|i| KinematicState {
                x_m: x0 + i as f64 * yaw.cos(),
                y_m: y0 + i as f64 * yaw.sin(),
                yaw_rad: yaw,
                v_mps: 30.0,
                delta_a_rad: 0.0,
            })
            .collect();
        let mut p = VerifiedPath::default();
        p.set(&states, 0.0);
        p
    }

    #[test]
    fn the_map_continues_the_verified_path_at_its_offset_fading_to_the_centre_line() {
        let map = route_map();
        let cfg = MinimumRiskConfig::default();
        let vp = straight_path(-120.0, 2.0, 0.0, 9);
        let mut p = MinimumRiskPlanner::new();
        p.set_map(Some(map.clone()), 10.0);
        // 450 m: to y = 280 on the last straight (the map ends at y = 399).
        p.set_path(&vp, 450.0, &cfg);
        let Continuation::Map { offset_m } = p.continuation() else {
            panic!("{:?}", p.continuation())
        };
        assert!((offset_m - 2.0).abs() < 1e-6, "{offset_m}");
        // The blend: pi sqrt(2 / (2 * 5e-4)) = 140.5 m after the verified path's end (x = -112).
        let blend_end_x = -112.0 + std::f64::consts::PI * (2.0f64 / 1e-3).sqrt();
        let mut in_turn = 0;
        for (x, y, k) in p.path_points() {
            let off = off_route_m(&map, x, y);
            assert!(off <= 2.0 + 1e-3, "({x}, {y}): {off} m off the map");
            if x > blend_end_x + 1.0 {
                assert!(off < 0.02, "({x}, {y}): {off} m off after the blend");
            }
            // Well inside the quarter circle: its curvature (the +-2 m window of the sampled
            // centre line).
            let r = x.hypot(y - 100.0);
            if x > 10.0 && y > 5.0 && y < 90.0 && (r - 100.0).abs() < 0.1 {
                in_turn += 1;
                assert!((k - 0.01).abs() < 1e-3, "({x}, {y}): curvature {k}");
            }
        }
        assert!(in_turn > 100, "{in_turn} points in the turn");
        // The blend's own curvature is bounded by MAP_BLEND_CURVATURE_PER_M (on the straight).
        let straight_max = p
            .path_points()
            // (The +-2 m window reaches the turn from x = -2 m.)
            .filter(|&(x, _, _)| x < -2.5)
            .map(|(_, _, k)| k.abs())
            .fold(0.0, f64::max);
        assert!(
            straight_max < 1.5 * MAP_BLEND_CURVATURE_PER_M,
            "{straight_max}"
        );
        // Without the map the path goes straight on, far off the route after the turn-in.
        let mut q = MinimumRiskPlanner::new();
        q.set_path(&vp, 600.0, &cfg);
        assert_eq!(q.continuation(), Continuation::Arc);
        let worst = q
            .path_points()
            .map(|(x, y, _)| off_route_m(&map, x, y))
            .fold(0.0, f64::max);
        assert!(worst > 50.0, "{worst}");
    }

    #[test]
    fn a_map_driven_the_other_way_or_out_of_reach_is_handled() {
        let map = route_map();
        let cfg = MinimumRiskConfig::default();
        // Driving -x on the straight: the map is walked backwards (the offset of 1 m fades over
        // 99 m), then straight on past its start (an open map's end).
        let mut p = MinimumRiskPlanner::new();
        p.set_map(Some(map.clone()), 10.0);
        p.set_path(
            &straight_path(-60.0, -1.0, std::f64::consts::PI, 9),
            300.0,
            &cfg,
        );
        assert!(matches!(p.continuation(), Continuation::Map { .. }));
        let pts: Vec<_> = p.path_points().collect();
        assert!(pts.windows(2).all(|w| w[1].0 < w[0].0), "not driving -x");
        let bad: Vec<_> = pts
            .iter()
            .filter(|&&(_, y, _)| !(-1.0 - 1e-3..=1e-3).contains(&y))
            .collect();
        assert!(bad.is_empty(), "{:?}", &bad[..bad.len().min(5)]);
        assert!(pts.last().unwrap().0 < -300.0);
        // 20 m off the map (beyond map_max_offset_m = 10): the arc.
        let mut q = MinimumRiskPlanner::new();
        q.set_map(Some(map), 10.0);
        q.set_path(&straight_path(-120.0, 20.0, 0.0, 9), 300.0, &cfg);
        let Continuation::MapTooFar { offset_m } = q.continuation() else {
            panic!("{:?}", q.continuation())
        };
        assert!((offset_m - 20.0).abs() < 1e-6);
        assert!(q.path_points().all(|(_, y, _)| (y - 20.0).abs() < 1e-9));
    }

    /// Closes the loop on the kinematic model from `x0` along `p` (first slot of each plan
    /// executed, 1 ms steps), until the car stands; returns the poses.
    fn drive_planner(
        p: &mut MinimumRiskPlanner,
        x0: KinematicState,
        cfg: &MinimumRiskConfig,
    ) -> Vec<KinematicState> {
        let m = model();
        let mut x = x0;
        let mut out = [PlanCommand::default(); MAX_HORIZON];
        let mut poses = vec![x];
        for _ in 0..1000 {
            assert_eq!(p.plan(cfg, &m, &x, f64::NAN, 0.04, &mut out), MAX_HORIZON);
            for _ in 0..40 {
                x = step_with_lag(&m, &x, out[0].steering_rad, out[0].accel_mps2, 0.001);
            }
            poses.push(x);
            if x.v_mps == 0.0 {
                break;
            }
        }
        poses
    }

    #[test]
    fn killed_before_a_turn_the_map_takes_the_car_round_it() {
        // 40 m/s, 60 m before the turn-in, braking at 8 m/s^2: 100 m to stop, most of it in the
        // turn; the verified path (8 m) is on the straight.
        let map = route_map();
        let cfg = MinimumRiskConfig::default();
        let vp = straight_path(-60.0, 0.0, 0.0, 9);
        let x0 = KinematicState {
            x_m: -60.0,
            v_mps: 40.0,
            ..Default::default()
        };
        let mut with = MinimumRiskPlanner::new();
        with.set_map(Some(map.clone()), 10.0);
        with.set_path(&vp, 1000.0, &cfg);
        let poses = drive_planner(&mut with, x0, &cfg);
        let last = poses.last().unwrap();
        assert_eq!(last.v_mps, 0.0);
        assert!(last.y_m > 5.0, "stopped before the turn: {last:?}");
        let worst = poses
            .iter()
            .map(|s| off_route_m(&map, s.x_m, s.y_m))
            .fold(0.0, f64::max);
        assert!(worst < 0.5, "{worst} m off the route");
        // Within the friction circle in the turn (the kinematic model's lateral acceleration
        // v^2 tan(delta) / L, braking from the speed change): at most the margin's circle and
        // a little for the lag.
        let grip = cfg.friction_margin * cfg.friction_mu * GRAVITY_MPS2;
        for w in poses.windows(2) {
            let lat = w[0].v_mps.powi(2) * w[0].delta_a_rad.tan() / model().wheelbase_m;
            let lon = (w[0].v_mps - w[1].v_mps) / 0.04;
            assert!(lat.hypot(lon) < 1.05 * grip, "{lat} {lon} at {:?}", w[0]);
        }
        // Without it, straight on past the turn-in.
        let mut without = MinimumRiskPlanner::new();
        without.set_path(&vp, 1000.0, &cfg);
        let poses = drive_planner(&mut without, x0, &cfg);
        let last = poses.last().unwrap();
        assert!(
            off_route_m(&map, last.x_m, last.y_m) > 5.0,
            "without the map: {last:?}"
        );
    }

    #[test]
    fn braking_looks_ahead_to_a_sharper_curve_within_the_stopping_distance() {
        // 30 m on a radius of 100 m, then a radius of 40 m; the car at 80 % of the margin's
        // circle in the first: v^2 / 100 = 0.8 grip.
        let cfg = MinimumRiskConfig::default();
        let grip = cfg.friction_margin * cfg.friction_mu * GRAVITY_MPS2;
        let mut states = Vec::new();
        let (mut x, mut y, mut yaw) = (0.0, 0.0, 0.0);
        for i in 0..=MAX_HORIZON {
            states.push(KinematicState {
                x_m: x,
                y_m: y,
                yaw_rad: yaw,
                ..Default::default()
            });
            let kappa = if i < 30 { 0.01 } else { 0.025 };
            (x, y) = arc_point(x, y, yaw, kappa, 1.0);
            yaw += kappa;
        }
        let mut vp = VerifiedPath::default();
        vp.set(&states, 0.025);
        let mut p = MinimumRiskPlanner::new();
        p.set_path(&vp, 500.0, &cfg);
        let v = (0.8 * grip * 100.0).sqrt();
        let x0 = KinematicState {
            v_mps: v,
            delta_a_rad: (0.01 * model().wheelbase_m).atan(),
            ..Default::default()
        };
        let mut out = [PlanCommand::default(); 1];
        p.plan(&cfg, &model(), &x0, f64::NAN, 0.04, &mut out);
        // Within the circle here: sqrt(1 - 0.64) grip = 0.6 grip. The curve 30 m ahead needs
        // (v^2 - 40 grip) / (2 * 30) = (80 - 40) grip / 60 = 0.667 grip, which the tyres' whole
        // circle allows here (sqrt(g^2 - (0.8 grip)^2) = 0.74 grip at mu = 1, margin 0.9).
        let here = cfg.brake_mps2(0.8 * grip);
        assert!((here - 0.6 * grip).abs() < 1e-9);
        let want = 40.0 * grip / 60.0;
        assert!(
            (-out[0].accel_mps2 - want).abs() < 0.02 * want,
            "{} vs {want} (circle here {here})",
            -out[0].accel_mps2
        );
        // A constant curve ahead asks for nothing more.
        let mut q = MinimumRiskPlanner::new();
        q.set_path(&circle_path(0.01, 1.0, 9), 500.0, &cfg);
        q.plan(&cfg, &model(), &x0, f64::NAN, 0.04, &mut out);
        // (The chords of the path make its curvature 1e-5 sharper than the circle's.)
        assert!(
            (-out[0].accel_mps2 - here).abs() < 1e-3 * here,
            "{}",
            out[0].accel_mps2
        );
    }

    #[test]
    fn a_bad_map_is_refused_naming_its_key() {
        let key = "minimum_risk.map_csv";
        type Case<'a> = (&'a [(f64, f64)], bool, &'a str);
        let bad: [Case; 5] = [
            (
                &[(0.0, 0.0), (f64::NAN, 1.0), (20.0, 0.0)],
                false,
                "not finite",
            ),
            (&[(0.0, 0.0)], false, "at least 2"),
            (&[(0.0, 0.0), (20.0, 0.0)], true, "at least 3"),
            (
                &[(0.0, 0.0), (10.0, 0.0), (10.0, 0.0), (20.0, 0.0)],
                false,
                "coincide",
            ),
            // Collinear and closed: it doubles back at both ends.
            (&[(0.0, 0.0), (10.0, 0.0), (20.0, 0.0)], true, "sharper"),
        ];
        for (pts, closed, why) in bad {
            let e = map_from_points(pts, closed, key, "m.csv").unwrap_err();
            let msg = e.to_string();
            assert!(msg.starts_with(key) && msg.contains(why), "{msg}");
        }
        let e = map_from_points(&[(0.0, 0.0), (5.0, 0.0)], false, key, "m.csv").unwrap_err();
        assert!(e.to_string().contains("at least 10 m"), "{e}");
        // The keys: an unknown track, a missing file, two maps.
        let cfg = |csv: Option<&str>, track: Option<&str>| MinimumRiskConfig {
            map_csv: csv.map(PathBuf::from),
            map_track: track.map(String::from),
            ..Default::default()
        };
        let e = cfg(None, Some("nope")).load_map().unwrap_err();
        assert_eq!(e.key, "minimum_risk.map_track", "{e}");
        assert!(cfg(None, Some("nope")).check_map_keys().is_err());
        let e = cfg(Some("/nonexistent/map.csv"), None)
            .load_map()
            .unwrap_err();
        assert_eq!(e.key, "minimum_risk.map_csv", "{e}");
        let e = cfg(Some("m.csv"), Some("speedway_oval"))
            .check_map_keys()
            .unwrap_err();
        assert!(e.to_string().contains("give one map"), "{e}");
        // Good ones: a bundled track, a CSV file.
        let oval = cfg(None, Some("speedway_oval"))
            .load_map()
            .unwrap()
            .unwrap();
        assert!(oval.is_closed() && oval.length_m() > 2000.0);
        let dir = std::env::temp_dir().join(format!("mrm-map-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("route.csv");
        let text: String = std::iter::once("x_m,y_m\n".to_string())
            .chain(route().iter().map(|(x, y)| format!("{x},{y}\n")))
            .collect();
        std::fs::write(&file, text).unwrap();
        let c = MinimumRiskConfig {
            map_closed: false,
            ..cfg(Some(file.to_str().unwrap()), None)
        };
        let loaded = c.load_map();
        std::fs::remove_dir_all(&dir).unwrap();
        let m = loaded.unwrap().unwrap();
        assert!(!m.is_closed() && (m.length_m() - route_map().length_m()).abs() < 1e-6);
    }
}
