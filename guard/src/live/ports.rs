//! A per-thread home for iceoryx2 ports.
//!
//! iceoryx2's `ipc::Service` ports share their state through `Rc`, so they are neither `Send`
//! nor `Sync`. The core's [`crate::policy::Policy`] and the pre-compensator's
//! [`crate::precompensator::CommandSink`] must be `Send` (the simulation moves cores between
//! threads). The adapters in this module's siblings therefore do not own their ports: they own a
//! key, and the port lives in a registry local to the thread that created it. An adapter used on
//! a thread that has no port under its key (it was moved) opens a new one there; its `Drop`
//! removes the port of the thread it is dropped on. No `unsafe` is needed and a port never
//! crosses a thread.
//!
//! Each thread also gets one iceoryx2 node per domain, created on first use.

use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};

use ipc_schema::transport::{CommandPublisher, DomainNode, PolicyClient, TransportError, Wake};
use ipc_schema::Domain;

/// A key unique in the process.
pub(crate) fn next_key() -> u64 {
    static NEXT: AtomicU64 = AtomicU64::new(1);
    NEXT.fetch_add(1, Ordering::Relaxed)
}

#[derive(Default)]
struct ThreadPorts {
    // Declared before `nodes`: fields drop in order, and ports go before their node.
    policy_clients: HashMap<u64, (Domain, PolicyClient)>,
    command_publishers: HashMap<u64, (Domain, CommandPublisher)>,
    nodes: Vec<(Domain, DomainNode)>,
}

impl ThreadPorts {
    fn node(&mut self, domain: &Domain) -> Result<&DomainNode, TransportError> {
        if let Some(i) = self.nodes.iter().position(|(d, _)| d == domain) {
            return Ok(&self.nodes[i].1);
        }
        let thread = std::thread::current();
        // Node names are for `Node::list` and debugging only.
        let name = format!("guard-{}", thread.name().unwrap_or("thread"));
        let node = DomainNode::new(domain, &name)?;
        self.nodes.push((domain.clone(), node));
        Ok(&self.nodes.last().expect("just pushed").1)
    }
}

thread_local! {
    static PORTS: RefCell<ThreadPorts> = RefCell::new(ThreadPorts::default());
}

/// This thread's node of `domain` (created on first use), for ports the registry does not keep.
pub(crate) fn with_node<R>(
    domain: &Domain,
    f: impl FnOnce(&DomainNode) -> Result<R, TransportError>,
) -> Result<R, TransportError> {
    PORTS.with(|p| {
        let mut p = p.borrow_mut();
        let node = p.node(domain)?;
        f(node)
    })
}

/// Opens a policy client under `key` on this thread (replacing any).
pub(crate) fn open_policy_client(
    key: u64,
    domain: &Domain,
    policy: &str,
    wake: Wake,
) -> Result<(), TransportError> {
    PORTS.with(|p| {
        let mut p = p.borrow_mut();
        let client = p.node(domain)?.policy_client(policy, wake)?;
        p.policy_clients.insert(key, (domain.clone(), client));
        Ok(())
    })
}

/// Runs `f` on this thread's policy client under `key`; `None` if there is none.
pub(crate) fn with_policy_client<R>(key: u64, f: impl FnOnce(&mut PolicyClient) -> R) -> Option<R> {
    PORTS.with(|p| {
        p.borrow_mut()
            .policy_clients
            .get_mut(&key)
            .map(|(_, c)| f(c))
    })
}

pub(crate) fn close_policy_client(key: u64) {
    // `try_with`: the registry may already be gone when a thread is exiting.
    let _ = PORTS.try_with(|p| {
        if let Ok(mut p) = p.try_borrow_mut() {
            p.policy_clients.remove(&key);
        }
    });
}

/// Opens the (exclusive) command publisher under `key` on this thread.
pub(crate) fn open_command_publisher(key: u64, domain: &Domain) -> Result<(), TransportError> {
    PORTS.with(|p| {
        let mut p = p.borrow_mut();
        let publisher = p.node(domain)?.command_publisher()?;
        p.command_publishers
            .insert(key, (domain.clone(), publisher));
        Ok(())
    })
}

pub(crate) fn with_command_publisher<R>(
    key: u64,
    f: impl FnOnce(&CommandPublisher) -> R,
) -> Option<R> {
    PORTS.with(|p| p.borrow().command_publishers.get(&key).map(|(_, c)| f(c)))
}

pub(crate) fn close_command_publisher(key: u64) {
    let _ = PORTS.try_with(|p| {
        if let Ok(mut p) = p.try_borrow_mut() {
            p.command_publishers.remove(&key);
        }
    });
}

/// Drops every port and the node this thread keeps for `domain`. Adapters whose port is gone
/// report a dead policy or a refused send from then on. Call it when done with a domain: the
/// main thread's thread-locals are not dropped at process exit, so without this its node
/// would outlive the run (and keep the domain's files from being removed).
pub fn release_domain(domain: &Domain) {
    let _ = PORTS.try_with(|p| {
        if let Ok(mut p) = p.try_borrow_mut() {
            p.policy_clients.retain(|_, (d, _)| d != domain);
            p.command_publishers.retain(|_, (d, _)| d != domain);
            p.nodes.retain(|(d, _)| d != domain);
        }
    });
}
