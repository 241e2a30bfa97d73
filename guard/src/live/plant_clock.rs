//! The live guard's clock on the plant's timebase.
//!
//! The plant is the time authority: every state carries the plant time of its measurement. The
//! guard's clock is its local monotonic clock plus an offset estimated from the state stream.
//! A state received at local time `l` with stamp `s` says `offset >= s - l` (it was measured
//! before it was received), so the estimate is the running maximum of `s - l`: the sample with
//! the least transport and scheduling latency wins. So that the estimate can follow a plant
//! whose time runs slower than the wall clock (a simulator falling behind on a loaded machine),
//! it may decrease by at most `slew` seconds per second when newer samples stay lower.
//!
//! What reads the clock (the core's deadlines and the pre-compensator's tick grid) needs it to
//! be monotonic: [`PlantClock::now_ns`] never returns less than it returned before. The first
//! sample sets the offset outright (there is nothing to be monotonic with yet); start the
//! pre-compensator only after it.

use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;

use crate::clock::Clock;

#[derive(Debug)]
struct Inner<C> {
    local: C,
    offset_ns: AtomicI64,
    last_sample_local_ns: AtomicU64,
    last_out_ns: AtomicU64,
    synced: AtomicBool,
    /// Largest decrease of the offset per second of local time, as a fraction (1e-2: 10 ms/s).
    slew: f64,
}

/// See the module docs. Cloning shares the clock.
#[derive(Debug, Clone)]
pub struct PlantClock<C: Clock> {
    inner: Arc<Inner<C>>,
}

impl<C: Clock> PlantClock<C> {
    /// A clock on `local` that may follow the plant's drift by `slew` (s/s, >= 0).
    pub fn new(local: C, slew: f64) -> Self {
        Self {
            inner: Arc::new(Inner {
                local,
                offset_ns: AtomicI64::new(0),
                last_sample_local_ns: AtomicU64::new(0),
                last_out_ns: AtomicU64::new(0),
                synced: AtomicBool::new(false),
                slew: if slew.is_finite() { slew.max(0.0) } else { 0.0 },
            }),
        }
    }

    /// Takes a state stamp received just now. Call it from one thread (the planner).
    pub fn observe(&self, stamp_ns: u64) {
        let i = &self.inner;
        let local = i.local.now_ns();
        let sample = i128::from(stamp_ns) - i128::from(local);
        let sample = sample.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64;
        if !i.synced.load(Ordering::Acquire) {
            i.offset_ns.store(sample, Ordering::Release);
            i.last_sample_local_ns.store(local, Ordering::Release);
            i.last_out_ns.store(0, Ordering::Release);
            i.synced.store(true, Ordering::Release);
            return;
        }
        let prev = i.offset_ns.load(Ordering::Acquire);
        let since = local.saturating_sub(i.last_sample_local_ns.swap(local, Ordering::AcqRel));
        let allowed_drop = (since as f64 * i.slew) as i64;
        let floor = prev.saturating_sub(allowed_drop);
        i.offset_ns.store(sample.max(floor), Ordering::Release);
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
        let c = PlantClock::new(local.clone(), 0.01);
        assert!(!c.is_synced());
        c.observe(10 * MS);
        assert!(c.is_synced());
        assert_eq!(c.now_ns(), 10 * MS);
        let c = PlantClock::new(local.clone(), 0.01);
        c.observe(900 * MS);
        assert_eq!(c.now_ns(), 900 * MS);
    }

    #[test]
    fn the_least_delayed_sample_wins() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 0.0);
        // Plant time = local + 1 s; samples arrive 3, 1, 2 ms after their stamp.
        for (t, lat) in [(10, 3), (20, 1), (30, 2)] {
            local.set_ns(t * MS);
            c.observe((t - lat) * MS + 1_000 * MS);
        }
        assert_eq!(c.offset_ns(), (1_000 - 1) as i64 * MS as i64);
    }

    #[test]
    fn follows_a_slow_plant_within_the_slew_and_never_goes_back() {
        let local = SimClock::new(0);
        let c = PlantClock::new(local.clone(), 0.01);
        c.observe(0);
        let mut last = c.now_ns();
        // The plant runs at 99.5 % of real time: within the 1 % slew, the clock tracks it.
        for k in 1..=2_000u64 {
            local.set_ns(k * MS);
            c.observe((k * MS) * 995 / 1_000);
            let now = c.now_ns();
            assert!(now >= last);
            last = now;
        }
        let plant_now = 2_000 * MS * 995 / 1_000;
        assert!(
            c.now_ns().abs_diff(plant_now) <= 2 * MS,
            "{} vs {plant_now}",
            c.now_ns()
        );
    }

    #[test]
    fn a_lower_offset_does_not_make_time_run_backwards() {
        let local = SimClock::new(100 * MS);
        let c = PlantClock::new(local.clone(), 1.0);
        c.observe(500 * MS);
        let before = c.now_ns();
        local.set_ns(101 * MS);
        // The plant stalled: the offset drops by up to the slew, but now_ns() holds.
        c.observe(400 * MS);
        assert!(c.now_ns() >= before);
    }
}
