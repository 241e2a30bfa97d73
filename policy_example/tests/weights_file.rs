//! The weights file: committed weights, their embedded configuration, reproducible training,
//! and clear errors for bad files.

use policy_example::train::{train, TrainConfig};
use policy_example::weights::{builtin_file, WeightsFile, BUILTIN_NAMES};
use policy_example::{DrivingPolicy, PolicyConfig, PolicyError};

fn committed(name: &str) -> WeightsFile {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("weights")
        .join(format!("{name}.json"));
    WeightsFile::load(&path).unwrap()
}

#[test]
fn committed_weights_carry_the_configuration_they_came_from() {
    let mlp = builtin_file("mlp").unwrap();
    assert_eq!(mlp.training, Some(TrainConfig::primary()));
    assert_eq!(mlp.policy, PolicyConfig::default());
    assert_eq!(mlp.policy, TrainConfig::primary().policy);
    let smooth = builtin_file("mlp_smooth").unwrap();
    assert_eq!(smooth.training, Some(TrainConfig::smooth()));
    assert_ne!(smooth.mlp, mlp.mlp);
    for name in BUILTIN_NAMES {
        let f = builtin_file(name).unwrap();
        let r = f.result.as_ref().unwrap();
        // The full-budget nets fit the expert to well under 1 m/s^2 of lateral acceleration.
        assert!(r.train_loss_rms_mps2 < 1.0, "{name}: {r:?}");
        assert!(r.validation_loss_rms_mps2 < 1.0, "{name}: {r:?}");
        // include_str! and the file on disk are the same weights.
        assert_eq!(committed(name), f);
    }
}

#[test]
fn training_is_bit_for_bit_reproducible_and_matches_the_committed_reduced_run() {
    let cfg = TrainConfig::primary().quick();
    let a = train(&cfg, |_| {}).unwrap();
    let b = train(&cfg, |_| {}).unwrap();
    assert_eq!(a, b, "two runs with the same seed differ");
    // The committed reduced-budget weights (`policy_example train --quick`) agree within
    // 1e-9 per parameter; the same machine gives them bit for bit, the tolerance allows for
    // another libm's last-bit differences in tanh/sin/cos.
    let reference = committed("mlp_quick");
    assert_eq!(reference.training, Some(cfg.clone()));
    let (pa, pr) = (a.mlp.parameters(), reference.mlp.parameters());
    for (i, (x, y)) in pa.iter().zip(pr.iter()).enumerate() {
        assert!((x - y).abs() <= 1e-9, "parameter {i}: {x} vs {y}");
    }
    let (ra, rr) = (a.result.unwrap(), reference.result.unwrap());
    assert!(
        (ra.train_loss_rms_mps2 - rr.train_loss_rms_mps2).abs() <= 1e-9 * rr.train_loss_rms_mps2
    );
    // A different seed gives different weights (the seed is really used).
    let mut other = cfg;
    other.seed += 1;
    assert_ne!(train(&other, |_| {}).unwrap().mlp, a.mlp);
}

#[test]
fn save_and_load_are_exact() {
    let f = builtin_file("mlp").unwrap();
    let dir = std::env::temp_dir().join(format!("pe-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("w.json");
    f.save(&path).unwrap();
    assert_eq!(WeightsFile::load(&path).unwrap(), f);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn text() -> String {
    builtin_file("mlp").unwrap().to_json_string()
}

fn format_error(text: &str) -> (String, String) {
    match WeightsFile::from_json_str(text, "test") {
        Err(PolicyError::Format { field, message, .. }) => (field, message),
        other => panic!("expected a format error, got {other:?}"),
    }
}

#[test]
fn load_errors_name_the_problem() {
    // Missing file.
    let e = DrivingPolicy::load(
        std::path::Path::new("/nonexistent/w.json"),
        plant::track::Track::builtin("rounded_rectangle").unwrap(),
        PolicyConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, PolicyError::Io { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent/w.json"));

    // Broken JSON: the error carries line and column.
    let broken = text().replacen("\"layers\"", "\"layers\" ]", 1);
    let e = WeightsFile::from_json_str(&broken, "broken.json").unwrap_err();
    assert!(matches!(e, PolicyError::Parse { .. }), "{e}");
    assert!(
        e.to_string().contains("broken.json") && e.to_string().contains("line"),
        "{e}"
    );

    // Unknown field.
    let unknown = text().replacen("\"format\"", "\"colour\": 1, \"format\"", 1);
    let e = WeightsFile::from_json_str(&unknown, "t").unwrap_err();
    assert!(e.to_string().contains("colour"), "{e}");

    let mut v: serde_json::Value = serde_json::from_str(&text()).unwrap();
    // Wrong format tag.
    let mut w = v.clone();
    w["format"] = "other".into();
    assert_eq!(format_error(&w.to_string()).0, "format");
    // A row too short.
    let mut w = v.clone();
    w["layers"][1]["weights"][3].as_array_mut().unwrap().pop();
    assert_eq!(
        format_error(&w.to_string()),
        (
            "layers[1].weights[3]".into(),
            "expected 4 values, found 3".into()
        )
    );
    // A missing layer.
    let mut w = v.clone();
    w["layers"].as_array_mut().unwrap().pop();
    assert_eq!(format_error(&w.to_string()).0, "layers");
    // A bias of the wrong length.
    let mut w = v.clone();
    w["layers"][2]["bias"]
        .as_array_mut()
        .unwrap()
        .push(0.0.into());
    assert_eq!(format_error(&w.to_string()).0, "layers[2].bias");
    // Input scale.
    let mut w = v.clone();
    w["input_scale"] = serde_json::json!([1.0, 2.0]);
    assert_eq!(format_error(&w.to_string()).0, "input_scale");
    // A bad policy configuration names its field.
    v["policy"]["lookahead_base_m"] = (-1.0).into();
    assert_eq!(format_error(&v.to_string()).0, "policy.lookahead_base_m");

    // Unknown builtin.
    let e = builtin_file("nope").unwrap_err();
    assert!(e.to_string().contains("mlp_smooth"), "{e}");
}

#[test]
fn bad_policy_configurations_are_refused() {
    let track = plant::track::Track::builtin("rounded_rectangle").unwrap();
    let mlp = builtin_file("mlp").unwrap().mlp;
    for (field, cfg) in [
        (
            "target_speed_mps",
            PolicyConfig {
                target_speed_mps: 0.0,
                ..PolicyConfig::default()
            },
        ),
        (
            "steering_limit_rad",
            PolicyConfig {
                steering_limit_rad: 2.0,
                ..PolicyConfig::default()
            },
        ),
        (
            "lookahead_time_s",
            PolicyConfig {
                lookahead_time_s: f64::NAN,
                ..PolicyConfig::default()
            },
        ),
        (
            "lateral_accel_limit_mps2",
            PolicyConfig {
                lateral_accel_limit_mps2: Some(-1.0),
                ..PolicyConfig::default()
            },
        ),
    ] {
        match DrivingPolicy::try_new(mlp.clone(), track.clone(), cfg) {
            Err(PolicyError::Config { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
}

#[test]
fn bad_training_configurations_are_refused() {
    let mut c = TrainConfig::primary().quick();
    c.batch_size = 0;
    let e = train(&c, |_| {}).unwrap_err();
    assert!(e.to_string().contains("batch_size"), "{e}");
    let mut c = TrainConfig::primary().quick();
    c.train_tracks = vec![policy_example::track_gen::TrackSpec::Builtin(
        "atlantis".into(),
    )];
    let e = train(&c, |_| {}).unwrap_err();
    assert!(e.to_string().contains("atlantis"), "{e}");
}
