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

/// Read a path CSV: rows `x_m, y_m[, yaw_rad]`, `#` comment lines skipped (the format of
/// `guard/data/exp_a/reference_path.csv`). A missing yaw is taken from the next point.
pub fn read_path_csv(path: &std::path::Path) -> Result<Vec<Pose2>, PathError> {
    let text = std::fs::read_to_string(path).map_err(|e| PathError::Invalid {
        field: "file",
        why: format!("{}: {e}", path.display()),
    })?;
    parse_path_csv(&text)
}

/// [`read_path_csv`] on text.
pub fn parse_path_csv(text: &str) -> Result<Vec<Pose2>, PathError> {
    let mut out: Vec<(f64, f64, Option<f64>)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Result<Vec<f64>, _> = line.split(',').map(|c| c.trim().parse::<f64>()).collect();
        let v = v.map_err(|e| PathError::Invalid {
            field: "row",
            why: format!("line {}: {e}", i + 1),
        })?;
        if !(v.len() == 2 || v.len() == 3) || v.iter().any(|x| !x.is_finite()) {
            return Err(PathError::Invalid {
                field: "row",
                why: format!("line {}: want 2 or 3 finite numbers", i + 1),
            });
        }
        out.push((v[0], v[1], v.get(2).copied()));
    }
    if out.len() < 2 {
        return Err(PathError::Invalid {
            field: "rows",
            why: "fewer than two points".into(),
        });
    }
    let n = out.len();
    Ok((0..n)
        .map(|i| {
            let (x, y, yaw) = out[i];
            let yaw = yaw.unwrap_or_else(|| {
                let (a, b) = if i + 1 < n { (i, i + 1) } else { (i - 1, i) };
                (out[b].1 - out[a].1).atan2(out[b].0 - out[a].0)
            });
            Pose2::new(x, y, yaw)
        })
        .collect())
}

#[cfg(test)]
mod csv_tests {
    use super::*;
    use crate::world::exp_a_box;

    /// The authors' Experiment A path as bundled: 91 points 0.5 m apart, 44.9 m, closest
    /// point 2.43 m from the box (the figures of the data README).
    #[test]
    fn bundled_exp_a_reference_path() {
        let p = read_path_csv(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/exp_a/reference_path.csv"),
        )
        .unwrap();
        assert_eq!(p.len(), 91);
        let line = Polyline::new(&p.iter().map(|q| [q.x_m, q.y_m]).collect::<Vec<_>>()).unwrap();
        assert!((line.length_m() - 44.9).abs() < 0.05, "{}", line.length_m());
        let b = exp_a_box().polygon().unwrap();
        let clear = p
            .iter()
            .map(|q| b.nearest_point(&q.position()).1)
            .fold(f64::INFINITY, f64::min);
        assert!((clear - 2.43).abs() < 0.005, "{clear}");
        assert!(parse_path_csv("1,2\n3,x\n")
            .unwrap_err()
            .to_string()
            .contains("line 2"));
        let two = parse_path_csv("# c\n0,0\n1,1\n").unwrap();
        assert!((two[1].yaw_rad - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }
}
