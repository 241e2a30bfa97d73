//! The maximum-volume inscribed ellipse (MVIE) of a 2D polygon `{p : a_iᵀp ≤ b_i}`, step 2 of
//! IRIS (Deits and Tedrake 2015), as a second-order-cone program.
//!
//! The ellipse is `E = {C u + d : ‖u‖ ≤ 1}` with `C` symmetric positive semidefinite; its area
//! is `π det C`. `E` lies in the half-plane `a_iᵀp ≤ b_i` iff `‖C a_i‖ + a_iᵀd ≤ b_i`. IRIS
//! maximises `log det C`, a semidefinite program; clarabel's PSD cone needs its `sdp` feature
//! and a BLAS/LAPACK backend, which the workspace does not build. In 2D it is not needed: with
//! `C = [[α, β], [β, γ]]`,
//!
//! ```text
//! (α + γ, α - γ, 2β, 2t) ∈ SOC(4)   ⇔   α + γ ≥ 0  and  αγ - β² ≥ t²   ⇔   C ⪰ 0, det C ≥ t²,
//! ```
//!
//! so maximising `t` maximises `√det C`, which has the same maximiser as `log det C`. Each
//! half-plane is one `SOC(3)` cone `(b_i - a_iᵀd, C a_i)`. Variables `[α, β, γ, d_x, d_y, t]`.
//! The polygon must be bounded (the caller adds a bounding box); an unbounded one makes the
//! problem unbounded and is reported as an error.

use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SecondOrderConeT, SolverStatus};
use nalgebra::{Matrix2, Vector2};

use super::polygon::HalfPlane;
use super::zonotope::csc_from_triplets;

/// The ellipse `{C u + d : ‖u‖ ≤ 1}`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipse {
    pub c: Matrix2<f64>,
    pub d: Vector2<f64>,
}

impl Ellipse {
    /// `det C`, the area over `π`.
    pub fn det(&self) -> f64 {
        self.c.determinant()
    }

    pub fn area(&self) -> f64 {
        std::f64::consts::PI * self.det()
    }

    /// `‖C a‖ + aᵀd - b`: `≤ 0` iff the ellipse lies in `{aᵀp ≤ b}`.
    pub fn halfplane_violation(&self, h: &HalfPlane) -> f64 {
        (self.c * h.a).norm() + h.a.dot(&self.d) - h.b
    }
}

/// Why no ellipse was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MvieError {
    #[error("MVIE {field}: {why}")]
    Invalid { field: &'static str, why: String },
    #[error("MVIE solver status {status} (empty or unbounded polygon?)")]
    Solver { status: String },
}

/// The MVIE of `{p : a_iᵀp ≤ b_i}` (module docs). Needs at least three half-planes.
pub fn max_volume_inscribed_ellipse(planes: &[HalfPlane]) -> Result<Ellipse, MvieError> {
    if planes.len() < 3 {
        return Err(MvieError::Invalid {
            field: "planes",
            why: format!("{} half-planes cannot bound a region", planes.len()),
        });
    }
    if planes
        .iter()
        .any(|h| !(h.a.x.is_finite() && h.a.y.is_finite() && h.b.is_finite()) || h.a.norm() == 0.0)
    {
        return Err(MvieError::Invalid {
            field: "planes",
            why: "non-finite or zero normal".into(),
        });
    }
    if !normals_bound_the_plane(planes) {
        return Err(MvieError::Invalid {
            field: "planes",
            why: "the region is unbounded (add a bounding box)".into(),
        });
    }
    // Normalise so all cones are on the same scale.
    let planes: Vec<HalfPlane> = planes
        .iter()
        .map(|h| {
            let n = h.a.norm();
            HalfPlane {
                a: h.a / n,
                b: h.b / n,
            }
        })
        .collect();
    const A: usize = 0;
    const B: usize = 1;
    const G: usize = 2;
    const DX: usize = 3;
    const DY: usize = 4;
    const T: usize = 5;
    let nv = 6;
    let rows = 4 + 3 * planes.len();
    let mut tr: Vec<(usize, usize, f64)> = vec![
        (0, A, -1.0),
        (0, G, -1.0),
        (1, A, -1.0),
        (1, G, 1.0),
        (2, B, -2.0),
        (3, T, -2.0),
    ];
    let mut b = vec![0.0; rows];
    let mut cones = vec![SecondOrderConeT(4)];
    for (i, h) in planes.iter().enumerate() {
        let r = 4 + 3 * i;
        let (p, q) = (h.a.x, h.a.y);
        // s_r = b - p d_x - q d_y
        tr.push((r, DX, p));
        tr.push((r, DY, q));
        b[r] = h.b;
        // s_{r+1} = α p + β q, s_{r+2} = β p + γ q
        tr.push((r + 1, A, -p));
        tr.push((r + 1, B, -q));
        tr.push((r + 2, B, -p));
        tr.push((r + 2, G, -q));
        cones.push(SecondOrderConeT(3));
    }
    let a_mat = csc_from_triplets(rows, nv, &tr);
    let p_mat = clarabel::algebra::CscMatrix::zeros((nv, nv));
    let mut q = vec![0.0; nv];
    q[T] = -1.0;
    // Tight tolerances: the optimum is flat in the centre (an error ε in `t` moves `d` by
    // about √ε), and the default 1e-8 gap leaves the centre off by a few 1e-6.
    let settings = DefaultSettings::<f64> {
        verbose: false,
        tol_gap_abs: 1e-10,
        tol_gap_rel: 1e-10,
        tol_feas: 1e-10,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&p_mat, &q, &a_mat, &b, &cones, settings).map_err(|e| {
        MvieError::Solver {
            status: format!("set-up: {e:?}"),
        }
    })?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let x = &solver.solution.x;
            Ok(Ellipse {
                c: Matrix2::new(x[A], x[B], x[B], x[G]),
                d: Vector2::new(x[DX], x[DY]),
            })
        }
        s => Err(MvieError::Solver {
            status: format!("{s:?}"),
        }),
    }
}

/// `{aᵢᵀp ≤ bᵢ}` is bounded (or empty) iff no direction `v ≠ 0` has `aᵢᵀv ≤ 0` for all `i`,
/// i.e. iff the normals' angles leave no gap of `π` or more.
fn normals_bound_the_plane(planes: &[HalfPlane]) -> bool {
    let mut ang: Vec<f64> = planes.iter().map(|h| h.a.y.atan2(h.a.x)).collect();
    ang.sort_by(f64::total_cmp);
    let n = ang.len();
    (0..n).all(|i| {
        let next = if i + 1 < n {
            ang[i + 1]
        } else {
            ang[0] + std::f64::consts::TAU
        };
        next - ang[i] < std::f64::consts::PI - 1e-12
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hp(x: f64, y: f64, b: f64) -> HalfPlane {
        HalfPlane {
            a: Vector2::new(x, y),
            b,
        }
    }

    fn assert_inside(e: &Ellipse, planes: &[HalfPlane]) {
        for h in planes {
            assert!(e.halfplane_violation(h) <= 1e-7 * h.a.norm(), "{h:?}");
        }
    }

    #[test]
    fn triangle_gives_the_steiner_inellipse() {
        // (0,0), (1,0), (0,1): Steiner inellipse centred at the centroid, area π/(3√3) times
        // the triangle's area 1/2, so det C = 1/(6√3) = 0.096225.
        let planes = [hp(-1.0, 0.0, 0.0), hp(0.0, -1.0, 0.0), hp(1.0, 1.0, 1.0)];
        let e = max_volume_inscribed_ellipse(&planes).unwrap();
        assert!(
            (e.d - Vector2::new(1.0 / 3.0, 1.0 / 3.0)).norm() < 1e-6,
            "{}",
            e.d
        );
        let expect = 1.0 / (6.0 * 3f64.sqrt());
        assert!(
            (e.det() - expect).abs() < 1e-6,
            "det {} vs {expect}",
            e.det()
        );
        assert_inside(&e, &planes);
    }

    #[test]
    fn box_gives_the_axis_ellipse() {
        let planes = [
            hp(1.0, 0.0, 2.0),
            hp(-1.0, 0.0, 2.0),
            hp(0.0, 1.0, 1.0),
            hp(0.0, -1.0, 1.0),
        ];
        let e = max_volume_inscribed_ellipse(&planes).unwrap();
        assert!(
            (e.c - Matrix2::new(2.0, 0.0, 0.0, 1.0)).norm() < 1e-6,
            "{}",
            e.c
        );
        assert!(e.d.norm() < 1e-6);
        assert_inside(&e, &planes);
    }

    #[test]
    fn regular_hexagon_gives_its_incircle() {
        let apothem = 1.5;
        let centre = Vector2::new(3.0, -2.0);
        let planes: Vec<HalfPlane> = (0..6)
            .map(|k| {
                let t = std::f64::consts::PI / 3.0 * k as f64 + 0.2;
                let a = Vector2::new(t.cos(), t.sin());
                HalfPlane {
                    a,
                    b: apothem + a.dot(&centre),
                }
            })
            .collect();
        let e = max_volume_inscribed_ellipse(&planes).unwrap();
        assert!(
            (e.c - Matrix2::identity() * apothem).norm() < 1e-6,
            "{}",
            e.c
        );
        assert!((e.d - centre).norm() < 1e-6);
        assert_inside(&e, &planes);
    }

    #[test]
    fn unbounded_or_degenerate_input_is_an_error() {
        let open = [hp(1.0, 0.0, 1.0), hp(-1.0, 0.0, 1.0), hp(0.0, 1.0, 1.0)];
        assert!(max_volume_inscribed_ellipse(&open).is_err());
        assert!(max_volume_inscribed_ellipse(&open[..2]).is_err());
        let nan = [
            hp(f64::NAN, 0.0, 1.0),
            hp(-1.0, 0.0, 1.0),
            hp(0.0, 1.0, 1.0),
        ];
        assert!(max_volume_inscribed_ellipse(&nan).is_err());
    }
}
