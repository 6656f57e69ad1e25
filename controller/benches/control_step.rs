//! One control step, the kinematics and the observer: the controller's per-cycle costs.

use controller::core::CycleOutput;
use controller::daq::{DaqProfile, DaqStatus, NativeProfile};
use controller::estimator::{Estimator, EstimatorConfig};
use controller::kinematics::{fk, ik, jacobian, Geometry, INCH};
use controller::laws::{Gains, JointLaw, LawInput, LawKind};
use controller::trajectory::{joint_reference, Trajectory};
use controller::{ControllerConfig, ControllerCore};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let g = Geometry::PAPER;
    c.bench_function("ik", |b| {
        b.iter(|| ik(&g, black_box([5.2 * INCH, 4.7 * INCH])))
    });
    let theta = ik(&g, [5.2 * INCH, 4.7 * INCH]).unwrap();
    c.bench_function("fk", |b| b.iter(|| fk(&g, black_box(theta))));
    c.bench_function("jacobian", |b| b.iter(|| jacobian(&g, black_box(theta))));
    c.bench_function("joint reference (jets through the IK)", |b| {
        b.iter(|| joint_reference(&g, &Trajectory::PaperCase2, black_box(1.234)))
    });
    for law in [
        LawKind::SMC,
        LawKind::HSF_SMC,
        LawKind::POWER_RATE,
        LawKind::PID,
    ] {
        let mut l = JointLaw::new(law, Gains::TABLE1, 10.0);
        let input = LawInput {
            e: 0.01,
            e_dot: -0.2,
            theta_ddot_d: 1.0,
            omega_hat: 0.5,
            dt: 1e-3,
        };
        c.bench_function(&format!("law step, {}", law.name()), |b| {
            b.iter(|| l.step(black_box(&input)))
        });
    }
    let mut obs = Estimator::new(EstimatorConfig::default(), 1.53, 0.0254, 1e-3, 0.0);
    c.bench_function("observer update", |b| {
        b.iter(|| obs.update(black_box(0.1), black_box(0.5)))
    });
    let mut core = ControllerCore::new(ControllerConfig::default()).unwrap();
    let counts = [10, -20];
    // A live DAQ, as in a run: without its heartbeat the supervisor would stop every cycle
    // (and the figure would be the cost of formatting the stop's message).
    let alive = DaqStatus {
        operational: true,
        latched_fault: None,
        at_stop: [false; 2],
    };
    let profile = NativeProfile::new();
    let mut k = 0u64;
    // As the loop runs it: one output reused, so the record's arrays are not reallocated.
    let mut out = CycleOutput::default();
    c.bench_function(
        "control cycle (core step: estimators, reference, laws, supervisor)",
        |b| {
            b.iter(|| {
                k += 1;
                let cycle = k % 10_000;
                core.on_daq_status(cycle as f64 * 1e-3, &alive);
                core.step_into(
                    black_box(cycle),
                    Some(counts),
                    |v| profile.quantise(v),
                    &mut out,
                );
                assert!(out.stop.is_none(), "{:?}", out.stop);
            })
        },
    );
}

criterion_group!(control, benches);
criterion_main!(control);
