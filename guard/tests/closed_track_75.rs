//! The paper's Experiment C at its own speed (issue 15): a constant-speed loop aiming at 75 m/s
//! on the generated speedway oval, near the friction limit in the turns
//! (`guard/scenarios/closed_track_75.toml`). Over several seeds: the delay-free-trained policy
//! alone loses control under the paper's delays; the guard with INFLUENCE completes the laps
//! with a max lateral error at most 2 x the ideal run's; the constant 0.2 s bound does worse
//! than INFLUENCE. Simulated clock, seeded.

use std::path::PathBuf;
use std::sync::OnceLock;

use guard::sim::{run_modes, Keep, Mode, SimReport, SimSetup};

/// The seeds of the claim (the scenario's own, 11, and two more).
const SEEDS: [u64; 3] = [11, 1, 2];

fn setup() -> &'static SimSetup {
    static SETUP: OnceLock<SimSetup> = OnceLock::new();
    SETUP.get_or_init(|| {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track_75.toml");
        SimSetup::load(&path).expect("the 75 m/s scenario loads")
    })
}

/// Each seed's run of the scenario's five modes.
fn reports() -> &'static Vec<(u64, SimReport)> {
    static R: OnceLock<Vec<(u64, SimReport)>> = OnceLock::new();
    R.get_or_init(|| {
        let modes = setup()
            .settings
            .modes
            .clone()
            .expect("the scenario lists its modes");
        SEEDS
            .iter()
            .map(|&seed| {
                let mut s = setup().clone();
                s.scenario.seed = seed;
                (
                    seed,
                    run_modes(&s, &modes, Keep::default())
                        .expect("every mode runs")
                        .0,
                )
            })
            .collect()
    })
}

#[test]
fn the_scenario_is_the_papers_setting_at_its_speed() {
    let s = setup();
    assert_eq!(s.scenario.target_speed_mps, 75.0);
    assert_eq!(s.vehicle.k_delta_per_s, 30.0, "K_delta");
    assert!((0.015..=0.025).contains(&s.scenario.t_a_s), "t_a ~ 20 ms");
    assert_eq!(
        s.settings.modes.as_deref(),
        Some(
            &[
                Mode::Ideal,
                Mode::Unguarded,
                Mode::Constant,
                Mode::Influence,
                Mode::NoShift
            ][..]
        )
    );
    assert_eq!(s.constant_bound_s, 0.2);
    for (seed, r) in reports() {
        let i = r.mode(Mode::Ideal).unwrap();
        assert!(
            i.success && i.laps >= 2,
            "seed {seed}: ideal must complete:\n{}",
            r.table()
        );
        let tc = r.mode(Mode::Unguarded).unwrap().mean_compute_s;
        assert!((0.02..=0.04).contains(&tc), "seed {seed}: mean t_c {tc}");
    }
}

#[test]
fn the_policy_alone_loses_control_on_every_seed() {
    for (seed, r) in reports() {
        let u = r.mode(Mode::Unguarded).unwrap();
        assert!(
            u.loss_of_control_events > 0 && !u.success,
            "seed {seed}: unguarded kept control:\n{}",
            r.table()
        );
    }
}

#[test]
fn influence_completes_within_twice_the_ideal_max_error_on_every_seed() {
    for (seed, r) in reports() {
        let g = r.mode(Mode::Influence).unwrap();
        let i = r.mode(Mode::Ideal).unwrap();
        assert!(g.success && g.laps >= 2, "seed {seed}:\n{}", r.table());
        assert_eq!(
            g.off_track_events + g.loss_of_control_events,
            0,
            "seed {seed}"
        );
        assert!(
            g.max_lateral_error_m <= 2.0 * i.max_lateral_error_m,
            "seed {seed}: influence {} m vs ideal {} m:\n{}",
            g.max_lateral_error_m,
            i.max_lateral_error_m,
            r.table()
        );
    }
}

#[test]
fn the_constant_bound_does_worse_than_influence_on_every_seed() {
    for (seed, r) in reports() {
        let c = r.mode(Mode::Constant).unwrap();
        let g = r.mode(Mode::Influence).unwrap();
        assert!(
            c.max_lateral_error_m > g.max_lateral_error_m && c.laps <= g.laps,
            "seed {seed}: constant {} m ({} laps) vs influence {} m ({} laps):\n{}",
            c.max_lateral_error_m,
            c.laps,
            g.max_lateral_error_m,
            g.laps,
            r.table()
        );
    }
}
