//! The live model-mismatch alarm (issue 17, item 3): compares the guard's model of the
//! vehicle with what the vehicle does, one plant state at a time, and says when they have
//! drifted apart (a steering lag that slowed, a dead time that grew, a yaw response the
//! kinematic model no longer matches).
//!
//! At each measured state `k` the steering is predicted from the previous measured angle
//! through the commands sent over the interval, delayed by `t_a`, with the lag `K_delta` (the
//! model of `crate::identify::lag`, the paper's first-order steering lag); the yaw rate is
//! predicted from the measured angle and speed by the kinematic model, `r = v tan(delta) C_r / L`
//! (paper, Eq. 1). Both errors are weighed against the motion they predict, over an
//! exponential window of `window_s`:
//!
//! ```text
//! steering ratio = sqrt( (E[e_delta^2] - noise^2) / E[(delta_pred - delta_prev)^2] )
//! yaw ratio      = sqrt( (E[e_r^2] - noise_r^2) / E[r_pred^2] )          (above min_speed_mps)
//! ```
//!
//! so the statistic is the share of the motion the model gets wrong, whatever the amount of
//! steering. The alarm raises when a ratio stays above its threshold for `hold_s` and clears
//! when it stays below `clear_fraction` of it as long; without enough motion (the predicted
//! motion below `min_motion_rad` RMS) nothing is judged. With a 40 ms cycle and `K_delta` =
//! 30 1/s, a threshold of 0.2 is passed by a lag 35 % slower than modelled.
//!
//! Not done: online re-estimation of `K_delta` and `t_a` (a plain least-squares fit of the
//! one-interval lag is biased by the measurement noise of its regressor, 17 % at 2 mrad in a
//! first try, so it was left out; `guard identify` on a recorded log is the way to refit).

use serde::{Deserialize, Serialize};

/// `[guard.model_monitor]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MonitorConfig {
    pub enabled: bool,
    /// Time constant of the exponential window, s.
    pub window_s: f64,
    /// Share of the steering motion mispredicted that raises the alarm.
    pub steering_threshold: f64,
    /// Share of the yaw rate mispredicted that raises the alarm.
    pub yaw_threshold: f64,
    /// A ratio must stay beyond its threshold this long to raise (and below to clear), s.
    pub hold_s: f64,
    /// The alarm clears below this fraction of the threshold.
    pub clear_fraction: f64,
    /// Measurement noise allowed on the steering angle, rad.
    pub steering_noise_rad: f64,
    /// Measurement noise allowed on the yaw rate, rad/s.
    pub yaw_noise_radps: f64,
    /// Less predicted steering motion than this (RMS per state) is not judged, rad.
    pub min_motion_rad: f64,
    /// The yaw rate is judged above this speed only, m/s.
    pub min_speed_mps: f64,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            window_s: 2.0,
            steering_threshold: 0.2,
            yaw_threshold: 0.35,
            hold_s: 0.5,
            clear_fraction: 0.7,
            steering_noise_rad: 0.002,
            yaw_noise_radps: 0.005,
            min_motion_rad: 0.003,
            min_speed_mps: 5.0,
        }
    }
}

impl MonitorConfig {
    /// Every number in range; the error names the key (under `model_monitor.`).
    pub fn validate(&self) -> Result<(), (&'static str, &'static str)> {
        let pos = |v: f64, hi: f64| v.is_finite() && v > 0.0 && v <= hi;
        let checks: [(&'static str, bool, &'static str); 9] = [
            (
                "model_monitor.window_s",
                pos(self.window_s, 600.0),
                "must be in (0, 600] s",
            ),
            (
                "model_monitor.steering_threshold",
                pos(self.steering_threshold, 10.0),
                "must be in (0, 10]",
            ),
            (
                "model_monitor.yaw_threshold",
                pos(self.yaw_threshold, 10.0),
                "must be in (0, 10]",
            ),
            (
                "model_monitor.hold_s",
                pos(self.hold_s, 600.0),
                "must be in (0, 600] s",
            ),
            (
                "model_monitor.clear_fraction",
                pos(self.clear_fraction, 1.0),
                "must be in (0, 1]",
            ),
            (
                "model_monitor.steering_noise_rad",
                self.steering_noise_rad.is_finite()
                    && (0.0..=0.5).contains(&self.steering_noise_rad),
                "must be in [0, 0.5] rad",
            ),
            (
                "model_monitor.yaw_noise_radps",
                self.yaw_noise_radps.is_finite() && (0.0..=5.0).contains(&self.yaw_noise_radps),
                "must be in [0, 5] rad/s",
            ),
            (
                "model_monitor.min_motion_rad",
                pos(self.min_motion_rad, 1.0),
                "must be in (0, 1] rad",
            ),
            (
                "model_monitor.min_speed_mps",
                self.min_speed_mps.is_finite() && (0.0..=150.0).contains(&self.min_speed_mps),
                "must be in [0, 150] m/s",
            ),
        ];
        match checks.iter().find(|c| !c.1) {
            Some(&(field, _, why)) => Err((field, why)),
            None => Ok(()),
        }
    }
}

/// The model the monitor checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitoredModel {
    pub t_a_s: f64,
    pub k_delta_per_s: f64,
    /// `L / C_r` of Eq. (1), m.
    pub wheelbase_over_c_r_m: f64,
}

/// Which part of the model drifted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mismatch {
    Steering,
    YawRate,
}

/// What one observation found.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MonitorStatus {
    /// Share of the steering motion mispredicted (NaN until judged).
    pub steering_ratio: f64,
    /// Share of the yaw rate mispredicted (NaN until judged).
    pub yaw_ratio: f64,
    /// The alarm is up.
    pub alarm: bool,
    /// The alarm rose at this observation (with the part that drifted).
    pub raised: Option<MismatchKind>,
    /// The alarm cleared at this observation.
    pub cleared: bool,
}

/// [`Mismatch`] as stored in a status (Copy, Default-able).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MismatchKind(pub Mismatch);

impl MonitorStatus {
    /// A one-line description of a raised alarm, for the flight record.
    pub fn describe(&self) -> Option<String> {
        self.raised.map(|MismatchKind(m)| match m {
            Mismatch::Steering => format!(
                "model mismatch: steering, {:.0} % of the motion mispredicted",
                100.0 * self.steering_ratio
            ),
            Mismatch::YawRate => format!(
                "model mismatch: yaw rate, {:.0} % mispredicted",
                100.0 * self.yaw_ratio
            ),
        })
    }
}

/// The monitor's state.
#[derive(Debug, Clone)]
pub struct ModelMonitor {
    cfg: MonitorConfig,
    model: MonitoredModel,
    last: Option<(u64, f64)>,
    e2: f64,
    m2: f64,
    er2: f64,
    r2: f64,
    beyond_s: f64,
    within_s: f64,
    alarm: bool,
}

/// Sub-step of the prediction through the command history, ns.
const PREDICT_STEP_NS: u64 = 1_000_000;

impl ModelMonitor {
    pub fn new(cfg: MonitorConfig, model: MonitoredModel) -> Self {
        Self {
            cfg,
            model,
            last: None,
            e2: 0.0,
            m2: 0.0,
            er2: 0.0,
            r2: 0.0,
            beyond_s: 0.0,
            within_s: 0.0,
            alarm: false,
        }
    }

    pub fn config(&self) -> &MonitorConfig {
        &self.cfg
    }

    pub fn alarm(&self) -> bool {
        self.alarm
    }

    /// Forgets the history (after a plant restart or a gap).
    pub fn reset(&mut self) {
        *self = Self::new(self.cfg.clone(), self.model);
    }

    /// One measured state at `t_ns`: steering angle, speed, yaw rate. `command_at(t_ns)` is
    /// the steering command sent at or before `t_ns` (None: unknown, the interval is skipped).
    pub fn observe(
        &mut self,
        t_ns: u64,
        steering_rad: f64,
        speed_mps: f64,
        yaw_rate_radps: f64,
        command_at: &dyn Fn(u64) -> Option<f64>,
    ) -> MonitorStatus {
        let mut st = MonitorStatus {
            steering_ratio: f64::NAN,
            yaw_ratio: f64::NAN,
            alarm: self.alarm,
            ..MonitorStatus::default()
        };
        if !(self.cfg.enabled
            && steering_rad.is_finite()
            && speed_mps.is_finite()
            && yaw_rate_radps.is_finite())
        {
            return st;
        }
        let prev = self.last.replace((t_ns, steering_rad));
        let Some((t0, d0)) = prev.filter(|(t0, _)| *t0 < t_ns) else {
            return st;
        };
        let h_s = (t_ns - t0) as f64 * 1e-9;
        if h_s > self.cfg.window_s {
            // A gap longer than the window: start again from this state.
            return st;
        }
        let ta_ns = (self.model.t_a_s * 1e9).round() as u64;
        let k = self.model.k_delta_per_s;
        // Predict through the delayed commands in sub-steps.
        let mut delta = d0;
        let mut t = t0;
        while t < t_ns {
            let dt = PREDICT_STEP_NS.min(t_ns - t);
            let Some(u) = command_at(t.saturating_sub(ta_ns)) else {
                return st;
            };
            delta = u - (u - delta) * (-k * dt as f64 * 1e-9).exp();
            t += dt;
        }
        let w = (-h_s / self.cfg.window_s).exp();
        let e = steering_rad - delta;
        let m = delta - d0;
        self.e2 = w * self.e2 + (1.0 - w) * e * e;
        self.m2 = w * self.m2 + (1.0 - w) * m * m;
        let tan_d = steering_rad.clamp(-1.5, 1.5).tan();
        let judged_yaw = speed_mps >= self.cfg.min_speed_mps;
        if judged_yaw {
            let r_pred = speed_mps * tan_d / self.model.wheelbase_over_c_r_m;
            let er = yaw_rate_radps - r_pred;
            self.er2 = w * self.er2 + (1.0 - w) * er * er;
            self.r2 = w * self.r2 + (1.0 - w) * r_pred * r_pred;
        }
        let n2 = self.cfg.steering_noise_rad.powi(2);
        if self.m2 >= self.cfg.min_motion_rad.powi(2) {
            st.steering_ratio = ((self.e2 - 2.0 * n2).max(0.0) / self.m2).sqrt();
        }
        let y_floor = (self.cfg.min_motion_rad / self.model.wheelbase_over_c_r_m).powi(2);
        if self.r2 > y_floor {
            st.yaw_ratio =
                ((self.er2 - self.cfg.yaw_noise_radps.powi(2)).max(0.0) / self.r2).sqrt();
        }
        let over_steer = st.steering_ratio > self.cfg.steering_threshold;
        let over_yaw = st.yaw_ratio > self.cfg.yaw_threshold;
        // A ratio not judged (NaN) counts as quiet.
        let quiet = |r: f64, limit: f64| r.is_nan() || r <= limit;
        let under = quiet(
            st.steering_ratio,
            self.cfg.clear_fraction * self.cfg.steering_threshold,
        ) && quiet(
            st.yaw_ratio,
            self.cfg.clear_fraction * self.cfg.yaw_threshold,
        );
        if over_steer || over_yaw {
            self.beyond_s += h_s;
            self.within_s = 0.0;
        } else if under {
            self.within_s += h_s;
            self.beyond_s = 0.0;
        }
        if !self.alarm && self.beyond_s >= self.cfg.hold_s {
            self.alarm = true;
            st.raised = Some(MismatchKind(if over_steer {
                Mismatch::Steering
            } else {
                Mismatch::YawRate
            }));
        } else if self.alarm && self.within_s >= self.cfg.hold_s {
            self.alarm = false;
            st.cleared = true;
        }
        st.alarm = self.alarm;
        st
    }
}
