//! Inference cost (goal: median <= 1 us for `act`): the MLP forward pass alone, the features
//! (projection + look-ahead waypoint), and the whole `DrivingPolicy::act`.
//!
//! `cargo bench -p policy_example --bench inference`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use ipc_schema::VehicleState;
use plant::track::Track;
use policy_example::mlp::Features;
use policy_example::{DrivingPolicy, PolicyConfig};

fn states(p: &DrivingPolicy) -> Vec<VehicleState> {
    (0..256)
        .map(|i| {
            let (x, y, th) = p.track().point_at(i as f64 * 9.1);
            VehicleState {
                x_m: x + ((i % 9) as f64 - 4.0) * 0.2,
                y_m: y - ((i % 5) as f64 - 2.0) * 0.2,
                yaw_rad: th + ((i % 7) as f64 - 3.0) * 0.02,
                speed_mps: 10.0 + (i % 50) as f64,
                ..Default::default()
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let track = Track::builtin("berlin_2018").expect("bundled track");
    let policy = DrivingPolicy::builtin("mlp", track, PolicyConfig::builtin("mlp").expect("cfg"))
        .expect("builtin weights");
    let xs = states(&policy);
    let features: Vec<Features> = xs
        .iter()
        .map(|s| {
            policy
                .course()
                .observe(s.x_m, s.y_m, s.yaw_rad, s.speed_mps)
                .features
        })
        .collect();

    let mut i = 0usize;
    c.bench_function("mlp_forward", |b| {
        b.iter(|| {
            i = (i + 1) % features.len();
            black_box(policy.mlp().forward(black_box(&features[i])))
        })
    });
    let mut i = 0usize;
    c.bench_function("features_berlin", |b| {
        b.iter(|| {
            i = (i + 1) % xs.len();
            let s = black_box(&xs[i]);
            black_box(
                policy
                    .course()
                    .observe(s.x_m, s.y_m, s.yaw_rad, s.speed_mps),
            )
        })
    });
    let mut i = 0usize;
    c.bench_function("act_berlin", |b| {
        b.iter(|| {
            i = (i + 1) % xs.len();
            black_box(policy.act(black_box(&xs[i])))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
