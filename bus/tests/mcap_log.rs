//! MCAP recording: every frame accounted for by our reader and by the official Python MCAP
//! library, and a killed writer's log read up to its last flushed chunk.

use bus::inproc::InProcHub;
use bus::log::{frames_topic, read_log, CanFrameRecord, LogWriter};
use bus::recorder::RecordingBus;
use bus::{BusEvent, CanBus};
use protocol::{encode, Message, Sync};
use std::time::Duration;

fn sync_frame(k: u16) -> protocol::CanFrame {
    encode(&Message::Sync(Sync { cycle: k }), k as u8)
}

/// Whether python3 with `modules` can run; in CI (CI set) their absence is a failure.
fn python_with(modules: &[&str]) -> bool {
    let ok = std::process::Command::new("python3")
        .arg("-c")
        .arg(format!("import {}", modules.join(", ")))
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var_os("CI").is_none(),
            "python3 with {modules:?} is required in CI (pip install mcap mcap-protobuf-support)"
        );
        eprintln!("skipping the independent check: python3 with {modules:?} not available (pip install mcap mcap-protobuf-support)");
    }
    ok
}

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
        let frames = log
            .decode::<CanFrameRecord>(&frames_topic(if transmitted {
                "inproc:a"
            } else {
                "inproc:b"
            }))
            .unwrap();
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
    for schema, channel, message, proto in r.iter_decoded_messages(topics=["/can/inproc-a"]):
        assert schema.name == "pantograph.CanFrame", schema.name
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
        let out = std::process::Command::new("python3")
            .args(["-c", script, tx_path.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "python reader failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), N.to_string());
    }
}

#[test]
fn a_killed_writer_loses_only_the_unflushed_tail() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let mut log = LogWriter::create_manual(&path, "test", "{}").unwrap();
    let ch = log.channel::<CanFrameRecord>("/can/x").unwrap();
    let rec = |k: u64| CanFrameRecord {
        timestamp_ns: k,
        id: 0x80,
        data: vec![k as u8],
        transmitted: true,
    };
    for k in 0..300 {
        log.write(ch, k, &rec(k)).unwrap();
        if k == 99 || k == 199 {
            log.flush().unwrap();
        }
    }
    // The process dies: nothing after the last flush reaches the file.
    std::mem::forget(log);
    let got = read_log(&path).unwrap();
    assert!(!got.summary.complete);
    let frames = got.decode::<CanFrameRecord>("/can/x").unwrap();
    assert_eq!(frames.len(), 200, "both flushed chunks and nothing else");
    assert!(frames.iter().enumerate().all(|(k, (t, _))| *t == k as u64));

    // A file cut anywhere (a torn chunk) is read up to its last whole chunk, never past it.
    let bytes = std::fs::read(&path).unwrap();
    let cut_path = dir.path().join("cut.mcap");
    for cut in (9..bytes.len()).step_by(97) {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let got = read_log(&cut_path).unwrap();
        let n = got
            .decode::<CanFrameRecord>("/can/x")
            .map(|f| f.len())
            .unwrap_or(0);
        assert!(n == 0 || n == 100 || n == 200, "cut at {cut}: {n} messages");
    }
}

#[test]
fn a_file_that_is_not_mcap_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notes.txt");
    std::fs::write(&path, "hello, not a log").unwrap();
    let err = read_log(&path).unwrap_err().to_string();
    assert!(
        err.contains("notes.txt") && err.contains("not an MCAP file"),
        "{err}"
    );
}

/// Offsets of the chunk records' bodies in an MCAP file, found by walking its records here
/// (opcode, 8-byte length, body), independently of the reader under test.
fn chunk_bodies(bytes: &[u8]) -> Vec<usize> {
    let mut at = 8;
    let mut found = vec![];
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == mcap::records::op::CHUNK {
            found.push(at + 9);
        }
        at += 9 + len;
    }
    found
}

/// A log of `chunks` chunks of `per_chunk` frames each; from chunk `late` on, a second
/// channel interleaves with the first. Returns the (topic, log time) of every message.
fn many_chunk_log(
    path: &std::path::Path,
    chunks: u64,
    per_chunk: u64,
    late: u64,
) -> Vec<(String, u64)> {
    let mut log = LogWriter::create_manual(path, "test", "{}").unwrap();
    let a = log.channel::<CanFrameRecord>("/can/a").unwrap();
    let mut b = None;
    let mut written = vec![];
    for c in 0..chunks {
        for i in 0..per_chunk {
            let k = c * per_chunk + i;
            let (ch, topic) = match b {
                Some(b) if k % 2 == 1 => (b, "/can/b"),
                _ => (a, "/can/a"),
            };
            let rec = CanFrameRecord {
                timestamp_ns: k * 7,
                id: (k % 0x7ff) as u32,
                data: vec![k as u8; (k % 9) as usize],
                transmitted: k % 3 == 0,
            };
            log.write(ch, k, &rec).unwrap();
            written.push((topic.to_owned(), k));
        }
        log.flush().unwrap();
        if c + 1 == late {
            b = Some(log.channel::<CanFrameRecord>("/can/b").unwrap());
        }
    }
    log.finish().unwrap();
    written
}

#[test]
fn a_log_of_many_chunks_is_visited_in_file_order_and_decoded_on_the_workers() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("many.mcap");
    let written = many_chunk_log(&path, 60, 200, 25);
    assert_eq!(chunk_bodies(&std::fs::read(&path).unwrap()).len(), 60);
    let mut seen = vec![];
    let summary = bus::log::scan_log_with(
        &path,
        |m| bus::log::decode_as::<CanFrameRecord>(&m.channel.topic, m.data).unwrap(),
        |m, rec: CanFrameRecord| {
            // What the worker decoded belongs to this very message.
            assert_eq!(rec.timestamp_ns, m.log_time_ns * 7);
            seen.push((m.channel.topic.clone(), m.log_time_ns));
            Ok::<(), bus::log::LogError>(())
        },
    )
    .unwrap();
    assert!(summary.complete && summary.torn_tail.is_none());
    assert_eq!(summary.message_count, written.len() as u64);
    assert_eq!(summary.time_span_ns, Some((0, 60 * 200 - 1)));
    assert_eq!(seen, written);
}

#[test]
fn a_corrupt_chunk_ends_the_read_there_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("good.mcap");
    let written = many_chunk_log(&path, 30, 100, 0);
    let mut bytes = std::fs::read(&path).unwrap();
    let bodies = chunk_bodies(&bytes);
    assert_eq!(bodies.len(), 30);
    // Damage the compressed data of the 12th chunk (its fixed header is 36 bytes plus the
    // compression name): the chunks before it are whole, nothing after it may be trusted.
    bytes[bodies[11] + 80] ^= 0x5a;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let got = read_log(&bad).unwrap();
    assert!(!got.summary.complete);
    let why = got.summary.torn_tail.clone().expect("a reason");
    assert!(why.contains("chunk"), "{why}");
    let times: Vec<u64> = got.messages.iter().map(|m| m.log_time_ns).collect();
    let expected: Vec<u64> = written[..11 * 100].iter().map(|(_, t)| *t).collect();
    assert_eq!(times, expected);
}

#[test]
fn the_flusher_and_explicit_flushes_keep_the_file_in_write_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("order.mcap");
    let mut log = LogWriter::create(&path, "test", "{}").unwrap();
    let ch = log.channel::<CanFrameRecord>("/can/x").unwrap();
    // The flusher thread drains every 100 ms while this thread writes and drains too.
    let n = 150_000u64;
    for k in 0..n {
        let rec = CanFrameRecord {
            timestamp_ns: k,
            id: 0x80,
            data: vec![k as u8],
            transmitted: true,
        };
        log.write(ch, k, &rec).unwrap();
        if k % 997 == 0 {
            log.flush().unwrap();
        }
    }
    log.finish().unwrap();
    let got = read_log(&path).unwrap();
    assert!(got.summary.complete);
    let times: Vec<u64> = got.messages.iter().map(|m| m.log_time_ns).collect();
    assert_eq!(times.len() as u64, n);
    assert!(
        times.windows(2).all(|w| w[0] < w[1]),
        "messages out of write order"
    );
}
