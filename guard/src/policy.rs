//! The guard's view of a driving policy: a black box that maps a state to an action.
//!
//! The guard rolls a policy out over predicted states (paper, "Controller Plan B": "conduct
//! rollouts to obtain sequential commands Û"), so a policy must answer as a pure function of the
//! state it is given. Implementations: an IPC client (live binary), [`InProcess`] around any
//! `FnMut(&VehicleState) -> PolicyAnswer` or the `policy_example` MLP (simulation, benchmarks),
//! and [`ScriptedPolicy`] (tests: latency, faults, bad values on cue).
//!
//! A policy is untrusted: [`validate_answer`] (called by the core, never left to the policy)
//! rejects non-finite or implausible answers, and the core checks every answer against its
//! deadline on the clock it passes in.

use ipc_schema::VehicleState;

use crate::clock::Clock;

/// A policy's action.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PolicyAnswer {
    /// Desired road-wheel steering angle, radians (positive to the left).
    pub steering_rad: f64,
    /// Desired longitudinal acceleration, metres per second squared.
    pub accel_mps2: f64,
}

/// Why a policy gave no usable answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolicyFault {
    /// No answer before the deadline.
    #[error("policy did not answer before its deadline")]
    Timeout,
    /// The policy's process (or connection) is gone.
    #[error("policy is dead")]
    Dead,
    /// The answer failed validation.
    #[error("policy answer is invalid: {0}")]
    Invalid(String),
    /// The policy said it cannot act on this state.
    #[error("policy cannot act on this state")]
    CannotAct,
}

/// A driving policy queried by the guard.
pub trait Policy: Send {
    /// The name the policy is known by (telemetry, logs, swap requests).
    fn name(&self) -> &str;

    /// Action for `state`. `deadline_ns` (on `clock`) is when the guard stops waiting; a
    /// transport should give up at that time and return [`PolicyFault::Timeout`]. The core
    /// enforces the deadline itself as well, so an answer that comes late is a timeout even if
    /// the policy returned `Ok`.
    fn query(
        &mut self,
        cycle_id: u64,
        state: &VehicleState,
        deadline_ns: u64,
        clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault>;
}

impl<P: Policy + ?Sized> Policy for Box<P> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn query(
        &mut self,
        cycle_id: u64,
        state: &VehicleState,
        deadline_ns: u64,
        clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault> {
        (**self).query(cycle_id, state, deadline_ns, clock)
    }
}

/// Bounds an answer must lie within to be believed at all.
///
/// These are plausibility limits, wider than the actuator limits (the safety envelope clamps to
/// those): an answer outside them means the policy is broken, not merely aggressive.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Plausibility {
    pub max_abs_steering_rad: f64,
    pub max_abs_accel_mps2: f64,
}

impl Default for Plausibility {
    /// A road wheel never turns past 90 degrees; no car accelerates or brakes at 5 g.
    fn default() -> Self {
        Self {
            max_abs_steering_rad: std::f64::consts::FRAC_PI_2,
            max_abs_accel_mps2: 50.0,
        }
    }
}

/// Checks that an answer is finite and plausible.
pub fn validate_answer(a: &PolicyAnswer, limits: &Plausibility) -> Result<(), PolicyFault> {
    if !a.steering_rad.is_finite() || !a.accel_mps2.is_finite() {
        return Err(PolicyFault::Invalid(format!(
            "non-finite answer (steering {} rad, accel {} m/s^2)",
            a.steering_rad, a.accel_mps2
        )));
    }
    if a.steering_rad.abs() > limits.max_abs_steering_rad {
        return Err(PolicyFault::Invalid(format!(
            "steering {} rad beyond plausible {} rad",
            a.steering_rad, limits.max_abs_steering_rad
        )));
    }
    if a.accel_mps2.abs() > limits.max_abs_accel_mps2 {
        return Err(PolicyFault::Invalid(format!(
            "acceleration {} m/s^2 beyond plausible {} m/s^2",
            a.accel_mps2, limits.max_abs_accel_mps2
        )));
    }
    Ok(())
}

/// An in-process policy around a function of the state (never times out by itself: the core's
/// deadline check on the clock still applies).
pub struct InProcess<F> {
    name: String,
    act: F,
}

impl<F> InProcess<F>
where
    F: FnMut(&VehicleState) -> PolicyAnswer + Send,
{
    pub fn new(name: impl Into<String>, act: F) -> Self {
        Self {
            name: name.into(),
            act,
        }
    }
}

impl<F> Policy for InProcess<F>
where
    F: FnMut(&VehicleState) -> PolicyAnswer + Send,
{
    fn name(&self) -> &str {
        &self.name
    }
    fn query(
        &mut self,
        _cycle_id: u64,
        state: &VehicleState,
        _deadline_ns: u64,
        _clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault> {
        Ok((self.act)(state))
    }
}

/// What a [`ScriptedPolicy`] does in a given cycle.
#[derive(Debug, Clone, PartialEq)]
pub enum Behaviour {
    /// Answer with the policy's function of the state.
    Normal,
    /// Answer normally but take this long per query (advances the scripted clock).
    Slow { per_query_ns: u64 },
    /// Return this fault on every query.
    Fault(PolicyFault),
    /// Answer this fixed value regardless of the state (e.g. NaN, or out of range).
    Answer(PolicyAnswer),
}

/// A test policy: a function of the state plus a script of behaviours by cycle.
///
/// With [`ScriptedPolicy::with_clock`] every query advances a shared [`crate::clock::SimClock`]
/// by the configured latency, so deadlines can be exercised deterministically.
pub struct ScriptedPolicy<F> {
    name: String,
    act: F,
    base_latency_ns: u64,
    clock: Option<crate::clock::SimClock>,
    /// `(first_cycle, last_cycle_inclusive, behaviour)`; the first matching entry wins.
    script: Vec<(u64, u64, Behaviour)>,
    queries: u64,
}

impl<F> ScriptedPolicy<F>
where
    F: FnMut(&VehicleState) -> PolicyAnswer + Send,
{
    pub fn new(name: impl Into<String>, act: F) -> Self {
        Self {
            name: name.into(),
            act,
            base_latency_ns: 0,
            clock: None,
            script: Vec::new(),
            queries: 0,
        }
    }

    /// Every query advances `clock` by `latency_ns` (plus any `Slow` extra).
    pub fn with_clock(mut self, clock: crate::clock::SimClock, latency_ns: u64) -> Self {
        self.clock = Some(clock);
        self.base_latency_ns = latency_ns;
        self
    }

    /// Behave as `b` in cycles `first..=last`.
    pub fn during(mut self, first: u64, last: u64, b: Behaviour) -> Self {
        self.script.push((first, last, b));
        self
    }

    /// Queries answered or refused so far.
    pub fn queries(&self) -> u64 {
        self.queries
    }

    fn behaviour(&self, cycle_id: u64) -> Behaviour {
        self.script
            .iter()
            .find(|(a, b, _)| (*a..=*b).contains(&cycle_id))
            .map(|(_, _, b)| b.clone())
            .unwrap_or(Behaviour::Normal)
    }
}

impl<F> Policy for ScriptedPolicy<F>
where
    F: FnMut(&VehicleState) -> PolicyAnswer + Send,
{
    fn name(&self) -> &str {
        &self.name
    }

    fn query(
        &mut self,
        cycle_id: u64,
        state: &VehicleState,
        _deadline_ns: u64,
        _clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault> {
        self.queries += 1;
        let b = self.behaviour(cycle_id);
        let extra = match b {
            Behaviour::Slow { per_query_ns } => per_query_ns,
            _ => 0,
        };
        if let Some(c) = &self.clock {
            c.advance_ns(self.base_latency_ns.saturating_add(extra));
        }
        match b {
            Behaviour::Normal | Behaviour::Slow { .. } => Ok((self.act)(state)),
            Behaviour::Fault(f) => Err(f),
            Behaviour::Answer(a) => Ok(a),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;

    fn steer_by_y(s: &VehicleState) -> PolicyAnswer {
        PolicyAnswer {
            steering_rad: -0.1 * s.y_m,
            accel_mps2: 0.0,
        }
    }

    #[test]
    fn validation_rejects_non_finite_and_implausible() {
        let lim = Plausibility::default();
        let ok = PolicyAnswer {
            steering_rad: 0.3,
            accel_mps2: -3.0,
        };
        assert!(validate_answer(&ok, &lim).is_ok());
        for bad in [
            PolicyAnswer {
                steering_rad: f64::NAN,
                accel_mps2: 0.0,
            },
            PolicyAnswer {
                steering_rad: 0.0,
                accel_mps2: f64::NEG_INFINITY,
            },
            PolicyAnswer {
                steering_rad: 2.0,
                accel_mps2: 0.0,
            },
            PolicyAnswer {
                steering_rad: 0.0,
                accel_mps2: 60.0,
            },
        ] {
            assert!(
                matches!(validate_answer(&bad, &lim), Err(PolicyFault::Invalid(_))),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn scripted_policy_follows_its_script_and_advances_the_clock() {
        let clock = SimClock::new(0);
        let mut p = ScriptedPolicy::new("s", steer_by_y)
            .with_clock(clock.clone(), 1_000)
            .during(2, 3, Behaviour::Fault(PolicyFault::Dead))
            .during(
                5,
                5,
                Behaviour::Answer(PolicyAnswer {
                    steering_rad: f64::NAN,
                    accel_mps2: 0.0,
                }),
            )
            .during(
                6,
                6,
                Behaviour::Slow {
                    per_query_ns: 9_000,
                },
            );
        let s = VehicleState {
            y_m: 2.0,
            ..Default::default()
        };
        let a = p.query(1, &s, u64::MAX, &clock).unwrap();
        assert!((a.steering_rad + 0.2).abs() < 1e-15);
        assert_eq!(clock.now_ns(), 1_000);
        assert_eq!(p.query(2, &s, u64::MAX, &clock), Err(PolicyFault::Dead));
        assert_eq!(p.query(3, &s, u64::MAX, &clock), Err(PolicyFault::Dead));
        assert!(p.query(4, &s, u64::MAX, &clock).is_ok());
        assert!(p
            .query(5, &s, u64::MAX, &clock)
            .unwrap()
            .steering_rad
            .is_nan());
        let before = clock.now_ns();
        assert!(p.query(6, &s, u64::MAX, &clock).is_ok());
        assert_eq!(clock.now_ns() - before, 10_000);
        assert_eq!(p.queries(), 6);
        assert_eq!(p.name(), "s");
    }
}
