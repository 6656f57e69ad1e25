//! The controller as the master of CiA 402 drives it did not write: Python canopen's
//! LocalNodes (cia402_devices.py), their dictionaries from the committed EDS and a power state
//! machine of their own, on real vcan. The controller must configure them by SDO (read back
//! from the devices' dictionaries), walk them to operation enabled, drive torque, and stop
//! them; a drive that never enables is refused before any torque with one line and exit 2.
//! Real vcan only (ignored by a plain `cargo test`; `run-tests.sh` runs them on an interface
//! of their own).

use hil_tests::python_nodes::{controller, hex, vcan_with_python_canopen, Devices};
use hil_tests::*;

const DEVICES: &str = concat!(
    include_str!("canopen_common.py"),
    include_str!("cia402_devices.py")
);

fn le(v: u32, bytes: usize) -> String {
    hex(&v.to_le_bytes()[..bytes])
}

fn words(seen: &serde_json::Value, node: &str, what: &str) -> Vec<i64> {
    seen[what][node]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_i64().unwrap())
        .collect()
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn the_controller_configures_walks_drives_and_stops_python_canopen_drives() {
    let Some(iface) = vcan_with_python_canopen() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("ctl.mcap");
    let devices = Devices::start(DEVICES, &iface, "none", 30.0);
    let ctl = controller(&iface, "cia402", &log, "0.5");
    let seen = devices.report();
    assert!(
        ctl.status.success(),
        "controller: {}",
        String::from_utf8_lossy(&ctl.stderr)
    );
    let written = &seen["written"];
    for n in ["21", "22"] {
        let w = |key: &str| {
            written[format!("{n}:{key}")]
                .as_str()
                .unwrap_or("(not written)")
                .to_owned()
        };
        // Cyclic synchronous torque; the stop options; the master (node 1) watched 50 ms.
        assert_eq!(w("6060:0"), "0a");
        assert_eq!(w("605A:0"), le(2, 2));
        assert_eq!(w("6007:0"), le(3, 2));
        assert_eq!(w("1016:1"), le((1 << 16) | 50, 4));
        // RPDO1 on 0x200 + node, applied on reception: controlword and target torque;
        // TPDO1 every SYNC: statusword and position actual value.
        let node = u32::from_str_radix(n, 16).unwrap();
        assert_eq!(w("1400:1"), le(0x200 + node, 4));
        assert_eq!(w("1400:2"), "ff");
        assert_eq!(w("1600:1"), le(0x6040_0010, 4));
        assert_eq!(w("1600:2"), le(0x6071_0010, 4));
        assert_eq!(w("1800:1"), le(0x180 + node, 4));
        assert_eq!(w("1800:2"), "01");
        assert_eq!(w("1A00:1"), le(0x6041_0010, 4));
        assert_eq!(w("1A00:2"), le(0x6064_0020, 4));
        // The walk: shutdown, switch on, enable operation, each once the statusword showed
        // the state before (the words before the first shutdown are the start's 0).
        let cw = words(&seen, n, "controlwords");
        let walk: Vec<i64> = cw.iter().copied().skip_while(|w| *w == 0).collect();
        let mut steps = walk.clone();
        steps.dedup();
        assert_eq!(steps[..3], [0x06, 0x07, 0x0F], "drive {n}: {cw:?}");
        // Torque only once enabled: every non-zero torque rides on enable operation.
        let torques = words(&seen, n, "torques");
        assert!(torques.iter().any(|t| *t != 0), "drive {n} was driven");
        for (w, t) in cw.iter().zip(&torques) {
            assert!(*t == 0 || *w == 0x0F, "torque {t} with controlword {w:#x}");
        }
        // A clean end: shutdown, disable voltage, then NMT stop.
        assert_eq!(cw[cw.len() - 2..], [0x06, 0x00], "drive {n}: {cw:?}");
        assert_eq!(seen["final"][n], "switch on disabled");
    }
    let nmt: Vec<(i64, i64)> = seen["nmt"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| (c[0].as_i64().unwrap(), c[1].as_i64().unwrap()))
        .collect();
    assert_eq!(
        nmt,
        [
            (0x82, 0),
            (0x01, 0x21),
            (0x01, 0x22),
            (0x02, 0x21),
            (0x02, 0x22)
        ]
    );
    // The log holds the drive map and re-simulates command for command.
    let resim = hil_ok(&["resim", log.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&resim.stdout);
    assert!(text.contains("every command identical"), "{text}");
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn a_drive_that_never_enables_is_refused_before_any_torque() {
    let Some(iface) = vcan_with_python_canopen() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let devices = Devices::start(DEVICES, &iface, "never-enables", 30.0);
    let ctl = controller(&iface, "cia402", &dir.path().join("ctl.mcap"), "0.5");
    let seen = devices.report();
    assert_eq!(
        ctl.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&ctl.stderr)
    );
    let line = last_line(&ctl.stderr);
    assert!(
        line.contains("drive 0x22 (joint 2) is in switch on disabled")
            && line.contains("not operation enabled 1 s after the NMT start"),
        "{line}"
    );
    for n in ["21", "22"] {
        assert!(
            words(&seen, n, "torques").iter().all(|t| *t == 0),
            "no torque to drive {n}"
        );
    }
    assert_eq!(seen["final"]["22"], "switch on disabled");
}
