//! The bundled vehicle simulator: a plant more faithful than the guard's own model.
//!
//! See `docs/architecture.md` for the module map and `plant/README.md` for the models.

pub mod compute_delay;
pub mod kinematic;
pub mod track;
