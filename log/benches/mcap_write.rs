//! MCAP write per frame: what the recorder costs a loop on every frame sent or received (the
//! message is queued), and what writing it out costs the flusher (queue, compression, file).

use criterion::{criterion_group, criterion_main, Criterion};
use hil_log::{CanFrameRecord, LogWriter};
use std::hint::black_box;

fn record(t: u64) -> CanFrameRecord {
    CanFrameRecord {
        timestamp_ns: t,
        id: 0x180,
        data: vec![0x80, 0x0A, 0x2A, 0xE8, 0x03, 0x00, 0xF8],
        transmitted: false,
    }
}

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let mut log = LogWriter::create(&dir.path().join("bench.mcap"), "bench", "{}").unwrap();
    let ch = log.channel::<CanFrameRecord>("/can/bench").unwrap();
    let mut t = 0u64;
    c.bench_function("mcap write per frame, in the loop (queued)", |b| {
        b.iter(|| {
            t += 1000;
            log.write(ch, t, black_box(&record(t))).unwrap()
        })
    });
    log.finish().unwrap();

    let mut log =
        LogWriter::create_manual(&dir.path().join("bench-out.mcap"), "bench", "{}").unwrap();
    let ch = log.channel::<CanFrameRecord>("/can/bench").unwrap();
    c.bench_function(
        "mcap write per frame, written out (queued, compressed, a chunk per 1000)",
        |b| {
            b.iter(|| {
                t += 1000;
                log.write(ch, t, black_box(&record(t))).unwrap();
                if t.is_multiple_of(1_000_000) {
                    log.flush().unwrap();
                }
            })
        },
    );
    log.finish().unwrap();
}

criterion_group!(mcap_write, benches);
criterion_main!(mcap_write);
