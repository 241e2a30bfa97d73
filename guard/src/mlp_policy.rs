//! The in-process adapter for `policy_example::DrivingPolicy` (the paper's LE controller of
//! Experiment C) behind the guard's [`Policy`] trait: for the deterministic simulation and the
//! benchmarks. It never times out by itself; the core validates its answers like any other.

use ipc_schema::VehicleState;
use policy_example::DrivingPolicy;

use crate::clock::Clock;
use crate::policy::{Policy, PolicyAnswer, PolicyFault};

/// A `DrivingPolicy` queried in-process.
#[derive(Debug, Clone)]
pub struct MlpPolicy {
    name: String,
    inner: DrivingPolicy,
}

impl MlpPolicy {
    pub fn new(name: impl Into<String>, inner: DrivingPolicy) -> Self {
        Self {
            name: name.into(),
            inner,
        }
    }

    pub fn inner(&self) -> &DrivingPolicy {
        &self.inner
    }
}

impl Policy for MlpPolicy {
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
        // Non-finite answers are passed on: rejecting them is the core's job.
        let a = self.inner.act(state);
        Ok(PolicyAnswer {
            steering_rad: a.steering_rad,
            accel_mps2: a.accel_mps2,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;
    use plant::track::Track;
    use policy_example::PolicyConfig;

    #[test]
    fn answers_like_the_wrapped_policy() {
        let track = Track::builtin("rounded_rectangle").unwrap();
        let cfg = PolicyConfig::builtin("mlp").unwrap();
        let inner = DrivingPolicy::builtin("mlp", track.clone(), cfg).unwrap();
        let mut p = MlpPolicy::new("mlp", inner.clone());
        let (x, y, yaw) = track.point_at(10.0);
        let s = VehicleState {
            x_m: x + 0.5,
            y_m: y,
            yaw_rad: yaw,
            speed_mps: 12.0,
            ..Default::default()
        };
        let got = p.query(1, &s, u64::MAX, &SimClock::new(0)).unwrap();
        let want = inner.act(&s);
        assert_eq!(got.steering_rad, want.steering_rad);
        assert_eq!(got.accel_mps2, want.accel_mps2);
        assert!(got.steering_rad.is_finite());
        assert_eq!(p.name(), "mlp");
    }
}
