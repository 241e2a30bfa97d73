//! Convex polygons in the plane: the obstacles and free-space regions of Plan A's position
//! constraint (the paper's "Constraints" with IRIS, Deits and Tedrake 2015).
//!
//! Vertices are kept counter-clockwise without repeats. Hulls by Andrew's monotone chain,
//! Minkowski sums as the hull of the pairwise vertex sums (the polygons here have a handful
//! of vertices), intersections with half-planes by clipping, and disjointness by the
//! separating-axis theorem (two convex polygons are disjoint iff an edge normal of one of them
//! separates them).

use nalgebra::Vector2;

/// A half-plane `{p : aᵀp ≤ b}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfPlane {
    pub a: Vector2<f64>,
    pub b: f64,
}

impl HalfPlane {
    /// `aᵀp - b`: negative inside, positive outside (in units of `|a|`).
    pub fn violation(&self, p: &Vector2<f64>) -> f64 {
        self.a.dot(p) - self.b
    }
}

/// A malformed polygon.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolygonError {
    #[error("polygon {field}: {why}")]
    Invalid { field: &'static str, why: String },
}

/// A convex polygon, vertices counter-clockwise. May be degenerate (a point or a segment)
/// when built from degenerate points.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvexPolygon {
    vertices: Vec<Vector2<f64>>,
}

fn cross(o: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    (a - o).perp(&(b - o))
}

impl ConvexPolygon {
    /// The convex hull of `points` (monotone chain). Refuses no points and non-finite ones.
    pub fn hull(points: &[Vector2<f64>]) -> Result<Self, PolygonError> {
        if points.is_empty() {
            return Err(PolygonError::Invalid {
                field: "points",
                why: "none".into(),
            });
        }
        if points.iter().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
            return Err(PolygonError::Invalid {
                field: "points",
                why: "non-finite coordinate".into(),
            });
        }
        let mut pts = points.to_vec();
        pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        pts.dedup();
        if pts.len() <= 2 {
            return Ok(Self { vertices: pts });
        }
        let mut lower: Vec<Vector2<f64>> = Vec::new();
        for p in &pts {
            while lower.len() >= 2
                && cross(&lower[lower.len() - 2], &lower[lower.len() - 1], p) <= 0.0
            {
                lower.pop();
            }
            lower.push(*p);
        }
        let mut upper: Vec<Vector2<f64>> = Vec::new();
        for p in pts.iter().rev() {
            while upper.len() >= 2
                && cross(&upper[upper.len() - 2], &upper[upper.len() - 1], p) <= 0.0
            {
                upper.pop();
            }
            upper.push(*p);
        }
        lower.pop();
        upper.pop();
        lower.extend(upper);
        Ok(Self { vertices: lower })
    }

    /// The axis-aligned rectangle `[x0, x1] × [y0, y1]`.
    pub fn rectangle(x0: f64, y0: f64, x1: f64, y1: f64) -> Result<Self, PolygonError> {
        Self::hull(&[
            Vector2::new(x0, y0),
            Vector2::new(x1, y0),
            Vector2::new(x1, y1),
            Vector2::new(x0, y1),
        ])
    }

    /// A regular `n`-gon about `center` that contains the disc of radius `r` (circumradius
    /// `r / cos(π/n)`): the outer polygonal cover of a car's covering disc.
    pub fn disc_cover(center: Vector2<f64>, r: f64, n: usize) -> Result<Self, PolygonError> {
        if !(r.is_finite() && r >= 0.0) || n < 3 {
            return Err(PolygonError::Invalid {
                field: "disc",
                why: format!("radius {r} / {n} sides"),
            });
        }
        let rc = r / (std::f64::consts::PI / n as f64).cos();
        let pts: Vec<_> = (0..n)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / n as f64;
                center + Vector2::new(rc * t.cos(), rc * t.sin())
            })
            .collect();
        Self::hull(&pts)
    }

    pub fn vertices(&self) -> &[Vector2<f64>] {
        &self.vertices
    }

    /// `P ⊕ Q`, the hull of all vertex sums.
    pub fn minkowski_sum(&self, other: &ConvexPolygon) -> ConvexPolygon {
        let mut pts = Vec::with_capacity(self.vertices.len() * other.vertices.len());
        for p in &self.vertices {
            for q in &other.vertices {
                pts.push(p + q);
            }
        }
        Self::hull(&pts).expect("sums of finite vertices")
    }

    /// `-P` (point reflection), e.g. the footprint seen from the obstacle.
    pub fn reflected(&self) -> ConvexPolygon {
        let pts: Vec<_> = self.vertices.iter().map(|p| -p).collect();
        Self::hull(&pts).expect("finite vertices")
    }

    /// Support `max_{p ∈ P} dᵀp`.
    pub fn support(&self, d: &Vector2<f64>) -> f64 {
        self.vertices
            .iter()
            .map(|p| p.dot(d))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Area (shoelace).
    pub fn area(&self) -> f64 {
        let n = self.vertices.len();
        (0..n)
            .map(|i| self.vertices[i].perp(&self.vertices[(i + 1) % n]))
            .sum::<f64>()
            * 0.5
    }

    /// Whether `p` is inside or on the boundary (within `tol`).
    pub fn contains(&self, p: &Vector2<f64>, tol: f64) -> bool {
        let n = self.vertices.len();
        if n < 3 {
            return self.vertices.iter().any(|v| (v - p).norm() <= tol);
        }
        (0..n).all(|i| {
            let a = self.vertices[i];
            let b = self.vertices[(i + 1) % n];
            let e = b - a;
            e.perp(&(p - a)) >= -tol * e.norm()
        })
    }

    /// `P ∩ {aᵀp ≤ b}` by clipping (Sutherland-Hodgman on one convex polygon). `None` if empty.
    pub fn clip(&self, h: &HalfPlane) -> Option<ConvexPolygon> {
        let n = self.vertices.len();
        let mut out = Vec::with_capacity(n + 1);
        for i in 0..n {
            let p = self.vertices[i];
            let q = self.vertices[(i + 1) % n];
            let (fp, fq) = (h.violation(&p), h.violation(&q));
            if fp <= 0.0 {
                out.push(p);
            }
            if (fp < 0.0 && fq > 0.0) || (fp > 0.0 && fq < 0.0) {
                out.push(p + (q - p) * (fp / (fp - fq)));
            }
        }
        if out.is_empty() {
            None
        } else {
            Self::hull(&out).ok()
        }
    }

    /// `{p : a_iᵀp ≤ b_i ∀i}` clipped from `bounding`; `None` if empty.
    pub fn from_halfplanes(
        bounding: &ConvexPolygon,
        planes: &[HalfPlane],
    ) -> Option<ConvexPolygon> {
        let mut poly = bounding.clone();
        for h in planes {
            poly = poly.clip(h)?;
        }
        Some(poly)
    }

    /// The outward edge half-planes `{aᵀp ≤ b}` (unit normals) of a polygon with area.
    pub fn halfplanes(&self) -> Vec<HalfPlane> {
        let n = self.vertices.len();
        if n < 3 {
            return Vec::new();
        }
        (0..n)
            .map(|i| {
                let p = self.vertices[i];
                let e = self.vertices[(i + 1) % n] - p;
                let a = Vector2::new(e.y, -e.x).normalize();
                HalfPlane { a, b: a.dot(&p) }
            })
            .collect()
    }

    /// Separating-axis test: `true` if the polygons are disjoint with a gap above `tol` along
    /// some edge normal of either (touching counts as not disjoint).
    pub fn disjoint(&self, other: &ConvexPolygon, tol: f64) -> bool {
        let axes = self.axes().into_iter().chain(other.axes());
        for ax in axes {
            let (lo1, hi1) = self.interval(&ax);
            let (lo2, hi2) = other.interval(&ax);
            if lo2 - hi1 > tol || lo1 - hi2 > tol {
                return true;
            }
        }
        false
    }

    fn axes(&self) -> Vec<Vector2<f64>> {
        let n = self.vertices.len();
        let mut out = Vec::new();
        for i in 0..n {
            let e = self.vertices[(i + 1) % n] - self.vertices[i];
            if e.norm() > 0.0 {
                out.push(Vector2::new(e.y, -e.x).normalize());
            }
        }
        out
    }

    fn interval(&self, ax: &Vector2<f64>) -> (f64, f64) {
        self.vertices
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                let v = p.dot(ax);
                (lo.min(v), hi.max(v))
            })
    }

    /// The point of the polygon nearest to `q` and its distance (0 inside).
    pub fn nearest_point(&self, q: &Vector2<f64>) -> (Vector2<f64>, f64) {
        if self.vertices.len() >= 3 && self.contains(q, 0.0) {
            return (*q, 0.0);
        }
        let n = self.vertices.len();
        let mut best = (self.vertices[0], (self.vertices[0] - q).norm());
        for i in 0..n {
            let a = self.vertices[i];
            let b = self.vertices[(i + 1) % n];
            let e = b - a;
            let len2 = e.norm_squared();
            let t = if len2 > 0.0 {
                ((q - a).dot(&e) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let p = a + e * t;
            let d = (p - q).norm();
            if d < best.1 {
                best = (p, d);
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x11a4),
            ..ProptestConfig::default()
        })]
        #[test]
        fn hull_contains_its_points_and_is_ccw(pts in proptest::collection::vec((-10.0..10.0f64, -10.0..10.0f64), 3..30)) {
            let pts: Vec<_> = pts.into_iter().map(|(x, y)| Vector2::new(x, y)).collect();
            let h = ConvexPolygon::hull(&pts).unwrap();
            for p in &pts {
                prop_assert!(h.contains(p, 1e-9));
            }
            if h.vertices().len() >= 3 {
                prop_assert!(h.area() > 0.0);
            }
        }

        #[test]
        fn minkowski_support_adds_and_sat_agrees_with_sampling(
            a in proptest::collection::vec((-3.0..3.0f64, -3.0..3.0f64), 3..8),
            b in proptest::collection::vec((-3.0..3.0f64, -3.0..3.0f64), 3..8),
            shift in (-8.0..8.0f64, -8.0..8.0f64),
            ang in 0.0..std::f64::consts::TAU,
        ) {
            let pa = ConvexPolygon::hull(&a.into_iter().map(|(x, y)| Vector2::new(x, y)).collect::<Vec<_>>()).unwrap();
            let pb = ConvexPolygon::hull(&b.into_iter().map(|(x, y)| Vector2::new(x + shift.0, y + shift.1)).collect::<Vec<_>>()).unwrap();
            let d = Vector2::new(ang.cos(), ang.sin());
            let s = pa.minkowski_sum(&pb);
            prop_assert!((s.support(&d) - pa.support(&d) - pb.support(&d)).abs() < 1e-9);
            // P and Q intersect iff 0 ∈ P ⊕ (-Q).
            let diff = pa.minkowski_sum(&pb.reflected());
            let overlap = diff.contains(&Vector2::zeros(), 0.0);
            if pa.disjoint(&pb, 1e-9) {
                prop_assert!(!overlap);
            }
            if !diff.contains(&Vector2::zeros(), 1e-6) {
                prop_assert!(pa.disjoint(&pb, 0.0));
            }
        }
    }

    #[test]
    fn clipping_and_halfplanes_round_trip() {
        let sq = ConvexPolygon::rectangle(0.0, 0.0, 2.0, 2.0).unwrap();
        let cut = sq
            .clip(&HalfPlane {
                a: Vector2::new(1.0, 1.0),
                b: 2.0,
            })
            .unwrap();
        assert!((cut.area() - 2.0).abs() < 1e-12);
        assert!(sq
            .clip(&HalfPlane {
                a: Vector2::new(1.0, 0.0),
                b: -1.0
            })
            .is_none());
        let back = ConvexPolygon::from_halfplanes(
            &ConvexPolygon::rectangle(-10.0, -10.0, 10.0, 10.0).unwrap(),
            &sq.halfplanes(),
        )
        .unwrap();
        assert!((back.area() - 4.0).abs() < 1e-12);
        let disc = ConvexPolygon::disc_cover(Vector2::zeros(), 1.0, 8).unwrap();
        for k in 0..64 {
            let t = k as f64 * 0.1;
            assert!(disc.contains(&Vector2::new(t.cos(), t.sin()), 1e-12));
        }
        let (p, d) = sq.nearest_point(&Vector2::new(3.0, 1.0));
        assert!((d - 1.0).abs() < 1e-12 && (p - Vector2::new(2.0, 1.0)).norm() < 1e-12);
    }
}
