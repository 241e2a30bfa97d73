//! State publish-to-receive latency over iceoryx2, through the `transport` wrappers the
//! processes use (`StatePublisher` / `StateSubscriber`, 80-byte `VehicleState`).
//!
//! Three measurements, each printed as median / p90 / p99 / p99.9 / max:
//!
//! 1. **one-way, two threads, busy-poll**: the publisher writes `Instant`-based nanoseconds
//!    into `stamp_ns`; the receiving thread spins on `latest()` and subtracts from its own
//!    reading of the same monotonic clock. The next sample is sent only after the receiver
//!    has taken the previous one (the subscriber keeps only the latest).
//! 2. **one-way, two processes, busy-poll**: ping-pong between this process and a child (this
//!    binary re-executed): each ping is echoed back on a second domain's state service; the
//!    one-way figure is half the round trip.
//! 3. **one-way, two threads, event wake-up**: as 1, but the receiver sleeps in a WaitSet
//!    (`Wake::Event`) instead of spinning.
//!
//! Run: `cargo bench -p ipc_schema --bench state_latency` (options: `--samples N`).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ipc_schema::transport::{DomainNode, Wake};
use ipc_schema::{Domain, VehicleState};

const WARMUP: usize = 10_000;

struct Stats {
    median_us: f64,
    p90_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
    n: usize,
}

fn stats(mut ns: Vec<u64>) -> Stats {
    ns.sort_unstable();
    let q = |p: f64| ns[((ns.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
    Stats {
        median_us: q(0.5),
        p90_us: q(0.9),
        p99_us: q(0.99),
        p999_us: q(0.999),
        max_us: *ns.last().unwrap() as f64 / 1e3,
        n: ns.len(),
    }
}

fn print(label: &str, s: &Stats) {
    println!(
        "{label:<44} n={:<7} median {:>7.2} us  p90 {:>7.2} us  p99 {:>7.2} us  p99.9 {:>8.2} us  max {:>9.2} us",
        s.n, s.median_us, s.p90_us, s.p99_us, s.p999_us, s.max_us
    );
}

struct Cleanup(Vec<Domain>);
impl Drop for Cleanup {
    fn drop(&mut self) {
        for d in &self.0 {
            let _ = d.remove_resources();
        }
    }
}

fn state(seq: u64, stamp_ns: u64) -> VehicleState {
    VehicleState {
        seq,
        stamp_ns,
        ..Default::default()
    }
}

/// Measurements 1 and 3.
fn two_threads(wake: Wake, samples: usize) -> Stats {
    let d = Domain::unique("bench-thr");
    let _c = Cleanup(vec![d.clone()]);
    let base = Instant::now();
    let taken = Arc::new(AtomicU64::new(0));
    let ready = Arc::new(AtomicBool::new(false));
    let total = WARMUP + samples;

    let (d2, taken2, ready2) = (d.clone(), taken.clone(), ready.clone());
    let receiver = std::thread::spawn(move || {
        let node = DomainNode::new(&d2, "rx").unwrap();
        let sub = node.state_subscriber(wake).unwrap();
        ready2.store(true, Ordering::SeqCst);
        let mut lat = Vec::with_capacity(total);
        while lat.len() < total {
            let s = match wake {
                Wake::BusyPoll => sub.latest().unwrap(),
                Wake::Event => sub.wait(Duration::from_millis(100)).unwrap(),
            };
            if let Some(s) = s {
                let now = base.elapsed().as_nanos() as u64;
                lat.push(now - s.stamp_ns);
                taken2.store(s.seq, Ordering::Release);
            }
        }
        lat
    });
    let node = DomainNode::new(&d, "tx").unwrap();
    let publisher = node.state_publisher().unwrap();
    while !ready.load(Ordering::SeqCst) {
        std::hint::spin_loop();
    }
    for seq in 1..=total as u64 {
        let stamp = base.elapsed().as_nanos() as u64;
        publisher.publish(&state(seq, stamp)).unwrap();
        while taken.load(Ordering::Acquire) < seq {
            std::hint::spin_loop();
        }
    }
    let lat = receiver.join().unwrap();
    stats(lat[WARMUP..].to_vec())
}

/// Measurement 2, parent side.
fn two_processes(samples: usize) -> Stats {
    let ping = Domain::unique("bench-ping");
    let pong = Domain::unique("bench-pong");
    let _c = Cleanup(vec![ping.clone(), pong.clone()]);
    let node_ping = DomainNode::new(&ping, "parent").unwrap();
    let node_pong = DomainNode::new(&pong, "parent").unwrap();
    let publisher = node_ping.state_publisher().unwrap();
    let sub = node_pong.state_subscriber(Wake::BusyPoll).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--child-echo", ping.as_str(), pong.as_str()])
        .spawn()
        .expect("spawning the echo process");

    // Handshake: ping seq 0 until the child echoes it.
    let start = Instant::now();
    'hello: loop {
        publisher.publish(&state(0, 0)).unwrap();
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(10) {
            if sub.latest().unwrap().is_some_and(|s| s.seq == 0) {
                break 'hello;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "echo process never answered"
        );
    }

    let total = WARMUP + samples;
    let mut rtt = Vec::with_capacity(total);
    for seq in 1..=total as u64 {
        let t0 = Instant::now();
        publisher.publish(&state(seq, 0)).unwrap();
        loop {
            if let Some(s) = sub.latest().unwrap() {
                if s.seq == seq {
                    break;
                }
            }
            std::hint::spin_loop();
        }
        rtt.push(t0.elapsed().as_nanos() as u64);
    }
    // u64::MAX tells the child to stop.
    publisher.publish(&state(u64::MAX, 0)).unwrap();
    let _ = child.wait();
    stats(rtt[WARMUP..].iter().map(|r| r / 2).collect())
}

/// Measurement 2, child side: echo every ping until told to stop.
fn child_echo(ping: &str, pong: &str) {
    let ping = Domain::new(ping).unwrap();
    let pong = Domain::new(pong).unwrap();
    let node_ping = DomainNode::new(&ping, "child").unwrap();
    let node_pong = DomainNode::new(&pong, "child").unwrap();
    let sub = node_ping.state_subscriber(Wake::BusyPoll).unwrap();
    let publisher = node_pong.state_publisher().unwrap();
    loop {
        if let Some(s) = sub.latest().unwrap() {
            if s.seq == u64::MAX {
                return;
            }
            publisher.publish(&s).unwrap();
        }
        std::hint::spin_loop();
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--child-echo") {
        child_echo(&args[i + 1], &args[i + 2]);
        return;
    }
    let samples = args
        .iter()
        .position(|a| a == "--samples")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(200_000usize);
    println!(
        "state publish-to-receive latency, VehicleState (80 B), {} cores, {samples} samples after {WARMUP} warm-up",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    print(
        "one-way, two threads, busy-poll",
        &two_threads(Wake::BusyPoll, samples),
    );
    print(
        "one-way (RTT/2), two processes, busy-poll",
        &two_processes(samples),
    );
    print(
        "one-way, two threads, event + WaitSet",
        &two_threads(Wake::Event, samples / 10),
    );
}
