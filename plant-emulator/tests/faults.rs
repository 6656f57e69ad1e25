//! The encoder and delay faults change what goes out exactly as configured: each faulted run
//! is compared with the same run unfaulted (lock-step runs are deterministic).

use plant_emulator::config::{EmulatorConfig, Mode};
use plant_emulator::faults::FaultConfig;
use plant_emulator::EmulatorNode;

use testkit::stand_in::{feedbacks, Ctl};

const CYCLES: u16 = 300;

/// The counts of every feedback of a lock-step run driving both axes (opposite ways) from
/// cycle 1 on, indexed by SYNC cycle.
fn counts_of_driven_run(faults: FaultConfig) -> Vec<[i16; 2]> {
    let mut n = EmulatorNode::new(EmulatorConfig {
        faults,
        ..Default::default()
    })
    .unwrap();
    n.startup();
    let mut c = Ctl::default();
    let mut counts = vec![];
    for k in 0..CYCLES {
        let fb = feedbacks(&n.on_frame(&c.sync(k), 0));
        assert_eq!(fb.len(), 1, "one feedback per SYNC");
        counts.push(fb[0].counts);
        if k == 0 {
            n.on_frame(&c.enable(), 0);
        }
        n.on_frame(&c.command([2.0, -1.5]), 0);
    }
    counts
}

#[test]
fn a_stuck_encoder_repeats_its_count_from_the_given_cycle_on() {
    let clean = counts_of_driven_run(FaultConfig::default());
    let from = 50;
    let stuck = counts_of_driven_run(FaultConfig {
        stuck_encoder: Some((0, from)),
        ..Default::default()
    });
    let from = from as usize;
    assert_ne!(
        clean[CYCLES as usize - 1][0],
        clean[from][0],
        "the shaft moves on after the fault's cycle, or the test shows nothing"
    );
    for k in 0..CYCLES as usize {
        let expected = if k < from {
            clean[k][0]
        } else {
            clean[from][0]
        };
        assert_eq!(stuck[k][0], expected, "axis 1, cycle {k}");
        assert_eq!(stuck[k][1], clean[k][1], "axis 2 is not faulted, cycle {k}");
    }
}

#[test]
fn a_jumping_encoder_is_offset_by_the_given_counts_from_the_given_cycle_on() {
    let clean = counts_of_driven_run(FaultConfig::default());
    let (at, jump) = (80, 500);
    let jumped = counts_of_driven_run(FaultConfig {
        jump_encoder: Some((1, at, jump)),
        ..Default::default()
    });
    for k in 0..CYCLES as usize {
        let offset = if k < at as usize { 0 } else { jump };
        assert_eq!(
            i32::from(jumped[k][1]),
            i32::from(clean[k][1]) + offset,
            "axis 2, cycle {k}"
        );
        assert_eq!(
            jumped[k][0], clean[k][0],
            "axis 1 is not faulted, cycle {k}"
        );
    }
}

fn delaying_every_feedback_by(delay_ms: f64, mode: Mode) -> EmulatorNode {
    let mut n = EmulatorNode::new(EmulatorConfig {
        mode,
        faults: FaultConfig {
            delay_probability: 1.0,
            delay_ms,
            ..Default::default()
        },
        ..Default::default()
    })
    .unwrap();
    n.startup();
    n
}

#[test]
fn a_delayed_feedback_goes_out_delay_ms_of_node_time_later() {
    let mut n = delaying_every_feedback_by(3.0, Mode::Realtime);
    let mut c = Ctl::default();
    let sync_at = 10_000_000;
    let due = sync_at + 3_000_000;
    assert!(feedbacks(&n.on_frame(&c.sync(7), sync_at)).is_empty());
    assert_eq!(
        n.next_deadline_ns(),
        due,
        "the I/O loop wakes when it is due"
    );
    assert!(feedbacks(&n.on_tick(due - 1)).is_empty(), "not before");
    let released = feedbacks(&n.on_tick(due));
    assert_eq!(released.len(), 1);
    assert_eq!(released[0].sync_echo, 7);
    assert!(
        feedbacks(&n.on_tick(due + 5_000_000)).is_empty(),
        "sent once"
    );
}

#[test]
fn in_lock_step_a_delayed_feedback_goes_out_with_the_sync_that_reaches_its_time() {
    // 3 ms at 1 ms per SYNC: the answer to SYNC k goes out with SYNC k + 3.
    let mut n = delaying_every_feedback_by(3.0, Mode::Lockstep);
    let mut c = Ctl::default();
    for k in 0..20u16 {
        let echoes: Vec<u8> = feedbacks(&n.on_frame(&c.sync(k), 0))
            .iter()
            .map(|f| f.sync_echo)
            .collect();
        let expected: Vec<u8> = k.checked_sub(3).map(|e| e as u8).into_iter().collect();
        assert_eq!(echoes, expected, "SYNC {k}");
    }
}
