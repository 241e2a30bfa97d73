//! Scenario files (TOML): track, vehicle, initial state, delays, noise, run length.
//!
//! Every table rejects unknown fields; range errors name the field. The format, field by
//! field, is in `plant/README.md`, and `plant/scenarios/` has a documented example per
//! scenario. The optional `[policy]` and `[guard]` tables are kept as raw TOML for those
//! crates to parse strictly themselves.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::compute_delay::{DelayModel, DelayModelError};
use crate::events::EventConfig;
pub use crate::sim::MAX_T_A_S;
use crate::sim::{InitialState, Plant, PlantConfig, SensorNoise, SimError, MAX_DYNAMIC_SUBSTEP_S};

pub use crate::ranges::{MAX_DURATION_S, MAX_LAPS, MAX_SPEED_MPS};
use crate::track::{Track, TrackError};
use crate::track_gen::GeneratedKind;
use crate::vehicle::{ModelKind, Pacejka, VehicleError, VehicleParams};

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("scenario {origin}: {source}")]
    Parse {
        origin: String,
        source: Box<toml::de::Error>,
    },
    #[error("scenario field `{field}`: {reason}")]
    Invalid { field: String, reason: String },
    #[error("scenario field `track`: {0}")]
    Track(#[from] TrackError),
    #[error("scenario: {0}")]
    Delay(#[from] DelayModelError),
    #[error("scenario field `vehicle.{}`: {}", .0.field, .0.reason)]
    Vehicle(#[from] VehicleError),
    #[error("scenario: {0}")]
    Sim(#[from] SimError),
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

/// `[track]`: exactly one of `builtin`, `path`, `oval` and `generated`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackSpec {
    /// A bundled track ([`Track::builtin_names`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub builtin: Option<String>,
    /// A track file; relative paths are relative to the scenario file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// A generated oval ([`Track::oval`], a point every 2 m), e.g. for a sweep over the turn
    /// radius: `oval = { straight_m = 900.0, turn_radius_m = 400.0, half_width_m = 6.0 }`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oval: Option<OvalSpec>,
    /// A generated track the policy has never seen ([`Track::generated`]):
    /// `generated = { kind = "hairpins", seed = 3 }` (kinds: sweepers, constant_radius,
    /// hairpins, chicanes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generated: Option<GeneratedSpec>,
}

/// `[track] generated`: a family and a seed ([`crate::track_gen`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratedSpec {
    pub kind: GeneratedKind,
    pub seed: u64,
}

/// `[track] oval`: two straights joined by half circles ([`Track::oval`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OvalSpec {
    pub straight_m: f64,
    pub turn_radius_m: f64,
    pub half_width_m: f64,
}

/// Point spacing of a scenario's generated oval, m.
pub const OVAL_SPACING_M: f64 = 2.0;

/// `[vehicle.front_tire]` / `[vehicle.rear_tire]` overrides.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PacejkaOverrides {
    pub b: Option<f64>,
    pub c: Option<f64>,
    pub d: Option<f64>,
    pub e: Option<f64>,
}

impl PacejkaOverrides {
    fn apply(&self, t: &mut Pacejka) {
        set(&mut t.b, self.b);
        set(&mut t.c, self.c);
        set(&mut t.d, self.d);
        set(&mut t.e, self.e);
    }
}

/// `[vehicle]`: a preset and any of its fields to override (see [`VehicleParams`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// `prius`, `race_car` or `kinematic`.
    pub preset: String,
    pub model: Option<ModelKind>,
    pub mass_kg: Option<f64>,
    pub yaw_inertia_kgm2: Option<f64>,
    pub lf_m: Option<f64>,
    pub lr_m: Option<f64>,
    pub c_r: Option<f64>,
    pub front_tire: Option<PacejkaOverrides>,
    pub rear_tire: Option<PacejkaOverrides>,
    pub mu: Option<f64>,
    pub steering_max_rad: Option<f64>,
    pub steering_rate_max_radps: Option<f64>,
    pub k_delta_per_s: Option<f64>,
    pub accel_max_mps2: Option<f64>,
    pub brake_max_mps2: Option<f64>,
    pub drag_per_m: Option<f64>,
    pub rolling_resistance_mps2: Option<f64>,
    pub blend_speed_low_mps: Option<f64>,
    pub blend_speed_high_mps: Option<f64>,
}

fn set<T: Copy>(dst: &mut T, v: Option<T>) {
    if let Some(v) = v {
        *dst = v;
    }
}

impl VehicleSpec {
    /// The preset with the overrides applied, validated.
    pub fn params(&self) -> Result<VehicleParams, VehicleError> {
        let mut p = VehicleParams::preset(&self.preset)?;
        set(&mut p.model, self.model);
        set(&mut p.mass_kg, self.mass_kg);
        set(&mut p.yaw_inertia_kgm2, self.yaw_inertia_kgm2);
        set(&mut p.lf_m, self.lf_m);
        set(&mut p.lr_m, self.lr_m);
        set(&mut p.c_r, self.c_r);
        if let Some(t) = &self.front_tire {
            t.apply(&mut p.front_tire);
        }
        if let Some(t) = &self.rear_tire {
            t.apply(&mut p.rear_tire);
        }
        set(&mut p.mu, self.mu);
        set(&mut p.steering_max_rad, self.steering_max_rad);
        set(&mut p.steering_rate_max_radps, self.steering_rate_max_radps);
        set(&mut p.k_delta_per_s, self.k_delta_per_s);
        set(&mut p.accel_max_mps2, self.accel_max_mps2);
        set(&mut p.brake_max_mps2, self.brake_max_mps2);
        set(&mut p.drag_per_m, self.drag_per_m);
        set(&mut p.rolling_resistance_mps2, self.rolling_resistance_mps2);
        set(&mut p.blend_speed_low_mps, self.blend_speed_low_mps);
        set(&mut p.blend_speed_high_mps, self.blend_speed_high_mps);
        p.validate()?;
        Ok(p)
    }
}

/// `[initial]`: either a pose relative to the track (`s_m`, `lateral_offset_m`,
/// `heading_offset_rad`, all defaulting to 0: "start of track") or an absolute pose (`x_m`,
/// `y_m`, `yaw_rad`, all three), plus `speed_mps` and `steering_rad` (default 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialSpec {
    pub s_m: Option<f64>,
    pub lateral_offset_m: Option<f64>,
    pub heading_offset_rad: Option<f64>,
    pub x_m: Option<f64>,
    pub y_m: Option<f64>,
    pub yaw_rad: Option<f64>,
    #[serde(default)]
    pub speed_mps: f64,
    #[serde(default)]
    pub steering_rad: f64,
}

impl InitialSpec {
    fn validate(&self) -> Result<(), ScenarioError> {
        let relative = [
            ("s_m", self.s_m),
            ("lateral_offset_m", self.lateral_offset_m),
            ("heading_offset_rad", self.heading_offset_rad),
        ];
        let absolute = [
            ("x_m", self.x_m),
            ("y_m", self.y_m),
            ("yaw_rad", self.yaw_rad),
        ];
        for (name, v) in relative.iter().chain(absolute.iter()) {
            if let Some(v) = v {
                if !v.is_finite() {
                    return Err(invalid(
                        format!("initial.{name}"),
                        format!("must be finite, got {v}"),
                    ));
                }
            }
        }
        let n_abs = absolute.iter().filter(|(_, v)| v.is_some()).count();
        if n_abs > 0 {
            if let Some((name, _)) = relative.iter().find(|(_, v)| v.is_some()) {
                return Err(invalid(
                    format!("initial.{name}"),
                    "give either a track-relative pose (s_m, lateral_offset_m, heading_offset_rad) or an absolute one (x_m, y_m, yaw_rad), not both",
                ));
            }
            if let Some((name, _)) = absolute.iter().find(|(_, v)| v.is_none()) {
                return Err(invalid(
                    format!("initial.{name}"),
                    "an absolute pose needs all of x_m, y_m and yaw_rad",
                ));
            }
        }
        if !(self.speed_mps.is_finite() && self.speed_mps >= 0.0) {
            return Err(invalid(
                "initial.speed_mps",
                format!("must be finite and non-negative, got {}", self.speed_mps),
            ));
        }
        if !self.steering_rad.is_finite() {
            return Err(invalid("initial.steering_rad", "must be finite"));
        }
        Ok(())
    }

    /// The initial state on `track`.
    pub fn resolve(&self, track: &Track) -> InitialState {
        let mut s = match (self.x_m, self.y_m, self.yaw_rad) {
            (Some(x_m), Some(y_m), Some(yaw_rad)) => InitialState {
                x_m,
                y_m,
                yaw_rad,
                speed_mps: self.speed_mps,
                steering_rad: 0.0,
            },
            _ => InitialState::on_track_offset(
                track,
                self.s_m.unwrap_or(0.0),
                self.lateral_offset_m.unwrap_or(0.0),
                self.heading_offset_rad.unwrap_or(0.0),
                self.speed_mps,
            ),
        };
        s.steering_rad = self.steering_rad;
        s
    }
}

fn default_substep_s() -> f64 {
    1e-3
}

/// A whole scenario file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    pub track: TrackSpec,
    pub vehicle: VehicleSpec,
    #[serde(default)]
    pub initial: InitialSpec,
    /// Actuator command-processing delay `t_a`, s.
    pub t_a_s: f64,
    /// Integration step, s (default 0.001; at most 0.001 for the dynamic model).
    #[serde(default = "default_substep_s")]
    pub substep_s: f64,
    /// Simulated computation time of each guard cycle (default: none, constant 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub compute_delay: Option<DelayModel>,
    #[serde(default)]
    pub sensor_noise: SensorNoise,
    /// Seed of every random draw of the run (noise, computation delay).
    #[serde(default)]
    pub seed: u64,
    /// Run length in simulated seconds. At least one of `duration_s` and `laps`; with both,
    /// the run ends at whichever comes first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub laps: Option<u32>,
    /// Cruise speed the speed controller aims for (it may slow down for curvature).
    pub target_speed_mps: f64,
    #[serde(default)]
    pub events: EventConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<toml::Table>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guard: Option<toml::Table>,
    /// What else is in the world (obstacles, a scripted lead vehicle; the guard crate's
    /// `guard::world::WorldSpec`, parsed strictly there). The live plant ignores it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world: Option<toml::Table>,
    /// Directory relative paths resolve against (the scenario file's directory).
    #[serde(skip)]
    pub base_dir: Option<PathBuf>,
}

impl Scenario {
    /// Parses and validates a scenario; relative paths resolve against the working directory.
    pub fn from_toml_str(text: &str) -> Result<Scenario, ScenarioError> {
        Self::parse(text, "<string>", None)
    }

    /// Reads, parses and validates a scenario file; relative paths inside resolve against its
    /// directory.
    pub fn load(path: &Path) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::parse(&text, &path.display().to_string(), Some(dir))
    }

    fn parse(
        text: &str,
        origin: &str,
        base_dir: Option<PathBuf>,
    ) -> Result<Scenario, ScenarioError> {
        let mut sc: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            origin: origin.to_string(),
            source: Box::new(e),
        })?;
        if let (Some(dir), Some(model)) = (&base_dir, &mut sc.compute_delay) {
            model.resolve_relative_to(dir);
        }
        sc.base_dir = base_dir;
        sc.validate()?;
        Ok(sc)
    }

    /// Range and consistency checks (the file system is only touched by [`Scenario::track`]
    /// and the delay sampler).
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let t = &self.track;
        let given = [
            t.builtin.is_some(),
            t.path.is_some(),
            t.oval.is_some(),
            t.generated.is_some(),
        ]
        .iter()
        .filter(|&&g| g)
        .count();
        if given != 1 {
            return Err(invalid(
                "track",
                "give exactly one of `builtin`, `path`, `oval` or `generated`",
            ));
        }
        if let Some(o) = &t.oval {
            Track::oval(
                o.straight_m,
                o.turn_radius_m,
                o.half_width_m,
                OVAL_SPACING_M,
            )
            .map_err(|e| invalid("track.oval", e.to_string()))?;
        }
        if let Some(name) = &t.builtin {
            if !Track::builtin_names().contains(&name.as_str()) {
                return Err(invalid(
                    "track.builtin",
                    format!(
                        "unknown track {name:?} (known: {})",
                        Track::builtin_names().join(", ")
                    ),
                ));
            }
        }
        let vehicle = self.vehicle.params()?;
        // Every number in its documented range (crate::ranges::SCENARIO), then the relations.
        let i = &self.initial;
        let n = &self.sensor_noise;
        let e = &self.events;
        let mut values = vec![
            ("t_a_s", self.t_a_s),
            ("substep_s", self.substep_s),
            ("target_speed_mps", self.target_speed_mps),
            ("initial.speed_mps", i.speed_mps),
            ("initial.steering_rad", i.steering_rad),
            ("sensor_noise.position_m", n.position_m),
            ("sensor_noise.yaw_rad", n.yaw_rad),
            ("sensor_noise.speed_mps", n.speed_mps),
            ("sensor_noise.lateral_velocity_mps", n.lateral_velocity_mps),
            ("sensor_noise.yaw_rate_radps", n.yaw_rate_radps),
            ("sensor_noise.steering_rad", n.steering_rad),
            ("events.off_track_margin_m", e.off_track_margin_m),
            ("events.max_slip_angle_rad", e.max_slip_angle_rad),
            ("events.max_heading_error_rad", e.max_heading_error_rad),
            ("events.min_speed_mps", e.min_speed_mps),
        ];
        for (key, v) in [
            ("initial.s_m", i.s_m),
            ("initial.lateral_offset_m", i.lateral_offset_m),
            ("initial.heading_offset_rad", i.heading_offset_rad),
            ("initial.x_m", i.x_m),
            ("initial.y_m", i.y_m),
            ("initial.yaw_rad", i.yaw_rad),
            ("duration_s", self.duration_s),
            ("laps", self.laps.map(f64::from)),
        ] {
            if let Some(v) = v {
                values.push((key, v));
            }
        }
        crate::ranges::check_all(crate::ranges::SCENARIO, &values)
            .map_err(|e| invalid(e.key, e.requirement()))?;
        let max_step = match vehicle.model {
            ModelKind::Dynamic => MAX_DYNAMIC_SUBSTEP_S,
            ModelKind::Kinematic => 1.0,
        };
        if self.substep_s > max_step {
            return Err(invalid(
                "substep_s",
                format!(
                    "must be at most {max_step} s for this vehicle model, got {}",
                    self.substep_s
                ),
            ));
        }
        if let Some(model) = &self.compute_delay {
            model.validate().map_err(|e| match e {
                DelayModelError::Invalid { field, reason } => {
                    invalid(format!("compute_delay.{field}"), reason)
                }
                other => ScenarioError::Delay(other),
            })?;
        }
        if self.duration_s.is_none() && self.laps.is_none() {
            return Err(invalid("duration_s", "give `duration_s`, `laps`, or both"));
        }
        self.initial.validate()?;
        if self.initial.steering_rad.abs() > vehicle.steering_max_rad {
            return Err(invalid(
                "initial.steering_rad",
                format!(
                    "{} exceeds the vehicle's steering limit {}",
                    self.initial.steering_rad, vehicle.steering_max_rad
                ),
            ));
        }
        self.events
            .validate()
            .map_err(|(field, reason)| invalid(format!("events.{field}"), reason))?;
        Ok(())
    }

    /// Resolves a path from the scenario file against its directory.
    pub fn resolve_path(&self, p: &Path) -> PathBuf {
        match &self.base_dir {
            Some(dir) if p.is_relative() => dir.join(p),
            _ => p.to_path_buf(),
        }
    }

    /// Loads the track.
    pub fn load_track(&self) -> Result<Track, ScenarioError> {
        Ok(
            match (
                &self.track.builtin,
                &self.track.path,
                &self.track.oval,
                &self.track.generated,
            ) {
                (Some(name), _, _, _) => Track::builtin(name)?,
                (None, Some(path), _, _) => Track::load(&self.resolve_path(path))?,
                (None, None, Some(o), _) => Track::oval(
                    o.straight_m,
                    o.turn_radius_m,
                    o.half_width_m,
                    OVAL_SPACING_M,
                )?,
                (None, None, None, Some(g)) => Track::generated(g.kind, g.seed)?,
                (None, None, None, None) => {
                    return Err(invalid(
                        "track",
                        "give exactly one of `builtin`, `path`, `oval` or `generated`",
                    ))
                }
            },
        )
    }

    pub fn vehicle_params(&self) -> Result<VehicleParams, ScenarioError> {
        Ok(self.vehicle.params()?)
    }

    pub fn plant_config(&self) -> PlantConfig {
        PlantConfig {
            t_a_s: self.t_a_s,
            substep_s: self.substep_s,
            noise: self.sensor_noise,
            seed: self.seed,
        }
    }

    pub fn initial_state(&self, track: &Track) -> InitialState {
        self.initial.resolve(track)
    }

    /// The computation-delay model (constant 0 when the scenario gives none).
    pub fn compute_delay_model(&self) -> DelayModel {
        self.compute_delay
            .clone()
            .unwrap_or(DelayModel::Constant { seconds: 0.0 })
    }

    /// The plant this scenario starts with, on `track` (from [`Scenario::load_track`]).
    pub fn build_plant(&self, track: &Track) -> Result<Plant, ScenarioError> {
        Ok(Plant::new(
            self.vehicle_params()?,
            self.plant_config(),
            self.initial_state(track),
        )?)
    }

    /// Whether a run with this much simulated time and these laps is over.
    pub fn is_done(&self, elapsed_s: f64, laps_completed: u32) -> bool {
        self.duration_s.is_some_and(|d| elapsed_s >= d)
            || self.laps.is_some_and(|l| laps_completed >= l)
    }
}
