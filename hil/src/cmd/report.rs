//! `hil report`: the metrics of runs, as text or JSON.

use anyhow::{bail, Result};
use hil::logs::{all_controller_logs, analyse_controller_log};
use hil_analysis::render::render_report;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Controller logs, or run directories holding them (`hil run`'s, or one run's).
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// Leave out t < T0 seconds (the start transient).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    t0: f64,
    /// Bit rate for the bus-load figure, bit/s.
    #[arg(long, default_value_t = 1_000_000.0, allow_negative_numbers = true)]
    bitrate: f64,
    /// One JSON object per run instead of text (a list when several).
    #[arg(long)]
    json: bool,
    /// Skip a log's damaged chunks and records (with a note naming each) and read the rest,
    /// instead of refusing it.
    #[arg(long)]
    recover: bool,
}

pub fn run(args: Args) -> Result<i32> {
    let Args {
        logs,
        t0,
        bitrate,
        json,
        recover,
    } = args;
    hil::logs::recover_damaged_logs(recover);
    if !(t0.is_finite() && t0 >= 0.0 && bitrate.is_finite() && bitrate >= 1000.0) {
        bail!("--t0 must be zero or positive and --bitrate at least 1000, got {t0} and {bitrate}");
    }
    let paths = all_controller_logs(&logs)?;
    let mut all = vec![];
    for p in &paths {
        let m = analyse_controller_log(p, t0, bitrate)?;
        if !json {
            println!("{}", render_report(p, &m));
        }
        all.push(m);
    }
    if json {
        let v = if all.len() == 1 {
            serde_json::to_value(&all[0])?
        } else {
            serde_json::to_value(&all)?
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(0)
}
