//! Property tests: projection invariants, no NaN at any speed (including 0), chunking
//! independence and the exact `t_a` of the command queue. Fixed seed, so runs repeat.

use std::sync::OnceLock;

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

use plant::kinematic::{self, KinematicParams, KinematicState};
use plant::sim::{InitialState, Plant, PlantConfig};
use plant::track::Track;
use plant::vehicle::VehicleParams;

fn config(cases: u32) -> Config {
    Config {
        cases,
        rng_seed: RngSeed::Fixed(0x5eed_de1a),
        failure_persistence: None,
        ..Config::default()
    }
}

fn tracks() -> &'static [Track] {
    static T: OnceLock<Vec<Track>> = OnceLock::new();
    T.get_or_init(|| {
        Track::builtin_names()
            .iter()
            .map(|n| Track::builtin(n).unwrap())
            .collect()
    })
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn projection_is_the_nearest_centre_line_point(
        which in 0usize..4,
        u in 0.0f64..1.0,
        v in 0.0f64..1.0,
        yaw in -10.0f64..10.0,
        probes in proptest::collection::vec(0.0f64..1.0, 20),
    ) {
        let t = &tracks()[which];
        let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in t.points() {
            lo_x = lo_x.min(p.x_m); lo_y = lo_y.min(p.y_m);
            hi_x = hi_x.max(p.x_m); hi_y = hi_y.max(p.y_m);
        }
        // Anywhere in the bounding box plus 50 m (also outside the search grid).
        let x = lo_x - 50.0 + u * (hi_x - lo_x + 100.0);
        let y = lo_y - 50.0 + v * (hi_y - lo_y + 100.0);
        let p = t.project(x, y, yaw);
        prop_assert!(p.s_m >= 0.0 && p.s_m < t.length_m());
        prop_assert!(p.heading_error_rad > -std::f64::consts::PI && p.heading_error_rad <= std::f64::consts::PI);
        let (fx, fy, _) = t.point_at(p.s_m);
        let d = (x - fx).hypot(y - fy);
        prop_assert!((d - p.lateral_error_m.abs()).abs() < 1e-6, "foot at distance {} vs {:?}", d, p);
        // No centre-line point is nearer.
        for q in probes {
            let (qx, qy, _) = t.point_at(q * t.length_m());
            prop_assert!((x - qx).hypot(y - qy) >= d - 1e-9);
        }
        prop_assert_eq!(t.is_inside(&p), p.lateral_error_m <= p.half_width_left_m && -p.lateral_error_m <= p.half_width_right_m);
    }

    #[test]
    fn small_offsets_from_the_centre_line_project_back(
        which in 0usize..4,
        u in 0.0f64..1.0,
        offset in -0.9f64..0.9,
    ) {
        let t = &tracks()[which];
        let s = u * t.length_m();
        let (x, y, h) = t.point_at(s);
        let p = t.project(x - offset * h.sin(), y + offset * h.cos(), h);
        // The interpolated heading is within half a vertex turn of the segment's, so the
        // offset direction is off the segment normal by a few hundredths of a radian.
        prop_assert!((p.lateral_error_m - offset).abs() <= 0.01 * offset.abs() + 1e-9, "{:?} offset {}", p, offset);
        prop_assert!(t.signed_s_difference_m(s, p.s_m).abs() <= 0.1 * offset.abs() + 1e-9, "{:?} s {}", p, s);
        prop_assert!(p.heading_error_rad.abs() < 0.1);
    }

    #[test]
    fn kinematic_steps_are_finite_and_never_reverse(
        v in 0.0f64..100.0,
        delta_a in -1.2f64..1.2,
        delta in -1.2f64..1.2,
        accel in -30.0f64..30.0,
        dt in 0.0f64..0.5,
        yaw in -10.0f64..10.0,
    ) {
        let p = KinematicParams::default();
        let s = KinematicState { x_m: 1.0, y_m: 2.0, yaw_rad: yaw, v_mps: v, delta_a_rad: delta_a };
        for n in [kinematic::step_with_lag(&p, &s, delta, accel, dt), kinematic::step_ideal(&p, &s, delta, accel, dt)] {
            prop_assert!(n.x_m.is_finite() && n.y_m.is_finite() && n.yaw_rad.is_finite());
            prop_assert!(n.v_mps >= 0.0);
            // The chord is never longer than the travel.
            let (l, _) = kinematic::travel_m(v, accel, dt);
            prop_assert!((n.x_m - 1.0).hypot(n.y_m - 2.0) <= l + 1e-9);
        }
        // The lag moves towards the command without overshoot.
        let lagged = kinematic::step_with_lag(&p, &s, delta, accel, dt).delta_a_rad;
        prop_assert!((lagged - delta).abs() <= (delta_a - delta).abs() + 1e-15);
    }
}

fn preset(i: usize) -> VehicleParams {
    [
        VehicleParams::prius(),
        VehicleParams::race_car(),
        VehicleParams::kinematic(),
    ][i]
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn no_nan_at_any_speed_including_standstill(
        which in 0usize..3,
        speed in prop_oneof![Just(0.0), 0.0f64..0.5, 0.0f64..90.0],
        steering0 in -0.35f64..0.35,
        commands in proptest::collection::vec((-2.0f64..2.0, -40.0f64..40.0, 1u64..400), 1..12),
    ) {
        let v = preset(which);
        let mut p = Plant::new(v, PlantConfig { t_a_s: 0.01, ..Default::default() }, InitialState { speed_mps: speed, steering_rad: steering0, ..Default::default() }).unwrap();
        for (steer, accel, ms) in commands {
            p.send_command(steer, accel).unwrap();
            p.advance(ms as f64 * 1e-3).unwrap();
            let s = p.state();
            for x in [s.x_m, s.y_m, s.yaw_rad, s.speed_mps, s.vx_mps, s.vy_mps, s.yaw_rate_radps, s.steering_actual_rad, s.slip_angle_rad] {
                prop_assert!(x.is_finite(), "{:?}", s);
            }
            prop_assert!(s.vx_mps >= 0.0);
            prop_assert!(s.steering_actual_rad.abs() <= v.steering_max_rad);
            prop_assert!(s.applied_steering_rad.abs() <= v.steering_max_rad);
            prop_assert!(s.applied_accel_mps2 <= v.accel_max_mps2 && s.applied_accel_mps2 >= -v.brake_max_mps2);
        }
    }

    #[test]
    fn trajectory_does_not_depend_on_how_time_is_chunked(
        which in 0usize..3,
        t_a_ms in 0u64..80,
        commands in proptest::collection::vec((-0.3f64..0.3, -3.0f64..3.0, 1u64..50_000_000), 1..10),
        chunks in proptest::collection::vec(1u64..7_000_000, 1..40),
    ) {
        let v = preset(which);
        let cfg = PlantConfig { t_a_s: t_a_ms as f64 * 1e-3, ..Default::default() };
        let init = InitialState { speed_mps: 10.0, ..Default::default() };
        let mut a = Plant::new(v, cfg, init).unwrap();
        let mut b = Plant::new(v, cfg, init).unwrap();
        for (steer, accel, dt_ns) in commands {
            a.send_command(steer, accel).unwrap();
            b.send_command(steer, accel).unwrap();
            let target = a.time_ns() + dt_ns;
            a.advance_to(target).unwrap();
            // b gets there in uneven pieces.
            for c in &chunks {
                let next = (b.time_ns() + c).min(target);
                b.advance_to(next).unwrap();
            }
            b.advance_to(target).unwrap();
            prop_assert_eq!(a.state(), b.state());
        }
    }

    #[test]
    fn a_command_takes_effect_exactly_t_a_after_it_is_received(
        t_a_ns in 1u64..200_000_000,
        send_ns in 0u64..100_000_000,
        steer in 0.01f64..0.3,
    ) {
        let v = VehicleParams::prius();
        let cfg = PlantConfig { t_a_s: t_a_ns as f64 * 1e-9, ..Default::default() };
        let mut p = Plant::new(v, cfg, InitialState { speed_mps: 5.0, ..Default::default() }).unwrap();
        p.advance_to(send_ns).unwrap();
        p.send_command(steer, 0.0).unwrap();
        p.advance_to(send_ns + t_a_ns - 1).unwrap();
        prop_assert_eq!(p.state().applied_steering_rad, 0.0);
        prop_assert_eq!(p.state().steering_actual_rad, 0.0);
        p.advance_to(send_ns + t_a_ns).unwrap();
        prop_assert_eq!(p.state().applied_steering_rad, steer);
    }
}

#[test]
fn measurement_noise_is_seeded() {
    let cfg = PlantConfig {
        noise: plant::sim::SensorNoise {
            position_m: 0.1,
            yaw_rad: 0.01,
            speed_mps: 0.1,
            ..Default::default()
        },
        seed: 42,
        ..Default::default()
    };
    let init = InitialState {
        speed_mps: 10.0,
        ..Default::default()
    };
    let run = |seed: u64| {
        let mut p = Plant::new(VehicleParams::prius(), PlantConfig { seed, ..cfg }, init).unwrap();
        (0..200)
            .map(|_| {
                p.advance(0.01).unwrap();
                let m = p.measure();
                (m.x_m - p.state().x_m, m.vx_mps - p.state().vx_mps)
            })
            .collect::<Vec<_>>()
    };
    let a = run(42);
    assert_eq!(a, run(42));
    assert_ne!(a, run(43));
    // Sample standard deviation of the position noise close to 0.1 m (200 samples: +-15%).
    let n = a.len() as f64;
    let mean = a.iter().map(|e| e.0).sum::<f64>() / n;
    let sd = (a.iter().map(|e| (e.0 - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    assert!((sd - 0.1).abs() < 0.015, "{sd}");
}
