//! `guard estimate --sim SCENARIO`: the estimators inside the deterministic closed loop of
//! `guard sim`. Each estimator spec is run as the guard's delay estimate (the `calibrated` mode
//! of `guard::sim` with its spec replaced), on the scenario's seeded clock; the table gives what
//! the bound does to the car: late plans, coverage, mean bound, RMS and max lateral error.

use std::path::Path;

use anyhow::Context;
use guard::sim::{run_mode, Keep, Mode, ModeSummary, SimSetup};
use rayon::prelude::*;

/// The estimators run when none are given.
pub const DEFAULT_SIM_LINEUP: [&str; 12] = [
    "influence",
    "calibrated:0.01",
    "calibrated:0.05",
    "conformal:0.01",
    "conformal:0.05",
    "aci_quantile:0.01",
    "aci_quantile:0.05",
    "window_max:30",
    "ewma:3",
    "rfc6298",
    "p2:0.99",
    "constant:0.2",
];

pub fn run(scenario: &Path, specs: &[String], seed: Option<u64>, json: bool) -> anyhow::Result<()> {
    let mut sc = plant::scenario::Scenario::load(scenario)
        .with_context(|| format!("loading scenario {}", scenario.display()))?;
    if let Some(s) = seed {
        sc.seed = s;
    }
    let setup =
        SimSetup::from_scenario(sc).with_context(|| format!("scenario {}", scenario.display()))?;
    let rows: Vec<(String, ModeSummary)> = specs
        .par_iter()
        .map(|spec| {
            let mut s = setup.clone();
            s.settings.calibrated = spec.clone();
            s.guard_config(Mode::Calibrated)
                .with_context(|| format!("estimator {spec:?}"))?;
            let run = run_mode(&s, Mode::Calibrated, Keep::default())
                .with_context(|| format!("simulating with {spec:?}"))?;
            Ok((spec.clone(), run.summary))
        })
        .collect::<anyhow::Result<_>>()?;
    if json {
        let map: serde_json::Map<String, serde_json::Value> = rows
            .iter()
            .map(|(k, v)| Ok((k.clone(), serde_json::to_value(v)?)))
            .collect::<anyhow::Result<_>>()?;
        println!("{}", serde_json::to_string_pretty(&map)?);
        return Ok(());
    }
    println!(
        "{} (seed {}): each estimator as the guard's t_c bound, `guard sim` closed loop\n",
        setup.scenario.name.as_deref().unwrap_or("scenario"),
        setup.scenario.seed
    );
    println!(
        "| estimator | laps | off-track | loss of control | late plans | plans | t_c coverage % | \
         mean bound ms | RMS e_y m | max e_y m |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    for (spec, m) in &rows {
        println!(
            "| `{spec}` | {} | {} | {} | {} | {} | {} | {} | {:.3} | {:.3} |",
            m.laps,
            m.off_track_events,
            m.loss_of_control_events,
            m.late_plans.map_or("-".into(), |v| v.to_string()),
            m.plans_written.map_or("-".into(), |v| v.to_string()),
            m.tc_coverage
                .map_or("-".into(), |v| format!("{:.2}", 100.0 * v)),
            m.mean_tc_estimate_s
                .map_or("-".into(), |v| format!("{:.1}", 1e3 * v)),
            m.rms_lateral_error_m,
            m.max_lateral_error_m,
        );
    }
    println!();
    Ok(())
}
