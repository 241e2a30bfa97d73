//! `guard identify`: the guard's vehicle numbers from a drive log (issue 17).
//!
//! From a log of commanded and measured steering, speed and yaw rate ([`log`]) it fits the
//! dead time `t_a`, the steering lag `K_delta`, the steering rate and angle limits where the
//! log reaches them ([`fit`], on the model of [`lag`]), and the steady-state yaw-rate gain over
//! speed (effective wheelbase `L / C_r` and understeer gradient, [`yaw`]). Every figure comes
//! with a 95 % interval and the fit's quality; a figure the log does not determine is refused
//! with the reason ([`Outcome::Refused`]) rather than guessed. [`Identification::config_fragment`]
//! writes what was identified as the guard's own config (`[guard]`, `[guard.model]`), which
//! [`crate::config::RunConfig`] reads directly. docs/identify.md shows it on a plant log.

pub mod fit;
pub mod lag;
pub mod log;
pub mod plot;
pub mod yaw;

use std::fmt::Write as _;

pub use fit::LagFit;
pub use log::{CommandTiming, DriveLog, LogError, LogFormat};
pub use yaw::YawFit;

/// A figure with its 95 % interval `[lo, hi]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub lo: f64,
    pub hi: f64,
    /// Anything the reader should know (how it was found).
    pub note: String,
}

/// A fitted figure, or why the log does not determine it.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome<T> {
    Fitted(T),
    Refused(String),
}

impl<T> Outcome<T> {
    pub fn fitted(&self) -> Option<&T> {
        match self {
            Outcome::Fitted(t) => Some(t),
            Outcome::Refused(_) => None,
        }
    }
}

/// Settings of [`identify`].
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifyOptions {
    /// Largest dead time searched, s.
    pub max_t_a_s: f64,
    /// Range of `K_delta` searched, 1/s.
    pub k_delta_range_per_s: (f64, f64),
    /// Bootstrap replicates (0: linearised intervals only).
    pub bootstrap: usize,
    pub seed: u64,
    /// `K_delta` is refused when its 95 % interval reaches further than this fraction of the
    /// estimate from it.
    pub max_rel_uncertainty: f64,
    /// `t_a` is refused when its 95 % interval reaches further than this from it, s
    /// (default: one sample period of the log).
    pub max_t_a_uncertainty_s: Option<f64>,
    /// Steady windows below this speed are left out of the yaw fit (the plant is kinematic
    /// below 3 m/s; tyre slip is what the fit measures).
    pub min_speed_mps: f64,
    /// The vehicle's wheelbase, m, if known: the fragment then keeps it and fits `c_r`;
    /// otherwise it writes the effective wheelbase with `c_r = 1` (the same model).
    pub wheelbase_m: Option<f64>,
    /// Speed at which the fragment's `c_r` matches the yaw gain, m/s (default: the log's median
    /// speed above `min_speed_mps`).
    pub reference_speed_mps: Option<f64>,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            max_t_a_s: 0.3,
            k_delta_range_per_s: (0.5, 500.0),
            bootstrap: 40,
            seed: 17,
            max_rel_uncertainty: 0.1,
            max_t_a_uncertainty_s: None,
            min_speed_mps: 5.0,
            wheelbase_m: None,
            reference_speed_mps: None,
        }
    }
}

/// What [`identify`] found.
#[derive(Debug, Clone)]
pub struct Identification {
    pub format: LogFormat,
    pub samples: usize,
    pub duration_s: f64,
    pub sample_period_s: f64,
    pub steering: Result<LagFit, String>,
    pub yaw: Result<YawFit, String>,
    pub wheelbase_m: Option<f64>,
}

/// Identifies everything the log determines.
pub fn identify(log: &DriveLog, opts: &IdentifyOptions) -> Identification {
    let steering = fit::fit_lag(
        &log.time_s,
        &log.cmd_steering_rad,
        &log.steering_rad,
        log.command_timing,
        opts,
    );
    let noise = fit::noise_from_second_differences(&log.steering_rad);
    let yaw = match &log.yaw_rate_radps {
        None => Err("no yaw_rate_radps column".to_owned()),
        Some(r) => {
            let mut moving: Vec<f64> = log
                .speed_mps
                .iter()
                .copied()
                .filter(|v| *v >= opts.min_speed_mps)
                .collect();
            moving.sort_by(f64::total_cmp);
            let v_ref = opts
                .reference_speed_mps
                .or_else(|| moving.get(moving.len() / 2).copied())
                .unwrap_or(opts.min_speed_mps);
            let points = yaw::steady_points(
                &log.time_s,
                &log.steering_rad,
                &log.speed_mps,
                r,
                noise,
                opts.min_speed_mps,
            );
            yaw::fit_yaw(points, v_ref, opts)
        }
    };
    Identification {
        format: log.format,
        samples: log.len(),
        duration_s: log.duration_s(),
        sample_period_s: log.sample_period_s(),
        steering,
        yaw,
        wheelbase_m: opts.wheelbase_m,
    }
}

fn show(e: &Estimate, digits: usize) -> String {
    format!(
        "{:.d$}  (95 % [{:.d$}, {:.d$}]{})",
        e.value,
        e.lo,
        e.hi,
        if e.note.is_empty() {
            String::new()
        } else {
            format!("; {}", e.note)
        },
        d = digits
    )
}

impl Identification {
    /// `(key, value or refusal, digits)` of the figures, in report order.
    fn rows(&self) -> Vec<(&'static str, Result<Estimate, String>, usize)> {
        let mut rows = Vec::new();
        let o = |x: &Outcome<Estimate>| match x {
            Outcome::Fitted(e) => Ok(e.clone()),
            Outcome::Refused(r) => Err(r.clone()),
        };
        match &self.steering {
            Ok(f) => {
                rows.push(("t_a_s", o(&f.t_a_s), 4));
                rows.push(("k_delta_per_s", o(&f.k_delta_per_s), 2));
                rows.push(("steering_rate_max_radps", o(&f.steering_rate_max_radps), 3));
                rows.push(("steering_max_rad", o(&f.steering_max_rad), 4));
            }
            Err(e) => {
                for k in [
                    "t_a_s",
                    "k_delta_per_s",
                    "steering_rate_max_radps",
                    "steering_max_rad",
                ] {
                    rows.push((k, Err(e.clone()), 0));
                }
            }
        }
        match &self.yaw {
            Ok(y) => {
                rows.push(("effective_wheelbase_m (L/C_r)", Ok(y.l_eff_m.clone()), 3));
                rows.push(("understeer_rad_per_mps2", o(&y.understeer_rad_per_mps2), 5));
            }
            Err(e) => {
                rows.push(("effective_wheelbase_m (L/C_r)", Err(e.clone()), 0));
                rows.push(("understeer_rad_per_mps2", Err(e.clone()), 0));
            }
        }
        rows
    }

    /// A human-readable report: every figure or its refusal, and the fit quality.
    pub fn report(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "log: {}, {} samples over {:.1} s (median period {:.4} s)",
            self.format.name(),
            self.samples,
            self.duration_s,
            self.sample_period_s
        );
        for (key, r, d) in self.rows() {
            match r {
                Ok(e) => {
                    let _ = writeln!(s, "  {key:<30} {}", show(&e, d));
                }
                Err(why) => {
                    let _ = writeln!(s, "  {key:<30} -- {why}");
                }
            }
        }
        if let Ok(f) = &self.steering {
            let _ = writeln!(
                s,
                "  steering fit: {:.1} % (NRMSE fit), RMS residual {:.2e} rad, measurement noise {:.2e} rad",
                f.fit_percent, f.rms_residual_rad, f.noise_rad
            );
        }
        if let Ok(y) = &self.yaw {
            let _ = writeln!(
                s,
                "  yaw fit: {} steady windows, {:.1} % (NRMSE fit), steering offset {:.4} rad; L/C_r at {:.1} m/s = {}",
                y.points.len(),
                y.fit_percent,
                y.steering_offset_rad,
                y.reference_speed_mps,
                show(&y.l_at_reference_m, 3)
            );
        }
        s
    }

    /// The identified figures as the guard's config (TOML): `[guard]` `t_a_s`,
    /// `steering_max_rad`, `steering_rate_max_radps`; `[guard.model]` `k_delta_per_s`,
    /// `wheelbase_m`, `c_r`. A figure that was refused is written as a comment with the
    /// reason, so the guard keeps its default (or the user's value) for it.
    pub fn config_fragment(&self) -> String {
        let mut s = String::from(
            "# Written by `guard identify`: the vehicle's figures for the guard's config\n\
             # (paste into the config of `guard run`, or load as it is). 95 % intervals in comments;\n\
             # a figure the log did not determine is commented out with the reason.\n",
        );
        let _ = writeln!(
            s,
            "# log: {}, {} samples over {:.1} s",
            self.format.name(),
            self.samples,
            self.duration_s
        );
        let line = |s: &mut String, key: &str, r: &Result<Estimate, String>, d: usize| match r {
            Ok(e) => {
                let _ = writeln!(s, "# 95 % [{:.d$}, {:.d$}]", e.lo, e.hi, d = d + 2);
                let _ = writeln!(s, "{key} = {:.d$}", e.value, d = d + 2);
            }
            Err(why) => {
                let _ = writeln!(s, "# {key}: {why}");
            }
        };
        let rows = self.rows();
        let get = |k: &str| rows.iter().find(|r| r.0 == k).map(|r| (r.1.clone(), r.2));
        s.push_str("\n[guard]\n");
        for k in ["t_a_s", "steering_max_rad", "steering_rate_max_radps"] {
            if let Some((r, d)) = get(k) {
                line(&mut s, k, &r, d);
            }
        }
        s.push_str("\n[guard.model]\n");
        if let Some((r, d)) = get("k_delta_per_s") {
            line(&mut s, "k_delta_per_s", &r, d);
        }
        match &self.yaw {
            Ok(y) => {
                let l = &y.l_at_reference_m;
                if let Some(us) = y.understeer_rad_per_mps2.fitted() {
                    let _ = writeln!(
                        s,
                        "# understeer gradient {:.3e} rad/(m/s^2) (95 % [{:.3e}, {:.3e}]), effective wheelbase \
                         {:.4} m at standstill: the kinematic model matches the yaw gain at {:.1} m/s only",
                        us.value, us.lo, us.hi, y.l_eff_m.value, y.reference_speed_mps
                    );
                }
                let _ = writeln!(
                    s,
                    "# yaw gain r / tan(delta) = v / {:.4} m at {:.1} m/s (95 % [{:.4}, {:.4}] m)",
                    l.value, y.reference_speed_mps, l.lo, l.hi
                );
                match self.wheelbase_m {
                    Some(wb) => {
                        let _ = writeln!(s, "wheelbase_m = {wb}");
                        let _ = writeln!(s, "c_r = {:.6}", wb / l.value);
                    }
                    None => {
                        let _ = writeln!(s, "wheelbase_m = {:.6}", l.value);
                        let _ = writeln!(s, "c_r = 1.0");
                    }
                }
            }
            Err(why) => {
                let _ = writeln!(s, "# wheelbase_m, c_r: {why}");
            }
        }
        s
    }
}
