//! `guard ipc-layout`: the manifest of the IPC contract (`ipc_schema::layout`), for clients in
//! other languages. `--json` prints it as JSON (what `clients/python` is generated from); without
//! it, a short table of the payloads.

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The whole manifest as JSON: payload layouts, control-plane types, services, constants.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.json {
        print!("{}", ipc_schema::layout::manifest_json());
        return Ok(());
    }
    for p in ipc_schema::layout::payloads() {
        println!(
            "{} (type_name {:?}, {} bytes, align {})",
            p.name, p.type_name, p.size, p.align
        );
        for f in &p.fields {
            println!("  {:>4}  {:<22} {}", f.offset, f.name, f.ty);
        }
    }
    println!("control plane: `guard ipc-layout --json` lists its bincode types");
    Ok(())
}
