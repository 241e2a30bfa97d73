//! Simulation speed of the dynamic model at 1 kHz, in simulated seconds per wall second.
//!
//! Each iteration simulates one second (1000 RK4 substeps) of a car lapping a 40 m circle
//! under a fresh command every 10 ms (as a 100 Hz guard would send), with the `t_a` queue in
//! use. Criterion's throughput is one element per simulated millisecond, so the reported
//! `elem/s` divided by 1000 is simulated seconds per second.
//!
//! Two clocks: `plant_sim_speed` is wall time; `plant_sim_speed_cpu` is the benchmark thread's
//! own CPU time (`CLOCK_THREAD_CPUTIME_ID`), which is what one core delivers even when the
//! machine is shared with other work (wall time then also counts time the thread waited for a
//! core).
//!
//! Also `Track::project` on the largest bundled track (`plant_track/project_berlin_2018`,
//! throughput in projections per second).
//!
//! Run: `cargo bench -p plant --bench sim_speed`

use std::hint::black_box;

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use plant::sim::{InitialState, Plant, PlantConfig};
use plant::track::Track;
use plant::vehicle::VehicleParams;

fn one_simulated_second(plant: &mut Plant, track: &Track) {
    for _ in 0..100 {
        let s = plant.state();
        let p = track.project(s.x_m, s.y_m, s.yaw_rad);
        // Feed-forward for the 40 m circle plus lateral/heading feedback, and a speed hold at
        // 15 m/s (5.6 m/s^2 lateral), keep the car on the circle.
        let feed_forward = (plant.vehicle().wheelbase_m() / 40.0).atan();
        let steer =
            feed_forward - 0.1 * p.lateral_error_m.clamp(-2.0, 2.0) - 0.8 * p.heading_error_rad;
        plant.send_command(steer, 15.0 - s.vx_mps).unwrap();
        plant.advance(0.01).unwrap();
    }
}

fn sim_speed<M: Measurement>(c: &mut Criterion<M>, group: &str) {
    let mut g = c.benchmark_group(group);
    g.throughput(Throughput::Elements(1000));
    for (name, vehicle) in [
        ("race_car_dynamic_1khz", VehicleParams::race_car()),
        ("prius_dynamic_1khz", VehicleParams::prius()),
    ] {
        let track = Track::circle(40.0, 720, 10.0).unwrap();
        let cfg = PlantConfig {
            t_a_s: 0.02,
            substep_s: 1e-3,
            ..Default::default()
        };
        let mut plant =
            Plant::new(vehicle, cfg, InitialState::on_track(&track, 0.0, 15.0)).unwrap();
        g.bench_function(name, |b| {
            b.iter(|| {
                one_simulated_second(&mut plant, &track);
                black_box(plant.state());
            })
        });
        let s = plant.state();
        let p = track.project(s.x_m, s.y_m, s.yaw_rad);
        assert!(
            track.is_inside(&p) && s.speed_mps > 10.0,
            "the benchmark car left the circle: {s:?}"
        );
    }
    g.finish();
}

fn wall(c: &mut Criterion) {
    sim_speed(c, "plant_sim_speed");
}

fn cpu(c: &mut Criterion<ThreadCpuTime>) {
    sim_speed(c, "plant_sim_speed_cpu");
}

/// `Track::project` on the largest bundled track, at points scattered around the centre line
/// (policies call it once per query).
fn projection(c: &mut Criterion) {
    let track = Track::builtin("berlin_2018").unwrap();
    let points: Vec<(f64, f64)> = (0..1024)
        .map(|i| {
            let s = i as f64 * track.length_m() / 1024.0;
            let (x, y, h) = track.point_at(s);
            let off = ((i * 37) % 11) as f64 - 5.0;
            (x - off * h.sin(), y + off * h.cos())
        })
        .collect();
    let mut g = c.benchmark_group("plant_track");
    g.throughput(Throughput::Elements(points.len() as u64));
    g.bench_function("project_berlin_2018", |b| {
        b.iter(|| {
            for &(x, y) in &points {
                black_box(track.project(black_box(x), black_box(y), 0.0));
            }
        })
    });
    g.finish();
}

/// CPU time of the calling thread, in nanoseconds.
pub struct ThreadCpuTime;

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

extern "C" {
    // From the C library std already links; declared here to avoid a `libc` dependency for
    // one call in a benchmark.
    fn clock_gettime(clock_id: i32, tp: *mut Timespec) -> i32;
}

/// Linux `CLOCK_THREAD_CPUTIME_ID`.
const CLOCK_THREAD_CPUTIME_ID: i32 = 3;

fn thread_cpu_ns() -> u64 {
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec of the C layout on 64-bit Linux.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;

    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns().saturating_sub(start)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &CpuNsFormatter
    }
}

struct CpuNsFormatter;

impl ValueFormatter for CpuNsFormatter {
    fn scale_values(&self, typical_ns: f64, values: &mut [f64]) -> &'static str {
        let (div, unit) = if typical_ns < 1e3 {
            (1.0, "ns (cpu)")
        } else if typical_ns < 1e6 {
            (1e3, "µs (cpu)")
        } else {
            (1e6, "ms (cpu)")
        };
        values.iter_mut().for_each(|v| *v /= div);
        unit
    }

    fn scale_throughputs(&self, _typical: f64, t: &Throughput, values: &mut [f64]) -> &'static str {
        let per = match *t {
            Throughput::Elements(n)
            | Throughput::Bytes(n)
            | Throughput::BytesDecimal(n)
            | Throughput::Bits(n) => n as f64,
        };
        values.iter_mut().for_each(|v| *v = per * 1e9 / *v / 1e6);
        "Melem/s (cpu)"
    }

    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

criterion_group!(wall_benches, wall, projection);
criterion_group! {
    name = cpu_benches;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = cpu
}
criterion_main!(wall_benches, cpu_benches);
