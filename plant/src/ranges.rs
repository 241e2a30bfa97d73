//! Valid ranges of numeric parameters, and the ranges of the scenario's own keys (issue 9).
//!
//! The machinery ([`Range`], [`Param`], [`check`], [`markdown`]) is shared with the guard
//! (`guard::ranges` re-exports it and adds the guard's tables), so that every numeric key of a
//! scenario (`[vehicle]`, the top level, `[initial]`, `[sensor_noise]`, `[events]`, `[policy]`)
//! and of the guard's configuration is checked the same way, with an error naming the key.
//! docs/live.md ("Valid parameter ranges") carries every table verbatim (a test in
//! `guard::ranges` checks it).
//!
//! The bounds are generous for real vehicles and tight enough that no value inside them can
//! stall the simulation or disable a check: an `events.max_slip_angle_rad` of `1e300` would
//! never report a loss of control, a `vehicle.k_delta_per_s` of `1e9` makes the 1 kHz lag
//! integration unstable, a `vehicle.brake_max_mps2` of `1e6` derives a minimum-risk braking the
//! guard then refuses.

use std::f64::consts::{FRAC_PI_2, PI};
use std::fmt;

/// An interval, each end open or closed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub lo: f64,
    pub lo_open: bool,
    pub hi: f64,
    pub hi_open: bool,
}

impl Range {
    /// `[lo, hi]`.
    pub const fn closed(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            lo_open: false,
            hi,
            hi_open: false,
        }
    }

    /// `(lo, hi]`.
    pub const fn above(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            lo_open: true,
            hi,
            hi_open: false,
        }
    }

    /// `[lo, hi)`.
    pub const fn below(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            lo_open: false,
            hi,
            hi_open: true,
        }
    }

    /// Whether `v` lies in the range (NaN never does).
    pub fn contains(&self, v: f64) -> bool {
        let lo_ok = if self.lo_open {
            v > self.lo
        } else {
            v >= self.lo
        };
        let hi_ok = if self.hi_open {
            v < self.hi
        } else {
            v <= self.hi
        };
        lo_ok && hi_ok
    }
}

/// A number as the messages and docs write it: `1e300`, not three hundred digits.
pub fn show(v: f64) -> String {
    if v == FRAC_PI_2 {
        "pi/2".to_string()
    } else if v == PI {
        "pi".to_string()
    } else if v == -FRAC_PI_2 {
        "-pi/2".to_string()
    } else if v == -PI {
        "-pi".to_string()
    } else if v.is_finite() && v != 0.0 && (v.abs() >= 1e4 || v.abs() < 1e-3) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let num = show;
        write!(
            f,
            "{}{}, {}{}",
            if self.lo_open { '(' } else { '[' },
            num(self.lo),
            num(self.hi),
            if self.hi_open { ')' } else { ']' }
        )
    }
}

/// One parameter: its key as written in the file, and its range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Param {
    pub key: &'static str,
    pub range: Range,
    /// Whether the value must be a whole number.
    pub integer: bool,
}

pub const fn real(key: &'static str, range: Range) -> Param {
    Param {
        key,
        range,
        integer: false,
    }
}

pub const fn int(key: &'static str, lo: f64, hi: f64) -> Param {
    Param {
        key,
        range: Range::closed(lo, hi),
        integer: true,
    }
}

/// A value outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {}: must be {what} in {range}", show(*.value))]
pub struct RangeError {
    pub key: &'static str,
    pub value: f64,
    pub range: Range,
    pub what: &'static str,
}

/// The parameter `key` of `table` (a bug if it is not there: every checked key is listed).
pub fn param(table: &'static [Param], key: &str) -> &'static Param {
    table
        .iter()
        .find(|p| p.key == key)
        .unwrap_or_else(|| panic!("parameter {key} has no range in guard::ranges"))
}

/// Checks `value` against the range of `key` in `table`.
pub fn check(table: &'static [Param], key: &str, value: f64) -> Result<(), RangeError> {
    let p = param(table, key);
    let whole = !p.integer || value.fract() == 0.0;
    if p.range.contains(value) && whole {
        Ok(())
    } else {
        Err(RangeError {
            key: p.key,
            value,
            range: p.range,
            what: if p.integer {
                "a whole number"
            } else {
                "a number"
            },
        })
    }
}

/// Checks every `(key, value)`; the first value out of range is the error.
pub fn check_all(table: &'static [Param], values: &[(&str, f64)]) -> Result<(), RangeError> {
    values.iter().try_for_each(|&(k, v)| check(table, k, v))
}

/// The table as Markdown rows (`| key | range |`), as docs/live.md carries it.
pub fn markdown(table: &[Param], prefix: &str) -> String {
    let mut out = String::from("| key | valid range |\n| --- | --- |\n");
    for p in table {
        let kind = if p.integer { " (whole)" } else { "" };
        out.push_str(&format!("| `{prefix}{}` | {}{kind} |\n", p.key, p.range));
    }
    out
}

impl RangeError {
    /// The requirement without the key, for errors that name the field themselves:
    /// `must be a number in (0, 1e5], got 1e300`.
    pub fn requirement(&self) -> String {
        format!(
            "must be {} in {}, got {}",
            self.what,
            self.range,
            show(self.value)
        )
    }
}

/// `[vehicle]` ([`crate::vehicle::VehicleParams`]), keys relative to the table. Relations
/// (`steering_max_rad < pi/2`, `blend_speed_high_mps > blend_speed_low_mps`, the dynamic
/// model's integration step) are checked after the ranges.
pub const VEHICLE: &[Param] = &[
    real("mass_kg", Range::closed(1.0, 1e5)),
    real("yaw_inertia_kgm2", Range::closed(0.01, 1e6)),
    real("lf_m", Range::closed(0.05, 10.0)),
    real("lr_m", Range::closed(0.05, 10.0)),
    real("c_r", Range::above(0.0, 10.0)),
    real("front_tire.b", Range::above(0.0, 100.0)),
    real("front_tire.c", Range::above(0.0, 10.0)),
    real("front_tire.d", Range::above(0.0, 3.0)),
    real("front_tire.e", Range::closed(-10.0, 1.0)),
    real("rear_tire.b", Range::above(0.0, 100.0)),
    real("rear_tire.c", Range::above(0.0, 10.0)),
    real("rear_tire.d", Range::above(0.0, 3.0)),
    real("rear_tire.e", Range::closed(-10.0, 1.0)),
    real("mu", Range::above(0.0, 3.0)),
    real("steering_max_rad", Range::below(0.01, FRAC_PI_2)),
    real("steering_rate_max_radps", Range::closed(0.01, 100.0)),
    real("k_delta_per_s", Range::closed(0.1, 1000.0)),
    real("accel_max_mps2", Range::above(0.0, 50.0)),
    real("brake_max_mps2", Range::above(0.0, 50.0)),
    real("drag_per_m", Range::closed(0.0, 0.1)),
    real("rolling_resistance_mps2", Range::closed(0.0, 10.0)),
    real("blend_speed_low_mps", Range::closed(0.0, 50.0)),
    real("blend_speed_high_mps", Range::above(0.0, 100.0)),
];

/// A scenario's top level, `[initial]`, `[sensor_noise]` and `[events]`
/// ([`crate::scenario::Scenario`]). `substep_s` is further bounded by the vehicle model (at
/// most [`crate::sim::MAX_DYNAMIC_SUBSTEP_S`] for the dynamic one), `initial.steering_rad` by
/// the vehicle's steering limit. The track, the computation-delay model and `[guard]` have
/// their own checks.
pub const SCENARIO: &[Param] = &[
    real("t_a_s", Range::closed(0.0, crate::sim::MAX_T_A_S)),
    real("substep_s", Range::closed(1e-6, 1.0)),
    real("duration_s", Range::above(0.0, MAX_DURATION_S)),
    int("laps", 1.0, MAX_LAPS as f64),
    real("target_speed_mps", Range::above(0.0, MAX_SPEED_MPS)),
    real("initial.speed_mps", Range::closed(0.0, MAX_SPEED_MPS)),
    real("initial.steering_rad", Range::below(-FRAC_PI_2, FRAC_PI_2)),
    real("initial.s_m", Range::closed(-1e7, 1e7)),
    real("initial.lateral_offset_m", Range::closed(-1000.0, 1000.0)),
    real("initial.heading_offset_rad", Range::closed(-PI, PI)),
    real("initial.x_m", Range::closed(-1e7, 1e7)),
    real("initial.y_m", Range::closed(-1e7, 1e7)),
    real("initial.yaw_rad", Range::closed(-1000.0, 1000.0)),
    real("sensor_noise.position_m", Range::closed(0.0, 10.0)),
    real("sensor_noise.yaw_rad", Range::closed(0.0, 1.0)),
    real("sensor_noise.speed_mps", Range::closed(0.0, 10.0)),
    real(
        "sensor_noise.lateral_velocity_mps",
        Range::closed(0.0, 10.0),
    ),
    real("sensor_noise.yaw_rate_radps", Range::closed(0.0, 10.0)),
    real("sensor_noise.steering_rad", Range::closed(0.0, 1.0)),
    real("events.off_track_margin_m", Range::closed(-100.0, 100.0)),
    real("events.max_slip_angle_rad", Range::above(0.0, FRAC_PI_2)),
    real("events.max_heading_error_rad", Range::above(0.0, PI)),
    real("events.min_speed_mps", Range::closed(0.0, MAX_SPEED_MPS)),
];

/// A scenario's `[policy]` table (`policy_example::unguarded::PolicyTable`).
pub const POLICY: &[Param] = &[
    real("policy.control_period_s", Range::above(0.0, 1.0)),
    real("policy.lateral_accel_limit_mps2", Range::above(0.0, 100.0)),
];

/// The longest run a scenario may ask for, simulated seconds (a bound, so a typo cannot ask
/// for centuries).
pub const MAX_DURATION_S: f64 = 1e5;
/// The most laps a scenario may ask for.
pub const MAX_LAPS: u32 = 1000;
/// The fastest cruise a scenario may ask for, m/s (540 km/h).
pub const MAX_SPEED_MPS: f64 = 150.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_have_the_documented_ends_and_refuse_nan() {
        let r = Range::above(0.0, 1.0);
        assert!(!r.contains(0.0) && r.contains(1e-300) && r.contains(1.0) && !r.contains(1.1));
        assert!(!r.contains(f64::NAN) && !r.contains(f64::INFINITY));
        assert_eq!(r.to_string(), "(0, 1]");
        assert_eq!(Range::below(-50.0, 0.0).to_string(), "[-50, 0)");
        assert_eq!(Range::closed(0.0, 1e7).to_string(), "[0, 1e7]");
        assert_eq!(Range::closed(0.01, FRAC_PI_2).to_string(), "[0.01, pi/2]");
    }

    #[test]
    fn keys_are_unique_and_every_preset_is_inside_the_vehicle_ranges() {
        for t in [VEHICLE, SCENARIO, POLICY] {
            for (i, p) in t.iter().enumerate() {
                assert!(t[i + 1..].iter().all(|q| q.key != p.key), "{}", p.key);
                assert!(p.range.lo < p.range.hi, "{}", p.key);
            }
        }
        for name in crate::vehicle::PRESET_NAMES {
            crate::vehicle::VehicleParams::preset(name)
                .unwrap()
                .validate()
                .unwrap_or_else(|e| panic!("{name}: {e:?}"));
        }
    }
}
