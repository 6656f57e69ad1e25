//! MCAP write per frame (the recorder's cost on every frame sent or received).

use bus::log::{CanFrameRecord, LogWriter};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let mut log = LogWriter::create(&dir.path().join("bench.mcap"), "bench", "{}").unwrap();
    let ch = log.channel::<CanFrameRecord>("/can/bench").unwrap();
    let mut t = 0u64;
    c.bench_function("mcap write per frame", |b| {
        b.iter(|| {
            t += 1000;
            let rec = CanFrameRecord {
                timestamp_ns: t,
                id: 0x180,
                data: vec![0x80, 0x0A, 0x2A, 0xE8, 0x03, 0x00, 0xF8],
                transmitted: false,
            };
            log.write(ch, t, black_box(&rec)).unwrap()
        })
    });
    log.finish().unwrap();
}

criterion_group!(mcap_write, benches);
criterion_main!(mcap_write);
