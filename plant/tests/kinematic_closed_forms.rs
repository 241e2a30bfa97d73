//! The kinematic preset (exactly the paper's Eq. 1) against closed forms (issue part 5).

use plant::kinematic::{self, lag_response, KinematicParams, KinematicState};
use plant::sim::{InitialState, Plant, PlantConfig};
use plant::vehicle::VehicleParams;

fn kinematic_plant(cfg: PlantConfig, initial: InitialState) -> Plant {
    Plant::new(VehicleParams::kinematic(), cfg, initial).unwrap()
}

#[test]
fn straight_line_at_constant_speed() {
    let yaw = 0.3;
    let mut p = kinematic_plant(
        PlantConfig::default(),
        InitialState {
            x_m: 1.0,
            y_m: 2.0,
            yaw_rad: yaw,
            speed_mps: 10.0,
            steering_rad: 0.0,
        },
    );
    p.send_command(0.0, 0.0).unwrap();
    for i in 1..=50 {
        p.advance(0.1).unwrap();
        let s = p.state();
        let d = 10.0 * 0.1 * i as f64;
        assert!((s.x_m - (1.0 + d * yaw.cos())).abs() < 1e-9, "{s:?}");
        assert!((s.y_m - (2.0 + d * yaw.sin())).abs() < 1e-9, "{s:?}");
        assert_eq!(s.yaw_rad, yaw);
        assert_eq!(s.speed_mps, 10.0);
    }
}

#[test]
fn constant_acceleration_travel() {
    // x = v0 t + a t^2 / 2 along the heading, v = v0 + a t.
    let mut p = kinematic_plant(
        PlantConfig::default(),
        InitialState {
            speed_mps: 2.0,
            ..Default::default()
        },
    );
    p.send_command(0.0, 1.5).unwrap();
    p.advance(4.0).unwrap();
    let s = p.state();
    assert!(
        (s.x_m - (2.0 * 4.0 + 0.5 * 1.5 * 16.0)).abs() < 1e-9,
        "{s:?}"
    );
    assert!((s.speed_mps - 8.0).abs() < 1e-12);
}

#[test]
fn braking_to_rest_covers_v_squared_over_2a() {
    let mut p = kinematic_plant(
        PlantConfig::default(),
        InitialState {
            speed_mps: 12.0,
            ..Default::default()
        },
    );
    p.send_command(0.0, -4.0).unwrap();
    p.advance(10.0).unwrap();
    let s = p.state();
    assert_eq!(s.speed_mps, 0.0);
    assert!((s.x_m - 144.0 / 8.0).abs() < 1e-9, "{s:?}");
}

#[test]
fn steady_state_circle_radius_is_l_over_cr_tan_delta() {
    for &(c_r, delta) in &[(1.0, 0.2), (0.8, -0.35), (1.0, 0.02)] {
        let mut v = VehicleParams::kinematic();
        v.c_r = c_r;
        let kp = v.kinematic_params();
        let radius = kp.wheelbase_m / (c_r * f64::tan(delta));
        let speed = 8.0;
        let mut p = Plant::new(
            v,
            PlantConfig::default(),
            InitialState {
                speed_mps: speed,
                steering_rad: delta,
                ..Default::default()
            },
        )
        .unwrap();
        // Start at the origin heading +x: the centre is at (0, R) (R signed).
        for _ in 0..200 {
            p.advance(0.05).unwrap();
            let s = p.state();
            let r = s.x_m.hypot(s.y_m - radius);
            assert!(
                (r - radius.abs()).abs() < 1e-9 * radius.abs(),
                "C_r={c_r} delta={delta}: {r} vs {radius}"
            );
            assert!((s.yaw_rate_radps - speed / radius).abs() < 1e-12);
        }
    }
}

#[test]
fn steering_step_response_is_one_minus_exp() {
    // d(delta_a)/dt = K (delta - delta_a) from rest: delta_a(t) = delta (1 - e^{-K t}),
    // and with t_a the response starts t_a after the command.
    for &t_a_s in &[0.0, 0.05] {
        let cfg = PlantConfig {
            t_a_s,
            ..Default::default()
        };
        let mut p = kinematic_plant(
            cfg,
            InitialState {
                speed_mps: 5.0,
                ..Default::default()
            },
        );
        let delta = 0.3;
        let k = VehicleParams::kinematic().k_delta_per_s;
        p.send_command(delta, 0.0).unwrap();
        for i in 1..=300 {
            // Off-grid sampling times check the between-grid state, too.
            let t_s = i as f64 * 0.000_7;
            p.advance_to((t_s * 1e9).round() as u64).unwrap();
            let expected = if t_s <= t_a_s {
                0.0
            } else {
                delta * (1.0 - (-k * (t_s - t_a_s)).exp())
            };
            let got = p.state().steering_actual_rad;
            assert!(
                (got - expected).abs() < 1e-12,
                "t_a={t_a_s} t={t_s}: {got} vs {expected}"
            );
        }
    }
}

#[test]
fn plant_equals_eq1_recursion_at_its_step() {
    // With substep = the guard's dt = 0.04 s and commands on that grid, the plant is the
    // Eq. (1) recursion itself, bit for bit.
    let dt = 0.04;
    let v = VehicleParams::kinematic();
    let kp = v.kinematic_params();
    let cfg = PlantConfig {
        substep_s: dt,
        ..Default::default()
    };
    let mut p = Plant::new(
        v,
        cfg,
        InitialState {
            speed_mps: 6.0,
            ..Default::default()
        },
    )
    .unwrap();
    let mut k = KinematicState {
        v_mps: 6.0,
        ..Default::default()
    };
    for i in 0..200 {
        let steer = 0.3 * (i as f64 * 0.13).sin();
        let accel = 1.5 * (i as f64 * 0.07).cos();
        p.send_command(steer, accel).unwrap();
        p.advance(dt).unwrap();
        k = kinematic::step_with_lag(&kp, &k, steer, accel, dt);
        let s = p.state();
        assert_eq!(
            (s.x_m, s.y_m, s.speed_mps, s.steering_actual_rad),
            (k.x_m, k.y_m, k.v_mps, k.delta_a_rad)
        );
        assert!((s.yaw_rad - plant::track::wrap_angle_rad(k.yaw_rad)).abs() < 1e-12);
    }
}

#[test]
fn ideal_step_is_lag_step_with_instant_steering() {
    let p = KinematicParams::default();
    let s = KinematicState {
        x_m: 3.0,
        y_m: -1.0,
        yaw_rad: 2.0,
        v_mps: 7.0,
        delta_a_rad: 0.25,
    };
    let ideal = kinematic::step_ideal(&p, &s, 0.25, 0.5, 0.1);
    let lagged = kinematic::step_with_lag(&p, &s, 0.25, 0.5, 0.1);
    assert_eq!(ideal, lagged);
    // A different command: the ideal step turns on it at once, the lagged one on delta_a.
    let ideal = kinematic::step_ideal(&p, &s, -0.1, 0.0, 0.1);
    assert_eq!(ideal.delta_a_rad, -0.1);
    assert!((ideal.yaw_rad - (2.0 + 0.7 * f64::tan(-0.1) / 3.0)).abs() < 1e-15);
}

#[test]
fn lag_response_solves_its_ode() {
    // Two half steps equal one full step (the exact solution is a semigroup), and the
    // derivative at 0 is K (delta - delta_a).
    let (d, a, k) = (0.4, -0.1, 30.0);
    let full = lag_response(d, a, k, 0.02);
    let half = lag_response(d, lag_response(d, a, k, 0.01), k, 0.01);
    assert!((full - half).abs() < 1e-15);
    let h = 1e-7;
    let slope = (lag_response(d, a, k, h) - a) / h;
    assert!((slope - k * (d - a)).abs() < 1e-4 * k * (d - a));
}
