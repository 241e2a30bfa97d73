//! Issue 13, item 5: the delay-free policy drives every bundled vehicle preset on every bundled
//! track, so that a failure under delay is the delay's and not the policy's. `ideal` mode
//! (`guard::sim::Mode::Ideal`: no computation time, no `t_a`, no steering lag, the dynamic
//! plant), one lap, the headline scenario with the vehicle and the track changed. The policy is
//! fitted to the vehicle (`PolicyConfig::fit_to_vehicle`); without the fit the Prius leaves the
//! track, which is what this test would catch if the fit were lost.

use std::path::PathBuf;

use guard::sim::{run_mode, Keep, Mode, ModeSummary, SimSetup};
use plant::scenario::{Scenario, TrackSpec};
use plant::track::Track;
use plant::vehicle::PRESET_NAMES;

fn variant(preset: &str, track: &str, fit: bool) -> Scenario {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml");
    let mut sc = Scenario::load(&path).expect("headline scenario loads");
    sc.vehicle.preset = preset.to_string();
    sc.track = TrackSpec {
        builtin: Some(track.to_string()),
        ..TrackSpec::default()
    };
    sc.laps = Some(1);
    if !fit {
        let policy = sc.policy.get_or_insert_with(toml::Table::new);
        policy.insert("fit_to_vehicle".into(), toml::Value::Boolean(false));
    }
    sc
}

fn ideal(sc: Scenario) -> ModeSummary {
    let setup = SimSetup::from_scenario(sc).expect("variant is valid");
    run_mode(&setup, Mode::Ideal, Keep::default())
        .expect("ideal runs")
        .summary
}

#[test]
fn delay_free_policy_drives_every_preset_on_every_bundled_track() {
    let mut failures = Vec::new();
    for preset in PRESET_NAMES {
        for track in Track::builtin_names() {
            let s = ideal(variant(preset, track, true));
            if !s.success {
                failures.push(format!(
                    "{preset} on {track}: laps {}, off-track {}, LoC {}, max e {:.2} m",
                    s.laps, s.off_track_events, s.loss_of_control_events, s.max_lateral_error_m
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn without_the_fit_the_prius_leaves_the_handling_track() {
    // The net's own profile corners at 14 m/s^2, the Prius's tyres hold 8.8.
    let s = ideal(variant("prius", "handling_track", false));
    assert!(!s.success, "unfitted Prius completed: {s:?}");
}
