//! The simulation harness's configuration, errors and sweep machinery (`guard::sim`).

use std::path::{Path, PathBuf};

use guard::sim::sweep::{label, merge, run_sweep, Grid};
use guard::sim::{Mode, SimError, SimSetup};
use plant::scenario::Scenario;

fn scenario_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml")
}

fn headline_text() -> String {
    std::fs::read_to_string(scenario_path()).unwrap()
}

/// The headline scenario with `edit` applied to its text, resolved.
fn setup_with(edit: impl Fn(String) -> String) -> Result<SimSetup, SimError> {
    let mut sc = Scenario::from_toml_str(&edit(headline_text()))?;
    let dir = scenario_path().parent().map(Path::to_path_buf).unwrap();
    if let Some(m) = &mut sc.compute_delay {
        m.resolve_relative_to(&dir);
    }
    sc.base_dir = Some(dir);
    SimSetup::from_scenario(sc)
}

#[test]
fn guard_defaults_come_from_the_scenario() {
    let s = setup_with(|t| t).unwrap();
    assert_eq!(s.guard.t_a_s, s.scenario.t_a_s);
    assert_eq!(s.guard.model.k_delta_per_s, s.vehicle.k_delta_per_s);
    assert_eq!(s.guard.model.wheelbase_m, s.vehicle.wheelbase_m());
    assert_eq!(s.guard.steering_max_rad, s.vehicle.steering_max_rad);
    assert_eq!(
        s.guard.steering_rate_max_radps,
        s.vehicle.steering_rate_max_radps
    );
    assert_eq!(s.guard.accel_min_mps2, -s.vehicle.brake_max_mps2);
    // Set in the file.
    assert_eq!(s.guard.horizon, 20);
    // Derived from the vehicle: the tyres' friction and understeer angle at the limit.
    assert_eq!(
        s.guard.friction_mu * plant::vehicle::GRAVITY_MPS2,
        s.vehicle.max_lateral_accel_mps2()
    );
    assert_eq!(
        s.guard.understeer_at_limit_rad,
        s.vehicle.limit_understeer_angle_rad()
    );
    assert_eq!(s.constant_bound_s, 0.2);
    // Each guarded mode gets its own delay spec.
    assert_eq!(s.guard_config(Mode::Influence).unwrap().delay, "influence");
    assert_eq!(s.guard_config(Mode::NoShift).unwrap().delay, "none");
    assert!(s.guard_config(Mode::Unguarded).is_err());
}

#[test]
fn the_constant_bound_defaults_to_the_delay_models_worst_case() {
    let s = setup_with(|t| t.replace("constant_bound_s = 0.2\n", "")).unwrap();
    assert_eq!(s.constant_bound_s, 0.04, "uniform 20-40 ms");
    let s = setup_with(|t| {
        t.replace("constant_bound_s = 0.2\n", "").replace(
            "kind = \"uniform\"\nmin_s = 0.02\nmax_s = 0.04",
            "kind = \"trace\"\npath = \"../data/compute-times/gazebo_mpc_times.txt\"",
        )
    })
    .unwrap();
    let max = plant::compute_delay::parse_trace(
        &std::fs::read_to_string(
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("data/compute-times/gazebo_mpc_times.txt"),
        )
        .unwrap(),
        None,
    )
    .unwrap()
    .into_iter()
    .fold(0.0, f64::max);
    assert_eq!(s.constant_bound_s, max);
}

#[test]
fn config_errors_name_the_field() {
    let e = setup_with(|t| t.replace("q_ac = 5.0", "q_ack = 5.0")).unwrap_err();
    assert!(e.to_string().contains("q_ack"), "{e}");
    let e = setup_with(|t| t.replace("q_ac = 5.0", "q_ac = -5.0")).unwrap_err();
    assert!(e.to_string().contains("q_ac"), "{e}");
    let e = setup_with(|t| {
        t.replace(
            "precompensator_period_s = 0.001",
            "precompensator_period = 0.001",
        )
    })
    .unwrap_err();
    assert!(e.to_string().contains("precompensator_period"), "{e}");
    let e = setup_with(|t| {
        t.replace(
            "precompensator_period_s = 0.001",
            "precompensator_period_s = 0.0",
        )
    })
    .unwrap_err();
    assert!(
        e.to_string().contains("guard.sim.precompensator_period_s"),
        "{e}"
    );
    let e = setup_with(|t| t.replace("[guard.sim]", "[guard.sim]\ninfluence = \"nonsense\""))
        .unwrap_err();
    assert!(e.to_string().contains("nonsense"), "{e}");
}

#[test]
fn out_of_range_and_ignored_keys_are_errors_not_hangs() {
    // t_a_s = 1e5 used to hang `guard sim`, 1e9 to abort on a huge allocation.
    for t_a in ["1e5", "1e9"] {
        let e = setup_with(|t| t.replace("t_a_s = 0.02", &format!("t_a_s = {t_a}"))).unwrap_err();
        assert!(e.to_string().contains("t_a_s"), "{e}");
    }
    // A delay in [guard] would be ignored (every mode sets its own): refused, naming the key.
    let e = setup_with(|t| t.replace("[guard]\n", "[guard]\ndelay = \"wat\"\n")).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("guard.delay") && msg.contains("wat"), "{msg}");
    let e = setup_with(|t| t.replace("dt_s = 0.04", "dt_s = 1e6")).unwrap_err();
    assert!(e.to_string().contains("dt_s = 1e6"), "{e}");
    let e = setup_with(|t| t.replace("r_ac = 0.001", "r_ac = 1e300")).unwrap_err();
    assert!(e.to_string().contains("r_ac = 1e300"), "{e}");
    let e = setup_with(|t| t.replace("[guard.sim]\n", "[guard.sim]\nrecord_period_s = 1e9\n"))
        .unwrap_err();
    assert!(e.to_string().contains("guard.sim.record_period_s"), "{e}");
}

#[test]
fn a_trace_in_milliseconds_is_named_as_such() {
    let dir = std::env::temp_dir().join(format!("dg-sim-ms-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("ms.txt");
    std::fs::write(&trace, "20\n25\n30\n22\n").unwrap();
    let e = setup_with(|t| {
        t.replace("constant_bound_s = 0.2\n", "").replace(
            "kind = \"uniform\"\nmin_s = 0.02\nmax_s = 0.04",
            &format!("kind = \"trace\"\npath = {:?}", trace.display().to_string()),
        )
    })
    .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("milliseconds") && msg.contains("scale"),
        "{msg}"
    );
    // With the scale, it runs, without a warning.
    let s = setup_with(|t| {
        t.replace(
            "kind = \"uniform\"\nmin_s = 0.02\nmax_s = 0.04",
            &format!(
                "kind = \"trace\"\npath = {:?}\nscale = 0.001",
                trace.display().to_string()
            ),
        )
    })
    .unwrap();
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn modes_parse_with_clear_errors() {
    assert_eq!(
        Mode::parse_list("ideal, influence,ideal").unwrap(),
        vec![Mode::Ideal, Mode::Influence]
    );
    let e = Mode::parse_list("ideal,guarded").unwrap_err().to_string();
    assert!(e.contains("guarded") && e.contains("calibrated"), "{e}");
    assert!(Mode::parse_list(" , ").is_err());
}

#[test]
fn sweep_cells_merge_tables_and_replace_tagged_ones() {
    let mut base: toml::Table = toml::from_str(
        "a = 1\n[vehicle]\npreset = \"race_car\"\nmu = 1.6\n[compute_delay]\nkind = \"uniform\"\nmin_s = 0.0\nmax_s = 0.1\n",
    )
    .unwrap();
    let over: toml::Table = toml::from_str(
        "vehicle.mu = 1.4\ncompute_delay = { kind = \"constant\", seconds = 0.03 }\n",
    )
    .unwrap();
    merge(&mut base, &over);
    assert_eq!(base["vehicle"]["preset"].as_str(), Some("race_car"));
    assert_eq!(base["vehicle"]["mu"].as_float(), Some(1.4));
    let cd = base["compute_delay"].as_table().unwrap();
    assert_eq!(cd.len(), 2, "the old kind's fields are gone: {cd:?}");
    assert_eq!(
        label(&over),
        "compute_delay.kind=constant, compute_delay.seconds=0.03, vehicle.mu=1.4"
    );
}

fn write_grid(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("delayguard-sweep-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("grid.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_small_sweep_counts_successes_per_mode_and_group() {
    let base = scenario_path();
    let grid = write_grid(
        "small",
        &format!(
            "base = {:?}\nmodes = [\"unguarded\", \"influence\"]\nseeds = [5]\nset = {{ laps = 1 }}\n\
             [[group]]\nname = \"t_a\"\ncells = [ {{ t_a_s = 0.02 }} ]\n",
            base.display().to_string()
        ),
    );
    let g = Grid::load(&grid).unwrap();
    assert_eq!(g.runs(), 2);
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let r = run_sweep(&g, &|| {
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(calls.into_inner(), 2);
    assert_eq!(r.total_runs(), 1);
    assert_eq!(
        r.total_successes(Mode::Influence),
        1,
        "{}",
        r.summary_markdown()
    );
    assert_eq!(
        r.total_successes(Mode::Unguarded),
        0,
        "{}",
        r.summary_markdown()
    );
    let md = r.summary_markdown();
    assert!(md.contains("| t_a | 1 | 0 (0%) | 1 (100%) |"), "{md}");
    assert!(serde_json::to_string(&r).is_ok());
}

#[test]
fn a_bad_sweep_cell_is_named() {
    let base = scenario_path();
    let grid = write_grid(
        "bad",
        &format!(
            "base = {:?}\n[[group]]\nname = \"speed\"\ncells = [ {{ target_speed = 30.0 }} ]\n",
            base.display().to_string()
        ),
    );
    let e = Grid::load(&grid).unwrap_err().to_string();
    assert!(e.contains("speed") && e.contains("target_speed"), "{e}");
    let grid = write_grid(
        "nogroup",
        &format!("base = {:?}\n", base.display().to_string()),
    );
    assert!(Grid::load(&grid).is_err());
}

/// Issue 13, item 9: a guarded cycle's simulated t_c is the draw plus the guard's own work,
/// by default a deterministic model (guard::sim::guard_compute), so runs stay reproducible.
#[test]
fn the_guards_own_compute_is_in_the_simulated_tc_and_deterministic() {
    let short = |extra: &'static str| {
        move |t: String| {
            t.replace("laps = 3\n", "")
                .replace("duration_s = 400.0", "duration_s = 3.0")
                .replace("[guard.sim]\n", &format!("[guard.sim]\n{extra}"))
        }
    };
    let keep = guard::sim::Keep {
        traces: false,
        csv: false,
    };
    let run = |extra: &'static str| {
        let s = setup_with(short(extra)).unwrap();
        guard::sim::run_mode(&s, Mode::Influence, keep)
            .unwrap()
            .summary
    };
    let none = run("guard_compute = \"none\"\n");
    let model = run("");
    assert_eq!(
        model,
        run("guard_compute = \"model\"\n"),
        "model is the default"
    );
    assert_eq!(model, run(""), "and reproducible");
    // Same draws, plus 27.8 us + 20 x 0.41 us (and 2.4 us per active-set step, if any).
    let added_s = model.mean_compute_s - none.mean_compute_s;
    assert!(
        (36.0e-6 - 1e-7..60e-6).contains(&added_s),
        "{} s per cycle",
        added_s
    );
    // A model's coefficients are range-checked with their key.
    let e = setup_with(short("guard_compute_model = { fixed_s = -1.0 }\n")).unwrap_err();
    assert!(
        e.to_string()
            .contains("guard.sim.guard_compute_model.fixed_s"),
        "{e}"
    );
    // Measured: the wall clock of GuardCore::plan, positive, not reproducible.
    let measured = run("guard_compute = \"measured\"\n");
    assert!(measured.mean_compute_s > none.mean_compute_s);
}

/// `guard sweep` reports the same input defects `guard sim` warns about (issue 9, item 8): a
/// cell whose computation-time trace is in milliseconds is named, once, with the warning.
#[test]
fn a_sweep_names_a_cell_whose_trace_is_in_milliseconds() {
    let dir = std::env::temp_dir().join(format!("dg-sweep-ms-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("ms.txt");
    std::fs::write(&trace, "20\n25\n30\n22\n").unwrap();
    let grid = write_grid(
        "ms",
        &format!(
            "base = {:?}\nmodes = [\"unguarded\", \"constant\"]\nseeds = [5]\nset = {{ duration_s = 0.3 }}\n\
             [[group]]\nname = \"trace\"\ncells = [ {{ t_a_s = 0.02 }}, \
             {{ compute_delay = {{ kind = \"trace\", path = {:?} }} }} ]\n",
            scenario_path().display().to_string(),
            trace.display().to_string()
        ),
    );
    let r = run_sweep(&Grid::load(&grid).unwrap(), &|| {}).unwrap();
    assert_eq!(r.warnings.len(), 1, "{:?}", r.warnings);
    let w = &r.warnings[0];
    assert!(
        w.contains("group \"trace\"") && w.contains("compute_delay.kind=trace"),
        "{w}"
    );
    assert!(w.contains("milliseconds") && w.contains("scale"), "{w}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every numeric key of a scenario has an upper bound (issue 9, item 4; `plant::ranges`): a
/// value that would disable a check or stall the run is refused, naming the key.
#[test]
fn scenario_vehicle_events_and_policy_values_out_of_range_are_named() {
    for (edit, key) in [
        ("[vehicle]\npreset = \"race_car\"\n", "vehicle.mass_kg"),
        (
            "[vehicle]\npreset = \"race_car\"\n",
            "vehicle.k_delta_per_s",
        ),
        (
            "[vehicle]\npreset = \"race_car\"\n",
            "vehicle.brake_max_mps2",
        ),
        ("[vehicle]\npreset = \"race_car\"\n", "vehicle.front_tire.d"),
        ("[events]\n", "events.max_slip_angle_rad"),
        ("[policy]\n", "policy.control_period_s"),
    ] {
        let field = key.rsplit_once('.').unwrap().1;
        let field = if key.contains("front_tire") {
            "front_tire = { d = 1e300 }\n".to_string()
        } else {
            format!("{field} = 1e300\n")
        };
        let text = headline_text().replace("control_period_s = 0.01\n", "");
        let text = if text.contains(edit) {
            text.replacen(edit, &format!("{edit}{field}"), 1)
        } else {
            format!("{text}\n{edit}{field}")
        };
        let e = match Scenario::from_toml_str(&text) {
            Err(e) => e.to_string(),
            Ok(sc) => SimSetup::from_scenario(sc).unwrap_err().to_string(),
        };
        assert!(e.contains(key) && e.contains("1e300"), "{key}: {e}");
    }
}
