//! Fixed-size messages sent zero-copy over shared memory.
//!
//! Every type is `#[repr(C)]`, holds only `f64`, `u64`, `u32` and byte arrays, has explicit
//! padding, and carries an explicit iceoryx2 `type_name` so that processes written in other
//! languages (C, Python `ctypes`) can open the same services. Times are plant times in
//! nanoseconds (`_ns`, `u64`) or durations in seconds (`_s`, `f64`); angles in radians.
//!
//! The plant is the time authority: every state carries the plant time of its measurement, and
//! every command says from which plant time on it is valid.

use iceoryx2::prelude::ZeroCopySend;

/// Bytes available for a policy name in fixed-size messages (UTF-8, NUL-padded).
pub const POLICY_NAME_CAPACITY: usize = 32;

/// One measurement of the vehicle, published by the plant.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("delayguard::VehicleState")]
#[repr(C)]
pub struct VehicleState {
    /// Plant time of the measurement, nanoseconds since the plant started.
    pub stamp_ns: u64,
    /// Strictly increasing per plant run.
    pub seq: u64,
    /// Position in the world frame, metres.
    pub x_m: f64,
    pub y_m: f64,
    /// Heading, radians, counter-clockwise from the world x axis.
    pub yaw_rad: f64,
    /// Longitudinal speed in the body frame, metres per second.
    pub speed_mps: f64,
    /// Lateral velocity in the body frame, metres per second (positive to the left).
    pub lateral_velocity_mps: f64,
    /// Yaw rate, radians per second (positive counter-clockwise).
    pub yaw_rate_radps: f64,
    /// Actual (lagged) road-wheel steering angle, radians (positive to the left).
    pub steering_actual_rad: f64,
    /// Bit set of `VehicleState::FLAG_*`.
    pub flags: u32,
    pub _pad: u32,
}

impl VehicleState {
    /// The vehicle is outside the track bounds.
    pub const FLAG_OFF_TRACK: u32 = 1 << 0;
    /// Slip or heading error beyond the loss-of-control thresholds.
    pub const FLAG_LOSS_OF_CONTROL: u32 = 1 << 1;
    /// The plant is executing its own safe stop (no command within its timeout).
    pub const FLAG_SAFE_STOP: u32 = 1 << 2;

    /// All kinematic fields are finite numbers.
    pub fn is_finite(&self) -> bool {
        [
            self.x_m,
            self.y_m,
            self.yaw_rad,
            self.speed_mps,
            self.lateral_velocity_mps,
            self.yaw_rate_radps,
            self.steering_actual_rad,
        ]
        .iter()
        .all(|v| v.is_finite())
    }
}

/// Who produced a command (`ActuatorCommand::source`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandSource {
    /// The guard's compensated plan for the primary policy.
    Primary = 0,
    /// The guard's compensated plan for the backup policy.
    Backup = 1,
    /// The guard's minimum-risk manoeuvre (brake, steering held).
    MinimumRisk = 2,
    /// The policy's own command forwarded without compensation (unguarded baseline).
    Passthrough = 3,
    /// A test peer or a tool.
    External = 4,
}

impl CommandSource {
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Primary,
            1 => Self::Backup,
            2 => Self::MinimumRisk,
            3 => Self::Passthrough,
            4 => Self::External,
            _ => return None,
        })
    }
}

/// An actuator command, published by the guard's pre-compensator to the plant.
///
/// The plant receives it, queues it for the actuator command-processing delay `t_a`, and then
/// holds it (zero-order hold) until the next one is applied.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("delayguard::ActuatorCommand")]
#[repr(C)]
pub struct ActuatorCommand {
    /// Strictly increasing per publisher.
    pub seq: u64,
    /// Plant time from which the command is meant to be valid, nanoseconds (its buffer slot).
    pub valid_from_ns: u64,
    /// Desired road-wheel steering angle, radians (positive to the left).
    pub steering_rad: f64,
    /// Desired longitudinal acceleration, metres per second squared (negative brakes).
    pub accel_mps2: f64,
    /// A `CommandSource` as `u32`.
    pub source: u32,
    /// Bit set of `ActuatorCommand::FLAG_*`.
    pub flags: u32,
}

impl ActuatorCommand {
    /// The safety envelope clamped at least one channel of this command.
    pub const FLAG_CLAMPED: u32 = 1 << 0;

    pub fn is_finite(&self) -> bool {
        self.steering_rad.is_finite() && self.accel_mps2.is_finite()
    }
}

/// A query from the guard to a policy: "what would you command in this state?"
///
/// Policies must answer as a pure function of `state` (the guard rolls a policy out over
/// predicted states and relies on getting the same answer for the same state).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("delayguard::PolicyQuery")]
#[repr(C)]
pub struct PolicyQuery {
    /// Unique per guard run; echoed in the answer.
    pub query_id: u64,
    /// The guard cycle this query belongs to.
    pub cycle_id: u64,
    /// The (predicted) state to act on.
    pub state: VehicleState,
}

/// Whether a policy could answer (`PolicyAction::status`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PolicyStatus {
    Ok = 0,
    /// The policy could not act on this state (e.g. far off its track).
    CannotAct = 1,
    /// Internal failure.
    Error = 2,
}

/// A policy's answer to a `PolicyQuery`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("delayguard::PolicyAction")]
#[repr(C)]
pub struct PolicyAction {
    /// The `query_id` being answered.
    pub query_id: u64,
    /// Desired road-wheel steering angle, radians.
    pub steering_rad: f64,
    /// Desired longitudinal acceleration, metres per second squared.
    pub accel_mps2: f64,
    /// A `PolicyStatus` as `u32`.
    pub status: u32,
    pub _pad: u32,
}

/// What the guard is currently forwarding (`GuardTelemetry::mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[repr(u32)]
pub enum GuardMode {
    /// Compensated plans from the primary policy.
    Primary = 0,
    /// Compensated plans from the backup policy (the primary failed).
    Backup = 1,
    /// Minimum-risk manoeuvre: rest of the safe buffer, then brake to a stop.
    MinimumRisk = 2,
    /// Unguarded baseline: the policy's own command, no compensation.
    Passthrough = 3,
}

impl GuardMode {
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Primary,
            1 => Self::Backup,
            2 => Self::MinimumRisk,
            3 => Self::Passthrough,
            _ => return None,
        })
    }
}

/// One record per guard cycle, published on the telemetry service.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("delayguard::GuardTelemetry")]
#[repr(C)]
pub struct GuardTelemetry {
    pub cycle_id: u64,
    /// Plant time of the state this cycle planned from, nanoseconds.
    pub state_stamp_ns: u64,
    /// Measured computation time of the previous cycle, seconds.
    pub tc_observed_s: f64,
    /// Local upper bound on this cycle's computation time, seconds (t̂_c).
    pub tc_estimate_s: f64,
    /// Estimated total delay t̂_d = t̂_c + t_a, seconds.
    pub td_estimate_s: f64,
    /// Filter prediction x_{n|n-1}, seconds (NaN for estimators without one).
    pub filter_prediction_s: f64,
    /// Filter prior variance p_{n|n-1}, s^2.
    pub filter_p_s2: f64,
    /// Process noise variance q, s^2.
    pub filter_q_s2: f64,
    /// Measurement noise variance r, s^2.
    pub filter_r_s2: f64,
    /// Process model gamma = [gamma_0, gamma_1 (seconds)].
    pub filter_gamma: [f64; 2],
    /// Wall time the Plan-B QP took, seconds.
    pub qp_solve_time_s: f64,
    /// Interior-point iterations of the QP.
    pub qp_iterations: u32,
    /// 0 solved, 1 almost solved, 2 failed or not run.
    pub qp_status: u32,
    /// A `GuardMode` as `u32`.
    pub mode: u32,
    /// Number of transitions into a fallback mode so far.
    pub fallback_count: u32,
    /// Plans that arrived after their first slot had started, so far.
    pub late_plans: u64,
    /// Commands the safety envelope clamped, so far.
    pub clamped_commands: u64,
    /// Name of the policy whose plan is being executed (UTF-8, NUL-padded).
    pub active_policy: [u8; POLICY_NAME_CAPACITY],
    /// Bit set of `GuardTelemetry::FAULT_*`: the faults seen this cycle.
    pub faults: u32,
    pub _pad: u32,
}

impl GuardTelemetry {
    pub const QP_SOLVED: u32 = 0;
    pub const QP_ALMOST_SOLVED: u32 = 1;
    pub const QP_FAILED: u32 = 2;

    /// The policy planned with (or probed) failed: timeout, dead, invalid or cannot act.
    pub const FAULT_POLICY: u32 = 1 << 0;
    /// The cycle overran its deadline.
    pub const FAULT_CYCLE_OVERRUN: u32 = 1 << 1;
    /// The plant state was older than the stale bound.
    pub const FAULT_STALE_STATE: u32 = 1 << 2;
    /// The plant state was not finite.
    pub const FAULT_INVALID_STATE: u32 = 1 << 3;
    /// The plant's stamp or sequence number went back (a restart): resynchronised.
    pub const FAULT_PLANT_EPOCH: u32 = 1 << 4;
    /// The plant state was stamped in the future beyond the tolerance.
    pub const FAULT_FUTURE_STATE: u32 = 1 << 5;
    /// The plant state jumped implausibly (position, speed, yaw) or was out of bounds.
    pub const FAULT_IMPLAUSIBLE_STATE: u32 = 1 << 6;
    /// The Plan-B QP found no solution: nothing was planned this cycle.
    pub const FAULT_QP_FAILED: u32 = 1 << 7;
    /// No new plant state for the configured timeout: the plant is gone.
    pub const FAULT_PLANT_LOST: u32 = 1 << 8;
    /// The guard's clock resynchronised on a new plant timebase this cycle.
    pub const FAULT_CLOCK_RESYNC: u32 = 1 << 9;

    /// The active policy's name, up to the first NUL (lossy on invalid UTF-8).
    pub fn active_policy_name(&self) -> String {
        name_from_bytes(&self.active_policy)
    }
}

/// Encodes `name` NUL-padded into a fixed array; `None` if it does not fit.
pub fn name_to_bytes(name: &str) -> Option<[u8; POLICY_NAME_CAPACITY]> {
    let bytes = name.as_bytes();
    if bytes.len() > POLICY_NAME_CAPACITY || bytes.contains(&0) {
        return None;
    }
    let mut out = [0u8; POLICY_NAME_CAPACITY];
    out[..bytes.len()].copy_from_slice(bytes);
    Some(out)
}

/// Decodes a NUL-padded name.
pub fn name_from_bytes(bytes: &[u8; POLICY_NAME_CAPACITY]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    // The layout is a contract with other languages: these numbers are in the README table.
    #[test]
    fn vehicle_state_layout() {
        assert_eq!(size_of::<VehicleState>(), 80);
        assert_eq!(align_of::<VehicleState>(), 8);
        assert_eq!(offset_of!(VehicleState, stamp_ns), 0);
        assert_eq!(offset_of!(VehicleState, seq), 8);
        assert_eq!(offset_of!(VehicleState, x_m), 16);
        assert_eq!(offset_of!(VehicleState, y_m), 24);
        assert_eq!(offset_of!(VehicleState, yaw_rad), 32);
        assert_eq!(offset_of!(VehicleState, speed_mps), 40);
        assert_eq!(offset_of!(VehicleState, lateral_velocity_mps), 48);
        assert_eq!(offset_of!(VehicleState, yaw_rate_radps), 56);
        assert_eq!(offset_of!(VehicleState, steering_actual_rad), 64);
        assert_eq!(offset_of!(VehicleState, flags), 72);
        assert_eq!(offset_of!(VehicleState, _pad), 76);
    }

    #[test]
    fn actuator_command_layout() {
        assert_eq!(size_of::<ActuatorCommand>(), 40);
        assert_eq!(align_of::<ActuatorCommand>(), 8);
        assert_eq!(offset_of!(ActuatorCommand, seq), 0);
        assert_eq!(offset_of!(ActuatorCommand, valid_from_ns), 8);
        assert_eq!(offset_of!(ActuatorCommand, steering_rad), 16);
        assert_eq!(offset_of!(ActuatorCommand, accel_mps2), 24);
        assert_eq!(offset_of!(ActuatorCommand, source), 32);
        assert_eq!(offset_of!(ActuatorCommand, flags), 36);
    }

    #[test]
    fn policy_query_layout() {
        assert_eq!(size_of::<PolicyQuery>(), 96);
        assert_eq!(align_of::<PolicyQuery>(), 8);
        assert_eq!(offset_of!(PolicyQuery, query_id), 0);
        assert_eq!(offset_of!(PolicyQuery, cycle_id), 8);
        assert_eq!(offset_of!(PolicyQuery, state), 16);
    }

    #[test]
    fn policy_action_layout() {
        assert_eq!(size_of::<PolicyAction>(), 32);
        assert_eq!(align_of::<PolicyAction>(), 8);
        assert_eq!(offset_of!(PolicyAction, query_id), 0);
        assert_eq!(offset_of!(PolicyAction, steering_rad), 8);
        assert_eq!(offset_of!(PolicyAction, accel_mps2), 16);
        assert_eq!(offset_of!(PolicyAction, status), 24);
        assert_eq!(offset_of!(PolicyAction, _pad), 28);
    }

    #[test]
    fn guard_telemetry_layout() {
        assert_eq!(size_of::<GuardTelemetry>(), 168);
        assert_eq!(align_of::<GuardTelemetry>(), 8);
        assert_eq!(offset_of!(GuardTelemetry, cycle_id), 0);
        assert_eq!(offset_of!(GuardTelemetry, state_stamp_ns), 8);
        assert_eq!(offset_of!(GuardTelemetry, tc_observed_s), 16);
        assert_eq!(offset_of!(GuardTelemetry, tc_estimate_s), 24);
        assert_eq!(offset_of!(GuardTelemetry, td_estimate_s), 32);
        assert_eq!(offset_of!(GuardTelemetry, filter_prediction_s), 40);
        assert_eq!(offset_of!(GuardTelemetry, filter_p_s2), 48);
        assert_eq!(offset_of!(GuardTelemetry, filter_q_s2), 56);
        assert_eq!(offset_of!(GuardTelemetry, filter_r_s2), 64);
        assert_eq!(offset_of!(GuardTelemetry, filter_gamma), 72);
        assert_eq!(offset_of!(GuardTelemetry, qp_solve_time_s), 88);
        assert_eq!(offset_of!(GuardTelemetry, qp_iterations), 96);
        assert_eq!(offset_of!(GuardTelemetry, qp_status), 100);
        assert_eq!(offset_of!(GuardTelemetry, mode), 104);
        assert_eq!(offset_of!(GuardTelemetry, fallback_count), 108);
        assert_eq!(offset_of!(GuardTelemetry, late_plans), 112);
        assert_eq!(offset_of!(GuardTelemetry, clamped_commands), 120);
        assert_eq!(offset_of!(GuardTelemetry, active_policy), 128);
        assert_eq!(offset_of!(GuardTelemetry, faults), 160);
        assert_eq!(offset_of!(GuardTelemetry, _pad), 164);
    }

    #[test]
    fn type_names_are_explicit_and_stable() {
        use iceoryx2::prelude::ZeroCopySend;
        // Other-language clients open services by these names.
        unsafe {
            assert_eq!(VehicleState::type_name(), "delayguard::VehicleState");
            assert_eq!(ActuatorCommand::type_name(), "delayguard::ActuatorCommand");
            assert_eq!(PolicyQuery::type_name(), "delayguard::PolicyQuery");
            assert_eq!(PolicyAction::type_name(), "delayguard::PolicyAction");
            assert_eq!(GuardTelemetry::type_name(), "delayguard::GuardTelemetry");
        }
    }

    #[test]
    fn names_round_trip_and_reject_overlong() {
        let b = name_to_bytes("mlp_primary").unwrap();
        assert_eq!(name_from_bytes(&b), "mlp_primary");
        assert!(name_to_bytes(&"x".repeat(POLICY_NAME_CAPACITY + 1)).is_none());
        assert!(name_to_bytes("a\0b").is_none());
        let full = "y".repeat(POLICY_NAME_CAPACITY);
        assert_eq!(name_from_bytes(&name_to_bytes(&full).unwrap()), full);
    }

    #[test]
    fn enums_round_trip_through_u32() {
        for s in [
            CommandSource::Primary,
            CommandSource::Backup,
            CommandSource::MinimumRisk,
            CommandSource::Passthrough,
            CommandSource::External,
        ] {
            assert_eq!(CommandSource::from_u32(s as u32), Some(s));
        }
        assert_eq!(CommandSource::from_u32(99), None);
        for m in [
            GuardMode::Primary,
            GuardMode::Backup,
            GuardMode::MinimumRisk,
            GuardMode::Passthrough,
        ] {
            assert_eq!(GuardMode::from_u32(m as u32), Some(m));
        }
        assert_eq!(GuardMode::from_u32(7), None);
    }

    #[test]
    fn finiteness_checks() {
        let mut s = VehicleState::default();
        assert!(s.is_finite());
        s.yaw_rad = f64::NAN;
        assert!(!s.is_finite());
        let mut c = ActuatorCommand::default();
        assert!(c.is_finite());
        c.accel_mps2 = f64::INFINITY;
        assert!(!c.is_finite());
    }
}
