//! A sliding window of the last `W` values that keeps its largest `L` values sorted: the exact
//! upper order statistics of the window, at O(1) typical cost per update.
//!
//! An upper quantile of a window only needs the largest few values (the 99 % quantile of 1024
//! values is the 11th largest), so a fully sorted window (two binary searches and a shift of
//! about W/3 values per update, about 100 ns at W = 256 on this project's machine) does far more
//! work than needed. Here the window's values sit in a ring in arrival order, and `top` holds the
//! `top_len <= L` largest of them in ascending order, with the invariant
//!
//! ```text
//! every value in the window that is not in `top` is <= every value in `top`.
//! ```
//!
//! A new value enters `top` when it is at least the smallest of `top` (the invariant then still
//! holds; if `top` is full its smallest value leaves for the rest of the window), and an
//! expiring value leaves `top` if it is there. Expiries can shrink `top` below the ranks asked
//! for; then it is rebuilt from the ring by a selection (O(W), into a preallocated scratch
//! buffer). A rebuild happens only when many of the largest values expire without larger ones
//! arriving (after a load drop); on a stationary stream `top` entries and expiries balance.
//!
//! Every buffer is allocated at construction: no update allocates, and the state does not grow
//! with the history.

/// The sliding window (see the module docs).
#[derive(Debug, Clone)]
pub struct TailWindow {
    /// Values in arrival order; `ring[head]` is the oldest once the window is full.
    ring: Box<[f64]>,
    head: usize,
    len: usize,
    /// The largest `top_len` values of the window (as a multiset), ascending.
    top: Box<[f64]>,
    top_len: usize,
    /// Rebuild `top` when it holds fewer than this many values (and the window more).
    min_top: usize,
    scratch: Box<[f64]>,
    rebuilds: u64,
}

impl TailWindow {
    /// A window of `window >= 1` values keeping its `top_capacity` largest sorted; `top` is
    /// rebuilt whenever it would hold fewer than `min_top` of them (`1 <= min_top <=
    /// top_capacity <= window`; callers ask for ranks below `min_top` only).
    ///
    /// # Panics
    /// If the sizes are not ordered as above (a construction bug, not an input error).
    pub fn new(window: usize, top_capacity: usize, min_top: usize) -> Self {
        assert!(
            1 <= min_top && min_top <= top_capacity && top_capacity <= window,
            "TailWindow sizes: need 1 <= min_top ({min_top}) <= top_capacity ({top_capacity}) \
             <= window ({window})"
        );
        TailWindow {
            ring: vec![0.0; window].into_boxed_slice(),
            head: 0,
            len: 0,
            top: vec![0.0; top_capacity].into_boxed_slice(),
            top_len: 0,
            min_top,
            scratch: vec![0.0; window].into_boxed_slice(),
            rebuilds: 0,
        }
    }

    /// Values in the window (at most `W`).
    pub fn len(&self) -> usize {
        self.len
    }

    /// True before the first value.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The window length `W`.
    pub fn capacity(&self) -> usize {
        self.ring.len()
    }

    /// How many of the largest values are currently kept sorted (at least `min(min_top, len)`).
    pub fn top_len(&self) -> usize {
        self.top_len
    }

    /// How often `top` was rebuilt from the ring (for tests and benchmarks).
    pub fn rebuilds(&self) -> u64 {
        self.rebuilds
    }

    /// Forgets every value.
    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.top_len = 0;
    }

    /// The `j`-th largest value of the window (`j = 1` is the maximum), for `1 <= j <=
    /// top_len()`; `None` otherwise.
    pub fn largest(&self, j: usize) -> Option<f64> {
        (j >= 1 && j <= self.top_len).then(|| self.top[self.top_len - j])
    }

    /// Appends `x` (finite), dropping the oldest value once the window is full.
    pub fn push(&mut self, x: f64) {
        let cap = self.ring.len();
        if self.len == cap {
            let old = self.ring[self.head];
            self.ring[self.head] = x;
            self.head = if self.head + 1 == cap {
                0
            } else {
                self.head + 1
            };
            self.remove_from_top(old);
        } else {
            let mut slot = self.head + self.len;
            if slot >= cap {
                slot -= cap;
            }
            self.ring[slot] = x;
            self.len += 1;
        }
        // `x` is in the window now. It belongs in `top` if it is at least top's smallest, or if
        // every other value of the window is in `top` already.
        let all_in_top = self.top_len + 1 == self.len;
        if all_in_top || (self.top_len > 0 && x >= self.top[0]) {
            self.insert_into_top(x);
        }
        if self.top_len < self.min_top && self.top_len < self.len {
            self.rebuild();
        }
    }

    /// Drops one copy of the expiring value `v` from `top` if `v` can be there. Values are a
    /// multiset: if `v` equals top's smallest, the expiring copy may be one outside `top`, but
    /// removing the copy inside keeps `top` the largest `top_len - 1` values of the window
    /// either way (equal values are interchangeable).
    fn remove_from_top(&mut self, v: f64) {
        if self.top_len == 0 || v < self.top[0] {
            return;
        }
        let i = self.top[..self.top_len].partition_point(|&e| e < v);
        if i < self.top_len && self.top[i] == v {
            self.top.copy_within(i + 1..self.top_len, i);
            self.top_len -= 1;
        }
    }

    fn insert_into_top(&mut self, x: f64) {
        let cap = self.top.len();
        let j = self.top[..self.top_len].partition_point(|&e| e < x);
        if self.top_len == cap {
            // Full: the smallest leaves for the rest of the window (it is <= x and >= every
            // value outside top, so the invariant holds). If x equals it, x stays outside.
            if j == 0 {
                return;
            }
            self.top.copy_within(1..j, 0);
            self.top[j - 1] = x;
        } else {
            self.top.copy_within(j..self.top_len, j + 1);
            self.top[j] = x;
            self.top_len += 1;
        }
    }

    /// Refills `top` with the largest values of the ring.
    fn rebuild(&mut self) {
        self.rebuilds += 1;
        let n = self.len;
        // The window's values in any order: the ring's first `len` slots (all of it once full).
        self.scratch[..n].copy_from_slice(&self.ring[..n]);
        let keep = self.top.len().min(n);
        let s = &mut self.scratch[..n];
        if keep < n {
            s.select_nth_unstable_by(n - keep, f64::total_cmp);
        }
        let tail = &mut s[n - keep..];
        tail.sort_unstable_by(f64::total_cmp);
        self.top[..keep].copy_from_slice(tail);
        self.top_len = keep;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_largest(values: &[f64], w: usize, j: usize) -> f64 {
        let lo = values.len().saturating_sub(w);
        let mut v: Vec<f64> = values[lo..].to_vec();
        v.sort_by(|a, b| b.total_cmp(a));
        v[j - 1]
    }

    #[test]
    fn small_example_by_hand() {
        let mut t = TailWindow::new(4, 2, 2);
        for x in [3.0, 1.0, 4.0, 1.0] {
            t.push(x);
        }
        assert_eq!((t.largest(1), t.largest(2)), (Some(4.0), Some(3.0)));
        t.push(5.0); // 3 expires: window 1 4 1 5
        assert_eq!((t.largest(1), t.largest(2)), (Some(5.0), Some(4.0)));
        t.push(0.0); // 1 expires: 4 1 5 0
        t.push(0.0); // 4 expires: 1 5 0 0 -> top must be rebuilt to hold 1
        assert_eq!((t.largest(1), t.largest(2)), (Some(5.0), Some(1.0)));
        assert!(t.rebuilds() >= 1);
        assert_eq!(t.largest(3), None);
    }

    #[test]
    fn never_allocates_after_construction() {
        let mut t = TailWindow::new(64, 8, 4);
        let (ring, top, scratch) = (t.ring.as_ptr(), t.top.as_ptr(), t.scratch.as_ptr());
        for i in 0..10_000u32 {
            t.push(f64::from((i * 7919) % 101) - f64::from(i % 3));
        }
        assert_eq!(
            (t.ring.as_ptr(), t.top.as_ptr(), t.scratch.as_ptr()),
            (ring, top, scratch)
        );
        assert_eq!(t.len(), 64);
    }

    proptest! {
        /// Exactly the largest values of the last W, for any stream (ties included), window,
        /// capacity and rebuild threshold.
        #[test]
        fn equals_brute_force_order_statistics(
            xs in proptest::collection::vec(0u8..20, 1..400),
            w in 1usize..60,
            cap_frac in 0.0f64..1.0,
            min_frac in 0.0f64..1.0,
        ) {
            let cap = 1 + ((w - 1) as f64 * cap_frac) as usize;
            let min_top = 1 + ((cap - 1) as f64 * min_frac) as usize;
            let mut t = TailWindow::new(w, cap, min_top);
            let values: Vec<f64> = xs.iter().map(|&x| f64::from(x) * 0.5).collect();
            for (i, &x) in values.iter().enumerate() {
                t.push(x);
                let seen = &values[..=i];
                prop_assert_eq!(t.len(), seen.len().min(w));
                prop_assert!(t.top_len() >= min_top.min(t.len()));
                for j in 1..=t.top_len() {
                    prop_assert_eq!(t.largest(j), Some(brute_largest(seen, w, j)));
                }
            }
        }
    }
}
