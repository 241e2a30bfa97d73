//! Seeded generator of closed tracks the policy has never seen, beside [`Track::oval`]: four
//! families of corners that the bundled circuits have few of (issue 13, item 6).
//!
//! | kind | what it is made of |
//! | --- | --- |
//! | [`GeneratedKind::Sweepers`] | 4-6 fast corners of 150-350 m radius, with S-bends of 200-400 m radius (a 40-80 m straight between their halves) between some of them |
//! | [`GeneratedKind::ConstantRadius`] | 2-3 long corners of 80-200 m radius, each turning 100-200 deg |
//! | [`GeneratedKind::Hairpins`] | 3 hairpins of 15-25 m radius turning 150-180 deg, balanced by 1-2 opposite corners of 40-80 m |
//! | [`GeneratedKind::Chicanes`] | 4 corners of 40-120 m radius, and on most straights a chicane: arcs of 20-35 deg left, right, left at 20-35 m radius |
//!
//! # Construction
//!
//! A track is a sequence of straights and circular arcs (the curvature steps at each joint, as
//! on [`Track::oval`]). The arcs' signed angles sum to `2 pi` (a counter-clockwise loop), so
//! the heading closes by construction; the position closes by adjusting the straights' lengths:
//! the smallest change `delta` (least squares) with `sum_i delta_i u_i = -e`, where `u_i` is the
//! unit direction of straight `i` and `e` the gap between the end and the start. A candidate is
//! rejected, and the next one drawn from the same seeded stream, if a straight would be shorter
//! than [`MIN_STRAIGHT_M`] or the loop comes closer to itself than twice its half-width plus
//! [`CLEARANCE_M`] anywhere but along the centre line nearby. So a `(kind, seed)` always gives
//! the same track, on any platform (ChaCha8, no platform-dependent maths in the choices).

use std::f64::consts::PI;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::track::{Track, TrackError, TrackPoint};

/// The families of generated tracks (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeneratedKind {
    Sweepers,
    ConstantRadius,
    Hairpins,
    Chicanes,
}

impl GeneratedKind {
    pub const ALL: [GeneratedKind; 4] = [
        GeneratedKind::Sweepers,
        GeneratedKind::ConstantRadius,
        GeneratedKind::Hairpins,
        GeneratedKind::Chicanes,
    ];

    pub fn name(self) -> &'static str {
        match self {
            GeneratedKind::Sweepers => "sweepers",
            GeneratedKind::ConstantRadius => "constant_radius",
            GeneratedKind::Hairpins => "hairpins",
            GeneratedKind::Chicanes => "chicanes",
        }
    }

    /// Half-width of the track, m: a road course for the tight kinds, a wider circuit for the
    /// fast ones.
    pub fn half_width_m(self) -> f64 {
        match self {
            GeneratedKind::Sweepers | GeneratedKind::ConstantRadius => 6.0,
            GeneratedKind::Hairpins | GeneratedKind::Chicanes => 5.0,
        }
    }
}

impl std::fmt::Display for GeneratedKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Shortest straight a closed candidate may keep, m.
pub const MIN_STRAIGHT_M: f64 = 20.0;
/// Free space between two parts of the track beyond their bounds, m.
pub const CLEARANCE_M: f64 = 10.0;
/// Spacing of the generated centre-line points, m.
pub const GENERATED_SPACING_M: f64 = 2.0;
/// Candidates drawn before giving up.
const MAX_ATTEMPTS: usize = 2000;

#[derive(Clone, Copy, Debug)]
enum Piece {
    Straight {
        length_m: f64,
    },
    /// Signed angle: positive turns left.
    Arc {
        radius_m: f64,
        angle_rad: f64,
    },
}

impl Track {
    /// A generated closed track of `kind` (module docs), the same for the same `seed`.
    /// Counter-clockwise, starting at the beginning of its first straight at the origin,
    /// heading `+x`.
    pub fn generated(kind: GeneratedKind, seed: u64) -> Result<Track, TrackError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ kind_salt(kind));
        let w = kind.half_width_m();
        for _ in 0..MAX_ATTEMPTS {
            let pieces = draw(kind, &mut rng);
            let Some(pieces) = close(pieces) else {
                continue;
            };
            let points = trace(&pieces, w);
            if !clear_of_itself(&points, w) {
                continue;
            }
            return Track::from_points(&points);
        }
        Err(TrackError::Parameter {
            name: "seed",
            message: format!(
                "no {kind} track closed without crossing itself in {MAX_ATTEMPTS} candidates"
            ),
        })
    }
}

/// Distinct streams per kind, so that seed 1 of two kinds are unrelated draws.
fn kind_salt(kind: GeneratedKind) -> u64 {
    match kind {
        GeneratedKind::Sweepers => 0x5157_0001,
        GeneratedKind::ConstantRadius => 0x5157_0002,
        GeneratedKind::Hairpins => 0x5157_0003,
        GeneratedKind::Chicanes => 0x5157_0004,
    }
}

/// Positive shares of `total` (at least `min_share` of an equal split each).
fn split(rng: &mut ChaCha8Rng, n: usize, total: f64, min_share: f64) -> Vec<f64> {
    let raw: Vec<f64> = (0..n)
        .map(|_| min_share + rng.random_range(0.0..1.0))
        .collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|r| total * r / sum).collect()
}

fn straight(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> Piece {
    Piece::Straight {
        length_m: rng.random_range(lo..hi),
    }
}

fn arc(radius_m: f64, angle_rad: f64) -> Piece {
    Piece::Arc {
        radius_m,
        angle_rad,
    }
}

/// One candidate's pieces, before closing. Every corner is followed by a straight, so the
/// closing step has a straight in every direction the loop runs.
fn draw(kind: GeneratedKind, rng: &mut ChaCha8Rng) -> Vec<Piece> {
    let deg = PI / 180.0;
    let mut p = Vec::new();
    match kind {
        GeneratedKind::Sweepers => {
            let n = rng.random_range(4..=6);
            for a in split(rng, n, 2.0 * PI, 0.5) {
                p.push(straight(rng, 100.0, 400.0));
                p.push(arc(rng.random_range(150.0..350.0), a));
                if rng.random_bool(0.5) {
                    let r = rng.random_range(200.0..400.0);
                    let s = rng.random_range(15.0..35.0) * deg;
                    p.push(straight(rng, 60.0, 150.0));
                    p.push(arc(r, -s));
                    // A straight between the two halves: a flick from one friction-limited
                    // turn into the other at 50+ m/s with no transition at all is beyond
                    // what any car follows (the delay-free race car slides off there).
                    p.push(straight(rng, 40.0, 80.0));
                    p.push(arc(r, s));
                }
            }
        }
        GeneratedKind::ConstantRadius => {
            let n = rng.random_range(2..=3);
            for a in split(rng, n, 2.0 * PI, 1.5) {
                p.push(straight(rng, 100.0, 350.0));
                p.push(arc(rng.random_range(80.0..200.0), a));
            }
        }
        GeneratedKind::Hairpins => {
            let hairpins: Vec<f64> = (0..3)
                .map(|_| rng.random_range(150.0..180.0) * deg)
                .collect();
            let excess = hairpins.iter().sum::<f64>() - 2.0 * PI;
            let n_neg = rng.random_range(1..=2);
            let negs = split(rng, n_neg, excess, 1.0);
            let mut neg = negs.into_iter();
            for (i, h) in hairpins.iter().enumerate() {
                p.push(straight(rng, 120.0, 350.0));
                p.push(arc(rng.random_range(15.0..25.0), *h));
                if i < n_neg {
                    p.push(straight(rng, 80.0, 200.0));
                    p.push(arc(
                        rng.random_range(40.0..80.0),
                        -neg.next().unwrap_or(0.0),
                    ));
                }
            }
        }
        GeneratedKind::Chicanes => {
            for a in split(rng, 4, 2.0 * PI, 1.0) {
                p.push(straight(rng, 120.0, 300.0));
                if rng.random_bool(0.75) {
                    let r = rng.random_range(20.0..35.0);
                    let s = rng.random_range(20.0..35.0) * deg;
                    p.push(arc(r, s));
                    p.push(arc(r, -2.0 * s));
                    p.push(arc(r, s));
                    p.push(straight(rng, 60.0, 150.0));
                }
                p.push(arc(rng.random_range(40.0..120.0), a));
            }
        }
    }
    p
}

/// The end point and heading of the pieces from the origin heading `+x`.
fn end_of(pieces: &[Piece]) -> (f64, f64) {
    let (mut x, mut y, mut th) = (0.0_f64, 0.0_f64, 0.0_f64);
    for piece in pieces {
        match *piece {
            Piece::Straight { length_m } => {
                x += length_m * th.cos();
                y += length_m * th.sin();
            }
            Piece::Arc {
                radius_m,
                angle_rad,
            } => {
                // Chord of the arc: length 2 R sin(|a| / 2) at the mean heading.
                let chord = 2.0 * radius_m * (angle_rad.abs() / 2.0).sin();
                let mid = th + angle_rad / 2.0;
                x += chord * mid.cos();
                y += chord * mid.sin();
                th += angle_rad;
            }
        }
    }
    (x, y)
}

/// Closes the loop by the least-squares change of the straights' lengths (module docs);
/// `None` if a straight would become shorter than [`MIN_STRAIGHT_M`].
fn close(mut pieces: Vec<Piece>) -> Option<Vec<Piece>> {
    let (ex, ey) = end_of(&pieces);
    // Directions of the straights.
    let mut th = 0.0_f64;
    let mut dirs = Vec::new();
    for (i, piece) in pieces.iter().enumerate() {
        match *piece {
            Piece::Straight { .. } => dirs.push((i, th.cos(), th.sin())),
            Piece::Arc { angle_rad, .. } => th += angle_rad,
        }
    }
    // delta = -U^T (U U^T)^{-1} e with U = [u_1 ... u_m] (2 x m).
    let (mut a, mut b, mut c) = (0.0, 0.0, 0.0);
    for &(_, ux, uy) in &dirs {
        a += ux * ux;
        b += ux * uy;
        c += uy * uy;
    }
    let det = a * c - b * b;
    if det.abs() < 1e-9 {
        return None;
    }
    let lx = (c * ex - b * ey) / det;
    let ly = (-b * ex + a * ey) / det;
    for &(i, ux, uy) in &dirs {
        if let Piece::Straight { length_m } = &mut pieces[i] {
            *length_m -= ux * lx + uy * ly;
            if *length_m < MIN_STRAIGHT_M {
                return None;
            }
        }
    }
    Some(pieces)
}

/// Centre-line points about [`GENERATED_SPACING_M`] apart.
fn trace(pieces: &[Piece], half_width_m: f64) -> Vec<TrackPoint> {
    let (mut x, mut y, mut th) = (0.0_f64, 0.0_f64, 0.0_f64);
    let mut points = Vec::new();
    let mut push = |x_m: f64, y_m: f64| {
        points.push(TrackPoint {
            x_m,
            y_m,
            w_right_m: half_width_m,
            w_left_m: half_width_m,
        })
    };
    for piece in pieces {
        match *piece {
            Piece::Straight { length_m } => {
                let n = (length_m / GENERATED_SPACING_M).ceil().max(1.0) as usize;
                for i in 0..n {
                    let s = length_m * i as f64 / n as f64;
                    push(x + s * th.cos(), y + s * th.sin());
                }
                x += length_m * th.cos();
                y += length_m * th.sin();
            }
            Piece::Arc {
                radius_m,
                angle_rad,
            } => {
                let side = angle_rad.signum();
                // Centre of the arc, left of the heading for a left turn.
                let (cx, cy) = (
                    x - side * radius_m * th.sin(),
                    y + side * radius_m * th.cos(),
                );
                let n = (radius_m * angle_rad.abs() / GENERATED_SPACING_M)
                    .ceil()
                    .max(2.0) as usize;
                for i in 0..n {
                    let t = th + angle_rad * i as f64 / n as f64;
                    push(
                        cx + side * radius_m * t.sin(),
                        cy - side * radius_m * t.cos(),
                    );
                }
                th += angle_rad;
                x = cx + side * radius_m * th.sin();
                y = cy - side * radius_m * th.cos();
            }
        }
    }
    points
}

/// No two points farther apart along the loop than a few track widths are closer in the plane
/// than the two half-widths plus [`CLEARANCE_M`].
fn clear_of_itself(points: &[TrackPoint], half_width_m: f64) -> bool {
    let gap = 2.0 * half_width_m + CLEARANCE_M;
    // Along the loop, points within this arc length of each other are neighbours, not
    // another part of the track (a 15 m hairpin's legs are 30 m apart across, 47 m along).
    let neighbours_m = 3.0 * gap;
    let n = points.len();
    let step = 2; // every 4 m is enough at 2 m spacing
    let k_near = (neighbours_m / GENERATED_SPACING_M).ceil() as usize;
    for i in (0..n).step_by(step) {
        for j in ((i + k_near)..n).step_by(step) {
            if n - j + i < k_near {
                break;
            }
            let (dx, dy) = (points[i].x_m - points[j].x_m, points[i].y_m - points[j].y_m);
            if dx * dx + dy * dy < gap * gap {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_gives_closed_simple_loops_the_same_for_a_seed() {
        for kind in GeneratedKind::ALL {
            for seed in 0..5 {
                let t = Track::generated(kind, seed).unwrap();
                // Net turning of a simple closed loop: 2 pi.
                assert!(
                    (t.total_turn_rad() - 2.0 * PI).abs() < 1e-6,
                    "{kind} {seed}: {}",
                    t.total_turn_rad()
                );
                // The gap between the last and the first point is one spacing.
                let p = t.points();
                let (a, b) = (p[p.len() - 1], p[0]);
                let d = ((a.x_m - b.x_m).powi(2) + (a.y_m - b.y_m).powi(2)).sqrt();
                assert!(d < 1.5 * GENERATED_SPACING_M, "{kind} {seed}: gap {d}");
                assert_eq!(
                    p,
                    Track::generated(kind, seed).unwrap().points(),
                    "{kind} {seed}"
                );
            }
        }
    }

    #[test]
    fn kinds_have_their_corners() {
        // The tightest and the widest corner of each kind, from the track's own curvature.
        for (kind, r_min, r_max) in [
            (GeneratedKind::Sweepers, 140.0, f64::INFINITY),
            (GeneratedKind::ConstantRadius, 75.0, f64::INFINITY),
            (GeneratedKind::Hairpins, 13.0, 30.0),
            (GeneratedKind::Chicanes, 18.0, 40.0),
        ] {
            for seed in 0..3 {
                let t = Track::generated(kind, seed)
                    .unwrap()
                    .with_curvature_half_window_m(3.0)
                    .unwrap();
                let n = (t.length_m() / 2.0) as usize;
                let k_max = (0..n)
                    .map(|i| t.curvature_at(i as f64 * 2.0).abs())
                    .fold(0.0, f64::max);
                let r = 1.0 / k_max;
                assert!(
                    r >= r_min && r <= r_max,
                    "{kind} {seed}: tightest radius {r}"
                );
            }
        }
    }

    #[test]
    fn seeds_give_different_tracks() {
        let a = Track::generated(GeneratedKind::Hairpins, 1).unwrap();
        let b = Track::generated(GeneratedKind::Hairpins, 2).unwrap();
        assert_ne!(a.length_m(), b.length_m());
    }
}
