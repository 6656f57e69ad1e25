//! The emulator as the CANopen plant, frame by frame against CiA 301/401/406: boot-up, NMT,
//! SDO (expedited, segmented, aborts), PDO mapping rules, SYNC-driven TPDOs, the RPDO as the
//! command (quantised by the outputs' resolution), the heartbeat consumer and EMCY.

use canopen::od::{Access, DataType, ObjectDictionary};
use canopen::DeviceMap;
use plant_emulator::canopen::{
    canopen_node, encoder_eds, encoder_od, io_module_eds, io_module_od, CanopenNode,
};
use plant_emulator::truth::TruthRecord;
use plant_emulator::EmulatorConfig;
use protocol::CanFrame;

#[path = "../../log/tests/support/mod.rs"]
mod support;

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn node() -> CanopenNode {
    canopen_node(&EmulatorConfig::default(), &DeviceMap::default()).unwrap()
}

/// Send `request` to node `n`'s SDO server; its one answer.
fn sdo(node: &mut CanopenNode, n: u16, request: [u8; 8]) -> [u8; 8] {
    let out = node.on_frame(&frame(0x600 + n, &request), 0);
    let answers: Vec<_> = out.iter().filter(|f| f.id() == 0x580 + n).collect();
    assert_eq!(answers.len(), 1, "one answer to {request:02X?}: {out:?}");
    answers[0].data().try_into().unwrap()
}

fn write_u32(node: &mut CanopenNode, n: u16, index: u16, sub: u8, v: u32) -> [u8; 8] {
    let [i0, i1] = index.to_le_bytes();
    let [a, b, c, d] = v.to_le_bytes();
    sdo(node, n, [0x23, i0, i1, sub, a, b, c, d])
}

fn write_u8(node: &mut CanopenNode, n: u16, index: u16, sub: u8, v: u8) -> [u8; 8] {
    let [i0, i1] = index.to_le_bytes();
    sdo(node, n, [0x2F, i0, i1, sub, v, 0, 0, 0])
}

fn abort_code(r: [u8; 8]) -> u32 {
    assert_eq!(r[0], 0x80, "an abort: {r:02X?}");
    u32::from_le_bytes([r[4], r[5], r[6], r[7]])
}

const OK: u8 = 0x60;

fn nmt(node: &mut CanopenNode, command: u8, n: u8) -> Vec<CanFrame> {
    node.on_frame(&frame(0x000, &[command, n]), 0)
}

fn sync(node: &mut CanopenNode) -> Vec<CanFrame> {
    node.on_frame(&frame(0x080, &[]), 0)
}

fn rpdo(node: &mut CanopenNode, counts: [i16; 2]) -> Vec<CanFrame> {
    let [a, b] = counts[0].to_le_bytes();
    let [c, d] = counts[1].to_le_bytes();
    node.on_frame(&frame(0x210, &[a, b, c, d]), 0)
}

fn last_truth(node: &mut CanopenNode) -> TruthRecord {
    node.drain_truth().pop().expect("a truth record")
}

#[test]
fn power_up_sends_each_nodes_boot_up_and_sdo_reads_the_identity() {
    let mut n = node();
    assert_eq!(
        n.startup(),
        vec![frame(0x710, &[0]), frame(0x711, &[0]), frame(0x712, &[0])]
    );
    // 0x1000 of the I/O module (CiA 401 with analogue outputs) and of an encoder (406).
    assert_eq!(
        sdo(&mut n, 0x10, [0x40, 0x00, 0x10, 0, 0, 0, 0, 0]),
        [0x43, 0x00, 0x10, 0, 0x91, 0x01, 0x08, 0x00]
    );
    let r = sdo(&mut n, 0x11, [0x40, 0x00, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(r[..6], [0x43, 0x00, 0x10, 0, 0x96, 0x01]);
    // 0x6001 = 4096 units per revolution; 0x1018:4 the serial number, the node-ID here.
    assert_eq!(
        sdo(&mut n, 0x12, [0x40, 0x01, 0x60, 0, 0, 0, 0, 0]),
        [0x43, 0x01, 0x60, 0, 0x00, 0x10, 0, 0]
    );
    assert_eq!(
        sdo(&mut n, 0x12, [0x40, 0x18, 0x10, 4, 0, 0, 0, 0])[4],
        0x12
    );
    // 0x1008 by segmented upload: the size, then 7 bytes a segment, toggling.
    let init = sdo(&mut n, 0x10, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
    assert_eq!(init[..4], [0x41, 0x08, 0x10, 0]);
    let size = u32::from_le_bytes(init[4..].try_into().unwrap()) as usize;
    let mut name = vec![];
    let mut toggle = 0u8;
    loop {
        let seg = sdo(&mut n, 0x10, [0x60 | toggle << 4, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(seg[0] & 0x10, toggle << 4);
        let len = 7 - usize::from((seg[0] >> 1) & 7);
        name.extend_from_slice(&seg[1..1 + len]);
        toggle ^= 1;
        if seg[0] & 1 == 1 {
            break;
        }
    }
    assert_eq!(name.len(), size);
    assert!(size > 4, "long enough to need a segmented transfer");
    assert!(String::from_utf8(name).unwrap().contains("CiA 401"));
}

#[test]
fn sdo_aborts_name_the_object_and_cia_301s_code() {
    let mut n = node();
    n.startup();
    let read = |i: u16, s: u8| {
        let [a, b] = i.to_le_bytes();
        [0x40, a, b, s, 0, 0, 0, 0]
    };
    let r = sdo(&mut n, 0x10, read(0x6004, 0));
    assert_eq!(r[1..4], [0x04, 0x60, 0], "the abort names the object");
    assert_eq!(
        abort_code(r),
        0x0602_0000,
        "the I/O module has no position value"
    );
    assert_eq!(abort_code(sdo(&mut n, 0x10, read(0x6411, 9))), 0x0609_0011);
    assert_eq!(
        abort_code(write_u32(&mut n, 0x10, 0x1000, 0, 1)),
        0x0601_0002
    );
    assert_eq!(
        abort_code(write_u32(&mut n, 0x11, 0x6004, 0, 1)),
        0x0601_0002
    );
    // 0x1017 is UNSIGNED16: 4 bytes are too many, 1 too few.
    assert_eq!(
        abort_code(write_u32(&mut n, 0x10, 0x1017, 0, 100)),
        0x0607_0012
    );
    assert_eq!(
        abort_code(write_u8(&mut n, 0x10, 0x1017, 0, 100)),
        0x0607_0013
    );
    // 0x6443 error mode is 0 or 1.
    assert_eq!(
        abort_code(write_u8(&mut n, 0x10, 0x6443, 1, 2)),
        0x0609_0031
    );
    // ccs 7 is no command.
    assert_eq!(
        abort_code(sdo(&mut n, 0x10, [0xE0, 0, 0x10, 0, 0, 0, 0, 0])),
        0x0504_0001
    );
}

#[test]
fn a_pdo_mapping_changes_only_through_cia_301s_sequence() {
    let mut n = node();
    n.startup();
    // Valid PDO: its mapping is locked (0x08000022).
    assert_eq!(
        abort_code(write_u8(&mut n, 0x11, 0x1A00, 0, 0)),
        0x0800_0022
    );
    // A valid PDO's COB-ID does not change but through invalid (0x06090030).
    assert_eq!(
        abort_code(write_u32(&mut n, 0x11, 0x1800, 1, 0x281)),
        0x0609_0030
    );
    // The master's sequence: invalidate, count 0, entries, count, validate.
    assert_eq!(write_u32(&mut n, 0x11, 0x1800, 1, 0x8000_0191)[0], OK);
    assert_eq!(write_u8(&mut n, 0x11, 0x1800, 2, 1)[0], OK);
    // An entry while the count is not 0: 0x08000022.
    assert_eq!(
        abort_code(write_u32(&mut n, 0x11, 0x1A00, 1, 0x6004_0020)),
        0x0800_0022
    );
    assert_eq!(write_u8(&mut n, 0x11, 0x1A00, 0, 0)[0], OK);
    // Not mappable (0x1000) or the wrong length: 0x06040041.
    assert_eq!(
        abort_code(write_u32(&mut n, 0x11, 0x1A00, 1, 0x1000_0020)),
        0x0604_0041
    );
    assert_eq!(
        abort_code(write_u32(&mut n, 0x11, 0x1A00, 1, 0x6004_0010)),
        0x0604_0041
    );
    assert_eq!(write_u32(&mut n, 0x11, 0x1A00, 1, 0x6004_0020)[0], OK);
    assert_eq!(write_u32(&mut n, 0x11, 0x1A00, 2, 0x6004_0020)[0], OK);
    assert_eq!(write_u32(&mut n, 0x11, 0x1A00, 3, 0x6004_0020)[0], OK);
    // Three 32-bit objects are 96 bits, more than a PDO's 64 (0x06040042).
    assert_eq!(
        abort_code(write_u8(&mut n, 0x11, 0x1A00, 0, 3)),
        0x0604_0042
    );
    assert_eq!(
        abort_code(write_u8(&mut n, 0x11, 0x1A00, 0, 9)),
        0x0609_0031
    );
    assert_eq!(write_u8(&mut n, 0x11, 0x1A00, 0, 1)[0], OK);
    assert_eq!(write_u32(&mut n, 0x11, 0x1800, 1, 0x191)[0], OK);
    // Operational: the mapping is locked even with the PDO invalid.
    nmt(&mut n, 0x01, 0x11);
    assert_eq!(write_u32(&mut n, 0x11, 0x1800, 1, 0x8000_0191)[0], OK);
    assert_eq!(
        abort_code(write_u8(&mut n, 0x11, 0x1A00, 0, 0)),
        0x0800_0022
    );
    // The reconfigured TPDO1 goes out on its new COB-ID once valid again.
    assert_eq!(write_u32(&mut n, 0x11, 0x1800, 1, 0x191)[0], OK);
    let out = sync(&mut n);
    assert!(
        out.iter().any(|f| f.id() == 0x191 && f.len() == 4),
        "{out:?}"
    );
}

#[test]
fn tpdos_only_when_operational_and_the_rpdo_drives_the_quantised_outputs() {
    let mut n = node();
    n.startup();
    assert!(sync(&mut n).is_empty(), "no PDOs in pre-operational");
    nmt(&mut n, 0x01, 0); // all nodes
                          // RPDO1: 3277 and -6554 counts of ±10 V over ±32767.
    rpdo(&mut n, [3277, -6554]);
    let volts = [3277.0 * 10.0 / 32767.0, -6554.0 * 10.0 / 32767.0];
    let mut positions = vec![];
    for _ in 0..50 {
        let out = sync(&mut n);
        rpdo(&mut n, [3277, -6554]);
        let tpdo = |id| {
            let f = out
                .iter()
                .find(|f| f.id() == id)
                .expect("a TPDO per encoder");
            i32::from_le_bytes(f.data().try_into().unwrap())
        };
        positions.push([tpdo(0x191), tpdo(0x192)]);
    }
    let t = last_truth(&mut n);
    assert_eq!(t.command_v, volts, "exactly the output counts' volts");
    // Positive volts turn the encoder count up (direction 1), negative down.
    let last = positions.last().unwrap();
    assert!(last[0] > 10 && last[1] < -10, "{last:?}");
    assert!(positions
        .windows(2)
        .all(|w| w[1][0] >= w[0][0] && w[1][1] <= w[0][1]));
    // Silent for longer than the 20 ms command watchdog: 0 V; a second NMT start enables the
    // outputs again, as the native enable does.
    for _ in 0..25 {
        sync(&mut n);
    }
    assert!(!last_truth(&mut n).output_enabled);
    nmt(&mut n, 0x01, 0x10);
    rpdo(&mut n, [3277, -6554]);
    sync(&mut n);
    assert!(last_truth(&mut n).output_enabled);
    // NMT stop: no more TPDOs from that node, and the I/O module's outputs to their error
    // value (0 V by default).
    nmt(&mut n, 0x02, 0x12);
    let out = sync(&mut n);
    assert!(out.iter().any(|f| f.id() == 0x191) && !out.iter().any(|f| f.id() == 0x192));
    nmt(&mut n, 0x02, 0x10);
    sync(&mut n);
    assert_eq!(last_truth(&mut n).command_v, vec![0.0, 0.0]);
    // Reset communication reboots a stopped node: its boot-up message (0x00).
    let out = nmt(&mut n, 0x82, 0x12);
    assert_eq!(out, vec![frame(0x712, &[0x00])]);
}

#[test]
fn a_silent_master_puts_the_outputs_to_their_error_value_with_an_emcy() {
    let mut n = node();
    n.startup();
    // The master's configuration: 0x1016:1 = node 1, 50 ms; error value 1000 counts on output
    // 1, mode 0 (keep the value) on output 2; producer heartbeat 100 ms.
    assert_eq!(write_u32(&mut n, 0x10, 0x1016, 1, 0x0001_0032)[0], OK);
    assert_eq!(write_u32(&mut n, 0x10, 0x6444, 1, 1000)[0], OK);
    assert_eq!(write_u8(&mut n, 0x10, 0x6443, 2, 0)[0], OK);
    assert_eq!(
        sdo(&mut n, 0x10, [0x2B, 0x17, 0x10, 0, 100, 0, 0, 0])[0],
        OK
    );
    nmt(&mut n, 0x01, 0x10);
    // The master's heartbeat at node time 0, then silence; 1 ms per SYNC, the first SYNC
    // only starting the clock: SYNC k ends at k - 1 ms.
    n.on_frame(&frame(0x701, &[0x05]), 0);
    let mut emcy = None;
    let mut heartbeats = vec![];
    for k in 1..=120u64 {
        rpdo(&mut n, [500, -500]);
        for f in sync(&mut n) {
            match f.id() {
                0x090 => emcy = Some((k, f)),
                0x710 => heartbeats.push((k, f.data()[0])),
                _ => {}
            }
        }
    }
    // The consumer times out past 50 ms of silence, in the period 50..51 ms: EMCY 0x8130,
    // error register generic + communication (0x11).
    let (k, f) = emcy.expect("an EMCY");
    assert_eq!(k, 52, "EMCY at SYNC {k}");
    assert_eq!(f.data(), [0x30, 0x81, 0x11, 0, 0, 0, 0, 0]);
    // The outputs: output 1 at its error value, output 2 kept at its last value.
    let t = last_truth(&mut n);
    assert_eq!(
        t.command_v,
        vec![1000.0 * 10.0 / 32767.0, -500.0 * 10.0 / 32767.0]
    );
    assert!(!t.output_enabled);
    // An RPDO does not drive them again (the module is pre-operational); an NMT start and an
    // RPDO do.
    rpdo(&mut n, [2000, 2000]);
    sync(&mut n);
    assert!(!last_truth(&mut n).output_enabled);
    nmt(&mut n, 0x01, 0x10);
    rpdo(&mut n, [2000, 2000]);
    sync(&mut n);
    let t = last_truth(&mut n);
    assert!(t.output_enabled);
    assert_eq!(t.command_v, vec![2000.0 * 10.0 / 32767.0; 2]);
    // The module left operational (pre-operational, 0x7F) and its heartbeat every 100 ms
    // says so.
    assert_eq!(heartbeats, vec![(101, 0x7F)]);
}

#[test]
fn an_injected_encoder_fault_sends_one_emcy_from_that_encoder() {
    let mut cfg = EmulatorConfig::default();
    // Encoder 2 stuck from SYNC cycle 5 (cycles count from 0 at the first SYNC).
    cfg.faults.stuck_encoder = Some((1, 5));
    let mut n = canopen_node(&cfg, &DeviceMap::default()).unwrap();
    n.startup();
    nmt(&mut n, 0x01, 0);
    let mut emcys = vec![];
    for k in 1..=20 {
        emcys.extend(
            sync(&mut n)
                .into_iter()
                .filter(|f| f.id() & !0x7F == 0x080)
                .map(|f| (k, f)),
        );
    }
    // EMCY 0x7300 (sensor), error register generic (0x01), from node 0x12, at the sixth SYNC.
    assert_eq!(
        emcys,
        vec![(6, frame(0x092, &[0x00, 0x73, 0x01, 0, 0, 0, 0, 0]))]
    );
}

#[test]
fn in_real_time_the_heartbeats_and_the_consumer_follow_node_time() {
    let cfg = EmulatorConfig {
        mode: plant_emulator::Mode::Realtime,
        ..Default::default()
    };
    let mut n = canopen_node(&cfg, &DeviceMap::default()).unwrap();
    n.startup();
    let ms = 1_000_000u64;
    let at = |n: &mut CanopenNode, t: u64, id: u16, d: &[u8]| n.on_frame(&frame(id, d), t);
    // 0x1017 = 100 ms on the encoder 0x11, 0x1016:1 = node 1, 50 ms on the I/O module.
    at(&mut n, 0, 0x611, &[0x2B, 0x17, 0x10, 0, 100, 0, 0, 0]);
    at(&mut n, 0, 0x610, &[0x23, 0x16, 0x10, 1, 0x32, 0, 0x01, 0]);
    at(&mut n, 0, 0x000, &[0x01, 0x00]);
    at(&mut n, 10 * ms, 0x701, &[0x05]);
    let out = n.on_tick(350 * ms);
    let heartbeats = out.iter().filter(|f| f.id() == 0x711).count();
    assert_eq!(heartbeats, 3, "at 100, 200 and 300 ms: {out:?}");
    // The master's one heartbeat at 10 ms: silent past 60 ms, EMCY 0x8130 from the module.
    let emcy: Vec<_> = out.iter().filter(|f| f.id() == 0x090).collect();
    assert_eq!(emcy.len(), 1, "{out:?}");
    assert_eq!(emcy[0].data()[..2], [0x30, 0x81]);
    let events = n.drain_events();
    let timeout = events
        .iter()
        .find(|e| e.kind == "heartbeat_consumer_timeout")
        .expect("the timeout event");
    assert!(
        (60 * ms..=61 * ms).contains(&timeout.time_ns),
        "{timeout:?}"
    );
}

#[test]
fn the_committed_eds_files_are_the_emulators_object_dictionaries() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../canopen/eds");
    let map = DeviceMap::default();
    for (file, text) in [
        ("io-module.eds", io_module_eds(&map)),
        ("encoder.eds", encoder_eds(&map)),
    ] {
        let path = dir.join(file);
        if std::env::var_os("PANTOGRAPH_WRITE_EDS").is_some() {
            std::fs::write(&path, &text).unwrap();
        }
        let committed = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(
            committed == text,
            "{file} differs from the emulator's object dictionary; \
             PANTOGRAPH_WRITE_EDS=1 cargo test -p plant-emulator --test canopen rewrites it"
        );
    }
}

/// Every object as Python's canopen package reads the EDS for `node`: index, sub-index,
/// data type, access, default, PDO-mappable, limits.
const EDS_DUMP: &str = r#"
import json, sys
import canopen
from canopen.objectdictionary import ODArray, ODRecord
od = canopen.import_od(sys.argv[1], int(sys.argv[2], 0))
rows = []
for index, obj in od.items():
    subs = list(obj.values()) if isinstance(obj, (ODArray, ODRecord)) else [obj]
    for v in subs:
        rows.append([v.index, v.subindex, v.data_type, v.access_type, v.default,
                     v.pdo_mappable, v.min, v.max])
print(json.dumps(rows))
"#;

#[test]
fn pythons_canopen_reads_the_committed_eds_as_the_emulators_objects() {
    if !support::python_with(&["canopen"]) {
        return;
    }
    let map = DeviceMap::default();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../canopen/eds");
    let drives = canopen::drives::DriveMap::default();
    let cases: [(&str, u8, ObjectDictionary); 5] = [
        ("io-module.eds", 0x10, io_module_od(&map)),
        ("encoder.eds", 0x11, encoder_od(&map, 0)),
        ("encoder.eds", 0x12, encoder_od(&map, 1)),
        (
            "drive.eds",
            0x21,
            plant_emulator::cia402::drive_od(&drives, 0),
        ),
        (
            "drive.eds",
            0x22,
            plant_emulator::cia402::drive_od(&drives, 1),
        ),
    ];
    for (file, node, od) in cases {
        let path = dir.join(file);
        let out = support::python(EDS_DUMP, &[path.to_str().unwrap(), &node.to_string()]);
        let rows: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
        let mut expected = vec![];
        for (index, object) in od.objects() {
            for (sub, e) in &object.entries {
                let default = match e.data_type {
                    DataType::VisibleString => {
                        serde_json::json!(String::from_utf8(e.default.clone()).unwrap())
                    }
                    t => serde_json::json!(t.number(&e.default).unwrap()),
                };
                let access = match e.access {
                    Access::ReadOnly => "ro",
                    Access::ReadWrite => "rw",
                    Access::Const => "const",
                };
                expected.push(serde_json::json!([
                    index,
                    sub,
                    e.data_type.code(),
                    access,
                    default,
                    e.pdo_mappable,
                    e.min,
                    e.max
                ]));
            }
        }
        assert_eq!(rows, expected, "{file} for node 0x{node:02X}");
    }
}
