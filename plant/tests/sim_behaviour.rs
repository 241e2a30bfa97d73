//! The simulator's contract: safe stop, command limits, clock and input errors.

use plant::sim::{InitialState, Plant, PlantConfig, SimError};
use plant::vehicle::VehicleParams;

fn prius(t_a_s: f64, speed_mps: f64) -> Plant {
    Plant::new(
        VehicleParams::prius(),
        PlantConfig {
            t_a_s,
            ..Default::default()
        },
        InitialState {
            speed_mps,
            ..Default::default()
        },
    )
    .unwrap()
}

#[test]
fn safe_stop_brakes_to_rest_holds_steering_and_drops_commands_in_flight() {
    let v = VehicleParams::prius();
    let mut p = prius(0.05, 15.0);
    p.send_command(0.05, 0.0).unwrap();
    p.advance(0.2).unwrap();
    // A command in flight that the safe stop must drop.
    p.send_command(-0.2, 2.0).unwrap();
    assert_eq!(p.pending_commands(), 1);
    p.safe_stop();
    assert!(p.is_safe_stopped());
    assert_eq!(p.pending_commands(), 0);
    let s = p.state();
    assert_eq!(
        (s.applied_steering_rad, s.applied_accel_mps2),
        (0.05, -v.brake_max_mps2)
    );
    assert!(s.safe_stop);
    p.advance(5.0).unwrap();
    let s = p.state();
    assert_eq!(s.vx_mps, 0.0, "{s:?}");
    assert_eq!(s.applied_steering_rad, 0.05);
    assert!((s.steering_actual_rad - 0.05).abs() < 1e-9);
    // A new command ends the safe stop once it takes effect, t_a later.
    p.send_command(0.0, 1.0).unwrap();
    p.advance(0.049).unwrap();
    assert!(p.is_safe_stopped());
    p.advance(0.001).unwrap();
    assert!(!p.is_safe_stopped());
    assert_eq!(p.state().applied_accel_mps2, 1.0);
}

#[test]
fn commands_are_clamped_to_the_actuator_limits() {
    let v = VehicleParams::prius();
    let mut p = prius(0.0, 10.0);
    p.send_command(2.0, 50.0).unwrap();
    let s = p.state();
    assert_eq!(
        (s.applied_steering_rad, s.applied_accel_mps2),
        (v.steering_max_rad, v.accel_max_mps2)
    );
    p.send_command(-2.0, -50.0).unwrap();
    let s = p.state();
    assert_eq!(
        (s.applied_steering_rad, s.applied_accel_mps2),
        (-v.steering_max_rad, -v.brake_max_mps2)
    );
}

#[test]
fn clock_and_input_errors() {
    let mut p = prius(0.0, 0.0);
    p.advance_to(1_000_000).unwrap();
    assert!(matches!(
        p.advance_to(999_999),
        Err(SimError::TimeReversal { .. })
    ));
    assert!(matches!(p.advance(-0.1), Err(SimError::BadStep { .. })));
    assert!(matches!(p.advance(f64::NAN), Err(SimError::BadStep { .. })));
    assert!(matches!(
        p.send_command(f64::NAN, 0.0),
        Err(SimError::NonFinite {
            field: "steering_rad",
            ..
        })
    ));
    assert!(matches!(
        p.send_command(0.0, f64::INFINITY),
        Err(SimError::NonFinite {
            field: "accel_mps2",
            ..
        })
    ));
    assert_eq!(p.time_ns(), 1_000_000);
}

#[test]
fn construction_errors_name_the_field() {
    let bad = |cfg: PlantConfig, init: InitialState| {
        Plant::new(VehicleParams::prius(), cfg, init)
            .unwrap_err()
            .to_string()
    };
    let ok = InitialState::default();
    assert!(bad(
        PlantConfig {
            t_a_s: -0.1,
            ..Default::default()
        },
        ok
    )
    .contains("t_a_s"));
    assert!(bad(
        PlantConfig {
            substep_s: 0.002,
            ..Default::default()
        },
        ok
    )
    .contains("substep_s"));
    let mut noisy = PlantConfig::default();
    noisy.noise.yaw_rad = -1.0;
    assert!(bad(noisy, ok).contains("sensor_noise.yaw_rad"));
    assert!(bad(
        PlantConfig::default(),
        InitialState {
            speed_mps: -1.0,
            ..ok
        }
    )
    .contains("speed_mps"));
    assert!(bad(
        PlantConfig::default(),
        InitialState {
            x_m: f64::NAN,
            ..ok
        }
    )
    .contains("x_m"));
    assert!(bad(
        PlantConfig::default(),
        InitialState {
            steering_rad: 1.0,
            ..ok
        }
    )
    .contains("steering_rad"));
    let mut v = VehicleParams::prius();
    v.lf_m = 0.0;
    let e = Plant::new(v, PlantConfig::default(), ok).unwrap_err();
    assert!(e.to_string().contains("vehicle.lf_m"), "{e}");
}

#[test]
fn measurement_without_noise_is_the_exact_state() {
    let mut p = prius(0.0, 7.0);
    p.send_command(0.1, 0.5).unwrap();
    p.advance(1.234).unwrap();
    assert_eq!(p.measure(), p.state());
}
