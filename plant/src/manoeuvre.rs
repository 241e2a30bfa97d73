//! The identification manoeuvre (issue 17): a seeded sequence of steering steps at a few
//! safe speeds, after a full-lock phase at walking pace, that makes a log from which
//! `guard identify` fits the dead time, the steering lag, the steering limits and the yaw
//! gain over speed. [`run`] drives the simulated plant through it and records the plain CSV
//! `guard identify` reads (`time_s, cmd_steering_rad, steering_rad, speed_mps,
//! yaw_rate_radps`: the command as sent, the rest measured).
//!
//! The same sequence on a real car (docs/identify.md, "Excitation"): on a closed, empty area,
//! (1) at walking pace, full-lock steps left and right, each held [`Manoeuvre::lock_hold_s`]
//! (the steering limits); (2) at each speed of [`Manoeuvre::speeds_mps`], steering steps
//! alternating left and right of random size up to [`Manoeuvre::step_max_rad`] (a lateral
//! acceleration of `v^2 step / L`, 1.3 m/s^2 at the defaults for a 2.7 m wheelbase at 8 m/s),
//! each held long enough for the yaw rate to settle (the yaw-gain windows).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::sim::{InitialState, Plant, PlantConfig, SimError};
use crate::vehicle::VehicleParams;

/// The manoeuvre's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Manoeuvre {
    /// Full-lock phase: this speed, m/s (0: skip the phase).
    pub lock_speed_mps: f64,
    /// Commanded angle of the full-lock steps, rad (beyond the actuator's limit, which clamps it).
    pub lock_command_rad: f64,
    pub lock_hold_s: f64,
    /// Full-lock steps (alternating left and right).
    pub lock_steps: usize,
    /// The step phase's speeds, m/s, one segment each.
    pub speeds_mps: Vec<f64>,
    /// Steps per speed.
    pub steps_per_speed: usize,
    /// Largest steering of the step phase, rad; each step changes the command by a random
    /// amount, log-uniform in `[0.1, 1] step_max_rad`, of random sign, kept within it.
    pub step_max_rad: f64,
    /// Each step is held for a random time in this range, s.
    pub hold_s: (f64, f64),
    /// Time to reach each new speed before its steps begin, s.
    pub settle_s: f64,
    /// Sample (and command) rate, Hz.
    pub rate_hz: f64,
    /// Quantisation of the measured steering and yaw rate (0: none), rad and rad/s.
    pub quantisation_rad: f64,
    pub seed: u64,
}

impl Default for Manoeuvre {
    fn default() -> Self {
        Self {
            lock_speed_mps: 2.0,
            lock_command_rad: 1.0,
            lock_hold_s: 1.5,
            lock_steps: 4,
            speeds_mps: vec![8.0, 12.0, 16.0],
            steps_per_speed: 10,
            step_max_rad: 0.05,
            hold_s: (1.2, 2.0),
            settle_s: 3.0,
            rate_hz: 100.0,
            quantisation_rad: 0.0,
            seed: 1,
        }
    }
}

/// One logged sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub time_s: f64,
    /// The command sent at this sample (held until the next).
    pub cmd_steering_rad: f64,
    pub steering_rad: f64,
    pub speed_mps: f64,
    pub yaw_rate_radps: f64,
}

/// The header of the plain CSV [`to_csv`] writes.
pub const CSV_HEADER: &str = "time_s,cmd_steering_rad,steering_rad,speed_mps,yaw_rate_radps";

/// A segment of the plan: hold this steering at this target speed for this long.
#[derive(Clone, Copy, Debug)]
struct Segment {
    steering_rad: f64,
    speed_mps: f64,
    duration_s: f64,
}

fn plan(m: &Manoeuvre) -> Vec<Segment> {
    let mut rng = ChaCha8Rng::seed_from_u64(m.seed);
    let mut out = Vec::new();
    if m.lock_speed_mps > 0.0 {
        out.push(Segment {
            steering_rad: 0.0,
            speed_mps: m.lock_speed_mps,
            duration_s: m.settle_s,
        });
        for i in 0..m.lock_steps {
            let s = if i % 2 == 0 { 1.0 } else { -1.0 };
            out.push(Segment {
                steering_rad: s * m.lock_command_rad,
                speed_mps: m.lock_speed_mps,
                duration_s: m.lock_hold_s,
            });
        }
    }
    for &v in &m.speeds_mps {
        out.push(Segment {
            steering_rad: 0.0,
            speed_mps: v,
            duration_s: m.settle_s,
        });
        let mut value: f64 = 0.0;
        for _ in 0..m.steps_per_speed {
            // A change of log-uniform size in [0.1, 1] step_max, of random sign, kept within
            // +-step_max: small changes show the lag where a large one is rate limited.
            let size = m.step_max_rad * (0.1f64.ln() * rng.random_range(0.0..=1.0)).exp();
            let mut sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            if (value + sign * size).abs() > m.step_max_rad {
                sign = -sign;
            }
            value += sign * size;
            let hold = rng.random_range(m.hold_s.0..=m.hold_s.1.max(m.hold_s.0));
            out.push(Segment {
                steering_rad: value,
                speed_mps: v,
                duration_s: hold,
            });
        }
    }
    out.push(Segment {
        steering_rad: 0.0,
        speed_mps: m.speeds_mps.last().copied().unwrap_or(0.0),
        duration_s: 1.0,
    });
    out
}

/// Total length of the manoeuvre, s.
pub fn duration_s(m: &Manoeuvre) -> f64 {
    plan(m).iter().map(|s| s.duration_s).sum()
}

fn quantise(x: f64, q: f64) -> f64 {
    if q > 0.0 {
        (x / q).round() * q
    } else {
        x
    }
}

/// Drives a plant of `vehicle` (with `cfg`'s `t_a`, noise and seed) through the manoeuvre,
/// starting at the first segment's speed, and returns the log. The speed is held by a
/// proportional controller on the measured speed.
pub fn run(
    vehicle: VehicleParams,
    cfg: PlantConfig,
    m: &Manoeuvre,
) -> Result<Vec<Sample>, SimError> {
    if !(m.rate_hz.is_finite() && m.rate_hz > 0.0 && m.rate_hz <= 10_000.0) {
        return Err(SimError::Config {
            field: "manoeuvre.rate_hz".into(),
            reason: format!("must be in (0, 10000], got {}", m.rate_hz),
        });
    }
    let segments = plan(m);
    let first_v = segments.first().map_or(0.0, |s| s.speed_mps);
    let mut plant = Plant::new(
        vehicle,
        cfg,
        InitialState {
            speed_mps: first_v,
            ..InitialState::default()
        },
    )?;
    let period_ns = (1e9 / m.rate_hz).round() as u64;
    let mut out = Vec::new();
    let mut t_ns: u64 = 0;
    for seg in &segments {
        let end_ns = t_ns + (seg.duration_s * 1e9).round() as u64;
        while t_ns < end_ns {
            plant.advance_to(t_ns)?;
            let s = plant.measure();
            let accel = (1.5 * (seg.speed_mps - s.speed_mps)).clamp(-3.0, 2.0);
            plant.send_command(seg.steering_rad, accel)?;
            out.push(Sample {
                time_s: t_ns as f64 * 1e-9,
                cmd_steering_rad: seg.steering_rad,
                steering_rad: quantise(s.steering_actual_rad, m.quantisation_rad),
                speed_mps: s.speed_mps,
                yaw_rate_radps: quantise(s.yaw_rate_radps, m.quantisation_rad),
            });
            t_ns += period_ns;
        }
    }
    Ok(out)
}

/// The log as the plain CSV of `guard identify` ([`CSV_HEADER`]).
pub fn to_csv(samples: &[Sample]) -> String {
    let mut s = String::with_capacity(samples.len() * 64);
    s.push_str(CSV_HEADER);
    s.push('\n');
    for x in samples {
        s.push_str(&format!(
            "{:.6},{},{},{},{}\n",
            x.time_s, x.cmd_steering_rad, x.steering_rad, x.speed_mps, x.yaw_rate_radps
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plan_is_seeded_and_as_long_as_it_says() {
        let m = Manoeuvre::default();
        let a = run(VehicleParams::prius(), PlantConfig::default(), &m).unwrap();
        let b = run(VehicleParams::prius(), PlantConfig::default(), &m).unwrap();
        assert_eq!(a, b);
        let d = duration_s(&m);
        // Each segment rounds up to whole samples.
        let segments = plan(&m).len() as f64;
        assert!(
            (a.len() as f64 - d * m.rate_hz).abs() <= segments,
            "{} vs {d}",
            a.len()
        );
        // The speeds are reached.
        let top = a.iter().fold(0.0f64, |x, s| x.max(s.speed_mps));
        assert!((top - 16.0).abs() < 1.0, "{top}");
    }
}
