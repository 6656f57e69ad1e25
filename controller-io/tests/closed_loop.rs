//! The controller against the plant emulator's library, in one process over the in-process
//! bus, lock-step: the paper's cases with every law. Expectations come from the model notes
//! and the paper, never from this program's output.

use bus::inproc::InProcHub;
use bus::log::read_log;
use controller::config::ControllerConfig;
use controller::laws::LawKind;
use controller::metrics::{joint_convergence_time, max_abs, rms, total_variation_per_s};
use controller::record::{CycleRecord, RECORD_TOPIC};
use controller::trajectory::Trajectory;
use controller_io::run::{run, RunOptions};
use plant_emulator::config::{EmulatorConfig, ScheduledDisturbance};
use plant_emulator::disturbance::Disturbance;

#[derive(Debug)]
pub struct Outcome {
    pub records: Vec<CycleRecord>,
    pub summary: controller_io::run::RunSummary,
}

pub fn closed_loop(cfg: ControllerConfig, plant: EmulatorConfig) -> Outcome {
    let hub = InProcHub::new();
    let daq_bus = Box::new(hub.endpoint("daq"));
    let ctl_bus = Box::new(hub.endpoint("controller"));
    let plant_thread = plant_emulator_io::run::EmulatorThread::spawn(plant, None, daq_bus);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("controller.mcap");
    let summary = run(
        RunOptions {
            config: cfg,
            log: Some(path.clone()),
        },
        ctl_bus,
    )
    .expect("run completes");
    plant_thread.stop().unwrap();
    let log = read_log(&path).unwrap();
    let records = log
        .decode::<CycleRecord>(RECORD_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, r)| r)
        .collect();
    Outcome { records, summary }
}

fn case(n: u8) -> (Trajectory, Vec<ScheduledDisturbance>) {
    match n {
        1 => (Trajectory::PaperCase1, vec![]),
        2 => (Trajectory::PaperCase2, vec![]),
        _ => (
            Trajectory::PaperCase2,
            vec![ScheduledDisturbance {
                axis: None,
                disturbance: Disturbance::PAPER_CASE3,
            }],
        ),
    }
}

fn run_case(n: u8, law: LawKind) -> Outcome {
    let (trajectory, disturbances) = case(n);
    let cfg = ControllerConfig {
        law,
        trajectory,
        scenario: format!("case{n}"),
        ..Default::default()
    };
    closed_loop(
        cfg,
        EmulatorConfig {
            disturbances,
            ..Default::default()
        },
    )
}

fn joint(records: &[CycleRecord], j: usize, f: impl Fn(&CycleRecord) -> &Vec<f64>) -> Vec<f64> {
    records.iter().map(|r| f(r)[j]).collect()
}

#[test]
fn every_law_stays_stable_and_bounded_in_every_case() {
    for n in 1..=3 {
        for &law in LawKind::ALL {
            let o = run_case(n, law);
            assert_eq!(o.summary.cycles, 10_000, "case {n} {law:?}");
            assert_eq!(o.summary.feedback_missing, 0);
            for j in 0..2 {
                let e = joint(&o.records, j, |r| &r.e);
                let u = joint(&o.records, j, |r| &r.u);
                let late: Vec<f64> = e[5000..].to_vec();
                // Bounded: |u| never beyond the limit; stable: the last 5 s track within 0.05 rad.
                assert!(
                    max_abs(&u) <= 10.0 + 1e-9,
                    "case {n} {law:?} joint {}",
                    j + 1
                );
                assert!(
                    max_abs(&late) < 0.05,
                    "case {n} {law:?} joint {}: late max error {}",
                    j + 1,
                    max_abs(&late)
                );
                println!(
                    "case {n} {:>18} joint {}: RMS e {:.5} rad, late RMS {:.5}, TV(u) {:.1} V/s",
                    law.label(),
                    j + 1,
                    rms(&e),
                    rms(&late),
                    total_variation_per_s(&u, 10.0)
                );
            }
        }
    }
}

#[test]
fn hsf_smc_converges_faster_and_chatters_less_than_smc() {
    for n in [1, 2] {
        let hsf = run_case(n, LawKind::HSF_SMC);
        let smc = run_case(n, LawKind::SMC);
        let t: Vec<f64> = hsf.records.iter().map(|r| r.t_s).collect();
        // Joint 2 (the servo at B) carries the large initial error in this convention.
        let conv = |o: &Outcome| {
            joint_convergence_time(&t, &joint(&o.records, 1, |r| &r.e)).unwrap_or(f64::INFINITY)
        };
        let tv = |o: &Outcome| {
            (0..2)
                .map(|j| total_variation_per_s(&joint(&o.records, j, |r| &r.u), 10.0))
                .sum::<f64>()
        };
        println!("case {n}: convergence HSF-SMC {:.3} s, SMC {:.3} s; TV(u) HSF-SMC {:.1}, SMC {:.1} V/s", conv(&hsf), conv(&smc), tv(&hsf), tv(&smc));
        assert!(
            conv(&hsf) < conv(&smc),
            "case {n}: HSF-SMC {} s vs SMC {} s",
            conv(&hsf),
            conv(&smc)
        );
        assert!(
            tv(&hsf) < tv(&smc),
            "case {n}: TV(u) HSF-SMC {} vs SMC {}",
            tv(&hsf),
            tv(&smc)
        );
    }
}

#[test]
fn the_case3_pulse_shows_in_the_errors_at_four_seconds() {
    let with = run_case(3, LawKind::HSF_SMC);
    let without = run_case(2, LawKind::HSF_SMC);
    // Before 4.0 s the two runs are the same run; from the pulse on they differ.
    let diff = |k: usize, j: usize| (with.records[k].e[j] - without.records[k].e[j]).abs();
    for k in 0..4000 {
        assert_eq!(
            diff(k, 0) + diff(k, 1),
            0.0,
            "cycle {k} differs before the pulse"
        );
    }
    let during: f64 = (4001..=4150)
        .map(|k| diff(k, 0).max(diff(k, 1)))
        .fold(0.0, f64::max);
    // The pulse (0.2 V for 0.1 s) moves a free shaft by Km·0.2·(0.1 − Tm(1 − e^(−0.1/Tm)))
    // = 0.0233 rad; the loop rejects most of it, but far more than a count (1.5e-3) shows.
    println!("largest error difference during and just after the pulse: {during:.5} rad");
    assert!(during > 1.5e-3, "{during}");
}
