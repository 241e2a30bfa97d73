//! The paper's kinematic bicycle model with first-order steering lag, Eq. (1a)-(1e)
//! ("System dynamics"), and the ideal no-lag variant that delay-free policies are trained in.
//!
//! This is the guard's prediction model. The plant's `dynamics` module is deliberately more
//! faithful, so that the model gap between guard and plant is real.
//!
//! # Departure from the printed Eq. (1e)
//!
//! The paper prints `delta_a[k+1] = delta[k] - (delta[k] - delta_a[k]) (e^{K dt} - 1)`. That
//! recursion is unstable for `K dt > ln 2` and does not solve the ODE it discretises,
//! `d(delta_a)/dt = K (delta - delta_a)`. With the command `delta` held over the step, the
//! exact solution is `delta_a[k+1] = delta - (delta - delta_a[k]) e^{-K dt}`, which is what
//! [`lag_response`] implements (and what the paper's own step response `1 - exp(-K t)` in the
//! Plan-B QP assumes).
//!
//! # Other choices
//!
//! - Eq. (1a)-(1c) use the steering angle held at its start-of-step value `delta_a[k]` (the
//!   paper's form); only (1e) advances it.
//! - Speed never goes negative: Eq. (1d) `v + a dt` is clamped at zero, and when braking would
//!   reverse the car within the step the travel is the exact stopping distance `v^2 / (2|a|)`
//!   instead of the paper's `l = v dt + a dt^2 / 2`, which would then be too short (or negative).
//! - `(sin(th + kappa l) - sin th) / kappa` is evaluated as `l cos(th + kappa l / 2) sinc(kappa l / 2)`,
//!   the same quantity written without the `0 / 0` at `kappa -> 0`, so straight driving is exact.

use serde::{Deserialize, Serialize};

/// Parameters of Eq. (1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KinematicParams {
    /// `L` in Eq. (1): the paper calls it the vehicle length; the wheelbase is its meaning in
    /// a bicycle model.
    pub wheelbase_m: f64,
    /// `C_r` in Eq. (1): the factor in `kappa = tan(delta_a) C_r / L`. `C_r = 1` is the
    /// bicycle referenced at the rear axle (steady path radius `L / tan(delta)`); a reference
    /// point ahead of the rear axle would make it smaller (the centre of mass turns on
    /// `kappa = cos(beta) tan(delta) / L`), which the paper folds into this one constant.
    pub c_r: f64,
    /// `K_delta`: inverse time constant of the steering actuator, 1/s (paper: 30 1/s).
    pub k_delta_per_s: f64,
}

impl Default for KinematicParams {
    /// The paper's numbers: `K_delta = 30 1/s`, `C_r = 1`, and the authors' `L = 3 m`.
    fn default() -> Self {
        Self {
            wheelbase_m: 3.0,
            c_r: 1.0,
            k_delta_per_s: 30.0,
        }
    }
}

/// State of Eq. (1): `x_k = [p_x, p_y, theta, v, delta_a]`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct KinematicState {
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub v_mps: f64,
    /// Actual (lagged) steering angle `delta_a`.
    pub delta_a_rad: f64,
}

impl KinematicParams {
    /// Path curvature `kappa = tan(delta) C_r / L` (Eq. 1), 1/m.
    pub fn curvature_per_m(&self, delta_rad: f64) -> f64 {
        delta_rad.tan() * self.c_r / self.wheelbase_m
    }
}

/// One step of Eq. (1a)-(1e) with steering lag, command held over `dt_s`.
///
/// `delta_a` enters (1a)-(1c) at its start-of-step value, as in the paper; (1e) is the exact
/// discretisation of the lag (see the module docs for the departure from the printed form).
pub fn step_with_lag(
    p: &KinematicParams,
    s: &KinematicState,
    delta_cmd_rad: f64,
    accel_mps2: f64,
    dt_s: f64,
) -> KinematicState {
    let kappa = p.curvature_per_m(s.delta_a_rad);
    let mut next = advance_pose(s, kappa, accel_mps2, dt_s);
    next.delta_a_rad = lag_response(delta_cmd_rad, s.delta_a_rad, p.k_delta_per_s, dt_s);
    next
}

/// Eq. (1) with `delta_a := delta_cmd` at once (no actuator lag): the delay-free world
/// policies are trained in. The returned `delta_a_rad` equals `delta_cmd_rad`.
pub fn step_ideal(
    p: &KinematicParams,
    s: &KinematicState,
    delta_cmd_rad: f64,
    accel_mps2: f64,
    dt_s: f64,
) -> KinematicState {
    let kappa = p.curvature_per_m(delta_cmd_rad);
    let mut next = advance_pose(s, kappa, accel_mps2, dt_s);
    next.delta_a_rad = delta_cmd_rad;
    next
}

/// Exact solution of `d(delta_a)/dt = K (delta - delta_a)` over `dt_s` with `delta` held:
/// `delta - (delta - delta_a) e^{-K dt}` (the corrected Eq. 1e).
pub fn lag_response(delta_cmd_rad: f64, delta_a_rad: f64, k_delta_per_s: f64, dt_s: f64) -> f64 {
    delta_cmd_rad - (delta_cmd_rad - delta_a_rad) * (-k_delta_per_s * dt_s).exp()
}

/// Travel distance and end speed over `dt_s` at constant acceleration, never reversing
/// (Eq. 1d and the `l_k` of Eq. 1, clamped at standstill).
pub fn travel_m(v_mps: f64, accel_mps2: f64, dt_s: f64) -> (f64, f64) {
    let v0 = v_mps.max(0.0);
    let v1 = v0 + accel_mps2 * dt_s;
    if v1 >= 0.0 {
        (v0 * dt_s + 0.5 * accel_mps2 * dt_s * dt_s, v1)
    } else {
        // Stops within the step: exact stopping distance, then standing still.
        (v0 * v0 / (2.0 * accel_mps2.abs()), 0.0)
    }
}

/// `sin(u) / u`, exact at `u = 0` (Taylor series where the quotient loses precision).
pub fn sinc(u: f64) -> f64 {
    if u.abs() < 1e-4 {
        // Next term u^6/5040 is below 1e-27 here.
        let u2 = u * u;
        1.0 - u2 / 6.0 + u2 * u2 / 120.0
    } else {
        u.sin() / u
    }
}

/// Eq. (1a)-(1d) at fixed curvature. Uses `sin(a+b) - sin(a) = 2 cos(a + b/2) sin(b/2)` and
/// `cos(a) - cos(a+b) = 2 sin(a + b/2) sin(b/2)`, so `kappa -> 0` is exact and finite.
fn advance_pose(s: &KinematicState, kappa: f64, accel_mps2: f64, dt_s: f64) -> KinematicState {
    let (l, v_next) = travel_m(s.v_mps, accel_mps2, dt_s);
    let turn = kappa * l;
    let mid = s.yaw_rad + 0.5 * turn;
    let chord = l * sinc(0.5 * turn);
    KinematicState {
        x_m: s.x_m + chord * mid.cos(),
        y_m: s.y_m + chord * mid.sin(),
        yaw_rad: s.yaw_rad + turn,
        v_mps: v_next,
        delta_a_rad: s.delta_a_rad,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn printed_form_agrees_with_paper_when_kappa_large() {
        // The literal Eq. (1a)/(1b) and the sinc form agree away from kappa = 0.
        let p = KinematicParams::default();
        let s = KinematicState {
            x_m: 1.0,
            y_m: -2.0,
            yaw_rad: 0.7,
            v_mps: 8.0,
            delta_a_rad: 0.2,
        };
        let n = step_with_lag(&p, &s, 0.2, 1.0, 0.1);
        let kappa = p.curvature_per_m(0.2);
        let l = 8.0 * 0.1 + 0.5 * 0.01;
        let x = 1.0 + ((0.7 + kappa * l).sin() - 0.7f64.sin()) / kappa;
        let y = -2.0 + (0.7f64.cos() - (0.7 + kappa * l).cos()) / kappa;
        assert!((n.x_m - x).abs() < 1e-12, "{} vs {}", n.x_m, x);
        assert!((n.y_m - y).abs() < 1e-12);
        assert!((n.yaw_rad - (0.7 + kappa * l)).abs() < 1e-15);
        assert!((n.v_mps - 8.1).abs() < 1e-12);
    }

    #[test]
    fn braking_stops_at_exact_distance() {
        let p = KinematicParams::default();
        let s = KinematicState {
            v_mps: 1.0,
            ..Default::default()
        };
        let n = step_ideal(&p, &s, 0.0, -5.0, 1.0);
        assert_eq!(n.v_mps, 0.0);
        assert!((n.x_m - 0.1).abs() < 1e-15);
        let n2 = step_ideal(&p, &n, 0.0, -5.0, 1.0);
        assert_eq!(n2, n);
    }

    #[test]
    fn lag_response_is_stable_for_large_steps() {
        // The printed (1e) diverges for K dt > ln 2; the exact form converges to the command.
        let mut d = 0.0;
        for _ in 0..20 {
            d = lag_response(0.3, d, 30.0, 0.1);
        }
        assert!((d - 0.3).abs() < 1e-12);
    }
}
