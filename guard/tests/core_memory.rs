//! The guard core neither leaks nor allocates per cycle (issue 5, part 9: "no growth over
//! 100,000 cycles", here for the in-process core; the live process's resident memory is
//! measured elsewhere).
//!
//! A counting global allocator (this test binary only) tracks allocations and live bytes while
//! the core runs Plan-B cycles with the `policy_example` MLP on a simulated clock, with the
//! pre-compensator ticking in between. Deterministic: simulated time, no randomness.

use guard::clock::SimClock;
use guard::core::{GuardConfig, GuardCore};
use guard::mlp_policy::MlpPolicy;
use guard::precompensator::SinkError;
use ipc_schema::{ActuatorCommand, VehicleState};
use plant::track::Track;
use policy_example::{DrivingPolicy, PolicyConfig};

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::{allocations, live_bytes, Counting};

#[global_allocator]
static GLOBAL: Counting = Counting;

const MS: u64 = 1_000_000;

fn no_sink(_: &ActuatorCommand) -> Result<(), SinkError> {
    Ok(())
}

#[test]
fn cycles_do_not_grow_memory_and_allocate_only_inside_the_solver() {
    let track = Track::builtin("handling_track").unwrap();
    let policy =
        DrivingPolicy::builtin("mlp", track.clone(), PolicyConfig::builtin("mlp").unwrap())
            .unwrap();
    let cfg = GuardConfig {
        horizon: 20,
        delay: "influence".into(),
        t_a_s: 0.02,
        ..GuardConfig::default()
    };
    let mut core = GuardCore::new(cfg, Box::new(MlpPolicy::new("mlp", policy)), None).unwrap();
    let mut pre = core.precompensator(no_sink as fn(&ActuatorCommand) -> Result<(), SinkError>);
    let clock = SimClock::new(0);
    let mut s_m = 0.0;
    let mut cycle = |i: u64| {
        // A car on the centre line with a wobble; plan every 40 ms, t_c = 7 ms, 1 kHz ticks.
        let t = i * 40 * MS;
        clock.set_ns(t);
        s_m = track.wrap_s(s_m + 0.6);
        let (x, y, yaw) = track.point_at(s_m);
        let off = 0.3 * (i as f64 * 0.1).sin();
        let state = VehicleState {
            stamp_ns: t,
            seq: i,
            x_m: x - off * yaw.sin(),
            y_m: y + off * yaw.cos(),
            yaw_rad: yaw,
            speed_mps: 15.0,
            ..Default::default()
        };
        let plan = core.plan(&state, &clock);
        for ms in 0..7 {
            pre.tick(t + ms * MS);
        }
        let r = core.commit(plan, t + 7 * MS);
        for ms in 7..40 {
            pre.tick(t + ms * MS);
        }
        assert_eq!(r.mode, ipc_schema::GuardMode::Primary);
    };

    // Warm-up: the buffer fills its history, the estimator and the solver settle.
    for i in 0..2_000 {
        cycle(i);
    }
    let (a0, b0) = (allocations(), live_bytes());
    let n = 20_000u64;
    for i in 2_000..2_000 + n {
        cycle(i);
    }
    let (a1, b1) = (allocations(), live_bytes());
    // clarabel's solve allocates once per call (its timers) and frees it again: at most one
    // allocation per cycle, and no net growth at all.
    let per_cycle = (a1 - a0) as f64 / n as f64;
    assert!(per_cycle <= 1.0 + 1e-9, "{per_cycle} allocations per cycle");
    assert_eq!(
        b1 - b0,
        0,
        "live heap grew by {} bytes over {n} cycles",
        b1 - b0
    );
}
