//! Every part of the guard matters somewhere (issue 13, item 4): with any one part removed the
//! car tracks worse, seed by seed. Simulated clock, seeds 1-3; the ten-seed statistics behind
//! these cells are in docs/experiment.md ("Ablations", `guard sweep --grid
//! guard/scenarios/sweep_ablation.toml`).
//!
//! - the delay shift (`no_shift`), on the headline and with a slow steering actuator;
//! - the computation-time bound (`constant`: the paper's fixed 0.2 s in place of INFLUENCE);
//! - the step-response QP of Eq. (5) (`no_qp`), with a slow steering actuator (`K_delta`
//!   10 1/s, the guard's model matched), where the lag it compensates is 100 ms. On the
//!   headline (`K_delta` 30 1/s) the QP's gain is under 2 %, too small to assert per seed.

use std::path::PathBuf;

use guard::sim::sweep::merge;
use guard::sim::{run_mode, Keep, Mode, SimSetup};
use plant::scenario::Scenario;

fn setup(seed: u64, overrides: &str) -> SimSetup {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml");
    let mut table: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    merge(&mut table, &toml::from_str(overrides).unwrap());
    let mut scenario = Scenario::from_toml_str(&toml::to_string(&table).unwrap()).unwrap();
    scenario.seed = seed;
    SimSetup::from_scenario(scenario).unwrap()
}

fn max_error_m(s: &SimSetup, mode: Mode) -> f64 {
    let run = run_mode(s, mode, Keep::default()).unwrap();
    assert!(run.summary.success, "{mode} failed: {:?}", run.summary);
    run.summary.max_lateral_error_m
}

/// For each seed, the full guard beats every ablation named.
fn the_full_guard_beats(overrides: &str, ablations: &[Mode]) {
    for seed in 1..=3 {
        let s = setup(seed, overrides);
        let full = max_error_m(&s, Mode::Influence);
        for &m in ablations {
            let without = max_error_m(&s, m);
            assert!(
                full < without,
                "seed {seed} {overrides:?}: influence {full:.4} m, {m} {without:.4} m"
            );
        }
    }
}

#[test]
fn the_shift_and_the_bound_matter_on_the_headline() {
    the_full_guard_beats("", &[Mode::NoShift, Mode::Constant]);
}

#[test]
fn the_qp_the_shift_and_the_bound_matter_with_slow_steering() {
    the_full_guard_beats(
        "vehicle.k_delta_per_s = 10.0\nguard.model.k_delta_per_s = 10.0",
        &[Mode::NoQp, Mode::NoShift, Mode::Constant],
    );
}
