//! The transport wrappers against real iceoryx2 shared memory, in one process (threads) and,
//! for the dead-server case, with a child process that is killed.
//!
//! Time windows are generous (seconds) so the tests hold on a loaded 2-core machine; nothing
//! here asserts a latency.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::prelude::*;
use ipc_schema::transport::{
    CallError, DomainNode, QueryError, ServerHealth, TransportError, Wake,
};
use ipc_schema::{
    ActuatorCommand, ControlReply, ControlRequest, Domain, GuardTelemetry, PolicyAction,
    PolicyQuery, VehicleState,
};

const LONG: Duration = Duration::from_secs(10);

/// Removes the domain's shared memory also when the test panics.
struct Cleanup(Domain);
impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = self.0.remove_resources();
    }
}

fn domain(stem: &str) -> (Domain, Cleanup) {
    let d = Domain::unique(stem);
    (d.clone(), Cleanup(d))
}

fn state(seq: u64) -> VehicleState {
    VehicleState {
        seq,
        stamp_ns: seq * 10_000_000,
        x_m: seq as f64,
        ..Default::default()
    }
}

fn query(id: u64) -> PolicyQuery {
    PolicyQuery {
        query_id: id,
        cycle_id: id / 4,
        state: state(id),
    }
}

/// A deterministic stand-in policy: steering from the state's x.
fn echo_policy(q: &PolicyQuery) -> PolicyAction {
    PolicyAction {
        query_id: 0, // the server wrapper fills it in
        steering_rad: q.state.x_m * 0.01,
        accel_mps2: 1.0,
        status: 0,
        _pad: 0,
    }
}

/// Serves `echo_policy` on a thread until the returned flag is set.
fn spawn_policy_server(
    d: &Domain,
    name: &'static str,
    wake: Wake,
) -> (Arc<AtomicBool>, std::thread::JoinHandle<u64>) {
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(AtomicBool::new(false));
    let (s, r, d) = (stop.clone(), ready.clone(), d.clone());
    let h = std::thread::spawn(move || {
        let node = DomainNode::new(&d, "policy").unwrap();
        let server = node.policy_server(name, wake).unwrap();
        r.store(true, Ordering::SeqCst);
        server
            .run(&s, Duration::from_millis(20), echo_policy)
            .unwrap()
    });
    wait_ready(&ready, &h);
    (stop, h)
}

/// Waits for a server thread to be up; a thread that died first fails the test instead of
/// hanging it.
fn wait_ready<T>(ready: &AtomicBool, h: &std::thread::JoinHandle<T>) {
    while !ready.load(Ordering::SeqCst) {
        assert!(!h.is_finished(), "server thread ended before it was ready");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn state_subscriber_sees_only_the_latest_state() {
    let (d, _c) = domain("latest");
    let node = DomainNode::new(&d, "t").unwrap();
    let publisher = node.state_publisher().unwrap();
    let subscriber = node.state_subscriber(Wake::BusyPoll).unwrap();
    for seq in 1..=5 {
        assert_eq!(publisher.publish(&state(seq)).unwrap(), 1);
    }
    let got = subscriber.latest().unwrap().expect("a state");
    assert_eq!(got.seq, 5);
    assert_eq!(got, state(5));
    assert!(subscriber.latest().unwrap().is_none(), "taken twice");
}

#[test]
fn late_state_subscriber_gets_the_last_state_from_history() {
    let (d, _c) = domain("history");
    let node = DomainNode::new(&d, "t").unwrap();
    let publisher = node.state_publisher().unwrap();
    publisher.publish(&state(1)).unwrap();
    publisher.publish(&state(2)).unwrap();
    let subscriber = node.state_subscriber(Wake::BusyPoll).unwrap();
    // The history sample is delivered on the publisher's next connection update.
    publisher.publish(&state(3)).unwrap();
    assert_eq!(subscriber.wait(LONG).unwrap().map(|s| s.seq), Some(3));
}

#[test]
fn event_mode_subscriber_wakes_on_a_state_from_another_thread() {
    let (d, _c) = domain("event-state");
    let node = DomainNode::new(&d, "sub").unwrap();
    let subscriber = node.state_subscriber(Wake::Event).unwrap();
    assert!(subscriber
        .wait(Duration::from_millis(30))
        .unwrap()
        .is_none());
    let d2 = d.clone();
    let h = std::thread::spawn(move || {
        let node = DomainNode::new(&d2, "pub").unwrap();
        let publisher = node.state_publisher().unwrap();
        std::thread::sleep(Duration::from_millis(50));
        publisher.publish(&state(42)).unwrap();
        // Keep the publisher alive until the subscriber had its chance.
        std::thread::sleep(Duration::from_millis(500));
    });
    let got = subscriber.wait(LONG).unwrap();
    assert_eq!(got.map(|s| s.seq), Some(42));
    h.join().unwrap();
}

#[test]
fn a_second_command_publisher_is_refused() {
    let (d, _c) = domain("exclusive");
    let plant = DomainNode::new(&d, "plant").unwrap();
    let _sub = plant.command_subscriber(Wake::BusyPoll).unwrap();
    let guard = DomainNode::new(&d, "guard").unwrap();
    let first = guard.command_publisher().unwrap();
    let rogue = DomainNode::new(&d, "rogue").unwrap();
    match rogue.command_publisher() {
        Err(TransportError::CommandPublisherTaken { service }) => {
            assert!(service.ends_with("/plant/command"));
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("second command publisher accepted"),
    }
    // Once the first publisher is gone, a new one may take its place.
    drop(first);
    assert!(rogue.command_publisher().is_ok());
}

#[test]
fn a_permissive_command_service_is_refused() {
    let (d, _c) = domain("permissive");
    let rogue = DomainNode::new(&d, "rogue").unwrap();
    // Someone creates the command service first, allowing several publishers.
    let name: ServiceName = d.services().plant_command().as_str().try_into().unwrap();
    let _svc = rogue
        .node()
        .service_builder(&name)
        .publish_subscribe::<ActuatorCommand>()
        .max_publishers(4)
        .subscriber_max_buffer_size(ipc_schema::transport::COMMAND_BUFFER)
        .create()
        .unwrap();
    let plant = DomainNode::new(&d, "plant").unwrap();
    match plant.command_subscriber(Wake::BusyPoll) {
        Err(TransportError::CommandServiceNotExclusive { max_publishers, .. }) => {
            assert_eq!(max_publishers, 4)
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("permissive command service accepted"),
    }
}

#[test]
fn commands_arrive_in_order() {
    let (d, _c) = domain("cmd-order");
    let node = DomainNode::new(&d, "t").unwrap();
    let sub = node.command_subscriber(Wake::Event).unwrap();
    let publisher = node.command_publisher().unwrap();
    for seq in 1..=10u64 {
        let c = ActuatorCommand {
            seq,
            steering_rad: seq as f64 * 0.01,
            ..Default::default()
        };
        publisher.publish(&c).unwrap();
    }
    assert!(sub.wait_ready(LONG).unwrap());
    let mut seqs = Vec::new();
    while let Some(c) = sub.try_receive().unwrap() {
        seqs.push(c.seq);
    }
    assert_eq!(seqs, (1..=10).collect::<Vec<_>>());
}

#[test]
fn telemetry_is_delivered_in_order() {
    let (d, _c) = domain("telemetry");
    let node = DomainNode::new(&d, "t").unwrap();
    let sub = node.telemetry_subscriber(Wake::BusyPoll).unwrap();
    let publisher = node.telemetry_publisher().unwrap();
    for cycle_id in 0..20u64 {
        publisher
            .publish(&GuardTelemetry {
                cycle_id,
                ..Default::default()
            })
            .unwrap();
    }
    let got: Vec<u64> = std::iter::from_fn(|| sub.wait(LONG).unwrap().map(|t| t.cycle_id))
        .take(20)
        .collect();
    assert_eq!(got, (0..20).collect::<Vec<_>>());
}

fn policy_round_trip(wake: Wake) {
    let (d, _c) = domain("policy");
    let (stop, h) = spawn_policy_server(&d, "echo", wake);
    let node = DomainNode::new(&d, "guard").unwrap();
    let mut client = node.policy_client("echo", wake).unwrap();
    assert_eq!(client.server_health().unwrap(), ServerHealth::Alive);
    for id in 1..=50u64 {
        let a = client.query(&query(id), LONG).unwrap();
        assert_eq!(a.query_id, id);
        assert_eq!(a.steering_rad, id as f64 * 0.01);
    }
    stop.store(true, Ordering::SeqCst);
    assert_eq!(h.join().unwrap(), 50);
}

#[test]
fn policy_queries_are_answered_busy_polling() {
    policy_round_trip(Wake::BusyPoll);
}

#[test]
fn policy_queries_are_answered_event_driven() {
    policy_round_trip(Wake::Event);
}

#[test]
fn query_without_server_is_no_server() {
    let (d, _c) = domain("noserver");
    let node = DomainNode::new(&d, "guard").unwrap();
    let mut client = node.policy_client("nobody", Wake::BusyPoll).unwrap();
    assert_eq!(client.server_health().unwrap(), ServerHealth::Absent);
    match client.query(&query(1), Duration::from_millis(100)) {
        Err(QueryError::NoServer { service }) => assert!(service.ends_with("/policy/nobody")),
        other => panic!("expected NoServer, got {other:?}"),
    }
}

#[test]
fn a_live_but_silent_server_is_a_timeout() {
    let (d, _c) = domain("silent");
    let node = DomainNode::new(&d, "policy").unwrap();
    // A server that never reads its requests.
    let _server = node.policy_server("silent", Wake::BusyPoll).unwrap();
    let mut client = node.policy_client("silent", Wake::BusyPoll).unwrap();
    match client.query(&query(7), Duration::from_millis(50)) {
        Err(QueryError::Timeout { waited }) => assert_eq!(waited, Duration::from_millis(50)),
        other => panic!("expected Timeout, got {other:?}"),
    }
}

/// A hung policy process reads nothing: its queue fills, and every query, however many, is a
/// timeout (never a transport error that would read as a dead server).
#[test]
fn a_server_that_stops_reading_is_a_timeout_for_every_later_query() {
    let (d, _c) = domain("hung");
    let node = DomainNode::new(&d, "policy").unwrap();
    let server = node.policy_server("hung", Wake::BusyPoll).unwrap();
    let mut client = node.policy_client("hung", Wake::BusyPoll).unwrap();
    // Healthy first.
    let h = {
        let d = d.clone();
        std::thread::spawn(move || {
            let node = DomainNode::new(&d, "guard").unwrap();
            let mut c = node.policy_client("hung", Wake::BusyPoll).unwrap();
            c.query(&query(1), LONG)
        })
    };
    assert!(server.wait(LONG).unwrap());
    server.serve_pending(echo_policy).unwrap();
    assert!(h.join().unwrap().is_ok());
    // Then silent for 300 queries (more than any queue or borrow limit).
    for id in 0..300 {
        match client.query(&query(100 + id), Duration::from_millis(2)) {
            Err(QueryError::Timeout { .. }) => {}
            other => panic!("query {id}: expected Timeout, got {other:?}"),
        }
    }
}

#[test]
fn a_dropped_query_is_no_server() {
    let (d, _c) = domain("dropped");
    let node = DomainNode::new(&d, "policy").unwrap();
    let server = node.policy_server("dropper", Wake::BusyPoll).unwrap();
    let d2 = d.clone();
    let h = std::thread::spawn(move || {
        let node = DomainNode::new(&d2, "guard").unwrap();
        let mut client = node.policy_client("dropper", Wake::BusyPoll).unwrap();
        client.query(&query(3), LONG)
    });
    // Take the request and drop it unanswered.
    assert!(server.wait(LONG).unwrap());
    let pending = server.receive().unwrap().expect("a query");
    assert_eq!(pending.query().query_id, 3);
    drop(pending);
    match h.join().unwrap() {
        Err(QueryError::NoServer { .. }) => {}
        other => panic!("expected NoServer, got {other:?}"),
    }
}

#[test]
fn a_wrong_query_id_is_detected() {
    let (d, _c) = domain("wrongid");
    // A foreign (non-wrapper) server that echoes the wrong id.
    let raw = DomainNode::new(&d, "foreign").unwrap();
    let name: ServiceName = d
        .services()
        .policy("liar")
        .unwrap()
        .as_str()
        .try_into()
        .unwrap();
    let svc = raw
        .node()
        .service_builder(&name)
        .request_response::<PolicyQuery, PolicyAction>()
        .open_or_create()
        .unwrap();
    let server = svc.server_builder().create().unwrap();
    let d2 = d.clone();
    let h = std::thread::spawn(move || {
        let node = DomainNode::new(&d2, "guard").unwrap();
        let mut client = node.policy_client("liar", Wake::BusyPoll).unwrap();
        client.query(&query(11), LONG)
    });
    let request = loop {
        if let Some(r) = server.receive().unwrap() {
            break r;
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    request
        .send_copy(PolicyAction {
            query_id: 12,
            ..Default::default()
        })
        .unwrap();
    assert_eq!(
        h.join().unwrap(),
        Err(QueryError::WrongQueryId {
            sent: 11,
            received: 12
        })
    );
}

#[test]
fn only_one_server_per_policy_name() {
    let (d, _c) = domain("twoservers");
    let node = DomainNode::new(&d, "a").unwrap();
    let _first = node.policy_server("p", Wake::BusyPoll).unwrap();
    match node.policy_server("p", Wake::BusyPoll) {
        Err(TransportError::ServerTaken { .. }) => {}
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("second server accepted"),
    }
}

#[test]
fn invalid_policy_names_are_refused() {
    let (d, _c) = domain("badname");
    let node = DomainNode::new(&d, "a").unwrap();
    assert!(matches!(
        node.policy_client("../x", Wake::BusyPoll),
        Err(TransportError::Name(_))
    ));
}

#[test]
fn control_requests_are_answered_and_garbage_is_refused() {
    let (d, _c) = domain("control");
    let stop = Arc::new(AtomicBool::new(false));
    let (s, d2) = (stop.clone(), d.clone());
    let ready = Arc::new(AtomicBool::new(false));
    let r = ready.clone();
    let h = std::thread::spawn(move || {
        let node = DomainNode::new(&d2, "guard").unwrap();
        let server = node.control_server(Wake::Event).unwrap();
        r.store(true, Ordering::SeqCst);
        let mut seen = Vec::new();
        while !s.load(Ordering::SeqCst) {
            if server.wait(Duration::from_millis(20)).unwrap() {
                server
                    .serve_pending(|req| {
                        seen.push(req.clone());
                        match req {
                            ControlRequest::GetStatus => ControlReply::Refused {
                                reason: "no status in this test".into(),
                            },
                            _ => ControlReply::Done,
                        }
                    })
                    .unwrap();
            }
        }
        seen
    });
    wait_ready(&ready, &h);
    let node = DomainNode::new(&d, "tool").unwrap();
    let mut client = node.control_client(Wake::Event).unwrap();
    let activate = ControlRequest::ActivatePolicy { name: "mlp".into() };
    assert_eq!(client.request(&activate, LONG).unwrap(), ControlReply::Done);
    assert!(matches!(
        client.request(&ControlRequest::GetStatus, LONG).unwrap(),
        ControlReply::Refused { .. }
    ));

    // Bytes that are not a control message get a Refused reply, and the handler never sees them.
    let name: ServiceName = d.services().guard_control().as_str().try_into().unwrap();
    let svc = node
        .node()
        .service_builder(&name)
        .request_response::<[u8], [u8]>()
        .open()
        .unwrap();
    let raw = svc
        .client_builder()
        .initial_max_slice_len(8)
        .create()
        .unwrap();
    let pending = raw
        .loan_slice_uninit(3)
        .unwrap()
        .write_from_slice(&[0xff, 0xff, 0xff])
        .send()
        .unwrap();
    // The server was created with Wake::Event: wake it like the wrapper client does.
    let ev: ServiceName = d.services().guard_control().as_str().try_into().unwrap();
    let notifier = node
        .node()
        .service_builder(&ev)
        .event()
        .open_or_create()
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    notifier.notify().unwrap();
    let reply = loop {
        if let Some(r) = pending.receive().unwrap() {
            break ipc_schema::control::decode::<ControlReply>(r.payload()).unwrap();
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    match reply {
        ControlReply::Refused { reason } => assert!(reason.contains("malformed"), "{reason}"),
        other => panic!("garbage accepted: {other:?}"),
    }

    stop.store(true, Ordering::SeqCst);
    assert_eq!(
        h.join().unwrap(),
        vec![activate, ControlRequest::GetStatus],
        "the handler saw something other than the two valid requests"
    );
}

#[test]
fn control_request_without_guard_is_no_server() {
    let (d, _c) = domain("noguard");
    let node = DomainNode::new(&d, "tool").unwrap();
    let mut client = node.control_client(Wake::BusyPoll).unwrap();
    assert!(matches!(
        client.request(&ControlRequest::GetStatus, Duration::from_millis(50)),
        Err(CallError::NoServer { .. })
    ));
}

#[test]
fn wake_strategy_parses() {
    assert_eq!("busy".parse::<Wake>().unwrap(), Wake::BusyPoll);
    assert_eq!("event".parse::<Wake>().unwrap(), Wake::Event);
    let err = "sleepy".parse::<Wake>().unwrap_err();
    assert!(err.contains("sleepy"));
    assert_eq!(Wake::Event.to_string(), "event");
}

// --- A real process that dies --------------------------------------------------------------

const CHILD_ENV: &str = "DG_TRANSPORT_TEST_CHILD_DOMAIN";

/// Not a test of its own: the body of the child process spawned by
/// `a_killed_policy_server_is_no_server_and_its_name_can_be_served_again`.
#[test]
#[ignore = "run as a child process by another test"]
fn child_policy_server_process() {
    let Ok(domain) = std::env::var(CHILD_ENV) else {
        return;
    };
    let d = Domain::new(&domain).unwrap();
    let node = DomainNode::new(&d, "child-policy").unwrap();
    let server = node.policy_server("mortal", Wake::BusyPoll).unwrap();
    let stop = AtomicBool::new(false);
    // Runs until the parent kills the process.
    server
        .run(&stop, Duration::from_millis(20), echo_policy)
        .unwrap();
}

#[test]
fn a_killed_policy_server_is_no_server_and_its_name_can_be_served_again() {
    let (d, _c) = domain("killed");
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_policy_server_process",
            "--ignored",
            "--nocapture",
        ])
        .env(CHILD_ENV, d.as_str())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    struct Kill(std::process::Child);
    impl Drop for Kill {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let node = DomainNode::new(&d, "guard").unwrap();
    let mut client = node.policy_client("mortal", Wake::BusyPoll).unwrap();
    // Wait (generously) for the child to serve.
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let first = loop {
        match client.query(&query(1), Duration::from_millis(200)) {
            Ok(a) => break a,
            Err(QueryError::NoServer { .. }) | Err(QueryError::Timeout { .. })
                if std::time::Instant::now() < deadline =>
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("child never served: {e}"),
        }
    };
    assert_eq!(first.query_id, 1);

    // SIGKILL: the child cannot clean up after itself.
    child.kill().unwrap();
    child.wait().unwrap();
    let _reap = Kill(child);

    match client.query(&query(2), Duration::from_millis(100)) {
        Err(QueryError::NoServer { .. }) => {}
        other => panic!("expected NoServer after the server died, got {other:?}"),
    }
    assert_eq!(client.server_health().unwrap(), ServerHealth::Absent);
    // The dead server's slot was freed: the name can be served again (max_servers is 1).
    let (stop, h) = spawn_policy_server(&d, "mortal", Wake::BusyPoll);
    assert_eq!(client.query(&query(3), LONG).unwrap().query_id, 3);
    stop.store(true, Ordering::SeqCst);
    h.join().unwrap();
    assert_eq!(node.cleanup_dead_nodes().unwrap().dead, 0);
}

fn domain_files(d: &Domain) -> usize {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&d.shm_prefix()))
        .count()
}

#[test]
fn the_last_node_out_removes_the_domain_and_not_before() {
    let (d, _c) = domain("lastout");
    let a = DomainNode::new(&d, "a").unwrap();
    let b = DomainNode::new(&d, "b").unwrap();
    let publisher = a.state_publisher().unwrap();
    let subscriber = b.state_subscriber(Wake::Event).unwrap();
    publisher.publish(&state(1)).unwrap();
    assert!(domain_files(&d) > 0);
    drop(publisher);
    drop(a);
    // b is alive: nothing may be removed.
    assert!(!ipc_schema::transport::remove_domain_if_unused(&d).unwrap());
    assert!(d.root_dir().exists());
    drop(subscriber);
    drop(b);
    assert!(ipc_schema::transport::remove_domain_if_unused(&d).unwrap());
    assert_eq!(domain_files(&d), 0);
    assert!(!d.root_dir().exists());
}
