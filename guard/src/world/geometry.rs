//! Planar rigid-body geometry of the world: poses, car footprints and the signed distance
//! between convex polygons.
//!
//! The signed distance of two convex polygons `P`, `Q` is
//! - the Euclidean distance `min_{p∈P, q∈Q} ‖p − q‖` when they are disjoint; for convex
//!   polygons it is attained between a vertex of one and an edge of the other, so it is the
//!   minimum of the vertex-to-segment distances both ways (exact, no iteration);
//! - minus the penetration depth when they overlap: the shortest translation that separates
//!   them. `P ⊕ (−Q)` has only edge normals of `P` and `Q`, so the depth is the smallest
//!   interval overlap over those normals (the separating-axis theorem, Gottschalk et al. 1996).
//!
//! Disjointness itself is the separating-axis test of [`ConvexPolygon::disjoint`].

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

use crate::plan_a::polygon::{ConvexPolygon, PolygonError};

/// A planar pose: the reference point (the rear axle for the cars here) and the heading.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

impl Pose2 {
    pub fn new(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Self { x_m, y_m, yaw_rad }
    }

    /// `R(yaw) p_body + position`.
    pub fn to_world(&self, p_body: &Vector2<f64>) -> Vector2<f64> {
        let (s, c) = self.yaw_rad.sin_cos();
        Vector2::new(
            self.x_m + c * p_body.x - s * p_body.y,
            self.y_m + s * p_body.x + c * p_body.y,
        )
    }

    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.x_m, self.y_m)
    }
}

/// A convex car outline in the body frame (x forward, y left), relative to the pose's
/// reference point.
#[derive(Debug, Clone, PartialEq)]
pub struct Footprint {
    body: ConvexPolygon,
}

impl Footprint {
    /// The authors' Prius outline relative to the rear axle, used for the ego and for the lead
    /// vehicle (`mpc_robust.py`, `frenet_optimal_trajectory.py`): 4 m by 2 m, 3 m ahead of and
    /// 1 m behind the axle.
    pub fn authors_prius() -> Self {
        Self::from_corners(&[[3.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [3.0, -1.0]])
            .expect("a rectangle")
    }

    /// From body-frame corners; they must span a convex polygon with area, each one a vertex.
    pub fn from_corners(corners_m: &[[f64; 2]]) -> Result<Self, PolygonError> {
        Ok(Self {
            body: convex_from_points("footprint", corners_m)?,
        })
    }

    pub fn body(&self) -> &ConvexPolygon {
        &self.body
    }

    /// The outline placed at `pose`.
    pub fn at(&self, pose: &Pose2) -> ConvexPolygon {
        let pts: Vec<_> = self
            .body
            .vertices()
            .iter()
            .map(|p| pose.to_world(p))
            .collect();
        ConvexPolygon::hull(&pts).expect("finite pose of a finite outline")
    }
}

/// A convex polygon with area from `points`, each a vertex of it: a non-convex or degenerate
/// outline is refused (with `field` named) rather than silently replaced by its hull.
pub fn convex_from_points(
    field: &'static str,
    points: &[[f64; 2]],
) -> Result<ConvexPolygon, PolygonError> {
    let pts: Vec<_> = points.iter().map(|p| Vector2::new(p[0], p[1])).collect();
    let hull = ConvexPolygon::hull(&pts).map_err(|e| PolygonError::Invalid {
        field,
        why: e.to_string(),
    })?;
    if hull.vertices().len() < 3 || hull.area() <= 0.0 {
        return Err(PolygonError::Invalid {
            field,
            why: "no area (fewer than 3 non-collinear points)".into(),
        });
    }
    let mut distinct = pts.clone();
    distinct.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    distinct.dedup();
    if hull.vertices().len() != distinct.len() {
        return Err(PolygonError::Invalid {
            field,
            why: format!(
                "not convex: {} of its {} points are hull vertices (split a non-convex obstacle into convex parts)",
                hull.vertices().len(),
                distinct.len()
            ),
        });
    }
    Ok(hull)
}

/// Distance from `q` to the segment `[a, b]`.
pub fn point_segment_distance_m(q: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    let e = b - a;
    let len2 = e.norm_squared();
    let t = if len2 > 0.0 {
        ((q - a).dot(&e) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + e * t - q).norm()
}

fn edge_normals(p: &ConvexPolygon) -> impl Iterator<Item = Vector2<f64>> + '_ {
    let v = p.vertices();
    let n = v.len();
    (0..n).filter_map(move |i| {
        let e = v[(i + 1) % n] - v[i];
        (e.norm() > 0.0).then(|| Vector2::new(e.y, -e.x).normalize())
    })
}

fn interval(p: &ConvexPolygon, ax: &Vector2<f64>) -> (f64, f64) {
    p.vertices()
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            let d = v.dot(ax);
            (lo.min(d), hi.max(d))
        })
}

/// The separation of two convex polygons with area.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Separation {
    /// Positive: the Euclidean gap. Zero: touching. Negative: minus the penetration depth.
    pub signed_distance_m: f64,
    /// When overlapping: the unit direction in which moving `b` by the depth separates them.
    /// When disjoint: the unit direction from the nearest point of `a` to that of `b`.
    pub direction: Vector2<f64>,
}

/// Signed distance between convex polygons `a` and `b` (see the module docs).
pub fn separation(a: &ConvexPolygon, b: &ConvexPolygon) -> Separation {
    if a.disjoint(b, 0.0) {
        let mut best = (f64::INFINITY, Vector2::new(1.0, 0.0));
        let mut consider = |from: &ConvexPolygon, to: &ConvexPolygon, sign: f64| {
            let tv = to.vertices();
            let n = tv.len();
            for q in from.vertices() {
                for i in 0..n {
                    let (s0, s1) = (tv[i], tv[(i + 1) % n]);
                    let d = point_segment_distance_m(q, &s0, &s1);
                    if d < best.0 {
                        let e = s1 - s0;
                        let len2 = e.norm_squared();
                        let t = if len2 > 0.0 {
                            ((q - s0).dot(&e) / len2).clamp(0.0, 1.0)
                        } else {
                            0.0
                        };
                        let foot = s0 + e * t;
                        // From a's nearest point to b's.
                        let dir = (foot - q) * sign;
                        best = (d, if d > 0.0 { dir / d } else { best.1 });
                    }
                }
            }
        };
        consider(a, b, 1.0);
        consider(b, a, -1.0);
        return Separation {
            signed_distance_m: best.0,
            direction: best.1,
        };
    }
    let mut best = (f64::INFINITY, Vector2::new(1.0, 0.0));
    for ax in edge_normals(a).chain(edge_normals(b)) {
        let (lo1, hi1) = interval(a, &ax);
        let (lo2, hi2) = interval(b, &ax);
        // Push b along +ax (needs hi1 - lo2) or along -ax (needs hi2 - lo1).
        let plus = hi1 - lo2;
        let minus = hi2 - lo1;
        if plus < best.0 {
            best = (plus, ax);
        }
        if minus < best.0 {
            best = (minus, -ax);
        }
    }
    Separation {
        signed_distance_m: -best.0.max(0.0),
        direction: best.1,
    }
}

/// [`separation`]'s signed distance alone.
pub fn signed_distance_m(a: &ConvexPolygon, b: &ConvexPolygon) -> f64 {
    separation(a, b).signed_distance_m
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::{FRAC_PI_4, SQRT_2};

    fn square(cx: f64, cy: f64, half: f64) -> ConvexPolygon {
        ConvexPolygon::rectangle(cx - half, cy - half, cx + half, cy + half).unwrap()
    }

    #[test]
    fn box_distances_match_closed_forms() {
        let a = square(0.0, 0.0, 1.0);
        // Face to face: gap 3 - 2 = 1.
        assert!((signed_distance_m(&a, &square(3.0, 0.0, 1.0)) - 1.0).abs() < 1e-12);
        // Corner to corner: hypot(3 - 2, 4 - 2).
        let d = signed_distance_m(&a, &square(3.0, 4.0, 1.0));
        assert!((d - (1.0f64 + 4.0).sqrt()).abs() < 1e-12);
        // Overlap by 0.5 along x: depth 0.5.
        let s = separation(&a, &square(1.5, 0.0, 1.0));
        assert!((s.signed_distance_m + 0.5).abs() < 1e-12);
        assert!((s.direction - Vector2::new(1.0, 0.0)).norm() < 1e-12);
        // Touching.
        assert!(signed_distance_m(&a, &square(2.0, 0.0, 1.0)).abs() < 1e-12);
        // A square turned 45° about (4, 0), its corner pointing at a's face x = 1:
        // gap 4 - 1 - half * √2.
        let turned = Footprint::from_corners(&[[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
            .unwrap()
            .at(&Pose2::new(4.0, 0.0, FRAC_PI_4));
        let d = signed_distance_m(&a, &turned);
        assert!((d - (3.0 - SQRT_2)).abs() < 1e-12, "{d}");
    }

    #[test]
    fn footprint_placement_and_validation() {
        let f = Footprint::authors_prius();
        let at = f.at(&Pose2::new(10.0, -2.0, std::f64::consts::FRAC_PI_2));
        // Heading +y: the front (3 m ahead) is at y = 1, the rear at y = -3, width along x.
        assert!((at.support(&Vector2::new(0.0, 1.0)) - 1.0).abs() < 1e-12);
        assert!((at.support(&Vector2::new(0.0, -1.0)) - 3.0).abs() < 1e-12);
        assert!((at.support(&Vector2::new(1.0, 0.0)) - 11.0).abs() < 1e-12);
        assert!((at.area() - 8.0).abs() < 1e-12);
        let err =
            Footprint::from_corners(&[[0.0, 0.0], [2.0, 0.0], [1.0, 0.2], [2.0, 2.0], [0.0, 2.0]])
                .unwrap_err();
        assert!(err.to_string().contains("not convex"), "{err}");
        assert!(Footprint::from_corners(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_err());
        assert!(Footprint::from_corners(&[[0.0, 0.0], [1.0, f64::NAN], [2.0, 2.0]]).is_err());
    }

    fn boundary_samples(p: &ConvexPolygon, per_edge: usize) -> Vec<Vector2<f64>> {
        let v = p.vertices();
        let n = v.len();
        let mut out = Vec::new();
        for i in 0..n {
            for k in 0..per_edge {
                let t = k as f64 / per_edge as f64;
                out.push(v[i] + (v[(i + 1) % n] - v[i]) * t);
            }
        }
        out
    }

    fn translated(p: &ConvexPolygon, d: Vector2<f64>) -> ConvexPolygon {
        let pts: Vec<_> = p.vertices().iter().map(|v| v + d).collect();
        ConvexPolygon::hull(&pts).unwrap()
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x3a7d),
            cases: 128,
            ..ProptestConfig::default()
        })]
        /// Disjoint: the distance is a lower bound of every boundary pair and within the
        /// sampling step of the best sampled pair. Overlapping: moving `b` by the depth along
        /// the direction separates them, no direction separates them with 0.98 of the depth.
        #[test]
        fn signed_distance_agrees_with_sampling(
            a in proptest::collection::vec((-3.0..3.0f64, -3.0..3.0f64), 3..7),
            b in proptest::collection::vec((-3.0..3.0f64, -3.0..3.0f64), 3..7),
            shift in (-7.0..7.0f64, -7.0..7.0f64),
        ) {
            let pa = ConvexPolygon::hull(&a.into_iter().map(|(x, y)| Vector2::new(x, y)).collect::<Vec<_>>()).unwrap();
            let pb = ConvexPolygon::hull(&b.into_iter().map(|(x, y)| Vector2::new(x + shift.0, y + shift.1)).collect::<Vec<_>>()).unwrap();
            prop_assume!(pa.vertices().len() >= 3 && pb.vertices().len() >= 3);
            prop_assume!(pa.area() > 1e-3 && pb.area() > 1e-3);
            let s = separation(&pa, &pb);
            if s.signed_distance_m > 0.0 {
                let (sa, sb) = (boundary_samples(&pa, 200), boundary_samples(&pb, 200));
                let mut best = f64::INFINITY;
                for p in &sa {
                    for q in &sb {
                        best = best.min((p - q).norm());
                    }
                }
                prop_assert!(s.signed_distance_m <= best + 1e-9);
                // The longest edge here is below 6√2: samples every 0.043 m.
                prop_assert!(best - s.signed_distance_m < 0.05, "{} vs {}", s.signed_distance_m, best);
                prop_assert!(pa.disjoint(&pb, 0.0));
            } else {
                let depth = -s.signed_distance_m;
                prop_assert!(translated(&pb, s.direction * (depth + 1e-6)).disjoint(&pa, 0.0));
                for k in 0..32 {
                    let t = std::f64::consts::TAU * k as f64 / 32.0;
                    let d = Vector2::new(t.cos(), t.sin());
                    prop_assert!(!translated(&pb, d * (0.98 * depth)).disjoint(&pa, 1e-9));
                }
            }
        }
    }
}
