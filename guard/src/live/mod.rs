//! The live guard over iceoryx2: the core's [`crate::policy::Policy`] as an IPC client, the
//! pre-compensator's command sink as the plant's (exclusive) command publisher, the control
//! plane, and the loop that runs them ([`service::LiveGuard`]).
//!
//! - [`policy_client`] ([`IpcPolicy`]) with per-query deadlines and dead-process detection;
//! - [`command_sink`] ([`IpcCommandSink`]), the exclusive command publisher;
//! - [`control`], what each control request does (swap with a health check, status, parameters);
//! - [`plant_clock`], the guard's clock on the plant's timebase;
//! - [`service`], start-up, the planning loop, telemetry, the flight record, the exit braking;
//! - `ports`, where iceoryx2 ports live (they cannot cross threads); [`release_domain`].

pub mod command_sink;
pub mod control;
pub mod plant_clock;
pub mod policy_client;
pub(crate) mod ports;

pub use ports::release_domain;
pub mod service;

pub use command_sink::IpcCommandSink;
pub use policy_client::IpcPolicy;
pub use service::{CycleView, LiveError, LiveGuard, RunSummary, StopReason};
