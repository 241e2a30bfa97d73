//! The envelope's friction bound against the plant (issue 15): the bound is on what the car will
//! do. Over a grid of speeds and steering angles, each held on the plant (the dynamic
//! single-track model with Pacejka tyres, speed held against drag) until the turn is steady:
//!
//! - every command within the car's grip passes: a steering whose steady-state lateral
//!   acceleration is below `mu g` and on the rising branch (no smaller grid steering turns the
//!   car harder) is never clamped by the friction bound;
//! - every command beyond the grip is limited: a steering more than [`MARGIN`] above the
//!   steering of the peak (the grid's steering of the largest steady lateral acceleration) is
//!   clamped.
//!
//! The envelope's limits are derived from the vehicle exactly as `guard sim` derives them
//! (`guard::sim::config::guard_config`). The kinematic bound of Eq. (1) (`U_lim = 0`) fails the
//! first claim, which is what the test is for. Run with `--nocapture` for the figures.

use guard::core::GuardConfig;
use guard::envelope::{Envelope, EnvelopeLimits, GRAVITY_MPS2};
use plant::sim::{InitialState, Plant, PlantConfig};
use plant::vehicle::VehicleParams;

/// A command more than this above the peak's steering is beyond the car's grip (relative to
/// the peak's steering). The bound is the steady-state model's steering at the front tyre's
/// peak slip; the plant's peak comes earlier, most at speed, because holding the speed against
/// drag and front-tyre scrub takes a growing share of the friction circle (at 75 m/s the
/// grid's peak is at 0.077 rad, the bound 0.110 rad). The force curve is flat there: the
/// steering the bound passes beyond the peak costs under 1 % of the peak (checked too).
const MARGIN: f64 = 0.5;

/// Speeds of the grid, m/s.
const SPEEDS_MPS: [f64; 6] = [15.0, 25.0, 40.0, 55.0, 65.0, 75.0];

/// The road car's speeds (its top speed is about 50 m/s).
const ROAD_CAR_SPEEDS_MPS: [f64; 3] = [15.0, 25.0, 40.0];

/// Steering grid: `STEPS` angles in 5 % steps of the model's peak steering, plus finer ones
/// around the peak.
const STEPS: usize = 32;

/// Time each command is held, s (from the previous grid point's turn; near the peak the yaw
/// mode is slow, about 1 s, because the front tyre's slope is almost 0).
const HOLD_S: f64 = 4.0;

/// The steady turn of holding `steering_rad` at `speed_mps` on `p` (already near the previous
/// grid point's turn): (lateral acceleration `v r`, forward speed at the end, the
/// speed-holding acceleration command).
fn steady_turn(
    p: &mut Plant,
    v: &VehicleParams,
    speed_mps: f64,
    steering_rad: f64,
) -> (f64, f64, f64) {
    let steps = (HOLD_S / 0.01).round() as usize;
    let mut ay = 0.0;
    let mut accel = 0.0;
    let mut ay_before = f64::NAN;
    for i in 0..steps {
        let s = p.state();
        // Feed-forward of drag and rolling resistance, plus a proportional loop (the front
        // tyre's scrub is the rest).
        accel = (v.drag_per_m * s.vx_mps * s.vx_mps
            + v.rolling_resistance_mps2
            + 10.0 * (speed_mps - s.vx_mps))
            .clamp(-v.brake_max_mps2, v.accel_max_mps2);
        p.send_command(steering_rad, accel).expect("command");
        p.advance(0.01).expect("advance");
        let s = p.state();
        ay = s.speed_mps * s.yaw_rate_radps;
        if i + 50 == steps {
            ay_before = ay;
        }
    }
    // Steady: the last half second changed the lateral acceleration by under 1 %.
    assert!(
        (ay - ay_before).abs() <= 0.01 * ay.abs().max(1.0),
        "not steady: v={speed_mps} delta={steering_rad}: {ay_before} -> {ay}"
    );
    (ay, p.state().vx_mps, accel)
}

/// The envelope limits `guard sim` derives for this vehicle.
fn derived_limits(v: &VehicleParams) -> EnvelopeLimits {
    // Any scenario: only its t_a enters the guard's configuration, not the envelope.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/closed_track.toml");
    let sc = plant::scenario::Scenario::load(&path).expect("scenario");
    let (cfg, _): (GuardConfig, _) =
        guard::sim::config::guard_config(&sc, v, None).expect("guard config");
    cfg.envelope_limits()
}

/// Is the friction bound what changed the command?
fn friction_clamps(limits: EnvelopeLimits, speed_mps: f64, steering_rad: f64, accel: f64) -> bool {
    let mut e = Envelope::new(limits);
    let out = e.apply(
        guard::envelope::EnvelopeCommand {
            steering_rad,
            accel_mps2: accel,
        },
        0,
        speed_mps,
    );
    out.command.steering_rad < steering_rad - 1e-12 && e.counters().friction_limited == 1
}

struct Point {
    steering_rad: f64,
    ay_mps2: f64,
    speed_mps: f64,
    accel_mps2: f64,
}

/// The grid at one speed, ascending in steering.
fn sweep(v: &VehicleParams, speed_mps: f64) -> Vec<Point> {
    // Up to 1.6 times the steady-state model's peak steering in 5 % steps, 2.5 % around the
    // peak: the grid's placement is all the model decides, the claims use only the plant's
    // answers. (Clamping is monotonic in the steering, so nothing beyond needs checking.)
    let hi = 0.95 * v.steering_max_rad;
    let guess = v.steady_state_steering_rad(speed_mps, v.max_lateral_accel_mps2());
    let mut deltas: Vec<f64> = (1..=STEPS).map(|i| guess * 0.05 * i as f64).collect();
    deltas.extend((0..25).map(|i| guess * (0.6 + 0.025 * i as f64)));
    deltas.retain(|d| *d <= hi);
    deltas.sort_by(f64::total_cmp);
    // One plant per speed, steering stepped up the grid: each turn starts from the last.
    let mut p = Plant::new(
        *v,
        PlantConfig::default(),
        InitialState {
            speed_mps,
            ..Default::default()
        },
    )
    .expect("plant");
    deltas
        .into_iter()
        .map(|d| {
            let (ay, vx, accel) = steady_turn(&mut p, v, speed_mps, d);
            Point {
                steering_rad: d,
                ay_mps2: ay,
                speed_mps: vx,
                accel_mps2: accel,
            }
        })
        .collect()
}

/// What a bound does on one speed's grid.
struct Verdict {
    /// The grid's steering of the largest steady lateral acceleration, and that acceleration.
    peak_steering_rad: f64,
    peak_ay_mps2: f64,
    bound_rad: f64,
    /// Lowest steady lateral acceleration of a clamped command within the grip (claim 1).
    clamped_within_grip_mps2: Option<f64>,
    /// Lowest steering more than `MARGIN` beyond the peak's that passes (claim 2).
    passed_beyond_grip_rad: Option<f64>,
    /// Steady lateral acceleration of the largest grid steering the bound passes, over the peak.
    at_bound: f64,
}

fn check(limits: EnvelopeLimits, grid: &[Point]) -> Verdict {
    let mu_g = limits.friction_mu * GRAVITY_MPS2;
    let peak = grid
        .iter()
        .max_by(|a, b| a.ay_mps2.total_cmp(&b.ay_mps2))
        .expect("grid");
    let mut clamped_within_grip_mps2: Option<f64> = None;
    let mut passed_beyond_grip_rad: Option<f64> = None;
    let mut at_bound = 0.0;
    for p in grid {
        let clamped = friction_clamps(limits, p.speed_mps, p.steering_rad, p.accel_mps2);
        let within = p.steering_rad <= peak.steering_rad && p.ay_mps2 < mu_g;
        if within && clamped {
            clamped_within_grip_mps2 =
                Some(clamped_within_grip_mps2.map_or(p.ay_mps2, |a| a.min(p.ay_mps2)));
        }
        if p.steering_rad > (1.0 + MARGIN) * peak.steering_rad && !clamped {
            passed_beyond_grip_rad.get_or_insert(p.steering_rad);
        }
        if !clamped {
            at_bound = p.ay_mps2 / peak.ay_mps2;
        }
    }
    Verdict {
        peak_steering_rad: peak.steering_rad,
        peak_ay_mps2: peak.ay_mps2,
        bound_rad: Envelope::new(limits).friction_steering_limit_rad(peak.speed_mps),
        clamped_within_grip_mps2,
        passed_beyond_grip_rad,
        at_bound,
    }
}

#[test]
fn the_friction_bound_passes_what_the_car_can_do_and_limits_what_it_cannot() {
    for (v, speeds) in [
        (VehicleParams::race_car(), &SPEEDS_MPS[..]),
        (VehicleParams::prius(), &ROAD_CAR_SPEEDS_MPS[..]),
    ] {
        let limits = derived_limits(&v);
        assert!(
            (limits.friction_mu * GRAVITY_MPS2 - v.max_lateral_accel_mps2()).abs() < 1e-12,
            "one gravity constant"
        );
        let kinematic = EnvelopeLimits {
            understeer_at_limit_rad: 0.0,
            ..limits
        };
        let mu_g = v.max_lateral_accel_mps2();
        eprintln!(
            "mu g = {mu_g:.2} m/s^2, U_lim = {:.4} rad\n  speed | peak steering | peak a_y / mu g | bound | a_y at bound / peak | kinematic bound | lowest a_y / mu g it clamps",
            limits.understeer_at_limit_rad
        );
        for &speed in speeds {
            let grid = sweep(&v, speed);
            let c = check(limits, &grid);
            assert!(
                c.clamped_within_grip_mps2.is_none(),
                "at {speed} m/s a command of {:?} m/s^2 steady lateral acceleration (below mu g = {mu_g}, below the peak) is clamped",
                c.clamped_within_grip_mps2
            );
            assert!(
                c.passed_beyond_grip_rad.is_none(),
                "at {speed} m/s the peak is at {:.4} rad ({:.2} m/s^2) but {:?} rad passes (bound {:.4})",
                c.peak_steering_rad,
                c.peak_ay_mps2,
                c.passed_beyond_grip_rad,
                c.bound_rad
            );
            // The bound sits on the plateau of the force curve: what it passes beyond the peak
            // costs under 1 % of the car's peak lateral acceleration.
            assert!(
                c.at_bound >= 0.99,
                "at {speed} m/s the bound {:.4} rad gives {:.4} of the peak",
                c.bound_rad,
                c.at_bound
            );
            // Eq. (1)'s kinematic bound fails claim 1, far inside the grip at speed: the test
            // can fail, and the physics matters.
            let k = check(kinematic, &grid);
            let kin_clamped = k
                .clamped_within_grip_mps2
                .expect("the kinematic bound clamps commands within the grip");
            if speed >= 40.0 {
                assert!(kin_clamped < 0.75 * mu_g, "{speed} m/s: {kin_clamped}");
            }
            eprintln!(
                "  {speed:4.0} m/s | {:.4} rad | {:.3} | {:.4} rad | {:.4} | {:.4} rad | {:.3}",
                c.peak_steering_rad,
                c.peak_ay_mps2 / mu_g,
                c.bound_rad,
                c.at_bound,
                k.bound_rad,
                kin_clamped / mu_g
            );
        }
    }
}
