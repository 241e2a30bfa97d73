//! Issue 4, part 5, "Delay-free": the MLP alone in the world it was trained in completes laps
//! at its target speed within a stated lateral error.
//!
//! Stated bounds (measured values in `policy_example/README.md`):
//! - primary net `mlp`: max |lateral error| <= 0.25 m over 2 laps, speed within 0.5 m/s of
//!   the speed reference (1 m/s when queried only every 40 ms), on every bundled track and on generated tracks no training used;
//! - second net `mlp_smooth` (longer look-ahead, cuts corners more): <= 0.6 m.

use plant::kinematic::KinematicParams;
use plant::scenario::Scenario;
use plant::track::Track;
use policy_example::delay_free::{drive, start_state, DriveConfig, DriveReport};
use policy_example::track_gen::generated_track;
use policy_example::weights::builtin_file;
use policy_example::{unguarded, DrivingPolicy};

const MLP_MAX_LATERAL_ERROR_M: f64 = 0.25;
const SMOOTH_MAX_LATERAL_ERROR_M: f64 = 0.6;
const MAX_SPEED_ERROR_MPS: f64 = 0.5;

fn laps(name: &str, track: Track, dt_s: f64) -> DriveReport {
    let file = builtin_file(name).unwrap();
    let vehicle = file.training.as_ref().unwrap().vehicle;
    assert_eq!(vehicle, KinematicParams::default());
    let policy = DrivingPolicy::try_new(file.mlp, track, file.policy).unwrap();
    let course = policy.course();
    let start = start_state(course, 0.0, 0.0, 0.0, course.speed_ref(0.0).0);
    let cfg = DriveConfig {
        vehicle,
        dt_s,
        laps: 2.0,
        max_time_s: 1000.0,
    };
    drive(course, |s| policy.act(s), start, &cfg, |_| {})
}

fn check(what: &str, r: &DriveReport, max_e: f64) {
    check_with_speed(what, r, max_e, MAX_SPEED_ERROR_MPS)
}

fn check_with_speed(what: &str, r: &DriveReport, max_e: f64, max_speed_error_mps: f64) {
    assert!(r.departure.is_none(), "{what}: left the track: {r:?}");
    assert!(r.laps >= 2.0, "{what}: {r:?}");
    assert!(
        r.max_abs_lateral_error_m <= max_e,
        "{what}: max |e| {} > {max_e}",
        r.max_abs_lateral_error_m
    );
    assert!(
        r.max_abs_speed_error_mps <= max_speed_error_mps,
        "{what}: speed error {}",
        r.max_abs_speed_error_mps
    );
}

#[test]
fn mlp_laps_every_bundled_track_delay_free() {
    for name in Track::builtin_names() {
        let r = laps("mlp", Track::builtin(name).unwrap(), 0.01);
        eprintln!(
            "mlp on {name}: {:.2} laps in {:.1} s, max |e| {:.3} m, mean speed {:.1} m/s, max a_lat {:.1} m/s^2",
            r.laps, r.time_s, r.max_abs_lateral_error_m, r.mean_speed_mps, r.max_lateral_accel_mps2
        );
        check(name, &r, MLP_MAX_LATERAL_ERROR_M);
    }
}

#[test]
fn mlp_laps_at_the_guards_planning_period() {
    // Queried only every 40 ms (the guard's planning period), commands held in between: the
    // speed controller, sampled 4 times more coarsely, follows the profile within 1 m/s.
    let r = laps("mlp", Track::builtin("berlin_2018").unwrap(), 0.04);
    eprintln!("mlp on berlin at 40 ms: {r:?}");
    check_with_speed("berlin at 40 ms", &r, MLP_MAX_LATERAL_ERROR_M, 1.0);
}

#[test]
fn mlp_laps_tracks_no_training_used() {
    // Training used generated seeds 1 and 2, validation 1001 and 1002.
    for (seed, radius_m, half_width_m) in [
        (5001, 150.0, 6.0),
        (5002, 60.0, 5.0),
        (5003, 400.0, 6.0),
        (5004, 250.0, 4.0),
        (5005, 90.0, 6.0),
    ] {
        let track = generated_track(seed, radius_m, half_width_m).unwrap();
        let r = laps("mlp", track, 0.01);
        eprintln!(
            "mlp on generated {seed}: max |e| {:.3} m, mean speed {:.1} m/s",
            r.max_abs_lateral_error_m, r.mean_speed_mps
        );
        check(&format!("generated {seed}"), &r, MLP_MAX_LATERAL_ERROR_M);
    }
}

#[test]
fn mlp_smooth_laps_delay_free() {
    for name in ["berlin_2018", "modena_2019", "handling_track"] {
        let r = laps("mlp_smooth", Track::builtin(name).unwrap(), 0.01);
        eprintln!(
            "mlp_smooth on {name}: max |e| {:.3} m",
            r.max_abs_lateral_error_m
        );
        check(name, &r, SMOOTH_MAX_LATERAL_ERROR_M);
    }
}

#[test]
fn mlp_laps_the_plants_kinematic_preset_without_delays() {
    // The plant simulator with the `kinematic` preset (Eq. 1 with the 30 1/s steering lag),
    // no t_a, no computation time.
    let sc = Scenario::from_toml_str(
        r#"
        laps = 1
        duration_s = 200.0
        target_speed_mps = 75.0
        t_a_s = 0.0
        [track]
        builtin = "berlin_2018"
        [vehicle]
        preset = "kinematic"
        [initial]
        speed_mps = 30.0
        "#,
    )
    .unwrap();
    let table = unguarded::PolicyTable::default();
    let policy = unguarded::policy_for(&sc, &table).unwrap();
    let r = unguarded::run(&sc, &policy, table.control_period_s).unwrap();
    eprintln!("plant kinematic preset: {r:?}");
    assert!(r.failure.is_none(), "{r:?}");
    assert_eq!(r.laps, 1);
    assert!(
        r.max_abs_lateral_error_m <= MLP_MAX_LATERAL_ERROR_M,
        "{r:?}"
    );
}
