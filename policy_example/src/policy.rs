//! The driving policy: the MLP for steering, a stateless speed controller for acceleration.
//!
//! # The contract every policy keeps
//!
//! [`DrivingPolicy::act`] is a pure function of the state it is given: the same state gives the
//! same action, bit for bit, and nothing is remembered between calls. The guard relies on it:
//! it asks the policy what it would do in *predicted* states (shifted by the estimated delay,
//! then rolled out over a horizon), so any hidden memory would be polluted by states the car
//! never visits, and answers would depend on the order of the questions.
//!
//! # Speed controller (the paper uses a PID; this one is deliberately stateless)
//!
//! An integral term is memory, and so is a derivative of the measured speed (it needs the
//! previous measurement); both would break the contract above. The controller is therefore
//! proportional plus feed-forward:
//!
//! `a = v * dv_ref/ds + k_v (v_ref(s) - v)`, clamped to `[-decel_limit, accel_limit]`,
//!
//! where the feed-forward `v dv_ref/ds` is the acceleration that follows the speed profile
//! exactly ([`crate::course`]). In the delay-free kinematic world there is no resistance, so
//! nothing is left for an integral to remove; on a plant with drag the proportional term leaves
//! a steady error of `drag / k_v`, a fraction of a m/s with the default gain.

use std::path::Path;

use ipc_schema::VehicleState;
use plant::track::Track;
use serde::{Deserialize, Serialize};

use crate::course::{Course, Observation};
use crate::mlp::Mlp;
use crate::weights::{self, WeightsFile};

/// A command: road-wheel steering angle and longitudinal acceleration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Action {
    pub steering_rad: f64,
    pub accel_mps2: f64,
}

impl Action {
    pub fn is_finite(&self) -> bool {
        self.steering_rad.is_finite() && self.accel_mps2.is_finite()
    }
}

/// Everything the policy needs besides the weights and the track.
///
/// The features depend on the look-ahead, so a net must run with the look-ahead it was trained
/// with: use the configuration stored in its weights file ([`WeightsFile::policy`],
/// [`PolicyConfig::builtin`]) unless you retrain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Speed cap, m/s (the paper's constant 75 m/s when no friction limit is set).
    pub target_speed_mps: f64,
    /// Lowers the target to `sqrt(a / |kappa|)` in corners when set, m/s^2 ([`crate::course`]).
    pub lateral_accel_limit_mps2: Option<f64>,
    /// Largest acceleration the speed profile and the controller ask for, m/s^2.
    pub accel_limit_mps2: f64,
    /// Largest braking (a positive number), m/s^2.
    pub decel_limit_mps2: f64,
    /// Proportional gain of the speed controller, (m/s^2)/(m/s).
    pub speed_gain_per_s: f64,
    /// `d0` in the look-ahead `d = d0 + T v`, m.
    pub lookahead_base_m: f64,
    /// `T` in the look-ahead `d = d0 + T v`, s.
    pub lookahead_time_s: f64,
    /// The net's normalised output is multiplied by this, rad.
    pub steering_limit_rad: f64,
    /// Half window of the curvature average the speed profile uses, m.
    pub profile_curvature_half_window_m: f64,
}

impl Default for PolicyConfig {
    /// The primary net's configuration: the paper's Experiment C at 75 m/s on the `race_car`
    /// plant preset (`mu g` = 15.7 m/s^2), cornering at 14 m/s^2 (0.9 of the friction limit),
    /// a short look-ahead (`2 m + 0.12 s * v`) that tracks tightly in the delay-free world,
    /// steering within the race car's 0.4 rad.
    fn default() -> Self {
        Self {
            target_speed_mps: 75.0,
            lateral_accel_limit_mps2: Some(14.0),
            accel_limit_mps2: 6.0,
            decel_limit_mps2: 10.0,
            speed_gain_per_s: 2.0,
            lookahead_base_m: 2.0,
            lookahead_time_s: 0.12,
            steering_limit_rad: 0.4,
            profile_curvature_half_window_m: 5.0,
        }
    }
}

impl PolicyConfig {
    /// The configuration a builtin net was trained with.
    pub fn builtin(name: &str) -> Result<Self, PolicyError> {
        Ok(weights::builtin_file(name)?.policy)
    }

    /// Every field finite and in range; the error names the field.
    pub fn validate(&self) -> Result<(), PolicyError> {
        let positive = |field: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(PolicyError::Config {
                    field,
                    message: format!("{v} must be a finite number > 0"),
                })
            }
        };
        positive("target_speed_mps", self.target_speed_mps)?;
        if let Some(a) = self.lateral_accel_limit_mps2 {
            positive("lateral_accel_limit_mps2", a)?;
        }
        positive("accel_limit_mps2", self.accel_limit_mps2)?;
        positive("decel_limit_mps2", self.decel_limit_mps2)?;
        positive("speed_gain_per_s", self.speed_gain_per_s)?;
        positive("lookahead_base_m", self.lookahead_base_m)?;
        if !(self.lookahead_time_s.is_finite() && self.lookahead_time_s >= 0.0) {
            return Err(PolicyError::Config {
                field: "lookahead_time_s",
                message: format!("{} must be a finite number >= 0", self.lookahead_time_s),
            });
        }
        positive("steering_limit_rad", self.steering_limit_rad)?;
        if self.steering_limit_rad >= std::f64::consts::FRAC_PI_2 {
            return Err(PolicyError::Config {
                field: "steering_limit_rad",
                message: format!("{} must be below pi/2", self.steering_limit_rad),
            });
        }
        positive(
            "profile_curvature_half_window_m",
            self.profile_curvature_half_window_m,
        )?;
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("cannot read weights file {}: {source}", path.display())]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("weights {origin}: {source}")]
    Parse {
        origin: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("weights {origin}: field {field}: {message}")]
    Format {
        origin: String,
        field: String,
        message: String,
    },
    #[error("unknown builtin weights {name:?} (known: {known})")]
    UnknownBuiltin { name: String, known: String },
    #[error("invalid policy configuration: {field}: {message}")]
    Config {
        field: &'static str,
        message: String,
    },
}

/// The LE controller of the paper's Experiment C on one track.
#[derive(Clone, Debug)]
pub struct DrivingPolicy {
    mlp: Mlp,
    course: Course,
}

impl DrivingPolicy {
    /// `cfg` should be the configuration the net was trained with (see [`PolicyConfig`]).
    /// It is not checked here (an invalid one gives meaningless, possibly non-finite actions,
    /// never a panic); use [`DrivingPolicy::try_new`] for configurations from outside.
    pub fn new(mlp: Mlp, track: Track, cfg: PolicyConfig) -> Self {
        Self {
            mlp,
            course: Course::new(track, cfg),
        }
    }

    /// [`DrivingPolicy::new`] with the configuration checked.
    pub fn try_new(mlp: Mlp, track: Track, cfg: PolicyConfig) -> Result<Self, PolicyError> {
        cfg.validate()?;
        Ok(Self::new(mlp, track, cfg))
    }

    /// Weights from a file ([`crate::weights`] format).
    pub fn load(weights_path: &Path, track: Track, cfg: PolicyConfig) -> Result<Self, PolicyError> {
        let file = WeightsFile::load(weights_path)?;
        Self::try_new(file.mlp, track, cfg)
    }

    /// Committed weights: `"mlp"` (primary) or `"mlp_smooth"` (a second, longer-look-ahead net
    /// for hot-swap and backup). See [`crate::weights::BUILTIN_NAMES`].
    pub fn builtin(name: &str, track: Track, cfg: PolicyConfig) -> Result<Self, PolicyError> {
        let file = weights::builtin_file(name)?;
        Self::try_new(file.mlp, track, cfg)
    }

    /// A pure function of the state: same input, same output, no hidden memory (the guard's
    /// rollouts rely on it). Non-finite states give non-finite actions (see
    /// [`DrivingPolicy::act_checked`]).
    #[inline]
    pub fn act(&self, state: &VehicleState) -> Action {
        act_with(&self.mlp, &self.course, state)
    }

    /// [`DrivingPolicy::act`], but `None` when the state or the answer is not finite.
    pub fn act_checked(&self, state: &VehicleState) -> Option<Action> {
        if !state.is_finite() {
            return None;
        }
        let a = self.act(state);
        a.is_finite().then_some(a)
    }

    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }

    pub fn course(&self) -> &Course {
        &self.course
    }

    pub fn config(&self) -> &PolicyConfig {
        self.course.config()
    }

    pub fn track(&self) -> &Track {
        self.course.track()
    }
}

/// The policy for any net on any course (training evaluates candidate nets through this).
#[inline]
pub(crate) fn act_with(mlp: &Mlp, course: &Course, state: &VehicleState) -> Action {
    let obs = course.observe(state.x_m, state.y_m, state.yaw_rad, state.speed_mps);
    let cfg = course.config();
    Action {
        steering_rad: cfg.steering_limit_rad * mlp.forward(&obs.features),
        accel_mps2: speed_command(cfg, &obs, state.speed_mps),
    }
}

/// The stateless speed controller (module docs).
pub fn speed_command(cfg: &PolicyConfig, obs: &Observation, speed_mps: f64) -> f64 {
    let v = speed_mps.max(0.0);
    let feed_forward = v * obs.speed_ref_slope_per_s;
    let a = feed_forward + cfg.speed_gain_per_s * (obs.speed_ref_mps - speed_mps);
    a.clamp(-cfg.decel_limit_mps2, cfg.accel_limit_mps2)
}
