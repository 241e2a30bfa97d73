//! Experiment A (the paper's "Static scenario", Figs. 5-6): the car follows the authors'
//! hybrid A* path around one box at 5 m/s with Plan A's MPC; without compensation the paper
//! reports that it overshoots the first turn and hits the box, with a constant bound or
//! INFLUENCE it does not, INFLUENCE with less overshoot.
//!
//! The set-up is the authors' (`guard/data/exp_a/README.md`): start (3, −12) heading +x from
//! rest, box `[22, 32] × [−18, −10]`, their 91-point path, `N = 8` steps of 0.1 s, the Prius
//! outline; computation times from their Gazebo log (the measured column of
//! `guard/data/compute-times/gazebo_mpc_pred_actual_bound.csv`), optionally scaled.

use std::path::Path;

use plant::kinematic::KinematicParams;

use super::closed_loop::{run, Compensation, LoopConfig, LoopResult};
use crate::plan_a::mpc::MpcParams;
use crate::world::geometry::{Footprint, Pose2};
use crate::world::path::{read_path_csv, Polyline};
use crate::world::{exp_a_box, World};

/// Experiment A's world, reference and start.
pub struct ExpA {
    pub world: World,
    pub reference: Polyline,
    pub reference_poses: Vec<Pose2>,
    pub start: Pose2,
}

/// The bundled data directory of the guard crate.
pub fn data_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data")
}

/// The authors' measured Gazebo computation times (s), in order.
pub fn gazebo_compute_times_s() -> Result<Vec<f64>, String> {
    let path = data_dir().join("compute-times/gazebo_mpc_pred_actual_bound.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    plant::compute_delay::parse_trace(&text, Some(1)).map_err(|e| e.to_string())
}

impl ExpA {
    pub fn authors() -> Result<Self, String> {
        let poses = read_path_csv(&data_dir().join("exp_a/reference_path.csv"))
            .map_err(|e| e.to_string())?;
        let reference = Polyline::new(&poses.iter().map(|p| [p.x_m, p.y_m]).collect::<Vec<_>>())
            .map_err(|e| e.to_string())?;
        let world = World::new(
            vec![exp_a_box().polygon().map_err(|e| e.to_string())?],
            None,
            Footprint::authors_prius(),
        );
        Ok(Self {
            world,
            reference,
            reference_poses: poses,
            start: Pose2::new(3.0, -12.0, 0.0),
        })
    }
}

/// The loop settings of the headline: the authors' horizon and step, their input bounds
/// (steering ±0.52 rad, the low end of their tightened table; acceleration ±4 m/s²), 5 m/s.
pub fn headline_config(compute_times_s: Vec<f64>) -> LoopConfig {
    LoopConfig {
        kin: KinematicParams::default(),
        mpc: MpcParams {
            horizon: 8,
            dt_s: 0.1,
            u_min: [-4.0, -0.52],
            u_max: [4.0, 0.52],
            v_max_mps: 10.0,
            ..MpcParams::default()
        },
        v_ref_mps: 5.0,
        compute_times_s,
        t_a_s: 0.0,
        duration_s: 20.0,
        plant_step_s: 0.001,
        heading_spread_rad: 0.3,
        margin_m: 0.2,
        goal_tolerance_m: 1.0,
    }
}

/// The modes the paper compares, plus the horizon length and the calibrated bound.
pub fn modes(horizon_s: f64) -> Vec<Compensation> {
    vec![
        Compensation::None,
        Compensation::Constant(0.2),
        Compensation::Constant(horizon_s),
        Compensation::Estimator("influence".into()),
        Compensation::Estimator("calibrated:0.05".into()),
    ]
}

/// Experiment A's figures of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpAMetrics {
    pub label: String,
    pub collided: bool,
    pub min_clearance_m: f64,
    pub max_deviation_m: f64,
    pub rms_deviation_m: f64,
    /// Largest deviation over the straight above the box after the first turn (between the
    /// projections of (20.5, −7.8) and (32, −7.6), points of the authors' path).
    pub overshoot_m: f64,
    pub reached_goal: bool,
    pub solve_failures: usize,
    pub bound_violations: usize,
    pub cycles: usize,
}

pub fn metrics(exp: &ExpA, r: &LoopResult) -> ExpAMetrics {
    let s0 = exp
        .reference
        .project(&nalgebra::Vector2::new(20.5, -7.8))
        .s_m;
    let s1 = exp
        .reference
        .project(&nalgebra::Vector2::new(32.0, -7.6))
        .s_m;
    let devs: Vec<f64> = r.trace.iter().map(|p| p.lateral_m.abs()).collect();
    let overshoot = r
        .trace
        .iter()
        .filter(|p| p.s_m >= s0 && p.s_m <= s1)
        .map(|p| p.lateral_m.abs())
        .fold(0.0, f64::max);
    ExpAMetrics {
        label: r.label.clone(),
        collided: r.log.collided(),
        min_clearance_m: r.log.min_obstacle_m.unwrap_or(f64::INFINITY),
        max_deviation_m: devs.iter().copied().fold(0.0, f64::max),
        rms_deviation_m: (devs.iter().map(|d| d * d).sum::<f64>() / devs.len().max(1) as f64)
            .sqrt(),
        overshoot_m: overshoot,
        reached_goal: r.reached_goal,
        solve_failures: r.solve_failures,
        bound_violations: r.bound_violations,
        cycles: r.cycles.len(),
    }
}

/// Run every mode with computation times `times_s` (scaled by `scale`, starting at `offset`).
pub fn run_modes(
    exp: &ExpA,
    times_s: &[f64],
    scale: f64,
    offset: usize,
) -> Result<Vec<(LoopResult, ExpAMetrics)>, String> {
    let n = times_s.len();
    let times: Vec<f64> = (0..n).map(|i| scale * times_s[(i + offset) % n]).collect();
    let cfg = headline_config(times);
    let horizon_s = cfg.mpc.horizon as f64 * cfg.mpc.dt_s;
    modes(horizon_s)
        .iter()
        .map(|m| {
            let r = run(&cfg, m, &exp.world, &exp.reference, &exp.start)?;
            let mt = metrics(exp, &r);
            Ok((r, mt))
        })
        .collect()
}

/// A markdown table of the metrics.
pub fn table(rows: &[ExpAMetrics]) -> String {
    let mut s = String::from(
        "| mode | collision | min clearance m | max dev m | RMS dev m | overshoot m | reached end | cycles | failed solves | t_c > bound |\n| --- | --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: |\n",
    );
    for m in rows {
        s += &format!(
            "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {} | {} |\n",
            m.label,
            if m.collided { "yes" } else { "no" },
            m.min_clearance_m,
            m.max_deviation_m,
            m.rms_deviation_m,
            m.overshoot_m,
            if m.reached_goal { "yes" } else { "no" },
            m.cycles,
            m.solve_failures,
            m.bound_violations
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn by_label<'a>(rows: &'a [(LoopResult, ExpAMetrics)], label: &str) -> &'a ExpAMetrics {
        &rows.iter().find(|(_, m)| m.label == label).expect("mode").1
    }

    /// What the grid (`exp_ab grid-a`, docs/experiments_ab.md) shows to hold in every cell:
    /// INFLUENCE, calibrated and the constant 0.2 s bound keep more than 1 m from the box; the
    /// horizon-length bound (0.8 s, replanning every 0.8 s) hits it; with the computation
    /// times ×4 the uncompensated run comes much closer than INFLUENCE (it collides in one of
    /// the four offsets only, which is not asserted).
    #[test]
    fn headline_and_slow_solver_cells() {
        let exp = ExpA::authors().unwrap();
        let times = gazebo_compute_times_s().unwrap();
        assert_eq!(times.len(), 167);
        let rows = run_modes(&exp, &times, 1.0, 0).unwrap();
        for label in ["constant 0.2 s", "influence", "calibrated:0.05"] {
            let m = by_label(&rows, label);
            assert!(
                !m.collided && m.min_clearance_m > 1.0 && m.reached_goal,
                "{m:?}"
            );
        }
        let m = by_label(&rows, "constant 0.8 s");
        assert!(m.collided, "{m:?}");
        // Deterministic: the same run twice gives the same figures.
        let again = run_modes(&exp, &times, 1.0, 0).unwrap();
        assert_eq!(
            rows.iter().map(|(_, m)| m.clone()).collect::<Vec<_>>(),
            again.iter().map(|(_, m)| m.clone()).collect::<Vec<_>>()
        );
        for offset in [0, 80] {
            let rows = run_modes(&exp, &times, 4.0, offset).unwrap();
            let none = by_label(&rows, "no compensation");
            let inf = by_label(&rows, "influence");
            assert!(!inf.collided && inf.min_clearance_m > 1.0, "{inf:?}");
            assert!(
                none.min_clearance_m < inf.min_clearance_m - 0.5,
                "{none:?} vs {inf:?}"
            );
        }
    }
}
