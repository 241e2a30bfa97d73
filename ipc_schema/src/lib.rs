//! The contract between the plant, the guard and policy processes.
//!
//! Everything that crosses a process boundary lives here and nowhere else:
//!
//! - [`payload`]: fixed-size `#[repr(C)]` messages sent zero-copy over iceoryx2 shared memory.
//!   Their layout (size, alignment, field offsets) is asserted in tests and written down in this
//!   crate's README, so a C or Python `ctypes` client can mirror it.
//! - [`control`]: the variable-size control plane (activate a policy, set the backup, read
//!   status, set parameters), `serde` types encoded with `bincode` and sent as `[u8]` payloads.
//! - [`service`]: service names under `delayguard/<domain>/...` and an isolated iceoryx2
//!   configuration per domain, so two runs on one machine never see each other.
//! - [`transport`]: typed iceoryx2 ports for every service above (publishers, subscribers,
//!   policy and control clients/servers), busy-poll or event wake-ups, dead-peer clean-up.

pub mod control;
pub mod layout;
pub mod payload;
pub mod service;
pub mod transport;

pub use control::{ControlError, ControlReply, ControlRequest, GuardStatus, ParamValue};
pub use payload::{
    ActuatorCommand, CommandSource, GuardMode, GuardTelemetry, PolicyAction, PolicyQuery,
    PolicyStatus, VehicleState, POLICY_NAME_CAPACITY,
};
pub use service::{Domain, ServiceError, Services};
