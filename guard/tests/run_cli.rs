//! `guard run` and `guard replay` as a user meets them: bad input gets a clear error naming
//! the key (and line), a missing plant is reported by name, a flight record replays to a
//! summary and CSV. (The live runs with real processes are in tests/tests/guard_e2e.rs.)

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use guard::recorder::{CycleRecord, RecordHeader, Recorder};
use ipc_schema::{Domain, GuardMode};

fn guard(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_guard"))
        .args(args)
        .output()
        .expect("running guard")
}

/// A scratch directory removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(stem: &str) -> Self {
        let d = std::env::temp_dir().join(format!(
            "dg-run-cli-{stem}-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos())
        ));
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }

    fn file(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn config_errors_name_the_key_and_the_line() {
    let s = Scratch::new("cfg");
    for (text, needles) in [
        (
            "[run]\nduration_s = 1\nspeed = 3\n",
            &["speed", "line 3"][..],
        ),
        ("[guard]\nhorizon = 0\n", &["guard.horizon"][..]),
        (
            "[precompensator]\nrate_hz = 2\n",
            &["precompensator.rate_hz"][..],
        ),
        ("[ipc]\ndomain = \"no spaces\"\n", &["ipc.domain"][..]),
        ("[policy\n", &["line 1"][..]),
    ] {
        let cfg = s.file("bad.toml", text);
        let o = guard(&["run", "--config", cfg.to_str().unwrap()]);
        assert!(!o.status.success(), "{text:?} accepted");
        let e = stderr(&o);
        for n in needles {
            assert!(e.contains(n), "{text:?}: {e}");
        }
    }
    let o = guard(&["run", "--config", "/nonexistent/guard.toml"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("/nonexistent/guard.toml"));
    // Overrides are validated too.
    let cfg = s.file("ok.toml", "");
    let o = guard(&["run", "--config", cfg.to_str().unwrap(), "--plan", "c"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--plan"), "{}", stderr(&o));
    // Plan A asks no policy and needs a reference path (issue 11): an inconsistent file or
    // override names the key.
    for (args, needle) in [
        (&["--plan", "a"][..], "guard.plan_a.reference_track"),
        (&["--plan", "a", "--primary", "mlp"][..], "policy.primary"),
    ] {
        let mut all = vec!["run", "--config", cfg.to_str().unwrap()];
        all.extend_from_slice(args);
        let o = guard(&all);
        assert!(!o.status.success(), "{args:?} accepted");
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
    let a = s.file(
        "a.toml",
        "[policy]\nbackup = \"pp\"\n[guard]\nplan = \"a\"\n[guard.plan_a]\nreference_track = \"rounded_rectangle\"\n",
    );
    let o = guard(&["run", "--config", a.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("policy.backup"), "{}", stderr(&o));
    let missing = s.file(
        "missing.toml",
        "[guard]\nplan = \"a\"\n[guard.plan_a]\nreference_csv = \"no_such_path.csv\"\n[run]\nwait_for_plant_s = 0.1\n",
    );
    let o = guard(&["run", "--config", missing.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("reference_csv") && e.contains("no_such_path.csv"),
        "{e}"
    );
}

#[test]
fn without_a_plant_the_guard_says_where_it_looked() {
    let s = Scratch::new("noplant");
    let domain = Domain::unique("cli-noplant");
    let cfg = s.file(
        "guard.toml",
        &format!("[ipc]\ndomain = \"{domain}\"\n[run]\nwait_for_plant_s = 0.3\n"),
    );
    let o = guard(&["run", "--config", cfg.to_str().unwrap()]);
    let _ = domain.remove_resources();
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("no plant state"), "{e}");
    assert!(e.contains(&domain.services().plant_state()), "{e}");
}

fn record(i: u64, mode: GuardMode) -> CycleRecord {
    CycleRecord {
        cycle_id: i,
        t_ns: i * 40_000_000,
        state_stamp_ns: i * 40_000_000,
        state_seq: i,
        x_m: i as f64,
        y_m: 0.0,
        yaw_rad: 0.0,
        speed_mps: 5.0,
        steering_actual_rad: 0.0,
        state_flags: 0,
        mode,
        active_policy: "mlp".into(),
        primary_policy: "mlp".into(),
        tc_measured_s: 0.002,
        tc_estimate_s: 0.003,
        td_estimate_s: 0.023,
        qp_ran: true,
        qp_status: 0,
        qp_iterations: 6,
        qp_solve_time_s: 6e-5,
        plan_steering_rad: 0.01,
        plan_accel_mps2: 0.0,
        late: false,
        late_plans: 0,
        clamped_commands: 0,
        fallback_count: u32::from(mode != GuardMode::Primary),
        pre_ticks: i * 20,
        pre_commands_sent: i * 20,
        pre_missed_ticks: 0,
        pre_minimum_risk_ticks: 0,
        pre_sink_errors: 0,
        fault: (mode != GuardMode::Primary).then(|| "policy is dead".into()),
        transition: (i == 7).then(|| "Primary -> MinimumRisk (policy is dead)".into()),
        event: None,
    }
}

#[test]
fn replay_prints_a_summary_and_exports_csv() {
    let s = Scratch::new("replay");
    let path = s.path().join("run.dgrec");
    {
        let mut r = Recorder::create(&path, &RecordHeader::new("d", "[guard]\n".into())).unwrap();
        for i in 1..=10 {
            r.write(&record(
                i,
                if i < 7 {
                    GuardMode::Primary
                } else {
                    GuardMode::MinimumRisk
                },
            ))
            .unwrap();
        }
    }
    let csv = s.path().join("run.csv");
    let o = guard(&[
        "replay",
        path.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("cycles              10"), "{out}");
    assert!(out.contains("primary 6, backup 0, minimum-risk 4"), "{out}");
    assert!(out.contains("Primary -> MinimumRisk"), "{out}");
    let rows = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(rows.lines().count(), 11);
    assert!(rows.starts_with("cycle_id,"));

    let o = guard(&["replay", path.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["cycles"], 10);
    assert_eq!(v["minimum_risk_cycles"], 4);

    // A flipped byte: the summary of what could be read, the first bad record named, exit 4.
    let mut bytes = std::fs::read(&path).unwrap();
    let at = bytes.len() - 50;
    bytes[at] ^= 0x10;
    let bad = s.path().join("bad.dgrec");
    std::fs::write(&bad, &bytes).unwrap();
    let o = guard(&["replay", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("cycles              9"), "{out}");
    assert!(out.contains("first bad record #9"), "{out}");
    assert!(stderr(&o).contains("is damaged"), "{}", stderr(&o));
    // A corrupt length prefix (it used to ask for 2^60 bytes and abort).
    let mut bytes = std::fs::read(&path).unwrap();
    // Frames: u32 length, u32 checksum, payload. Walk to the fourth record's frame.
    let mut at = 0;
    for _ in 0..4 {
        at += 8 + u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    }
    bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    std::fs::write(&bad, &bytes).unwrap();
    let o = guard(&["replay", bad.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["damage"]["first_bad_record"], 3, "{v}");
    assert_eq!(v["cycles"], 9, "{v}");

    let not = s.file("not.dgrec", "just text");
    let o = guard(&["replay", not.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("not a delayguard flight record"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn errors_print_once_on_one_line_without_debug_dumps() {
    let s = Scratch::new("errors");
    let missing = s.path().join("missing.toml");
    let missing = missing.to_str().unwrap();
    for args in [
        vec!["run", "--config", missing],
        vec!["sim", "--scenario", missing, "--no-files"],
        vec!["replay", missing],
        vec!["sweep", "--grid", missing],
    ] {
        let o = guard(&args);
        assert!(!o.status.success());
        let err = stderr(&o);
        assert_eq!(
            err.matches("No such file or directory").count(),
            1,
            "{args:?}: {err}"
        );
        assert!(err.starts_with("error: "), "{args:?}: {err}");
        assert!(
            !err.contains("Caused by") && !err.contains(" { "),
            "{args:?}: {err}"
        );
    }
}
