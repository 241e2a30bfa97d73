//! Computation-time models shared by simulation and evaluation.
//!
//! Three things live here:
//!
//! - [`parse_trace`]: reads a logged computation-time trace (seconds) in the three formats the
//!   project meets: one value per line, one comma-separated line, or whitespace/comma separated
//!   columns (pick one with `column`). `#` starts a comment.
//! - [`Synthetic`]: seeded synthetic traces (stationary Gaussian, step change, linear drift,
//!   lognormal and Pareto heavy tails, periodic bursts, bimodal load, Markov-switching
//!   throttling) for evaluating estimators on known load shapes, and [`family`]: a seeded
//!   family of such traces with randomised parameters, the estimator evaluation's test set.
//! - [`DelayModel`]: the serde enum a scenario TOML file uses to say how long each simulated guard
//!   cycle computes; [`DelayModel::sampler`] turns it into a [`DelaySampler`] whose draws are a
//!   pure function of the seed.
//!
//! Every draw is clamped to be non-negative: a computation time below zero has no meaning, and
//! the estimators downstream reject negative observations.

use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, LogNormal, Normal, Pareto};
use serde::{Deserialize, Serialize};

/// A trace could not be parsed. Line numbers are 1-based, columns 0-based.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TraceError {
    #[error("line {line}: cannot parse {token:?} as a number of seconds")]
    NotANumber { line: usize, token: String },
    #[error("line {line}: value {value} is not finite")]
    NonFinite { line: usize, value: f64 },
    #[error("line {line}: value {value} is negative (a computation time must be >= 0 s)")]
    Negative { line: usize, value: f64 },
    #[error("line {line}: column {column} requested but the line has only {found} column(s)")]
    MissingColumn {
        line: usize,
        column: usize,
        found: usize,
    },
    #[error(
        "line {line}: the trace has several lines with {found} columns each; \
         say which column holds the computation time (0-based)"
    )]
    AmbiguousColumns { line: usize, found: usize },
    #[error("line {line}: an empty field between separators")]
    EmptyField { line: usize },
    #[error("the trace holds no values")]
    Empty,
}

/// A trace whose median computation time exceeds this looks like milliseconds, s. A planning
/// cycle of a second or more is not what a delay-aware guard at tens of hertz meets.
pub const MILLISECONDS_MEDIAN_S: f64 = 1.0;

/// A warning if the values (seconds) look like they are in another unit: a median above
/// [`MILLISECONDS_MEDIAN_S`] is most likely milliseconds. `None` when they look like seconds.
pub fn unit_warning(values: &[f64]) -> Option<String> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let median = v[v.len() / 2];
    (median > MILLISECONDS_MEDIAN_S).then(|| {
        format!(
            "the trace's median computation time is {median} s; traces are in seconds: if it is in milliseconds, scale it by 0.001 (`scale = 0.001` in a scenario's [compute_delay], `trace:NAME:0.001` on the command line)"
        )
    })
}

/// Splits one (comment-stripped, non-blank) line into fields: commas if the line has any,
/// whitespace otherwise. Lines like `0.1, 0.2` split on commas and trim the spaces.
fn fields(line: &str) -> Vec<&str> {
    if line.contains(',') {
        let mut out: Vec<&str> = line.split(',').map(str::trim).collect();
        // A trailing comma ("0.1, 0.2,") is common in hand-written and logged files.
        if out.last() == Some(&"") {
            out.pop();
        }
        out
    } else {
        line.split_whitespace().collect()
    }
}

fn parse_value(token: &str, line: usize) -> Result<f64, TraceError> {
    if token.is_empty() {
        return Err(TraceError::EmptyField { line });
    }
    let value: f64 = token.parse().map_err(|_| TraceError::NotANumber {
        line,
        token: token.to_string(),
    })?;
    if !value.is_finite() {
        return Err(TraceError::NonFinite { line, value });
    }
    if value < 0.0 {
        return Err(TraceError::Negative { line, value });
    }
    Ok(value)
}

/// Parses a computation-time trace, in seconds.
///
/// Formats (after removing `#` comments and blank lines):
/// - one value per line;
/// - one line of comma-separated values (the whole trace on a line);
/// - several columns per line, separated by whitespace or commas: `column` (0-based) picks one.
///
/// With `column = None`, a file whose data lines have one field each, or a file with a single
/// data line, is unambiguous; several lines of several fields is an error asking for a column.
/// With `column = Some(k)`, field `k` of every data line is taken (a single-line file is then
/// treated as one row, not as a list of values).
pub fn parse_trace(text: &str, column: Option<usize>) -> Result<Vec<f64>, TraceError> {
    let rows: Vec<(usize, Vec<&str>)> = text
        .lines()
        .enumerate()
        .filter_map(|(i, raw)| {
            let data = raw.split('#').next().unwrap_or("").trim();
            (!data.is_empty()).then(|| (i + 1, fields(data)))
        })
        .collect();
    if rows.is_empty() {
        return Err(TraceError::Empty);
    }
    let mut values = Vec::with_capacity(rows.len().max(rows[0].1.len()));
    match column {
        Some(k) => {
            for (line, f) in &rows {
                let token = f.get(k).ok_or(TraceError::MissingColumn {
                    line: *line,
                    column: k,
                    found: f.len(),
                })?;
                values.push(parse_value(token, *line)?);
            }
        }
        None if rows.len() == 1 => {
            let (line, f) = &rows[0];
            for token in f {
                values.push(parse_value(token, *line)?);
            }
        }
        None => {
            for (line, f) in &rows {
                if f.len() != 1 {
                    return Err(TraceError::AmbiguousColumns {
                        line: *line,
                        found: f.len(),
                    });
                }
                values.push(parse_value(f[0], *line)?);
            }
        }
    }
    if values.is_empty() {
        return Err(TraceError::Empty);
    }
    Ok(values)
}

/// Traces bundled in the binary (copied from the authors' public repository; see
/// `guard/data/compute-times/PROVENANCE.md`).
pub mod builtin {
    /// Gazebo MPC cycle times: one line, 500 comma-separated values (s).
    pub const GAZEBO_MPC_TIMES: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../guard/data/compute-times/gazebo_mpc_times.txt"
    ));
    /// The authors' filter log on a Gazebo run: predicted, measured, bound, ROS time.
    pub const GAZEBO_MPC_PRED_ACTUAL_BOUND: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../guard/data/compute-times/gazebo_mpc_pred_actual_bound.csv"
    ));
    /// The authors' filter log on a CARLA run: predicted, measured, bound, time.
    pub const CARLA_MPC_WITH_COMP: &str = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../guard/data/compute-times/carla_mpc_with_comp.csv"
    ));

    /// (name, text, column holding the measured time)
    pub const ALL: &[(&str, &str, Option<usize>)] = &[
        ("gazebo_mpc_times", GAZEBO_MPC_TIMES, None),
        ("gazebo_mpc_measured", GAZEBO_MPC_PRED_ACTUAL_BOUND, Some(1)),
        ("carla_mpc_measured", CARLA_MPC_WITH_COMP, Some(1)),
    ];

    /// Names accepted by `builtin = "..."`.
    pub fn names() -> Vec<&'static str> {
        ALL.iter().map(|(n, _, _)| *n).collect()
    }

    /// The measured computation times of a bundled trace, or `None` for an unknown name.
    pub fn values(name: &str) -> Option<Vec<f64>> {
        let (_, text, column) = ALL.iter().find(|(n, _, _)| *n == name)?;
        // The bundled files are fixed at compile time and covered by tests, so a parse failure
        // here would be a build defect; still, report it as "unknown" rather than panic.
        super::parse_trace(text, *column).ok()
    }
}

/// The load shape of a synthetic trace. All times in seconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Synthetic {
    /// i.i.d. Gaussian `N(mean_s, std_s^2)`.
    Stationary { mean_s: f64, std_s: f64 },
    /// Gaussian noise whose mean jumps from `before_s` to `after_s` at sample `at`.
    Step {
        before_s: f64,
        after_s: f64,
        std_s: f64,
        at: usize,
    },
    /// Gaussian noise whose mean moves linearly from `start_s` (first sample) to `end_s` (last).
    Drift {
        start_s: f64,
        end_s: f64,
        std_s: f64,
    },
    /// Lognormal with median `median_s` and log-space standard deviation `sigma`.
    Lognormal { median_s: f64, sigma: f64 },
    /// Gaussian base load; every `period` samples a burst of `burst_len` samples at `burst_s`
    /// (each with the same noise), starting at sample `period - burst_len`.
    Bursts {
        base_s: f64,
        burst_s: f64,
        std_s: f64,
        period: usize,
        burst_len: usize,
    },
    /// Two load levels, drawn independently per sample: `high_s` with probability `p_high`,
    /// else `low_s`, plus `N(0, std_s^2)` (e.g. a planner that sometimes takes a slow path).
    Bimodal {
        low_s: f64,
        high_s: f64,
        std_s: f64,
        p_high: f64,
    },
    /// Pareto (power-law) tail: `min_s U^(-1/tail_index)`, `U` uniform on (0, 1]. The variance
    /// is finite only for `tail_index > 2`, the mean only for `tail_index > 1`.
    Pareto { min_s: f64, tail_index: f64 },
    /// A two-state Markov chain, free and throttled (CPU frequency scaling, a co-located job):
    /// free samples are `N(base_s, std_s^2)`, throttled ones `factor` times a free draw. The
    /// chain starts free and leaves a state with probability `1 / mean_len` per sample, so the
    /// sojourns are geometric with means `mean_free_len` and `mean_throttled_len` samples.
    Throttled {
        base_s: f64,
        std_s: f64,
        factor: f64,
        mean_free_len: f64,
        mean_throttled_len: f64,
    },
}

/// Error for a synthetic-trace or delay-model specification; names the offending field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error(
        "unknown synthetic shape {0:?}; expected one of stationary, step, drift, lognormal, \
         bursts, bimodal, pareto, throttled"
    )]
    UnknownShape(String),
}

fn check_nonneg(field: &'static str, v: f64) -> Result<(), SpecError> {
    if !v.is_finite() || v < 0.0 {
        return Err(SpecError::Invalid {
            field,
            reason: format!("must be finite and >= 0, got {v}"),
        });
    }
    Ok(())
}

fn check_pos(field: &'static str, v: f64) -> Result<(), SpecError> {
    if !v.is_finite() || v <= 0.0 {
        return Err(SpecError::Invalid {
            field,
            reason: format!("must be finite and > 0, got {v}"),
        });
    }
    Ok(())
}

impl Synthetic {
    /// Shape names, in the order the evaluation reports them.
    pub const SHAPES: [&'static str; 8] = [
        "stationary",
        "step",
        "drift",
        "lognormal",
        "bursts",
        "bimodal",
        "pareto",
        "throttled",
    ];

    /// A default instance of a named shape, scaled around a 20 ms planning cycle, for a trace of
    /// `len` samples (the step sits at the middle).
    pub fn default_for(shape: &str, len: usize) -> Result<Self, SpecError> {
        Ok(match shape {
            "stationary" => Synthetic::Stationary {
                mean_s: 0.020,
                std_s: 0.002,
            },
            "step" => Synthetic::Step {
                before_s: 0.020,
                after_s: 0.035,
                std_s: 0.002,
                at: len / 2,
            },
            "drift" => Synthetic::Drift {
                start_s: 0.020,
                end_s: 0.040,
                std_s: 0.002,
            },
            "lognormal" => Synthetic::Lognormal {
                median_s: 0.020,
                sigma: 0.35,
            },
            "bursts" => Synthetic::Bursts {
                base_s: 0.020,
                burst_s: 0.045,
                std_s: 0.002,
                period: 100,
                burst_len: 10,
            },
            "bimodal" => Synthetic::Bimodal {
                low_s: 0.020,
                high_s: 0.035,
                std_s: 0.002,
                p_high: 0.2,
            },
            "pareto" => Synthetic::Pareto {
                min_s: 0.015,
                tail_index: 3.0,
            },
            "throttled" => Synthetic::Throttled {
                base_s: 0.020,
                std_s: 0.002,
                factor: 1.8,
                mean_free_len: 300.0,
                mean_throttled_len: 100.0,
            },
            other => return Err(SpecError::UnknownShape(other.to_string())),
        })
    }

    /// The shape's name (`stationary`, `step`, ...).
    pub fn shape(&self) -> &'static str {
        match self {
            Synthetic::Stationary { .. } => "stationary",
            Synthetic::Step { .. } => "step",
            Synthetic::Drift { .. } => "drift",
            Synthetic::Lognormal { .. } => "lognormal",
            Synthetic::Bursts { .. } => "bursts",
            Synthetic::Bimodal { .. } => "bimodal",
            Synthetic::Pareto { .. } => "pareto",
            Synthetic::Throttled { .. } => "throttled",
        }
    }

    /// Checks every parameter; the error names the field.
    pub fn validate(&self) -> Result<(), SpecError> {
        match *self {
            Synthetic::Stationary { mean_s, std_s } => {
                check_nonneg("mean_s", mean_s)?;
                check_nonneg("std_s", std_s)
            }
            Synthetic::Step {
                before_s,
                after_s,
                std_s,
                ..
            } => {
                check_nonneg("before_s", before_s)?;
                check_nonneg("after_s", after_s)?;
                check_nonneg("std_s", std_s)
            }
            Synthetic::Drift {
                start_s,
                end_s,
                std_s,
            } => {
                check_nonneg("start_s", start_s)?;
                check_nonneg("end_s", end_s)?;
                check_nonneg("std_s", std_s)
            }
            Synthetic::Lognormal { median_s, sigma } => {
                check_pos("median_s", median_s)?;
                check_nonneg("sigma", sigma)
            }
            Synthetic::Bursts {
                base_s,
                burst_s,
                std_s,
                period,
                burst_len,
            } => {
                check_nonneg("base_s", base_s)?;
                check_nonneg("burst_s", burst_s)?;
                check_nonneg("std_s", std_s)?;
                if period == 0 {
                    return Err(SpecError::Invalid {
                        field: "period",
                        reason: "must be >= 1".into(),
                    });
                }
                if burst_len > period {
                    return Err(SpecError::Invalid {
                        field: "burst_len",
                        reason: format!("must be <= period ({period}), got {burst_len}"),
                    });
                }
                Ok(())
            }
            Synthetic::Bimodal {
                low_s,
                high_s,
                std_s,
                p_high,
            } => {
                check_nonneg("low_s", low_s)?;
                check_nonneg("high_s", high_s)?;
                check_nonneg("std_s", std_s)?;
                if !(0.0..=1.0).contains(&p_high) {
                    return Err(SpecError::Invalid {
                        field: "p_high",
                        reason: format!("must be in [0, 1], got {p_high}"),
                    });
                }
                Ok(())
            }
            Synthetic::Pareto { min_s, tail_index } => {
                check_pos("min_s", min_s)?;
                check_pos("tail_index", tail_index)
            }
            Synthetic::Throttled {
                base_s,
                std_s,
                factor,
                mean_free_len,
                mean_throttled_len,
            } => {
                check_nonneg("base_s", base_s)?;
                check_nonneg("std_s", std_s)?;
                check_nonneg("factor", factor)?;
                for (field, v) in [
                    ("mean_free_len", mean_free_len),
                    ("mean_throttled_len", mean_throttled_len),
                ] {
                    if !(v.is_finite() && v >= 1.0) {
                        return Err(SpecError::Invalid {
                            field,
                            reason: format!(
                                "a mean sojourn in samples must be finite and >= 1, got {v}"
                            ),
                        });
                    }
                }
                Ok(())
            }
        }
    }

    /// The noise-free mean load at sample `i` of `len` (for tests and plots).
    pub fn mean_at(&self, i: usize, len: usize) -> f64 {
        match *self {
            Synthetic::Stationary { mean_s, .. } => mean_s,
            Synthetic::Step {
                before_s,
                after_s,
                at,
                ..
            } => {
                if i < at {
                    before_s
                } else {
                    after_s
                }
            }
            Synthetic::Drift { start_s, end_s, .. } => {
                let frac = if len > 1 {
                    i as f64 / (len - 1) as f64
                } else {
                    0.0
                };
                start_s + (end_s - start_s) * frac
            }
            Synthetic::Lognormal { median_s, sigma } => median_s * (0.5 * sigma * sigma).exp(),
            Synthetic::Bursts {
                base_s,
                burst_s,
                period,
                burst_len,
                ..
            } => {
                if i % period >= period - burst_len {
                    burst_s
                } else {
                    base_s
                }
            }
            // The regime of the two random shapes is drawn, so this is their stationary mean.
            Synthetic::Bimodal {
                low_s,
                high_s,
                p_high,
                ..
            } => low_s + p_high * (high_s - low_s),
            Synthetic::Pareto { min_s, tail_index } => {
                if tail_index > 1.0 {
                    tail_index * min_s / (tail_index - 1.0)
                } else {
                    f64::INFINITY
                }
            }
            Synthetic::Throttled {
                base_s,
                factor,
                mean_free_len,
                mean_throttled_len,
                ..
            } => {
                let throttled = mean_throttled_len / (mean_free_len + mean_throttled_len);
                base_s * (1.0 + throttled * (factor - 1.0))
            }
        }
    }

    /// Generates `len` samples from a ChaCha8 stream seeded with `seed` (same seed, same trace).
    pub fn generate(&self, len: usize, seed: u64) -> Result<Vec<f64>, SpecError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::with_capacity(len);
        // Validation guarantees finite, non-negative std and sigma, so the constructors succeed;
        // map errors anyway instead of unwrapping.
        let bad = |field: &'static str| SpecError::Invalid {
            field,
            reason: "invalid distribution parameter".into(),
        };
        match *self {
            Synthetic::Lognormal { median_s, sigma } => {
                let d = LogNormal::new(median_s.ln(), sigma).map_err(|_| bad("sigma"))?;
                for _ in 0..len {
                    out.push(d.sample(&mut rng));
                }
            }
            Synthetic::Pareto { min_s, tail_index } => {
                let d = Pareto::new(min_s, tail_index).map_err(|_| bad("tail_index"))?;
                for _ in 0..len {
                    out.push(d.sample(&mut rng));
                }
            }
            Synthetic::Bimodal {
                low_s,
                high_s,
                std_s,
                p_high,
            } => {
                let noise = Normal::new(0.0, std_s).map_err(|_| bad("std_s"))?;
                for _ in 0..len {
                    let level = if rng.random::<f64>() < p_high {
                        high_s
                    } else {
                        low_s
                    };
                    out.push((level + noise.sample(&mut rng)).max(0.0));
                }
            }
            Synthetic::Throttled {
                base_s,
                std_s,
                factor,
                mean_free_len,
                mean_throttled_len,
            } => {
                let noise = Normal::new(0.0, std_s).map_err(|_| bad("std_s"))?;
                let mut throttled = false;
                for _ in 0..len {
                    let v = (base_s + noise.sample(&mut rng)).max(0.0);
                    out.push(if throttled { factor * v } else { v });
                    let leave = if throttled {
                        mean_throttled_len
                    } else {
                        mean_free_len
                    };
                    if rng.random::<f64>() < 1.0 / leave {
                        throttled = !throttled;
                    }
                }
            }
            Synthetic::Stationary { std_s, .. }
            | Synthetic::Step { std_s, .. }
            | Synthetic::Drift { std_s, .. }
            | Synthetic::Bursts { std_s, .. } => {
                let noise = Normal::new(0.0, std_s).map_err(|_| bad("std_s"))?;
                for i in 0..len {
                    let v = self.mean_at(i, len) + noise.sample(&mut rng);
                    out.push(v.max(0.0));
                }
            }
        }
        Ok(out)
    }
}

impl fmt::Display for Synthetic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Synthetic::Stationary { mean_s, std_s } => {
                write!(f, "stationary N({mean_s} s, ({std_s} s)^2)")
            }
            Synthetic::Step {
                before_s,
                after_s,
                std_s,
                at,
            } => write!(f, "step {before_s} s -> {after_s} s at sample {at}, std {std_s} s"),
            Synthetic::Drift {
                start_s,
                end_s,
                std_s,
            } => write!(f, "drift {start_s} s -> {end_s} s, std {std_s} s"),
            Synthetic::Lognormal { median_s, sigma } => {
                write!(f, "lognormal median {median_s} s, sigma {sigma}")
            }
            Synthetic::Bursts {
                base_s,
                burst_s,
                std_s,
                period,
                burst_len,
            } => write!(
                f,
                "bursts {base_s} s with {burst_len} of every {period} samples at {burst_s} s, std {std_s} s"
            ),
            Synthetic::Bimodal {
                low_s,
                high_s,
                std_s,
                p_high,
            } => write!(
                f,
                "bimodal {low_s} s or (p {p_high}) {high_s} s, std {std_s} s"
            ),
            Synthetic::Pareto { min_s, tail_index } => {
                write!(f, "pareto min {min_s} s, tail index {tail_index}")
            }
            Synthetic::Throttled {
                base_s,
                std_s,
                factor,
                mean_free_len,
                mean_throttled_len,
            } => write!(
                f,
                "throttled N({base_s} s, ({std_s} s)^2), x{factor} for sojourns of mean \
                 {mean_throttled_len} samples between free ones of mean {mean_free_len}"
            ),
        }
    }
}

/// The load classes of [`family`], in the order its members cycle through them.
pub const FAMILY_CLASSES: [&str; 6] = [
    "stationary",
    "drifting",
    "bursty",
    "bimodal",
    "heavy_tailed",
    "throttled",
];

/// The family [`family`] builds when none is asked for: its size and seed.
pub const DEFAULT_FAMILY_SIZE: usize = 240;
pub const DEFAULT_FAMILY_SEED: u64 = 1;

/// One trace of the evaluation family: a synthetic load with drawn parameters, its length and
/// the seed of its samples.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FamilyMember {
    /// Position in the family (0-based).
    pub index: usize,
    /// One of [`FAMILY_CLASSES`].
    pub class: &'static str,
    pub spec: Synthetic,
    pub len: usize,
    /// Seed of the sample stream ([`Synthetic::generate`]).
    pub seed: u64,
}

impl FamilyMember {
    /// `class-index`, e.g. `bursty-002`.
    pub fn name(&self) -> String {
        format!("{}-{:03}", self.class, self.index)
    }

    /// The trace's samples (s).
    pub fn generate(&self) -> Result<Vec<f64>, SpecError> {
        self.spec.generate(self.len, self.seed)
    }
}

/// SplitMix64 (Steele, Lea & Flood 2014): decorrelates the per-member seeds drawn from one
/// family seed, so member `i` does not depend on how many members are asked for.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seeded family of `count` synthetic traces for evaluating estimators: member `i` has class
/// `FAMILY_CLASSES[i % 6]` and parameters drawn from its own stream, so the first `k` members
/// of a family are the same whatever `count` is (a CI subset is a prefix).
///
/// Every member: length log-uniform in 500-5000 samples, base level log-uniform in 5-60 ms,
/// noise standard deviation 3-15 % of it. Per class:
///
/// - `stationary`: i.i.d. Gaussian;
/// - `drifting`: even members a linear drift to 0.4-2.5 times the start level, odd members a
///   step to 1.3-2 times (up or down, at 20-80 % of the trace);
/// - `bursty`: even members periodic bursts (period 20-300 samples, up to a fifth of it at
///   1.5-3 times the base), odd members random bursts (throttling at 1.5-3 times with mean
///   sojourns of 2-15 samples between free stretches of 30-300);
/// - `bimodal`: i.i.d. two-level load, the upper level 1.4-3 times the lower, with probability
///   0.05-0.5;
/// - `heavy_tailed`: even members lognormal (sigma 0.15-0.6), odd members Pareto (tail index 2.1-4);
/// - `throttled`: Markov-switching slowdown by 1.3-2.5 times, mean sojourns 50-1000 samples
///   throttled and 100-2000 free.
pub fn family(count: usize, seed: u64) -> Vec<FamilyMember> {
    (0..count).map(|i| family_member(i, seed)).collect()
}

/// Member `index` of the family of seed `seed` (see [`family`]).
pub fn family_member(index: usize, seed: u64) -> FamilyMember {
    let stream = splitmix64(splitmix64(seed) ^ index as u64);
    let mut rng = ChaCha8Rng::seed_from_u64(stream);
    let log_uniform = |rng: &mut ChaCha8Rng, lo: f64, hi: f64| -> f64 {
        (lo.ln() + rng.random::<f64>() * (hi / lo).ln()).exp()
    };
    let uniform = |rng: &mut ChaCha8Rng, lo: f64, hi: f64| -> f64 { rng.random_range(lo..hi) };
    let len = log_uniform(&mut rng, 500.0, 5000.0).round() as usize;
    let level = log_uniform(&mut rng, 0.005, 0.060);
    let std_s = level * uniform(&mut rng, 0.03, 0.15);
    let class = FAMILY_CLASSES[index % FAMILY_CLASSES.len()];
    let even = (index / FAMILY_CLASSES.len()) & 1 == 0;
    let up_or_down = |rng: &mut ChaCha8Rng, f: f64| if rng.random::<bool>() { f } else { 1.0 / f };
    let spec = match class {
        "stationary" => Synthetic::Stationary {
            mean_s: level,
            std_s,
        },
        "drifting" if even => {
            let f = log_uniform(&mut rng, 0.4, 2.5);
            Synthetic::Drift {
                start_s: level,
                end_s: level * f,
                std_s,
            }
        }
        "drifting" => {
            let f = uniform(&mut rng, 1.3, 2.0);
            let f = up_or_down(&mut rng, f);
            let at = (len as f64 * uniform(&mut rng, 0.2, 0.8)) as usize;
            Synthetic::Step {
                before_s: level,
                after_s: level * f,
                std_s,
                at,
            }
        }
        "bursty" if even => {
            let period = rng.random_range(20..=300usize);
            let burst_len = rng.random_range(1..=(period / 5).max(1));
            Synthetic::Bursts {
                base_s: level,
                burst_s: level * uniform(&mut rng, 1.5, 3.0),
                std_s,
                period,
                burst_len,
            }
        }
        "bursty" => Synthetic::Throttled {
            base_s: level,
            std_s,
            factor: uniform(&mut rng, 1.5, 3.0),
            mean_free_len: uniform(&mut rng, 30.0, 300.0),
            mean_throttled_len: uniform(&mut rng, 2.0, 15.0),
        },
        "bimodal" => Synthetic::Bimodal {
            low_s: level,
            high_s: level * uniform(&mut rng, 1.4, 3.0),
            std_s,
            p_high: uniform(&mut rng, 0.05, 0.5),
        },
        "heavy_tailed" if even => Synthetic::Lognormal {
            median_s: level,
            sigma: uniform(&mut rng, 0.15, 0.6),
        },
        "heavy_tailed" => Synthetic::Pareto {
            min_s: level,
            tail_index: uniform(&mut rng, 2.1, 4.0),
        },
        _ => Synthetic::Throttled {
            base_s: level,
            std_s,
            factor: uniform(&mut rng, 1.3, 2.5),
            mean_free_len: uniform(&mut rng, 100.0, 2000.0),
            mean_throttled_len: uniform(&mut rng, 50.0, 1000.0),
        },
    };
    FamilyMember {
        index,
        class,
        spec,
        len,
        seed: rng.random(),
    }
}

/// How long each simulated guard cycle computes. Used in scenario TOML files, e.g.
///
/// ```toml
/// [compute_delay]
/// kind = "gaussian_spikes"
/// mean_s = 0.02
/// std_s = 0.002
/// spike_prob = 0.02
/// spike_s = 0.03
/// ```
///
/// or `kind = "trace"` with `builtin = "gazebo_mpc_times"` or `path = "times.txt"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DelayModel {
    /// Every cycle takes exactly `seconds`.
    Constant { seconds: f64 },
    /// Uniform on `[min_s, max_s]`.
    Uniform { min_s: f64, max_s: f64 },
    /// `N(mean_s, std_s^2)` clamped at 0; with probability `spike_prob` a cycle takes `spike_s`
    /// longer (an extra load such as a GC pause or a scheduler preemption).
    GaussianSpikes {
        mean_s: f64,
        std_s: f64,
        spike_prob: f64,
        spike_s: f64,
    },
    /// Replays a trace, cycling when it runs out. Exactly one of `path` (read at
    /// [`DelayModel::sampler`] time; relative paths are relative to the working directory unless
    /// [`DelayModel::resolve_relative_to`] is called) and `builtin` (a bundled trace, see
    /// [`builtin::names`]) must be given. Each value is multiplied by `scale` (default 1). With
    /// `random_start = true` the seed picks where in the trace to begin.
    Trace {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        path: Option<PathBuf>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        builtin: Option<String>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        column: Option<usize>,
        #[serde(default = "one", skip_serializing_if = "is_one")]
        scale: f64,
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        random_start: bool,
    },
}

fn one() -> f64 {
    1.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

/// A delay model is invalid or its trace cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum DelayModelError {
    #[error("compute_delay.{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("compute_delay: give exactly one of `path` or `builtin` for kind = \"trace\"")]
    TraceSource,
    #[error("compute_delay.builtin: unknown trace {name:?}; known: {known}")]
    UnknownBuiltin { name: String, known: String },
    #[error("compute_delay.path: cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("compute_delay.path: {path}: {source}")]
    Trace { path: PathBuf, source: TraceError },
}

impl From<SpecError> for DelayModelError {
    fn from(e: SpecError) -> Self {
        match e {
            SpecError::Invalid { field, reason } => DelayModelError::Invalid { field, reason },
            SpecError::UnknownShape(s) => DelayModelError::Invalid {
                field: "shape",
                reason: format!("unknown shape {s:?}"),
            },
        }
    }
}

impl DelayModel {
    /// Checks every field without touching the file system.
    pub fn validate(&self) -> Result<(), DelayModelError> {
        match self {
            DelayModel::Constant { seconds } => check_nonneg("seconds", *seconds)?,
            DelayModel::Uniform { min_s, max_s } => {
                check_nonneg("min_s", *min_s)?;
                check_nonneg("max_s", *max_s)?;
                if max_s < min_s {
                    return Err(DelayModelError::Invalid {
                        field: "max_s",
                        reason: format!("must be >= min_s ({min_s}), got {max_s}"),
                    });
                }
            }
            DelayModel::GaussianSpikes {
                mean_s,
                std_s,
                spike_prob,
                spike_s,
            } => {
                check_nonneg("mean_s", *mean_s)?;
                check_nonneg("std_s", *std_s)?;
                check_nonneg("spike_s", *spike_s)?;
                if !(0.0..=1.0).contains(spike_prob) {
                    return Err(DelayModelError::Invalid {
                        field: "spike_prob",
                        reason: format!("must be in [0, 1], got {spike_prob}"),
                    });
                }
            }
            DelayModel::Trace {
                path,
                builtin,
                scale,
                ..
            } => {
                if path.is_some() == builtin.is_some() {
                    return Err(DelayModelError::TraceSource);
                }
                check_nonneg("scale", *scale)?;
                if let Some(name) = builtin {
                    if !builtin::names().contains(&name.as_str()) {
                        return Err(DelayModelError::UnknownBuiltin {
                            name: name.clone(),
                            known: builtin::names().join(", "),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Makes a relative trace `path` relative to `base_dir` (typically the scenario file's
    /// directory). Other variants are unchanged.
    pub fn resolve_relative_to(&mut self, base_dir: &Path) {
        if let DelayModel::Trace {
            path: Some(path), ..
        } = self
        {
            if path.is_relative() {
                *path = base_dir.join(&*path);
            }
        }
    }

    /// Loads the trace values of a `Trace` model (scaled); `None` for other variants.
    pub fn trace_values(&self) -> Result<Option<Vec<f64>>, DelayModelError> {
        self.validate()?;
        let DelayModel::Trace {
            path,
            builtin,
            column,
            scale,
            ..
        } = self
        else {
            return Ok(None);
        };
        let mut values = match (path, builtin) {
            (Some(path), None) => {
                let text = std::fs::read_to_string(path).map_err(|source| DelayModelError::Io {
                    path: path.clone(),
                    source,
                })?;
                parse_trace(&text, *column).map_err(|source| DelayModelError::Trace {
                    path: path.clone(),
                    source,
                })?
            }
            (None, Some(name)) => {
                let (_, text, default_col) = builtin::ALL
                    .iter()
                    .find(|(n, _, _)| n == name)
                    .ok_or_else(|| DelayModelError::UnknownBuiltin {
                        name: name.clone(),
                        known: builtin::names().join(", "),
                    })?;
                parse_trace(text, column.or(*default_col)).map_err(|source| {
                    DelayModelError::Trace {
                        path: PathBuf::from(format!("builtin:{name}")),
                        source,
                    }
                })?
            }
            _ => return Err(DelayModelError::TraceSource),
        };
        for v in &mut values {
            *v *= scale;
        }
        Ok(Some(values))
    }

    /// A sampler whose sequence of draws depends only on this model and `seed`.
    pub fn sampler(&self, seed: u64) -> Result<DelaySampler, DelayModelError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let inner = match *self {
            DelayModel::Constant { seconds } => SamplerKind::Constant(seconds),
            DelayModel::Uniform { min_s, max_s } => SamplerKind::Uniform { min_s, max_s },
            DelayModel::GaussianSpikes {
                mean_s,
                std_s,
                spike_prob,
                spike_s,
            } => SamplerKind::GaussianSpikes {
                noise: Normal::new(mean_s, std_s).map_err(|e| DelayModelError::Invalid {
                    field: "std_s",
                    reason: e.to_string(),
                })?,
                spike_prob,
                spike_s,
            },
            DelayModel::Trace { random_start, .. } => {
                let values: Arc<[f64]> = self.trace_values()?.unwrap_or_default().into();
                let next = if random_start {
                    rng.random_range(0..values.len())
                } else {
                    0
                };
                SamplerKind::Trace { values, next }
            }
        };
        Ok(DelaySampler { rng, inner })
    }
}

#[derive(Debug, Clone)]
enum SamplerKind {
    Constant(f64),
    Uniform {
        min_s: f64,
        max_s: f64,
    },
    GaussianSpikes {
        noise: Normal<f64>,
        spike_prob: f64,
        spike_s: f64,
    },
    Trace {
        values: Arc<[f64]>,
        next: usize,
    },
}

/// Draws computation times (s) from a [`DelayModel`]; deterministic for a given seed.
#[derive(Debug, Clone)]
pub struct DelaySampler {
    rng: ChaCha8Rng,
    inner: SamplerKind,
}

impl DelaySampler {
    /// The next cycle's computation time in seconds (always finite and >= 0).
    pub fn next_s(&mut self) -> f64 {
        match &mut self.inner {
            SamplerKind::Constant(s) => *s,
            SamplerKind::Uniform { min_s, max_s } => {
                if max_s > min_s {
                    self.rng.random_range(*min_s..=*max_s)
                } else {
                    *min_s
                }
            }
            SamplerKind::GaussianSpikes {
                noise,
                spike_prob,
                spike_s,
            } => {
                let base = noise.sample(&mut self.rng).max(0.0);
                // Draw the spike coin every cycle so the stream stays aligned across parameters.
                let coin: f64 = self.rng.random();
                if coin < *spike_prob {
                    base + *spike_s
                } else {
                    base
                }
            }
            SamplerKind::Trace { values, next } => {
                let v = values[*next];
                *next = (*next + 1) % values.len();
                v
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trace_in_milliseconds_gets_a_warning_and_one_in_seconds_none() {
        let ms = parse_trace("23\n25.5\n31\n", None).unwrap();
        let w = unit_warning(&ms).expect("a warning");
        assert!(w.contains("milliseconds") && w.contains("25.5"), "{w}");
        for name in builtin::names() {
            assert_eq!(
                unit_warning(&builtin::values(name).unwrap()),
                None,
                "{name}"
            );
        }
        assert_eq!(unit_warning(&[]), None);
    }

    #[test]
    fn parses_one_value_per_line_with_comments() {
        let text = "# header\n0.01\n\n0.02 # trailing\n  0.03\n";
        assert_eq!(parse_trace(text, None).unwrap(), vec![0.01, 0.02, 0.03]);
    }

    #[test]
    fn parses_one_comma_separated_line() {
        let text = "0.045, 0.041,0.043 ,\n";
        assert_eq!(parse_trace(text, None).unwrap(), vec![0.045, 0.041, 0.043]);
    }

    #[test]
    fn parses_whitespace_columns() {
        let text = "1.0 0.04 0.06 100\n2.0\t0.05  0.07 101\n";
        assert_eq!(parse_trace(text, Some(1)).unwrap(), vec![0.04, 0.05]);
        assert_eq!(parse_trace(text, Some(3)).unwrap(), vec![100.0, 101.0]);
    }

    #[test]
    fn several_columns_without_a_column_is_ambiguous() {
        let text = "0.1 0.2\n0.3 0.4\n";
        assert_eq!(
            parse_trace(text, None),
            Err(TraceError::AmbiguousColumns { line: 1, found: 2 })
        );
    }

    #[test]
    fn errors_name_the_line() {
        assert_eq!(
            parse_trace("0.1\n# c\nabc\n", None),
            Err(TraceError::NotANumber {
                line: 3,
                token: "abc".into()
            })
        );
        assert_eq!(
            parse_trace("0.1\n-0.2\n", None),
            Err(TraceError::Negative {
                line: 2,
                value: -0.2
            })
        );
        assert!(matches!(
            parse_trace("0.1\ninf\n", None),
            Err(TraceError::NonFinite { line: 2, .. })
        ));
        assert!(matches!(
            parse_trace("0.1\nNaN\n", None),
            Err(TraceError::NonFinite { line: 2, .. })
        ));
        assert_eq!(
            parse_trace("1 2 3\n4 5\n", Some(2)),
            Err(TraceError::MissingColumn {
                line: 2,
                column: 2,
                found: 2
            })
        );
        assert_eq!(
            parse_trace("0.1,,0.2\n", None),
            Err(TraceError::EmptyField { line: 1 })
        );
        assert_eq!(parse_trace("# only\n\n", None), Err(TraceError::Empty));
        assert_eq!(parse_trace("", None), Err(TraceError::Empty));
    }

    #[test]
    fn bundled_traces_parse_with_expected_lengths() {
        assert_eq!(builtin::values("gazebo_mpc_times").unwrap().len(), 500);
        assert_eq!(builtin::values("gazebo_mpc_measured").unwrap().len(), 167);
        assert_eq!(builtin::values("carla_mpc_measured").unwrap().len(), 200);
        assert!(builtin::values("nope").is_none());
        let g = builtin::values("gazebo_mpc_times").unwrap();
        let max = g.iter().cloned().fold(0.0, f64::max);
        let min = g.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!((0.0399..0.0410).contains(&min), "min {min}");
        assert!((0.070..0.072).contains(&max), "max {max}");
    }

    #[test]
    fn synthetic_is_seeded_and_has_the_stated_shape() {
        for shape in Synthetic::SHAPES {
            let s = Synthetic::default_for(shape, 2000).unwrap();
            let a = s.generate(2000, 7).unwrap();
            let b = s.generate(2000, 7).unwrap();
            let c = s.generate(2000, 8).unwrap();
            assert_eq!(a, b, "{shape}");
            assert_ne!(a, c, "{shape}");
            assert!(a.iter().all(|v| v.is_finite() && *v >= 0.0), "{shape}");
            assert_eq!(s.shape(), shape);
        }
        // Step: the means of each half are near the two levels.
        let step = Synthetic::default_for("step", 2000).unwrap();
        let v = step.generate(2000, 1).unwrap();
        let m1: f64 = v[..1000].iter().sum::<f64>() / 1000.0;
        let m2: f64 = v[1000..].iter().sum::<f64>() / 1000.0;
        assert!((m1 - 0.020).abs() < 0.0005, "{m1}");
        assert!((m2 - 0.035).abs() < 0.0005, "{m2}");
        // Lognormal: the sample median is near median_s.
        let ln = Synthetic::default_for("lognormal", 4001).unwrap();
        let mut v = ln.generate(4001, 2).unwrap();
        v.sort_by(f64::total_cmp);
        assert!((v[2000] - 0.020).abs() < 0.001, "{}", v[2000]);
        // Bursts: the last 10 of every 100 samples are at the burst level.
        let b = Synthetic::default_for("bursts", 300).unwrap();
        assert_eq!(b.mean_at(89, 300), 0.020);
        assert_eq!(b.mean_at(90, 300), 0.045);
        assert_eq!(b.mean_at(99, 300), 0.045);
        assert_eq!(b.mean_at(100, 300), 0.020);
        // Drift ends where it says.
        let d = Synthetic::default_for("drift", 11).unwrap();
        assert!((d.mean_at(10, 11) - 0.040).abs() < 1e-15);
    }

    #[test]
    fn synthetic_validation_names_the_field() {
        let bad = Synthetic::Bursts {
            base_s: 0.02,
            burst_s: 0.04,
            std_s: 0.001,
            period: 10,
            burst_len: 11,
        };
        assert!(matches!(
            bad.validate(),
            Err(SpecError::Invalid {
                field: "burst_len",
                ..
            })
        ));
        let bad = Synthetic::Stationary {
            mean_s: 0.02,
            std_s: -1.0,
        };
        assert!(matches!(
            bad.generate(3, 0),
            Err(SpecError::Invalid { field: "std_s", .. })
        ));
        assert!(Synthetic::default_for("sawtooth", 10).is_err());
    }

    fn from_toml(s: &str) -> Result<DelayModel, toml::de::Error> {
        toml::from_str(s)
    }

    #[test]
    fn delay_model_toml_round_trip_and_unknown_fields() {
        let m = from_toml("kind = \"gaussian_spikes\"\nmean_s = 0.02\nstd_s = 0.002\nspike_prob = 0.05\nspike_s = 0.03\n").unwrap();
        assert_eq!(
            m,
            DelayModel::GaussianSpikes {
                mean_s: 0.02,
                std_s: 0.002,
                spike_prob: 0.05,
                spike_s: 0.03
            }
        );
        let back: DelayModel = toml::from_str(&toml::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
        let t = from_toml("kind = \"trace\"\nbuiltin = \"gazebo_mpc_times\"\n").unwrap();
        assert!(matches!(t, DelayModel::Trace { scale, .. } if scale == 1.0));
        let err = from_toml("kind = \"constant\"\nseconds = 0.1\nsecnds = 2\n").unwrap_err();
        assert!(err.to_string().contains("secnds"), "{err}");
        let err = from_toml("kind = \"poisson\"\n").unwrap_err();
        assert!(err.to_string().contains("poisson"), "{err}");
    }

    #[test]
    fn delay_model_validation_names_the_field() {
        let e = DelayModel::Uniform {
            min_s: 0.2,
            max_s: 0.1,
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("max_s"), "{e}");
        let e = DelayModel::GaussianSpikes {
            mean_s: 0.02,
            std_s: 0.001,
            spike_prob: 1.5,
            spike_s: 0.01,
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("spike_prob"), "{e}");
        let e = DelayModel::Constant { seconds: f64::NAN }
            .validate()
            .unwrap_err();
        assert!(e.to_string().contains("seconds"), "{e}");
        let both = DelayModel::Trace {
            path: Some("x".into()),
            builtin: Some("gazebo_mpc_times".into()),
            column: None,
            scale: 1.0,
            random_start: false,
        };
        assert!(matches!(both.validate(), Err(DelayModelError::TraceSource)));
        let unknown = DelayModel::Trace {
            path: None,
            builtin: Some("nope".into()),
            column: None,
            scale: 1.0,
            random_start: false,
        };
        let e = unknown.validate().unwrap_err();
        assert!(e.to_string().contains("gazebo_mpc_times"), "{e}");
        let missing = DelayModel::Trace {
            path: Some("/nonexistent/trace.txt".into()),
            builtin: None,
            column: None,
            scale: 1.0,
            random_start: false,
        };
        assert!(matches!(
            missing.sampler(0),
            Err(DelayModelError::Io { .. })
        ));
    }

    #[test]
    fn samplers_are_deterministic_per_seed() {
        let models = [
            DelayModel::Constant { seconds: 0.03 },
            DelayModel::Uniform {
                min_s: 0.01,
                max_s: 0.05,
            },
            DelayModel::GaussianSpikes {
                mean_s: 0.02,
                std_s: 0.002,
                spike_prob: 0.1,
                spike_s: 0.03,
            },
            DelayModel::Trace {
                path: None,
                builtin: Some("carla_mpc_measured".into()),
                column: None,
                scale: 1.0,
                random_start: true,
            },
        ];
        for m in &models {
            let draw = |seed| {
                let mut s = m.sampler(seed).unwrap();
                (0..300).map(|_| s.next_s()).collect::<Vec<_>>()
            };
            let a = draw(3);
            assert_eq!(a, draw(3), "{m:?}");
            assert!(a.iter().all(|v| v.is_finite() && *v >= 0.0));
        }
        let mut u = models[1].sampler(1).unwrap();
        assert!((0..1000)
            .map(|_| u.next_s())
            .all(|v| (0.01..=0.05).contains(&v)));
    }

    #[test]
    fn trace_sampler_cycles_and_scales() {
        let m = DelayModel::Trace {
            path: None,
            builtin: Some("gazebo_mpc_times".into()),
            column: None,
            scale: 2.0,
            random_start: false,
        };
        let raw = builtin::values("gazebo_mpc_times").unwrap();
        let mut s = m.sampler(99).unwrap();
        let drawn: Vec<f64> = (0..1000).map(|_| s.next_s()).collect();
        for (i, v) in drawn.iter().enumerate() {
            assert_eq!(*v, raw[i % 500] * 2.0);
        }
    }

    #[test]
    fn trace_from_file_resolves_relative_paths() {
        let dir = std::env::temp_dir().join(format!("dg_cd_test_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("t.txt"), "0.1\n0.2\n").unwrap();
        let mut m = DelayModel::Trace {
            path: Some("t.txt".into()),
            builtin: None,
            column: None,
            scale: 1.0,
            random_start: false,
        };
        m.resolve_relative_to(&dir);
        let mut s = m.sampler(0).unwrap();
        assert_eq!([s.next_s(), s.next_s(), s.next_s()], [0.1, 0.2, 0.1]);
        std::fs::write(dir.join("bad.txt"), "0.1\nx\n").unwrap();
        let bad = DelayModel::Trace {
            path: Some(dir.join("bad.txt")),
            builtin: None,
            column: None,
            scale: 1.0,
            random_start: false,
        };
        let e = bad.sampler(0).unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    mod props {
        use super::super::*;
        use proptest::prelude::*;

        proptest! {
            /// Any non-negative finite values survive a round trip through each of the three
            /// formats (Rust's `{}` float formatting is exact).
            #[test]
            fn every_format_round_trips(
                xs in proptest::collection::vec(0.0f64..10.0, 1..50),
                col in 0usize..3,
            ) {
                let per_line: String = xs.iter().map(|v| format!("{v}\n")).collect();
                prop_assert_eq!(parse_trace(&per_line, None).unwrap(), xs.clone());
                let one_line = xs.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", ");
                prop_assert_eq!(parse_trace(&one_line, None).unwrap(), xs.clone());
                let columns: String = xs
                    .iter()
                    .map(|v| {
                        let mut row = vec!["1.5".to_string(); 3];
                        row[col] = v.to_string();
                        format!("{}  # row\n", row.join(" \t"))
                    })
                    .collect();
                prop_assert_eq!(parse_trace(&columns, Some(col)).unwrap(), xs);
            }
        }
    }
}
