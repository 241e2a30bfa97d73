//! The scenario of `guard demo` shows the point (issue 13, item 8): within the demo's 20 s of
//! driving the policy alone loses control (or leaves the track), and the guard keeps control
//! of the same car for the whole lap. Simulated clock, seeds 1-6; the live demo runs the same
//! scenario as real processes, where timing varies, so the margin asserted here (a failure well
//! inside 20 s) is what lets the live run show it reliably.

use std::path::PathBuf;

use guard::sim::{run_mode, Keep, Mode, SimSetup};
use plant::scenario::Scenario;

/// The demo's driving time per run (`guard demo --duration-s`, default).
const DEMO_DRIVING_S: f64 = 20.0;

fn setup(seed: u64) -> SimSetup {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/demo.toml");
    let mut scenario = Scenario::load(&path).expect("the demo scenario loads");
    scenario.seed = seed;
    SimSetup::from_scenario(scenario).expect("the demo scenario is a valid guard scenario")
}

#[test]
fn the_policy_alone_fails_within_the_demo_and_the_guard_keeps_control() {
    for seed in 1..=6 {
        let s = setup(seed);
        let alone = run_mode(&s, Mode::Unguarded, Keep::default()).expect("unguarded runs");
        let failure = alone.summary.first_failure.as_ref().unwrap_or_else(|| {
            panic!(
                "seed {seed}: the policy alone did not fail: {:?}",
                alone.summary
            )
        });
        // Well inside the demo (live timing varies): at most 3/4 of its driving time.
        assert!(
            failure.time_s <= 0.75 * DEMO_DRIVING_S,
            "seed {seed}: the policy alone fails only at {:.1} s ({})",
            failure.time_s,
            failure.kind
        );
        let guarded = run_mode(&s, Mode::Influence, Keep::default()).expect("influence runs");
        assert!(
            guarded.summary.success && guarded.summary.laps == 1,
            "seed {seed}: the guard did not keep control for the lap: {:?}",
            guarded.summary
        );
        // The delay-free policy drives it too: the failure is the delays', not the start's.
        let ideal = run_mode(&s, Mode::Ideal, Keep::default()).expect("ideal runs");
        assert!(ideal.summary.success, "seed {seed}: ideal failed");
    }
}
