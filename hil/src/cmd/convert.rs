//! `hil convert`: another CAN tool's log as an MCAP log of this harness.

use anyhow::Result;
use hil::logs::canlog;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The log to convert: Vector ASC or BLF, ASAM MDF4 bus logging, or candump -L.
    input: PathBuf,
    /// The MCAP log to write.
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(args: Args) -> Result<i32> {
    let n = canlog::convert(&args.input, &args.output)?;
    eprintln!("{n} records to {}", args.output.display());
    Ok(0)
}
