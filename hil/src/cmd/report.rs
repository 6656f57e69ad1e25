//! `hil report`: the metrics of runs, as text or JSON.

use anyhow::{bail, Result};
use hil::logs::{all_controller_logs, analyse_controller_log, bus_report};
use hil_analysis::render::render_report;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Controller logs, or run directories holding them (`hil run`'s, or one run's); or
    /// another tool's log (Vector ASC, BLF, ASAM MDF4) or one `hil convert` made, whose report is the
    /// bus's: frames by kind, rejected by reason, lost by counter, bus load, periods.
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
    // Another tool's log (or one `hil convert` made) holds frames and nothing of a node: its
    // report is the bus's.
    let (frames_only, node_logs): (Vec<PathBuf>, Vec<PathBuf>) = logs
        .into_iter()
        .partition(|p| p.is_file() && bus_report::is_frames_only(p));
    let mut all = vec![];
    for p in &frames_only {
        let f = bus_report::bus_figures(p, bitrate)?;
        if !json {
            println!("{}", bus_report::render(p, &f));
        }
        all.push(serde_json::to_value(&f)?);
    }
    for p in &all_controller_logs(&node_logs)? {
        let m = analyse_controller_log(p, t0, bitrate)?;
        if !json {
            println!("{}", render_report(p, &m));
        }
        all.push(serde_json::to_value(&m)?);
    }
    if json {
        let v = if all.len() == 1 {
            all.remove(0)
        } else {
            serde_json::Value::Array(all)
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    Ok(0)
}
