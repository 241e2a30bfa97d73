//! `guard estimate` and `guard synth` end to end, through the real binary.

use std::process::Command;

fn guard() -> Command {
    Command::new(env!("CARGO_BIN_EXE_guard"))
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("dg_influence_cli_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn json_reports_every_estimator_of_the_lineup() {
    let out = guard()
        .args(["estimate", "--builtin", "gazebo_mpc_times", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["samples"], 500);
    assert_eq!(v["scored"], 499);
    let est = v["estimators"].as_object().unwrap();
    for name in guard::estimators::evaluate::DEFAULT_LINEUP {
        let s = &est[name];
        let (cov, misses) = (
            s["coverage"].as_f64().unwrap(),
            s["misses"].as_u64().unwrap(),
        );
        assert!(
            (cov - (499 - misses) as f64 / 499.0).abs() < 1e-12,
            "{name}"
        );
        assert!(s["mean_margin_s"].is_f64() && s["p95_margin_s"].is_f64());
    }
    assert_eq!(est["constant_max"]["misses"], 0);
}

#[test]
fn table_and_png_from_a_trace_file_column() {
    let png = tmp("plot.png");
    let out = guard()
        .args(["estimate", "--trace"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/data/compute-times/carla_mpc_with_comp.csv"
        ))
        .args([
            "--column",
            "1",
            "-e",
            "influence",
            "-e",
            "rfc6298",
            "--plot",
        ])
        .arg(&png)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("200 samples"), "{stdout}");
    assert!(stdout.contains("influence") && stdout.contains("rfc6298"));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    std::fs::remove_file(&png).unwrap();
}

#[test]
fn synth_writes_a_trace_that_estimate_reads_back() {
    let path = tmp("step.txt");
    let st = guard()
        .args([
            "synth", "--shape", "step", "--len", "600", "--seed", "4", "--out",
        ])
        .arg(&path)
        .status()
        .unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&path).unwrap();
    let values = plant::compute_delay::parse_trace(&text, None).unwrap();
    let direct = plant::compute_delay::Synthetic::default_for("step", 600)
        .unwrap()
        .generate(600, 4)
        .unwrap();
    assert_eq!(values, direct);
    let out = guard()
        .args(["estimate", "--json", "-e", "calibrated:0.05", "--trace"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["scored"], 599);
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn errors_are_clear() {
    let bad = tmp("bad.txt");
    std::fs::write(&bad, "0.01\n0.02\nfast\n").unwrap();
    let out = guard()
        .args(["estimate", "--trace"])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3") && err.contains("fast"), "{err}");

    let out = guard()
        .args([
            "estimate",
            "--builtin",
            "gazebo_mpc_times",
            "-e",
            "window_max:0",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("window"));

    let out = guard()
        .args(["estimate", "--trace"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/data/compute-times/carla_mpc_with_comp.csv"
        ))
        .arg("--json")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("column"));
    std::fs::remove_file(&bad).unwrap();
}

#[test]
fn synth_writes_a_family_member_and_estimate_scores_a_small_family() {
    let path = tmp("member.txt");
    let st = guard()
        .args(["synth", "--member", "3", "--out"])
        .arg(&path)
        .status()
        .unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(&path).unwrap();
    let values = plant::compute_delay::parse_trace(&text, None).unwrap();
    let m = plant::compute_delay::family_member(3, plant::compute_delay::DEFAULT_FAMILY_SEED);
    assert_eq!(m.class, "bimodal");
    assert_eq!(values, m.generate().unwrap());
    std::fs::remove_file(&path).unwrap();

    let out = guard()
        .args([
            "estimate",
            "--family",
            "--count",
            "6",
            "--json",
            "--no-plot",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let reports = v.as_array().unwrap();
    assert_eq!(reports.len(), 2, "one report per target");
    for r in reports {
        // Six generated traces and the three bundled ones, every estimator on each.
        assert_eq!(r["traces"].as_array().unwrap().len(), 9);
        let names: Vec<&str> = r["summaries"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["estimator"].as_str().unwrap())
            .collect();
        let alpha = r["alpha"].as_f64().unwrap();
        assert!(
            names.contains(&format!("conformal:{alpha}").as_str()),
            "{names:?}"
        );
    }
}

#[test]
fn a_trace_in_milliseconds_is_scored_with_a_warning() {
    let path = tmp("ms_trace.txt");
    let text: String = (0..200)
        .map(|i| format!("{}\n", 20.0 + (i % 7) as f64))
        .collect();
    std::fs::write(&path, text).unwrap();
    let out = guard()
        .args(["estimate", "--no-plot", "--trace", path.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("warning:") && err.contains("milliseconds"),
        "{err}"
    );
    // A trace in seconds: no warning.
    std::fs::write(&path, "0.020\n0.021\n0.025\n0.022\n").unwrap();
    let out = guard()
        .args(["estimate", "--no-plot", "--trace", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!String::from_utf8_lossy(&out.stderr).contains("warning"));
}
