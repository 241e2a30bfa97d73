//! `guard synth`: write a seeded synthetic computation-time trace.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use plant::compute_delay::Synthetic;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Load shape: stationary, step, drift, lognormal or bursts (parameters as in
    /// `plant::compute_delay::Synthetic::default_for`).
    #[arg(long)]
    pub shape: String,
    /// Number of samples.
    #[arg(long, default_value_t = 2000)]
    pub len: usize,
    /// RNG seed (same seed, same trace).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output file (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let spec = Synthetic::default_for(&args.shape, args.len)?;
    let values = spec.generate(args.len, args.seed)?;
    let mut text = format!(
        "# synthetic computation times (s): {spec}; {} samples, seed {}\n",
        args.len, args.seed
    );
    for v in &values {
        text.push_str(&format!("{v}\n"));
    }
    match &args.out {
        Some(path) => std::fs::write(path, text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => std::io::stdout()
            .write_all(text.as_bytes())
            .context("cannot write to standard output")?,
    }
    Ok(())
}
