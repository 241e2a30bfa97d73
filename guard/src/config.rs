//! The live guard's configuration file (`guard run --config FILE`), TOML.
//!
//! The documented example with every key is `guard/config/default.toml`. Every section and every
//! key is optional (defaults below); unknown keys are errors, and every error names the key (and
//! for syntax errors the line).
//!
//! | section | what |
//! | --- | --- |
//! | `[ipc]` | the iceoryx2 domain the plant and the policies run in; how the guard waits |
//! | `[policy]` | the primary policy's name (service `policy/<name>`), an optional backup, the swap health check |
//! | `[precompensator]` | the command rate and whether to spin before each tick |
//! | `[run]` | how long to run, how long to wait for the plant, the stop on SIGINT/SIGTERM |
//! | `[recorder]` | the flight recorder's file |
//! | `[guard]` | the core: Plan B, the delay estimator, envelope, deadlines ([`crate::core::GuardConfig`]) |

use std::path::{Path, PathBuf};

use ipc_schema::service::validate_policy_name;
use ipc_schema::transport::Wake;
use ipc_schema::Domain;
use serde::{Deserialize, Serialize};

use crate::core::{self, GuardConfig};

/// `[ipc]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// The domain (namespace) of the run: the plant and the policies must use the same.
    pub domain: String,
    /// How the guard waits for policy answers and control requests: `busy` (lowest latency,
    /// spins while waiting) or `event` (sleeps on an iceoryx2 event).
    pub wake: String,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            domain: "delayguard".into(),
            wake: "busy".into(),
        }
    }
}

/// `[policy]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicySection {
    /// The policy planned with at start-up (default `mlp`; none with `guard.plan = "a"`, which
    /// asks no policy).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub primary: Option<String>,
    /// The fallback policy (none: the minimum-risk manoeuvre).
    pub backup: Option<String>,
    /// Queries a swap candidate must answer in time with valid values before it is activated.
    pub health_probes: u32,
    /// How long to wait at start-up for the primary to answer a health probe, seconds.
    pub wait_for_primary_s: f64,
}

/// `policy.primary` when the file does not name one.
pub const DEFAULT_PRIMARY: &str = "mlp";

impl PolicySection {
    /// The primary policy's name (`policy.primary`, default [`DEFAULT_PRIMARY`]).
    pub fn primary_name(&self) -> &str {
        self.primary.as_deref().unwrap_or(DEFAULT_PRIMARY)
    }
}

impl Default for PolicySection {
    fn default() -> Self {
        Self {
            primary: None,
            backup: None,
            health_probes: 3,
            wait_for_primary_s: 10.0,
        }
    }
}

/// `[precompensator]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PrecompensatorSection {
    /// Commands published per second (the plant integrates at 1 kHz).
    pub rate_hz: f64,
    /// Spin this long before each tick instead of sleeping, microseconds (0: sleep only;
    /// spinning makes ticks punctual but costs a core).
    pub spin_us: f64,
}

impl Default for PrecompensatorSection {
    fn default() -> Self {
        Self {
            rate_hz: 500.0,
            spin_us: 0.0,
        }
    }
}

/// `[run]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Stop after this long, seconds (0: run until SIGINT/SIGTERM).
    pub duration_s: f64,
    /// How long to wait for the plant's first state at start-up, seconds.
    pub wait_for_plant_s: f64,
    /// On SIGINT/SIGTERM or at the end of `duration_s`: keep planning with the policy's
    /// steering but brake at `guard.minimum_risk.safe_brake_mps2`, for up to this long or until the car
    /// stands, before exiting, seconds (0: exit at once; the plant's own timeout stops it).
    pub brake_on_exit_s: f64,
    /// The guard's clock takes the plant's time from the least-delayed state of this window,
    /// seconds (see `guard::live::plant_clock`): longer is steadier, shorter follows a plant
    /// that runs slower than real time more closely.
    pub clock_window_s: f64,
    /// No new plant state for this long (local time) means the plant is lost, seconds.
    pub plant_timeout_s: f64,
    /// What a lost plant does to the run: `"exit"` ends it at once (`guard run` exits with
    /// status 3) or `"wait"` keeps cycling in the minimum-risk manoeuvre until it is back.
    pub on_plant_lost: OnPlantLost,
}

/// `run.on_plant_lost`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnPlantLost {
    /// End the run (the default: a guard without a plant protects nothing).
    Exit,
    /// Keep cycling (minimum-risk manoeuvre) until a new state arrives.
    Wait,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            duration_s: 0.0,
            wait_for_plant_s: 10.0,
            brake_on_exit_s: 10.0,
            clock_window_s: 2.0,
            plant_timeout_s: 1.0,
            on_plant_lost: OnPlantLost::Exit,
        }
    }
}

/// `[recorder]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderSection {
    /// Where to write the flight record (a bincode stream; `guard replay FILE` reads it).
    /// Absent: no record.
    pub path: Option<PathBuf>,
}

/// The whole file. See the module docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    pub ipc: IpcConfig,
    pub policy: PolicySection,
    pub precompensator: PrecompensatorSection,
    pub run: RunSection,
    pub recorder: RecorderSection,
    pub guard: GuardConfig,
}

/// A configuration error. Every variant names the file, the key or the line.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config file {path}: {source}")]
    Toml {
        path: PathBuf,
        source: Box<toml::de::Error>,
    },
    #[error("config: {field} = {value}: {why}")]
    Field {
        field: String,
        value: String,
        why: String,
    },
    #[error("config: [guard] {0}")]
    Guard(core::ConfigError),
}

fn field_err(field: &str, value: impl std::fmt::Display, why: impl Into<String>) -> ConfigError {
    ConfigError::Field {
        field: field.to_owned(),
        value: value.to_string(),
        why: why.into(),
    }
}

/// The minimum-risk braking the file does not set, derived from the friction it does (issue 9):
/// without `guard.minimum_risk.safe_brake_mps2` (or its old name `guard.mrm_decel_mps2`) the
/// manoeuvre brakes on a straight at `min(friction_margin * friction_mu * g, -accel_min_mps2)`
/// of `[guard.minimum_risk]` and `[guard]`, as `guard sim` derives it from the vehicle (a fixed
/// default of 6 m/s^2 stopped only 84 % of the kills at 72 m/s on the track, 4 m/s^2 only
/// 56-74 % on the bundled tracks; docs/live.md). `min_brake_mps2`, when not given either, is
/// kept at most that.
fn derive_braking(guard: &mut GuardConfig, table: Option<&toml::Table>) {
    let given = |t: Option<&toml::Table>, key: &str| t.is_some_and(|t| t.contains_key(key));
    let mr_table = table
        .and_then(|g| g.get("minimum_risk"))
        .and_then(|t| t.as_table());
    if given(table, "mrm_decel_mps2") || given(mr_table, "safe_brake_mps2") {
        return;
    }
    let accel_min = guard.accel_min_mps2;
    let mr = &mut guard.minimum_risk;
    if !(mr.friction_mu.is_finite() && mr.friction_margin.is_finite() && accel_min.is_finite()) {
        return; // the ranges name the key
    }
    mr.safe_brake_mps2 = mr.straight_brake_within_friction_mps2(-accel_min);
    if !given(mr_table, "min_brake_mps2") {
        mr.min_brake_mps2 = mr.min_brake_mps2.min(mr.safe_brake_mps2);
    }
}

impl RunConfig {
    /// Reads and validates a file. A relative `guard.plan_a.reference_csv` is taken
    /// relative to the file's directory.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        let mut cfg = Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Toml { source, .. } => ConfigError::Toml {
                path: path.to_owned(),
                source,
            },
            e => e,
        })?;
        if let (Some(csv), Some(dir)) = (&cfg.guard.plan_a.reference_csv, path.parent()) {
            if csv.is_relative() {
                cfg.guard.plan_a.reference_csv = Some(dir.join(csv));
            }
        }
        Ok(cfg)
    }

    /// Parses and validates TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let toml_err = |e| ConfigError::Toml {
            path: PathBuf::from("<text>"),
            source: Box::new(e),
        };
        let table: toml::Table = toml::from_str(text).map_err(toml_err)?;
        if let Some(g) = table.get("guard").and_then(|g| g.as_table()) {
            core::check_alias(g).map_err(|e| guard_err(e, &GuardConfig::default()))?;
        }
        let mut cfg: RunConfig = toml::from_str(text).map_err(toml_err)?;
        derive_braking(
            &mut cfg.guard,
            table.get("guard").and_then(|g| g.as_table()),
        );
        cfg.validate()?;
        cfg.guard.resolve_aliases();
        Ok(cfg)
    }

    /// The configuration as TOML (every key).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    pub fn domain(&self) -> Result<Domain, ConfigError> {
        Domain::new(&self.ipc.domain)
            .map_err(|e| field_err("ipc.domain", &self.ipc.domain, e.to_string()))
    }

    pub fn wake(&self) -> Result<Wake, ConfigError> {
        self.ipc
            .wake
            .parse()
            .map_err(|e: String| field_err("ipc.wake", &self.ipc.wake, e))
    }

    /// The pre-compensator's tick period, nanoseconds.
    pub fn tick_period_ns(&self) -> u64 {
        crate::clock::secs_to_ns(1.0 / self.precompensator.rate_hz)
    }

    /// Every value in range ([`crate::ranges`]) and consistent; the error names the first
    /// bad key. The `[guard]` table is checked first, so a bad `guard.dt_s` is reported under
    /// its own name and not as a relation it breaks elsewhere.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.guard
            .validate()
            .map_err(|e| guard_err(e, &self.guard))?;
        self.domain()?;
        self.wake()?;
        if self.guard.plan == core::PlanMode::PlanA {
            // Plan A is the controller: no policy process, a reference path of its own.
            let no_policy = "guard.plan = \"a\" asks no policy (the tube MPC drives); remove it or use plan = \"b\"";
            if let Some(p) = &self.policy.primary {
                return Err(field_err("policy.primary", p, no_policy));
            }
            if let Some(b) = &self.policy.backup {
                return Err(field_err("policy.backup", b, no_policy));
            }
            if !self.guard.plan_a.has_reference() {
                return Err(field_err(
                    "guard.plan_a.reference_track",
                    "(none)",
                    "guard.plan = \"a\" in guard run needs a reference path: set guard.plan_a.reference_track (a bundled track's centre line, e.g. \"rounded_rectangle\") or guard.plan_a.reference_csv (x_m,y_m per line)",
                ));
            }
        }
        let primary = self.policy.primary_name();
        validate_policy_name(primary)
            .map_err(|e| field_err("policy.primary", primary, e.to_string()))?;
        if let Some(b) = &self.policy.backup {
            validate_policy_name(b).map_err(|e| field_err("policy.backup", b, e.to_string()))?;
            if b == primary {
                return Err(field_err(
                    "policy.backup",
                    b,
                    "must differ from policy.primary (a backup is another process)",
                ));
            }
        }
        crate::ranges::check_all(
            crate::ranges::RUN,
            &[
                ("policy.health_probes", f64::from(self.policy.health_probes)),
                ("policy.wait_for_primary_s", self.policy.wait_for_primary_s),
                ("precompensator.rate_hz", self.precompensator.rate_hz),
                ("precompensator.spin_us", self.precompensator.spin_us),
                ("run.duration_s", self.run.duration_s),
                ("run.wait_for_plant_s", self.run.wait_for_plant_s),
                ("run.brake_on_exit_s", self.run.brake_on_exit_s),
                ("run.clock_window_s", self.run.clock_window_s),
                ("run.plant_timeout_s", self.run.plant_timeout_s),
            ],
        )
        .map_err(range_err)?;
        let rate = self.precompensator.rate_hz;
        if 1.0 / rate > self.guard.dt_s {
            return Err(field_err(
                "precompensator.rate_hz",
                rate,
                format!(
                    "must tick at least once per planning period (guard.dt_s = {} s)",
                    self.guard.dt_s
                ),
            ));
        }
        if self.precompensator.spin_us * 1e-6 >= 1.0 / rate {
            return Err(field_err(
                "precompensator.spin_us",
                self.precompensator.spin_us,
                "must be shorter than the tick period",
            ));
        }
        if let Some(p) = &self.recorder.path {
            if p.as_os_str().is_empty() {
                return Err(field_err(
                    "recorder.path",
                    "\"\"",
                    "must not be empty (omit it for no record)",
                ));
            }
        }
        Ok(())
    }
}

fn range_err(e: crate::ranges::RangeError) -> ConfigError {
    ConfigError::Field {
        field: e.key.to_owned(),
        value: crate::ranges::show(e.value),
        why: format!("must be {} in {}", e.what, e.range),
    }
}

/// Names the core's fields with their `guard.` prefix.
fn guard_err(e: core::ConfigError, g: &GuardConfig) -> ConfigError {
    match e {
        core::ConfigError::Field { field, value, why } => ConfigError::Field {
            field: format!("guard.{field}"),
            value,
            why: why.to_owned(),
        },
        core::ConfigError::Delay(d) => {
            field_err("guard.delay", format!("{:?}", g.delay), d.to_string())
        }
        core::ConfigError::Range(r) => ConfigError::Field {
            field: format!("guard.{}", r.key),
            value: crate::ranges::show(r.value),
            why: format!("must be {} in {}", r.what, r.range),
        },
        e => ConfigError::Guard(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        RunConfig::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn the_documented_example_parses_and_equals_the_defaults_it_documents() {
        let text = include_str!("../config/default.toml");
        let cfg = RunConfig::from_toml_str(text).unwrap();
        // The example sets every key to its default, except the domain and the recorder.
        let mut want = RunConfig::default();
        want.ipc.domain = cfg.ipc.domain.clone();
        want.recorder.path = cfg.recorder.path.clone();
        // It names the default primary, which the defaults leave implicit (plan = "a" has none).
        assert_eq!(cfg.policy.primary.as_deref(), Some(DEFAULT_PRIMARY));
        want.policy.primary = cfg.policy.primary.clone();
        assert_eq!(cfg, want);
    }

    /// `plan = "a"` asks no policy and needs a reference path; an inconsistent file is refused
    /// with the key named.
    #[test]
    fn plan_a_refuses_policies_and_needs_a_reference_path() {
        let a = "[guard]\nplan = \"a\"\n";
        let with_track = format!("{a}[guard.plan_a]\nreference_track = \"rounded_rectangle\"\n");
        let cfg = RunConfig::from_toml_str(&with_track).unwrap();
        assert_eq!(cfg.guard.plan, core::PlanMode::PlanA);
        assert!(cfg.policy.primary.is_none());
        let csv = RunConfig::from_toml_str(&format!(
            "{a}[guard.plan_a]\nreference_csv = \"path.csv\"\n"
        ))
        .unwrap();
        assert!(csv.guard.plan_a.reference_csv.is_some());
        for (text, key) in [
            (a.to_string(), "guard.plan_a.reference_track"),
            (
                format!("[policy]\nprimary = \"mlp\"\n{with_track}"),
                "policy.primary",
            ),
            (
                format!("[policy]\nbackup = \"mlp\"\n{with_track}"),
                "policy.backup",
            ),
            (
                format!("{a}[guard.plan_a]\nreference_track = \"nowhere\"\n"),
                "reference_track",
            ),
        ] {
            let e = err(&text);
            assert!(e.contains(key), "{text:?}: {e}");
        }
        // A Plan-B file still defaults its primary.
        assert_eq!(RunConfig::default().policy.primary_name(), "mlp");
    }

    /// The live default braking is the friction's, not a fixed 6 m/s^2 (issue 9): derived from
    /// `[guard.minimum_risk]`'s friction and the envelope's braking unless given.
    #[test]
    fn the_minimum_risk_braking_is_derived_from_the_friction_unless_given() {
        let d = RunConfig::default();
        let derived = d
            .guard
            .minimum_risk
            .straight_brake_within_friction_mps2(-d.guard.accel_min_mps2);
        assert_eq!(d.guard.minimum_risk.safe_brake_mps2, derived);
        assert_eq!(derived, 8.0);
        // A wet road: mu 0.5 brakes at 0.9 * 0.5 * g = 4.41 m/s^2, not more.
        let wet = RunConfig::from_toml_str("[guard.minimum_risk]\nfriction_mu = 0.5\n").unwrap();
        let b = wet.guard.minimum_risk.safe_brake_mps2;
        assert!(
            (b - 0.45 * plant::vehicle::GRAVITY_MPS2).abs() < 1e-12,
            "{b}"
        );
        // Weak brakes: the envelope's accel_min caps it.
        let weak = RunConfig::from_toml_str("[guard]\naccel_min_mps2 = -5.0\n").unwrap();
        assert_eq!(weak.guard.minimum_risk.safe_brake_mps2, 5.0);
        // Very low friction: min_brake follows it down unless given.
        let ice = RunConfig::from_toml_str("[guard.minimum_risk]\nfriction_mu = 0.1\n").unwrap();
        let mr = &ice.guard.minimum_risk;
        assert!(mr.min_brake_mps2 <= mr.safe_brake_mps2 && mr.safe_brake_mps2 < 1.0);
        // Given (under either name), it is kept.
        for text in [
            "[guard.minimum_risk]\nsafe_brake_mps2 = 6.0\nfriction_mu = 0.5\n",
            "[guard]\nmrm_decel_mps2 = 6.0\n",
        ] {
            let c = RunConfig::from_toml_str(text).unwrap();
            assert_eq!(c.guard.safe_brake_mps2(), 6.0, "{text}");
        }
    }

    #[test]
    fn an_empty_file_is_the_defaults() {
        assert_eq!(RunConfig::from_toml_str("").unwrap(), RunConfig::default());
    }

    #[test]
    fn unknown_keys_are_named_with_their_line() {
        let e = err("[run]\nduration_s = 5\ndurration_s = 5\n");
        assert!(e.contains("durration_s"), "{e}");
        assert!(e.contains("line 3"), "{e}");
        let e = err("[guard]\ndt = 0.04\n");
        assert!(e.contains("`dt`"), "{e}");
        let e = err("[nonsense]\n");
        assert!(e.contains("nonsense"), "{e}");
    }

    #[test]
    fn wrong_types_are_named() {
        let e = err("[precompensator]\nrate_hz = \"fast\"\n");
        assert!(e.contains("rate_hz") || e.contains("line 2"), "{e}");
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        for (text, key) in [
            ("[ipc]\ndomain = \"a/b\"", "ipc.domain"),
            ("[ipc]\nwake = \"sometimes\"", "ipc.wake"),
            ("[policy]\nprimary = \"\"", "policy.primary"),
            ("[policy]\nbackup = \"mlp\"", "policy.backup"),
            ("[policy]\nhealth_probes = 0", "policy.health_probes"),
            ("[precompensator]\nrate_hz = 0.5", "precompensator.rate_hz"),
            ("[precompensator]\nrate_hz = 10", "precompensator.rate_hz"),
            ("[precompensator]\nspin_us = 5000", "precompensator.spin_us"),
            ("[run]\nduration_s = -1", "run.duration_s"),
            ("[run]\nclock_window_s = nan", "run.clock_window_s"),
            ("[run]\nclock_window_s = 0", "run.clock_window_s"),
            ("[recorder]\npath = \"\"", "recorder.path"),
            ("[guard]\ndt_s = -0.04", "guard.dt_s"),
            ("[guard]\nhorizon = 0", "guard.horizon"),
            ("[guard]\ndelay = \"psychic\"", "guard.delay"),
            ("[guard.model]\nwheelbase_m = 0", "guard.model.wheelbase_m"),
        ] {
            let e = err(text);
            assert!(e.contains(key), "{text:?}: {e}");
        }
    }

    #[test]
    fn values_that_would_disable_safety_are_refused_under_their_own_key() {
        for (text, key) in [
            (
                "[guard]\nr_ac = 1e300",
                "guard.r_ac = 1e300: must be a number in [0, 1e4]",
            ),
            ("[guard]\nq_ac = 1e308", "guard.q_ac = 1e308"),
            (
                "[guard]\ndt_s = 1e6",
                "guard.dt_s = 1e6: must be a number in [0.001, 1]",
            ),
            // Not reported as the pre-compensator's rate it also breaks.
            ("[guard]\ndt_s = 0", "guard.dt_s = 0:"),
            ("[guard]\nt_a_s = 1e9", "guard.t_a_s"),
            ("[guard]\nstale_state_s = 1e9", "guard.stale_state_s"),
            (
                "[guard]\nhorizon = 65",
                "guard.horizon = 65: must be a whole number in [1, 64]",
            ),
            (
                "[guard.state_check]\nmax_speed_mps = 0",
                "guard.state_check.max_speed_mps",
            ),
            ("[run]\nplant_timeout_s = 0", "run.plant_timeout_s"),
            ("[run]\nbrake_on_exit_s = 1e9", "run.brake_on_exit_s"),
            (
                "[policy]\nwait_for_primary_s = inf",
                "policy.wait_for_primary_s",
            ),
        ] {
            let e = err(text);
            assert!(e.contains(key), "{text:?}: {e}");
        }
    }

    #[test]
    fn on_plant_lost_is_exit_or_wait() {
        let c = RunConfig::from_toml_str("[run]\non_plant_lost = \"wait\"").unwrap();
        assert_eq!(c.run.on_plant_lost, OnPlantLost::Wait);
        let e = err("[run]\non_plant_lost = \"panic\"");
        assert!(e.contains("on_plant_lost") || e.contains("line 2"), "{e}");
    }

    #[test]
    fn round_trips_through_toml() {
        let mut cfg = RunConfig::default();
        cfg.policy.backup = Some("backup_mlp".into());
        cfg.recorder.path = Some("x.dgrec".into());
        cfg.guard.horizon = 20;
        let back = RunConfig::from_toml_str(&cfg.to_toml_string()).unwrap();
        assert_eq!(back, cfg);
    }
}
