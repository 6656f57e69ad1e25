//! One plant sub-step per axis: the emulator's inner loop.

use criterion::{criterion_group, criterion_main, Criterion};
use plant_emulator::servo::{Axis, AxisParams};
use std::hint::black_box;

fn substep(c: &mut Criterion) {
    let mut nominal = Axis::new(AxisParams::NOMINAL, 1e-4);
    c.bench_function("plant substep, nominal axis", |b| {
        b.iter(|| nominal.substep(black_box(1.0), black_box(0.0)))
    });
    let realistic = AxisParams {
        km: 1.75,
        tm: 0.046,
        coulomb_v: 0.2,
        ..AxisParams::NOMINAL
    };
    let mut friction = Axis::new(realistic, 1e-4);
    let mut k = 0u32;
    c.bench_function("plant substep, axis with friction", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            friction.substep(black_box(if k % 2000 < 1000 { 1.0 } else { -1.0 }), 0.0)
        })
    });
}

criterion_group!(benches, substep);
criterion_main!(benches);
