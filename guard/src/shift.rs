//! The initial-state shift (paper, "Delay-aware robust tube MPC"): the state estimate
//! `x_{t̂_d|t}` at `t + t̂_d` from the state measured at `t`, "calculated by piece-wise
//! integration of the system dynamics using the control commands from the buffer".
//!
//! The actuator at time `τ` applies the command the pre-compensator issued at `τ - t_a` (the
//! command-processing delay), that is the buffer's command for `τ - t_a`. The commands are
//! piecewise constant, so the integration is split at every time `τ` where `τ - t_a` crosses a
//! slot boundary. Within a piece the steering command `δ` is held and Eq. (1) is integrated in
//! sub-steps of at most `max_substep_s` (the core uses 1 ms): the lagged steering follows the
//! exact solution of `d(δ_a)/dt = K_δ (δ - δ_a)` (corrected Eq. 1e, see `plant::kinematic`), and
//! the pose advances on the curvature of `δ_a` at the sub-step's midpoint (a midpoint rule, so
//! the error falls with the square of the sub-step instead of linearly as with the start-of-step
//! value of the printed Eq. 1a-1c). The acceleration channel is applied without lag (the paper
//! assumes instantaneous pedals).
//!
//! Before the first buffered command (start-up) the actuator is assumed to hold the measured
//! steering and zero acceleration.

use plant::kinematic::{lag_response, step_ideal, KinematicParams, KinematicState};

use crate::clock::ns_to_secs;
use crate::plan_buffer::PlanBuffer;

/// Result of [`shift_state`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shifted {
    /// The predicted state at the target time; `delta_a_rad` is the predicted actual steering
    /// (the Plan-B QP's `u_start`).
    pub state: KinematicState,
    /// Pieces of constant command integrated.
    pub pieces: u32,
    /// Sub-steps integrated.
    pub substeps: u32,
}

/// Integrates `x` measured at `from_ns` to `to_ns` through the buffered commands, each applied
/// `t_a_ns` after its slot time. `to_ns <= from_ns` returns `x` unchanged.
pub fn shift_state(
    params: &KinematicParams,
    x: &KinematicState,
    from_ns: u64,
    to_ns: u64,
    t_a_ns: u64,
    buffer: &PlanBuffer,
    max_substep_s: f64,
) -> Shifted {
    let h_max_ns = crate::clock::secs_to_ns(max_substep_s).max(1);
    let hold_steering = x.delta_a_rad;
    let mut s = *x;
    let mut tau = from_ns;
    let mut out = Shifted {
        state: s,
        pieces: 0,
        substeps: 0,
    };
    while tau < to_ns {
        // The command the actuator applies at tau was issued at tau - t_a.
        let (steer, accel, next_change) = match tau.checked_sub(t_a_ns) {
            Some(src) => match buffer.command_at(src) {
                Some(c) => (
                    c.steering_rad,
                    c.accel_mps2,
                    buffer
                        .next_change_after(src)
                        .map(|n| n.saturating_add(t_a_ns)),
                ),
                None => (
                    hold_steering,
                    0.0,
                    buffer
                        .next_change_after(src)
                        .map(|n| n.saturating_add(t_a_ns)),
                ),
            },
            None => (
                hold_steering,
                0.0,
                Some(
                    buffer
                        .slots()
                        .first()
                        .map_or(t_a_ns, |f| f.start_ns.saturating_add(t_a_ns)),
                ),
            ),
        };
        let piece_end = next_change.map_or(to_ns, |n| n.min(to_ns)).max(tau + 1);
        let piece_end = piece_end.min(to_ns);
        let mut t = tau;
        while t < piece_end {
            let h_ns = (piece_end - t).min(h_max_ns);
            s = substep(params, &s, steer, accel, ns_to_secs(h_ns));
            t += h_ns;
            out.substeps += 1;
        }
        out.pieces += 1;
        tau = piece_end;
    }
    out.state = s;
    out
}

/// One sub-step of Eq. (1) with the steering command held: pose on the midpoint lagged
/// steering, lag exact.
fn substep(
    p: &KinematicParams,
    s: &KinematicState,
    delta_cmd_rad: f64,
    accel_mps2: f64,
    h_s: f64,
) -> KinematicState {
    let delta_mid = lag_response(delta_cmd_rad, s.delta_a_rad, p.k_delta_per_s, 0.5 * h_s);
    let mut next = step_ideal(p, s, delta_mid, accel_mps2, h_s);
    next.delta_a_rad = lag_response(delta_cmd_rad, s.delta_a_rad, p.k_delta_per_s, h_s);
    next
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan_buffer::PlanCommand;
    use ipc_schema::CommandSource;
    use plant::kinematic::step_with_lag;
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;

    fn buffer_with(first_ns: u64, dt_ns: u64, cmds: &[(f64, f64)]) -> PlanBuffer {
        let mut b = PlanBuffer::new(256, 10_000 * MS, 4.0);
        let plan: Vec<PlanCommand> = cmds
            .iter()
            .map(|&(d, a)| PlanCommand {
                steering_rad: d,
                accel_mps2: a,
                speed_mps: 0.0,
            })
            .collect();
        b.write_plan(first_ns, dt_ns, &plan, CommandSource::Primary, 0)
            .unwrap();
        b
    }

    /// Direct closed loop: the paper's `step_with_lag` with 1 us steps, looking the applied
    /// command up at every step (no piece splitting, no midpoint rule).
    fn reference(
        p: &KinematicParams,
        x: &KinematicState,
        from_ns: u64,
        to_ns: u64,
        t_a_ns: u64,
        b: &PlanBuffer,
    ) -> KinematicState {
        let h = 1_000u64;
        let mut s = *x;
        let mut t = from_ns;
        while t < to_ns {
            let step = h.min(to_ns - t);
            let (d, a) = match t.checked_sub(t_a_ns).and_then(|src| b.command_at(src)) {
                Some(c) => (c.steering_rad, c.accel_mps2),
                None => (x.delta_a_rad, 0.0),
            };
            s = step_with_lag(p, &s, d, a, ns_to_secs(step));
            t += step;
        }
        s
    }

    fn close(a: &KinematicState, b: &KinematicState, tol_m: f64, tol_rad: f64) -> bool {
        (a.x_m - b.x_m).abs() < tol_m
            && (a.y_m - b.y_m).abs() < tol_m
            && (a.yaw_rad - b.yaw_rad).abs() < tol_rad
            && (a.v_mps - b.v_mps).abs() < 1e-6
            && (a.delta_a_rad - b.delta_a_rad).abs() < tol_rad
    }

    #[test]
    fn no_time_no_change() {
        let p = KinematicParams::default();
        let x = KinematicState {
            v_mps: 10.0,
            ..Default::default()
        };
        let b = buffer_with(0, 40 * MS, &[(0.1, 0.0)]);
        let r = shift_state(&p, &x, 5 * MS, 5 * MS, 0, &b, 1e-3);
        assert_eq!(r.state, x);
        assert_eq!(r.pieces, 0);
    }

    #[test]
    fn matches_direct_fine_integration_through_several_slots() {
        let p = KinematicParams::default();
        let x = KinematicState {
            x_m: 3.0,
            y_m: -1.0,
            yaw_rad: 0.4,
            v_mps: 30.0,
            delta_a_rad: 0.02,
        };
        let b = buffer_with(
            100 * MS,
            40 * MS,
            &[(0.05, 1.0), (-0.03, -2.0), (0.08, 0.5), (0.0, 0.0)],
        );
        // Measured at 110 ms, shifted by 95 ms with t_a = 20 ms: the actuator applies the
        // commands of 90..185 ms, crossing the start of the buffer and two slot boundaries.
        let from = 110 * MS;
        let to = 205 * MS;
        let t_a = 20 * MS;
        let r = shift_state(&p, &x, from, to, t_a, &b, 1e-3);
        let want = reference(&p, &x, from, to, t_a, &b);
        // The reference's own error is O(1 us); the midpoint rule at 1 ms is far below 1 mm.
        assert!(
            close(&r.state, &want, 1e-4, 1e-6),
            "{:?}\n{:?}",
            r.state,
            want
        );
        assert_eq!(r.pieces, 4, "hold, then slots 1, 2, 3");
    }

    #[test]
    fn the_transport_delay_shifts_which_command_applies() {
        let p = KinematicParams::default();
        let x = KinematicState {
            v_mps: 20.0,
            ..Default::default()
        };
        let b = buffer_with(0, 40 * MS, &[(0.0, 0.0), (0.2, 0.0)]);
        // Over [0, 40 ms) with t_a = 0 the straight command applies: no yaw.
        let r0 = shift_state(&p, &x, 0, 40 * MS, 0, &b, 1e-3);
        assert!(r0.state.yaw_rad.abs() < 1e-12);
        // With t_a = 30 ms, the actuator holds the measured steering until 30 ms and applies the
        // first slot after; a positive command issued at 40 ms arrives at 70 ms.
        let r1 = shift_state(&p, &x, 0, 70 * MS, 30 * MS, &b, 1e-3);
        assert!(r1.state.delta_a_rad.abs() < 1e-12);
        let r2 = shift_state(&p, &x, 0, 80 * MS, 30 * MS, &b, 1e-3);
        let lag = 0.2 * (1.0 - (-30.0f64 * 0.010).exp());
        assert!((r2.state.delta_a_rad - lag).abs() < 1e-12);
    }

    #[test]
    fn after_the_buffer_the_minimum_risk_command_applies() {
        let p = KinematicParams::default();
        let x = KinematicState {
            v_mps: 2.0,
            ..Default::default()
        };
        let b = buffer_with(0, 40 * MS, &[(0.0, 0.0)]);
        // After 40 ms the buffer brakes at 4 m/s^2: 2 m/s stops within 0.5 s.
        let r = shift_state(&p, &x, 0, 1_000 * MS, 0, &b, 1e-3);
        assert_eq!(r.state.v_mps, 0.0);
        let stop = 2.0 * 0.04 + 4.0 / (2.0 * 4.0);
        assert!((r.state.x_m - stop).abs() < 1e-9, "{}", r.state.x_m);
    }

    proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(ProptestConfig {
            cases: 64,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5_41f7),
            ..ProptestConfig::default()
        })]
        #[test]
        fn agrees_with_direct_integration_on_random_plans(
            v in 0.0f64..60.0,
            yaw in -3.0f64..3.0,
            delta0 in -0.3f64..0.3,
            cmds in proptest::collection::vec((-0.4f64..0.4, -6.0f64..3.0), 1..10),
            first_ms in 0u64..80,
            from_ms in 0u64..120,
            td_ms in 0u64..150,
            ta_ms in 0u64..60,
        ) {
            let p = KinematicParams::default();
            let x = KinematicState { x_m: 0.0, y_m: 0.0, yaw_rad: yaw, v_mps: v, delta_a_rad: delta0 };
            let b = buffer_with(first_ms * MS, 40 * MS, &cmds);
            let from = from_ms * MS;
            let to = from + td_ms * MS;
            let r = shift_state(&p, &x, from, to, ta_ms * MS, &b, 1e-3);
            let want = reference(&p, &x, from, to, ta_ms * MS, &b);
            // Tolerance scales with the distance covered (error per metre of the 1 us
            // reference and the 1 ms midpoint rule together well under 1e-4).
            // Error model: the 1 ms midpoint rule errs by about h^2/24 * v * ∫|κ''| and the
            // 1 us left-point reference by about h_ref/2 * v * ∫|κ'|, with ∫|κ''| <= K ∫|κ'| and
            // ∫|κ'| bounded by the total variation of tan(δ)/L over the commands.
            let tv_kappa = (delta0.tan().abs()
                + 2.0 * cmds.iter().map(|c| c.0.tan().abs()).sum::<f64>())
                / p.wheelbase_m;
            let h = 1e-3;
            let yaw_tol = 1e-9 + 3.0 * v * tv_kappa * (h * h / 24.0 * p.k_delta_per_s + 0.5e-6);
            let dist = v * ns_to_secs(to - from);
            let pos_tol = 1e-9 + yaw_tol * dist;
            prop_assert!(close(&r.state, &want, pos_tol, yaw_tol), "{:?} vs {:?}", r.state, want);
        }
    }
}
