//! End to end: the guard's own failure paths with the real processes (issue 9, items 2, 3 and
//! 6), each test in its own domain.
//!
//! - a hung policy (`policy_example serve --hang-after`: alive, silent) is a timeout, not a
//!   crash: the guard falls back and stops the car while the policy process stays alive;
//! - a restarted plant (a new epoch: stamps and sequence numbers from 0) is refused once, the
//!   guard resynchronises and keeps cycling, and plans again;
//! - states stamped in the future (one, then all of them +60 s) are refused, the guard keeps
//!   cycling, and a SIGINT is honoured at once;
//! - a dead plant is an alarm: the guard exits with status 3 within the plant timeout; told to
//!   wait, it keeps cycling and a SIGINT ends it without waiting out `brake_on_exit_s`.
//!
//! Only what holds on a loaded two-core machine is asserted: reaction times are bounded by
//! generous multiples of the configured ones and printed (`--nocapture`) as measured.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use delayguard_tests::{binary, wait_for, workspace_root, Proc, Signal, TestDomain};
use guard::recorder::Replay;
use ipc_schema::transport::{DomainNode, TelemetrySubscriber, Wake};
use ipc_schema::{GuardMode, GuardTelemetry, VehicleState};

/// Upper bound for "eventually" (process start-up on a loaded machine, a debug build).
const EVENTUALLY: Duration = Duration::from_secs(90);

/// One live test at a time (each starts several processes on two cores).
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

const SCENARIO: &str = r#"
name = "guard_faults_e2e"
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

/// The bundled net with a 10 m/s cruise and gentle cornering.
fn slow_weights(d: &TestDomain) -> PathBuf {
    let path = workspace_root().join("policy_example/weights/mlp.json");
    let mut w: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    w["policy"]["target_speed_mps"] = 10.0.into();
    w["policy"]["lateral_accel_limit_mps2"] = 4.0.into();
    d.write_file("mlp_slow.json", &w.to_string())
}

/// The guard's file: generous deadlines, a record, and `extra_run` keys in `[run]`.
fn guard_config(d: &TestDomain, extra_run: &str) -> PathBuf {
    let record = d.dir().join("guard.dgrec");
    d.write_file(
        "guard.toml",
        &format!(
            r#"
[ipc]
domain = "{domain}"
wake = "event"
[policy]
primary = "primary"
wait_for_primary_s = 60.0
[run]
wait_for_plant_s = 60.0
{extra_run}
[recorder]
path = "{record}"
[guard]
t_a_s = 0.02
query_deadline_s = 0.03
cycle_deadline_s = 0.06
stale_state_s = 0.25
mrm_decel_mps2 = 6.0
healthy_cycles_to_recover = 3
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

fn serve(d: &TestDomain, extra: &[&str]) -> Proc {
    let weights = slow_weights(d).display().to_string();
    let mut args = vec![
        "serve",
        "--name",
        "primary",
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
    let p = d.spawn("policy", &binary("policy_example", "policy_example"), &args);
    let ready = wait_for(EVENTUALLY, Duration::from_millis(20), || {
        if p.stdout().contains("READY") {
            Some(())
        } else if let Some(s) = p.try_status() {
            panic!("serve exited early ({s}):\n{}", p.stderr_tail(20))
        } else {
            None
        }
    });
    assert!(ready.is_some(), "serve: no READY:\n{}", p.stderr_tail(20));
    p
}

fn spawn_guard(d: &TestDomain, cfg: &Path) -> Proc {
    d.spawn(
        "guard",
        &binary("guard", "guard"),
        &[
            "run",
            "--config",
            &cfg.display().to_string(),
            "--json",
            "--status-every-s",
            "1",
        ],
    )
}

fn spawn_plant(d: &TestDomain, label: &str) -> Proc {
    let scenario = d.dir().join("scenario.toml");
    if !scenario.exists() {
        d.write_file("scenario.toml", SCENARIO);
    }
    d.spawn(
        label,
        &delayguard_tests::plant_bin(),
        &[
            "--scenario",
            &scenario.display().to_string(),
            "--domain",
            d.name(),
        ],
    )
}

fn mode(t: &GuardTelemetry) -> GuardMode {
    GuardMode::from_u32(t.mode).unwrap()
}

/// Telemetry with its time of receipt.
struct Tele {
    sub: TelemetrySubscriber,
    log: Vec<(Instant, GuardTelemetry)>,
}

impl Tele {
    fn new(node: &DomainNode) -> Self {
        Self {
            sub: node.telemetry_subscriber(Wake::BusyPoll).unwrap(),
            log: Vec::new(),
        }
    }

    /// The next record; panics (with the guard's log) after `EVENTUALLY` or if the guard exits.
    fn next(&mut self, guard: &Proc) -> GuardTelemetry {
        let start = Instant::now();
        loop {
            if let Some(t) = self.sub.wait(Duration::from_millis(50)).unwrap() {
                self.log.push((Instant::now(), t));
                return t;
            }
            if let Some(s) = guard.try_status() {
                panic!("the guard exited ({s}):\n{}", guard.stderr_tail(30));
            }
            assert!(
                start.elapsed() < EVENTUALLY,
                "no telemetry:\n{}",
                guard.stderr_tail(30)
            );
        }
    }

    /// Records until `f` holds for one (returned).
    fn until(
        &mut self,
        guard: &Proc,
        mut f: impl FnMut(&GuardTelemetry) -> bool,
    ) -> GuardTelemetry {
        loop {
            let t = self.next(guard);
            if f(&t) {
                return t;
            }
        }
    }

    /// Records for `d` of wall time.
    fn for_wall(&mut self, guard: &Proc, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.next(guard);
        }
    }

    /// The longest wall time between two consecutive records received since `from`.
    fn max_gap_since(&self, from: Instant) -> Duration {
        self.log
            .iter()
            .filter(|(t, _)| *t >= from)
            .collect::<Vec<_>>()
            .windows(2)
            .map(|w| w[1].0 - w[0].0)
            .max()
            .unwrap_or_default()
    }

    fn any_since(&self, from: Instant, flag: u32) -> bool {
        self.log
            .iter()
            .any(|(t, r)| *t >= from && r.faults & flag != 0)
    }
}

fn wait_exit(p: &Proc, within: Duration) -> (std::process::ExitStatus, Duration) {
    let start = Instant::now();
    let s = p
        .wait_exit(within)
        .unwrap_or_else(|| panic!("did not exit within {within:?}:\n{}", p.stderr_tail(30)));
    (s, start.elapsed())
}

#[test]
fn a_hung_policy_is_a_timeout_the_guard_falls_back_and_stops_the_car_while_it_lives() {
    let _serial = serial();
    let d = TestDomain::new("gf-hang");
    let plant = spawn_plant(&d, "plant");
    let policy = serve(&d, &["--hang-after", "8"]);
    let guard = spawn_guard(&d, &guard_config(&d, "brake_on_exit_s = 10.0"));
    let node = d.node("test");
    let mut tele = Tele::new(&node);
    let states = node.state_subscriber(Wake::BusyPoll).unwrap();
    tele.until(&guard, |t| mode(t) == GuardMode::Primary);
    let fallback = tele.until(&guard, |t| mode(t) != GuardMode::Primary);
    assert_eq!(mode(&fallback), GuardMode::MinimumRisk);
    assert_ne!(fallback.faults & GuardTelemetry::FAULT_POLICY, 0);
    let fallen_at = Instant::now();
    // The car stops under the minimum-risk manoeuvre, the guard keeps cycling, and the hung
    // policy is alive all along.
    let stopped = wait_for(EVENTUALLY, Duration::from_millis(20), || {
        tele.next(&guard);
        states
            .latest()
            .unwrap()
            .filter(|s| s.speed_mps.abs() < 0.05)
    })
    .expect("the car stops");
    let stop_wall_s = fallen_at.elapsed().as_secs_f64();
    assert_eq!(
        stopped.flags & (VehicleState::FLAG_OFF_TRACK | VehicleState::FLAG_SAFE_STOP),
        0,
        "stopped by the guard, on the track"
    );
    tele.for_wall(&guard, Duration::from_secs(2));
    assert!(tele.max_gap_since(fallen_at) < Duration::from_secs(1));
    assert!(policy.try_status().is_none(), "the hung policy is alive");
    assert!(plant.try_status().is_none());
    guard.signal(Signal::Int);
    let (status, _) = wait_exit(&guard, EVENTUALLY);
    assert!(status.success(), "{}", guard.stderr_tail(20));
    assert!(policy.try_status().is_none(), "still alive, still hung");
    // The record: timeouts, never a dead policy.
    let rec = Replay::read(&d.dir().join("guard.dgrec")).unwrap();
    let faults: Vec<&str> = rec
        .records
        .iter()
        .filter_map(|r| r.fault.as_deref())
        .collect();
    assert!(!faults.is_empty());
    assert!(
        faults.iter().all(|f| f.contains("deadline")),
        "a hang is a timeout: {faults:?}"
    );
    println!(
        "hung policy: fallback in cycle {}, car stopped {stop_wall_s:.1} s (wall) later, policy alive",
        fallback.cycle_id
    );
}

#[test]
fn a_restarted_plant_is_refused_once_and_the_guard_resynchronises_without_a_pause() {
    let _serial = serial();
    let d = TestDomain::new("gf-restart");
    let plant = spawn_plant(&d, "plant");
    let _policy = serve(&d, &[]);
    let guard = spawn_guard(
        &d,
        &guard_config(&d, "brake_on_exit_s = 10.0\non_plant_lost = \"wait\""),
    );
    let node = d.node("test");
    let mut tele = Tele::new(&node);
    let first = tele.until(&guard, |t| mode(t) == GuardMode::Primary);
    // Drive 6 s of plant time, then restart the plant: a new epoch from stamp 0.
    tele.until(&guard, |t| {
        t.state_stamp_ns >= first.state_stamp_ns + 6_000_000_000
    });
    plant.signal(Signal::Int);
    wait_exit(&plant, EVENTUALLY);
    let restarted_at = Instant::now();
    let _plant2 = spawn_plant(&d, "plant2");
    // Refused once (epoch change), resynchronised, planning again on the new epoch.
    let back = tele.until(&guard, |t| {
        mode(t) == GuardMode::Primary && t.state_stamp_ns < 6_000_000_000
    });
    let back_s = restarted_at.elapsed().as_secs_f64();
    let new_epoch_from = tele
        .log
        .iter()
        .find(|(t, r)| *t >= restarted_at && r.faults & GuardTelemetry::FAULT_PLANT_EPOCH != 0)
        .map(|(t, _)| *t)
        .expect("an epoch-change fault");
    assert!(tele.any_since(restarted_at, GuardTelemetry::FAULT_CLOCK_RESYNC));
    tele.for_wall(&guard, Duration::from_secs(2));
    // Never a pause in the cycles once the new plant publishes (main: about 9 s).
    let gap = tele.max_gap_since(new_epoch_from);
    assert!(gap < Duration::from_secs(1), "cycles paused {gap:?}");
    guard.signal(Signal::Int);
    let (status, _) = wait_exit(&guard, EVENTUALLY);
    assert!(status.success(), "{}", guard.stderr_tail(20));
    let rec = Replay::read(&d.dir().join("guard.dgrec")).unwrap();
    assert!(rec.records.iter().any(|r| r
        .fault
        .as_deref()
        .is_some_and(|f| f.contains("plant epoch changed"))));
    assert!(rec.records.iter().any(|r| r
        .event
        .as_deref()
        .is_some_and(|e| e.contains("clock resynchronised: plant epoch change"))));
    let summary: serde_json::Value = serde_json::from_str(&guard.stdout()).unwrap();
    assert!(summary["clock_resyncs"].as_u64().unwrap() >= 1, "{summary}");
    println!(
        "plant restart: primary again in cycle {} ({back_s:.2} s wall after the restart began), longest pause between cycles {:.0} ms",
        back.cycle_id,
        gap.as_secs_f64() * 1e3
    );
}

/// Publishes states in the test (a fake plant at rest at the track's start), every 10 ms,
/// stamped `elapsed + offset_ns`.
struct FakePlant {
    stop: Arc<AtomicBool>,
    offset_ns: Arc<AtomicI64>,
    /// Publish one state with this extra offset, then hold (no new state) for 150 ms.
    one_off_ns: Arc<AtomicI64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FakePlant {
    fn start(d: &TestDomain) -> Self {
        let track = plant::track::Track::builtin("rounded_rectangle").unwrap();
        let (x, y, yaw) = track.point_at(0.0);
        let stop = Arc::new(AtomicBool::new(false));
        let offset_ns = Arc::new(AtomicI64::new(0));
        let one_off_ns = Arc::new(AtomicI64::new(0));
        let (s, o, one, domain) = (
            stop.clone(),
            offset_ns.clone(),
            one_off_ns.clone(),
            d.domain().clone(),
        );
        let thread = std::thread::spawn(move || {
            let node = DomainNode::new(&domain, "fake-plant").unwrap();
            let publisher = node.state_publisher().unwrap();
            let start = Instant::now();
            let mut seq = 0;
            while !s.load(Ordering::SeqCst) {
                seq += 1;
                let extra = one.swap(0, Ordering::SeqCst);
                let stamp = start.elapsed().as_nanos() as i64 + o.load(Ordering::SeqCst) + extra;
                publisher
                    .publish(&VehicleState {
                        stamp_ns: stamp as u64,
                        seq,
                        x_m: x,
                        y_m: y,
                        yaw_rad: yaw,
                        ..Default::default()
                    })
                    .unwrap();
                std::thread::sleep(Duration::from_millis(if extra != 0 { 150 } else { 10 }));
            }
        });
        Self {
            stop,
            offset_ns,
            one_off_ns,
            thread: Some(thread),
        }
    }
}

impl Drop for FakePlant {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn states_stamped_in_the_future_are_refused_the_guard_keeps_cycling_and_sigint_is_honoured() {
    let _serial = serial();
    let d = TestDomain::new("gf-future");
    let fake = FakePlant::start(&d);
    let _policy = serve(&d, &[]);
    let guard = spawn_guard(&d, &guard_config(&d, "brake_on_exit_s = 30.0"));
    let node = d.node("test");
    let mut tele = Tele::new(&node);
    tele.until(&guard, |t| mode(t) == GuardMode::Primary);
    // One state stamped 60 s ahead (held for 150 ms, so the guard reads it).
    let one_at = Instant::now();
    fake.one_off_ns.store(60_000_000_000, Ordering::SeqCst);
    let refused = tele.until(&guard, |t| {
        t.faults & GuardTelemetry::FAULT_FUTURE_STATE != 0
    });
    assert_eq!(mode(&refused), GuardMode::MinimumRisk);
    tele.until(&guard, |t| mode(t) == GuardMode::Primary);
    assert!(
        !tele.any_since(one_at, GuardTelemetry::FAULT_CLOCK_RESYNC),
        "one state does not move the clock"
    );
    // Then the plant's time jumps 60 s for good: refused, then followed.
    let jump_at = Instant::now();
    fake.offset_ns.store(60_000_000_000, Ordering::SeqCst);
    tele.until(&guard, |t| {
        t.faults & GuardTelemetry::FAULT_CLOCK_RESYNC != 0
    });
    let back = tele.until(&guard, |t| mode(t) == GuardMode::Primary);
    let back_s = jump_at.elapsed().as_secs_f64();
    assert!(back.state_stamp_ns > 60_000_000_000);
    tele.for_wall(&guard, Duration::from_secs(1));
    let gap = tele.max_gap_since(one_at);
    assert!(gap < Duration::from_secs(1), "cycles paused {gap:?}");
    // The first SIGINT ends the run (the car stands: no braking to wait for).
    guard.signal(Signal::Int);
    let (status, took) = wait_exit(&guard, Duration::from_secs(20));
    assert!(status.success(), "{}", guard.stderr_tail(20));
    assert!(took < Duration::from_secs(10), "SIGINT took {took:?}");
    println!(
        "future stamps: refused, clock followed the jump and primary again {:.2} s (wall) after it; longest pause between cycles {:.0} ms; SIGINT to exit {:.2} s",
        back_s,
        gap.as_secs_f64() * 1e3,
        took.as_secs_f64()
    );
}

#[test]
fn a_dead_plant_is_an_alarm_the_guard_exits_with_status_3() {
    let _serial = serial();
    let d = TestDomain::new("gf-dead");
    let plant = spawn_plant(&d, "plant");
    let _policy = serve(&d, &[]);
    let guard = spawn_guard(
        &d,
        &guard_config(&d, "brake_on_exit_s = 30.0\nplant_timeout_s = 1.0"),
    );
    let node = d.node("test");
    let mut tele = Tele::new(&node);
    tele.until(&guard, |t| mode(t) == GuardMode::Primary);
    tele.for_wall(&guard, Duration::from_secs(2));
    let killed = Instant::now();
    let ok = std::process::Command::new("kill")
        .args(["-s", "KILL", &plant.pid().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let (status, _) = wait_exit(&guard, EVENTUALLY);
    let took = killed.elapsed();
    assert_eq!(status.code(), Some(3), "{}", guard.stderr_tail(20));
    assert!(
        took < Duration::from_secs(6),
        "exit {took:?} after the kill"
    );
    assert!(
        guard.stderr().contains("plant lost"),
        "{}",
        guard.stderr_tail(20)
    );
    while tele
        .sub
        .try_receive()
        .unwrap()
        .map(|t| tele.log.push((Instant::now(), t)))
        .is_some()
    {}
    assert!(tele.any_since(killed, GuardTelemetry::FAULT_PLANT_LOST));
    let rec = Replay::read(&d.dir().join("guard.dgrec")).unwrap();
    let last = rec.records.last().unwrap();
    assert!(
        last.fault
            .as_deref()
            .is_some_and(|f| f.starts_with("plant lost")),
        "{last:?}"
    );
    let summary: serde_json::Value = serde_json::from_str(&guard.stdout()).unwrap();
    assert_eq!(summary["reason"], "plant_lost", "{summary}");
    println!(
        "dead plant: guard exited with status 3 {:.2} s after the kill",
        took.as_secs_f64()
    );
}

#[test]
fn told_to_wait_for_a_dead_plant_the_guard_keeps_cycling_and_sigint_does_not_wait_the_exit_braking()
{
    let _serial = serial();
    let d = TestDomain::new("gf-wait");
    let plant = spawn_plant(&d, "plant");
    let _policy = serve(&d, &[]);
    let guard = spawn_guard(
        &d,
        &guard_config(
            &d,
            "brake_on_exit_s = 60.0\nplant_timeout_s = 0.5\non_plant_lost = \"wait\"",
        ),
    );
    let node = d.node("test");
    let mut tele = Tele::new(&node);
    tele.until(&guard, |t| mode(t) == GuardMode::Primary);
    tele.for_wall(&guard, Duration::from_secs(2));
    let ok = std::process::Command::new("kill")
        .args(["-s", "KILL", &plant.pid().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let lost = tele.until(&guard, |t| t.faults & GuardTelemetry::FAULT_PLANT_LOST != 0);
    assert_eq!(mode(&lost), GuardMode::MinimumRisk);
    let lost_at = Instant::now();
    tele.for_wall(&guard, Duration::from_secs(2));
    assert!(tele.max_gap_since(lost_at) < Duration::from_secs(1));
    guard.signal(Signal::Int);
    let (status, took) = wait_exit(&guard, Duration::from_secs(60));
    assert!(status.success(), "{}", guard.stderr_tail(20));
    assert!(
        took < Duration::from_secs(10),
        "SIGINT took {took:?} (brake_on_exit_s = 60)"
    );
    println!(
        "plant lost, waiting: still cycling; SIGINT to exit {:.2} s (brake_on_exit_s = 60)",
        took.as_secs_f64()
    );
}
