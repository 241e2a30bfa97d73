//! The Python client (`clients/python`, issue 10) against the Rust side.
//!
//! - `python_client_manifest_matches_the_rust_types`: the committed `ipc_layout.json`, from
//!   which the Python package builds its `ctypes` structures and bincode codec, is exactly
//!   what `guard ipc-layout --json` prints now. On drift it prints the regenerate command.
//! - `python_pins_the_iceoryx2_version_of_cargo_lock`: the PyPI pin equals the Rust crate's.
//! - `python_codec_agrees_with_bincode`: requests encoded in Python decode in Rust to the same
//!   values, and Rust's encoded replies decode in Python to the same values.
//! - `a_python_policy_drives_the_plant_after_a_swap`: plant + `policy_example serve` +
//!   `guard run` over real shared memory; mid-run the guard is told (by the Python control
//!   client) to swap to the Python pure-pursuit example, which then drives >= 10 s of plant
//!   time: no off-track event, no command sequence gap over the swap, `guard ctl status`
//!   names the Python policy, and no fallback on an unloaded machine (at most 2 when the load
//!   average exceeds the core count, reported).
//!
//! The Python tests use the package from this checkout (`PYTHONPATH=clients/python`) with
//! the interpreter in `DELAYGUARD_PYTHON` (default `python3`), which must have the pinned
//! `iceoryx2` installed (`.ci/run` does: `pip install ./clients/python`). They fail, naming
//! the fix, when it is missing; `DELAYGUARD_SKIP_PYTHON=1` skips them explicitly (and says so).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use delayguard_tests::{binary, wait_for, workspace_root, Proc, Signal, TestDomain};
use ipc_schema::transport::{DomainNode, Wake};
use ipc_schema::{ActuatorCommand, ControlReply, ControlRequest, GuardMode, GuardStatus};

const EVENTUALLY: Duration = Duration::from_secs(90);
const REGENERATE: &str =
    "cargo run -q -p guard -- ipc-layout --json > clients/python/delayguard/ipc_layout.json";

fn committed_manifest() -> PathBuf {
    workspace_root().join("clients/python/delayguard/ipc_layout.json")
}

#[test]
fn python_client_manifest_matches_the_rust_types() {
    let committed = std::fs::read_to_string(committed_manifest()).unwrap_or_default();
    let now = ipc_schema::layout::manifest_json();
    if committed != now {
        let first = committed
            .lines()
            .zip(now.lines())
            .position(|(a, b)| a != b)
            .unwrap_or(committed.lines().count().min(now.lines().count()));
        panic!(
            "clients/python/delayguard/ipc_layout.json differs from the Rust types (first at \
             line {}: committed {:?}, now {:?}).\nThe Python client is built from that file: \
             regenerate it with\n\n    {REGENERATE}\n",
            first + 1,
            committed.lines().nth(first).unwrap_or("<end>"),
            now.lines().nth(first).unwrap_or("<end>"),
        );
    }
}

#[test]
fn python_pins_the_iceoryx2_version_of_cargo_lock() {
    let lock = std::fs::read_to_string(workspace_root().join("Cargo.lock")).unwrap();
    let rust = lock
        .split("[[package]]")
        .find(|p| p.contains("\nname = \"iceoryx2\"\n"))
        .and_then(|p| p.lines().find_map(|l| l.strip_prefix("version = \"")))
        .map(|v| v.trim_end_matches('"').to_owned())
        .expect("iceoryx2 in Cargo.lock");
    let pyproject =
        std::fs::read_to_string(workspace_root().join("clients/python/pyproject.toml")).unwrap();
    assert!(
        pyproject.contains(&format!("\"iceoryx2=={rust}\"")),
        "clients/python/pyproject.toml must pin iceoryx2=={rust} (Cargo.lock); .ci/run installs it"
    );
}

/// The interpreter, or `None` when the Python tests are explicitly skipped.
fn python() -> Option<PathBuf> {
    if std::env::var("DELAYGUARD_SKIP_PYTHON").is_ok_and(|v| v == "1") {
        eprintln!("SKIPPED: DELAYGUARD_SKIP_PYTHON=1 (the Python client is not tested)");
        return None;
    }
    let py = std::env::var_os("DELAYGUARD_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| "python3".into());
    let out = python_cmd(&py)
        .args(["-c", "import iceoryx2, delayguard"])
        .output();
    match out {
        Ok(o) if o.status.success() => Some(py),
        Ok(o) => panic!(
            "{} cannot import the Python client: {}\nInstall it with `{} -m pip install \
             ./clients/python` (pins iceoryx2), or point DELAYGUARD_PYTHON at an interpreter \
             that has it; DELAYGUARD_SKIP_PYTHON=1 skips these tests explicitly.",
            py.display(),
            String::from_utf8_lossy(&o.stderr),
            py.display()
        ),
        Err(e) => panic!(
            "cannot run {}: {e}; set DELAYGUARD_PYTHON, or DELAYGUARD_SKIP_PYTHON=1 to skip",
            py.display()
        ),
    }
}

/// `py` with this checkout's package first on the path.
fn python_cmd(py: &Path) -> Command {
    let mut c = Command::new(py);
    c.env("PYTHONPATH", workspace_root().join("clients/python"))
        .env("PYTHONUNBUFFERED", "1")
        .stdin(Stdio::null());
    c
}

#[test]
fn python_codec_agrees_with_bincode() {
    let Some(py) = python() else { return };
    let requests = vec![
        ControlRequest::GetStatus,
        ControlRequest::ActivatePolicy {
            name: "pure_pursuit".into(),
        },
        ControlRequest::SetBackupPolicy { name: None },
        ControlRequest::SetBackupPolicy {
            name: Some("mlp".into()),
        },
        ControlRequest::SetParameter {
            key: "q_ac".into(),
            value: ipc_schema::ParamValue::Float(-2.5e-3),
        },
        ControlRequest::SetParameter {
            key: "k".into(),
            value: ipc_schema::ParamValue::Int(-70_000),
        },
        ControlRequest::SetParameter {
            key: "ü".repeat(200),
            value: ipc_schema::ParamValue::Bool(true),
        },
        ControlRequest::SetParameter {
            key: "delay".into(),
            value: ipc_schema::ParamValue::Text("conformal:0.01".into()),
        },
    ];
    let replies = [
        ControlReply::Done,
        ControlReply::Refused {
            reason: "no such policy".into(),
        },
        ControlReply::Status(GuardStatus {
            active_policy: "pp".into(),
            backup_policy: Some("mlp".into()),
            mode: GuardMode::MinimumRisk,
            cycles: 1 << 40,
            fallback_count: 300,
            late_plans: 65_536,
            clamped_commands: 0,
            tc_estimate_s: 0.0312,
            estimator: "influence".into(),
            query_deadline_s: 0.012,
            cycle_deadline_s: 0.0251,
            answer_bound_s: 0.004,
        }),
    ];
    let reply_hex: Vec<String> = replies
        .iter()
        .map(|r| hex(&ipc_schema::control::encode(r).unwrap()))
        .collect();
    // Python builds the requests from their JSON form and decodes the replies.
    let script = r#"
import json, sys
import delayguard as dg
reqs = [
    "GetStatus",
    {"ActivatePolicy": {"name": "pure_pursuit"}},
    {"SetBackupPolicy": {"name": None}},
    {"SetBackupPolicy": {"name": "mlp"}},
    {"SetParameter": {"key": "q_ac", "value": {"Float": -2.5e-3}}},
    {"SetParameter": {"key": "k", "value": {"Int": -70000}}},
    {"SetParameter": {"key": "\u00fc" * 200, "value": {"Bool": True}}},
    {"SetParameter": {"key": "delay", "value": {"Text": "conformal:0.01"}}},
]
for r in reqs:
    print(dg.encode("ControlRequest", r).hex())
for h in sys.argv[1:]:
    print(json.dumps(dg.decode("ControlReply", bytes.fromhex(h)), sort_keys=True))
"#;
    let out = python_cmd(&py)
        .arg("-c")
        .arg(script)
        .args(&reply_hex)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), requests.len() + replies.len(), "{stdout}");
    for (line, want) in lines.iter().zip(&requests) {
        let bytes = unhex(line);
        assert_eq!(
            ipc_schema::control::decode::<ControlRequest>(&bytes).unwrap(),
            *want
        );
        assert_eq!(bytes, ipc_schema::control::encode(want).unwrap());
    }
    let decoded: Vec<serde_json::Value> = lines[requests.len()..]
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(decoded[0], "Done");
    assert_eq!(decoded[1]["Refused"]["reason"], "no such policy");
    let s = &decoded[2]["Status"];
    assert_eq!(s["active_policy"], "pp");
    assert_eq!(s["backup_policy"], "mlp");
    assert_eq!(s["mode"], "MinimumRisk");
    assert_eq!(s["cycles"], 1u64 << 40);
    assert_eq!(s["late_plans"], 65_536);
    assert_eq!(s["tc_estimate_s"], 0.0312);
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

const SCENARIO: &str = r#"
name = "python_e2e"
duration_s = 3600.0
target_speed_mps = 10.0
t_a_s = 0.02
[track]
builtin = "rounded_rectangle"
[vehicle]
preset = "kinematic"
[initial]
speed_mps = 8.0
"#;

/// Starts a Python script with `args` and waits for its READY line.
fn spawn_python(d: &TestDomain, py: &Path, label: &str, args: &[&str]) -> Proc {
    // Through `env` so that PYTHONPATH reaches the interpreter (TestDomain::spawn sets none).
    let path = format!(
        "PYTHONPATH={}",
        workspace_root().join("clients/python").display()
    );
    let py = py.display().to_string();
    let mut all = vec![path.as_str(), "PYTHONUNBUFFERED=1", py.as_str()];
    all.extend_from_slice(args);
    let p = d.spawn(label, std::path::Path::new("/usr/bin/env"), &all);
    let ready = wait_for(EVENTUALLY, Duration::from_millis(20), || {
        if p.stdout().contains("READY") {
            Some(())
        } else if let Some(s) = p.try_status() {
            panic!("{label} exited early ({s}):\n{}", p.stderr_tail(30))
        } else {
            None
        }
    });
    assert!(ready.is_some(), "{label}: no READY:\n{}", p.stderr_tail(30));
    p
}

/// Fallbacks tolerated on an overloaded machine (see the end of the test).
const LOADED_FALLBACKS: u64 = 2;

/// The 1-minute load average (0 where /proc/loadavg cannot be read: counted as unloaded).
fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0.0)
}

#[test]
fn a_python_policy_drives_the_plant_after_a_swap() {
    let Some(py) = python() else { return };
    let d = TestDomain::new("e2e-py");
    let scenario = d.write_file("scenario.toml", SCENARIO);
    let plant = d.spawn_plant(&scenario, &[]);
    let weights = workspace_root().join("policy_example/weights/mlp.json");
    let mlp = d.spawn(
        "mlp",
        &binary("policy_example", "policy_example"),
        &[
            "serve",
            "--name",
            "mlp",
            "--track",
            "rounded_rectangle",
            "--weights",
            &weights.display().to_string(),
            "--domain",
            d.name(),
            "--wake",
            "event",
        ],
    );
    let track = workspace_root().join("plant/tracks/rounded_rectangle.csv");
    let example = workspace_root().join("clients/python/examples/pure_pursuit.py");
    let pp = spawn_python(
        &d,
        &py,
        "pp",
        &[
            &example.display().to_string(),
            "--domain",
            d.name(),
            "--name",
            "pp",
            "--track",
            &track.display().to_string(),
            "--speed",
            "10",
        ],
    );
    // The loaded-machine tolerance: 50 ms per query and 100 ms per cycle. The Python policy
    // answers in about 0.1 ms (median) but, on this project's 2-core machine with other builds
    // running (load average 13), its slowest answers in 2000 reached 8-16 ms and one query in
    // a 20 s run took over 25 ms (docs/write_a_policy.md). With these bounds no fallback is
    // allowed at all.
    let cfg = d.write_file(
        "guard.toml",
        &format!(
            r#"
[ipc]
domain = "{domain}"
wake = "event"
[policy]
primary = "mlp"
health_probes = 3
wait_for_primary_s = 60.0
[run]
wait_for_plant_s = 60.0
brake_on_exit_s = 5.0
[guard]
t_a_s = 0.02
query_deadline_s = 0.05
cycle_deadline_s = 0.1
stale_state_s = 0.25
mrm_decel_mps2 = 6.0
# The configured deadlines are this test's loaded-machine tolerance: keep them as they are
# (adaptive deadlines are tested on the simulated clock, guard/tests/adaptive_deadlines.rs).
[guard.adaptive_deadlines]
enabled = false
"#,
            domain = d.name()
        ),
    );
    let guard = d.spawn(
        "guard",
        &binary("guard", "guard"),
        &["run", "--config", &cfg.display().to_string(), "--json"],
    );
    let node = d.node("test");
    let telemetry = node.telemetry_subscriber(Wake::BusyPoll).unwrap();
    let check_alive = || {
        for p in [&plant, &guard, &mlp, &pp] {
            if let Some(s) = p.try_status() {
                panic!(
                    "a process exited ({s}):\nguard: {}\npp: {}",
                    guard.stderr_tail(30),
                    pp.stderr_tail(30)
                );
            }
        }
    };
    // Every command on its own thread, to check the sequence over the swap.
    let stop = Arc::new(AtomicBool::new(false));
    let tap = {
        let (stop, domain) = (stop.clone(), d.domain().clone());
        let (tx, rx) = std::sync::mpsc::channel();
        let t = std::thread::spawn(move || {
            let node = DomainNode::new(&domain, "tap").unwrap();
            let sub = node.command_subscriber(Wake::BusyPoll).unwrap();
            tx.send(()).unwrap();
            let mut got: Vec<ActuatorCommand> = Vec::new();
            while !stop.load(Ordering::SeqCst) {
                while let Some(c) = sub.try_receive().unwrap() {
                    got.push(c);
                }
                std::thread::sleep(Duration::from_micros(500));
            }
            got
        });
        rx.recv().unwrap();
        t
    };
    let next = |what: &str| {
        let start = Instant::now();
        loop {
            if let Some(t) = telemetry.wait(Duration::from_millis(50)).unwrap() {
                return t;
            }
            check_alive();
            assert!(
                start.elapsed() < EVENTUALLY,
                "no telemetry ({what}):\n{}",
                guard.stderr_tail(30)
            );
        }
    };
    let load_start = load_average();
    let first = next("start");
    assert_eq!(first.active_policy_name(), "mlp");
    while next("mlp").state_stamp_ns < first.state_stamp_ns + 2_000_000_000 {}
    // The swap, asked by the Python control client.
    let swap = python_cmd(&py)
        .arg("-c")
        .arg(
            "import sys, delayguard as dg\n\
             c = dg.ControlClient(sys.argv[1])\n\
             c.activate('pp', timeout_s=20)\n\
             print(c.status()['active_policy'])",
        )
        .arg(d.name())
        .output()
        .unwrap();
    assert!(
        swap.status.success(),
        "python activate: {}",
        String::from_utf8_lossy(&swap.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&swap.stdout).trim(), "pp");
    // >= 10 s of plant time on the Python policy.
    let mut t = next("swap");
    while t.active_policy_name() != "pp" {
        t = next("swap");
    }
    let from = t.state_stamp_ns;
    let mut fallbacks = t.fallback_count;
    let mut modes_ok = true;
    while t.state_stamp_ns < from + 10_500_000_000 {
        t = next("pp");
        fallbacks = fallbacks.max(t.fallback_count);
        let primary = GuardMode::from_u32(t.mode) == Some(GuardMode::Primary);
        modes_ok &= primary;
        if primary {
            assert_eq!(t.active_policy_name(), "pp");
        }
    }
    // `guard ctl status` names it.
    let ctl = Command::new(binary("guard", "guard"))
        .args(["ctl", "--domain", d.name(), "--timeout-s", "20", "status"])
        .output()
        .unwrap();
    let ctl_out = String::from_utf8_lossy(&ctl.stdout);
    assert!(
        ctl.status.success(),
        "{}",
        String::from_utf8_lossy(&ctl.stderr)
    );
    assert!(ctl_out.contains("active policy     pp"), "{ctl_out}");
    stop.store(true, Ordering::SeqCst);
    let commands = tap.join().unwrap();
    guard.signal(Signal::Int);
    let status = guard.wait_exit(EVENTUALLY).expect("guard did not exit");
    assert!(status.success(), "guard: {}", guard.stderr_tail(30));
    let summary: serde_json::Value = serde_json::from_str(&guard.stdout()).unwrap();
    plant.signal(Signal::Int);
    plant.wait_exit(EVENTUALLY).expect("plant did not exit");
    let plant_summary: serde_json::Value = serde_json::from_str(&plant.stdout()).unwrap();
    pp.signal(Signal::Int);
    let pp_status = pp
        .wait_exit(EVENTUALLY)
        .expect("the Python policy did not exit");
    assert!(pp_status.success(), "pp: {}", pp.stderr_tail(30));
    println!(
        "python e2e: {} commands, guard tc median {} s p99 {} s, fallbacks {}, plant off-track {}, rms e {} m",
        commands.len(),
        summary["tc_median_s"],
        summary["tc_p99_s"],
        summary["fallbacks"],
        plant_summary["off_track_events"],
        plant_summary["rms_lateral_error_m"]
    );
    let gaps: Vec<_> = commands
        .windows(2)
        .filter(|w| w[1].seq != w[0].seq + 1)
        .map(|w| (w[0].seq, w[1].seq))
        .collect();
    assert!(gaps.is_empty(), "command sequence gaps {gaps:?}");
    // No fallback on an unloaded machine. On an overloaded one (1-minute load average above
    // the number of cores, at the start or the end of the run) a query can exceed even 50 ms:
    // then at most `LOADED_FALLBACKS` fallbacks are tolerated, and the test says so. Staying on
    // the track and the gap-free command stream are required either way.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    let load = load_start.max(load_average());
    let total = summary["fallbacks"].as_u64().unwrap();
    if load > cores {
        println!(
            "python e2e: loaded machine (load average {load:.1} on {cores} cores): {total} fallbacks, at most {LOADED_FALLBACKS} tolerated"
        );
        assert!(
            total <= LOADED_FALLBACKS,
            "{total} fallbacks at load {load:.1}: {summary}"
        );
    } else {
        assert_eq!(fallbacks, 0, "fallbacks on the Python policy: {summary}");
        assert!(modes_ok, "left primary mode: {summary}");
        assert_eq!(total, 0, "{summary}");
    }
    assert_eq!(plant_summary["off_track_events"], 0, "{plant_summary}");
    assert_eq!(
        plant_summary["loss_of_control_events"], 0,
        "{plant_summary}"
    );
    assert!(
        pp.stderr().contains("answered"),
        "pp: {}",
        pp.stderr_tail(10)
    );
}
