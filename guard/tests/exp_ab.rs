//! Experiments A and B through `guard sim` (issue 12): the headline scenarios
//! `guard/scenarios/exp_a.toml` and `exp_b.toml`, every mode they list, on the simulated clock
//! (seeded: the noise and where in the authors' Gazebo trace the computation times start).
//!
//! Asserted is only what the grids of docs/experiments_ab.md show to hold robustly (see there
//! for where the paper's claims do and do not hold); and that the tables committed in
//! docs/experiments_ab.md are what `guard sim --markdown` prints for these scenarios (regenerate
//! with `DELAYGUARD_BLESS=1 cargo test -p guard --test exp_ab`).

use std::path::{Path, PathBuf};

use guard::sim::{run_modes, Keep, Mode, SimReport, SimSetup};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn run(scenario: &str) -> SimReport {
    let path = repo_root().join("guard/scenarios").join(scenario);
    let setup = SimSetup::load(&path).expect("the scenario loads");
    let modes = setup
        .settings
        .modes
        .clone()
        .expect("the scenario lists its modes");
    run_modes(&setup, &modes, Keep::default())
        .expect("every mode runs")
        .0
}

/// The block after `<!-- generated: guard sim --scenario guard/scenarios/NAME --markdown
/// --no-files -->` in docs/experiments_ab.md must be `table` (or is rewritten when blessing).
fn check_doc_table(name: &str, table: &str) {
    let path = repo_root().join("docs/experiments_ab.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let open = format!(
        "<!-- generated: guard sim --scenario guard/scenarios/{name} --markdown --no-files -->\n"
    );
    let start = text
        .find(&open)
        .unwrap_or_else(|| panic!("no {open:?} in {}", path.display()))
        + open.len();
    let end = start
        + text[start..]
            .find("<!-- end generated -->")
            .expect("block closes");
    if text[start..end] == *table {
        return;
    }
    if std::env::var_os("DELAYGUARD_BLESS").is_some_and(|v| v == "1") {
        let fixed = format!("{}{table}{}", &text[..start], &text[end..]);
        std::fs::write(&path, fixed).unwrap();
        return;
    }
    panic!(
        "docs/experiments_ab.md: the {name} table differs from what guard sim prints now \
         (DELAYGUARD_BLESS=1 cargo test -p guard --test exp_ab):\n--- committed\n{}--- now\n{table}",
        &text[start..end]
    );
}

#[test]
fn experiment_a_through_the_pipeline() {
    let report = run("exp_a.toml");
    for m in &report.modes {
        let w = m.world.as_ref().expect("a world summary per mode");
        println!("{:?}: {w:?}, end {:?}", m.mode, m.end);
        assert!(w.max_deviation_m.is_some() && w.overshoot_m.is_some());
    }
    let w = |mode: Mode| report.mode(mode).unwrap().world.clone().unwrap();
    // What the grid shows in every cell (Gazebo times x1, x4, x6, uniform 0.1-0.3 s; 2 seeds):
    // no compensation, the 0.2 s bound, INFLUENCE and the calibrated bound keep more than
    // 0.5 m from the box (the smallest 0.86 m) and reach the end of the path. The paper's
    // no-compensation collision does not happen here, so it is not asserted.
    for mode in [
        Mode::NoShift,
        Mode::Influence,
        Mode::Calibrated,
        Mode::Constant,
    ] {
        let w = w(mode);
        assert!(!w.collision, "{mode:?}: {w:?}");
        assert!(w.min_obstacle_clearance_m.unwrap() > 0.5, "{mode:?}: {w:?}");
        assert_eq!(w.reached_goal, Some(true), "{mode:?}: {w:?}");
    }
    check_doc_table("exp_a.toml", &report.markdown());
}

#[test]
fn experiment_b_through_the_pipeline() {
    let report = run("exp_b.toml");
    for m in &report.modes {
        let w = m.world.as_ref().expect("a world summary per mode");
        println!("{:?}: {w:?}, end {:?}", m.mode, m.end);
        // The Frenet planner fed Plan A's reference every cycle of every mode.
        assert!(
            w.frenet_plans.unwrap() as f64 >= 0.9 * m.cycles as f64,
            "{m:?}"
        );
        assert!(w.min_lead_distance_m.is_some());
    }
    // What the grid shows in every cell with the planner from t = 0 (Gazebo times x1 and x2,
    // brake at 4-5 s, 4.08 and 7.45 m/s^2): whether or not a mode collides, it passes the lead
    // within half a metre (the authors' collision ellipse leaves 0.2 m between the outlines).
    // No ordering of the modes holds across the cells, so none is asserted.
    for mode in [
        Mode::NoShift,
        Mode::Constant,
        Mode::Influence,
        Mode::Calibrated,
    ] {
        let w = report.mode(mode).unwrap().world.clone().unwrap();
        assert!(w.min_lead_distance_m.unwrap() < 0.5, "{mode:?}: {w:?}");
    }
    check_doc_table("exp_b.toml", &report.markdown());
}
