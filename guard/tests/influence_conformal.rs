//! The conformal mixture keeps its stated miss rate: on a seeded subset of the evaluation family
//! (the first 60 members: ten of each load class) and the authors' Gazebo trace, within one
//! percentage point of the target on every trace of at least 500 samples, at 1 % and 5 %, and
//! never above the bound of its finite-sample guarantee. The full family is
//! `guard estimate --family` (docs/influence.md).

use guard::estimators::conformal::{Conformal, ConformalParams};
use guard::estimators::family::{self, MIN_SAMPLES_FOR_COVERAGE};
use guard::estimators::{evaluate, DelayEstimator};

#[test]
fn conformal_meets_its_target_within_one_point_on_the_ci_subset() {
    let traces = family::traces(60, plant::compute_delay::DEFAULT_FAMILY_SEED).unwrap();
    let mut failures = Vec::new();
    let mut checked = 0;
    for alpha in [0.01, 0.05] {
        let mut worst: f64 = 0.0;
        let mut largest_s: (f64, String) = (0.0, String::new());
        for t in traces
            .iter()
            .filter(|t| t.values.len() >= MIN_SAMPLES_FOR_COVERAGE)
        {
            let mut c = Conformal::new(ConformalParams {
                alpha,
                ..ConformalParams::default()
            })
            .unwrap();
            let r = evaluate::run(&mut c, &t.values).unwrap();
            let rate = r.score.misses as f64 / r.score.scored as f64;
            worst = worst.max((rate - alpha).abs());
            if (rate - alpha).abs() > 0.01 {
                failures.push(format!("{} alpha {alpha}: miss rate {rate:.4}", t.name));
            }
            if c.max_normalised_exceedance() > largest_s.0 {
                largest_s = (c.max_normalised_exceedance(), t.name.clone());
            }
            // The deterministic guarantee, with the run's own S_T.
            assert!(
                rate <= c.miss_rate_bound(),
                "{}: {rate} above the guarantee {}",
                t.name,
                c.miss_rate_bound()
            );
            checked += 1;
        }
        println!(
            "alpha {alpha}: worst |miss rate - alpha| {worst:.4}; largest S_T {:.1} ({})",
            largest_s.0, largest_s.1
        );
    }
    assert_eq!(
        checked,
        2 * 61,
        "60 family members and the Gazebo trace, twice"
    );
    assert!(failures.is_empty(), "{failures:#?}");
}

/// On the same subset, the mixture spends less margin than the calibrated mode it improves on,
/// on at least 90 % of the traces (docs/influence.md: 242 and 240 of the 243 traces of the
/// full family; 63/63 and 62/63 on this subset). Also prints how often it needs no more margin
/// than the best other baseline reaching its coverage (a hindsight choice per trace).
#[test]
fn conformal_is_tighter_than_the_calibrated_mode_on_most_of_the_ci_subset() {
    let traces = family::traces(60, plant::compute_delay::DEFAULT_FAMILY_SEED).unwrap();
    for alpha in [0.01, 0.05] {
        let r = family::evaluate(alpha, &traces).unwrap();
        let idx = |name: &str| {
            r.summaries
                .iter()
                .position(|s| s.estimator == name)
                .unwrap()
        };
        let (conf, cal) = (
            idx(&format!("conformal:{alpha}")),
            idx(&format!("calibrated:{alpha}")),
        );
        let tighter = r
            .traces
            .iter()
            .filter(|t| {
                let (a, b) = (&t.cells[conf].score, &t.cells[cal].score);
                a.mean_margin_s <= b.mean_margin_s
            })
            .count();
        println!(
            "alpha {alpha}: conformal needs no more margin than calibrated on {tighter}/{} traces; \
             no more than the best other baseline on {}/{}",
            r.traces.len(),
            r.summaries[conf].wins,
            r.traces.len()
        );
        assert!(
            tighter * 10 >= r.traces.len() * 9,
            "alpha {alpha}: {tighter}/{}",
            r.traces.len()
        );
    }
}

#[test]
fn every_bound_is_finite_and_non_negative_on_every_family_trace() {
    for t in family::traces(30, 7).unwrap() {
        for alpha in [0.01, 0.05, 0.2] {
            let mut c = Conformal::new(ConformalParams {
                alpha,
                ..ConformalParams::default()
            })
            .unwrap();
            for &x in &t.values {
                let b = c.bound_s();
                assert!(b.is_finite() && b >= 0.0, "{} {alpha}: {b}", t.name);
                c.observe(x).unwrap();
            }
        }
    }
}
