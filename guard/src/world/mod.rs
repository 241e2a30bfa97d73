//! The world of the deterministic harness: static obstacles (boxes and convex polygons), a
//! scripted lead vehicle, and the ego's footprint collision and minimum distance to both,
//! recorded per run (Experiments A and B of the paper: a static box, a braking lead vehicle).
//!
//! - [`geometry`]: poses, footprints, the signed distance of convex polygons.
//! - [`path`]: polylines by arc length (the lead's route, deviation from a reference).
//! - [`lead`]: the lead vehicle, PI speed control to a speed profile (the authors' script).
//!
//! A [`World`] is stepped on the harness's simulated clock; [`ClearanceLog`] keeps what a run
//! needs to report: collision (the first time, if any), the minimum signed distance to the
//! obstacles and to the lead, and a decimated series for plots.

pub mod geometry;
pub mod lead;
pub mod path;

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::plan_a::polygon::{ConvexPolygon, PolygonError};
use geometry::{convex_from_points, signed_distance_m, Footprint, Pose2};
use lead::{LeadError, LeadSpec, LeadVehicle, PedalResponse, PiGains, SpeedProfile};
use path::{PathError, Polyline};

/// A malformed world specification.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    #[error("world obstacle {index}: {source}")]
    Obstacle { index: usize, source: PolygonError },
    #[error("world ego_footprint: {0}")]
    Footprint(PolygonError),
    #[error("world lead: {0}")]
    Lead(#[from] LeadError),
    #[error("world lead path: {0}")]
    LeadPath(#[from] PathError),
    #[error("world {field}: {why}")]
    Field { field: &'static str, why: String },
}

/// One obstacle as written in a scenario: `{ box = [x0, y0, x1, y1] }` or
/// `{ polygon = [[x, y], ...] }` (convex; split a non-convex one into parts).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ObstacleSpec {
    Box([f64; 4]),
    Polygon(Vec<[f64; 2]>),
}

impl ObstacleSpec {
    pub fn polygon(&self) -> Result<ConvexPolygon, PolygonError> {
        match self {
            ObstacleSpec::Box([x0, y0, x1, y1]) => {
                if !(x0 < x1 && y0 < y1) {
                    return Err(PolygonError::Invalid {
                        field: "box",
                        why: format!("[{x0}, {y0}, {x1}, {y1}] needs x0 < x1 and y0 < y1"),
                    });
                }
                convex_from_points("box", &[[*x0, *y0], [*x1, *y0], [*x1, *y1], [*x0, *y1]])
            }
            ObstacleSpec::Polygon(pts) => convex_from_points("polygon", pts),
        }
    }
}

/// The lead vehicle as written in a scenario (defaults: the authors' Experiment B).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeadVehicleSpec {
    /// The route, a polyline; the lead starts at its first point from `start_v_mps`.
    pub path: Vec<[f64; 2]>,
    #[serde(default)]
    pub start_v_mps: f64,
    /// `(from_s, target_mps)` steps.
    pub speed_profile: Vec<(f64, f64)>,
    #[serde(default)]
    pub gains: Option<PiGains>,
    #[serde(default)]
    pub response: Option<PedalResponse>,
    #[serde(default = "default_lead_period_s")]
    pub control_period_s: f64,
    #[serde(default)]
    pub footprint: Option<Vec<[f64; 2]>>,
}

fn default_lead_period_s() -> f64 {
    0.05
}

/// A world as written in a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSpec {
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    #[serde(default)]
    pub lead: Option<LeadVehicleSpec>,
    /// Ego outline in its body frame about the plant's reference point (the dynamic model's
    /// centre of mass); default the authors' Prius outline about its rear axle.
    #[serde(default)]
    pub ego_footprint: Option<Vec<[f64; 2]>>,
    /// A run of `guard sim` is complete when the ego's reference point is within `radius_m`
    /// of `(x_m, y_m)` (Experiment A's end of the path).
    #[serde(default)]
    pub goal: Option<GoalSpec>,
    /// Two points whose projections on the reference path bound the stretch where the
    /// largest deviation is reported as the overshoot (Experiment A: the straight after the
    /// first turn).
    #[serde(default)]
    pub overshoot_between: Option<[[f64; 2]; 2]>,
    /// End the run at the first collision (default: nothing after it means anything).
    #[serde(default = "yes")]
    pub stop_on_collision: bool,
}

fn yes() -> bool {
    true
}

/// `[world] goal`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalSpec {
    pub x_m: f64,
    pub y_m: f64,
    pub radius_m: f64,
}

impl Default for WorldSpec {
    fn default() -> Self {
        Self {
            obstacles: Vec::new(),
            lead: None,
            ego_footprint: None,
            goal: None,
            overshoot_between: None,
            stop_on_collision: true,
        }
    }
}

impl WorldSpec {
    pub fn build(&self) -> Result<World, WorldError> {
        if let Some(g) = &self.goal {
            if !(g.x_m.is_finite()
                && g.y_m.is_finite()
                && g.radius_m.is_finite()
                && g.radius_m > 0.0)
            {
                return Err(WorldError::Field {
                    field: "goal",
                    why: format!("{g:?}: coordinates must be finite and radius_m > 0"),
                });
            }
        }
        if let Some(pts) = &self.overshoot_between {
            if pts.iter().flatten().any(|v| !v.is_finite()) {
                return Err(WorldError::Field {
                    field: "overshoot_between",
                    why: "coordinates must be finite".into(),
                });
            }
        }
        let obstacles = self
            .obstacles
            .iter()
            .enumerate()
            .map(|(index, o)| {
                o.polygon()
                    .map_err(|source| WorldError::Obstacle { index, source })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let ego = match &self.ego_footprint {
            Some(c) => Footprint::from_corners(c).map_err(WorldError::Footprint)?,
            None => Footprint::authors_prius(),
        };
        let lead = match &self.lead {
            None => None,
            Some(l) => {
                let footprint = match &l.footprint {
                    Some(c) => Footprint::from_corners(c).map_err(|e| LeadError::Invalid {
                        field: "footprint",
                        why: e.to_string(),
                    })?,
                    None => Footprint::authors_prius(),
                };
                Some(LeadVehicle::new(LeadSpec {
                    path: Polyline::new(&l.path)?,
                    start_s_m: 0.0,
                    start_v_mps: l.start_v_mps,
                    profile: SpeedProfile {
                        steps: l.speed_profile.clone(),
                    },
                    gains: l.gains.unwrap_or_default(),
                    response: l.response.unwrap_or_default(),
                    control_period_s: l.control_period_s,
                    footprint,
                })?)
            }
        };
        Ok(World {
            obstacles,
            lead,
            ego,
        })
    }
}

/// The ego's clearance at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    /// Minimum signed distance to any static obstacle (`None` without obstacles).
    pub obstacle_m: Option<f64>,
    /// Signed distance to the lead vehicle (`None` without one).
    pub lead_m: Option<f64>,
}

impl Clearance {
    /// Touching or overlapping anything.
    pub fn collided(&self) -> bool {
        self.obstacle_m.is_some_and(|d| d <= 0.0) || self.lead_m.is_some_and(|d| d <= 0.0)
    }
}

/// Obstacles, the lead vehicle and the ego's outline.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    obstacles: Vec<ConvexPolygon>,
    lead: Option<LeadVehicle>,
    ego: Footprint,
}

impl World {
    pub fn new(obstacles: Vec<ConvexPolygon>, lead: Option<LeadVehicle>, ego: Footprint) -> Self {
        Self {
            obstacles,
            lead,
            ego,
        }
    }

    pub fn obstacles(&self) -> &[ConvexPolygon] {
        &self.obstacles
    }

    pub fn lead(&self) -> Option<&LeadVehicle> {
        self.lead.as_ref()
    }

    pub fn ego_footprint(&self) -> &Footprint {
        &self.ego
    }

    /// Advance the scripted parts (the lead) from `t_s` by `dt_s`.
    pub fn step(&mut self, t_s: f64, dt_s: f64) {
        if let Some(l) = &mut self.lead {
            l.step(t_s, dt_s);
        }
    }

    /// The ego's clearance at `ego` (its rear-axle pose).
    pub fn clearance(&self, ego: &Pose2) -> Clearance {
        let outline = self.ego.at(ego);
        let obstacle_m = self
            .obstacles
            .iter()
            .map(|o| signed_distance_m(&outline, o))
            .reduce(f64::min);
        let lead_m = self
            .lead
            .as_ref()
            .map(|l| signed_distance_m(&outline, &l.outline()));
        Clearance { obstacle_m, lead_m }
    }

    /// Whether the outline at `ego` overlaps a static obstacle inflated by `margin_m` (a
    /// planner's check; the separating-axis test on the outline is exact for `margin_m = 0`).
    pub fn pose_hits_obstacle(&self, ego: &Pose2, margin_m: f64) -> bool {
        let outline = self.ego.at(ego);
        self.obstacles
            .iter()
            .any(|o| signed_distance_m(&outline, o) <= margin_m)
    }
}

/// One recorded instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClearanceSample {
    pub t_s: f64,
    pub ego: Pose2,
    pub obstacle_m: Option<f64>,
    pub lead_m: Option<f64>,
    pub lead_x_m: Option<f64>,
    pub lead_y_m: Option<f64>,
    pub lead_v_mps: Option<f64>,
}

/// Per-run record of collision and minimum distances; every sample counts for the minima,
/// every `keep_every`-th is kept for the series.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClearanceLog {
    keep_every: usize,
    seen: usize,
    pub samples: Vec<ClearanceSample>,
    pub min_obstacle_m: Option<f64>,
    pub min_obstacle_t_s: Option<f64>,
    pub min_lead_m: Option<f64>,
    pub min_lead_t_s: Option<f64>,
    pub first_collision_t_s: Option<f64>,
}

impl ClearanceLog {
    pub fn new(keep_every: usize) -> Self {
        Self {
            keep_every: keep_every.max(1),
            seen: 0,
            samples: Vec::new(),
            min_obstacle_m: None,
            min_obstacle_t_s: None,
            min_lead_m: None,
            min_lead_t_s: None,
            first_collision_t_s: None,
        }
    }

    pub fn collided(&self) -> bool {
        self.first_collision_t_s.is_some()
    }

    /// Measure `world` at `ego` at time `t_s` and record it.
    pub fn record(&mut self, t_s: f64, world: &World, ego: &Pose2) -> Clearance {
        let c = world.clearance(ego);
        if let Some(d) = c.obstacle_m {
            if self.min_obstacle_m.is_none_or(|m| d < m) {
                self.min_obstacle_m = Some(d);
                self.min_obstacle_t_s = Some(t_s);
            }
        }
        if let Some(d) = c.lead_m {
            if self.min_lead_m.is_none_or(|m| d < m) {
                self.min_lead_m = Some(d);
                self.min_lead_t_s = Some(t_s);
            }
        }
        if c.collided() && self.first_collision_t_s.is_none() {
            self.first_collision_t_s = Some(t_s);
        }
        if self.seen.is_multiple_of(self.keep_every) {
            let lead = world.lead();
            let lp = lead.map(|l| l.pose());
            self.samples.push(ClearanceSample {
                t_s,
                ego: *ego,
                obstacle_m: c.obstacle_m,
                lead_m: c.lead_m,
                lead_x_m: lp.map(|p| p.x_m),
                lead_y_m: lp.map(|p| p.y_m),
                lead_v_mps: lead.map(|l| l.v_mps()),
            });
        }
        self.seen += 1;
        c
    }
}

/// Experiment A's obstacle (the authors' `obstacle_points`): the box `[22, 32] × [-18, -10]`.
pub fn exp_a_box() -> ObstacleSpec {
    ObstacleSpec::Box([22.0, -18.0, 32.0, -10.0])
}

/// A point of `p`'s outline nearest to `q`, for plots and messages.
pub fn nearest_on(p: &ConvexPolygon, q: &Vector2<f64>) -> Vector2<f64> {
    p.nearest_point(q).0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_a_box_clearance_and_collision_log() {
        let spec = WorldSpec {
            obstacles: vec![exp_a_box()],
            ..WorldSpec::default()
        };
        let w = spec.build().unwrap();
        // Heading +x at y = -7 (the authors' path passes above the box): the outline's lower
        // edge is at y = -8, 2 m above the box top y = -10.
        let c = w.clearance(&Pose2::new(25.0, -7.0, 0.0));
        assert!((c.obstacle_m.unwrap() - 2.0).abs() < 1e-12);
        assert!(c.lead_m.is_none() && !c.collided());
        // Front 3 m ahead of the axle: at x = 18.5 the nose is 0.5 m short of x = 22.
        let c = w.clearance(&Pose2::new(18.5, -14.0, 0.0));
        assert!((c.obstacle_m.unwrap() - 0.5).abs() < 1e-12);
        // Nose 1 m into the box.
        let c = w.clearance(&Pose2::new(20.0, -14.0, 0.0));
        assert!((c.obstacle_m.unwrap() + 1.0).abs() < 1e-12 && c.collided());
        let mut log = ClearanceLog::new(2);
        for (k, x) in [14.0, 16.0, 18.5, 20.0, 21.0].iter().enumerate() {
            log.record(k as f64 * 0.1, &w, &Pose2::new(*x, -14.0, 0.0));
        }
        assert_eq!(log.first_collision_t_s, Some(0.30000000000000004));
        assert!((log.min_obstacle_m.unwrap() + 2.0).abs() < 1e-12);
        assert_eq!(log.min_obstacle_t_s, Some(0.4));
        assert_eq!(log.samples.len(), 3);
    }

    #[test]
    fn lead_gap_from_the_authors_exp_b_start() {
        let toml_text = r#"
            [lead]
            path = [[-60.0, -12.0], [100.0, -12.0]]
            speed_profile = [[0.0, 7.0], [4.0, 1.0]]
            [[obstacles]]
            polygon = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
        "#;
        let spec: WorldSpec = toml::from_str(toml_text).unwrap();
        let mut w = spec.build().unwrap();
        // Ego rear axle at -71.7: its nose at -68.7; the lead's tail at -61: gap 7.7 m.
        let ego = Pose2::new(-71.7, -12.0, 0.0);
        assert!((w.clearance(&ego).lead_m.unwrap() - 7.7).abs() < 1e-9);
        for k in 0..20 {
            w.step(k as f64 * 0.05, 0.05);
        }
        let l = w.lead().unwrap();
        assert!((w.clearance(&ego).lead_m.unwrap() - 7.7 - l.s_m()).abs() < 1e-9);
        // Side by side, 3 m to the left: the outlines are 1 m apart.
        let beside = Pose2::new(l.pose().x_m, -9.0, 0.0);
        assert!((w.clearance(&beside).lead_m.unwrap() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn bad_worlds_name_the_field() {
        let e = WorldSpec {
            obstacles: vec![exp_a_box(), ObstacleSpec::Box([1.0, 0.0, 0.0, 1.0])],
            ..WorldSpec::default()
        }
        .build()
        .unwrap_err();
        assert!(
            e.to_string().contains("obstacle 1") && e.to_string().contains("box"),
            "{e}"
        );
        let e = WorldSpec {
            ego_footprint: Some(vec![[0.0, 0.0], [1.0, 0.0]]),
            ..WorldSpec::default()
        }
        .build()
        .unwrap_err();
        assert!(e.to_string().contains("ego_footprint"), "{e}");
        let bad: Result<WorldSpec, _> = toml::from_str("[[obstacles]]\ncircle = [1.0]\n");
        assert!(bad.is_err());
        let e = toml::from_str::<WorldSpec>(
            "[lead]\npath = [[0.0, 0.0]]\nspeed_profile = [[0.0, 1.0]]\n",
        )
        .unwrap()
        .build()
        .unwrap_err();
        assert!(e.to_string().contains("lead path"), "{e}");
    }
}
