//! The kill sweep's CI subsets (`guard killsweep`, docs/live.md has the full tables): the policy
//! killed at times spread over a lap (seed 11, simulated clock), and the car stops on the track
//! every time: 6 kills on the handling track (headline scenario), and 11 at 72 m/s on the oval
//! with the track as the manoeuvre's map.

use std::path::PathBuf;

use guard::minimum_risk::Strategy;
use guard::sim::killsweep::{run_killsweep, KillSweep};
use guard::sim::Mode;

#[test]
fn every_kill_over_a_lap_of_the_handling_track_stops_on_the_track() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml");
    let scenario = plant::scenario::Scenario::load(&path).unwrap();
    let rep = run_killsweep(&KillSweep {
        scenario,
        tracks: vec!["handling_track".into()],
        kills: 6,
        strategies: vec![Strategy::FollowPath],
        mode: Mode::Influence,
        safe_brake_mps2: None,
        map: false,
        only: None,
    })
    .unwrap();
    assert_eq!(rep.runs.len(), 6);
    let row = &rep.rows[0];
    assert!(row.lap_time_s > 20.0, "{}", rep.table());
    // Spread over the lap: kills at (i + 1/2) T / 6.
    for (i, r) in rep.runs.iter().enumerate() {
        let want = (i as f64 + 0.5) * row.lap_time_s / 6.0;
        assert!((r.kill_s - want).abs() < 1e-9);
        assert!(r.speed_at_kill_mps > 10.0, "{r:?}");
    }
    let failures: Vec<_> = rep.failures().collect();
    assert!(failures.is_empty(), "{failures:?}\n{}", rep.table());
    assert!(row.mid_corner_kills >= 1, "{}", rep.table());
    assert!(row.max_lateral_error_after_kill_m < 2.0, "{}", rep.table());
}

/// The oval at 72 m/s with the track's centre line as the manoeuvre's map (`guard killsweep
/// --scenario guard/scenarios/closed_track_75.toml --tracks speedway_oval --map`): every fifth
/// kill of the 50-kill sweep and kill 34, at 42.45 s, 71.7 m/s late on a straight, which
/// without a map needs more road than the verified path and its straight extrapolation give
/// and stops off the track (docs/live.md, "At 72 m/s"). With the map every one stops on the
/// track.
#[test]
fn with_the_map_every_kill_at_72_mps_on_the_oval_stops_on_the_track() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track_75.toml");
    let scenario = plant::scenario::Scenario::load(&path).unwrap();
    let mut only: Vec<usize> = (0..50).step_by(5).collect();
    only.push(34);
    let rep = run_killsweep(&KillSweep {
        scenario,
        tracks: vec!["speedway_oval".into()],
        kills: 50,
        strategies: vec![Strategy::FollowPath],
        mode: Mode::Influence,
        safe_brake_mps2: None,
        map: true,
        only: Some(only),
    })
    .unwrap();
    assert!(rep.map);
    assert_eq!(rep.runs.len(), 11);
    let row = &rep.rows[0];
    let late = rep
        .runs
        .iter()
        .find(|r| (r.kill_s - 34.5 * row.lap_time_s / 50.0).abs() < 1e-9)
        .expect("kill 34");
    assert!(
        (late.kill_s - 42.45).abs() < 0.1 && late.speed_at_kill_mps > 70.0,
        "{late:?}"
    );
    assert!(late.lateral_accel_at_kill_mps2.abs() < 5.0, "{late:?}");
    let failures: Vec<_> = rep.failures().collect();
    assert!(failures.is_empty(), "{failures:?}\n{}", rep.table());
    assert!(row.mid_corner_kills >= 4, "{}", rep.table());
}
