//! The policy rollout of Plan B (paper, "Controller Plan B": "shift the initial state of the LE
//! controller and conduct rollouts to obtain sequential commands Û = {û_1, ..., û_N}").
//!
//! From the shifted state `x̃_0 = x_{t̂_d|t}`, the policy is queried on the ideal no-lag model it
//! was trained in (`plant::kinematic::step_ideal`):
//!
//! `û_k = π(x̃_{k-1})`, `x̃_k = f_ideal(x̃_{k-1}, û_k, dt)`, `k = 1..N`.
//!
//! Both channels come from the rollout: the steering `û_k` is the Plan-B QP's reference and the
//! acceleration `â_k` goes to the buffer as it is. Every answer is validated here (finite,
//! plausible) and checked against the per-query and per-cycle deadlines on the clock; the first
//! failure ends the rollout. Storage is fixed-capacity ([`MAX_HORIZON`]): no allocation.

use ipc_schema::VehicleState;
use plant::kinematic::{step_ideal, KinematicParams, KinematicState};

use crate::clock::{secs_to_ns, Clock};
use crate::policy::{validate_answer, Plausibility, Policy, PolicyAnswer, PolicyFault};
use crate::watchdog::Fault;

/// The largest horizon the guard supports.
pub const MAX_HORIZON: usize = 64;

/// The kinematic part of a measured state (Eq. 1's `x = [p_x, p_y, θ, v, δ_a]`).
pub fn kinematic_from_state(s: &VehicleState) -> KinematicState {
    KinematicState {
        x_m: s.x_m,
        y_m: s.y_m,
        yaw_rad: s.yaw_rad,
        v_mps: s.speed_mps,
        delta_a_rad: s.steering_actual_rad,
    }
}

/// A predicted state as the policy sees it. The ideal kinematic world has no side slip, so the
/// lateral velocity is zero and the yaw rate is `v κ(δ_a)`; sequence number and flags are those
/// of the measured state the prediction started from.
pub fn state_from_kinematic(
    p: &KinematicParams,
    k: &KinematicState,
    stamp_ns: u64,
    measured: &VehicleState,
) -> VehicleState {
    VehicleState {
        stamp_ns,
        seq: measured.seq,
        x_m: k.x_m,
        y_m: k.y_m,
        yaw_rad: k.yaw_rad,
        speed_mps: k.v_mps,
        lateral_velocity_mps: 0.0,
        yaw_rate_radps: k.v_mps * p.curvature_per_m(k.delta_a_rad),
        steering_actual_rad: k.delta_a_rad,
        flags: measured.flags,
        _pad: 0,
    }
}

/// Time limits for one rollout, on the clock passed to [`Rollout::run`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Deadlines {
    /// Each query must be answered within this long after it is sent.
    pub per_query_ns: u64,
    /// The whole cycle (this rollout included) must be done by this time.
    pub cycle_deadline_ns: u64,
}

/// A rollout's states and actions.
#[derive(Debug, Clone)]
pub struct Rollout {
    states: [KinematicState; MAX_HORIZON + 1],
    actions: [PolicyAnswer; MAX_HORIZON],
    len: usize,
}

impl Default for Rollout {
    fn default() -> Self {
        Self {
            states: [KinematicState::default(); MAX_HORIZON + 1],
            actions: [PolicyAnswer::default(); MAX_HORIZON],
            len: 0,
        }
    }
}

/// Inputs of one rollout that stay fixed for its length.
#[derive(Debug, Clone, Copy)]
pub struct RolloutSpec<'a> {
    pub params: &'a KinematicParams,
    pub dt_s: f64,
    /// Horizon `N` (at most [`MAX_HORIZON`]; larger values are cut to it).
    pub horizon: usize,
    /// Plant time of `x̃_0`.
    pub start_ns: u64,
    /// The measured state the prediction started from (sequence number, flags).
    pub measured: &'a VehicleState,
    pub plausibility: &'a Plausibility,
    pub deadlines: Deadlines,
    pub cycle_id: u64,
}

impl Rollout {
    /// Rolls `policy` out from `x0`. On a fault the rollout is incomplete (`len` tells how far
    /// it got) and the fault says why.
    pub fn run(
        &mut self,
        spec: &RolloutSpec<'_>,
        x0: &KinematicState,
        policy: &mut dyn Policy,
        clock: &dyn Clock,
    ) -> Result<(), Fault> {
        self.run_observed(spec, x0, policy, clock, &mut |_, _| {})
    }

    /// [`Rollout::run`], telling `round_trip` each query's round trip ([`query_observed`]).
    pub fn run_observed(
        &mut self,
        spec: &RolloutSpec<'_>,
        x0: &KinematicState,
        policy: &mut dyn Policy,
        clock: &dyn Clock,
        round_trip: &mut dyn FnMut(u64, bool),
    ) -> Result<(), Fault> {
        let n = spec.horizon.min(MAX_HORIZON);
        let dt_ns = secs_to_ns(spec.dt_s);
        self.len = 0;
        self.states[0] = *x0;
        for k in 0..n {
            let stamp = spec.start_ns.saturating_add(dt_ns.saturating_mul(k as u64));
            let query_state =
                state_from_kinematic(spec.params, &self.states[k], stamp, spec.measured);
            let answer =
                query_observed(policy, spec.cycle_id, &query_state, spec, clock, round_trip)?;
            self.actions[k] = answer;
            self.states[k + 1] = step_ideal(
                spec.params,
                &self.states[k],
                answer.steering_rad,
                answer.accel_mps2,
                spec.dt_s,
            );
            self.len = k + 1;
        }
        Ok(())
    }

    /// A one-step "rollout": the answer `a` for the state `x0` (the passthrough mode's single
    /// query), with `x̃_1` predicted on the ideal model.
    pub fn set_single(
        &mut self,
        x0: KinematicState,
        a: PolicyAnswer,
        p: &KinematicParams,
        dt_s: f64,
    ) {
        self.states[0] = x0;
        self.actions[0] = a;
        self.states[1] = step_ideal(p, &x0, a.steering_rad, a.accel_mps2, dt_s);
        self.len = 1;
    }

    /// Number of actions (`N` after a complete rollout).
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// `û_1..û_N` (index 0 is `û_1`).
    pub fn actions(&self) -> &[PolicyAnswer] {
        &self.actions[..self.len]
    }

    /// `x̃_0..x̃_N`.
    pub fn states(&self) -> &[KinematicState] {
        &self.states[..=self.len]
    }

    /// Copies the steering channel `û_1..û_N` into `out` (which must hold `len()` values).
    pub fn steering_into(&self, out: &mut [f64]) {
        for (o, a) in out.iter_mut().zip(self.actions()) {
            *o = a.steering_rad;
        }
    }
}

/// One query with the guard's checks: the per-query deadline, the cycle deadline and
/// validation of the answer. Used by the rollout and by health checks.
pub fn query_checked(
    policy: &mut dyn Policy,
    cycle_id: u64,
    state: &VehicleState,
    spec: &RolloutSpec<'_>,
    clock: &dyn Clock,
) -> Result<PolicyAnswer, Fault> {
    query_observed(policy, cycle_id, state, spec, clock, &mut |_, _| {})
}

/// [`query_checked`], telling `round_trip` the query's round trip on the clock (ns, and whether
/// it timed out: then the time waited) whenever the policy answered or timed out
/// ([`crate::answer_time`] learns each policy's bound from them).
pub fn query_observed(
    policy: &mut dyn Policy,
    cycle_id: u64,
    state: &VehicleState,
    spec: &RolloutSpec<'_>,
    clock: &dyn Clock,
    round_trip: &mut dyn FnMut(u64, bool),
) -> Result<PolicyAnswer, Fault> {
    let sent = clock.now_ns();
    if sent > spec.deadlines.cycle_deadline_ns {
        return Err(Fault::CycleOverrun);
    }
    let deadline = sent
        .saturating_add(spec.deadlines.per_query_ns)
        .min(spec.deadlines.cycle_deadline_ns);
    let answer = match policy.query(cycle_id, state, deadline, clock) {
        Ok(a) => a,
        Err(f) => {
            if f == PolicyFault::Timeout {
                round_trip(clock.now_ns().saturating_sub(sent), true);
            }
            return Err(Fault::Policy(f));
        }
    };
    let received = clock.now_ns();
    let timed_out = received > sent.saturating_add(spec.deadlines.per_query_ns);
    round_trip(received.saturating_sub(sent), timed_out);
    if timed_out {
        return Err(Fault::Policy(PolicyFault::Timeout));
    }
    if received > spec.deadlines.cycle_deadline_ns {
        return Err(Fault::CycleOverrun);
    }
    validate_answer(&answer, spec.plausibility).map_err(Fault::Policy)?;
    Ok(answer)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;
    use crate::policy::{Behaviour, InProcess, ScriptedPolicy};

    fn spec<'a>(
        p: &'a KinematicParams,
        m: &'a VehicleState,
        pl: &'a Plausibility,
        n: usize,
    ) -> RolloutSpec<'a> {
        RolloutSpec {
            params: p,
            dt_s: 0.04,
            horizon: n,
            start_ns: 1_000,
            measured: m,
            plausibility: pl,
            deadlines: Deadlines {
                per_query_ns: 1_000_000,
                cycle_deadline_ns: u64::MAX,
            },
            cycle_id: 7,
        }
    }

    /// A proportional lateral controller towards y = 0 with speed hold.
    fn to_centre(s: &VehicleState) -> PolicyAnswer {
        PolicyAnswer {
            steering_rad: (-0.05 * s.y_m - 0.5 * s.yaw_rad).clamp(-0.5, 0.5),
            accel_mps2: 10.0 - s.speed_mps,
        }
    }

    #[test]
    fn rollout_follows_the_recursion_on_the_ideal_model() {
        let p = KinematicParams::default();
        let m = VehicleState::default();
        let pl = Plausibility::default();
        let sp = spec(&p, &m, &pl, 8);
        let x0 = KinematicState {
            y_m: 2.0,
            v_mps: 8.0,
            delta_a_rad: 0.3,
            ..Default::default()
        };
        let mut r = Rollout::default();
        let mut pol = InProcess::new("p", to_centre);
        let clock = SimClock::new(0);
        r.run(&sp, &x0, &mut pol, &clock).unwrap();
        assert_eq!(r.len(), 8);
        // Recompute û_k = π(x̃_{k-1}), x̃_k = f(x̃_{k-1}, û_k) independently.
        let mut x = x0;
        for k in 0..8 {
            let q = state_from_kinematic(&p, &x, 1_000 + k as u64 * 40_000_000, &m);
            let u = to_centre(&q);
            assert_eq!(r.actions()[k], u);
            x = step_ideal(&p, &x, u.steering_rad, u.accel_mps2, 0.04);
            assert_eq!(r.states()[k + 1], x);
        }
        // The first query saw the shifted state's actual steering, not the command.
        assert_eq!(r.states()[0].delta_a_rad, 0.3);
        let mut steer = [0.0; 8];
        r.steering_into(&mut steer);
        assert_eq!(steer[3], r.actions()[3].steering_rad);
    }

    #[test]
    fn horizon_is_capped() {
        let p = KinematicParams::default();
        let m = VehicleState::default();
        let pl = Plausibility::default();
        let sp = spec(&p, &m, &pl, 1_000);
        let mut r = Rollout::default();
        let clock = SimClock::new(0);
        r.run(
            &sp,
            &KinematicState::default(),
            &mut InProcess::new("p", to_centre),
            &clock,
        )
        .unwrap();
        assert_eq!(r.len(), MAX_HORIZON);
    }

    #[test]
    fn faults_stop_the_rollout() {
        let p = KinematicParams::default();
        let m = VehicleState::default();
        let pl = Plausibility::default();
        let clock = SimClock::new(0);
        let mut r = Rollout::default();
        let x0 = KinematicState::default();

        // Slow answers: 2 ms per query against a 1 ms deadline.
        let mut slow = ScriptedPolicy::new("slow", to_centre).with_clock(clock.clone(), 2_000_000);
        let e = r
            .run(&spec(&p, &m, &pl, 8), &x0, &mut slow, &clock)
            .unwrap_err();
        assert_eq!(e, Fault::Policy(PolicyFault::Timeout));
        assert_eq!(r.len(), 0);

        // Invalid answers are caught here, not trusted to the policy.
        let mut nan = ScriptedPolicy::new("nan", to_centre).during(
            0,
            100,
            Behaviour::Answer(PolicyAnswer {
                steering_rad: f64::NAN,
                accel_mps2: 0.0,
            }),
        );
        let e = r
            .run(&spec(&p, &m, &pl, 8), &x0, &mut nan, &clock)
            .unwrap_err();
        assert!(matches!(e, Fault::Policy(PolicyFault::Invalid(_))));

        // The cycle deadline cuts a rollout that is fast per query but too long in total.
        let mut ok = ScriptedPolicy::new("ok", to_centre).with_clock(clock.clone(), 100_000);
        let mut sp = spec(&p, &m, &pl, 20);
        sp.deadlines.cycle_deadline_ns = clock.now_ns() + 550_000;
        let e = r.run(&sp, &x0, &mut ok, &clock).unwrap_err();
        assert_eq!(e, Fault::CycleOverrun);
        assert_eq!(r.len(), 5);

        let mut dead = ScriptedPolicy::new("dead", to_centre).during(
            0,
            100,
            Behaviour::Fault(PolicyFault::Dead),
        );
        let e = r
            .run(&spec(&p, &m, &pl, 8), &x0, &mut dead, &clock)
            .unwrap_err();
        assert_eq!(e, Fault::Policy(PolicyFault::Dead));
    }
}
