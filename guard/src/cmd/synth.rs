//! `guard synth`: write a seeded synthetic computation-time trace, a member of the evaluation
//! family, or the family's list.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use plant::compute_delay::{
    family, family_member, Synthetic, DEFAULT_FAMILY_SEED, DEFAULT_FAMILY_SIZE,
};

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("what").required(true).args(["shape", "member", "list_family"])))]
pub struct Args {
    /// Load shape: stationary, step, drift, lognormal, bursts, bimodal, pareto or throttled
    /// (parameters as in `plant::compute_delay::Synthetic::default_for`).
    #[arg(long)]
    pub shape: Option<String>,
    /// Number of samples (with --shape).
    #[arg(long, default_value_t = 2000)]
    pub len: usize,
    /// RNG seed (same seed, same trace; with --shape).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Member `I` of the evaluation family (`plant::compute_delay::family`; its own length and
    /// parameters), the traces `guard estimate --family` scores.
    #[arg(long, value_name = "I")]
    pub member: Option<usize>,
    /// List the first `--count` members of the family: name, length, parameters.
    #[arg(long)]
    pub list_family: bool,
    /// Members listed by --list-family.
    #[arg(long, default_value_t = DEFAULT_FAMILY_SIZE)]
    pub count: usize,
    /// Seed of the family (--member, --list-family).
    #[arg(long, default_value_t = DEFAULT_FAMILY_SEED)]
    pub family_seed: u64,
    /// Output file (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let text = if args.list_family {
        let mut text = format!(
            "# evaluation family, seed {}: index, name, samples, load\n",
            args.family_seed
        );
        for m in family(args.count, args.family_seed) {
            text.push_str(&format!(
                "{}\t{}\t{}\t{}\n",
                m.index,
                m.name(),
                m.len,
                m.spec
            ));
        }
        text
    } else {
        let (spec, len, seed, what) = match (&args.shape, args.member) {
            (Some(shape), _) => {
                let spec = Synthetic::default_for(shape, args.len)?;
                (spec, args.len, args.seed, String::new())
            }
            (None, Some(i)) => {
                let m = family_member(i, args.family_seed);
                let what = format!(
                    "family seed {} member {} ({}); ",
                    args.family_seed,
                    i,
                    m.name()
                );
                (m.spec, m.len, m.seed, what)
            }
            (None, None) => anyhow::bail!("give --shape, --member or --list-family"),
        };
        let values = spec.generate(len, seed)?;
        let mut text = format!(
            "# synthetic computation times (s): {what}{spec}; {len} samples, seed {seed}\n"
        );
        for v in &values {
            text.push_str(&format!("{v}\n"));
        }
        text
    };
    match &args.out {
        Some(path) => std::fs::write(path, text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => std::io::stdout()
            .write_all(text.as_bytes())
            .context("cannot write to standard output")?,
    }
    Ok(())
}
