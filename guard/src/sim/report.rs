//! All modes of one scenario, and their output: the table, one JSON object, CSV files.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use super::config::{Mode, SimError, SimSetup};
use super::run::{compute_delay_seed, run_mode, Keep, ModeRun, ModeSummary};

/// The result of `guard sim`: one row per mode, plus what the run was.
#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    pub scenario: String,
    pub track: String,
    pub vehicle: String,
    pub seed: u64,
    pub compute_delay_seed: u64,
    pub target_speed_mps: f64,
    pub t_a_s: f64,
    pub k_delta_plant_per_s: f64,
    pub k_delta_guard_per_s: f64,
    pub horizon: usize,
    pub dt_s: f64,
    pub q_ac: f64,
    pub r_ac: f64,
    pub cycle_period_s: f64,
    pub precompensator_period_s: f64,
    pub constant_bound_s: f64,
    pub modes: Vec<ModeSummary>,
    /// Where the CSV and PNG files went (when written).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub files: Vec<PathBuf>,
}

impl SimReport {
    /// The row of a mode, if it ran.
    pub fn mode(&self, m: Mode) -> Option<&ModeSummary> {
        self.modes.iter().find(|s| s.mode == m)
    }

    /// A fixed-width text table, one row per mode.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "scenario {}: {} on {}, target {} m/s, t_a {} s, K_delta plant {} / guard {} 1/s, seed {}",
            self.scenario,
            self.vehicle,
            self.track,
            self.target_speed_mps,
            self.t_a_s,
            self.k_delta_plant_per_s,
            self.k_delta_guard_per_s,
            self.seed
        );
        let _ = writeln!(
            out,
            "guard: N {} dt {} s Q_ac {} R_ac {}; cycle >= {} s, pre-compensator {} s, constant bound {:.4} s",
            self.horizon,
            self.dt_s,
            self.q_ac,
            self.r_ac,
            self.cycle_period_s,
            self.precompensator_period_s,
            self.constant_bound_s
        );
        out.push_str(&table_rows(&self.modes));
        out.push_str(&fault_rows(&self.modes));
        out.push_str(&world_rows(&self.modes));
        out
    }

    /// A mode's name in the world tables (Plan A's delay modes).
    fn world_label(&self, m: Mode) -> String {
        match m {
            Mode::NoShift => "no compensation".into(),
            Mode::Constant => format!("constant {} s", self.constant_bound_s),
            Mode::Horizon => format!("horizon length {} s", self.horizon as f64 * self.dt_s),
            Mode::Influence => "INFLUENCE".into(),
            Mode::Calibrated => "calibrated INFLUENCE (5 %)".into(),
            m => mode_label(m).into(),
        }
    }

    /// The Markdown table of a scenario with a `[world]` (docs/experiments_ab.md): per mode,
    /// collision, clearances, deviation from the reference, overshoot, goal.
    pub fn world_markdown(&self) -> String {
        let mut out = String::from(
            "| mode | collision | min clearance to obstacles (m) | closest approach to the lead (m) | max deviation (m) | RMS deviation (m) | overshoot (m) | reached the goal | Frenet cycles without a plan | late plans | t_c <= bound |\n",
        );
        out.push_str(
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: |\n",
        );
        let f2 = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
        for r in &self.modes {
            let Some(w) = &r.world else { continue };
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                self.world_label(r.mode),
                w.first_collision_s
                    .map_or("no".to_string(), |t| format!("yes ({t:.2} s)")),
                f2(w.min_obstacle_clearance_m),
                f2(w.min_lead_distance_m),
                f2(w.max_deviation_m),
                f2(w.rms_deviation_m),
                f2(w.overshoot_m),
                w.reached_goal.map_or("-", |g| if g { "yes" } else { "no" }),
                w.frenet_failures.map_or("-".to_string(), |n| n.to_string()),
                r.late_plans.map_or("-".to_string(), |n| n.to_string()),
                r.tc_coverage
                    .map_or("-".to_string(), |c| format!("{:.0} %", 100.0 * c)),
            );
        }
        out
    }
}

/// With a `[world]`, per mode: collision, clearances, deviation from the reference, overshoot,
/// goal. Empty without a world.
pub fn world_rows(rows: &[ModeSummary]) -> String {
    let mut out = String::new();
    if rows.iter().all(|r| r.world.is_none()) {
        return out;
    }
    let f2 = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    let _ = writeln!(out, "world:");
    let _ = writeln!(
        out,
        "{:<11} {:>10} {:>10} {:>9} {:>8} {:>8} {:>9} {:>5} {:>8}",
        "mode",
        "collision",
        "obstacle",
        "lead",
        "max dev",
        "RMS dev",
        "overshoot",
        "goal",
        "frenet"
    );
    let _ = writeln!(
        out,
        "{:<11} {:>10} {:>10} {:>9} {:>8} {:>8} {:>9} {:>5} {:>8}",
        "", "at s", "min m", "min m", "m", "m", "m", "", "no plan"
    );
    for r in rows {
        let Some(w) = &r.world else { continue };
        let line = format!(
            "{:<11} {:>10} {:>10} {:>9} {:>8} {:>8} {:>9} {:>5} {:>8}",
            r.mode.name(),
            w.first_collision_s
                .map_or("no".to_string(), |t| format!("{t:.2}")),
            f2(w.min_obstacle_clearance_m),
            f2(w.min_lead_distance_m),
            f2(w.max_deviation_m),
            f2(w.rms_deviation_m),
            f2(w.overshoot_m),
            w.reached_goal.map_or("-", |g| if g { "yes" } else { "no" }),
            w.frenet_failures.map_or("-".to_string(), |n| n.to_string()),
        );
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

/// What a mode is, in the tables of README.md and docs/experiment.md.
pub fn mode_label(m: Mode) -> &'static str {
    match m {
        Mode::Ideal => "ideal (no delays, policy alone)",
        Mode::Unguarded => "unguarded (delays, policy alone)",
        Mode::Constant => "guard, constant bound",
        Mode::Influence => "guard, INFLUENCE",
        Mode::Calibrated => "guard, calibrated INFLUENCE (5 %)",
        Mode::NoShift => "guard, Plan-B QP without the shift",
        Mode::Horizon => "guard, constant bound of the horizon length",
        Mode::NoQp => "guard, INFLUENCE without the Plan-B QP",
    }
}

impl SimReport {
    /// The Markdown table of README.md and docs/experiment.md (`guard sim --markdown`): one row
    /// per mode. The committed copies are checked against this by `guard/tests/doc_tables.rs`.
    pub fn markdown(&self) -> String {
        if self.modes.iter().any(|m| m.world.is_some()) {
            return self.world_markdown();
        }
        let mut out = String::new();
        out.push_str(
            "| mode | laps | off-track | loss of control | RMS e_y (m) | max e_y (m) | late plans | peak speed (m/s) |\n",
        );
        out.push_str("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
        for r in &self.modes {
            let first = |kind: &str| {
                r.first_failure
                    .filter(|f| f.kind == kind)
                    .map(|f| {
                        let crash = r.end == super::run::EndReason::Crashed;
                        if crash && kind == "off_track" {
                            format!(" (crash, lap {})", f.lap)
                        } else {
                            format!(" (lap {})", f.lap)
                        }
                    })
                    .unwrap_or_default()
            };
            let label = if r.mode == Mode::Constant {
                format!("guard, constant {} s bound", self.constant_bound_s)
            } else {
                mode_label(r.mode).to_string()
            };
            let _ = writeln!(
                out,
                "| {} | {} | {}{} | {}{} | {:.3} | {:.3} | {} | {:.1} |",
                label,
                r.laps,
                r.off_track_events,
                first("off_track"),
                r.loss_of_control_events,
                first("loss_of_control"),
                r.rms_lateral_error_m,
                r.max_lateral_error_m,
                r.late_plans.map_or("-".to_string(), |n| n.to_string()),
                r.max_speed_mps
            );
        }
        out
    }
}

/// After an injected fault (`--fault`), per mode: the guard's reaction, whether and when the
/// car stopped on the track. Empty without faults.
pub fn fault_rows(rows: &[ModeSummary]) -> String {
    let mut out = String::new();
    let Some(first) = rows.iter().find(|r| !r.faults.is_empty()) else {
        return out;
    };
    let names: Vec<String> = first.faults.iter().map(|f| f.to_string()).collect();
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    let _ = writeln!(out, "after the fault ({}):", names.join(", "));
    let _ = writeln!(
        out,
        "{:<11} {:>9} {:>10} {:>12} {:>10} {:>10} {:>16} {:>9}",
        "mode",
        "v (m/s)",
        "reaction s",
        "recovered s",
        "stopped",
        "stop s",
        "max e_y after m",
        "off-track"
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{:<11} {:>9} {:>10} {:>12} {:>10} {:>10} {:>16} {:>9}",
            r.mode.name(),
            opt(r.speed_at_fault_mps),
            opt(r.reaction_s),
            opt(r.recovered_s),
            match r.stopped_on_track {
                Some(true) => "on track",
                Some(false) => "no",
                None => "-",
            },
            opt(r.stop_time_s),
            opt(r.max_lateral_error_after_fault_m),
            r.off_track_events
        );
    }
    out
}

/// The rows alone (also used by the sweep for single cells), without trailing blanks (the docs
/// carry them verbatim).
pub fn table_rows(rows: &[ModeSummary]) -> String {
    let mut out = String::new();
    for line in padded_rows(rows).lines() {
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

fn padded_rows(rows: &[ModeSummary]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<11} {:>4} {:>9} {:>4} {:>8} {:>8} {:>9} {:>8} {:>6} {:>8} {:>15}",
        "mode",
        "laps",
        "off-track",
        "LoC",
        "RMS e_y",
        "max e_y",
        "max slip",
        "effort",
        "late",
        "mean t_c",
        "end"
    );
    let _ = writeln!(
        out,
        "{:<11} {:>4} {:>9} {:>4} {:>8} {:>8} {:>9} {:>8} {:>6} {:>8} {:>15}",
        "", "", "events", "", "m", "m", "deg", "rad/s", "plans", "ms", ""
    );
    for r in rows {
        let end = match (&r.end, &r.first_failure) {
            (super::run::EndReason::Completed, None) => "completed".to_string(),
            (e, Some(f)) => format!(
                "{} lap {}",
                match e {
                    super::run::EndReason::Completed => f.kind,
                    super::run::EndReason::LossOfControl => "LoC",
                    super::run::EndReason::Crashed => "crash",
                    super::run::EndReason::Stopped => "stopped",
                    super::run::EndReason::NonFinite => "NaN",
                    super::run::EndReason::Collision => "collision",
                },
                f.lap
            ),
            (e, None) => format!("{e:?}"),
        };
        let _ = writeln!(
            out,
            "{:<11} {:>4} {:>9} {:>4} {:>8.3} {:>8.3} {:>9.2} {:>8.3} {:>6} {:>8.1} {:>15}",
            r.mode.name(),
            r.laps,
            r.off_track_events,
            r.loss_of_control_events,
            r.rms_lateral_error_m,
            r.max_lateral_error_m,
            r.max_slip_angle_rad.to_degrees(),
            r.steering_effort_radps,
            r.late_plans.map_or("-".to_string(), |n| n.to_string()),
            r.mean_compute_s * 1e3,
            end
        );
    }
    out
}

/// Runs `modes` of the scenario in parallel (each mode is independent and deterministic, so the
/// order of execution does not matter) and returns the report plus each mode's full run.
pub fn run_modes(
    setup: &SimSetup,
    modes: &[Mode],
    keep: Keep,
) -> Result<(SimReport, Vec<ModeRun>), SimError> {
    let runs: Vec<ModeRun> = modes
        .par_iter()
        .map(|&m| run_mode(setup, m, keep))
        .collect::<Result<_, _>>()?;
    let sc = &setup.scenario;
    let report = SimReport {
        scenario: sc.name.clone().unwrap_or_else(|| "<unnamed>".into()),
        track: sc
            .track
            .builtin
            .clone()
            .or_else(|| sc.track.path.as_ref().map(|p| p.display().to_string()))
            .or_else(|| {
                sc.track
                    .oval
                    .as_ref()
                    .map(|_| "a generated oval".to_string())
            })
            .unwrap_or_default(),
        vehicle: sc.vehicle.preset.clone(),
        seed: sc.seed,
        compute_delay_seed: compute_delay_seed(sc.seed),
        target_speed_mps: sc.target_speed_mps,
        t_a_s: sc.t_a_s,
        k_delta_plant_per_s: setup.vehicle.k_delta_per_s,
        k_delta_guard_per_s: setup.guard.model.k_delta_per_s,
        horizon: setup.guard.horizon,
        dt_s: setup.guard.dt_s,
        q_ac: setup.guard.q_ac,
        r_ac: setup.guard.r_ac,
        cycle_period_s: setup.cycle_period_s(),
        precompensator_period_s: setup.settings.precompensator_period_s,
        constant_bound_s: setup.constant_bound_s,
        modes: runs.iter().map(|r| r.summary.clone()).collect(),
        files: Vec::new(),
    };
    Ok((report, runs))
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `<mode>.csv` (per-sample, `plant::record` columns), `<mode>_cycles.csv` (guarded
/// modes: per cycle, measured and estimated computation time), `trace.csv` (every mode's
/// recorded samples, long format) and `summary.json` into `dir`. Returns the paths.
pub fn write_csv(
    dir: &Path,
    report: &SimReport,
    runs: &[ModeRun],
) -> Result<Vec<PathBuf>, SimError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let mut files = Vec::new();
    for r in runs {
        let name = r.summary.mode.name();
        if let Some(csv) = &r.csv {
            let p = dir.join(format!("{name}.csv"));
            std::fs::write(&p, csv).map_err(io_err(&p))?;
            files.push(p);
        }
        if !r.cycles.is_empty() {
            let mut text = String::from("time_s,tc_measured_s,tc_estimate_s,late\n");
            for c in &r.cycles {
                let _ = writeln!(
                    text,
                    "{:.9},{},{},{}",
                    c.time_s,
                    c.tc_measured_s,
                    c.tc_estimate_s,
                    u8::from(c.late)
                );
            }
            let p = dir.join(format!("{name}_cycles.csv"));
            std::fs::write(&p, text).map_err(io_err(&p))?;
            files.push(p);
        }
    }
    let mut text = String::from(
        "mode,time_s,x_m,y_m,distance_m,lateral_error_m,slip_angle_rad,speed_mps,steering_actual_rad\n",
    );
    for r in runs {
        for s in &r.trace {
            let _ = writeln!(
                text,
                "{},{:.6},{},{},{},{},{},{},{}",
                r.summary.mode.name(),
                s.time_s,
                s.x_m,
                s.y_m,
                s.distance_m,
                s.lateral_error_m,
                s.slip_angle_rad,
                s.speed_mps,
                s.steering_actual_rad
            );
        }
    }
    let p = dir.join("trace.csv");
    std::fs::write(&p, text).map_err(io_err(&p))?;
    files.push(p);
    let p = dir.join("summary.json");
    let json = serde_json::to_string_pretty(report).map_err(|e| SimError::Io {
        path: p.clone(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&p, json).map_err(io_err(&p))?;
    files.push(p);
    Ok(files)
}
