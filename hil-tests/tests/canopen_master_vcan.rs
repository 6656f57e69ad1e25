//! The controller as the CANopen master of devices it did not write: Python canopen's
//! LocalNodes (canopen_devices.py) as the I/O module and the two encoders, on real vcan. The
//! controller must configure them by SDO (the values are read back from the devices' own
//! object dictionaries), start them by NMT, drive them (each RPDO1 the outputs of the logged
//! cycle, each logged measurement the TPDOs of its SYNC), and stop them. Bad plants (a device
//! of the wrong profile, an SDO abort, a missing node) end before any cycle with one line and
//! exit 2. Real vcan only (ignored by a plain `cargo test`; `run-tests.sh` runs them on an interface of their own).

use bus::log::read_log;
use hil_tests::python_nodes::{controller, hex, vcan_with_python_canopen, Devices};
use hil_tests::*;

const DEVICES: &str = concat!(
    include_str!("canopen_common.py"),
    include_str!("canopen_devices.py")
);

fn le32(v: u32) -> String {
    hex(&v.to_le_bytes())
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn the_controller_configures_starts_drives_and_stops_python_canopen_devices() {
    let Some(iface) = vcan_with_python_canopen() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("ctl.mcap");
    let devices = Devices::start(DEVICES, &iface, "none", 20.0);
    let ctl = controller(&iface, "canopen", &log, "0.5");
    let seen = devices.report();
    assert!(
        ctl.status.success(),
        "controller: {}",
        String::from_utf8_lossy(&ctl.stderr)
    );
    let written = &seen["written"];
    let w = |key: &str| written[key].as_str().unwrap_or("(not written)").to_owned();
    // The plant (the map's defaults): RPDO1 of the I/O module on 0x210, applied on
    // reception (0xFF), mapping 0x6411 sub 1 and 2 (16 bits: entries 0x64110110, 0x64110210).
    assert_eq!(w("10:1400:1"), le32(0x210));
    assert_eq!(w("10:1400:2"), "ff");
    assert_eq!(w("10:1600:0"), "02");
    assert_eq!(w("10:1600:1"), le32(0x6411_0110));
    assert_eq!(w("10:1600:2"), le32(0x6411_0210));
    // On an error both outputs go to their error value (mode 1), 0 counts: 0 V.
    for s in [1, 2] {
        assert_eq!(w(&format!("10:6443:{s}")), "01");
        assert_eq!(w(&format!("10:6444:{s}")), le32(0));
    }
    // The master (node 1) watched for 50 ms; every node's heartbeat every 100 ms.
    assert_eq!(w("10:1016:1"), le32((1 << 16) | 50));
    for n in ["10", "11", "12"] {
        assert_eq!(w(&format!("{n}:1017:0")), hex(&100u16.to_le_bytes()));
    }
    // Each encoder's TPDO1 on 0x180 + node, every SYNC (1), the position value 0x6004 (32 bits).
    for n in [0x11u32, 0x12] {
        assert_eq!(w(&format!("{n:02X}:1800:1")), le32(0x180 + n));
        assert_eq!(w(&format!("{n:02X}:1800:2")), "01");
        assert_eq!(w(&format!("{n:02X}:1A00:0")), "01");
        assert_eq!(w(&format!("{n:02X}:1A00:1")), le32(0x6004_0020));
    }
    // NMT: reset communication of all, a start of each, a stop of each.
    let nmt: Vec<(u64, u64)> = seen["nmt"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c[0].as_u64().unwrap(), c[1].as_u64().unwrap()))
        .collect();
    assert_eq!(
        nmt,
        [
            (0x82, 0),
            (0x01, 0x10),
            (0x01, 0x11),
            (0x01, 0x12),
            (0x02, 0x10),
            (0x02, 0x11),
            (0x02, 0x12)
        ]
    );
    // Driven: the RPDOs are the logged cycles' outputs in counts of ±10 V over ±32767.
    let log = read_log(&log).unwrap();
    let records = cycles(&log);
    assert_eq!(records.len(), 50, "0.5 s at 10 ms");
    let rpdo: Vec<[i64; 2]> = seen["rpdo"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| [r[0].as_i64().unwrap(), r[1].as_i64().unwrap()])
        .collect();
    // 0 V at the NMT start, one per cycle, 0 V at the finish.
    assert_eq!(rpdo.len(), records.len() + 2);
    assert_eq!((rpdo[0], rpdo[rpdo.len() - 1]), ([0, 0], [0, 0]));
    let volts_per_count = 10.0 / 32767.0;
    for (r, sent) in records.iter().zip(&rpdo[1..]) {
        for j in 0..2 {
            assert_eq!(
                (r.u[j] / volts_per_count).round() as i64,
                sent[j],
                "cycle {}",
                r.cycle
            );
        }
    }
    assert!(rpdo.iter().any(|r| r != &[0, 0]), "the outputs were driven");
    // Each cycle's measurement is a TPDO its encoder sent (0x11's, then 0x12's), the UNSIGNED32
    // positions as signed counts. A TPDO carries no SYNC counter here, so the loop takes the one
    // that arrived before it computed: the one sent for its own SYNC, or, from a device that
    // answered late (a Python device in the starved single-CPU guest is one or two SYNCs late),
    // one sent for an earlier SYNC. Never one sent for a later SYNC, and never one older than the
    // one the cycle before it logged.
    let tpdo: Vec<(u64, i64)> = seen["tpdo"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| (t[0].as_u64().unwrap(), t[1].as_i64().unwrap()))
        .collect();
    let sent = |k: usize, j: usize| {
        let (node, position) = tpdo[2 * k + j];
        assert_eq!(node, 0x11 + j as u64);
        position
    };
    let mut exact = 0;
    let mut most_late = 0;
    // The SYNC whose TPDO each joint's last measurement was.
    let mut taken_from = [0usize; 2];
    // The k-th record is the k-th SYNC's (as the RPDOs above pair with them): its cycle number
    // is not, once the loop has skipped slots after a stall (seen beside a CPU hog).
    for (k, r) in records.iter().enumerate().filter(|(_, r)| r.feedback_valid) {
        let logged = [0, 1].map(|j| i64::from(r.counts[j]));
        if logged == [sent(k, 0), sent(k, 1)] {
            exact += 1;
        }
        for j in 0..2 {
            // The earliest SYNC it can stand for keeps the later cycles' choices open.
            let Some(m) = (taken_from[j]..=k).find(|&m| sent(m, j) == logged[j]) else {
                panic!(
                    "SYNC {k} (cycle {}), joint {}: logged {} counts, which the encoder sent \
                     for none of SYNCs {}..={k} ({:?})",
                    r.cycle,
                    j + 1,
                    logged[j],
                    taken_from[j],
                    (taken_from[j]..=k).map(|m| sent(m, j)).collect::<Vec<_>>()
                );
            };
            taken_from[j] = m;
            most_late = most_late.max(k - m);
        }
    }
    // The stale-feedback rule let the run finish, so most cycles had a measurement; a
    // Python device in the single-CPU guest is often a SYNC late.
    let valid = records.iter().filter(|r| r.feedback_valid).count();
    eprintln!(
        "{valid} of 50 cycles measured, {exact} with the TPDOs of their own SYNC, \
         the latest {most_late} SYNCs late"
    );
    assert!(valid >= 25, "{valid} of 50 cycles measured");
}

/// A bad plant: exit 2 with one line naming the node, the object and, for an abort, its code;
/// no cycle run, no NMT start.
fn refused(fault: &str, expected: &[&str]) {
    let Some(iface) = vcan_with_python_canopen() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let devices = Devices::start(DEVICES, &iface, fault, 4.0);
    let ctl = controller(&iface, "canopen", &dir.path().join("ctl.mcap"), "0.3");
    let seen = devices.report();
    assert_eq!(ctl.status.code(), Some(2), "{fault}");
    let line = last_line(&ctl.stderr);
    for part in expected {
        assert!(line.contains(part), "{fault}: '{line}' lacks '{part}'");
    }
    let nmt = seen["nmt"].as_array().unwrap();
    assert!(
        nmt.iter().all(|c| c[0] != 0x01),
        "{fault}: no NMT start: {nmt:?}"
    );
    assert!(seen["rpdo"].as_array().unwrap().is_empty());
    // And every device that answered was told to stop.
    let present: &[u64] = match fault {
        "missing-encoder" => &[0x10, 0x12],
        _ => &[0x10, 0x11, 0x12],
    };
    for n in present {
        assert!(
            nmt.iter()
                .any(|c| c[0] == 0x02 && (c[1] == *n || c[1] == 0)),
            "{fault}: no NMT stop for node 0x{n:02X}: {nmt:?}"
        );
    }
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn a_device_of_another_profile_an_sdo_abort_and_a_missing_node_are_refused() {
    refused(
        "wrong-type",
        &["node 0x12", "object 0x1000", "device type 0x00000192"],
    );
    // LocalNode refuses a write to a read-only object: 0x06010002.
    refused(
        "read-only-error-mode",
        &["node 0x10", "object 0x6443 sub 1", "0x06010002"],
    );
    refused("missing-encoder", &["node 0x11", "no boot-up"]);
}
