//! The paper's Experiments A (static box, hybrid A* reference) and B (overtaking a braking lead,
//! Frenet reference) in closed loop on the simulated clock, with Plan A's nominal MPC
//! ([`crate::plan_a::mpc`]) and the delay-compensation modes the paper compares.
//!
//! - [`closed_loop`]: the delay loop (the authors' "dual cycle": bound, shift, solve, write the
//!   plan from `t + t̂_c`, wait to alignment) around a kinematic-bicycle plant and a world.
//! - [`exp_a`]: Experiment A's set-up and metrics.
//! - [`exp_b`]: Experiment B: the braking lead, the Frenet planner as the reference source.

pub mod closed_loop;
pub mod exp_a;
pub mod exp_b;
