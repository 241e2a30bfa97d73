//! The deterministic in-process simulation harness (issue 6): the plant's dynamic model, the
//! guard core and the in-process MLP policy on a simulated integer-nanosecond clock, with the
//! scenario's delays and a seed.
//!
//! - [`config`]: the scenario's `[guard]` table and the harness settings, resolved into a
//!   [`SimSetup`]; the [`Mode`]s;
//! - [`run`]: one mode on the simulated clock ([`run_mode`]), its timeline and end conditions;
//! - [`scene`]: the scenario's `[world]` (obstacles, a scripted lead) in a run, and what it
//!   reports: collision, clearances, deviation from Plan A's reference;
//! - [`report`]: all modes of a scenario ([`run_modes`]), the table, JSON and CSV output;
//! - [`plots`]: the PNG plots (paths on the track, lateral error over distance, measured vs
//!   estimated computation time);
//! - [`sweep`]: the robustness sweep over a grid of scenario variations;
//! - [`guard_compute`]: the guard's own computation in the simulated `t_c`;
//! - [`fault`]: faults injected into a run (`--fault KIND@T_S`);
//! - [`killsweep`]: the policy killed at times spread over a lap, on several tracks.
//!
//! The guard itself is `guard::core::GuardCore`, driven through its `plan` / `commit` split so
//! that the moment a plan becomes available (`t + t_c`) is explicit; the pre-compensator is
//! `guard::precompensator::Precompensator::tick`. Nothing here re-implements them.

pub mod config;
pub mod fault;
pub mod guard_compute;
pub mod killsweep;
pub mod plots;
pub mod report;
pub mod run;
pub mod scene;
pub mod sweep;

pub use config::{Mode, SimError, SimSettings, SimSetup};
pub use report::{run_modes, SimReport};
pub use run::{run_mode, Keep, ModeRun, ModeSummary};
