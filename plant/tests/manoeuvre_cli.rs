//! `plant --manoeuvre ident`: the offline identification run writes the plain CSV that
//! `guard identify` reads, without a domain or any IPC.

use std::process::Command;

#[test]
fn plant_manoeuvre_ident_writes_the_log() {
    let dir = std::env::temp_dir().join(format!("dg-manoeuvre-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("ident.csv");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/prius_handling.toml");
    let st = Command::new(env!("CARGO_BIN_EXE_plant"))
        .args([
            "--manoeuvre",
            "ident",
            "--scenario",
            scenario,
            "--rate-hz",
            "50",
            "--ident-log",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let text = std::fs::read_to_string(&out);
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let text = text.unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(plant::manoeuvre::CSV_HEADER));
    let m = plant::manoeuvre::Manoeuvre {
        rate_hz: 50.0,
        ..Default::default()
    };
    let rows = lines.count() as f64;
    let want = plant::manoeuvre::duration_s(&m) * 50.0;
    assert!((rows - want).abs() < 40.0, "{rows} rows, want about {want}");
    // Without --ident-log it is refused by name.
    let st = Command::new(env!("CARGO_BIN_EXE_plant"))
        .args(["--manoeuvre", "ident", "--scenario", scenario])
        .output()
        .unwrap();
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("--ident-log"));
}
