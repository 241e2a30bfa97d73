//! Cost of one estimator update.
//!
//! - `influence/update`: one INFLUENCE observation (Eq. 3a-3n); goal <= 100 ns median.
//! - `influence/history`: the same after 30 / 300 / 3000 / 30000 earlier observations: the
//!   filter's state is fixed-size, so its cost should not depend on history length.
//! - `window/*`: sliding-window estimators as the window grows (W = 30, 300, 3000): the
//!   monotone-deque maximum used as a baseline (amortised O(1)) and a naive rescan of the window
//!   (O(W)), the "window-based estimation" the paper contrasts INFLUENCE with.
//! - `estimators/*`: one update of every estimator behind the trait (dynamic dispatch).
//! - `conformal/history`: the conformal mixture after 30 / 300 / 3000 / 30000 earlier
//!   observations (fixed-size windows: no growth with history); goal <= 200 ns median.
//! - `conformal/load`: the same on one evaluation-family trace per load class (the tail
//!   windows rebuild after load drops, so the cost depends on the load's shape).
//!
//! Inputs cycle through the bundled Gazebo trace (or the family trace), so branches see
//! realistic data.

use std::collections::VecDeque;
use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use guard::estimators::{from_spec, window_max::WindowMax, DelayEstimator};
use guard::influence::{Influence, InfluenceParams};

fn gazebo() -> Vec<f64> {
    plant::compute_delay::builtin::values("gazebo_mpc_times").expect("bundled trace")
}

/// A naive sliding-window maximum: keep the last W samples, rescan them for every bound.
struct NaiveWindowMax {
    buf: VecDeque<f64>,
    w: usize,
}

impl NaiveWindowMax {
    fn observe(&mut self, x: f64) -> f64 {
        if self.buf.len() == self.w {
            self.buf.pop_front();
        }
        self.buf.push_back(x);
        self.buf.iter().copied().fold(f64::MIN, f64::max)
    }
}

fn bench_influence(c: &mut Criterion) {
    let trace = gazebo();
    let mut g = c.benchmark_group("influence");
    g.bench_function("update", |b| {
        let mut f = Influence::new(InfluenceParams::default()).unwrap();
        f.observe(trace[0]).unwrap();
        let mut i = 1;
        b.iter(|| {
            f.observe(black_box(trace[i])).unwrap();
            i = if i + 1 == trace.len() { 0 } else { i + 1 };
            black_box(f.bound_s())
        })
    });
    for history in [30usize, 300, 3000, 30_000] {
        g.bench_with_input(BenchmarkId::new("history", history), &history, |b, &h| {
            let mut f = Influence::new(InfluenceParams::default()).unwrap();
            for k in 0..h {
                f.observe(trace[k % trace.len()]).unwrap();
            }
            let mut i = h % trace.len();
            b.iter(|| {
                f.observe(black_box(trace[i])).unwrap();
                i = if i + 1 == trace.len() { 0 } else { i + 1 };
                black_box(f.bound_s())
            })
        });
    }
    g.finish();
}

fn bench_windows(c: &mut Criterion) {
    let trace = gazebo();
    let mut g = c.benchmark_group("window");
    for w in [30usize, 300, 3000] {
        g.bench_with_input(BenchmarkId::new("deque_max", w), &w, |b, &w| {
            let mut e = WindowMax::new(w, 0.2).unwrap();
            for k in 0..2 * w {
                e.observe(trace[k % trace.len()]).unwrap();
            }
            let mut i = 0;
            b.iter(|| {
                e.observe(black_box(trace[i])).unwrap();
                i = if i + 1 == trace.len() { 0 } else { i + 1 };
                black_box(e.bound_s())
            })
        });
        g.bench_with_input(BenchmarkId::new("naive_rescan_max", w), &w, |b, &w| {
            let mut e = NaiveWindowMax {
                buf: VecDeque::with_capacity(w),
                w,
            };
            for k in 0..w {
                e.observe(trace[k % trace.len()]);
            }
            let mut i = 0;
            b.iter(|| {
                let m = e.observe(black_box(trace[i]));
                i = if i + 1 == trace.len() { 0 } else { i + 1 };
                black_box(m)
            })
        });
    }
    g.finish();
}

fn bench_estimators(c: &mut Criterion) {
    let trace = gazebo();
    let mut g = c.benchmark_group("estimators");
    for spec in [
        "influence",
        "calibrated:0.01",
        "conformal:0.01",
        "conformal:0.05",
        "aci_quantile:0.01",
        "window_max:30",
        "ewma:3",
        "rfc6298",
        "p2:0.99",
    ] {
        g.bench_function(spec, |b| {
            let mut e: Box<dyn DelayEstimator + Send> = from_spec(spec).unwrap();
            for &x in &trace {
                e.observe(x).unwrap();
            }
            let mut i = 0;
            b.iter(|| {
                e.observe(black_box(trace[i])).unwrap();
                i = if i + 1 == trace.len() { 0 } else { i + 1 };
                black_box(e.bound_s())
            })
        });
    }
    g.finish();
}

fn bench_conformal(c: &mut Criterion) {
    let trace = gazebo();
    let mut g = c.benchmark_group("conformal");
    for history in [30usize, 300, 3000, 30_000] {
        g.bench_with_input(BenchmarkId::new("history", history), &history, |b, &h| {
            let mut e = from_spec("conformal:0.01").unwrap();
            for k in 0..h {
                e.observe(trace[k % trace.len()]).unwrap();
            }
            let mut i = h % trace.len();
            b.iter(|| {
                e.observe(black_box(trace[i])).unwrap();
                i = if i + 1 == trace.len() { 0 } else { i + 1 };
                black_box(e.bound_s())
            })
        });
    }
    // The first member of each load class in the evaluation family (seed 1).
    for member in plant::compute_delay::family(6, 1) {
        let t = member.generate().expect("family trace");
        g.bench_function(BenchmarkId::new("load", member.class), |b| {
            let mut e = from_spec("conformal:0.01").unwrap();
            for &x in &t {
                e.observe(x).unwrap();
            }
            let mut i = 0;
            b.iter(|| {
                e.observe(black_box(t[i])).unwrap();
                i = if i + 1 == t.len() { 0 } else { i + 1 };
                black_box(e.bound_s())
            })
        });
    }
    g.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(40)
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench_influence, bench_windows, bench_estimators, bench_conformal
}
criterion_main!(benches);
