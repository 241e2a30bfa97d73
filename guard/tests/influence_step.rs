//! Step tracking on noisy input, and the documented weakness of the paper's spread after a long
//! quiet stretch (see docs/influence.md, "Where INFLUENCE loses").

use guard::estimators::{from_spec, DelayEstimator};
use plant::compute_delay::Synthetic;

/// Runs `spec` on a step 20 ms -> 35 ms (sigma 2 ms) after `pre` samples and returns, for each
/// of 20 seeds, (samples until the bound stays >= 35 ms for 50 samples, samples until the
/// prediction stays within 3 ms of 35 ms for 50 samples).
fn step_response(spec: &str, pre: usize) -> Vec<(usize, usize)> {
    let s = Synthetic::Step {
        before_s: 0.020,
        after_s: 0.035,
        std_s: 0.002,
        at: pre,
    };
    (0..20)
        .map(|seed| {
            let t = s.generate(pre + 300, seed).unwrap();
            let mut e: Box<dyn DelayEstimator + Send> = from_spec(spec).unwrap();
            let (mut bounds, mut centers) = (Vec::new(), Vec::new());
            for &x in &t {
                bounds.push(e.bound_s());
                e.observe(x).unwrap();
                centers.push(e.internals().center_s.unwrap());
            }
            let first = |ok: &dyn Fn(usize) -> bool| {
                (0..250)
                    .find(|&k| (pre + k..pre + k + 50).all(ok))
                    .unwrap_or(usize::MAX)
            };
            (
                first(&|i| bounds[i] >= 0.035),
                first(&|i| (centers[i] - 0.035).abs() <= 0.003),
            )
        })
        .collect()
}

#[test]
fn noisy_step_after_200_samples_is_tracked() {
    for (bound_k, center_k) in step_response("influence", 200) {
        // The bound covers the new level from the second sample after the step on every seed;
        // the prediction settles within 3 ms of it within 60 samples.
        assert!(bound_k <= 1, "bound took {bound_k}");
        assert!(center_k <= 60, "prediction took {center_k}");
    }
}

#[test]
fn after_a_long_quiet_stretch_the_std_bound_lags_and_the_innovation_bound_does_not() {
    let std_form = step_response("influence", 1000);
    let innovation = step_response("influence_innovation", 1000);
    let mut lag: Vec<usize> = std_form.iter().map(|r| r.0).collect();
    lag.sort();
    println!(
        "std-spread bound lag after 1000 quiet samples: median {}, max {} (20 seeds)",
        lag[10], lag[19]
    );
    // sqrt(p) has shrunk to a fraction of the noise: the bound needs tens of samples to cover
    // a +7.5 sigma step (median over 20 seeds).
    assert!(lag[10] >= 20, "median lag {}", lag[10]);
    // sqrt(p + r) includes the measurement noise, which the innovation inflates at once.
    for (k, _) in innovation {
        assert!(k <= 2, "innovation bound took {k}");
    }
}

/// Noise-free 20 -> 35 ms step after only 30 samples: INFLUENCE's RLS process model brings the
/// prediction within 3 ms of the new level faster than the EWMA mean or RFC 6298's SRTT.
#[test]
fn clean_step_after_a_short_history_influence_settles_first() {
    let s = Synthetic::Step {
        before_s: 0.020,
        after_s: 0.035,
        std_s: 0.0,
        at: 30,
    };
    let t = s.generate(330, 0).unwrap();
    let settle = |spec: &str| {
        let mut e = from_spec(spec).unwrap();
        let centers: Vec<f64> = t
            .iter()
            .map(|&x| {
                e.observe(x).unwrap();
                e.internals().center_s.unwrap()
            })
            .collect();
        (0..250)
            .find(|&k| (30 + k..30 + k + 50).all(|i| (centers[i] - 0.035).abs() <= 0.003))
            .unwrap_or(usize::MAX)
    };
    let (inf, ewma, rfc) = (settle("influence"), settle("ewma:3"), settle("rfc6298"));
    println!("samples to settle within 3 ms: influence {inf}, ewma {ewma}, rfc6298 {rfc}");
    assert!(inf <= 5, "{inf}");
    assert!(inf < rfc && rfc < ewma, "{inf} {rfc} {ewma}");
}
