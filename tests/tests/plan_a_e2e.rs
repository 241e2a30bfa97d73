//! Plan A live (issue 11): the real `plant` process (the Prius on the bundled
//! `rounded_rectangle`) and `guard run --plan a` with the bundled `guard/config/plan_a_track.toml`
//! (the tube MPC along the track's centre line), over iceoryx2 shared memory in a domain of its
//! own, **no policy process**. The test domain kills both processes and removes the domain's
//! files also when an assertion fails.
//!
//! Over at least 10 s of plant time: the car stays on the track (the plant's own account: no
//! off-track event, no loss of control), makes progress along it, every command is finite, no
//! plan fails, and at the end the guard stops the car under control. Only what holds on a
//! loaded two-core machine is asserted: the car may have stopped before the guard started (the
//! plant's safe stop), so the start is from whatever speed it has; progress is asked as a
//! fraction of what 10 s at the reference speed would give; plant time stamps, not wall time.

use std::time::{Duration, Instant};

use delayguard_tests::{binary, wait_for, workspace_root, Signal, TestDomain};
use guard::recorder::Replay;
use ipc_schema::transport::Wake;
use ipc_schema::GuardMode;

const EVENTUALLY: Duration = Duration::from_secs(90);

/// The Prius of `guard/scenarios/plan_a_track.toml` on the same track, running until stopped.
const SCENARIO: &str = r#"
name = "plan_a_e2e"
duration_s = 3600.0
target_speed_mps = 8.0
t_a_s = 0.02
[track]
builtin = "rounded_rectangle"
[vehicle]
preset = "prius"
[initial]
speed_mps = 6.0
"#;

#[test]
fn plan_a_drives_the_plant_live_with_no_policy_process() {
    let d = TestDomain::new("e2e-plan-a");
    let scenario = d.write_file("scenario.toml", SCENARIO);
    let plant = d.spawn_plant(&scenario, &[]);
    let node = d.node("test");
    let states = node.state_subscriber(Wake::BusyPoll).unwrap();
    // The plant is up before the guard looks for it (its own wait is 10 s).
    let first = wait_for(EVENTUALLY, Duration::from_millis(20), || {
        assert!(
            plant.try_status().is_none(),
            "plant exited:\n{}",
            plant.stderr_tail(20)
        );
        states.latest().unwrap()
    })
    .expect("no plant state");
    let config = workspace_root().join("guard/config/plan_a_track.toml");
    let record = d.dir().join("guard.dgrec");
    let guard = d.spawn(
        "guard",
        &binary("guard", "guard"),
        &[
            "run",
            "--config",
            &config.display().to_string(),
            "--domain",
            d.name(),
            "--plan",
            "a",
            "--record",
            &record.display().to_string(),
            "--json",
        ],
    );
    let telemetry = node.telemetry_subscriber(Wake::BusyPoll).unwrap();
    let commands = node.command_subscriber(Wake::BusyPoll).unwrap();
    // 10 s of plant time from the first telemetry (the guard is planning).
    let mut start_ns = None;
    let mut planned = 0u64;
    let mut non_finite = 0u64;
    let mut received = 0u64;
    let waited = Instant::now();
    loop {
        if let Some(t) = telemetry.wait(Duration::from_millis(50)).unwrap() {
            let s = *start_ns.get_or_insert(t.state_stamp_ns);
            planned += 1;
            assert_eq!(
                t.fallback_count,
                0,
                "a fallback:\n{}",
                guard.stderr_tail(30)
            );
            if t.state_stamp_ns >= s + 10_000_000_000 {
                break;
            }
        }
        while let Some(c) = commands.try_receive().unwrap() {
            received += 1;
            non_finite += u64::from(!c.is_finite());
        }
        for p in [&plant, &guard] {
            assert!(
                p.try_status().is_none(),
                "a process exited:\n{}\n{}",
                plant.stderr_tail(20),
                guard.stderr_tail(30)
            );
        }
        assert!(
            waited.elapsed() < EVENTUALLY + Duration::from_secs(60),
            "10 s of plant time did not pass:\n{}",
            guard.stderr_tail(30)
        );
    }
    assert!(planned >= 50, "{planned} cycles in 10 s");
    assert!(received > 1_000, "{received} commands");
    assert_eq!(non_finite, 0);

    // The controlled stop, then the summary.
    guard.signal(Signal::Term);
    let status = guard.wait_exit(EVENTUALLY).expect("guard did not exit");
    assert!(
        status.success(),
        "guard exit {status}:\n{}",
        guard.stderr_tail(30)
    );
    let summary: serde_json::Value = serde_json::from_str(&guard.stdout())
        .unwrap_or_else(|e| panic!("guard summary: {e}:\n{}", guard.stdout()));
    assert_eq!(summary["fallbacks"], 0, "{summary}");
    assert_eq!(summary["qp_failures"], 0, "{summary}");
    assert_eq!(summary["precompensator"]["non_finite"], 0, "{summary}");
    assert_eq!(summary["primary_policy"], "plan_a", "{summary}");
    let final_speed = summary["final_speed_mps"].as_f64().unwrap();
    assert!(
        final_speed < 0.5,
        "not stopped: {final_speed} m/s\n{summary}"
    );

    plant.signal(Signal::Int);
    let status = plant.wait_exit(EVENTUALLY).expect("plant did not exit");
    assert!(status.success(), "plant exit {status}");
    let p: serde_json::Value = serde_json::from_str(&plant.stdout()).unwrap();
    assert_eq!(p["off_track_events"], 0, "{p}");
    assert_eq!(p["loss_of_control_events"], 0, "{p}");
    assert_eq!(p["live"]["commands_rejected"], 0, "{p}");
    // At the 8 m/s reference 10 s is 80 m; from a standstill at the profile's 1.5 m/s^2 about
    // 59 m. Ask for half of that.
    let distance = p["distance_m"].as_f64().unwrap();
    assert!(distance > 30.0, "driven {distance} m\n{p}");

    // The flight record: every cycle up to the stop planned by Plan A, fault-free.
    let rec = Replay::read(&record).unwrap();
    let planning: Vec<_> = rec
        .records
        .iter()
        .take_while(|r| {
            !r.event
                .as_deref()
                .is_some_and(|e| e.starts_with("stopping"))
        })
        .collect();
    assert!(planning.len() + 1 < rec.records.len(), "no stop recorded");
    assert!(planning
        .iter()
        .all(|r| r.mode == GuardMode::Primary && r.fault.is_none()));
    println!(
        "plan A live: {} cycles, driven {distance:.1} m, t_c median {:.2} ms, p99 {:.2} ms, late {}, start speed {:.1} m/s, final {final_speed:.2} m/s",
        summary["cycles"],
        summary["tc_median_s"].as_f64().unwrap() * 1e3,
        summary["tc_p99_s"].as_f64().unwrap() * 1e3,
        summary["late_plans"],
        first.speed_mps,
    );
}
