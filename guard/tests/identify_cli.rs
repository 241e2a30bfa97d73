//! `guard identify` through the binary: a plant log gives a fragment the guard loads, exit 0;
//! a log without excitation exits 5 with the reason.

use std::process::Command;

use plant::manoeuvre::{self, Manoeuvre};
use plant::sim::PlantConfig;
use plant::vehicle::VehicleParams;

#[test]
fn identify_writes_a_loadable_fragment_and_refuses_an_unexcited_log() {
    let dir = std::env::temp_dir().join(format!("dg-identify-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let m = Manoeuvre {
        speeds_mps: vec![8.0, 14.0],
        steps_per_speed: 6,
        ..Manoeuvre::default()
    };
    let cfg = PlantConfig {
        t_a_s: 0.03,
        ..PlantConfig::default()
    };
    let log = manoeuvre::run(VehicleParams::prius(), cfg, &m).unwrap();
    let good = dir.join("good.csv");
    std::fs::write(&good, manoeuvre::to_csv(&log)).unwrap();
    let frag = dir.join("vehicle.toml");
    let png = dir.join("fit.png");
    let run = Command::new(env!("CARGO_BIN_EXE_guard"))
        .args(["identify", "--bootstrap", "10", "--log"])
        .arg(&good)
        .arg("--out")
        .arg(&frag)
        .arg("--plot")
        .arg(&png)
        .output()
        .unwrap();
    let text = std::fs::read_to_string(&frag).unwrap_or_default();
    let png_len = std::fs::metadata(&png).map(|m| m.len()).unwrap_or(0);
    // Straight ahead for 10 s: refused.
    let mut flat = String::from(manoeuvre::CSV_HEADER);
    flat.push('\n');
    for i in 0..1000 {
        flat.push_str(&format!("{},0,0,10,0\n", i as f64 * 0.01));
    }
    let bad = dir.join("flat.csv");
    std::fs::write(&bad, flat).unwrap();
    let refused = Command::new(env!("CARGO_BIN_EXE_guard"))
        .args(["identify", "--log"])
        .arg(&bad)
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);

    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let cfg = guard::config::RunConfig::from_toml_str(&text).unwrap();
    assert!((cfg.guard.t_a_s - 0.03).abs() < 0.01, "{text}");
    assert!(
        (cfg.guard.model.k_delta_per_s / 30.0 - 1.0).abs() < 0.05,
        "{text}"
    );
    assert!(png_len > 10_000, "plot of {png_len} bytes");
    assert_eq!(refused.status.code(), Some(5));
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("not enough excitation"), "{err}");
}
