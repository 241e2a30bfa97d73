//! Which plant states the guard plans from (issue 9, items 2 and 7): the first stage of every
//! cycle, before any estimate, shift or policy query.
//!
//! A state is refused, with a named [`Fault`], when it is
//!
//! 1. not finite ([`Fault::InvalidState`]);
//! 2. from another plant epoch: its stamp is older, or its sequence number smaller, than the
//!    last state accepted ([`Fault::PlantEpochChange`]: the plant restarted, or its clock was
//!    reset). The check *resynchronises*: the refused state becomes the reference, so the next
//!    state of the new epoch is judged against it and the guard does not stay frozen on the
//!    old timebase. Whoever owns the clock must follow the new epoch too (live:
//!    [`crate::live::plant_clock::PlantClock`] does, and the core's buffer is moved with
//!    [`crate::core::GuardCore::rebase_time`]);
//! 3. stamped in the future: more than `future_tolerance_s` after the guard's clock
//!    ([`Fault::FutureState`]). It does not become the reference (a single state stamped
//!    +60 s must not make every later, correct, state look like an epoch change);
//! 4. implausible against the last accepted state, given the plant time between the two and
//!    physical limits ([`Fault::ImplausibleState`]): a speed beyond `max_speed_mps`, a
//!    position beyond `max_abs_position_m`, or a jump in speed, position or yaw larger than
//!    the limits allow over the elapsed time plus a sensor-noise tolerance:
//!
//!    ```text
//!    |v1 - v0|          <= a_max dt + tol_v
//!    |p1 - p0|          <= (|v0| + a_max dt + tol_v) dt + tol_p     (|v0| over ground)
//!    |wrap(yaw1 - yaw0)| <= r_max dt + tol_yaw
//!    ```
//!
//!    An implausible state does not become the reference either: within one plant epoch the
//!    guard refuses states until they are again consistent with the last one it believed (a
//!    localisation that jumped 1 km stays refused, and the minimum-risk manoeuvre stops the
//!    car); only an epoch change re-anchors;
//! 5. older than `stale_state_s` ([`Fault::StaleState`]). A stale but plausible state still
//!    becomes the reference: it is a true, old measurement.
//!
//! The checks use only the state, the reference and the time the core passes in, so the
//! deterministic harness sees exactly what the live guard sees.

use ipc_schema::VehicleState;
use serde::{Deserialize, Serialize};

use crate::clock::secs_to_ns;
use crate::watchdog::Fault;

/// `[guard.state_check]`: bounds on the plant states the guard believes. Every field has a
/// default; see the module docs for how each is used.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StateCheckConfig {
    /// A state stamped more than this after the guard's clock is refused, s.
    pub future_tolerance_s: f64,
    /// Largest plausible speed (over ground), m/s.
    pub max_speed_mps: f64,
    /// Largest plausible distance from the world origin, m (the tracks' coordinate bound).
    pub max_abs_position_m: f64,
    /// Largest plausible change of speed per second, m/s^2.
    pub max_accel_mps2: f64,
    /// Largest plausible yaw rate, rad/s.
    pub max_yaw_rate_radps: f64,
    /// Sensor-noise allowance on a position jump, m.
    pub position_tolerance_m: f64,
    /// Sensor-noise allowance on a speed jump, m/s.
    pub speed_tolerance_mps: f64,
    /// Sensor-noise allowance on a yaw jump, rad.
    pub yaw_tolerance_rad: f64,
}

impl Default for StateCheckConfig {
    /// Wider than any car (about 3 g, 540 km/h, a spin at 6 rad/s), tighter than any fault
    /// worth the name; the tolerances cover sensor noise several times over (the bundled
    /// scenarios use 2 cm, 1 mrad, 5 cm/s).
    fn default() -> Self {
        Self {
            future_tolerance_s: 0.05,
            max_speed_mps: 150.0,
            max_abs_position_m: 1e7,
            max_accel_mps2: 30.0,
            max_yaw_rate_radps: 6.0,
            position_tolerance_m: 1.0,
            speed_tolerance_mps: 1.0,
            yaw_tolerance_rad: 0.2,
        }
    }
}

/// What the check keeps of the last accepted state.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reference {
    stamp_ns: u64,
    seq: u64,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
    speed_mps: f64,
    ground_speed_mps: f64,
}

impl Reference {
    fn of(s: &VehicleState) -> Self {
        Self {
            stamp_ns: s.stamp_ns,
            seq: s.seq,
            x_m: s.x_m,
            y_m: s.y_m,
            yaw_rad: s.yaw_rad,
            speed_mps: s.speed_mps,
            ground_speed_mps: s.speed_mps.hypot(s.lateral_velocity_mps),
        }
    }
}

/// Counters of refused states, by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StateCheckCounters {
    pub invalid: u64,
    pub epoch_changes: u64,
    pub future: u64,
    pub implausible: u64,
    pub stale: u64,
}

/// The state check with its reference. See the module docs.
#[derive(Debug, Clone)]
pub struct StateCheck {
    cfg: StateCheckConfig,
    stale_ns: u64,
    future_ns: u64,
    reference: Option<Reference>,
    counters: StateCheckCounters,
}

impl StateCheck {
    /// A check with no reference yet; states older than `stale_state_s` are stale.
    pub fn new(cfg: StateCheckConfig, stale_state_s: f64) -> Self {
        Self {
            stale_ns: secs_to_ns(stale_state_s),
            future_ns: secs_to_ns(cfg.future_tolerance_s),
            cfg,
            reference: None,
            counters: StateCheckCounters::default(),
        }
    }

    pub fn config(&self) -> &StateCheckConfig {
        &self.cfg
    }

    pub fn counters(&self) -> StateCheckCounters {
        self.counters
    }

    /// Forgets the reference (the next state is judged on its own, as the first one is).
    pub fn reset(&mut self) {
        self.reference = None;
    }

    /// Judges `state` at clock time `now_ns` and updates the reference (module docs).
    pub fn check(&mut self, state: &VehicleState, now_ns: u64) -> Result<(), Fault> {
        let r = self.judge(state, now_ns);
        if let Err(f) = &r {
            let c = &mut self.counters;
            match f {
                Fault::InvalidState => c.invalid += 1,
                Fault::PlantEpochChange { .. } => c.epoch_changes += 1,
                Fault::FutureState { .. } => c.future += 1,
                Fault::ImplausibleState { .. } => c.implausible += 1,
                Fault::StaleState { .. } => c.stale += 1,
                _ => {}
            }
        }
        r
    }

    fn judge(&mut self, state: &VehicleState, now_ns: u64) -> Result<(), Fault> {
        if !state.is_finite() {
            return Err(Fault::InvalidState);
        }
        if let Some(r) = self.reference {
            if state.stamp_ns < r.stamp_ns || state.seq < r.seq {
                // Resynchronise on the new epoch.
                self.reference = Some(Reference::of(state));
                return Err(Fault::PlantEpochChange {
                    stamp_back_s: (r.stamp_ns.saturating_sub(state.stamp_ns)) as f64 * 1e-9,
                    seq_from: r.seq,
                    seq_to: state.seq,
                });
            }
        }
        let ahead_ns = state.stamp_ns.saturating_sub(now_ns);
        if ahead_ns > self.future_ns {
            return Err(Fault::FutureState {
                ahead_s: ahead_ns as f64 * 1e-9,
            });
        }
        self.plausible(state)?;
        self.reference = Some(Reference::of(state));
        let age = now_ns.saturating_sub(state.stamp_ns);
        if age > self.stale_ns {
            return Err(Fault::StaleState {
                age_s: age as f64 * 1e-9,
            });
        }
        Ok(())
    }

    fn plausible(&self, s: &VehicleState) -> Result<(), Fault> {
        let c = &self.cfg;
        let implausible = |quantity: &'static str, value: f64, bound: f64, dt_s: f64| {
            Err(Fault::ImplausibleState {
                quantity,
                value,
                bound,
                dt_s,
            })
        };
        let ground = s.speed_mps.hypot(s.lateral_velocity_mps);
        if ground > c.max_speed_mps {
            return implausible("speed (m/s)", ground, c.max_speed_mps, 0.0);
        }
        let far = s.x_m.abs().max(s.y_m.abs());
        if far > c.max_abs_position_m {
            return implausible("position (m from origin)", far, c.max_abs_position_m, 0.0);
        }
        let Some(r) = self.reference else {
            return Ok(());
        };
        let dt_s = (s.stamp_ns - r.stamp_ns) as f64 * 1e-9;
        let dv = (s.speed_mps - r.speed_mps).abs();
        let dv_max = c.max_accel_mps2 * dt_s + c.speed_tolerance_mps;
        if dv > dv_max {
            return implausible("speed jump (m/s)", dv, dv_max, dt_s);
        }
        let dp = (s.x_m - r.x_m).hypot(s.y_m - r.y_m);
        let v_max = r.ground_speed_mps + c.max_accel_mps2 * dt_s + c.speed_tolerance_mps;
        let dp_max = v_max * dt_s + c.position_tolerance_m;
        if dp > dp_max {
            return implausible("position jump (m)", dp, dp_max, dt_s);
        }
        let dyaw = wrap_pi(s.yaw_rad - r.yaw_rad).abs();
        let dyaw_max = c.max_yaw_rate_radps * dt_s + c.yaw_tolerance_rad;
        if dyaw > dyaw_max {
            return implausible("yaw jump (rad)", dyaw, dyaw_max, dt_s);
        }
        Ok(())
    }
}

/// `a` wrapped to `(-pi, pi]`.
fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = a.rem_euclid(TAU);
    if w > PI {
        w - TAU
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn at(stamp_ms: u64, seq: u64, x_m: f64, speed_mps: f64) -> VehicleState {
        VehicleState {
            stamp_ns: stamp_ms * MS,
            seq,
            x_m,
            speed_mps,
            ..Default::default()
        }
    }

    fn check() -> StateCheck {
        StateCheck::new(StateCheckConfig::default(), 0.1)
    }

    /// A car at 20 m/s sampled every 40 ms.
    fn drive(c: &mut StateCheck, from_k: u64, to_k: u64) {
        for k in from_k..to_k {
            let s = at(40 * k, k, 0.8 * k as f64, 20.0);
            assert_eq!(c.check(&s, s.stamp_ns + 2 * MS), Ok(()), "k = {k}");
        }
    }

    #[test]
    fn a_steady_stream_passes_and_the_same_state_twice_passes() {
        let mut c = check();
        drive(&mut c, 0, 50);
        let s = at(40 * 49, 49, 0.8 * 49.0, 20.0);
        assert_eq!(c.check(&s, s.stamp_ns + 30 * MS), Ok(()));
        assert_eq!(c.counters(), StateCheckCounters::default());
    }

    #[test]
    fn a_plant_restart_is_an_epoch_change_once_then_the_new_epoch_is_accepted() {
        let mut c = check();
        drive(&mut c, 0, 200);
        // The plant ran 8 s and restarted: stamps and sequence numbers start again.
        let s = at(0, 0, 0.0, 0.0);
        let f = c.check(&s, 5 * MS).unwrap_err();
        assert!(
            matches!(f, Fault::PlantEpochChange { seq_from: 199, seq_to: 0, stamp_back_s } if (stamp_back_s - 7.96).abs() < 1e-9),
            "{f:?}"
        );
        assert!(f.to_string().contains("epoch"), "{f}");
        // The next states of the new epoch pass (resynchronised, not frozen).
        for k in 1..10u64 {
            let s = at(40 * k, k, 0.0, 0.0);
            assert_eq!(c.check(&s, s.stamp_ns + MS), Ok(()), "k = {k}");
        }
        assert_eq!(c.counters().epoch_changes, 1);
    }

    #[test]
    fn a_sequence_reset_with_a_continuing_clock_is_an_epoch_change() {
        let mut c = check();
        drive(&mut c, 0, 10);
        let s = at(400, 0, 8.0, 20.0);
        assert!(matches!(
            c.check(&s, s.stamp_ns),
            Err(Fault::PlantEpochChange { seq_to: 0, .. })
        ));
    }

    #[test]
    fn a_future_state_is_refused_and_does_not_poison_the_reference() {
        let mut c = check();
        drive(&mut c, 0, 10);
        // One state stamped +60 s.
        let s = at(60_000 + 400, 10, 8.0, 20.0);
        let f = c.check(&s, 400 * MS).unwrap_err();
        assert!(
            matches!(f, Fault::FutureState { ahead_s } if (ahead_s - 60.0).abs() < 1e-9),
            "{f:?}"
        );
        // The stream goes on as before: no epoch change, no refusal.
        drive(&mut c, 11, 20);
        assert_eq!(c.counters().future, 1);
        assert_eq!(c.counters().epoch_changes, 0);
        // Within the tolerance is fine.
        let s = at(40 * 20 + 40, 20, 16.0, 20.0);
        assert_eq!(c.check(&s, 40 * 20 * MS), Ok(()));
    }

    #[test]
    fn jumps_beyond_physical_limits_are_refused_and_named() {
        for (what, s) in [
            ("position jump", at(440, 11, 1e6, 20.0)),
            ("speed jump", at(440, 11, 8.8, 35.0)),
            ("speed (m/s)", at(440, 11, 8.8, 400.0)),
            ("position (m from origin)", {
                let mut s = at(440, 11, 8.8, 20.0);
                s.y_m = 1e15;
                s
            }),
            ("yaw jump", {
                let mut s = at(440, 11, 8.8, 20.0);
                s.yaw_rad = 1.5;
                s
            }),
        ] {
            let mut c = check();
            drive(&mut c, 0, 11);
            let f = c.check(&s, s.stamp_ns).unwrap_err();
            assert!(f.to_string().contains(what), "{what}: {f}");
            assert!(matches!(f, Fault::ImplausibleState { .. }), "{f:?}");
            // The reference stays the last believed state: the stream carries on.
            drive(&mut c, 11, 15);
            assert_eq!(c.counters().implausible, 1, "{what}");
        }
    }

    #[test]
    fn a_jump_stays_refused_within_an_epoch_until_the_states_agree_again() {
        let mut c = check();
        drive(&mut c, 0, 11);
        for k in 11..40u64 {
            let s = at(40 * k, k, 1e6 + 0.8 * k as f64, 20.0);
            assert!(matches!(
                c.check(&s, s.stamp_ns),
                Err(Fault::ImplausibleState { .. })
            ));
        }
        // An epoch change re-anchors.
        let s = at(0, 0, 1e6, 20.0);
        assert!(matches!(
            c.check(&s, 0),
            Err(Fault::PlantEpochChange { .. })
        ));
        let s = at(40, 1, 1e6 + 0.8, 20.0);
        assert_eq!(c.check(&s, s.stamp_ns), Ok(()));
    }

    #[test]
    fn the_bounds_grow_with_the_time_between_states() {
        let mut c = check();
        drive(&mut c, 0, 11);
        // 2 s later, 50 m further at 25 m/s: plausible (30 m/s^2 allows far more).
        let s = at(400 + 2_000, 12, 8.0 + 50.0, 25.0);
        assert_eq!(c.check(&s, s.stamp_ns), Ok(()));
        // A spin: yaw changes by 3 rad over 1 s at 6 rad/s max: plausible.
        let mut s2 = at(2_400 + 1_000, 13, 58.0 + 20.0, 20.0);
        s2.yaw_rad = 3.0;
        assert_eq!(c.check(&s2, s2.stamp_ns), Ok(()));
        // Yaw wraps: from 3.1 to -3.1 is 0.08 rad, not 6.2.
        let mut s3 = s2;
        s3.stamp_ns += 40 * MS;
        s3.seq += 1;
        s3.x_m += 0.8;
        s3.yaw_rad = 3.1;
        assert_eq!(c.check(&s3, s3.stamp_ns), Ok(()));
        let mut s4 = s3;
        s4.stamp_ns += 40 * MS;
        s4.seq += 1;
        s4.x_m += 0.8;
        s4.yaw_rad = -3.1;
        assert_eq!(c.check(&s4, s4.stamp_ns), Ok(()));
    }

    #[test]
    fn stale_and_non_finite_states_are_refused() {
        let mut c = check();
        let s = at(300, 1, 0.0, 0.0);
        assert!(matches!(
            c.check(&s, 500 * MS),
            Err(Fault::StaleState { age_s }) if (age_s - 0.2).abs() < 1e-9
        ));
        let mut bad = at(500, 2, 0.0, 0.0);
        bad.yaw_rad = f64::NAN;
        assert_eq!(c.check(&bad, 500 * MS), Err(Fault::InvalidState));
        assert_eq!(c.counters().stale, 1);
        assert_eq!(c.counters().invalid, 1);
    }
}
