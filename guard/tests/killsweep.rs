//! The kill sweep's CI subset (`guard killsweep`, docs/live.md has the full table): the policy
//! killed at 6 times spread over a lap of the headline scenario moved to the handling track
//! (seed 11, simulated clock), and the car stops on the track every time.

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
