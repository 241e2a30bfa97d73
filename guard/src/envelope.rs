//! The safety envelope (issue 5, part 2; beyond the paper): every forwarded command is finite
//! and within the steering, steering-rate, acceleration and friction-limited lateral
//! acceleration bounds. Violations are clamped and counted; a non-finite value is never
//! forwarded (it is replaced by a safe value and counted).
//!
//! - steering: `|δ| <= δ_max`;
//! - friction: no more steering than the car can turn on, in steady state:
//!   `|δ| <= atan(μ g L / (C_r v²)) + U_lim` (see below);
//! - steering rate: over any interval shorter than the rate window `W` (the planning slot
//!   `dt`), the forwarded steering changes by at most `rate_max · W`. A command valid from `t`
//!   must lie within `rate_max · W` of every steering value in force during `[t - W, t)`. For a
//!   plan whose slots are `dt = W` apart this is exactly the Plan-B QP's
//!   `|u_i - u_{i-1}| <= rate_max dt`; it also holds across plans that start at any offset
//!   from the previous plan's slot grid (a new plan's first slot shortly after an old slot
//!   boundary must respect both old values), which a bound on consecutive changes alone would
//!   not. The times are the commands' valid-from times (their buffer slots). The core gives the
//!   QP the same range for the first slot ([`Envelope::steering_range_rad`]);
//! - acceleration: `a_min <= a <= a_max`.
//!
//! # The friction bound
//!
//! The bound is on what the car will do, not on Eq. (1)'s kinematic curvature. In a steady
//! turn of the dynamic single-track model at lateral acceleration `a_y` and speed `v`, the
//! steering is (`plant::vehicle::VehicleParams::steady_state_steering_rad`)
//!
//! ```text
//! δ_ss(v, a_y) ≈ L a_y / v² + U(a_y),     U(a_y) = α_f(a_y) - α_r(a_y),
//! Pacejka_i(α_i) = a_y / (μ g)            (both axles use the same share of their friction)
//! ```
//!
//! where `U` is the understeer angle: `K_us a_y` for small `a_y` (`K_us` the understeer
//! gradient, Rajamani eq. 3.15), and at the friction limit `a_y = μ g` the front tyre's peak
//! slip minus the rear's slip at that load, `U_lim` (for the race car 0.10 rad, against
//! 0.011 rad from the linear gradient: the tyres flatten towards their peak). Steering beyond
//! `δ_ss(v, μ g)` asks for more than the tyres give: an understeering car only scrubs its front
//! tyres (its path does not tighten, it slows and runs wide); a car whose rear saturates first
//! spins. So the envelope bounds `|δ| <= atan(μ g L / (C_r v²)) + U_lim`, with `μ` the tyres'
//! friction (`friction_mu`, `μ min(D_f, D_r)` of the vehicle) and `U_lim`
//! (`understeer_at_limit_rad`) from the vehicle's tyre curves
//! (`VehicleParams::limit_understeer_angle_rad`). `U_lim = 0` is the kinematic bound
//! `v² tan(δ) C_r / L <= μ g` of Eq. (1), right for the kinematic car and far too tight for a
//! car on tyres (at 75 m/s it allows 0.008 rad where the race car needs 0.03 rad to hold
//! 0.9 μ g). Checked against the plant in `guard/tests/envelope_plant.rs`: over a grid of
//! speeds and steering angles held to steady state, the bound never clamps a command whose
//! steady-state lateral acceleration is below the car's peak, and clamps every command beyond
//! the peak's steering by more than a stated margin.
//!
//! A longitudinal force takes its share of the friction circle (`plant::dynamics`): holding
//! 75 m/s against drag leaves 0.91 of `μ g` for cornering. The peak's steering moves by the
//! kinematic term only (`L k μ g / v²`, 0.0007 rad at 75 m/s), since the slip angles at the
//! peak do not change, so the bound ignores it.
//!
//! The position bounds win over the rate bound: when the friction limit tightens (the car got
//! faster) the steering is clamped to it at once.
//!
//! A non-finite steering is replaced by the last forwarded steering (0 if none); a non-finite
//! acceleration by the safe braking value.
//!
//! The rate bound keeps the forwarded changes of the last window in a fixed-capacity history
//! ([`HISTORY_CAPACITY`] entries, allocated once; if more changes than that fall within one
//! window, the oldest is forgotten).

/// Rate window when none is given: the paper's planning slot, 0.04 s.
pub const DEFAULT_RATE_WINDOW_S: f64 = 0.04;

/// Changes of the forwarded steering remembered for the rate bound.
pub const HISTORY_CAPACITY: usize = 32;

/// Limits of the envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeLimits {
    pub steering_max_rad: f64,
    pub rate_max_radps: f64,
    /// Most negative acceleration (strongest braking), m/s² (< 0).
    pub accel_min_mps2: f64,
    pub accel_max_mps2: f64,
    /// Tyre-road friction coefficient `μ`.
    pub friction_mu: f64,
    /// `L` of Eq. (1), metres.
    pub wheelbase_m: f64,
    /// `C_r` of Eq. (1).
    pub c_r: f64,
    /// `U_lim`: the understeer angle of a steady turn at the friction limit, rad (module docs;
    /// 0 is the kinematic bound).
    pub understeer_at_limit_rad: f64,
    /// Braking used in place of a non-finite acceleration, m/s² (> 0, applied as negative).
    pub safe_brake_mps2: f64,
}

/// Gravity, m/s²: the plant's (one constant for the workspace, beside the vehicle type).
pub use plant::vehicle::GRAVITY_MPS2;

/// A command before or after the envelope.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnvelopeCommand {
    pub steering_rad: f64,
    pub accel_mps2: f64,
}

/// What [`Envelope::apply`] did to a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub command: EnvelopeCommand,
    /// Some bound changed the command.
    pub clamped: bool,
    /// The input had a non-finite value (replaced).
    pub non_finite: bool,
}

/// Counters since creation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EnvelopeCounters {
    pub checked: u64,
    pub clamped: u64,
    pub non_finite: u64,
    /// Of the clamped: by the friction limit, the rate bound.
    pub friction_limited: u64,
    pub rate_limited: u64,
}

/// The envelope with the memory the rate bound needs. See the module docs.
#[derive(Debug, Clone)]
pub struct Envelope {
    limits: EnvelopeLimits,
    window_ns: u64,
    /// Changes of the forwarded steering `(valid_from_ns, steering_rad)`, strictly increasing in
    /// time; each is in force until the next.
    history: Vec<(u64, f64)>,
    counters: EnvelopeCounters,
}

/// Differences below this are rounding, not clamping.
const EPS: f64 = 1e-12;

impl Envelope {
    /// An envelope with the default rate window ([`DEFAULT_RATE_WINDOW_S`]).
    pub fn new(limits: EnvelopeLimits) -> Self {
        Self::with_rate_window(limits, crate::clock::secs_to_ns(DEFAULT_RATE_WINDOW_S))
    }

    /// An envelope whose rate bound is `rate_max · W` per window `W = window_ns` (> 0).
    pub fn with_rate_window(limits: EnvelopeLimits, window_ns: u64) -> Self {
        Self {
            limits,
            window_ns: window_ns.max(1),
            history: Vec::with_capacity(HISTORY_CAPACITY),
            counters: EnvelopeCounters::default(),
        }
    }

    pub fn rate_window_ns(&self) -> u64 {
        self.window_ns
    }

    pub fn set_rate_window_ns(&mut self, window_ns: u64) {
        self.window_ns = window_ns.max(1);
    }

    pub fn limits(&self) -> &EnvelopeLimits {
        &self.limits
    }

    pub fn counters(&self) -> EnvelopeCounters {
        self.counters
    }

    /// The last forwarded steering and its valid-from time.
    pub fn last(&self) -> Option<(f64, u64)> {
        self.history.last().map(|&(t, s)| (s, t))
    }

    /// Replaces the rate history by the given changes `(valid_from_ns, steering_rad)` (e.g. the
    /// buffer's commands before a plan's first slot), oldest first; non-finite values and
    /// entries not later than their predecessor are skipped.
    pub fn seed_history(&mut self, changes: impl IntoIterator<Item = (u64, f64)>) {
        self.history.clear();
        for (t, v) in changes {
            if v.is_finite() && self.history.last().is_none_or(|&(tp, _)| t > tp) {
                self.push_change(t, v);
            }
        }
    }

    /// The steering range the rate bound allows for a command valid from `t_ns`:
    /// `[max(v) - ρ, min(v) + ρ]` over the values `v` in force during `[t - W, t)`, with
    /// `ρ = rate_max · W`. `None` when nothing was in force then (no bound). If the history is
    /// inconsistent (the range is empty) the midpoint is returned as a one-point range.
    pub fn steering_range_rad(&self, t_ns: u64) -> Option<(f64, f64)> {
        let from = t_ns.saturating_sub(self.window_ns);
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        let mut any = false;
        for (i, &(start, v)) in self.history.iter().enumerate() {
            let end = self.history.get(i + 1).map_or(u64::MAX, |n| n.0);
            if start < t_ns && end > from {
                lo = lo.min(v);
                hi = hi.max(v);
                any = true;
            }
        }
        if !any {
            return None;
        }
        let rho = self.limits.rate_max_radps * self.window_ns as f64 * 1e-9;
        let (a, b) = (hi - rho, lo + rho);
        Some(if a <= b {
            (a, b)
        } else {
            let mid = 0.5 * (a + b);
            (mid, mid)
        })
    }

    fn push_change(&mut self, t_ns: u64, v: f64) {
        match self.history.last_mut() {
            // The same valid-from time again (a slot forwarded at every tick): replace.
            Some(last) if last.0 >= t_ns => {
                last.1 = v;
            }
            Some(&mut (_, prev)) if (prev - v).abs() <= EPS => {}
            _ => {
                // Forget changes no longer in force during the window of `t_ns`.
                let from = t_ns.saturating_sub(self.window_ns);
                let keep_from = self
                    .history
                    .iter()
                    .rposition(|&(start, _)| start <= from)
                    .unwrap_or(0);
                if keep_from > 0 {
                    self.history.drain(..keep_from);
                }
                if self.history.len() == HISTORY_CAPACITY {
                    self.history.remove(0);
                }
                self.history.push((t_ns, v));
            }
        }
    }

    /// Moves the rate history by `shift_ns` (the timebase of the valid-from times moved).
    pub fn rebase(&mut self, shift_ns: i64) {
        for (t, _) in &mut self.history {
            *t = t.saturating_add_signed(shift_ns);
        }
    }

    /// Steering bound from friction at `speed_mps`: `atan(μ g L / (C_r v²)) + U_lim` (module
    /// docs), never negative.
    pub fn friction_steering_limit_rad(&self, speed_mps: f64) -> f64 {
        let v2 = if speed_mps.is_finite() {
            speed_mps * speed_mps
        } else {
            0.0
        };
        let l = &self.limits;
        if v2 <= 0.0 || l.c_r <= 0.0 {
            return std::f64::consts::FRAC_PI_2;
        }
        ((l.friction_mu * GRAVITY_MPS2 * l.wheelbase_m / (l.c_r * v2)).atan()
            + l.understeer_at_limit_rad)
            .clamp(0.0, std::f64::consts::FRAC_PI_2)
    }

    /// The steering bound in force at `speed_mps`.
    pub fn steering_limit_rad(&self, speed_mps: f64) -> f64 {
        self.limits
            .steering_max_rad
            .min(self.friction_steering_limit_rad(speed_mps))
    }

    /// Checks and, if needed, clamps a command valid from `valid_from_ns` at speed `speed_mps`,
    /// and remembers it as the last forwarded command.
    pub fn apply(&mut self, cmd: EnvelopeCommand, valid_from_ns: u64, speed_mps: f64) -> Verdict {
        let l = self.limits;
        self.counters.checked += 1;
        let mut non_finite = false;
        let mut steer = cmd.steering_rad;
        if !steer.is_finite() {
            non_finite = true;
            steer = self.last().map_or(0.0, |(s, _)| s);
        }
        let mut accel = cmd.accel_mps2;
        if !accel.is_finite() {
            non_finite = true;
            accel = -l.safe_brake_mps2.abs();
        }

        let mut rate_limited = false;
        if let Some((lo, hi)) = self.steering_range_rad(valid_from_ns) {
            let limited = steer.clamp(lo, hi);
            if (limited - steer).abs() > EPS {
                rate_limited = true;
                steer = limited;
            }
        }
        let bound = self.steering_limit_rad(speed_mps);
        let mut friction_limited = false;
        let bounded = steer.clamp(-bound, bound);
        if (bounded - steer).abs() > EPS {
            friction_limited = bound < l.steering_max_rad;
            steer = bounded;
        }
        let accel_c = accel.clamp(l.accel_min_mps2, l.accel_max_mps2);

        let out = EnvelopeCommand {
            steering_rad: steer,
            accel_mps2: accel_c,
        };
        let clamped = non_finite
            || (out.steering_rad - cmd.steering_rad).abs() > EPS
            || (out.accel_mps2 - cmd.accel_mps2).abs() > EPS;
        if clamped {
            self.counters.clamped += 1;
        }
        if non_finite {
            self.counters.non_finite += 1;
        }
        if rate_limited {
            self.counters.rate_limited += 1;
        }
        if friction_limited {
            self.counters.friction_limited += 1;
        }
        self.push_change(valid_from_ns, steer);
        Verdict {
            command: out,
            clamped,
            non_finite,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;

    fn limits() -> EnvelopeLimits {
        EnvelopeLimits {
            steering_max_rad: 0.6,
            rate_max_radps: 1.0,
            accel_min_mps2: -8.0,
            accel_max_mps2: 3.0,
            friction_mu: 1.0,
            wheelbase_m: 3.0,
            c_r: 1.0,
            understeer_at_limit_rad: 0.0,
            safe_brake_mps2: 4.0,
        }
    }

    fn cmd(s: f64, a: f64) -> EnvelopeCommand {
        EnvelopeCommand {
            steering_rad: s,
            accel_mps2: a,
        }
    }

    #[test]
    fn within_bounds_passes_unchanged() {
        let mut e = Envelope::new(limits());
        let v = e.apply(cmd(0.1, 1.0), 0, 5.0);
        assert!(!v.clamped);
        assert_eq!(v.command, cmd(0.1, 1.0));
        let v = e.apply(cmd(0.12, -2.0), 40 * MS, 5.0);
        assert!(!v.clamped, "0.02 rad in 40 ms is under 1 rad/s");
        assert_eq!(e.counters().clamped, 0);
        assert_eq!(e.counters().checked, 2);
    }

    #[test]
    fn friction_limit_matches_v2_tan_delta_over_l() {
        let e = Envelope::new(limits());
        for v in [5.0, 20.0, 40.0, 75.0] {
            let d = e.friction_steering_limit_rad(v);
            let a_lat = v * v * d.tan() / 3.0;
            assert!((a_lat - GRAVITY_MPS2).abs() < 1e-9, "v={v}: {a_lat}");
        }
        assert_eq!(e.steering_limit_rad(0.0), 0.6);
        // At 75 m/s the friction bound is about 0.3 degrees.
        let mut e = Envelope::new(limits());
        let v = e.apply(cmd(0.1, 0.0), 0, 75.0);
        assert!(v.clamped);
        let lat = 75.0f64.powi(2) * v.command.steering_rad.tan() / 3.0;
        assert!(lat <= GRAVITY_MPS2 + 1e-9);
        assert_eq!(e.counters().friction_limited, 1);
    }

    #[test]
    fn understeer_at_the_limit_widens_the_friction_bound_by_itself() {
        let mut l = limits();
        l.understeer_at_limit_rad = 0.1;
        let e = Envelope::new(l);
        let kinematic = Envelope::new(limits());
        for v in [5.0, 20.0, 40.0, 75.0] {
            let d = e.friction_steering_limit_rad(v) - kinematic.friction_steering_limit_rad(v);
            assert!((d - 0.1).abs() < 1e-12, "v={v}: {d}");
        }
        // At high speed the bound tends to U_lim, not to 0.
        assert!((e.friction_steering_limit_rad(1e6) - 0.1).abs() < 1e-9);
        // A (rear-limited) negative U_lim never makes the bound negative.
        l.understeer_at_limit_rad = -0.2;
        assert_eq!(Envelope::new(l).friction_steering_limit_rad(75.0), 0.0);
    }

    #[test]
    fn rate_bound_spreads_a_jump_over_slots() {
        let mut e = Envelope::new(limits());
        e.apply(cmd(0.0, 0.0), 0, 1.0);
        // 0.3 rad asked 40 ms later: at most rate * W = 0.04 rad.
        let v = e.apply(cmd(0.3, 0.0), 40 * MS, 1.0);
        assert!(v.clamped);
        assert!((v.command.steering_rad - 0.04).abs() < 1e-12);
        // The same slot again (same valid-from): no further change.
        let v = e.apply(cmd(0.3, 0.0), 40 * MS, 1.0);
        assert!((v.command.steering_rad - 0.04).abs() < 1e-12);
        // The next slot: another 0.04.
        let v = e.apply(cmd(0.3, 0.0), 80 * MS, 1.0);
        assert!((v.command.steering_rad - 0.08).abs() < 1e-12);
        assert_eq!(e.counters().rate_limited, 3);
        // Holding does not bank allowance: a step after a long hold is still at most 0.04.
        let v = e.apply(cmd(0.38, 0.0), 1_080 * MS, 1.0);
        assert!((v.command.steering_rad - 0.12).abs() < 1e-12);
        // Steps of at most rate * W each window pass unchanged.
        let v = e.apply(cmd(0.16, 0.0), 1_120 * MS, 1.0);
        assert!(!v.clamped);
    }

    #[test]
    fn a_plan_starting_off_the_old_grid_respects_every_value_of_the_last_window() {
        let mut e = Envelope::new(limits());
        // Old plan: 0.0 from 0, 0.04 from 40 ms (a full step).
        e.apply(cmd(0.0, 0.0), 0, 1.0);
        e.apply(cmd(0.04, 0.0), 40 * MS, 1.0);
        // A new plan starts 5 ms later and asks for 0.08: within 0.04 of the 0.04 in force,
        // but 0.08 from the 0.0 that was in force 35 ms before: not allowed.
        assert_eq!(e.steering_range_rad(45 * MS), Some((0.0, 0.04)));
        let v = e.apply(cmd(0.08, 0.0), 45 * MS, 1.0);
        assert!((v.command.steering_rad - 0.04).abs() < 1e-12);
        // Once the 0.0 has left the window (after 80 ms), the step is allowed.
        let (lo, hi) = e.steering_range_rad(81 * MS).unwrap();
        assert!(lo.abs() < 1e-12 && (hi - 0.08).abs() < 1e-12, "{lo} {hi}");
        assert!(!e.apply(cmd(0.08, 0.0), 81 * MS, 1.0).clamped);
        // Seeding replaces the history (as the core does from the buffer).
        e.seed_history([(100 * MS, 0.2), (120 * MS, 0.22), (110 * MS, 9.0)]);
        assert_eq!(e.last(), Some((0.22, 120 * MS)));
        let (lo, hi) = e.steering_range_rad(130 * MS).unwrap();
        assert!((lo - 0.18).abs() < 1e-12 && (hi - 0.24).abs() < 1e-12);
        assert_eq!(e.steering_range_rad(50 * MS), None);
    }

    #[test]
    fn non_finite_is_never_forwarded() {
        let mut e = Envelope::new(limits());
        e.apply(cmd(0.2, 1.0), 0, 1.0);
        let v = e.apply(cmd(f64::NAN, f64::INFINITY), 40 * MS, 1.0);
        assert!(v.non_finite && v.clamped);
        assert_eq!(v.command, cmd(0.2, -4.0));
        let mut fresh = Envelope::new(limits());
        let v = fresh.apply(cmd(f64::NEG_INFINITY, f64::NAN), 0, f64::NAN);
        assert_eq!(v.command, cmd(0.0, -4.0));
        assert_eq!(fresh.counters().non_finite, 1);
    }

    #[test]
    fn acceleration_is_clamped_both_ways() {
        let mut e = Envelope::new(limits());
        assert_eq!(e.apply(cmd(0.0, 10.0), 0, 1.0).command.accel_mps2, 3.0);
        assert_eq!(e.apply(cmd(0.0, -20.0), 1, 1.0).command.accel_mps2, -8.0);
        assert_eq!(e.counters().clamped, 2);
    }

    proptest! {
        // Fixed seed: the same cases on every run (and in CI).
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0xe17e),
            ..ProptestConfig::default()
        })]
        #[test]
        fn every_output_is_within_all_bounds(
            seq in proptest::collection::vec(
                (prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -3.0f64..3.0],
                 prop_oneof![Just(f64::NAN), -30.0f64..30.0],
                 0u64..100,
                 0.0f64..90.0),
                1..60),
        ) {
            let l = limits();
            let mut e = Envelope::new(l);
            let w = e.rate_window_ns();
            let rho = l.rate_max_radps * w as f64 * 1e-9;
            let mut t = 0u64;
            // The test's own record of the forwarded changes (same time: replaced).
            let mut changes: Vec<(u64, f64)> = Vec::new();
            for (s, a, dt_ms, v) in seq {
                t += dt_ms * MS;
                let out = e.apply(cmd(s, a), t, v).command;
                prop_assert!(out.steering_rad.is_finite() && out.accel_mps2.is_finite());
                prop_assert!(out.steering_rad.abs() <= e.steering_limit_rad(v) + 1e-12);
                prop_assert!(v * v * out.steering_rad.tan().abs() / l.wheelbase_m <= l.friction_mu * GRAVITY_MPS2 + 1e-9);
                prop_assert!(out.accel_mps2 >= l.accel_min_mps2 && out.accel_mps2 <= l.accel_max_mps2);
                // Rate: within rho of every value in force during [t - W, t), unless the
                // position bound forced a bigger move or an earlier forced move left the window
                // inconsistent (values more than 2 rho apart).
                let window: Vec<f64> = changes
                    .iter()
                    .enumerate()
                    .filter(|(i, &(start, _))| {
                        let end = changes.get(i + 1).map_or(u64::MAX, |n| n.0);
                        start < t && end > t.saturating_sub(w)
                    })
                    .map(|(_, &(_, val))| val)
                    .collect();
                let spread = window.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                    - window.iter().cloned().fold(f64::INFINITY, f64::min);
                let bound = e.steering_limit_rad(v);
                let forced = window.iter().any(|p| p.abs() > bound + 1e-12);
                if !forced && spread <= 2.0 * rho {
                    for p in &window {
                        prop_assert!((out.steering_rad - p).abs() <= rho + 1e-12,
                            "t {} out {} vs {} (window {:?})", t, out.steering_rad, p, window);
                    }
                }
                match changes.last_mut() {
                    Some(last) if last.0 == t => last.1 = out.steering_rad,
                    Some(last) if (last.1 - out.steering_rad).abs() <= 1e-12 => {}
                    _ => changes.push((t, out.steering_rad)),
                }
            }
        }
    }
}
