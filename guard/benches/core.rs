//! Cost of the guard's per-cycle core (issue 5, part 9, in-process figures).
//!
//! - `qp/solve_n{8,20}`: the Plan-B step-response QP (Eq. 5) alone, solver set up once, `q` and
//!   `b` updated per solve; goal at N = 20: median <= 100 us.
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

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use criterion::{criterion_group, Criterion};
use guard::clock::{Clock, MonotonicClock};
use guard::core::{GuardConfig, GuardCore};
use guard::mlp_policy::MlpPolicy;
use guard::step_response_qp::{QpParams, StepResponseQp};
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
    }
}

/// A steering reference that changes every call (a turn-in with some ripple).
fn reference(i: u64, n: usize, out: &mut [f64]) {
    let phase = i as f64 * 0.37;
    for (k, o) in out.iter_mut().enumerate().take(n) {
        *o = 0.15 * (phase + 0.2 * k as f64).sin() + 0.02 * (3.1 * phase).cos();
    }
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
    for n in [8, 20] {
        let mut qp = StepResponseQp::new(qp_params(n)).unwrap();
        let mut u_ref = vec![0.0; n];
        let mut i = 0u64;
        g.bench_function(format!("solve_n{n}"), |b| {
            b.iter(|| {
                i += 1;
                reference(i, n, &mut u_ref);
                let r = qp.solve(black_box(&u_ref), 0.01, 0.02).unwrap();
                black_box(r)
            })
        });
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
    for n in [8, 20] {
        let mut qp = StepResponseQp::new(qp_params(n)).unwrap();
        let mut u_ref = vec![0.0; n];
        let mut samples = Vec::with_capacity(SAMPLES);
        let mut iters = Vec::with_capacity(SAMPLES);
        let mut allocs = 0u64;
        for i in 0..(WARM_UP + SAMPLES) as u64 {
            reference(i, n, &mut u_ref);
            let a0 = ALLOCATIONS.load(Ordering::Relaxed);
            let t = Instant::now();
            let r = qp.solve(black_box(&u_ref), 0.01, 0.02).unwrap();
            let dt = t.elapsed().as_nanos() as u64;
            let a1 = ALLOCATIONS.load(Ordering::Relaxed);
            if i as usize >= WARM_UP {
                samples.push(dt);
                iters.push(r.iterations);
                allocs += a1 - a0;
            }
        }
        let p = percentiles(samples);
        iters.sort_unstable();
        println!(
            "  qp/solve_n{n}:  median {:7.1} us  p90 {:7.1} us  p99 {:7.1} us  max {:8.1} us  (iterations median {}, heap allocations per solve {:.3})",
            p.median_us,
            p.p90_us,
            p.p99_us,
            p.max_us,
            iters[iters.len() / 2],
            allocs as f64 / SAMPLES as f64
        );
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
    benches();
    Criterion::default().configure_from_args().final_summary();
    report_percentiles();
}
