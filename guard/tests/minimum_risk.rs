//! The minimum-risk manoeuvre on the headline scenario (issue 9, item 1), deterministic: the
//! policy is killed (`crash`, `guard::sim::fault`) on the simulated clock, seed 11, and the run
//! goes on until the car has stood for 5 s.
//!
//! Issue 9 found the old manoeuvre (play out the buffer, which was still accelerating, then
//! brake at 4 m/s^2 with the steering held) stopping 6.9 m off the centre line after a kill at
//! about 20 m/s; the `hold_steering` strategy is that manoeuvre, kept for this comparison.

use std::path::PathBuf;
use std::sync::OnceLock;

use guard::minimum_risk::Strategy;
use guard::sim::fault::{FaultKind, InjectedFault};
use guard::sim::run::EndReason;
use guard::sim::{run_mode, Keep, Mode, ModeSummary, SimSetup};

fn setup() -> &'static SimSetup {
    static SETUP: OnceLock<SimSetup> = OnceLock::new();
    SETUP.get_or_init(|| {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml");
        SimSetup::load(&path).expect("headline scenario loads")
    })
}

fn killed_at(t_s: f64, strategy: Strategy, safe_brake_mps2: Option<f64>) -> ModeSummary {
    let mut s = setup().clone();
    s.guard.minimum_risk.strategy = strategy;
    if let Some(b) = safe_brake_mps2 {
        s.guard.minimum_risk.safe_brake_mps2 = b;
    }
    s.faults = vec![InjectedFault {
        kind: FaultKind::Crash,
        at_s: t_s,
    }];
    run_mode(&s, Mode::Influence, Keep::default())
        .expect("runs")
        .summary
}

fn show(r: &ModeSummary) -> String {
    format!(
        "end {:?}, stopped on track {:?}, stop time {:?} s, max |e_y| after the kill {:?} m, speed at the kill {:?} m/s, off-track events {}",
        r.end,
        r.stopped_on_track,
        r.stop_time_s,
        r.max_lateral_error_after_fault_m,
        r.speed_at_fault_mps,
        r.off_track_events
    )
}

/// 7 s in: 19.4 m/s, accelerating at 5 m/s^2 out of a corner (the situation).
const KILL_ACCELERATING_S: f64 = 7.0;

#[test]
fn the_old_manoeuvre_leaves_the_track_after_a_kill_at_20_mps() {
    let r = killed_at(KILL_ACCELERATING_S, Strategy::HoldSteering, Some(4.0));
    let v = r.speed_at_fault_mps.unwrap();
    assert!((18.0..=22.0).contains(&v), "{}", show(&r));
    assert_eq!(r.end, EndReason::Stopped, "{}", show(&r));
    assert_eq!(r.stopped_on_track, Some(false), "{}", show(&r));
    assert!(
        r.max_lateral_error_after_fault_m.unwrap() > 6.0,
        "{}",
        show(&r)
    );
}

#[test]
fn the_manoeuvre_stops_on_the_track_after_the_same_kill() {
    let r = killed_at(KILL_ACCELERATING_S, Strategy::FollowPath, None);
    assert_eq!(r.stopped_on_track, Some(true), "{}", show(&r));
    assert_eq!(r.off_track_events, 0, "{}", show(&r));
    assert_eq!(r.loss_of_control_events, 0, "{}", show(&r));
    assert!(
        r.max_lateral_error_after_fault_m.unwrap() < 1.0,
        "{}",
        show(&r)
    );
    // Braking from the kill: 19.4 m/s within the friction-limited braking (14 m/s^2 on a
    // straight) plus the ramp-in, well under the old manoeuvre's 6.3 s.
    assert!(r.stop_time_s.unwrap() < 3.5, "{}", show(&r));
}

#[test]
fn the_manoeuvre_stops_on_the_track_with_the_old_braking_too() {
    // The geometry alone (4 m/s^2 as before, only the path followed): a longer stop, on the
    // track.
    let r = killed_at(KILL_ACCELERATING_S, Strategy::FollowPath, Some(4.0));
    assert_eq!(r.stopped_on_track, Some(true), "{}", show(&r));
    assert!(
        r.max_lateral_error_after_fault_m.unwrap() < 2.0,
        "{}",
        show(&r)
    );
}

#[test]
fn a_kill_mid_corner_near_the_friction_limit_stops_on_the_track_in_control() {
    // 51 s in: 21 m/s through a long corner at 13 m/s^2 of lateral acceleration (0.84 of the
    // tyres' 15.7): braking at 14 m/s^2 there would exceed the friction circle.
    let r = killed_at(51.0, Strategy::FollowPath, None);
    assert_eq!(r.stopped_on_track, Some(true), "{}", show(&r));
    assert_eq!(r.loss_of_control_events, 0, "{}", show(&r));
    assert!(
        r.max_lateral_error_after_fault_m.unwrap() < 1.0,
        "{}",
        show(&r)
    );
}
