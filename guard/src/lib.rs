//! delayguard: the delay-aware safety sidecar (paper: Kalaria, Lin, Dolan).
//!
//! Each planning cycle ([`core`]) takes the latest plant state, bounds this cycle's
//! computation time with an estimator ([`influence`], [`estimators`]), shifts the state by the
//! estimated total delay through the commands already in the buffer ([`shift`]), rolls the
//! black-box policy out on the no-lag model it was trained on ([`rollout`]), compensates the
//! steering lag with the Plan-B QP ([`step_response_qp`]) and writes time-stamped slots into
//! the buffer ([`plan_buffer`]). A higher-rate [`precompensator`] forwards the slot of "now"
//! through the safety [`envelope`]; the [`watchdog`] switches to a fallback when the policy
//! fails. Time always comes from a [`clock`] passed in. [`sim`] runs all of it in-process on
//! a simulated clock; [`live`] runs it against real processes over iceoryx2.
//!
//! See `docs/architecture.md` for the module map.

pub mod answer_time;
pub mod clock;
pub mod config;
pub mod core;
pub mod dual_active_set;
pub mod envelope;
pub mod estimators;
pub mod identify;
pub mod influence;
pub mod live;
pub mod mcap_export;
pub mod minimum_risk;
pub mod mlp_policy;
pub mod model_monitor;
pub mod plan_a;
pub mod plan_buffer;
pub mod planner;
pub mod planning;
pub mod policy;
pub mod precompensator;
pub mod ranges;
pub mod recorder;
pub mod rollout;
pub mod shift;
pub mod sim;
pub mod state_check;
pub mod step_response_qp;
pub mod watchdog;
pub mod world;
