//! Experiment B (the paper's "Overtaking scenario", Fig. 7): the ego overtakes a lead vehicle
//! that brakes suddenly; the reference comes from the Frenet planner
//! ([`crate::planning::frenet`]) replanned every MPC cycle. The paper: without compensation
//! the ego hits the lead slightly, with a constant 0.2 s bound it hits it, with INFLUENCE not.
//!
//! The set-up is the authors' (`guard/data/exp_a/README.md`, Experiment B): ego at
//! (−71.7, −12), lead at (−60, −12), both heading +x from rest, the lead's PI speed control to
//! 7 m/s then 1 m/s from the brake time; the lane centre `y = −12` from −81 to 100 as the
//! reference line; the authors' Frenet settings. As in their script, before the brake time the
//! reference is the lane centre at the Frenet target speed (their "straight dummy path") and
//! the Frenet planner takes over at the brake time.

use nalgebra::DVector;
use plant::kinematic::{KinematicParams, KinematicState};

use super::closed_loop::{
    run_with, unwrap_near, Compensation, LoopConfig, LoopResult, ReferenceSource,
};
use crate::plan_a::mpc::MpcParams;
use crate::planning::frenet::{self, FrenetConfig, FrenetPlan, FrenetState, MovingObstacle};
use crate::world::geometry::{Footprint, Pose2};
use crate::world::lead::{LeadSpec, LeadVehicle, PedalResponse, PiGains, SpeedProfile};
use crate::world::path::Polyline;
use crate::world::World;

/// The Frenet planner as a reference source.
pub struct FrenetReference {
    pub line: Polyline,
    pub cfg: FrenetConfig,
    /// Before this time: the lane centre at `cruise_mps`.
    pub frenet_from_s: f64,
    pub cruise_mps: f64,
    last: Option<(f64, FrenetPlan)>,
    pub failures: usize,
}

impl FrenetReference {
    pub fn new(line: Polyline, cfg: FrenetConfig, frenet_from_s: f64, cruise_mps: f64) -> Self {
        Self {
            line,
            cfg,
            frenet_from_s,
            cruise_mps,
            last: None,
            failures: 0,
        }
    }
}

impl ReferenceSource for FrenetReference {
    fn reference(
        &mut self,
        t_s: f64,
        t_meas_s: f64,
        xs: &KinematicState,
        world: &World,
        mpc: &MpcParams,
    ) -> Vec<DVector<f64>> {
        let n = mpc.horizon;
        let dt = mpc.dt_s;
        let pose = Pose2::new(xs.x_m, xs.y_m, xs.yaw_rad);
        let lane = |s_m: f64, v: f64| {
            let p = self.line.pose_at(s_m);
            DVector::from_vec(vec![
                p.x_m,
                p.y_m,
                unwrap_near(p.yaw_rad, xs.yaw_rad),
                v,
                0.0,
            ])
        };
        if t_s < self.frenet_from_s {
            let s0 = self.line.project(&pose.position()).s_m;
            let spacing = (xs.v_mps + 1.0).min(self.cruise_mps) * dt;
            return (0..=n)
                .map(|j| lane(s0 + spacing * j as f64, self.cruise_mps))
                .collect();
        }
        // Initial state: on the previous plan if the car is near it, else from the pose.
        let measured = FrenetState::from_pose(&self.line, &pose, xs.v_mps);
        let x0 = match &self.last {
            Some((t0, p)) if t_s - t0 <= p.duration_s => {
                let on = p.state_at(t_s - t0);
                if (on.s_m - measured.s_m).abs() < 2.0 && (on.d_m - measured.d_m).abs() < 1.0 {
                    on
                } else {
                    measured
                }
            }
            _ => measured,
        };
        // The lead as measured at the cycle's start, predicted at constant velocity to t_s.
        let obstacles: Vec<MovingObstacle> = world
            .lead()
            .map(|l| {
                let ahead = l.predicted_pose(t_s - t_meas_s);
                MovingObstacle {
                    pose: ahead,
                    v_mps: l.v_mps(),
                }
            })
            .into_iter()
            .collect();
        match frenet::plan(&self.cfg, &self.line, &x0, &obstacles) {
            Ok(p) => {
                let refs = (0..=n)
                    .map(|j| {
                        let t = j as f64 * dt;
                        let st = p.state_at(t);
                        let base = self.line.pose_at(st.s_m);
                        let (sn, cs) = base.yaw_rad.sin_cos();
                        let yaw = base.yaw_rad + st.d_dot_mps.atan2(st.s_dot_mps.max(1e-3));
                        DVector::from_vec(vec![
                            base.x_m - st.d_m * sn,
                            base.y_m + st.d_m * cs,
                            unwrap_near(yaw, xs.yaw_rad),
                            st.s_dot_mps.hypot(st.d_dot_mps),
                            0.0,
                        ])
                    })
                    .collect();
                self.last = Some((t_s, p));
                refs
            }
            Err(_) => {
                // No admissible candidate: stop in the lane (the planner's emergency case).
                self.failures += 1;
                let s0 = measured.s_m;
                (0..=n)
                    .map(|j| lane(s0 + xs.v_mps * dt * j as f64 * 0.5, 0.0))
                    .collect()
            }
        }
    }
}

/// Experiment B's parameters that the grid varies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpBCase {
    pub brake_at_s: f64,
    /// The lead's braking gain per unit pedal (its deceleration at the 0.9 clip is
    /// `0.9·gain + 0.25` m/s²).
    pub brake_mps2_per_pedal: f64,
    /// When the Frenet planner takes over from lane keeping at the cruise speed (`None`: at
    /// the brake time, as the authors' script).
    pub frenet_from_s: Option<f64>,
}

impl Default for ExpBCase {
    /// The paper's brake time (4 s) and the authors' model gain (4.25: 4.08 m/s² at the clip).
    fn default() -> Self {
        Self {
            brake_at_s: 4.0,
            brake_mps2_per_pedal: 4.25,
            frenet_from_s: None,
        }
    }
}

pub fn world(case: &ExpBCase) -> Result<World, String> {
    let lead = LeadVehicle::new(LeadSpec {
        path: Polyline::new(&[[-60.0, -12.0], [100.0, -12.0]]).map_err(|e| e.to_string())?,
        start_s_m: 0.0,
        start_v_mps: 0.0,
        profile: SpeedProfile::authors_exp_b(case.brake_at_s),
        gains: PiGains::default(),
        response: PedalResponse {
            brake_mps2_per_pedal: case.brake_mps2_per_pedal,
            ..PedalResponse::default()
        },
        control_period_s: 0.05,
        footprint: Footprint::authors_prius(),
    })
    .map_err(|e| e.to_string())?;
    Ok(World::new(
        Vec::new(),
        Some(lead),
        Footprint::authors_prius(),
    ))
}

pub fn lane() -> Polyline {
    Polyline::new(&[[-81.0, -12.0], [100.0, -12.0]]).expect("two points")
}

/// The loop settings: the authors' horizon, steering ±0.52 rad, acceleration ±4 m/s²,
/// cruise at the Frenet target speed 9.72 m/s, 15 s.
pub fn config(compute_times_s: Vec<f64>) -> LoopConfig {
    LoopConfig {
        kin: KinematicParams::default(),
        mpc: MpcParams {
            horizon: 8,
            dt_s: 0.1,
            u_min: [-4.0, -0.52],
            u_max: [4.0, 0.52],
            v_max_mps: 15.0,
            ..MpcParams::default()
        },
        v_ref_mps: 9.72,
        compute_times_s,
        t_a_s: 0.0,
        duration_s: 15.0,
        plant_step_s: 0.001,
        heading_spread_rad: 0.3,
        margin_m: 0.2,
        goal_tolerance_m: 0.5,
    }
}

/// Experiment B's figures of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpBMetrics {
    pub label: String,
    pub collided: bool,
    pub first_collision_t_s: Option<f64>,
    pub closest_m: f64,
    pub closest_t_s: f64,
    pub planner_failures: usize,
    pub bound_violations: usize,
    pub cycles: usize,
}

/// Every mode on `case` with the computation times `times_s` (scaled, from `offset`).
pub fn run_modes(
    case: &ExpBCase,
    times_s: &[f64],
    scale: f64,
    offset: usize,
    modes: &[Compensation],
) -> Result<Vec<(LoopResult, ExpBMetrics)>, String> {
    let n = times_s.len();
    let times: Vec<f64> = (0..n).map(|i| scale * times_s[(i + offset) % n]).collect();
    let cfg = config(times);
    let w = world(case)?;
    let line = lane();
    let start = Pose2::new(-71.7, -12.0, 0.0);
    modes
        .iter()
        .map(|m| {
            let mut src = FrenetReference::new(
                line.clone(),
                FrenetConfig::default(),
                case.frenet_from_s.unwrap_or(case.brake_at_s),
                cfg.v_ref_mps,
            );
            let r = run_with(&cfg, m, &w, &mut src, &line, &start)?;
            let mt = ExpBMetrics {
                label: r.label.clone(),
                collided: r.log.collided(),
                first_collision_t_s: r.log.first_collision_t_s,
                closest_m: r.log.min_lead_m.unwrap_or(f64::INFINITY),
                closest_t_s: r.log.min_lead_t_s.unwrap_or(f64::NAN),
                planner_failures: src.failures,
                bound_violations: r.bound_violations,
                cycles: r.cycles.len(),
            };
            Ok((r, mt))
        })
        .collect()
}

pub fn table(rows: &[ExpBMetrics]) -> String {
    let mut s = String::from(
        "| mode | collision | closest approach m | at t s | Frenet failures | cycles | t_c > bound |\n| --- | --- | ---: | ---: | ---: | ---: | ---: |\n",
    );
    for m in rows {
        s += &format!(
            "| {} | {} | {:.2} | {:.2} | {} | {} | {} |\n",
            m.label,
            match m.first_collision_t_s {
                Some(t) => format!("yes ({t:.2} s)"),
                None => "no".into(),
            },
            m.closest_m,
            m.closest_t_s,
            m.planner_failures,
            m.cycles,
            m.bound_violations
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiments::exp_a::{gazebo_compute_times_s, modes};

    /// What the grid (docs/experiments_ab.md) shows for the paper's brake time and the
    /// authors' gain: with the authors' timing (lane keeping at 9.72 m/s until the brake,
    /// then Frenet) every mode rear-ends the lead after cycles in which no Frenet candidate is
    /// admissible; with the planner from t = 0 no mode collides at either offset and every mode
    /// passes within 0.3 m (the authors' ellipse leaves 0.2 m beside the lead). The paper's
    /// ordering of the modes is not asserted: it does not hold robustly (see the docs).
    #[test]
    fn paper_brake_time_cells() {
        let times = gazebo_compute_times_s().unwrap();
        let ms = modes(0.8);
        let rows = run_modes(&ExpBCase::default(), &times, 1.0, 0, &ms).unwrap();
        for (_, m) in &rows {
            assert!(m.collided && m.planner_failures >= 10, "{m:?}");
        }
        for offset in [0, 60] {
            let case = ExpBCase {
                frenet_from_s: Some(0.0),
                ..ExpBCase::default()
            };
            let rows = run_modes(&case, &times, 1.0, offset, &ms).unwrap();
            for (_, m) in &rows {
                assert!(!m.collided && m.closest_m < 0.3, "offset {offset}: {m:?}");
            }
        }
    }
}
