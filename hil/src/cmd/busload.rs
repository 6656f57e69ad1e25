//! `hil busload`: the bus load of a DAQ profile's frame plan (the native protocol's, or a
//! CANopen plant's), without stuffing and with worst-case stuffing.

use anyhow::{bail, Result};
use canopen::select::DaqSelection;
use protocol::busload::{
    bus_load, frame_bits_unstuffed, frame_bits_worst_case, frame_plan, PlannedFrame,
};

#[derive(clap::Args)]
pub struct Args {
    /// Control loop rates in Hz.
    #[arg(long = "loop-hz", value_delimiter = ',', default_values_t = vec![1000.0, 2000.0])]
    loop_hz: Vec<f64>,
    /// Bit rates in bit/s.
    #[arg(long, value_delimiter = ',', default_values_t = vec![1_000_000.0, 500_000.0])]
    bitrate: Vec<f64>,
    /// The DAQ profile whose frames are counted: native, canopen[:MAP.toml] (the plant of a
    /// device map; without one, the stock plant) or cia402[:MAP.toml] (two drives).
    #[arg(long, default_value = "native")]
    daq: String,
}

/// Whose frame plan.
#[derive(Debug, Clone, PartialEq)]
enum Plan {
    Native,
    Canopen(Box<canopen::DeviceMap>),
    Cia402(Box<canopen::drives::DriveMap>),
}

impl Plan {
    /// `native`, `canopen[:MAP.toml]` or `cia402[:MAP.toml]` (the map read and checked).
    fn parse(daq: &str) -> Result<Self> {
        Ok(match DaqSelection::parse(daq)? {
            DaqSelection::Native => Self::Native,
            DaqSelection::Canopen { map, .. } => Self::Canopen(Box::new(map)),
            DaqSelection::Cia402 { map, .. } => Self::Cia402(Box::new(map)),
        })
    }

    fn frames(&self, loop_hz: f64) -> Vec<PlannedFrame> {
        match self {
            Self::Native => frame_plan(loop_hz),
            Self::Canopen(map) => canopen::busload::frame_plan(map, loop_hz),
            Self::Cia402(map) => canopen::busload::drive_frame_plan(map, loop_hz),
        }
    }

    fn title(&self) -> &'static str {
        match self {
            Self::Native => "Frame plan",
            Self::Canopen(_) => "CANopen frame plan",
            Self::Cia402(_) => "CiA 402 frame plan (two drives)",
        }
    }
}

pub fn run(args: Args) -> Result<i32> {
    let Args {
        loop_hz,
        bitrate,
        daq,
    } = args;
    if let Some(bad) = loop_hz
        .iter()
        .chain(&bitrate)
        .find(|v| !(v.is_finite() && **v > 0.0))
    {
        bail!("rates must be positive numbers, got {bad}");
    }
    let plan = Plan::parse(&daq)?;
    println!(
        "{} (classic CAN, 11-bit IDs; bits per frame without stuffing / worst case):",
        plan.title()
    );
    println!(
        "  {:<22} {:>5} {:>5} {:>8} {:>12}",
        "frame", "ID", "bytes", "bits", "rate"
    );
    for f in plan.frames(1.0) {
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
            let (lo, hi) = bus_load(&plan.frames(hz), br);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_daq_argument_names_a_profile_and_an_optional_map() {
        assert_eq!(Plan::parse("native").unwrap(), Plan::Native);
        assert_eq!(
            Plan::parse("canopen").unwrap(),
            Plan::Canopen(Box::default())
        );
        let dir = tempfile::tempdir().unwrap();
        let map = dir.path().join("map.toml");
        std::fs::write(&map, "[io_module]\nnode = 0x20\n").unwrap();
        let Plan::Canopen(m) = Plan::parse(&format!("canopen:{}", map.display())).unwrap() else {
            panic!("not a CANopen plan");
        };
        assert_eq!(m.io_module.node, 0x20);
        let err = |daq: &str| format!("{:#}", Plan::parse(daq).unwrap_err());
        assert!(err("j1939").contains(
            "--daq j1939: expected native, canopen, canopen:MAP.toml, cia402 or cia402:MAP.toml"
        ));
        let missing = dir.path().join("missing.toml");
        assert!(err(&format!("canopen:{}", missing.display())).contains("cannot read the map"));
        std::fs::write(&map, "[io_module]\nnode = 0x11\n").unwrap();
        assert!(err(&format!("canopen:{}", map.display()))
            .contains("node 0x11 is both io_module.node and encoders[0].node"));
    }
}
