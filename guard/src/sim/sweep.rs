//! The robustness sweep (issue 6, part 6): many variations of a base scenario, every mode on
//! each, success rate per mode.
//!
//! # Grid file (TOML)
//!
//! ```toml
//! base = "closed_track.toml"      # the base scenario, relative to this file
//! modes = ["ideal", "unguarded", "constant", "influence", "calibrated"]   # default: those five
//! seeds = [1, 2, 3]               # each cell runs once per seed (default: the base's seed)
//! set = { laps = 2 }              # applied to every cell (optional)
//!
//! [[group]]
//! name = "t_a"                    # one group per axis
//! set = { }                       # applied to every cell of this group (optional)
//! cells = [                       # each cell: scenario fields to change (dotted keys allowed)
//!   { t_a_s = 0.0 },
//!   { t_a_s = 0.04 },
//!   { vehicle.preset = "prius", guard.friction_mu = 1.7 },
//! ]
//! ```
//!
//! A cell is the base scenario's TOML with the grid's `set`, the group's `set` and the cell's own
//! table written over it (tables merge key by key, except that a table with a `kind`, such as
//! `compute_delay`, replaces the old one whole; anything else replaces), then parsed and
//! validated like any scenario file, so an unknown or out-of-range field is an error naming it.
//! A run *succeeds* when it has no off-track event, no loss of control and completes the
//! scenario's laps (see `ModeSummary::success`).
//!
//! Cells run in parallel (rayon), each mode of each cell and seed independently; results do not
//! depend on the order (every run is a pure function of its scenario).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plant::scenario::Scenario;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::config::{Mode, SimError, SimSetup};
use super::run::{run_mode, EndReason, Keep};

/// The grid file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridFile {
    pub base: PathBuf,
    #[serde(default)]
    pub modes: Option<Vec<String>>,
    #[serde(default)]
    pub seeds: Option<Vec<u64>>,
    #[serde(default)]
    pub set: toml::Table,
    #[serde(rename = "group")]
    pub groups: Vec<GroupSpec>,
}

/// One axis of the sweep.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupSpec {
    pub name: String,
    #[serde(default)]
    pub set: toml::Table,
    pub cells: Vec<toml::Table>,
}

/// A grid file resolved: the base scenario's raw TOML and every cell.
#[derive(Debug, Clone)]
pub struct Grid {
    pub path: PathBuf,
    pub base_path: PathBuf,
    pub modes: Vec<Mode>,
    pub seeds: Vec<u64>,
    pub groups: Vec<Group>,
}

#[derive(Debug, Clone)]
pub struct Group {
    pub name: String,
    pub cells: Vec<Cell>,
}

/// One variation: its label (the fields it changes) and its scenario.
#[derive(Debug, Clone)]
pub struct Cell {
    pub label: String,
    pub scenario: Scenario,
}

fn grid_err(path: &Path, reason: impl Into<String>) -> SimError {
    SimError::Grid {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Writes `over` into `base`, merging tables key by key; a table with a `kind` key (a tagged
/// choice such as `compute_delay`) replaces the old one whole, since the other kind's fields
/// would not belong to it.
pub fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) if !o.contains_key("kind") => {
                merge(b, o)
            }
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// `a.b=1, c="x"`: the leaves of a table, dotted.
pub fn label(t: &toml::Table) -> String {
    fn walk(prefix: &str, t: &toml::Table, out: &mut Vec<String>) {
        for (k, v) in t {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(sub) => walk(&key, sub, out),
                toml::Value::String(s) => out.push(format!("{key}={s}")),
                other => out.push(format!("{key}={other}")),
            }
        }
    }
    let mut parts = Vec::new();
    walk("", t, &mut parts);
    if parts.is_empty() {
        "base".into()
    } else {
        parts.join(", ")
    }
}

impl Grid {
    /// Reads a grid file and builds (and validates) every cell's scenario.
    pub fn load(path: &Path) -> Result<Grid, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let file: GridFile = toml::from_str(&text).map_err(|e| grid_err(path, e.to_string()))?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let base_path = if file.base.is_relative() {
            dir.join(&file.base)
        } else {
            file.base.clone()
        };
        let base_text = std::fs::read_to_string(&base_path).map_err(|source| SimError::Read {
            path: base_path.clone(),
            source,
        })?;
        let base: toml::Table = toml::from_str(&base_text)
            .map_err(|e| grid_err(&base_path, format!("base scenario: {e}")))?;
        let base_dir = base_path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let base_seed = base
            .get("seed")
            .and_then(toml::Value::as_integer)
            .unwrap_or(0)
            .max(0) as u64;
        let modes = match &file.modes {
            None => Mode::DEFAULT.to_vec(),
            Some(list) => {
                let mut out = Vec::new();
                for m in list {
                    let m = Mode::parse(m)?;
                    if !out.contains(&m) {
                        out.push(m);
                    }
                }
                out
            }
        };
        if modes.is_empty() {
            return Err(grid_err(path, "modes: give at least one"));
        }
        let seeds = file.seeds.clone().unwrap_or_else(|| vec![base_seed]);
        if seeds.is_empty() {
            return Err(grid_err(path, "seeds: give at least one"));
        }
        if file.groups.is_empty() {
            return Err(grid_err(path, "no [[group]]"));
        }
        let mut groups = Vec::new();
        for g in &file.groups {
            if g.cells.is_empty() {
                return Err(grid_err(path, format!("group {:?} has no cells", g.name)));
            }
            let mut cells = Vec::new();
            for c in &g.cells {
                let mut t = base.clone();
                merge(&mut t, &file.set);
                merge(&mut t, &g.set);
                merge(&mut t, c);
                let lab = label(c);
                let mut sc: Scenario =
                    toml::Value::Table(t)
                        .try_into()
                        .map_err(|e: toml::de::Error| {
                            grid_err(path, format!("group {:?}, cell {lab}: {e}", g.name))
                        })?;
                if let Some(m) = &mut sc.compute_delay {
                    m.resolve_relative_to(&base_dir);
                }
                sc.base_dir = Some(base_dir.clone());
                sc.validate()
                    .map_err(|e| grid_err(path, format!("group {:?}, cell {lab}: {e}", g.name)))?;
                cells.push(Cell {
                    label: lab,
                    scenario: sc,
                });
            }
            groups.push(Group {
                name: g.name.clone(),
                cells,
            });
        }
        Ok(Grid {
            path: path.to_path_buf(),
            base_path,
            modes,
            seeds,
            groups,
        })
    }

    /// Mode runs the sweep makes.
    pub fn runs(&self) -> usize {
        self.groups.iter().map(|g| g.cells.len()).sum::<usize>()
            * self.seeds.len()
            * self.modes.len()
    }
}

/// One mode on one cell and seed.
#[derive(Debug, Clone, Serialize)]
pub struct RunOutcome {
    pub seed: u64,
    pub mode: Mode,
    pub success: bool,
    pub laps: u32,
    pub end: EndReason,
    pub max_lateral_error_m: f64,
    /// With a `[world]`: whether the outline touched an obstacle or the lead, and the
    /// smallest signed distance to either (m).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub collision: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub min_clearance_m: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CellResult {
    pub label: String,
    pub runs: Vec<RunOutcome>,
}

impl CellResult {
    /// Runs of `mode` that collided (over the seeds; `[world]` scenarios).
    pub fn collisions(&self, mode: Mode) -> usize {
        self.runs
            .iter()
            .filter(|r| r.mode == mode && r.collision == Some(true))
            .count()
    }

    /// Successful runs of `mode` (over the seeds).
    pub fn successes(&self, mode: Mode) -> usize {
        self.runs
            .iter()
            .filter(|r| r.mode == mode && r.success)
            .count()
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct GroupResult {
    pub name: String,
    pub cells: Vec<CellResult>,
}

impl GroupResult {
    /// Successful cell runs (cells times seeds) of `mode`.
    pub fn successes(&self, mode: Mode) -> usize {
        self.cells.iter().map(|c| c.successes(mode)).sum()
    }

    /// Collided cell runs of `mode`.
    pub fn collisions(&self, mode: Mode) -> usize {
        self.cells.iter().map(|c| c.collisions(mode)).sum()
    }

    /// Mean of the max lateral error over the successful runs of `mode` (`None`: none).
    pub fn mean_max_lateral_error_m(&self, mode: Mode) -> Option<f64> {
        mean(
            self.cells
                .iter()
                .flat_map(|c| &c.runs)
                .filter(|r| r.mode == mode && r.success)
                .map(|r| r.max_lateral_error_m),
        )
    }
}

fn mean(it: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = it.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The sweep's result.
#[derive(Debug, Clone, Serialize)]
pub struct SweepReport {
    pub grid: PathBuf,
    pub base: PathBuf,
    pub modes: Vec<Mode>,
    pub seeds: Vec<u64>,
    pub groups: Vec<GroupResult>,
    /// Likely mistakes that are not errors (a computation-time trace in milliseconds), once
    /// per cell that has them, as `group "NAME", cell LABEL: WARNING` (the same checks as
    /// `guard sim`'s).
    pub warnings: Vec<String>,
}

impl SweepReport {
    /// Cell runs per group (cells times seeds).
    pub fn group_runs(&self, g: &GroupResult) -> usize {
        g.cells.len() * self.seeds.len()
    }

    pub fn total_runs(&self) -> usize {
        self.groups.iter().map(|g| self.group_runs(g)).sum()
    }

    pub fn total_successes(&self, mode: Mode) -> usize {
        self.groups.iter().map(|g| g.successes(mode)).sum()
    }

    /// Per group and overall: successful runs out of all, per mode (Markdown).
    pub fn summary_markdown(&self) -> String {
        let mut out = String::new();
        let _ = write!(out, "| group | cell runs |");
        for m in &self.modes {
            let _ = write!(out, " {m} |");
        }
        out.push('\n');
        let _ = write!(out, "| --- | ---: |");
        for _ in &self.modes {
            out.push_str(" ---: |");
        }
        out.push('\n');
        let mut row = |name: &str, n: usize, counts: Vec<usize>| {
            let _ = write!(out, "| {name} | {n} |");
            for c in counts {
                let _ = write!(out, " {c} ({:.0}%) |", 100.0 * c as f64 / n.max(1) as f64);
            }
            out.push('\n');
        };
        for g in &self.groups {
            row(
                &g.name,
                self.group_runs(g),
                self.modes.iter().map(|&m| g.successes(m)).collect(),
            );
        }
        row(
            "**all**",
            self.total_runs(),
            self.modes
                .iter()
                .map(|&m| self.total_successes(m))
                .collect(),
        );
        out
    }

    /// Whether the runs had a `[world]` (collisions are counted).
    pub fn has_world(&self) -> bool {
        self.groups
            .iter()
            .flat_map(|g| &g.cells)
            .flat_map(|c| &c.runs)
            .any(|r| r.collision.is_some())
    }

    /// `[world]` sweeps: per group and overall, collided runs out of all, per mode; then per
    /// cell, collisions out of the seeds and the smallest clearance over them (Markdown).
    pub fn collisions_markdown(&self) -> String {
        let mut out = String::new();
        let header = |out: &mut String, first: &str| {
            let _ = write!(out, "| {first} | runs |");
            for m in &self.modes {
                let _ = write!(out, " {m} |");
            }
            out.push_str("\n| --- | ---: |");
            for _ in &self.modes {
                out.push_str(" ---: |");
            }
            out.push('\n');
        };
        header(&mut out, "group");
        for g in &self.groups {
            let n = self.group_runs(g);
            let _ = write!(out, "| {} | {n} |", g.name);
            for &m in &self.modes {
                let _ = write!(out, " {} |", g.collisions(m));
            }
            out.push('\n');
        }
        let _ = write!(out, "| **all** | {} |", self.total_runs());
        for &m in &self.modes {
            let c: usize = self.groups.iter().map(|g| g.collisions(m)).sum();
            let _ = write!(
                out,
                " {c} ({:.0}%) |",
                100.0 * c as f64 / self.total_runs().max(1) as f64
            );
        }
        out.push_str("\n\n");
        let _ = writeln!(
            out,
            "Per cell: collisions out of {} seeds, and the smallest clearance (m) over them.\n",
            self.seeds.len()
        );
        header(&mut out, "cell");
        for g in &self.groups {
            for c in &g.cells {
                let _ = write!(out, "| `{}` | {} |", c.label, self.seeds.len());
                for &m in &self.modes {
                    let min = c
                        .runs
                        .iter()
                        .filter(|r| r.mode == m)
                        .filter_map(|r| r.min_clearance_m)
                        .fold(f64::INFINITY, f64::min);
                    let _ = write!(out, " {} ({min:.2}) |", c.collisions(m));
                }
                out.push('\n');
            }
        }
        out
    }

    /// Per group: the mean max lateral error of each mode's successful runs (Markdown).
    pub fn lateral_error_markdown(&self) -> String {
        let mut out = String::new();
        let _ = write!(out, "| group |");
        for m in &self.modes {
            let _ = write!(out, " {m} |");
        }
        out.push('\n');
        out.push_str("| --- |");
        for _ in &self.modes {
            out.push_str(" ---: |");
        }
        out.push('\n');
        for g in &self.groups {
            let _ = write!(out, "| {} |", g.name);
            for &m in &self.modes {
                match g.mean_max_lateral_error_m(m) {
                    Some(v) => {
                        let _ = write!(out, " {v:.3} |");
                    }
                    None => out.push_str(" - |"),
                }
            }
            out.push('\n');
        }
        out
    }

    /// Every cell: successes per mode out of the seeds (Markdown, one table per group).
    pub fn cells_markdown(&self) -> String {
        let mut out = String::new();
        for g in &self.groups {
            let _ = writeln!(
                out,
                "**{}** (successes out of {} seeds)\n",
                g.name,
                self.seeds.len()
            );
            let _ = write!(out, "| cell |");
            for m in &self.modes {
                let _ = write!(out, " {m} |");
            }
            out.push('\n');
            out.push_str("| --- |");
            for _ in &self.modes {
                out.push_str(" ---: |");
            }
            out.push('\n');
            for c in &g.cells {
                let _ = write!(out, "| `{}` |", c.label);
                for &m in &self.modes {
                    let _ = write!(out, " {} |", c.successes(m));
                }
                out.push('\n');
            }
            out.push('\n');
        }
        out
    }
}

/// Runs every cell, seed and mode in parallel; `progress` is called once per finished mode run.
pub fn run_sweep(grid: &Grid, progress: &(dyn Fn() + Sync)) -> Result<SweepReport, SimError> {
    // One job per (group, cell, seed, mode); each builds its own setup (cheap next to a run).
    let mut jobs = Vec::new();
    for (gi, g) in grid.groups.iter().enumerate() {
        for (ci, _) in g.cells.iter().enumerate() {
            for &seed in &grid.seeds {
                for &mode in &grid.modes {
                    jobs.push((gi, ci, seed, mode));
                }
            }
        }
    }
    let outcomes: Vec<((usize, usize), RunOutcome, Vec<String>)> = jobs
        .par_iter()
        .map(|&(gi, ci, seed, mode)| {
            let cell = &grid.groups[gi].cells[ci];
            let mut sc = cell.scenario.clone();
            sc.seed = seed;
            let setup = SimSetup::from_scenario(sc).map_err(|e| {
                grid_err(
                    &grid.path,
                    format!("group {:?}, cell {}: {e}", grid.groups[gi].name, cell.label),
                )
            })?;
            let run = run_mode(&setup, mode, Keep::default())?;
            progress();
            let s = run.summary;
            let warnings = setup
                .warnings
                .iter()
                .map(|w| format!("group {:?}, cell {}: {w}", grid.groups[gi].name, cell.label))
                .collect();
            Ok((
                (gi, ci),
                RunOutcome {
                    seed,
                    mode,
                    success: s.success,
                    laps: s.laps,
                    end: s.end,
                    max_lateral_error_m: s.max_lateral_error_m,
                    collision: s.world.as_ref().map(|w| w.collision),
                    min_clearance_m: s.world.as_ref().and_then(|w| {
                        match (w.min_obstacle_clearance_m, w.min_lead_distance_m) {
                            (Some(a), Some(b)) => Some(a.min(b)),
                            (a, b) => a.or(b),
                        }
                    }),
                },
                warnings,
            ))
        })
        .collect::<Result<_, SimError>>()?;
    let mut groups: Vec<GroupResult> = grid
        .groups
        .iter()
        .map(|g| GroupResult {
            name: g.name.clone(),
            cells: g
                .cells
                .iter()
                .map(|c| CellResult {
                    label: c.label.clone(),
                    runs: Vec::new(),
                })
                .collect(),
        })
        .collect();
    // Jobs run in any order; the warnings are listed once each, in grid order.
    let mut warnings: Vec<((usize, usize), String)> = Vec::new();
    for ((gi, ci), o, ws) in outcomes {
        groups[gi].cells[ci].runs.push(o);
        for w in ws {
            if !warnings.iter().any(|(_, x)| *x == w) {
                warnings.push(((gi, ci), w));
            }
        }
    }
    warnings.sort_by_key(|(at, _)| *at);
    Ok(SweepReport {
        grid: grid.path.clone(),
        base: grid.base_path.clone(),
        modes: grid.modes.clone(),
        seeds: grid.seeds.clone(),
        groups,
        warnings: warnings.into_iter().map(|(_, w)| w).collect(),
    })
}
