//! Recording a run: a per-step CSV and a JSON [`Summary`].
//!
//! [`Recorder`] ties them to an [`EventDetector`]: call [`Recorder::step`] once per recorded
//! sample with the plant state; it projects the state onto the track, detects events, writes
//! the CSV row and updates the summary. Statistics are per recorded sample (record at a fixed
//! rate for time averages). The slip angle's maximum is taken only while the car moves faster
//! than the events' `min_speed_mps`: at a standstill `atan2(v_y, v_x)` is the angle of noise
//! (it reads pi/2 for a car that stopped with a sliver of lateral velocity), exactly as the
//! loss-of-control detector ignores it there.

use std::io::Write;

use serde::{Deserialize, Serialize};

use crate::events::{Event, EventConfig, EventDetector, EventKind};
use crate::sim::PlantState;
use crate::track::{Projection, Track};

/// The CSV columns, in order.
pub const CSV_COLUMNS: &[&str] = &[
    "time_s",
    "x_m",
    "y_m",
    "yaw_rad",
    "speed_mps",
    "vx_mps",
    "vy_mps",
    "yaw_rate_radps",
    "steering_actual_rad",
    "slip_angle_rad",
    "cmd_steering_rad",
    "cmd_accel_mps2",
    "safe_stop",
    "s_m",
    "lateral_error_m",
    "heading_error_rad",
    "half_width_left_m",
    "half_width_right_m",
    "off_track",
];

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("writing the run record: {0}")]
    Io(#[from] std::io::Error),
    #[error("writing the summary: {0}")]
    Json(#[from] serde_json::Error),
}

/// Per-step CSV writer (header on creation).
pub struct CsvWriter<W: Write> {
    out: W,
}

impl<W: Write> CsvWriter<W> {
    pub fn new(mut out: W) -> Result<Self, RecordError> {
        writeln!(out, "{}", CSV_COLUMNS.join(","))?;
        Ok(Self { out })
    }

    pub fn write_row(
        &mut self,
        s: &PlantState,
        p: &Projection,
        off_track: bool,
    ) -> Result<(), RecordError> {
        writeln!(
            self.out,
            "{:.9},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.time_ns as f64 * 1e-9,
            s.x_m,
            s.y_m,
            s.yaw_rad,
            s.speed_mps,
            s.vx_mps,
            s.vy_mps,
            s.yaw_rate_radps,
            s.steering_actual_rad,
            s.slip_angle_rad,
            s.applied_steering_rad,
            s.applied_accel_mps2,
            u8::from(s.safe_stop),
            p.s_m,
            p.lateral_error_m,
            p.heading_error_rad,
            p.half_width_left_m,
            p.half_width_right_m,
            u8::from(off_track),
        )?;
        Ok(())
    }

    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.out.flush()?;
        Ok(())
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

/// What a run amounted to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Time from the first to the last recorded sample.
    pub duration_s: f64,
    pub samples: u64,
    pub laps_completed: u32,
    pub lap_times_s: Vec<f64>,
    /// Net forward progress along the track.
    pub distance_m: f64,
    pub off_track_events: u32,
    /// Samples off track times the mean sample interval.
    pub time_off_track_s: f64,
    pub loss_of_control_events: u32,
    pub rms_lateral_error_m: f64,
    pub max_abs_lateral_error_m: f64,
    /// Largest `|slip angle|` while moving faster than the events' `min_speed_mps` (0 if the
    /// car never did).
    pub max_abs_slip_angle_rad: f64,
    pub max_abs_heading_error_rad: f64,
    pub mean_speed_mps: f64,
    pub max_speed_mps: f64,
    /// Every event, in order.
    pub events: Vec<Event>,
}

/// Accumulates a [`Summary`].
#[derive(Clone, Debug, Default)]
pub struct SummaryBuilder {
    first_ns: Option<u64>,
    last_ns: u64,
    samples: u64,
    off_samples: u64,
    sum_sq_lat: f64,
    max_lat: f64,
    max_slip: f64,
    max_heading: f64,
    sum_speed: f64,
    max_speed: f64,
    events: Vec<Event>,
    distance_m: f64,
    /// Slip counts only above this speed, m/s.
    moving_min_speed_mps: f64,
}

impl SummaryBuilder {
    /// A builder that takes the slip angle only above `moving_min_speed_mps`.
    pub fn moving_above(moving_min_speed_mps: f64) -> Self {
        Self {
            moving_min_speed_mps,
            ..Self::default()
        }
    }

    pub fn observe(
        &mut self,
        s: &PlantState,
        p: &Projection,
        off_track: bool,
        new_events: &[Event],
    ) {
        self.first_ns.get_or_insert(s.time_ns);
        self.last_ns = s.time_ns;
        self.samples += 1;
        self.off_samples += u64::from(off_track);
        self.sum_sq_lat += p.lateral_error_m * p.lateral_error_m;
        // f64::max ignores a NaN operand; a NaN state must not hide in the summary.
        self.max_lat = nan_max(self.max_lat, p.lateral_error_m.abs());
        // Slip only while moving (module docs); a NaN slip is kept whatever the speed.
        let moving = s.speed_mps.abs() > self.moving_min_speed_mps || s.speed_mps.is_nan();
        if moving || s.slip_angle_rad.is_nan() {
            self.max_slip = nan_max(self.max_slip, s.slip_angle_rad.abs());
        }
        self.max_heading = nan_max(self.max_heading, p.heading_error_rad.abs());
        self.sum_speed += s.speed_mps;
        self.max_speed = nan_max(self.max_speed, s.speed_mps);
        self.events.extend_from_slice(new_events);
    }

    pub fn set_distance_m(&mut self, d: f64) {
        self.distance_m = d;
    }

    pub fn finish(&self) -> Summary {
        let n = self.samples.max(1) as f64;
        let duration_s = self.last_ns.saturating_sub(self.first_ns.unwrap_or(0)) as f64 * 1e-9;
        let interval_s = if self.samples > 1 {
            duration_s / (self.samples - 1) as f64
        } else {
            0.0
        };
        let mut lap_times_s = Vec::new();
        let (mut off, mut loc) = (0, 0);
        for e in &self.events {
            match e.kind {
                EventKind::LapCompleted { lap_time_s, .. } => lap_times_s.push(lap_time_s),
                EventKind::OffTrack { .. } => off += 1,
                EventKind::LossOfControl { .. } => loc += 1,
                EventKind::BackOnTrack { .. } => {}
            }
        }
        Summary {
            duration_s,
            samples: self.samples,
            laps_completed: lap_times_s.len() as u32,
            lap_times_s,
            distance_m: self.distance_m,
            off_track_events: off,
            time_off_track_s: self.off_samples as f64 * interval_s,
            loss_of_control_events: loc,
            rms_lateral_error_m: (self.sum_sq_lat / n).sqrt(),
            max_abs_lateral_error_m: self.max_lat,
            max_abs_slip_angle_rad: self.max_slip,
            max_abs_heading_error_rad: self.max_heading,
            mean_speed_mps: if self.samples > 0 {
                self.sum_speed / n
            } else {
                0.0
            },
            max_speed_mps: self.max_speed,
            events: self.events.clone(),
        }
    }
}

fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// Events, CSV and summary for one run.
pub struct Recorder<W: Write> {
    detector: EventDetector,
    csv: Option<CsvWriter<W>>,
    summary: SummaryBuilder,
    scratch: Vec<Event>,
}

impl<W: Write> Recorder<W> {
    /// `csv = None` keeps only events and the summary.
    pub fn new(events: EventConfig, csv: Option<W>) -> Result<Self, RecordError> {
        Ok(Self {
            summary: SummaryBuilder::moving_above(events.min_speed_mps),
            detector: EventDetector::new(events),
            csv: csv.map(CsvWriter::new).transpose()?,
            scratch: Vec::new(),
        })
    }

    /// Judges slip net of the vehicle's geometric body slip ([`EventDetector::with_vehicle`]).
    pub fn with_vehicle(mut self, vehicle: &crate::vehicle::VehicleParams) -> Self {
        self.detector = self.detector.with_vehicle(vehicle);
        self
    }

    /// Records one sample; returns the events it raised.
    pub fn step(&mut self, track: &Track, s: &PlantState) -> Result<&[Event], RecordError> {
        self.scratch.clear();
        let p = self.detector.observe(track, s, &mut self.scratch);
        let off = self.detector.is_off_track();
        if let Some(csv) = &mut self.csv {
            csv.write_row(s, &p, off)?;
        }
        self.summary.observe(s, &p, off, &self.scratch);
        self.summary.set_distance_m(self.detector.progress_m());
        Ok(&self.scratch)
    }

    pub fn detector(&self) -> &EventDetector {
        &self.detector
    }

    pub fn summary(&self) -> Summary {
        self.summary.finish()
    }

    /// Flushes the CSV and returns the summary.
    pub fn finish(mut self) -> Result<Summary, RecordError> {
        if let Some(csv) = &mut self.csv {
            csv.flush()?;
        }
        Ok(self.summary.finish())
    }
}

impl Summary {
    pub fn to_json_pretty(&self) -> Result<String, RecordError> {
        Ok(serde_json::to_string_pretty(self)?)
    }
}
