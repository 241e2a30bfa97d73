//! A query round trip to the real `policy_example serve` process over iceoryx2 (goal: median
//! <= 20 us), busy-polling on both sides, and with event wake-ups for comparison.
//!
//! `cargo bench -p policy_example --bench ipc_round_trip`

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use ipc_schema::transport::{DomainNode, Wake};
use ipc_schema::{Domain, PolicyQuery, VehicleState};

/// The served process; killed and its domain removed on drop.
struct Server {
    child: Child,
    domain: Domain,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = self.domain.remove_resources();
    }
}

fn start(domain: &Domain, wake: &str) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_policy_example"))
        .args([
            "serve",
            "--name",
            "bench",
            "--track",
            "berlin_2018",
            "--weights",
            "mlp",
        ])
        .args(["--domain", domain.as_str(), "--wake", wake])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting policy_example serve");
    let stdout = child.stdout.take().expect("piped stdout");
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .expect("reading READY");
    assert!(line.starts_with("READY"), "unexpected first line {line:?}");
    Server {
        child,
        domain: domain.clone(),
    }
}

fn bench_wake(c: &mut Criterion, label: &str, wake: Wake, wake_arg: &str) {
    let domain = Domain::unique("pe-bench");
    let _server = start(&domain, wake_arg);
    let node = DomainNode::new(&domain, "bench-client").expect("client node");
    let mut client = node.policy_client("bench", wake).expect("client");
    let state = VehicleState {
        x_m: 216.5,
        y_m: 5.7,
        yaw_rad: 0.83,
        speed_mps: 30.0,
        ..Default::default()
    };
    let mut id = 0u64;
    c.bench_function(label, |b| {
        b.iter(|| {
            id += 1;
            let q = PolicyQuery {
                query_id: id,
                cycle_id: id,
                state,
            };
            client
                .query(&q, Duration::from_secs(1))
                .expect("answer within 1 s")
        })
    });
}

fn bench(c: &mut Criterion) {
    bench_wake(c, "ipc_round_trip_busy", Wake::BusyPoll, "busy");
    bench_wake(c, "ipc_round_trip_event", Wake::Event, "event");
}

criterion_group!(benches, bench);
criterion_main!(benches);
