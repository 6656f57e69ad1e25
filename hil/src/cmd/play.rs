//! `hil play`: a log's frames back on a bus with their original timing.

use anyhow::{anyhow, bail, Result};
use bus::BusSpec;
use hil::logs::replay;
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
    /// Play a log whose times go backwards, in file order (a frame whose time is before the
    /// previous one's is sent right after it), instead of refusing it.
    #[arg(long)]
    allow_backwards: bool,
    /// Refuse a log with a gap between two frames longer than this many seconds of log time
    /// (so no wait is longer than it, divided by --speed).
    #[arg(long, default_value_t = 10.0)]
    max_gap: f64,
    /// Skip the damaged chunks of an MCAP log (with a note naming each) and play the rest.
    #[arg(long)]
    recover: bool,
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
        allow_backwards,
        max_gap,
        recover,
    } = args;
    if !(speed.is_finite() && speed > 0.0) {
        bail!("--speed must be positive, got {speed}");
    }
    if !(max_gap.is_finite() && max_gap > 0.0) {
        bail!("--max-gap must be a positive number of seconds, got {max_gap}");
    }
    hil::logs::recover_damaged_logs(recover);
    let ids = only
        .map(|v| v.iter().map(|s| parse_id(s)).collect::<Result<Vec<u16>>>())
        .transpose()?;
    let mut frames = replay::playable_frames(&log)?;
    if let Some(ids) = &ids {
        frames = frames.only(ids);
        if frames.frames.is_empty() {
            bail!(
                "nothing to play: {} has no frames with those IDs",
                log.display()
            );
        }
    } else if frames.frames.is_empty() {
        bail!("nothing to play: {} has no frames", log.display());
    }
    let plan = replay::schedule(&frames, speed, allow_backwards, max_gap)
        .map_err(|e| anyhow!("{}: {e}", log.display()))?;
    if let Some(first) = plan.backwards.first() {
        eprintln!(
            "warning: {}: its times go backwards at {} frame(s), the first at {}: played in file order, each right after the frame before it",
            log.display(),
            plan.backwards.len(),
            frames.place(*first)
        );
    }
    let mut b = BusSpec::parse(&bus)?.open(&[])?;
    // Ctrl-C stops the playback, and a DAQ it drove is left at 0 V and e-stopped.
    bus::shutdown::install();
    let r = replay::play(
        &frames.frames,
        &plan.due_ns,
        b.as_mut(),
        &bus::shutdown::requested,
    )?;
    if r.interrupted {
        eprintln!(
            "hil play: interrupted after {} of {} frames; {} frame(s) sent to leave the DAQ safe",
            r.frames,
            frames.frames.len(),
            r.safe_frames
        );
        return Ok(super::INTERRUPTED);
    }
    println!(
        "played {} frames on {bus} at {speed}x: timing error against the log p50 {:.1} us, p99 {:.1} us, max {:.1} us",
        r.frames, r.error_us.p50, r.error_us.p99, r.error_us.max
    );
    Ok(0)
}
