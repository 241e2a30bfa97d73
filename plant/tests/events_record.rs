//! Events (laps, off track, loss of control) and the CSV / JSON run record.

use std::f64::consts::PI;

use plant::events::{EventConfig, EventKind};
use plant::record::{Recorder, Summary, CSV_COLUMNS};
use plant::sim::{InitialState, Plant, PlantConfig};
use plant::track::Track;
use plant::vehicle::VehicleParams;

const R: f64 = 40.0;

/// Runs `plant` for `t_s` with a fixed command, recording at 100 Hz.
fn run(
    track: &Track,
    plant: &mut Plant,
    steering_rad: f64,
    accel_mps2: f64,
    t_s: f64,
    csv: Option<&mut Vec<u8>>,
) -> Summary {
    let mut rec = Recorder::new(EventConfig::default(), csv).unwrap();
    rec.step(track, &plant.state()).unwrap();
    plant.send_command(steering_rad, accel_mps2).unwrap();
    for _ in 0..(t_s * 100.0).round() as usize {
        plant.advance(0.01).unwrap();
        rec.step(track, &plant.state()).unwrap();
    }
    rec.finish().unwrap()
}

fn kinematic_on_circle(track: &Track, radius_m: f64, reverse: bool) -> (Plant, f64) {
    let v = VehicleParams::kinematic();
    let delta = (v.wheelbase_m() / radius_m).atan() * if reverse { -1.0 } else { 1.0 };
    let mut init = InitialState::on_track_offset(track, 0.0, R - radius_m, 0.0, 10.0);
    if reverse {
        init.yaw_rad += PI;
    }
    init.steering_rad = delta;
    (Plant::new(v, PlantConfig::default(), init).unwrap(), delta)
}

#[test]
fn laps_are_counted_with_their_times() {
    let track = Track::circle(R, 720, 5.0).unwrap();
    let (mut p, delta) = kinematic_on_circle(&track, R, false);
    let s = run(&track, &mut p, delta, 0.0, 60.0, None);
    let lap_s = track.length_m() / 10.0;
    assert_eq!(s.laps_completed, 2, "{s:?}");
    for (i, t) in s.lap_times_s.iter().enumerate() {
        // Sampled at 100 Hz, and the polygon is slightly shorter than the driven circle.
        assert!((t - lap_s).abs() < 0.05, "lap {i}: {t} vs {lap_s}");
    }
    assert!((s.distance_m - 600.0).abs() < 1.0, "{}", s.distance_m);
    assert_eq!(s.off_track_events, 0);
    assert_eq!(s.loss_of_control_events, 0);
    assert!(
        s.max_abs_lateral_error_m < 0.05,
        "{}",
        s.max_abs_lateral_error_m
    );
}

#[test]
fn driving_the_wrong_way_completes_no_lap() {
    let track = Track::circle(R, 720, 5.0).unwrap();
    let (mut p, delta) = kinematic_on_circle(&track, R, true);
    // Heading error is pi: a loss of control by the heading rule; progress is negative.
    let s = run(&track, &mut p, delta, 0.0, 60.0, None);
    assert_eq!(s.laps_completed, 0);
    assert!((s.distance_m + 600.0).abs() < 1.0, "{}", s.distance_m);
    assert_eq!(s.loss_of_control_events, 1);
}

#[test]
fn constant_offset_gives_that_rms_and_max() {
    let track = Track::circle(R, 3600, 5.0).unwrap();
    let offset = 1.5;
    let (mut p, delta) = kinematic_on_circle(&track, R - offset, false);
    let s = run(&track, &mut p, delta, 0.0, 20.0, None);
    let sag = R * (1.0 - (PI / 3600.0).cos());
    assert!(
        (s.rms_lateral_error_m - offset).abs() < sag + 1e-6,
        "{}",
        s.rms_lateral_error_m
    );
    assert!((s.max_abs_lateral_error_m - offset).abs() < sag + 1e-6);
}

#[test]
fn straight_on_leaves_a_circle_once() {
    let track = Track::circle(R, 720, 5.0).unwrap();
    let v = VehicleParams::kinematic();
    let mut p = Plant::new(
        v,
        PlantConfig::default(),
        InitialState::on_track(&track, 0.0, 10.0),
    )
    .unwrap();
    let s = run(&track, &mut p, 0.0, 0.0, 3.0, None);
    assert_eq!(s.off_track_events, 1, "{s:?}");
    let off = s.events.iter().find_map(|e| match e.kind {
        EventKind::OffTrack {
            lateral_error_m, ..
        } => Some((e.time_ns, lateral_error_m)),
        _ => None,
    });
    let (t_ns, lat) = off.unwrap();
    // Outwards is right of a counter-clockwise circle; 5 m outwards after sqrt(45^2-40^2) m.
    assert!(lat < -5.0 && lat > -5.2, "{lat}");
    let expected_s = (45f64.powi(2) - R * R).sqrt() / 10.0;
    assert!((t_ns as f64 * 1e-9 - expected_s).abs() < 0.011, "{t_ns}");
    assert!(s.time_off_track_s > 3.0 - expected_s - 0.05);
}

#[test]
fn spin_is_a_loss_of_control() {
    // A Prius with worn rear tyres (rear grip 0.8 of the front's: it oversteers at the
    // limit), asked at 30 m/s with 0.05 rad for 17 m/s^2 of a 8.8 m/s^2 car while the speed
    // loop adds throttle: it spins.
    let mut v = VehicleParams::prius();
    v.rear_tire.d = 0.8;
    // A track along the path the car would take with grip, so only the slide is an event.
    let track = Track::circle(v.wheelbase_m() / 0.05f64.tan(), 3600, 20.0).unwrap();
    let mut p = Plant::new(
        v,
        PlantConfig::default(),
        InitialState::on_track(&track, 0.0, 30.0),
    )
    .unwrap();
    let mut rec = Recorder::<Vec<u8>>::new(EventConfig::default(), None).unwrap();
    let mut lost = false;
    for _ in 0..1000 {
        let vx = p.state().vx_mps;
        p.send_command(0.05, 2.0 * (30.0 - vx)).unwrap();
        p.advance(0.01).unwrap();
        let ev = rec.step(&track, &p.state()).unwrap();
        lost |= ev
            .iter()
            .any(|e| matches!(e.kind, EventKind::LossOfControl { .. }));
    }
    let s = rec.finish().unwrap();
    assert!(lost);
    assert!(
        s.max_abs_slip_angle_rad > EventConfig::default().max_slip_angle_rad,
        "{s:?}"
    );
    // The same demand at a speed the tyres can hold is no event.
    let mut p = Plant::new(
        v,
        PlantConfig::default(),
        InitialState::on_track(&track, 0.0, 10.0),
    )
    .unwrap();
    let s = run(&track, &mut p, 0.05, 0.2, 10.0, None);
    assert_eq!(s.loss_of_control_events, 0, "{s:?}");
}

#[test]
fn a_car_braking_to_a_standstill_has_no_slip_spike_in_its_summary() {
    // A Prius in a gentle turn brakes from 10 m/s to a stop and stands. At a standstill the
    // body slip atan2(v_y, v_x) is the angle of noise (it read pi/2): only slip while moving
    // counts.
    let v = VehicleParams::prius();
    let track = Track::circle(v.wheelbase_m() / 0.03f64.tan(), 3600, 20.0).unwrap();
    let mut p = Plant::new(
        v,
        PlantConfig::default(),
        InitialState::on_track(&track, 0.0, 10.0),
    )
    .unwrap();
    let s = run(&track, &mut p, 0.03, -4.0, 6.0, None);
    assert!(p.state().speed_mps.abs() < 0.05, "{:?}", p.state());
    assert!(
        s.max_abs_slip_angle_rad < 0.1,
        "max slip {} rad",
        s.max_abs_slip_angle_rad
    );
    assert_eq!(s.loss_of_control_events, 0);
}

#[test]
fn csv_rows_hold_the_states() {
    let track = Track::circle(R, 720, 5.0).unwrap();
    let (mut p, delta) = kinematic_on_circle(&track, R, false);
    let mut csv = Vec::new();
    let s = run(&track, &mut p, delta, 0.5, 2.0, Some(&mut csv));
    let text = String::from_utf8(csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0].split(',').collect::<Vec<_>>(), CSV_COLUMNS);
    assert_eq!(lines.len() as u64, 1 + s.samples);
    assert_eq!(s.samples, 201);
    let last: Vec<f64> = lines
        .last()
        .unwrap()
        .split(',')
        .map(|f| f.parse().unwrap())
        .collect();
    assert_eq!(last.len(), CSV_COLUMNS.len());
    let st = p.state();
    assert_eq!(last[0], 2.0);
    assert_eq!(last[1], st.x_m);
    assert_eq!(last[4], st.speed_mps);
    assert_eq!(last[11], 0.5);
    assert!((st.speed_mps - 11.0).abs() < 1e-9);
}

#[test]
fn summary_round_trips_through_json() {
    let track = Track::circle(R, 720, 5.0).unwrap();
    let v = VehicleParams::kinematic();
    let mut p = Plant::new(
        v,
        PlantConfig::default(),
        InitialState::on_track(&track, 0.0, 10.0),
    )
    .unwrap();
    let s = run(&track, &mut p, 0.0, 0.0, 3.0, None);
    let json = s.to_json_pretty().unwrap();
    assert!(json.contains("\"kind\": \"off_track\""), "{json}");
    let back: Summary = serde_json::from_str(&json).unwrap();
    // serde_json's default float parser may differ in the last bit.
    assert_eq!(
        (back.samples, back.off_track_events, back.events.len()),
        (s.samples, 1, 1)
    );
    assert!((back.rms_lateral_error_m - s.rms_lateral_error_m).abs() < 1e-12);
    assert!((back.time_off_track_s - s.time_off_track_s).abs() < 1e-12);
}

#[test]
fn slow_full_lock_turn_is_not_a_slide_when_the_vehicle_is_known() {
    // At 3 m/s and 0.6 rad the Prius' centre of mass has a body slip of
    // atan(l_r tan(0.6) / L) = 0.39 rad without any sliding.
    let v = VehicleParams::prius();
    let radius = v.wheelbase_m() / 0.6f64.tan();
    let track = Track::circle(radius, 720, 3.0).unwrap();
    let init = InitialState {
        steering_rad: 0.6,
        ..InitialState::on_track(&track, 0.0, 3.0)
    };
    let count = |with_vehicle: bool| {
        let mut p = Plant::new(v, PlantConfig::default(), init).unwrap();
        let mut rec = Recorder::<Vec<u8>>::new(EventConfig::default(), None).unwrap();
        if with_vehicle {
            rec = rec.with_vehicle(&v);
        }
        for _ in 0..500 {
            let s = p.state();
            let resist = v.rolling_resistance_mps2 + v.drag_per_m * s.vx_mps * s.vx_mps;
            p.send_command(0.6, resist + (3.0 - s.vx_mps)).unwrap();
            p.advance(0.01).unwrap();
            rec.step(&track, &p.state()).unwrap();
        }
        let s = rec.finish().unwrap();
        assert!((s.max_abs_slip_angle_rad - 0.39).abs() < 0.02, "{s:?}");
        s.loss_of_control_events
    };
    assert_eq!(count(false), 1);
    assert_eq!(count(true), 0);
}
