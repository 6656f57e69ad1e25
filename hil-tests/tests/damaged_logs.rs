//! The log tools on a real log (an ident-chirp run of both processes) damaged in the middle,
//! and cut short: damage is refused naming the chunk and its byte offset (exit 2), or skipped
//! with `--recover` and a note naming it, the rest analysed; a file cut short is read up to its
//! last whole chunk with a note, exit 0. The file's chunks and their message indexes are found
//! by walking its records here, independently of the reader under test.

use bus::log::read_log;
use controller::record::RECORD_TOPIC;
use hil_tests::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// A record of the file: opcode, offset of its header, length of its body.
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

const CHUNK: u8 = 0x06;
const MESSAGE_INDEX: u8 = 0x07;
const DATA_END: u8 = 0x0f;

/// Per chunk of the data section: its record, and the messages its message indexes list on
/// channel `channel` (or on every channel with `None`). A message index record is the channel
/// (2 bytes), the entries' byte length (4) and 16 bytes per entry.
fn chunks_and_counts(bytes: &[u8], channel: Option<u16>) -> Vec<(Rec, u64)> {
    let mut out: Vec<(Rec, u64)> = vec![];
    for r in records(bytes) {
        match r.opcode {
            CHUNK => out.push((r, 0)),
            MESSAGE_INDEX => {
                let body = &bytes[r.at + 9..];
                let ch = u16::from_le_bytes([body[0], body[1]]);
                if channel.is_none_or(|c| c == ch) {
                    out.last_mut().unwrap().1 += (r.len as u64 - 6) / 16;
                }
            }
            DATA_END => break,
            _ => {}
        }
    }
    out
}

/// A controller log of ident-chirp's first case, made once for all the tests here.
fn real_log() -> &'static Path {
    static LOG: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &LOG.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("runs");
        hil_ok(&[
            "run",
            "ident-chirp",
            "--bus",
            &test_bus("damaged"),
            "--out",
            out.to_str().unwrap(),
        ]);
        let mut logs = vec![];
        let mut stack = vec![out];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else if p.file_name().is_some_and(|n| n == "controller.mcap") {
                    logs.push(p);
                }
            }
        }
        logs.sort();
        let log = logs.first().expect("a controller log").clone();
        (dir, log)
    })
    .1
}

/// The cycle channel's ID in the whole log.
fn cycle_channel(path: &Path) -> u16 {
    let log = read_log(path).unwrap();
    log.summary.channel_ids(RECORD_TOPIC)[0]
}

/// A copy of the real log in `dir` with 64 bytes flipped in the middle of chunk 3's
/// compressed data; the copy, chunk 3's offset, the number of chunks.
fn damaged_copy(dir: &Path) -> (PathBuf, usize, usize) {
    let mut bytes = std::fs::read(real_log()).unwrap();
    let chunks = chunks_and_counts(&bytes, None);
    assert!(chunks.len() >= 4, "{} chunks", chunks.len());
    let third = chunks[2].0;
    // Chunk header: two times, sizes and CRC (28 bytes), the compression name, the
    // compressed size (8): then the data.
    let name_len = u32::from_le_bytes(
        bytes[third.at + 9 + 28..third.at + 9 + 32]
            .try_into()
            .unwrap(),
    ) as usize;
    let data_at = third.at + 9 + 32 + name_len + 8;
    let mid = (data_at + third.at + 9 + third.len) / 2;
    assert!(mid - 32 > data_at);
    for b in &mut bytes[mid - 32..mid + 32] {
        *b ^= 0xff;
    }
    let path = dir.join("damaged.mcap");
    std::fs::write(&path, &bytes).unwrap();
    (path, third.at, chunks.len())
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The cycles a report says it analysed (`..., N cycles, ...`).
fn cycles_reported(stdout: &str) -> u64 {
    let line = stdout.lines().next().unwrap_or("");
    let before = line.split(" cycles").next().unwrap();
    before
        .rsplit(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no cycle count in {line:?}"))
}

#[test]
fn report_refuses_a_log_damaged_inside_chunk_3_naming_the_chunk_and_its_offset() {
    let dir = tempfile::tempdir().unwrap();
    let (bad, at, n) = damaged_copy(dir.path());
    let out = hil(&["report", bad.to_str().unwrap()]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(
        err.contains(&format!("chunk 3 of {n} at byte {at}")) && err.contains("--recover"),
        "{err}"
    );
    assert!(!err.contains("footer"), "not a killed writer: {err}");
    assert!(out.stdout.is_empty(), "nothing reported");
}

#[test]
fn report_with_recover_skips_the_damaged_chunk_with_a_note_and_analyses_the_rest() {
    let dir = tempfile::tempdir().unwrap();
    let (bad, at, n) = damaged_copy(dir.path());
    let whole = std::fs::read(real_log()).unwrap();
    let per_chunk = chunks_and_counts(&whole, Some(cycle_channel(real_log())));
    let all: u64 = per_chunk.iter().map(|c| c.1).sum();
    let in_third = per_chunk[2].1;
    assert!(in_third > 0);
    let messages_in_third = chunks_and_counts(&whole, None)[2].1;

    let out = hil(&["report", bad.to_str().unwrap(), "--recover"]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains(&format!(
            "skipped chunk 3 of {n} at byte {at}: CRC mismatch"
        )) || err.contains(&format!("skipped chunk 3 of {n} at byte {at}: its zstd")),
        "{err}"
    );
    assert!(
        err.contains(&format!("it held {messages_in_third} messages, log time ")),
        "{err}"
    );
    assert!(!err.contains("no footer"), "{err}");
    assert_eq!(cycles_reported(&text(&out.stdout)), all - in_third);
    // The whole log, for comparison, reports every cycle.
    let out = hil_ok(&["report", real_log().to_str().unwrap()]);
    assert_eq!(cycles_reported(&text(&out.stdout)), all);
}

#[test]
fn a_log_cut_short_is_read_to_its_last_whole_chunk_with_a_note_and_exit_0() {
    let dir = tempfile::tempdir().unwrap();
    let whole = std::fs::read(real_log()).unwrap();
    let cycles = chunks_and_counts(&whole, Some(cycle_channel(real_log())));
    let messages = chunks_and_counts(&whole, None);
    let fourth = cycles[3].0;
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &whole[..fourth.at + fourth.len / 2]).unwrap();
    let out = hil(&["report", cut.to_str().unwrap()]);
    let err = text(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    let recovered: u64 = messages[..3].iter().map(|c| c.1).sum();
    assert!(
        err.contains(&format!(
            "has no footer (its writer was killed?): recovered {recovered} messages, log time 0.000 to "
        )),
        "{err}"
    );
    assert!(err.contains(&format!("from byte {}", fourth.at)), "{err}");
    let expected: u64 = cycles[..3].iter().map(|c| c.1).sum();
    assert_eq!(cycles_reported(&text(&out.stdout)), expected);
}

#[test]
fn export_compare_plot_resim_and_play_refuse_damage_and_take_recover() {
    let dir = tempfile::tempdir().unwrap();
    let (bad, _, _) = damaged_copy(dir.path());
    let bad = bad.to_str().unwrap();
    let csv = dir.path().join("c.csv");
    let csv = csv.to_str().unwrap();
    let plots = dir.path().join("plots");
    let plots = plots.to_str().unwrap();
    let bus = test_bus("damaged-play");
    let commands: Vec<Vec<&str>> = vec![
        vec!["export", bad, "--csv", csv],
        vec!["compare", bad],
        vec!["resim", bad],
        vec!["play", bad, "--bus", &bus, "--speed", "1000"],
        vec!["plot", bad, "-o", plots],
    ];
    for args in commands {
        let out = hil(&args);
        let err = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("chunk 3 of"), "{args:?}: {err}");
        let mut recovering = args.clone();
        recovering.push("--recover");
        let out = hil(&recovering);
        let err = text(&out.stderr);
        // resim may find the commands diverge where frames were skipped (exit 1): it does
        // not refuse the log.
        assert_ne!(out.status.code(), Some(2), "{recovering:?}: {err}");
        assert!(err.contains("skipped chunk 3 of"), "{recovering:?}: {err}");
    }
}
