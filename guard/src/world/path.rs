//! A reference path as a polyline parametrised by arc length: where the lead vehicle drives,
//! what the ego's deviation is measured against, and the Frenet planner's reference line.

use nalgebra::Vector2;

use super::geometry::Pose2;

/// A malformed path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("path {field}: {why}")]
    Invalid { field: &'static str, why: String },
}

/// A polyline with at least two distinct points; consecutive duplicates are dropped.
#[derive(Debug, Clone, PartialEq)]
pub struct Polyline {
    points: Vec<Vector2<f64>>,
    /// Arc length at each point, from 0.
    s_m: Vec<f64>,
}

/// A point's projection on the path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the nearest path point.
    pub s_m: f64,
    /// Signed distance, positive to the left of the direction of travel.
    pub lateral_m: f64,
    /// Path heading at the nearest point.
    pub yaw_rad: f64,
}

impl Polyline {
    pub fn new(points: &[[f64; 2]]) -> Result<Self, PathError> {
        let mut pts: Vec<Vector2<f64>> = Vec::with_capacity(points.len());
        for (i, p) in points.iter().enumerate() {
            if !(p[0].is_finite() && p[1].is_finite()) {
                return Err(PathError::Invalid {
                    field: "points",
                    why: format!("point {i} is not finite"),
                });
            }
            let v = Vector2::new(p[0], p[1]);
            if pts.last().is_none_or(|q| (q - v).norm() > 1e-9) {
                pts.push(v);
            }
        }
        if pts.len() < 2 {
            return Err(PathError::Invalid {
                field: "points",
                why: "fewer than two distinct points".into(),
            });
        }
        let mut s_m = vec![0.0];
        for w in pts.windows(2) {
            s_m.push(s_m.last().unwrap() + (w[1] - w[0]).norm());
        }
        Ok(Self { points: pts, s_m })
    }

    pub fn points(&self) -> &[Vector2<f64>] {
        &self.points
    }

    pub fn length_m(&self) -> f64 {
        *self.s_m.last().unwrap()
    }

    fn segment_at(&self, s_m: f64) -> usize {
        match self.s_m.binary_search_by(|v| v.total_cmp(&s_m)) {
            Ok(i) => i.min(self.points.len() - 2),
            Err(i) => i.saturating_sub(1).min(self.points.len() - 2),
        }
    }

    /// The pose at arc length `s_m`; beyond either end the end segment is extended straight.
    pub fn pose_at(&self, s_m: f64) -> Pose2 {
        let i = self.segment_at(s_m);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let e = b - a;
        let t = (s_m - self.s_m[i]) / e.norm();
        let p = a + e * t;
        Pose2::new(p.x, p.y, e.y.atan2(e.x))
    }

    /// The nearest point of the path to `q` (over all segments; ties go to the first).
    pub fn project(&self, q: &Vector2<f64>) -> Projection {
        let mut best: Option<(f64, Projection)> = None;
        for i in 0..self.points.len() - 1 {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let e = b - a;
            let len = e.norm();
            let t = ((q - a).dot(&e) / (len * len)).clamp(0.0, 1.0);
            let foot = a + e * t;
            let d = (q - foot).norm();
            if best.as_ref().is_none_or(|(bd, _)| d < *bd) {
                let side = e.perp(&(q - a)).signum();
                best = Some((
                    d,
                    Projection {
                        s_m: self.s_m[i] + t * len,
                        lateral_m: if side == 0.0 { 0.0 } else { side * d },
                        yaw_rad: e.y.atan2(e.x),
                    },
                ));
            }
        }
        best.expect("at least one segment").1
    }

    /// Resampled at `step_m` along the arc length (both ends kept).
    pub fn resampled(&self, step_m: f64) -> Vec<Pose2> {
        let n = (self.length_m() / step_m).ceil().max(1.0) as usize;
        (0..=n)
            .map(|k| self.pose_at((k as f64 * step_m).min(self.length_m())))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_length_pose_and_projection() {
        let p = Polyline::new(&[[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [3.0, 10.0]]).unwrap();
        assert_eq!(p.points().len(), 3);
        assert!((p.length_m() - 11.0).abs() < 1e-12);
        let q = p.pose_at(2.5);
        assert!((q.x_m - 1.5).abs() < 1e-12 && (q.y_m - 2.0).abs() < 1e-12);
        let q = p.pose_at(8.0);
        assert!((q.x_m - 3.0).abs() < 1e-12 && (q.y_m - 7.0).abs() < 1e-12);
        assert!((q.yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // Left of the second segment (heading +y) is -x.
        let pr = p.project(&Vector2::new(1.0, 8.0));
        assert!((pr.s_m - 9.0).abs() < 1e-12 && (pr.lateral_m - 2.0).abs() < 1e-12);
        let pr = p.project(&Vector2::new(5.0, 8.0));
        assert!((pr.lateral_m + 2.0).abs() < 1e-12);
        // Extension beyond the end.
        let q = p.pose_at(13.0);
        assert!((q.y_m - 12.0).abs() < 1e-12);
        assert!(Polyline::new(&[[1.0, 1.0], [1.0, 1.0]]).is_err());
        assert!(Polyline::new(&[[1.0, 1.0], [f64::INFINITY, 1.0]]).is_err());
        assert_eq!(p.resampled(0.5).len(), 23);
    }
}
