//! Deadlines derived from each policy's measured answer time (issue 10, item 4;
//! `guard::answer_time`), on the simulated clock: every query of the test policy advances a
//! `SimClock` by its scripted round trip, so timeouts are deterministic.
//!
//! - a policy whose latency rises slowly (1 ms to 8 ms per query over 20 s) never times out;
//! - a hang is a fallback in the cycle it starts, after the effective (not the configured)
//!   deadline;
//! - a sudden 10x slowdown beyond the learned bound is a fault, although the configured
//!   deadlines alone would not see one; within the hard limits the policy comes back after
//!   `healthy_cycles_to_recover` cycles with its new bound;
//! - a swap candidate's health probes start its bound; the configured deadlines apply until it
//!   is warmed up.

use guard::clock::{Clock, SimClock};
use guard::core::{GuardConfig, GuardCore};
use guard::policy::{Policy, PolicyAnswer, PolicyFault};
use guard::watchdog::Fault;
use ipc_schema::{GuardMode, VehicleState};

const MS: u64 = 1_000_000;
const DT_NS: u64 = 40 * MS;

/// What one query does: answer after this many ns, or hang (the transport gives up at the
/// deadline).
#[derive(Clone, Copy)]
enum Reply {
    After(u64),
    Hang,
}

struct Timed<F> {
    name: String,
    clock: SimClock,
    reply: F,
    queries: u64,
}

impl<F: FnMut(u64, u64) -> Reply + Send> Policy for Timed<F> {
    fn name(&self) -> &str {
        &self.name
    }
    fn query(
        &mut self,
        cycle_id: u64,
        s: &VehicleState,
        deadline_ns: u64,
        clock: &dyn Clock,
    ) -> Result<PolicyAnswer, PolicyFault> {
        self.queries += 1;
        match (self.reply)(cycle_id, self.queries) {
            Reply::After(ns) => {
                self.clock.advance_ns(ns);
                Ok(PolicyAnswer {
                    steering_rad: (-0.05 * s.y_m).clamp(-0.2, 0.2),
                    accel_mps2: 0.0,
                })
            }
            Reply::Hang => {
                self.clock.set_ns(deadline_ns.max(clock.now_ns()));
                Err(PolicyFault::Timeout)
            }
        }
    }
}

fn timed<F: FnMut(u64, u64) -> Reply + Send + 'static>(
    name: &str,
    clock: &SimClock,
    reply: F,
) -> Box<dyn Policy> {
    Box::new(Timed {
        name: name.into(),
        clock: clock.clone(),
        reply,
        queries: 0,
    })
}

/// Hard limits of 50 ms per query and 150 ms per cycle (a Python policy's loaded-machine
/// configuration), horizon 8, the shipped adaptive settings.
fn config() -> GuardConfig {
    GuardConfig {
        query_deadline_s: 0.05,
        cycle_deadline_s: 0.15,
        buffer_history_s: 1.0,
        ..GuardConfig::default()
    }
}

/// A car at 10 m/s along x, measured at `t_ns`.
fn state(t_ns: u64) -> VehicleState {
    VehicleState {
        stamp_ns: t_ns,
        seq: t_ns / MS,
        x_m: 10.0 * t_ns as f64 * 1e-9,
        speed_mps: 10.0,
        ..Default::default()
    }
}

#[derive(Debug, Default)]
struct Run {
    faults: Vec<(u64, Fault)>,
    fallbacks: u32,
    /// Clock time of each cycle (start to commit), ns, by cycle.
    cycle_ns: Vec<u64>,
    modes: Vec<GuardMode>,
}

/// `cycles` guard cycles every 40 ms of plant time (or right after a cycle that took longer).
fn drive(core: &mut GuardCore, clock: &SimClock, cycles: usize) -> Run {
    let mut run = Run::default();
    let mut next = clock.now_ns().max(DT_NS);
    for _ in 0..cycles {
        let t = next.max(clock.now_ns());
        clock.set_ns(t);
        let r = core.cycle(&state(t), clock);
        run.cycle_ns.push(clock.now_ns() - t);
        run.modes.push(r.mode);
        if let Some(f) = r.fault {
            run.faults.push((r.telemetry.cycle_id, f));
        }
        run.fallbacks = r.telemetry.fallback_count;
        next = t + DT_NS;
    }
    run
}

#[test]
fn a_slowly_rising_latency_never_times_out_within_the_hard_limits() {
    let clock = SimClock::new(0);
    // 1 ms per query rising linearly to 8 ms over 500 cycles (20 s), +-10 % deterministic jitter.
    let policy = timed("slow_rise", &clock, |cycle, q| {
        let base = 1.0 + 7.0 * (cycle.min(500) as f64 / 500.0);
        let jitter = 1.0 + 0.1 * (((q * 7919) % 21) as f64 / 10.0 - 1.0);
        Reply::After((base * jitter * MS as f64) as u64)
    });
    let mut core = GuardCore::new(config(), policy, None).unwrap();
    // Before the warm-up: the configured deadlines.
    let d0 = core.primary_deadlines();
    assert_eq!((d0.query_s, d0.cycle_s, d0.bound_s), (0.05, 0.15, None));
    let run = drive(&mut core, &clock, 500);
    assert!(
        run.faults.is_empty(),
        "faults: {:?}",
        &run.faults[..5.min(run.faults.len())]
    );
    assert_eq!(run.fallbacks, 0);
    assert!(run.modes.iter().all(|m| *m == GuardMode::Primary));
    // The learned bound followed the latency up (8 ms +- 10 %), and the deadlines with it,
    // tighter than the configured ones throughout.
    let d = core.primary_deadlines();
    let b = d.bound_s.expect("warmed up");
    assert!((0.0079..=0.0089).contains(&b), "bound {b}");
    assert!((d.query_s - 3.0 * b).abs() < 1e-12, "{d:?}");
    assert!(
        (d.cycle_s - (8.0 * b + d.query_s + 0.01)).abs() < 1e-12,
        "{d:?}"
    );
    assert!(d.query_s < 0.05 && d.cycle_s < 0.15, "{d:?}");
    let st = core.status();
    assert_eq!(
        (st.query_deadline_s, st.cycle_deadline_s),
        (d.query_s, d.cycle_s)
    );
    assert_eq!(st.answer_bound_s, b);
    assert_eq!(core.primary_answer_time().observations(), 500 * 8);
    assert_eq!(core.primary_answer_time().timeouts(), 0);
}

#[test]
fn a_hang_falls_back_after_the_effective_deadline_not_the_configured_one() {
    let clock = SimClock::new(0);
    let policy = timed("hangs", &clock, |cycle, _| {
        if cycle >= 200 {
            Reply::Hang
        } else {
            Reply::After(MS)
        }
    });
    let mut core = GuardCore::new(config(), policy, None).unwrap();
    let run = drive(&mut core, &clock, 199);
    assert!(run.faults.is_empty(), "{:?}", run.faults);
    let d = core.primary_deadlines();
    // 1 ms answers: the floor (10 ms) per query, 8 ms + 10 ms + 10 ms per cycle.
    assert_eq!(d.query_s, 0.01);
    assert!((d.cycle_s - 0.028).abs() < 1e-12, "{d:?}");
    let hang = drive(&mut core, &clock, 3);
    assert_eq!(
        hang.faults.first().map(|(c, f)| (*c, f.clone())),
        Some((200, Fault::Policy(PolicyFault::Timeout)))
    );
    assert_eq!(
        hang.modes[0],
        GuardMode::MinimumRisk,
        "fallback in the hang's first cycle"
    );
    assert_eq!(hang.fallbacks, 1);
    // The hung query was waited for 10 ms, not the configured 50 ms (the cycle's other
    // queries did not run).
    assert_eq!(hang.cycle_ns[0], 10 * MS);
    // Later cycles wait longer (the censored round trip raises the bound) but never beyond
    // the configured limits.
    assert!(
        hang.cycle_ns.iter().all(|&t| t <= 50 * MS),
        "{:?}",
        hang.cycle_ns
    );
    assert!(hang.cycle_ns[1] > hang.cycle_ns[0], "{:?}", hang.cycle_ns);
    let more = drive(&mut core, &clock, 20);
    assert!(more.modes.iter().all(|m| *m == GuardMode::MinimumRisk));
    assert!(
        more.cycle_ns.iter().all(|&t| t == 50 * MS),
        "{:?}",
        more.cycle_ns
    );
}

/// 1.5 ms per query, then from cycle 200 on 15 ms: within the configured 50 ms per query and
/// (8 x 15 = 120 ms) 150 ms per cycle.
fn slowdown(clock: &SimClock) -> Box<dyn Policy> {
    timed("slows_down", clock, |cycle, _| {
        Reply::After(if cycle >= 200 { 15 * MS } else { 3 * MS / 2 })
    })
}

#[test]
fn a_sudden_tenfold_slowdown_is_a_fault_then_relearned_within_the_hard_limits() {
    let clock = SimClock::new(0);
    let mut core = GuardCore::new(config(), slowdown(&clock), None).unwrap();
    let before = drive(&mut core, &clock, 199);
    assert!(before.faults.is_empty());
    assert_eq!(
        core.primary_deadlines().query_s,
        0.01,
        "max(floor, 3 x 1.5 ms)"
    );
    let after = drive(&mut core, &clock, 60);
    assert_eq!(
        after.faults.first().map(|(c, f)| (*c, f.clone())),
        Some((200, Fault::Policy(PolicyFault::Timeout))),
        "the slowdown's first query is a timeout"
    );
    assert_eq!(after.modes[0], GuardMode::MinimumRisk);
    // One fault: the timed-out query's 15 ms raise the bound, the next cycles' queries fit in
    // 3 x 15 ms, and after K = 5 healthy cycles the primary is back.
    assert_eq!(after.faults.len(), 1, "{:?}", after.faults);
    assert_eq!(after.fallbacks, 1);
    let back = after
        .modes
        .iter()
        .position(|m| *m == GuardMode::Primary)
        .expect("the primary comes back");
    // Cycles 201..205 are healthy probes; the fifth (K = 5) switches back.
    assert_eq!(back, 5, "{:?}", &after.modes[..8]);
    assert!(after.modes[back..].iter().all(|m| *m == GuardMode::Primary));
    let d = core.primary_deadlines();
    let b = d.bound_s.expect("learned");
    assert!((b - 0.015).abs() < 1e-12, "{d:?}");
    assert!((d.query_s - 0.045).abs() < 1e-12, "{d:?}");
    assert_eq!(
        d.cycle_s, 0.15,
        "N b + q + margin = 0.175 s: the hard limit"
    );

    // The configured deadlines alone do not see the slowdown at all.
    let clock = SimClock::new(0);
    let mut cfg = config();
    cfg.adaptive_deadlines.enabled = false;
    let mut fixed = GuardCore::new(cfg, slowdown(&clock), None).unwrap();
    let run = drive(&mut fixed, &clock, 260);
    assert!(run.faults.is_empty(), "{:?}", run.faults);
    assert_eq!(
        (
            fixed.primary_deadlines().query_s,
            fixed.primary_deadlines().cycle_s
        ),
        (0.05, 0.15)
    );
}

#[test]
fn a_swap_candidate_starts_from_its_health_probes() {
    let clock = SimClock::new(0);
    let first = timed("first", &clock, |_, _| Reply::After(MS));
    let mut core = GuardCore::new(config(), first, None).unwrap();
    drive(&mut core, &clock, 50);
    assert!(core.primary_deadlines().bound_s.is_some());
    // The candidate answers in 4 ms; three health probes at the configured deadlines.
    let mut cand = timed("second", &clock, |_, _| Reply::After(4 * MS));
    let mut time = core.new_answer_time();
    let s = state(clock.now_ns());
    for _ in 0..3 {
        core.check_policy_timed(&mut *cand, &s, &clock, &mut time)
            .unwrap();
    }
    assert_eq!(time.observations(), 3);
    core.replace_primary_timed(cand, time);
    // Not warmed up yet (100 round trips): the configured deadlines.
    let d = core.primary_deadlines();
    assert_eq!((d.query_s, d.cycle_s, d.bound_s), (0.05, 0.15, None));
    // 12 cycles of 8 queries (3 + 96 = 99 round trips): still the configured ones; one more
    // cycle and the candidate has its own bound.
    let run = drive(&mut core, &clock, 12);
    assert!(run.faults.is_empty());
    assert_eq!(core.primary_deadlines().bound_s, None);
    drive(&mut core, &clock, 1);
    let d = core.primary_deadlines();
    assert!(
        d.bound_s.is_some_and(|b| (b - 0.004).abs() < 1e-12),
        "{d:?}"
    );
    assert!((d.query_s - 0.012).abs() < 1e-12, "{d:?}");
    // A plain replace starts from nothing.
    core.replace_primary(timed("third", &clock, |_, _| Reply::After(MS)));
    assert_eq!(core.primary_answer_time().observations(), 0);
}
