//! The contract: `act` is a pure function of the state (same input, same output, no hidden
//! memory), which the guard's rollouts rely on.

use ipc_schema::VehicleState;
use plant::track::Track;
use policy_example::{DrivingPolicy, PolicyConfig};
use proptest::prelude::*;

fn policy() -> DrivingPolicy {
    DrivingPolicy::builtin(
        "mlp",
        Track::builtin("berlin_2018").unwrap(),
        PolicyConfig::builtin("mlp").unwrap(),
    )
    .unwrap()
}

/// A state near the track: arc length, lateral offset, heading offset, speed, steering.
fn near_track(p: &DrivingPolicy, s: f64, e: f64, h: f64, v: f64, d: f64) -> VehicleState {
    let (x, y, th) = p.track().point_at(s);
    VehicleState {
        x_m: x - e * th.sin(),
        y_m: y + e * th.cos(),
        yaw_rad: th + h,
        speed_mps: v,
        steering_actual_rad: d,
        ..Default::default()
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn same_state_same_action_whatever_came_before(
        s in 0.0f64..2300.0, e in -3.0f64..3.0, h in -0.5f64..0.5, v in 0.0f64..80.0,
        others in proptest::collection::vec((0.0f64..2300.0, -5.0f64..5.0, -1.0f64..1.0, 0.0f64..80.0), 0..8),
    ) {
        let p = policy();
        let x = near_track(&p, s, e, h, v, 0.0);
        let first = p.act(&x);
        for (s2, e2, h2, v2) in others {
            let _ = p.act(&near_track(&p, s2, e2, h2, v2, 0.1));
        }
        let again = p.act(&x);
        // Bit for bit, not approximately.
        prop_assert_eq!(first.steering_rad.to_bits(), again.steering_rad.to_bits());
        prop_assert_eq!(first.accel_mps2.to_bits(), again.accel_mps2.to_bits());
        // A copy of the policy answers the same.
        let copy = p.clone();
        prop_assert_eq!(copy.act(&x), first);
    }

    #[test]
    fn only_the_documented_fields_matter(
        s in 0.0f64..2300.0, e in -3.0f64..3.0, v in 0.0f64..80.0,
        stamp in any::<u64>(), seq in any::<u64>(), vy in -5.0f64..5.0, r in -2.0f64..2.0,
    ) {
        // Time stamps, sequence numbers and the other measured rates do not change the answer:
        // the policy uses pose and speed only.
        let p = policy();
        let x = near_track(&p, s, e, 0.0, v, 0.0);
        let y = VehicleState { stamp_ns: stamp, seq, lateral_velocity_mps: vy, yaw_rate_radps: r, steering_actual_rad: 0.2, ..x };
        prop_assert_eq!(p.act(&x), p.act(&y));
    }

    #[test]
    fn actions_are_within_the_configured_limits(
        s in 0.0f64..2300.0, e in -50.0f64..50.0, h in -3.2f64..3.2, v in 0.0f64..120.0,
    ) {
        let p = policy();
        let a = p.act(&near_track(&p, s, e, h, v, 0.0));
        let c = p.config();
        prop_assert!(a.is_finite());
        prop_assert!(a.steering_rad.abs() <= c.steering_limit_rad);
        prop_assert!(a.accel_mps2 <= c.accel_limit_mps2 && a.accel_mps2 >= -c.decel_limit_mps2);
    }
}

#[test]
fn non_finite_states_are_refused_not_answered() {
    let p = policy();
    let mut x = near_track(&p, 10.0, 0.0, 0.0, 20.0, 0.0);
    assert!(p.act_checked(&x).is_some());
    x.x_m = f64::NAN;
    assert!(p.act_checked(&x).is_none());
    // `act` itself does not panic either.
    let _ = p.act(&x);
    x.x_m = 0.0;
    x.speed_mps = f64::INFINITY;
    assert!(p.act_checked(&x).is_none());
}
