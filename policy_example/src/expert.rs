//! The expert the net imitates: pure pursuit to the same target waypoint.
//!
//! Pure pursuit steers onto the circular arc that leaves the rear axle tangent to the heading
//! and passes through the target `(dx, dy)` (vehicle frame). That arc has curvature
//! `kappa = 2 dy / (dx^2 + dy^2)`, and the kinematic bicycle of Eq. (1) drives it with
//! `tan(delta) = kappa L / C_r`, so
//!
//! `delta = atan(2 L dy / (C_r (dx^2 + dy^2)))`.
//!
//! It is a delay-free controller: it assumes the steering angle it commands is the one the
//! wheels have at once. On a circle with the target on the centre line its steady state is
//! exactly the centre line (the target lies on the circle the car drives), so the only tracking
//! error left is in transitions of curvature. Being a function of the features alone makes it
//! representable by the net exactly in principle; what training adds is the approximation.

use plant::kinematic::KinematicParams;

use crate::mlp::Features;

/// Distance to the target below which pure pursuit is undefined; it then steers straight, m.
const MIN_TARGET_DISTANCE_M: f64 = 1e-6;

/// Pure-pursuit steering to the target in `features`, clamped to `+-steering_limit_rad`.
pub fn pure_pursuit_steering_rad(
    features: &Features,
    vehicle: &KinematicParams,
    steering_limit_rad: f64,
) -> f64 {
    let (dx, dy) = (features[0], features[1]);
    let d2 = dx * dx + dy * dy;
    // Also catches NaN.
    if d2.partial_cmp(&(MIN_TARGET_DISTANCE_M * MIN_TARGET_DISTANCE_M))
        != Some(std::cmp::Ordering::Greater)
    {
        return 0.0;
    }
    let kappa = 2.0 * dy / d2;
    (kappa * vehicle.wheelbase_m / vehicle.c_r)
        .atan()
        .clamp(-steering_limit_rad, steering_limit_rad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant::kinematic::{step_ideal, KinematicState};

    #[test]
    fn arc_passes_through_target() {
        // Drive the commanded steering in the ideal model in small steps: the rear axle
        // reaches the target point.
        let p = KinematicParams::default();
        let f = Features::new(12.0, 3.0, 0.0);
        let delta = pure_pursuit_steering_rad(&f, &p, 1.0);
        let kappa = p.curvature_per_m(delta);
        // Arc length to the target on that circle: R * angle, chord^2 = dx^2 + dy^2.
        let chord = f64::hypot(12.0, 3.0);
        let arc = 2.0 / kappa * (chord * kappa / 2.0).asin();
        let mut s = KinematicState {
            v_mps: 1.0,
            ..Default::default()
        };
        let steps = 1000;
        for _ in 0..steps {
            s = step_ideal(&p, &s, delta, 0.0, arc / steps as f64);
        }
        assert!(
            (s.x_m - 12.0).abs() < 1e-9 && (s.y_m - 3.0).abs() < 1e-9,
            "{s:?}"
        );
    }

    #[test]
    fn straight_ahead_and_symmetric() {
        let p = KinematicParams::default();
        assert_eq!(
            pure_pursuit_steering_rad(&Features::new(10.0, 0.0, 0.3), &p, 0.5),
            0.0
        );
        let l = pure_pursuit_steering_rad(&Features::new(10.0, 2.0, 0.0), &p, 0.5);
        let r = pure_pursuit_steering_rad(&Features::new(10.0, -2.0, 0.0), &p, 0.5);
        assert!(l > 0.0 && l == -r);
        assert_eq!(
            pure_pursuit_steering_rad(&Features::new(0.0, 0.0, 0.0), &p, 0.5),
            0.0
        );
        assert_eq!(
            pure_pursuit_steering_rad(&Features::new(0.5, 5.0, 0.0), &p, 0.5),
            0.5
        );
    }
}
