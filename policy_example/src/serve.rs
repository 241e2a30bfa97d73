//! The policy's request-response service: a query carries a state, the answer is an action.
//!
//! The answer is a pure function of the query's state ([`answer`]; the contract in
//! [`crate::policy`]), except where a fault is injected on purpose ([`crate::fault`]). A state
//! with a non-finite field, or one the policy computes a non-finite action for, is answered
//! with status `CannotAct` and zeros, never with NaN.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use ipc_schema::transport::{PolicyServer, TransportError};
use ipc_schema::{PolicyAction, PolicyQuery, PolicyStatus};

use crate::fault::{FaultInjector, FaultMode};
use crate::policy::DrivingPolicy;

/// The answer to one query.
pub fn answer(policy: &DrivingPolicy, q: &PolicyQuery) -> PolicyAction {
    match policy.act_checked(&q.state) {
        Some(a) => PolicyAction {
            query_id: q.query_id,
            steering_rad: a.steering_rad,
            accel_mps2: a.accel_mps2,
            status: PolicyStatus::Ok as u32,
            _pad: 0,
        },
        None => PolicyAction {
            query_id: q.query_id,
            steering_rad: 0.0,
            accel_mps2: 0.0,
            status: PolicyStatus::CannotAct as u32,
            _pad: 0,
        },
    }
}

/// Why [`serve`] returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ServeExit {
    /// The stop flag was set (SIGINT/SIGTERM).
    Stopped { answered: u64 },
    /// An injected crash is due: the caller exits the process at once, without cleaning up.
    Crash { answered: u64 },
}

/// Serves `policy` until `stop` is set or an injected crash is due.
///
/// `elapsed_s` is the server's clock (seconds since it started), `sleep_s` how it waits out an
/// injected latency; both are passed in so tests can drive them. While hung (an injected
/// hang) the server reads nothing more, as a hung process would: queries stay in the
/// service's queue (safe overflow replaces the oldest), each client times out against a live
/// server, and the process stays alive and silent however long the hang lasts. (Taking the
/// queries and holding them unanswered instead would exhaust the server's borrow limit and end
/// in a transport error: a crash, not a hang.) The query being answered when the hang began is
/// held, never answered and never dropped (dropping it would tell its client that no answer
/// will come, which is what a dead server does).
pub fn serve(
    server: &PolicyServer,
    policy: &DrivingPolicy,
    faults: &mut FaultInjector,
    elapsed_s: impl Fn() -> f64,
    mut sleep_s: impl FnMut(f64),
    stop: &AtomicBool,
    poll: Duration,
) -> Result<ServeExit, TransportError> {
    let mut answered = 0u64;
    let mut held = None;
    loop {
        if stop.load(Ordering::Relaxed) {
            drop(held);
            return Ok(ServeExit::Stopped { answered });
        }
        match faults.mode_at(elapsed_s()) {
            FaultMode::Crash => return Ok(ServeExit::Crash { answered }),
            FaultMode::Hang => {
                sleep_s(poll.as_secs_f64());
                continue;
            }
            _ => {}
        }
        if !server.wait(poll)? {
            continue;
        }
        while let Some(pending) = server.receive()? {
            let mode = faults.mode_at(elapsed_s());
            match mode {
                FaultMode::Crash => return Ok(ServeExit::Crash { answered }),
                FaultMode::Hang => {
                    held = Some(pending);
                    break;
                }
                _ => {}
            }
            let extra_s = faults.next_extra_latency_s();
            if extra_s > 0.0 {
                sleep_s(extra_s);
            }
            let action = FaultInjector::corrupt(mode, answer(policy, pending.query()));
            pending.answer(action)?;
            answered += 1;
        }
    }
}

/// Sleeps `seconds` with better than scheduler precision: the OS sleep for all but the last
/// 200 us, then a spin.
pub fn precise_sleep(seconds: f64) {
    if !(seconds.is_finite() && seconds > 0.0) {
        return;
    }
    let start = std::time::Instant::now();
    let total = Duration::from_secs_f64(seconds);
    let spin = Duration::from_micros(200);
    if total > spin {
        std::thread::sleep(total - spin);
    }
    while start.elapsed() < total {
        std::hint::spin_loop();
    }
}
