//! Cost of the guard's per-cycle core (issue 5, part 9, in-process figures).
//!
//! - `qp/solve_n{8,20}`: the Plan-B step-response QP (Eq. 5) alone, solver set up once, the
//!   reference of issue 5's benchmark (it changes every call; the first slot's rate bound is
//!   active in about a fifth of the calls).
//! - `qp/free_n{8,20}`: the same reference at a quarter of the amplitude: no bound active (the
//!   fast path's unconstrained solve); goal at N = 20: median <= 5 us (issue 14).
//! - `qp/active_n{8,20}`: the same with a square-wave reference whose steps the rate bound
//!   limits (bounds active: the dual active-set method, warm started); goal at N = 20:
//!   median <= 20 us.
//! - `qp/clarabel_n{8,20}` and `qp/clarabel_active_n{8,20}`: `solve` and `active` on clarabel
//!   alone, as every solve ran before the fast path (tolerance 1e-6, no refinement).
//! - `cycle/mlp_n{8,20}`: one full guard cycle (`GuardCore::cycle`: state check, INFLUENCE bound,
//!   shift through the buffer, N-step rollout of the in-process MLP `policy_example` net, QP,
//!   envelope, buffer write, estimator update) on the live monotonic clock; goal at N = 20:
//!   median <= 150 us, p99 <= 500 us.
//!
//! Criterion reports means and confidence intervals; the goals are about medians and p99, so
//! after the criterion groups a plain timing loop (20,000 samples after 2,000 warm-up) prints
//! median, p99 and max per case, and the heap allocations per cycle in steady state (a counting
//! global allocator), e.g.
//!
//! `cargo bench -p guard --bench core`
//!
//! `cargo bench -p guard --bench core -- --export-qp FILE` instead writes the QP cases' problems
//! (dense form), answers and times as JSON for the OSQP side-by-side, `bench/osqp_compare.py`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use criterion::{criterion_group, Criterion};
use guard::clock::{Clock, MonotonicClock};
use guard::core::{GuardConfig, GuardCore};
use guard::mlp_policy::MlpPolicy;
use guard::step_response_qp::{Alignment, QpParams, QpReport, StepResponseQp};
use ipc_schema::VehicleState;
use plant::track::Track;
use policy_example::{DrivingPolicy, PolicyConfig};

struct CountingAlloc;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn qp_params(n: usize) -> QpParams {
    QpParams {
        horizon: n,
        dt_s: 0.04,
        k_delta_per_s: 30.0,
        q_ac: 5.0,
        r_ac: 1e-3,
        steering_max_rad: 40f64.to_radians(),
        rate_max_radps: 2.0,
        alignment: Alignment::EndOfSlot,
    }
}

/// A steering reference that changes every call (a turn-in with some ripple).
fn reference(i: u64, n: usize, out: &mut [f64]) {
    let phase = i as f64 * 0.37;
    for (k, o) in out.iter_mut().enumerate().take(n) {
        *o = 0.15 * (phase + 0.2 * k as f64).sin() + 0.02 * (3.1 * phase).cos();
    }
}

/// A reference whose steps (0.6 rad, every 12 slots) the rate bound (0.08 rad per slot)
/// limits, with a first-slot range around the previous command: bounds active.
fn reference_active(i: u64, n: usize, out: &mut [f64]) {
    let phase = i as f64 * 0.37;
    for (k, o) in out.iter_mut().enumerate().take(n) {
        let s = (phase + 0.26 * k as f64).sin();
        *o = 0.3 * s.signum() + 0.01 * (3.1 * phase + k as f64).cos();
    }
}

/// The QP cases: (name, clarabel only, reference).
const QP_CASES: [(&str, bool, Case); 5] = [
    ("solve", false, Case::Issue),
    ("free", false, Case::Free),
    ("active", false, Case::Active),
    ("clarabel", true, Case::Issue),
    ("clarabel_active", true, Case::Active),
];

#[derive(Clone, Copy, PartialEq)]
enum Case {
    /// [`reference`] (the issue's benchmark problem; a bound is active in about a fifth of the
    /// calls).
    Issue,
    /// [`reference`] at a quarter of the amplitude: no bound active.
    Free,
    /// [`reference_active`].
    Active,
}

fn qp_for(n: usize, clarabel: bool) -> StepResponseQp {
    if clarabel {
        StepResponseQp::clarabel(qp_params(n), 1e-6, false).unwrap()
    } else {
        StepResponseQp::new(qp_params(n)).unwrap()
    }
}

/// The inputs of call `i` of a case: writes the reference into `u_ref`, returns `u_start`
/// and the first slot's range (`solve(u_ref, 0.01, 0.02)` for the issue's reference is this
/// range around the previous command 0.02).
fn case_inputs(qp: &StepResponseQp, case: Case, i: u64, u_ref: &mut [f64]) -> (f64, f64, f64) {
    let n = u_ref.len();
    let step = qp.params().max_step_rad();
    match case {
        Case::Issue => {
            reference(i, n, u_ref);
            (0.01, 0.02 - step, 0.02 + step)
        }
        Case::Free => {
            reference(i, n, u_ref);
            u_ref.iter_mut().for_each(|v| *v *= 0.25);
            (0.01, 0.02 - step, 0.02 + step)
        }
        Case::Active => {
            reference_active(i, n, u_ref);
            let prev = 0.25 * (i as f64 * 0.37).sin();
            (prev, prev - 0.08, prev + 0.08)
        }
    }
}

/// One solve of a case (call `i`).
fn qp_solve(qp: &mut StepResponseQp, case: Case, i: u64, u_ref: &mut [f64]) -> QpReport {
    let (u_start, lo, hi) = case_inputs(qp, case, i, u_ref);
    qp.solve_with_first_range(black_box(u_ref), u_start, lo, hi)
        .unwrap()
}

/// Calls per case written by `--export-qp`.
const EXPORT_CALLS: u64 = 5_000;

/// `--export-qp FILE`: the first [`EXPORT_CALLS`] problems of each `qp/{solve,free,active}_n*`
/// case in the dense form ([`StepResponseQp::dense_problem`]), with this solver's answers and
/// its time per call (the sequence solved twice, the second pass timed), as JSON for
/// `bench/osqp_compare.py`, so another solver solves exactly the problems timed here.
fn export_qp(path: &str) {
    let mut cases = Vec::new();
    for (name, clarabel, case) in QP_CASES {
        if clarabel {
            continue;
        }
        for n in [8, 20] {
            let mut qp = qp_for(n, false);
            let mut u_ref = vec![0.0; n];
            let mut calls = Vec::with_capacity(EXPORT_CALLS as usize);
            let mut fixed = None;
            for i in 0..EXPORT_CALLS {
                let (u_start, lo, hi) = case_inputs(&qp, case, i, &mut u_ref);
                let d = qp.dense_problem(&u_ref, u_start, lo, hi).unwrap();
                let r = qp.solve_with_first_range(&u_ref, u_start, lo, hi).unwrap();
                calls.push(serde_json::json!({
                    "linear": d.linear,
                    "first_lower": d.lower[0],
                    "first_upper": d.upper[0],
                    "solution": qp.solution(),
                    "active_bounds": r.active_bounds,
                    "path": format!("{:?}", r.path),
                }));
                fixed.get_or_insert(d);
            }
            let mut times_ns = Vec::with_capacity(EXPORT_CALLS as usize);
            for i in 0..EXPORT_CALLS {
                let t = Instant::now();
                black_box(qp_solve(&mut qp, case, i, &mut u_ref));
                times_ns.push(t.elapsed().as_nanos() as u64);
            }
            let d = fixed.expect("at least one call");
            cases.push(serde_json::json!({
                "name": format!("{name}_n{n}"),
                "horizon": n,
                "params": format!("{:?}", qp.params()),
                "hessian": d.hessian,
                "constraints": d.constraints,
                "lower": d.lower,
                "upper": d.upper,
                "calls": calls,
                "rust_time_ns": times_ns,
            }));
        }
    }
    let doc = serde_json::json!({
        "source": "cargo bench -p guard --bench core -- --export-qp FILE",
        "form": "min 1/2 u'Hu + c'u s.t. lower <= A u <= upper (guard::step_response_qp::DenseQp); per call: c and the first row's bounds",
        "cases": cases,
    });
    std::fs::write(path, serde_json::to_string(&doc).unwrap())
        .unwrap_or_else(|e| panic!("writing {path}: {e}"));
    println!("wrote {path}");
}

/// A car driving along the track centre with a lateral wobble, stamped `now`.
struct Drive {
    track: Track,
    s_m: f64,
    i: u64,
}

impl Drive {
    fn next(&mut self, now_ns: u64) -> VehicleState {
        self.i += 1;
        self.s_m = self.track.wrap_s(self.s_m + 15.0 * 0.04);
        let (x, y, yaw) = self.track.point_at(self.s_m);
        let off = 0.4 * (self.i as f64 * 0.05).sin();
        VehicleState {
            stamp_ns: now_ns,
            seq: self.i,
            x_m: x - off * yaw.sin(),
            y_m: y + off * yaw.cos(),
            yaw_rad: yaw + 0.03 * (self.i as f64 * 0.07).cos(),
            speed_mps: 15.0,
            steering_actual_rad: 0.05 * (self.i as f64 * 0.05).cos(),
            ..Default::default()
        }
    }
}

fn mlp_core(n: usize) -> (GuardCore, Drive) {
    let track = Track::builtin("handling_track").expect("bundled track");
    let policy_cfg = PolicyConfig::builtin("mlp").expect("bundled weights");
    let driving = DrivingPolicy::builtin("mlp", track.clone(), policy_cfg).expect("mlp");
    let cfg = GuardConfig {
        horizon: n,
        delay: "influence".into(),
        t_a_s: 0.02,
        // Generous deadlines: the bench measures the cost of full Plan-B cycles, and on a
        // shared machine a preempted cycle would otherwise fall back (and be cheaper).
        query_deadline_s: 0.5,
        cycle_deadline_s: 1.0,
        stale_state_s: 1.0,
        buffer_history_s: 3.0,
        ..GuardConfig::default()
    };
    let core = GuardCore::new(cfg, Box::new(MlpPolicy::new("mlp", driving)), None).unwrap();
    (
        core,
        Drive {
            track,
            s_m: 0.0,
            i: 0,
        },
    )
}

fn bench_qp(c: &mut Criterion) {
    let mut g = c.benchmark_group("qp");
    for (name, clarabel, case) in QP_CASES {
        for n in [8, 20] {
            let mut qp = qp_for(n, clarabel);
            let mut u_ref = vec![0.0; n];
            let mut i = 0u64;
            g.bench_function(format!("{name}_n{n}"), |b| {
                b.iter(|| {
                    i += 1;
                    black_box(qp_solve(&mut qp, case, i, &mut u_ref))
                })
            });
        }
    }
    g.finish();
}

fn bench_cycle(c: &mut Criterion) {
    let mut g = c.benchmark_group("cycle");
    let clock = MonotonicClock::new();
    for n in [8, 20] {
        let (mut core, mut drive) = mlp_core(n);
        g.bench_function(format!("mlp_n{n}"), |b| {
            b.iter(|| {
                let s = drive.next(clock.now_ns());
                black_box(core.cycle(black_box(&s), &clock))
            })
        });
    }
    g.finish();
}

struct Percentiles {
    median_us: f64,
    p90_us: f64,
    p99_us: f64,
    max_us: f64,
}

fn percentiles(mut samples_ns: Vec<u64>) -> Percentiles {
    samples_ns.sort_unstable();
    let at = |q: f64| {
        let i = ((samples_ns.len() as f64 - 1.0) * q).round() as usize;
        samples_ns[i] as f64 * 1e-3
    };
    Percentiles {
        median_us: at(0.5),
        p90_us: at(0.9),
        p99_us: at(0.99),
        max_us: *samples_ns.last().unwrap() as f64 * 1e-3,
    }
}

const WARM_UP: usize = 2_000;
const SAMPLES: usize = 20_000;

fn report_percentiles() {
    println!("\nper-call distribution ({SAMPLES} samples after {WARM_UP} warm-up):");
    for (name, clarabel, case) in QP_CASES {
        for n in [8, 20] {
            let mut qp = qp_for(n, clarabel);
            let mut u_ref = vec![0.0; n];
            let mut samples = Vec::with_capacity(SAMPLES);
            let mut iters = Vec::with_capacity(SAMPLES);
            let mut bounds = Vec::with_capacity(SAMPLES);
            let mut paths = std::collections::BTreeMap::new();
            let mut allocs = 0u64;
            for i in 0..(WARM_UP + SAMPLES) as u64 {
                let a0 = ALLOCATIONS.load(Ordering::Relaxed);
                let t = Instant::now();
                let r = qp_solve(&mut qp, case, i, &mut u_ref);
                let dt = t.elapsed().as_nanos() as u64;
                let a1 = ALLOCATIONS.load(Ordering::Relaxed);
                if i as usize >= WARM_UP {
                    samples.push(dt);
                    iters.push(r.iterations);
                    bounds.push(r.active_bounds);
                    *paths.entry(format!("{:?}", r.path)).or_insert(0u32) += 1;
                    allocs += a1 - a0;
                }
            }
            let p = percentiles(samples);
            iters.sort_unstable();
            bounds.sort_unstable();
            println!(
                "  qp/{name}_n{n}:  median {:7.2} us  p90 {:7.2} us  p99 {:7.2} us  max {:8.1} us  (iterations median {}, active bounds median {} max {}, paths {paths:?}, heap allocations per solve {:.3})",
                p.median_us,
                p.p90_us,
                p.p99_us,
                p.max_us,
                iters[iters.len() / 2],
                bounds[bounds.len() / 2],
                bounds[bounds.len() - 1],
                allocs as f64 / SAMPLES as f64
            );
        }
    }
    let clock = MonotonicClock::new();
    for n in [8, 20] {
        let (mut core, mut drive) = mlp_core(n);
        let mut samples = Vec::with_capacity(SAMPLES);
        let mut allocs = 0u64;
        let mut fallbacks = 0u32;
        for i in 0..WARM_UP + SAMPLES {
            let s = drive.next(clock.now_ns());
            let a0 = ALLOCATIONS.load(Ordering::Relaxed);
            let t = Instant::now();
            let r = core.cycle(black_box(&s), &clock);
            let dt = t.elapsed().as_nanos() as u64;
            let a1 = ALLOCATIONS.load(Ordering::Relaxed);
            if i >= WARM_UP {
                samples.push(dt);
                allocs += a1 - a0;
                fallbacks = r.telemetry.fallback_count;
            }
            black_box(r);
        }
        let p = percentiles(samples);
        println!(
            "  cycle/mlp_n{n}: median {:7.1} us  p90 {:7.1} us  p99 {:7.1} us  max {:8.1} us  (heap allocations per cycle {:.3}, fallbacks {fallbacks}, mode {:?})",
            p.median_us,
            p.p90_us,
            p.p99_us,
            p.max_us,
            allocs as f64 / SAMPLES as f64,
            core.mode()
        );
    }
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench_qp, bench_cycle
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--export-qp") {
        let path = args.get(i + 1).expect("--export-qp FILE");
        export_qp(path);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
    report_percentiles();
}
