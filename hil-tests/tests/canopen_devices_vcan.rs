//! The emulated CANopen plant against an independent CiA 301 implementation: Python's
//! `canopen` package as the NMT master and SYNC producer (canopen_master.py) over real
//! SocketCAN: NMT and boot-up, every object of the committed EDS files read by SDO against its
//! type and default, the abort codes of bad writes, the PDO mappings written by the package's
//! own sequence, and SYNC-driven TPDOs following the spec's servo model under an RPDO's
//! voltage. Real vcan only: ignored by a plain `cargo test`; `run-tests.sh` runs it on an interface of its own.

use hil_tests::python_nodes::{master_the_emulator, vcan_with_python_canopen};
use hil_tests::*;

const MASTER: &str = concat!(
    include_str!("canopen_common.py"),
    include_str!("canopen_master.py")
);

/// The control period of the lock-step emulator: one SYNC advances the plant this far.
const PERIOD_S: f64 = 0.01;

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn pythons_canopen_masters_the_emulated_io_module_and_encoders() {
    let Some(iface) = vcan_with_python_canopen() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (m, log) = master_the_emulator(MASTER, &iface, "canopen", 0x710, &[], PERIOD_S, dir.path());
    // Every sub-index of the I/O module's and the two encoders' objects (the script checked
    // each against the EDS).
    let map = canopen::DeviceMap::default();
    let entries = |od: &canopen::od::ObjectDictionary| -> u64 {
        od.objects().map(|(_, o)| o.entries.len() as u64).sum()
    };
    let expected = entries(&plant_emulator::canopen::io_module_od(&map))
        + 2 * entries(&plant_emulator::canopen::encoder_od(&map, 0));
    assert_eq!(m["objects_checked"].as_u64(), Some(expected), "{m}");
    // +1 V is 3277 counts of +-10 V over +-32767; the SRV02 at Km = 1.53 rad/(V s) turns at
    // Km u, 4096 counts a revolution: about 997 counts/s, up on encoder 1, down on encoder 2.
    let volts = 3277.0 * 10.0 / 32767.0;
    let model_rate = 1.53 * volts / (2.0 * std::f64::consts::PI / 4096.0);
    let rate = m["rate_counts_per_s"].as_f64().unwrap();
    // Over the last 10 SYNCs (0.1 s, t = 0.4..0.5 s, past 15 time constants): a count of
    // quantisation at each end is 20 counts/s; the exponential's rest is below 1e-6.
    assert!(
        (rate - model_rate).abs() <= 20.0,
        "rate {rate} against {model_rate}"
    );
    assert!(m["worst_counts_from_model"].as_f64().unwrap() <= 1.0, "{m}");
    let finals = &m["final_counts"];
    assert!(finals[0].as_i64().unwrap() > 400 && finals[1].as_i64().unwrap() < -400);
    assert!(m["heartbeats"].as_u64().unwrap() >= 3, "{m}");
    // The amplifiers saw the output counts' volts exactly: the outputs' quantisation.
    let truth = truth(&bus::log::read_log(&log).unwrap());
    let driven: Vec<_> = truth.iter().filter(|t| t.output_enabled).collect();
    assert!(driven.len() >= 40, "{} driven truth records", driven.len());
    assert!(driven.iter().all(|t| t.command_v == [volts, -volts]));
}
