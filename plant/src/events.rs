//! Run events: leaving the track, loss of control, laps.
//!
//! - **Off track**: the reference point's lateral error is beyond the bound on either side
//!   (`half_width + margin_m`); one event when it leaves, one when it is back.
//! - **Loss of control** (a spin or a slide): `|slip angle|` or `|heading error|` beyond its
//!   threshold while moving faster than `min_speed_mps` (slip is meaningless at standstill);
//!   one event per episode, re-armed when both are back under the thresholds. By default the
//!   slip is the body slip angle `atan2(v_y, v_x)` of the state. A car turning slowly at full
//!   lock has a body slip without sliding at all (`atan(l_r tan(delta) / L)` at the centre of
//!   mass: up to 0.39 rad for the Prius preset); [`EventDetector::with_vehicle`] subtracts that
//!   geometric part so only sliding counts.
//! - **Lap completed**: the net forward progress along the track since the start of the run
//!   passes another whole lap length. Progress is the sum of wrapped arc-length changes, so
//!   driving backwards subtracts and a lap needs a full loop in the track's direction; a jump of
//!   the projection larger than the car could drive in one sample (the nearest centre-line point
//!   hopping between two close parts of the track) is not counted.

use serde::{Deserialize, Serialize};

use crate::sim::PlantState;
use crate::track::{Projection, Track};
use crate::vehicle::{ModelKind, VehicleParams};

/// Thresholds of the event detector.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EventConfig {
    /// Extra distance beyond the track bound before "off track" (negative: a car half-width,
    /// so a wheel over the line counts).
    pub off_track_margin_m: f64,
    /// `|body slip angle|` beyond which control is lost.
    pub max_slip_angle_rad: f64,
    /// `|heading error|` beyond which control is lost.
    pub max_heading_error_rad: f64,
    /// Loss of control is only judged above this speed.
    pub min_speed_mps: f64,
}

impl Default for EventConfig {
    /// 0 m margin; 0.35 rad (20 deg) of body slip is far past any controlled cornering of
    /// the presets (a few degrees); 1.05 rad (60 deg) heading error is a car turned across
    /// the track.
    fn default() -> Self {
        Self {
            off_track_margin_m: 0.0,
            max_slip_angle_rad: 0.35,
            max_heading_error_rad: 1.05,
            min_speed_mps: 1.0,
        }
    }
}

impl EventConfig {
    /// The first invalid field and why.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !self.off_track_margin_m.is_finite() {
            return Err(("off_track_margin_m", "must be finite".into()));
        }
        for (field, v) in [
            ("max_slip_angle_rad", self.max_slip_angle_rad),
            ("max_heading_error_rad", self.max_heading_error_rad),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err((field, format!("must be a positive finite number, got {v}")));
            }
        }
        if !(self.min_speed_mps.is_finite() && self.min_speed_mps >= 0.0) {
            return Err((
                "min_speed_mps",
                format!(
                    "must be finite and non-negative, got {}",
                    self.min_speed_mps
                ),
            ));
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    OffTrack {
        s_m: f64,
        lateral_error_m: f64,
    },
    BackOnTrack {
        s_m: f64,
    },
    LossOfControl {
        s_m: f64,
        /// The slip judged (net of the geometric part with [`EventDetector::with_vehicle`]).
        slip_angle_rad: f64,
        heading_error_rad: f64,
    },
    LapCompleted {
        lap: u32,
        lap_time_s: f64,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub time_ns: u64,
    #[serde(flatten)]
    pub kind: EventKind,
}

/// Watches a run sample by sample.
#[derive(Clone, Debug)]
pub struct EventDetector {
    cfg: EventConfig,
    last: Option<(u64, f64)>,
    progress_m: f64,
    laps: u32,
    lap_start_ns: u64,
    off_track: bool,
    out_of_control: bool,
    /// `l_r / L` of the vehicle for the geometric (no-slide) body slip; 0 when unknown.
    no_slide_slip_ratio: f64,
}

impl EventDetector {
    pub fn new(cfg: EventConfig) -> Self {
        Self {
            cfg,
            last: None,
            progress_m: 0.0,
            laps: 0,
            lap_start_ns: 0,
            off_track: false,
            out_of_control: false,
            no_slide_slip_ratio: 0.0,
        }
    }

    /// Judges slip net of the body slip the vehicle has without sliding,
    /// `atan(l_r tan(delta_a) / L)` (zero for the kinematic model, whose reference point does
    /// not slip).
    pub fn with_vehicle(mut self, vehicle: &VehicleParams) -> Self {
        self.no_slide_slip_ratio = match vehicle.model {
            ModelKind::Dynamic => vehicle.lr_m / vehicle.wheelbase_m(),
            ModelKind::Kinematic => 0.0,
        };
        self
    }

    /// The slip angle the loss-of-control rule judges (see [`EventDetector::with_vehicle`]).
    pub fn sliding_slip_rad(&self, state: &PlantState) -> f64 {
        state.slip_angle_rad - (self.no_slide_slip_ratio * state.steering_actual_rad.tan()).atan()
    }

    pub fn config(&self) -> &EventConfig {
        &self.cfg
    }

    /// Net forward progress along the track since the first sample, m.
    pub fn progress_m(&self) -> f64 {
        self.progress_m
    }

    pub fn laps(&self) -> u32 {
        self.laps
    }

    pub fn is_off_track(&self) -> bool {
        self.off_track
    }

    /// Whether the projected state is off the track by this detector's bound.
    pub fn off_track_at(&self, p: &Projection) -> bool {
        p.lateral_error_m > p.half_width_left_m + self.cfg.off_track_margin_m
            || p.lateral_error_m < -(p.half_width_right_m + self.cfg.off_track_margin_m)
    }

    /// Projects `state` onto `track`, updates the detector, appends new events to `out`, and
    /// returns the projection (so callers need not project twice).
    pub fn observe(
        &mut self,
        track: &Track,
        state: &PlantState,
        out: &mut Vec<Event>,
    ) -> Projection {
        let p = track.project(state.x_m, state.y_m, state.yaw_rad);
        let t = state.time_ns;

        match self.last {
            None => self.lap_start_ns = t,
            Some((t_prev, s_prev)) => {
                let ds = track.signed_s_difference_m(s_prev, p.s_m);
                let dt_s = t.saturating_sub(t_prev) as f64 * 1e-9;
                // Allow for the speed doubling within the sample, plus a little slack.
                let plausible_m = 2.0 * state.speed_mps.max(1.0) * dt_s + 1.0;
                if ds.abs() <= plausible_m {
                    self.progress_m += ds;
                }
            }
        }
        self.last = Some((t, p.s_m));
        let len = track.length_m();
        while self.progress_m >= (self.laps as f64 + 1.0) * len {
            self.laps += 1;
            out.push(Event {
                time_ns: t,
                kind: EventKind::LapCompleted {
                    lap: self.laps,
                    lap_time_s: t.saturating_sub(self.lap_start_ns) as f64 * 1e-9,
                },
            });
            self.lap_start_ns = t;
        }

        let off = self.off_track_at(&p);
        if off != self.off_track {
            self.off_track = off;
            out.push(Event {
                time_ns: t,
                kind: if off {
                    EventKind::OffTrack {
                        s_m: p.s_m,
                        lateral_error_m: p.lateral_error_m,
                    }
                } else {
                    EventKind::BackOnTrack { s_m: p.s_m }
                },
            });
        }

        let slip = self.sliding_slip_rad(state);
        let lost = state.speed_mps > self.cfg.min_speed_mps
            && (slip.abs() > self.cfg.max_slip_angle_rad
                || p.heading_error_rad.abs() > self.cfg.max_heading_error_rad);
        let recovered = slip.abs() <= self.cfg.max_slip_angle_rad
            && p.heading_error_rad.abs() <= self.cfg.max_heading_error_rad;
        if lost && !self.out_of_control {
            self.out_of_control = true;
            out.push(Event {
                time_ns: t,
                kind: EventKind::LossOfControl {
                    s_m: p.s_m,
                    slip_angle_rad: slip,
                    heading_error_rad: p.heading_error_rad,
                },
            });
        } else if self.out_of_control && recovered {
            self.out_of_control = false;
        }
        p
    }
}
