//! `hil play`: a log's frames back on a bus with their original timing.

use crate::replay;
use anyhow::{anyhow, bail, Result};
use bus::BusSpec;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// An MCAP log of this harness, or a candump -L log.
    log: PathBuf,
    /// The bus to play onto: socketcan:IFACE or local[:NAME].
    #[arg(long)]
    bus: String,
    /// Playback speed (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Only these IDs (hex, comma-separated, e.g. 080,180).
    #[arg(long, value_delimiter = ',')]
    only: Option<Vec<String>>,
}

/// A CAN ID in hex, with or without `0x`.
fn parse_id(s: &str) -> Result<u16> {
    u16::from_str_radix(s.trim_start_matches("0x"), 16)
        .map_err(|_| anyhow!("--only: '{s}' is not a hex CAN ID"))
}

pub fn run(args: Args) -> Result<i32> {
    let Args {
        log,
        bus,
        speed,
        only,
    } = args;
    if !(speed.is_finite() && speed > 0.0) {
        bail!("--speed must be positive, got {speed}");
    }
    let ids = only
        .map(|v| v.iter().map(|s| parse_id(s)).collect::<Result<Vec<u16>>>())
        .transpose()?;
    let frames = replay::playable_frames(&log)?;
    let mut b = BusSpec::parse(&bus)?.open(&[])?;
    let r = replay::play(&frames, b.as_mut(), speed, ids.as_deref())?;
    println!(
        "played {} frames on {bus} at {speed}x: timing error against the log p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        r.frames, r.error_us.p50, r.error_us.p99, r.error_us.max
    );
    Ok(0)
}
