//! Hybrid A* (Dolgov, Thrun, Montemerlo, Diebel 2008, "Practical search techniques in path
//! planning for autonomous driving"), in the structure of PythonRobotics'
//! `PathPlanning/HybridAStar/hybrid_a_star.py`, forward driving only:
//!
//! - **states** are continuous poses; the closed set is a grid of `xy_resolution_m` cells ×
//!   `yaw_resolution_rad` heading bins, one (the cheapest) pose per cell;
//! - **expansion**: from each pose, exact circular arcs of `expansion_length_m` for
//!   `n_steer` steering angles in `[-max_steer, max_steer]` (radius `L / tan δ`, the rear-axle
//!   bicycle of Eq. 1 at steady steering), checked for collision every `motion_step_m`;
//! - **cost** `g`: arc length `+ steer_cost·|δ| + steer_change_cost·|δ − δ_parent|`;
//! - **heuristic** `h = heuristic_weight · max(h_2D, h_Dubins)`: `h_2D` the 8-connected
//!   Dijkstra cost-to-go from the goal on the obstacle grid (holonomic *with* obstacles),
//!   `h_Dubins` the shortest Dubins length (non-holonomic *without* obstacles), Dolgov's two
//!   heuristics; a weight above 1 is weighted A* (faster, not optimal);
//! - **analytic expansion**: at every pop the shortest Dubins path to the goal (Dolgov use
//!   Reeds-Shepp; forward-only driving makes it Dubins) is tried and accepted if collision-free.
//!
//! Collision: the car's outline (a [`Footprint`]) at each checked pose against every obstacle
//! with the signed distance of [`crate::world::geometry`], required above `clearance_m`; a
//! bounding-circle test skips the far obstacles. Reverse gears, Voronoi costs and the
//! smoothing step of Dolgov et al. are not built.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, HashMap};

use nalgebra::Vector2;

use super::dubins::{self, advance, Seg};
use crate::plan_a::polygon::ConvexPolygon;
use crate::world::geometry::{signed_distance_m, Footprint, Pose2};

/// Planner settings (defaults: PythonRobotics' values where it has them).
#[derive(Debug, Clone, PartialEq)]
pub struct HybridAStarConfig {
    pub xy_resolution_m: f64,
    pub yaw_resolution_rad: f64,
    pub motion_step_m: f64,
    pub expansion_length_m: f64,
    pub n_steer: usize,
    pub max_steer_rad: f64,
    pub wheelbase_m: f64,
    pub steer_cost_per_rad: f64,
    pub steer_change_cost_per_rad: f64,
    pub heuristic_weight: f64,
    /// Required signed distance from the outline to every obstacle.
    pub clearance_m: f64,
    /// The search area `[x_min, y_min, x_max, y_max]` for the rear axle.
    pub bounds_m: [f64; 4],
    pub max_expansions: usize,
}

impl Default for HybridAStarConfig {
    fn default() -> Self {
        Self {
            xy_resolution_m: 2.0,
            yaw_resolution_rad: 15f64.to_radians(),
            motion_step_m: 0.1,
            expansion_length_m: 3.0,
            n_steer: 21,
            max_steer_rad: 0.6,
            wheelbase_m: 3.0,
            steer_cost_per_rad: 1.0,
            steer_change_cost_per_rad: 5.0,
            heuristic_weight: 1.5,
            clearance_m: 0.5,
            bounds_m: [-50.0, -50.0, 50.0, 50.0],
            max_expansions: 50_000,
        }
    }
}

/// Why no path came back.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("hybrid A* {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error("hybrid A*: the {which} pose is in collision or out of bounds")]
    BlockedEndpoint { which: &'static str },
    #[error("hybrid A*: no path after {expansions} expansions")]
    NoPath { expansions: usize },
}

/// A planned path.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedPath {
    /// Poses every `motion_step_m` (approximately: arcs and the Dubins tail are sampled at
    /// that step), start and goal included.
    pub poses: Vec<Pose2>,
    pub expansions: usize,
    /// Length of the analytic (Dubins) tail.
    pub analytic_length_m: f64,
}

impl PlannedPath {
    pub fn length_m(&self) -> f64 {
        self.poses
            .windows(2)
            .map(|w| (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m))
            .sum()
    }
}

/// Collision checking of an outline against static obstacles.
pub struct CollisionChecker<'a> {
    obstacles: &'a [ConvexPolygon],
    footprint: &'a Footprint,
    clearance_m: f64,
    /// Circumradius of the outline about the reference point.
    reach_m: f64,
    bounds_m: [f64; 4],
}

impl<'a> CollisionChecker<'a> {
    pub fn new(
        obstacles: &'a [ConvexPolygon],
        footprint: &'a Footprint,
        clearance_m: f64,
        bounds_m: [f64; 4],
    ) -> Self {
        let reach_m = footprint
            .body()
            .vertices()
            .iter()
            .map(|v| v.norm())
            .fold(0.0, f64::max);
        Self {
            obstacles,
            footprint,
            clearance_m,
            reach_m,
            bounds_m,
        }
    }

    /// `true` if the outline at `p` keeps `clearance_m` from every obstacle and the
    /// reference point is inside the bounds.
    pub fn free(&self, p: &Pose2) -> bool {
        let [x0, y0, x1, y1] = self.bounds_m;
        if !(p.x_m >= x0 && p.x_m <= x1 && p.y_m >= y0 && p.y_m <= y1) {
            return false;
        }
        let q = p.position();
        let mut outline = None;
        for o in self.obstacles {
            // Broad phase: the outline lies within `reach` of the reference point.
            if o.nearest_point(&q).1 > self.reach_m + self.clearance_m {
                continue;
            }
            let out = outline.get_or_insert_with(|| self.footprint.at(p));
            if signed_distance_m(out, o) <= self.clearance_m {
                return false;
            }
        }
        true
    }
}

#[derive(Debug, Clone)]
struct Node {
    pose: Pose2,
    steer_rad: f64,
    cost: f64,
    parent: Option<usize>,
    /// The arc from the parent, excluding the parent's pose.
    arc: Vec<Pose2>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Open {
    f: f64,
    node: usize,
}
impl Eq for Open {}
impl Ord for Open {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on f, ties by insertion order.
        o.f.total_cmp(&self.f).then(o.node.cmp(&self.node))
    }
}
impl PartialOrd for Open {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// The holonomic-with-obstacles heuristic: 8-connected Dijkstra from the goal cell over
/// cells whose centre keeps `bubble_m` from every obstacle.
struct GridHeuristic {
    x0: f64,
    y0: f64,
    res: f64,
    nx: usize,
    ny: usize,
    cost_m: Vec<f64>,
}

impl GridHeuristic {
    fn new(
        cfg: &HybridAStarConfig,
        obstacles: &[ConvexPolygon],
        goal: &Pose2,
        bubble_m: f64,
    ) -> Self {
        let [x0, y0, x1, y1] = cfg.bounds_m;
        let res = cfg.xy_resolution_m;
        let nx = ((x1 - x0) / res).ceil() as usize + 1;
        let ny = ((y1 - y0) / res).ceil() as usize + 1;
        let mut blocked = vec![false; nx * ny];
        for iy in 0..ny {
            for ix in 0..nx {
                let c = Vector2::new(x0 + ix as f64 * res, y0 + iy as f64 * res);
                blocked[iy * nx + ix] = obstacles.iter().any(|o| o.nearest_point(&c).1 < bubble_m);
            }
        }
        let mut cost_m = vec![f64::INFINITY; nx * ny];
        let gi = Self::cell(x0, y0, res, nx, ny, goal.x_m, goal.y_m);
        let mut heap = BinaryHeap::new();
        if let Some(g) = gi {
            cost_m[g] = 0.0;
            heap.push(Open { f: 0.0, node: g });
        }
        while let Some(Open { f, node }) = heap.pop() {
            if f > cost_m[node] {
                continue;
            }
            let (ix, iy) = ((node % nx) as i64, (node / nx) as i64);
            for (dx, dy) in [
                (1, 0),
                (-1, 0),
                (0, 1),
                (0, -1),
                (1, 1),
                (1, -1),
                (-1, 1),
                (-1, -1),
            ] {
                let (jx, jy) = (ix + dx, iy + dy);
                if jx < 0 || jy < 0 || jx >= nx as i64 || jy >= ny as i64 {
                    continue;
                }
                let j = jy as usize * nx + jx as usize;
                if blocked[j] {
                    continue;
                }
                let c = f + res * ((dx * dx + dy * dy) as f64).sqrt();
                if c < cost_m[j] {
                    cost_m[j] = c;
                    heap.push(Open { f: c, node: j });
                }
            }
        }
        Self {
            x0,
            y0,
            res,
            nx,
            ny,
            cost_m,
        }
    }

    fn cell(x0: f64, y0: f64, res: f64, nx: usize, ny: usize, x: f64, y: f64) -> Option<usize> {
        let ix = ((x - x0) / res).round();
        let iy = ((y - y0) / res).round();
        (ix >= 0.0 && iy >= 0.0 && (ix as usize) < nx && (iy as usize) < ny)
            .then(|| iy as usize * nx + ix as usize)
    }

    fn at(&self, p: &Pose2) -> f64 {
        Self::cell(self.x0, self.y0, self.res, self.nx, self.ny, p.x_m, p.y_m)
            .map_or(f64::INFINITY, |i| self.cost_m[i])
    }
}

fn validate(cfg: &HybridAStarConfig) -> Result<(), PlanError> {
    let pos = [
        ("xy_resolution_m", cfg.xy_resolution_m),
        ("yaw_resolution_rad", cfg.yaw_resolution_rad),
        ("motion_step_m", cfg.motion_step_m),
        ("expansion_length_m", cfg.expansion_length_m),
        ("max_steer_rad", cfg.max_steer_rad),
        ("wheelbase_m", cfg.wheelbase_m),
        ("heuristic_weight", cfg.heuristic_weight),
    ];
    for (field, v) in pos {
        if !(v.is_finite() && v > 0.0) {
            return Err(PlanError::Invalid {
                field,
                why: format!("{v} not positive"),
            });
        }
    }
    for (field, v) in [
        ("steer_cost_per_rad", cfg.steer_cost_per_rad),
        ("steer_change_cost_per_rad", cfg.steer_change_cost_per_rad),
        ("clearance_m", cfg.clearance_m),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(PlanError::Invalid {
                field,
                why: format!("{v} not non-negative"),
            });
        }
    }
    if cfg.max_steer_rad >= std::f64::consts::FRAC_PI_2 {
        return Err(PlanError::Invalid {
            field: "max_steer_rad",
            why: "must be below π/2".into(),
        });
    }
    if cfg.n_steer < 2 {
        return Err(PlanError::Invalid {
            field: "n_steer",
            why: "at least 2".into(),
        });
    }
    let [x0, y0, x1, y1] = cfg.bounds_m;
    if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite() && x0 < x1 && y0 < y1)
    {
        return Err(PlanError::Invalid {
            field: "bounds_m",
            why: format!("{:?} needs x0 < x1, y0 < y1", cfg.bounds_m),
        });
    }
    Ok(())
}

fn yaw_bin(yaw: f64, res: f64) -> i64 {
    (yaw.rem_euclid(std::f64::consts::TAU) / res).round() as i64
        % (std::f64::consts::TAU / res).round() as i64
}

/// Plan a forward path from `start` to `goal` (rear-axle poses) among `obstacles`.
pub fn plan(
    cfg: &HybridAStarConfig,
    obstacles: &[ConvexPolygon],
    footprint: &Footprint,
    start: &Pose2,
    goal: &Pose2,
) -> Result<PlannedPath, PlanError> {
    validate(cfg)?;
    let check = CollisionChecker::new(obstacles, footprint, cfg.clearance_m, cfg.bounds_m);
    if !check.free(start) {
        return Err(PlanError::BlockedEndpoint { which: "start" });
    }
    if !check.free(goal) {
        return Err(PlanError::BlockedEndpoint { which: "goal" });
    }
    let radius_m = cfg.wheelbase_m / cfg.max_steer_rad.tan();
    // The bubble of the 2D heuristic: the outline's half-width plus the clearance, so that
    // blocked cells are ones the car's centre line cannot cross.
    let half_width_m = footprint
        .body()
        .vertices()
        .iter()
        .map(|v| v.y.abs())
        .fold(0.0, f64::max);
    let grid = GridHeuristic::new(cfg, obstacles, goal, half_width_m + cfg.clearance_m);
    let h = |p: &Pose2| {
        let nonholonomic = dubins::shortest(p, goal, radius_m).map_or(0.0, |d| d.length_m());
        cfg.heuristic_weight * grid.at(p).max(nonholonomic)
    };
    let key = |p: &Pose2| {
        (
            ((p.x_m - cfg.bounds_m[0]) / cfg.xy_resolution_m).round() as i64,
            ((p.y_m - cfg.bounds_m[1]) / cfg.xy_resolution_m).round() as i64,
            yaw_bin(p.yaw_rad, cfg.yaw_resolution_rad),
        )
    };
    let steers: Vec<f64> = (0..cfg.n_steer)
        .map(|i| -cfg.max_steer_rad + 2.0 * cfg.max_steer_rad * i as f64 / (cfg.n_steer - 1) as f64)
        .chain(std::iter::once(0.0))
        .collect();
    let n_sub = (cfg.expansion_length_m / cfg.motion_step_m).ceil() as usize;
    let sub_m = cfg.expansion_length_m / n_sub as f64;

    let mut nodes = vec![Node {
        pose: *start,
        steer_rad: 0.0,
        cost: 0.0,
        parent: None,
        arc: Vec::new(),
    }];
    let mut best: HashMap<(i64, i64, i64), usize> = HashMap::new();
    let mut closed: std::collections::HashSet<(i64, i64, i64)> = Default::default();
    best.insert(key(start), 0);
    let mut open = BinaryHeap::new();
    open.push(Open {
        f: h(start),
        node: 0,
    });
    let mut expansions = 0;
    while let Some(Open { node, .. }) = open.pop() {
        let k = key(&nodes[node].pose);
        if closed.contains(&k) || best.get(&k) != Some(&node) {
            continue;
        }
        closed.insert(k);
        expansions += 1;
        if expansions > cfg.max_expansions {
            break;
        }
        // Analytic expansion: the shortest Dubins path, if free.
        let here = nodes[node].pose;
        if let Some(d) = dubins::shortest(&here, goal, radius_m) {
            let tail = d.sample(cfg.motion_step_m);
            if tail.iter().all(|p| check.free(p)) {
                return Ok(finish(&nodes, node, &tail[1..], expansions, d.length_m()));
            }
        }
        for &steer in &steers {
            let seg = if steer > 0.0 {
                Seg::Left
            } else if steer < 0.0 {
                Seg::Right
            } else {
                Seg::Straight
            };
            let r = if steer == 0.0 {
                f64::INFINITY
            } else {
                cfg.wheelbase_m / steer.abs().tan()
            };
            let mut arc = Vec::with_capacity(n_sub);
            let mut p = here;
            let mut ok = true;
            for _ in 0..n_sub {
                p = advance(&p, seg, r, sub_m);
                if !check.free(&p) {
                    ok = false;
                    break;
                }
                arc.push(p);
            }
            if !ok {
                continue;
            }
            let kk = key(&p);
            if closed.contains(&kk) {
                continue;
            }
            let parent = &nodes[node];
            let cost = parent.cost
                + cfg.expansion_length_m
                + cfg.steer_cost_per_rad * steer.abs()
                + cfg.steer_change_cost_per_rad * (steer - parent.steer_rad).abs();
            if best.get(&kk).is_some_and(|&j| nodes[j].cost <= cost) {
                continue;
            }
            let f = cost + h(&p);
            nodes.push(Node {
                pose: p,
                steer_rad: steer,
                cost,
                parent: Some(node),
                arc,
            });
            let id = nodes.len() - 1;
            best.insert(kk, id);
            open.push(Open { f, node: id });
        }
    }
    Err(PlanError::NoPath { expansions })
}

fn finish(
    nodes: &[Node],
    last: usize,
    tail: &[Pose2],
    expansions: usize,
    analytic_m: f64,
) -> PlannedPath {
    let mut chain = Vec::new();
    let mut i = Some(last);
    while let Some(j) = i {
        chain.push(j);
        i = nodes[j].parent;
    }
    let mut poses = vec![nodes[*chain.last().unwrap()].pose];
    for &j in chain.iter().rev() {
        poses.extend_from_slice(&nodes[j].arc);
    }
    poses.extend_from_slice(tail);
    PlannedPath {
        poses,
        expansions,
        analytic_length_m: analytic_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{exp_a_box, path::Polyline};

    fn exp_a_cfg() -> HybridAStarConfig {
        HybridAStarConfig {
            bounds_m: [-5.0, -30.0, 60.0, 10.0],
            ..HybridAStarConfig::default()
        }
    }

    #[test]
    fn free_space_is_the_dubins_path() {
        let cfg = exp_a_cfg();
        let s = Pose2::new(0.0, 0.0, 0.0);
        let g = Pose2::new(20.0, 0.0, 0.0);
        let p = plan(&cfg, &[], &Footprint::authors_prius(), &s, &g).unwrap();
        assert_eq!(p.expansions, 1);
        assert!((p.length_m() - 20.0).abs() < 1e-9);
        let end = p.poses.last().unwrap();
        assert!((end.x_m - 20.0).abs() < 1e-9 && end.y_m.abs() < 1e-9);
    }

    /// Experiment A: from the authors' start to the end of their path, around their box.
    #[test]
    fn plans_experiment_a_around_the_box() {
        let cfg = exp_a_cfg();
        let obstacles = vec![exp_a_box().polygon().unwrap()];
        let fp = Footprint::authors_prius();
        let start = Pose2::new(3.0, -12.0, 0.0);
        let goal = Pose2::new(45.2747, -13.2241, -0.6896);
        let p = plan(&cfg, &obstacles, &fp, &start, &goal).unwrap();
        let end = p.poses.last().unwrap();
        assert!((end.x_m - goal.x_m).hypot(end.y_m - goal.y_m) < 1e-6);
        // Independent check: outline clearance at every pose, curvature within the limit
        // (heading change over the chord, which is shorter than the arc by θ²/24).
        let kappa_max = cfg.max_steer_rad.tan() / cfg.wheelbase_m;
        for w in p.poses.windows(2) {
            let ds = (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m);
            let dyaw = (w[1].yaw_rad - w[0].yaw_rad + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            if ds > 1e-6 {
                assert!(dyaw.abs() / ds <= kappa_max * (1.0 + 1e-4), "{ds} {dyaw}");
            }
        }
        for q in &p.poses {
            assert!(signed_distance_m(&fp.at(q), &obstacles[0]) > cfg.clearance_m);
        }
        // Like the authors' path it passes the box on its upper (+y) side.
        let line =
            Polyline::new(&p.poses.iter().map(|q| [q.x_m, q.y_m]).collect::<Vec<_>>()).unwrap();
        for x in [22.0, 27.0, 32.0] {
            let s = p.poses.iter().find(|q| q.x_m >= x).unwrap();
            assert!(s.y_m > -10.0, "at x = {x}: y = {}", s.y_m);
        }
        assert!(
            line.length_m() > 43.0 && line.length_m() < 60.0,
            "{}",
            line.length_m()
        );
    }

    #[test]
    fn refuses_bad_input_and_blocked_ends() {
        let obstacles = vec![exp_a_box().polygon().unwrap()];
        let fp = Footprint::authors_prius();
        let mut cfg = exp_a_cfg();
        let e = plan(
            &cfg,
            &obstacles,
            &fp,
            &Pose2::new(25.0, -14.0, 0.0),
            &Pose2::default(),
        );
        assert_eq!(
            e.unwrap_err(),
            PlanError::BlockedEndpoint { which: "start" }
        );
        cfg.max_steer_rad = 2.0;
        let e = plan(
            &cfg,
            &obstacles,
            &fp,
            &Pose2::default(),
            &Pose2::new(5.0, 0.0, 0.0),
        );
        assert!(e.unwrap_err().to_string().contains("max_steer_rad"));
        // A closed wall: no path, within the expansion budget.
        let cfg = HybridAStarConfig {
            bounds_m: [-5.0, -10.0, 30.0, 10.0],
            max_expansions: 3000,
            ..HybridAStarConfig::default()
        };
        let wall = vec![ConvexPolygon::rectangle(10.0, -20.0, 12.0, 20.0).unwrap()];
        let e = plan(
            &cfg,
            &wall,
            &fp,
            &Pose2::default(),
            &Pose2::new(25.0, 0.0, 0.0),
        );
        assert!(matches!(e, Err(PlanError::NoPath { .. })), "{e:?}");
    }
}
