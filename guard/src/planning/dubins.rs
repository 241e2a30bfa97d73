//! Shortest forward paths of bounded curvature between two poses (Dubins 1957), the analytic
//! expansion and the non-holonomic heuristic of the hybrid A* planner.
//!
//! The six words `LSL, RSR, LSR, RSL, RLR, LRL` in the normalised form of Shkel and Lumelsky
//! (2001), "Classification of the Dubins set": with `d = D/ρ`, the chord angle
//! `φ = atan2(Δy, Δx)`, `α = θ₀ − φ`, `β = θ₁ − φ`, each word's three segment lengths (in
//! radii) have a closed form. A word that does not exist for the pose pair is skipped; every
//! candidate is integrated and kept only if it ends at the goal (a guard against a wrong
//! branch of `atan2` / `acos`, tested by proptest).

use std::f64::consts::{PI, TAU};

use crate::world::geometry::Pose2;

/// A turn direction or straight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seg {
    Left,
    Straight,
    Right,
}

/// A Dubins path: three segments of the given lengths (metres) at turn radius `radius_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DubinsPath {
    pub start: Pose2,
    pub radius_m: f64,
    pub word: [Seg; 3],
    pub lengths_m: [f64; 3],
}

/// `a` in `[0, 2π)`, with values within rounding of `2π` taken as 0 (a segment of length
/// `2π − 1e-16` is a zero segment, not a full loop).
fn m2pi(a: f64) -> f64 {
    let r = a.rem_euclid(TAU);
    if r > TAU - 1e-9 {
        0.0
    } else {
        r
    }
}

/// Advance `p` by `len_m` along segment `s` of radius `r`.
pub fn advance(p: &Pose2, s: Seg, r: f64, len_m: f64) -> Pose2 {
    match s {
        Seg::Straight => Pose2::new(
            p.x_m + len_m * p.yaw_rad.cos(),
            p.y_m + len_m * p.yaw_rad.sin(),
            p.yaw_rad,
        ),
        Seg::Left | Seg::Right => {
            let sign = if s == Seg::Left { 1.0 } else { -1.0 };
            let dth = sign * len_m / r;
            // Chord of the arc: length 2r sin(|dth|/2) at the mean heading.
            let chord = 2.0 * r * (dth.abs() / 2.0).sin();
            let mid = p.yaw_rad + dth / 2.0;
            Pose2::new(
                p.x_m + chord * mid.cos(),
                p.y_m + chord * mid.sin(),
                p.yaw_rad + dth,
            )
        }
    }
}

impl DubinsPath {
    pub fn length_m(&self) -> f64 {
        self.lengths_m.iter().sum()
    }

    /// The pose after `s_m` along the path (clamped to its length).
    pub fn pose_at(&self, s_m: f64) -> Pose2 {
        let mut left = s_m.clamp(0.0, self.length_m());
        let mut p = self.start;
        for (seg, len) in self.word.iter().zip(self.lengths_m) {
            let l = left.min(len);
            p = advance(&p, *seg, self.radius_m, l);
            left -= l;
            if left <= 0.0 {
                break;
            }
        }
        p
    }

    /// Poses every `step_m` from start to end (both included).
    pub fn sample(&self, step_m: f64) -> Vec<Pose2> {
        let n = (self.length_m() / step_m).ceil().max(1.0) as usize;
        (0..=n)
            .map(|k| self.pose_at((k as f64 * step_m).min(self.length_m())))
            .collect()
    }
}

/// Segment lengths in radii `(t, p, q)` of one word, if it exists.
fn word_lengths(word: [Seg; 3], a: f64, b: f64, d: f64) -> Option<(f64, f64, f64)> {
    use Seg::*;
    let (sa, ca, sb, cb) = (a.sin(), a.cos(), b.sin(), b.cos());
    let cab = (a - b).cos();
    match word {
        [Left, Straight, Left] => {
            let p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sa - sb);
            if p2 < 0.0 {
                return None;
            }
            let tmp = (cb - ca).atan2(d + sa - sb);
            Some((m2pi(-a + tmp), p2.sqrt(), m2pi(b - tmp)))
        }
        [Right, Straight, Right] => {
            let p2 = 2.0 + d * d - 2.0 * cab + 2.0 * d * (sb - sa);
            if p2 < 0.0 {
                return None;
            }
            let tmp = (ca - cb).atan2(d - sa + sb);
            Some((m2pi(a - tmp), p2.sqrt(), m2pi(-b + tmp)))
        }
        [Left, Straight, Right] => {
            let p2 = -2.0 + d * d + 2.0 * cab + 2.0 * d * (sa + sb);
            if p2 < 0.0 {
                return None;
            }
            let p = p2.sqrt();
            let tmp = (-ca - cb).atan2(d + sa + sb) - (-2.0f64).atan2(p);
            Some((m2pi(-a + tmp), p, m2pi(-m2pi(b) + tmp)))
        }
        [Right, Straight, Left] => {
            let p2 = d * d - 2.0 + 2.0 * cab - 2.0 * d * (sa + sb);
            if p2 < 0.0 {
                return None;
            }
            let p = p2.sqrt();
            let tmp = (ca + cb).atan2(d - sa - sb) - 2.0f64.atan2(p);
            Some((m2pi(a - tmp), p, m2pi(b - tmp)))
        }
        [Right, Left, Right] => {
            let tmp = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sa - sb)) / 8.0;
            if tmp.abs() > 1.0 {
                return None;
            }
            let p = m2pi(TAU - tmp.acos());
            let t = m2pi(a - (ca - cb).atan2(d - sa + sb) + p / 2.0);
            Some((t, p, m2pi(a - b - t + p)))
        }
        [Left, Right, Left] => {
            let tmp = (6.0 - d * d + 2.0 * cab + 2.0 * d * (sb - sa)) / 8.0;
            if tmp.abs() > 1.0 {
                return None;
            }
            let p = m2pi(TAU - tmp.acos());
            let t = m2pi(-a - (ca - cb).atan2(d + sa - sb) + p / 2.0);
            Some((t, p, m2pi(m2pi(b) - a - t + p)))
        }
        _ => None,
    }
}

const WORDS: [[Seg; 3]; 6] = {
    use Seg::*;
    [
        [Left, Straight, Left],
        [Right, Straight, Right],
        [Left, Straight, Right],
        [Right, Straight, Left],
        [Right, Left, Right],
        [Left, Right, Left],
    ]
};

fn pose_error(a: &Pose2, b: &Pose2) -> f64 {
    let dyaw = (a.yaw_rad - b.yaw_rad + PI).rem_euclid(TAU) - PI;
    (a.x_m - b.x_m).hypot(a.y_m - b.y_m) + dyaw.abs()
}

/// Every existing word's path from `start` to `goal` at radius `radius_m`, shortest first.
pub fn all_paths(start: &Pose2, goal: &Pose2, radius_m: f64) -> Vec<DubinsPath> {
    let (dx, dy) = (goal.x_m - start.x_m, goal.y_m - start.y_m);
    let d = dx.hypot(dy) / radius_m;
    let phi = if d > 0.0 { dy.atan2(dx) } else { 0.0 };
    let a = m2pi(start.yaw_rad - phi);
    let b = m2pi(goal.yaw_rad - phi);
    let mut out: Vec<DubinsPath> = WORDS
        .iter()
        .filter_map(|w| {
            let (mut t, p, mut q) = word_lengths(*w, a, b, d)?;
            if w[0] == w[2] && w[1] == Seg::Straight && p < 1e-9 {
                // The two arcs are one circle and the split between them is `atan2(0, 0)`
                // (rounding): only the total turn is determined.
                t = m2pi(t + q);
                q = 0.0;
            }
            let path = DubinsPath {
                start: *start,
                radius_m,
                word: *w,
                lengths_m: [t * radius_m, p * radius_m, q * radius_m],
            };
            (pose_error(&path.pose_at(path.length_m()), goal) < 1e-6 * (1.0 + radius_m))
                .then_some(path)
        })
        .collect();
    out.sort_by(|x, y| x.length_m().total_cmp(&y.length_m()));
    out
}

/// The shortest Dubins path (one always exists for a positive radius).
pub fn shortest(start: &Pose2, goal: &Pose2, radius_m: f64) -> Option<DubinsPath> {
    all_paths(start, goal, radius_m).into_iter().next()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn closed_forms() {
        let s = Pose2::new(1.0, 2.0, 0.3);
        // Straight ahead: the straight line.
        let g = advance(&s, Seg::Straight, 1.0, 7.5);
        let p = shortest(&s, &g, 2.0).unwrap();
        assert!((p.length_m() - 7.5).abs() < 1e-9);
        // A left U-turn onto the parallel line 2ρ to the left: half a circle, πρ.
        let r = 3.0;
        let g = Pose2::new(
            s.x_m - 2.0 * r * s.yaw_rad.sin(),
            s.y_m + 2.0 * r * s.yaw_rad.cos(),
            s.yaw_rad + PI,
        );
        let p = shortest(&s, &g, r).unwrap();
        assert!((p.length_m() - PI * r).abs() < 1e-9, "{p:?}");
        // A quarter circle to the right.
        let g = advance(&s, Seg::Right, r, r * PI / 2.0);
        let p = shortest(&s, &g, r).unwrap();
        assert!((p.length_m() - r * PI / 2.0).abs() < 1e-9, "{p:?}");
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            rng_seed: proptest::test_runner::RngSeed::Fixed(0xd0b1),
            cases: 256,
            ..ProptestConfig::default()
        })]
        /// The shortest path ends at the goal, is no longer than any other word, at least the
        /// Euclidean distance, and (LSL and RSR always exist at distance > 4ρ) found.
        #[test]
        fn shortest_reaches_the_goal(
            gx in -20.0..20.0f64, gy in -20.0..20.0f64,
            th0 in -PI..PI, th1 in -PI..PI, r in 0.5..6.0f64,
        ) {
            let s = Pose2::new(0.0, 0.0, th0);
            let g = Pose2::new(gx, gy, th1);
            let all = all_paths(&s, &g, r);
            if gx.hypot(gy) > 4.0 * r {
                prop_assert!(all.len() >= 4);
            }
            prop_assume!(!all.is_empty());
            let p = all[0];
            prop_assert!(pose_error(&p.pose_at(p.length_m()), &g) < 1e-5);
            prop_assert!(p.length_m() >= gx.hypot(gy) - 1e-9);
            // Sampled: consecutive poses 0.1 m apart in arc length are at most 0.1 m apart.
            let pts = p.sample(0.1);
            for w in pts.windows(2) {
                prop_assert!((w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m) <= 0.1 + 1e-9);
            }
        }
    }
}
