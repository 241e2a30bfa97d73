//! The delay-free world the policy is trained in: the ideal kinematic bicycle
//! (`plant::kinematic::step_ideal`, Eq. (1) with `delta_a = delta` at once), the policy queried
//! every step on the true state, its command applied at once. No lag, no transport delay, no
//! computation time: the simplistic world of the paper's LE controller.

use ipc_schema::VehicleState;
use plant::kinematic::{step_ideal, KinematicParams, KinematicState};

use crate::course::Course;
use crate::policy::Action;

/// How long to drive and how finely.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveConfig {
    pub vehicle: KinematicParams,
    /// Integration and control period, s.
    pub dt_s: f64,
    /// Stop after this many laps (arc-length progress over the lap length).
    pub laps: f64,
    /// Stop after this much simulated time in any case, s.
    pub max_time_s: f64,
}

/// Where the car left the track.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Departure {
    pub time_s: f64,
    pub s_m: f64,
    pub lateral_error_m: f64,
}

/// The outcome of one drive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveReport {
    /// Arc-length progress over the lap length.
    pub laps: f64,
    pub time_s: f64,
    pub max_abs_lateral_error_m: f64,
    pub rms_lateral_error_m: f64,
    /// Smallest distance from the car's reference point to the nearer track bound, m.
    pub min_bound_margin_m: f64,
    pub mean_speed_mps: f64,
    /// Largest `|v - v_ref(s)|`, m/s.
    pub max_abs_speed_error_mps: f64,
    /// Largest `v^2 |kappa|` driven, m/s^2.
    pub max_lateral_accel_mps2: f64,
    /// First departure from the track (the drive stops there), if any.
    pub departure: Option<Departure>,
}

/// The measurement a plant would publish for a kinematic state, at time `t_s`.
pub fn vehicle_state(p: &KinematicParams, k: &KinematicState, t_s: f64, seq: u64) -> VehicleState {
    VehicleState {
        stamp_ns: (t_s.max(0.0) * 1e9).round() as u64,
        seq,
        x_m: k.x_m,
        y_m: k.y_m,
        yaw_rad: k.yaw_rad,
        speed_mps: k.v_mps,
        lateral_velocity_mps: 0.0,
        yaw_rate_radps: k.v_mps * p.curvature_per_m(k.delta_a_rad),
        steering_actual_rad: k.delta_a_rad,
        flags: 0,
        _pad: 0,
    }
}

/// A kinematic state on the centre line at `s_m`, tangent to it, at `speed_mps`, moved
/// `lateral_m` to the left and turned by `heading_offset_rad`.
pub fn start_state(
    course: &Course,
    s_m: f64,
    lateral_m: f64,
    heading_offset_rad: f64,
    speed_mps: f64,
) -> KinematicState {
    let (x, y, th) = course.track().point_at(s_m);
    KinematicState {
        x_m: x - lateral_m * th.sin(),
        y_m: y + lateral_m * th.cos(),
        yaw_rad: th + heading_offset_rad,
        v_mps: speed_mps,
        delta_a_rad: 0.0,
    }
}

/// Drives `policy` from `start` in the delay-free world; `on_step` sees every state the policy
/// is asked about (training collects them).
pub fn drive(
    course: &Course,
    policy: impl Fn(&VehicleState) -> Action,
    start: KinematicState,
    cfg: &DriveConfig,
    mut on_step: impl FnMut(&VehicleState),
) -> DriveReport {
    let track = course.track();
    let mut k = start;
    let mut t = 0.0;
    let mut seq = 0u64;
    let mut progress_m = 0.0;
    let mut prev_s = track.project(k.x_m, k.y_m, k.yaw_rad).s_m;
    let mut r = DriveReport {
        laps: 0.0,
        time_s: 0.0,
        max_abs_lateral_error_m: 0.0,
        rms_lateral_error_m: 0.0,
        min_bound_margin_m: f64::INFINITY,
        mean_speed_mps: 0.0,
        max_abs_speed_error_mps: 0.0,
        max_lateral_accel_mps2: 0.0,
        departure: None,
    };
    let (mut sum_e2, mut sum_v, mut n) = (0.0, 0.0, 0u64);
    let goal_m = cfg.laps * track.length_m();
    while t < cfg.max_time_s && progress_m < goal_m {
        let state = vehicle_state(&cfg.vehicle, &k, t, seq);
        let proj = track.project(k.x_m, k.y_m, k.yaw_rad);
        progress_m += track.signed_s_difference_m(prev_s, proj.s_m);
        prev_s = proj.s_m;
        let e = proj.lateral_error_m;
        r.max_abs_lateral_error_m = r.max_abs_lateral_error_m.max(e.abs());
        r.min_bound_margin_m = r
            .min_bound_margin_m
            .min(proj.half_width_left_m - e)
            .min(proj.half_width_right_m + e);
        let (v_ref, _) = course.speed_ref(proj.s_m);
        r.max_abs_speed_error_mps = r.max_abs_speed_error_mps.max((k.v_mps - v_ref).abs());
        sum_e2 += e * e;
        sum_v += k.v_mps;
        n += 1;
        if !track.is_inside(&proj) || !e.is_finite() {
            r.departure = Some(Departure {
                time_s: t,
                s_m: proj.s_m,
                lateral_error_m: e,
            });
            break;
        }
        on_step(&state);
        let a = policy(&state);
        let next = step_ideal(&cfg.vehicle, &k, a.steering_rad, a.accel_mps2, cfg.dt_s);
        r.max_lateral_accel_mps2 = r
            .max_lateral_accel_mps2
            .max(k.v_mps * k.v_mps * cfg.vehicle.curvature_per_m(a.steering_rad).abs());
        k = next;
        t += cfg.dt_s;
        seq += 1;
    }
    r.laps = progress_m / track.length_m();
    r.time_s = t;
    if n > 0 {
        r.rms_lateral_error_m = (sum_e2 / n as f64).sqrt();
        r.mean_speed_mps = sum_v / n as f64;
    }
    r
}
