//! On-CPU cost of one estimator update, for a machine shared with other jobs.
//!
//! Criterion (`benches/influence.rs`) measures wall-clock time, which on this project's 2-core
//! machine, shared with up to eight build sessions, includes the time the benchmark thread
//! waits for a core. This binary reads the thread's own CPU clock
//! (`CLOCK_THREAD_CPUTIME_ID`) around batches of updates instead, so a preemption does not
//! count (cache pollution by the other jobs still does). Each row: the median over 9 batches
//! of 200 000 updates (bound read + observation), after 30 000 warm-up updates, next to the
//! wall-clock median of the same batches.
//!
//! `cargo bench -p guard --bench estimator_cpu` (prints a Markdown table).

use std::hint::black_box;
use std::time::Instant;

use guard::estimators::{from_spec, DelayEstimator};

const WARM_UP: usize = 30_000;
const BATCH: usize = 200_000;
const BATCHES: usize = 9;

fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// (CPU ns per update, wall ns per update), medians over the batches.
fn measure(e: &mut dyn DelayEstimator, trace: &[f64]) -> (f64, f64) {
    let mut i = 0;
    let mut step = |e: &mut dyn DelayEstimator| {
        e.observe(black_box(trace[i])).expect("valid sample");
        i = if i + 1 == trace.len() { 0 } else { i + 1 };
        black_box(e.bound_s());
    };
    for _ in 0..WARM_UP {
        step(e);
    }
    let (mut cpu, mut wall) = (Vec::new(), Vec::new());
    for _ in 0..BATCHES {
        let (c0, w0) = (thread_cpu_ns(), Instant::now());
        for _ in 0..BATCH {
            step(e);
        }
        let (c1, w1) = (thread_cpu_ns(), w0.elapsed());
        cpu.push((c1 - c0) as f64 / BATCH as f64);
        wall.push(w1.as_nanos() as f64 / BATCH as f64);
    }
    (median(cpu), median(wall))
}

fn main() {
    // `cargo bench` passes `--bench`; nothing to parse.
    let gazebo = plant::compute_delay::builtin::values("gazebo_mpc_times").expect("bundled trace");
    println!("| estimator | trace | CPU ns/update | wall ns/update |");
    println!("| --- | --- | ---: | ---: |");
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
        let mut e = from_spec(spec).expect("spec");
        let (c, w) = measure(e.as_mut(), &gazebo);
        println!("| `{spec}` | gazebo_mpc_times | {c:.1} | {w:.1} |");
    }
    // The conformal mixture on the first trace of every load class of the evaluation family.
    for m in plant::compute_delay::family(6, plant::compute_delay::DEFAULT_FAMILY_SEED) {
        let t = m.generate().expect("family trace");
        for spec in ["conformal:0.01", "conformal:0.05"] {
            let mut e = from_spec(spec).expect("spec");
            let (c, w) = measure(e.as_mut(), &t);
            println!(
                "| `{spec}` | {} ({} samples, cycled) | {c:.1} | {w:.1} |",
                m.name(),
                m.len
            );
        }
    }
}
