//! `hil export`: decoded signals as CSV (controller logs), raw frames as a candump -L or a
//! Vector ASC or BLF log or an ASAM MDF 4 bus log (any log).

use anyhow::{bail, Result};
use hil::logs::canlog::{self, FRAME_LOG_KINDS};
use hil::logs::replay;
use hil::logs::{check_front, one_controller_log};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// A log (controller or plant emulator), or a run directory holding one controller log.
    log: PathBuf,
    /// Write the controller's cycles as CSV, one row per cycle.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write the frames as a candump -L log.
    #[arg(long)]
    candump: Option<PathBuf>,
    /// Write the frames and error frames as a Vector ASC log (CANoe, CANalyzer, python-can).
    #[arg(long)]
    asc: Option<PathBuf>,
    /// Write the frames and error frames as a Vector BLF log (zlib containers).
    #[arg(long)]
    blf: Option<PathBuf>,
    /// Write the frames and error frames as an ASAM MDF 4 bus log (asammdf, CANape).
    #[arg(long)]
    mf4: Option<PathBuf>,
    /// Skip a log's damaged chunks and records (with a note naming each) and read the rest,
    /// instead of refusing it.
    #[arg(long)]
    recover: bool,
}

pub fn run(args: Args) -> Result<i32> {
    let Args {
        log,
        csv,
        candump,
        asc,
        blf,
        mf4,
        recover,
    } = args;
    hil::logs::recover_damaged_logs(recover);
    if [&csv, &candump, &asc, &blf, &mf4]
        .iter()
        .all(|f| f.is_none())
    {
        bail!(
            "nothing to export: give --csv FILE, --candump FILE, --asc FILE, --blf FILE and/or \
             --mf4 FILE"
        );
    }
    let log = one_controller_log(&log)?;
    let (kind, _) = check_front(&log, &FRAME_LOG_KINDS)?;
    if let Some(c) = &csv {
        if kind != "controller" {
            bail!(
                "--csv needs a controller log; {} is a {kind} log",
                log.display()
            );
        }
        let n = replay::export_csv(&log, c)?;
        eprintln!("{n} cycles to {}", c.display());
    }
    if let Some(c) = &candump {
        let n = replay::export_candump(&log, c)?;
        eprintln!("{n} frames to {}", c.display());
    }
    if let Some(a) = &asc {
        let n = canlog::export(&log, a, canlog::Format::Asc)?;
        eprintln!("{n} frames and error frames to {}", a.display());
    }
    if let Some(b) = &blf {
        let n = canlog::export(&log, b, canlog::Format::Blf)?;
        eprintln!("{n} frames and error frames to {}", b.display());
    }
    if let Some(m) = &mf4 {
        let n = canlog::export(&log, m, canlog::Format::Mf4)?;
        eprintln!("{n} frames and error frames to {}", m.display());
    }
    Ok(0)
}
