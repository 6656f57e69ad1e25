//! `hil busload`: the bus load of the protocol's frame plan, without stuffing and with
//! worst-case stuffing.

use anyhow::{bail, Result};
use protocol::busload::{bus_load, frame_bits_unstuffed, frame_bits_worst_case, frame_plan};

#[derive(clap::Args)]
pub struct Args {
    /// Control loop rates in Hz.
    #[arg(long = "loop-hz", value_delimiter = ',', default_values_t = vec![1000.0, 2000.0])]
    loop_hz: Vec<f64>,
    /// Bit rates in bit/s.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1_000_000.0, 500_000.0])]
    bitrate: Vec<f64>,
}

pub fn run(args: Args) -> Result<i32> {
    let Args { loop_hz, bitrate } = args;
    if let Some(bad) = loop_hz
        .iter()
        .chain(&bitrate)
        .find(|v| !(v.is_finite() && **v > 0.0))
    {
        bail!("rates must be positive numbers, got {bad}");
    }
    println!("Frame plan (classic CAN, 11-bit IDs; bits per frame without stuffing / worst case):");
    println!(
        "  {:<22} {:>5} {:>5} {:>8} {:>12}",
        "frame", "ID", "bytes", "bits", "rate"
    );
    for f in frame_plan(1.0) {
        let rate = if f.per_second == 1.0 {
            "1 per cycle".to_owned()
        } else {
            format!("{} Hz", f.per_second)
        };
        println!(
            "  {:<22} 0x{:03X} {:>5} {:>3}-{:<3} {:>12}",
            f.name,
            f.id,
            f.len,
            frame_bits_unstuffed(f.len),
            frame_bits_worst_case(f.len),
            rate
        );
    }
    println!();
    println!(
        "  {:>9} {:>11} {:>16} {:>11}",
        "loop", "bit rate", "no stuffing", "worst case"
    );
    for &hz in &loop_hz {
        for &br in &bitrate {
            let (lo, hi) = bus_load(&frame_plan(hz), br);
            println!(
                "  {:>6} Hz {:>6} kbit/s {:>14.1} % {:>9.1} %{}",
                hz,
                br / 1000.0,
                lo * 100.0,
                hi * 100.0,
                if hi > 1.0 { "  (does not fit)" } else { "" }
            );
        }
    }
    Ok(0)
}
