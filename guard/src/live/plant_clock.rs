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
//! What reads the clock (the core's deadlines and the pre-compensator's tick grid) needs it to
//! be monotonic: [`PlantClock::now_ns`] never returns less than it returned before (after a
//! lower estimate it holds until local time catches up). The first sample sets the offset
//! outright (there is nothing to be monotonic with yet); start the pre-compensator after it.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crate::clock::{secs_to_ns, Clock};

/// Samples kept at most (older ones are dropped early if the window holds more).
const MAX_SAMPLES: usize = 4096;

#[derive(Debug)]
struct Inner<C> {
    local: C,
    offset_ns: AtomicI64,
    last_out_ns: AtomicU64,
    synced: AtomicBool,
    window_ns: u64,
    /// `(local time, sample)` with decreasing samples: the front is the window's maximum.
    samples: Mutex<VecDeque<(u64, i64)>>,
}

/// See the module docs. Cloning shares the clock.
#[derive(Debug, Clone)]
pub struct PlantClock<C: Clock> {
    inner: Arc<Inner<C>>,
}

impl<C: Clock> PlantClock<C> {
    /// A clock on `local` whose offset is the best sample of the last `window_s` seconds.
    pub fn new(local: C, window_s: f64) -> Self {
        Self {
            inner: Arc::new(Inner {
                local,
                offset_ns: AtomicI64::new(0),
                last_out_ns: AtomicU64::new(0),
                synced: AtomicBool::new(false),
                window_ns: secs_to_ns(window_s).max(1),
                samples: Mutex::new(VecDeque::with_capacity(MAX_SAMPLES)),
            }),
        }
    }

    /// Takes a state stamp received just now.
    pub fn observe(&self, stamp_ns: u64) {
        let i = &self.inner;
        let local = i.local.now_ns();
        let sample = (i128::from(stamp_ns) - i128::from(local))
            .clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64;
        let mut q = i.samples.lock().unwrap_or_else(|e| e.into_inner());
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
        i.offset_ns.store(best, Ordering::Release);
        if !i.synced.swap(true, Ordering::AcqRel) {
            i.last_out_ns.store(0, Ordering::Release);
        }
    }

    /// Whether a state has been observed.
    pub fn is_synced(&self) -> bool {
        self.inner.synced.load(Ordering::Acquire)
    }

    /// The current offset estimate (plant time minus local time), nanoseconds.
    pub fn offset_ns(&self) -> i64 {
        self.inner.offset_ns.load(Ordering::Acquire)
    }
}

impl<C: Clock> Clock for PlantClock<C> {
    fn now_ns(&self) -> u64 {
        let i = &self.inner;
        let t = i128::from(i.local.now_ns()) + i128::from(i.offset_ns.load(Ordering::Acquire));
        let t = t.clamp(0, i128::from(u64::MAX)) as u64;
        let prev = i.last_out_ns.fetch_max(t, Ordering::AcqRel);
        prev.max(t)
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
}
