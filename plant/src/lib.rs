//! The bundled vehicle simulator: a plant more faithful than the guard's own model.
//!
//! See `docs/architecture.md` for the module map and `plant/README.md` for the models.

pub mod actuator;
pub mod compute_delay;
pub mod dynamics;
pub mod events;
pub mod kinematic;
pub mod manoeuvre;
pub mod ranges;
pub mod record;
pub mod scenario;
pub mod sim;
pub mod track;
pub mod track_gen;
pub mod vehicle;
