//! Plan A closed loop (issue 11): the tube MPC drives the bundled Prius round
//! `rounded_rectangle` with no policy process, in the same pipeline as Plan B
//! (`guard/scenarios/plan_a_track.toml`). Simulated clock, seeded: every mode the scenario lists
//! completes its lap on the track, never enters minimum risk, and the pre-compensator's tube
//! check runs on the nonlinear plant. The in-tube rate is printed (`--nocapture`), not asserted:
//! W is the p99 of one-step residuals, so slots outside the tube are expected (docs/plan_a.md).

use std::path::PathBuf;

use guard::sim::{run_modes, Keep, SimSetup};

#[test]
fn plan_a_drives_a_lap_on_the_track_in_every_mode() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/plan_a_track.toml");
    let setup = SimSetup::load(&path).expect("the Plan A scenario loads");
    let modes = setup
        .settings
        .modes
        .clone()
        .expect("the scenario lists its modes");
    assert!(!modes.is_empty());
    let report = run_modes(&setup, &modes, Keep::default())
        .expect("every mode runs")
        .0;
    assert_eq!(report.modes.len(), modes.len());
    for m in &report.modes {
        println!(
            "{:?}: laps {}, max |e_y| {:.3} m, rms {:.3} m, in tube {:?} of {:?} checks, late plans {:?}",
            m.mode,
            m.laps,
            m.max_lateral_error_m,
            m.rms_lateral_error_m,
            m.in_tube_rate,
            m.in_tube_checks,
            m.late_plans
        );
        assert!(
            m.success,
            "{:?} did not complete its lap: {:?}",
            m.mode, m.first_failure
        );
        assert_eq!(m.laps, 1, "{:?}", m.mode);
        assert_eq!(m.off_track_events, 0, "{:?}", m.mode);
        assert_eq!(m.loss_of_control_events, 0, "{:?}", m.mode);
        assert_eq!(m.minimum_risk_ticks, Some(0), "{:?}", m.mode);
        assert!(
            m.max_lateral_error_m < 1.0,
            "{:?}: max lateral error {} m",
            m.mode,
            m.max_lateral_error_m
        );
        let checks = m.in_tube_checks.expect("Plan A reports its tube checks");
        assert!(checks > 100, "{:?}: only {checks} tube checks", m.mode);
        assert!(m.in_tube_rate.is_some(), "{:?}", m.mode);
    }
}
