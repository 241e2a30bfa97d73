//! Typed wrappers over iceoryx2 `ipc::Service`, so that no process repeats the iceoryx2 set-up.
//!
//! A [`DomainNode`] is one process's iceoryx2 node in one [`Domain`] (with that domain's
//! isolated configuration). It hands out the typed ports of every service in the contract:
//!
//! | port | service | notes |
//! | --- | --- | --- |
//! | [`StatePublisher`] / [`StateSubscriber`] | `plant/state` | subscriber buffer 1: latest value |
//! | [`CommandPublisher`] / [`CommandSubscriber`] | `plant/command` | `max_publishers(1)`: a second publisher is refused |
//! | [`TelemetryPublisher`] / [`TelemetrySubscriber`] | `guard/telemetry` | buffered, oldest dropped |
//! | [`PolicyServer`] / [`PolicyClient`] | `policy/<name>` | `max_servers(1)`, query with timeout |
//! | [`ControlServer`] / [`ControlClient`] | `guard/control` | `[u8]` slices, bincode via [`crate::control`] |
//!
//! Every side opens or creates a service with the *same* settings (they are set here and nowhere
//! else), so it does not matter which process starts first.
//!
//! # Wake-up strategy
//!
//! Each receiving port takes a [`Wake`]: [`Wake::BusyPoll`] spins on the port (lowest latency,
//! one core at 100 %), [`Wake::Event`] sleeps on an iceoryx2 event in a `WaitSet` (about 15 us
//! extra latency on the reference machine, no CPU while idle). To make that work, every sender
//! (publisher, client, server answering) also notifies an event service after each message:
//! the event service has the *same name* as the data service (iceoryx2 keeps services of
//! different messaging patterns apart), and responses are notified on `<name>/response`. A
//! notification costs almost nothing while no listener is attached, i.e. while every receiver
//! busy-polls.
//!
//! # Dead peers
//!
//! A process that dies without cleaning up leaves its node behind; `Node::list` reports it as
//! `Dead`, and [`DomainNode::cleanup_dead_nodes`] removes its stale resources
//! (`try_remove_stale_resources`). [`PolicyClient::query`] does this by itself on a timeout,
//! so a crashed policy shows up as [`QueryError::NoServer`] rather than as an endless series of
//! timeouts.
//!
//! # Signals
//!
//! Nodes and wait sets are created with `SignalHandlingMode::Disabled`: the binaries own their
//! SIGINT/SIGTERM handling (the `ctrlc` crate) and iceoryx2 must not replace those handlers.
//! An interrupted wait simply returns early; callers check their own stop flag.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::node::NodeState;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::request_response::PortFactory as ReqResFactory;
use iceoryx2::service::port_factory::server::ServerCreateError;

use crate::control::{self, ControlError, ControlReply, ControlRequest, MAX_CONTROL_MESSAGE_BYTES};
use crate::payload::{ActuatorCommand, GuardTelemetry, PolicyAction, PolicyQuery, VehicleState};
use crate::service::{Domain, ServiceError, Services};

type Ipc = ipc::Service;
type PolicyFactory = ReqResFactory<Ipc, PolicyQuery, (), PolicyAction, ()>;
type ControlFactory = ReqResFactory<Ipc, [u8], (), [u8], ()>;

/// Subscriber buffer of the state service's other subscribers (tools, recorders); the guard's
/// own [`StateSubscriber`] uses a buffer of 1.
pub const STATE_MAX_BUFFER: usize = 16;
/// Commands buffered per plant subscriber between two drains; with safe overflow the oldest
/// is dropped if the plant falls behind.
pub const COMMAND_BUFFER: usize = 64;
/// Telemetry records buffered per subscriber.
pub const TELEMETRY_BUFFER: usize = 256;

/// How a receiving port waits for the next message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Wake {
    /// Spin on the port: lowest latency, burns a core while waiting.
    #[default]
    BusyPoll,
    /// Sleep on an iceoryx2 event attached to a `WaitSet`: no CPU while idle, some wake-up latency.
    Event,
}

impl std::str::FromStr for Wake {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "busy" | "busy-poll" | "busypoll" => Ok(Self::BusyPoll),
            "event" => Ok(Self::Event),
            other => Err(format!(
                "unknown wake strategy {other:?}: use \"busy\" or \"event\""
            )),
        }
    }
}

impl std::fmt::Display for Wake {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::BusyPoll => "busy",
            Self::Event => "event",
        })
    }
}

/// Why a transport operation failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error(transparent)]
    Name(#[from] ServiceError),
    #[error("could not create the iceoryx2 node for domain {domain}: {reason}")]
    Node { domain: String, reason: String },
    #[error("could not open or create service {service}: {reason}")]
    Service { service: String, reason: String },
    #[error(
        "service {service} already has its only publisher: only one process (the guard) may \
         command the plant"
    )]
    CommandPublisherTaken { service: String },
    #[error(
        "service {service} allows {max_publishers} publishers, but the command service must allow \
         exactly 1; another process created it with other settings"
    )]
    CommandServiceNotExclusive {
        service: String,
        max_publishers: usize,
    },
    #[error("service {service} already has its server: another process serves this name")]
    ServerTaken { service: String },
    #[error("could not create a port on {service}: {reason}")]
    Port { service: String, reason: String },
    #[error("sending on {service} failed: {reason}")]
    Send { service: String, reason: String },
    #[error("receiving on {service} failed: {reason}")]
    Receive { service: String, reason: String },
    #[error("waiting on {service} failed: {reason}")]
    Wait { service: String, reason: String },
    #[error("listing the nodes of domain {domain} failed: {reason}")]
    NodeList { domain: String, reason: String },
    #[error(transparent)]
    Control(#[from] ControlError),
}

/// Why a [`PolicyClient::query`] got no usable answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QueryError {
    /// No answer within the timeout; the server is alive (or its state is unknown).
    #[error("no answer within {waited:?}")]
    Timeout { waited: Duration },
    /// The service does not exist, has no server, or its server process is gone.
    #[error("no policy serves {service}")]
    NoServer { service: String },
    /// The server answered with a `query_id` other than the one asked.
    #[error("answer carries query id {received}, expected {sent}")]
    WrongQueryId { sent: u64, received: u64 },
    /// Any other iceoryx2 failure.
    #[error("ipc failure: {0}")]
    Ipc(String),
}

/// Why a [`ControlClient::request`] got no usable reply.
#[derive(Debug, thiserror::Error)]
pub enum CallError {
    #[error("no reply within {waited:?}")]
    Timeout { waited: Duration },
    #[error("no guard serves {service}")]
    NoServer { service: String },
    #[error(transparent)]
    Codec(#[from] ControlError),
    #[error("ipc failure: {0}")]
    Ipc(String),
}

/// What [`DomainNode::cleanup_dead_nodes`] found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeadNodeReport {
    /// Nodes whose process is gone.
    pub dead: usize,
    /// Of those, nodes whose stale resources this call removed.
    pub cleaned: usize,
}

/// Whether the process behind a request-response service is there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServerHealth {
    /// At least one server is registered and its process is alive.
    Alive,
    /// No server is registered (never started, or exited cleanly).
    Absent,
    /// The registered server's process died; its stale resources were cleaned up.
    Dead,
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(|e| TransportError::Service {
        service: name.to_owned(),
        reason: format!("invalid service name: {e:?}"),
    })
}

fn svc_err(service: &str, e: impl Debug) -> TransportError {
    TransportError::Service {
        service: service.to_owned(),
        reason: format!("{e:?}"),
    }
}

fn port_err(service: &str, e: impl Debug) -> TransportError {
    TransportError::Port {
        service: service.to_owned(),
        reason: format!("{e:?}"),
    }
}

/// One process's iceoryx2 node in one domain.
pub struct DomainNode {
    node: Node<Ipc>,
    domain: Domain,
    services: Services,
}

impl std::fmt::Debug for DomainNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DomainNode")
            .field("domain", &self.domain)
            .finish_non_exhaustive()
    }
}

impl DomainNode {
    /// Creates a node named `name` (for `Node::list` and debugging) in `domain`, with the
    /// domain's isolated iceoryx2 configuration.
    pub fn new(domain: &Domain, name: &str) -> Result<Self, TransportError> {
        let config = domain.iceoryx_config()?;
        let node_err = |reason: String| TransportError::Node {
            domain: domain.to_string(),
            reason,
        };
        let node_name = NodeName::new(name)
            .map_err(|e| node_err(format!("invalid node name {name:?}: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| node_err(format!("{e:?}")))?;
        Ok(Self {
            node,
            domain: domain.clone(),
            services: domain.services(),
        })
    }

    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    pub fn services(&self) -> &Services {
        &self.services
    }

    /// The underlying iceoryx2 node, for services this module does not wrap.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// Finds nodes of this domain whose process died and removes their stale resources.
    pub fn cleanup_dead_nodes(&self) -> Result<DeadNodeReport, TransportError> {
        cleanup_dead_nodes_in(&self.domain, self.node.config())
    }

    fn event(&self, name: &str) -> Result<EventFactory<Ipc>, TransportError> {
        self.node
            .service_builder(&service_name(name)?)
            .event()
            .open_or_create()
            .map_err(|e| svc_err(name, e))
    }

    fn notifier(&self, name: &str) -> Result<Notifier<Ipc>, TransportError> {
        self.event(name)?
            .notifier_builder()
            .create()
            .map_err(|e| port_err(name, e))
    }

    fn waiter(&self, name: &str, wake: Wake) -> Result<Waiter, TransportError> {
        match wake {
            Wake::BusyPoll => Ok(Waiter::Busy),
            Wake::Event => {
                let listener = self
                    .event(name)?
                    .listener_builder()
                    .create()
                    .map_err(|e| port_err(name, e))?;
                let waitset = WaitSetBuilder::new()
                    .signal_handling_mode(SignalHandlingMode::Disabled)
                    .create::<Ipc>()
                    .map_err(|e| port_err(name, e))?;
                Ok(Waiter::Event {
                    listener: Box::new(listener),
                    waitset: Box::new(waitset),
                    service: name.to_owned(),
                })
            }
        }
    }

    fn state_service(&self) -> Result<PubSubFactory<Ipc, VehicleState, ()>, TransportError> {
        let name = self.services.plant_state();
        self.node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<VehicleState>()
            .subscriber_max_buffer_size(STATE_MAX_BUFFER)
            .history_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| svc_err(&name, e))
    }

    fn command_service(&self) -> Result<PubSubFactory<Ipc, ActuatorCommand, ()>, TransportError> {
        let name = self.services.plant_command();
        let service = self
            .node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<ActuatorCommand>()
            .max_publishers(1)
            .subscriber_max_buffer_size(COMMAND_BUFFER)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| svc_err(&name, e))?;
        // `open` accepts a service that allows *at least* the publishers asked for; the
        // exclusivity is the point, so refuse a service someone created more permissively.
        let max_publishers = service.static_config().max_publishers();
        if max_publishers != 1 {
            return Err(TransportError::CommandServiceNotExclusive {
                service: name,
                max_publishers,
            });
        }
        Ok(service)
    }

    fn telemetry_service(&self) -> Result<PubSubFactory<Ipc, GuardTelemetry, ()>, TransportError> {
        let name = self.services.guard_telemetry();
        self.node
            .service_builder(&service_name(&name)?)
            .publish_subscribe::<GuardTelemetry>()
            .subscriber_max_buffer_size(TELEMETRY_BUFFER)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| svc_err(&name, e))
    }

    fn policy_service(&self, name: &str) -> Result<PolicyFactory, TransportError> {
        self.node
            .service_builder(&service_name(name)?)
            .request_response::<PolicyQuery, PolicyAction>()
            .max_servers(1)
            .enable_safe_overflow_for_responses(true)
            .open_or_create()
            .map_err(|e| svc_err(name, e))
    }

    fn control_service(&self) -> Result<ControlFactory, TransportError> {
        let name = self.services.guard_control();
        self.node
            .service_builder(&service_name(&name)?)
            .request_response::<[u8], [u8]>()
            .max_servers(1)
            .open_or_create()
            .map_err(|e| svc_err(&name, e))
    }

    /// The plant's state publisher.
    pub fn state_publisher(&self) -> Result<StatePublisher, TransportError> {
        let name = self.services.plant_state();
        let service = self.state_service()?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(StatePublisher(Sender {
            notifier: self.notifier(&name)?,
            publisher,
            service: name,
        }))
    }

    /// A latest-value state subscriber (buffer 1, safe overflow: a newer state replaces an
    /// unread older one). Thanks to the service's history of 1 it sees the last published
    /// state right after connecting.
    pub fn state_subscriber(&self, wake: Wake) -> Result<StateSubscriber, TransportError> {
        let name = self.services.plant_state();
        let service = self.state_service()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(StateSubscriber(Receiver {
            waiter: self.waiter(&name, wake)?,
            subscriber,
            service: name,
        }))
    }

    /// The one command publisher. The service is created with `max_publishers(1)`, so while a
    /// publisher exists (in any process) this returns
    /// [`TransportError::CommandPublisherTaken`].
    pub fn command_publisher(&self) -> Result<CommandPublisher, TransportError> {
        let name = self.services.plant_command();
        let service = self.command_service()?;
        let publisher = service.publisher_builder().create().map_err(|e| match e {
            PublisherCreateError::ExceedsMaxSupportedPublishers => {
                TransportError::CommandPublisherTaken {
                    service: name.clone(),
                }
            }
            e => port_err(&name, e),
        })?;
        Ok(CommandPublisher(Sender {
            notifier: self.notifier(&name)?,
            publisher,
            service: name,
        }))
    }

    /// The plant's command subscriber: buffers up to [`COMMAND_BUFFER`] commands.
    pub fn command_subscriber(&self, wake: Wake) -> Result<CommandSubscriber, TransportError> {
        let name = self.services.plant_command();
        let service = self.command_service()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(COMMAND_BUFFER)
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(CommandSubscriber(Receiver {
            waiter: self.waiter(&name, wake)?,
            subscriber,
            service: name,
        }))
    }

    pub fn telemetry_publisher(&self) -> Result<TelemetryPublisher, TransportError> {
        let name = self.services.guard_telemetry();
        let service = self.telemetry_service()?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(TelemetryPublisher(Sender {
            notifier: self.notifier(&name)?,
            publisher,
            service: name,
        }))
    }

    pub fn telemetry_subscriber(&self, wake: Wake) -> Result<TelemetrySubscriber, TransportError> {
        let name = self.services.guard_telemetry();
        let service = self.telemetry_service()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(TELEMETRY_BUFFER)
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(TelemetrySubscriber(Receiver {
            waiter: self.waiter(&name, wake)?,
            subscriber,
            service: name,
        }))
    }

    /// Serves the policy `policy` (service `policy/<policy>`). Only one server per name:
    /// a second one gets [`TransportError::ServerTaken`].
    pub fn policy_server(&self, policy: &str, wake: Wake) -> Result<PolicyServer, TransportError> {
        let name = self.services.policy(policy)?;
        let service = self.policy_service(&name)?;
        let server = service.server_builder().create().map_err(|e| match e {
            ServerCreateError::ExceedsMaxSupportedServers => TransportError::ServerTaken {
                service: name.clone(),
            },
            e => port_err(&name, e),
        })?;
        Ok(PolicyServer {
            waiter: self.waiter(&name, wake)?,
            response_notifier: self.notifier(&response_event(&name))?,
            server,
            service: name,
        })
    }

    /// A client of the policy `policy`. The service is opened or created, so the client may
    /// start before the server: queries return [`QueryError::NoServer`] until one is up.
    pub fn policy_client(&self, policy: &str, wake: Wake) -> Result<PolicyClient, TransportError> {
        let name = self.services.policy(policy)?;
        let service = self.policy_service(&name)?;
        let client = service
            .client_builder()
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(PolicyClient {
            request_notifier: self.notifier(&name)?,
            waiter: self.waiter(&response_event(&name), wake)?,
            client,
            factory: service,
            config: self.node.config().clone(),
            domain: self.domain.clone(),
            service: name,
        })
    }

    /// Serves the guard's control plane. Only one server per domain.
    pub fn control_server(&self, wake: Wake) -> Result<ControlServer, TransportError> {
        let name = self.services.guard_control();
        let service = self.control_service()?;
        let server = service
            .server_builder()
            .initial_max_slice_len(MAX_CONTROL_MESSAGE_BYTES)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| match e {
                ServerCreateError::ExceedsMaxSupportedServers => TransportError::ServerTaken {
                    service: name.clone(),
                },
                e => port_err(&name, e),
            })?;
        Ok(ControlServer {
            waiter: self.waiter(&name, wake)?,
            response_notifier: self.notifier(&response_event(&name))?,
            server,
            service: name,
        })
    }

    /// A client of the guard's control plane.
    pub fn control_client(&self, wake: Wake) -> Result<ControlClient, TransportError> {
        let name = self.services.guard_control();
        let service = self.control_service()?;
        let client = service
            .client_builder()
            .initial_max_slice_len(MAX_CONTROL_MESSAGE_BYTES)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(ControlClient {
            request_notifier: self.notifier(&name)?,
            waiter: self.waiter(&response_event(&name), wake)?,
            client,
            service: name,
        })
    }
}

/// The event service that servers notify after answering.
fn response_event(service: &str) -> String {
    format!("{service}/response")
}

fn cleanup_dead_nodes_in(
    domain: &Domain,
    config: &Config,
) -> Result<DeadNodeReport, TransportError> {
    let mut report = DeadNodeReport::default();
    Node::<Ipc>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            report.dead += 1;
            match view.try_remove_stale_resources() {
                Ok(()) => report.cleaned += 1,
                Err(e) => tracing::debug!(?e, "stale resources of a dead node not removed"),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::NodeList {
        domain: domain.to_string(),
        reason: format!("{e:?}"),
    })?;
    if report.dead > 0 {
        tracing::info!(domain = %domain, dead = report.dead, cleaned = report.cleaned, "cleaned up dead nodes");
    }
    Ok(report)
}

/// Removes everything the domain left in `/dev/shm` and its iceoryx2 directory, but only if no
/// live node uses the domain any more; returns whether it did.
///
/// Ports and services go away with the last process using them, but iceoryx2 keeps a small
/// per-configuration segment (the node counter) on purpose. A process that may be the last of
/// its domain (the plant, the guard) calls this after dropping its [`DomainNode`], so a clean
/// run leaves nothing behind. Dead nodes' resources are removed along the way.
pub fn remove_domain_if_unused(domain: &Domain) -> Result<bool, TransportError> {
    let config = domain.iceoryx_config()?;
    let mut in_use = false;
    Node::<Ipc>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => {
                if let Err(e) = view.try_remove_stale_resources() {
                    tracing::debug!(?e, "stale resources of a dead node not removed");
                }
            }
            // Alive, or not provably dead.
            _ => in_use = true,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::NodeList {
        domain: domain.to_string(),
        reason: format!("{e:?}"),
    })?;
    if in_use {
        return Ok(false);
    }
    domain
        .remove_resources()
        .map_err(|e| TransportError::Service {
            service: domain.root_dir().display().to_string(),
            reason: format!("removing the domain's files: {e}"),
        })?;
    Ok(true)
}

// ---------------------------------------------------------------------------------------------
// Waiting

enum Waiter {
    Busy,
    Event {
        // Boxed: a WaitSet is large and these live in long-lived port structs.
        listener: Box<Listener<Ipc>>,
        waitset: Box<WaitSet<Ipc>>,
        service: String,
    },
}

impl Waiter {
    /// Waits until `ready` says so or `timeout` has passed; returns the last `ready` answer.
    fn wait_until<E>(
        &self,
        timeout: Duration,
        mut ready: impl FnMut() -> Result<bool, E>,
    ) -> Result<bool, E>
    where
        E: From<TransportError>,
    {
        let start = Instant::now();
        match self {
            Waiter::Busy => loop {
                if ready()? {
                    return Ok(true);
                }
                if start.elapsed() >= timeout {
                    return Ok(false);
                }
                std::hint::spin_loop();
            },
            Waiter::Event {
                listener,
                waitset,
                service,
            } => loop {
                if ready()? {
                    return Ok(true);
                }
                let elapsed = start.elapsed();
                if elapsed >= timeout {
                    return Ok(false);
                }
                let wait_err = |reason: String| TransportError::Wait {
                    service: service.clone(),
                    reason,
                };
                // Attached per wait: the guard borrows both the wait set and the listener, so
                // it cannot live in the same struct. It costs two epoll_ctl calls.
                let guard = waitset
                    .attach_notification(listener.as_ref())
                    .map_err(|e| wait_err(format!("{e:?}")))?;
                let result = waitset
                    .wait_and_process_once_with_timeout(
                        |_| CallbackProgression::Continue,
                        timeout - elapsed,
                    )
                    .map_err(|e| wait_err(format!("{e:?}")));
                drop(guard);
                result?;
                // Consume the notifications so the next wait blocks again; the data itself is
                // read by `ready`.
                listener
                    .try_wait(|_| {})
                    .map_err(|e| wait_err(format!("{e:?}")))?;
            },
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Publish-subscribe

struct Sender<T: Debug + ZeroCopySend + 'static> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    service: String,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Sender<T> {
    fn send(&self, value: T) -> Result<usize, TransportError> {
        let delivered = self
            .publisher
            .send_copy(value)
            .map_err(|e| TransportError::Send {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
        // A lost wake-up only delays an event-mode receiver until its own timeout.
        if let Err(e) = self.notifier.notify() {
            tracing::debug!(service = %self.service, ?e, "wake-up notification failed");
        }
        Ok(delivered)
    }
}

struct Receiver<T: Debug + ZeroCopySend + 'static> {
    subscriber: Subscriber<Ipc, T, ()>,
    waiter: Waiter,
    service: String,
}

impl<T: Debug + Copy + ZeroCopySend + 'static> Receiver<T> {
    fn try_receive(&self) -> Result<Option<T>, TransportError> {
        self.subscriber
            .receive()
            .map(|s| s.map(|s| *s.payload()))
            .map_err(|e| TransportError::Receive {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })
    }

    fn has_samples(&self) -> Result<bool, TransportError> {
        self.subscriber
            .has_samples()
            .map_err(|e| TransportError::Receive {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })
    }

    fn wait(&self, timeout: Duration) -> Result<Option<T>, TransportError> {
        let mut got = None;
        self.waiter.wait_until(timeout, || {
            got = self.try_receive()?;
            Ok::<_, TransportError>(got.is_some())
        })?;
        Ok(got)
    }

    fn wait_ready(&self, timeout: Duration) -> Result<bool, TransportError> {
        self.waiter.wait_until(timeout, || self.has_samples())
    }
}

/// Publishes [`VehicleState`] on `plant/state` (the plant).
pub struct StatePublisher(Sender<VehicleState>);

impl StatePublisher {
    /// Publishes one state; returns how many subscribers it was delivered to.
    pub fn publish(&self, state: &VehicleState) -> Result<usize, TransportError> {
        self.0.send(*state)
    }
}

/// Receives [`VehicleState`] with latest-value semantics (the guard).
pub struct StateSubscriber(Receiver<VehicleState>);

impl StateSubscriber {
    /// The newest state not yet taken, if any; never blocks.
    pub fn latest(&self) -> Result<Option<VehicleState>, TransportError> {
        let mut newest = None;
        // Buffer 1 holds at most one sample, but a history sample may precede it on connect.
        while let Some(s) = self.0.try_receive()? {
            newest = Some(s);
        }
        Ok(newest)
    }

    /// Waits up to `timeout` for a state not yet taken.
    pub fn wait(&self, timeout: Duration) -> Result<Option<VehicleState>, TransportError> {
        match self.latest()? {
            Some(s) => Ok(Some(s)),
            None => {
                let first = self.0.wait(timeout)?;
                // Anything newer that arrived meanwhile wins.
                Ok(self.latest()?.or(first))
            }
        }
    }
}

/// Publishes [`ActuatorCommand`] on `plant/command` (the guard; exclusive).
pub struct CommandPublisher(Sender<ActuatorCommand>);

impl CommandPublisher {
    /// Publishes one command; returns how many subscribers (plants) it was delivered to.
    pub fn publish(&self, command: &ActuatorCommand) -> Result<usize, TransportError> {
        self.0.send(*command)
    }
}

/// Receives [`ActuatorCommand`]s in order (the plant).
pub struct CommandSubscriber(Receiver<ActuatorCommand>);

impl CommandSubscriber {
    /// The oldest command not yet taken, if any; never blocks.
    pub fn try_receive(&self) -> Result<Option<ActuatorCommand>, TransportError> {
        self.0.try_receive()
    }

    /// Waits up to `timeout` until a command is available (without taking it); returns whether
    /// one is. The plant uses this as its sleep between simulation ticks.
    pub fn wait_ready(&self, timeout: Duration) -> Result<bool, TransportError> {
        self.0.wait_ready(timeout)
    }
}

/// Publishes [`GuardTelemetry`] on `guard/telemetry` (the guard).
pub struct TelemetryPublisher(Sender<GuardTelemetry>);

impl TelemetryPublisher {
    pub fn publish(&self, record: &GuardTelemetry) -> Result<usize, TransportError> {
        self.0.send(*record)
    }
}

/// Receives [`GuardTelemetry`] in order (tools, tests).
pub struct TelemetrySubscriber(Receiver<GuardTelemetry>);

impl TelemetrySubscriber {
    pub fn try_receive(&self) -> Result<Option<GuardTelemetry>, TransportError> {
        self.0.try_receive()
    }

    /// Waits up to `timeout` for the next record.
    pub fn wait(&self, timeout: Duration) -> Result<Option<GuardTelemetry>, TransportError> {
        self.0.wait(timeout)
    }
}

// ---------------------------------------------------------------------------------------------
// Policy request-response

type PolicyActive = ActiveRequest<Ipc, PolicyQuery, (), PolicyAction, ()>;

/// Serves one policy: receives [`PolicyQuery`]s and answers them.
pub struct PolicyServer {
    server: Server<Ipc, PolicyQuery, (), PolicyAction, ()>,
    response_notifier: Notifier<Ipc>,
    waiter: Waiter,
    service: String,
}

/// A received query that has not been answered yet. Dropping it without answering tells the
/// client that no answer will come ([`QueryError::NoServer`] on its side).
pub struct PendingQuery<'a> {
    request: PolicyActive,
    server: &'a PolicyServer,
}

impl PendingQuery<'_> {
    pub fn query(&self) -> &PolicyQuery {
        self.request.payload()
    }

    /// Sends `action` as the answer, with `query_id` set to the query's (so a handler cannot
    /// get the echo wrong).
    pub fn answer(self, mut action: PolicyAction) -> Result<(), TransportError> {
        action.query_id = self.request.payload().query_id;
        self.request
            .send_copy(action)
            .map_err(|e| TransportError::Send {
                service: self.server.service.clone(),
                reason: format!("{e:?}"),
            })?;
        if let Err(e) = self.server.response_notifier.notify() {
            tracing::debug!(service = %self.server.service, ?e, "response notification failed");
        }
        Ok(())
    }
}

impl PolicyServer {
    pub fn service(&self) -> &str {
        &self.service
    }

    /// The next query not yet taken, if any; never blocks.
    pub fn receive(&self) -> Result<Option<PendingQuery<'_>>, TransportError> {
        let request = self.server.receive().map_err(|e| TransportError::Receive {
            service: self.service.clone(),
            reason: format!("{e:?}"),
        })?;
        Ok(request.map(|request| PendingQuery {
            request,
            server: self,
        }))
    }

    /// Waits up to `timeout` for a query; returns whether one is waiting.
    pub fn wait(&self, timeout: Duration) -> Result<bool, TransportError> {
        self.waiter.wait_until(timeout, || {
            self.server
                .has_requests()
                .map_err(|e| TransportError::Receive {
                    service: self.service.clone(),
                    reason: format!("{e:?}"),
                })
        })
    }

    /// Answers every waiting query with `policy`; returns how many were answered.
    pub fn serve_pending(
        &self,
        mut policy: impl FnMut(&PolicyQuery) -> PolicyAction,
    ) -> Result<usize, TransportError> {
        let mut n = 0;
        while let Some(pending) = self.receive()? {
            let action = policy(pending.query());
            pending.answer(action)?;
            n += 1;
        }
        Ok(n)
    }

    /// Serves until `stop` is set, waking every `poll` at the latest to check it.
    pub fn run(
        &self,
        stop: &std::sync::atomic::AtomicBool,
        poll: Duration,
        mut policy: impl FnMut(&PolicyQuery) -> PolicyAction,
    ) -> Result<u64, TransportError> {
        let mut answered = 0u64;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            if self.wait(poll)? {
                answered += self.serve_pending(&mut policy)? as u64;
            }
        }
        Ok(answered)
    }
}

/// Asks one policy for actions (the guard).
pub struct PolicyClient {
    client: Client<Ipc, PolicyQuery, (), PolicyAction, ()>,
    factory: PolicyFactory,
    request_notifier: Notifier<Ipc>,
    waiter: Waiter,
    config: Config,
    domain: Domain,
    service: String,
}

impl PolicyClient {
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Sends `q` and waits up to `timeout` for the answer.
    ///
    /// On a timeout it checks whether the server's process is still alive; a dead server is
    /// cleaned up and reported as [`QueryError::NoServer`].
    pub fn query(
        &mut self,
        q: &PolicyQuery,
        timeout: Duration,
    ) -> Result<PolicyAction, QueryError> {
        let no_server = || QueryError::NoServer {
            service: self.service.clone(),
        };
        let pending = self
            .client
            .send_copy(*q)
            .map_err(|e| QueryError::Ipc(format!("{e:?}")))?;
        if pending.number_of_server_connections() == 0 {
            return Err(no_server());
        }
        if let Err(e) = self.request_notifier.notify() {
            tracing::debug!(service = %self.service, ?e, "request notification failed");
        }
        let mut answer: Option<PolicyAction> = None;
        let mut gone = false;
        self.waiter.wait_until(timeout, || {
            if let Some(r) = receive_action(&pending)? {
                answer = Some(r);
                return Ok(true);
            }
            if !pending.is_connected() {
                // The server dropped the request; an answer sent just before still counts.
                answer = receive_action(&pending)?;
                gone = answer.is_none();
                return Ok(true);
            }
            Ok::<_, QueryError>(false)
        })?;
        match answer {
            Some(a) if a.query_id == q.query_id => Ok(a),
            Some(a) => Err(QueryError::WrongQueryId {
                sent: q.query_id,
                received: a.query_id,
            }),
            None if gone => Err(no_server()),
            None => match self.server_health()? {
                ServerHealth::Alive => Err(QueryError::Timeout { waited: timeout }),
                ServerHealth::Absent | ServerHealth::Dead => Err(no_server()),
            },
        }
    }

    /// Whether a live server is registered on the service; cleans up a dead one, so that a
    /// restarted policy process can serve the name again.
    pub fn server_health(&self) -> Result<ServerHealth, TransportError> {
        let mut nodes = Vec::new();
        self.factory.dynamic_config().list_servers(|d| {
            nodes.push(d.node_id);
            CallbackProgression::Continue
        });
        if nodes.is_empty() {
            return Ok(ServerHealth::Absent);
        }
        let mut any_alive = false;
        for id in nodes {
            match Node::<Ipc>::state_of(&self.config, id) {
                Ok(Some(NodeState::Dead(view))) => {
                    if let Err(e) = view.try_remove_stale_resources() {
                        tracing::debug!(?e, "stale resources of a dead policy server not removed");
                    }
                }
                // Inaccessible or undefined: not provably dead, so not declared dead.
                Ok(Some(_)) => any_alive = true,
                Ok(None) => {}
                Err(e) => {
                    return Err(TransportError::NodeList {
                        domain: self.domain.to_string(),
                        reason: format!("{e:?}"),
                    })
                }
            }
        }
        Ok(if any_alive {
            ServerHealth::Alive
        } else {
            ServerHealth::Dead
        })
    }
}

fn receive_action(
    pending: &PendingResponse<Ipc, PolicyQuery, (), PolicyAction, ()>,
) -> Result<Option<PolicyAction>, QueryError> {
    pending
        .receive()
        .map(|r| r.map(|r| *r.payload()))
        .map_err(|e| QueryError::Ipc(format!("{e:?}")))
}

impl From<TransportError> for QueryError {
    fn from(e: TransportError) -> Self {
        QueryError::Ipc(e.to_string())
    }
}

// ---------------------------------------------------------------------------------------------
// Control plane request-response

/// Serves the guard's control plane: bincode [`ControlRequest`] in, [`ControlReply`] out.
pub struct ControlServer {
    server: Server<Ipc, [u8], (), [u8], ()>,
    response_notifier: Notifier<Ipc>,
    waiter: Waiter,
    service: String,
}

impl ControlServer {
    /// Waits up to `timeout` for a request; returns whether one is waiting.
    pub fn wait(&self, timeout: Duration) -> Result<bool, TransportError> {
        self.waiter.wait_until(timeout, || {
            self.server
                .has_requests()
                .map_err(|e| TransportError::Receive {
                    service: self.service.clone(),
                    reason: format!("{e:?}"),
                })
        })
    }

    /// Answers every waiting request with `handler`; returns how many were answered. A request
    /// that does not decode is answered with [`ControlReply::Refused`] naming the decode error,
    /// without calling `handler`.
    pub fn serve_pending(
        &self,
        mut handler: impl FnMut(ControlRequest) -> ControlReply,
    ) -> Result<usize, TransportError> {
        let mut n = 0;
        loop {
            let request = self.server.receive().map_err(|e| TransportError::Receive {
                service: self.service.clone(),
                reason: format!("{e:?}"),
            })?;
            let Some(request) = request else {
                return Ok(n);
            };
            let reply = match control::decode::<ControlRequest>(request.payload()) {
                Ok(req) => handler(req),
                Err(e) => ControlReply::Refused {
                    reason: e.to_string(),
                },
            };
            let bytes = control::encode(&reply)?;
            let send_err = |e: String| TransportError::Send {
                service: self.service.clone(),
                reason: e,
            };
            let response = request
                .loan_slice_uninit(bytes.len())
                .map_err(|e| send_err(format!("{e:?}")))?;
            response
                .write_from_slice(&bytes)
                .send()
                .map_err(|e| send_err(format!("{e:?}")))?;
            if let Err(e) = self.response_notifier.notify() {
                tracing::debug!(service = %self.service, ?e, "response notification failed");
            }
            n += 1;
        }
    }
}

/// Sends control requests to the guard (tools, tests).
pub struct ControlClient {
    client: Client<Ipc, [u8], (), [u8], ()>,
    request_notifier: Notifier<Ipc>,
    waiter: Waiter,
    service: String,
}

impl ControlClient {
    /// Sends `request` and waits up to `timeout` for the reply.
    pub fn request(
        &mut self,
        request: &ControlRequest,
        timeout: Duration,
    ) -> Result<ControlReply, CallError> {
        let ipc = |e: &dyn Debug| CallError::Ipc(format!("{e:?}"));
        let bytes = control::encode(request)?;
        let loan = self
            .client
            .loan_slice_uninit(bytes.len())
            .map_err(|e| ipc(&e))?;
        let pending = loan.write_from_slice(&bytes).send().map_err(|e| ipc(&e))?;
        let no_server = || CallError::NoServer {
            service: self.service.clone(),
        };
        if pending.number_of_server_connections() == 0 {
            return Err(no_server());
        }
        if let Err(e) = self.request_notifier.notify() {
            tracing::debug!(service = %self.service, ?e, "request notification failed");
        }
        let mut reply: Option<Result<ControlReply, ControlError>> = None;
        let mut gone = false;
        let receive =
            |reply: &mut Option<Result<ControlReply, ControlError>>| match pending.receive() {
                Ok(Some(r)) => {
                    *reply = Some(control::decode::<ControlReply>(r.payload()));
                    Ok(true)
                }
                Ok(None) => Ok(false),
                Err(e) => Err(CallError::Ipc(format!("{e:?}"))),
            };
        self.waiter.wait_until(timeout, || {
            if receive(&mut reply)? {
                return Ok(true);
            }
            if !pending.is_connected() {
                gone = !receive(&mut reply)?;
                return Ok(true);
            }
            Ok::<_, CallError>(false)
        })?;
        match reply {
            Some(r) => Ok(r?),
            None if gone => Err(no_server()),
            None => Err(CallError::Timeout { waited: timeout }),
        }
    }
}

impl From<TransportError> for CallError {
    fn from(e: TransportError) -> Self {
        CallError::Ipc(e.to_string())
    }
}
