//! Damaged logs against logs cut short: a damaged chunk, a damaged record and a damaged summary
//! are errors naming the part and its byte offset (or, recovering, skipped and listed with what
//! they held); a file cut short is read up to its last whole chunk. The file's structure is
//! found here by walking its records independently of the reader under test, and the official
//! Python reader (validating CRCs) agrees on which files are whole.

use hil_log::{
    read_log, read_log_bytes, read_log_bytes_with, read_log_with, CanFrameRecord, DamagedPart,
    LogError, LogWriter, ReadOptions,
};
use proptest::prelude::*;
use std::path::Path;

mod support;
use support::{python, python_with};

const CHUNKS: u64 = 7;
const PER_CHUNK: u64 = 300;
/// Log times start here (a wall clock in 2026), 1 ms apart.
const T0: u64 = 1_780_000_000_000_000_000;
const MS: u64 = 1_000_000;

/// The log time of message `i` of chunk `c`: 1 ms apart, except the last of each chunk, which
/// is stamped 0.5 ms after the chunk's first (channels interleave a little out of order).
fn time_of(c: u64, i: u64) -> u64 {
    let first = T0 + c * PER_CHUNK * MS;
    if i == PER_CHUNK - 1 {
        first + MS / 2
    } else {
        first + i * MS
    }
}

/// A finished log of [`CHUNKS`] chunks of [`PER_CHUNK`] frames; the log time of every message.
fn write_log(path: &Path) -> Vec<u64> {
    let mut log = LogWriter::create_manual(path, "test", "{\"law\": \"smc\"}").unwrap();
    let ch = log.frames_channel("vcan0").unwrap();
    let mut times = vec![];
    for c in 0..CHUNKS {
        for i in 0..PER_CHUNK {
            let k = c * PER_CHUNK + i;
            let t = time_of(c, i);
            let rec = CanFrameRecord {
                timestamp_ns: t,
                id: (k % 0x7ff) as u32,
                // Varied bytes, so the chunks do not compress to nothing.
                data: (0..8).map(|b| (k * 31 + b * 7) as u8).collect(),
                transmitted: k.is_multiple_of(2),
            };
            log.write(ch, t, &rec).unwrap();
            times.push(t);
        }
        log.flush().unwrap();
    }
    log.finish().unwrap();
    times
}

/// A record of the file as walked here: opcode, offset of its header, length of its body.
#[derive(Debug, Clone, Copy)]
struct Rec {
    opcode: u8,
    at: usize,
    len: usize,
}

fn records(bytes: &[u8]) -> Vec<Rec> {
    let mut at = 8;
    let mut found = vec![];
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        found.push(Rec {
            opcode: bytes[at],
            at,
            len,
        });
        at += 9 + len;
    }
    found
}

fn chunks(bytes: &[u8]) -> Vec<Rec> {
    records(bytes)
        .into_iter()
        .filter(|r| r.opcode == 0x06)
        .collect()
}

/// The first and last log time and the stored CRC of a chunk's header (MCAP spec: start
/// time, end time, uncompressed size, uncompressed CRC, compression, compressed size).
fn chunk_header(bytes: &[u8], chunk: Rec) -> (u64, u64, u32, usize) {
    let b = &bytes[chunk.at + 9..];
    let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().unwrap());
    let crc = u32::from_le_bytes(b[24..28].try_into().unwrap());
    let name_len = u32::from_le_bytes(b[28..32].try_into().unwrap()) as usize;
    // The compressed data starts after the compression name and the compressed size.
    let data_at = chunk.at + 9 + 32 + name_len + 8;
    (u64_at(0), u64_at(8), crc, data_at)
}

/// `bytes` with 64 bytes flipped in the middle of chunk `n`'s (from 1) compressed data.
fn flip_inside_chunk(bytes: &[u8], n: usize) -> Vec<u8> {
    let c = chunks(bytes)[n - 1];
    let (_, _, _, data_at) = chunk_header(bytes, c);
    let data_end = c.at + 9 + c.len;
    let mid = (data_at + data_end) / 2;
    assert!(
        mid - 32 > data_at && mid + 32 < data_end,
        "a chunk too small"
    );
    let mut out = bytes.to_vec();
    for b in &mut out[mid - 32..mid + 32] {
        *b ^= 0xff;
    }
    out
}

fn fixture() -> (tempfile::TempDir, Vec<u8>, Vec<u64>) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("whole.mcap");
    let times = write_log(&path);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(chunks(&bytes).len() as u64, CHUNKS);
    (dir, bytes, times)
}

#[test]
fn every_chunk_carries_the_crc_of_its_data() {
    let (_dir, bytes, _) = fixture();
    for c in chunks(&bytes) {
        let (_, _, crc, _) = chunk_header(&bytes, c);
        assert_ne!(crc, 0, "chunk at byte {} has no CRC", c.at);
    }
    // The Data End record before the summary carries the data section's CRC too.
    let data_end = records(&bytes)
        .into_iter()
        .find(|r| r.opcode == 0x0f)
        .expect("a Data End record");
    let stored = u32::from_le_bytes(bytes[data_end.at + 9..data_end.at + 13].try_into().unwrap());
    assert_eq!(stored, crc32fast::hash(&bytes[..data_end.at]));
}

#[test]
fn bytes_flipped_inside_chunk_3_of_7_are_an_error_naming_the_chunk_and_its_offset() {
    let (_dir, bytes, _) = fixture();
    let bad = flip_inside_chunk(&bytes, 3);
    let at = chunks(&bytes)[2].at as u64;
    let err = read_log_bytes(&bad).unwrap_err();
    let LogError::Damaged { damage, .. } = &err else {
        panic!("not a damage error: {err}");
    };
    assert_eq!(
        damage.part,
        DamagedPart::Chunk {
            number: 3,
            of: Some(CHUNKS)
        }
    );
    assert_eq!(damage.offset, at);
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("chunk 3 of 7 at byte {at}")) && msg.contains("damaged"),
        "{msg}"
    );
    // Not mistaken for a killed writer.
    assert!(!msg.contains("footer"), "{msg}");
}

#[test]
fn recovering_skips_the_damaged_chunk_names_what_it_held_and_reads_the_rest() {
    let (dir, bytes, times) = fixture();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, flip_inside_chunk(&bytes, 3)).unwrap();
    let got = read_log_with(&bad, ReadOptions::recovering()).unwrap();
    let s = &got.summary;
    assert!(s.complete, "the footer is intact");
    assert!(s.truncated.is_none());
    assert_eq!(s.chunks_read, CHUNKS - 1);
    assert_eq!(s.damage.len(), 1, "{:?}", s.damage);
    let d = &s.damage[0];
    assert_eq!(d.offset, chunks(&bytes)[2].at as u64);
    assert_eq!(d.messages, Some(PER_CHUNK));
    // Chunk 3 (index 2) runs from its first message to its last-but-one, 1 ms apart.
    assert_eq!(d.time_ns, Some((time_of(2, 0), time_of(2, PER_CHUNK - 2))));
    let expected: Vec<u64> = times
        .iter()
        .enumerate()
        .filter(|(k, _)| *k as u64 / PER_CHUNK != 2)
        .map(|(_, t)| *t)
        .collect();
    let read: Vec<u64> = got.messages.iter().map(|m| m.log_time_ns).collect();
    assert_eq!(read, expected);
    // In words, from the log's first message: chunk 3 held 0.600 to 0.898 s.
    assert_eq!(
        d.held(s.origin_ns()),
        format!("{PER_CHUNK} messages, log time 0.600 to 0.898 s")
    );
}

#[test]
fn a_file_cut_short_is_read_up_to_its_last_whole_chunk_with_true_figures() {
    let (_dir, bytes, times) = fixture();
    let fifth = chunks(&bytes)[4];
    let cut = &bytes[..fifth.at + fifth.len / 2];
    let got = read_log_bytes(cut).expect("a killed writer's log is no error");
    let s = &got.summary;
    assert!(!s.complete);
    assert!(s.damage.is_empty());
    let t = s.truncated.as_ref().expect("where it ends");
    assert_eq!(t.offset, fifth.at as u64);
    assert_eq!(t.lost_bytes, (cut.len() - fifth.at) as u64);
    assert_eq!(s.message_count, 4 * PER_CHUNK);
    assert_eq!(s.chunks_read, 4);
    // The latest time read is the last-but-one message of chunk 4, not the last one read
    // (stamped earlier).
    assert_eq!(s.time_span_ns, Some((times[0], time_of(3, PER_CHUNK - 2))));
    // Cut exactly between two chunks' records: no bytes lost, still not complete.
    let at_record = records(&bytes)
        .into_iter()
        .find(|r| r.at > fifth.at)
        .unwrap()
        .at;
    let got = read_log_bytes(&bytes[..at_record]).unwrap();
    assert!(!got.summary.complete);
    assert_eq!(got.summary.message_count, 5 * PER_CHUNK);
}

#[test]
fn a_damaged_chunk_length_is_a_damaged_record_and_the_walk_resumes_at_the_next_chunk() {
    let (_dir, bytes, _) = fixture();
    let third = chunks(&bytes)[2];
    let mut bad = bytes.clone();
    bad[third.at + 1..third.at + 9].copy_from_slice(&(1u64 << 60).to_le_bytes());
    let err = read_log_bytes(&bad).unwrap_err();
    let LogError::Damaged { damage, .. } = &err else {
        panic!("not a damage error: {err}");
    };
    assert_eq!(damage.part, DamagedPart::Record { opcode: 0x06 });
    assert_eq!(damage.offset, third.at as u64);
    let got = read_log_bytes_with(&bad, ReadOptions::recovering()).unwrap();
    assert_eq!(got.summary.message_count, (CHUNKS - 1) * PER_CHUNK);
    assert_eq!(got.summary.damage.len(), 1);
    let fourth = chunks(&bytes)[3].at as u64;
    assert_eq!(
        got.summary.damage[0].bytes_skipped,
        fourth - third.at as u64
    );
}

#[test]
fn an_impossible_chunk_size_is_an_error_not_an_allocation() {
    let (_dir, bytes, _) = fixture();
    let third = chunks(&bytes)[2];
    let mut bad = bytes.clone();
    // The header's uncompressed size (after the two times).
    let at = third.at + 9 + 16;
    bad[at..at + 8].copy_from_slice(&(1u64 << 60).to_le_bytes());
    let err = read_log_bytes(&bad).unwrap_err().to_string();
    assert!(
        err.contains("chunk 3 of 7") && err.contains(&(1u64 << 60).to_string()),
        "{err}"
    );
}

#[test]
fn a_damaged_record_between_the_chunks_is_caught_by_the_data_section_crc() {
    let (_dir, bytes, _) = fixture();
    // The configuration in the metadata record, before the first chunk: same length, other
    // value, so the record still parses.
    let at = bytes
        .windows(5)
        .position(|w| w == b"\"smc\"")
        .expect("the stored configuration");
    assert!(at < chunks(&bytes)[0].at);
    let mut bad = bytes.clone();
    bad[at + 1] = b'x';
    let err = read_log_bytes(&bad).unwrap_err();
    let LogError::Damaged { damage, .. } = &err else {
        panic!("not a damage error: {err}");
    };
    assert_eq!(damage.part, DamagedPart::DataSection, "{err}");
    assert!(err.to_string().contains("CRC mismatch"), "{err}");
}

#[test]
fn a_damaged_summary_is_named_and_the_data_still_reads_when_recovering() {
    let (_dir, bytes, times) = fixture();
    let summary_start = u64::from_le_bytes(
        bytes[bytes.len() - 8 - 20..bytes.len() - 8 - 12]
            .try_into()
            .unwrap(),
    ) as usize;
    let mut bad = bytes.clone();
    bad[summary_start + 12] ^= 0x01;
    let err = read_log_bytes(&bad).unwrap_err();
    let LogError::Damaged { damage, .. } = &err else {
        panic!("not a damage error: {err}");
    };
    assert_eq!(damage.part, DamagedPart::Summary);
    assert_eq!(damage.offset, summary_start as u64);
    let got = read_log_bytes_with(&bad, ReadOptions::recovering()).unwrap();
    assert_eq!(got.messages.len(), times.len());
    assert_eq!(got.summary.damage.len(), 1);
}

#[test]
fn the_python_reader_agrees_which_file_is_whole_and_which_is_corrupt() {
    if !python_with(&["mcap"]) {
        return;
    }
    let (dir, bytes, times) = fixture();
    let whole = dir.path().join("whole.mcap");
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, flip_inside_chunk(&bytes, 3)).unwrap();
    let script = r#"
import sys
from mcap.reader import make_reader
try:
    with open(sys.argv[1], "rb") as f:
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    print("ok", n)
except Exception as e:
    print("corrupt", type(e).__name__, str(e).replace("\n", " "))
"#;
    let out = python(script, &[whole.to_str().unwrap()]);
    assert_eq!(out.trim(), format!("ok {}", times.len()));
    let out = python(script, &[bad.to_str().unwrap()]);
    assert!(out.starts_with("corrupt"), "{out}");
    // And ours refuses it too, while reading the whole one.
    assert!(read_log(&whole).is_ok());
    assert!(read_log(&bad).is_err());
}

/// A small finished log, for mutation.
fn small_log() -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("small.mcap");
    let mut log = LogWriter::create_manual(&path, "test", "{}").unwrap();
    let ch = log.frames_channel("vcan0").unwrap();
    for k in 0..60u64 {
        let rec = CanFrameRecord {
            timestamp_ns: k,
            id: 0x80,
            data: vec![k as u8; 3],
            transmitted: true,
        };
        log.write(ch, k, &rec).unwrap();
        if k % 20 == 19 {
            log.flush().unwrap();
        }
    }
    log.finish().unwrap();
    std::fs::read(&path).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Any bytes after the magic: an error or a log, never a panic.
    #[test]
    fn any_bytes_read_without_panicking(tail in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut bytes = b"\x89MCAP0\r\n".to_vec();
        bytes.extend(tail);
        let _ = read_log_bytes(&bytes);
        let _ = read_log_bytes_with(&bytes, ReadOptions::recovering());
    }

    /// A real log with bytes changed (lengths, opcodes, CRCs, data) and cut anywhere.
    #[test]
    fn a_mutated_log_reads_without_panicking(
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        wide in proptest::option::of((any::<prop::sample::Index>(), any::<u64>())),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut bytes = small_log();
        for (at, v) in edits {
            let i = at.index(bytes.len());
            bytes[i] = v;
        }
        if let Some((at, v)) = wide {
            // A whole 8-byte field (a length) replaced, 2^60 and such included.
            let i = at.index(bytes.len() - 8);
            bytes[i..i + 8].copy_from_slice(&v.to_le_bytes());
        }
        let _ = read_log_bytes(&bytes);
        let _ = read_log_bytes_with(&bytes, ReadOptions::recovering());
        let n = cut.index(bytes.len() + 1);
        let _ = read_log_bytes_with(&bytes[..n], ReadOptions::recovering());
    }
}
