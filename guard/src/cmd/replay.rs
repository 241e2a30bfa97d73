//! `guard replay FILE [--csv OUT] [--json]`: a flight record's summary, and its cycles as CSV.

use std::path::PathBuf;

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
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Print the run's configuration (TOML) as recorded.
    #[arg(long)]
    pub config: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let replay = Replay::read(&args.file)?;
    let summary = Summary::of(&replay);
    let to_stdout = args.csv.as_deref().is_some_and(|p| p.as_os_str() == "-");
    if !to_stdout {
        if args.json {
            println!("{}", serde_json::to_string_pretty(&summary)?);
        } else {
            println!(
                "flight record {} (domain {}, format {})",
                args.file.display(),
                replay.header.domain,
                replay.header.format_version
            );
            print!("{summary}");
        }
        if args.config {
            println!("{}", replay.header.config_toml);
        }
    }
    if let Some(out) = &args.csv {
        if to_stdout {
            write_csv(&replay.records, std::io::stdout().lock())
                .context("writing CSV to standard output")?;
        } else {
            let f = std::fs::File::create(out)
                .with_context(|| format!("creating {}", out.display()))?;
            write_csv(&replay.records, f).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({} rows)", out.display(), replay.records.len());
        }
    }
    Ok(())
}
