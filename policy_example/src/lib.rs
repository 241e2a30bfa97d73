//! A tiny learned driving policy: the paper's learning-enabled (LE) controller of Experiment C
//! ("Closed track scenario"), trained in a delay-free kinematic simulator and unsafe under real
//! delays, which is what the guard exists for.
//!
//! - [`mlp`]: the `(4, 16, 4)` tanh net, `nalgebra` fixed-size, no allocation per call.
//! - [`course`]: features `[dx, dy, dtheta]` of a speed-dependent look-ahead waypoint and the
//!   friction-limited speed reference.
//! - [`policy`]: [`DrivingPolicy`], a pure function from state to [`Action`] (the contract
//!   every policy keeps), with a stateless speed controller.
//! - [`expert`]: pure pursuit, the expert the net imitates.
//! - [`train`]: imitation plus DAgger with Adam, seeded; [`weights`]: the JSON weights file.
//! - [`delay_free`]: the ideal kinematic closed loop used for DAgger and the lap tests.
//! - [`unguarded`]: the policy alone on a delayed plant, the failure the guard must fix.
//! - [`serve`]: the request-response service; [`fault`]: fault injection for watchdog tests.
//! - [`track_gen`]: seeded random tracks for training diversity and held-out tests.

pub mod course;
pub mod delay_free;
pub mod expert;
pub mod fault;
pub mod mlp;
pub mod policy;
pub mod serve;
pub mod track_gen;
pub mod train;
pub mod unguarded;
pub mod weights;

pub use mlp::Mlp;
pub use policy::{Action, DrivingPolicy, PolicyConfig, PolicyError};
