//! The live adapters against real iceoryx2 shared memory (one process, threads): the IPC policy
//! client's faults, the exclusive command sink, and `precompensator::spawn_with`.
//!
//! Windows are generous (seconds) so the tests hold on a loaded 2-core machine; no latency is
//! asserted here (that is what the benchmarks are for).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use guard::clock::{secs_to_ns, Clock, MonotonicClock};
use guard::envelope::EnvelopeLimits;
use guard::live::{IpcCommandSink, IpcPolicy};
use guard::plan_buffer::{PlanBuffer, PlanCommand};
use guard::policy::{Policy, PolicyFault};
use guard::precompensator::{self, CommandSink, SharedPlan, SinkError, SpawnError, TickTiming};
use ipc_schema::transport::{DomainNode, TransportError, Wake};
use ipc_schema::{ActuatorCommand, CommandSource, Domain, PolicyAction, VehicleState};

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

/// Runs `f` on its own thread, so that the ports the adapters keep per thread are gone before
/// the domain's files are removed.
fn on_thread(f: impl FnOnce() + Send + 'static) {
    if let Err(e) = std::thread::spawn(f).join() {
        std::panic::resume_unwind(e);
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Serve {
    /// Answer `steering = 0.01 x`.
    Answer,
    /// Take queries and never answer them (hold them until stopped).
    Hang,
    /// Answer with status CannotAct.
    CannotAct,
}

/// A policy server on a thread until the flag is set.
fn server(
    d: &Domain,
    name: &'static str,
    how: Serve,
) -> (Arc<AtomicBool>, std::thread::JoinHandle<()>) {
    let stop = Arc::new(AtomicBool::new(false));
    let ready = Arc::new(AtomicBool::new(false));
    let (s, r, d) = (stop.clone(), ready.clone(), d.clone());
    let h = std::thread::spawn(move || {
        let node = DomainNode::new(&d, "test-policy").unwrap();
        let server = node.policy_server(name, Wake::BusyPoll).unwrap();
        r.store(true, Ordering::SeqCst);
        let mut held = Vec::new();
        while !s.load(Ordering::SeqCst) {
            if !server.wait(Duration::from_millis(5)).unwrap() {
                continue;
            }
            while let Some(q) = server.receive().unwrap() {
                let x = q.query().state.x_m;
                match how {
                    Serve::Answer => q
                        .answer(PolicyAction {
                            steering_rad: 0.01 * x,
                            accel_mps2: 0.5,
                            ..Default::default()
                        })
                        .unwrap(),
                    Serve::CannotAct => q
                        .answer(PolicyAction {
                            status: 1,
                            ..Default::default()
                        })
                        .unwrap(),
                    Serve::Hang => held.push(q),
                }
            }
        }
    });
    while !ready.load(Ordering::SeqCst) {
        assert!(!h.is_finished(), "server thread died");
        std::thread::sleep(Duration::from_millis(1));
    }
    (stop, h)
}

fn state(x: f64) -> VehicleState {
    VehicleState {
        x_m: x,
        speed_mps: 5.0,
        ..Default::default()
    }
}

fn deadline(clock: &dyn Clock, s: f64) -> u64 {
    clock.now_ns() + secs_to_ns(s)
}

#[test]
fn ipc_policy_answers_and_reports_cannot_act() {
    let (d, _c) = domain("adapt-ok");
    on_thread(move || {
        let clock = MonotonicClock::new();
        let (stop, h) = server(&d, "good", Serve::Answer);
        let mut p = IpcPolicy::connect(&d, "good", Wake::BusyPoll).unwrap();
        assert_eq!(p.name(), "good");
        for i in 0..20 {
            let a = p
                .query(i, &state(i as f64), deadline(&clock, 5.0), &clock)
                .unwrap();
            assert!((a.steering_rad - 0.01 * i as f64).abs() < 1e-12);
            assert_eq!(a.accel_mps2, 0.5);
        }
        stop.store(true, Ordering::SeqCst);
        h.join().unwrap();

        let (stop, h) = server(&d, "refuses", Serve::CannotAct);
        let mut p = IpcPolicy::connect(&d, "refuses", Wake::Event).unwrap();
        assert_eq!(
            p.query(1, &state(0.0), deadline(&clock, 5.0), &clock),
            Err(PolicyFault::CannotAct)
        );
        stop.store(true, Ordering::SeqCst);
        h.join().unwrap();
    });
}

#[test]
fn a_hanging_policy_times_out_at_the_deadline_and_a_missing_one_is_dead() {
    let (d, _c) = domain("adapt-hang");
    on_thread(move || {
        let clock = MonotonicClock::new();
        let (stop, h) = server(&d, "hangs", Serve::Hang);
        let mut p = IpcPolicy::connect(&d, "hangs", Wake::BusyPoll).unwrap();
        let t0 = clock.now_ns();
        let r = p.query(1, &state(0.0), t0 + secs_to_ns(0.05), &clock);
        assert_eq!(r, Err(PolicyFault::Timeout));
        // It waited for the deadline (not less); how much longer depends on the machine's load.
        assert!(clock.now_ns() - t0 >= secs_to_ns(0.05));
        // A deadline already past is a timeout without asking.
        assert_eq!(
            p.query(2, &state(0.0), clock.now_ns(), &clock),
            Err(PolicyFault::Timeout)
        );
        stop.store(true, Ordering::SeqCst);
        h.join().unwrap();
        // The server is gone now.
        assert_eq!(
            p.query(3, &state(0.0), deadline(&clock, 1.0), &clock),
            Err(PolicyFault::Dead)
        );
        let mut never = IpcPolicy::connect(&d, "never_started", Wake::BusyPoll).unwrap();
        assert_eq!(
            never.query(1, &state(0.0), deadline(&clock, 1.0), &clock),
            Err(PolicyFault::Dead)
        );
    });
}

#[test]
fn a_policy_client_moved_to_another_thread_reconnects_there() {
    let (d, _c) = domain("adapt-move");
    on_thread(move || {
        let (stop, h) = server(&d, "mover", Serve::Answer);
        let p = IpcPolicy::connect(&d, "mover", Wake::BusyPoll).unwrap();
        let r = std::thread::spawn(move || {
            let mut p = p;
            let clock = MonotonicClock::new();
            p.query(1, &state(2.0), deadline(&clock, 5.0), &clock)
        })
        .join()
        .unwrap();
        assert!((r.unwrap().steering_rad - 0.02).abs() < 1e-12);
        stop.store(true, Ordering::SeqCst);
        h.join().unwrap();
    });
}

#[test]
fn the_command_sink_is_exclusive() {
    let (d, _c) = domain("adapt-excl");
    on_thread(move || {
        let node = DomainNode::new(&d, "test-plant").unwrap();
        let sub = node.command_subscriber(Wake::BusyPoll).unwrap();
        let mut sink = IpcCommandSink::open(&d).unwrap();
        // A second publisher, in this or any process, is refused while the sink exists.
        assert!(matches!(
            IpcCommandSink::open(&d),
            Err(TransportError::CommandPublisherTaken { .. })
        ));
        let rogue = DomainNode::new(&d, "rogue").unwrap();
        assert!(matches!(
            rogue.command_publisher(),
            Err(TransportError::CommandPublisherTaken { .. })
        ));
        let cmd = ActuatorCommand {
            seq: 7,
            steering_rad: 0.1,
            ..Default::default()
        };
        sink.send(&cmd).unwrap();
        assert_eq!(sub.try_receive().unwrap(), Some(cmd));
        // From another thread, the sink refuses rather than racing for the only publisher slot.
        let mut moved = sink;
        let err = std::thread::spawn(move || moved.send(&cmd).map(|_| moved))
            .join()
            .unwrap();
        assert!(err.is_err());
    });
}

fn limits() -> EnvelopeLimits {
    EnvelopeLimits {
        steering_max_rad: 0.6,
        rate_max_radps: 10.0,
        accel_min_mps2: -8.0,
        accel_max_mps2: 3.0,
        friction_mu: 1.0,
        wheelbase_m: 3.0,
        c_r: 1.0,
        understeer_at_limit_rad: 0.0,
        safe_brake_mps2: 4.0,
    }
}

#[test]
fn spawn_with_builds_the_sink_on_its_thread_and_reports_failure() {
    let (d, _c) = domain("adapt-spawn");
    on_thread(move || {
        let node = DomainNode::new(&d, "test-plant").unwrap();
        let sub = node.command_subscriber(Wake::BusyPoll).unwrap();
        let clock = MonotonicClock::new();
        let shared = SharedPlan::new(PlanBuffer::new(256, secs_to_ns(1.0), 4.0));
        let now = clock.now_ns();
        shared
            .buffer()
            .write_plan(
                now,
                secs_to_ns(0.04),
                &[PlanCommand {
                    steering_rad: 0.05,
                    accel_mps2: 0.0,
                    speed_mps: 5.0,
                }; 50],
                CommandSource::Primary,
                now,
            )
            .unwrap();
        let d2 = d.clone();
        let h = precompensator::spawn_with(
            shared.clone(),
            limits(),
            move || IpcCommandSink::open(&d2).map_err(|e| SinkError(e.to_string())),
            clock,
            TickTiming {
                period_ns: 2_000_000,
                spin_ns: 0,
            },
        )
        .unwrap();
        // While it runs, nobody else can publish commands.
        assert!(matches!(
            IpcCommandSink::open(&d),
            Err(TransportError::CommandPublisherTaken { .. })
        ));
        let mut got = Vec::new();
        for _ in 0..5_000 {
            while let Some(c) = sub.try_receive().unwrap() {
                got.push(c);
            }
            if got.len() >= 20 {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let st = h.stop();
        assert!(got.len() >= 20, "{} commands, {st:?}", got.len());
        assert!(got.windows(2).all(|w| w[1].seq == w[0].seq + 1));
        assert!(got.iter().all(|c| c.steering_rad == 0.05));
        assert_eq!(st.sink_errors, 0);

        // A sink that cannot be opened is an error at start-up.
        let _holder = IpcCommandSink::open(&d).unwrap();
        let d3 = d.clone();
        let r = precompensator::spawn_with(
            shared,
            limits(),
            move || IpcCommandSink::open(&d3).map_err(|e| SinkError(e.to_string())),
            MonotonicClock::new(),
            TickTiming {
                period_ns: 2_000_000,
                spin_ns: 0,
            },
        );
        match r {
            Err(SpawnError::Sink(SinkError(m))) => assert!(m.contains("only one process"), "{m}"),
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("a second command publisher was allowed"),
        }
    });
}
