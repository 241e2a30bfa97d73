//! Plan A as a planner of the guard core ([`crate::planner::Planner`], `plan = "a"`): the
//! delay-aware robust tube MPC of the paper (Eqs. 2-3) in the same pipeline as Plan B.
//!
//! Per cycle, from the core's shifted state `x̃_0 = x_{t̂_d|t}` (INFLUENCE bound, shift through
//! the buffer: stages 1-2 of [`crate::core`]):
//!
//! 1. project `x̃_0` on the reference path ([`ReferencePath`]) and take `r_0..r_N` along its
//!    speed profile;
//! 2. the tube at `x̃_0` from the offline table ([`TubeTable`], Theorem 1's dependence on
//!    `(θ, v, δ)`): `U ⊖ K Z` and the speed bounds `⊖ Z` by support values;
//! 3. with obstacles ([`ObstacleSource`], asked for the plan's first slot), an IRIS region
//!    seeded at the shifted position (paper: "seeded at the predicted position after t̂_d"),
//!    obstacles inflated by the car's covering disc, the region's planes tightened by the tube's
//!    position support `h_{Z_xy}(a_i)`;
//! 4. the QP ([`super::mpc::solve`]), linearised along the previous solution shifted to this
//!    plan's first slot (warm start of the linearisation; LTV), `x̄_0` fixed to `x̃_0`;
//! 5. slots `ū_k` with `x̄_k` and `K(θ̄_k, v̄_k, δ̄_k)` so the pre-compensator can apply
//!    `u = ū + K (x - x̄)`.
//!
//! No policy is queried ([`PolicyUse::None`]): the MPC is the controller. A failed solve is a
//! [`Fault::PlanFailed`]: nothing is written, the rest of the last plan plays out, then the
//! minimum-risk manoeuvre, as for a failed Plan-B QP. The MPC allocates (nalgebra vectors,
//! clarabel's set-up per solve); it is not on the no-allocation path of Plan B.

use std::path::{Path, PathBuf};

use nalgebra::{DVector, Vector2};
use plant::kinematic::{KinematicParams, KinematicState};
use plant::track::Track;
use serde::{Deserialize, Serialize};

use super::iris::{grow_region, inflate, IrisOptions};
use super::linear_model::{state_of, NX};
use super::mpc::{solve, Linearisation, MpcParams, MpcSolution, Tightening};
use super::polygon::{ConvexPolygon, HalfPlane};
use super::reference::{
    ObstacleSource, ReferencePath, ReferenceProvider, SpeedProfile, StaticObstacles,
};
use super::tube::{TubeParams, TubeTable};
use super::zonotope::Zonotope;
use crate::clock::secs_to_ns;
use crate::core::{GuardConfig, PlanMode};
use crate::plan_buffer::PlanCommand;
use crate::planner::{NominalPlan, PlanInput, Planner, PolicyUse, SlotFeedback, SlotTiming};
use crate::ranges::{Param, Range};
use crate::watchdog::Fault;

/// A state and an input trajectory (the linearisation guess of the LTV model).
type Trajectory = (Vec<DVector<f64>>, Vec<DVector<f64>>);

/// The `[plan_a]` table of the guard's configuration (used when `plan = "a"`). Every field has
/// a default.
///
/// ```toml
/// [plan_a]
/// reference_csv = "path.csv"   # x_m,y_m per line (relative to the scenario's or config's directory)
/// reference_closed = false     # the CSV path is a loop
/// reference_track = "rounded_rectangle"  # or a bundled track's centre line; `guard sim`
///                              # defaults to the scenario's track, `guard run` needs one of the two
/// speed_mps = 8.0              # reference cruise speed
/// lateral_accel_mps2 = 3.0     # reference speed in curves: v^2 |kappa| <= this
/// q_position = 5.0             # Eq. (2) weights (authors: 5 on position, 10 on speed, 1 on inputs)
/// q_heading = 1.0
/// q_speed = 10.0
/// r_accel = 1.0
/// r_steering = 1.0
/// terminal_scale = 1.0         # Q_N = terminal_scale Q
/// w_position_m = 0.081         # W: the p99 one-step residuals of the bundled Prius at dt 0.1 s
/// w_heading_rad = 0.0053       #    (docs/plan_a.md); scale them if dt_s differs
/// w_speed_mps = 0.032
/// w_steering_rad = 0.0001
/// car_radius_m = 1.5           # obstacles are inflated by this covering disc
/// region_half_size_m = 40.0    # IRIS bounding box around the seed
/// linearisation = "trajectory" # or "current_state" (the authors' LTI per cycle)
/// feedback = true              # slots carry x_bar and K: u = u_bar + K (x - x_bar)
/// tube_min_speed_mps = 0.0     # below: the nominal MPC without the tube (start-up, stops)
/// obstacles = [[[22.0, -18.0], [32.0, -18.0], [32.0, -10.0], [22.0, -10.0]]]  # convex, world frame
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanAConfig {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_csv: Option<PathBuf>,
    pub reference_closed: bool,
    /// A bundled track (`plant::track::Track::builtin`) whose centre line is the reference
    /// (used when `reference_csv` is not set).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference_track: Option<String>,
    pub speed_mps: f64,
    pub lateral_accel_mps2: f64,
    pub q_position: f64,
    pub q_heading: f64,
    pub q_speed: f64,
    pub r_accel: f64,
    pub r_steering: f64,
    pub terminal_scale: f64,
    pub w_position_m: f64,
    pub w_heading_rad: f64,
    pub w_speed_mps: f64,
    pub w_steering_rad: f64,
    pub car_radius_m: f64,
    pub region_half_size_m: f64,
    pub linearisation: LinearisationConfig,
    pub feedback: bool,
    /// Below this start speed the MPC plans without the tube (untightened, no ancillary
    /// feedback; default 0: always with the tube). With the p99 W of the bundled Prius the LQR
    /// gain at low speed is so large that `U ⊖ K Z` is empty (docs/plan_a.md, "Departures"), so
    /// without a floor (5 m/s in `guard/config/plan_a_track.toml`) a car could never start
    /// from a standstill.
    pub tube_min_speed_mps: f64,
    pub obstacles: Vec<Vec<[f64; 2]>>,
}

/// `plan_a.linearisation`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearisationConfig {
    Trajectory,
    CurrentState,
}

impl Default for PlanAConfig {
    fn default() -> Self {
        Self {
            reference_csv: None,
            reference_closed: false,
            reference_track: None,
            speed_mps: 8.0,
            lateral_accel_mps2: 3.0,
            q_position: 5.0,
            q_heading: 1.0,
            q_speed: 10.0,
            r_accel: 1.0,
            r_steering: 1.0,
            terminal_scale: 1.0,
            w_position_m: 0.081,
            w_heading_rad: 0.0053,
            w_speed_mps: 0.032,
            w_steering_rad: 1e-4,
            car_radius_m: 1.5,
            region_half_size_m: 40.0,
            linearisation: LinearisationConfig::Trajectory,
            feedback: true,
            tube_min_speed_mps: 0.0,
            obstacles: Vec::new(),
        }
    }
}

const fn real(key: &'static str, range: Range) -> Param {
    Param {
        key,
        range,
        integer: false,
    }
}

/// The valid ranges of `[plan_a]` (style of [`crate::ranges`]; keys relative to `[guard]`).
pub const PLAN_A_RANGES: &[Param] = &[
    real("plan_a.speed_mps", Range::above(0.0, 30.0)),
    real("plan_a.lateral_accel_mps2", Range::above(0.0, 15.0)),
    real("plan_a.q_position", Range::closed(0.0, 1e4)),
    real("plan_a.q_heading", Range::closed(0.0, 1e4)),
    real("plan_a.q_speed", Range::closed(0.0, 1e4)),
    real("plan_a.r_accel", Range::closed(1e-3, 1e4)),
    real("plan_a.r_steering", Range::closed(1e-3, 1e4)),
    real("plan_a.terminal_scale", Range::closed(0.0, 1e3)),
    real("plan_a.w_position_m", Range::above(0.0, 1.0)),
    real("plan_a.w_heading_rad", Range::above(0.0, 0.5)),
    real("plan_a.w_speed_mps", Range::above(0.0, 2.0)),
    real("plan_a.w_steering_rad", Range::above(0.0, 0.5)),
    real("plan_a.car_radius_m", Range::closed(0.0, 10.0)),
    real("plan_a.region_half_size_m", Range::closed(5.0, 1000.0)),
    real("plan_a.tube_min_speed_mps", Range::closed(0.0, 60.0)),
    real("plan_a.obstacle_coordinate_m", Range::closed(-1e7, 1e7)),
];

/// Why Plan A could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum PlanASetupError {
    #[error("guard config: {0}")]
    Range(#[from] crate::ranges::RangeError),
    #[error("guard config: plan_a.{field}: {why}")]
    Field { field: &'static str, why: String },
    #[error("guard config: plan_a: {0}")]
    Reference(#[from] super::reference::ReferenceError),
    #[error("guard config: plan_a: tube: {0}")]
    Tube(#[from] super::tube::TubeError),
}

impl PlanAConfig {
    /// Ranges, the horizon the MPC supports, and the obstacles' shapes; the error names the
    /// field.
    pub fn validate(&self, horizon: usize) -> Result<(), PlanASetupError> {
        crate::ranges::check_all(
            PLAN_A_RANGES,
            &[
                ("plan_a.speed_mps", self.speed_mps),
                ("plan_a.lateral_accel_mps2", self.lateral_accel_mps2),
                ("plan_a.q_position", self.q_position),
                ("plan_a.q_heading", self.q_heading),
                ("plan_a.q_speed", self.q_speed),
                ("plan_a.r_accel", self.r_accel),
                ("plan_a.r_steering", self.r_steering),
                ("plan_a.terminal_scale", self.terminal_scale),
                ("plan_a.w_position_m", self.w_position_m),
                ("plan_a.w_heading_rad", self.w_heading_rad),
                ("plan_a.w_speed_mps", self.w_speed_mps),
                ("plan_a.w_steering_rad", self.w_steering_rad),
                ("plan_a.car_radius_m", self.car_radius_m),
                ("plan_a.region_half_size_m", self.region_half_size_m),
                ("plan_a.tube_min_speed_mps", self.tube_min_speed_mps),
            ],
        )?;
        for o in &self.obstacles {
            for p in o {
                for c in p {
                    crate::ranges::check(PLAN_A_RANGES, "plan_a.obstacle_coordinate_m", *c)?;
                }
            }
        }
        self.obstacle_polygons()?;
        if let Some(name) = &self.reference_track {
            if !Track::builtin_names().contains(&name.as_str()) {
                return Err(PlanASetupError::Field {
                    field: "reference_track",
                    why: format!(
                        "{name:?} is not a bundled track (known: {})",
                        Track::builtin_names().join(", ")
                    ),
                });
            }
        }
        if horizon > super::mpc::MAX_HORIZON {
            return Err(PlanASetupError::Field {
                field: "horizon",
                why: format!(
                    "plan = \"a\" supports horizon up to {} (got {horizon})",
                    super::mpc::MAX_HORIZON
                ),
            });
        }
        Ok(())
    }

    /// The obstacles as convex polygons (the hull of each vertex list; at least 3 vertices
    /// spanning an area).
    pub fn obstacle_polygons(&self) -> Result<Vec<ConvexPolygon>, PlanASetupError> {
        self.obstacles
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let pts: Vec<Vector2<f64>> = o.iter().map(|p| Vector2::new(p[0], p[1])).collect();
                ConvexPolygon::hull(&pts)
                    .ok()
                    .filter(|h| h.area() > 1e-9)
                    .ok_or_else(|| PlanASetupError::Field {
                        field: "obstacles",
                        why: format!("obstacle {i}: need at least 3 vertices spanning an area"),
                    })
            })
            .collect()
    }

    /// Whether a reference path is configured (`reference_csv` or `reference_track`).
    pub fn has_reference(&self) -> bool {
        self.reference_csv.is_some() || self.reference_track.is_some()
    }

    /// The reference path: `reference_csv` (a relative path is taken relative to `base_dir`,
    /// if given), else the centre line of `reference_track`, else of `default_track` (the
    /// scenario's track in `guard sim`). Errors name the field.
    pub fn reference_path(
        &self,
        guard: &GuardConfig,
        base_dir: Option<&Path>,
        default_track: Option<&Track>,
    ) -> Result<ReferencePath, PlanASetupError> {
        let profile = self.speed_profile(guard);
        if let Some(p) = &self.reference_csv {
            let path = match base_dir {
                Some(dir) if p.is_relative() => dir.join(p),
                _ => p.clone(),
            };
            return ReferencePath::from_csv(&path, self.reference_closed, profile).map_err(|e| {
                PlanASetupError::Field {
                    field: "reference_csv",
                    why: e.to_string(),
                }
            });
        }
        let named;
        let track = match (&self.reference_track, default_track) {
            (Some(name), _) => {
                named = Track::builtin(name).map_err(|e| PlanASetupError::Field {
                    field: "reference_track",
                    why: e.to_string(),
                })?;
                &named
            }
            (None, Some(t)) => t,
            (None, None) => {
                return Err(PlanASetupError::Field {
                    field: "reference_track",
                    why: "plan = \"a\" needs a reference path: set guard.plan_a.reference_csv \
                          (x_m,y_m per line) or guard.plan_a.reference_track (a bundled track, \
                          e.g. \"rounded_rectangle\")"
                        .into(),
                })
            }
        };
        ReferencePath::from_track(track, profile).map_err(|e| PlanASetupError::Field {
            field: "reference_track",
            why: e.to_string(),
        })
    }

    /// The reference speed profile (braking and acceleration from the guard's limits, at most
    /// half of them, so the MPC has room to correct).
    pub fn speed_profile(&self, guard: &GuardConfig) -> SpeedProfile {
        SpeedProfile {
            max_speed_mps: self.speed_mps,
            lateral_accel_mps2: self.lateral_accel_mps2,
            accel_mps2: (0.5 * guard.accel_max_mps2).max(0.1),
            brake_mps2: (0.5 * -guard.accel_min_mps2).max(0.1),
        }
    }
}

/// The Plan-A planner (module docs).
pub struct PlanA {
    mpc: MpcParams,
    kin: KinematicParams,
    table: TubeTable,
    reference: ReferencePath,
    obstacles: Box<dyn ObstacleSource>,
    /// A reference replanned every cycle instead of `reference` (none: the fixed path).
    provider: Option<Box<dyn ReferenceProvider>>,
    car: ConvexPolygon,
    region_half_size_m: f64,
    linearisation: Linearisation,
    feedback: bool,
    dt_ns: u64,
    /// The last solution and the start of its first slot (for the next linearisation).
    previous: Option<(u64, MpcSolution)>,
    /// Arc length of the last projection (the next one searches near it).
    last_s_m: Option<f64>,
    scratch: Vec<ConvexPolygon>,
    region_log: Option<RegionLog>,
    /// The controlled stop ([`Planner::begin_stop`]): the deceleration of the reference speed.
    stop_decel_mps2: Option<f64>,
    tube_min_speed_mps: f64,
    /// Solves, failures, IRIS regions (diagnostics).
    pub stats: PlanAStats,
}

/// One kept IRIS region: the cycle's first slot time, the seed (the shifted position) and
/// the region clipped to its bounding box, with the tube's tightening applied.
#[derive(Debug, Clone, PartialEq)]
pub struct KeptRegion {
    pub t_ns: u64,
    pub seed: Vector2<f64>,
    pub region: ConvexPolygon,
}

/// The IRIS regions of the first cycles at or after chosen times (for plots: the paper's
/// Fig. 5), shared between the planner and whoever draws them.
#[derive(Debug, Clone, Default)]
pub struct RegionLog {
    inner: std::sync::Arc<std::sync::Mutex<(Vec<u64>, Vec<KeptRegion>)>>,
}

impl RegionLog {
    /// Keeps one region at the first cycle at or after each of `at_ns`.
    pub fn new(mut at_ns: Vec<u64>) -> Self {
        at_ns.sort_unstable();
        at_ns.dedup();
        at_ns.reverse();
        Self {
            inner: std::sync::Arc::new(std::sync::Mutex::new((at_ns, Vec::new()))),
        }
    }

    /// Whether a region for a cycle at `t_ns` is wanted (then [`RegionLog::keep`] it).
    fn wants(&self, t_ns: u64) -> bool {
        let g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        g.0.last().is_some_and(|&t| t_ns >= t)
    }

    fn keep(&self, r: KeptRegion) {
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        while g.0.last().is_some_and(|&t| r.t_ns >= t) {
            g.0.pop();
        }
        g.1.push(r);
    }

    /// The regions kept so far.
    pub fn regions(&self) -> Vec<KeptRegion> {
        self.inner
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .1
            .clone()
    }
}

/// Counters of the Plan-A planner.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlanAStats {
    pub solves: u64,
    pub failures: u64,
    pub regions: u64,
    pub warm_starts: u64,
    /// Plans made without the tube (start speed below `tube_min_speed_mps`).
    pub untubed: u64,
}

impl PlanA {
    /// Plan A for `guard` (its `[plan_a]`, `dt_s`, `horizon`, limits and model) tracking
    /// `reference` among `obstacles`. Builds the tube table (offline part of Theorem 1).
    pub fn new(
        guard: &GuardConfig,
        reference: ReferencePath,
        obstacles: Box<dyn ObstacleSource>,
    ) -> Result<Self, PlanASetupError> {
        let c = &guard.plan_a;
        c.validate(guard.horizon)?;
        let kin = guard.model.params();
        let mpc = MpcParams {
            horizon: guard.horizon,
            dt_s: guard.dt_s,
            q_diag: [c.q_position, c.q_position, c.q_heading, c.q_speed, 0.0],
            r_diag: [c.r_accel, c.r_steering],
            terminal_scale: c.terminal_scale,
            u_min: [guard.accel_min_mps2, -guard.steering_max_rad],
            u_max: [guard.accel_max_mps2, guard.steering_max_rad],
            v_min_mps: 0.0,
            v_max_mps: guard.state_check.max_speed_mps.min(60.0),
        };
        mpc.validate().map_err(|e| PlanASetupError::Field {
            field: "mpc",
            why: e.to_string(),
        })?;
        let w = Zonotope::from_box(
            &[0.0; NX],
            &[
                c.w_position_m,
                c.w_position_m,
                c.w_heading_rad,
                c.w_speed_mps,
                c.w_steering_rad,
            ],
        )
        .map_err(|e| PlanASetupError::Field {
            field: "w_*",
            why: e.to_string(),
        })?;
        let table = TubeTable::build(
            &kin,
            &w,
            TubeParams {
                dt_s: guard.dt_s,
                min_terms: guard.horizon,
                ..TubeParams::default()
            },
        )?;
        let car = if c.car_radius_m > 0.0 {
            ConvexPolygon::disc_cover(Vector2::zeros(), c.car_radius_m, 16).map_err(|e| {
                PlanASetupError::Field {
                    field: "car_radius_m",
                    why: e.to_string(),
                }
            })?
        } else {
            ConvexPolygon::rectangle(-1e-6, -1e-6, 1e-6, 1e-6).map_err(|e| {
                PlanASetupError::Field {
                    field: "car_radius_m",
                    why: e.to_string(),
                }
            })?
        };
        Ok(Self {
            mpc,
            kin,
            table,
            reference,
            obstacles,
            provider: None,
            car,
            region_half_size_m: c.region_half_size_m,
            linearisation: match c.linearisation {
                LinearisationConfig::Trajectory => Linearisation::Trajectory,
                LinearisationConfig::CurrentState => Linearisation::CurrentState,
            },
            feedback: c.feedback,
            dt_ns: secs_to_ns(guard.dt_s),
            previous: None,
            last_s_m: None,
            scratch: Vec::new(),
            region_log: None,
            stop_decel_mps2: None,
            tube_min_speed_mps: c.tube_min_speed_mps,
            stats: PlanAStats::default(),
        })
    }

    /// Takes the reference states from `provider` every cycle instead of the fixed path.
    pub fn with_reference_provider(mut self, provider: Box<dyn ReferenceProvider>) -> Self {
        self.provider = Some(provider);
        self
    }

    /// Keeps the IRIS regions `log` asks for.
    pub fn set_region_log(&mut self, log: RegionLog) {
        self.region_log = Some(log);
    }

    /// Plan A from `guard.plan_a` alone: the reference of [`PlanAConfig::reference_path`]
    /// and the configured (static) obstacles; `guard run` builds it so.
    pub fn from_config(
        guard: &GuardConfig,
        base_dir: Option<&Path>,
        default_track: Option<&Track>,
    ) -> Result<Self, PlanASetupError> {
        let c = &guard.plan_a;
        c.validate(guard.horizon)?;
        let reference = c.reference_path(guard, base_dir, default_track)?;
        let obstacles = c.obstacle_polygons()?;
        Self::new(guard, reference, Box::new(StaticObstacles(obstacles)))
    }

    /// The reference states `r_0..r_N` from arc length `s0_m`: the path's speed profile
    /// ([`ReferencePath::reference_states`]); during a controlled stop the speed
    /// `min(v_path, max(0, v_0 - a_stop k dt))`, positions spaced by it, so the reference
    /// stands where it reaches zero.
    fn reference_states(&self, s0_m: f64, x0: &KinematicState) -> Vec<DVector<f64>> {
        let (n, dt) = (self.mpc.horizon, self.mpc.dt_s);
        let kin = self.kin;
        let steer = |k: f64| (k * kin.wheelbase_m / kin.c_r).atan();
        let Some(decel) = self.stop_decel_mps2 else {
            return self
                .reference
                .reference_states(s0_m, n, dt, x0.yaw_rad, steer, 1.0);
        };
        let mut out = Vec::with_capacity(n + 1);
        let (mut s, mut yaw_prev) = (s0_m, x0.yaw_rad);
        let v0 = x0.v_mps.max(0.0);
        for k in 0..=n {
            let (x, y, h, kappa, v_path) = self.reference.sample(s);
            let v = v_path.min((v0 - decel * k as f64 * dt).max(0.0));
            let yaw = yaw_prev + plant::track::wrap_angle_rad(h - yaw_prev);
            yaw_prev = yaw;
            out.push(DVector::from_vec(vec![x, y, yaw, v, steer(kappa)]));
            s += v * dt;
        }
        out
    }

    pub fn reference(&self) -> &ReferencePath {
        &self.reference
    }

    pub fn table(&self) -> &TubeTable {
        &self.table
    }

    /// The previous solution moved to a plan starting `steps` slots later (the last state and
    /// input held), as the linearisation trajectory.
    fn guess(&self, first_slot_ns: u64) -> Option<Trajectory> {
        let (t_prev, sol) = self.previous.as_ref()?;
        let n = self.mpc.horizon;
        let dt = self.dt_ns.max(1) as f64;
        let steps = ((first_slot_ns as f64 - *t_prev as f64) / dt).round();
        if !(0.0..n as f64).contains(&steps) || sol.states.len() != n + 1 {
            return None;
        }
        let steps = steps as usize;
        let xs = (0..=n)
            .map(|k| sol.states[(k + steps).min(n)].clone())
            .collect();
        let us = (0..n)
            .map(|k| sol.inputs[(k + steps).min(n - 1)].clone())
            .collect();
        Some((xs, us))
    }
}

/// A linearisation trajectory from `x0` towards the reference: the acceleration that reaches the
/// next reference speed (within `accel_range`), the reference's steady-turn steering.
fn cold_guess(
    kin: &KinematicParams,
    x0: &DVector<f64>,
    reference: &[DVector<f64>],
    dt_s: f64,
    accel_range: (f64, f64),
) -> Trajectory {
    let (lo, hi) = (
        accel_range.0.min(accel_range.1),
        accel_range.0.max(accel_range.1),
    );
    let mut xs = vec![x0.clone()];
    let mut us = Vec::with_capacity(reference.len().saturating_sub(1));
    for r in reference.iter().skip(1) {
        let x = xs.last().expect("x0").clone();
        let a = ((r[3] - x[3]) / dt_s).clamp(lo, hi);
        let u = DVector::from_vec(vec![a, r[4]]);
        xs.push(super::linear_model::step(kin, &x, &u, dt_s));
        us.push(u);
    }
    (xs, us)
}

fn plan_failed(why: &'static str) -> Fault {
    Fault::PlanFailed { planner: "a", why }
}

impl Planner for PlanA {
    fn mode(&self) -> PlanMode {
        PlanMode::PlanA
    }

    fn policy_use(&self) -> PolicyUse {
        PolicyUse::None
    }

    fn slot_timing(&self) -> SlotTiming {
        SlotTiming::Shifted
    }

    fn begin_stop(&mut self, decel_mps2: f64) -> bool {
        self.stop_decel_mps2 = Some(decel_mps2.abs().max(0.1));
        true
    }

    fn plan(&mut self, input: &PlanInput<'_>, out: &mut NominalPlan) -> Result<(), Fault> {
        let n = self.mpc.horizon;
        let x0s = *input.x0;
        let mut x0 = super::linear_model::state_vector(&x0s);
        if x0.iter().any(|v| !v.is_finite()) {
            return Err(plan_failed("start state not finite"));
        }
        // Eq. (1d) clamps the speed at 0: a negative measured speed is noise at standstill, and
        // linearised there the acceleration would have no effect (a zero Jacobian column).
        x0[3] = x0[3].max(0.0);
        // 1. Reference.
        let kin = self.kin;
        let steering = move |k: f64| (k * kin.wheelbase_m / kin.c_r).atan();
        let reference = match &mut self.provider {
            Some(p) => p.reference_states(input.first_slot_ns, &x0s, n, self.mpc.dt_s, &steering),
            None => {
                let s0 = self
                    .reference
                    .project(x0s.x_m, x0s.y_m, self.last_s_m, 30.0);
                self.last_s_m = Some(s0);
                self.reference_states(s0, &x0s)
            }
        };
        if reference.len() != n + 1 || reference.iter().any(|r| r.iter().any(|v| !v.is_finite())) {
            return Err(plan_failed("reference not finite or of the wrong length"));
        }
        // 2. Tube at the start state: inputs and speed tightened by support values.
        let (yaw, v, d) = (x0s.yaw_rad, x0s.v_mps, x0s.delta_a_rad);
        // Below the tube's speed range: the nominal MPC, untightened, without feedback.
        // (A floor of 0 is off: a measured speed of -0.01 m/s at standstill keeps the tube.)
        let tubed = self.tube_min_speed_mps <= 0.0 || v >= self.tube_min_speed_mps;
        if !tubed {
            self.stats.untubed += 1;
        }
        let (u_up, u_down) = if tubed {
            self.table.cell_input_support(v, d)
        } else {
            ([0.0; 2], [0.0; 2])
        };
        let e_v = DVector::from_vec(vec![0.0, 0.0, 0.0, 1.0, 0.0]);
        let v_up = if tubed {
            self.table.cell_support(yaw, v, d, &e_v)
        } else {
            0.0
        };
        // During a controlled stop the lower speed bound v >= 0 is not tightened (departure,
        // docs/plan_a.md): `v >= h_Z(-e_v)` would keep the nominal from stopping, and a car
        // slower than planned is no hazard (the plant does not reverse).
        let v_down = if tubed && self.stop_decel_mps2.is_none() {
            self.table.cell_support(yaw, v, d, &(-e_v))
        } else {
            0.0
        };
        // 3. Free region among the obstacles at the first slot.
        self.scratch.clear();
        self.obstacles
            .obstacles_at(input.first_slot_ns, &mut self.scratch);
        let (planes, plane_tight): (Vec<HalfPlane>, Vec<f64>) = if self.scratch.is_empty() {
            (Vec::new(), Vec::new())
        } else {
            let inflated = inflate(&self.scratch, &[&self.car]);
            let seed = Vector2::new(x0s.x_m, x0s.y_m);
            let h = self.region_half_size_m;
            let bounds = ConvexPolygon::rectangle(seed.x - h, seed.y - h, seed.x + h, seed.y + h)
                .map_err(|_| plan_failed("IRIS bounds"))?;
            let region = grow_region(seed, &inflated, &bounds, &IrisOptions::default())
                .map_err(|_| plan_failed("IRIS: no free region at the shifted position"))?;
            self.stats.regions += 1;
            let tight = region
                .planes
                .iter()
                .map(|p| {
                    if !tubed {
                        return 0.0;
                    }
                    self.table.cell_support(
                        yaw,
                        v,
                        d,
                        &DVector::from_vec(vec![p.a.x, p.a.y, 0.0, 0.0, 0.0]),
                    )
                })
                .collect::<Vec<f64>>();
            if let Some(log) = self
                .region_log
                .as_ref()
                .filter(|l| l.wants(input.first_slot_ns))
            {
                let tightened: Vec<HalfPlane> = region
                    .planes
                    .iter()
                    .zip(&tight)
                    .map(|(p, t)| HalfPlane { a: p.a, b: p.b - t })
                    .collect();
                if let Some(poly) = ConvexPolygon::from_halfplanes(&bounds, &tightened) {
                    log.keep(KeptRegion {
                        t_ns: input.first_slot_ns,
                        seed,
                        region: poly,
                    });
                }
            }
            (region.planes, tight)
        };
        let tightening = Tightening {
            u_up,
            u_down,
            v_up,
            v_down,
            planes: plane_tight,
        };
        // 4. The QP, linearised along the previous solution when it covers this plan.
        let guess = self.guess(input.first_slot_ns);
        if guess.is_some() {
            self.stats.warm_starts += 1;
        }
        // Without a previous solution (the first cycle, after a failure), linearise along a
        // cold start towards the reference instead of holding x̃_0: at standstill, held, the
        // speed clamp of Eq. (1d) leaves the acceleration a one-sided effect and the tightened
        // speed bound v ≥ h_Z(-e_v) can be out of reach.
        let guess = guess.or_else(|| {
            Some(cold_guess(
                &self.kin,
                &x0,
                &reference,
                self.mpc.dt_s,
                (u_down[0] + self.mpc.u_min[0], self.mpc.u_max[0] - u_up[0]),
            ))
        });
        self.stats.solves += 1;
        let sol = solve(
            &self.mpc,
            &self.kin,
            &super::mpc::MpcInput {
                x0: &x0,
                reference: &reference,
                guess: guess.as_ref().map(|(x, u)| (x.as_slice(), u.as_slice())),
                planes: &planes,
                tightening: &tightening,
                linearisation: self.linearisation,
            },
        );
        let sol = match sol {
            Ok(s) => s,
            Err(e) => {
                self.stats.failures += 1;
                self.previous = None;
                tracing::warn!(error = %e, "Plan-A MPC found no plan");
                return Err(plan_failed(match e {
                    super::mpc::MpcError::EmptyBound { .. } => {
                        "tightened bounds empty (the tube is larger than the limits)"
                    }
                    super::mpc::MpcError::Invalid { .. } => "invalid MPC input",
                    super::mpc::MpcError::Solver(_) => "MPC QP not solved",
                }));
            }
        };
        // 5. Slots with the nominal state and the tube gain.
        let measured_speed = input.measured.speed_mps.abs();
        let states: Vec<KinematicState> = sol.states.iter().map(state_of).collect();
        for k in 0..n {
            let u = &sol.inputs[k];
            out.commands[k] = PlanCommand {
                steering_rad: u[1],
                accel_mps2: u[0],
                speed_mps: states[k]
                    .v_mps
                    .abs()
                    .max(states[k + 1].v_mps.abs())
                    .max(measured_speed),
            };
            if self.feedback && tubed {
                let x = &states[k];
                let g = self.table.gain_at(x.yaw_rad, x.v_mps, x.delta_a_rad);
                let mut gain = [[0.0; 5]; 2];
                for (r, row) in gain.iter_mut().enumerate() {
                    for (c, v) in row.iter_mut().enumerate() {
                        *v = g[(r, c)];
                    }
                }
                let start = input
                    .x0_ns
                    .saturating_add(self.dt_ns.saturating_mul(k as u64));
                out.feedback[k] = Some(SlotFeedback {
                    x_bar: *x,
                    x_bar_end: states[k + 1],
                    nominal_start_ns: start,
                    nominal_end_ns: start.saturating_add(self.dt_ns),
                    gain,
                });
            }
        }
        out.len = n;
        let end_kappa = self.kin.curvature_per_m(sol.inputs[n - 1][1]);
        out.set_path(&states, end_kappa);
        self.previous = Some((input.first_slot_ns, sol));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_schema::VehicleState;

    /// The Prius limits of `guard/config/plan_a_track.toml` on `rounded_rectangle`.
    fn prius_config() -> GuardConfig {
        let mut g = GuardConfig {
            plan: PlanMode::PlanA,
            dt_s: 0.1,
            horizon: 20,
            t_a_s: 0.02,
            steering_max_rad: 0.6,
            steering_rate_max_radps: 1.5,
            accel_min_mps2: -8.0,
            accel_max_mps2: 3.0,
            ..GuardConfig::default()
        };
        g.model.wheelbase_m = 2.7;
        g.plan_a.reference_track = Some("rounded_rectangle".into());
        g.plan_a.tube_min_speed_mps = 5.0;
        g
    }

    /// Plans once from the track's start at speed `v`: the plan's nominal speeds and whether
    /// its slots carry the tube feedback.
    fn plan_from(planner: &mut PlanA, v: f64) -> (Vec<f64>, bool) {
        let (x, y, yaw) = Track::builtin("rounded_rectangle").unwrap().point_at(0.0);
        let x0 = KinematicState {
            x_m: x,
            y_m: y,
            yaw_rad: yaw,
            v_mps: v,
            delta_a_rad: 0.0,
        };
        let measured = VehicleState {
            x_m: x,
            y_m: y,
            yaw_rad: yaw,
            speed_mps: v,
            ..VehicleState::default()
        };
        let kin = prius_config().model.params();
        let input = PlanInput {
            model: &kin,
            dt_s: 0.1,
            horizon: 20,
            measured: &measured,
            x0: &x0,
            started_ns: 0,
            x0_ns: 60_000_000,
            first_slot_ns: 40_000_000,
            tc_hat_s: 0.04,
            td_hat_s: 0.06,
            first_steering_range_rad: None,
            rollout: None,
        };
        let mut out = NominalPlan::default();
        planner.plan(&input, &mut out).expect("a plan");
        assert_eq!(out.len, 20);
        let speeds = out.path().iter().map(|s| s.v_mps).collect();
        (speeds, out.feedback[0].is_some())
    }

    /// Why Plan A has a tube speed floor: with the p99 W and the authors' LQR weights the
    /// steering tube `K Z` at 1 m/s is wider than the Prius's whole steering range, while from
    /// 5 m/s on the tightened range is non-empty in every cell.
    #[test]
    fn the_steering_tube_empties_u_at_low_speed_and_leaves_room_from_the_floor_on() {
        let g = prius_config();
        let p = PlanA::from_config(&g, None, None).unwrap();
        for v in [1.0, 2.5, 5.0, 7.5, 10.0, 15.0] {
            let (up, down) = p.table().cell_input_support(v, 0.0);
            let room = 2.0 * g.steering_max_rad - up[1] - down[1];
            println!(
                "v {v:5.1} m/s: K Z steering support +{:.3}/-{:.3} rad, room {room:.3} rad",
                up[1], down[1]
            );
            if v >= g.plan_a.tube_min_speed_mps {
                for d in [-0.3, 0.0, 0.3] {
                    let (up, down) = p.table().cell_input_support(v, d);
                    assert!(
                        2.0 * g.steering_max_rad - up[1] - down[1] > 0.1,
                        "v {v} delta {d}"
                    );
                }
            }
        }
        let (up, down) = p.table().cell_input_support(1.0, 0.0);
        assert!(up[1] + down[1] > 2.0 * g.steering_max_rad);
    }

    /// From a standstill (below the floor) Plan A plans nominally and accelerates; at speed
    /// its slots carry the tube's feedback; a controlled stop plans down to zero speed.
    #[test]
    fn plan_a_starts_from_a_standstill_and_stops_under_control() {
        let g = prius_config();
        let mut p = PlanA::from_config(&g, None, None).unwrap();
        let (v, tubed) = plan_from(&mut p, 0.0);
        assert!(!tubed);
        assert!(v[20] > 1.0, "no acceleration from rest: {v:?}");
        assert_eq!(p.stats.untubed, 1);
        let mut p = PlanA::from_config(&g, None, None).unwrap();
        let (v, tubed) = plan_from(&mut p, 8.0);
        assert!(tubed);
        assert!(v[20] > 6.0, "{v:?}");
        assert!(p.begin_stop(8.0));
        let (v, _) = plan_from(&mut p, 8.0);
        assert!(v[20] < 0.5, "the stop plan does not stop: {v:?}");
        assert!(v.iter().all(|x| *x >= -1e-6), "{v:?}");
    }
}
