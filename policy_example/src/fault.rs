//! Fault injection for the policy server, so the guard's watchdog can be tested against a real
//! process that misbehaves in the ways real policies do.
//!
//! | option | effect from time `T` on (seconds since the server started) |
//! | --- | --- |
//! | extra latency | every answer is delayed by a draw from a distribution (from the start) |
//! | crash | the process exits at once with [`CRASH_EXIT_CODE`], without cleaning up |
//! | hang | the process stays alive and keeps its service, but answers nothing more |
//! | NaN | answers carry `NaN` steering and acceleration with status `Ok` |
//! | out of range | answers carry [`OUT_OF_RANGE_STEERING_RAD`] and [`OUT_OF_RANGE_ACCEL_MPS2`] with status `Ok` |
//!
//! When several are due, the most severe wins: crash, then hang, then NaN, then out of range.
//! Time is passed in by the caller (the server's own clock); the latency draws come from a
//! seeded generator, so a run's sequence of extra latencies is reproducible.

use plant::compute_delay::{DelayModel, DelayModelError, DelaySampler};

use ipc_schema::PolicyAction;

/// Exit status of an injected crash.
pub const CRASH_EXIT_CODE: i32 = 70;
/// Steering of an out-of-range answer (signed like the true answer), rad: beyond any vehicle's
/// steering limit and beyond pi/2.
pub const OUT_OF_RANGE_STEERING_RAD: f64 = 3.0;
/// Acceleration of an out-of-range answer, m/s^2: ten times what any preset can do.
pub const OUT_OF_RANGE_ACCEL_MPS2: f64 = 100.0;

/// Which faults to inject and when.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultConfig {
    pub extra_latency: Option<DelayModel>,
    pub latency_seed: u64,
    pub crash_after_s: Option<f64>,
    pub hang_after_s: Option<f64>,
    pub nan_after_s: Option<f64>,
    pub out_of_range_after_s: Option<f64>,
}

/// What the server should do now.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultMode {
    Normal,
    NanOutput,
    OutOfRange,
    Hang,
    Crash,
}

#[derive(Debug, thiserror::Error)]
pub enum FaultError {
    #[error("fault option {option}: {message}")]
    Option {
        option: &'static str,
        message: String,
    },
    #[error("fault option --extra-latency: {0}")]
    Latency(#[from] DelayModelError),
}

/// Decides, query by query, what the server does.
#[derive(Debug)]
pub struct FaultInjector {
    cfg: FaultConfig,
    latency: Option<DelaySampler>,
    warnings: Vec<String>,
}

/// A warning when a latency model's trace looks like milliseconds (a median above
/// [`plant::compute_delay::MILLISECONDS_MEDIAN_S`]): every answer would wait that many
/// *seconds*. The same check as `guard sim`'s on a scenario's `[compute_delay]`.
pub fn latency_unit_warning(model: &DelayModel) -> Result<Option<String>, DelayModelError> {
    Ok(model
        .trace_values()?
        .and_then(|v| plant::compute_delay::unit_warning(&v)))
}

impl FaultInjector {
    pub fn new(cfg: FaultConfig) -> Result<Self, FaultError> {
        for (option, v) in [
            ("--crash-after", cfg.crash_after_s),
            ("--hang-after", cfg.hang_after_s),
            ("--nan-after", cfg.nan_after_s),
            ("--out-of-range-after", cfg.out_of_range_after_s),
        ] {
            if let Some(t) = v {
                if !(t.is_finite() && t >= 0.0) {
                    return Err(FaultError::Option {
                        option,
                        message: format!("{t} must be a finite number of seconds >= 0"),
                    });
                }
            }
        }
        let latency = cfg
            .extra_latency
            .as_ref()
            .map(|m| m.sampler(cfg.latency_seed))
            .transpose()?;
        let warnings = match &cfg.extra_latency {
            Some(m) => latency_unit_warning(m)?
                .map(|w| format!("--extra-latency: {w}"))
                .into_iter()
                .collect(),
            None => Vec::new(),
        };
        Ok(Self {
            cfg,
            latency,
            warnings,
        })
    }

    /// Likely mistakes in the configuration that are not errors (a trace in milliseconds),
    /// for the server to log at start-up.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    pub fn config(&self) -> &FaultConfig {
        &self.cfg
    }

    /// The mode at `elapsed_s` since the server started.
    pub fn mode_at(&self, elapsed_s: f64) -> FaultMode {
        let due = |t: Option<f64>| t.is_some_and(|t| elapsed_s >= t);
        if due(self.cfg.crash_after_s) {
            FaultMode::Crash
        } else if due(self.cfg.hang_after_s) {
            FaultMode::Hang
        } else if due(self.cfg.nan_after_s) {
            FaultMode::NanOutput
        } else if due(self.cfg.out_of_range_after_s) {
            FaultMode::OutOfRange
        } else {
            FaultMode::Normal
        }
    }

    /// The extra latency of the next answer, s (0 without the option).
    pub fn next_extra_latency_s(&mut self) -> f64 {
        self.latency.as_mut().map_or(0.0, DelaySampler::next_s)
    }

    /// The answer as the fault mode makes it.
    pub fn corrupt(mode: FaultMode, mut action: PolicyAction) -> PolicyAction {
        match mode {
            FaultMode::NanOutput => {
                action.steering_rad = f64::NAN;
                action.accel_mps2 = f64::NAN;
                action.status = ipc_schema::PolicyStatus::Ok as u32;
            }
            FaultMode::OutOfRange => {
                let sign = if action.steering_rad < 0.0 { -1.0 } else { 1.0 };
                action.steering_rad = sign * OUT_OF_RANGE_STEERING_RAD;
                action.accel_mps2 = OUT_OF_RANGE_ACCEL_MPS2;
                action.status = ipc_schema::PolicyStatus::Ok as u32;
            }
            FaultMode::Normal | FaultMode::Hang | FaultMode::Crash => {}
        }
        action
    }
}

/// Parses the compact command-line form of a latency distribution into the plant's
/// computation-time model (seconds):
///
/// - `constant:S`
/// - `uniform:MIN:MAX`
/// - `gaussian:MEAN:STD` or `gaussian:MEAN:STD:SPIKE_PROB:SPIKE_S` (clamped at 0)
/// - `trace:NAME_OR_PATH` or `trace:NAME_OR_PATH:SCALE` (a bundled trace such as
///   `gazebo_mpc_times`, or a file; replayed cyclically)
pub fn parse_latency(spec: &str) -> Result<DelayModel, FaultError> {
    let err = |message: String| FaultError::Option {
        option: "--extra-latency",
        message,
    };
    let parts: Vec<&str> = spec.split(':').collect();
    let num = |i: usize| -> Result<f64, FaultError> {
        let p = parts
            .get(i)
            .ok_or_else(|| err(format!("{spec:?}: missing value {}", i)))?;
        p.parse::<f64>()
            .map_err(|_| err(format!("{spec:?}: {p:?} is not a number")))
    };
    let arity = |n: &[usize]| -> Result<(), FaultError> {
        if n.contains(&(parts.len() - 1)) {
            Ok(())
        } else {
            Err(err(format!(
                "{spec:?}: {} takes {} value(s), found {}",
                parts[0],
                n.iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(" or "),
                parts.len() - 1
            )))
        }
    };
    let model = match parts[0] {
        "constant" => {
            arity(&[1])?;
            DelayModel::Constant { seconds: num(1)? }
        }
        "uniform" => {
            arity(&[2])?;
            DelayModel::Uniform {
                min_s: num(1)?,
                max_s: num(2)?,
            }
        }
        "gaussian" => {
            arity(&[2, 4])?;
            let (spike_prob, spike_s) = if parts.len() == 5 {
                (num(3)?, num(4)?)
            } else {
                (0.0, 0.0)
            };
            DelayModel::GaussianSpikes {
                mean_s: num(1)?,
                std_s: num(2)?,
                spike_prob,
                spike_s,
            }
        }
        "trace" => {
            arity(&[1, 2])?;
            let source = parts[1].to_string();
            let scale = if parts.len() == 3 { num(2)? } else { 1.0 };
            let is_builtin = plant::compute_delay::builtin::names().contains(&source.as_str());
            DelayModel::Trace {
                path: (!is_builtin).then(|| source.clone().into()),
                builtin: is_builtin.then_some(source),
                column: None,
                scale,
                random_start: false,
            }
        }
        other => {
            return Err(err(format!(
            "{spec:?}: unknown distribution {other:?} (use constant, uniform, gaussian or trace)"
        )))
        }
    };
    model.validate()?;
    Ok(model)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A latency trace in milliseconds is served as seconds unless scaled: the injector says
    /// so (issue 9, item 8); one in seconds, or scaled, gets no warning.
    #[test]
    fn a_latency_trace_in_milliseconds_gets_a_warning() {
        let dir = std::env::temp_dir().join(format!("dg-fault-ms-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let ms = dir.join("ms.txt");
        std::fs::write(&ms, "25.5\n30.1\n27.0\n").unwrap();
        let s = dir.join("s.txt");
        std::fs::write(&s, "0.0255\n0.0301\n0.027\n").unwrap();
        let injector = |spec: String| {
            FaultInjector::new(FaultConfig {
                extra_latency: Some(parse_latency(&spec).unwrap()),
                ..FaultConfig::default()
            })
            .unwrap()
        };
        let w = injector(format!("trace:{}", ms.display()));
        assert_eq!(w.warnings().len(), 1, "{:?}", w.warnings());
        assert!(
            w.warnings()[0].contains("--extra-latency") && w.warnings()[0].contains("milliseconds"),
            "{:?}",
            w.warnings()
        );
        assert!(injector(format!("trace:{}", s.display()))
            .warnings()
            .is_empty());
        assert!(injector(format!("trace:{}:0.001", ms.display()))
            .warnings()
            .is_empty());
        assert!(injector("constant:0.01".into()).warnings().is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn modes_follow_their_times_and_severity() {
        let f = FaultInjector::new(FaultConfig {
            out_of_range_after_s: Some(1.0),
            nan_after_s: Some(2.0),
            hang_after_s: Some(3.0),
            crash_after_s: Some(4.0),
            ..Default::default()
        })
        .unwrap();
        assert_eq!(f.mode_at(0.5), FaultMode::Normal);
        assert_eq!(f.mode_at(1.0), FaultMode::OutOfRange);
        assert_eq!(f.mode_at(2.5), FaultMode::NanOutput);
        assert_eq!(f.mode_at(3.5), FaultMode::Hang);
        assert_eq!(f.mode_at(100.0), FaultMode::Crash);
        assert_eq!(
            FaultInjector::new(FaultConfig::default())
                .unwrap()
                .mode_at(1e9),
            FaultMode::Normal
        );
    }

    #[test]
    fn corrupted_answers() {
        let a = PolicyAction {
            query_id: 3,
            steering_rad: -0.1,
            accel_mps2: 1.0,
            status: 0,
            _pad: 0,
        };
        let n = FaultInjector::corrupt(FaultMode::NanOutput, a);
        assert!(n.steering_rad.is_nan() && n.accel_mps2.is_nan() && n.query_id == 3);
        let o = FaultInjector::corrupt(FaultMode::OutOfRange, a);
        assert_eq!(o.steering_rad, -OUT_OF_RANGE_STEERING_RAD);
        assert_eq!(o.accel_mps2, OUT_OF_RANGE_ACCEL_MPS2);
        assert_eq!(FaultInjector::corrupt(FaultMode::Normal, a), a);
    }

    #[test]
    fn latency_specs_parse_and_draws_are_seeded() {
        assert_eq!(
            parse_latency("uniform:0.001:0.003").unwrap(),
            DelayModel::Uniform {
                min_s: 0.001,
                max_s: 0.003
            }
        );
        assert!(matches!(
            parse_latency("gaussian:0.002:0.0005:0.1:0.01").unwrap(),
            DelayModel::GaussianSpikes { .. }
        ));
        assert!(matches!(
            parse_latency("trace:gazebo_mpc_times:0.5").unwrap(),
            DelayModel::Trace { builtin: Some(_), scale, .. } if scale == 0.5
        ));
        let draws = |seed| {
            let mut f = FaultInjector::new(FaultConfig {
                extra_latency: Some(parse_latency("uniform:0.001:0.003").unwrap()),
                latency_seed: seed,
                ..Default::default()
            })
            .unwrap();
            (0..50)
                .map(|_| f.next_extra_latency_s())
                .collect::<Vec<_>>()
        };
        assert_eq!(draws(1), draws(1));
        assert_ne!(draws(1), draws(2));
        assert!(draws(1).iter().all(|&d| (0.001..=0.003).contains(&d)));
    }

    #[test]
    fn bad_options_are_named() {
        for (spec, needle) in [
            ("uniform:0.003:0.001", "max_s"),
            ("uniform:0.001", "takes 2"),
            ("poisson:3", "unknown distribution"),
            ("constant:abc", "not a number"),
            ("constant:-1", "seconds"),
        ] {
            let e = parse_latency(spec).unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
        let e = FaultInjector::new(FaultConfig {
            hang_after_s: Some(f64::NAN),
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("--hang-after"), "{e}");
    }
}
