//! Training in the delay-free kinematic world: imitation of the pure-pursuit expert
//! ([`crate::expert`]) on sampled states, then DAgger rounds on the states the net itself visits
//! ([`crate::delay_free`]), with Adam. Seeded and single-threaded: the same configuration gives
//! the same weights bit for bit on the same machine.
//!
//! # Data
//!
//! - Sampled states: on every training track, uniform arc length, lateral offset uniform within
//!   a fraction of the local half-width, heading offset uniform, speed a random fraction of the
//!   speed reference there (and a share uniform from standstill to the cap). Each sample is
//!   also added mirrored (`dy -> -dy, dtheta -> -dtheta, delta -> -delta`, an exact symmetry of
//!   the expert), so left and right turns are learnt alike whatever the tracks' direction.
//! - DAgger (Ross et al., 2011): each round drives the current net delay-free from random
//!   starts on every training track, labels the visited states with the expert, adds them
//!   (mirrored too) to the data set, and trains on the union. This puts the states the net's
//!   own errors lead to into the data, so it learns to recover from them.
//!
//! # Loss
//!
//! The squared steering error weighted by the lateral acceleration it causes:
//! `w (delta - delta*)^2` with `sqrt(w) = max(v, v_floor)^2 C_r / L` (small-angle
//! `a_lat = v^2 tan(delta) C_r / L`, Eq. 1). An unweighted loss would spend the net's capacity
//! on the large steering angles of slow hairpins and leave the small angles of fast corners,
//! where a milliradian matters, imprecise. Losses are reported as the root mean square of that,
//! an RMS lateral-acceleration error in m/s^2.

use plant::kinematic::{KinematicParams, KinematicState};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::course::Course;
use crate::delay_free::{drive, start_state, DriveConfig};
use crate::expert::pure_pursuit_steering_rad;
use crate::mlp::{Features, Mlp, INPUTS, PARAMETER_COUNT};
use crate::policy::{act_with, PolicyConfig};
use crate::track_gen::TrackSpec;
use crate::weights::WeightsFile;

/// How states are drawn around a track.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplingConfig {
    /// Lateral offset uniform in `+-` this fraction of the local half-width.
    pub lateral_fraction_of_half_width: f64,
    /// Heading offset uniform in `+-` this, rad.
    pub heading_offset_max_rad: f64,
    /// Speed uniform in `[min, max]` times the speed reference at the sampled point.
    pub speed_scale_min: f64,
    pub speed_scale_max: f64,
    /// Share of samples whose speed is instead uniform in `[0, target_speed_mps]`.
    pub uniform_speed_fraction: f64,
}

/// Everything a training run depends on; stored in the weights file it produces.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub name: String,
    pub seed: u64,
    pub train_tracks: Vec<TrackSpec>,
    /// Tracks held out from training; the validation loss is measured on states there.
    pub validation_tracks: Vec<TrackSpec>,
    pub policy: PolicyConfig,
    /// The kinematic model of the delay-free world (expert and DAgger rollouts).
    pub vehicle: KinematicParams,
    pub sampling: SamplingConfig,
    pub samples_per_track: usize,
    pub validation_samples_per_track: usize,
    /// Epochs on the sampled states before the first DAgger round.
    pub epochs: usize,
    pub dagger_rounds: usize,
    /// Epochs after each DAgger round.
    pub dagger_epochs: usize,
    pub dagger_rollouts_per_track: usize,
    /// Length of one DAgger rollout, s.
    pub dagger_rollout_s: f64,
    /// Control and integration period of the rollouts, s.
    pub dagger_dt_s: f64,
    /// Keep every n-th visited state.
    pub dagger_record_every: usize,
    pub batch_size: usize,
    /// Adam step size at the start; it follows a cosine down to `final_learning_rate`.
    pub learning_rate: f64,
    pub final_learning_rate: f64,
    /// `v_floor` of the loss weight, m/s.
    pub loss_speed_floor_mps: f64,
}

/// Losses after training (RMS lateral-acceleration error, m/s^2, see module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSummary {
    pub train_loss_rms_mps2: f64,
    pub validation_loss_rms_mps2: f64,
    pub train_samples: usize,
    pub validation_samples: usize,
    pub epochs: usize,
    pub rounds: Vec<RoundSummary>,
}

/// One imitation phase (round 0) or DAgger round.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoundSummary {
    pub round: usize,
    pub train_samples: usize,
    /// Rollouts of the net before this round's data was added (none in round 0).
    pub rollout_max_abs_lateral_error_m: Option<f64>,
    pub rollout_departures: usize,
    pub train_loss_rms_mps2: f64,
    pub validation_loss_rms_mps2: f64,
}

/// Progress, for a progress bar.
#[derive(Clone, Debug, PartialEq)]
pub enum TrainEvent {
    Start {
        total_epochs: usize,
        train_samples: usize,
        validation_samples: usize,
    },
    Epoch {
        epoch: usize,
        round: usize,
        train_loss_rms_mps2: f64,
        validation_loss_rms_mps2: f64,
    },
    Dagger {
        round: usize,
        new_samples: usize,
        total_samples: usize,
        max_abs_lateral_error_m: f64,
        departures: usize,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("invalid training configuration: {field}: {message}")]
    Config { field: String, message: String },
    #[error("training track {spec}: {source}")]
    Track {
        spec: String,
        #[source]
        source: plant::track::TrackError,
    },
}

impl TrainConfig {
    /// The committed primary net's configuration (`weights/mlp.json`).
    pub fn primary() -> Self {
        Self {
            name: "mlp".into(),
            seed: 20_240_604,
            train_tracks: vec![
                TrackSpec::Builtin("berlin_2018".into()),
                TrackSpec::Builtin("modena_2019".into()),
                TrackSpec::Builtin("handling_track".into()),
                TrackSpec::Builtin("rounded_rectangle".into()),
                TrackSpec::Generated {
                    seed: 1,
                    mean_radius_m: 120.0,
                    half_width_m: 6.0,
                },
                TrackSpec::Generated {
                    seed: 2,
                    mean_radius_m: 400.0,
                    half_width_m: 6.0,
                },
            ],
            validation_tracks: vec![
                TrackSpec::Generated {
                    seed: 1001,
                    mean_radius_m: 200.0,
                    half_width_m: 6.0,
                },
                TrackSpec::Generated {
                    seed: 1002,
                    mean_radius_m: 60.0,
                    half_width_m: 5.0,
                },
            ],
            policy: PolicyConfig::default(),
            vehicle: KinematicParams::default(),
            sampling: SamplingConfig {
                lateral_fraction_of_half_width: 0.8,
                heading_offset_max_rad: 0.25,
                speed_scale_min: 0.6,
                speed_scale_max: 1.15,
                uniform_speed_fraction: 0.15,
            },
            samples_per_track: 20_000,
            validation_samples_per_track: 5_000,
            epochs: 60,
            dagger_rounds: 4,
            dagger_epochs: 30,
            dagger_rollouts_per_track: 8,
            dagger_rollout_s: 30.0,
            dagger_dt_s: 0.01,
            dagger_record_every: 5,
            batch_size: 128,
            learning_rate: 3e-3,
            final_learning_rate: 1e-4,
            loss_speed_floor_mps: 10.0,
        }
    }

    /// The second committed net (`weights/mlp_smooth.json`): twice the look-ahead time
    /// (`3 m + 0.3 s * v`), so gentler steering that tolerates more delay, and another seed.
    pub fn smooth() -> Self {
        let mut c = Self::primary();
        c.name = "mlp_smooth".into();
        c.seed = 7_777;
        c.policy.lookahead_base_m = 3.0;
        c.policy.lookahead_time_s = 0.3;
        c
    }

    /// A reduced budget of `self` (tests, CI): same data distribution, far fewer samples and
    /// epochs.
    pub fn quick(mut self) -> Self {
        self.name = format!("{}_quick", self.name);
        self.samples_per_track = 1000;
        self.validation_samples_per_track = 300;
        self.epochs = 8;
        self.dagger_rounds = 1;
        self.dagger_epochs = 4;
        self.dagger_rollouts_per_track = 1;
        self.dagger_rollout_s = 5.0;
        self
    }

    pub fn validate(&self) -> Result<(), TrainError> {
        let err = |field: &str, message: String| TrainError::Config {
            field: field.to_string(),
            message,
        };
        self.policy
            .validate()
            .map_err(|e| err("policy", e.to_string()))?;
        if self.train_tracks.is_empty() {
            return Err(err("train_tracks", "at least one track is needed".into()));
        }
        let counts = [
            ("samples_per_track", self.samples_per_track),
            ("batch_size", self.batch_size),
            ("dagger_record_every", self.dagger_record_every),
        ];
        for (field, v) in counts {
            if v == 0 {
                return Err(err(field, "must be at least 1".into()));
            }
        }
        let positive = [
            ("learning_rate", self.learning_rate),
            ("final_learning_rate", self.final_learning_rate),
            ("dagger_dt_s", self.dagger_dt_s),
            ("loss_speed_floor_mps", self.loss_speed_floor_mps),
            ("vehicle.wheelbase_m", self.vehicle.wheelbase_m),
            ("vehicle.c_r", self.vehicle.c_r),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(field, format!("{v} must be a finite number > 0")));
            }
        }
        if !(self.dagger_rollout_s.is_finite() && self.dagger_rollout_s >= 0.0) {
            return Err(err("dagger_rollout_s", "must be finite and >= 0".into()));
        }
        let s = &self.sampling;
        let fractions = [
            (
                "sampling.lateral_fraction_of_half_width",
                s.lateral_fraction_of_half_width,
            ),
            ("sampling.uniform_speed_fraction", s.uniform_speed_fraction),
        ];
        for (field, v) in fractions {
            if !(0.0..=1.0).contains(&v) {
                return Err(err(field, format!("{v} must be in [0, 1]")));
            }
        }
        if !(s.heading_offset_max_rad.is_finite() && s.heading_offset_max_rad >= 0.0) {
            return Err(err(
                "sampling.heading_offset_max_rad",
                "must be finite and >= 0".into(),
            ));
        }
        if !(s.speed_scale_min.is_finite()
            && s.speed_scale_min >= 0.0
            && s.speed_scale_max.is_finite()
            && s.speed_scale_max >= s.speed_scale_min)
        {
            return Err(err(
                "sampling.speed_scale_min",
                format!(
                    "need 0 <= speed_scale_min ({}) <= speed_scale_max ({})",
                    s.speed_scale_min, s.speed_scale_max
                ),
            ));
        }
        Ok(())
    }
}

/// One labelled state.
#[derive(Clone, Copy, Debug)]
struct Sample {
    features: Features,
    speed_mps: f64,
    target_rad: f64,
}

/// Trains a net; `progress` sees every epoch and round.
pub fn train(
    cfg: &TrainConfig,
    mut progress: impl FnMut(&TrainEvent),
) -> Result<WeightsFile, TrainError> {
    cfg.validate()?;
    let build = |specs: &[TrackSpec]| -> Result<Vec<Course>, TrainError> {
        specs
            .iter()
            .map(|spec| {
                spec.build()
                    .map(|t| Course::new(t, cfg.policy.clone()))
                    .map_err(|source| TrainError::Track {
                        spec: spec.to_string(),
                        source,
                    })
            })
            .collect()
    };
    let train_courses = build(&cfg.train_tracks)?;
    let validation_courses = build(&cfg.validation_tracks)?;

    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut data = Vec::new();
    for course in &train_courses {
        sample_states(cfg, course, cfg.samples_per_track, &mut rng, &mut data);
    }
    let mut validation = Vec::new();
    for course in &validation_courses {
        sample_states(
            cfg,
            course,
            cfg.validation_samples_per_track,
            &mut rng,
            &mut validation,
        );
    }

    let total_epochs = cfg.epochs + cfg.dagger_rounds * cfg.dagger_epochs;
    progress(&TrainEvent::Start {
        total_epochs,
        train_samples: data.len(),
        validation_samples: validation.len(),
    });

    let d_max =
        cfg.policy.lookahead_base_m + cfg.policy.lookahead_time_s * cfg.policy.target_speed_mps;
    let input_scale = [1.0 / d_max, 2.0 / d_max, 1.0];
    let mut trainer = Trainer::new(cfg, input_scale, &mut rng);
    let mut rounds = Vec::new();

    trainer.epochs(
        cfg,
        cfg.epochs,
        0,
        &mut data,
        &validation,
        &mut rng,
        &mut progress,
    );
    rounds.push(RoundSummary {
        round: 0,
        train_samples: data.len(),
        rollout_max_abs_lateral_error_m: None,
        rollout_departures: 0,
        train_loss_rms_mps2: trainer.loss_rms(cfg, &data),
        validation_loss_rms_mps2: trainer.loss_rms(cfg, &validation),
    });

    for round in 1..=cfg.dagger_rounds {
        let before = data.len();
        let mut max_err: f64 = 0.0;
        let mut departures = 0;
        let drive_cfg = DriveConfig {
            vehicle: cfg.vehicle,
            dt_s: cfg.dagger_dt_s,
            laps: f64::INFINITY,
            max_time_s: cfg.dagger_rollout_s,
        };
        for course in &train_courses {
            for _ in 0..cfg.dagger_rollouts_per_track {
                let start = random_start(cfg, course, 0.5, &mut rng);
                let mlp = &trainer.mlp;
                let mut visited = Vec::new();
                let mut until_record = 0usize;
                let report = drive(
                    course,
                    |s| act_with(mlp, course, s),
                    start,
                    &drive_cfg,
                    |s| {
                        if until_record == 0 {
                            visited.push((s.x_m, s.y_m, s.yaw_rad, s.speed_mps));
                            until_record = cfg.dagger_record_every;
                        }
                        until_record -= 1;
                    },
                );
                max_err = max_err.max(report.max_abs_lateral_error_m);
                departures += usize::from(report.departure.is_some());
                for (x, y, yaw, v) in visited {
                    push_labelled(cfg, course, x, y, yaw, v, &mut data);
                }
            }
        }
        progress(&TrainEvent::Dagger {
            round,
            new_samples: data.len() - before,
            total_samples: data.len(),
            max_abs_lateral_error_m: max_err,
            departures,
        });
        trainer.epochs(
            cfg,
            cfg.dagger_epochs,
            round,
            &mut data,
            &validation,
            &mut rng,
            &mut progress,
        );
        rounds.push(RoundSummary {
            round,
            train_samples: data.len(),
            rollout_max_abs_lateral_error_m: Some(max_err),
            rollout_departures: departures,
            train_loss_rms_mps2: trainer.loss_rms(cfg, &data),
            validation_loss_rms_mps2: trainer.loss_rms(cfg, &validation),
        });
    }

    let last = rounds.last().cloned();
    let summary = TrainSummary {
        train_loss_rms_mps2: last.as_ref().map_or(f64::NAN, |r| r.train_loss_rms_mps2),
        validation_loss_rms_mps2: last.map_or(f64::NAN, |r| r.validation_loss_rms_mps2),
        train_samples: data.len(),
        validation_samples: validation.len(),
        epochs: total_epochs,
        rounds,
    };
    Ok(WeightsFile {
        name: cfg.name.clone(),
        mlp: trainer.mlp,
        policy: cfg.policy.clone(),
        training: Some(cfg.clone()),
        result: Some(summary),
    })
}

/// A random pose near the track; `spread` scales the sampling offsets.
fn random_start(
    cfg: &TrainConfig,
    course: &Course,
    spread: f64,
    rng: &mut ChaCha8Rng,
) -> KinematicState {
    let track = course.track();
    let s = rng.random_range(0.0..track.length_m());
    let (w_left, w_right) = track.half_widths_at(s);
    let f = cfg.sampling.lateral_fraction_of_half_width * spread;
    let lateral = rng.random_range(-f * w_right..=f * w_left);
    let h = cfg.sampling.heading_offset_max_rad * spread;
    let heading = rng.random_range(-h..=h);
    let (v_ref, _) = course.speed_ref(s);
    let v = v_ref * rng.random_range(0.8..=1.0);
    start_state(course, s, lateral, heading, v)
}

fn sample_states(
    cfg: &TrainConfig,
    course: &Course,
    n: usize,
    rng: &mut ChaCha8Rng,
    out: &mut Vec<Sample>,
) {
    let sm = &cfg.sampling;
    for _ in 0..n {
        let mut k = random_start(cfg, course, 1.0, rng);
        k.v_mps = if rng.random_bool(sm.uniform_speed_fraction) {
            rng.random_range(0.0..=cfg.policy.target_speed_mps)
        } else {
            let s = course.track().project(k.x_m, k.y_m, k.yaw_rad).s_m;
            course.speed_ref(s).0 * rng.random_range(sm.speed_scale_min..=sm.speed_scale_max)
        };
        push_labelled(cfg, course, k.x_m, k.y_m, k.yaw_rad, k.v_mps, out);
    }
}

/// Labels a pose with the expert and adds it and its mirror image.
fn push_labelled(
    cfg: &TrainConfig,
    course: &Course,
    x_m: f64,
    y_m: f64,
    yaw_rad: f64,
    speed_mps: f64,
    out: &mut Vec<Sample>,
) {
    let obs = course.observe(x_m, y_m, yaw_rad, speed_mps);
    if !obs.features.iter().all(|v| v.is_finite()) {
        return;
    }
    let target_rad =
        pure_pursuit_steering_rad(&obs.features, &cfg.vehicle, cfg.policy.steering_limit_rad);
    let f = obs.features;
    out.push(Sample {
        features: f,
        speed_mps,
        target_rad,
    });
    out.push(Sample {
        features: Features::new(f[0], -f[1], -f[2]),
        speed_mps,
        target_rad: -target_rad,
    });
}

/// The net and its Adam state.
struct Trainer {
    mlp: Mlp,
    input_scale: [f64; INPUTS],
    params: [f64; PARAMETER_COUNT],
    m: [f64; PARAMETER_COUNT],
    v: [f64; PARAMETER_COUNT],
    step: u64,
    epoch: usize,
}

const ADAM_BETA1: f64 = 0.9;
const ADAM_BETA2: f64 = 0.999;
const ADAM_EPSILON: f64 = 1e-8;

impl Trainer {
    /// Glorot-uniform weights, zero biases.
    fn new(cfg: &TrainConfig, input_scale: [f64; INPUTS], rng: &mut ChaCha8Rng) -> Self {
        use crate::mlp::{HIDDEN_1, HIDDEN_2, HIDDEN_3};
        let _ = cfg;
        let mut params = [0.0; PARAMETER_COUNT];
        let mut k = 0;
        for (fan_in, fan_out) in [
            (INPUTS, HIDDEN_1),
            (HIDDEN_1, HIDDEN_2),
            (HIDDEN_2, HIDDEN_3),
            (HIDDEN_3, 1),
        ] {
            let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
            for _ in 0..fan_in * fan_out {
                params[k] = rng.random_range(-limit..limit);
                k += 1;
            }
            k += fan_out; // biases stay zero
        }
        Self {
            mlp: Mlp::from_parameters(input_scale, &params),
            input_scale,
            params,
            m: [0.0; PARAMETER_COUNT],
            v: [0.0; PARAMETER_COUNT],
            step: 0,
            epoch: 0,
        }
    }

    /// `sqrt(w)` of the loss (module docs).
    fn weight_sqrt(cfg: &TrainConfig, speed_mps: f64) -> f64 {
        let v = speed_mps.max(cfg.loss_speed_floor_mps);
        v * v * cfg.vehicle.c_r / cfg.vehicle.wheelbase_m
    }

    fn loss_rms(&self, cfg: &TrainConfig, data: &[Sample]) -> f64 {
        if data.is_empty() {
            return f64::NAN;
        }
        let lim = cfg.policy.steering_limit_rad;
        let sum: f64 = data
            .iter()
            .map(|s| {
                let e = (lim * self.mlp.forward(&s.features) - s.target_rad)
                    * Self::weight_sqrt(cfg, s.speed_mps);
                e * e
            })
            .sum();
        (sum / data.len() as f64).sqrt()
    }

    #[allow(clippy::too_many_arguments)]
    fn epochs(
        &mut self,
        cfg: &TrainConfig,
        n: usize,
        round: usize,
        data: &mut [Sample],
        validation: &[Sample],
        rng: &mut ChaCha8Rng,
        progress: &mut impl FnMut(&TrainEvent),
    ) {
        let total = (cfg.epochs + cfg.dagger_rounds * cfg.dagger_epochs).max(1);
        let lim = cfg.policy.steering_limit_rad;
        for _ in 0..n {
            // Cosine schedule over the whole run.
            let frac = self.epoch as f64 / total as f64;
            let lr = cfg.final_learning_rate
                + 0.5
                    * (cfg.learning_rate - cfg.final_learning_rate)
                    * (1.0 + (std::f64::consts::PI * frac).cos());
            data.shuffle(rng);
            let mut sum = 0.0;
            for batch in data.chunks(cfg.batch_size) {
                let mut grad = [0.0; PARAMETER_COUNT];
                let scale = 1.0 / batch.len() as f64;
                for s in batch {
                    let t = self.mlp.trace(&s.features);
                    let w = Self::weight_sqrt(cfg, s.speed_mps);
                    let e = (lim * t.out - s.target_rad) * w;
                    sum += e * e;
                    // d(e^2)/d(out) = 2 e w lim.
                    self.mlp
                        .accumulate_gradient(&t, 2.0 * e * w * lim * scale, &mut grad);
                }
                self.adam_step(&grad, lr);
            }
            self.epoch += 1;
            progress(&TrainEvent::Epoch {
                epoch: self.epoch,
                round,
                train_loss_rms_mps2: (sum / data.len().max(1) as f64).sqrt(),
                validation_loss_rms_mps2: self.loss_rms(cfg, validation),
            });
        }
    }

    fn adam_step(&mut self, grad: &[f64; PARAMETER_COUNT], lr: f64) {
        self.step += 1;
        let c1 = 1.0 - ADAM_BETA1.powi(self.step.min(i32::MAX as u64) as i32);
        let c2 = 1.0 - ADAM_BETA2.powi(self.step.min(i32::MAX as u64) as i32);
        for (((p, m), v), g) in self
            .params
            .iter_mut()
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
            .zip(grad.iter())
        {
            *m = ADAM_BETA1 * *m + (1.0 - ADAM_BETA1) * g;
            *v = ADAM_BETA2 * *v + (1.0 - ADAM_BETA2) * g * g;
            let m_hat = *m / c1;
            let v_hat = *v / c2;
            *p -= lr * m_hat / (v_hat.sqrt() + ADAM_EPSILON);
        }
        self.mlp = Mlp::from_parameters(self.input_scale, &self.params);
    }
}
