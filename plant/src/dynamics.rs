//! Dynamic single-track ("bicycle") model with nonlinear Pacejka tyres and friction, blended
//! smoothly into a kinematic single-track model at low speed, integrated with fixed-step RK4.
//!
//! State (body frame at the centre of mass): position, yaw, forward and lateral velocity, yaw
//! rate, and the actual steering angle `delta_a` of the lagged steering actuator.
//!
//! Dynamic branch (Rajamani, *Vehicle Dynamics and Control*, ch. 2; Pacejka tyres):
//! ```text
//! alpha_f = delta_a - atan2(v_y + l_f r, v_x)      alpha_r = -atan2(v_y - l_r r, v_x)
//! F_yi    = k mu F_zi Pacejka_i(alpha_i)            (k: friction-ellipse share left by F_x)
//! dv_x    = a_x - F_yf sin(delta_a) / m + v_y r - drag v_x^2 - rolling
//! dv_y    = (F_yf cos(delta_a) + F_yr) / m - v_x r
//! dr      = (l_f F_yf cos(delta_a) - l_r F_yr) / I_z
//! ```
//! Slip angles are undefined at standstill and the equations stiff at walking pace, so below
//! `blend_speed_low` the model is purely kinematic (`v_y = v_x l_r tan(delta)/L`,
//! `r = v_x tan(delta)/L`, differentiated, plus a fast pull towards those values) and between
//! the two blend speeds the two derivatives are mixed with a smoothstep weight. No NaN at 0.
//!
//! The longitudinal tyre force is `m a_x`, split between the axles by static load and limited
//! by friction (`|a_x| <= 0.98 mu g`); what it uses of each axle's friction circle is taken
//! from the lateral force (`k = sqrt(1 - (a_x / (mu g))^2)`), so braking in a corner slides.

use crate::actuator::{ActuatorLimits, Command};
use crate::vehicle::{VehicleParams, GRAVITY_MPS2};

/// Time constant of the pull towards the kinematic lateral velocity and yaw rate in the
/// low-speed branch; short against driving, long against a 1 ms step.
const KINEMATIC_RELAX_S: f64 = 0.02;

/// Share of `mu g` the longitudinal force may use, so some lateral grip always remains.
const MAX_LONGITUDINAL_FRICTION_SHARE: f64 = 0.98;

/// Speed scale over which rolling resistance fades in from standstill, m/s.
const ROLLING_FADE_MPS: f64 = 0.2;

/// The dynamic model's state.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DynamicState {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    /// Forward velocity in the body frame, never negative.
    pub vx_mps: f64,
    /// Lateral velocity in the body frame, positive to the left.
    pub vy_mps: f64,
    pub yaw_rate_radps: f64,
    /// Actual (lagged) road-wheel steering angle.
    pub delta_a_rad: f64,
}

impl DynamicState {
    pub fn speed_mps(&self) -> f64 {
        self.vx_mps.hypot(self.vy_mps)
    }

    /// Body slip angle `beta = atan2(v_y, v_x)` (0 at standstill).
    pub fn slip_angle_rad(&self) -> f64 {
        self.vy_mps.atan2(self.vx_mps)
    }

    fn axpy(&self, k: f64, d: &DynamicState) -> DynamicState {
        DynamicState {
            x_m: self.x_m + k * d.x_m,
            y_m: self.y_m + k * d.y_m,
            yaw_rad: self.yaw_rad + k * d.yaw_rad,
            vx_mps: self.vx_mps + k * d.vx_mps,
            vy_mps: self.vy_mps + k * d.vy_mps,
            yaw_rate_radps: self.yaw_rate_radps + k * d.yaw_rate_radps,
            delta_a_rad: self.delta_a_rad + k * d.delta_a_rad,
        }
    }
}

/// Tyre slip angles and lateral forces at a state (for diagnostics and tests).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TireForces {
    pub alpha_front_rad: f64,
    pub alpha_rear_rad: f64,
    pub fy_front_n: f64,
    pub fy_rear_n: f64,
}

/// Smoothstep weight of the dynamic branch at forward speed `vx_mps`: 0 below
/// `blend_speed_low_mps`, 1 above `blend_speed_high_mps`, C1 in between.
pub fn blend_weight(p: &VehicleParams, vx_mps: f64) -> f64 {
    let u = ((vx_mps - p.blend_speed_low_mps) / (p.blend_speed_high_mps - p.blend_speed_low_mps))
        .clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// Acceleration the tyres transmit for a commanded `accel_mps2` (friction-limited), and the
/// share `k` of lateral grip left.
fn longitudinal(p: &VehicleParams, accel_mps2: f64) -> (f64, f64) {
    let mu_g = p.mu * GRAVITY_MPS2;
    let a = accel_mps2.clamp(
        -MAX_LONGITUDINAL_FRICTION_SHARE * mu_g,
        MAX_LONGITUDINAL_FRICTION_SHARE * mu_g,
    );
    let rho = a / mu_g;
    (a, (1.0 - rho * rho).max(0.0).sqrt())
}

/// Slip angles and lateral forces of the dynamic branch.
pub fn tire_forces(p: &VehicleParams, s: &DynamicState, accel_mps2: f64) -> TireForces {
    let vx = s.vx_mps.max(0.0);
    let (_, k) = longitudinal(p, accel_mps2);
    let (fz_f, fz_r) = p.static_axle_loads_n();
    let alpha_f = s.delta_a_rad - (s.vy_mps + p.lf_m * s.yaw_rate_radps).atan2(vx);
    let alpha_r = -(s.vy_mps - p.lr_m * s.yaw_rate_radps).atan2(vx);
    TireForces {
        alpha_front_rad: alpha_f,
        alpha_rear_rad: alpha_r,
        fy_front_n: k * p.mu * fz_f * p.front_tire.normalised_force(alpha_f),
        fy_rear_n: k * p.mu * fz_r * p.rear_tire.normalised_force(alpha_r),
    }
}

/// Time derivative of the state under a command that is already within the actuator limits.
pub fn derivative(
    p: &VehicleParams,
    lim: &ActuatorLimits,
    s: &DynamicState,
    cmd: &Command,
) -> DynamicState {
    let vx = s.vx_mps.max(0.0);
    let (a_tyre, _) = longitudinal(p, cmd.accel_mps2);
    let resist =
        p.drag_per_m * vx * vx + p.rolling_resistance_mps2 * (vx / ROLLING_FADE_MPS).tanh();
    let a_long = a_tyre - resist;
    let delta_rate = lim.steering_rate_radps(cmd.steering_rad, s.delta_a_rad);
    let l = p.wheelbase_m();

    let w = blend_weight(p, vx);
    let (mut dvx, mut dvy, mut dr) = (0.0, 0.0, 0.0);
    if w < 1.0 {
        // Kinematic branch, at the same state variables.
        let tan_d = s.delta_a_rad.tan();
        let g = (a_long * tan_d + vx * (1.0 + tan_d * tan_d) * delta_rate) / l;
        let vy_kin = vx * p.lr_m * tan_d / l;
        let r_kin = vx * tan_d / l;
        dvx = (1.0 - w) * a_long;
        dvy = (1.0 - w) * (p.lr_m * g + (vy_kin - s.vy_mps) / KINEMATIC_RELAX_S);
        dr = (1.0 - w) * (g + (r_kin - s.yaw_rate_radps) / KINEMATIC_RELAX_S);
    }
    if w > 0.0 {
        let f = tire_forces(p, s, cmd.accel_mps2);
        let (sin_d, cos_d) = s.delta_a_rad.sin_cos();
        let dvx_dyn = a_long - f.fy_front_n * sin_d / p.mass_kg + s.vy_mps * s.yaw_rate_radps;
        let dvy_dyn = (f.fy_front_n * cos_d + f.fy_rear_n) / p.mass_kg - vx * s.yaw_rate_radps;
        let dr_dyn = (p.lf_m * f.fy_front_n * cos_d - p.lr_m * f.fy_rear_n) / p.yaw_inertia_kgm2;
        dvx += w * dvx_dyn;
        dvy += w * dvy_dyn;
        dr += w * dr_dyn;
    }
    if s.vx_mps <= 0.0 && dvx < 0.0 {
        // Brakes hold a stopped car; they do not drive it backwards.
        dvx = 0.0;
    }
    let (sin_y, cos_y) = s.yaw_rad.sin_cos();
    DynamicState {
        x_m: s.vx_mps * cos_y - s.vy_mps * sin_y,
        y_m: s.vx_mps * sin_y + s.vy_mps * cos_y,
        yaw_rad: s.yaw_rate_radps,
        vx_mps: dvx,
        vy_mps: dvy,
        yaw_rate_radps: dr,
        delta_a_rad: delta_rate,
    }
}

/// One classical RK4 step of `dt_s` with the command held, then the physical clamps (forward
/// speed not negative, steering within its limit).
pub fn step_rk4(
    p: &VehicleParams,
    lim: &ActuatorLimits,
    s: &DynamicState,
    cmd: &Command,
    dt_s: f64,
) -> DynamicState {
    let k1 = derivative(p, lim, s, cmd);
    let k2 = derivative(p, lim, &s.axpy(0.5 * dt_s, &k1), cmd);
    let k3 = derivative(p, lim, &s.axpy(0.5 * dt_s, &k2), cmd);
    let k4 = derivative(p, lim, &s.axpy(dt_s, &k3), cmd);
    let h6 = dt_s / 6.0;
    let mut n = s
        .axpy(h6, &k1)
        .axpy(2.0 * h6, &k2)
        .axpy(2.0 * h6, &k3)
        .axpy(h6, &k4);
    n.vx_mps = n.vx_mps.max(0.0);
    n.delta_a_rad = n
        .delta_a_rad
        .clamp(-lim.steering_max_rad, lim.steering_max_rad);
    n
}
