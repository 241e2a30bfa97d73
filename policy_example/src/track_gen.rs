//! Seeded random closed tracks, for training diversity and for testing the policy on tracks
//! that no training run has seen.
//!
//! A track is the polar curve `r(phi) = R (1 + sum_k a_k cos(k phi + p_k))`, `k = 2..=5`, with
//! `sum |a_k| <= 0.35`: `r > 0` everywhere, so the curve is star-shaped around the origin and
//! never crosses itself. The amplitudes fall as `1/k^2` so the curvature stays moderate
//! (`|kappa - 1/R| <~ sum a_k k^2 / R`); half the tracks run clockwise.

use std::f64::consts::PI;

use plant::track::{Track, TrackError, TrackPoint};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Where a track comes from, in configuration files.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum TrackSpec {
    /// A track bundled in `plant/tracks/`.
    Builtin(String),
    /// [`generated_track`] with these arguments.
    Generated {
        seed: u64,
        mean_radius_m: f64,
        half_width_m: f64,
    },
}

impl TrackSpec {
    pub fn build(&self) -> Result<Track, TrackError> {
        match self {
            TrackSpec::Builtin(name) => Track::builtin(name),
            TrackSpec::Generated {
                seed,
                mean_radius_m,
                half_width_m,
            } => generated_track(*seed, *mean_radius_m, *half_width_m),
        }
    }
}

impl std::fmt::Display for TrackSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TrackSpec::Builtin(name) => write!(f, "{name}"),
            TrackSpec::Generated {
                seed,
                mean_radius_m,
                half_width_m,
            } => write!(
                f,
                "generated(seed {seed}, R {mean_radius_m} m, w {half_width_m} m)"
            ),
        }
    }
}

/// A random star-shaped loop (module docs) with points about 2 m apart.
pub fn generated_track(
    seed: u64,
    mean_radius_m: f64,
    half_width_m: f64,
) -> Result<Track, TrackError> {
    if !(mean_radius_m.is_finite() && mean_radius_m > 0.0) {
        return Err(TrackError::Parameter {
            name: "mean_radius_m",
            message: format!("{mean_radius_m} must be a finite number > 0"),
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut harmonics = [(0.0, 0.0, 0.0); 4];
    let mut total = 0.0;
    for (i, h) in harmonics.iter_mut().enumerate() {
        let k = (i + 2) as f64;
        let a = rng.random_range(0.0..0.6) / (k * k);
        total += a;
        *h = (k, a, rng.random_range(0.0..2.0 * PI));
    }
    let scale = if total > 0.35 { 0.35 / total } else { 1.0 };
    let clockwise = rng.random_bool(0.5);
    let n = ((2.0 * PI * mean_radius_m / 2.0).ceil() as usize).clamp(64, 20_000);
    let mut points: Vec<TrackPoint> = (0..n)
        .map(|i| {
            let phi = 2.0 * PI * i as f64 / n as f64;
            let r = mean_radius_m
                * (1.0
                    + harmonics
                        .iter()
                        .map(|&(k, a, p)| scale * a * (k * phi + p).cos())
                        .sum::<f64>());
            TrackPoint {
                x_m: r * phi.cos(),
                y_m: r * phi.sin(),
                w_right_m: half_width_m,
                w_left_m: half_width_m,
            }
        })
        .collect();
    if clockwise {
        points.reverse();
    }
    Track::from_points(&points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_tracks_are_closed_simple_loops() {
        for seed in 0..20 {
            let t = generated_track(seed, 150.0, 6.0).unwrap();
            // Net turning of a simple closed loop is +-2 pi.
            assert!(
                (t.total_turn_rad().abs() - 2.0 * PI).abs() < 1e-6,
                "{seed}: {}",
                t.total_turn_rad()
            );
            assert!(t.length_m() > 2.0 * PI * 150.0 * 0.6);
        }
        assert_eq!(
            generated_track(3, 100.0, 5.0).unwrap().points(),
            generated_track(3, 100.0, 5.0).unwrap().points()
        );
    }

    #[test]
    fn bad_radius_is_an_error() {
        assert!(generated_track(1, -3.0, 5.0).is_err());
        assert!(generated_track(1, f64::NAN, 5.0).is_err());
    }
}
