//! The world of a simulated run (the scenario's `[world]`, [`crate::world`]): stepped on the
//! harness's clock with the plant, measured at every 1 ms sample.
//!
//! What a run reports ([`WorldSummary`]): collision of the ego's outline with an obstacle or
//! the lead (the first time, if any), the minimum signed distance to the obstacles and to the
//! lead (polygon separation, [`crate::world::geometry::signed_distance_m`]), the deviation of
//! the ego's reference point from Plan A's reference path (maximum and RMS over the samples;
//! the distance to the nearest point of the path, searched near the last projection), the
//! overshoot (the largest deviation between the projections of `[world] overshoot_between`),
//! and whether the goal was reached. The ego's pose is the plant's true state (its reference
//! point and heading), the outline `[world] ego_footprint` about it.

use serde::Serialize;

use plant::sim::PlantState;

use crate::plan_a::reference::ReferencePath;
use crate::planning::frenet_reference::LeadObservation;
use crate::world::geometry::Pose2;
use crate::world::{ClearanceLog, World, WorldSpec};

/// Samples kept for the plots: one in this many (of the 1 ms samples).
const KEEP_EVERY: usize = 50;

/// What the world saw of one run (module docs).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorldSummary {
    pub collision: bool,
    pub first_collision_s: Option<f64>,
    /// Minimum signed distance of the ego's outline to the static obstacles, m (negative:
    /// penetration depth).
    pub min_obstacle_clearance_m: Option<f64>,
    pub min_obstacle_clearance_at_s: Option<f64>,
    /// Closest approach of the ego's outline to the lead's, m (signed).
    pub min_lead_distance_m: Option<f64>,
    pub min_lead_distance_at_s: Option<f64>,
    /// Deviation of the reference point from Plan A's reference path, m.
    pub max_deviation_m: Option<f64>,
    pub rms_deviation_m: Option<f64>,
    /// Largest deviation over `[world] overshoot_between`, m.
    pub overshoot_m: Option<f64>,
    pub reached_goal: Option<bool>,
    /// Plan-A cycles whose reference came from the Frenet planner, and those with no
    /// admissible candidate (`[guard.sim.frenet]`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frenet_plans: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frenet_failures: Option<u64>,
}

/// A run's world (module docs).
pub struct Scene {
    world: World,
    spec: WorldSpec,
    pub log: ClearanceLog,
    reference: Option<ReferencePath>,
    last_s_m: Option<f64>,
    overshoot_window_m: Option<(f64, f64)>,
    dev_sum_sq: f64,
    dev_max: f64,
    dev_n: u64,
    overshoot: f64,
    reached: bool,
}

/// What one sample found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleVerdict {
    pub collided: bool,
    pub at_goal: bool,
}

impl Scene {
    /// The world of `spec` (already validated by the set-up), deviations measured against
    /// `reference` (Plan A's path, if any).
    pub fn new(spec: &WorldSpec, reference: Option<ReferencePath>) -> Result<Self, String> {
        let world = spec.build().map_err(|e| e.to_string())?;
        let overshoot_window_m = match (&spec.overshoot_between, &reference) {
            (Some([a, b]), Some(r)) => {
                let sa = r.project(a[0], a[1], None, f64::INFINITY);
                let sb = r.project(b[0], b[1], None, f64::INFINITY);
                Some((sa.min(sb), sa.max(sb)))
            }
            _ => None,
        };
        Ok(Self {
            world,
            spec: spec.clone(),
            log: ClearanceLog::new(KEEP_EVERY),
            reference,
            last_s_m: None,
            overshoot_window_m,
            dev_sum_sq: 0.0,
            dev_max: 0.0,
            dev_n: 0,
            overshoot: 0.0,
            reached: false,
        })
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// Advances the scripted parts from `t_s` by `dt_s`.
    pub fn step(&mut self, t_s: f64, dt_s: f64) {
        self.world.step(t_s, dt_s);
    }

    /// The lead as the ego's sensors see it at `t_s` (exactly: no perception error).
    pub fn lead_observation(&self, t_s: f64) -> Option<LeadObservation> {
        self.world.lead().map(|l| LeadObservation {
            t_s,
            pose: l.pose(),
            v_mps: l.v_mps(),
        })
    }

    /// Measures the world at the ego's true state.
    pub fn observe(&mut self, truth: &PlantState) -> SampleVerdict {
        let t_s = truth.time_ns as f64 * 1e-9;
        let ego = Pose2::new(truth.x_m, truth.y_m, truth.yaw_rad);
        let c = self.log.record(t_s, &self.world, &ego);
        if let Some(r) = &self.reference {
            let s = r.project(truth.x_m, truth.y_m, self.last_s_m, 10.0);
            self.last_s_m = Some(s);
            let (x, y, ..) = r.sample(s);
            let d = (truth.x_m - x).hypot(truth.y_m - y);
            self.dev_sum_sq += d * d;
            self.dev_max = self.dev_max.max(d);
            self.dev_n += 1;
            if let Some((a, b)) = self.overshoot_window_m {
                if (a..=b).contains(&s) {
                    self.overshoot = self.overshoot.max(d);
                }
            }
        }
        let at_goal = self
            .spec
            .goal
            .is_some_and(|g| (truth.x_m - g.x_m).hypot(truth.y_m - g.y_m) <= g.radius_m);
        self.reached |= at_goal;
        SampleVerdict {
            collided: c.collided(),
            at_goal,
        }
    }

    /// Whether a collision ends the run.
    pub fn stops_on_collision(&self) -> bool {
        self.spec.stop_on_collision
    }

    pub fn summary(&self, frenet: Option<(u64, u64)>) -> WorldSummary {
        let has_ref = self.reference.is_some() && self.dev_n > 0;
        WorldSummary {
            collision: self.log.collided(),
            first_collision_s: self.log.first_collision_t_s,
            min_obstacle_clearance_m: self.log.min_obstacle_m,
            min_obstacle_clearance_at_s: self.log.min_obstacle_t_s,
            min_lead_distance_m: self.log.min_lead_m,
            min_lead_distance_at_s: self.log.min_lead_t_s,
            max_deviation_m: has_ref.then_some(self.dev_max),
            rms_deviation_m: has_ref.then(|| (self.dev_sum_sq / self.dev_n as f64).sqrt()),
            overshoot_m: self.overshoot_window_m.map(|_| self.overshoot),
            reached_goal: self.spec.goal.map(|_| self.reached),
            frenet_plans: frenet.map(|f| f.0),
            frenet_failures: frenet.map(|f| f.1),
        }
    }
}
