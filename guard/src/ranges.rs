//! The valid range of every numeric parameter, in one place (issue 9, item 4).
//!
//! A parameter outside its range could switch a safety function off without a word (an
//! `R_ac` of `1e300` makes every Plan-B QP fail; a `dt_s` of `1e6` plans once a fortnight; a
//! `t_a_s` of `1e9` asks for a buffer of exabytes). Every numeric key of the guard's
//! configuration is checked here, wherever it comes from: the config file (`guard run`), the
//! control plane (`SetParameter`, which re-validates the whole configuration), and a scenario's
//! `[guard]` and `[guard.sim]` tables (`guard sim`, `guard sweep`). The error names the key.
//! The scenario's own keys (`[vehicle]`, the top level, `[initial]`, `[sensor_noise]`,
//! `[events]`, `[policy]`) have their tables in `plant::ranges` (the plant and the policy read
//! scenarios without the guard), re-exported here with the same checking machinery.
//!
//! The tables below are the documentation: docs/live.md carries them verbatim (a test checks
//! it), so the documented ranges cannot drift from the checked ones. The bounds are generous
//! for real vehicles and tight enough for the solver: the Plan-B QP is checked to solve at
//! every corner of the `[guard]` ranges it depends on (`dt_s`, `horizon`, `q_ac`, `r_ac`,
//! `steering_max_rad`, `steering_rate_max_radps`, `model.k_delta_per_s`).
//!
//! Relations between keys (`minimum_risk.safe_brake_mps2 <= -accel_min_mps2`, `query_deadline_s <=
//! cycle_deadline_s`, the shift's history, ...) are checked by the configuration types after
//! the ranges.

use std::f64::consts::{FRAC_PI_2, PI};

pub use plant::ranges::{
    check, check_all, int, markdown, param, real, show, Param, Range, RangeError, POLICY, SCENARIO,
    VEHICLE,
};

/// The largest actuator command-processing delay any configuration may assume, s (shared with
/// the plant's scenario check).
pub const MAX_T_A_S: f64 = plant::scenario::MAX_T_A_S;

/// `[guard]` (`guard::core::GuardConfig`), keys relative to the table.
pub const GUARD: &[Param] = &[
    real("dt_s", Range::closed(0.001, 1.0)),
    int("horizon", 1.0, crate::rollout::MAX_HORIZON as f64),
    real("t_a_s", Range::closed(0.0, MAX_T_A_S)),
    real("q_ac", Range::closed(1e-3, 1e4)),
    real("r_ac", Range::closed(0.0, 1e4)),
    real("steering_max_rad", Range::closed(0.01, FRAC_PI_2)),
    real("steering_rate_max_radps", Range::closed(0.01, 100.0)),
    real("accel_min_mps2", Range::below(-50.0, 0.0)),
    real("accel_max_mps2", Range::above(0.0, 50.0)),
    real("friction_mu", Range::above(0.0, 3.0)),
    real("understeer_at_limit_rad", Range::closed(-0.5, 0.5)),
    real("mrm_decel_mps2", Range::above(0.0, 50.0)),
    real("minimum_risk.safe_brake_mps2", Range::above(0.0, 50.0)),
    real("minimum_risk.min_brake_mps2", Range::above(0.0, 50.0)),
    real("minimum_risk.friction_mu", Range::above(0.0, 3.0)),
    real("minimum_risk.friction_margin", Range::above(0.0, 1.0)),
    real("minimum_risk.lookahead_s", Range::closed(0.0, 5.0)),
    real("minimum_risk.min_lookahead_m", Range::closed(0.5, 100.0)),
    real("minimum_risk.map_max_offset_m", Range::above(0.0, 100.0)),
    real("query_deadline_s", Range::above(0.0, 1.0)),
    real("cycle_deadline_s", Range::above(0.0, 1.0)),
    real("adaptive_deadlines.multiplier", Range::closed(1.0, 100.0)),
    real("adaptive_deadlines.query_floor_s", Range::closed(0.0, 1.0)),
    real("adaptive_deadlines.cycle_margin_s", Range::closed(0.0, 1.0)),
    int("adaptive_deadlines.warmup_queries", 1.0, 1e6),
    real("stale_state_s", Range::above(0.0, 10.0)),
    int("healthy_cycles_to_recover", 1.0, 10_000.0),
    real("shift_substep_s", Range::closed(1e-5, 0.1)),
    real("buffer_history_s", Range::above(0.0, 60.0)),
    real("model.wheelbase_m", Range::closed(0.1, 20.0)),
    real("model.c_r", Range::above(0.0, 10.0)),
    real("model.k_delta_per_s", Range::closed(0.1, 1000.0)),
    real("plausibility.max_abs_steering_rad", Range::above(0.0, PI)),
    real("plausibility.max_abs_accel_mps2", Range::above(0.0, 1000.0)),
    real("state_check.future_tolerance_s", Range::above(0.0, 10.0)),
    real("state_check.max_speed_mps", Range::above(0.0, 1000.0)),
    real("state_check.max_abs_position_m", Range::above(0.0, 1e7)),
    real("state_check.max_accel_mps2", Range::above(0.0, 1000.0)),
    real("state_check.max_yaw_rate_radps", Range::above(0.0, 100.0)),
    real("state_check.position_tolerance_m", Range::above(0.0, 100.0)),
    real("state_check.speed_tolerance_mps", Range::above(0.0, 100.0)),
    real("state_check.yaw_tolerance_rad", Range::above(0.0, PI)),
];

/// The live guard's file outside `[guard]` (`guard::config::RunConfig`).
pub const RUN: &[Param] = &[
    int("policy.health_probes", 1.0, 100.0),
    real("policy.wait_for_primary_s", Range::closed(0.0, 3600.0)),
    real("precompensator.rate_hz", Range::closed(1.0, 10_000.0)),
    real("precompensator.spin_us", Range::below(0.0, 1e6)),
    real("run.duration_s", Range::closed(0.0, 1e7)),
    real("run.wait_for_plant_s", Range::closed(0.0, 3600.0)),
    real("run.brake_on_exit_s", Range::closed(0.0, 600.0)),
    real("run.clock_window_s", Range::closed(0.1, 60.0)),
    real("run.plant_timeout_s", Range::closed(0.01, 3600.0)),
];

/// A scenario's `[guard.sim]` (`guard::sim::SimSettings`).
pub const SIM: &[Param] = &[
    real("guard.sim.cycle_period_s", Range::above(0.0, 1.0)),
    real(
        "guard.sim.precompensator_period_s",
        Range::closed(1e-5, 0.1),
    ),
    real("guard.sim.record_period_s", Range::closed(1e-3, 10.0)),
    real("guard.sim.constant_bound_s", Range::closed(0.0, 1.0)),
    real("guard.sim.ideal_k_delta_per_s", Range::closed(0.1, 1e4)),
    real(
        "guard.sim.ideal_steering_rate_max_radps",
        Range::closed(0.01, 1e4),
    ),
    real("guard.sim.runoff_m", Range::above(0.0, 1000.0)),
    real(
        "guard.sim.guard_compute_model.fixed_s",
        Range::closed(0.0, 0.1),
    ),
    real(
        "guard.sim.guard_compute_model.per_rollout_step_s",
        Range::closed(0.0, 0.01),
    ),
    real(
        "guard.sim.guard_compute_model.per_active_set_step_s",
        Range::closed(0.0, 0.01),
    ),
    real(
        "guard.sim.guard_compute_model.clarabel_s",
        Range::closed(0.0, 0.1),
    ),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_key_the_value_and_the_range() {
        let e = check(GUARD, "r_ac", 1e300).unwrap_err();
        assert_eq!(e.to_string(), "r_ac = 1e300: must be a number in [0, 1e4]");
        let e = check(GUARD, "horizon", 2.5).unwrap_err();
        assert!(e.to_string().contains("whole number"), "{e}");
        assert!(check(GUARD, "dt_s", 0.04).is_ok());
        assert!(check(GUARD, "dt_s", 1e6).is_err());
        assert!(check(GUARD, "dt_s", 0.0).is_err());
    }

    #[test]
    fn keys_are_unique_in_each_table() {
        for t in [GUARD, RUN, SIM, VEHICLE, SCENARIO, POLICY] {
            for (i, p) in t.iter().enumerate() {
                assert!(t[i + 1..].iter().all(|q| q.key != p.key), "{}", p.key);
                assert!(p.range.lo < p.range.hi, "{}", p.key);
            }
        }
    }

    /// The tables are in docs/live.md verbatim: what is documented is what is checked.
    #[test]
    fn docs_live_md_carries_every_table() {
        let docs = include_str!("../../docs/live.md");
        for (t, prefix, name) in [
            (GUARD, "guard.", "GUARD"),
            (RUN, "", "RUN"),
            (SIM, "", "SIM"),
            (VEHICLE, "vehicle.", "VEHICLE"),
            (SCENARIO, "", "SCENARIO"),
            (POLICY, "", "POLICY"),
        ] {
            let md = markdown(t, prefix);
            assert!(
                docs.contains(&md),
                "docs/live.md lacks the {name} table as generated:\n{md}"
            );
        }
    }

    /// The Plan-B QP solves at every corner of the ranges it depends on (a parameter inside
    /// its range cannot make every solve fail), for steering references far outside the bound
    /// and any actual steering.
    #[test]
    fn the_plan_b_qp_solves_at_every_corner_of_its_parameter_ranges() {
        use crate::step_response_qp::{Alignment, QpParams, QpStatus, StepResponseQp};
        let ends = |key: &str| {
            let r = param(GUARD, key).range;
            // Open ends are approached from inside.
            let lo = if r.lo_open { r.lo + 1e-9 } else { r.lo };
            [lo, r.hi]
        };
        let mut solved = 0;
        let mut check = |p: QpParams| {
            let n = p.horizon;
            let sm = p.steering_max_rad;
            let mut qp = StepResponseQp::new(p).unwrap();
            for case in 0..3 {
                let u_ref: Vec<f64> = (0..n)
                    .map(|i| 2.0 * sm * ((i + case) as f64 * 0.7).sin())
                    .collect();
                let u0 = sm * [0.0, 0.9, -0.9][case];
                let rep = qp
                    .solve_with_first_range(&u_ref, u0, f64::NEG_INFINITY, f64::INFINITY)
                    .unwrap();
                assert_ne!(rep.status, QpStatus::Failed, "{p:?} case {case}");
                solved += 1;
            }
        };
        for n in ends("horizon") {
            for dt in ends("dt_s") {
                for k in ends("model.k_delta_per_s") {
                    for q in ends("q_ac") {
                        for r in ends("r_ac") {
                            for sm in ends("steering_max_rad") {
                                for rate in ends("steering_rate_max_radps") {
                                    for alignment in [Alignment::EndOfSlot, Alignment::SlotAverage]
                                    {
                                        check(QpParams {
                                            horizon: n as usize,
                                            dt_s: dt,
                                            k_delta_per_s: k,
                                            q_ac: q,
                                            r_ac: r,
                                            steering_max_rad: sm,
                                            rate_max_radps: rate,
                                            alignment,
                                        });
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        assert_eq!(solved, 3 << 8);
    }
}
