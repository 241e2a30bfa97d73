//! The live guard's clock on the plant's timebase.
//!
//! The plant is the time authority: every state carries the plant time of its measurement. The
//! guard's clock is its local monotonic clock plus an offset estimated from the state stream.
//! A state received at local time `l` with stamp `s` says `offset >= s - l` (it was measured
//! before it was received), so the estimate is the maximum of `s - l` over the samples of the
//! last `window` seconds: the sample with the least transport and scheduling latency wins, and
//! the estimate changes only when a better sample comes or the best one leaves the window. The
//! window lets it follow a plant whose time runs slower than the wall clock (a simulator falling
//! behind on a loaded machine), lagging by at most the drift over one window.
//!
//! What reads the clock (the core's deadlines and the pre-compensator's slot lookup) needs it to
//! be monotonic within one plant epoch: [`PlantClock::now_ns`] never returns less than it
//! returned before, except when the clock *resynchronises* (below). The first sample sets the
//! offset outright (there is nothing to be monotonic with yet); start the pre-compensator after
//! it.
//!
//! # Epochs: a clock that cannot freeze the guard (issue 9, item 2)
//!
//! A sample that does not fit the estimate is never allowed to move it silently:
//!
//! - **Epoch change.** A stamp older, or a sequence number smaller, than the last sample
//!   taken: the plant restarted (or its clock was reset). The clock resynchronises at once on
//!   the new sample (the offset is set outright, the window emptied, and `now_ns` steps, back
//!   or forward).
//! - **Ahead.** A sample more than `tolerance` ahead of the estimate (a state stamped in the
//!   future) is not used, so one bad stamp cannot pull the clock forward. If
//!   [`RESYNC_SAMPLES`] in a row are ahead and agree with each other within the tolerance, the
//!   plant's time really jumped: the clock resynchronises on them.
//! - **Behind.** Samples more than `behind_threshold` behind the estimate (a plant that paused
//!   and resumed) are not used either: taken, they would lower the estimate and the monotonic
//!   clock would then stand still for as long as the plant paused. If they stay behind for a
//!   whole window, the clock resynchronises on them (until then the states look stale to the
//!   core, which is what they are on the old timebase).
//!
//! [`PlantClock::observe_state`] says what it did ([`ClockEvent`]); on a
//! [`ClockEvent::Resynced`] the owner moves whatever it keeps on the plant timebase by
//! `shift_ns` (the live loop calls [`crate::core::GuardCore::rebase_time`]).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};

use crate::clock::{secs_to_ns, Clock};

/// Samples kept at most (older ones are dropped early if the window holds more).
const MAX_SAMPLES: usize = 4096;

/// Consecutive agreeing samples ahead of the estimate that make the clock follow them.
pub const RESYNC_SAMPLES: u32 = 3;

/// What [`PlantClock::observe_state`] did with a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockEvent {
    /// The first sample: the clock is set.
    Synced,
    /// Taken into the estimate.
    Tracked,
    /// Ahead of the estimate by more than the tolerance: not used.
    Ahead { ahead_ns: u64 },
    /// Behind the estimate by more than the behind threshold: not used (yet).
    Behind { behind_ns: u64 },
    /// The clock resynchronised: its time moved by `shift_ns` at this instant.
    Resynced { shift_ns: i64, cause: ResyncCause },
}

/// Why the clock resynchronised.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResyncCause {
    /// A stamp or sequence number went back: a new plant epoch.
    EpochChange,
    /// [`RESYNC_SAMPLES`] agreeing samples ahead of the estimate.
    JumpedAhead,
    /// Samples behind the estimate for a whole window.
    FellBehind,
}

impl std::fmt::Display for ResyncCause {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ResyncCause::EpochChange => "plant epoch change (stamp or sequence number went back)",
            ResyncCause::JumpedAhead => "plant time jumped ahead",
            ResyncCause::FellBehind => "plant time fell behind (paused?)",
        })
    }
}

/// A run of consecutive out-of-estimate samples.
#[derive(Debug, Clone, Copy, Default)]
struct Streak {
    count: u32,
    since_local_ns: u64,
    min: i64,
    max: i64,
}

impl Streak {
    fn push(&mut self, local: u64, sample: i64) {
        if self.count == 0 {
            *self = Self {
                count: 1,
                since_local_ns: local,
                min: sample,
                max: sample,
            };
        } else {
            self.count += 1;
            self.min = self.min.min(sample);
            self.max = self.max.max(sample);
        }
    }
}

#[derive(Debug)]
struct State {
    synced: bool,
    offset_ns: i64,
    last_out_ns: u64,
    epoch: u64,
    /// `(stamp, seq)` of the last sample taken.
    last: Option<(u64, Option<u64>)>,
    /// `(local time, sample)` with decreasing samples: the front is the window's maximum.
    samples: VecDeque<(u64, i64)>,
    ahead: Streak,
    behind: Streak,
}

#[derive(Debug)]
struct Inner<C> {
    local: C,
    window_ns: u64,
    tolerance_ns: u64,
    behind_ns: u64,
    state: Mutex<State>,
}

/// See the module docs. Cloning shares the clock.
#[derive(Debug, Clone)]
pub struct PlantClock<C: Clock> {
    inner: Arc<Inner<C>>,
}

/// Default tolerance for samples ahead of the estimate, s.
pub const DEFAULT_TOLERANCE_S: f64 = 0.05;
/// Default threshold for samples behind the estimate, s.
pub const DEFAULT_BEHIND_S: f64 = 0.25;

impl<C: Clock> PlantClock<C> {
    /// A clock on `local` whose offset is the best sample of the last `window_s` seconds, with
    /// the default tolerances.
    pub fn new(local: C, window_s: f64) -> Self {
        Self::with_tolerances(local, window_s, DEFAULT_TOLERANCE_S, DEFAULT_BEHIND_S)
    }

    /// A clock that refuses samples more than `tolerance_s` ahead of its estimate (and follows
    /// them after [`RESYNC_SAMPLES`]), and follows samples more than `behind_s` behind it for a
    /// whole window (module docs).
    pub fn with_tolerances(local: C, window_s: f64, tolerance_s: f64, behind_s: f64) -> Self {
        Self {
            inner: Arc::new(Inner {
                local,
                window_ns: secs_to_ns(window_s).max(1),
                tolerance_ns: secs_to_ns(tolerance_s),
                behind_ns: secs_to_ns(behind_s).max(1),
                state: Mutex::new(State {
                    synced: false,
                    offset_ns: 0,
                    last_out_ns: 0,
                    epoch: 0,
                    last: None,
                    samples: VecDeque::with_capacity(MAX_SAMPLES),
                    ahead: Streak::default(),
                    behind: Streak::default(),
                }),
            }),
        }
    }

    fn state(&self) -> MutexGuard<'_, State> {
        self.inner.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Takes a state stamp received just now (no sequence number).
    pub fn observe(&self, stamp_ns: u64) -> ClockEvent {
        self.take(stamp_ns, None)
    }

    /// Takes a state received just now: its stamp and sequence number.
    pub fn observe_state(&self, stamp_ns: u64, seq: u64) -> ClockEvent {
        self.take(stamp_ns, Some(seq))
    }

    fn take(&self, stamp_ns: u64, seq: Option<u64>) -> ClockEvent {
        let i = &self.inner;
        let local = i.local.now_ns();
        let sample = (i128::from(stamp_ns) - i128::from(local))
            .clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64;
        let mut st = self.state();
        if !st.synced {
            st.synced = true;
            st.offset_ns = sample;
            st.samples.push_back((local, sample));
            st.last_out_ns = map(local, sample);
            st.last = Some((stamp_ns, seq));
            return ClockEvent::Synced;
        }
        let went_back = st.last.is_some_and(|(s, q)| {
            stamp_ns < s || matches!((seq, q), (Some(new), Some(old)) if new < old)
        });
        if went_back {
            let shift_ns = resync_to(&mut st, local, sample);
            st.last = Some((stamp_ns, seq));
            return ClockEvent::Resynced {
                shift_ns,
                cause: ResyncCause::EpochChange,
            };
        }
        let d = i128::from(sample) - i128::from(st.offset_ns);
        if d > i128::from(i.tolerance_ns) {
            st.behind = Streak::default();
            st.ahead.push(local, sample);
            let a = st.ahead;
            if a.count >= RESYNC_SAMPLES && (a.max - a.min) as u64 <= i.tolerance_ns.max(1) {
                let shift_ns = resync_to(&mut st, local, a.max);
                st.last = Some((stamp_ns, seq));
                return ClockEvent::Resynced {
                    shift_ns,
                    cause: ResyncCause::JumpedAhead,
                };
            }
            return ClockEvent::Ahead {
                ahead_ns: d.min(i128::from(u64::MAX)) as u64,
            };
        }
        st.ahead = Streak::default();
        if d < -i128::from(i.behind_ns) {
            st.behind.push(local, sample);
            let b = st.behind;
            if local.saturating_sub(b.since_local_ns) >= i.window_ns && b.count >= RESYNC_SAMPLES {
                let shift_ns = resync_to(&mut st, local, b.max);
                st.last = Some((stamp_ns, seq));
                return ClockEvent::Resynced {
                    shift_ns,
                    cause: ResyncCause::FellBehind,
                };
            }
            return ClockEvent::Behind {
                behind_ns: (-d).min(i128::from(u64::MAX)) as u64,
            };
        }
        st.behind = Streak::default();
        st.last = Some((stamp_ns, seq));
        let q = &mut st.samples;
        // A monotonic queue: a new sample retires every older one it beats.
        while q.back().is_some_and(|&(_, v)| v <= sample) {
            q.pop_back();
        }
        if q.len() == MAX_SAMPLES {
            q.pop_front();
        }
        q.push_back((local, sample));
        let horizon = local.saturating_sub(i.window_ns);
        while q.len() > 1 && q.front().is_some_and(|&(t, _)| t < horizon) {
            q.pop_front();
        }
        let best = q.front().map_or(sample, |&(_, v)| v);
        st.offset_ns = best;
        ClockEvent::Tracked
    }

    /// Whether a state has been observed.
    pub fn is_synced(&self) -> bool {
        self.state().synced
    }

    /// The current offset estimate (plant time minus local time), nanoseconds.
    pub fn offset_ns(&self) -> i64 {
        self.state().offset_ns
    }

    /// Resynchronisations so far (plant epochs after the first).
    pub fn epoch(&self) -> u64 {
        self.state().epoch
    }
}

/// Sets the offset outright to `sample` at local time `local` (a new epoch); returns how far
/// the clock's output moved.
fn resync_to(st: &mut State, local: u64, sample: i64) -> i64 {
    let new_out = map(local, sample);
    let old_out = map(local, st.offset_ns).max(st.last_out_ns);
    st.offset_ns = sample;
    st.samples.clear();
    st.samples.push_back((local, sample));
    st.ahead = Streak::default();
    st.behind = Streak::default();
    st.last_out_ns = new_out;
    st.epoch += 1;
    (i128::from(new_out) - i128::from(old_out)).clamp(i128::from(i64::MIN), i128::from(i64::MAX))
        as i64
}

fn map(local: u64, offset: i64) -> u64 {
    (i128::from(local) + i128::from(offset)).clamp(0, i128::from(u64::MAX)) as u64
}

impl<C: Clock> Clock for PlantClock<C> {
    fn now_ns(&self) -> u64 {
        let local = self.inner.local.now_ns();
        let mut st = self.state();
        let t = map(local, st.offset_ns).max(st.last_out_ns);
        st.last_out_ns = t;
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;

    const MS: u64 = 1_000_000;

    #[test]
    fn first_sample_sets_the_offset_in_either_direction() {
        let local = SimClock::new(50 * MS);
        let c = PlantClock::new(local.clone(), 2.0);
        assert!(!c.is_synced());
        c.observe(10 * MS);
        assert!(c.is_synced());
        assert_eq!(c.now_ns(), 10 * MS);
        let c = PlantClock::new(local.clone(), 2.0);
        c.observe(900 * MS);
        assert_eq!(c.now_ns(), 900 * MS);
    }

    #[test]
    fn the_least_delayed_sample_of_the_window_wins() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 1.0);
        // Plant time = local + 1 s; samples arrive 3, 1, 2 ms after their stamp.
        for (t, lat) in [(10, 3), (20, 1), (30, 2)] {
            local.set_ns(t * MS);
            c.observe((t - lat) * MS + 1_000 * MS);
        }
        assert_eq!(c.offset_ns(), 999 * MS as i64);
        // Once the 1 ms sample has left the 1 s window, the best remaining one (2 ms) rules.
        local.set_ns(1_025 * MS);
        c.observe(1_025 * MS - 4 * MS + 1_000 * MS);
        assert_eq!(c.offset_ns(), 998 * MS as i64);
    }

    #[test]
    fn states_of_varying_age_do_not_stall_the_clock() {
        // States published every 10 ms, read every 40 ms: ages 0-10 ms. The clock must keep
        // advancing between reads (a t_c measured on it is never 0 for real work).
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 2.0);
        let mut last = 0;
        for k in 0..500u64 {
            let now = k * 40 * MS + 123;
            local.set_ns(now);
            let age = (k * 7 % 10) * MS;
            c.observe(now - age);
            let t0 = c.now_ns();
            local.set_ns(now + MS / 10);
            let t1 = c.now_ns();
            assert!(t0 >= last);
            if k > 10 {
                assert_eq!(t1 - t0, MS / 10, "cycle {k}");
            }
            last = t1;
        }
    }

    #[test]
    fn follows_a_slow_plant_within_one_window_and_never_goes_back() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 0.5);
        c.observe(0);
        let mut last = c.now_ns();
        // The plant runs at 99 % of real time: the estimate lags by at most 1 % of the window.
        for k in 1..=10_000u64 {
            local.set_ns(k * MS);
            c.observe(k * MS * 99 / 100);
            let now = c.now_ns();
            assert!(now >= last);
            last = now;
        }
        let plant_now = 10_000 * MS * 99 / 100;
        assert!(c.now_ns() >= plant_now);
        assert!(
            c.now_ns() - plant_now <= 5 * MS + MS,
            "{} vs {plant_now}",
            c.now_ns()
        );
    }

    /// A plant publishing every 10 ms with 1 ms latency, stamps `epoch_ns + (local - start)`.
    fn feed(
        c: &PlantClock<SimClock>,
        local: &SimClock,
        from_ms: u64,
        to_ms: u64,
        plant_at: impl Fn(u64) -> u64,
    ) {
        for t in (from_ms..to_ms).step_by(10) {
            local.set_ns(t * MS);
            c.observe_state(plant_at(t).saturating_sub(MS), t);
        }
    }

    #[test]
    fn a_plant_restart_resynchronises_at_once_and_the_clock_keeps_running() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 2.0);
        feed(&c, &local, 0, 8_000, |t| t * MS + 5 * MS);
        let before = c.now_ns();
        assert!(
            (before as i64 - 7_995 * MS as i64).abs() < 2 * MS as i64,
            "{before}"
        );
        // The plant restarts: stamps from 0 again, sequence numbers too.
        local.set_ns(8_000 * MS);
        let e = c.observe_state(MS, 0);
        let ClockEvent::Resynced { shift_ns, cause } = e else {
            panic!("{e:?}")
        };
        assert_eq!(cause, ResyncCause::EpochChange);
        assert!(
            (shift_ns + 8_004 * MS as i64).abs() < 2 * MS as i64,
            "{shift_ns}"
        );
        assert_eq!(c.now_ns(), MS);
        assert_eq!(c.epoch(), 1);
        // Not frozen: the next 40 ms of local time are 40 ms of clock time.
        local.set_ns(8_040 * MS);
        assert_eq!(c.now_ns(), 41 * MS);
        assert_eq!(c.observe_state(40 * MS, 4), ClockEvent::Tracked);
    }

    #[test]
    fn one_state_stamped_in_the_future_does_not_move_the_clock() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 2.0);
        feed(&c, &local, 0, 1_000, |t| t * MS);
        local.set_ns(1_000 * MS);
        let e = c.observe_state(61_000 * MS, 1_000);
        assert!(
            matches!(e, ClockEvent::Ahead { ahead_ns } if ahead_ns > 59_000 * MS),
            "{e:?}"
        );
        assert!(c.now_ns() < 1_001 * MS, "{}", c.now_ns());
        // The next ordinary state is taken (the future one did not become the last sample).
        local.set_ns(1_010 * MS);
        assert_eq!(c.observe_state(1_009 * MS, 1_001), ClockEvent::Tracked);
        assert!(c.now_ns() < 1_011 * MS);
        assert_eq!(c.epoch(), 0);
    }

    #[test]
    fn a_persistent_jump_ahead_is_followed_after_a_few_agreeing_samples() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 2.0);
        feed(&c, &local, 0, 1_000, |t| t * MS);
        let mut events = Vec::new();
        for t in (1_000..1_100).step_by(10) {
            local.set_ns(t * MS);
            events.push(c.observe_state((t + 60_000) * MS, t));
        }
        assert!(matches!(events[0], ClockEvent::Ahead { .. }));
        assert!(matches!(events[1], ClockEvent::Ahead { .. }));
        let ClockEvent::Resynced { shift_ns, cause } = events[2] else {
            panic!("{events:?}")
        };
        assert_eq!(cause, ResyncCause::JumpedAhead);
        assert!(
            (shift_ns - 60_000 * MS as i64).abs() < 2 * MS as i64,
            "{shift_ns}"
        );
        assert!(
            events[3..].iter().all(|e| *e == ClockEvent::Tracked),
            "{events:?}"
        );
        assert!(c.now_ns() >= 61_090 * MS);
    }

    #[test]
    fn a_paused_plant_is_followed_after_one_window_and_the_clock_never_stands_still() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 0.5);
        feed(&c, &local, 0, 1_000, |t| t * MS);
        // The plant pauses 5 s, then resumes where its time stopped.
        let mut last = c.now_ns();
        let mut resynced = None;
        for t in (6_000..8_000).step_by(10) {
            local.set_ns(t * MS);
            let e = c.observe_state((t - 5_000) * MS, t);
            if let ClockEvent::Resynced { shift_ns, cause } = e {
                resynced.get_or_insert((t, shift_ns, cause));
            } else if resynced.is_none() {
                // Until the resynchronisation the clock runs on the old estimate.
                let now = c.now_ns();
                assert!(now >= last + 9 * MS, "stood still at {t} ms");
                last = now;
            }
        }
        let (at, shift_ns, cause) = resynced.expect("resynchronised");
        assert_eq!(cause, ResyncCause::FellBehind);
        assert!((6_500..=6_520).contains(&at), "{at}");
        assert!(
            (shift_ns + 5_000 * MS as i64).abs() < 3 * MS as i64,
            "{shift_ns}"
        );
        assert!((c.now_ns() as i64 - 2_990 * MS as i64).abs() < 3 * MS as i64);
    }
}
