//! Sliding-window maximum over the last `W` samples, amortised O(1) per update (a monotone
//! deque of candidate maxima), preallocated so an update never allocates.

use std::collections::VecDeque;

use super::{check, check_prior, param_err, DelayEstimator, EstimateError, Internals};

/// `max(t_{n-W+1}, ..., t_n)`; the prior before the first sample.
#[derive(Debug, Clone)]
pub struct WindowMax {
    pub(crate) name: String,
    window: usize,
    prior_bound_s: f64,
    /// (sample index, value), values strictly decreasing from front to back. Never holds more
    /// than `window` entries, so the preallocated capacity is never exceeded.
    deque: VecDeque<(u64, f64)>,
    observations: u64,
}

impl WindowMax {
    /// Window of `window >= 1` samples.
    pub fn new(window: usize, prior_bound_s: f64) -> Result<Self, EstimateError> {
        if window == 0 {
            return Err(param_err("W", "window must hold >= 1 sample".into()));
        }
        Ok(WindowMax {
            name: format!("window_max:{window}"),
            window,
            prior_bound_s: check_prior(prior_bound_s)?,
            deque: VecDeque::with_capacity(window),
            observations: 0,
        })
    }
}

impl DelayEstimator for WindowMax {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        self.deque.front().map_or(self.prior_bound_s, |&(_, v)| v)
    }

    fn observe(&mut self, measured_s: f64) -> Result<(), EstimateError> {
        check(measured_s)?;
        let i = self.observations;
        // A value at least as large as an older one makes the older one useless forever.
        while self.deque.back().is_some_and(|&(_, v)| v <= measured_s) {
            self.deque.pop_back();
        }
        if self
            .deque
            .front()
            .is_some_and(|&(j, _)| j + self.window as u64 <= i)
        {
            self.deque.pop_front();
        }
        self.deque.push_back((i, measured_s));
        self.observations += 1;
        Ok(())
    }

    fn internals(&self) -> Internals {
        Internals {
            center_s: self.deque.front().map(|&(_, v)| v),
            observations: self.observations,
            ..Internals::default()
        }
    }

    fn reset(&mut self) {
        self.deque.clear();
        self.observations = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn small_example() {
        let mut e = WindowMax::new(3, 0.2).unwrap();
        assert_eq!(e.bound_s(), 0.2);
        let xs = [0.05, 0.01, 0.03, 0.02, 0.02, 0.04, 0.01, 0.01, 0.01];
        let expect = [0.05, 0.05, 0.05, 0.03, 0.03, 0.04, 0.04, 0.04, 0.01];
        for (x, m) in xs.iter().zip(expect) {
            e.observe(*x).unwrap();
            assert_eq!(e.bound_s(), m);
        }
    }

    proptest! {
        /// Exactly the maximum of the last W samples, for any sequence and window.
        #[test]
        fn equals_brute_force_max(
            xs in proptest::collection::vec(0.0f64..1.0, 1..300),
            w in 1usize..40,
        ) {
            let mut e = WindowMax::new(w, 0.2).unwrap();
            for (i, x) in xs.iter().enumerate() {
                e.observe(*x).unwrap();
                let lo = (i + 1).saturating_sub(w);
                let brute = xs[lo..=i].iter().copied().fold(f64::MIN, f64::max);
                prop_assert_eq!(e.bound_s(), brute);
                prop_assert!(e.deque.len() <= w);
                prop_assert!(e.deque.capacity() == e.deque.capacity().max(w));
            }
        }
    }
}
