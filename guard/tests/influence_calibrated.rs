//! The calibrated mode meets its target miss rate within +-1 percentage point on every trace of
//! at least 500 samples: the bundled Gazebo trace and seeded synthetic traces of each kind.

use guard::estimators::{evaluate, from_spec};
use plant::compute_delay::{builtin, Synthetic};

fn miss_rate(spec: &str, trace: &[f64]) -> f64 {
    let mut e = from_spec(spec).unwrap();
    let r = evaluate::run(e.as_mut(), trace).unwrap();
    r.score.misses as f64 / r.score.scored as f64
}

fn traces() -> Vec<(String, Vec<f64>)> {
    let mut out = Vec::new();
    for name in builtin::names() {
        let v = builtin::values(name).unwrap();
        if v.len() >= 500 {
            out.push((name.to_string(), v));
        }
    }
    assert!(out.iter().any(|(n, _)| n == "gazebo_mpc_times"));
    for shape in Synthetic::SHAPES {
        for len in [500, 2000, 20_000] {
            let s = Synthetic::default_for(shape, len).unwrap();
            for seed in 0..10 {
                out.push((
                    format!("{shape}/len{len}/seed{seed}"),
                    s.generate(len, seed).unwrap(),
                ));
            }
        }
    }
    out
}

#[test]
fn calibrated_meets_its_target_within_one_point_on_every_trace() {
    let mut failures = Vec::new();
    let mut worst = [0.0f64; 2];
    for (name, t) in traces() {
        for (i, alpha) in [0.01, 0.05].into_iter().enumerate() {
            let rate = miss_rate(&format!("calibrated:{alpha}"), &t);
            worst[i] = worst[i].max((rate - alpha).abs());
            if (rate - alpha).abs() > 0.01 {
                failures.push(format!("{name} alpha {alpha}: miss rate {rate:.4}"));
            }
        }
    }
    println!(
        "worst |miss rate - alpha|: alpha 0.01: {:.4}, alpha 0.05: {:.4}",
        worst[0], worst[1]
    );
    assert!(failures.is_empty(), "{failures:#?}");
}
