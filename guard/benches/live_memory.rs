//! The guard's resident memory over 100,000 cycles (issue 5, part 9; goal: at most 50 MB, no
//! growth).
//!
//! Resident set size from `/proc/self/statm` (resident pages times the page size), read after
//! set-up, after 1,000 cycles (everything allocated once is allocated by then), and every
//! 10,000 cycles up to 100,000. Two stacks:
//!
//! - `in-process`: `GuardCore` with the bundled MLP in-process, on a simulated clock advanced
//!   40 ms per cycle (deterministic; the pre-compensator ticked synchronously 20 times per
//!   cycle into a counting sink, as a simulation drives it);
//! - `live`: the live stack of `guard run` without the plant: `GuardCore` with
//!   `guard::live::IpcPolicy` to a policy in a separate process (this binary re-executed, see
//!   `live_ipc.rs`), a pre-compensator thread publishing on the command service, telemetry
//!   published every cycle, and the flight recorder writing every cycle (to a temporary file).
//!   Cycles run back to back on the monotonic clock (no 40 ms wait), so 100,000 cycles take
//!   seconds instead of an hour.
//!
//! "No growth" is judged from 10,000 cycles on (after the recorder's and the allocator's
//! buffers have settled): the bench prints the change and flags growth above 1 MB.
//!
//! `cargo bench -p guard --bench live_memory`

mod common;

use std::io::Read;
use std::process::{Child, Command, Stdio};

use guard::clock::{Clock, MonotonicClock, SimClock};
use guard::core::{GuardConfig, GuardCore};
use guard::live::{IpcCommandSink, IpcPolicy};
use guard::mlp_policy::MlpPolicy;
use guard::precompensator::{self, SinkError, TickTiming};
use guard::recorder::{CycleRecord, RecordHeader, Recorder};
use ipc_schema::transport::{DomainNode, Wake};
use ipc_schema::{ActuatorCommand, Domain, VehicleState};
use plant::track::Track;

const SERVE_ENV: &str = "DG_LIVE_MEMORY_SERVE";
const CYCLES: u64 = 100_000;
const EVERY: u64 = 10_000;

/// Resident set size: `/proc/self/statm`'s resident pages times the page size (4 KiB on the
/// Linux targets this runs on; the first report cross-checks it against `VmRSS`).
fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let resident: u64 = statm
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .expect("statm resident field");
    resident * 4096
}

/// `VmRSS` from `/proc/self/status`, bytes.
fn vm_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn mb(b: u64) -> f64 {
    b as f64 / (1024.0 * 1024.0)
}

fn serve(domain: &str) {
    let domain = Domain::new(domain).expect("domain");
    common::serve_policy(&domain, Wake::BusyPoll);
}

struct Server(Child);

impl Server {
    fn start(domain: &Domain) -> Self {
        let mut child = Command::new(std::env::current_exe().expect("own path"))
            .env(SERVE_ENV, domain.as_str())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the policy process");
        let mut buf = [0u8; 6];
        child
            .stdout
            .take()
            .expect("stdout")
            .read_exact(&mut buf)
            .expect("policy process did not start");
        Self(child)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        drop(self.0.stdin.take());
        let _ = self.0.wait();
    }
}

struct Drive {
    track: Track,
    s_m: f64,
    i: u64,
}

impl Drive {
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

fn config() -> GuardConfig {
    GuardConfig {
        horizon: 20,
        t_a_s: 0.02,
        query_deadline_s: 0.5,
        cycle_deadline_s: 1.0,
        stale_state_s: 1.0,
        buffer_history_s: 3.0,
        ..GuardConfig::default()
    }
}

struct Trace {
    label: &'static str,
    points: Vec<(u64, u64)>,
    fallback_cycles: u64,
}

impl Trace {
    fn print(&self) {
        println!("{}:", self.label);
        for (c, b) in &self.points {
            println!("  after {c:>7} cycles  RSS {:7.2} MB", mb(*b));
        }
        let at = |c: u64| self.points.iter().find(|p| p.0 == c).map(|p| p.1);
        let peak = self.points.iter().map(|p| p.1).max().unwrap_or(0);
        if let (Some(a), Some(b)) = (at(EVERY), at(CYCLES)) {
            let growth = b as i64 - a as i64;
            println!(
                "  peak {:.2} MB; {}..{} cycles: {:+.3} MB{}; cycles that fell back: {}",
                mb(peak),
                EVERY,
                CYCLES,
                growth as f64 / (1024.0 * 1024.0),
                if growth > 1024 * 1024 { "  GROWTH" } else { "" },
                self.fallback_cycles
            );
        }
    }
}

fn in_process() -> Trace {
    let mut points = vec![(0, rss_bytes())];
    let clock = SimClock::new(1_000_000_000);
    let mut core = GuardCore::new(
        config(),
        Box::new(MlpPolicy::new("mlp", common::driving_policy())),
        None,
    )
    .expect("core");
    let mut sent = 0u64;
    let mut pre = core.precompensator(|_c: &ActuatorCommand| Ok::<(), SinkError>(()));
    let mut drive = Drive {
        track: Track::builtin("handling_track").expect("track"),
        s_m: 0.0,
        i: 0,
    };
    let mut fallbacks = 0;
    for c in 1..=CYCLES {
        let s = drive.next(clock.now_ns());
        let r = core.cycle(&s, &clock);
        fallbacks += u64::from(r.fault.is_some());
        for _ in 0..20 {
            if pre.tick(clock.now_ns()).is_some() {
                sent += 1;
            }
            clock.advance_ns(2_000_000);
        }
        if c == 1_000 || c % EVERY == 0 {
            points.push((c, rss_bytes()));
        }
    }
    assert!(sent > 0);
    Trace {
        label: "in-process (GuardCore + MLP, simulated clock, pre-compensator ticked in step)",
        points,
        fallback_cycles: fallbacks,
    }
}

fn live() -> Trace {
    let domain = Domain::unique("bench-mem");
    let dir = std::env::temp_dir().join(format!("dg-live-memory-{}", std::process::id()));
    let trace = {
        let _server = Server::start(&domain);
        let mut points = vec![(0, rss_bytes())];
        let clock = MonotonicClock::new();
        let primary = IpcPolicy::connect(&domain, "mlp", Wake::BusyPoll).expect("client");
        let mut core = GuardCore::new(config(), Box::new(primary), None).expect("core");
        let d = domain.clone();
        let pre = precompensator::spawn_with(
            core.shared_plan(),
            core.config().envelope_limits(),
            move || IpcCommandSink::open(&d).map_err(|e| SinkError(e.to_string())),
            clock,
            TickTiming {
                period_ns: 2_000_000,
                spin_ns: 0,
            },
        )
        .expect("pre-compensator");
        let node = DomainNode::new(&domain, "bench-guard").expect("node");
        let telemetry = node.telemetry_publisher().expect("telemetry");
        let mut recorder = Recorder::create(
            &dir.join("run.dgrec"),
            &RecordHeader::new(domain.as_str(), String::new()),
        )
        .expect("recorder");
        let mut drive = Drive {
            track: Track::builtin("handling_track").expect("track"),
            s_m: 0.0,
            i: 0,
        };
        let mut fallbacks = 0;
        for c in 1..=CYCLES {
            let s = drive.next(clock.now_ns());
            let r = core.cycle(&s, &clock);
            fallbacks += u64::from(r.fault.is_some());
            telemetry.publish(&r.telemetry).expect("telemetry");
            let t = &r.telemetry;
            recorder
                .write(&CycleRecord {
                    cycle_id: t.cycle_id,
                    t_ns: clock.now_ns(),
                    state_stamp_ns: s.stamp_ns,
                    state_seq: s.seq,
                    x_m: s.x_m,
                    y_m: s.y_m,
                    yaw_rad: s.yaw_rad,
                    speed_mps: s.speed_mps,
                    steering_actual_rad: s.steering_actual_rad,
                    state_flags: s.flags,
                    mode: r.mode,
                    active_policy: t.active_policy_name(),
                    primary_policy: "mlp".into(),
                    tc_measured_s: r.tc_measured_s,
                    tc_estimate_s: t.tc_estimate_s,
                    td_estimate_s: t.td_estimate_s,
                    qp_ran: r.qp.is_some(),
                    qp_status: t.qp_status,
                    qp_iterations: t.qp_iterations,
                    qp_solve_time_s: t.qp_solve_time_s,
                    plan_steering_rad: r.first_command.map_or(f64::NAN, |c| c.steering_rad),
                    plan_accel_mps2: r.first_command.map_or(f64::NAN, |c| c.accel_mps2),
                    late: r.late,
                    late_plans: t.late_plans,
                    clamped_commands: t.clamped_commands,
                    fallback_count: t.fallback_count,
                    pre_ticks: 0,
                    pre_commands_sent: 0,
                    pre_missed_ticks: 0,
                    pre_minimum_risk_ticks: 0,
                    pre_sink_errors: 0,
                    fault: r.fault.as_ref().map(|f| f.to_string()),
                    transition: r.transition.as_ref().map(|t| t.to_string()),
                    event: None,
                })
                .expect("record");
            if c == 1_000 || c % EVERY == 0 {
                points.push((c, rss_bytes()));
            }
        }
        let st = pre.stop();
        println!(
            "(live: {} pre-compensator ticks, {} commands published, {} recorded cycles)",
            st.ticks,
            st.commands_sent,
            recorder.records()
        );
        Trace {
            label:
                "live (IpcPolicy to a policy process, pre-compensator thread, telemetry, recorder)",
            points,
            fallback_cycles: fallbacks,
        }
    };
    guard::live::release_domain(&domain);
    let _ = domain.remove_resources();
    let _ = std::fs::remove_dir_all(&dir);
    trace
}

fn main() {
    if let Ok(d) = std::env::var(SERVE_ENV) {
        serve(&d);
        return;
    }
    println!("guard resident memory, {CYCLES} cycles, N = 20");
    println!(
        "(statm x 4 KiB = {:.2} MB, VmRSS = {:.2} MB at start)",
        mb(rss_bytes()),
        vm_rss_bytes().map_or(f64::NAN, mb)
    );
    in_process().print();
    live().print();
}
