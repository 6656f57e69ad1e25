//! MCAP logs: every schema decoded from its stored descriptor by the official Python MCAP
//! library, old (golden) logs under today's schemas, a killed writer's log read up to its last
//! flushed chunk, torn and corrupt files, file order.

use hil_log::{
    decode_as, read_log, scan_log, BusErrorRecord, CanFrameRecord, CycleRecord, EventRecord,
    LogError, LogSchema, LogWriter, TruthRecord, FILE_DESCRIPTOR_SET,
};
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FileDescriptorSet};
use serde_json::{json, Value};
use std::collections::BTreeMap;

mod support;
use support::{python, python_with};

/// The message `full_name` (`package.Message`) of the descriptor set `set`.
fn message(set: &[u8], full_name: &str) -> Option<DescriptorProto> {
    let set = FileDescriptorSet::decode(set).expect("a descriptor set");
    set.file.into_iter().find_map(|f| {
        let name = full_name
            .strip_prefix(&format!("{}.", f.package()))?
            .to_owned();
        f.message_type.into_iter().find(|m| m.name() == name)
    })
}

// Every field of the messages below holds a value made from its field number by one rule per
// type, so a value in the wrong field, or read as the wrong type, shows.
fn int(n: u32) -> u32 {
    1000 + n
}
fn long(n: u32) -> u64 {
    u64::from(int(n))
}
fn real(n: u32) -> f64 {
    f64::from(n) + 0.25
}
fn reals(n: u32) -> Vec<f64> {
    vec![real(n), -real(n) - 0.25]
}
fn counts(n: u32) -> Vec<i32> {
    vec![n as i32, -(n as i32)]
}
fn text(n: u32) -> String {
    format!("f{n}")
}
fn texts(n: u32) -> Vec<String> {
    vec![text(n), format!("g{n}")]
}
const FLAGS: [bool; 2] = [true, false];

/// The value the rule gives field `f`, as the Python reader below prints it.
fn expected_value(f: &prost_types::FieldDescriptorProto) -> Value {
    let n = f.number() as u32;
    match (f.r#type(), f.label() == Label::Repeated) {
        (Type::Uint64 | Type::Uint32, false) => json!(int(n)),
        (Type::Double, false) => json!(real(n)),
        (Type::Double, true) => json!(reals(n)),
        (Type::Bool, false) => json!(true),
        (Type::Bool, true) => json!(FLAGS),
        (Type::Sint32, true) => json!(counts(n)),
        (Type::String, false) => json!(text(n)),
        (Type::String, true) => json!(texts(n)),
        (Type::Bytes, false) => json!([n, 0xff]),
        (t, repeated) => panic!(
            "no test value for {t:?} (repeated: {repeated}) of {}",
            f.name()
        ),
    }
}

#[test]
fn every_schema_is_decoded_from_its_stored_descriptor_by_the_python_reader() {
    if !python_with(&["mcap", "mcap_protobuf"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("schemas.mcap");
    let mut log = LogWriter::create_manual(&path, "test", "{}").unwrap();
    fn put<M: LogSchema>(log: &mut LogWriter, m: &M) {
        let ch = log.channel::<M>(&format!("/{}", M::NAME)).unwrap();
        log.write(ch, 1, m).unwrap();
    }
    put(
        &mut log,
        &CanFrameRecord {
            timestamp_ns: long(1),
            id: int(2),
            data: vec![3, 0xff],
            transmitted: true,
        },
    );
    put(
        &mut log,
        &BusErrorRecord {
            timestamp_ns: long(1),
            class: int(2),
            description: text(3),
            data: vec![4, 0xff],
            classes: texts(5),
        },
    );
    put(
        &mut log,
        &EventRecord {
            timestamp_ns: long(1),
            time_s: real(2),
            kind: text(3),
            detail: text(4),
        },
    );
    put(
        &mut log,
        &CycleRecord {
            cycle: long(1),
            t_s: real(2),
            theta_d: reals(3),
            theta_dot_d: reals(4),
            theta_hat: reals(5),
            omega_hat: reals(6),
            e: reals(7),
            e_dot: reals(8),
            s: reals(9),
            u_eq: reals(10),
            u_sw: reals(11),
            u: reals(12),
            saturated: FLAGS.to_vec(),
            xy_desired_m: reals(14),
            xy_measured_m: reals(15),
            feedback_valid: true,
            counts: counts(17),
            period_ns: long(18),
            sync_to_feedback_ns: long(19),
            compute_ns: long(20),
            sync_to_command_ns: long(21),
            deadline_missed: true,
            frames_sent: long(23),
            frames_received: long(24),
            feedback_missing: long(25),
        },
    );
    put(
        &mut log,
        &TruthRecord {
            time_s: real(1),
            cycle: long(2),
            theta_rad: reals(3),
            omega_rad_s: reals(4),
            command_v: reals(5),
            applied_v: reals(6),
            effective_v: reals(7),
            disturbance_v: reals(8),
            counts: counts(9),
            output_enabled: true,
            watchdog_tripped: true,
            estop_latched: true,
            at_stop: FLAGS.to_vec(),
            saturated: true,
            rejected_frames: long(15),
            last_command_s: real(16),
        },
    );
    log.finish().unwrap();

    // The reader knows nothing but the schema stored in the log.
    let script = r#"
import json, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

def repeated(f):
    return f.is_repeated if hasattr(f, "is_repeated") else f.label == f.LABEL_REPEATED

def plain(f, v):
    return list(v) if f.type == f.TYPE_BYTES else v

out = {}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, proto in r.iter_decoded_messages():
        fields = {
            f.name: [plain(f, x) for x in v] if repeated(f) else plain(f, v)
            for f, v in proto.ListFields()
        }
        out[channel.topic] = {"schema": schema.name, "fields": fields}
print(json.dumps(out))
"#;
    let decoded: BTreeMap<String, Value> =
        serde_json::from_str(&python(script, &[path.to_str().unwrap()])).unwrap();
    let names = [
        CanFrameRecord::NAME,
        BusErrorRecord::NAME,
        EventRecord::NAME,
        CycleRecord::NAME,
        TruthRecord::NAME,
    ];
    assert_eq!(decoded.len(), names.len(), "{decoded:?}");
    for name in names {
        let got = &decoded[&format!("/{name}")];
        assert_eq!(got["schema"], json!(name));
        let descriptor = message(FILE_DESCRIPTOR_SET, name).unwrap();
        let expected: serde_json::Map<String, Value> = descriptor
            .field
            .iter()
            .map(|f| (f.name().to_owned(), expected_value(f)))
            .collect();
        assert_eq!(got["fields"], Value::Object(expected), "{name}");
    }
}

/// The golden logs were written before the schemas were compiled from `.proto`, with
/// descriptors built by hand: every field they declare is declared alike today, and every
/// message in them decodes.
#[test]
fn golden_logs_read_under_the_compiled_schemas() {
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../hil-tests/golden");
    for log in ["case2-hsf-smc.mcap", "case2-smc.mcap"] {
        let path = golden.join(log);
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
        assert!(summary.schemas.len() >= 3, "{log}: {:?}", summary.schemas);
        for schema in summary.schemas.values() {
            let old = message(&schema.data, &schema.name).expect("the schema's own message");
            let now = message(FILE_DESCRIPTOR_SET, &schema.name)
                .unwrap_or_else(|| panic!("{log}: {} is no longer a schema", schema.name));
            for f in &old.field {
                let same = now.field.iter().find(|g| g.name() == f.name());
                assert_eq!(
                    same.map(|g| (g.number(), g.r#type(), g.label())),
                    Some((f.number(), f.r#type(), f.label())),
                    "{log}: {}.{}",
                    schema.name,
                    f.name()
                );
            }
        }
        let mut decoded: BTreeMap<String, u64> = BTreeMap::new();
        scan_log(&path, |m| {
            let topic = &m.channel.topic;
            match m.channel.schema_name.as_str() {
                CanFrameRecord::NAME => decode_as::<CanFrameRecord>(topic, m.data).map(drop),
                CycleRecord::NAME => decode_as::<CycleRecord>(topic, m.data).map(drop),
                EventRecord::NAME => decode_as::<EventRecord>(topic, m.data).map(drop),
                BusErrorRecord::NAME => decode_as::<BusErrorRecord>(topic, m.data).map(drop),
                TruthRecord::NAME => decode_as::<TruthRecord>(topic, m.data).map(drop),
                other => panic!("{log}: unknown schema {other}"),
            }?;
            *decoded.entry(m.channel.schema_name.clone()).or_default() += 1;
            Ok::<(), LogError>(())
        })
        .unwrap();
        // 0.5 s at 1 kHz: 500 cycles, and SYNC, COMMAND and FEEDBACK frames for each.
        assert_eq!(decoded.get(CycleRecord::NAME), Some(&500), "{log}");
        assert!(decoded.get(CanFrameRecord::NAME) >= Some(&1500), "{log}");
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
                transmitted: k.is_multiple_of(3),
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
    let summary = hil_log::scan_log_with(
        &path,
        |m| hil_log::decode_as::<CanFrameRecord>(&m.channel.topic, m.data).unwrap(),
        |m, rec: CanFrameRecord| {
            // What the worker decoded belongs to this very message.
            assert_eq!(rec.timestamp_ns, m.log_time_ns * 7);
            seen.push((m.channel.topic.clone(), m.log_time_ns));
            Ok::<(), hil_log::LogError>(())
        },
    )
    .unwrap();
    assert!(summary.complete && summary.truncated.is_none() && summary.damage.is_empty());
    assert_eq!(summary.message_count, written.len() as u64);
    assert_eq!(summary.time_span_ns, Some((0, 60 * 200 - 1)));
    assert_eq!(seen, written);
}

#[test]
fn a_corrupt_chunk_is_an_error_or_skipped_never_taken_for_the_end() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("good.mcap");
    let written = many_chunk_log(&path, 30, 100, 0);
    let mut bytes = std::fs::read(&path).unwrap();
    let bodies = chunk_bodies(&bytes);
    assert_eq!(bodies.len(), 30);
    // Damage the compressed data of the 12th chunk (its fixed header is 36 bytes plus the
    // compression name).
    bytes[bodies[11] + 80] ^= 0x5a;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let err = read_log(&bad).unwrap_err().to_string();
    assert!(
        err.contains(&format!("chunk 12 of 30 at byte {}", bodies[11] - 9)),
        "{err}"
    );
    // Recovering, every other chunk is read, the ones after it included.
    let got = hil_log::read_log_with(&bad, hil_log::ReadOptions::recovering()).unwrap();
    assert!(got.summary.complete);
    let times: Vec<u64> = got.messages.iter().map(|m| m.log_time_ns).collect();
    let expected: Vec<u64> = written
        .iter()
        .enumerate()
        .filter(|(k, _)| k / 100 != 11)
        .map(|(_, (_, t))| *t)
        .collect();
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
