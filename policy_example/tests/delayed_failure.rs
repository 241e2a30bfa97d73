//! Issue 4, part 5, "The failure the guard must fix": the MLP alone on the dynamic race-car
//! plant with the paper's delays (steering lag 30 1/s, t_a = 20 ms, computation 20-40 ms)
//! loses control; with the same plant and no t_a and no computation time it completes the lap,
//! so the delays, not the plant, are what breaks it.
//!
//! Scenario: `policy_example/scenarios/race_car_berlin_unguarded.toml`.

use std::path::PathBuf;

use plant::compute_delay::DelayModel;
use plant::events::EventKind;
use plant::scenario::Scenario;
use policy_example::unguarded::{self, PolicyTable, UnguardedReport};

fn scenario() -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join("race_car_berlin_unguarded.toml");
    Scenario::load(&path).unwrap()
}

fn run(sc: &Scenario) -> UnguardedReport {
    let table = PolicyTable::from_scenario(sc).unwrap();
    let policy = unguarded::policy_for(sc, &table).unwrap();
    unguarded::run(sc, &policy, table.control_period_s).unwrap()
}

#[test]
fn mlp_alone_loses_control_with_the_papers_delays() {
    let sc = scenario();
    assert_eq!(sc.t_a_s, 0.02);
    assert_eq!(
        sc.compute_delay,
        Some(DelayModel::Uniform {
            min_s: 0.02,
            max_s: 0.04
        })
    );
    let r = run(&sc);
    eprintln!("unguarded with delays: {r:?}");
    let failure = r
        .failure
        .expect("the MLP alone should fail with these delays");
    assert!(matches!(
        failure.kind,
        EventKind::LossOfControl { .. } | EventKind::OffTrack { .. }
    ));
    assert_eq!(r.laps, 0, "it fails within the first lap");
    assert!(
        (r.mean_compute_s - 0.03).abs() < 0.002,
        "{}",
        r.mean_compute_s
    );
}

#[test]
fn the_same_run_without_t_a_and_computation_time_completes_the_lap() {
    let mut sc = scenario();
    sc.t_a_s = 0.0;
    sc.compute_delay = None;
    let r = run(&sc);
    eprintln!("unguarded, steering lag only: {r:?}");
    assert!(r.failure.is_none(), "{r:?}");
    assert_eq!(r.laps, 1);
    assert!(r.max_abs_lateral_error_m < 1.0, "{r:?}");
}

#[test]
fn each_delay_level_of_the_papers_range_breaks_it() {
    for tc_s in [0.02, 0.03, 0.04] {
        let mut sc = scenario();
        sc.compute_delay = Some(DelayModel::Constant { seconds: tc_s });
        let r = run(&sc);
        eprintln!(
            "t_c {tc_s}: failure {:?} at {:.2} s",
            r.failure.map(|e| e.kind),
            r.failure.map_or(f64::NAN, |e| e.time_ns as f64 * 1e-9)
        );
        assert!(r.failure.is_some(), "t_c = {tc_s}: {r:?}");
    }
}

#[test]
fn the_smooth_net_tolerates_these_delays() {
    // The second net (twice the look-ahead time) is the guard's natural backup: slower to
    // react, it survives the same delays unguarded.
    let mut sc = scenario();
    let mut table = toml::Table::new();
    table.insert("weights".into(), toml::Value::String("mlp_smooth".into()));
    sc.policy = Some(table);
    let r = run(&sc);
    eprintln!("mlp_smooth with delays: {r:?}");
    assert!(r.failure.is_none(), "{r:?}");
    assert_eq!(r.laps, 1);
}
