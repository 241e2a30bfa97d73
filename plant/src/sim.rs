//! The simulated vehicle: integer-nanosecond clock, `t_a` command queue, fixed-step
//! integration, sensor noise.
//!
//! Integration runs on a fixed grid of `substep` from time 0 (1 kHz by default) and also
//! breaks exactly where a queued command takes effect. The state at a time between grid
//! points is computed from the last breakpoint without being committed, so the trajectory
//! depends only on the commands and their receive times, never on how the caller chunks
//! `advance_to` calls.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::actuator::{ActuatorLimits, Command, TransportQueue};
use crate::dynamics::{self, DynamicState};
use crate::kinematic::{self, KinematicState};
use crate::track::{wrap_angle_rad, Track};
use crate::vehicle::{ModelKind, VehicleError, VehicleParams};

const NS_PER_S: f64 = 1e9;

/// The longest actuator command-processing delay `t_a` a plant accepts, s. Real actuators
/// are tens of milliseconds; the queue holds `t_a` of commands, so the bound also bounds its
/// memory.
pub const MAX_T_A_S: f64 = 1.0;

/// Largest substep of the dynamic model (the 1 kHz the model is built and tested for).
pub const MAX_DYNAMIC_SUBSTEP_S: f64 = 1e-3;

/// Standard deviations of the Gaussian noise [`Plant::measure`] adds. All zero by default.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorNoise {
    /// On each of x and y.
    pub position_m: f64,
    pub yaw_rad: f64,
    /// On the forward velocity (and through it the speed).
    pub speed_mps: f64,
    pub lateral_velocity_mps: f64,
    pub yaw_rate_radps: f64,
    pub steering_rad: f64,
}

impl SensorNoise {
    fn fields(&self) -> [(&'static str, f64); 6] {
        [
            ("position_m", self.position_m),
            ("yaw_rad", self.yaw_rad),
            ("speed_mps", self.speed_mps),
            ("lateral_velocity_mps", self.lateral_velocity_mps),
            ("yaw_rate_radps", self.yaw_rate_radps),
            ("steering_rad", self.steering_rad),
        ]
    }
}

/// Simulator settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlantConfig {
    /// Actuator command-processing delay `t_a`: a command received at `t` acts from `t + t_a`.
    pub t_a_s: f64,
    /// Fixed integration step. At most [`MAX_DYNAMIC_SUBSTEP_S`] for the dynamic model; the
    /// kinematic model is exact for any step (Eq. 1 holds the command over the step).
    pub substep_s: f64,
    pub noise: SensorNoise,
    /// Seed of the sensor-noise generator.
    pub seed: u64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            t_a_s: 0.0,
            substep_s: 1e-3,
            noise: SensorNoise::default(),
            seed: 0,
        }
    }
}

/// Where the vehicle starts. Velocity along the body axis; lateral velocity and yaw rate start
/// at their kinematic (no-slip) values for the given steering angle.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct InitialState {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub speed_mps: f64,
    /// Actual steering angle, and the command held until the first command takes effect.
    pub steering_rad: f64,
}

impl InitialState {
    /// On the centre line at arc length `s_m`, heading along the track.
    pub fn on_track(track: &Track, s_m: f64, speed_mps: f64) -> Self {
        Self::on_track_offset(track, s_m, 0.0, 0.0, speed_mps)
    }

    /// `lateral_offset_m` left of the centre line at `s_m`, heading `heading_offset_rad` off
    /// the track heading.
    pub fn on_track_offset(
        track: &Track,
        s_m: f64,
        lateral_offset_m: f64,
        heading_offset_rad: f64,
        speed_mps: f64,
    ) -> Self {
        let (x, y, h) = track.point_at(s_m);
        let (sin_h, cos_h) = h.sin_cos();
        Self {
            x_m: x - lateral_offset_m * sin_h,
            y_m: y + lateral_offset_m * cos_h,
            yaw_rad: wrap_angle_rad(h + heading_offset_rad),
            speed_mps,
            steering_rad: 0.0,
        }
    }
}

/// The vehicle state at one instant, as exact (from [`Plant::state`]) or measured (from
/// [`Plant::measure`]).
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct PlantState {
    pub time_ns: u64,
    /// Position of the reference point: the centre of mass for the dynamic model, the point
    /// Eq. (1) describes for the kinematic one.
    pub x_m: f64,
    pub y_m: f64,
    /// Wrapped to `(-pi, pi]`.
    pub yaw_rad: f64,
    pub speed_mps: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub yaw_rate_radps: f64,
    pub steering_actual_rad: f64,
    /// Body slip angle `atan2(v_y, v_x)`.
    pub slip_angle_rad: f64,
    /// Command in effect (after `t_a` and the actuator limits).
    pub applied_steering_rad: f64,
    pub applied_accel_mps2: f64,
    /// The plant's own safe stop is in effect.
    pub safe_stop: bool,
}

impl PlantState {
    /// The state in the variables of Eq. (1).
    pub fn kinematic_state(&self) -> KinematicState {
        KinematicState {
            x_m: self.x_m,
            y_m: self.y_m,
            yaw_rad: self.yaw_rad,
            v_mps: self.speed_mps,
            delta_a_rad: self.steering_actual_rad,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Vehicle(#[from] VehicleError),
    #[error("plant config {field}: {reason}")]
    Config { field: String, reason: String },
    #[error("initial state {field}: {reason}")]
    Initial { field: &'static str, reason: String },
    #[error("cannot go back in time: now {now_ns} ns, asked for {requested_ns} ns")]
    TimeReversal { now_ns: u64, requested_ns: u64 },
    #[error("{field} must be finite, got {value}")]
    NonFinite { field: &'static str, value: f64 },
    #[error("advance: dt must be finite and non-negative, got {dt_s} s")]
    BadStep { dt_s: f64 },
}

/// The simulated vehicle.
#[derive(Clone, Debug)]
pub struct Plant {
    vehicle: VehicleParams,
    cfg: PlantConfig,
    limits: ActuatorLimits,
    substep_ns: u64,
    queue: TransportQueue,
    /// Last breakpoint (grid point or command start) and the state there.
    anchor_ns: u64,
    anchor: DynamicState,
    now_ns: u64,
    current: DynamicState,
    applied: Command,
    safe_stop: bool,
    rng: ChaCha8Rng,
}

fn seconds_to_ns(field: &str, s: f64) -> Result<u64, SimError> {
    let ns = (s * NS_PER_S).round();
    if !(ns.is_finite() && ns >= 0.0 && ns < u64::MAX as f64 / 4.0) {
        return Err(SimError::Config {
            field: field.into(),
            reason: format!("{s} s is out of range"),
        });
    }
    Ok(ns as u64)
}

impl Plant {
    pub fn new(
        vehicle: VehicleParams,
        cfg: PlantConfig,
        initial: InitialState,
    ) -> Result<Plant, SimError> {
        vehicle.validate()?;
        if !(cfg.t_a_s.is_finite() && (0.0..=MAX_T_A_S).contains(&cfg.t_a_s)) {
            return Err(SimError::Config {
                field: "t_a_s".into(),
                reason: format!("must be in [0, {MAX_T_A_S}] s, got {}", cfg.t_a_s),
            });
        }
        let max_step = match vehicle.model {
            ModelKind::Dynamic => MAX_DYNAMIC_SUBSTEP_S,
            ModelKind::Kinematic => 1.0,
        };
        if !(cfg.substep_s >= 1e-6 && cfg.substep_s <= max_step) {
            return Err(SimError::Config {
                field: "substep_s".into(),
                reason: format!(
                    "must be in [1e-6, {max_step}] s for the {:?} model, got {}",
                    vehicle.model, cfg.substep_s
                ),
            });
        }
        for (field, v) in cfg.noise.fields() {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::Config {
                    field: format!("sensor_noise.{field}"),
                    reason: format!("must be finite and non-negative, got {v}"),
                });
            }
        }
        for (field, v) in [
            ("x_m", initial.x_m),
            ("y_m", initial.y_m),
            ("yaw_rad", initial.yaw_rad),
            ("speed_mps", initial.speed_mps),
            ("steering_rad", initial.steering_rad),
        ] {
            if !v.is_finite() {
                return Err(SimError::Initial {
                    field,
                    reason: format!("must be finite, got {v}"),
                });
            }
        }
        if initial.speed_mps < 0.0 {
            return Err(SimError::Initial {
                field: "speed_mps",
                reason: format!("must be non-negative, got {}", initial.speed_mps),
            });
        }
        if initial.steering_rad.abs() > vehicle.steering_max_rad {
            return Err(SimError::Initial {
                field: "steering_rad",
                reason: format!(
                    "{} exceeds the steering limit {}",
                    initial.steering_rad, vehicle.steering_max_rad
                ),
            });
        }
        let t_a_ns = seconds_to_ns("t_a_s", cfg.t_a_s)?;
        let substep_ns = seconds_to_ns("substep_s", cfg.substep_s)?;
        let l = vehicle.wheelbase_m();
        let tan_d = initial.steering_rad.tan();
        let (vx, vy, r) = match vehicle.model {
            ModelKind::Kinematic => (
                initial.speed_mps,
                0.0,
                initial.speed_mps
                    * vehicle
                        .kinematic_params()
                        .curvature_per_m(initial.steering_rad),
            ),
            ModelKind::Dynamic => {
                let beta = (vehicle.lr_m * tan_d / l).atan();
                (
                    initial.speed_mps * beta.cos(),
                    initial.speed_mps * beta.sin(),
                    initial.speed_mps * beta.cos() * tan_d / l,
                )
            }
        };
        let s0 = DynamicState {
            x_m: initial.x_m,
            y_m: initial.y_m,
            yaw_rad: initial.yaw_rad,
            vx_mps: vx,
            vy_mps: vy,
            yaw_rate_radps: r,
            delta_a_rad: initial.steering_rad,
        };
        Ok(Plant {
            limits: ActuatorLimits::of(&vehicle),
            vehicle,
            cfg,
            substep_ns,
            queue: TransportQueue::new(t_a_ns),
            anchor_ns: 0,
            anchor: s0,
            now_ns: 0,
            current: s0,
            applied: Command {
                steering_rad: initial.steering_rad,
                accel_mps2: 0.0,
            },
            safe_stop: false,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
        })
    }

    pub fn time_ns(&self) -> u64 {
        self.now_ns
    }

    pub fn vehicle(&self) -> &VehicleParams {
        &self.vehicle
    }

    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }

    /// The command in effect now (after `t_a` and the actuator limits).
    pub fn applied_command(&self) -> Command {
        self.applied
    }

    /// Commands received but not yet in effect.
    pub fn pending_commands(&self) -> usize {
        self.queue.len()
    }

    /// A command received now; it takes effect `t_a` later (at once when `t_a = 0`) and holds
    /// until the next one does. It is clamped to the actuator limits when it takes effect.
    /// A later command ends a safe stop once it takes effect.
    pub fn send_command(&mut self, steering_rad: f64, accel_mps2: f64) -> Result<(), SimError> {
        for (field, value) in [("steering_rad", steering_rad), ("accel_mps2", accel_mps2)] {
            if !value.is_finite() {
                return Err(SimError::NonFinite { field, value });
            }
        }
        let cmd = Command {
            steering_rad,
            accel_mps2,
        };
        if self.queue.delay_ns() == 0 {
            self.commit_now();
            self.applied = self.limits.clamp(cmd);
            self.safe_stop = false;
        } else {
            self.queue.push(self.now_ns, cmd);
        }
        Ok(())
    }

    /// Changes the steering lag `K_delta` from now on (a vehicle drifting from its model, for
    /// tests of the guard's mismatch alarm). The state so far is kept.
    pub fn set_k_delta_per_s(&mut self, k_delta_per_s: f64) -> Result<(), SimError> {
        let mut v = self.vehicle;
        v.k_delta_per_s = k_delta_per_s;
        v.validate()?;
        self.commit_now();
        self.vehicle = v;
        self.limits = ActuatorLimits::of(&v);
        Ok(())
    }

    /// The plant's own safe stop: full braking, steering command held at its current value,
    /// commands in flight dropped. Takes effect now, bypassing `t_a` (it is the actuator's own
    /// reaction, not a received command).
    pub fn safe_stop(&mut self) {
        self.commit_now();
        self.queue.clear();
        self.applied = Command {
            steering_rad: self.applied.steering_rad,
            accel_mps2: -self.vehicle.brake_max_mps2,
        };
        self.safe_stop = true;
    }

    pub fn is_safe_stopped(&self) -> bool {
        self.safe_stop
    }

    /// Simulates up to `t_ns` (absolute plant time).
    pub fn advance_to(&mut self, t_ns: u64) -> Result<(), SimError> {
        if t_ns < self.now_ns {
            return Err(SimError::TimeReversal {
                now_ns: self.now_ns,
                requested_ns: t_ns,
            });
        }
        loop {
            let grid_next = (self.anchor_ns / self.substep_ns + 1) * self.substep_ns;
            let brk = match self.queue.next_apply_ns() {
                Some(t) => grid_next.min(t.max(self.anchor_ns)),
                None => grid_next,
            };
            if brk > t_ns {
                break;
            }
            if brk > self.anchor_ns {
                self.anchor = self.integrate(&self.anchor, brk - self.anchor_ns);
                self.anchor_ns = brk;
            }
            if let Some(c) = self.queue.pop_due(brk) {
                self.applied = self.limits.clamp(c);
                self.safe_stop = false;
            }
        }
        self.now_ns = t_ns;
        self.current = if t_ns > self.anchor_ns {
            self.integrate(&self.anchor, t_ns - self.anchor_ns)
        } else {
            self.anchor
        };
        Ok(())
    }

    /// Simulates `dt_s` further (rounded to the nanosecond).
    pub fn advance(&mut self, dt_s: f64) -> Result<(), SimError> {
        if !(dt_s.is_finite() && dt_s >= 0.0) {
            return Err(SimError::BadStep { dt_s });
        }
        let dt_ns = (dt_s * NS_PER_S).round();
        if dt_ns >= (u64::MAX - self.now_ns) as f64 {
            return Err(SimError::BadStep { dt_s });
        }
        self.advance_to(self.now_ns + dt_ns as u64)
    }

    /// The exact state now.
    pub fn state(&self) -> PlantState {
        self.to_plant_state(&self.current)
    }

    /// The state now with seeded Gaussian sensor noise (one draw per noisy quantity, in a
    /// fixed order, so a seed gives the same measurements on every run).
    pub fn measure(&mut self) -> PlantState {
        let mut s = self.state();
        let n = self.cfg.noise;
        let mut draw = |sigma: f64| -> f64 {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            sigma * z
        };
        s.x_m += draw(n.position_m);
        s.y_m += draw(n.position_m);
        s.yaw_rad = wrap_angle_rad(s.yaw_rad + draw(n.yaw_rad));
        s.vx_mps += draw(n.speed_mps);
        s.vy_mps += draw(n.lateral_velocity_mps);
        s.yaw_rate_radps += draw(n.yaw_rate_radps);
        s.steering_actual_rad += draw(n.steering_rad);
        s.speed_mps = s.vx_mps.hypot(s.vy_mps);
        s.slip_angle_rad = s.vy_mps.atan2(s.vx_mps.max(0.0));
        s
    }

    fn commit_now(&mut self) {
        self.anchor = self.current;
        self.anchor_ns = self.now_ns;
    }

    fn integrate(&self, s: &DynamicState, dt_ns: u64) -> DynamicState {
        let dt_s = dt_ns as f64 / NS_PER_S;
        match self.vehicle.model {
            ModelKind::Dynamic => {
                dynamics::step_rk4(&self.vehicle, &self.limits, s, &self.applied, dt_s)
            }
            ModelKind::Kinematic => {
                let kp = self.vehicle.kinematic_params();
                let ks = KinematicState {
                    x_m: s.x_m,
                    y_m: s.y_m,
                    yaw_rad: s.yaw_rad,
                    v_mps: s.vx_mps,
                    delta_a_rad: s.delta_a_rad,
                };
                let next = kinematic::step_with_lag(
                    &kp,
                    &ks,
                    self.applied.steering_rad,
                    self.applied.accel_mps2,
                    dt_s,
                );
                // Equal to next.delta_a_rad (the exact lag) unless a limit binds.
                let delta_a =
                    self.limits
                        .steering_step_rad(self.applied.steering_rad, s.delta_a_rad, dt_s);
                DynamicState {
                    x_m: next.x_m,
                    y_m: next.y_m,
                    yaw_rad: next.yaw_rad,
                    vx_mps: next.v_mps,
                    vy_mps: 0.0,
                    yaw_rate_radps: next.v_mps * kp.curvature_per_m(delta_a),
                    delta_a_rad: delta_a,
                }
            }
        }
    }

    fn to_plant_state(&self, s: &DynamicState) -> PlantState {
        PlantState {
            time_ns: self.now_ns,
            x_m: s.x_m,
            y_m: s.y_m,
            yaw_rad: wrap_angle_rad(s.yaw_rad),
            speed_mps: s.speed_mps(),
            vx_mps: s.vx_mps,
            vy_mps: s.vy_mps,
            yaw_rate_radps: s.yaw_rate_radps,
            steering_actual_rad: s.delta_a_rad,
            slip_angle_rad: s.slip_angle_rad(),
            applied_steering_rad: self.applied.steering_rad,
            applied_accel_mps2: self.applied.accel_mps2,
            safe_stop: self.safe_stop,
        }
    }
}
