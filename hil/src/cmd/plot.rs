//! `hil plot`: the paper's figures as PNG and SVG, several runs overlaid.

use anyhow::{anyhow, Result};
use hil::logs::all_controller_logs;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Controller logs, or run directories holding them; overlaid in one figure each.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// Output directory.
    #[arg(short, long)]
    out: PathBuf,
    /// Only this time window, T0:T1 seconds.
    #[arg(long, allow_hyphen_values = true)]
    zoom: Option<String>,
    /// TrueType font for the labels (default: DejaVu Sans from the system).
    #[arg(long)]
    font: Option<PathBuf>,
    /// Skip a log's damaged chunks and records (with a note naming each) and read the rest,
    /// instead of refusing it.
    #[arg(long)]
    recover: bool,
}

/// `T0:T1` in seconds.
fn parse_zoom(z: &str) -> Result<(f64, f64)> {
    let (a, b) = z
        .split_once(':')
        .ok_or_else(|| anyhow!("--zoom takes T0:T1, got '{z}'"))?;
    let p = |v: &str| {
        v.parse::<f64>()
            .map_err(|_| anyhow!("--zoom: '{v}' is not a number"))
    };
    Ok((p(a)?, p(b)?))
}

pub fn run(args: Args) -> Result<i32> {
    hil::logs::recover_damaged_logs(args.recover);
    let zoom = args.zoom.as_deref().map(parse_zoom).transpose()?;
    let files = hil::plots::plot(
        &all_controller_logs(&args.logs)?,
        &args.out,
        zoom,
        args.font.as_deref(),
    )?;
    for f in files {
        println!("{}", f.display());
    }
    Ok(0)
}
