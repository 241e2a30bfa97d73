//! Simulation speed of the dynamic model at 1 kHz, in simulated seconds per wall second.
//!
//! Each iteration simulates one second (1000 RK4 substeps) of a race car lapping a circle
//! under a fresh command every 10 ms (as a 100 Hz guard would send), with the `t_a` queue in
//! use. Criterion's throughput is set to one element per simulated millisecond, so the
//! reported `elem/s` divided by 1000 is simulated seconds per wall second.
//!
//! Also `Track::project` on the largest bundled track (`plant_track/project_berlin_2018`,
//! throughput in projections per second).
//!
//! Run: `cargo bench -p plant --bench sim_speed`

use std::hint::black_box;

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

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("plant_sim_speed");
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

criterion_group!(benches, bench, projection);
criterion_main!(benches);
