//! Zonotopes `Z = <c, G> = {c + G ξ : ‖ξ‖_∞ ≤ 1}`: the set representation of Plan A's tube.
//!
//! The tube MPC (paper, Eq. 2-3 and Theorem 1) needs Minkowski sums of linear images of the
//! disturbance set, `⊕_j A_K^j W`, and the support function of the result for every
//! constraint tightening (`X ⊖ Z`, `U ⊖ K Z`). With `W` a zonotope every one of those is a
//! matrix operation and nothing needs a vertex or facet enumeration:
//!
//! - support function `h_Z(d) = dᵀc + ‖Gᵀd‖₁`,
//! - linear map `M Z = <M c, M G>`,
//! - Minkowski sum `<c₁, G₁> ⊕ <c₂, G₂> = <c₁ + c₂, [G₁ G₂]>`,
//! - scaling about the origin `λ Z = <λ c, λ G>`.
//!
//! Membership is a small LP ([`Zonotope::contains`], clarabel); the 2D case also has its
//! polygon vertices in closed form ([`Zonotope::vertices_2d`]), which the free-space regions
//! (IRIS) use to inflate obstacles by the tube's projection.

// Matrix code: index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};
use nalgebra::{DMatrix, DVector, Vector2};

/// A malformed zonotope or an operation between incompatible ones.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ZonotopeError {
    #[error("zonotope {field}: {why}")]
    Invalid { field: &'static str, why: String },
}

fn invalid(field: &'static str, why: impl Into<String>) -> ZonotopeError {
    ZonotopeError::Invalid {
        field,
        why: why.into(),
    }
}

/// `<c, G>`: centre `c ∈ R^n` and generator matrix `G ∈ R^{n×m}` (one generator a column).
#[derive(Debug, Clone, PartialEq)]
pub struct Zonotope {
    center: DVector<f64>,
    generators: DMatrix<f64>,
}

impl Zonotope {
    /// A zonotope from its centre and generators. Refuses a dimension mismatch and
    /// non-finite entries.
    pub fn new(center: DVector<f64>, generators: DMatrix<f64>) -> Result<Self, ZonotopeError> {
        if center.is_empty() {
            return Err(invalid("center", "dimension 0"));
        }
        if generators.nrows() != center.len() {
            return Err(invalid(
                "generators",
                format!(
                    "{} rows for a centre of dimension {}",
                    generators.nrows(),
                    center.len()
                ),
            ));
        }
        if center.iter().any(|v| !v.is_finite()) {
            return Err(invalid("center", "non-finite entry"));
        }
        if generators.iter().any(|v| !v.is_finite()) {
            return Err(invalid("generators", "non-finite entry"));
        }
        Ok(Self { center, generators })
    }

    /// The axis-aligned box `center ± half_widths` (one generator per axis).
    pub fn from_box(center: &[f64], half_widths: &[f64]) -> Result<Self, ZonotopeError> {
        if center.len() != half_widths.len() {
            return Err(invalid(
                "half_widths",
                format!(
                    "{} entries for {} centre entries",
                    half_widths.len(),
                    center.len()
                ),
            ));
        }
        if let Some(h) = half_widths.iter().find(|h| h.is_nan() || **h < 0.0) {
            return Err(invalid("half_widths", format!("{h} is not >= 0")));
        }
        Self::new(
            DVector::from_column_slice(center),
            DMatrix::from_diagonal(&DVector::from_column_slice(half_widths)),
        )
    }

    /// The single point `{c}` (no generators).
    pub fn point(center: DVector<f64>) -> Result<Self, ZonotopeError> {
        let n = center.len();
        Self::new(center, DMatrix::zeros(n, 0))
    }

    /// Dimension `n`.
    pub fn dim(&self) -> usize {
        self.center.len()
    }

    /// Number of generators `m`.
    pub fn n_generators(&self) -> usize {
        self.generators.ncols()
    }

    pub fn center(&self) -> &DVector<f64> {
        &self.center
    }

    pub fn generators(&self) -> &DMatrix<f64> {
        &self.generators
    }

    /// Support function `h_Z(d) = max_{z ∈ Z} dᵀz = dᵀc + ‖Gᵀd‖₁`.
    ///
    /// Panics if `d` has the wrong dimension (a programming error, not input).
    pub fn support(&self, d: &DVector<f64>) -> f64 {
        assert_eq!(d.len(), self.dim(), "support direction dimension");
        let mut h = self.center.dot(d);
        for j in 0..self.generators.ncols() {
            h += self.generators.column(j).dot(d).abs();
        }
        h
    }

    /// Support in the direction of the unit axis `±e_axis` (`sign` = +1 or -1): the interval
    /// hull's upper or (negated) lower bound.
    pub fn support_axis(&self, axis: usize, sign: f64) -> f64 {
        sign * self.center[axis]
            + self
                .generators
                .row(axis)
                .iter()
                .map(|g| g.abs())
                .sum::<f64>()
    }

    /// Half-widths of the interval hull about the centre: `Σ_j |G_ij|` per axis.
    pub fn interval_half_widths(&self) -> DVector<f64> {
        DVector::from_iterator(
            self.dim(),
            (0..self.dim()).map(|i| self.generators.row(i).iter().map(|g| g.abs()).sum()),
        )
    }

    /// Linear image `M Z = <M c, M G>`.
    pub fn linear_map(&self, m: &DMatrix<f64>) -> Result<Self, ZonotopeError> {
        if m.ncols() != self.dim() {
            return Err(invalid(
                "map",
                format!("{} columns for dimension {}", m.ncols(), self.dim()),
            ));
        }
        Self::new(m * &self.center, m * &self.generators)
    }

    /// Minkowski sum `Z ⊕ Y = <c_Z + c_Y, [G_Z G_Y]>`.
    pub fn minkowski_sum(&self, other: &Zonotope) -> Result<Self, ZonotopeError> {
        if other.dim() != self.dim() {
            return Err(invalid(
                "minkowski_sum",
                format!("dimension {} + {}", self.dim(), other.dim()),
            ));
        }
        let m1 = self.n_generators();
        let mut g = DMatrix::zeros(self.dim(), m1 + other.n_generators());
        g.columns_mut(0, m1).copy_from(&self.generators);
        g.columns_mut(m1, other.n_generators())
            .copy_from(&other.generators);
        Self::new(&self.center + &other.center, g)
    }

    /// `λ Z = <λ c, λ G>` (scaling about the origin, as in Rakovic's `(1-α)^-1 F_s`).
    pub fn scale(&self, lambda: f64) -> Self {
        Self {
            center: &self.center * lambda,
            generators: &self.generators * lambda,
        }
    }

    /// The first `rows` coordinates (`[I 0] Z`), e.g. the `(p_x, p_y)` projection of the tube.
    pub fn project(&self, rows: usize) -> Result<Self, ZonotopeError> {
        if rows == 0 || rows > self.dim() {
            return Err(invalid("project", format!("{rows} of {} rows", self.dim())));
        }
        Self::new(
            self.center.rows(0, rows).into_owned(),
            self.generators.rows(0, rows).into_owned(),
        )
    }

    /// Drop generators whose norm is at most `tol` (they change no support value by more than
    /// `tol ‖d‖`); keeps the representation small after many Minkowski sums.
    pub fn drop_small_generators(&self, tol: f64) -> Self {
        let keep: Vec<usize> = (0..self.n_generators())
            .filter(|&j| self.generators.column(j).norm() > tol)
            .collect();
        let mut g = DMatrix::zeros(self.dim(), keep.len());
        for (k, &j) in keep.iter().enumerate() {
            g.set_column(k, &self.generators.column(j));
        }
        Self {
            center: self.center.clone(),
            generators: g,
        }
    }

    /// The facets `{w : F w ≤ g}` of a parallelotope (square, invertible `G`): with
    /// `ξ = G⁻¹ (w - c)`, the rows `±G⁻¹` and offsets `1 ± (G⁻¹c)_i`. `None` if `G` is not
    /// square or is singular. Rakovic's Algorithm 1 needs `W` in this form.
    pub fn parallelotope_facets(&self) -> Option<(DMatrix<f64>, DVector<f64>)> {
        let n = self.dim();
        if self.n_generators() != n {
            return None;
        }
        let inv = self.generators.clone().try_inverse()?;
        let ic = &inv * &self.center;
        let mut f = DMatrix::zeros(2 * n, n);
        let mut g = DVector::zeros(2 * n);
        for i in 0..n {
            f.set_row(2 * i, &inv.row(i));
            f.set_row(2 * i + 1, &(-inv.row(i)));
            g[2 * i] = 1.0 + ic[i];
            g[2 * i + 1] = 1.0 - ic[i];
        }
        Some((f, g))
    }

    /// Vertices of a 2D zonotope, counter-clockwise, by the closed form: with every generator
    /// turned into the upper half-plane and sorted by angle, start at `c - Σ g_i` and walk
    /// `+2 g_i` in order, then `-2 g_i` in order. Zero generators are skipped; parallel ones
    /// give collinear points, which are kept (they do not change the polygon).
    pub fn vertices_2d(&self) -> Result<Vec<Vector2<f64>>, ZonotopeError> {
        if self.dim() != 2 {
            return Err(invalid("vertices_2d", format!("dimension {}", self.dim())));
        }
        let mut gens: Vec<Vector2<f64>> = (0..self.n_generators())
            .map(|j| Vector2::new(self.generators[(0, j)], self.generators[(1, j)]))
            .filter(|g| g.norm() > 0.0)
            .map(|g| {
                if g.y < 0.0 || (g.y == 0.0 && g.x < 0.0) {
                    -g
                } else {
                    g
                }
            })
            .collect();
        let c = Vector2::new(self.center[0], self.center[1]);
        if gens.is_empty() {
            return Ok(vec![c]);
        }
        gens.sort_by(|a, b| a.y.atan2(a.x).total_cmp(&b.y.atan2(b.x)));
        let mut p = c - gens.iter().sum::<Vector2<f64>>();
        let mut out = Vec::with_capacity(2 * gens.len());
        for g in &gens {
            p += 2.0 * g;
            out.push(p);
        }
        for g in &gens {
            p -= 2.0 * g;
            out.push(p);
        }
        Ok(out)
    }

    /// Whether `x ∈ Z` up to `tol` (in the `ξ` scale): the LP
    /// `min t  s.t.  G ξ = x - c,  -t ≤ ξ_j ≤ t`, solved by clarabel; member iff `t* ≤ 1 + tol`.
    /// Returns the optimal `t*` too (the zonotope's gauge of `x - c`).
    pub fn contains(&self, x: &DVector<f64>, tol: f64) -> Result<(bool, f64), ZonotopeError> {
        if x.len() != self.dim() {
            return Err(invalid(
                "point",
                format!("dimension {} for {}", x.len(), self.dim()),
            ));
        }
        let n = self.dim();
        let m = self.n_generators();
        let r = x - &self.center;
        if m == 0 {
            let inside = r.norm() <= tol;
            return Ok((inside, if inside { 0.0 } else { f64::INFINITY }));
        }
        // Variables [ξ_1..ξ_m, t]; rows: n equalities, then ξ_j - t ≤ 0 and -ξ_j - t ≤ 0.
        let nv = m + 1;
        let mut triplets: Vec<(usize, usize, f64)> = Vec::new();
        for j in 0..m {
            for i in 0..n {
                let v = self.generators[(i, j)];
                if v != 0.0 {
                    triplets.push((i, j, v));
                }
            }
            triplets.push((n + 2 * j, j, 1.0));
            triplets.push((n + 2 * j, m, -1.0));
            triplets.push((n + 2 * j + 1, j, -1.0));
            triplets.push((n + 2 * j + 1, m, -1.0));
        }
        let a = csc_from_triplets(n + 2 * m, nv, &triplets);
        let mut b = vec![0.0; n + 2 * m];
        b[..n].copy_from_slice(r.as_slice());
        let p = CscMatrix::zeros((nv, nv));
        let mut q = vec![0.0; nv];
        q[m] = 1.0;
        let cones = [ZeroConeT(n), NonnegativeConeT(2 * m)];
        let settings = DefaultSettings::<f64> {
            verbose: false,
            ..DefaultSettings::default()
        };
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| invalid("contains", format!("LP set-up: {e:?}")))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                let t = solver.solution.x[m];
                Ok((t <= 1.0 + tol, t))
            }
            // G ξ = x - c has no solution: x is outside the affine hull.
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                Ok((false, f64::INFINITY))
            }
            s => Err(invalid("contains", format!("LP status {s:?}"))),
        }
    }
}

/// A compressed-sparse-column matrix from `(row, col, value)` triplets (duplicates summed).
pub(crate) fn csc_from_triplets(
    nrows: usize,
    ncols: usize,
    triplets: &[(usize, usize, f64)],
) -> CscMatrix<f64> {
    let mut sorted: Vec<(usize, usize, f64)> = triplets.to_vec();
    sorted.sort_by_key(|a| (a.1, a.0));
    let mut colptr = vec![0usize; ncols + 1];
    let mut rowval = Vec::with_capacity(sorted.len());
    let mut nzval: Vec<f64> = Vec::with_capacity(sorted.len());
    let mut last: Option<(usize, usize)> = None;
    for &(r, c, v) in &sorted {
        if last == Some((r, c)) {
            *nzval.last_mut().expect("a previous entry") += v;
            continue;
        }
        rowval.push(r);
        nzval.push(v);
        colptr[c + 1] += 1;
        last = Some((r, c));
    }
    for c in 0..ncols {
        colptr[c + 1] += colptr[c];
    }
    CscMatrix::new(nrows, ncols, colptr, rowval, nzval)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// All `2^m` points `c + G σ`, `σ ∈ {-1, 1}^m`: a superset of the vertices.
    fn sign_points(z: &Zonotope) -> Vec<DVector<f64>> {
        let m = z.n_generators();
        (0..(1u32 << m))
            .map(|mask| {
                let mut p = z.center().clone();
                for j in 0..m {
                    let s = if mask & (1 << j) != 0 { 1.0 } else { -1.0 };
                    p += z.generators().column(j) * s;
                }
                p
            })
            .collect()
    }

    fn brute_support(z: &Zonotope, d: &DVector<f64>) -> f64 {
        sign_points(z)
            .iter()
            .map(|p| p.dot(d))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    fn arb_zonotope(n: usize, m: usize) -> impl Strategy<Value = Zonotope> {
        (
            proptest::collection::vec(-5.0..5.0f64, n),
            proptest::collection::vec(-2.0..2.0f64, n * m),
        )
            .prop_map(move |(c, g)| {
                Zonotope::new(DVector::from_vec(c), DMatrix::from_vec(n, m, g)).unwrap()
            })
    }

    fn dims() -> impl Strategy<Value = (usize, usize)> {
        (1usize..=4, 0usize..=7)
    }

    proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x11a2),
            ..ProptestConfig::default()
        })]
        #[test]
        fn support_equals_vertex_enumeration(
            (z, d) in dims().prop_flat_map(|(n, m)| (
                arb_zonotope(n, m),
                proptest::collection::vec(-1.0..1.0f64, n),
            ))
        ) {
            let d = DVector::from_vec(d);
            let h = z.support(&d);
            let b = brute_support(&z, &d);
            prop_assert!((h - b).abs() <= 1e-9 * (1.0 + b.abs()), "h {h} brute {b}");
        }

        #[test]
        fn linear_map_and_sum_match_pointwise_sets(
            (z, y, m, d) in (1usize..=3, 0usize..=4, 0usize..=4, 1usize..=3).prop_flat_map(
                |(n, m1, m2, k)| (
                    arb_zonotope(n, m1),
                    arb_zonotope(n, m2),
                    proptest::collection::vec(-2.0..2.0f64, k * n)
                        .prop_map(move |v| DMatrix::from_vec(k, n, v)),
                    proptest::collection::vec(-1.0..1.0f64, k),
                ))
        ) {
            let d = DVector::from_vec(d);
            // h_{MZ}(d) = h_Z(Mᵀd) and h_{Z⊕Y} = h_Z + h_Y (support-function identities),
            // checked against the enumerated point sets of the result.
            let mz = z.linear_map(&m).unwrap();
            let via_points = sign_points(&z).iter().map(|p| (&m * p).dot(&d))
                .fold(f64::NEG_INFINITY, f64::max);
            prop_assert!((mz.support(&d) - via_points).abs() <= 1e-9 * (1.0 + via_points.abs()));
            let s = z.minkowski_sum(&y).unwrap();
            let e = DVector::from_fn(z.dim(), |i, _| d[i % d.len()]);
            let ys = sign_points(&y);
            let mut sum_points = f64::NEG_INFINITY;
            for p in sign_points(&z) {
                for q in &ys {
                    sum_points = sum_points.max((&p + q).dot(&e));
                }
            }
            prop_assert!((s.support(&e) - sum_points).abs() <= 1e-9 * (1.0 + sum_points.abs()));
        }

        #[test]
        fn vertices_2d_attain_every_support_value(
            (z, ang) in (0usize..=6).prop_flat_map(|m| (arb_zonotope(2, m), 0.0..std::f64::consts::TAU))
        ) {
            let v = z.vertices_2d().unwrap();
            let d = DVector::from_vec(vec![ang.cos(), ang.sin()]);
            let best = v.iter().map(|p| p.x * d[0] + p.y * d[1]).fold(f64::NEG_INFINITY, f64::max);
            prop_assert!((best - z.support(&d)).abs() <= 1e-9 * (1.0 + best.abs()));
            // Counter-clockwise and convex: every turn is a left turn (or straight).
            if v.len() >= 3 {
                for i in 0..v.len() {
                    let a = v[i];
                    let b = v[(i + 1) % v.len()];
                    let c = v[(i + 2) % v.len()];
                    let cross = (b - a).perp(&(c - b));
                    prop_assert!(cross >= -1e-9, "cross {cross}");
                }
            }
        }
    }

    #[test]
    fn membership_lp_agrees_with_the_gauge_of_a_box() {
        let z = Zonotope::from_box(&[1.0, -1.0], &[2.0, 0.5]).unwrap();
        let (inside, t) = z
            .contains(&DVector::from_vec(vec![2.0, -1.25]), 1e-6)
            .unwrap();
        assert!(inside);
        // The gauge of (1, -0.25) in the box (2, 0.5) is max(0.5, 0.5) = 0.5.
        assert!((t - 0.5).abs() < 1e-6, "t {t}");
        let (inside, t) = z
            .contains(&DVector::from_vec(vec![3.5, -1.0]), 1e-6)
            .unwrap();
        assert!(!inside);
        assert!((t - 1.25).abs() < 1e-6, "t {t}");
        // A flat zonotope: points off its line are outside.
        let flat = Zonotope::new(
            DVector::from_vec(vec![0.0, 0.0]),
            DMatrix::from_vec(2, 1, vec![1.0, 1.0]),
        )
        .unwrap();
        assert!(
            !flat
                .contains(&DVector::from_vec(vec![0.5, -0.5]), 1e-6)
                .unwrap()
                .0
        );
        assert!(
            flat.contains(&DVector::from_vec(vec![0.5, 0.5]), 1e-6)
                .unwrap()
                .0
        );
    }

    #[test]
    fn parallelotope_facets_describe_the_same_set() {
        let z = Zonotope::new(
            DVector::from_vec(vec![0.2, -0.1]),
            DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 2.0]),
        )
        .unwrap();
        let (f, g) = z.parallelotope_facets().unwrap();
        // Each facet's offset is the support in its normal direction.
        for i in 0..f.nrows() {
            let fi = f.row(i).transpose();
            assert!((z.support(&fi) - g[i]).abs() < 1e-12);
        }
        assert!(Zonotope::from_box(&[0.0], &[0.0])
            .unwrap()
            .parallelotope_facets()
            .is_none());
    }

    #[test]
    fn malformed_input_is_refused_by_field() {
        let e = Zonotope::from_box(&[0.0, 0.0], &[1.0, f64::NAN]).unwrap_err();
        assert!(e.to_string().contains("half_widths"), "{e}");
        let e = Zonotope::new(DVector::zeros(2), DMatrix::zeros(3, 1)).unwrap_err();
        assert!(e.to_string().contains("generators"), "{e}");
    }
}
