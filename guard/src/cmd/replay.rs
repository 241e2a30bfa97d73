//! `guard replay FILE [--csv OUT] [--mcap OUT.mcap [--plant DIR|CSV]] [--json]`: a flight
//! record's summary, its cycles as CSV, and the record (with the plant's) as MCAP
//! ([`guard::mcap_export`]).
//!
//! A damaged record (frames whose checksum or length prefix is bad) is read as far as it can
//! be: the summary and the CSV cover every record that checks, a warning names the first bad
//! record, and the exit status is [`EXIT_DAMAGED`] so that scripts notice. A record merely cut
//! short (the guard was killed) exits 0 with a warning.

use std::path::PathBuf;

use std::io::Write;

use anyhow::Context;
use guard::recorder::{write_csv, Replay, Summary};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A flight record written by `guard run` (`recorder.path`).
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Write every cycle as one CSV row to this file (`-` for standard output).
    #[arg(long, value_name = "OUT")]
    pub csv: Option<PathBuf>,
    /// Write the record as MCAP (one channel per stream, JSON with JSON Schemas, plant time),
    /// for Foxglove and ROS 2 tooling.
    #[arg(long, value_name = "OUT.mcap")]
    pub mcap: Option<PathBuf>,
    /// With `--mcap`: add the plant's record (`plant --record DIR`: the directory or its
    /// `plant.csv`) as the channel `/plant/state`.
    #[arg(long, value_name = "DIR|CSV", requires = "mcap")]
    pub plant: Option<PathBuf>,
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Print the run's configuration (TOML) as recorded.
    #[arg(long)]
    pub config: bool,
}

/// Exit status of `guard replay` on a damaged record (after printing what it could read).
pub const EXIT_DAMAGED: u8 = 4;

pub fn run(args: Args) -> anyhow::Result<()> {
    match report(args) {
        // `guard replay FILE --csv - | head`: the reader is gone, which is not an error.
        Err(e)
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            Ok(())
        }
        r => r,
    }
}

fn report(args: Args) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    let replay = Replay::read(&args.file)?;
    let damage = replay.damage.clone();
    let summary = Summary::of(&replay);
    let to_stdout = args.csv.as_deref().is_some_and(|p| p.as_os_str() == "-");
    if !to_stdout {
        if args.json {
            writeln!(out, "{}", serde_json::to_string_pretty(&summary)?)?;
        } else {
            writeln!(
                out,
                "flight record {} (domain {}, format {})",
                args.file.display(),
                replay.header.domain,
                replay.header.format_version
            )?;
            write!(out, "{summary}")?;
        }
        if args.config {
            writeln!(out, "{}", replay.header.config_toml)?;
        }
    }
    if let Some(path) = &args.csv {
        if to_stdout {
            write_csv(&replay.records, &mut out).context("writing CSV to standard output")?;
        } else {
            let f = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            write_csv(&replay.records, f).with_context(|| format!("writing {}", path.display()))?;
            writeln!(
                out,
                "wrote {} ({} rows)",
                path.display(),
                replay.records.len()
            )?;
        }
    }
    if let Some(path) = &args.mcap {
        let plant = args
            .plant
            .as_deref()
            .map(guard::mcap_export::PlantCsv::read)
            .transpose()?;
        let written =
            guard::mcap_export::export_file(path, &replay.header, &replay.records, plant.as_ref())?;
        if !to_stdout {
            let counts: Vec<String> = written
                .messages
                .iter()
                .map(|(t, n)| format!("{t} {n}"))
                .collect();
            writeln!(out, "wrote {} ({})", path.display(), counts.join(", "))?;
        }
    }
    if let Some(d) = damage {
        return Err(super::Exit {
            code: EXIT_DAMAGED,
            message: format!("flight record {} is damaged: {d}", args.file.display()),
        }
        .into());
    }
    Ok(())
}
