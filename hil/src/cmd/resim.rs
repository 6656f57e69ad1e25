//! `hil resim`: a fresh controller re-run on a log's feedback, its commands checked bit for
//! bit against the logged ones.

use anyhow::Result;
use hil::logs::replay::{self, Resim};
use hil::logs::{check_front, one_controller_log};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// A controller log, or a run directory holding one.
    log: PathBuf,
    /// Skip a log's damaged chunks and records (with a note naming each) and read the rest,
    /// instead of refusing it.
    #[arg(long)]
    recover: bool,
}

pub fn run(args: Args) -> Result<i32> {
    hil::logs::recover_damaged_logs(args.recover);
    let log = one_controller_log(&args.log)?;
    let (_, front) = check_front(&log, &["controller"])?;
    match replay::resim(&log, &front)? {
        Resim::Identical { cycles } => {
            println!("resim: {cycles} cycles, every command identical to the log, bit for bit");
            Ok(0)
        }
        Resim::Diverged {
            cycle,
            logged,
            resimulated,
        } => {
            println!(
                "resim: commands diverge first at cycle {cycle}: logged {logged}, re-simulated {}",
                resimulated.as_deref().unwrap_or("no command")
            );
            Ok(1)
        }
    }
}
