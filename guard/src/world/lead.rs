//! A scripted lead vehicle: PI speed control to a piecewise-constant speed profile along a
//! path, as the authors drive the other car of Experiment B
//! (`FrenetOptimalTrajectory/frenet_optimal_trajectory.py`: `kp = 0.75`, `ki = 1e-4`, pedal
//! clipped to ±0.9, target 7 m/s then 1 m/s).
//!
//! The pedal's effect is the authors' own longitudinal model of the Gazebo Prius
//! (`mpc_robust.py`: `v̇ = K_a·pedal + K_f`, `K_a = 4.25 m/s²`, `K_f = −0.25 m/s²`), with the
//! same gain for braking as their MPC assumes; the real Prius brake rate is not in their code,
//! so [`PedalResponse::brake_mps2_per_pedal`] is a parameter (the experiments sweep it). The
//! speed never goes negative. The controller runs every `control_period_s` and holds its pedal
//! in between (zero-order hold); the integral accumulates `error · period`.

use serde::{Deserialize, Serialize};

use super::geometry::{Footprint, Pose2};
use super::path::Polyline;
use crate::plan_a::polygon::ConvexPolygon;

/// A malformed lead-vehicle specification.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LeadError {
    #[error("lead {field}: {why}")]
    Invalid { field: &'static str, why: String },
}

fn bad(field: &'static str, why: impl Into<String>) -> LeadError {
    LeadError::Invalid {
        field,
        why: why.into(),
    }
}

/// Target speed over time: `(from_s, target_mps)` steps, the first at `t = 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeedProfile {
    pub steps: Vec<(f64, f64)>,
}

impl SpeedProfile {
    /// The authors' lead of Experiment B: 7 m/s, 1 m/s from `brake_at_s` (5 s in their code,
    /// 4 s in the paper), 5 m/s again from 150 s.
    pub fn authors_exp_b(brake_at_s: f64) -> Self {
        Self {
            steps: vec![(0.0, 7.0), (brake_at_s, 1.0), (150.0, 5.0)],
        }
    }

    pub fn validate(&self) -> Result<(), LeadError> {
        if self.steps.first().is_none_or(|s| s.0 != 0.0) {
            return Err(bad("speed_profile", "the first step must start at t = 0"));
        }
        for (i, (t, v)) in self.steps.iter().enumerate() {
            if !(t.is_finite() && v.is_finite() && *v >= 0.0) {
                return Err(bad(
                    "speed_profile",
                    format!("step {i}: ({t}, {v}) not finite or negative speed"),
                ));
            }
            if i > 0 && *t <= self.steps[i - 1].0 {
                return Err(bad(
                    "speed_profile",
                    format!("step {i}: times not increasing"),
                ));
            }
        }
        Ok(())
    }

    pub fn target_mps(&self, t_s: f64) -> f64 {
        self.steps
            .iter()
            .take_while(|(from, _)| *from <= t_s)
            .last()
            .map_or(self.steps[0].1, |s| s.1)
    }
}

/// PI gains and the pedal clip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PiGains {
    pub kp_per_mps: f64,
    pub ki_per_m: f64,
    pub pedal_limit: f64,
}

impl Default for PiGains {
    /// The authors' values.
    fn default() -> Self {
        Self {
            kp_per_mps: 0.75,
            ki_per_m: 1e-4,
            pedal_limit: 0.9,
        }
    }
}

/// Acceleration from pedal `p ∈ [-1, 1]`: `gain · p − drag` (throttle or brake gain by sign).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PedalResponse {
    pub throttle_mps2_per_pedal: f64,
    pub brake_mps2_per_pedal: f64,
    /// Rolling and air drag while moving (the authors' `−K_f`).
    pub drag_mps2: f64,
}

impl Default for PedalResponse {
    /// The authors' model: `K_a = 4.25` both ways, `K_f = −0.25`.
    fn default() -> Self {
        Self {
            throttle_mps2_per_pedal: 4.25,
            brake_mps2_per_pedal: 4.25,
            drag_mps2: 0.25,
        }
    }
}

impl PedalResponse {
    /// At standstill a negative result only holds the car ([`plant::kinematic::travel_m`]
    /// never reverses).
    pub fn accel_mps2(&self, pedal: f64) -> f64 {
        let gain = if pedal >= 0.0 {
            self.throttle_mps2_per_pedal
        } else {
            self.brake_mps2_per_pedal
        };
        gain * pedal - self.drag_mps2
    }
}

/// The lead vehicle's whole specification.
#[derive(Debug, Clone, PartialEq)]
pub struct LeadSpec {
    pub path: Polyline,
    pub start_s_m: f64,
    pub start_v_mps: f64,
    pub profile: SpeedProfile,
    pub gains: PiGains,
    pub response: PedalResponse,
    pub control_period_s: f64,
    pub footprint: Footprint,
}

/// The lead vehicle's state on its path.
#[derive(Debug, Clone, PartialEq)]
pub struct LeadVehicle {
    spec: LeadSpec,
    s_m: f64,
    v_mps: f64,
    pedal: f64,
    integral_m: f64,
    /// Index of the next controller update, at `index · control_period_s` (a counter, so
    /// the update times do not drift by repeated addition).
    next_control: u64,
}

impl LeadVehicle {
    pub fn new(spec: LeadSpec) -> Result<Self, LeadError> {
        spec.profile.validate()?;
        let g = &spec.gains;
        if !(g.kp_per_mps.is_finite() && g.kp_per_mps >= 0.0) {
            return Err(bad(
                "kp",
                format!("{} not finite and non-negative", g.kp_per_mps),
            ));
        }
        if !(g.ki_per_m.is_finite() && g.ki_per_m >= 0.0) {
            return Err(bad(
                "ki",
                format!("{} not finite and non-negative", g.ki_per_m),
            ));
        }
        if !(g.pedal_limit > 0.0 && g.pedal_limit <= 1.0) {
            return Err(bad(
                "pedal_limit",
                format!("{} not in (0, 1]", g.pedal_limit),
            ));
        }
        let r = &spec.response;
        for (field, v) in [
            ("throttle_mps2_per_pedal", r.throttle_mps2_per_pedal),
            ("brake_mps2_per_pedal", r.brake_mps2_per_pedal),
            ("drag_mps2", r.drag_mps2),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, format!("{v} not finite and non-negative")));
            }
        }
        if !(spec.control_period_s.is_finite() && spec.control_period_s > 0.0) {
            return Err(bad(
                "control_period_s",
                format!("{} not positive", spec.control_period_s),
            ));
        }
        if !(spec.start_s_m.is_finite() && spec.start_v_mps.is_finite() && spec.start_v_mps >= 0.0)
        {
            return Err(bad(
                "start",
                "position or speed not finite, or speed negative",
            ));
        }
        Ok(Self {
            s_m: spec.start_s_m,
            v_mps: spec.start_v_mps,
            pedal: 0.0,
            integral_m: 0.0,
            next_control: 0,
            spec,
        })
    }

    pub fn spec(&self) -> &LeadSpec {
        &self.spec
    }

    pub fn s_m(&self) -> f64 {
        self.s_m
    }

    pub fn v_mps(&self) -> f64 {
        self.v_mps
    }

    pub fn pedal(&self) -> f64 {
        self.pedal
    }

    pub fn pose(&self) -> Pose2 {
        self.spec.path.pose_at(self.s_m)
    }

    pub fn outline(&self) -> ConvexPolygon {
        self.spec.footprint.at(&self.pose())
    }

    /// Advance from `t_s` to `t_s + dt_s`: controller updates due in `[t_s, t_s + dt_s)`
    /// happen at their times, the pedal is held between them, the speed is integrated exactly
    /// (piecewise-constant acceleration, stopping at zero).
    pub fn step(&mut self, t_s: f64, dt_s: f64) {
        let end = t_s + dt_s;
        let mut t = t_s;
        let period = self.spec.control_period_s;
        while t < end {
            let due = self.next_control as f64 * period;
            if due <= t + 1e-9 {
                self.control(due.max(t));
                self.next_control += 1;
            }
            let until = end.min(self.next_control as f64 * period);
            let h = until - t;
            if h > 0.0 {
                let a = self.spec.response.accel_mps2(self.pedal);
                let (ds, v1) = plant::kinematic::travel_m(self.v_mps, a, h);
                self.s_m += ds;
                self.v_mps = v1;
            }
            t = until;
        }
    }

    fn control(&mut self, t_s: f64) {
        let err = self.spec.profile.target_mps(t_s) - self.v_mps;
        self.integral_m += err * self.spec.control_period_s;
        let g = &self.spec.gains;
        self.pedal = (g.kp_per_mps * err + g.ki_per_m * self.integral_m)
            .clamp(-g.pedal_limit, g.pedal_limit);
    }

    /// The constant-velocity prediction of the pose `dt_s` ahead (the authors' prediction of
    /// the lead for the Frenet planner's collision check).
    pub fn predicted_pose(&self, dt_s: f64) -> Pose2 {
        self.spec.path.pose_at(self.s_m + self.v_mps * dt_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(profile: SpeedProfile, ki: f64) -> LeadSpec {
        LeadSpec {
            path: Polyline::new(&[[-60.0, -12.0], [100.0, -12.0]]).unwrap(),
            start_s_m: 0.0,
            start_v_mps: 0.0,
            profile,
            gains: PiGains {
                ki_per_m: ki,
                ..PiGains::default()
            },
            response: PedalResponse::default(),
            control_period_s: 0.05,
            footprint: Footprint::authors_prius(),
        }
    }

    /// Saturated start: constant `0.9·4.25 − 0.25` until `kp (7 − v) < 0.9`, i.e. `v > 5.8`;
    /// then (ki = 0) the discrete recursion `v⁺ = v + h (K_a kp (v_t − v) − K_f)` with its
    /// geometric closed form towards `v_∞ = v_t − K_f/(K_a kp)`.
    #[test]
    fn pi_speed_control_matches_the_closed_form() {
        let mut lead = LeadVehicle::new(spec(
            SpeedProfile {
                steps: vec![(0.0, 7.0)],
            },
            0.0,
        ))
        .unwrap();
        let a_sat = 0.9 * 4.25 - 0.25;
        let h = 0.05;
        let mut t = 0.0;
        // 32 periods of 0.05 s = 1.6 s: v = 5.72 < 5.8, still saturated at every update.
        for _ in 0..32 {
            lead.step(t, h);
            t += h;
        }
        assert!(
            (lead.v_mps() - a_sat * 1.6).abs() < 1e-9,
            "{}",
            lead.v_mps()
        );
        assert!((lead.s_m() - 0.5 * a_sat * 1.6 * 1.6).abs() < 1e-9);
        // Two more saturated updates (v = 5.72, 5.8975 at their starts: 5.72 < 5.8).
        lead.step(t, h);
        t += h;
        let mut v = lead.v_mps();
        assert!((v - a_sat * 1.65).abs() < 1e-9);
        // Now unsaturated: kp (7 − 5.899) = 0.826 < 0.9.
        let c = 4.25 * 0.75;
        let v_inf = 7.0 - 0.25 / c;
        let v0 = v;
        for k in 1..=100 {
            lead.step(t, h);
            t += h;
            v = lead.v_mps();
            let expect = v_inf + (v0 - v_inf) * (1.0 - h * c).powi(k);
            assert!((v - expect).abs() < 1e-9, "k={k} {v} vs {expect}");
        }
        // Sub-steps give the same trajectory as whole periods (zero-order hold).
        let mut a = LeadVehicle::new(spec(SpeedProfile::authors_exp_b(4.0), 1e-4)).unwrap();
        let mut b = a.clone();
        for k in 0..200 {
            a.step(k as f64 * 0.05, 0.05);
            for j in 0..50 {
                b.step(k as f64 * 0.05 + j as f64 * 0.001, 0.001);
            }
        }
        assert!((a.s_m() - b.s_m()).abs() < 1e-6 && (a.v_mps() - b.v_mps()).abs() < 1e-9);
    }

    /// After the step to 1 m/s the lead brakes at the clipped pedal: `−0.9·brake − drag`.
    #[test]
    fn brakes_at_the_clip_and_never_reverses() {
        let mut s = spec(SpeedProfile::authors_exp_b(4.0), 1e-4);
        s.response.brake_mps2_per_pedal = 3.0;
        let mut lead = LeadVehicle::new(s).unwrap();
        let h = 0.05;
        for k in 0..80 {
            lead.step(k as f64 * h, h);
        }
        let v4 = lead.v_mps();
        assert!(v4 > 6.5, "{v4}");
        lead.step(4.0, h);
        assert!((lead.pedal() + 0.9).abs() < 1e-12);
        assert!((lead.v_mps() - (v4 - h * (0.9 * 3.0 + 0.25))).abs() < 1e-9);
        for k in 81..400 {
            lead.step(k as f64 * h, h);
            assert!(lead.v_mps() >= 0.0);
        }
        assert!((lead.v_mps() - 1.0).abs() < 0.1, "{}", lead.v_mps());
        // Straight path: the pose is on y = -12, heading +x; the outline is 4 m × 2 m.
        let p = lead.pose();
        assert!((p.y_m + 12.0).abs() < 1e-12 && p.yaw_rad.abs() < 1e-12);
        assert!((lead.outline().area() - 8.0).abs() < 1e-9);
        let ahead = lead.predicted_pose(2.0);
        assert!((ahead.x_m - p.x_m - 2.0 * lead.v_mps()).abs() < 1e-9);
    }

    #[test]
    fn bad_specs_name_the_field() {
        let mut s = spec(
            SpeedProfile {
                steps: vec![(1.0, 7.0)],
            },
            0.0,
        );
        assert!(LeadVehicle::new(s.clone())
            .unwrap_err()
            .to_string()
            .contains("speed_profile"));
        s.profile = SpeedProfile {
            steps: vec![(0.0, 7.0), (0.0, 1.0)],
        };
        assert!(LeadVehicle::new(s.clone()).is_err());
        s.profile = SpeedProfile {
            steps: vec![(0.0, f64::NAN)],
        };
        assert!(LeadVehicle::new(s.clone()).is_err());
        s.profile = SpeedProfile::authors_exp_b(4.0);
        s.gains.pedal_limit = 0.0;
        assert!(LeadVehicle::new(s.clone())
            .unwrap_err()
            .to_string()
            .contains("pedal_limit"));
        s.gains.pedal_limit = 0.9;
        s.response.brake_mps2_per_pedal = -1.0;
        assert!(LeadVehicle::new(s.clone())
            .unwrap_err()
            .to_string()
            .contains("brake_mps2_per_pedal"));
    }
}
