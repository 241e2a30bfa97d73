//! delayguard: the delay-aware safety sidecar (paper: Kalaria, Lin, Dolan).
//!
//! See `docs/architecture.md` for the module map.

pub mod clock;
pub mod plan_buffer;
pub mod policy;
pub mod shift;
pub mod rollout;
pub mod step_response_qp;
pub mod watchdog;
pub mod envelope;
pub mod precompensator;
pub mod estimators;
pub mod influence;
pub mod core;
pub mod config;
pub mod live;
pub mod recorder;
pub mod mlp_policy;
pub mod sim;
