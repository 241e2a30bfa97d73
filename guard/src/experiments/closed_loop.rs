//! One closed-loop run of Plan A's nominal MPC with a delay-compensation mode, on the simulated
//! clock (the authors' `mpc_robust.py` loop, Fig. 1's "dual cycle"):
//!
//! 1. a cycle starts at `t_k`: the state `x(t_k)` is measured (exactly: no sensor noise here);
//! 2. the mode gives the compensation time `t̂`: `0` (no compensation), a constant, or an
//!    estimator's bound on this cycle's computation time (INFLUENCE, calibrated);
//! 3. `x(t_k)` is shifted to `t_k + t̂` through the commands already in the buffer (Eq. 1, the
//!    paper's `x_{t̂_d|t}`), the MPC is solved from it;
//! 4. the solve takes `t_c,k` (drawn from a trace, in order, cycled); at `t_k + t_c,k` the plan is
//!    written into the buffer with slot `j` covering `[t_k + t̂ + jΔt, t_k + t̂ + (j+1)Δt)`
//!    (no compensation: from `t_k + t_c,k`, the plan computed for `t_k` applied late); slots
//!    already past when it arrives (`t_c > t̂`, a bound violation) are skipped;
//! 5. the next cycle starts at `t_k + max(t_c,k, t̂)` (wait to alignment; the constant bound
//!    thus replans every `t̂`, as the authors' `wait_time = 0.2`).
//!
//! The plant is Eq. (1) with the steering lag (`plant::kinematic::step_with_lag`, 1 ms steps),
//! applying each command `t_a` after its slot time. **Departures** (documented in
//! docs/experiments_ab.md): the MPC is the nominal one without the tube's tightening and
//! without the feedback `u = ū + K(x − x̄)` between cycles (the buffer's `ū` is applied as is);
//! the obstacle enters as an IRIS region seeded at the shifted position among the obstacles
//! inflated by the car's outline swept over ±`heading_spread_rad` and a margin.

use nalgebra::{DVector, Vector2};
use plant::kinematic::{step_with_lag, KinematicParams, KinematicState};

use crate::estimators::{from_spec, DelayEstimator};
use crate::plan_a::iris::{grow_region, inflate, IrisOptions};
use crate::plan_a::linear_model::state_vector;
use crate::plan_a::mpc::{self, Linearisation, MpcInput, MpcParams, MpcSolution, Tightening};
use crate::plan_a::polygon::ConvexPolygon;
use crate::world::geometry::{Footprint, Pose2};
use crate::world::path::Polyline;
use crate::world::{ClearanceLog, World};

/// How the computation delay is compensated.
#[derive(Debug, Clone, PartialEq)]
pub enum Compensation {
    /// No shift; the plan is applied from when it arrives.
    None,
    /// A constant bound `t̂` (the paper's 0.2 s, or the horizon length).
    Constant(f64),
    /// An estimator's bound (spec of [`crate::estimators::from_spec`], e.g. `influence`).
    Estimator(String),
}

impl Compensation {
    pub fn label(&self) -> String {
        match self {
            Compensation::None => "no compensation".into(),
            Compensation::Constant(c) => format!("constant {c} s"),
            Compensation::Estimator(s) => s.clone(),
        }
    }
}

/// Settings of a run.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    pub kin: KinematicParams,
    pub mpc: MpcParams,
    pub v_ref_mps: f64,
    /// Computation times, used in order and cycled, s.
    pub compute_times_s: Vec<f64>,
    /// Actuation delay `t_a`, s.
    pub t_a_s: f64,
    pub duration_s: f64,
    pub plant_step_s: f64,
    /// Obstacles are inflated by the outline swept over the heading ± this, and the margin.
    pub heading_spread_rad: f64,
    pub margin_m: f64,
    /// Stop when the rear axle is within this of the reference's end.
    pub goal_tolerance_m: f64,
}

/// A recorded instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    pub t_s: f64,
    pub pose: Pose2,
    pub v_mps: f64,
    /// Signed lateral deviation from the reference (left positive).
    pub lateral_m: f64,
    /// Arc length of the projection on the reference.
    pub s_m: f64,
}

/// One cycle's delay figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    pub t_s: f64,
    pub compute_s: f64,
    pub compensation_s: f64,
    pub solved: bool,
}

/// What a run produced.
#[derive(Debug, Clone)]
pub struct LoopResult {
    pub label: String,
    pub log: ClearanceLog,
    pub trace: Vec<TracePoint>,
    pub cycles: Vec<CycleRecord>,
    pub solve_failures: usize,
    /// Cycles whose computation time exceeded the compensation time.
    pub bound_violations: usize,
    pub reached_goal: bool,
}

/// A plan in flight: arrival time, start of its first slot, inputs `(a, δ)` per slot.
type Pending = (f64, f64, Vec<(f64, f64)>);

#[derive(Debug, Clone, Copy)]
struct Cmd {
    from_s: f64,
    accel_mps2: f64,
    steer_rad: f64,
}

fn command_at(cmds: &[Cmd], t: f64) -> (f64, f64) {
    cmds.iter()
        .rev()
        .find(|c| c.from_s <= t + 1e-12)
        .map_or((0.0, 0.0), |c| (c.accel_mps2, c.steer_rad))
}

/// Eq. (1) from `x` at `from_s` to `to_s` through the buffered commands (applied `t_a` late).
fn shift(
    kin: &KinematicParams,
    cmds: &[Cmd],
    x: &KinematicState,
    from_s: f64,
    to_s: f64,
    t_a: f64,
    h: f64,
) -> KinematicState {
    let mut s = *x;
    let mut t = from_s;
    while t < to_s - 1e-12 {
        let dt = h.min(to_s - t);
        let (a, d) = command_at(cmds, t - t_a);
        s = step_with_lag(kin, &s, d, a, dt);
        t += dt;
    }
    s
}

pub fn unwrap_near(yaw: f64, near: f64) -> f64 {
    near + (yaw - near + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI
}

/// The outline swept over headings `yaw ± spread` about the reference point, in the world
/// frame's orientation (for inflating obstacles).
fn swept_outline(fp: &Footprint, yaw: f64, spread: f64) -> ConvexPolygon {
    let mut pts = Vec::new();
    for k in 0..=6 {
        let th = yaw - spread + 2.0 * spread * k as f64 / 6.0;
        pts.extend_from_slice(fp.at(&Pose2::new(0.0, 0.0, th)).vertices());
    }
    ConvexPolygon::hull(&pts).expect("finite outline")
}

/// Where the MPC's reference comes from each cycle.
pub trait ReferenceSource {
    /// Reference states `r_0..r_N` (`[x, y, θ, v, δ]`) for a horizon starting at the shifted
    /// state `xs`, which is the predicted state at absolute time `t_s`; `world` is as measured
    /// at the cycle's start `t_meas_s`.
    fn reference(
        &mut self,
        t_s: f64,
        t_meas_s: f64,
        xs: &KinematicState,
        world: &World,
        mpc: &MpcParams,
    ) -> Vec<DVector<f64>>;
}

/// A fixed path tracked at a reference speed; points spaced `min(v + 1, v_ref)·Δt` from the
/// projection of the shifted position (the authors' `mpc_robust.py`).
pub struct PathReference {
    pub path: Polyline,
    pub v_ref_mps: f64,
}

impl ReferenceSource for PathReference {
    fn reference(
        &mut self,
        _t_s: f64,
        _t_meas_s: f64,
        xs: &KinematicState,
        _world: &World,
        mpc: &MpcParams,
    ) -> Vec<DVector<f64>> {
        let pr = self.path.project(&Vector2::new(xs.x_m, xs.y_m));
        let spacing = (xs.v_mps + 1.0).min(self.v_ref_mps) * mpc.dt_s;
        let mut yaw_prev = xs.yaw_rad;
        (0..=mpc.horizon)
            .map(|j| {
                let p = self.path.pose_at(pr.s_m + spacing * j as f64);
                let yaw = unwrap_near(p.yaw_rad, yaw_prev);
                yaw_prev = yaw;
                DVector::from_vec(vec![p.x_m, p.y_m, yaw, self.v_ref_mps, 0.0])
            })
            .collect()
    }
}

/// Run `comp` on `world` along the fixed `reference` from `start` (at rest).
pub fn run(
    cfg: &LoopConfig,
    comp: &Compensation,
    world: &World,
    reference: &Polyline,
    start: &Pose2,
) -> Result<LoopResult, String> {
    let mut src = PathReference {
        path: reference.clone(),
        v_ref_mps: cfg.v_ref_mps,
    };
    run_with(cfg, comp, world, &mut src, reference, start)
}

/// Run `comp` with references from `src`; deviations are measured against `measure_on`.
pub fn run_with(
    cfg: &LoopConfig,
    comp: &Compensation,
    world: &World,
    src: &mut dyn ReferenceSource,
    reference: &Polyline,
    start: &Pose2,
) -> Result<LoopResult, String> {
    if cfg.compute_times_s.is_empty()
        || cfg
            .compute_times_s
            .iter()
            .any(|t| !(t.is_finite() && *t >= 0.0))
    {
        return Err("compute_times_s: empty or not finite and non-negative".into());
    }
    let mut est: Option<Box<dyn DelayEstimator + Send>> = match comp {
        Compensation::Estimator(spec) => Some(from_spec(spec).map_err(|e| e.to_string())?),
        _ => None,
    };
    let mut world = world.clone();
    let dt = cfg.mpc.dt_s;
    let h = cfg.plant_step_s;
    let mut x = KinematicState {
        x_m: start.x_m,
        y_m: start.y_m,
        yaw_rad: start.yaw_rad,
        ..KinematicState::default()
    };
    let mut cmds: Vec<Cmd> = Vec::new();
    let mut log = ClearanceLog::new(20);
    let mut trace = Vec::new();
    let mut cycles = Vec::new();
    let mut failures = 0;
    let mut violations = 0;
    let mut prev: Option<MpcSolution> = None;
    let mut pending: Option<Pending> = None;
    let mut next_cycle_s = 0.0;
    let mut k_cycle = 0usize;
    let end = reference.points().last().copied().expect("two points");
    let steps = (cfg.duration_s / h).round() as usize;
    let bounds_half_m = 25.0;
    let mut reached = false;
    for i in 0..=steps {
        let t = i as f64 * h;
        // 1. A plan arrives.
        if let Some((arrive, slot0, ref us)) = pending {
            if t + 1e-12 >= arrive {
                cmds.retain(|c| c.from_s < arrive.max(slot0) - 1e-12);
                for (j, (a, d)) in us.iter().enumerate() {
                    let from = slot0 + j as f64 * dt;
                    let until = from + dt;
                    if until <= arrive + 1e-12 {
                        continue;
                    }
                    cmds.push(Cmd {
                        from_s: from.max(arrive),
                        accel_mps2: *a,
                        steer_rad: *d,
                    });
                }
                // Keep the buffer short: drop commands superseded long ago.
                let cutoff = t - 1.0;
                let keep_from = cmds.iter().rposition(|c| c.from_s <= cutoff).unwrap_or(0);
                cmds.drain(..keep_from);
                pending = None;
            }
        }
        // 2. A cycle starts.
        if pending.is_none() && t + 1e-12 >= next_cycle_s {
            let tc = cfg.compute_times_s[k_cycle % cfg.compute_times_s.len()];
            k_cycle += 1;
            let that = match comp {
                Compensation::None => 0.0,
                Compensation::Constant(c) => *c,
                Compensation::Estimator(_) => est.as_ref().expect("estimator").bound_s(),
            };
            let xs = shift(&cfg.kin, &cmds, &x, t, t + that, cfg.t_a_s, 0.01);
            let refs = src.reference(t + that, t, &xs, &world, &cfg.mpc);
            let sol = solve_cycle(
                cfg,
                world.obstacles(),
                world.ego_footprint(),
                &refs,
                &xs,
                prev.as_ref(),
                bounds_half_m,
            );
            let solved = sol.is_some();
            let us: Vec<(f64, f64)> = match &sol {
                Some(s) => s.inputs.iter().map(|u| (u[0], u[1])).collect(),
                None => {
                    failures += 1;
                    // A failed solve keeps the previous plan's remaining slots.
                    Vec::new()
                }
            };
            if let Some(s) = sol {
                prev = Some(s);
            }
            if tc > that + 1e-12 && !matches!(comp, Compensation::None) {
                violations += 1;
            }
            cycles.push(CycleRecord {
                t_s: t,
                compute_s: tc,
                compensation_s: that,
                solved,
            });
            let arrive = t + tc;
            let slot0 = match comp {
                Compensation::None => arrive,
                _ => t + that,
            };
            if us.is_empty() {
                pending = None;
            } else {
                pending = Some((arrive, slot0, us));
            }
            if let Some(e) = est.as_mut() {
                e.observe(tc).map_err(|e| e.to_string())?;
            }
            next_cycle_s = t + tc.max(that);
        }
        // 3. Record.
        let pose = Pose2::new(x.x_m, x.y_m, x.yaw_rad);
        log.record(t, &world, &pose);
        if i % 20 == 0 {
            let pr = reference.project(&pose.position());
            trace.push(TracePoint {
                t_s: t,
                pose,
                v_mps: x.v_mps,
                lateral_m: pr.lateral_m,
                s_m: pr.s_m,
            });
        }
        if (pose.position() - end).norm() < cfg.goal_tolerance_m {
            reached = true;
            break;
        }
        // 4. The plant.
        let (a, d) = command_at(&cmds, t - cfg.t_a_s);
        x = step_with_lag(&cfg.kin, &x, d, a, h);
        world.step(t, h);
    }
    Ok(LoopResult {
        label: comp.label(),
        log,
        trace,
        cycles,
        solve_failures: failures,
        bound_violations: violations,
        reached_goal: reached,
    })
}

fn solve_cycle(
    cfg: &LoopConfig,
    obstacles: &[ConvexPolygon],
    fp: &Footprint,
    refs: &[DVector<f64>],
    xs: &KinematicState,
    prev: Option<&MpcSolution>,
    bounds_half_m: f64,
) -> Option<MpcSolution> {
    let pos = Vector2::new(xs.x_m, xs.y_m);
    let swept = swept_outline(fp, xs.yaw_rad, cfg.heading_spread_rad);
    let margin = ConvexPolygon::disc_cover(Vector2::zeros(), cfg.margin_m, 8).ok()?;
    let inflated = inflate(obstacles, &[&swept, &margin]);
    let bounds = ConvexPolygon::rectangle(
        pos.x - bounds_half_m,
        pos.y - bounds_half_m,
        pos.x + bounds_half_m,
        pos.y + bounds_half_m,
    )
    .ok()?;
    // Seed in an inflated obstacle (already too close): no region, the MPC tracks only.
    let planes = if obstacles.is_empty() {
        Vec::new()
    } else {
        match grow_region(pos, &inflated, &bounds, &IrisOptions::default()) {
            Ok(r) => r.planes,
            Err(_) => Vec::new(),
        }
    };
    let x0 = state_vector(xs);
    let shifted = prev.map(|p| p.shifted());
    let guess = shifted.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice()));
    let tightening = Tightening::default();
    let input = MpcInput {
        x0: &x0,
        reference: refs,
        guess,
        planes: &planes,
        tightening: &tightening,
        linearisation: Linearisation::Trajectory,
    };
    match mpc::solve(&cfg.mpc, &cfg.kin, &input) {
        Ok(s) => Some(s),
        Err(_) => {
            // Retry without the warm start (a stale guess can make the region infeasible).
            let input = MpcInput {
                guess: None,
                ..input
            };
            mpc::solve(&cfg.mpc, &cfg.kin, &input).ok()
        }
    }
}
