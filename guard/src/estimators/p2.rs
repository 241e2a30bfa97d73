//! P-square streaming quantile (Jain & Chlamtac 1985, "The P² algorithm for dynamic calculation
//! of quantiles and histograms without storing observations", CACM 28(10)).
//!
//! Five markers track the minimum, the `p/2`, `p`, `(1+p)/2` quantiles and the maximum; each new
//! sample moves marker positions by one and adjusts heights with a piecewise-parabolic (P²)
//! formula, falling back to linear interpolation when the parabola would leave the bracket.
//! The bound is the middle marker. With fewer than five samples it is the exact nearest-rank
//! `p`-quantile of those seen (for high `p`, their maximum).

use super::{check, check_prior, param_err, DelayEstimator, EstimateError, Internals};

/// Streaming `p`-quantile of everything seen so far.
#[derive(Debug, Clone)]
pub struct P2Quantile {
    pub(crate) name: String,
    p: f64,
    prior_bound_s: f64,
    /// Marker heights.
    q: [f64; 5],
    /// Actual marker positions (1-based counts).
    n: [f64; 5],
    /// Desired marker positions.
    n_desired: [f64; 5],
    /// Increments of the desired positions per sample.
    dn: [f64; 5],
    observations: u64,
}

impl P2Quantile {
    /// Tracks quantile `p` in (0, 1).
    pub fn new(p: f64, prior_bound_s: f64) -> Result<Self, EstimateError> {
        if !(p > 0.0 && p < 1.0) {
            return Err(param_err("quantile", format!("must be in (0, 1), got {p}")));
        }
        Ok(P2Quantile {
            name: format!("p2:{p}"),
            p,
            prior_bound_s: check_prior(prior_bound_s)?,
            q: [0.0; 5],
            n: [1.0, 2.0, 3.0, 4.0, 5.0],
            n_desired: [1.0, 1.0 + 2.0 * p, 1.0 + 4.0 * p, 3.0 + 2.0 * p, 5.0],
            dn: [0.0, p / 2.0, p, (1.0 + p) / 2.0, 1.0],
            observations: 0,
        })
    }

    /// The current quantile estimate; `None` before the first sample.
    pub fn quantile_s(&self) -> Option<f64> {
        match self.observations {
            0 => None,
            k @ 1..=4 => {
                // Nearest rank among the first k samples (kept sorted in q[..k]).
                let k = k as usize;
                let rank = ((self.p * k as f64).ceil() as usize).clamp(1, k);
                Some(self.q[rank - 1])
            }
            _ => Some(self.q[2]),
        }
    }

    /// Marker heights (for tests and telemetry).
    pub fn markers(&self) -> [f64; 5] {
        self.q
    }

    fn parabolic(&self, i: usize, d: f64) -> f64 {
        let (q, n) = (&self.q, &self.n);
        q[i] + d / (n[i + 1] - n[i - 1])
            * ((n[i] - n[i - 1] + d) * (q[i + 1] - q[i]) / (n[i + 1] - n[i])
                + (n[i + 1] - n[i] - d) * (q[i] - q[i - 1]) / (n[i] - n[i - 1]))
    }

    fn linear(&self, i: usize, d: f64) -> f64 {
        let j = if d > 0.0 { i + 1 } else { i - 1 };
        self.q[i] + d * (self.q[j] - self.q[i]) / (self.n[j] - self.n[i])
    }
}

impl DelayEstimator for P2Quantile {
    fn name(&self) -> &str {
        &self.name
    }

    fn bound_s(&self) -> f64 {
        self.quantile_s().unwrap_or(self.prior_bound_s)
    }

    fn observe(&mut self, x: f64) -> Result<(), EstimateError> {
        check(x)?;
        if self.observations < 5 {
            // Insertion into the sorted prefix: these become the initial markers.
            let k = self.observations as usize;
            self.q[k] = x;
            let mut j = k;
            while j > 0 && self.q[j - 1] > self.q[j] {
                self.q.swap(j - 1, j);
                j -= 1;
            }
            self.observations += 1;
            return Ok(());
        }
        // Find the cell k with q[k] <= x < q[k+1], extending the extremes.
        let k = if x < self.q[0] {
            self.q[0] = x;
            0
        } else if x >= self.q[4] {
            self.q[4] = x;
            3
        } else {
            (0..4).find(|&i| x < self.q[i + 1]).unwrap_or(3)
        };
        for i in (k + 1)..5 {
            self.n[i] += 1.0;
        }
        for i in 0..5 {
            self.n_desired[i] += self.dn[i];
        }
        for i in 1..4 {
            let d = self.n_desired[i] - self.n[i];
            if (d >= 1.0 && self.n[i + 1] - self.n[i] > 1.0)
                || (d <= -1.0 && self.n[i - 1] - self.n[i] < -1.0)
            {
                let d = d.signum();
                let qp = self.parabolic(i, d);
                self.q[i] = if self.q[i - 1] < qp && qp < self.q[i + 1] {
                    qp
                } else {
                    self.linear(i, d)
                };
                self.n[i] += d;
            }
        }
        self.observations += 1;
        Ok(())
    }

    fn internals(&self) -> Internals {
        Internals {
            center_s: self.quantile_s(),
            observations: self.observations,
            ..Internals::default()
        }
    }

    fn reset(&mut self) {
        let fresh = P2Quantile::new(self.p, self.prior_bound_s);
        if let Ok(mut fresh) = fresh {
            fresh.name = std::mem::take(&mut self.name);
            *self = fresh;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The worked example of Jain & Chlamtac (1985), Table I: p = 0.5 on 20 observations; the
    /// final marker heights are 0.02, 0.493895, 4.44063, 17.2039, 38.62 at positions
    /// 1, 6, 10, 16, 20 (the paper prints them to two decimals).
    #[test]
    fn reproduces_the_papers_worked_example() {
        let xs = [
            0.02, 0.15, 0.74, 3.39, 0.83, 22.37, 10.15, 15.43, 38.62, 15.92, 34.60, 10.28, 1.47,
            0.40, 0.05, 11.39, 0.27, 0.42, 0.09, 11.37,
        ];
        let mut e = P2Quantile::new(0.5, 0.2).unwrap();
        for x in xs {
            e.observe(x).unwrap();
        }
        let expect = [0.02, 0.493895, 4.44063, 17.2039, 38.62];
        for (got, want) in e.markers().iter().zip(expect) {
            assert!((got - want).abs() < 1e-4, "{:?} vs {expect:?}", e.markers());
        }
        assert_eq!(e.n, [1.0, 6.0, 10.0, 16.0, 20.0]);
        assert!((e.bound_s() - 4.44063).abs() < 1e-4);
    }

    #[test]
    fn fewer_than_five_samples_use_the_exact_nearest_rank() {
        let mut e = P2Quantile::new(0.5, 0.2).unwrap();
        assert_eq!(e.bound_s(), 0.2);
        for (x, q) in [(0.3, 0.3), (0.1, 0.1), (0.2, 0.2), (0.4, 0.2)] {
            e.observe(x).unwrap();
            assert_eq!(e.bound_s(), q);
        }
        let mut hi = P2Quantile::new(0.99, 0.2).unwrap();
        for x in [0.3, 0.1, 0.2] {
            hi.observe(x).unwrap();
        }
        assert_eq!(hi.bound_s(), 0.3);
    }

    #[test]
    fn converges_to_the_uniform_quantile() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for p in [0.5, 0.9, 0.99] {
            let mut e = P2Quantile::new(p, 0.2).unwrap();
            for _ in 0..100_000 {
                e.observe(rng.random::<f64>()).unwrap();
            }
            assert!((e.bound_s() - p).abs() < 0.005, "p {p}: {}", e.bound_s());
        }
    }

    #[test]
    fn rejects_bad_quantiles() {
        for p in [0.0, 1.0, -0.5, f64::NAN] {
            assert!(P2Quantile::new(p, 0.2).is_err());
        }
    }
}
