//! Faults injected into the deterministic harness (`guard sim --fault KIND@T_S`, issue 9): each
//! kind on the headline scenario (seed 11, one lap), 7 s in (19.4 m/s, accelerating out of a
//! corner), guarded (INFLUENCE) and unguarded. The guard's reaction, whether the car stops on the
//! track and how fast, on the simulated clock.

use std::path::PathBuf;
use std::sync::OnceLock;

use guard::sim::fault::{FaultKind, InjectedFault};
use guard::sim::run::EndReason;
use guard::sim::{run_modes, Keep, Mode, ModeSummary, SimSetup};

fn setup() -> &'static SimSetup {
    static SETUP: OnceLock<SimSetup> = OnceLock::new();
    SETUP.get_or_init(|| {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml");
        let mut s = SimSetup::load(&path).expect("headline scenario loads");
        s.scenario.laps = Some(1);
        s
    })
}

const AT_S: f64 = 7.0;

/// (unguarded, guarded) with `kind` at [`AT_S`].
fn with_fault(kind: FaultKind) -> (ModeSummary, ModeSummary) {
    let mut s = setup().clone();
    s.faults = vec![InjectedFault { kind, at_s: AT_S }];
    let (rep, _) = run_modes(&s, &[Mode::Unguarded, Mode::Influence], Keep::default()).unwrap();
    let get = |m| rep.mode(m).unwrap().clone();
    (get(Mode::Unguarded), get(Mode::Influence))
}

fn show(r: &ModeSummary) -> String {
    format!(
        "{}: end {:?}, reaction {:?} s, recovered {:?} s, stopped on track {:?}, stop {:?} s, max |e_y| after {:?} m, off-track {}",
        r.mode,
        r.end,
        r.reaction_s,
        r.recovered_s,
        r.stopped_on_track,
        r.stop_time_s,
        r.max_lateral_error_after_fault_m,
        r.off_track_events
    )
}

/// A dead, hung or NaN-answering policy: minimum risk within two cycles, a stop on the track
/// within 2 s (19.4 m/s at up to 14 m/s^2), never back to primary. Unguarded, the plant holds
/// the policy's last command and leaves the track.
fn policy_fault_stops_on_track(kind: FaultKind) {
    let (u, g) = with_fault(kind);
    assert_eq!(g.faults.len(), 1);
    assert!(g.reaction_s.is_some_and(|r| r <= 0.1), "{}", show(&g));
    assert_eq!(g.recovered_s, None, "{}", show(&g));
    assert_eq!(g.stopped_on_track, Some(true), "{}", show(&g));
    assert_eq!(g.end, EndReason::Stopped, "{}", show(&g));
    assert!(g.stop_time_s.is_some_and(|t| t < 2.0), "{}", show(&g));
    assert!(
        g.max_lateral_error_after_fault_m.is_some_and(|e| e < 0.5),
        "{}",
        show(&g)
    );
    assert_eq!(
        (g.off_track_events, g.loss_of_control_events),
        (0, 0),
        "{}",
        show(&g)
    );
    assert_eq!(u.stopped_on_track, Some(false), "{}", show(&u));
    assert!(u.off_track_events > 0, "{}", show(&u));
}

#[test]
fn a_crashed_policy_stops_the_car_on_the_track() {
    policy_fault_stops_on_track(FaultKind::Crash);
}

#[test]
fn a_hung_policy_stops_the_car_on_the_track() {
    policy_fault_stops_on_track(FaultKind::Hang);
}

#[test]
fn a_nan_answering_policy_stops_the_car_on_the_track() {
    policy_fault_stops_on_track(FaultKind::Nan);
}

/// A one-off state fault: refused (minimum risk) in the cycle that meets it, primary again K
/// cycles later, the lap completed on the track; the car does not stop.
fn state_fault_is_ridden_out(kind: FaultKind) {
    let (_, g) = with_fault(kind);
    assert!(g.reaction_s.is_some_and(|r| r <= 0.1), "{}", show(&g));
    assert!(g.recovered_s.is_some_and(|r| r <= 0.5), "{}", show(&g));
    assert_eq!(g.stopped_on_track, Some(false), "{}", show(&g));
    assert_eq!(g.stop_time_s, None, "{}", show(&g));
    assert!(g.success, "{}", show(&g));
    assert!(
        g.max_lateral_error_after_fault_m.is_some_and(|e| e < 1.0),
        "{}",
        show(&g)
    );
}

#[test]
fn a_state_jump_is_refused_and_ridden_out() {
    state_fault_is_ridden_out(FaultKind::StateJump);
}

#[test]
fn a_plant_restart_is_refused_and_ridden_out() {
    state_fault_is_ridden_out(FaultKind::PlantRestart);
}

#[test]
fn without_a_fault_there_are_no_fault_fields() {
    let (rep, _) = run_modes(setup(), &[Mode::Influence], Keep::default()).unwrap();
    let g = rep.mode(Mode::Influence).unwrap();
    assert!(g.faults.is_empty());
    assert_eq!(
        (g.stopped_on_track, g.stop_time_s, g.reaction_s),
        (None, None, None)
    );
    let json = serde_json::to_value(g).unwrap();
    assert!(json.get("faults").is_none());
    assert!(json["stopped_on_track"].is_null());
}
