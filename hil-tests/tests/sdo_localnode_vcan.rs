//! The CANopen master's SDO client against a server it did not write: Python canopen's
//! LocalNode on real vcan. A segmented upload of the I/O module's device name (its EDS
//! default, which the LocalNode serves), a segmented download of a 40-byte string that the
//! LocalNode stores and reports, read back by a segmented upload, and an expedited round trip;
//! then a download the LocalNode refuses, whose abort code must come back as CiA 301's.
//! Real vcan only: ignored by a plain `cargo test`; `run-tests.sh` runs it on an interface of
//! its own.

use bus::socketcan::SocketCanBus;
use bus::{BusEvent, CanBus};
use canopen::client::{SdoClient, SdoDone, SdoError};
use canopen::NodeId;
use hil_tests::*;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const NODE: u8 = 0x30;
const EDS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../canopen/eds/io-module.eds");

/// A LocalNode of the I/O module's EDS with one writable string object, 0x2000; it prints
/// "ready", then, when stdin closes, what it stored in 0x2000 as hex.
const SERVER: &str = r#"
import sys, canopen
from canopen.objectdictionary import ODVariable, datatypes
iface, eds, node_id = sys.argv[1], sys.argv[2], int(sys.argv[3], 0)
od = canopen.import_od(eds, node_id)
note = ODVariable("Note", 0x2000)
note.data_type = datatypes.VISIBLE_STRING
note.access_type = "rw"
note.default = ""
od.add_object(note)
network = canopen.Network()
network.connect(interface="socketcan", channel=iface)
node = network.add_node(canopen.LocalNode(node_id, od))
print("ready", flush=True)
sys.stdin.read()
print(bytes(node.sdo[0x2000].raw, "ascii").hex(), flush=True)
network.disconnect()
"#;

/// One transfer to completion over `bus`, by the project's client.
fn transfer(
    bus: &mut SocketCanBus,
    client: &mut SdoClient,
    first: protocol::CanFrame,
) -> Result<SdoDone, SdoError> {
    let start = Instant::now();
    let now = || start.elapsed().as_nanos() as u64;
    bus.send(&first).unwrap();
    let mut out = vec![];
    loop {
        if let Some(e) = client.poll(now(), &mut out) {
            return Err(e);
        }
        let Some(BusEvent::Frame(f)) = bus.recv(Some(Duration::from_millis(20))).unwrap() else {
            continue;
        };
        if u32::from(f.frame.id()) != 0x580 + u32::from(NODE) {
            continue;
        }
        let mut data = [0u8; 8];
        data[..f.frame.data().len()].copy_from_slice(f.frame.data());
        let done = client.on_response(now(), &data, &mut out);
        for frame in out.drain(..) {
            bus.send(&frame).unwrap();
        }
        if let Some(done) = done {
            return done;
        }
    }
}

/// The `DefaultValue` of `[index]` in an EDS file, read here rather than by the project's code.
fn eds_default(eds: &str, index: &str) -> String {
    let section = format!("[{index}]");
    let mut lines = eds.lines().skip_while(|l| l.trim() != section).skip(1);
    lines
        .find_map(|l| l.strip_prefix("DefaultValue="))
        .unwrap_or_else(|| panic!("no DefaultValue in {section}"))
        .trim()
        .to_owned()
}

#[test]
#[ignore = "needs real vcan: run-tests.sh runs it on an interface of its own"]
fn the_masters_sdo_client_moves_segmented_and_expedited_values_with_pythons_local_node() {
    let Some(iface) = testkit::vcan_under_test() else {
        return;
    };
    if !python_with(&["canopen", "can"]) {
        return;
    }
    let mut server = Command::new("python3")
        .args(["-c", SERVER, &iface, EDS, &NODE.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn_owned()
        .unwrap();
    let mut lines = BufReader::new(server.child_mut().stdout.take().unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "ready");
    let mut bus = SocketCanBus::open(&iface, &[0x580 + u16::from(NODE)]).unwrap();
    let node = NodeId::new(NODE).unwrap();
    let mut client = SdoClient::new(node, 2_000_000_000);

    // A segmented upload: the device name, longer than the 4 bytes an expedited one holds.
    let name = eds_default(&std::fs::read_to_string(EDS).unwrap(), "1008");
    assert!(
        name.len() > 7,
        "a name of {} bytes needs segments",
        name.len()
    );
    let first = client.upload(0, 0x1008, 0);
    let done = transfer(&mut bus, &mut client, first).unwrap();
    assert_eq!(
        done,
        SdoDone::Uploaded {
            index: 0x1008,
            sub: 0,
            data: name.as_bytes().to_vec()
        }
    );

    // A segmented download of 40 bytes (six segments, the toggle bit alternating), then read
    // back by the server's own record of it and by a segmented upload.
    let note: Vec<u8> = (0..40u8).map(|i| b'A' + i % 26).collect();
    let first = client.download(0, 0x2000, 0, &note);
    let done = transfer(&mut bus, &mut client, first).unwrap();
    assert_eq!(
        done,
        SdoDone::Downloaded {
            index: 0x2000,
            sub: 0
        }
    );
    let first = client.upload(0, 0x2000, 0);
    let done = transfer(&mut bus, &mut client, first).unwrap();
    assert_eq!(
        done,
        SdoDone::Uploaded {
            index: 0x2000,
            sub: 0,
            data: note.clone()
        }
    );

    // Expedited: the producer heartbeat time, 2 bytes each way.
    let first = client.download(0, 0x1017, 0, &250u16.to_le_bytes());
    assert!(transfer(&mut bus, &mut client, first).is_ok());
    let first = client.upload(0, 0x1017, 0);
    let done = transfer(&mut bus, &mut client, first).unwrap();
    assert_eq!(
        done,
        SdoDone::Uploaded {
            index: 0x1017,
            sub: 0,
            data: 250u16.to_le_bytes().to_vec()
        }
    );

    // The device type is read-only: CiA 301's abort code 0x06010002 comes back.
    let first = client.download(0, 0x1000, 0, &1u32.to_le_bytes());
    match transfer(&mut bus, &mut client, first) {
        Err(e @ SdoError::Aborted { .. }) => assert_eq!(e.code().0, 0x0601_0002, "{e}"),
        other => panic!("a write to the read-only device type: {other:?}"),
    }

    drop(server.child_mut().stdin.take());
    let stored = lines.next().unwrap().unwrap();
    let hex: String = note.iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(stored, hex, "what the LocalNode stored");
    assert!(server.wait().unwrap().success());
}
