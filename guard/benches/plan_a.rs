//! Cost of Plan A's per-cycle pieces (issue 11, item 6).
//!
//! - `plan_a/mpc_n{8,20}`: the nominal MPC QP (`guard::plan_a::mpc::solve`): LTV
//!   linearisation along the shifted previous solution, set-up and solve, on a straight-road
//!   reference with a lane as the region. Goal: median <= 300 us at N = 8, <= 1 ms at N = 20.
//! - `plan_a/iris_exp_a`: one IRIS region around a point of Experiment A's path (one box
//!   inflated by a 1.5 m covering disc and a 0.2 m tube).
//! - `plan_a/cycle_n20`: tube lookup and tightening from a prebuilt table, IRIS, QP.
//!
//! After the criterion groups a plain timing loop (500 samples after 50 warm-up) prints median,
//! p99 and max per case:
//!
//! `cargo bench -p guard --bench plan_a`

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, Criterion};
use guard::plan_a::iris::{grow_region, inflate, IrisOptions};
use guard::plan_a::mpc::{solve, Linearisation, MpcInput, MpcParams, MpcSolution, Tightening};
use guard::plan_a::polygon::{ConvexPolygon, HalfPlane};
use guard::plan_a::tube::{TubeParams, TubeTable};
use guard::plan_a::zonotope::Zonotope;
use nalgebra::{DVector, Vector2};
use plant::kinematic::KinematicParams;

struct Case {
    params: MpcParams,
    x0: DVector<f64>,
    reference: Vec<DVector<f64>>,
    guess: (Vec<DVector<f64>>, Vec<DVector<f64>>),
    planes: Vec<HalfPlane>,
    tightening: Tightening,
}

fn case(n: usize) -> Case {
    let params = MpcParams {
        horizon: n,
        ..MpcParams::default()
    };
    let kin = KinematicParams::default();
    let x0 = DVector::from_vec(vec![0.0, 0.8, 0.05, 7.0, 0.0]);
    let reference: Vec<_> = (0..=n)
        .map(|k| DVector::from_vec(vec![0.8 + 0.8 * k as f64, 0.0, 0.0, 8.0, 0.0]))
        .collect();
    let planes = vec![
        HalfPlane {
            a: Vector2::new(0.0, 1.0),
            b: 2.0,
        },
        HalfPlane {
            a: Vector2::new(0.0, -1.0),
            b: 2.0,
        },
    ];
    let tightening = Tightening {
        u_up: [0.3, 0.05],
        u_down: [0.3, 0.05],
        v_up: 0.5,
        v_down: 0.5,
        planes: vec![0.3, 0.3],
    };
    // A warm previous solution: solve once from the rollout guess, then shift it.
    let first = solve(
        &params,
        &kin,
        &MpcInput {
            x0: &x0,
            reference: &reference,
            guess: None,
            planes: &planes,
            tightening: &tightening,
            linearisation: Linearisation::Trajectory,
        },
    )
    .expect("benchmark case solves");
    let guess = first.shifted();
    Case {
        params,
        x0,
        reference,
        guess,
        planes,
        tightening,
    }
}

fn run(c: &Case, kin: &KinematicParams) -> MpcSolution {
    solve(
        &c.params,
        kin,
        &MpcInput {
            x0: &c.x0,
            reference: &c.reference,
            guess: Some((&c.guess.0, &c.guess.1)),
            planes: &c.planes,
            tightening: &c.tightening,
            linearisation: Linearisation::Trajectory,
        },
    )
    .expect("benchmark case solves")
}

struct Scene {
    inflated: Vec<ConvexPolygon>,
    bounds: ConvexPolygon,
    seed: Vector2<f64>,
}

fn scene() -> Scene {
    let obstacle = ConvexPolygon::rectangle(22.0, -18.0, 32.0, -10.0).unwrap();
    let car = ConvexPolygon::disc_cover(Vector2::zeros(), 1.5, 16).unwrap();
    let tube = ConvexPolygon::rectangle(-0.2, -0.2, 0.2, 0.2).unwrap();
    Scene {
        inflated: inflate(&[obstacle], &[&car, &tube]),
        bounds: ConvexPolygon::rectangle(-8.0, -30.0, 52.0, 10.0).unwrap(),
        seed: Vector2::new(12.2, -10.3),
    }
}

fn table() -> TubeTable {
    let w = Zonotope::from_box(&[0.0; 5], &[0.08, 0.08, 0.005, 0.03, 1e-4]).unwrap();
    TubeTable::build(&KinematicParams::default(), &w, TubeParams::default()).unwrap()
}

/// One cycle: tube support values for the current state from the table, IRIS around the
/// state, the region's planes tightened by the tube's position support, the QP.
fn cycle(c: &Case, kin: &KinematicParams, t: &TubeTable, s: &Scene) -> MpcSolution {
    let (yaw, v, d) = (c.x0[2], c.x0[3], c.x0[4]);
    let (u_up, u_down) = t.cell_input_support(v, d);
    let e_v = DVector::from_vec(vec![0.0, 0.0, 0.0, 1.0, 0.0]);
    let v_up = t.cell_support(yaw, v, d, &e_v);
    let v_down = t.cell_support(yaw, v, d, &(-e_v));
    let seed = s.seed;
    let region = grow_region(seed, &s.inflated, &s.bounds, &IrisOptions::default()).unwrap();
    let tight: Vec<f64> = region
        .planes
        .iter()
        .map(|h| {
            t.cell_support(
                yaw,
                v,
                d,
                &DVector::from_vec(vec![h.a.x, h.a.y, 0.0, 0.0, 0.0]),
            )
        })
        .collect();
    // The benchmark's car is on a straight road, not in the scene; only the cost of the
    // region's planes matters here, so they are shifted to the car (same count and shape).
    let shift = Vector2::new(c.x0[0], c.x0[1]) - seed;
    let planes: Vec<HalfPlane> = region
        .planes
        .iter()
        .map(|h| HalfPlane {
            a: h.a,
            b: h.b + h.a.dot(&shift),
        })
        .collect();
    let tightening = Tightening {
        u_up,
        u_down,
        v_up,
        v_down,
        planes: tight,
    };
    solve(
        &c.params,
        kin,
        &MpcInput {
            x0: &c.x0,
            reference: &c.reference,
            guess: Some((&c.guess.0, &c.guess.1)),
            planes: &planes,
            tightening: &tightening,
            linearisation: Linearisation::Trajectory,
        },
    )
    .expect("cycle solves")
}

fn bench(cr: &mut Criterion) {
    let kin = KinematicParams::default();
    let mut g = cr.benchmark_group("plan_a");
    for n in [8, 20] {
        let c = case(n);
        g.bench_function(format!("mpc_n{n}"), |b| b.iter(|| black_box(run(&c, &kin))));
    }
    let s = scene();
    g.bench_function("iris_exp_a", |b| {
        b.iter(|| {
            black_box(grow_region(
                s.seed,
                &s.inflated,
                &s.bounds,
                &IrisOptions::default(),
            ))
        })
    });
    let t = table();
    let c20 = case(20);
    g.bench_function("cycle_n20", |b| {
        b.iter(|| black_box(cycle(&c20, &kin, &t, &s)))
    });
    g.finish();
}

fn percentiles(name: &str, mut f: impl FnMut()) {
    for _ in 0..50 {
        f();
    }
    let mut v: Vec<Duration> = (0..500)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed()
        })
        .collect();
    v.sort();
    let at = |q: f64| v[((q * v.len() as f64) as usize).min(v.len() - 1)];
    println!(
        "{name}: median {:?}  p99 {:?}  max {:?}",
        at(0.5),
        at(0.99),
        v[v.len() - 1]
    );
}

fn timing_loop() {
    let kin = KinematicParams::default();
    for n in [8, 20] {
        let c = case(n);
        let it = run(&c, &kin).iterations;
        percentiles(&format!("mpc_n{n} ({it} IPM iterations)"), || {
            black_box(run(&c, &kin));
        });
    }
    let s = scene();
    percentiles("iris_exp_a", || {
        black_box(grow_region(s.seed, &s.inflated, &s.bounds, &IrisOptions::default()).unwrap());
    });
    let t = table();
    let c20 = case(20);
    percentiles("cycle_n20", || {
        black_box(cycle(&c20, &kin, &t, &s));
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().measurement_time(Duration::from_secs(2)).sample_size(30);
    targets = bench
}

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    timing_loop();
}
