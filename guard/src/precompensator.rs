//! The pre-compensator (paper, "Delay-aware robust tube MPC": "a low-level process which
//! executes commands in the buffer at a higher frequency than the high-level MPC").
//!
//! At every tick it takes the buffer's command for the current time slot (or the minimum-risk
//! command after the end of the safe buffer), passes it through the safety [`Envelope`], and
//! hands it to a [`CommandSink`]: live, the IPC command publisher; in simulation, the plant's
//! command input. Before the first plan it sends nothing.
//!
//! The planner and the pre-compensator share only a [`SharedPlan`]: the buffer behind a mutex
//! (held for a plan write, a lookup or a shift: microseconds), the latest measured speed, and
//! counters. The planner never runs on the pre-compensator's thread, so nothing the planner does
//! (a slow policy, a swap, a QP) can make the pre-compensator miss a tick.
//!
//! Two ways to drive it: [`Precompensator::tick`] (synchronous, for a simulation that owns the
//! time) and [`spawn`] (a thread ticking at a fixed period on a given clock, for live use).

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use ipc_schema::ActuatorCommand;
use plant::kinematic::KinematicState;

use crate::clock::Clock;
use crate::envelope::{Envelope, EnvelopeCommand, EnvelopeLimits};
use crate::plan_buffer::PlanBuffer;

/// Where forwarded commands go.
pub trait CommandSink: Send {
    fn send(&mut self, cmd: &ActuatorCommand) -> Result<(), SinkError>;
}

/// A sink could not take a command.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("command sink failed: {0}")]
pub struct SinkError(pub String);

impl<F> CommandSink for F
where
    F: FnMut(&ActuatorCommand) -> Result<(), SinkError> + Send,
{
    fn send(&mut self, cmd: &ActuatorCommand) -> Result<(), SinkError> {
        self(cmd)
    }
}

/// A sink that keeps every command (tests, simulation).
#[derive(Debug, Clone, Default)]
pub struct RecordingSink {
    pub commands: Arc<Mutex<Vec<ActuatorCommand>>>,
}

impl CommandSink for RecordingSink {
    fn send(&mut self, cmd: &ActuatorCommand) -> Result<(), SinkError> {
        lock(&self.commands).push(*cmd);
        Ok(())
    }
}

/// Pre-compensator counters (shared, lock-free).
#[derive(Debug, Default)]
pub struct TickCounters {
    pub ticks: AtomicU64,
    pub commands_sent: AtomicU64,
    /// Forwarded commands the envelope changed.
    pub clamped: AtomicU64,
    /// Forwarded commands that had a non-finite value replaced.
    pub non_finite: AtomicU64,
    /// Ticks that came more than one period late (live runner only).
    pub missed_ticks: AtomicU64,
    pub sink_errors: AtomicU64,
    /// Ticks in a minimum-risk command (a minimum-risk plan, or after the end of the safe buffer).
    pub minimum_risk_ticks: AtomicU64,
}

/// A snapshot of [`TickCounters`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TickStats {
    pub ticks: u64,
    pub commands_sent: u64,
    pub clamped: u64,
    pub non_finite: u64,
    pub missed_ticks: u64,
    pub sink_errors: u64,
    pub minimum_risk_ticks: u64,
}

/// What the planner and the pre-compensator share.
#[derive(Debug)]
pub struct SharedPlan {
    buffer: Mutex<PlanBuffer>,
    /// The latest measured state and its stamp, for the ancillary feedback of Plan A's slots.
    measured_state: Mutex<Option<(u64, KinematicState)>>,
    measured_speed_bits: AtomicU64,
    rate_window_ns: AtomicU64,
    /// The sum of every [`SharedPlan::rebase`] shift, read under the buffer lock.
    rebased_ns: AtomicI64,
    counters: TickCounters,
}

impl SharedPlan {
    pub fn new(buffer: PlanBuffer) -> Arc<Self> {
        Arc::new(Self {
            buffer: Mutex::new(buffer),
            measured_state: Mutex::new(None),
            measured_speed_bits: AtomicU64::new(0f64.to_bits()),
            rate_window_ns: AtomicU64::new(crate::clock::secs_to_ns(
                crate::envelope::DEFAULT_RATE_WINDOW_S,
            )),
            rebased_ns: AtomicI64::new(0),
            counters: TickCounters::default(),
        })
    }

    /// The buffer, locked. Keep the guard short: the pre-compensator waits on it.
    pub fn buffer(&self) -> MutexGuard<'_, PlanBuffer> {
        lock(&self.buffer)
    }

    /// Moves the buffer by `shift_ns` (a new plant epoch, see
    /// [`crate::core::GuardCore::rebase_time`]); the pre-compensator moves its rate history by
    /// the same amount at its next tick.
    pub fn rebase(&self, shift_ns: i64) {
        let mut b = self.buffer();
        b.rebase(shift_ns);
        self.rebased_ns.fetch_add(shift_ns, Ordering::AcqRel);
    }

    /// The latest measured speed (the envelope's friction bound uses the larger of it and the
    /// slot's predicted speed).
    pub fn set_measured_speed_mps(&self, v: f64) {
        if v.is_finite() {
            self.measured_speed_bits
                .store(v.abs().to_bits(), Ordering::Release);
        }
    }

    /// The latest measured state (the core sets it every cycle; a harness or the live loop may
    /// set it more often). A slot with ancillary feedback (Plan A) is executed as
    /// `u = ū + K (x - x̄)` with this `x` and the plan's `x̄` at its stamp. Non-finite states are
    /// ignored.
    pub fn set_measured_state(&self, s: &ipc_schema::VehicleState) {
        if s.is_finite() {
            *lock(&self.measured_state) =
                Some((s.stamp_ns, crate::rollout::kinematic_from_state(s)));
        }
    }

    /// The latest measured state and its stamp.
    pub fn measured_state(&self) -> Option<(u64, KinematicState)> {
        *lock(&self.measured_state)
    }

    /// The envelope's steering-rate window (the planning slot `dt`; the core sets it).
    pub fn set_rate_window_ns(&self, window_ns: u64) {
        self.rate_window_ns
            .store(window_ns.max(1), Ordering::Release);
    }

    pub fn rate_window_ns(&self) -> u64 {
        self.rate_window_ns.load(Ordering::Acquire)
    }

    pub fn measured_speed_mps(&self) -> f64 {
        f64::from_bits(self.measured_speed_bits.load(Ordering::Acquire))
    }

    pub fn counters(&self) -> &TickCounters {
        &self.counters
    }

    pub fn stats(&self) -> TickStats {
        let c = &self.counters;
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        TickStats {
            ticks: l(&c.ticks),
            commands_sent: l(&c.commands_sent),
            clamped: l(&c.clamped),
            non_finite: l(&c.non_finite),
            missed_ticks: l(&c.missed_ticks),
            sink_errors: l(&c.sink_errors),
            minimum_risk_ticks: l(&c.minimum_risk_ticks),
        }
    }
}

/// A poisoned lock only means another thread panicked while holding it; the buffer is still a
/// consistent value (every write completes before unlocking), so keep going.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The pre-compensator. See the module docs.
pub struct Precompensator<S: CommandSink> {
    shared: Arc<SharedPlan>,
    envelope: Envelope,
    sink: S,
    seq: u64,
    /// The shared plan's rebase total this envelope's history is on.
    rebased_ns: i64,
}

impl<S: CommandSink> Precompensator<S> {
    pub fn new(shared: Arc<SharedPlan>, limits: EnvelopeLimits, sink: S) -> Self {
        let rebased_ns = shared.rebased_ns.load(Ordering::Acquire);
        Self {
            shared,
            envelope: Envelope::new(limits),
            sink,
            seq: 0,
            rebased_ns,
        }
    }

    /// Forwards the command for `now_ns`; returns it (`None` before the first plan).
    pub fn tick(&mut self, now_ns: u64) -> Option<ActuatorCommand> {
        let c = &self.shared.counters;
        c.ticks.fetch_add(1, Ordering::Relaxed);
        let measured = self.shared.measured_state();
        let (buffered, rebased_ns, feedback) = {
            let b = self.shared.buffer();
            let buffered = b.command_at(now_ns);
            // Plan A: the feedback of the plan whose nominal trajectory covers the measured
            // state's stamp (a state older than two slots is not used).
            let feedback = match (&buffered, measured) {
                (Some(c), Some((stamp, x)))
                    if c.feedback.is_some()
                        && now_ns.saturating_sub(stamp) <= 2 * self.shared.rate_window_ns() =>
                {
                    b.feedback_at(stamp).and_then(|f| f.correction(&x, stamp))
                }
                _ => None,
            };
            (
                buffered,
                self.shared.rebased_ns.load(Ordering::Acquire),
                feedback,
            )
        };
        if rebased_ns != self.rebased_ns {
            self.envelope
                .rebase(rebased_ns.wrapping_sub(self.rebased_ns));
            self.rebased_ns = rebased_ns;
        }
        let buffered = buffered?;
        self.envelope
            .set_rate_window_ns(self.shared.rate_window_ns());
        let speed = buffered
            .speed_mps
            .abs()
            .max(self.shared.measured_speed_mps());
        let (da, dd) = feedback.unwrap_or((0.0, 0.0));
        let v = self.envelope.apply(
            EnvelopeCommand {
                steering_rad: buffered.steering_rad + dd,
                accel_mps2: buffered.accel_mps2 + da,
            },
            buffered.valid_from_ns,
            speed,
        );
        if buffered.source == ipc_schema::CommandSource::MinimumRisk {
            c.minimum_risk_ticks.fetch_add(1, Ordering::Relaxed);
        }
        if v.clamped {
            c.clamped.fetch_add(1, Ordering::Relaxed);
        }
        if v.non_finite {
            c.non_finite.fetch_add(1, Ordering::Relaxed);
        }
        self.seq += 1;
        let cmd = ActuatorCommand {
            seq: self.seq,
            valid_from_ns: buffered.valid_from_ns,
            steering_rad: v.command.steering_rad,
            accel_mps2: v.command.accel_mps2,
            source: buffered.source as u32,
            flags: if v.clamped {
                ActuatorCommand::FLAG_CLAMPED
            } else {
                0
            },
        };
        match self.sink.send(&cmd) {
            Ok(()) => {
                c.commands_sent.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                c.sink_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(error = %e, "pre-compensator could not send a command");
            }
        }
        Some(cmd)
    }

    pub fn shared(&self) -> &Arc<SharedPlan> {
        &self.shared
    }

    pub fn sink(&self) -> &S {
        &self.sink
    }

    pub fn envelope(&self) -> &Envelope {
        &self.envelope
    }
}

/// Timing of the live runner.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickTiming {
    /// Tick period, nanoseconds (1_000_000 for 1 kHz).
    pub period_ns: u64,
    /// Busy-wait this long before each tick instead of sleeping (sleep wake-ups on Linux are
    /// tens of microseconds late; spinning trades CPU for punctuality). 0 sleeps only.
    pub spin_ns: u64,
}

/// A running pre-compensator thread.
pub struct PrecompensatorHandle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    shared: Arc<SharedPlan>,
}

impl PrecompensatorHandle {
    pub fn stats(&self) -> TickStats {
        self.shared.stats()
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) -> TickStats {
        self.stop_inner();
        self.shared.stats()
    }

    fn stop_inner(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("pre-compensator thread panicked");
            }
        }
    }
}

impl Drop for PrecompensatorHandle {
    fn drop(&mut self) {
        self.stop_inner();
    }
}

/// Runs `pre` on its own thread, ticking every `timing.period_ns` on `clock`.
///
/// Ticks are scheduled on a fixed grid; if the thread wakes more than a period late, the
/// skipped grid points are counted as missed and the grid is re-anchored at now.
pub fn spawn<S, C>(
    mut pre: Precompensator<S>,
    clock: C,
    timing: TickTiming,
) -> std::io::Result<PrecompensatorHandle>
where
    S: CommandSink + 'static,
    C: Clock + 'static,
{
    let stop = Arc::new(AtomicBool::new(false));
    let shared = pre.shared.clone();
    let stop_t = stop.clone();
    let thread = std::thread::Builder::new()
        .name("precompensator".into())
        .spawn(move || run_ticks(&mut pre, &clock, timing, &stop_t))?;
    Ok(PrecompensatorHandle {
        stop,
        thread: Some(thread),
        shared,
    })
}

/// Why [`spawn_with`] could not start the thread.
#[derive(Debug, thiserror::Error)]
pub enum SpawnError {
    #[error("could not start the pre-compensator thread: {0}")]
    Thread(#[from] std::io::Error),
    #[error("could not open the command sink: {0}")]
    Sink(SinkError),
}

/// Like [`spawn`], but the sink is built by `make_sink` on the pre-compensator's own thread,
/// before the first tick; returns once it is built (or failed to build). For sinks whose
/// transport ports cannot cross threads (iceoryx2 `ipc` ports), and so that a sink that cannot
/// be opened (the plant's command service taken) is an error at start-up, not at the first tick.
pub fn spawn_with<S, C, F>(
    shared: Arc<SharedPlan>,
    limits: EnvelopeLimits,
    make_sink: F,
    clock: C,
    timing: TickTiming,
) -> Result<PrecompensatorHandle, SpawnError>
where
    S: CommandSink + 'static,
    C: Clock + 'static,
    F: FnOnce() -> Result<S, SinkError> + Send + 'static,
{
    let stop = Arc::new(AtomicBool::new(false));
    let stop_t = stop.clone();
    let shared_t = shared.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel::<Result<(), SinkError>>(1);
    let thread = std::thread::Builder::new()
        .name("precompensator".into())
        .spawn(move || {
            let sink = match make_sink() {
                Ok(s) => {
                    let _ = ready_tx.send(Ok(()));
                    s
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            let mut pre = Precompensator::new(shared_t, limits, sink);
            run_ticks(&mut pre, &clock, timing, &stop_t);
        })?;
    let ready = ready_rx
        .recv()
        .unwrap_or_else(|_| Err(SinkError("the pre-compensator thread ended early".into())));
    if let Err(e) = ready {
        let _ = thread.join();
        return Err(SpawnError::Sink(e));
    }
    Ok(PrecompensatorHandle {
        stop,
        thread: Some(thread),
        shared,
    })
}

/// The runner's loop: ticks on a fixed grid of `timing.period_ns` until `stop`; if it wakes
/// more than a period late, the skipped grid points are counted as missed and the grid is
/// re-anchored at now.
///
/// The grid is paced on the local monotonic clock, and each tick looks up the command for
/// `clock`'s time: a plant clock that holds still or steps (a plant restart, a resynchronised
/// timebase) can change which slot is forwarded, never whether ticks happen.
fn run_ticks<S: CommandSink, C: Clock>(
    pre: &mut Precompensator<S>,
    clock: &C,
    timing: TickTiming,
    stop: &AtomicBool,
) {
    let period = Duration::from_nanos(timing.period_ns.max(1));
    let spin = Duration::from_nanos(timing.spin_ns);
    let mut next = std::time::Instant::now();
    while !stop.load(Ordering::Acquire) {
        let now = std::time::Instant::now();
        if now < next {
            let wait = next - now;
            if wait > spin {
                // Sleep in slices so a stop request is seen within a period.
                std::thread::sleep((wait - spin).min(period));
            } else {
                std::hint::spin_loop();
            }
            continue;
        }
        let late_periods = ((now - next).as_nanos() / period.as_nanos()) as u64;
        if late_periods > 0 {
            pre.shared
                .counters
                .missed_ticks
                .fetch_add(late_periods, Ordering::Relaxed);
            next = now;
        }
        pre.tick(clock.now_ns());
        next += period;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{MonotonicClock, SimClock};
    use crate::plan_buffer::PlanCommand;
    use ipc_schema::CommandSource;

    const MS: u64 = 1_000_000;

    fn limits() -> EnvelopeLimits {
        EnvelopeLimits {
            steering_max_rad: 0.6,
            rate_max_radps: 10.0,
            accel_min_mps2: -8.0,
            accel_max_mps2: 3.0,
            friction_mu: 1.0,
            wheelbase_m: 3.0,
            c_r: 1.0,
            understeer_at_limit_rad: 0.0,
            safe_brake_mps2: 4.0,
        }
    }

    fn plan(vals: &[f64]) -> Vec<PlanCommand> {
        vals.iter()
            .map(|&v| PlanCommand {
                steering_rad: v,
                accel_mps2: 1.0,
                speed_mps: 5.0,
            })
            .collect()
    }

    #[test]
    fn ticks_forward_the_current_slot_then_brake_after_the_buffer() {
        let shared = SharedPlan::new(PlanBuffer::new(64, 1_000 * MS, 4.0));
        let sink = RecordingSink::default();
        let log = sink.commands.clone();
        let mut pre = Precompensator::new(shared.clone(), limits(), sink);
        assert!(pre.tick(0).is_none(), "nothing before the first plan");
        shared
            .buffer()
            .write_plan(
                10 * MS,
                40 * MS,
                &plan(&[0.1, 0.2]),
                CommandSource::Primary,
                0,
            )
            .unwrap();
        for t in 0..120 {
            pre.tick(t * MS);
        }
        let log = log.lock().unwrap();
        assert_eq!(log.len(), 110, "from 10 ms on");
        assert_eq!(log[0].steering_rad, 0.1);
        assert_eq!(log[0].valid_from_ns, 10 * MS);
        assert_eq!(log[40].steering_rad, 0.2);
        let last = log.last().unwrap();
        assert_eq!(last.source, CommandSource::MinimumRisk as u32);
        assert_eq!(last.accel_mps2, -4.0);
        assert_eq!(last.steering_rad, 0.2);
        assert!(log.windows(2).all(|w| w[1].seq == w[0].seq + 1));
        let st = shared.stats();
        assert_eq!(st.ticks, 121, "one tick before the plan");
        assert_eq!(st.commands_sent, 110);
        assert_eq!(st.minimum_risk_ticks, 30);
        assert_eq!(st.clamped, 0);
    }

    #[test]
    fn forwarded_commands_go_through_the_envelope() {
        let shared = SharedPlan::new(PlanBuffer::new(64, 1_000 * MS, 4.0));
        let mut pre = Precompensator::new(shared.clone(), limits(), RecordingSink::default());
        // 0.5 rad at 40 m/s breaks the friction bound (about 1 degree there).
        shared
            .buffer()
            .write_plan(0, 40 * MS, &plan(&[0.5]), CommandSource::Primary, 0)
            .unwrap();
        shared.set_measured_speed_mps(40.0);
        let c = pre.tick(0).unwrap();
        assert!(c.flags & ActuatorCommand::FLAG_CLAMPED != 0);
        assert!(40.0f64.powi(2) * c.steering_rad.tan() / 3.0 <= 9.81);
        assert_eq!(shared.stats().clamped, 1);
    }

    #[test]
    fn the_planner_writing_does_not_disturb_ticks_in_simulated_time() {
        // Interleave plan writes (some late) with 1 kHz ticks: every tick forwards a command and
        // the forwarded command is always the buffer's command for that time.
        let clock = SimClock::new(0);
        let shared = SharedPlan::new(PlanBuffer::new(256, 500 * MS, 4.0));
        let mut pre = Precompensator::new(shared.clone(), limits(), RecordingSink::default());
        shared
            .buffer()
            .write_plan(0, 40 * MS, &plan(&[0.0; 8]), CommandSource::Primary, 0)
            .unwrap();
        for ms in 0..2_000u64 {
            let now = clock.now_ns();
            if ms % 40 == 7 {
                // Plans from states at ms - 7; half of them late.
                let first = now - 7 * MS + if (ms / 40) % 2 == 0 { 10 * MS } else { 3 * MS };
                let v = (ms as f64 * 0.001).sin() * 0.01;
                shared
                    .buffer()
                    .write_plan(first, 40 * MS, &plan(&[v; 8]), CommandSource::Primary, now)
                    .unwrap();
            }
            let c = pre.tick(now).unwrap();
            let want = shared.buffer().command_at(now).unwrap();
            assert_eq!(c.steering_rad, want.steering_rad);
            clock.advance_ns(MS);
        }
        assert_eq!(shared.stats().commands_sent, 2_000);
        assert_eq!(shared.buffer().late_plans(), 25);
    }

    #[test]
    fn the_thread_runner_ticks_and_stops() {
        let shared = SharedPlan::new(PlanBuffer::new(64, 1_000 * MS, 4.0));
        shared
            .buffer()
            .write_plan(0, 40 * MS, &plan(&[0.1]), CommandSource::Primary, 0)
            .unwrap();
        let pre = Precompensator::new(shared.clone(), limits(), RecordingSink::default());
        let h = spawn(
            pre,
            MonotonicClock::new(),
            TickTiming {
                period_ns: MS,
                spin_ns: 0,
            },
        )
        .unwrap();
        // Wait (bounded) for some ticks; no timing assertion: this machine is shared.
        for _ in 0..2_000 {
            if h.stats().ticks >= 5 {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let st = h.stop();
        assert!(st.ticks >= 5, "{st:?}");
        let after = shared.stats().ticks;
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(shared.stats().ticks, after, "stopped");
    }
}
