//! Drive logs `guard identify` reads: the documented plain CSV, and the bundled plant's CSV.
//!
//! # The plain CSV (the format for a real vehicle)
//!
//! A header row naming the columns, then one row per sample; `#` lines and blank lines are
//! ignored; the columns may come in any order and extra columns are ignored.
//!
//! | column | required | meaning |
//! | --- | --- | --- |
//! | `time_s` | yes | sample time, seconds, strictly increasing (any origin) |
//! | `cmd_steering_rad` | yes | the last road-wheel steering command **sent** to the actuator at or before `time_s` (before its processing delay `t_a`) |
//! | `steering_rad` | yes | the measured road-wheel steering angle at `time_s` |
//! | `speed_mps` | yes | the measured speed |
//! | `yaw_rate_radps` | no | the measured yaw rate (needed for the understeer fit) |
//! | `lat_accel_mps2`, `long_accel_mps2` | no | read and checked, not used by this version (the steady-state fit uses `v r`) |
//!
//! A command that is the one *in effect* (after `t_a`) rather than the one sent hides the dead
//! time: such a log identifies `K_delta` and the limits but reports `t_a` as not observable.
//!
//! # The plant's CSV (`plant --record DIR`, `plant::record::CSV_COLUMNS`)
//!
//! Recognised by its header. Its `cmd_steering_rad` is the command in effect (after `t_a`), so
//! `t_a` is not observable from it; `steering_actual_rad`, `speed_mps` and `yaw_rate_radps` are
//! the measured signals.

use std::path::{Path, PathBuf};

/// The columns of the plain CSV that must be present.
pub const PLAIN_REQUIRED: &[&str] = &["time_s", "cmd_steering_rad", "steering_rad", "speed_mps"];
/// Optional columns of the plain CSV that are read (and must then be numbers on every row).
pub const PLAIN_OPTIONAL: &[&str] = &["yaw_rate_radps", "lat_accel_mps2", "long_accel_mps2"];

/// What the commanded steering column means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandTiming {
    /// The command as sent: the dead time `t_a` lies between it and the response.
    Sent,
    /// The command in effect (after `t_a`): the dead time is not in the log.
    Applied,
}

/// Which reader produced a log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    /// The documented plain CSV (module docs).
    Plain,
    /// The bundled plant's per-step CSV.
    PlantCsv,
}

impl LogFormat {
    pub fn name(self) -> &'static str {
        match self {
            LogFormat::Plain => "plain CSV",
            LogFormat::PlantCsv => "plant CSV",
        }
    }
}

/// A drive log in the identifier's terms. Every vector has one entry per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveLog {
    pub format: LogFormat,
    pub command_timing: CommandTiming,
    pub time_s: Vec<f64>,
    pub cmd_steering_rad: Vec<f64>,
    pub steering_rad: Vec<f64>,
    pub speed_mps: Vec<f64>,
    pub yaw_rate_radps: Option<Vec<f64>>,
}

/// A log that cannot be read; names the file, the line and the column.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("cannot read drive log {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("drive log: no header row")]
    NoHeader,
    #[error("drive log: the header has no column {column:?} (a plain CSV needs {needed}; the plant's CSV is recognised by its own header)")]
    MissingColumn { column: String, needed: String },
    #[error("drive log line {line}: {column} = {value:?}: {why}")]
    Value {
        line: usize,
        column: String,
        value: String,
        why: String,
    },
    #[error("drive log line {line}: {found} fields, the header has {expected}")]
    Fields {
        line: usize,
        found: usize,
        expected: usize,
    },
    #[error("drive log line {line}: time_s = {time_s} does not increase (previous {previous})")]
    Time {
        line: usize,
        time_s: f64,
        previous: f64,
    },
    #[error("drive log: {0} samples, at least {MIN_SAMPLES} are needed")]
    TooShort(usize),
}

/// Fewer samples than this cannot identify anything.
pub const MIN_SAMPLES: usize = 20;

impl DriveLog {
    /// Reads a file (format from its header).
    pub fn read(path: &Path) -> Result<DriveLog, LogError> {
        let text = std::fs::read_to_string(path).map_err(|source| LogError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text)
    }

    /// Parses CSV text (format from its header).
    pub fn parse(text: &str) -> Result<DriveLog, LogError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let (_, header) = lines.next().ok_or(LogError::NoHeader)?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let col = |name: &str| names.iter().position(|n| *n == name);
        let is_plant = col("steering_actual_rad").is_some() && col("x_m").is_some();
        let (format, timing, steer_name) = if is_plant {
            (
                LogFormat::PlantCsv,
                CommandTiming::Applied,
                "steering_actual_rad",
            )
        } else {
            (LogFormat::Plain, CommandTiming::Sent, "steering_rad")
        };
        let required: Vec<&str> = ["time_s", "cmd_steering_rad", steer_name, "speed_mps"].into();
        let mut idx = Vec::new();
        for r in &required {
            idx.push(col(r).ok_or_else(|| LogError::MissingColumn {
                column: (*r).to_owned(),
                needed: PLAIN_REQUIRED.join(", "),
            })?);
        }
        let yaw_idx = col("yaw_rate_radps");
        // Optional columns are checked as numbers when present, so a broken one is named.
        let checked: Vec<(usize, &str)> = PLAIN_OPTIONAL
            .iter()
            .filter_map(|n| col(n).map(|i| (i, *n)))
            .collect();
        let mut log = DriveLog {
            format,
            command_timing: timing,
            time_s: Vec::new(),
            cmd_steering_rad: Vec::new(),
            steering_rad: Vec::new(),
            speed_mps: Vec::new(),
            yaw_rate_radps: yaw_idx.map(|_| Vec::new()),
        };
        for (line, row) in lines {
            let fields: Vec<&str> = row.split(',').map(str::trim).collect();
            if fields.len() != names.len() {
                return Err(LogError::Fields {
                    line,
                    found: fields.len(),
                    expected: names.len(),
                });
            }
            let num = |i: usize| -> Result<f64, LogError> {
                let s = fields[i];
                let v: f64 = s.parse().map_err(|_| LogError::Value {
                    line,
                    column: names[i].to_owned(),
                    value: s.to_owned(),
                    why: "not a number".into(),
                })?;
                if !v.is_finite() {
                    return Err(LogError::Value {
                        line,
                        column: names[i].to_owned(),
                        value: s.to_owned(),
                        why: "not finite".into(),
                    });
                }
                Ok(v)
            };
            let t = num(idx[0])?;
            if let Some(&prev) = log.time_s.last() {
                if t <= prev {
                    return Err(LogError::Time {
                        line,
                        time_s: t,
                        previous: prev,
                    });
                }
            }
            for (i, name) in [(idx[1], "cmd_steering_rad"), (idx[2], steer_name)] {
                let v = num(i)?;
                if v.abs() >= std::f64::consts::FRAC_PI_2 {
                    return Err(LogError::Value {
                        line,
                        column: name.into(),
                        value: fields[i].into(),
                        why: "a road-wheel angle must be below pi/2 rad (degrees?)".into(),
                    });
                }
            }
            for &(i, _) in &checked {
                num(i)?;
            }
            log.time_s.push(t);
            log.cmd_steering_rad.push(num(idx[1])?);
            log.steering_rad.push(num(idx[2])?);
            log.speed_mps.push(num(idx[3])?);
            if let (Some(i), Some(v)) = (yaw_idx, log.yaw_rate_radps.as_mut()) {
                v.push(num(i)?);
            }
        }
        if log.len() < MIN_SAMPLES {
            return Err(LogError::TooShort(log.len()));
        }
        Ok(log)
    }

    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// Median sample interval, seconds.
    pub fn sample_period_s(&self) -> f64 {
        let mut d: Vec<f64> = self.time_s.windows(2).map(|w| w[1] - w[0]).collect();
        d.sort_by(f64::total_cmp);
        d.get(d.len() / 2).copied().unwrap_or(0.0)
    }

    pub fn duration_s(&self) -> f64 {
        match (self.time_s.first(), self.time_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }

    /// The log as the plain CSV (module docs), e.g. for a log assembled in code.
    pub fn to_plain_csv(&self) -> String {
        let mut out = String::from("time_s,cmd_steering_rad,steering_rad,speed_mps");
        if self.yaw_rate_radps.is_some() {
            out.push_str(",yaw_rate_radps");
        }
        out.push('\n');
        for i in 0..self.len() {
            out.push_str(&format!(
                "{},{},{},{}",
                self.time_s[i], self.cmd_steering_rad[i], self.steering_rad[i], self.speed_mps[i]
            ));
            if let Some(r) = &self.yaw_rate_radps {
                out.push_str(&format!(",{}", r[i]));
            }
            out.push('\n');
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: usize) -> String {
        let mut s =
            String::from("# a comment\ntime_s,speed_mps,cmd_steering_rad,steering_rad,extra\n");
        for i in 0..n {
            s.push_str(&format!("{},10,0.1,0.05,x\n", i as f64 * 0.01));
        }
        s
    }

    #[test]
    fn plain_csv_any_column_order_extra_columns_ignored() {
        let log = DriveLog::parse(&rows(30)).unwrap();
        assert_eq!(log.format, LogFormat::Plain);
        assert_eq!(log.command_timing, CommandTiming::Sent);
        assert_eq!(log.len(), 30);
        assert_eq!(log.steering_rad[3], 0.05);
        assert_eq!(log.cmd_steering_rad[3], 0.1);
        assert!(log.yaw_rate_radps.is_none());
        assert!((log.sample_period_s() - 0.01).abs() < 1e-12);
        let again = DriveLog::parse(&log.to_plain_csv()).unwrap();
        assert_eq!(again, log);
    }

    #[test]
    fn errors_name_the_line_and_column() {
        let mut s = rows(30);
        s = s.replacen("0.2,10,0.1", "0.2,10,nan", 1);
        let e = DriveLog::parse(&s).unwrap_err().to_string();
        assert!(
            e.contains("line 23") && e.contains("cmd_steering_rad"),
            "{e}"
        );
        let e = DriveLog::parse("time_s,steering_rad\n0,0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cmd_steering_rad"), "{e}");
        let s = rows(30).replacen("0.05,10", "0.01,10", 1);
        let e = DriveLog::parse(&s).unwrap_err().to_string();
        assert!(e.contains("does not increase"), "{e}");
        let s = rows(30).replacen("10,0.1,0.05", "10,20,0.05", 1);
        let e = DriveLog::parse(&s).unwrap_err().to_string();
        assert!(e.contains("degrees"), "{e}");
        let e = DriveLog::parse(&rows(5)).unwrap_err().to_string();
        assert!(e.contains("5 samples"), "{e}");
    }

    #[test]
    fn the_plant_csv_is_recognised_and_its_command_is_the_applied_one() {
        let mut s = plant::record::CSV_COLUMNS.join(",");
        s.push('\n');
        for i in 0..25 {
            let vals: Vec<String> = plant::record::CSV_COLUMNS
                .iter()
                .map(|c| {
                    if *c == "time_s" {
                        format!("{}", i as f64 * 0.01)
                    } else {
                        "0".into()
                    }
                })
                .collect();
            s.push_str(&vals.join(","));
            s.push('\n');
        }
        let log = DriveLog::parse(&s).unwrap();
        assert_eq!(log.format, LogFormat::PlantCsv);
        assert_eq!(log.command_timing, CommandTiming::Applied);
        assert!(log.yaw_rate_radps.is_some());
    }
}
