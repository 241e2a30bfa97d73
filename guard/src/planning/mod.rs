//! Path planners for the experiments: the hybrid A* of Experiment A and the Frenet-frame
//! planner of Experiment B, which produce the reference Plan A tracks.
//!
//! - [`dubins`]: shortest bounded-curvature forward paths (analytic expansion, heuristic).
//! - [`hybrid_astar`]: Dolgov et al. (2008) hybrid A*.
//! - [`frenet`]: Werling et al. (2010) Frenet-frame candidates, replanned each cycle.
//! - [`frenet_reference`]: the Frenet planner as Plan A's reference in the guard pipeline.

pub mod dubins;
pub mod frenet;
pub mod frenet_reference;
pub mod hybrid_astar;

use crate::world::geometry::Pose2;
use crate::world::path::Polyline;

/// How far one path is from another: each point of `a` projected on the polyline `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathComparison {
    pub max_m: f64,
    pub mean_m: f64,
    pub length_a_m: f64,
    pub length_b_m: f64,
}

/// Distances from the points of `a` to the polyline through `b`.
pub fn compare_paths(a: &[Pose2], b: &Polyline) -> Option<PathComparison> {
    let la = Polyline::new(&a.iter().map(|p| [p.x_m, p.y_m]).collect::<Vec<_>>()).ok()?;
    let d: Vec<f64> = a
        .iter()
        .map(|p| b.project(&p.position()).lateral_m.abs())
        .collect();
    Some(PathComparison {
        max_m: d.iter().copied().fold(0.0, f64::max),
        mean_m: d.iter().sum::<f64>() / d.len() as f64,
        length_a_m: la.length_m(),
        length_b_m: b.length_m(),
    })
}
