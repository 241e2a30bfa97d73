//! The real `plant` binary against a test peer over shared memory.
//!
//! Every assertion compares plant time stamps (the plant is the time authority); wall-clock
//! windows are only generous upper bounds for "eventually", so the tests hold on a loaded
//! two-core machine.

use std::time::{Duration, Instant};

use delayguard_tests::{Proc, Signal, TestDomain};
use ipc_schema::transport::{StateSubscriber, TransportError, Wake};
use ipc_schema::{ActuatorCommand, CommandSource, VehicleState};

/// Upper bound for anything that should happen "soon" (process start, a reaction).
const EVENTUALLY: Duration = Duration::from_secs(60);
const NS: f64 = 1e9;

/// The paper's kinematic model (Eq. 1) without noise: yaw rate is exactly
/// `v tan(delta_a) / L` with `L = 3 m`, and exactly zero while `delta_a = 0`.
fn kinematic_scenario(t_a_s: f64, speed_mps: f64) -> String {
    format!(
        r#"
duration_s = 3600.0
target_speed_mps = {speed_mps}
t_a_s = {t_a_s}
[track]
builtin = "rounded_rectangle"
[vehicle]
preset = "kinematic"
[initial]
speed_mps = {speed_mps}
"#
    )
}

fn command(seq: u64, steering_rad: f64, accel_mps2: f64) -> ActuatorCommand {
    ActuatorCommand {
        seq,
        valid_from_ns: 0,
        steering_rad,
        accel_mps2,
        source: CommandSource::External as u32,
        flags: 0,
    }
}

/// The next state, failing the test (with the plant's stderr) if the plant has exited or
/// nothing comes within [`EVENTUALLY`].
fn next_state(sub: &StateSubscriber, plant: &Proc) -> VehicleState {
    let start = Instant::now();
    loop {
        if let Some(s) = sub.wait(Duration::from_millis(100)).unwrap() {
            return s;
        }
        if let Some(status) = plant.try_status() {
            panic!("plant exited ({status}):\n{}", plant.stderr_tail(30));
        }
        assert!(
            start.elapsed() < EVENTUALLY,
            "no state within {EVENTUALLY:?}:\n{}",
            plant.stderr_tail(30)
        );
    }
}

#[test]
fn states_arrive_with_increasing_sequence_numbers_and_plant_stamps() {
    let td = TestDomain::new("plant-seq");
    let scenario = td.write_file("s.toml", &kinematic_scenario(0.0, 5.0));
    let plant = td.spawn_plant(&scenario, &["--rate-hz", "100"]);
    let node = td.node("peer");
    let sub = node.state_subscriber(Wake::Event).unwrap();
    let period_ns = 10_000_000u64;

    let states: Vec<VehicleState> = (0..60).map(|_| next_state(&sub, &plant)).collect();
    for w in states.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert!(b.seq > a.seq, "seq {} then {}", a.seq, b.seq);
        assert!(
            b.stamp_ns > a.stamp_ns,
            "stamp {} then {}",
            a.stamp_ns,
            b.stamp_ns
        );
        // One publish per grid slot at most: a skipped slot advances the stamp, never the seq
        // alone.
        assert!(
            b.stamp_ns - a.stamp_ns >= (b.seq - a.seq) * period_ns,
            "{a:?} -> {b:?}"
        );
    }
    for s in &states {
        assert_eq!(
            s.stamp_ns % period_ns,
            0,
            "stamp off the 100 Hz grid: {s:?}"
        );
        assert!(s.is_finite(), "{s:?}");
    }
}

#[test]
fn a_steering_command_changes_the_yaw_rate_only_after_t_a() {
    let t_a_s = 0.2;
    let t_a_ns = (t_a_s * NS) as u64;
    let td = TestDomain::new("plant-ta");
    let scenario = td.write_file("s.toml", &kinematic_scenario(t_a_s, 5.0));
    let plant = td.spawn_plant(&scenario, &["--command-timeout-ms", "60000"]);
    let node = td.node("peer");
    let sub = node.state_subscriber(Wake::Event).unwrap();
    let mut seq = 0u64;
    let mut states = Vec::new();
    states.push(next_state(&sub, &plant));
    let commands = node.command_publisher().unwrap();

    // Straight ahead for a while (the plant's own initial command is straight ahead too).
    let straight_until = states[0].stamp_ns + 500_000_000;
    while states.last().unwrap().stamp_ns < straight_until {
        seq += 1;
        commands.publish(&command(seq, 0.0, 0.0)).unwrap();
        states.push(next_state(&sub, &plant));
    }
    // The plant cannot receive what is sent from here on before this plant time.
    let sent_after_ns = states.last().unwrap().stamp_ns;
    let step_rad = 0.1;
    let first_turn = loop {
        seq += 1;
        commands.publish(&command(seq, step_rad, 0.0)).unwrap();
        let s = next_state(&sub, &plant);
        states.push(s);
        if s.yaw_rate_radps != 0.0 {
            break s;
        }
        assert!(
            s.stamp_ns < sent_after_ns + t_a_ns + 10_000_000_000,
            "yaw rate still zero 10 s of plant time after the step"
        );
    };

    for s in &states {
        if s.stamp_ns < sent_after_ns + t_a_ns {
            assert_eq!(s.yaw_rate_radps, 0.0, "yaw rate changed before t_a: {s:?}");
            assert_eq!(
                s.steering_actual_rad, 0.0,
                "steering moved before t_a: {s:?}"
            );
        }
    }
    assert!(
        first_turn.stamp_ns >= sent_after_ns + t_a_ns,
        "turned at {} ns, the step was sent after {} ns and t_a is {} ns",
        first_turn.stamp_ns,
        sent_after_ns,
        t_a_ns
    );
    assert!(first_turn.yaw_rate_radps > 0.0, "a left step turns left");

    // Then the lag settles (K = 30 1/s) and Eq. (1) gives r = v tan(delta_a) / L.
    let settled_after = first_turn.stamp_ns + 500_000_000;
    let last = loop {
        seq += 1;
        commands.publish(&command(seq, step_rad, 0.0)).unwrap();
        let s = next_state(&sub, &plant);
        if s.stamp_ns >= settled_after {
            break s;
        }
    };
    assert!(
        (last.steering_actual_rad - step_rad).abs() < 1e-4,
        "{last:?}"
    );
    let expected = last.speed_mps * last.steering_actual_rad.tan() / 3.0;
    assert!(
        (last.yaw_rate_radps - expected).abs() < 1e-9,
        "yaw rate {} vs v tan(delta_a)/L = {expected}",
        last.yaw_rate_radps
    );
}

#[test]
fn the_command_timeout_triggers_the_safe_stop() {
    let timeout_ms = 1500u64;
    let td = TestDomain::new("plant-stop");
    let scenario = td.write_file("s.toml", &kinematic_scenario(0.0, 5.0));
    let timeout_arg = timeout_ms.to_string();
    let plant = td.spawn_plant(&scenario, &["--command-timeout-ms", &timeout_arg]);
    let node = td.node("peer");
    let sub = node.state_subscriber(Wake::Event).unwrap();
    let commands = node.command_publisher().unwrap();
    let steer_rad = 0.05;

    // Drive under command until the plant is clearly not stopping (it may have stopped before
    // the first command arrived; a command ends that). Accelerate back up if it had braked.
    let mut seq = 0u64;
    let mut calm = 0;
    let mut last_seen_before_send;
    loop {
        let s = next_state(&sub, &plant);
        last_seen_before_send = s.stamp_ns;
        let accel = if s.speed_mps < 5.0 { 2.0 } else { 0.0 };
        seq += 1;
        commands.publish(&command(seq, steer_rad, accel)).unwrap();
        let settled = (s.steering_actual_rad - steer_rad).abs() < 1e-4;
        if s.flags & VehicleState::FLAG_SAFE_STOP == 0 && settled && s.speed_mps > 3.0 {
            calm += 1;
        } else {
            calm = 0;
        }
        if calm >= 30 {
            break;
        }
    }

    // Silence.
    let first_stopped = loop {
        let s = next_state(&sub, &plant);
        if s.flags & VehicleState::FLAG_SAFE_STOP != 0 {
            break s;
        }
        assert!(
            s.stamp_ns < last_seen_before_send + 60_000_000_000,
            "no safe stop 60 s of plant time after the last command"
        );
    };
    assert!(
        first_stopped.stamp_ns >= last_seen_before_send + timeout_ms * 1_000_000,
        "safe stop at {} ns, but the last command was received after {} ns and the timeout is \
         {timeout_ms} ms",
        first_stopped.stamp_ns,
        last_seen_before_send
    );

    // Braking, steering held, until standstill; the flag stays.
    let mut prev = first_stopped;
    let start = Instant::now();
    while prev.speed_mps > 1e-6 {
        let s = next_state(&sub, &plant);
        assert_ne!(
            s.flags & VehicleState::FLAG_SAFE_STOP,
            0,
            "safe stop ended: {s:?}"
        );
        assert!(s.speed_mps <= prev.speed_mps + 1e-12, "{prev:?} -> {s:?}");
        assert!(
            (s.steering_actual_rad - steer_rad).abs() < 1e-4,
            "steering not held: {s:?}"
        );
        prev = s;
        assert!(start.elapsed() < EVENTUALLY, "did not come to a stop");
    }
}

#[test]
fn a_second_command_publisher_is_refused() {
    let td = TestDomain::new("plant-excl");
    let scenario = td.write_file("s.toml", &kinematic_scenario(0.0, 5.0));
    let plant = td.spawn_plant(&scenario, &[]);
    let node = td.node("guard");
    let sub = node.state_subscriber(Wake::Event).unwrap();
    next_state(&sub, &plant); // the plant is up and has created the command service
    let first = node.command_publisher().unwrap();
    let rogue = td.node("rogue");
    match rogue.command_publisher() {
        Err(TransportError::CommandPublisherTaken { service }) => {
            assert_eq!(service, td.domain().services().plant_command());
        }
        Err(e) => panic!("refused for the wrong reason: {e}"),
        Ok(_) => panic!("a second command publisher was accepted"),
    }
    // The first one still reaches the plant.
    assert_eq!(first.publish(&command(1, 0.0, 0.0)).unwrap(), 1);
}

fn ends_cleanly_on(sig: Signal) {
    let td = TestDomain::new("plant-sig");
    let scenario = td.write_file("s.toml", &kinematic_scenario(0.0, 5.0));
    let plant = td.spawn_plant(&scenario, &[]);
    {
        let node = td.node("peer");
        let sub = node.state_subscriber(Wake::Event).unwrap();
        next_state(&sub, &plant);
        // The peer leaves first, so the plant is the last user of the domain.
    }
    plant.signal(sig);
    let status = plant
        .wait_exit(EVENTUALLY)
        .unwrap_or_else(|| panic!("plant did not exit on {sig:?}"));
    assert!(status.success(), "{status}:\n{}", plant.stderr_tail(30));
    let summary: serde_json::Value = serde_json::from_str(&plant.stdout())
        .unwrap_or_else(|e| panic!("summary is not JSON ({e}):\n{}", plant.stdout()));
    assert_eq!(summary["live"]["end_reason"], "signal");
    assert!(summary["live"]["states_published"].as_u64().unwrap() > 0);
    assert!(summary["samples"].as_u64().unwrap() > 0);
    assert_eq!(
        td.shm_files(),
        Vec::<String>::new(),
        "shared memory left behind"
    );
    assert!(
        !td.domain().root_dir().exists(),
        "iceoryx2 files left behind"
    );
}

#[test]
fn sigterm_ends_the_plant_cleanly_and_its_shared_memory_goes_with_it() {
    ends_cleanly_on(Signal::Term);
}

#[test]
fn sigint_ends_the_plant_cleanly_and_its_shared_memory_goes_with_it() {
    ends_cleanly_on(Signal::Int);
}

#[test]
fn a_bounded_run_ends_by_itself_and_records() {
    let td = TestDomain::new("plant-rec");
    let scenario = td.write_file("s.toml", &kinematic_scenario(0.0, 5.0));
    let record = td.dir().join("record");
    let record_arg = record.to_string_lossy().into_owned();
    let plant = td.spawn_plant(
        &scenario,
        &[
            "--duration-s",
            "0.5",
            "--record",
            &record_arg,
            "--wake",
            "busy",
        ],
    );
    let status = plant.wait_exit(EVENTUALLY).expect("a 0.5 s run ends");
    assert!(status.success(), "{}", plant.stderr_tail(30));
    let summary: serde_json::Value = serde_json::from_str(&plant.stdout()).unwrap();
    assert_eq!(summary["live"]["end_reason"], "duration");
    assert_eq!(summary["live"]["wake"], "busy");
    // 0 to at least 0.5 s on the 10 ms grid; a stalled process skips slots rather than
    // publishing stale states.
    let published = summary["live"]["states_published"].as_u64().unwrap();
    let skipped = summary["live"]["publish_slots_skipped"].as_u64().unwrap();
    assert!(published + skipped >= 51, "{published} + {skipped}");
    let csv = std::fs::read_to_string(record.join("plant.csv")).unwrap();
    assert!(csv.starts_with("time_s,"));
    assert_eq!(csv.lines().count() as u64, published + 1);
    let last_time_s: f64 = csv
        .lines()
        .last()
        .and_then(|l| l.split(',').next())
        .and_then(|t| t.parse().ok())
        .unwrap();
    assert!(last_time_s >= 0.5, "{last_time_s}");
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(record.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(on_disk, summary);
}

#[test]
fn help_documents_every_option() {
    let out = std::process::Command::new(delayguard_tests::plant_bin())
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let help = String::from_utf8_lossy(&out.stdout);
    for option in [
        "--scenario",
        "--domain",
        "--rate-hz",
        "--command-timeout-ms",
        "--duration-s",
        "--record",
        "--wake",
    ] {
        assert!(
            help.contains(option),
            "--help does not mention {option}:\n{help}"
        );
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let td = TestDomain::new("plant-bad");
    let missing = td.dir().join("no-such-scenario.toml");
    let plant = td.spawn_plant(&missing, &[]);
    let status = plant.wait_exit(EVENTUALLY).expect("exits");
    assert!(!status.success());
    assert!(
        plant.stderr().contains("no-such-scenario.toml"),
        "{}",
        plant.stderr()
    );

    let scenario = td.write_file("s.toml", &kinematic_scenario(0.0, 5.0));
    let scenario = scenario.to_string_lossy().into_owned();
    let bad_domain = td.spawn(
        "plant-bad-domain",
        &delayguard_tests::plant_bin(),
        &["--scenario", &scenario, "--domain", "no/slashes"],
    );
    assert!(!bad_domain.wait_exit(EVENTUALLY).expect("exits").success());
    assert!(
        bad_domain.stderr().contains("--domain"),
        "{}",
        bad_domain.stderr()
    );

    let bad_field = td.write_file(
        "bad.toml",
        &format!("{}\nwarp_factor = 9\n", kinematic_scenario(0.0, 5.0)),
    );
    let plant = td.spawn_plant(&bad_field, &[]);
    assert!(!plant.wait_exit(EVENTUALLY).expect("exits").success());
    assert!(plant.stderr().contains("warp_factor"), "{}", plant.stderr());
}
