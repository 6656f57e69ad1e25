//! Recording a bus to MCAP: every frame sent and received accounted for by our reader and by
//! the official Python MCAP library. (The log itself is tested in the `hil-log` crate.)

use bus::inproc::InProcHub;
use bus::log::{read_log, CanFrameRecord, ChannelInfo, LogWriter, ERRORS_TOPIC, FRAMES_TOPIC};
use bus::recorder::RecordingBus;
use bus::{BusEvent, CanBus};
use protocol::{encode, Message, Sync};
use std::time::Duration;

fn sync_frame(k: u16) -> protocol::CanFrame {
    encode(&Message::Sync(Sync { cycle: k }), k as u8)
}

// The Python check is the log crate's own.
#[path = "../../log/tests/support/mod.rs"]
mod support;
use support::{python, python_with};

#[test]
fn every_frame_sent_and_received_is_in_the_log() {
    const N: u16 = 1000;
    let dir = tempfile::tempdir().unwrap();
    let tx_path = dir.path().join("tx.mcap");
    let rx_path = dir.path().join("rx.mcap");
    let hub = InProcHub::new();
    let tx_log = LogWriter::create(&tx_path, "test-sender", "{}")
        .unwrap()
        .into_shared();
    let rx_log = LogWriter::create(&rx_path, "test-receiver", "{}")
        .unwrap()
        .into_shared();
    let mut a = RecordingBus::new(hub.endpoint("a"), tx_log.clone()).unwrap();
    let mut b = RecordingBus::new(hub.endpoint("b"), rx_log.clone()).unwrap();
    for k in 0..N {
        a.send(&sync_frame(k)).unwrap();
        match b.recv(Some(Duration::from_secs(1))).unwrap() {
            Some(BusEvent::Frame(_)) => {}
            other => panic!("expected a frame, got {other:?}"),
        }
    }
    tx_log.lock().unwrap().finish().unwrap();
    rx_log.lock().unwrap().finish().unwrap();

    for (path, transmitted, kind) in [
        (&tx_path, true, "test-sender"),
        (&rx_path, false, "test-receiver"),
    ] {
        let log = read_log(path).unwrap();
        assert!(log.summary.complete);
        assert_eq!(log.info("kind"), Some(kind));
        assert!(log
            .summary
            .attachments
            .iter()
            .any(|(n, d)| n == "pantograph.dbc" && d == protocol::DBC.as_bytes()));
        // One frames channel, on the fixed topic, saying which bus it recorded.
        let channels: Vec<&ChannelInfo> = log.summary.channels.values().collect();
        let frames_channel = channels
            .iter()
            .find(|c| c.topic == FRAMES_TOPIC)
            .expect("a /can channel");
        assert_eq!(
            frames_channel.interface(),
            Some(if transmitted { "inproc:a" } else { "inproc:b" })
        );
        assert!(channels.iter().any(|c| c.topic == ERRORS_TOPIC));
        let frames = log.decode::<CanFrameRecord>(FRAMES_TOPIC).unwrap();
        assert_eq!(frames.len(), usize::from(N));
        for (k, (log_time, rec)) in frames.iter().enumerate() {
            assert_eq!(rec.transmitted, transmitted);
            assert_eq!(rec.id, 0x080);
            assert_eq!(rec.data, sync_frame(k as u16).data());
            assert_eq!(*log_time, rec.timestamp_ns);
        }
    }

    if python_with(&["mcap", "mcap_protobuf"]) {
        let script = r#"
import sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    n = 0
    for schema, channel, message, proto in r.iter_decoded_messages(topics=["/can"]):
        assert schema.name == "pantograph.CanFrame", schema.name
        assert channel.metadata == {"interface": "inproc:a"}, channel.metadata
        assert proto.id == 0x80 and proto.transmitted
        assert proto.data[2] == n % 256 and proto.data[3] == n // 256, (n, proto.data)
        assert proto.timestamp_ns == message.log_time
        n += 1
    att = [a.name for a in r.iter_attachments()]
    meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert "pantograph.dbc" in att, att
    assert meta["pantograph"]["kind"] == "test-sender", meta
print(n)
"#;
        let out = python(script, &[tx_path.to_str().unwrap()]);
        assert_eq!(out.trim(), N.to_string());
    }
}
