//! Bad track files and scenario files get errors that name the line or the field; the
//! bundled example scenarios all load (issue part 5).

use std::path::{Path, PathBuf};

use plant::scenario::{Scenario, ScenarioError};
use plant::track::{Track, TrackError, TrackPoint};

fn line_of(text: &str) -> (usize, String) {
    match Track::from_csv_str(text) {
        Err(TrackError::Line { line, message }) => (line, message),
        other => panic!("expected a line error, got {other:?}"),
    }
}

const HEADER: &str = "# x_m,y_m,w_tr_right_m,w_tr_left_m\n";

#[test]
fn track_file_errors_name_the_line() {
    let cases: &[(&str, usize, &str)] = &[
        ("0,0,5,5\n1,0,5,5\n1,1,5\n", 4, "columns"),
        ("0,0,5,5\n1,0,5,5,3\n1,1,5,5\n", 3, "columns"),
        ("0,0,5,5\n1,zero,5,5\n1,1,5,5\n", 3, "y_m"),
        ("0,0,5,5\n1,0,5,5\n1,0,5,5\n0,1,5,5\n", 4, "duplicate"),
        ("0,0,5,5\n1,0,-1,5\n1,1,5,5\n", 3, "width must be > 0"),
        ("0,0,5,5\n1,0,5,5\n1,inf,5,5\n", 4, "non-finite"),
        ("0,0,5,5\n1,0,5,NaN\n1,1,5,5\n", 3, "non-finite"),
        ("0,0,5,5\n1,0,5,5\n", 3, "at least 3"),
        ("", 1, "at least 3"),
        // Three rows, but the last closes the loop explicitly: two distinct points.
        ("0,0,5,5\n1,0,5,5\n0,0,5,5\n", 4, "at least 3"),
    ];
    for &(body, line, word) in cases {
        let (got_line, message) = line_of(&format!("{HEADER}{body}"));
        assert_eq!(got_line, line, "{body:?}: {message}");
        assert!(
            message.contains(word),
            "{body:?}: {message:?} should mention {word:?}"
        );
    }
}

/// Inputs a track must refuse (each was accepted before, and the last "succeeded" with 0 m
/// driven).
#[test]
fn degenerate_tracks_are_refused_naming_the_line() {
    let cases: &[(&str, usize, &str)] = &[
        // No width.
        ("0,0,5,5\n1,0,0,0\n1,1,5,5\n", 3, "width must be > 0"),
        (
            "0,0,0,0\n10,0,0,0\n10,10,0,0\n0,10,0,0\n",
            2,
            "width must be > 0",
        ),
        // All points on one line.
        (
            "0,0,5,5\n1,0,5,5\n2,0,5,5\n3,0,5,5\n",
            2,
            "encloses no area",
        ),
        // A figure-8 (the centre line crosses itself).
        (
            "0,0,5,5\n10,10,5,5\n20,0,5,5\n30,10,5,5\n30,0,5,5\n20,10,5,5\n10,0,5,5\n0,10,5,5\n",
            6,
            "crosses or touches itself",
        ),
        // Offset by 1e15 m: f64 resolves an eighth of a metre there.
        (
            "1e15,0,5,5\n1e15,10,5,5\n1.00000000000001e15,10,5,5\n",
            2,
            "beyond 1e7 m",
        ),
    ];
    for &(body, line, word) in cases {
        let (got_line, message) = line_of(&format!("{HEADER}{body}"));
        assert_eq!(got_line, line, "{body:?}: {message}");
        assert!(
            message.contains(word),
            "{body:?}: {message:?} should mention {word:?}"
        );
    }
    // A smooth figure-8 from points; every bundled track still loads.
    let eight: Vec<TrackPoint> = (0..200)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / 200.0;
            TrackPoint {
                x_m: 100.0 * a.sin(),
                y_m: 50.0 * (2.0 * a).sin(),
                w_right_m: 4.0,
                w_left_m: 4.0,
            }
        })
        .collect();
    let e = Track::from_points(&eight).unwrap_err().to_string();
    assert!(e.contains("crosses"), "{e}");
    for name in Track::builtin_names() {
        Track::builtin(name).unwrap();
    }
}

#[test]
fn comments_blank_lines_and_explicit_closure_are_accepted() {
    let t = Track::from_csv_str(
        "# header\n\n0,0,5,5\n  # indented comment\n10, 0, 5, 5\n10,10,5,5\n0,10,5,5\n0,0,5,5\n",
    )
    .unwrap();
    assert_eq!(t.points().len(), 4);
    assert!((t.length_m() - 40.0).abs() < 1e-12);
}

#[test]
fn track_load_errors_name_the_file() {
    let missing = Path::new("/nonexistent/track.csv");
    let e = Track::load(missing).unwrap_err();
    assert!(matches!(e, TrackError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/track.csv"));

    let dir = std::env::temp_dir().join(format!("plant-config-errors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.csv");
    std::fs::write(&path, "0,0,5,5\n1,0,5,5\n2,0,5\n").unwrap();
    let msg = Track::load(&path).unwrap_err().to_string();
    assert!(msg.contains("bad.csv") && msg.contains("line 3"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();

    assert!(matches!(
        Track::builtin("monza"),
        Err(TrackError::UnknownBuiltin { .. })
    ));
    assert!(matches!(
        Track::from_points(&[]),
        Err(TrackError::TooFewPoints { count: 0 })
    ));
}

const GOOD: &str = r#"
duration_s = 10.0
target_speed_mps = 10.0
t_a_s = 0.02
[track]
builtin = "rounded_rectangle"
[vehicle]
preset = "prius"
"#;

fn scenario_error(extra_top: &str, extra_tables: &str) -> String {
    let text = format!("{extra_top}\n{GOOD}\n{extra_tables}");
    match Scenario::from_toml_str(&text) {
        Ok(_) => panic!("accepted:\n{text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn minimal_scenario_is_accepted_with_defaults() {
    let sc = Scenario::from_toml_str(GOOD).unwrap();
    assert_eq!(sc.substep_s, 1e-3);
    assert_eq!(sc.seed, 0);
    let track = sc.load_track().unwrap();
    let plant = sc.build_plant(&track).unwrap();
    assert_eq!(plant.time_ns(), 0);
    let s = plant.state();
    let (x, y, h) = track.point_at(0.0);
    assert_eq!((s.x_m, s.y_m), (x, y));
    assert!((s.yaw_rad - h).abs() < 1e-12);
    assert!(sc.is_done(10.0, 0) && !sc.is_done(9.9, 5));
}

#[test]
fn scenario_errors_name_the_field() {
    let cases: &[(&str, &str, &str)] = &[
        ("colour = \"red\"", "", "colour"),
        ("", "[vehicle.front_tire]\nq = 1.0", "q"),
        ("", "[initial]\nspeed = 3.0", "speed"),
        ("", "[sensor_noise]\nposition = 0.1", "position"),
        ("", "[events]\nmax_slip = 0.1", "max_slip"),
        (
            "",
            "[compute_delay]\nkind = \"constant\"\nseconds = 0.1\nextra = 1",
            "extra",
        ),
        ("", "[compute_delay]\nkind = \"quantum\"", "quantum"),
        ("", "[sensor_noise]\nyaw_rad = -0.1", "sensor_noise.yaw_rad"),
        (
            "",
            "[sensor_noise]\nposition_m = 1e9",
            "sensor_noise.position_m",
        ),
        ("", "[initial]\nspeed_mps = 1e6", "initial.speed_mps"),
        ("", "[initial]\nspeed_mps = -1.0", "initial.speed_mps"),
        ("", "[initial]\nx_m = 1.0\ny_m = 2.0", "initial.yaw_rad"),
        (
            "",
            "[initial]\nx_m = 1.0\ny_m = 2.0\nyaw_rad = 0.0\ns_m = 3.0",
            "initial.s_m",
        ),
        ("", "[initial]\nsteering_rad = 1.2", "initial.steering_rad"),
        (
            "",
            "[events]\nmax_slip_angle_rad = 0.0",
            "events.max_slip_angle_rad",
        ),
        (
            "",
            "[compute_delay]\nkind = \"uniform\"\nmin_s = 0.2\nmax_s = 0.1",
            "max_s",
        ),
    ];
    for &(top, tables, field) in cases {
        let msg = scenario_error(top, tables);
        assert!(
            msg.contains(field),
            "{top}{tables}: {msg:?} should name {field:?}"
        );
    }
}

#[test]
fn scenario_range_errors_name_the_field() {
    let replace = |from: &str, to: &str| {
        let text = GOOD.replace(from, to);
        assert_ne!(text, GOOD, "{from}");
        Scenario::from_toml_str(&text).unwrap_err().to_string()
    };
    let cases: &[(&str, &str, &str)] = &[
        ("t_a_s = 0.02", "t_a_s = -0.01", "t_a_s"),
        ("t_a_s = 0.02", "", "t_a_s"),
        ("duration_s = 10.0", "duration_s = 0.0", "duration_s"),
        ("duration_s = 10.0", "", "duration_s"),
        ("duration_s = 10.0", "laps = 0", "laps"),
        (
            "target_speed_mps = 10.0",
            "target_speed_mps = -3.0",
            "target_speed_mps",
        ),
        ("preset = \"prius\"", "preset = \"tractor\"", "preset"),
        (
            "preset = \"prius\"",
            "preset = \"prius\"\nmu = -0.5",
            "vehicle.mu",
        ),
        (
            "preset = \"prius\"",
            "preset = \"prius\"\nblend_speed_high_mps = 0.1",
            "vehicle.blend_speed_high_mps",
        ),
        (
            "preset = \"prius\"",
            "preset = \"prius\"\nwheelbase_m = 3.0",
            "wheelbase_m",
        ),
        (
            "builtin = \"rounded_rectangle\"",
            "builtin = \"monza\"",
            "track.builtin",
        ),
        (
            "builtin = \"rounded_rectangle\"",
            "builtin = \"rounded_rectangle\"\npath = \"x.csv\"",
            "track",
        ),
        (
            "t_a_s = 0.02",
            "t_a_s = 0.02\nsubstep_s = 0.01",
            "substep_s",
        ),
        // Values that used to hang or abort a run (a queue of t_a of commands, a buffer of
        // exabytes) or ask for centuries of simulation.
        ("t_a_s = 0.02", "t_a_s = 1e5", "t_a_s"),
        ("t_a_s = 0.02", "t_a_s = 1e9", "t_a_s"),
        ("duration_s = 10.0", "duration_s = 1e12", "duration_s"),
        ("duration_s = 10.0", "laps = 100000", "laps"),
        (
            "target_speed_mps = 10.0",
            "target_speed_mps = 1e6",
            "target_speed_mps",
        ),
    ];
    for &(from, to, field) in cases {
        let msg = replace(from, to);
        assert!(msg.contains(field), "{to}: {msg:?} should name {field:?}");
    }
}

#[test]
fn unknown_field_error_points_at_the_line() {
    let msg = scenario_error("", "[vehicle.rear_tire]\nb = 11.0\nbee = 3.0");
    // toml reports the position of the offending key.
    assert!(msg.contains("bee") && msg.contains("line"), "{msg}");
}

#[test]
fn kinematic_vehicle_accepts_coarse_substep_but_dynamic_does_not() {
    let kin = GOOD
        .replace("preset = \"prius\"", "preset = \"kinematic\"")
        .replace("t_a_s = 0.02", "t_a_s = 0.02\nsubstep_s = 0.04");
    Scenario::from_toml_str(&kin).unwrap();
    let dynamic = GOOD.replace("t_a_s = 0.02", "t_a_s = 0.02\nsubstep_s = 0.002");
    assert!(
        matches!(Scenario::from_toml_str(&dynamic), Err(ScenarioError::Invalid { field, .. }) if field == "substep_s")
    );
}

#[test]
fn missing_track_file_is_reported_at_load() {
    let dir = std::env::temp_dir().join(format!("plant-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sc_path = dir.join("s.toml");
    let text = GOOD.replace(
        "builtin = \"rounded_rectangle\"",
        "path = \"tracks/mine.csv\"",
    );
    std::fs::write(&sc_path, text).unwrap();
    let sc = Scenario::load(&sc_path).unwrap();
    let msg = sc.load_track().unwrap_err().to_string();
    // Relative to the scenario file, not the working directory.
    assert!(
        msg.contains(&dir.join("tracks/mine.csv").display().to_string()),
        "{msg}"
    );
    std::fs::create_dir_all(dir.join("tracks")).unwrap();
    std::fs::write(
        dir.join("tracks/mine.csv"),
        "0,0,3,3\n50,0,3,3\n50,50,3,3\n0,50,3,3\n",
    )
    .unwrap();
    assert!((sc.load_track().unwrap().length_m() - 200.0).abs() < 1e-12);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn example_scenarios() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    v
}

#[test]
fn example_scenarios_load_and_build() {
    let files = example_scenarios();
    assert!(files.len() >= 4, "{files:?}");
    let mut presets = Vec::new();
    for path in files {
        let sc = Scenario::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let track = sc.load_track().unwrap();
        let mut plant = sc.build_plant(&track).unwrap();
        plant.advance(0.5).unwrap();
        assert!(plant.state().x_m.is_finite());
        sc.compute_delay_model().sampler(sc.seed).unwrap().next_s();
        presets.push(sc.vehicle.preset.clone());
        // Re-serialising gives a scenario that parses to the same thing.
        let again = Scenario::from_toml_str(&toml::to_string(&sc).unwrap()).unwrap();
        assert_eq!(again.vehicle, sc.vehicle);
        assert_eq!(again.initial, sc.initial);
    }
    for p in ["prius", "race_car", "kinematic"] {
        assert!(
            presets.iter().any(|q| q == p),
            "no example scenario uses {p}"
        );
    }
}

#[test]
fn generated_track_in_a_scenario() {
    let text = GOOD.replace(
        "builtin = \"rounded_rectangle\"",
        "generated = { kind = \"hairpins\", seed = 4 }",
    );
    let sc = Scenario::from_toml_str(&text).unwrap();
    let track = sc.load_track().unwrap();
    let direct = Track::generated(plant::track_gen::GeneratedKind::Hairpins, 4).unwrap();
    assert_eq!(track.points(), direct.points());
    // Two sources, or an unknown kind, are errors naming the field.
    let both = GOOD.replace(
        "builtin = \"rounded_rectangle\"",
        "builtin = \"rounded_rectangle\"\ngenerated = { kind = \"hairpins\", seed = 4 }",
    );
    let e = Scenario::from_toml_str(&both).unwrap_err().to_string();
    assert!(e.contains("track") && e.contains("exactly one"), "{e}");
    let bad = GOOD.replace(
        "builtin = \"rounded_rectangle\"",
        "generated = { kind = \"spirals\", seed = 4 }",
    );
    let e = Scenario::from_toml_str(&bad).unwrap_err().to_string();
    assert!(e.contains("spirals"), "{e}");
}
