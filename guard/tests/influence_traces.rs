//! Facts about INFLUENCE on the bundled and synthetic traces that docs/influence.md relies on.

use guard::estimators::{evaluate, from_spec};
use plant::compute_delay::{builtin, Synthetic};

fn max_f_trace(trace: &[f64]) -> f64 {
    let mut e = from_spec("influence").unwrap();
    let mut worst: f64 = 0.0;
    for &x in trace {
        e.observe(x).unwrap();
        worst = worst.max(e.internals().influence.unwrap().f_trace);
    }
    worst
}

/// The RLS wind-up cap (trace of F <= 1e12) never binds on the bundled traces or on the
/// 2000-sample synthetic traces, so there the default filter is Eq. (3a)-(3n) exactly.
#[test]
fn wind_up_cap_never_binds_on_bundled_or_short_synthetic_traces() {
    let mut traces: Vec<(String, Vec<f64>)> = builtin::names()
        .into_iter()
        .map(|n| (n.to_string(), builtin::values(n).unwrap()))
        .collect();
    for shape in Synthetic::SHAPES {
        let s = Synthetic::default_for(shape, 2000).unwrap();
        traces.push((shape.to_string(), s.generate(2000, 1).unwrap()));
    }
    for (name, t) in traces {
        let worst = max_f_trace(&t);
        println!("{name}: max trace(F) = {worst:.3e}");
        assert!(worst < 0.5e12, "{name}: {worst:e}");
    }
}

/// On a long stationary run the default bound's spread sqrt(p) shrinks far below the
/// measurement noise and coverage decays; the baselines and the innovation spread do not.
#[test]
fn default_bound_loses_coverage_on_a_long_stationary_run() {
    let t = Synthetic::default_for("stationary", 200_000)
        .unwrap()
        .generate(200_000, 1)
        .unwrap();
    let runs = evaluate::run_lineup(
        &["influence", "influence_innovation", "ewma:3", "rfc6298"],
        &t,
    )
    .unwrap();
    for r in &runs {
        println!("{}: coverage {:.4}", r.name, r.score.coverage);
    }
    let snap = runs[0].final_internals.influence.unwrap();
    let (sqrt_p, sqrt_r) = (snap.p_prior.unwrap().sqrt(), snap.r.sqrt());
    println!("sqrt(p) = {sqrt_p:.2e} s, sqrt(r) = {sqrt_r:.2e} s");
    assert!(sqrt_p < 0.25 * sqrt_r);
    assert!(runs[0].score.coverage < 0.8);
    for r in &runs[1..] {
        assert!(r.score.coverage > 0.99, "{}", r.name);
    }
}
