//! Actuators between a received command and the tyres: the command-processing delay `t_a`
//! (a transport queue with zero-order hold), steering as a first-order lag with angle and rate
//! limits (paper, "System dynamics": `d(delta_a)/dt = K_delta (delta - delta_a)`), and
//! acceleration/braking limits.

use std::collections::VecDeque;

use crate::vehicle::VehicleParams;

/// A command as the vehicle applies it.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Command {
    pub steering_rad: f64,
    pub accel_mps2: f64,
}

/// Commands in flight: a command received at `t` takes effect at `t + t_a` and holds until the
/// next one takes effect (zero-order hold).
#[derive(Clone, Debug)]
pub struct TransportQueue {
    delay_ns: u64,
    pending: VecDeque<(u64, Command)>,
}

impl TransportQueue {
    pub fn new(delay_ns: u64) -> Self {
        Self {
            delay_ns,
            pending: VecDeque::new(),
        }
    }

    pub fn delay_ns(&self) -> u64 {
        self.delay_ns
    }

    /// Queues a command received at `received_ns`; returns when it takes effect. Receive times
    /// must not decrease (the caller's clock is monotonic); a command received at the same time
    /// as the previous one replaces it, since only the last of them would ever be in effect.
    pub fn push(&mut self, received_ns: u64, command: Command) -> u64 {
        let apply_ns = received_ns.saturating_add(self.delay_ns);
        match self.pending.back_mut() {
            Some((t, c)) if *t >= apply_ns => {
                *t = apply_ns;
                *c = command;
            }
            _ => self.pending.push_back((apply_ns, command)),
        }
        apply_ns
    }

    /// When the next queued command takes effect.
    pub fn next_apply_ns(&self) -> Option<u64> {
        self.pending.front().map(|(t, _)| *t)
    }

    /// Removes and returns the last command due at or before `now_ns` (earlier due ones are
    /// superseded).
    pub fn pop_due(&mut self, now_ns: u64) -> Option<Command> {
        let mut due = None;
        while let Some(&(t, c)) = self.pending.front() {
            if t > now_ns {
                break;
            }
            due = Some(c);
            self.pending.pop_front();
        }
        due
    }

    pub fn clear(&mut self) {
        self.pending.clear();
    }

    pub fn len(&self) -> usize {
        self.pending.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

/// Actuator limits of a vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActuatorLimits {
    pub steering_max_rad: f64,
    pub steering_rate_max_radps: f64,
    pub k_delta_per_s: f64,
    pub accel_max_mps2: f64,
    pub brake_max_mps2: f64,
}

impl ActuatorLimits {
    pub fn of(v: &VehicleParams) -> Self {
        Self {
            steering_max_rad: v.steering_max_rad,
            steering_rate_max_radps: v.steering_rate_max_radps,
            k_delta_per_s: v.k_delta_per_s,
            accel_max_mps2: v.accel_max_mps2,
            brake_max_mps2: v.brake_max_mps2,
        }
    }

    /// The command the actuators can follow: steering within the angle limit, acceleration
    /// within `[-brake_max, accel_max]`.
    pub fn clamp(&self, c: Command) -> Command {
        Command {
            steering_rad: c
                .steering_rad
                .clamp(-self.steering_max_rad, self.steering_max_rad),
            accel_mps2: c
                .accel_mps2
                .clamp(-self.brake_max_mps2, self.accel_max_mps2),
        }
    }

    /// Steering rate of the lag `K (delta - delta_a)`, limited to the rate limit, and zero where
    /// it would push past the angle limit.
    pub fn steering_rate_radps(&self, delta_cmd_rad: f64, delta_a_rad: f64) -> f64 {
        let rate = (self.k_delta_per_s * (delta_cmd_rad - delta_a_rad))
            .clamp(-self.steering_rate_max_radps, self.steering_rate_max_radps);
        if (delta_a_rad >= self.steering_max_rad && rate > 0.0)
            || (delta_a_rad <= -self.steering_max_rad && rate < 0.0)
        {
            0.0
        } else {
            rate
        }
    }

    /// One step of the steering lag over `dt_s` with the command held: the exact lag solution
    /// (corrected Eq. 1e, [`crate::kinematic::lag_response`]) with its change limited to
    /// `rate_max dt`, then the angle limit. Exactly the paper's lag when no limit binds.
    pub fn steering_step_rad(&self, delta_cmd_rad: f64, delta_a_rad: f64, dt_s: f64) -> f64 {
        let exact =
            crate::kinematic::lag_response(delta_cmd_rad, delta_a_rad, self.k_delta_per_s, dt_s);
        let max_change = self.steering_rate_max_radps * dt_s;
        let change = exact - delta_a_rad;
        // Return `exact` itself when no rate limit binds, so the result is bit-identical to
        // the lag solution (delta_a + (exact - delta_a) can differ in the last bit).
        let limited = if change.abs() <= max_change {
            exact
        } else {
            delta_a_rad + max_change.copysign(change)
        };
        limited.clamp(-self.steering_max_rad, self.steering_max_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(s: f64) -> Command {
        Command {
            steering_rad: s,
            accel_mps2: 0.0,
        }
    }

    #[test]
    fn queue_applies_after_delay_with_hold() {
        let mut q = TransportQueue::new(100);
        assert_eq!(q.push(0, cmd(1.0)), 100);
        q.push(50, cmd(2.0));
        assert_eq!(q.pop_due(99), None);
        assert_eq!(q.pop_due(100), Some(cmd(1.0)));
        assert_eq!(q.next_apply_ns(), Some(150));
        // Two due at once: the later wins.
        q.push(60, cmd(3.0));
        assert_eq!(q.pop_due(1000), Some(cmd(3.0)));
        assert!(q.is_empty());
    }

    #[test]
    fn same_time_replaces() {
        let mut q = TransportQueue::new(10);
        q.push(5, cmd(1.0));
        q.push(5, cmd(2.0));
        assert_eq!(q.len(), 1);
        assert_eq!(q.pop_due(15), Some(cmd(2.0)));
    }

    #[test]
    fn rate_limit_binds() {
        let lim = ActuatorLimits::of(&VehicleParams::prius());
        let d = lim.steering_step_rad(0.5, 0.0, 0.01);
        assert!((d - lim.steering_rate_max_radps * 0.01).abs() < 1e-15);
        assert_eq!(
            lim.steering_rate_radps(0.5, 0.0),
            lim.steering_rate_max_radps
        );
        assert_eq!(lim.steering_rate_radps(1.0, lim.steering_max_rad), 0.0);
    }
}
