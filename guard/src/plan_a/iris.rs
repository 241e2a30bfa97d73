//! IRIS in 2D (Deits and Tedrake 2015, "Computing large convex regions of obstacle-free space
//! through semidefinite programming"): the convex free region of Plan A's position constraint,
//! seeded at the predicted position after the delay (paper, "Constraints").
//!
//! Alternate until the ellipse stops growing:
//!
//! 1. **Separating hyperplanes** from the current ellipse `E = {C u + d}`: map every obstacle
//!    by `y = C⁻¹(x - d)` (the ellipse becomes the unit disc), take the obstacles in order of
//!    their nearest mapped vertex; for each one not yet excluded, the point `y*` of its mapped
//!    polygon nearest the origin gives `x* = C y* + d` and the plane `aᵀx ≤ aᵀx*` with
//!    `a ∝ C⁻ᵀC⁻¹(x* - d)` (tangent to the grown ellipse through `x*`); every obstacle entirely
//!    beyond that plane is then excluded (rdeits/iris-distro `separating_hyperplanes`).
//! 2. **MVIE** of the bounding box and those planes ([`super::mvie`], an SOCP).
//! 3. Stop when `det C` grows by less than the relative tolerance, or at the iteration limit.
//!
//! The ellipse of one iteration lies in the next region (every plane is tangent to a scaled
//! copy of it), so the area never decreases (tested). With `require_containment` (the advice
//! drake's `IrisOptions` relays from the paper) a region that no longer contains the seed is
//! rejected and the previous one returned. A seed inside an (inflated) obstacle is an error:
//! there is no free region to grow.
//!
//! Obstacles are inflated before IRIS ([`inflate`]): the reference point must keep the car's
//! footprint `F` and the tube's position projection `Z_xy` clear of an obstacle `O`, i.e. stay
//! out of `O ⊕ (-F) ⊕ (-Z_xy)`.

use nalgebra::{Matrix2, Vector2};

use super::mvie::{max_volume_inscribed_ellipse, Ellipse, MvieError};
use super::polygon::{ConvexPolygon, HalfPlane};

/// Settings of IRIS.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IrisOptions {
    /// Radius of the initial disc at the seed (iris-distro: 1e-4 in its units).
    pub initial_radius_m: f64,
    /// Stop when `det C` grows by less than this fraction (iris-distro: 2e-2).
    pub relative_tolerance: f64,
    pub max_iterations: usize,
    /// Reject a region that does not contain the seed (keep the previous one).
    pub require_containment: bool,
}

impl Default for IrisOptions {
    fn default() -> Self {
        Self {
            initial_radius_m: 1e-4,
            relative_tolerance: 2e-2,
            max_iterations: 100,
            require_containment: true,
        }
    }
}

/// A free region: `{p : aᵢᵀp ≤ bᵢ}` (the bounding box's planes first), its MVIE and the
/// ellipse area after every iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct IrisRegion {
    pub planes: Vec<HalfPlane>,
    pub ellipse: Ellipse,
    pub area_history_m2: Vec<f64>,
    pub iterations: usize,
}

impl IrisRegion {
    pub fn contains(&self, p: &Vector2<f64>, tol: f64) -> bool {
        self.planes
            .iter()
            .all(|h| h.violation(p) <= tol * h.a.norm())
    }
}

/// Why no region was grown.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IrisError {
    #[error("IRIS {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error("IRIS seed ({x}, {y}) is inside obstacle {index}")]
    SeedInObstacle { x: f64, y: f64, index: usize },
    #[error(transparent)]
    Mvie(#[from] MvieError),
}

/// `O ⊕ (-F_1) ⊕ … ⊕ (-F_k)` for each obstacle: the set the reference point must avoid so
/// that no `F_j` (footprint about the reference point, tube projection) touches `O`.
pub fn inflate(obstacles: &[ConvexPolygon], by: &[&ConvexPolygon]) -> Vec<ConvexPolygon> {
    obstacles
        .iter()
        .map(|o| {
            by.iter()
                .fold(o.clone(), |acc, f| acc.minkowski_sum(&f.reflected()))
        })
        .collect()
}

/// The separating planes of step 1 for the ellipse `e` (module docs).
pub fn separating_hyperplanes(
    obstacles: &[ConvexPolygon],
    e: &Ellipse,
) -> Result<Vec<HalfPlane>, IrisError> {
    let c_inv = e.c.try_inverse().ok_or(IrisError::Invalid {
        field: "ellipse",
        why: "singular".into(),
    })?;
    let mapped: Vec<ConvexPolygon> = obstacles
        .iter()
        .map(|o| {
            let pts: Vec<_> = o.vertices().iter().map(|v| c_inv * (v - e.d)).collect();
            ConvexPolygon::hull(&pts).expect("finite mapped vertices")
        })
        .collect();
    let mut order: Vec<(usize, f64)> = mapped
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let nearest = m
                .vertices()
                .iter()
                .map(|v| v.norm())
                .fold(f64::INFINITY, f64::min);
            (i, nearest)
        })
        .collect();
    order.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut excluded = vec![false; obstacles.len()];
    let mut planes = Vec::new();
    let c_inv2: Matrix2<f64> = c_inv.transpose() * c_inv;
    for &(i, _) in &order {
        if excluded[i] {
            continue;
        }
        let (y_star, dist) = mapped[i].nearest_point(&Vector2::zeros());
        if dist <= 0.0 {
            return Err(IrisError::SeedInObstacle {
                x: e.d.x,
                y: e.d.y,
                index: i,
            });
        }
        let x_star = e.c * y_star + e.d;
        let a = c_inv2 * (x_star - e.d);
        let a = a / a.norm();
        let plane = HalfPlane {
            a,
            b: a.dot(&x_star),
        };
        for (k, o) in obstacles.iter().enumerate() {
            if !excluded[k] && o.vertices().iter().all(|v| plane.violation(v) >= -1e-12) {
                excluded[k] = true;
            }
        }
        planes.push(plane);
    }
    Ok(planes)
}

/// Grow a free region around `seed` among convex `obstacles` (already inflated) inside
/// `bounds` (a convex polygon with area, e.g. a box around the horizon's reach).
pub fn grow_region(
    seed: Vector2<f64>,
    obstacles: &[ConvexPolygon],
    bounds: &ConvexPolygon,
    opts: &IrisOptions,
) -> Result<IrisRegion, IrisError> {
    if !(seed.x.is_finite() && seed.y.is_finite()) {
        return Err(IrisError::Invalid {
            field: "seed",
            why: "non-finite".into(),
        });
    }
    if !(opts.initial_radius_m > 0.0 && opts.relative_tolerance > 0.0 && opts.max_iterations > 0) {
        return Err(IrisError::Invalid {
            field: "options",
            why: "initial radius, tolerance and iterations must be > 0".into(),
        });
    }
    let bound_planes = bounds.halfplanes();
    if bound_planes.len() < 3 || !bounds.contains(&seed, 0.0) {
        return Err(IrisError::Invalid {
            field: "bounds",
            why: "must be a polygon with area containing the seed".into(),
        });
    }
    for (i, o) in obstacles.iter().enumerate() {
        if o.vertices().len() >= 3 && o.contains(&seed, 0.0) {
            return Err(IrisError::SeedInObstacle {
                x: seed.x,
                y: seed.y,
                index: i,
            });
        }
    }
    let mut ellipse = Ellipse {
        c: Matrix2::identity() * opts.initial_radius_m,
        d: seed,
    };
    let mut best: Option<IrisRegion> = None;
    let mut history = Vec::new();
    for it in 1..=opts.max_iterations {
        let mut planes = bound_planes.clone();
        planes.extend(separating_hyperplanes(obstacles, &ellipse)?);
        let next = max_volume_inscribed_ellipse(&planes)?;
        let region_ok =
            !opts.require_containment || planes.iter().all(|h| h.violation(&seed) <= 1e-9);
        if !region_ok {
            break;
        }
        let det_old = ellipse.det();
        history.push(next.area());
        let grew = (next.det() - det_old) / det_old.max(f64::MIN_POSITIVE);
        best = Some(IrisRegion {
            planes,
            ellipse: next,
            area_history_m2: history.clone(),
            iterations: it,
        });
        ellipse = next;
        if grew < opts.relative_tolerance {
            break;
        }
    }
    best.ok_or(IrisError::Invalid {
        field: "seed",
        why: "the first region does not contain the seed".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_obstacles(rng: &mut ChaCha8Rng, n: usize) -> Vec<ConvexPolygon> {
        (0..n)
            .map(|_| {
                let c = Vector2::new(rng.random_range(-18.0..18.0), rng.random_range(-18.0..18.0));
                let pts: Vec<_> = (0..5)
                    .map(|_| {
                        c + Vector2::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0))
                    })
                    .collect();
                ConvexPolygon::hull(&pts).unwrap()
            })
            .collect()
    }

    #[test]
    fn regions_contain_the_seed_avoid_every_obstacle_and_grow() {
        let bounds = ConvexPolygon::rectangle(-20.0, -20.0, 20.0, 20.0).unwrap();
        let big = ConvexPolygon::rectangle(-100.0, -100.0, 100.0, 100.0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut regions = 0;
        let mut total_iterations = 0;
        for _ in 0..40 {
            let obstacles = random_obstacles(&mut rng, 12);
            let seed = Vector2::new(rng.random_range(-15.0..15.0), rng.random_range(-15.0..15.0));
            let r = match grow_region(seed, &obstacles, &bounds, &IrisOptions::default()) {
                Ok(r) => r,
                Err(IrisError::SeedInObstacle { .. }) => {
                    assert!(obstacles.iter().any(|o| o.contains(&seed, 0.0)));
                    continue;
                }
                Err(e) => panic!("{e}"),
            };
            regions += 1;
            total_iterations += r.iterations;
            assert!(r.contains(&seed, 1e-9), "seed outside its region");
            // Independent check: the region's polygon (clipped) is disjoint from every
            // obstacle by the separating-axis test.
            let poly = ConvexPolygon::from_halfplanes(&big, &r.planes).unwrap();
            for o in &obstacles {
                assert!(poly.disjoint(o, -1e-9), "region touches an obstacle");
            }
            // The ellipse is inside the region, and its area never decreased.
            for h in &r.planes {
                assert!(r.ellipse.halfplane_violation(h) <= 1e-6);
            }
            for w in r.area_history_m2.windows(2) {
                assert!(
                    w[1] >= w[0] * (1.0 - 1e-6),
                    "area fell {} -> {}",
                    w[0],
                    w[1]
                );
            }
            assert!(r.iterations < IrisOptions::default().max_iterations);
        }
        assert!(regions >= 30, "only {regions} of 40 seeds were free");
        eprintln!(
            "{regions} regions, mean {:.1} iterations",
            total_iterations as f64 / regions as f64
        );
    }

    #[test]
    fn authors_static_scene_region_excludes_the_inflated_box() {
        // Experiment A's obstacle [22, 32] x [-18, -10], the car at (12.2, -10.3) on the
        // authors' path, a 1.5 m covering disc and a 0.2 m tube projection.
        let obstacle = ConvexPolygon::rectangle(22.0, -18.0, 32.0, -10.0).unwrap();
        let car = ConvexPolygon::disc_cover(Vector2::zeros(), 1.5, 16).unwrap();
        let tube = ConvexPolygon::rectangle(-0.2, -0.2, 0.2, 0.2).unwrap();
        let inflated = inflate(std::slice::from_ref(&obstacle), &[&car, &tube]);
        assert!(inflated[0].support(&Vector2::new(-1.0, 0.0)) >= -22.0 + 1.7 - 1e-9);
        let seed = Vector2::new(12.2, -10.3);
        let bounds = ConvexPolygon::rectangle(-8.0, -30.0, 52.0, 10.0).unwrap();
        let r = grow_region(seed, &inflated, &bounds, &IrisOptions::default()).unwrap();
        let poly = ConvexPolygon::from_halfplanes(&bounds, &r.planes).unwrap();
        assert!(poly.disjoint(&inflated[0], -1e-9));
        assert!(r.contains(&seed, 1e-9));
        eprintln!(
            "Exp A region: area {:.1} m2, ellipse {:.1} m2, {} iterations",
            poly.area(),
            r.ellipse.area(),
            r.iterations
        );
    }

    #[test]
    fn seed_in_an_obstacle_is_refused() {
        let o = ConvexPolygon::rectangle(0.0, 0.0, 1.0, 1.0).unwrap();
        let bounds = ConvexPolygon::rectangle(-5.0, -5.0, 5.0, 5.0).unwrap();
        let e = grow_region(
            Vector2::new(0.5, 0.5),
            &[o],
            &bounds,
            &IrisOptions::default(),
        )
        .unwrap_err();
        assert!(
            matches!(e, IrisError::SeedInObstacle { index: 0, .. }),
            "{e}"
        );
    }
}
