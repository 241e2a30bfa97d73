//! What a simulated run is made of: the scenario, the policy, the guard's configuration and the
//! harness settings, parsed and validated once and shared by every mode.
//!
//! # The scenario's `[guard]` table
//!
//! Any field of [`GuardConfig`] (`guard::core`), plus a `[guard.sim]` sub-table of harness
//! settings ([`SimSettings`]). Fields not given are derived from the scenario, so that by
//! default the guard knows the plant it protects exactly as far as Eq. (1) can describe it:
//!
//! | guard field | default |
//! | --- | --- |
//! | `t_a_s` | the scenario's `t_a_s` |
//! | `model.wheelbase_m`, `model.c_r`, `model.k_delta_per_s` | the vehicle's |
//! | `steering_max_rad`, `steering_rate_max_radps` | the vehicle's actuator limits |
//! | `accel_min_mps2`, `accel_max_mps2` | `-brake_max_mps2`, `accel_max_mps2` of the vehicle |
//! | `friction_mu` | the vehicle's `mu * min(D_front, D_rear)` (its tyres' friction limit) |
//! | `minimum_risk.friction_mu` | the vehicle's `mu * min(D_front, D_rear)` (the braking's friction circle) |
//! | `minimum_risk.safe_brake_mps2` | `friction_margin * friction_mu * g`, at most the vehicle's braking |
//! | `understeer_at_limit_rad` | the vehicle's understeer angle at the friction limit (`VehicleParams::limit_understeer_angle_rad`; 0 for the kinematic model) |
//! | `delay` | set per mode (see [`Mode`]); giving it here is an error (it would be ignored): set `[guard.sim] influence`, `calibrated` or `constant_bound_s` |
//!
//! Anything else keeps `GuardConfig`'s defaults. Setting a field overrides the derivation, e.g.
//! `model.k_delta_per_s = 24.0` makes the guard's lag model wrong on purpose (the sweep's
//! mismatch axis). Unknown keys are errors that name the key.

use std::path::PathBuf;
use std::sync::Arc;

use plant::compute_delay::{DelayModel, DelayModelError};
use plant::scenario::{Scenario, ScenarioError};
use plant::track::Track;
use plant::vehicle::{VehicleParams, GRAVITY_MPS2};
use policy_example::unguarded::{policy_for, PolicyTable, UnguardedError};
use policy_example::DrivingPolicy;
use serde::{Deserialize, Serialize};

use super::guard_compute::{GuardCompute, GuardComputeModel};
use crate::core::{ConfigError, GuardConfig, PlanMode};
use crate::plan_a::planner::{PlanA, RegionLog};
use crate::plan_a::reference::{ReferencePath, StaticObstacles};
use crate::planning::frenet_reference::{
    FrenetReference, FrenetReferenceSpec, FrenetStats, LeadFeed,
};
use crate::world::WorldSpec;

/// One way of driving the scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// The policy's training conditions: no computation time, no `t_a`, no steering lag (the
    /// plant's `K_delta` raised to [`SimSettings::ideal_k_delta_per_s`] and its rate limit to
    /// [`SimSettings::ideal_steering_rate_max_radps`]), the policy queried every control period
    /// on the same dynamic plant, its command applied at once.
    Ideal,
    /// The scenario's delays, the policy alone: each cycle's command is sent when computed.
    Unguarded,
    /// The guard with the paper's baseline bound: `t̂_c` a constant
    /// ([`SimSettings::constant_bound_s`]).
    Constant,
    /// The guard with INFLUENCE ([`SimSettings::influence`]).
    Influence,
    /// The guard with coverage-calibrated INFLUENCE ([`SimSettings::calibrated`]).
    Calibrated,
    /// The guard's Plan-B QP without any delay compensation (`delay = "none"`: no shift, plans
    /// start when committed): how much of the result is the lag compensation alone. Not run
    /// by default.
    NoShift,
    /// The guard with a constant bound equal to the horizon length `N dt` (the other baseline
    /// the paper names for Experiment A, Su 2013). Not run by default.
    Horizon,
    /// The ablation without the step-response QP (`guard.step_response_qp = false`): INFLUENCE,
    /// the shift and the rollout as in `influence`, the rollout's steering forwarded as it is
    /// (clipped into the bounds): how much of the result is the steering-lag compensation. Not
    /// run by default.
    NoQp,
}

impl Mode {
    /// The modes run when none are asked for.
    pub const DEFAULT: [Mode; 5] = [
        Mode::Ideal,
        Mode::Unguarded,
        Mode::Constant,
        Mode::Influence,
        Mode::Calibrated,
    ];

    pub const ALL: [Mode; 8] = [
        Mode::Ideal,
        Mode::Unguarded,
        Mode::Constant,
        Mode::Influence,
        Mode::Calibrated,
        Mode::NoShift,
        Mode::Horizon,
        Mode::NoQp,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Ideal => "ideal",
            Mode::Unguarded => "unguarded",
            Mode::Constant => "constant",
            Mode::Influence => "influence",
            Mode::Calibrated => "calibrated",
            Mode::NoShift => "no_shift",
            Mode::Horizon => "horizon",
            Mode::NoQp => "no_qp",
        }
    }

    /// Whether the guard runs in this mode.
    pub fn is_guarded(self) -> bool {
        !matches!(self, Mode::Ideal | Mode::Unguarded)
    }

    /// Parses `ideal`, `unguarded`, `constant`, `influence`, `calibrated`, `no_shift`,
    /// `horizon`, `no_qp`.
    pub fn parse(s: &str) -> Result<Mode, SimError> {
        let s = s.trim();
        Mode::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| SimError::UnknownMode {
                name: s.to_string(),
                known: Mode::ALL.map(Mode::name).join(", "),
            })
    }

    /// A comma-separated list (`ideal,unguarded,...`), duplicates removed, order kept.
    pub fn parse_list(s: &str) -> Result<Vec<Mode>, SimError> {
        let mut out = Vec::new();
        for part in s.split(',').filter(|p| !p.trim().is_empty()) {
            let m = Mode::parse(part)?;
            if !out.contains(&m) {
                out.push(m);
            }
        }
        if out.is_empty() {
            return Err(SimError::NoModes);
        }
        Ok(out)
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The `[guard.sim]` table: how the harness drives the guard. Every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSettings {
    /// Shortest time between two guard cycle starts, s. A cycle never starts while the previous
    /// one is computing, so with computation times above this the guard plans back to back.
    /// Default: the policy's control period (the unguarded policy's own cycle), so both get the
    /// same number of chances to react.
    pub cycle_period_s: Option<f64>,
    /// Pre-compensator tick, s (its rate is higher than planning: it executes the buffer slot of
    /// "now").
    pub precompensator_period_s: f64,
    /// Rows of the per-mode CSV and points of the plots, s (events and statistics are taken at
    /// the plant's 1 kHz regardless).
    pub record_period_s: f64,
    /// Estimator spec of the `influence` mode (see `guard::estimators`).
    pub influence: String,
    /// Estimator spec of the `calibrated` mode.
    pub calibrated: String,
    /// `t̂_c` of the `constant` mode, s. Default: the delay model's worst case
    /// ([`worst_case_s`]): the trace's maximum, a uniform model's upper end, a constant, or a
    /// Gaussian's mean + 4 std + spike.
    pub constant_bound_s: Option<f64>,
    /// The plant's `K_delta` in the `ideal` mode, 1/s (1000: a 1 ms time constant, resolved by
    /// the plant's 1 ms RK4 step; "infinite" would make RK4 unstable).
    pub ideal_k_delta_per_s: f64,
    /// The plant's steering-rate limit in the `ideal` mode, rad/s.
    pub ideal_steering_rate_max_radps: f64,
    /// A run ends (as a crash) when the car is this far beyond a track bound, m. Closer, it may
    /// come back; each excursion counts as one off-track event.
    pub runoff_m: f64,
    /// The modes `guard sim` runs when `--modes` is not given (default: [`Mode::DEFAULT`]),
    /// e.g. `modes = ["ideal", "unguarded", "constant", "influence", "no_shift"]`.
    pub modes: Option<Vec<Mode>>,
    /// How the guard's own computation enters a guarded cycle's `t_c`: `"model"` (default, a
    /// deterministic per-stage cost), `"measured"` (wall clock, not reproducible) or `"none"`
    /// (the draw alone); see [`super::guard_compute`].
    pub guard_compute: GuardCompute,
    /// The per-stage costs of `guard_compute = "model"`.
    pub guard_compute_model: GuardComputeModel,
    /// Plan A's reference from the Frenet planner replanned every cycle, seeing the world's
    /// lead vehicle as measured at each cycle's start (`guard::planning::frenet_reference`;
    /// Experiment B). Default: the fixed reference path.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frenet: Option<FrenetReferenceSpec>,
    /// Plan A: the plant times, s, at whose first cycle the IRIS region is kept for the
    /// paths plot (the paper's Fig. 5 yellow regions). Default: none.
    pub iris_at_s: Vec<f64>,
    /// The minimum-risk manoeuvre's map is the scenario's track centre line (`guard::minimum_risk`:
    /// after the verified path the car follows the track, not the arc). Instead of
    /// `[guard.minimum_risk] map_csv` / `map_track`, which name a fixed map.
    pub minimum_risk_track_map: bool,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            cycle_period_s: None,
            precompensator_period_s: 0.001,
            record_period_s: 0.05,
            influence: "influence".into(),
            calibrated: "calibrated:0.05".into(),
            constant_bound_s: None,
            ideal_k_delta_per_s: 1000.0,
            ideal_steering_rate_max_radps: 100.0,
            runoff_m: 10.0,
            modes: None,
            guard_compute: GuardCompute::default(),
            guard_compute_model: GuardComputeModel::default(),
            frenet: None,
            iris_at_s: Vec::new(),
            minimum_risk_track_map: false,
        }
    }
}

/// Errors of the simulation harness.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("scenario: {0}")]
    Policy(#[from] UnguardedError),
    #[error("scenario [guard]: {0}")]
    Guard(#[from] ConfigError),
    #[error("scenario [guard.sim]: {0}")]
    Settings(String),
    #[error("scenario field `{field}`: {reason}")]
    Field { field: String, reason: String },
    #[error("unknown mode {name:?} (known: {known})")]
    UnknownMode { name: String, known: String },
    #[error("no mode given")]
    NoModes,
    #[error("scenario field `compute_delay`: {0}")]
    Delay(#[from] DelayModelError),
    #[error("plant: {0}")]
    Plant(#[from] plant::sim::SimError),
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {reason}", path.display())]
    Grid { path: PathBuf, reason: String },
    #[error("plot {what}: {reason}")]
    Plot { what: String, reason: String },
}

fn field(field: impl Into<String>, reason: impl Into<String>) -> SimError {
    SimError::Field {
        field: field.into(),
        reason: reason.into(),
    }
}

/// The largest computation time the model can produce (for the constant-bound baseline).
/// Gaussian models have no maximum: mean + 4 std (+ the spike) stands in for it.
pub fn worst_case_s(model: &DelayModel) -> Result<f64, DelayModelError> {
    Ok(match model {
        DelayModel::Constant { seconds } => *seconds,
        DelayModel::Uniform { max_s, .. } => *max_s,
        DelayModel::GaussianSpikes {
            mean_s,
            std_s,
            spike_prob,
            spike_s,
        } => mean_s + 4.0 * std_s + if *spike_prob > 0.0 { *spike_s } else { 0.0 },
        DelayModel::Trace { .. } => model
            .trace_values()?
            .unwrap_or_default()
            .into_iter()
            .fold(0.0, f64::max),
    })
}

/// Everything a run needs, resolved once from a scenario.
#[derive(Debug, Clone)]
pub struct SimSetup {
    pub scenario: Scenario,
    pub track: Track,
    pub vehicle: VehicleParams,
    pub policy: DrivingPolicy,
    /// The policy's own control period (unguarded and ideal), s.
    pub control_period_s: f64,
    /// The guard's configuration; `delay` is set per mode.
    pub guard: GuardConfig,
    pub settings: SimSettings,
    pub delay_model: DelayModel,
    /// `t̂_c` of the constant-bound mode, s.
    pub constant_bound_s: f64,
    /// Things that are not errors but are likely mistakes (a trace in milliseconds), for the
    /// command to print.
    pub warnings: Vec<String>,
    /// Faults injected into every mode (`guard sim --fault`; none by default).
    pub faults: Vec<super::fault::InjectedFault>,
    /// The scenario's `[world]`: obstacles and a scripted lead vehicle (none by default).
    pub world: Option<WorldSpec>,
    /// The minimum-risk manoeuvre's map when it is the track's (`[guard.sim]
    /// minimum_risk_track_map`, [`SimSetup::use_track_map`]); a map of `[guard.minimum_risk]`
    /// is loaded by each run's core instead.
    pub track_map: Option<Arc<ReferencePath>>,
}

/// A Plan-A planner for one run and the handles the harness feeds it through.
pub struct PlanAParts {
    pub planner: PlanA,
    /// Where the harness writes the lead vehicle as sensed at each cycle's start (with
    /// `[guard.sim.frenet]` and a lead in the world).
    pub lead_feed: Option<LeadFeed>,
    pub frenet_stats: Option<Arc<FrenetStats>>,
    pub regions: Option<RegionLog>,
}

impl SimSetup {
    /// Resolves a loaded scenario.
    pub fn from_scenario(scenario: Scenario) -> Result<SimSetup, SimError> {
        let track = scenario.load_track()?;
        let vehicle = scenario.vehicle_params()?;
        let table = PolicyTable::from_scenario(&scenario)?;
        let policy = policy_for(&scenario, &table)?;
        let (guard, settings) = guard_config(&scenario, &vehicle, scenario.guard.as_ref())?;
        let world = match &scenario.world {
            None => None,
            Some(t) => {
                let spec: WorldSpec = toml::Value::Table(t.clone())
                    .try_into()
                    .map_err(|e: toml::de::Error| field("world", e.message().to_string()))?;
                spec.build().map_err(|e| field("world", e.to_string()))?;
                Some(spec)
            }
        };
        if world.is_some() && guard.plan != PlanMode::PlanA {
            return Err(field(
                "world",
                "only Plan A (`[guard] plan = \"a\"`) sees the world's obstacles; the policy modes would drive through them",
            ));
        }
        let delay_model = scenario.compute_delay_model();
        let mut warnings = Vec::new();
        if let Some(values) = delay_model.trace_values()? {
            if let Some(w) = plant::compute_delay::unit_warning(&values) {
                warnings.push(format!("compute_delay: {w}"));
            }
        }
        let constant_bound_s = match settings.constant_bound_s {
            Some(s) => s,
            None => worst_case_s(&delay_model)?,
        };
        let setup = SimSetup {
            control_period_s: table.control_period_s,
            scenario,
            track,
            vehicle,
            policy,
            guard,
            settings,
            delay_model,
            constant_bound_s,
            warnings,
            faults: Vec::new(),
            world,
            track_map: None,
        };
        let mut setup = setup;
        if setup.settings.minimum_risk_track_map {
            setup.use_track_map()?;
        }
        // A bound derived from a trace in the wrong unit fails its range: say why.
        setup.validate().map_err(|e| match setup.warnings.first() {
            Some(w) => SimError::Field {
                field: "compute_delay".into(),
                reason: format!("{e} ({w})"),
            },
            None => e,
        })?;
        Ok(setup)
    }

    /// Makes the scenario's track centre line the minimum-risk manoeuvre's map (as `[guard.sim]
    /// minimum_risk_track_map = true`). An error if `[guard.minimum_risk]` names a map too.
    pub fn use_track_map(&mut self) -> Result<(), SimError> {
        let mr = &self.guard.minimum_risk;
        if mr.map_csv.is_some() || mr.map_track.is_some() {
            return Err(field(
                "guard.sim.minimum_risk_track_map",
                "[guard.minimum_risk] names a map too (map_csv or map_track): give one map",
            ));
        }
        let map =
            crate::minimum_risk::map_from_track(&self.track, "guard.sim.minimum_risk_track_map")
                .map_err(|e| field("guard.sim.minimum_risk_track_map", e.to_string()))?;
        self.settings.minimum_risk_track_map = true;
        self.track_map = Some(Arc::new(map));
        Ok(())
    }

    /// Loads and resolves a scenario file.
    pub fn load(path: &std::path::Path) -> Result<SimSetup, SimError> {
        Self::from_scenario(Scenario::load(path)?)
    }

    fn validate(&self) -> Result<(), SimError> {
        let s = &self.settings;
        let mut values = vec![
            (
                "guard.sim.precompensator_period_s",
                s.precompensator_period_s,
            ),
            ("guard.sim.record_period_s", s.record_period_s),
            ("guard.sim.ideal_k_delta_per_s", s.ideal_k_delta_per_s),
            (
                "guard.sim.ideal_steering_rate_max_radps",
                s.ideal_steering_rate_max_radps,
            ),
            ("guard.sim.runoff_m", s.runoff_m),
            ("guard.sim.constant_bound_s", self.constant_bound_s),
        ];
        if let Some(p) = s.cycle_period_s {
            values.push(("guard.sim.cycle_period_s", p));
        }
        values.extend(s.guard_compute_model.fields());
        crate::ranges::check_all(crate::ranges::SIM, &values).map_err(|e| SimError::Field {
            field: e.key.to_string(),
            reason: format!(
                "must be {} in {}, got {}",
                e.what,
                e.range,
                crate::ranges::show(e.value)
            ),
        })?;
        // Each mode's estimator must build (the error names the spec).
        for m in [
            Mode::Constant,
            Mode::Influence,
            Mode::Calibrated,
            Mode::NoShift,
            Mode::Horizon,
            Mode::NoQp,
        ] {
            self.guard_config(m)?;
        }
        if self.guard.plan == PlanMode::PlanA {
            self.plan_a_reference()?;
            if let Some(f) = &s.frenet {
                FrenetReference::new(f, LeadFeed::default(), Arc::default())
                    .map_err(|e| field("guard.sim.frenet", e.to_string()))?;
            }
        } else if s.frenet.is_some() {
            return Err(field("guard.sim.frenet", "needs `[guard] plan = \"a\"`"));
        }
        if let Some(t) = s.iris_at_s.iter().find(|t| !(t.is_finite() && **t >= 0.0)) {
            return Err(field(
                "guard.sim.iris_at_s",
                format!("{t} must be finite and >= 0"),
            ));
        }
        Ok(())
    }

    /// Plan A's reference path: `[guard.plan_a] reference_csv` (relative to the scenario's
    /// directory), else `reference_track`'s centre line, else the scenario track's.
    pub fn plan_a_reference(&self) -> Result<ReferencePath, SimError> {
        self.guard
            .plan_a
            .reference_path(
                &self.guard,
                self.scenario.base_dir.as_deref(),
                Some(&self.track),
            )
            .map_err(|e| field("guard.plan_a", e.to_string()))
    }

    /// The Plan-A planner of a guarded mode's configuration `cfg` (reference from
    /// [`SimSetup::plan_a_reference`], or the Frenet planner with `[guard.sim.frenet]`; the
    /// scenario's `[guard.plan_a] obstacles` and the world's static obstacles, which the guard
    /// sees exactly: no perception error is simulated).
    pub fn plan_a_planner(&self, cfg: &GuardConfig) -> Result<PlanAParts, SimError> {
        let mut obstacles = cfg
            .plan_a
            .obstacle_polygons()
            .map_err(|e| field("guard.plan_a.obstacles", e.to_string()))?;
        if let Some(w) = &self.world {
            let built = w.build().map_err(|e| field("world", e.to_string()))?;
            obstacles.extend(built.obstacles().iter().cloned());
        }
        let mut planner = PlanA::new(
            cfg,
            self.plan_a_reference()?,
            Box::new(StaticObstacles(obstacles)),
        )
        .map_err(|e| field("guard.plan_a", e.to_string()))?;
        let (mut lead_feed, mut frenet_stats) = (None, None);
        if let Some(f) = &self.settings.frenet {
            let feed = LeadFeed::default();
            let stats = Arc::new(FrenetStats::default());
            let provider = FrenetReference::new(f, feed.clone(), stats.clone())
                .map_err(|e| field("guard.sim.frenet", e.to_string()))?;
            planner = planner.with_reference_provider(Box::new(provider));
            lead_feed = Some(feed);
            frenet_stats = Some(stats);
        }
        let regions = (!self.settings.iris_at_s.is_empty()).then(|| {
            let log = RegionLog::new(
                self.settings
                    .iris_at_s
                    .iter()
                    .map(|t| crate::clock::secs_to_ns(*t))
                    .collect(),
            );
            planner.set_region_log(log.clone());
            log
        });
        Ok(PlanAParts {
            planner,
            lead_feed,
            frenet_stats,
            regions,
        })
    }

    /// Sets `t̂_c` of the constant-bound mode, s.
    pub fn set_constant_bound_s(&mut self, s: f64) -> Result<(), SimError> {
        let old = std::mem::replace(&mut self.constant_bound_s, s);
        if let Err(e) = self.validate() {
            self.constant_bound_s = old;
            return Err(e);
        }
        Ok(())
    }

    /// Shortest time between two guard cycle starts, s.
    pub fn cycle_period_s(&self) -> f64 {
        self.settings
            .cycle_period_s
            .unwrap_or(self.control_period_s)
    }

    /// The delay spec of a guarded mode.
    pub fn delay_spec(&self, mode: Mode) -> Option<String> {
        match mode {
            Mode::Ideal | Mode::Unguarded => None,
            Mode::Constant => Some(format!("constant:{}", self.constant_bound_s)),
            Mode::Influence | Mode::NoQp => Some(self.settings.influence.clone()),
            Mode::Calibrated => Some(self.settings.calibrated.clone()),
            Mode::NoShift => Some("none".into()),
            Mode::Horizon => Some(format!(
                "constant:{}",
                self.guard.horizon as f64 * self.guard.dt_s
            )),
        }
    }

    /// The guard's configuration for a guarded mode (validated).
    pub fn guard_config(&self, mode: Mode) -> Result<GuardConfig, SimError> {
        let mut cfg = self.guard.clone();
        // Passthrough is the `unguarded` mode; `plan = "a"` is kept (Plan A for every guarded
        // mode).
        if cfg.plan == PlanMode::Passthrough {
            cfg.plan = PlanMode::PlanB;
        }
        cfg.delay = self
            .delay_spec(mode)
            .ok_or_else(|| field("modes", format!("mode {mode} runs without the guard")))?;
        if mode == Mode::NoQp {
            cfg.step_response_qp = false;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// The guard configuration and harness settings from the scenario's `[guard]` table (module
/// docs), with defaults derived from the scenario.
pub fn guard_config(
    sc: &Scenario,
    vehicle: &VehicleParams,
    table: Option<&toml::Table>,
) -> Result<(GuardConfig, SimSettings), SimError> {
    let mut cfg = GuardConfig {
        t_a_s: sc.t_a_s,
        steering_max_rad: vehicle.steering_max_rad,
        steering_rate_max_radps: vehicle.steering_rate_max_radps,
        accel_min_mps2: -vehicle.brake_max_mps2,
        accel_max_mps2: vehicle.accel_max_mps2,
        friction_mu: vehicle.max_lateral_accel_mps2() / GRAVITY_MPS2,
        understeer_at_limit_rad: vehicle.limit_understeer_angle_rad(),
        ..GuardConfig::default()
    };
    cfg.model.wheelbase_m = vehicle.wheelbase_m();
    cfg.model.c_r = vehicle.c_r;
    cfg.model.k_delta_per_s = vehicle.k_delta_per_s;
    // The manoeuvre brakes within the tyres' friction circle: on a straight at the margin's
    // share of mu g, at most the vehicle's braking.
    let mr = &mut cfg.minimum_risk;
    mr.friction_mu = (vehicle.max_lateral_accel_mps2() / GRAVITY_MPS2).min(3.0);
    mr.safe_brake_mps2 = mr.straight_brake_within_friction_mps2(vehicle.brake_max_mps2);
    mr.min_brake_mps2 = mr.min_brake_mps2.min(mr.safe_brake_mps2);
    // Any history the shift could need, whatever the scenario's t_a.
    cfg.buffer_history_s = cfg
        .buffer_history_s
        .max(2.0 * (cfg.t_a_s + cfg.stale_state_s + cfg.cycle_deadline_s));

    let mut settings = SimSettings::default();
    if let Some(table) = table {
        let mut user = table.clone();
        if let Some(d) = user.get("delay") {
            return Err(field(
                "guard.delay",
                format!(
                    "{d} is not used: guard sim sets the estimator per mode; use [guard.sim] influence, calibrated or constant_bound_s"
                ),
            ));
        }
        crate::core::check_alias(&user)?;
        if let Some(sim) = user.remove("sim") {
            settings = sim
                .try_into()
                .map_err(|e: toml::de::Error| SimError::Settings(e.message().to_string()))?;
        }
        let mut merged = toml::Table::try_from(&cfg)
            .map_err(|e| field("guard", format!("cannot represent the defaults: {e}")))?;
        merge(&mut merged, user);
        cfg = toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Toml(e))?;
    }
    // A map file is relative to the scenario's directory.
    if let (Some(p), Some(dir)) = (&cfg.minimum_risk.map_csv, &sc.base_dir) {
        if p.is_relative() {
            cfg.minimum_risk.map_csv = Some(dir.join(p));
        }
    }
    // Set per mode.
    cfg.delay = "none".into();
    cfg.validate()?;
    cfg.resolve_aliases();
    Ok((cfg, settings))
}

/// Writes `user` over `base`, descending into tables so `[guard.model]` can set one field.
fn merge(base: &mut toml::Table, user: toml::Table) {
    for (k, v) in user {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(u)) => merge(b, u),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}
