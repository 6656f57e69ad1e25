//! `hil conformance`: whatever answers on the bus checked against the protocol, one pass/fail
//! line per rule.

use super::{Failed, INTERRUPTED};
use anyhow::{bail, Result};
use bus::BusSpec;
use canopen::select::DaqSelection;
use hil::conformance::{check, Interrupted, Options};

#[derive(clap::Args)]
pub struct Args {
    /// socketcan:IFACE or local[:NAME].
    #[arg(long)]
    bus: String,
    /// SYNC period, ms.
    #[arg(long, default_value_t = 1.0)]
    period_ms: f64,
    /// Feedback must answer SYNC within this many µs (p99).
    #[arg(long, default_value_t = 200.0)]
    latency_bound_us: f64,
    /// Watchdog time to configure and check, ms (native protocol).
    #[arg(long, default_value_t = 20)]
    watchdog_ms: u16,
    /// The DAQ's wire protocol: native, canopen or canopen:MAP.toml (the plant of the
    /// device map: identity and device types, TPDOs, heartbeats, the outputs' error value).
    #[arg(long, default_value = "native", value_name = "PROFILE")]
    daq: String,
}

/// 1 when any rule fails, 130 when SIGINT or SIGTERM stopped the rules.
pub fn run(args: Args) -> Result<i32> {
    let Args {
        bus,
        period_ms,
        latency_bound_us,
        watchdog_ms,
        daq,
    } = args;
    let daq = DaqSelection::parse(&daq)?;
    let valid = (0.5..=10.0).contains(&period_ms)
        && (1.0..=1e6).contains(&latency_bound_us)
        && watchdog_ms > 0;
    if !valid {
        bail!("period must be 0.5-10 ms and the bounds positive, got {period_ms} ms, {latency_bound_us} us, {watchdog_ms} ms");
    }
    let spec = BusSpec::parse(&bus)?;
    let opts = Options {
        period_ms,
        latency_bound_us,
        watchdog_ms,
    };
    // Ctrl-C and SIGTERM end the rules at their next step, which then leave the DAQ safe.
    bus::shutdown::install();
    let verdicts = match daq {
        DaqSelection::Native => check(spec.open(&[])?.as_mut(), &opts),
        DaqSelection::Canopen { map, .. } => {
            let ids = hil::conformance::canopen::receive_ids(&map);
            hil::conformance::canopen::check(spec.open(&ids)?.as_mut(), map, &opts)
        }
        DaqSelection::Cia402 { map, .. } => {
            let ids = hil::conformance::canopen::drive_receive_ids(&map);
            hil::conformance::canopen::check_drives(spec.open(&ids)?.as_mut(), map, &opts)
        }
    };
    let verdicts = match verdicts {
        Ok(v) => v,
        Err(e) if e.is::<Interrupted>() => {
            eprintln!("hil conformance: {e}");
            return Ok(INTERRUPTED);
        }
        Err(e) => return Err(Failed(e).into()),
    };
    for v in &verdicts {
        println!(
            "{} {:<44} {}",
            if v.pass { "PASS" } else { "FAIL" },
            v.rule,
            v.figure
        );
    }
    let failed = verdicts.iter().filter(|v| !v.pass).count();
    println!("{} rules, {failed} failed", verdicts.len());
    Ok(i32::from(failed > 0))
}
