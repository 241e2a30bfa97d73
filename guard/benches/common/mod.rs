//! Shared by the live benches: the policy they drive, and the child process that serves it.

use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use ipc_schema::transport::{DomainNode, Wake};
use ipc_schema::{Domain, PolicyAction};
use plant::track::Track;
use policy_example::{DrivingPolicy, PolicyConfig};

/// The bundled MLP on the handling track.
pub fn driving_policy() -> DrivingPolicy {
    let track = Track::builtin("handling_track").expect("bundled track");
    let cfg = PolicyConfig::builtin("mlp").expect("bundled policy config");
    DrivingPolicy::builtin("mlp", track, cfg).expect("bundled weights")
}

/// The child: serve the MLP as `mlp` in `domain` until stdin closes (the parent exited or is
/// done). Prints `ready` once the server exists.
pub fn serve_policy(domain: &Domain, wake: Wake) {
    let policy = driving_policy();
    let node = DomainNode::new(domain, "bench-policy").expect("node");
    let server = node.policy_server("mlp", wake).expect("server");
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    std::thread::spawn(move || {
        let _ = std::io::stdin().read_to_end(&mut Vec::new());
        s.store(true, Ordering::SeqCst);
    });
    println!("ready");
    server
        .run(&stop, Duration::from_millis(50), |q| {
            let a = policy.act(&q.state);
            PolicyAction {
                steering_rad: a.steering_rad,
                accel_mps2: a.accel_mps2,
                ..Default::default()
            }
        })
        .expect("serve");
}
