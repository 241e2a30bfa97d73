//! A flight record (and the plant's record) as MCAP, the container Foxglove and ROS 2 tooling
//! open directly (<https://mcap.dev/spec>).
//!
//! One channel per stream, each with a JSON Schema (`jsonschema` schema encoding, `json` message
//! encoding). Log and publish times are **plant time** (ns since the plant started, the guard's
//! timebase), so the guard's streams and the plant's line up:
//!
//! | topic | log time | one message per | fields |
//! | --- | --- | --- | --- |
//! | `/guard/state` | `state_stamp_ns` | cycle | the plant state the cycle planned from |
//! | `/guard/command` | `t_ns` | cycle | the plan's first command (null without a plan), pre-compensator counters |
//! | `/guard/plan` | `t_ns` | cycle | mode, policies, QP status and time, late plans, clamps, fallbacks |
//! | `/guard/estimator` | `t_ns` | cycle | `t_c` measured, `t̂_c`, `t̂_d` |
//! | `/guard/fault` | `t_ns` | cycle with a fault, a transition or a control event | the three strings (null when absent) |
//! | `/plant/state` | `time_s` | row of the plant's `plant.csv` | every column of [`plant::record::CSV_COLUMNS`] |
//!
//! The schemas are generated from the same field lists that build the messages ([`Stream`]), so
//! they cannot drift apart; a test checks every message against its schema's properties.
//! A float that is not finite (e.g. the command of a cycle without a plan) is written as JSON
//! `null`, which the schema allows.

use std::collections::BTreeMap;
use std::io::{BufRead, Seek, Write};
use std::path::{Path, PathBuf};

use serde_json::{json, Map, Value};

use crate::recorder::{CycleRecord, RecordHeader};

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum McapExportError {
    #[error("MCAP {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("MCAP {path}: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("plant record {path}, line {line}: {why}")]
    PlantCsv {
        path: PathBuf,
        line: usize,
        why: String,
    },
}

/// The JSON type of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldType {
    /// A float; `null` when not finite.
    Number,
    Integer,
    Boolean,
    String,
    /// A string or `null`.
    OptString,
}

impl FieldType {
    fn schema(self) -> Value {
        match self {
            FieldType::Number => json!({ "type": ["number", "null"] }),
            FieldType::Integer => json!({ "type": "integer" }),
            FieldType::Boolean => json!({ "type": "boolean" }),
            FieldType::String => json!({ "type": "string" }),
            FieldType::OptString => json!({ "type": ["string", "null"] }),
        }
    }

    /// Whether `v` is of this type.
    pub fn admits(self, v: &Value) -> bool {
        match self {
            FieldType::Number => v.is_number() || v.is_null(),
            FieldType::Integer => v.is_u64() || v.is_i64(),
            FieldType::Boolean => v.is_boolean(),
            FieldType::String => v.is_string(),
            FieldType::OptString => v.is_string() || v.is_null(),
        }
    }
}

/// A cycle record's value of one field.
type Getter = fn(&CycleRecord) -> Value;

/// One channel of a flight record: topic, schema name, fields (name, type, value).
pub struct Stream {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub description: &'static str,
    /// The log time of a record's message.
    pub log_time_ns: fn(&CycleRecord) -> u64,
    /// Whether a record has a message on this channel.
    pub present: fn(&CycleRecord) -> bool,
    pub fields: &'static [(&'static str, FieldType, Getter)],
}

fn num(x: f64) -> Value {
    // serde_json writes a non-finite float as null; say so explicitly.
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

fn opt(s: &Option<String>) -> Value {
    s.as_ref().map_or(Value::Null, |s| json!(s))
}

use FieldType::{Boolean as B, Integer as I, Number as N, OptString as OS, String as S};

/// The guard's streams, in channel order.
pub const STREAMS: &[Stream] = &[
    Stream {
        topic: "/guard/state",
        schema_name: "delayguard.State",
        description: "The plant state a guard cycle planned from (plant time stamp_ns).",
        log_time_ns: |r| r.state_stamp_ns,
        present: |_| true,
        fields: &[
            ("cycle_id", I, |r| json!(r.cycle_id)),
            ("stamp_ns", I, |r| json!(r.state_stamp_ns)),
            ("seq", I, |r| json!(r.state_seq)),
            ("x_m", N, |r| num(r.x_m)),
            ("y_m", N, |r| num(r.y_m)),
            ("yaw_rad", N, |r| num(r.yaw_rad)),
            ("speed_mps", N, |r| num(r.speed_mps)),
            ("steering_actual_rad", N, |r| num(r.steering_actual_rad)),
            ("flags", I, |r| json!(r.state_flags)),
        ],
    },
    Stream {
        topic: "/guard/command",
        schema_name: "delayguard.Command",
        description: "The first command of the cycle's plan (null without a plan) and the \
                      pre-compensator's counters so far.",
        log_time_ns: |r| r.t_ns,
        present: |_| true,
        fields: &[
            ("cycle_id", I, |r| json!(r.cycle_id)),
            ("steering_rad", N, |r| num(r.plan_steering_rad)),
            ("accel_mps2", N, |r| num(r.plan_accel_mps2)),
            ("pre_ticks", I, |r| json!(r.pre_ticks)),
            ("pre_commands_sent", I, |r| json!(r.pre_commands_sent)),
            ("pre_missed_ticks", I, |r| json!(r.pre_missed_ticks)),
            ("pre_minimum_risk_ticks", I, |r| {
                json!(r.pre_minimum_risk_ticks)
            }),
            ("pre_sink_errors", I, |r| json!(r.pre_sink_errors)),
        ],
    },
    Stream {
        topic: "/guard/plan",
        schema_name: "delayguard.Plan",
        description: "What the cycle planned: mode, policies, the Plan-B QP, late plans, clamps, \
                      fallbacks.",
        log_time_ns: |r| r.t_ns,
        present: |_| true,
        fields: &[
            ("cycle_id", I, |r| json!(r.cycle_id)),
            ("mode", S, |r| json!(format!("{:?}", r.mode))),
            ("active_policy", S, |r| json!(r.active_policy)),
            ("primary_policy", S, |r| json!(r.primary_policy)),
            ("qp_ran", B, |r| json!(r.qp_ran)),
            ("qp_status", I, |r| json!(r.qp_status)),
            ("qp_iterations", I, |r| json!(r.qp_iterations)),
            ("qp_solve_time_s", N, |r| num(r.qp_solve_time_s)),
            ("late", B, |r| json!(r.late)),
            ("late_plans", I, |r| json!(r.late_plans)),
            ("clamped_commands", I, |r| json!(r.clamped_commands)),
            ("fallback_count", I, |r| json!(r.fallback_count)),
        ],
    },
    Stream {
        topic: "/guard/estimator",
        schema_name: "delayguard.Estimator",
        description: "The computation time measured this cycle and the delay estimates it \
                      planned with.",
        log_time_ns: |r| r.t_ns,
        present: |_| true,
        fields: &[
            ("cycle_id", I, |r| json!(r.cycle_id)),
            ("tc_measured_s", N, |r| num(r.tc_measured_s)),
            ("tc_estimate_s", N, |r| num(r.tc_estimate_s)),
            ("td_estimate_s", N, |r| num(r.td_estimate_s)),
        ],
    },
    Stream {
        topic: "/guard/fault",
        schema_name: "delayguard.Fault",
        description: "A cycle's fault, mode transition or control-plane event (only cycles \
                      with one).",
        log_time_ns: |r| r.t_ns,
        present: |r| r.fault.is_some() || r.transition.is_some() || r.event.is_some(),
        fields: &[
            ("cycle_id", I, |r| json!(r.cycle_id)),
            ("mode", S, |r| json!(format!("{:?}", r.mode))),
            ("fault", OS, |r| opt(&r.fault)),
            ("transition", OS, |r| opt(&r.transition)),
            ("event", OS, |r| opt(&r.event)),
        ],
    },
];

/// The topic of the plant's record.
pub const PLANT_TOPIC: &str = "/plant/state";

fn schema_json(
    title: &str,
    description: &str,
    fields: impl Iterator<Item = (String, FieldType)>,
) -> Vec<u8> {
    let mut props = Map::new();
    let mut required = Vec::new();
    for (name, t) in fields {
        props.insert(name.clone(), t.schema());
        required.push(Value::String(name));
    }
    let s = json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": required,
    });
    serde_json::to_vec(&s).expect("a JSON value serialises")
}

impl Stream {
    /// The JSON Schema of this stream's messages.
    pub fn schema(&self) -> Vec<u8> {
        schema_json(
            self.schema_name,
            self.description,
            self.fields.iter().map(|(n, t, _)| (n.to_string(), *t)),
        )
    }

    /// The message of `r` on this stream (whether or not [`Stream::present`]).
    pub fn message(&self, r: &CycleRecord) -> Value {
        Value::Object(
            self.fields
                .iter()
                .map(|(n, _, get)| (n.to_string(), get(r)))
                .collect(),
        )
    }
}

/// The plant's record (`plant --record DIR` writes `DIR/plant.csv`): its columns and rows.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantCsv {
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl PlantCsv {
    /// Reads `path` (the CSV, or the record directory holding `plant.csv`). Every cell must be
    /// a number and the header must have a `time_s` column; errors name the line.
    pub fn read(path: &Path) -> Result<Self, McapExportError> {
        let path = if path.is_dir() {
            path.join("plant.csv")
        } else {
            path.to_owned()
        };
        let f = std::fs::File::open(&path).map_err(|source| McapExportError::Io {
            path: path.clone(),
            source,
        })?;
        Self::from_reader(std::io::BufReader::new(f), &path)
    }

    pub fn from_reader(r: impl BufRead, path: &Path) -> Result<Self, McapExportError> {
        let err = |line: usize, why: String| McapExportError::PlantCsv {
            path: path.to_owned(),
            line,
            why,
        };
        let mut lines = r.lines();
        let header = match lines.next() {
            Some(Ok(h)) => h,
            Some(Err(e)) => return Err(err(1, e.to_string())),
            None => return Err(err(1, "empty file (no header)".into())),
        };
        let columns: Vec<String> = header.split(',').map(|c| c.trim().to_string()).collect();
        if columns.first().map(String::as_str) != Some("time_s") {
            return Err(err(
                1,
                format!(
                    "the first column must be time_s (a plant record's header), found {header:?}"
                ),
            ));
        }
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            let n = i + 2;
            let line = line.map_err(|e| err(n, e.to_string()))?;
            if line.trim().is_empty() {
                continue;
            }
            let row: Vec<f64> = line
                .split(',')
                .enumerate()
                .map(|(k, c)| {
                    c.trim().parse::<f64>().map_err(|_| {
                        err(
                            n,
                            format!(
                                "column {}: {c:?} is not a number",
                                columns.get(k).map_or("(extra)", String::as_str)
                            ),
                        )
                    })
                })
                .collect::<Result<_, _>>()?;
            if row.len() != columns.len() {
                return Err(err(
                    n,
                    format!("{} cells, the header has {}", row.len(), columns.len()),
                ));
            }
            if !(row[0].is_finite() && row[0] >= 0.0) {
                return Err(err(n, format!("time_s = {}: not a plant time", row[0])));
            }
            rows.push(row);
        }
        Ok(Self { columns, rows })
    }
}

/// What an export wrote: messages per topic.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ExportSummary {
    pub messages: BTreeMap<String, u64>,
}

/// Writes `records` (and the plant's rows, if given) as MCAP to `out`. `header` goes into the
/// file's metadata (`delayguard.record`: domain, format version, configuration).
pub fn write_mcap<W: Write + Seek>(
    out: W,
    header: &RecordHeader,
    records: &[CycleRecord],
    plant: Option<&PlantCsv>,
    path: &Path,
) -> Result<ExportSummary, McapExportError> {
    let m = |source| McapExportError::Mcap {
        path: path.to_owned(),
        source,
    };
    let mut w = mcap::WriteOptions::new()
        .profile("")
        .library(concat!("delayguard ", env!("CARGO_PKG_VERSION")))
        .create(out)
        .map_err(m)?;
    let no_meta = BTreeMap::new();
    let mut summary = ExportSummary::default();
    let mut channels = Vec::with_capacity(STREAMS.len());
    for s in STREAMS {
        let schema = w
            .add_schema(s.schema_name, "jsonschema", &s.schema())
            .map_err(m)?;
        channels.push(
            w.add_channel(schema, s.topic, "json", &no_meta)
                .map_err(m)?,
        );
        summary.messages.insert(s.topic.to_string(), 0);
    }
    let mut seq = vec![0u32; STREAMS.len()];
    let mut buf = Vec::with_capacity(512);
    for r in records {
        for (k, s) in STREAMS.iter().enumerate() {
            if !(s.present)(r) {
                continue;
            }
            buf.clear();
            serde_json::to_writer(&mut buf, &s.message(r)).expect("a JSON value serialises");
            let t = (s.log_time_ns)(r);
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channels[k],
                    sequence: seq[k],
                    log_time: t,
                    publish_time: t,
                },
                &buf,
            )
            .map_err(m)?;
            seq[k] = seq[k].wrapping_add(1);
            *summary.messages.entry(s.topic.to_string()).or_default() += 1;
        }
    }
    if let Some(p) = plant {
        let schema = w
            .add_schema(
                "delayguard.PlantState",
                "jsonschema",
                &schema_json(
                    "delayguard.PlantState",
                    "A row of the plant's record (plant.csv): the true state, the applied \
                     command and the track projection.",
                    p.columns.iter().map(|c| (c.clone(), FieldType::Number)),
                ),
            )
            .map_err(m)?;
        let ch = w
            .add_channel(schema, PLANT_TOPIC, "json", &no_meta)
            .map_err(m)?;
        let mut n = 0u64;
        for row in &p.rows {
            let msg: Map<String, Value> = p
                .columns
                .iter()
                .zip(row)
                .map(|(c, &x)| (c.clone(), num(x)))
                .collect();
            buf.clear();
            serde_json::to_writer(&mut buf, &msg).expect("a JSON value serialises");
            let t = crate::clock::secs_to_ns(row[0]);
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: n as u32,
                    log_time: t,
                    publish_time: t,
                },
                &buf,
            )
            .map_err(m)?;
            n += 1;
        }
        summary.messages.insert(PLANT_TOPIC.to_string(), n);
    }
    let meta = mcap::records::Metadata {
        name: "delayguard.record".into(),
        metadata: BTreeMap::from([
            ("domain".to_string(), header.domain.clone()),
            (
                "format_version".to_string(),
                header.format_version.to_string(),
            ),
            (
                "started_unix_s".to_string(),
                header.started_unix_s.to_string(),
            ),
            ("config_toml".to_string(), header.config_toml.clone()),
        ]),
    };
    w.write_metadata(&meta).map_err(m)?;
    w.finish().map_err(m)?;
    Ok(summary)
}

/// [`write_mcap`] into a new file at `path`.
pub fn export_file(
    path: &Path,
    header: &RecordHeader,
    records: &[CycleRecord],
    plant: Option<&PlantCsv>,
) -> Result<ExportSummary, McapExportError> {
    let io = |source| McapExportError::Io {
        path: path.to_owned(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let f = std::fs::File::create(path).map_err(io)?;
    let mut out = std::io::BufWriter::new(f);
    let s = write_mcap(&mut out, header, records, plant, path)?;
    out.flush().map_err(io)?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_schema::GuardMode;
    use std::collections::HashMap;

    fn rec(i: u64) -> CycleRecord {
        let fallback = (10..14).contains(&i);
        CycleRecord {
            cycle_id: i,
            t_ns: 1_000_000_000 + i * 40_000_000,
            state_stamp_ns: 999_000_000 + i * 40_000_000,
            state_seq: 3 * i,
            x_m: 0.5 * i as f64,
            y_m: -0.25,
            yaw_rad: 0.01 * i as f64,
            speed_mps: 12.0,
            steering_actual_rad: 0.02,
            state_flags: 0,
            mode: if fallback {
                GuardMode::MinimumRisk
            } else {
                GuardMode::Primary
            },
            active_policy: if fallback { "" } else { "pp" }.into(),
            primary_policy: "pp".into(),
            tc_measured_s: 0.001 * (1 + i % 4) as f64,
            tc_estimate_s: 0.004,
            td_estimate_s: 0.024,
            qp_ran: !fallback,
            qp_status: 0,
            qp_iterations: 3,
            qp_solve_time_s: 4e-5,
            plan_steering_rad: if i == 7 { f64::NAN } else { 0.03 },
            plan_accel_mps2: 0.4,
            late: i == 3,
            late_plans: u64::from(i > 3),
            clamped_commands: 0,
            fallback_count: u32::from(i >= 10),
            pre_ticks: 40 * i,
            pre_commands_sent: 40 * i,
            pre_missed_ticks: 0,
            pre_minimum_risk_ticks: 0,
            pre_sink_errors: 0,
            fault: fallback.then(|| "policy timed out".into()),
            transition: (i == 10).then(|| "Primary -> MinimumRisk (policy timed out)".into()),
            event: (i == 2).then(|| "activate \"pp\": done".into()),
        }
    }

    fn plant_csv() -> PlantCsv {
        let text = format!(
            "{}\n{}",
            plant::record::CSV_COLUMNS.join(","),
            (0..50)
                .map(|k| {
                    let mut row = vec![format!("{:.9}", 0.98 + 0.02 * k as f64)];
                    row.extend((1..plant::record::CSV_COLUMNS.len()).map(|c| (c * k).to_string()));
                    row.join(",")
                })
                .collect::<Vec<_>>()
                .join("\n")
        );
        PlantCsv::from_reader(text.as_bytes(), Path::new("plant.csv")).unwrap()
    }

    #[test]
    fn the_file_reads_back_with_every_channel_schema_and_message() {
        let records: Vec<CycleRecord> = (0..30).map(rec).collect();
        let plant = plant_csv();
        let header = RecordHeader::new("d1", "[guard]\ndt_s = 0.04\n".into());
        let mut bytes = std::io::Cursor::new(Vec::new());
        let written =
            write_mcap(&mut bytes, &header, &records, Some(&plant), Path::new("x")).unwrap();
        let bytes = bytes.into_inner();

        // The summary section: six channels, JSON with JSON-Schema schemas.
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        let mut topics: Vec<&str> = summary
            .channels
            .values()
            .map(|c| c.topic.as_str())
            .collect();
        topics.sort_unstable();
        assert_eq!(
            topics,
            [
                "/guard/command",
                "/guard/estimator",
                "/guard/fault",
                "/guard/plan",
                "/guard/state",
                "/plant/state"
            ]
        );
        for c in summary.channels.values() {
            assert_eq!(c.message_encoding, "json", "{}", c.topic);
            let s = c.schema.as_ref().expect("a schema");
            assert_eq!(s.encoding, "jsonschema", "{}", c.topic);
            let schema: Value = serde_json::from_slice(&s.data).unwrap();
            assert_eq!(schema["type"], "object");
            assert_eq!(schema["title"], s.name.as_str());
        }
        let stats = summary.stats.expect("statistics");
        assert_eq!(stats.channel_count, 6);
        assert_eq!(stats.message_count, 4 * 30 + 5 + 50);

        // Every message: counted per topic, valid against its schema, log time in plant time.
        let mut counts: HashMap<String, u64> = HashMap::new();
        let mut decoded: HashMap<(String, u64), (u64, Value)> = HashMap::new();
        for msg in mcap::MessageStream::new(&bytes).unwrap() {
            let msg = msg.unwrap();
            let topic = msg.channel.topic.clone();
            *counts.entry(topic.clone()).or_default() += 1;
            let v: Value = serde_json::from_slice(&msg.data).unwrap();
            let schema: Value =
                serde_json::from_slice(&msg.channel.schema.as_ref().unwrap().data).unwrap();
            let props = schema["properties"].as_object().unwrap();
            let obj = v.as_object().unwrap();
            assert_eq!(
                obj.keys().collect::<Vec<_>>(),
                props.keys().collect::<Vec<_>>(),
                "{topic}: message keys are the schema's properties"
            );
            assert_eq!(msg.log_time, msg.publish_time);
            if topic == PLANT_TOPIC {
                let t = v["time_s"].as_f64().unwrap();
                assert_eq!(msg.log_time, crate::clock::secs_to_ns(t));
            } else {
                let stream = STREAMS.iter().find(|s| s.topic == topic).unwrap();
                for (name, t, _) in stream.fields {
                    assert!(t.admits(&obj[*name]), "{topic}.{name} = {}", obj[*name]);
                }
                let id = v["cycle_id"].as_u64().unwrap();
                decoded.insert((topic, id), (msg.log_time, v));
            }
        }
        assert_eq!(counts["/guard/state"], 30);
        assert_eq!(counts["/guard/plan"], 30);
        assert_eq!(counts["/guard/fault"], 5, "cycles 2, 10..13");
        assert_eq!(counts[PLANT_TOPIC], 50);
        for (topic, n) in &written.messages {
            assert_eq!(counts[topic], *n, "{topic}");
        }

        // Decoded messages equal the record's values.
        let r = &records[11];
        let (t, plan) = &decoded[&("/guard/plan".to_string(), 11)];
        assert_eq!(*t, r.t_ns);
        assert_eq!(plan["mode"], "MinimumRisk");
        assert_eq!(plan["active_policy"], "");
        assert_eq!(plan["primary_policy"], "pp");
        assert_eq!(plan["fallback_count"], 1);
        assert_eq!(plan["qp_ran"], false);
        let (t, st) = &decoded[&("/guard/state".to_string(), 11)];
        assert_eq!(*t, r.state_stamp_ns);
        assert_eq!(st["stamp_ns"], r.state_stamp_ns);
        assert_eq!(st["x_m"].as_f64(), Some(r.x_m));
        assert_eq!(st["yaw_rad"].as_f64(), Some(r.yaw_rad));
        let (_, est) = &decoded[&("/guard/estimator".to_string(), 11)];
        assert_eq!(est["tc_measured_s"].as_f64(), Some(r.tc_measured_s));
        assert_eq!(est["td_estimate_s"].as_f64(), Some(r.td_estimate_s));
        let (_, f) = &decoded[&("/guard/fault".to_string(), 10)];
        assert_eq!(f["fault"], "policy timed out");
        assert_eq!(f["transition"], records[10].transition.as_deref().unwrap());
        assert_eq!(f["event"], Value::Null);
        // A cycle without a plan command: null, not a made-up number.
        let (_, c) = &decoded[&("/guard/command".to_string(), 7)];
        assert_eq!(c["steering_rad"], Value::Null);
        assert_eq!(c["accel_mps2"].as_f64(), Some(0.4));
    }

    #[test]
    fn the_plant_csv_is_checked_line_by_line() {
        let cols = plant::record::CSV_COLUMNS.join(",");
        let bad = format!("{cols}\n0.1{}\n0.2,x{}\n", ",1".repeat(18), ",1".repeat(17));
        let e = PlantCsv::from_reader(bad.as_bytes(), Path::new("p.csv")).unwrap_err();
        assert!(e.to_string().contains("line 3"), "{e}");
        assert!(e.to_string().contains("column x_m"), "{e}");
        let short = format!("{cols}\n0.1,1\n");
        let e = PlantCsv::from_reader(short.as_bytes(), Path::new("p.csv")).unwrap_err();
        assert!(e.to_string().contains("2 cells"), "{e}");
        let e = PlantCsv::from_reader("a,b\n".as_bytes(), Path::new("p.csv")).unwrap_err();
        assert!(e.to_string().contains("time_s"), "{e}");
        let good = format!("{cols}\n0.1{}\n", ",1".repeat(18));
        let p = PlantCsv::from_reader(good.as_bytes(), Path::new("p.csv")).unwrap();
        assert_eq!(p.rows.len(), 1);
        assert_eq!(p.columns.len(), plant::record::CSV_COLUMNS.len());
    }
}
