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
use plant::kinematic::KinematicParams;
use plant::track::Track;
use plant::vehicle::{ModelKind, VehicleParams};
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
    /// The driven car's `L / C_r` over the training car's, when they differ
    /// ([`PolicyConfig::fit_to_vehicle`]). By Eq. (1) the steering angle of a path curvature
    /// `kappa` is `atan(kappa L / C_r)`, so the net's angle, meant for the training car, becomes
    /// `atan(ratio tan(delta_net))`: the same curvature on this car. `None` (the default, left
    /// out of weights files) is the training car itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steering_geometry_ratio: Option<f64>,
}

/// Longest lateral response time of a vehicle (`VehicleParams::lateral_response_time_s`) at
/// which [`PolicyConfig::fit_to_vehicle`] lets the committed nets drive, s. The nets were tuned
/// on the race car up to their 75 m/s cap, where its response time is 0.20 s; the Prius (half
/// the cornering stiffness per unit mass) drives the speedway oval delay-free at 53 m/s
/// (0.29 s) but starts to weave out of a 400 m turn at 55.7 m/s (0.30 s). 0.25 s keeps a
/// margin below that (the Prius: 46 m/s).
pub const MAX_LATERAL_RESPONSE_TIME_S: f64 = 0.25;

/// Share of a vehicle's limits (tyre friction `mu g min(D_f, D_r)`, brakes) that
/// [`PolicyConfig::fit_to_vehicle`] lets the speed profile use: the committed nets' own
/// 14 m/s^2 is 0.9 of the race car's 15.7 m/s^2.
pub const VEHICLE_LIMIT_MARGIN: f64 = 0.9;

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
            steering_geometry_ratio: None,
        }
    }
}

impl PolicyConfig {
    /// This configuration for driving `vehicle` with a net trained on `trained` (Eq. (1)
    /// parameters; a weights file's `training.vehicle`, the paper's `L = 3 m`, `C_r = 1` when
    /// it has none). Never asks more than the car can give:
    ///
    /// - cornering at most [`VEHICLE_LIMIT_MARGIN`] of the tyres' friction limit
    ///   (`VehicleParams::max_lateral_accel_mps2`; the kinematic model has no tyres, so no
    ///   friction limit is imposed on it);
    /// - braking at most that share of the weaker of the brakes and the tyres' friction;
    /// - accelerating at most what the powertrain delivers;
    /// - the speed cap at most the speed where the car's lateral response time reaches
    ///   [`MAX_LATERAL_RESPONSE_TIME_S`] (a car with soft tyres for its mass weaves under the
    ///   nets' short look-ahead above it);
    /// - steering mapped to the car's geometry ([`PolicyConfig::steering_geometry_ratio`]).
    ///
    /// Limits already below the car's are kept, so a car at least as capable as the one the
    /// net was tuned for (the race car) is driven exactly as before. The features and the net
    /// are untouched: the speed profile and the steering map are not learnt.
    pub fn fit_to_vehicle(&self, trained: &KinematicParams, vehicle: &VehicleParams) -> Self {
        let mut c = self.clone();
        let friction_mps2 = match vehicle.model {
            ModelKind::Dynamic => vehicle.max_lateral_accel_mps2(),
            ModelKind::Kinematic => f64::INFINITY,
        };
        if let Some(a) = c.lateral_accel_limit_mps2 {
            c.lateral_accel_limit_mps2 = Some(a.min(VEHICLE_LIMIT_MARGIN * friction_mps2));
        }
        c.decel_limit_mps2 = c
            .decel_limit_mps2
            .min(VEHICLE_LIMIT_MARGIN * vehicle.brake_max_mps2.min(friction_mps2));
        c.accel_limit_mps2 = c.accel_limit_mps2.min(vehicle.accel_max_mps2);
        let tau_per_mps = vehicle.lateral_response_time_s(1.0);
        if tau_per_mps > 0.0 {
            c.target_speed_mps = c
                .target_speed_mps
                .min(MAX_LATERAL_RESPONSE_TIME_S / tau_per_mps);
        }
        let ratio = (vehicle.wheelbase_m() / vehicle.c_r) / (trained.wheelbase_m / trained.c_r);
        c.steering_geometry_ratio = ((ratio - 1.0).abs() > 1e-12).then_some(ratio);
        c
    }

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
        if let Some(r) = self.steering_geometry_ratio {
            positive("steering_geometry_ratio", r)?;
        }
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
    let net_rad = cfg.steering_limit_rad * mlp.forward(&obs.features);
    let steering_rad = match cfg.steering_geometry_ratio {
        // |net_rad| < steering_limit_rad < pi/2, so tan is finite.
        Some(r) => (r * net_rad.tan()).atan(),
        None => net_rad,
    };
    Action {
        steering_rad,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fitting_to_the_race_car_changes_nothing() {
        // The committed nets were tuned for the race car: fitting must leave them as they are,
        // so every race-car result is unchanged.
        for name in crate::weights::BUILTIN_NAMES {
            let file = weights::builtin_file(name).unwrap();
            let trained = file
                .training
                .as_ref()
                .map(|t| t.vehicle)
                .unwrap_or_default();
            let fitted = file
                .policy
                .fit_to_vehicle(&trained, &VehicleParams::race_car());
            assert_eq!(fitted, file.policy, "{name}");
        }
    }

    #[test]
    fn fitting_to_the_prius_stays_within_its_limits() {
        let p = VehicleParams::prius();
        let c = PolicyConfig::default().fit_to_vehicle(&KinematicParams::default(), &p);
        let a_lat = c.lateral_accel_limit_mps2.unwrap();
        assert!((a_lat - VEHICLE_LIMIT_MARGIN * p.max_lateral_accel_mps2()).abs() < 1e-12);
        assert!((c.decel_limit_mps2 - VEHICLE_LIMIT_MARGIN * p.brake_max_mps2).abs() < 1e-12);
        assert_eq!(c.accel_limit_mps2, p.accel_max_mps2);
        let cap = c.target_speed_mps;
        assert!((p.lateral_response_time_s(cap) - MAX_LATERAL_RESPONSE_TIME_S).abs() < 1e-12);
        assert!((40.0..50.0).contains(&cap), "{cap}");
        let ratio = c.steering_geometry_ratio.unwrap();
        assert!((ratio - p.wheelbase_m() / 3.0).abs() < 1e-12);
        c.validate().unwrap();
        // The kinematic model has no tyres: no friction limit is imposed, the brakes still are.
        let k = VehicleParams::kinematic();
        let ck = PolicyConfig::default().fit_to_vehicle(&KinematicParams::default(), &k);
        assert_eq!(ck.lateral_accel_limit_mps2, Some(14.0));
        assert_eq!(ck.steering_geometry_ratio, None);
    }

    #[test]
    fn steering_map_gives_the_training_cars_curvature() {
        // Eq. (1): kappa = tan(delta) C_r / L. The mapped angle on the driven car must give the
        // curvature the net's angle gives the training car.
        let track = Track::builtin("handling_track").unwrap();
        let file = weights::builtin_file("mlp").unwrap();
        let trained = KinematicParams::default();
        let p = VehicleParams::prius();
        let plain = DrivingPolicy::new(file.mlp.clone(), track.clone(), file.policy.clone());
        let fitted = DrivingPolicy::new(
            file.mlp,
            track.clone(),
            file.policy.fit_to_vehicle(&trained, &p),
        );
        let mut worst = 0.0_f64;
        for i in 0..200 {
            let s_m = i as f64 * track.length_m() / 200.0;
            let (x, y, yaw) = track.point_at(s_m);
            let state = VehicleState {
                x_m: x + 0.3 * (i % 3) as f64,
                y_m: y,
                yaw_rad: yaw + 0.02 * (i % 5) as f64,
                speed_mps: 10.0,
                ..VehicleState::default()
            };
            let k_trained =
                plain.act(&state).steering_rad.tan() * trained.c_r / trained.wheelbase_m;
            let k_prius = fitted.act(&state).steering_rad.tan() * p.c_r / p.wheelbase_m();
            worst = worst.max((k_trained - k_prius).abs());
        }
        assert!(worst < 1e-12, "{worst}");
    }
}
