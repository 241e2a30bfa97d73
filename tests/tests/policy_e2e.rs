//! End to end against the real `policy_example serve` process: query/answer round trips, the
//! pure-function contract across IPC, clean exit on SIGINT and SIGTERM, and every fault option
//! observed from a client.
//!
//! Time windows are generous (a loaded two-core machine): faults are scheduled seconds after
//! start, and only lower bounds of injected latencies are asserted.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use delayguard_tests::{binary, wait_for, Proc, Signal, TestDomain};
use ipc_schema::transport::{DomainNode, PolicyClient, QueryError, Wake};
use ipc_schema::{PolicyAction, PolicyQuery, PolicyStatus, VehicleState};

const TIMEOUT: Duration = Duration::from_secs(2);

fn policy_bin() -> PathBuf {
    binary("policy_example", "policy_example")
}

/// Starts `serve` with `extra` options and waits for its READY line.
fn serve(d: &TestDomain, name: &str, weights: &str, extra: &[&str]) -> Proc {
    let mut args = vec![
        "serve",
        "--name",
        name,
        "--track",
        "berlin_2018",
        "--weights",
        weights,
        "--domain",
        d.name(),
        // Event wake-ups: the tests share two cores with other work.
        "--wake",
        "event",
    ];
    args.extend_from_slice(extra);
    let p = d.spawn(name, &policy_bin(), &args);
    let ready = wait_for(Duration::from_secs(30), Duration::from_millis(10), || {
        if p.stdout().contains("READY") {
            Some(())
        } else if let Some(s) = p.try_status() {
            panic!("serve exited early ({s}):\n{}", p.stderr_tail(20))
        } else {
            None
        }
    });
    assert!(ready.is_some(), "no READY line:\n{}", p.stderr_tail(20));
    p
}

fn client(node: &DomainNode, name: &str) -> PolicyClient {
    node.policy_client(name, Wake::Event).unwrap()
}

/// `(state, in-process steering, in-process accel)` from `policy_example probe`.
fn probe(weights: &str, count: usize) -> Vec<(VehicleState, f64, f64)> {
    let out = std::process::Command::new(policy_bin())
        .args(["probe", "--weights", weights, "--track", "berlin_2018"])
        .args(["--count", &count.to_string()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|h| f64::from_bits(u64::from_str_radix(h, 16).unwrap()))
                .collect();
            let state = VehicleState {
                x_m: v[0],
                y_m: v[1],
                yaw_rad: v[2],
                speed_mps: v[3],
                ..Default::default()
            };
            (state, v[4], v[5])
        })
        .collect()
}

fn query(c: &mut PolicyClient, id: u64, state: VehicleState) -> Result<PolicyAction, QueryError> {
    c.query(
        &PolicyQuery {
            query_id: id,
            cycle_id: id,
            state,
        },
        TIMEOUT,
    )
}

fn some_state() -> VehicleState {
    probe("mlp", 1)[0].0
}

#[test]
fn answers_are_the_in_process_policy_bit_for_bit() {
    let d = TestDomain::new("pe-roundtrip");
    let _p = serve(&d, "primary", "mlp", &[]);
    let node = d.node("client");
    let mut c = client(&node, "primary");
    let probes = probe("mlp", 40);
    for (i, (state, steer, accel)) in probes.iter().enumerate() {
        let a = query(&mut c, i as u64 + 1, *state).unwrap();
        assert_eq!(a.query_id, i as u64 + 1);
        assert_eq!(a.status, PolicyStatus::Ok as u32);
        assert_eq!(a.steering_rad.to_bits(), steer.to_bits(), "query {i}");
        assert_eq!(a.accel_mps2.to_bits(), accel.to_bits(), "query {i}");
    }
    // Pure across IPC: asking again, in another order, gives the same answers.
    for (i, (state, steer, _)) in probes.iter().enumerate().rev() {
        let a = query(&mut c, 1000 + i as u64, *state).unwrap();
        assert_eq!(a.steering_rad.to_bits(), steer.to_bits());
    }
}

#[test]
fn a_state_it_cannot_act_on_gets_cannot_act_not_nan() {
    let d = TestDomain::new("pe-cannot");
    let _p = serve(&d, "primary", "mlp", &[]);
    let node = d.node("client");
    let mut c = client(&node, "primary");
    let mut s = some_state();
    s.x_m = f64::NAN;
    let a = query(&mut c, 1, s).unwrap();
    assert_eq!(a.status, PolicyStatus::CannotAct as u32);
    assert_eq!((a.steering_rad, a.accel_mps2), (0.0, 0.0));
}

#[test]
fn the_second_policy_is_served_under_another_name_at_the_same_time() {
    let d = TestDomain::new("pe-two");
    let _a = serve(&d, "primary", "mlp", &[]);
    let _b = serve(&d, "backup", "mlp_smooth", &[]);
    let node = d.node("client");
    let (mut ca, mut cb) = (client(&node, "primary"), client(&node, "backup"));
    let probes_b = probe("mlp_smooth", 10);
    let mut differ = 0;
    for (i, (state, steer_b, _)) in probes_b.iter().enumerate() {
        let a = query(&mut ca, i as u64, *state).unwrap();
        let b = query(&mut cb, i as u64, *state).unwrap();
        assert_eq!(b.steering_rad.to_bits(), steer_b.to_bits());
        differ += usize::from(a.steering_rad != b.steering_rad);
    }
    assert!(differ >= 8, "the two nets should answer differently");
}

#[test]
fn a_second_server_for_the_same_name_is_refused() {
    let d = TestDomain::new("pe-taken");
    let _a = serve(&d, "primary", "mlp", &[]);
    let b = d.spawn(
        "second",
        &policy_bin(),
        &[
            "serve",
            "--name",
            "primary",
            "--track",
            "berlin_2018",
            "--weights",
            "mlp",
            "--domain",
            d.name(),
            "--wake",
            "event",
        ],
    );
    let status = b
        .wait_exit(Duration::from_secs(30))
        .expect("second server should exit");
    assert!(!status.success());
    assert!(
        b.stderr().contains("already has its server"),
        "{}",
        b.stderr_tail(10)
    );
}

fn clean_exit_on(sig: Signal) {
    let d = TestDomain::new("pe-signal");
    let p = serve(&d, "primary", "mlp", &[]);
    let node = d.node("client");
    let mut c = client(&node, "primary");
    query(&mut c, 1, some_state()).unwrap();
    p.signal(sig);
    let status = p
        .wait_exit(Duration::from_secs(10))
        .unwrap_or_else(|| panic!("no exit on {sig:?}:\n{}", p.stderr_tail(10)));
    assert!(
        status.success(),
        "{sig:?}: {status}:\n{}",
        p.stderr_tail(10)
    );
    assert!(
        p.stderr().contains("stopped by signal"),
        "{}",
        p.stderr_tail(10)
    );
    // Gone cleanly: a query now finds no server at once (not a timeout).
    assert!(matches!(
        query(&mut c, 2, some_state()),
        Err(QueryError::NoServer { .. })
    ));
}

#[test]
fn sigint_exits_cleanly() {
    clean_exit_on(Signal::Int);
}

#[test]
fn sigterm_exits_cleanly() {
    clean_exit_on(Signal::Term);
}

#[test]
fn extra_latency_delays_every_answer() {
    let d = TestDomain::new("pe-latency");
    let _p = serve(
        &d,
        "slow",
        "mlp",
        &[
            "--extra-latency",
            "uniform:0.03:0.05",
            "--latency-seed",
            "3",
        ],
    );
    let node = d.node("client");
    let mut c = client(&node, "slow");
    for i in 0..10 {
        let t0 = Instant::now();
        let a = query(&mut c, i, some_state()).unwrap();
        let rtt = t0.elapsed();
        assert_eq!(a.status, PolicyStatus::Ok as u32);
        // A sleep never ends early, so this lower bound holds on any machine.
        assert!(rtt >= Duration::from_millis(30), "round trip {rtt:?}");
    }
}

#[test]
fn crash_after_t_leaves_no_server() {
    let d = TestDomain::new("pe-crash");
    let p = serve(&d, "crashy", "mlp", &["--crash-after", "3"]);
    let node = d.node("client");
    let mut c = client(&node, "crashy");
    assert!(query(&mut c, 1, some_state()).is_ok(), "answers before T");
    let status = p
        .wait_exit(Duration::from_secs(30))
        .expect("crashes after 3 s");
    assert_eq!(status.code(), Some(70), "{}", p.stderr_tail(10));
    // The client sees the server gone (its dead node cleaned up), not an endless timeout.
    let r = query(&mut c, 2, some_state());
    assert!(matches!(r, Err(QueryError::NoServer { .. })), "{r:?}");
}

#[test]
fn hang_after_t_times_out_against_a_live_process() {
    let d = TestDomain::new("pe-hang");
    let p = serve(&d, "hangy", "mlp", &["--hang-after", "3"]);
    let node = d.node("client");
    let mut c = client(&node, "hangy");
    assert!(query(&mut c, 1, some_state()).is_ok(), "answers before T");
    let timed_out = wait_for(
        Duration::from_secs(30),
        Duration::from_millis(100),
        || match c.query(
            &PolicyQuery {
                query_id: 7,
                cycle_id: 7,
                state: some_state(),
            },
            Duration::from_millis(300),
        ) {
            Err(QueryError::Timeout { .. }) => Some(()),
            _ => None,
        },
    );
    assert!(timed_out.is_some(), "never hung");
    // Hung, not crashed: hundreds of further queries over seconds (a guard asks 20 a cycle)
    // all time out against a process that stays alive and says nothing. (It used to crash
    // with ExceedsMaxBorrows about 0.4 s into the guard's queries.)
    let started = std::time::Instant::now();
    let mut n = 0u64;
    while n < 300 || started.elapsed() < Duration::from_secs(3) {
        let r = c.query(
            &PolicyQuery {
                query_id: 100 + n,
                cycle_id: 100 + n,
                state: some_state(),
            },
            Duration::from_millis(5),
        );
        assert!(
            matches!(r, Err(QueryError::Timeout { .. })),
            "query {n}: {r:?}"
        );
        assert!(
            p.try_status().is_none(),
            "the hung server exited:\n{}",
            p.stderr_tail(10)
        );
        n += 1;
    }
    assert!(p.try_status().is_none(), "a hung server is still alive");
    assert!(
        !p.stderr().contains("rror"),
        "a hung server is silent:\n{}",
        p.stderr_tail(10)
    );
    // Still ends on a signal.
    p.signal(Signal::Term);
    assert!(p
        .wait_exit(Duration::from_secs(10))
        .is_some_and(|s| s.success()));
}

#[test]
fn nan_after_t_answers_nan() {
    let d = TestDomain::new("pe-nan");
    let _p = serve(&d, "nanny", "mlp", &["--nan-after", "3"]);
    let node = d.node("client");
    let mut c = client(&node, "nanny");
    let first = query(&mut c, 1, some_state()).unwrap();
    assert!(first.steering_rad.is_finite(), "finite before T");
    let nan = wait_for(Duration::from_secs(30), Duration::from_millis(100), || {
        let a = query(&mut c, 2, some_state()).ok()?;
        a.steering_rad.is_nan().then_some(a)
    })
    .expect("NaN answers after T");
    assert!(nan.accel_mps2.is_nan());
    assert_eq!(
        nan.status,
        PolicyStatus::Ok as u32,
        "a lying policy says Ok"
    );
}

#[test]
fn out_of_range_answers() {
    let d = TestDomain::new("pe-range");
    let _p = serve(&d, "wild", "mlp", &["--out-of-range-after", "0"]);
    let node = d.node("client");
    let mut c = client(&node, "wild");
    let a = query(&mut c, 1, some_state()).unwrap();
    assert_eq!(a.steering_rad.abs(), 3.0);
    assert_eq!(a.accel_mps2, 100.0);
    assert_eq!(a.status, PolicyStatus::Ok as u32);
}

#[test]
fn bad_options_fail_with_a_clear_message() {
    let d = TestDomain::new("pe-badopt");
    for (args, needle) in [
        (vec!["--weights", "nope"], "not a builtin"),
        (
            vec!["--weights", "mlp", "--extra-latency", "poisson:3"],
            "unknown distribution",
        ),
        (vec!["--weights", "mlp", "--hang-after=-1"], "--hang-after"),
    ] {
        let mut all = vec![
            "serve",
            "--name",
            "x",
            "--track",
            "berlin_2018",
            "--domain",
            d.name(),
        ];
        all.extend(args);
        let out = std::process::Command::new(policy_bin())
            .args(&all)
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{all:?}: {err}");
    }
    // An error past the argument parser: one line, each cause once, no debug dump.
    let bad = d.write_file("bad.json", "{ not json");
    let out = std::process::Command::new(policy_bin())
        .args([
            "serve",
            "--name",
            "x",
            "--track",
            "berlin_2018",
            "--domain",
            d.name(),
            "--weights",
            bad.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err
        .lines()
        .find(|l| l.contains("error"))
        .unwrap_or_else(|| panic!("{err}"));
    assert!(line.starts_with("policy_example: error: "), "{err}");
    assert!(
        !err.contains("Caused by") && !err.starts_with("Error: "),
        "{err}"
    );
    assert_eq!(err.matches("bad.json").count(), 1, "{err}");
}
