//! The policy alone on a plant with real delays, no guard: the failure the guard must fix.
//!
//! The loop is what a learned controller deployed naively does. Cycle `k` takes the measured
//! state at `t_k`, computes for `t_c,k` (drawn from the scenario's computation-time model), and
//! sends its command at `t_k + t_c,k`; the plant applies it `t_a` later (its transport queue)
//! through the steering lag. The next cycle starts when this one is done, but not before
//! `t_k + control_period_s`. Nothing compensates anything: the command was computed for the
//! state at `t_k` and acts from `t_k + t_c + t_a`, through a lag of `1 / K_delta`.
//!
//! Off-track and loss-of-control come from the plant's own event detector
//! (`plant::events`), so the guard's runs and these are judged alike.

use plant::compute_delay::DelayModelError;
use plant::events::{Event, EventDetector, EventKind};
use plant::scenario::{Scenario, ScenarioError};
use plant::sim::{PlantState, SimError};
use serde::Deserialize;

use crate::policy::DrivingPolicy;

/// Event-detection sampling period, ns (the plant's 1 kHz).
const SAMPLE_NS: u64 = 1_000_000;

/// The `[policy]` table of a scenario file, for this crate's runs.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyTable {
    /// A builtin weights name (`mlp`, `mlp_smooth`) or a path relative to the scenario file.
    #[serde(default = "default_weights")]
    pub weights: String,
    /// Shortest time between two cycle starts, s.
    #[serde(default = "default_period")]
    pub control_period_s: f64,
    /// Cornering limit of the speed profile, m/s^2 (default: the one stored with the weights).
    /// The speed controller is not learned and the net's features do not depend on it, so a
    /// vehicle with other tyres can be driven by the same net at its own friction limit.
    #[serde(default)]
    pub lateral_accel_limit_mps2: Option<f64>,
    /// The paper's Experiment C speed loop: `target_speed_mps` everywhere, no cornering
    /// profile (conflicts with `lateral_accel_limit_mps2`).
    #[serde(default)]
    pub constant_speed: bool,
    /// Fit the net's speed profile and steering to the scenario's vehicle
    /// ([`crate::PolicyConfig::fit_to_vehicle`]): the default, so that the delay-free policy
    /// drives every vehicle. `false` keeps the configuration stored with the weights (the car
    /// the net was tuned for), e.g. to put a car with less grip beyond what the policy asks.
    #[serde(default = "default_fit")]
    pub fit_to_vehicle: bool,
}

fn default_fit() -> bool {
    true
}

fn default_weights() -> String {
    "mlp".into()
}

fn default_period() -> f64 {
    0.01
}

impl Default for PolicyTable {
    fn default() -> Self {
        Self {
            weights: default_weights(),
            control_period_s: default_period(),
            lateral_accel_limit_mps2: None,
            constant_speed: false,
            fit_to_vehicle: true,
        }
    }
}

impl PolicyTable {
    /// The scenario's `[policy]` table, or the defaults when it has none.
    pub fn from_scenario(sc: &Scenario) -> Result<Self, UnguardedError> {
        let t: PolicyTable =
            match &sc.policy {
                None => PolicyTable::default(),
                Some(table) => table.clone().try_into().map_err(|e: toml::de::Error| {
                    UnguardedError::Policy {
                        field: "policy".into(),
                        message: e.to_string(),
                    }
                })?,
            };
        if t.constant_speed && t.lateral_accel_limit_mps2.is_some() {
            return Err(UnguardedError::Policy {
                field: "policy.lateral_accel_limit_mps2".into(),
                message: "a cornering limit conflicts with constant_speed = true".into(),
            });
        }
        let mut values = vec![("policy.control_period_s", t.control_period_s)];
        if let Some(a) = t.lateral_accel_limit_mps2 {
            values.push(("policy.lateral_accel_limit_mps2", a));
        }
        plant::ranges::check_all(plant::ranges::POLICY, &values).map_err(|e| {
            UnguardedError::Policy {
                field: e.key.into(),
                message: e.requirement(),
            }
        })?;
        Ok(t)
    }
}

/// The policy a scenario asks for: the `[policy]` weights on the scenario's track, with the
/// scenario's `target_speed_mps` as the speed cap, fitted to the scenario's vehicle unless
/// `fit_to_vehicle = false` ([`crate::PolicyConfig::fit_to_vehicle`]), then the table's own
/// settings (an explicit `lateral_accel_limit_mps2` wins over the fitted one).
pub fn policy_for(sc: &Scenario, table: &PolicyTable) -> Result<DrivingPolicy, UnguardedError> {
    let track = sc.load_track()?;
    let file = if crate::weights::BUILTIN_NAMES.contains(&table.weights.as_str()) {
        crate::weights::builtin_file(&table.weights)
    } else {
        crate::weights::WeightsFile::load(&sc.resolve_path(std::path::Path::new(&table.weights)))
    }
    .map_err(|e| UnguardedError::Policy {
        field: "policy.weights".into(),
        message: e.to_string(),
    })?;
    let mut cfg = file.policy.clone();
    cfg.target_speed_mps = sc.target_speed_mps;
    if table.fit_to_vehicle {
        let vehicle = sc.vehicle.params().map_err(ScenarioError::from)?;
        let trained = file
            .training
            .as_ref()
            .map(|t| t.vehicle)
            .unwrap_or_default();
        cfg = cfg.fit_to_vehicle(&trained, &vehicle);
    }
    if let Some(a) = table.lateral_accel_limit_mps2 {
        cfg.lateral_accel_limit_mps2 = Some(a);
    }
    if table.constant_speed {
        cfg.lateral_accel_limit_mps2 = None;
    }
    DrivingPolicy::try_new(file.mlp, track, cfg).map_err(|e| UnguardedError::Policy {
        field: "target_speed_mps".into(),
        message: e.to_string(),
    })
}

#[derive(Debug, thiserror::Error)]
pub enum UnguardedError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("scenario field `compute_delay`: {0}")]
    Delay(#[from] DelayModelError),
    #[error("plant: {0}")]
    Sim(#[from] SimError),
    #[error("scenario field `{field}`: {message}")]
    Policy { field: String, message: String },
}

/// What happened.
#[derive(Clone, Debug, PartialEq)]
pub struct UnguardedReport {
    pub laps: u32,
    pub progress_m: f64,
    pub time_s: f64,
    pub cycles: u64,
    pub mean_compute_s: f64,
    /// The first off-track or loss-of-control event (the run stops there).
    pub failure: Option<Event>,
    pub events: Vec<Event>,
    /// Largest `|lateral error|` up to the end or the failure, m.
    pub max_abs_lateral_error_m: f64,
    pub max_abs_slip_angle_rad: f64,
    pub max_speed_mps: f64,
}

/// The measurement as the policy gets it over IPC.
pub fn vehicle_state(s: &PlantState, seq: u64) -> ipc_schema::VehicleState {
    ipc_schema::VehicleState {
        stamp_ns: s.time_ns,
        seq,
        x_m: s.x_m,
        y_m: s.y_m,
        yaw_rad: s.yaw_rad,
        speed_mps: s.vx_mps,
        lateral_velocity_mps: s.vy_mps,
        yaw_rate_radps: s.yaw_rate_radps,
        steering_actual_rad: s.steering_actual_rad,
        flags: 0,
        _pad: 0,
    }
}

/// Runs `policy` on the scenario's plant with its delays (module docs) until the scenario is
/// done or the car leaves the track or loses control.
pub fn run(
    sc: &Scenario,
    policy: &DrivingPolicy,
    control_period_s: f64,
) -> Result<UnguardedReport, UnguardedError> {
    let track = sc.load_track()?;
    let mut plant = sc.build_plant(&track)?;
    let mut delays = sc.compute_delay_model().sampler(sc.seed)?;
    let mut detector = EventDetector::new(sc.events);
    let period_ns = ((control_period_s * 1e9).round() as u64).max(1);

    let mut events = Vec::new();
    let mut failure = None;
    let mut now_ns = 0u64;
    let mut next_cycle_ns = 0u64;
    let mut pending: Option<(u64, f64, f64)> = None;
    let (mut cycles, mut compute_sum) = (0u64, 0.0);
    let (mut max_e, mut max_slip, mut max_v): (f64, f64, f64) = (0.0, 0.0, 0.0);
    loop {
        let truth = plant.state();
        let before = events.len();
        let p = detector.observe(&track, &truth, &mut events);
        max_e = max_e.max(p.lateral_error_m.abs());
        max_slip = max_slip.max(truth.slip_angle_rad.abs());
        max_v = max_v.max(truth.speed_mps);
        if let Some(e) = events[before..].iter().find(|e| {
            matches!(
                e.kind,
                EventKind::OffTrack { .. } | EventKind::LossOfControl { .. }
            )
        }) {
            failure = Some(*e);
            break;
        }
        if sc.is_done(now_ns as f64 * 1e-9, detector.laps()) {
            break;
        }
        if let Some((at_ns, steer, accel)) = pending {
            if now_ns >= at_ns {
                plant.send_command(steer, accel)?;
                pending = None;
            }
        }
        if pending.is_none() && now_ns >= next_cycle_ns {
            let measured = plant.measure();
            let a = policy.act(&vehicle_state(&measured, cycles));
            let tc_s = delays.next_s();
            compute_sum += tc_s;
            cycles += 1;
            let tc_ns = (tc_s * 1e9).round() as u64;
            // A non-finite answer is not sent; the plant holds the previous command.
            if a.is_finite() {
                if tc_ns == 0 {
                    plant.send_command(a.steering_rad, a.accel_mps2)?;
                } else {
                    pending = Some((now_ns + tc_ns, a.steering_rad, a.accel_mps2));
                }
            }
            next_cycle_ns = now_ns + tc_ns.max(period_ns);
        }
        // Step to the next sample, or sooner if the pending command is due before it.
        let mut to = now_ns + SAMPLE_NS;
        if let Some((at_ns, _, _)) = pending {
            to = to.min(at_ns.max(now_ns + 1));
        }
        to = to.min(next_cycle_ns.max(now_ns + 1));
        plant.advance_to(to)?;
        now_ns = to;
    }
    Ok(UnguardedReport {
        laps: detector.laps(),
        progress_m: detector.progress_m(),
        time_s: now_ns as f64 * 1e-9,
        cycles,
        mean_compute_s: if cycles > 0 {
            compute_sum / cycles as f64
        } else {
            0.0
        },
        failure,
        events,
        max_abs_lateral_error_m: max_e,
        max_abs_slip_angle_rad: max_slip,
        max_speed_mps: max_v,
    })
}
