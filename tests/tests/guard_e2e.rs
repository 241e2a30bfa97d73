//! End to end with the real processes: `plant`, `policy_example serve` and `guard run`, over
//! iceoryx2 in a unique domain per test (issue 5, part 8).
//!
//! - a live run of at least 10 s of plant time has no fallback and only finite commands;
//! - killing the policy process (SIGKILL) gives a fallback within 3 cycles, and the minimum-risk
//!   manoeuvre stops the car on the track;
//! - a swap to a second policy mid-run (control request) misses no pre-compensator tick: the
//!   command stream keeps coming while the swap is being checked, with no sequence gap;
//! - a rogue second command publisher (a test port, and a second guard process) is refused
//!   while the guard runs.
//!
//! The scenario: the kinematic plant (Eq. 1 exactly) on the rounded rectangle with `t_a` =
//! 20 ms, the bundled nets with a 10 m/s cruise. Only what holds on a loaded two-core machine
//! is asserted: deadlines are generous (30 ms per query, 60 ms per cycle), times are plant time
//! stamps, and the live tests run one at a time (they would otherwise start four sets of
//! processes on two cores). The observed reaction times are printed (`--nocapture`).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use delayguard_tests::{binary, wait_for, workspace_root, Proc, Signal, TestDomain};
use guard::recorder::Replay;
use ipc_schema::transport::{DomainNode, TelemetrySubscriber, TransportError, Wake};
use ipc_schema::{
    ActuatorCommand, ControlReply, ControlRequest, GuardMode, GuardTelemetry, VehicleState,
};

/// Upper bound for "eventually" (process start-up on a loaded machine, a debug build).
const EVENTUALLY: Duration = Duration::from_secs(90);

/// One live test at a time.
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

const SCENARIO: &str = r#"
name = "guard_e2e"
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

/// A bundled net with a 10 m/s cruise and gentle cornering, written to the scratch directory.
fn slow_weights(d: &TestDomain, builtin: &str) -> PathBuf {
    let path = workspace_root()
        .join("policy_example/weights")
        .join(format!("{builtin}.json"));
    let text = std::fs::read_to_string(&path).unwrap();
    let mut w: serde_json::Value = serde_json::from_str(&text).unwrap();
    w["policy"]["target_speed_mps"] = 10.0.into();
    w["policy"]["lateral_accel_limit_mps2"] = 4.0.into();
    d.write_file(&format!("{builtin}_slow.json"), &w.to_string())
}

fn guard_config(d: &TestDomain, primary: &str, health_probes: u32) -> PathBuf {
    let record = d.dir().join("guard.dgrec");
    d.write_file(
        "guard.toml",
        &format!(
            r#"
[ipc]
domain = "{domain}"
wake = "event"
[policy]
primary = "{primary}"
health_probes = {health_probes}
wait_for_primary_s = 60.0
[run]
wait_for_plant_s = 60.0
brake_on_exit_s = 10.0
[recorder]
path = "{record}"
[guard]
t_a_s = 0.02
query_deadline_s = 0.03
cycle_deadline_s = 0.06
stale_state_s = 0.25
mrm_decel_mps2 = 6.0
# The configured deadlines are this test's loaded-machine tolerance: keep them as they are
# (adaptive deadlines are tested on the simulated clock, guard/tests/adaptive_deadlines.rs).
[guard.adaptive_deadlines]
enabled = false
"#,
            domain = d.name(),
            record = record.display()
        ),
    )
}

fn guard_bin() -> PathBuf {
    binary("guard", "guard")
}

fn policy_bin() -> PathBuf {
    binary("policy_example", "policy_example")
}

/// Starts `policy_example serve` and waits for its READY line.
fn serve(d: &TestDomain, name: &str, weights: &Path, extra: &[&str]) -> Proc {
    let weights = weights.display().to_string();
    let mut args = vec![
        "serve",
        "--name",
        name,
        "--track",
        "rounded_rectangle",
        "--weights",
        &weights,
        "--domain",
        d.name(),
        "--wake",
        "event",
    ];
    args.extend_from_slice(extra);
    let p = d.spawn(name, &policy_bin(), &args);
    let ready = wait_for(EVENTUALLY, Duration::from_millis(20), || {
        if p.stdout().contains("READY") {
            Some(())
        } else if let Some(s) = p.try_status() {
            panic!("serve {name} exited early ({s}):\n{}", p.stderr_tail(20))
        } else {
            None
        }
    });
    assert!(
        ready.is_some(),
        "serve {name}: no READY:\n{}",
        p.stderr_tail(20)
    );
    p
}

// Fields drop in order: the test's ports before the processes, the domain's files last.
struct Live {
    telemetry: TelemetrySubscriber,
    node: DomainNode,
    guard: Proc,
    policies: Vec<Proc>,
    plant: Proc,
    d: TestDomain,
}

/// A policy process to start: service name, bundled net, extra `serve` options.
type PolicySpec<'a> = (&'a str, &'a str, &'a [&'a str]);

/// Plant, the policies (the first one the primary), and the guard; returns once the guard
/// publishes telemetry.
fn start(stem: &str, names: &[PolicySpec<'_>], health_probes: u32) -> Live {
    let d = TestDomain::new(stem);
    let scenario = d.write_file("scenario.toml", SCENARIO);
    let plant = d.spawn_plant(
        &scenario,
        &["--record", &d.dir().join("plant").display().to_string()],
    );
    let policies = names
        .iter()
        .map(|(name, builtin, extra)| serve(&d, name, &slow_weights(&d, builtin), extra))
        .collect();
    let cfg = guard_config(&d, names[0].0, health_probes);
    let guard = d.spawn(
        "guard",
        &guard_bin(),
        &[
            "run",
            "--config",
            &cfg.display().to_string(),
            "--json",
            "--status-every-s",
            "1",
        ],
    );
    let node = d.node("test");
    let telemetry = node.telemetry_subscriber(Wake::BusyPoll).unwrap();
    let mut live = Live {
        telemetry,
        node,
        guard,
        policies,
        plant,
        d,
    };
    live.next_telemetry();
    live
}

impl Live {
    fn check_alive(&self) {
        for p in [&self.plant, &self.guard] {
            if let Some(s) = p.try_status() {
                panic!(
                    "a process exited ({s}):\n{}\n{}",
                    self.plant.stderr_tail(20),
                    self.guard.stderr_tail(30)
                );
            }
        }
    }

    fn next_telemetry(&mut self) -> GuardTelemetry {
        let start = Instant::now();
        loop {
            if let Some(t) = self.telemetry.wait(Duration::from_millis(50)).unwrap() {
                return t;
            }
            self.check_alive();
            assert!(
                start.elapsed() < EVENTUALLY,
                "no telemetry:\n{}",
                self.guard.stderr_tail(30)
            );
        }
    }

    /// Telemetry until `plant_s` seconds of plant time have passed since the first record
    /// returned; `each` sees every record.
    fn run_for(&mut self, plant_s: f64, mut each: impl FnMut(&GuardTelemetry)) -> GuardTelemetry {
        let first = self.next_telemetry();
        each(&first);
        let until = first.state_stamp_ns + (plant_s * 1e9) as u64;
        loop {
            let t = self.next_telemetry();
            each(&t);
            if t.state_stamp_ns >= until {
                return t;
            }
        }
    }

    /// Stops the guard with `sig`; returns its JSON summary.
    fn stop_guard(&self, sig: Signal) -> serde_json::Value {
        self.guard.signal(sig);
        let status = self
            .guard
            .wait_exit(EVENTUALLY)
            .expect("guard did not exit");
        assert!(
            status.success(),
            "guard exit {status}:\n{}",
            self.guard.stderr_tail(30)
        );
        serde_json::from_str(&self.guard.stdout())
            .unwrap_or_else(|e| panic!("guard summary: {e}:\n{}", self.guard.stdout()))
    }

    /// Stops the plant; returns its JSON summary.
    fn stop_plant(&self) -> serde_json::Value {
        self.plant.signal(Signal::Int);
        let status = self
            .plant
            .wait_exit(EVENTUALLY)
            .expect("plant did not exit");
        assert!(
            status.success(),
            "plant exit {status}:\n{}",
            self.plant.stderr_tail(30)
        );
        serde_json::from_str(&self.plant.stdout()).unwrap()
    }

    fn record(&self) -> Replay {
        Replay::read(&self.d.dir().join("guard.dgrec")).unwrap()
    }
}

/// Receives every command on its own thread (ports cannot cross threads): `(seq, receipt)`.
struct CommandTap {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Vec<(ActuatorCommand, Instant)>>>,
}

impl CommandTap {
    fn start(d: &TestDomain) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (s, domain) = (stop.clone(), d.domain().clone());
        let (tx, rx) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let node = DomainNode::new(&domain, "tap").unwrap();
            let sub = node.command_subscriber(Wake::BusyPoll).unwrap();
            tx.send(()).unwrap();
            let mut got = Vec::new();
            while !s.load(Ordering::SeqCst) {
                while let Some(c) = sub.try_receive().unwrap() {
                    got.push((c, Instant::now()));
                }
                std::thread::sleep(Duration::from_micros(500));
            }
            got
        });
        rx.recv().unwrap();
        Self {
            stop,
            thread: Some(thread),
        }
    }

    fn finish(mut self) -> Vec<(ActuatorCommand, Instant)> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().unwrap().join().unwrap()
    }
}

fn mode(t: &GuardTelemetry) -> GuardMode {
    GuardMode::from_u32(t.mode).unwrap()
}

#[test]
fn a_live_run_of_10_s_has_no_fallback_and_only_finite_commands() {
    let _serial = serial();
    let mut live = start("e2e-run", &[("primary", "mlp", &[])], 3);
    let tap = CommandTap::start(&live.d);
    let mut modes = Vec::new();
    let mut fallbacks = 0;
    let last = live.run_for(10.0, |t| {
        modes.push(mode(t));
        fallbacks = fallbacks.max(t.fallback_count);
    });
    let commands = tap.finish();
    assert!(modes.iter().all(|m| *m == GuardMode::Primary), "{modes:?}");
    assert_eq!(fallbacks, 0);
    assert!(last.active_policy_name() == "primary");
    // At 500 Hz, 10 s: thousands of commands, every one finite.
    assert!(commands.len() > 1_000, "{} commands", commands.len());
    assert!(commands.iter().all(|(c, _)| c.is_finite()));
    let summary = live.stop_guard(Signal::Term);
    assert_eq!(summary["fallbacks"], 0, "{summary}");
    assert_eq!(summary["precompensator"]["non_finite"], 0, "{summary}");
    assert_eq!(summary["precompensator"]["sink_errors"], 0, "{summary}");
    let plant = live.stop_plant();
    // The plant's own account: nothing non-finite arrived, in order, none lost.
    assert_eq!(plant["live"]["commands_rejected"], 0, "{plant}");
    assert_eq!(plant["live"]["commands_out_of_order"], 0, "{plant}");
    assert_eq!(
        plant["live"]["commands_received"], summary["precompensator"]["commands_sent"],
        "plant {plant}\nguard {summary}"
    );
    assert_eq!(plant["off_track_events"], 0, "{plant}");
    assert_eq!(plant["loss_of_control_events"], 0, "{plant}");
    // The flight record agrees.
    let rec = live.record();
    assert!(rec.truncated.is_none());
    // Every cycle up to the controlled stop at the end planned with the primary, fault-free.
    let planning: Vec<_> = rec
        .records
        .iter()
        .take_while(|r| {
            !r.event
                .as_deref()
                .is_some_and(|e| e.starts_with("stopping"))
        })
        .collect();
    assert!(
        planning.len() + 1 < rec.records.len(),
        "no controlled stop recorded"
    );
    assert!(planning
        .iter()
        .all(|r| r.mode == GuardMode::Primary && r.fault.is_none()));
    let span_s =
        (rec.records.last().unwrap().state_stamp_ns - rec.records[0].state_stamp_ns) as f64 / 1e9;
    assert!(span_s >= 10.0, "{span_s} s recorded");
    println!(
        "live run: {} cycles over {span_s:.1} s, t_c median {:.2} ms, p99 {:.2} ms, {} commands",
        summary["cycles"],
        summary["tc_median_s"].as_f64().unwrap() * 1e3,
        summary["tc_p99_s"].as_f64().unwrap() * 1e3,
        summary["precompensator"]["commands_sent"]
    );
}

#[test]
fn killing_the_policy_falls_back_within_3_cycles_and_stops_on_the_track() {
    let _serial = serial();
    let mut live = start("e2e-kill", &[("primary", "mlp", &[])], 3);
    let states = live.node.state_subscriber(Wake::BusyPoll).unwrap();
    // Drive a while first.
    let before = live.run_for(4.0, |t| {
        assert_eq!(mode(t), GuardMode::Primary, "before the kill")
    });
    let moving = states
        .wait(Duration::from_secs(5))
        .unwrap()
        .expect("a state");
    assert!(moving.speed_mps > 5.0, "{moving:?}");
    assert_eq!(before.fallback_count, 0);

    let kill_stamp_ns = states
        .latest()
        .unwrap()
        .map_or(moving.stamp_ns, |s| s.stamp_ns);
    let killed_at = Instant::now();
    let status = std::process::Command::new("kill")
        .args(["-s", "KILL", &live.policies[0].pid().to_string()])
        .status()
        .unwrap();
    assert!(status.success());

    // Cycles from the kill on, until the first one that is not Primary.
    let mut after_kill = Vec::new();
    let fallback = loop {
        let t = live.next_telemetry();
        if t.state_stamp_ns >= kill_stamp_ns || mode(&t) != GuardMode::Primary {
            after_kill.push(t);
        }
        if mode(&t) != GuardMode::Primary {
            break t;
        }
        assert!(after_kill.len() < 100, "no fallback after the kill");
    };
    let wall_ms = killed_at.elapsed().as_secs_f64() * 1e3;
    assert_eq!(mode(&fallback), GuardMode::MinimumRisk);
    assert_eq!(fallback.fallback_count, 1);
    assert!(
        after_kill.len() <= 3,
        "fallback in cycle {} after the kill: {:?}",
        after_kill.len(),
        after_kill
            .iter()
            .map(|t| (t.cycle_id, t.mode))
            .collect::<Vec<_>>()
    );
    let plant_ms = (fallback.state_stamp_ns as f64 - kill_stamp_ns as f64) / 1e6;
    println!(
        "policy killed: fallback in cycle {} after the kill (cycle {}), {plant_ms:.0} ms of plant time from the last state before the kill to the fallback cycle's state, {wall_ms:.0} ms wall clock to the telemetry",
        after_kill.len(),
        fallback.cycle_id
    );

    // The minimum-risk manoeuvre: the car stops, on the track, under no loss of control.
    let start = Instant::now();
    let mut flags = 0;
    let stopped = loop {
        let s = states.wait(Duration::from_millis(100)).unwrap();
        if let Some(s) = s {
            flags |= s.flags;
            if s.speed_mps.abs() < 0.05 {
                break s;
            }
        }
        live.check_alive();
        assert!(start.elapsed() < EVENTUALLY, "the car did not stop");
    };
    assert_eq!(
        flags & VehicleState::FLAG_OFF_TRACK,
        0,
        "left the track while stopping"
    );
    assert_eq!(
        flags & VehicleState::FLAG_LOSS_OF_CONTROL,
        0,
        "lost control while stopping"
    );
    // The guard, not the plant's silence timeout, stopped it.
    assert_eq!(
        flags & VehicleState::FLAG_SAFE_STOP,
        0,
        "the plant had to stop by itself"
    );
    println!(
        "stopped {:.1} s (plant time) after the kill",
        (stopped.stamp_ns as f64 - kill_stamp_ns as f64) / 1e9
    );
    // Still in minimum-risk mode: no policy to recover to.
    let t = live.next_telemetry();
    assert_eq!(mode(&t), GuardMode::MinimumRisk);
    let summary = live.stop_guard(Signal::Int);
    assert_eq!(summary["fallbacks"], 1, "{summary}");
    let plant = live.stop_plant();
    assert_eq!(plant["off_track_events"], 0, "{plant}");
    assert_eq!(plant["loss_of_control_events"], 0, "{plant}");
    assert!(plant["distance_m"].as_f64().unwrap() > 20.0);
}

#[test]
fn a_swap_to_the_second_policy_misses_no_precompensator_tick() {
    let _serial = serial();
    // The candidate takes 2 ms per answer and must pass 20 probes: the health check holds the
    // planner for at least 40 ms, about 20 pre-compensator periods.
    let mut live = start(
        "e2e-swap",
        &[
            ("first", "mlp", &[]),
            (
                "second",
                "mlp_smooth",
                &["--extra-latency", "constant:0.002"],
            ),
        ],
        20,
    );
    let tap = CommandTap::start(&live.d);
    live.run_for(3.0, |t| {
        assert_eq!(t.active_policy_name(), "first");
        assert_eq!(mode(t), GuardMode::Primary);
    });
    let mut control = live.node.control_client(Wake::Event).unwrap();
    let sent = Instant::now();
    let reply = control
        .request(
            &ControlRequest::ActivatePolicy {
                name: "second".into(),
            },
            Duration::from_secs(10),
        )
        .unwrap();
    let replied = Instant::now();
    assert_eq!(reply, ControlReply::Done);
    let mut seen_second = false;
    live.run_for(3.0, |t| {
        assert_eq!(mode(t), GuardMode::Primary, "fallback after the swap");
        seen_second |= t.active_policy_name() == "second";
    });
    assert!(seen_second);
    let status = control
        .request(&ControlRequest::GetStatus, Duration::from_secs(10))
        .unwrap();
    match status {
        ControlReply::Status(s) => {
            assert_eq!(s.active_policy, "second");
            assert_eq!(s.fallback_count, 0);
        }
        r => panic!("{r:?}"),
    }
    let commands = tap.finish();
    let summary = live.stop_guard(Signal::Int);
    // No tick's command is missing: consecutive sequence numbers over the whole window.
    let gaps: Vec<_> = commands
        .windows(2)
        .filter(|w| w[1].0.seq != w[0].0.seq + 1)
        .map(|w| (w[0].0.seq, w[1].0.seq))
        .collect();
    assert!(gaps.is_empty(), "sequence gaps {gaps:?}");
    assert!(
        replied - sent >= Duration::from_millis(40),
        "the health check took {:?}: the swap test needs it to hold the planner",
        replied - sent
    );
    // Commands kept coming while the guard was checking and switching: between the last cycle
    // before the swap and the first after it (a window holding the whole health check), the
    // pre-compensator ticked on its grid. A pre-compensator held up by the swap would miss
    // every tick of the check instead.
    let rec = live.record();
    let swap = rec
        .records
        .iter()
        .position(|r| {
            r.event
                .as_deref()
                .is_some_and(|e| e.contains("activate \"second\": done"))
        })
        .expect("the swap is in the flight record");
    let (a, b) = (&rec.records[swap - 1], &rec.records[swap]);
    assert_eq!(a.primary_policy, "first");
    assert_eq!(b.primary_policy, "second");
    // The records' counters are read when each cycle is done: the window runs from the end of
    // the cycle before the swap to the end of the one after it.
    let window_s = (b.t_ns - a.t_ns) as f64 / 1e9 + b.tc_measured_s - a.tc_measured_s;
    let ticks = b.pre_ticks - a.pre_ticks;
    let missed = b.pre_missed_ticks - a.pre_missed_ticks;
    let grid = window_s * 500.0;
    let during = commands
        .iter()
        .filter(|(_, at)| *at >= sent && *at <= replied)
        .count();
    println!(
        "swap: request answered in {:.1} ms ({during} commands received by the test meanwhile); swap cycle window {:.1} ms: {ticks} ticks, {missed} missed, of {grid:.0} grid points (whole run: {} missed of {} ticks)",
        (replied - sent).as_secs_f64() * 1e3,
        window_s * 1e3,
        summary["precompensator"]["missed_ticks"],
        summary["precompensator"]["ticks"],
    );
    // The window holds the whole health check (>= 40 ms, measured above).
    assert!(window_s >= 0.04, "window {window_s} s");
    assert!(
        ticks as f64 >= 0.5 * grid,
        "{ticks} ticks in a {window_s} s window of {grid} grid points ({missed} missed)"
    );
    assert_eq!(summary["precompensator"]["sink_errors"], 0);
    let plant = live.stop_plant();
    assert_eq!(
        plant["live"]["commands_received"], summary["precompensator"]["commands_sent"],
        "plant {plant}\nguard {summary}"
    );
    assert_eq!(plant["live"]["commands_out_of_order"], 0, "{plant}");
}

#[test]
fn a_rogue_second_command_publisher_is_refused() {
    let _serial = serial();
    let mut live = start("e2e-rogue", &[("primary", "mlp", &[])], 3);
    // A port in this process.
    assert!(matches!(
        live.node.command_publisher(),
        Err(TransportError::CommandPublisherTaken { .. })
    ));
    // A second guard process in the same domain.
    let cfg = live.d.dir().join("guard.toml");
    let rogue = live.d.spawn(
        "rogue",
        &guard_bin(),
        &[
            "run",
            "--config",
            &cfg.display().to_string(),
            "--record",
            &live.d.dir().join("rogue.dgrec").display().to_string(),
        ],
    );
    let status = rogue
        .wait_exit(EVENTUALLY)
        .expect("the rogue guard kept running");
    assert!(!status.success());
    assert!(
        rogue.stderr().contains("only one process"),
        "{}",
        rogue.stderr_tail(10)
    );
    // The guard drives on undisturbed.
    live.run_for(2.0, |t| assert_eq!(mode(t), GuardMode::Primary));
    let summary = live.stop_guard(Signal::Int);
    assert_eq!(summary["fallbacks"], 0);
    live.stop_plant();
}

/// Runs `guard ctl --domain <d> <args>`; returns (exit code, stdout, stderr).
fn ctl(d: &TestDomain, args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(guard_bin())
        .args(["ctl", "--domain", d.name(), "--timeout-s", "20"])
        .args(args)
        .stdin(std::process::Stdio::null())
        .output()
        .expect("running guard ctl");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn guard_ctl_reads_status_swaps_sets_and_watches_with_documented_exit_codes() {
    let _serial = serial();
    let mut live = start(
        "e2e-ctl",
        &[("first", "mlp", &[]), ("second", "mlp_smooth", &[])],
        3,
    );
    live.run_for(1.0, |_| {});
    let (code, out, err) = ctl(&live.d, &["status", "--json"]);
    assert_eq!(code, 0, "{err}");
    let s: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(s["active_policy"], "first", "{out}");
    assert_eq!(s["mode"], "Primary", "{out}");
    assert!(s["cycles"].as_u64().unwrap() > 0);
    let (code, out, _) = ctl(&live.d, &["status"]);
    assert_eq!(code, 0);
    assert!(out.contains("active policy     first"), "{out}");
    // Refusals: exit 3 with the guard's reason.
    let (code, _, err) = ctl(&live.d, &["activate", "nobody"]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("refused: activate \"nobody\""), "{err}");
    let (code, _, err) = ctl(&live.d, &["set", "no_such_key", "1"]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("unknown parameter"), "{err}");
    let (code, _, err) = ctl(&live.d, &["set", "q_ac", "true"]);
    assert_eq!(code, 3, "{err}");
    assert!(err.contains("takes a number"), "{err}");
    // Changes.
    let (code, out, err) = ctl(&live.d, &["set", "q_ac", "2.5"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.starts_with("done"), "{out}");
    let (code, _, err) = ctl(&live.d, &["activate", "second"]);
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = ctl(&live.d, &["backup", "first"]);
    assert_eq!(code, 0, "{err}");
    let (_, out, _) = ctl(&live.d, &["status", "--json"]);
    let s: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(s["active_policy"], "second", "{out}");
    assert_eq!(s["backup_policy"], "first", "{out}");
    let (code, _, err) = ctl(&live.d, &["backup", "--clear"]);
    assert_eq!(code, 0, "{err}");
    // Live telemetry lines.
    let (code, out, err) = ctl(
        &live.d,
        &["watch", "--json", "--count", "3", "--every-s", "0.1"],
    );
    assert_eq!(code, 0, "{err}");
    let lines: Vec<serde_json::Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3, "{out}");
    assert!(lines[2]["cycle_id"].as_u64() > lines[0]["cycle_id"].as_u64());
    assert!(lines
        .iter()
        .all(|l| l["active_policy"] == "second" || l["active_policy"] == ""));
    // What the guard did meanwhile is the other tests' business (a loaded machine may make a
    // cycle overrun); this one is about the control plane.
    live.stop_guard(Signal::Int);
    live.stop_plant();
    // No guard: exit 4, and nothing left behind in a domain nobody runs.
    let empty = TestDomain::new("e2e-ctl-empty");
    let (code, _, err) = ctl(&empty, &["status"]);
    assert_eq!(code, 4, "{err}");
    assert!(err.contains("no guard"), "{err}");
    assert!(empty.shm_files().is_empty(), "{:?}", empty.shm_files());
    assert!(!empty.domain().root_dir().exists());
}

#[test]
fn guard_ipc_layout_prints_the_schema_manifest() {
    let out = std::process::Command::new(guard_bin())
        .args(["ipc-layout", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert_eq!(
        String::from_utf8(out.stdout).unwrap(),
        ipc_schema::layout::manifest_json()
    );
}
