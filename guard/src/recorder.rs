//! The flight recorder: one record per guard cycle, in checksummed frames.
//!
//! # File format (version 2)
//!
//! A sequence of frames. Each frame is
//!
//! ```text
//! length   u32, little endian: bytes of the payload, at most MAX_FRAME_BYTES (1 MiB)
//! crc32    u32, little endian: CRC-32 (IEEE) of the payload
//! payload  `length` bytes: bincode 2 (serde, standard configuration)
//! ```
//!
//! The first frame's payload is a [`RecordHeader`] (magic, format version, the run's
//! configuration); every further frame is one [`CycleRecord`]. The header's `format_version`
//! changes whenever the framing or a record's fields change.
//!
//! # Reading damaged files (issue 9, item 5)
//!
//! A reader never trusts a length or a payload it has not checked: a length beyond the bound
//! is not allocated, a payload whose checksum does not match is not decoded, and bincode
//! decodes with the same bound. [`Replay::read`] never fails on a damaged body: it keeps every
//! frame that checks, reports the first bad one ([`Replay::damage`]: its index, byte offset and
//! what was wrong), skips to the next frame that checks (a frame boundary is found again by
//! scanning for a bounded length whose checksum matches), and says how many bytes it could
//! not read. A file cut short by a crash reads up to its last complete record
//! ([`Replay::truncated`]). Only a file whose header is unreadable is refused.
//!
//! `guard replay FILE` prints a [`Summary`] and exports CSV ([`write_csv`]).

use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use ipc_schema::GuardMode;
use serde::{Deserialize, Serialize};

/// Written first in every file.
pub const MAGIC: &str = "delayguard-flight-record";
/// The version of the framing and of [`CycleRecord`]'s fields.
pub const FORMAT_VERSION: u32 = 2;

/// The largest payload a frame may declare, bytes (a cycle record is a few hundred bytes, the
/// header a few kilobytes).
pub const MAX_FRAME_BYTES: u32 = 1 << 20;

/// Bytes of a frame before its payload: length and checksum.
pub const FRAME_HEAD_BYTES: usize = 8;

/// The first item of a file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordHeader {
    pub magic: String,
    pub format_version: u32,
    /// Wall-clock start, seconds since the Unix epoch.
    pub started_unix_s: f64,
    pub domain: String,
    /// The run's configuration as TOML.
    pub config_toml: String,
}

impl RecordHeader {
    pub fn new(domain: &str, config_toml: String) -> Self {
        Self {
            magic: MAGIC.into(),
            format_version: FORMAT_VERSION,
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0),
            domain: domain.into(),
            config_toml,
        }
    }
}

/// One guard cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CycleRecord {
    pub cycle_id: u64,
    /// Guard clock (plant timebase) at the cycle's start, nanoseconds.
    pub t_ns: u64,
    /// The plant state planned from.
    pub state_stamp_ns: u64,
    pub state_seq: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
    pub speed_mps: f64,
    pub steering_actual_rad: f64,
    pub state_flags: u32,
    /// The mode executed this cycle.
    pub mode: GuardMode,
    /// The policy whose plan was executed (empty in minimum-risk mode).
    pub active_policy: String,
    /// The primary policy's name (whether or not its plan was executed).
    pub primary_policy: String,
    pub tc_measured_s: f64,
    pub tc_estimate_s: f64,
    pub td_estimate_s: f64,
    /// Whether the Plan-B QP ran this cycle.
    pub qp_ran: bool,
    /// `ipc_schema::GuardTelemetry::QP_*`.
    pub qp_status: u32,
    pub qp_iterations: u32,
    pub qp_solve_time_s: f64,
    /// The plan's first command (NaN without a plan).
    pub plan_steering_rad: f64,
    pub plan_accel_mps2: f64,
    pub late: bool,
    pub late_plans: u64,
    pub clamped_commands: u64,
    pub fallback_count: u32,
    /// Pre-compensator counters so far.
    pub pre_ticks: u64,
    pub pre_commands_sent: u64,
    pub pre_missed_ticks: u64,
    pub pre_minimum_risk_ticks: u64,
    pub pre_sink_errors: u64,
    /// The cycle's fault, if any.
    pub fault: Option<String>,
    /// A mode switch this cycle.
    pub transition: Option<String>,
    /// A control-plane event handled before this cycle (a swap, a refused candidate, ...).
    pub event: Option<String>,
}

/// Why recording or replaying failed.
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("flight record {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("flight record {path}: cannot encode: {reason}")]
    Encode { path: PathBuf, reason: String },
    #[error("flight record {path}: not a delayguard flight record ({reason})")]
    NotARecord { path: PathBuf, reason: String },
    #[error("flight record {path}: format version {found}, this guard reads {FORMAT_VERSION}")]
    Version { path: PathBuf, found: u32 },
}

fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<{ MAX_FRAME_BYTES as usize }>()
}

/// Appends one frame holding `payload` to `out`.
fn write_frame(out: &mut impl Write, payload: &[u8]) -> std::io::Result<()> {
    let len = u32::try_from(payload.len())
        .ok()
        .filter(|&n| n <= MAX_FRAME_BYTES)
        .ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "a frame of {} bytes exceeds the bound of {MAX_FRAME_BYTES}",
                    payload.len()
                ),
            )
        })?;
    out.write_all(&len.to_le_bytes())?;
    out.write_all(&crc32fast::hash(payload).to_le_bytes())?;
    out.write_all(payload)
}

/// What is at a byte offset of a record body.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Frame<'a> {
    /// A frame that checks: its payload and its total length.
    Good(&'a [u8], usize),
    /// The file ends inside the frame (a cut-short write).
    Short,
    /// Not a frame that checks; why.
    Bad(String),
}

fn frame_at(bytes: &[u8], at: usize) -> Frame<'_> {
    let rest = &bytes[at..];
    if rest.len() < FRAME_HEAD_BYTES {
        return Frame::Short;
    }
    let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]);
    let crc = u32::from_le_bytes([rest[4], rest[5], rest[6], rest[7]]);
    if len > MAX_FRAME_BYTES {
        return Frame::Bad(format!(
            "length prefix {len} exceeds the bound of {MAX_FRAME_BYTES} bytes"
        ));
    }
    let end = FRAME_HEAD_BYTES + len as usize;
    if rest.len() < end {
        return Frame::Short;
    }
    let payload = &rest[FRAME_HEAD_BYTES..end];
    let actual = crc32fast::hash(payload);
    if actual != crc {
        return Frame::Bad(format!(
            "checksum mismatch (stored {crc:08x}, computed {actual:08x})"
        ));
    }
    Frame::Good(payload, end)
}

/// The offset of the first frame after `at` that checks and holds a cycle record.
fn next_good(bytes: &[u8], at: usize) -> Option<usize> {
    (at + 1..bytes.len()).find(
        |&k| matches!(frame_at(bytes, k), Frame::Good(p, _) if decode::<CycleRecord>(p).is_ok()),
    )
}

fn decode<T: serde::de::DeserializeOwned>(payload: &[u8]) -> Result<T, String> {
    match bincode::serde::decode_from_slice::<T, _>(payload, bincode_config()) {
        Ok((v, used)) if used == payload.len() => Ok(v),
        Ok((_, used)) => Err(format!(
            "{} bytes left over after the record",
            payload.len() - used
        )),
        Err(e) => Err(e.to_string()),
    }
}

/// Writes a flight record. Buffered: [`Recorder::flush`] (also on drop) writes it out.
pub struct Recorder {
    out: BufWriter<std::fs::File>,
    path: PathBuf,
    records: u64,
    /// The encoding of the record being written (reused: no allocation per cycle once grown).
    scratch: Vec<u8>,
}

impl Recorder {
    /// Creates (truncates) `path` and writes the header.
    pub fn create(path: &Path, header: &RecordHeader) -> Result<Self, RecorderError> {
        let io = |source| RecorderError::Io {
            path: path.to_owned(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = std::fs::File::create(path).map_err(io)?;
        let mut r = Self {
            out: BufWriter::with_capacity(64 * 1024, file),
            path: path.to_owned(),
            records: 0,
            scratch: Vec::with_capacity(1024),
        };
        r.encode(header)?;
        Ok(r)
    }

    fn encode<T: Serialize>(&mut self, v: &T) -> Result<(), RecorderError> {
        self.scratch.clear();
        bincode::serde::encode_into_std_write(v, &mut self.scratch, bincode_config()).map_err(
            |e| RecorderError::Encode {
                path: self.path.clone(),
                reason: e.to_string(),
            },
        )?;
        write_frame(&mut self.out, &self.scratch).map_err(|source| RecorderError::Io {
            path: self.path.clone(),
            source,
        })
    }

    pub fn write(&mut self, record: &CycleRecord) -> Result<(), RecorderError> {
        self.encode(record)?;
        self.records += 1;
        Ok(())
    }

    pub fn flush(&mut self) -> Result<(), RecorderError> {
        self.out.flush().map_err(|source| RecorderError::Io {
            path: self.path.clone(),
            source,
        })
    }

    pub fn records(&self) -> u64 {
        self.records
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if let Err(e) = self.flush() {
            tracing::error!(error = %e, "flight record not flushed");
        }
    }
}

/// The damage found in a flight record's body.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Damage {
    /// Records read before the first bad frame (so the first bad one is record number
    /// `first_bad_record`, counting from 0).
    pub first_bad_record: usize,
    /// Byte offset of the first bad frame in the file.
    pub first_bad_offset: u64,
    /// What was wrong with it.
    pub reason: String,
    /// Stretches of unreadable bytes (each followed by a frame that checks again, or by the
    /// end of the file).
    pub bad_regions: usize,
    /// Bytes in those stretches.
    pub bytes_skipped: u64,
}

impl std::fmt::Display for Damage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "first bad record #{} at byte {}: {}; {} damaged region(s), {} byte(s) unreadable",
            self.first_bad_record,
            self.first_bad_offset,
            self.reason,
            self.bad_regions,
            self.bytes_skipped
        )
    }
}

/// A flight record read back.
#[derive(Debug, Clone)]
pub struct Replay {
    pub header: RecordHeader,
    /// Every record whose frame checks, in file order.
    pub records: Vec<CycleRecord>,
    /// The file ended inside a record (the recorder was killed): `Some(reason)`.
    pub truncated: Option<String>,
    /// Frames that did not check (corruption), if any: see [`Damage`].
    pub damage: Option<Damage>,
}

/// The start of a format-1 file (bincode string: length 24, then the magic).
fn is_format_1(bytes: &[u8]) -> bool {
    bytes.first() == Some(&(MAGIC.len() as u8)) && bytes[1..].starts_with(MAGIC.as_bytes())
}

impl Replay {
    pub fn read(path: &Path) -> Result<Self, RecorderError> {
        let file = std::fs::File::open(path).map_err(|source| RecorderError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::from_reader(BufReader::new(file), path)
    }

    /// Reads a record from any reader (`path` is for messages). See the module docs.
    pub fn from_reader<R: Read>(mut r: R, path: &Path) -> Result<Self, RecorderError> {
        let mut bytes = Vec::new();
        r.read_to_end(&mut bytes)
            .map_err(|source| RecorderError::Io {
                path: path.to_owned(),
                source,
            })?;
        Self::from_bytes(&bytes, path)
    }

    /// Reads a record held in memory (`path` is for messages). See the module docs.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, RecorderError> {
        let not = |reason: String| RecorderError::NotARecord {
            path: path.to_owned(),
            reason,
        };
        if is_format_1(bytes) {
            return Err(RecorderError::Version {
                path: path.to_owned(),
                found: 1,
            });
        }
        let (payload, mut at) = match frame_at(bytes, 0) {
            Frame::Good(p, n) => (p, n),
            Frame::Short => return Err(not("header: the file ends inside it".into())),
            Frame::Bad(why) => return Err(not(format!("header: {why}"))),
        };
        let header: RecordHeader = decode(payload).map_err(|e| not(format!("header: {e}")))?;
        if header.magic != MAGIC {
            return Err(not(format!("magic {:?}", header.magic)));
        }
        if header.format_version != FORMAT_VERSION {
            return Err(RecorderError::Version {
                path: path.to_owned(),
                found: header.format_version,
            });
        }
        let mut records = Vec::new();
        let mut truncated = None;
        let mut damage: Option<Damage> = None;
        while at < bytes.len() {
            let why = match frame_at(bytes, at) {
                Frame::Good(p, n) => match decode::<CycleRecord>(p) {
                    Ok(rec) => {
                        records.push(rec);
                        at += n;
                        continue;
                    }
                    Err(e) => format!("checksum matches but the record does not decode: {e}"),
                },
                Frame::Short if next_good(bytes, at).is_none() => {
                    truncated = Some(format!(
                        "after record {}: the file ends inside a record ({} byte(s) at byte {at})",
                        records.len(),
                        bytes.len() - at
                    ));
                    break;
                }
                // Records follow: the length prefix itself is damaged.
                Frame::Short => "length prefix runs past the end of the file".to_string(),
                Frame::Bad(why) => why,
            };
            // A bad frame: note it, then go on at the next frame that checks.
            let next = next_good(bytes, at);
            let skipped = next.unwrap_or(bytes.len()) - at;
            let d = damage.get_or_insert(Damage {
                first_bad_record: records.len(),
                first_bad_offset: at as u64,
                reason: why,
                bad_regions: 0,
                bytes_skipped: 0,
            });
            d.bad_regions += 1;
            d.bytes_skipped += skipped as u64;
            match next {
                Some(k) => at = k,
                None => break,
            }
        }
        Ok(Self {
            header,
            records,
            truncated,
            damage,
        })
    }
}

/// Percentile (nearest rank) of unsorted finite values; NaN when there are none.
fn percentile(values: &[f64], p: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
    v[rank.clamp(1, v.len()) - 1]
}

/// What `guard replay` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub cycles: usize,
    /// Plant time from the first to the last cycle, seconds.
    pub duration_s: f64,
    /// Cycles per mode.
    pub primary_cycles: usize,
    pub backup_cycles: usize,
    pub minimum_risk_cycles: usize,
    pub passthrough_cycles: usize,
    pub fallbacks: u32,
    pub faulty_cycles: usize,
    /// Mode switches and control events, in order: `(cycle, plant time s, what)`.
    pub events: Vec<(u64, f64, String)>,
    pub tc_median_s: f64,
    pub tc_p99_s: f64,
    pub tc_max_s: f64,
    /// Share of cycles whose measured `t_c` was at or under the estimate made before it.
    pub tc_coverage: f64,
    pub late_plans: u64,
    pub clamped_commands: u64,
    pub qp_failures: usize,
    pub pre_ticks: u64,
    pub pre_missed_ticks: u64,
    pub pre_sink_errors: u64,
    pub max_speed_mps: f64,
    pub final_speed_mps: f64,
    /// Path length driven (sum of position steps between cycles), metres.
    pub distance_m: f64,
    /// The file ended inside a record.
    pub truncated: Option<String>,
    /// Corrupt frames in the file (see [`Damage`]).
    pub damage: Option<Damage>,
}

impl Summary {
    pub fn of(replay: &Replay) -> Self {
        let r = &replay.records;
        let count = |m: GuardMode| r.iter().filter(|c| c.mode == m).count();
        let tc: Vec<f64> = r.iter().map(|c| c.tc_measured_s).collect();
        let judged: Vec<&CycleRecord> = r
            .iter()
            .filter(|c| {
                c.tc_measured_s.is_finite() && c.tc_estimate_s.is_finite() && c.tc_estimate_s > 0.0
            })
            .collect();
        let covered = judged
            .iter()
            .filter(|c| c.tc_measured_s <= c.tc_estimate_s)
            .count();
        let t0 = r.first().map_or(0, |c| c.state_stamp_ns);
        let at = |c: &CycleRecord| c.state_stamp_ns.saturating_sub(t0) as f64 * 1e-9;
        let mut events = Vec::new();
        for c in r {
            if let Some(e) = &c.event {
                events.push((c.cycle_id, at(c), e.clone()));
            }
            if let Some(t) = &c.transition {
                events.push((c.cycle_id, at(c), t.clone()));
            }
        }
        let distance_m = r
            .windows(2)
            .map(|w| (w[1].x_m - w[0].x_m).hypot(w[1].y_m - w[0].y_m))
            .filter(|d| d.is_finite())
            .sum();
        let last = r.last();
        Self {
            cycles: r.len(),
            duration_s: last.map_or(0.0, at),
            primary_cycles: count(GuardMode::Primary),
            backup_cycles: count(GuardMode::Backup),
            minimum_risk_cycles: count(GuardMode::MinimumRisk),
            passthrough_cycles: count(GuardMode::Passthrough),
            fallbacks: last.map_or(0, |c| c.fallback_count),
            faulty_cycles: r.iter().filter(|c| c.fault.is_some()).count(),
            events,
            tc_median_s: percentile(&tc, 50.0),
            tc_p99_s: percentile(&tc, 99.0),
            tc_max_s: tc
                .iter()
                .copied()
                .filter(|x| x.is_finite())
                .fold(f64::NAN, f64::max),
            tc_coverage: if judged.is_empty() {
                f64::NAN
            } else {
                covered as f64 / judged.len() as f64
            },
            late_plans: last.map_or(0, |c| c.late_plans),
            clamped_commands: last.map_or(0, |c| c.clamped_commands),
            qp_failures: r
                .iter()
                .filter(|c| c.qp_ran && c.qp_status == ipc_schema::GuardTelemetry::QP_FAILED)
                .count(),
            pre_ticks: last.map_or(0, |c| c.pre_ticks),
            pre_missed_ticks: last.map_or(0, |c| c.pre_missed_ticks),
            pre_sink_errors: last.map_or(0, |c| c.pre_sink_errors),
            max_speed_mps: r.iter().map(|c| c.speed_mps).fold(f64::NAN, f64::max),
            final_speed_mps: last.map_or(f64::NAN, |c| c.speed_mps),
            distance_m,
            truncated: replay.truncated.clone(),
            damage: replay.damage.clone(),
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |s: f64| s * 1e3;
        writeln!(
            f,
            "cycles              {} over {:.2} s (plant time)",
            self.cycles, self.duration_s
        )?;
        writeln!(
            f,
            "modes (cycles)      primary {}, backup {}, minimum-risk {}, passthrough {}",
            self.primary_cycles,
            self.backup_cycles,
            self.minimum_risk_cycles,
            self.passthrough_cycles
        )?;
        writeln!(
            f,
            "fallbacks           {} ({} cycles with a fault)",
            self.fallbacks, self.faulty_cycles
        )?;
        writeln!(
            f,
            "computation t_c     median {:.3} ms, p99 {:.3} ms, max {:.3} ms; covered by t̂_c in {:.1} % of cycles",
            ms(self.tc_median_s),
            ms(self.tc_p99_s),
            ms(self.tc_max_s),
            100.0 * self.tc_coverage
        )?;
        writeln!(
            f,
            "plans               {} late, {} commands clamped, {} QP failures",
            self.late_plans, self.clamped_commands, self.qp_failures
        )?;
        writeln!(
            f,
            "pre-compensator     {} ticks, {} missed, {} send errors",
            self.pre_ticks, self.pre_missed_ticks, self.pre_sink_errors
        )?;
        writeln!(
            f,
            "vehicle             {:.1} m driven, max {:.2} m/s, final {:.2} m/s",
            self.distance_m, self.max_speed_mps, self.final_speed_mps
        )?;
        if !self.events.is_empty() {
            writeln!(f, "events:")?;
            for (cycle, t, e) in &self.events {
                writeln!(f, "  cycle {cycle:>6}  t = {t:8.3} s  {e}")?;
            }
        }
        if let Some(t) = &self.truncated {
            writeln!(f, "warning: the record is truncated {t}")?;
        }
        if let Some(d) = &self.damage {
            writeln!(
                f,
                "warning: the record is damaged: {d}; the figures above are of the {} record(s) that could be read",
                self.cycles
            )?;
        }
        Ok(())
    }
}

/// The CSV columns, in order.
pub const CSV_HEADER: &str = "cycle_id,t_ns,state_stamp_ns,state_seq,x_m,y_m,yaw_rad,speed_mps,steering_actual_rad,state_flags,mode,active_policy,primary_policy,tc_measured_s,tc_estimate_s,td_estimate_s,qp_ran,qp_status,qp_iterations,qp_solve_time_s,plan_steering_rad,plan_accel_mps2,late,late_plans,clamped_commands,fallback_count,pre_ticks,pre_commands_sent,pre_missed_ticks,pre_minimum_risk_ticks,pre_sink_errors,fault,transition,event";

/// Quotes a free-text field for CSV.
fn csv_text(s: Option<&str>) -> String {
    match s {
        None => String::new(),
        Some(s) => format!("\"{}\"", s.replace('"', "\"\"")),
    }
}

/// Writes one CSV row per record (header [`CSV_HEADER`]).
pub fn write_csv<W: Write>(records: &[CycleRecord], out: W) -> std::io::Result<()> {
    let mut w = BufWriter::new(out);
    writeln!(w, "{CSV_HEADER}")?;
    for c in records {
        writeln!(
            w,
            "{},{},{},{},{},{},{},{},{},{},{:?},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            c.cycle_id,
            c.t_ns,
            c.state_stamp_ns,
            c.state_seq,
            c.x_m,
            c.y_m,
            c.yaw_rad,
            c.speed_mps,
            c.steering_actual_rad,
            c.state_flags,
            c.mode,
            csv_text(Some(&c.active_policy)),
            csv_text(Some(&c.primary_policy)),
            c.tc_measured_s,
            c.tc_estimate_s,
            c.td_estimate_s,
            c.qp_ran,
            c.qp_status,
            c.qp_iterations,
            c.qp_solve_time_s,
            c.plan_steering_rad,
            c.plan_accel_mps2,
            c.late,
            c.late_plans,
            c.clamped_commands,
            c.fallback_count,
            c.pre_ticks,
            c.pre_commands_sent,
            c.pre_missed_ticks,
            c.pre_minimum_risk_ticks,
            c.pre_sink_errors,
            csv_text(c.fault.as_deref()),
            csv_text(c.transition.as_deref()),
            csv_text(c.event.as_deref()),
        )?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(i: u64, mode: GuardMode) -> CycleRecord {
        CycleRecord {
            cycle_id: i,
            t_ns: i * 40_000_000,
            state_stamp_ns: i * 40_000_000,
            state_seq: i,
            x_m: i as f64,
            y_m: 0.0,
            yaw_rad: 0.0,
            speed_mps: 10.0 - i as f64 * 0.1,
            steering_actual_rad: 0.01,
            state_flags: 0,
            mode,
            active_policy: "mlp".into(),
            primary_policy: "mlp".into(),
            tc_measured_s: 0.001 * (1 + i % 3) as f64,
            tc_estimate_s: 0.0025,
            td_estimate_s: 0.0025,
            qp_ran: true,
            qp_status: 0,
            qp_iterations: 7,
            qp_solve_time_s: 5e-5,
            plan_steering_rad: 0.02,
            plan_accel_mps2: 0.5,
            late: false,
            late_plans: i / 10,
            clamped_commands: 0,
            fallback_count: u32::from(mode != GuardMode::Primary),
            pre_ticks: i * 20,
            pre_commands_sent: i * 20,
            pre_missed_ticks: 0,
            pre_minimum_risk_ticks: 0,
            pre_sink_errors: 0,
            fault: (mode != GuardMode::Primary).then(|| "policy is dead".into()),
            transition: (i == 5).then(|| "Primary -> MinimumRisk (policy is dead)".into()),
            event: (i == 2).then(|| "activate \"b\": done".into()),
        }
    }

    fn sample() -> Vec<CycleRecord> {
        (0..30)
            .map(|i| {
                rec(
                    i,
                    if i < 5 {
                        GuardMode::Primary
                    } else {
                        GuardMode::MinimumRisk
                    },
                )
            })
            .collect()
    }

    fn encode_all(records: &[CycleRecord]) -> (tempdir::Dir, PathBuf) {
        let dir = tempdir::Dir::new("rec");
        let path = dir.path().join("run.dgrec");
        let mut w = Recorder::create(&path, &RecordHeader::new("d", "x = 1".into())).unwrap();
        for r in records {
            w.write(r).unwrap();
        }
        assert_eq!(w.records(), records.len() as u64);
        drop(w);
        (dir, path)
    }

    /// A scratch directory removed on drop (no extra dependency for one test module).
    mod tempdir {
        pub struct Dir(std::path::PathBuf);
        impl Dir {
            pub fn new(stem: &str) -> Self {
                let nanos = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos());
                let p =
                    std::env::temp_dir().join(format!("dg-{stem}-{}-{nanos}", std::process::id()));
                std::fs::create_dir_all(&p).unwrap();
                Self(p)
            }
            pub fn path(&self) -> &std::path::Path {
                &self.0
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    #[test]
    fn records_round_trip() {
        let recs = sample();
        let (_d, path) = encode_all(&recs);
        let back = Replay::read(&path).unwrap();
        assert_eq!(back.records, recs);
        assert_eq!(back.header.domain, "d");
        assert!(back.truncated.is_none());
    }

    #[test]
    fn a_truncated_file_reads_up_to_its_last_whole_record() {
        let recs = sample();
        let (_d, path) = encode_all(&recs);
        let bytes = std::fs::read(&path).unwrap();
        let cut = &bytes[..bytes.len() - 7];
        let back = Replay::from_reader(cut, &path).unwrap();
        assert_eq!(back.records.len(), recs.len() - 1);
        assert_eq!(back.records[..], recs[..recs.len() - 1]);
        assert!(back.truncated.is_some());
    }

    #[test]
    fn other_files_are_refused() {
        let p = Path::new("x");
        assert!(matches!(
            Replay::from_reader(&b"hello world, this is not a record"[..], p),
            Err(RecorderError::NotARecord { .. })
        ));
        assert!(matches!(
            Replay::from_reader(&b""[..], p),
            Err(RecorderError::NotARecord { .. })
        ));
        let mut h = RecordHeader::new("d", String::new());
        h.format_version = 99;
        let mut bytes = Vec::new();
        write_frame(
            &mut bytes,
            &bincode::serde::encode_to_vec(&h, bincode_config()).unwrap(),
        )
        .unwrap();
        assert!(matches!(
            Replay::from_reader(&bytes[..], p),
            Err(RecorderError::Version { found: 99, .. })
        ));
        // A format-1 file (unframed bincode) is named as such.
        let mut v1 = bincode::serde::encode_to_vec(
            RecordHeader::new("d", String::new()),
            bincode::config::standard(),
        )
        .unwrap();
        v1.extend_from_slice(&[0; 40]);
        assert!(matches!(
            Replay::from_reader(&v1[..], p),
            Err(RecorderError::Version { found: 1, .. })
        ));
    }

    /// Offsets of every frame of a record file: `(start, total length)`.
    fn frames(bytes: &[u8]) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut at = 0;
        while at < bytes.len() {
            let Frame::Good(_, n) = frame_at(bytes, at) else {
                panic!("bad frame at {at}")
            };
            out.push((at, n));
            at += n;
        }
        out
    }

    #[test]
    fn every_byte_flip_in_a_record_is_detected_and_no_damaged_value_is_read() {
        let recs = sample();
        let (_d, path) = encode_all(&recs);
        let bytes = std::fs::read(&path).unwrap();
        let f = frames(&bytes);
        let body = f[1].0;
        // 100 flips spread over the records (lengths, checksums and payloads alike).
        for k in 0..100usize {
            let at = body + (k * 7919) % (bytes.len() - body);
            let bit = 1u8 << (k % 8);
            let mut bad = bytes.clone();
            bad[at] ^= bit;
            let back = Replay::from_bytes(&bad, &path).unwrap();
            // Which record the byte belongs to.
            let hit = f[1..]
                .iter()
                .position(|&(s, n)| at >= s && at < s + n)
                .unwrap();
            let d = back
                .damage
                .as_ref()
                .unwrap_or_else(|| panic!("flip {k} at byte {at} not detected"));
            assert_eq!(d.first_bad_record, hit, "flip at {at}");
            assert_eq!(d.first_bad_offset, f[hit + 1].0 as u64);
            // Every other record is read, unchanged.
            let mut want = recs.clone();
            want.remove(hit);
            assert_eq!(back.records, want, "flip at {at}");
            assert!(back.truncated.is_none());
            let text = Summary::of(&back).to_string();
            assert!(text.contains(&format!("first bad record #{hit}")), "{text}");
        }
    }

    #[test]
    fn a_corrupt_length_prefix_allocates_nothing_and_the_rest_is_read() {
        let recs = sample();
        let (_d, path) = encode_all(&recs);
        let bytes = std::fs::read(&path).unwrap();
        let f = frames(&bytes);
        for len in [u32::MAX, 1 << 28, MAX_FRAME_BYTES + 1, MAX_FRAME_BYTES] {
            let mut bad = bytes.clone();
            let at = f[5].0;
            bad[at..at + 4].copy_from_slice(&len.to_le_bytes());
            let back = Replay::from_bytes(&bad, &path).unwrap();
            let d = back.damage.clone().expect("damage reported");
            assert_eq!(d.first_bad_record, 4, "{len}");
            assert_eq!(d.bad_regions, 1);
            assert_eq!(d.bytes_skipped, f[5].1 as u64);
            let mut want = recs.clone();
            want.remove(4);
            assert_eq!(back.records, want, "{len}");
            assert!(back.truncated.is_none(), "{len}: {:?}", back.truncated);
        }
        // Garbage in the middle: skipped, the records around it read.
        let mut bad = bytes[..f[10].0].to_vec();
        bad.extend(std::iter::repeat_n(0xA5u8, 333));
        bad.extend_from_slice(&bytes[f[10].0..]);
        let back = Replay::from_bytes(&bad, &path).unwrap();
        assert_eq!(back.records, recs);
        let d = back.damage.unwrap();
        assert_eq!((d.first_bad_record, d.bytes_skipped), (9, 333));
    }

    #[test]
    fn any_damage_is_reported_never_a_panic() {
        use proptest::prelude::*;
        let recs = sample();
        let (_d, path) = encode_all(&recs);
        let bytes = std::fs::read(&path).unwrap();
        let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
            cases: 64,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed),
            ..Default::default()
        });
        let n = bytes.len();
        runner
            .run(
                &(proptest::collection::vec((0..n, any::<u8>()), 1..20), 0..n),
                |(edits, cut)| {
                    let mut bad = bytes.clone();
                    for (at, v) in edits {
                        bad[at] = v;
                    }
                    bad.truncate(cut.max(1));
                    if let Ok(back) = Replay::from_bytes(&bad, &path) {
                        // Whatever is read is a record that was written.
                        for r in &back.records {
                            prop_assert!(recs.contains(r));
                        }
                        let _ = Summary::of(&back).to_string();
                    }
                    Ok(())
                },
            )
            .unwrap();
    }

    #[test]
    fn summary_counts_modes_events_and_coverage() {
        let recs = sample();
        let replay = Replay {
            header: RecordHeader::new("d", String::new()),
            records: recs.clone(),
            truncated: None,
            damage: None,
        };
        let s = Summary::of(&replay);
        assert_eq!(s.cycles, 30);
        assert_eq!(s.primary_cycles, 5);
        assert_eq!(s.minimum_risk_cycles, 25);
        assert_eq!(s.fallbacks, 1);
        assert_eq!(s.faulty_cycles, 25);
        assert_eq!(s.events.len(), 2);
        assert_eq!(s.events[0].0, 2);
        assert!((s.duration_s - 29.0 * 0.04).abs() < 1e-9);
        // t_c cycles through 1, 2, 3 ms against a 2.5 ms bound: two thirds covered.
        assert!((s.tc_coverage - 20.0 / 30.0).abs() < 1e-12);
        assert!((s.tc_median_s - 0.002).abs() < 1e-12);
        assert!((s.tc_max_s - 0.003).abs() < 1e-12);
        assert!((s.distance_m - 29.0).abs() < 1e-9);
        assert_eq!(s.late_plans, 2);
        assert!((s.final_speed_mps - 7.1).abs() < 1e-9);
        let text = s.to_string();
        assert!(text.contains("minimum-risk 25"), "{text}");
    }

    #[test]
    fn csv_has_a_row_per_record_and_matching_columns() {
        let recs = sample();
        let mut out = Vec::new();
        write_csv(&recs, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), recs.len() + 1);
        let columns = CSV_HEADER.split(',').count();
        for l in &lines[1..] {
            // No field here contains a comma, so a plain split counts columns.
            assert_eq!(l.split(',').count(), columns, "{l}");
        }
        assert!(lines[6].contains("MinimumRisk"));
        assert!(lines[6].contains("\"Primary -> MinimumRisk (policy is dead)\""));
    }

    #[test]
    fn percentile_is_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 50.0), 50.0);
        assert_eq!(percentile(&v, 99.0), 99.0);
        assert_eq!(percentile(&v, 100.0), 100.0);
        assert!(percentile(&[], 50.0).is_nan());
        assert_eq!(percentile(&[f64::NAN, 3.0], 50.0), 3.0);
    }
}
