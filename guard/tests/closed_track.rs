//! The paper's closed-track claim (Experiment C) on this project's plant, as CI assertions
//! (issue 6, part 5): a policy trained without delays loses control under real delays, and keeps
//! it behind the guard. Simulated clock, seeded: every number here is a pure function of
//! `guard/scenarios/closed_track.toml`.
//!
//! The five modes are simulated once (in parallel) and shared by the tests.

use std::path::PathBuf;
use std::sync::OnceLock;

use guard::sim::{run_mode, run_modes, Keep, Mode, ModeSummary, SimReport, SimSetup};

fn scenario_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml")
}

fn setup() -> &'static SimSetup {
    static SETUP: OnceLock<SimSetup> = OnceLock::new();
    SETUP.get_or_init(|| SimSetup::load(&scenario_path()).expect("headline scenario loads"))
}

fn report() -> &'static SimReport {
    static REPORT: OnceLock<SimReport> = OnceLock::new();
    REPORT.get_or_init(|| {
        run_modes(setup(), &Mode::DEFAULT, Keep::default())
            .expect("every mode runs")
            .0
    })
}

fn row(m: Mode) -> &'static ModeSummary {
    report()
        .mode(m)
        .unwrap_or_else(|| panic!("mode {m} missing"))
}

/// The table, for the log of a failing run.
fn table() -> String {
    report().table()
}

#[test]
fn the_scenario_is_the_papers_setting() {
    // Guard against a silently easier headline: the numbers the claim is about.
    let s = setup();
    assert_eq!(s.vehicle.k_delta_per_s, 30.0, "K_delta");
    assert!((0.015..=0.025).contains(&s.scenario.t_a_s), "t_a ~ 20 ms");
    let tc = row(Mode::Unguarded).mean_compute_s;
    assert!((0.02..=0.04).contains(&tc), "mean t_c {tc}");
    assert!(
        s.scenario.laps.is_some_and(|l| l >= 3),
        "at least 3 laps asked"
    );
    // The ideal run is the policy's training conditions, and it drives the whole scenario.
    let ideal = row(Mode::Ideal);
    assert!(ideal.success, "ideal must complete:\n{}", table());
}

#[test]
fn unguarded_leaves_the_track_or_loses_control_within_its_first_lap() {
    let u = row(Mode::Unguarded);
    let f = u
        .first_failure
        .unwrap_or_else(|| panic!("unguarded never failed:\n{}", table()));
    assert_eq!(f.lap, 1, "first failure in lap {}:\n{}", f.lap, table());
    assert!(
        u.lap_times_s.is_empty() || f.time_s < u.lap_times_s[0],
        "failure after the first lap:\n{}",
        table()
    );
}

#[test]
fn influence_guard_completes_three_laps_on_track_and_in_control() {
    let g = row(Mode::Influence);
    assert!(g.laps >= 3, "{} laps:\n{}", g.laps, table());
    assert_eq!(g.off_track_events, 0, "off track:\n{}", table());
    assert_eq!(g.loss_of_control_events, 0, "loss of control:\n{}", table());
    assert!(g.first_failure.is_none());
}

#[test]
fn influence_max_lateral_error_is_at_most_twice_the_ideal_runs() {
    let g = row(Mode::Influence).max_lateral_error_m;
    let i = row(Mode::Ideal).max_lateral_error_m;
    assert!(g.is_finite() && i.is_finite() && i > 0.0);
    assert!(g <= 2.0 * i, "guard {g} m vs ideal {i} m:\n{}", table());
}

#[test]
fn influence_is_no_worse_than_the_constant_bound_on_max_lateral_error() {
    let g = row(Mode::Influence).max_lateral_error_m;
    let c = row(Mode::Constant).max_lateral_error_m;
    assert!(g <= c, "influence {g} m vs constant {c} m:\n{}", table());
}

#[test]
fn a_run_is_exactly_reproducible_from_its_seed() {
    // The same mode again, from scratch: bit-identical summary and trace.
    let again = run_mode(setup(), Mode::Influence, Keep::default()).expect("runs");
    assert_eq!(&again.summary, row(Mode::Influence));

    // And the seed is what matters: another seed gives other numbers.
    let mut other = setup().clone();
    other.scenario.seed += 1;
    let b = run_mode(&other, Mode::Unguarded, Keep::default()).expect("runs");
    assert_ne!(
        b.summary.rms_lateral_error_m,
        row(Mode::Unguarded).rms_lateral_error_m
    );
}

#[test]
fn guarded_modes_record_their_delay_estimates() {
    // The constant mode plans with exactly its bound; INFLUENCE adapts below it.
    let c = row(Mode::Constant);
    assert!((c.mean_tc_estimate_s.unwrap() - setup().constant_bound_s).abs() < 1e-9);
    assert_eq!(c.late_plans, Some(0));
    let g = row(Mode::Influence);
    let est = g.mean_tc_estimate_s.unwrap();
    assert!(est < setup().constant_bound_s && est > g.mean_compute_s);
    assert!(g.tc_coverage.unwrap() > 0.9, "coverage {:?}", g.tc_coverage);
}

#[test]
fn with_the_authors_gazebo_trace_too_the_guard_brings_it_round() {
    // The one run with computation times from a real trace (40-71 ms, mean 44 ms).
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track_gazebo_trace.toml");
    let s = SimSetup::load(&path).expect("trace scenario loads");
    let (r, _) = run_modes(&s, &[Mode::Unguarded, Mode::Influence], Keep::default()).unwrap();
    let u = r.mode(Mode::Unguarded).unwrap();
    assert!(u.first_failure.is_some_and(|f| f.lap == 1), "{}", r.table());
    let g = r.mode(Mode::Influence).unwrap();
    assert!(g.success && g.laps >= 3, "{}", r.table());
    assert!(
        g.mean_compute_s > 0.04,
        "the trace's times: {}",
        g.mean_compute_s
    );
}

#[test]
fn the_qp_fast_path_solves_every_plan_b_cycle() {
    // Issue 14: clarabel is only the last resort; on the headline scenario the unconstrained
    // solve or the dual active-set method answers every cycle. The counts say how often a
    // bound was active at the optimum (printed for the closing note).
    for m in [Mode::Constant, Mode::Influence, Mode::Calibrated] {
        let g = row(m);
        let q = g.qp_paths.expect("guarded modes count QP paths");
        println!(
            "{m}: {} QP solves, {} unconstrained, {} with active bounds, {} clarabel",
            q.unconstrained + q.active_set + q.clarabel,
            q.unconstrained,
            q.active_set,
            q.clarabel
        );
        assert_eq!(q.clarabel, 0, "{m}: {q:?}");
        assert!(q.unconstrained + q.active_set > 0, "{m}: {q:?}");
    }
}
