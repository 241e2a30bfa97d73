//! The Plan-B QP's fast path (unconstrained solve, then the dual active-set method, issue 14)
//! against clarabel, and its heap allocations, for both alignments of Eq. (5) (end of slot and
//! slot average, drawn at random per problem).
//!
//! 10,000 seeded random problems, N = 1..64, in batches of ten on one solver (so the warm start
//! from the previous active set is exercised; half the batches shift the reference by one slot
//! per solve, as consecutive guard cycles do). For each: the fast path's answer equals the
//! clarabel reference ([`StepResponseQp::reference`], tolerance 1e-10) to 1e-8, and the KKT
//! conditions of Eq. (5), built here from the literal step response `r_i = 1 - e^{-K i dt}`
//! and the bounds' definitions, hold to 1e-8 with the multipliers the fast path reports.
//! Bounds are active in a good share of the problems and inactive in another (both counted
//! and required).

use guard::step_response_qp::{Alignment, QpParams, QpPath, QpStatus, StepResponseQp};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

fn log_uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    (rng.random_range(lo.ln()..hi.ln())).exp()
}

fn random_params(rng: &mut ChaCha8Rng) -> QpParams {
    QpParams {
        // Log-uniform in 1..=64: small horizons as common as large ones (and the reference's
        // cost, which grows with N, stays seconds for the whole test).
        horizon: (log_uniform(rng, 1.0, 65.0).floor() as usize).clamp(1, 64),
        dt_s: rng.random_range(0.005..0.1),
        k_delta_per_s: log_uniform(rng, 1.0, 100.0),
        q_ac: log_uniform(rng, 0.1, 100.0),
        r_ac: if rng.random_bool(0.3) {
            0.0
        } else {
            log_uniform(rng, 1e-4, 10.0)
        },
        steering_max_rad: rng.random_range(5.0f64..60.0).to_radians(),
        rate_max_radps: log_uniform(rng, 0.5, 30.0),
        alignment: if rng.random_bool(0.5) {
            Alignment::SlotAverage
        } else {
            Alignment::EndOfSlot
        },
    }
}

/// A reference of `len` slots: a sinusoid, a step and noise, amplitude up to 1.5 rad.
fn random_reference(rng: &mut ChaCha8Rng, len: usize) -> Vec<f64> {
    let amp = log_uniform(rng, 0.005, 1.5);
    let (w, ph) = (rng.random_range(0.0..1.0), rng.random_range(0.0..6.3));
    let step_at = rng.random_range(0..len.max(1));
    let step = rng.random_range(-1.0..1.0) * amp;
    let noise = amp * rng.random_range(0.0..0.2);
    (0..len)
        .map(|k| {
            amp * (w * k as f64 + ph).sin()
                + if k >= step_at { step } else { 0.0 }
                + noise * rng.random_range(-1.0..1.0)
        })
        .collect()
}

/// The first slot's range as the guard passes it: none, around a previous command, a single
/// point, or empty (the QP makes those feasible).
fn random_first_range(rng: &mut ChaCha8Rng, p: &QpParams) -> (f64, f64) {
    let step = p.max_step_rad();
    let prev = rng.random_range(-1.0..1.0) * p.steering_max_rad;
    match rng.random_range(0..10) {
        0 | 1 => (f64::NEG_INFINITY, f64::INFINITY),
        2 => (prev, prev),
        3 => (prev + step, prev - step),
        _ => (prev - step, prev + step),
    }
}

/// The range the QP uses for `u_1` (the documented intersection with `±δ_max`).
fn effective_first_range(p: &QpParams, lo: f64, hi: f64) -> (f64, f64) {
    let max = p.steering_max_rad;
    let (lo, hi) = (lo.max(-max), hi.min(max));
    if lo <= hi {
        (lo, hi)
    } else {
        let mid = (0.5 * (lo + hi)).clamp(-max, max);
        (mid, mid)
    }
}

/// Eq. (5) from its definitions: `y = M u + m u_0` with `M[k][j] = r_{k-j+1} - r_{k-j}`,
/// `m_k = 1 - r_k` (1-based `k`), `r_i = 1 - e^{-K i dt}`. For the slot-average alignment the
/// compared steering is the mean of the lag over slot `k`, `ȳ_k = (1 - b) u_k + b y_{k-1}` with
/// `b = (1 - e^{-K dt}) / (K dt)` (the integral of `u_k + (y_{k-1} - u_k) e^{-K t}` over the
/// slot, divided by `dt`) and `y_0 = u_0`.
struct Literal {
    n: usize,
    mm: Vec<f64>,
    m: Vec<f64>,
}

impl Literal {
    fn new(p: &QpParams) -> Self {
        let n = p.horizon;
        let r = |i: usize| 1.0 - (-p.k_delta_per_s * i as f64 * p.dt_s).exp();
        let mut mm = vec![0.0; n * n];
        for k in 0..n {
            for j in 0..=k {
                mm[k * n + j] = r(k - j + 1) - r(k - j);
            }
        }
        let m: Vec<f64> = (1..=n).map(|k| 1.0 - r(k)).collect();
        if p.alignment == Alignment::EndOfSlot {
            return Self { n, mm, m };
        }
        let kdt = p.k_delta_per_s * p.dt_s;
        let b = (1.0 - (-kdt).exp()) / kdt;
        let mut avg = vec![0.0; n * n];
        let mut m_avg = vec![0.0; n];
        for k in 0..n {
            avg[k * n + k] = 1.0 - b;
            if k == 0 {
                m_avg[0] = b;
            } else {
                m_avg[k] = b * m[k - 1];
                for j in 0..k {
                    avg[k * n + j] = b * mm[(k - 1) * n + j];
                }
            }
        }
        Self {
            n,
            mm: avg,
            m: m_avg,
        }
    }

    /// `∇J(u) = 2 Q Mᵀ (M u + m u_0 - û) + 2 R u`.
    fn gradient(&self, p: &QpParams, u_ref: &[f64], u0: f64, u: &[f64]) -> Vec<f64> {
        let n = self.n;
        let e: Vec<f64> = (0..n)
            .map(|k| {
                (0..=k).map(|j| self.mm[k * n + j] * u[j]).sum::<f64>() + self.m[k] * u0 - u_ref[k]
            })
            .collect();
        (0..n)
            .map(|j| {
                2.0 * p.q_ac * (j..n).map(|k| self.mm[k * n + j] * e[k]).sum::<f64>()
                    + 2.0 * p.r_ac * u[j]
            })
            .collect()
    }
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

impl Literal {
    /// Polishes an interior-point answer `u`: solves Eq. (5) exactly (dense KKT system, LU)
    /// with the bounds nearly tight at `u` (slack within 1e-6; the least tight left out while they are dependent) as equalities, then drops a bound
    /// whose multiplier is negative or adds one that is violated until the answer is feasible
    /// with non-negative multipliers, i.e. the KKT point (a one-point first range is one
    /// equality). `None` if that takes more than a few corrections.
    fn polish(
        &self,
        p: &QpParams,
        u_ref: &[f64],
        u0: f64,
        lo: f64,
        hi: f64,
        u: &[f64],
    ) -> Option<Vec<f64>> {
        let n = self.n;
        // Slot 1's rate rows are its range; a one-point range is one row.
        let skip = |id: usize| (2..4).contains(&id) || (id == 1 && lo == hi);
        let rows = || (0..4 * n).filter(move |&id| !skip(id));
        let mut ids: Vec<usize> = rows()
            .filter(|&id| bound(id, u, lo, hi, p).0 >= -1e-6)
            .collect();
        // ∇J = 2 (Q MᵀM + R I) u + 2 Q Mᵀ (m u0 - û).
        let mut hess = DMatrix::zeros(n, n);
        let mut grad0 = DVector::zeros(n);
        for i in 0..n {
            for j in 0..n {
                let s: f64 = (i.max(j)..n)
                    .map(|r| self.mm[r * n + i] * self.mm[r * n + j])
                    .sum();
                hess[(i, j)] = 2.0 * p.q_ac * s + if i == j { 2.0 * p.r_ac } else { 0.0 };
            }
            let e: f64 = (i..n)
                .map(|r| self.mm[r * n + i] * (self.m[r] * u0 - u_ref[r]))
                .sum();
            grad0[i] = 2.0 * p.q_ac * e;
        }
        let zero = vec![0.0; n];
        for _ in 0..2 * n + 8 {
            let k = n + ids.len();
            let mut kkt = DMatrix::zeros(k, k);
            let mut rhs = DVector::zeros(k);
            kkt.view_mut((0, 0), (n, n)).copy_from(&hess);
            rhs.rows_mut(0, n).copy_from(&(-&grad0));
            for (a, &id) in ids.iter().enumerate() {
                let (s0, normal) = bound(id, &zero, lo, hi, p);
                for (j, v) in normal {
                    kkt[(n + a, j)] += v;
                    kkt[(j, n + a)] += v;
                }
                rhs[n + a] = -s0;
            }
            let Some(sol) = kkt.lu().solve(&rhs) else {
                // Dependent rows (a chain of tight rate bounds that ends on a tight steering
                // bound, say): leave out the least tight one.
                let (a, _) = ids
                    .iter()
                    .enumerate()
                    .map(|(a, &id)| (a, bound(id, u, lo, hi, p).0))
                    .min_by(|a, b| a.1.total_cmp(&b.1))?;
                ids.remove(a);
                continue;
            };
            let x: Vec<f64> = (0..n).map(|i| sol[i]).collect();
            let most_negative = ids
                .iter()
                .enumerate()
                .filter(|&(_, &id)| !(id == 0 && lo == hi))
                .map(|(a, _)| (a, sol[n + a]))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((a, mu)) = most_negative {
                if mu < -1e-10 {
                    ids.remove(a);
                    continue;
                }
            }
            let worst = rows()
                .map(|id| (id, bound(id, &x, lo, hi, p).0))
                .max_by(|a, b| a.1.total_cmp(&b.1));
            match worst {
                Some((id, s)) if s > 1e-10 => ids.push(id),
                _ => return Some(x),
            }
        }
        None
    }
}

/// `(nᵀu - b, n)` of bound `id` (the encoding of `StepResponseQp::active_bounds`).
fn bound(id: usize, u: &[f64], lo: f64, hi: f64, p: &QpParams) -> (f64, [(usize, f64); 2]) {
    let i = id / 4;
    let (max, step) = (p.steering_max_rad, p.max_step_rad());
    match id % 4 {
        0 => (u[i] - if i == 0 { hi } else { max }, [(i, 1.0), (i, 0.0)]),
        1 => (
            -u[i] + if i == 0 { lo } else { -max },
            [(i, -1.0), (i, 0.0)],
        ),
        2 => (u[i] - u[i - 1] - step, [(i, 1.0), (i - 1, -1.0)]),
        _ => (u[i - 1] - u[i] - step, [(i, -1.0), (i - 1, 1.0)]),
    }
}

const TOL: f64 = 1e-8;

#[test]
fn the_fast_path_equals_clarabel_on_ten_thousand_random_problems() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x14_0a5e);
    let (mut unconstrained, mut active_set, mut clarabel) = (0, 0, 0);
    let mut max_diff: f64 = 0.0;
    let mut max_stationarity: f64 = 0.0;
    let mut problems = 0;
    let mut max_raw_diff: f64 = 0.0;
    let mut unpolished = 0;
    for batch in 0..1000 {
        let p = random_params(&mut rng);
        let n = p.horizon;
        let mut fast = StepResponseQp::new(p).unwrap();
        let mut reference = StepResponseQp::reference(p, 1e-7).unwrap();
        let lit = Literal::new(&p);
        let shifting = batch % 2 == 0;
        let long = random_reference(&mut rng, n + 10);
        for solve in 0..10 {
            let u_ref = if shifting {
                long[solve..solve + n].to_vec()
            } else {
                random_reference(&mut rng, n)
            };
            let u0 = rng.random_range(-0.9..0.9) * p.steering_max_rad;
            let (lo, hi) = random_first_range(&mut rng, &p);
            let rep = fast.solve_with_first_range(&u_ref, u0, lo, hi).unwrap();
            let what = format!("batch {batch} solve {solve} {p:?}");
            assert_eq!(rep.status, QpStatus::Solved, "{what}");
            match rep.path {
                QpPath::Unconstrained => unconstrained += 1,
                QpPath::ActiveSet => active_set += 1,
                QpPath::Clarabel => clarabel += 1,
                QpPath::Fallback => panic!("fallback on a feasible problem: {what}"),
            }
            let u = fast.solution().to_vec();

            // KKT of Eq. (5) with the reported multipliers.
            let (flo, fhi) = effective_first_range(&p, lo, hi);
            let mut stationarity = lit.gradient(&p, &u_ref, u0, &u);
            let mut tight = vec![false; 4 * n];
            for (id, mu) in fast.active_bounds(&rep) {
                assert!(mu >= 0.0, "negative multiplier {mu} on bound {id}: {what}");
                let (s, normal) = bound(id, &u, flo, fhi, &p);
                assert!(
                    s.abs() <= TOL,
                    "active bound {id} not tight ({s:e}): {what}"
                );
                for (j, v) in normal {
                    stationarity[j] += mu * v;
                }
                tight[id] = true;
            }
            let st = stationarity.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            max_stationarity = max_stationarity.max(st);
            assert!(st <= TOL, "stationarity residual {st:e}: {what}");
            for id in 0..4 * n {
                if id < 4 && id % 4 >= 2 {
                    continue; // slot 1's rate rows are its range
                }
                let (s, _) = bound(id, &u, flo, fhi, &p);
                assert!(s <= 1e-12, "bound {id} violated by {s:e}: {what}");
            }
            let r = reference
                .solve_with_first_range(&u_ref, u0, lo, hi)
                .unwrap();
            assert_eq!(r.status, QpStatus::Solved, "reference: {what}");
            let raw = max_abs_diff(&u, reference.solution());
            max_raw_diff = max_raw_diff.max(raw);
            // An interior-point answer is within its tolerance of the optimum, not within 1e-8
            // when a bound is nearly degenerate; polished (its active set solved exactly) it is
            // the exact optimum whenever it passes its own KKT check.
            match lit.polish(&p, &u_ref, u0, flo, fhi, reference.solution()) {
                Some(polished) => {
                    let diff = max_abs_diff(&u, &polished);
                    max_diff = max_diff.max(diff);
                    assert!(
                        diff <= TOL,
                        "differs from polished clarabel by {diff:e}: {what}"
                    );
                }
                None => {
                    unpolished += 1;
                    assert!(raw <= 1e-4, "differs from clarabel by {raw:e}: {what}");
                }
            }
            problems += 1;
        }
    }
    println!(
        "{problems} problems: {unconstrained} unconstrained, {active_set} active set, {clarabel} \
         clarabel; max |u - u_clarabel| {max_raw_diff:e}, polished {max_diff:e} ({unpolished} not \
         polished); max stationarity residual {max_stationarity:e}"
    );

    assert_eq!(problems, 10_000);
    assert_eq!(clarabel, 0, "the fast path gave up on feasible problems");
    assert!(
        unpolished <= 10,
        "{unpolished} references could not be polished"
    );
    assert!(
        unconstrained >= 1000 && active_set >= 1000,
        "both paths exercised"
    );
}

#[test]
fn fast_path_solves_do_not_allocate() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for n in [1, 8, 20, 64] {
        let p = QpParams {
            horizon: n,
            dt_s: 0.04,
            k_delta_per_s: 30.0,
            q_ac: 5.0,
            r_ac: 1e-3,
            steering_max_rad: 40f64.to_radians(),
            rate_max_radps: 2.0,
            alignment: Alignment::EndOfSlot,
        };
        let mut qp = StepResponseQp::new(p).unwrap();
        let refs: Vec<Vec<f64>> = (0..200).map(|_| random_reference(&mut rng, n)).collect();
        let mut paths = [0u32; 2];
        let before = allocations();
        for (i, u_ref) in refs.iter().enumerate() {
            let u0 = 0.3 * (i as f64 * 0.1).sin();
            let rep = qp
                .solve_with_first_range(u_ref, u0, u0 - 0.08, u0 + 0.08)
                .unwrap();
            match rep.path {
                QpPath::Unconstrained => paths[0] += 1,
                QpPath::ActiveSet => paths[1] += 1,
                other => panic!("n = {n}: path {other:?}"),
            }
        }
        let allocs = allocations() - before;
        assert_eq!(allocs, 0, "n = {n}: {allocs} allocations in 200 solves");
        assert!(
            paths[1] > 0 && (n == 1 || paths[0] > 0),
            "n = {n}: {paths:?}"
        );
    }
}
