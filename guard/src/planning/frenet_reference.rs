//! The Frenet planner ([`super::frenet`]) as Plan A's reference, replanned every guard cycle
//! (Experiment B): a [`ReferenceProvider`] of the Plan-A planner
//! (`PlanA::with_reference_provider`).
//!
//! Each cycle, for a plan whose first slot starts at `t` from the shifted state `x̃_0`:
//!
//! - before `frenet_from_s`: the lane centre at `cruise_mps` (the authors' "straight dummy
//!   path" before their planner takes over), points spaced `min(v + 1, cruise)·Δt` ahead of
//!   the projection of `x̃_0` (their `mpc_robust.py` spacing);
//! - from then on: the Frenet state on the previous plan at `t` if the car is near it
//!   (within 2 m along and 1 m across), else from `x̃_0`'s pose and speed; the lead from the
//!   latest observation in the [`LeadFeed`] (what the ego's sensors saw at the cycle's start),
//!   predicted at constant velocity to `t`; the cheapest admissible candidate gives `r_k` at
//!   `t + kΔt` (position on the line offset by `d`, heading of the path, speed `|(ṡ, ḋ)|`);
//! - no admissible candidate: stop in the lane (the reference speed 0 ahead of the car), and
//!   count the failure ([`FrenetStats`]).
//!
//! Departure from the authors (docs/experiments_ab.md): their collision ellipse is about the
//! ego's rear axle, here about the plant's reference point (the centre of mass of the bundled
//! Prius, 1.62 m ahead of it); the ellipse's lateral radius, which decides the passing gap, is
//! the same.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use nalgebra::DVector;
use plant::kinematic::KinematicState;
use serde::{Deserialize, Serialize};

use super::frenet::{self, FrenetConfig, FrenetPlan, FrenetState, MovingObstacle};
use crate::plan_a::reference::ReferenceProvider;
use crate::world::geometry::Pose2;
use crate::world::path::{PathError, Polyline};

/// What the ego's sensors saw of the lead vehicle at plant time `t_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeadObservation {
    pub t_s: f64,
    pub pose: Pose2,
    pub v_mps: f64,
}

/// The latest lead observation, written by whoever senses it (the simulation harness at each
/// cycle's start) and read by the planner.
pub type LeadFeed = Arc<Mutex<Option<LeadObservation>>>;

/// Cycles planned and cycles with no admissible candidate, shared with the harness.
#[derive(Debug, Default)]
pub struct FrenetStats {
    pub plans: AtomicU64,
    pub failures: AtomicU64,
}

/// The `[guard.sim.frenet]` table: the reference line and when the planner takes over.
///
/// ```toml
/// [guard.sim.frenet]
/// line = [[-81.0, -12.0], [100.0, -12.0]]   # the reference line (the lane centre)
/// from_s = 0.0                              # lane keeping at cruise_mps before this
/// cruise_mps = 9.72
/// planner = { durations_s = [4.0, 4.4, 4.8] } # any FrenetConfig field; default the authors'
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrenetReferenceSpec {
    pub line: Vec<[f64; 2]>,
    #[serde(default)]
    pub from_s: f64,
    pub cruise_mps: f64,
    #[serde(default)]
    pub planner: FrenetConfig,
}

/// Why the Frenet reference could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum FrenetReferenceError {
    #[error("frenet.line: {0}")]
    Line(#[from] PathError),
    #[error("frenet.{field}: {why}")]
    Invalid { field: &'static str, why: String },
}

/// The provider (module docs).
pub struct FrenetReference {
    line: Polyline,
    cfg: FrenetConfig,
    from_s: f64,
    cruise_mps: f64,
    lead: LeadFeed,
    stats: Arc<FrenetStats>,
    last: Option<(f64, FrenetPlan)>,
}

impl FrenetReference {
    pub fn new(
        spec: &FrenetReferenceSpec,
        lead: LeadFeed,
        stats: Arc<FrenetStats>,
    ) -> Result<Self, FrenetReferenceError> {
        let line = Polyline::new(&spec.line)?;
        for (field, v) in [("from_s", spec.from_s), ("cruise_mps", spec.cruise_mps)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(FrenetReferenceError::Invalid {
                    field,
                    why: format!("{v} must be finite and non-negative"),
                });
            }
        }
        // The planner's own checks, on a state at the line's start.
        frenet::plan(&spec.planner, &line, &FrenetState::default(), &[]).map_err(|e| {
            FrenetReferenceError::Invalid {
                field: "planner",
                why: e.to_string(),
            }
        })?;
        Ok(Self {
            line,
            cfg: spec.planner.clone(),
            from_s: spec.from_s,
            cruise_mps: spec.cruise_mps,
            lead: lead.clone(),
            stats,
            last: None,
        })
    }

    fn lane(&self, s_m: f64, v_mps: f64, yaw_near: f64) -> DVector<f64> {
        let p = self.line.pose_at(s_m);
        DVector::from_vec(vec![
            p.x_m,
            p.y_m,
            unwrap_near(p.yaw_rad, yaw_near),
            v_mps,
            0.0,
        ])
    }
}

/// `yaw` moved by whole turns to within π of `near`.
pub fn unwrap_near(yaw: f64, near: f64) -> f64 {
    near + (yaw - near + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI
}

impl ReferenceProvider for FrenetReference {
    fn reference_states(
        &mut self,
        t_ns: u64,
        x0: &KinematicState,
        horizon: usize,
        dt_s: f64,
        _steering_of_curvature: &dyn Fn(f64) -> f64,
    ) -> Vec<DVector<f64>> {
        let t_s = t_ns as f64 * 1e-9;
        let pose = Pose2::new(x0.x_m, x0.y_m, x0.yaw_rad);
        if t_s < self.from_s {
            let s0 = self.line.project(&pose.position()).s_m;
            let spacing = (x0.v_mps + 1.0).min(self.cruise_mps) * dt_s;
            return (0..=horizon)
                .map(|j| self.lane(s0 + spacing * j as f64, self.cruise_mps, x0.yaw_rad))
                .collect();
        }
        let measured = FrenetState::from_pose(&self.line, &pose, x0.v_mps);
        let start = match &self.last {
            Some((t0, p)) if t_s >= *t0 && t_s - t0 <= p.duration_s => {
                let on = p.state_at(t_s - t0);
                if (on.s_m - measured.s_m).abs() < 2.0 && (on.d_m - measured.d_m).abs() < 1.0 {
                    on
                } else {
                    measured
                }
            }
            _ => measured,
        };
        let seen = *self.lead.lock().unwrap_or_else(|e| e.into_inner());
        let obstacles: Vec<MovingObstacle> = seen
            .map(|o| {
                let ahead = (t_s - o.t_s).max(0.0);
                let (s, c) = o.pose.yaw_rad.sin_cos();
                MovingObstacle {
                    pose: Pose2::new(
                        o.pose.x_m + o.v_mps * ahead * c,
                        o.pose.y_m + o.v_mps * ahead * s,
                        o.pose.yaw_rad,
                    ),
                    v_mps: o.v_mps,
                }
            })
            .into_iter()
            .collect();
        self.stats.plans.fetch_add(1, Ordering::Relaxed);
        match frenet::plan(&self.cfg, &self.line, &start, &obstacles) {
            Ok(p) => {
                let refs = (0..=horizon)
                    .map(|j| {
                        let st = p.state_at(j as f64 * dt_s);
                        let base = self.line.pose_at(st.s_m);
                        let (sn, cs) = base.yaw_rad.sin_cos();
                        let yaw = base.yaw_rad + st.d_dot_mps.atan2(st.s_dot_mps.max(1e-3));
                        DVector::from_vec(vec![
                            base.x_m - st.d_m * sn,
                            base.y_m + st.d_m * cs,
                            unwrap_near(yaw, x0.yaw_rad),
                            st.s_dot_mps.hypot(st.d_dot_mps),
                            0.0,
                        ])
                    })
                    .collect();
                self.last = Some((t_s, p));
                refs
            }
            Err(_) => {
                self.stats.failures.fetch_add(1, Ordering::Relaxed);
                self.last = None;
                let s0 = measured.s_m;
                (0..=horizon)
                    .map(|j| self.lane(s0 + 0.5 * x0.v_mps * dt_s * j as f64, 0.0, x0.yaw_rad))
                    .collect()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(from_s: f64) -> FrenetReferenceSpec {
        FrenetReferenceSpec {
            line: vec![[-81.0, -12.0], [100.0, -12.0]],
            from_s,
            cruise_mps: 9.72,
            planner: FrenetConfig::default(),
        }
    }

    #[test]
    fn lane_keeping_before_the_take_over_then_a_pass_to_the_left_of_a_slow_lead() {
        let feed: LeadFeed = Arc::new(Mutex::new(None));
        let stats = Arc::new(FrenetStats::default());
        let mut r = FrenetReference::new(&spec(1.0), feed.clone(), stats.clone()).unwrap();
        let x0 = KinematicState {
            x_m: -70.0,
            y_m: -12.0,
            v_mps: 5.0,
            ..KinematicState::default()
        };
        let steer = |_: f64| 0.0;
        let lane = r.reference_states(500_000_000, &x0, 8, 0.1, &steer);
        assert_eq!(lane.len(), 9);
        // Spacing min(v + 1, cruise) dt = 0.6 m on the lane, at the cruise speed.
        assert!((lane[1][0] - lane[0][0] - 0.6).abs() < 1e-9);
        assert!(lane.iter().all(|r| r[1] == -12.0 && r[3] == 9.72));
        assert_eq!(stats.plans.load(Ordering::Relaxed), 0);
        // A lead 12 m ahead at 1 m/s: the plan moves left (d > 0) and never stops.
        *feed.lock().unwrap() = Some(LeadObservation {
            t_s: 1.0,
            pose: Pose2::new(-58.0, -12.0, 0.0),
            v_mps: 1.0,
        });
        let refs = r.reference_states(1_000_000_000, &x0, 8, 0.1, &steer);
        assert_eq!(stats.plans.load(Ordering::Relaxed), 1);
        assert_eq!(stats.failures.load(Ordering::Relaxed), 0);
        assert!(refs[8][1] > refs[0][1], "{refs:?}");
        assert!(refs.iter().all(|r| r[3] > 4.0));
        let e = FrenetReference::new(
            &FrenetReferenceSpec {
                cruise_mps: f64::NAN,
                ..spec(0.0)
            },
            feed,
            stats,
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("cruise_mps"), "{e}");
    }
}
