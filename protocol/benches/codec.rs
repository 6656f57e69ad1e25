//! Frame encode and decode, CRC, and the receiver's checks.

use criterion::{criterion_group, criterion_main, Criterion};
use protocol::crc::frame_crc;
use protocol::{decode, encode, Feedback, FeedbackStatus, Message, Receiver, SkipPolicy};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let fb = Message::Feedback(Feedback {
        sync_echo: 42,
        counts: [1000, -2048],
        status: FeedbackStatus::default(),
    });
    c.bench_function("encode feedback", |b| b.iter(|| encode(black_box(&fb), 3)));
    let frame = encode(&fb, 3);
    c.bench_function("decode feedback", |b| b.iter(|| decode(black_box(&frame))));
    c.bench_function("crc-8 over 6 bytes and the ID", |b| {
        b.iter(|| frame_crc(black_box(0x180), black_box(&frame.data()[1..])))
    });
    let frames: Vec<_> = (0..16u8).map(|a| encode(&fb, a)).collect();
    let mut rx = Receiver::new(SkipPolicy::AcceptAndCount);
    let mut i = 0;
    c.bench_function("receiver accept (decode + counter check)", |b| {
        b.iter(|| {
            i = (i + 1) % 16;
            rx.accept(black_box(&frames[i]))
        })
    });
}

criterion_group!(codec, benches);
criterion_main!(codec);
