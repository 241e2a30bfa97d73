//! The kill sweep (`guard killsweep`, issue 9): the policy killed (`crash`) at evenly spread
//! times over one lap of a scenario, on several tracks, and how often the minimum-risk
//! manoeuvre stops the car on the track.
//!
//! For each track the scenario is run once without a fault for one lap (its lap time `T`);
//! then once per kill `i = 0..n`, the policy killed at `(i + 1/2) T / n` and the run going on
//! until the car has stood for 5 s (the scenario's laps are raised so that no run ends first).
//! Every run is a pure function of the scenario and the kill time (simulated clock, seeded).

use plant::scenario::Scenario;
use rayon::prelude::*;
use serde::Serialize;

use super::config::{Mode, SimError, SimSetup};
use super::fault::{FaultKind, InjectedFault};
use super::run::{run_mode, EndReason, Keep};
use crate::minimum_risk::Strategy;

/// Lateral acceleration above which a kill counts as mid-corner, m/s².
pub const MID_CORNER_MPS2: f64 = 5.0;

/// What to sweep.
#[derive(Debug, Clone)]
pub struct KillSweep {
    pub scenario: Scenario,
    /// Builtin track names (each replaces the scenario's track).
    pub tracks: Vec<String>,
    /// Kills per lap.
    pub kills: usize,
    pub strategies: Vec<Strategy>,
    pub mode: Mode,
    /// `minimum_risk.safe_brake_mps2` for every run (`None`: the scenario's).
    pub safe_brake_mps2: Option<f64>,
    /// Give the manoeuvre each track's centre line as its map (`[guard.sim]
    /// minimum_risk_track_map`; `false`: the scenario's own setting).
    pub map: bool,
    /// Run only these kills of the lap's `kills` (indices `i` of `(i + 1/2) T / kills`; `None`:
    /// all), e.g. a CI subset that keeps the kill times of the full sweep.
    pub only: Option<Vec<usize>>,
}

/// One kill.
#[derive(Debug, Clone, Serialize)]
pub struct KillRun {
    pub track: String,
    pub strategy: Strategy,
    pub kill_s: f64,
    pub speed_at_kill_mps: f64,
    pub lateral_accel_at_kill_mps2: f64,
    pub stopped_on_track: bool,
    pub stop_time_s: Option<f64>,
    pub max_lateral_error_after_kill_m: f64,
    pub loss_of_control: bool,
    pub end: EndReason,
}

/// One track and strategy.
#[derive(Debug, Clone, Serialize)]
pub struct KillRow {
    pub track: String,
    pub strategy: Strategy,
    pub lap_time_s: f64,
    pub kills: usize,
    pub stopped_on_track: usize,
    pub mid_corner_kills: usize,
    pub mid_corner_stopped_on_track: usize,
    pub max_speed_at_kill_mps: f64,
    pub max_lateral_error_after_kill_m: f64,
    pub max_stop_time_s: Option<f64>,
    pub mean_stop_time_s: Option<f64>,
}

/// The sweep's result.
#[derive(Debug, Clone, Serialize)]
pub struct KillSweepReport {
    pub scenario: String,
    pub mode: Mode,
    /// The override of `minimum_risk.safe_brake_mps2`, if any.
    pub safe_brake_mps2: Option<f64>,
    /// Whether the manoeuvre had the track's centre line as its map.
    pub map: bool,
    pub rows: Vec<KillRow>,
    pub runs: Vec<KillRun>,
}

fn strategy_name(s: Strategy) -> &'static str {
    match s {
        Strategy::FollowPath => "follow_path",
        Strategy::HoldSteering => "hold_steering",
    }
}

fn setup_for(sc: &Scenario, track: &str, map: bool) -> Result<SimSetup, SimError> {
    let mut sc = sc.clone();
    sc.track.builtin = Some(track.to_string());
    sc.track.path = None;
    let mut s = SimSetup::from_scenario(sc)?;
    if map {
        s.use_track_map()?;
    }
    Ok(s)
}

/// One fault-free lap: its time, s.
fn lap_time_s(setup: &SimSetup, mode: Mode) -> Result<f64, SimError> {
    let mut s = setup.clone();
    s.scenario.laps = Some(1);
    s.faults.clear();
    let r = run_mode(&s, mode, Keep::default())?.summary;
    r.lap_times_s.first().copied().ok_or_else(|| SimError::Field {
        field: "track".into(),
        reason: format!(
            "{}: the fault-free run did not complete a lap (end {:?}), so there is no lap to spread the kills over",
            s.scenario.track.builtin.as_deref().unwrap_or("?"),
            r.end
        ),
    })
}

/// Runs the sweep (in parallel).
pub fn run_killsweep(k: &KillSweep) -> Result<KillSweepReport, SimError> {
    if k.kills == 0 {
        return Err(SimError::Field {
            field: "kills".into(),
            reason: "must be at least 1".into(),
        });
    }
    let setups: Vec<(String, SimSetup, f64)> = k
        .tracks
        .par_iter()
        .map(|t| {
            let s = setup_for(&k.scenario, t, k.map)?;
            let lap = lap_time_s(&s, k.mode)?;
            Ok((t.clone(), s, lap))
        })
        .collect::<Result<_, SimError>>()?;
    if let Some(i) = k.only.iter().flatten().find(|&&i| i >= k.kills) {
        return Err(SimError::Field {
            field: "only".into(),
            reason: format!(
                "kill {i} is not one of the {} kills (0..{})",
                k.kills, k.kills
            ),
        });
    }
    let mut jobs = Vec::new();
    for (ti, (_, _, lap)) in setups.iter().enumerate() {
        for &st in &k.strategies {
            for i in (0..k.kills).filter(|i| k.only.as_ref().is_none_or(|o| o.contains(i))) {
                jobs.push((ti, st, (i as f64 + 0.5) * lap / k.kills as f64));
            }
        }
    }
    let runs: Vec<KillRun> = jobs
        .par_iter()
        .map(|&(ti, strategy, kill_s)| {
            let (track, base, _) = &setups[ti];
            let mut s = base.clone();
            // Never end on laps before the car stops.
            s.scenario.laps = Some(1000);
            s.scenario.duration_s = Some(kill_s + 120.0);
            s.guard.minimum_risk.strategy = strategy;
            if let Some(b) = k.safe_brake_mps2 {
                s.guard.minimum_risk.safe_brake_mps2 = b;
                s.guard.minimum_risk.min_brake_mps2 = s.guard.minimum_risk.min_brake_mps2.min(b);
                s.guard.validate()?;
            }
            s.faults = vec![InjectedFault {
                kind: FaultKind::Crash,
                at_s: kill_s,
            }];
            let r = run_mode(&s, k.mode, Keep::default())?.summary;
            Ok(KillRun {
                track: track.clone(),
                strategy,
                kill_s,
                speed_at_kill_mps: r.speed_at_fault_mps.unwrap_or(f64::NAN),
                lateral_accel_at_kill_mps2: r.lateral_accel_at_fault_mps2.unwrap_or(f64::NAN),
                stopped_on_track: r.stopped_on_track == Some(true),
                stop_time_s: r.stop_time_s,
                max_lateral_error_after_kill_m: r
                    .max_lateral_error_after_fault_m
                    .unwrap_or(f64::NAN),
                loss_of_control: r.loss_of_control_events > 0,
                end: r.end,
            })
        })
        .collect::<Result<_, SimError>>()?;
    let mut rows = Vec::new();
    for (track, _, lap) in &setups {
        for &st in &k.strategies {
            let rs: Vec<&KillRun> = runs
                .iter()
                .filter(|r| &r.track == track && r.strategy == st)
                .collect();
            let mid: Vec<&&KillRun> = rs
                .iter()
                .filter(|r| r.lateral_accel_at_kill_mps2.abs() > MID_CORNER_MPS2)
                .collect();
            let stops: Vec<f64> = rs.iter().filter_map(|r| r.stop_time_s).collect();
            rows.push(KillRow {
                track: track.clone(),
                strategy: st,
                lap_time_s: *lap,
                kills: rs.len(),
                stopped_on_track: rs.iter().filter(|r| r.stopped_on_track).count(),
                mid_corner_kills: mid.len(),
                mid_corner_stopped_on_track: mid.iter().filter(|r| r.stopped_on_track).count(),
                max_speed_at_kill_mps: rs.iter().map(|r| r.speed_at_kill_mps).fold(0.0, f64::max),
                max_lateral_error_after_kill_m: rs
                    .iter()
                    .map(|r| r.max_lateral_error_after_kill_m)
                    .fold(0.0, f64::max),
                max_stop_time_s: stops.iter().copied().reduce(f64::max),
                mean_stop_time_s: (!stops.is_empty())
                    .then(|| stops.iter().sum::<f64>() / stops.len() as f64),
            });
        }
    }
    Ok(KillSweepReport {
        scenario: k
            .scenario
            .name
            .clone()
            .unwrap_or_else(|| "<unnamed>".into()),
        mode: k.mode,
        safe_brake_mps2: k.safe_brake_mps2,
        map: setups.iter().any(|(_, s, _)| s.track_map.is_some()),
        rows,
        runs,
    })
}

impl KillSweepReport {
    /// The table (Markdown).
    pub fn table(&self) -> String {
        let mut out = String::from(
            "| track | strategy | lap (s) | kills | stopped on track | mid-corner kills on track | max speed at kill (m/s) | max \\|e_y\\| after kill (m) | stop time mean / max (s) |\n| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n",
        );
        let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
        for r in &self.rows {
            out.push_str(&format!(
                "| {} | {} | {:.1} | {} | {} ({:.0} %) | {} of {} | {:.1} | {:.2} | {} / {} |\n",
                r.track,
                strategy_name(r.strategy),
                r.lap_time_s,
                r.kills,
                r.stopped_on_track,
                100.0 * r.stopped_on_track as f64 / r.kills.max(1) as f64,
                r.mid_corner_stopped_on_track,
                r.mid_corner_kills,
                r.max_speed_at_kill_mps,
                r.max_lateral_error_after_kill_m,
                opt(r.mean_stop_time_s),
                opt(r.max_stop_time_s),
            ));
        }
        out
    }

    /// The kills that did not stop on the track.
    pub fn failures(&self) -> impl Iterator<Item = &KillRun> {
        self.runs.iter().filter(|r| !r.stopped_on_track)
    }
}

/// The bundled tracks the sweep uses by default (the headline's first).
pub const DEFAULT_TRACKS: &[&str] = &["modena_2019", "berlin_2018", "handling_track"];
