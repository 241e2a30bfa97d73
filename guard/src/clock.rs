//! Time sources for the guard.
//!
//! Every time the guard reasons about (state stamps, buffer slots, deadlines) is a plant time in
//! nanoseconds. The core and the pre-compensator never read the system clock themselves: they
//! take a [`Clock`], so the same code runs live ([`MonotonicClock`], optionally re-based onto the
//! plant's timebase with [`OffsetClock`]) and in a deterministic simulation ([`SimClock`]).

use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// A source of "now" in nanoseconds on the plant's timebase.
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
}

/// Nanoseconds since the clock was created, from the OS monotonic clock (live use).
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        // u64 nanoseconds last 584 years; saturate rather than wrap.
        u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}

/// A clock shifted by a settable offset, to express a local clock on the plant's timebase.
///
/// Live, the transport sets the offset from the state stream (`stamp_ns - local now` at
/// receipt; the shared-memory latency of about a microsecond is negligible against `dt`).
/// Cloning shares the offset.
#[derive(Debug, Clone)]
pub struct OffsetClock<C: Clock> {
    inner: C,
    offset_ns: Arc<AtomicI64>,
}

impl<C: Clock> OffsetClock<C> {
    pub fn new(inner: C) -> Self {
        Self {
            inner,
            offset_ns: Arc::new(AtomicI64::new(0)),
        }
    }

    pub fn set_offset_ns(&self, offset_ns: i64) {
        self.offset_ns.store(offset_ns, Ordering::Release);
    }

    pub fn offset_ns(&self) -> i64 {
        self.offset_ns.load(Ordering::Acquire)
    }
}

impl<C: Clock> Clock for OffsetClock<C> {
    fn now_ns(&self) -> u64 {
        let t = i128::from(self.inner.now_ns()) + i128::from(self.offset_ns());
        t.clamp(0, i128::from(u64::MAX)) as u64
    }
}

/// A simulated clock: time moves only when told to. Cloning shares the time, so a harness, the
/// core and the pre-compensator can all hold the same clock.
#[derive(Debug, Clone, Default)]
pub struct SimClock {
    now_ns: Arc<AtomicU64>,
}

impl SimClock {
    pub fn new(start_ns: u64) -> Self {
        Self {
            now_ns: Arc::new(AtomicU64::new(start_ns)),
        }
    }

    /// Sets the time. Moving backwards is allowed (a test may need it) but a harness should not.
    pub fn set_ns(&self, t_ns: u64) {
        self.now_ns.store(t_ns, Ordering::Release);
    }

    /// Advances the time by `dt_ns` (saturating) and returns the new time.
    pub fn advance_ns(&self, dt_ns: u64) -> u64 {
        let prev = self
            .now_ns
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |t| {
                Some(t.saturating_add(dt_ns))
            })
            .unwrap_or_else(|t| t);
        prev.saturating_add(dt_ns)
    }

    /// Advances by `dt_s` seconds (negative or non-finite values are ignored).
    pub fn advance_s(&self, dt_s: f64) -> u64 {
        self.advance_ns(secs_to_ns(dt_s))
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.load(Ordering::Acquire)
    }
}

/// Seconds to nanoseconds, rounded; negative or non-finite durations become 0.
pub fn secs_to_ns(t_s: f64) -> u64 {
    if t_s.is_finite() && t_s > 0.0 {
        let ns = (t_s * 1e9).round();
        if ns >= u64::MAX as f64 {
            u64::MAX
        } else {
            ns as u64
        }
    } else {
        0
    }
}

/// Nanoseconds to seconds.
pub fn ns_to_secs(t_ns: u64) -> f64 {
    t_ns as f64 * 1e-9
}

/// Signed difference `a - b` in seconds.
pub fn diff_s(a_ns: u64, b_ns: u64) -> f64 {
    (i128::from(a_ns) - i128::from(b_ns)) as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_is_shared_and_advances() {
        let a = SimClock::new(5);
        let b = a.clone();
        assert_eq!(b.advance_ns(10), 15);
        assert_eq!(a.now_ns(), 15);
        a.set_ns(100);
        assert_eq!(b.now_ns(), 100);
        assert_eq!(a.advance_s(0.5), 500_000_100);
        assert_eq!(a.advance_s(-1.0), 500_000_100);
        assert_eq!(a.advance_s(f64::NAN), 500_000_100);
    }

    #[test]
    fn sim_clock_saturates() {
        let c = SimClock::new(u64::MAX - 1);
        assert_eq!(c.advance_ns(10), u64::MAX);
    }

    #[test]
    fn offset_clock_rebases_and_clamps() {
        let sim = SimClock::new(1_000);
        let c = OffsetClock::new(sim.clone());
        c.set_offset_ns(500);
        assert_eq!(c.now_ns(), 1_500);
        c.set_offset_ns(-5_000);
        assert_eq!(c.now_ns(), 0);
        sim.advance_ns(10_000);
        assert_eq!(c.now_ns(), 6_000);
    }

    #[test]
    fn monotonic_clock_does_not_go_back() {
        let c = MonotonicClock::new();
        let a = c.now_ns();
        let b = c.now_ns();
        assert!(b >= a);
    }

    #[test]
    fn conversions() {
        assert_eq!(secs_to_ns(0.04), 40_000_000);
        assert_eq!(secs_to_ns(-0.1), 0);
        assert_eq!(secs_to_ns(f64::INFINITY), 0);
        assert!((ns_to_secs(1_500_000) - 0.0015).abs() < 1e-15);
        assert!((diff_s(1_000, 3_000) + 2e-6).abs() < 1e-18);
    }
}
