//! Issue 9: the delay bound the guard ships with keeps its stated coverage over an hour-long run.
//! At the default planning period (40 ms) an hour is 90 000 guard cycles; each trace here is
//! 100 000 samples, seeded, of the load shapes that break the paper's default bound
//! (docs/influence.md: `influence` falls to 72 % on a long stationary run).

use guard::core::GuardConfig;
use guard::estimators::{evaluate, from_spec};
use plant::compute_delay::Synthetic;

const HOUR_OF_CYCLES: usize = 100_000;

/// The target miss rate a `conformal:<alpha>` or `calibrated:<alpha>` spec states.
fn stated_miss_rate(spec: &str) -> Option<f64> {
    let (name, args) = spec.split_once(':')?;
    if !matches!(name, "conformal" | "calibrated") {
        return None;
    }
    args.split(',').next()?.trim().parse().ok()
}

#[test]
fn the_default_bound_keeps_its_stated_coverage_over_an_hour_of_cycles() {
    let spec = GuardConfig::default().delay;
    let alpha = stated_miss_rate(&spec)
        .unwrap_or_else(|| panic!("the default delay {spec:?} states no miss rate"));
    for shape in ["stationary", "lognormal", "bursts", "throttled", "bimodal"] {
        let t = Synthetic::default_for(shape, HOUR_OF_CYCLES)
            .unwrap()
            .generate(HOUR_OF_CYCLES, 9)
            .unwrap();
        let mut e = from_spec(&spec).unwrap();
        let r = evaluate::run(e.as_mut(), &t).unwrap();
        let rate = r.score.misses as f64 / r.score.scored as f64;
        // And in every quarter of the hour, not only on average.
        let quarter = HOUR_OF_CYCLES / 4;
        let quarters: Vec<f64> = (0..4)
            .map(|q| {
                let lo = (q * quarter).max(1);
                let hi = (q + 1) * quarter;
                let miss = (lo..hi).filter(|&i| t[i] > r.bounds_s[i]).count();
                miss as f64 / (hi - lo) as f64
            })
            .collect();
        println!("{spec} on {shape}: miss rate {rate:.4}, per quarter {quarters:.4?}");
        assert!(
            (rate - alpha).abs() <= 0.01,
            "{shape}: {rate} vs target {alpha}"
        );
        for (q, m) in quarters.iter().enumerate() {
            assert!(
                (m - alpha).abs() <= 0.01,
                "{shape}: quarter {q} miss rate {m} vs target {alpha}"
            );
        }
    }
}

/// Why the default changed: the paper's bound, the default before, fails the same check on the
/// same traces (its spread `sqrt(p)` shrinks below the measurement noise as the filter settles).
#[test]
fn the_papers_bound_does_not_keep_a_coverage_over_an_hour() {
    let t = Synthetic::default_for("stationary", HOUR_OF_CYCLES)
        .unwrap()
        .generate(HOUR_OF_CYCLES, 9)
        .unwrap();
    let mut e = from_spec("influence").unwrap();
    let r = evaluate::run(e.as_mut(), &t).unwrap();
    let last_quarter = (3 * HOUR_OF_CYCLES / 4..HOUR_OF_CYCLES)
        .filter(|&i| t[i] <= r.bounds_s[i])
        .count() as f64
        / (HOUR_OF_CYCLES / 4) as f64;
    println!(
        "influence: coverage {:.4}, last quarter {last_quarter:.4}",
        r.score.coverage
    );
    assert!(last_quarter < 0.9, "{last_quarter}");
}
