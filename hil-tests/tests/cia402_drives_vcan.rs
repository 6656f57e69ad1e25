//! The emulated CiA 402 drives against an independent implementation of the drive profile:
//! Python's `canopen` package, its `BaseNode402`, as master (cia402_master.py) over real
//! SocketCAN. Identity and supported modes by SDO, the package's own PDO reading, the mode of
//! operation set by name, the power state machine walked by name, a torque command whose TPDO
//! positions follow the spec's servo model, and a lost master faulting both drives, with their
//! EMCYs, and a fault reset. Real vcan only: ignored by a plain `cargo test`; `run-tests.sh`
//! runs it on an interface of its own.

use hil_tests::python_nodes::{master_the_emulator, vcan_with_python_canopen};
use hil_tests::*;

const MASTER: &str = concat!(
    include_str!("canopen_common.py"),
    include_str!("cia402_master.py")
);

/// The control period of the lock-step emulator: one SYNC advances the plant this far.
const PERIOD_S: f64 = 0.01;

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn pythons_basenode402_masters_the_emulated_drives() {
    let Some(iface) = vcan_with_python_canopen() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // The DAQ's own command watchdog (20 ms by default) is not this test's subject:
    // the master's pauses between its phases (a walk, SDO writes) are longer.
    let (m, log) = master_the_emulator(
        MASTER,
        &iface,
        "cia402",
        0x721,
        &["--watchdog-ms", "1000"],
        PERIOD_S,
        dir.path(),
    );

    // CiA 402 identity: profile 0x0192, cyclic synchronous torque (bit 9 of 0x6502).
    for id in m["identity"].as_array().unwrap() {
        assert_eq!(id["device_type"].as_u64().unwrap() & 0xFFFF, 0x0192, "{m}");
        assert_ne!(id["supported_modes"].as_u64().unwrap() & (1 << 9), 0, "{m}");
        assert_eq!(id["resolution"], 4096, "{m}");
    }
    // The package read the PDOs as the drive has them: controlword and target torque in,
    // statusword and position actual value out.
    for d in 0..2 {
        assert_eq!(
            m["rpdo_objects"][d],
            serde_json::json!([0x6040, 0x6071]),
            "{m}"
        );
        assert_eq!(
            m["tpdo_objects"][d],
            serde_json::json!([0x6041, 0x6064]),
            "{m}"
        );
        assert_eq!(m["op_mode"][d], "CYCLIC SYNCHRONOUS TORQUE", "{m}");
    }
    for state in ["READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"] {
        assert_eq!(m["states"][state], serde_json::json!([state, state]), "{m}");
    }

    // ±100 per mille is ±1 V of the voltage model (rated torque = 10 V): the SRV02 at
    // Km = 1.53 rad/(V s) turns at Km u, 4096 counts a revolution.
    let volts = 100.0 / 1000.0 * 10.0;
    let model_rate = 1.53 * volts / (2.0 * std::f64::consts::PI / 4096.0);
    let positions: Vec<[f64; 2]> = m["positions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
        .collect();
    let n = positions.len();
    assert_eq!(n, 60);
    // Over the last 10 SYNCs (0.1 s, long after the 25 ms time constant): a count of
    // quantisation at each end is 20 counts/s.
    for (j, sign) in [(0, 1.0), (1, -1.0)] {
        let rate = (positions[n - 1][j] - positions[n - 11][j]) / (10.0 * PERIOD_S);
        assert!(
            (rate - sign * model_rate).abs() <= 20.0,
            "drive {}: {rate} counts/s against {}",
            j + 1,
            sign * model_rate
        );
    }

    // The lost master: EMCY 0x8130 from each, both in fault; a fault reset brings them back.
    assert_eq!(m["emcy"], serde_json::json!([0x8130, 0x8130]), "{m}");
    assert_eq!(
        m["after_silence"],
        serde_json::json!(["FAULT", "FAULT"]),
        "{m}"
    );
    assert_eq!(
        m["after_reset"],
        serde_json::json!(["OPERATION ENABLED", "OPERATION ENABLED"]),
        "{m}"
    );
    // The amplifiers saw the torque's volts; the lost master took them off while that torque
    // was still commanded (the master kept sending it): the last record driven before the
    // fault drove it.
    let truth = truth(&bus::log::read_log(&log).unwrap());
    let driven = |t: &&plant_emulator::truth::TruthRecord| {
        t.output_enabled && t.command_v == [volts, -volts]
    };
    let last = truth
        .iter()
        .rposition(|t| driven(&t))
        .expect("the torque reached the amplifiers");
    // Straight from that torque to off: not by a 0 the master sent first.
    assert!(
        !truth[last + 1].output_enabled,
        "after the last driven record: {:?}",
        &truth[last + 1]
    );
}
