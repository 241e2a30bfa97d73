//! The core's [`Policy`] over IPC: each query is a `PolicyQuery` request to the process that
//! serves `policy/<name>`, answered by a `PolicyAction`.
//!
//! - **Per-query deadline.** The wait ends at the deadline the core passes in (on its clock);
//!   an answer after it is a [`PolicyFault::Timeout`].
//! - **Dead process.** A policy process that died is found by the transport (`Node::list` shows
//!   it `Dead` after a timeout, or the server is simply gone) and reported as
//!   [`PolicyFault::Dead`]; its stale resources are cleaned up, so a restarted process can serve
//!   the name again.
//! - **Status.** `CannotAct` maps to [`PolicyFault::CannotAct`]; `Error` or an unknown status to
//!   [`PolicyFault::Invalid`]. The values themselves are validated by the core.
//!
//! The client port lives in the thread's port registry ([`super::ports`]), so this adapter is
//! `Send` as the trait requires.

use std::time::Duration;

use ipc_schema::transport::{QueryError, TransportError, Wake};
use ipc_schema::{Domain, PolicyQuery, PolicyStatus, VehicleState};

use super::ports;
use crate::clock::Clock;
use crate::policy::{Policy, PolicyAnswer, PolicyFault};

/// A policy served by another process. See the module docs.
#[derive(Debug)]
pub struct IpcPolicy {
    name: String,
    domain: Domain,
    wake: Wake,
    key: u64,
    next_query_id: u64,
}

impl IpcPolicy {
    /// Opens a client of `policy/<name>` in `domain` on the calling thread. The policy need not
    /// be running yet: queries fail with [`PolicyFault::Dead`] until it is.
    pub fn connect(domain: &Domain, name: &str, wake: Wake) -> Result<Self, TransportError> {
        let key = ports::next_key();
        ports::open_policy_client(key, domain, name, wake)?;
        Ok(Self {
            name: name.to_owned(),
            domain: domain.clone(),
            wake,
            key,
            // Query ids are unique per client; start high so they are easy to tell from cycle ids.
            next_query_id: key << 32,
        })
    }

    fn ask(
        &mut self,
        q: &PolicyQuery,
        timeout: Duration,
    ) -> Result<ipc_schema::PolicyAction, QueryError> {
        if let Some(r) = ports::with_policy_client(self.key, |c| c.query(q, timeout)) {
            return r;
        }
        // Moved to another thread: open a client here.
        ports::open_policy_client(self.key, &self.domain, &self.name, self.wake)
            .map_err(|e| QueryError::Ipc(e.to_string()))?;
        ports::with_policy_client(self.key, |c| c.query(q, timeout))
            .unwrap_or_else(|| Err(QueryError::Ipc("policy client vanished".into())))
    }
}

impl Drop for IpcPolicy {
    fn drop(&mut self) {
        ports::close_policy_client(self.key);
    }
}

impl Policy for IpcPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn query(
        &mut self,
        cycle_id: u64,
        state: &VehicleState,
        deadline_ns: u64,
        clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault> {
        let now = clock.now_ns();
        if now >= deadline_ns {
            return Err(PolicyFault::Timeout);
        }
        self.next_query_id = self.next_query_id.wrapping_add(1);
        let q = PolicyQuery {
            query_id: self.next_query_id,
            cycle_id,
            state: *state,
        };
        let answer = self.ask(&q, Duration::from_nanos(deadline_ns - now));
        match answer {
            Ok(a) => match a.status {
                s if s == PolicyStatus::Ok as u32 => Ok(PolicyAnswer {
                    steering_rad: a.steering_rad,
                    accel_mps2: a.accel_mps2,
                }),
                s if s == PolicyStatus::CannotAct as u32 => Err(PolicyFault::CannotAct),
                s if s == PolicyStatus::Error as u32 => Err(PolicyFault::Invalid(
                    "the policy reported an internal error".into(),
                )),
                s => Err(PolicyFault::Invalid(format!("unknown policy status {s}"))),
            },
            Err(QueryError::Timeout { .. }) => Err(PolicyFault::Timeout),
            Err(QueryError::NoServer { .. }) => Err(PolicyFault::Dead),
            Err(e @ QueryError::WrongQueryId { .. }) => Err(PolicyFault::Invalid(e.to_string())),
            Err(QueryError::Ipc(reason)) => {
                tracing::warn!(policy = %self.name, %reason, "policy transport failed");
                Err(PolicyFault::Dead)
            }
        }
    }
}
