//! `hil compare`: one table across runs, laid out like the paper's Table 3.

use crate::logs::{all_controller_logs, analyse_controller_log};
use crate::metrics::RunMetrics;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    #[arg(long, default_value_t = 0.0)]
    t0: f64,
}

pub fn run(args: Args) -> Result<i32> {
    let paths = all_controller_logs(&args.logs)?;
    let metrics = paths
        .iter()
        .map(|p| analyse_controller_log(p, args.t0, 1e6))
        .collect::<Result<Vec<_>>>()?;
    let refs: Vec<&RunMetrics> = metrics.iter().collect();
    print!("{}", crate::table::render(&refs));
    Ok(0)
}
