//! A guard cycle with its rollouts over IPC to a live policy process (issue 5, part 9; goal:
//! median <= 250 us), next to the same cycle with the policy in-process.
//!
//! The bench re-executes itself as the policy process (environment `DG_LIVE_BENCH_SERVE`): a
//! separate process that serves the bundled `policy_example` MLP on `policy/mlp` through
//! `ipc_schema::transport::PolicyServer`, the same server path the `policy_example` binary
//! uses. The guard side is the live stack: `GuardCore` with `guard::live::IpcPolicy`, the
//! monotonic clock, and a pre-compensator thread publishing to the plant's command service
//! (nobody subscribes; publishing still happens) at 500 Hz.
//!
//! Per case: 500 warm-up cycles, then 5,000 timed cycles back to back; median, p99 and max of
//! `GuardCore::cycle`, the number of cycles that fell back (must be 0 for the figure to mean a
//! full Plan-B cycle), and one query's round trip. Server wake-up: `busy` (the policy process
//! spins on its port) and `event` (it sleeps on an iceoryx2 event).
//!
//! `cargo bench -p guard --bench live_ipc`

mod common;

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::Instant;

use guard::clock::{secs_to_ns, Clock, MonotonicClock};
use guard::core::{GuardConfig, GuardCore};
use guard::live::{IpcCommandSink, IpcPolicy};
use guard::mlp_policy::MlpPolicy;
use guard::policy::Policy;
use guard::precompensator::{self, SinkError, TickTiming};
use ipc_schema::transport::Wake;
use ipc_schema::{Domain, GuardMode, VehicleState};
use plant::track::Track;

const SERVE_ENV: &str = "DG_LIVE_BENCH_SERVE";
const WARM_UP: usize = 500;
const SAMPLES: usize = 5_000;

/// The child: serve the MLP until stdin closes (the parent exited or is done).
fn serve(spec: &str) {
    let (domain, wake) = spec.split_once(',').expect("domain,wake");
    let domain = Domain::new(domain).expect("domain");
    let wake: Wake = wake.parse().expect("wake");
    common::serve_policy(&domain, wake);
}

struct Server {
    child: Child,
}

impl Server {
    fn start(domain: &Domain, wake: Wake) -> Self {
        let mut child = Command::new(std::env::current_exe().expect("own path"))
            .env(SERVE_ENV, format!("{domain},{wake}"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the policy process");
        let mut out = child.stdout.take().expect("stdout");
        let mut buf = [0u8; 6];
        out.read_exact(&mut buf)
            .expect("policy process did not start");
        assert_eq!(&buf, b"ready\n");
        Self { child }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        drop(self.child.stdin.take());
        let _ = self.child.wait();
    }
}

/// A car driving along the track centre with a lateral wobble, stamped `now`.
struct Drive {
    track: Track,
    s_m: f64,
    i: u64,
}

impl Drive {
    fn new() -> Self {
        Self {
            track: Track::builtin("handling_track").expect("bundled track"),
            s_m: 0.0,
            i: 0,
        }
    }

    fn next(&mut self, now_ns: u64) -> VehicleState {
        self.i += 1;
        self.s_m = self.track.wrap_s(self.s_m + 15.0 * 0.04);
        let (x, y, yaw) = self.track.point_at(self.s_m);
        let off = 0.4 * (self.i as f64 * 0.05).sin();
        VehicleState {
            stamp_ns: now_ns,
            seq: self.i,
            x_m: x - off * yaw.sin(),
            y_m: y + off * yaw.cos(),
            yaw_rad: yaw + 0.03 * (self.i as f64 * 0.07).cos(),
            speed_mps: 15.0,
            steering_actual_rad: 0.05 * (self.i as f64 * 0.05).cos(),
            ..Default::default()
        }
    }
}

fn config(n: usize) -> GuardConfig {
    GuardConfig {
        horizon: n,
        delay: "influence".into(),
        t_a_s: 0.02,
        // Generous deadlines: the figure is the cost of full Plan-B cycles; on a shared machine
        // a preempted cycle would otherwise fall back (and be cheaper). Fallbacks are counted.
        query_deadline_s: 0.5,
        cycle_deadline_s: 1.0,
        stale_state_s: 1.0,
        buffer_history_s: 3.0,
        ..GuardConfig::default()
    }
}

struct Figures {
    median_us: f64,
    p99_us: f64,
    max_us: f64,
    fallback_cycles: usize,
}

fn figures(mut ns: Vec<u64>, fallback_cycles: usize) -> Figures {
    ns.sort_unstable();
    let at = |q: f64| ns[((ns.len() as f64 - 1.0) * q).round() as usize] as f64 * 1e-3;
    Figures {
        median_us: at(0.5),
        p99_us: at(0.99),
        max_us: *ns.last().expect("samples") as f64 * 1e-3,
        fallback_cycles,
    }
}

fn time_cycles(core: &mut GuardCore, clock: &MonotonicClock) -> Figures {
    let mut drive = Drive::new();
    let mut samples = Vec::with_capacity(SAMPLES);
    let mut fallbacks = 0;
    for i in 0..WARM_UP + SAMPLES {
        let s = drive.next(clock.now_ns());
        let t = Instant::now();
        let r = core.cycle(&s, clock);
        let dt = t.elapsed().as_nanos() as u64;
        if i >= WARM_UP {
            samples.push(dt);
            fallbacks += usize::from(r.mode != GuardMode::Primary || r.fault.is_some());
        }
    }
    figures(samples, fallbacks)
}

fn time_queries(p: &mut dyn Policy, clock: &MonotonicClock) -> Figures {
    let mut drive = Drive::new();
    let mut samples = Vec::with_capacity(SAMPLES);
    let mut faults = 0;
    for i in 0..WARM_UP + SAMPLES {
        let s = drive.next(clock.now_ns());
        let t = Instant::now();
        let r = p.query(i as u64, &s, clock.now_ns() + secs_to_ns(0.5), clock);
        let dt = t.elapsed().as_nanos() as u64;
        if i >= WARM_UP {
            samples.push(dt);
            faults += usize::from(r.is_err());
        }
    }
    figures(samples, faults)
}

fn print(label: &str, f: &Figures) {
    println!(
        "{label:<44} median {:8.1} us   p99 {:8.1} us   max {:9.1} us   fallbacks/faults {}",
        f.median_us, f.p99_us, f.max_us, f.fallback_cycles
    );
}

fn main() {
    if let Ok(spec) = std::env::var(SERVE_ENV) {
        serve(&spec);
        return;
    }
    let clock = MonotonicClock::new();
    println!(
        "live IPC cycle ({SAMPLES} cycles after {WARM_UP} warm-up; policy in a separate process)"
    );
    for wake in [Wake::BusyPoll, Wake::Event] {
        let domain = Domain::unique("bench-ipc");
        {
            let _server = Server::start(&domain, wake);
            let d = domain.clone();
            let mut q = IpcPolicy::connect(&domain, "mlp", Wake::BusyPoll).expect("client");
            print(
                &format!("query round trip (server wake {wake})"),
                &time_queries(&mut q, &clock),
            );
            for n in [8, 20] {
                let primary = IpcPolicy::connect(&domain, "mlp", Wake::BusyPoll).expect("client");
                let mut core = GuardCore::new(config(n), Box::new(primary), None).expect("core");
                let d2 = d.clone();
                let pre = precompensator::spawn_with(
                    core.shared_plan(),
                    core.config().envelope_limits(),
                    move || IpcCommandSink::open(&d2).map_err(|e| SinkError(e.to_string())),
                    clock,
                    TickTiming {
                        period_ns: 2_000_000,
                        spin_ns: 0,
                    },
                )
                .expect("pre-compensator");
                let f = time_cycles(&mut core, &clock);
                let st = pre.stop();
                print(&format!("cycle N={n}, IPC (server wake {wake})"), &f);
                println!(
                    "{:<44} pre-compensator ticks {} sent {} send errors {}",
                    "", st.ticks, st.commands_sent, st.sink_errors
                );
            }
        }
        guard::live::release_domain(&domain);
        let _ = domain.remove_resources();
    }
    for n in [8, 20] {
        let mut core = GuardCore::new(
            config(n),
            Box::new(MlpPolicy::new("mlp", common::driving_policy())),
            None,
        )
        .expect("core");
        print(
            &format!("cycle N={n}, in-process MLP (reference)"),
            &time_cycles(&mut core, &clock),
        );
    }
}
