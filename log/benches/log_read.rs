//! Reading a log back, per message: the parallel scan with a decoder on its workers (what
//! `hil report` does for every frame), on a log of 200 000 frames in 200 chunks.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use hil_log::{scan_log_with, CanFrameRecord, LogError, LogWriter};

const FRAMES: u64 = 200_000;

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("read.mcap");
    let mut log = LogWriter::create_manual(&path, "bench", "{}").unwrap();
    let ch = log.channel::<CanFrameRecord>("/can/bench").unwrap();
    for k in 0..FRAMES {
        let rec = CanFrameRecord {
            timestamp_ns: k * 1000,
            id: 0x180 + (k % 3) as u32,
            data: vec![0x80, 0x0A, 0x2A, 0xE8, 0x03, 0x00, k as u8],
            transmitted: k % 2 == 0,
        };
        log.write(ch, k * 1000, &rec).unwrap();
        if k % 1000 == 999 {
            log.flush().unwrap();
        }
    }
    log.finish().unwrap();
    let mut g = c.benchmark_group("log read");
    g.throughput(Throughput::Elements(FRAMES));
    g.sample_size(20);
    g.bench_function("scan, frames peeked on the workers (per message)", |b| {
        b.iter(|| {
            let mut bytes = 0usize;
            scan_log_with(
                &path,
                |m| CanFrameRecord::peek(m.data).map_or(0, |h| h.len),
                |_, len| {
                    bytes += len;
                    Ok::<(), LogError>(())
                },
            )
            .unwrap();
            assert_eq!(bytes as u64, 7 * FRAMES);
        })
    });
    g.finish();
}

criterion_group!(log_read, benches);
criterion_main!(log_read);
