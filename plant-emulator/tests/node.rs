//! The emulator as a protocol node: SYNC and feedback, the watchdog, the e-stop, rejected
//! frames, lock-step determinism and disturbance timing. Driven with frames and time as values.

use plant_emulator::config::{EmulatorConfig, Mode, ScheduledDisturbance};
use plant_emulator::disturbance::Disturbance;
use plant_emulator::EmulatorNode;
use protocol::messages::{EStop, EStopReason};
use protocol::{decode, CanFrame, Message, NodeState};

use testkit::stand_in::Ctl;

fn feedback_counts(frames: &[CanFrame]) -> Option<[i16; 2]> {
    frames.iter().find_map(|f| match decode(f).ok()?.message {
        Message::Feedback(fb) => Some(fb.counts),
        _ => None,
    })
}

fn lockstep() -> EmulatorNode {
    let mut n = EmulatorNode::new(EmulatorConfig::default()).unwrap();
    n.startup();
    n
}

#[test]
fn each_sync_gets_one_feedback_echoing_it() {
    let mut n = lockstep();
    let mut c = Ctl::default();
    for k in 0..300u16 {
        let out = n.on_frame(&c.sync(k), 0);
        let fbs: Vec<_> = out
            .iter()
            .filter_map(|f| match decode(f).unwrap().message {
                Message::Feedback(fb) => Some(fb),
                _ => None,
            })
            .collect();
        assert_eq!(fbs.len(), 1);
        assert_eq!(fbs[0].sync_echo, k as u8);
    }
    // Lock-step: 299 periods of 1 ms after the first SYNC.
    assert_eq!(n.now_ns(), 299_000_000);
}

#[test]
fn commands_move_the_shafts_the_right_way_only_when_enabled() {
    let mut n = lockstep();
    let mut c = Ctl::default();
    n.on_frame(&c.sync(0), 0);
    n.on_frame(&c.command([1.0, -1.0]), 0);
    n.on_frame(&c.sync(1), 0);
    assert_eq!(
        n.axes()[0].theta,
        0.0,
        "not enabled yet: the command is ignored"
    );
    n.on_frame(&c.enable(), 0);
    assert_eq!(n.state(), NodeState::Operational);
    let mut counts = [0, 0];
    for k in 2..200u16 {
        n.on_frame(&c.command([1.0, -1.0]), 0);
        counts = feedback_counts(&n.on_frame(&c.sync(k), 0)).unwrap();
    }
    assert!(counts[0] > 0 && counts[1] < 0, "{counts:?}");
}

#[test]
fn the_watchdog_trips_within_one_period_of_its_timeout_and_latches() {
    let mut n = lockstep();
    let mut c = Ctl::default();
    n.on_frame(&c.sync(0), 0);
    n.on_frame(&c.enable(), 0);
    for k in 1..=10u16 {
        n.on_frame(&c.command([0.5, 0.5]), 0);
        n.on_frame(&c.sync(k), 0);
    }
    // The last command arrived right after SYNC 9, at t = 9 ms. SYNCs go on without commands.
    let mut tripped_at = None;
    for k in 11..=60u16 {
        n.on_frame(&c.sync(k), 0);
        if tripped_at.is_none() && n.state() == NodeState::Fault {
            tripped_at = Some(k);
        }
    }
    let events = n.drain_events();
    let trip = events
        .iter()
        .find(|e| e.kind == "watchdog_tripped")
        .expect("watchdog event");
    // 20 ms after the last command, to the sub-step, seen at the SYNC of that instant.
    assert_eq!(trip.time_ns, 29_000_000);
    assert!(tripped_at.is_some_and(|k| k == 29), "{tripped_at:?}");
    let truth = n.drain_truth();
    let after: Vec<_> = truth.iter().filter(|t| t.time_s > 0.0290001).collect();
    assert!(after
        .iter()
        .all(|t| !t.output_enabled && t.applied_v == [0.0, 0.0] && t.watchdog_tripped));
    // Latched: fresh commands change nothing until an explicit enable.
    n.on_frame(&c.command([5.0, 5.0]), 0);
    n.on_frame(&c.sync(61), 0);
    assert_eq!(n.state(), NodeState::Fault);
    assert!(!n.output_enabled());
    n.on_frame(&c.enable(), 0);
    n.on_frame(&c.command([5.0, 5.0]), 0);
    assert!(n.output_enabled());
}

#[test]
fn an_estop_latches_zero_volts_until_enabled() {
    let mut n = lockstep();
    let mut c = Ctl::default();
    n.on_frame(&c.sync(0), 0);
    n.on_frame(&c.enable(), 0);
    n.on_frame(&c.command([2.0, 2.0]), 0);
    assert!(n.output_enabled());
    n.on_frame(
        &c.frame(Message::EStop(EStop {
            source: 1,
            reason: EStopReason::Operator,
        })),
        0,
    );
    assert!(!n.output_enabled());
    assert_eq!(n.state(), NodeState::Fault);
    let speed_before = n.axes()[0].omega;
    for k in 1..100u16 {
        n.on_frame(&c.command([2.0, 2.0]), 0);
        n.on_frame(&c.sync(k), 0);
    }
    assert!(!n.output_enabled());
    assert!(
        n.axes()[0].omega < speed_before.max(1e-9),
        "the shaft coasts down at 0 V"
    );
    assert!(n.drain_events().iter().any(|e| e.kind == "estop_latched"));
}

#[test]
fn rejected_frames_do_nothing_and_are_counted_by_reason() {
    let mut n = lockstep();
    let mut c = Ctl::default();
    n.on_frame(&c.sync(0), 0);
    n.on_frame(&c.enable(), 0);
    let mut bad = c.command([9.0, 9.0]);
    bad.data_mut()[3] ^= 0x10;
    n.on_frame(&bad, 0);
    n.on_frame(&CanFrame::new(0x100, &[0; 3]).unwrap(), 0);
    n.on_frame(&CanFrame::new(0x555, &[1, 2]).unwrap(), 0);
    let good = c.command([0.0, 0.0]);
    n.on_frame(&good, 0);
    n.on_frame(&good, 0); // a duplicate
    let fresh_replay = c.command([9.0, 9.0]);
    n.on_frame(&fresh_replay, 0); // a second command in the same cycle
    for k in 1..50u16 {
        n.on_frame(&c.sync(k), 0);
    }
    assert_eq!(n.axes()[0].theta, 0.0, "no rejected frame moved anything");
    let r = n.rejected();
    assert_eq!(r.get("bad_crc"), Some(&1));
    assert_eq!(r.get("wrong_length"), Some(&1));
    assert_eq!(r.get("unknown_id"), Some(&1));
    assert_eq!(r.get("repeated_counter"), Some(&1));
    assert_eq!(r.get("extra_command"), Some(&1));
}

fn scripted_run(seed: u64) -> Vec<CanFrame> {
    let mut cfg = EmulatorConfig {
        profile: "realistic".into(),
        ..Default::default()
    };
    cfg.faults.seed = seed;
    cfg.faults.drop_probability = 0.05;
    cfg.faults.corrupt_probability = 0.05;
    let mut n = EmulatorNode::new(cfg).unwrap();
    let mut c = Ctl::default();
    let mut out = n.startup();
    out.extend(n.on_frame(&c.sync(0), 0));
    out.extend(n.on_frame(&c.enable(), 0));
    for k in 1..2000u16 {
        let v = (f64::from(k) * 0.01).sin() * 3.0;
        out.extend(n.on_frame(&c.command([v, -v]), 0));
        out.extend(n.on_frame(&c.sync(k), 0));
    }
    out
}

#[test]
fn lockstep_runs_are_bit_identical() {
    let a = scripted_run(42);
    assert_eq!(a, scripted_run(42));
    assert_ne!(a, scripted_run(43), "the seed matters");
}

#[test]
fn the_case3_impulse_acts_on_exactly_its_interval() {
    let cfg = EmulatorConfig {
        disturbances: vec![ScheduledDisturbance {
            axis: None,
            disturbance: Disturbance::PAPER_CASE3,
        }],
        ..Default::default()
    };
    let mut n = EmulatorNode::new(cfg).unwrap();
    n.startup();
    let mut c = Ctl::default();
    n.on_frame(&c.sync(0), 0);
    n.on_frame(&c.enable(), 0);
    for k in 1..=4200u16 {
        n.on_frame(&c.command([0.0, 0.0]), 0);
        n.on_frame(&c.sync(k), 0);
    }
    let truth = n.drain_truth();
    // The sample at SYNC k shows the disturbance of the last sub-step before it, at
    // t = k ms − 0.1 ms: non-zero exactly for 4.0 s < t_k ≤ 4.1 s.
    for t in &truth {
        let on = t.time_s > 4.0 + 1e-9 && t.time_s < 4.1 + 1e-9;
        let expect = if on { 0.2 } else { 0.0 };
        assert_eq!(t.disturbance_v, vec![expect, expect], "t = {}", t.time_s);
    }
    // At 0 V otherwise, the pulse alone moves the shafts, both the same way.
    let last = truth.last().unwrap();
    assert!(last.theta_rad[0] > std::f64::consts::FRAC_PI_2);
    assert!(last.omega_rad_s[0] > 0.0 || last.theta_rad[0] > std::f64::consts::FRAC_PI_2);
}

#[test]
fn realtime_mode_integrates_to_the_time_it_is_given() {
    let cfg = EmulatorConfig {
        mode: Mode::Realtime,
        ..Default::default()
    };
    let mut n = EmulatorNode::new(cfg).unwrap();
    n.startup();
    let mut c = Ctl::default();
    n.on_frame(&c.enable(), 1_000_000);
    n.on_frame(&c.command([1.0, 1.0]), 1_000_000);
    n.on_tick(12_345_678);
    assert_eq!(n.now_ns(), 12_345_678);
    // 11.345678 ms at 1 V from rest (the last sub-step a partial one), against the continuous
    // solution.
    let t = 0.011345678;
    let exact = 1.53 * (t - 0.0254 * (1.0 - (-t / 0.0254f64).exp()));
    assert!(
        (n.axes()[0].theta - exact).abs() < 1e-9,
        "{} vs {exact}",
        n.axes()[0].theta
    );
}

#[test]
fn the_flag_but_keep_driving_fault_reports_a_trip_and_keeps_the_voltage_on() {
    let mut cfg = EmulatorConfig::default();
    cfg.faults.flag_but_keep_driving = true;
    let mut n = EmulatorNode::new(cfg).unwrap();
    n.startup();
    let mut c = Ctl::default();
    n.on_frame(&c.sync(0), 0);
    n.on_frame(&c.enable(), 0);
    for k in 1..=10u16 {
        n.on_frame(&c.command([1.0, 1.0]), 0);
        n.on_frame(&c.sync(k), 0);
    }
    // Silence: the 20 ms watchdog is due at 29 ms.
    let mut last = vec![];
    for k in 11..=60u16 {
        last = n.on_frame(&c.sync(k), 0);
    }
    assert_eq!(n.state(), NodeState::Fault);
    assert!(!n.output_enabled());
    let fb = testkit::stand_in::feedbacks(&last);
    assert!(fb[0].status.output_disabled, "the flag says off");
    let truth = n.drain_truth();
    let after: Vec<_> = truth.iter().filter(|t| t.time_s > 0.0290001).collect();
    assert!(!after.is_empty());
    // Nominal amplifier: gain 1, no saturation at 1 V.
    assert!(after
        .iter()
        .all(|t| t.watchdog_tripped && !t.output_enabled && t.applied_v == [1.0, 1.0]));
    assert!(
        after.last().unwrap().omega_rad_s[0] > after[0].omega_rad_s[0],
        "the shaft keeps speeding up towards Km·1 V"
    );
    // An e-stop the same: flagged, still driving.
    n.on_frame(&c.enable(), 0);
    n.on_frame(&c.command([1.0, 1.0]), 0);
    n.on_frame(
        &c.frame(Message::EStop(EStop {
            source: 1,
            reason: EStopReason::Operator,
        })),
        0,
    );
    n.on_frame(&c.sync(61), 0);
    let t = n.drain_truth();
    let t = t.last().unwrap();
    assert!(t.estop_latched && !t.output_enabled);
    assert_eq!(t.applied_v, vec![1.0, 1.0]);
}
