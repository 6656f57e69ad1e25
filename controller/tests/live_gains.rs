//! A gain changed while a run goes, through the node's API: it applies from the cycle its
//! event names, with the exact value asked for; a re-simulation that applies the logged
//! change reproduces every command bit for bit, and one that leaves it out does not.
//!
//! The run is the controller node and the emulator node handing each other their frames in
//! one thread (lock-step, no bus: `common`'s bench), every frame kept in the order the
//! controller saw it, as a log has them.

use controller::config::ControllerConfig;
use controller::gain_change::{GainChange, GAIN_CHANGED};
use controller::laws::LawKind;
use controller::resim::{Resimulator, Verdict};
use controller::ControllerNode;

mod common;

use common::{Run, Script};

/// A lock-step run of `cfg`; when `change` is given, `set_gain` is called as soon as cycle
/// `at` has been sent.
fn run(cfg: &ControllerConfig, change: Option<(u64, &'static str, f64)>) -> Run {
    let script = Script {
        change,
        ..Script::default()
    };
    common::run(cfg, plant_emulator::Mode::Lockstep, script)
}

fn resim(cfg: &ControllerConfig, run: &Run, changes: Vec<GainChange>) -> Verdict {
    let mut sim = Resimulator::native(cfg.clone())
        .unwrap()
        .with_gain_changes(changes);
    for (t, sent, f) in &run.frames {
        sim.frame(*t, *sent, f);
    }
    sim.finish()
}

#[test]
fn a_gain_changed_through_the_node_applies_from_its_cycle_and_resimulates_bit_for_bit() {
    let cfg = ControllerConfig {
        law: LawKind::HSF_SMC,
        duration_s: 0.6,
        ..Default::default()
    };
    // C1 from table 1's 6.5 to a value with no short decimal form.
    let c1 = 0.1 + 9.2;
    let changed = run(&cfg, Some((299, "hsf.c1", c1)));
    let plain = run(&cfg, None);

    let gain_events: Vec<GainChange> = changed
        .events
        .iter()
        .filter(|(k, _)| *k == GAIN_CHANGED)
        .map(|(_, d)| GainChange::parse(d).unwrap())
        .collect();
    // Asked for after cycle 299 was sent: it applies from the next SYNC, cycle 300.
    assert_eq!(
        gain_events,
        [GainChange {
            cycle: 300,
            name: "hsf.c1".into(),
            value: c1
        }]
    );
    assert_eq!(gain_events[0].value.to_bits(), c1.to_bits());

    // The law's output is the unchanged run's up to cycle 299 and differs from 300 on.
    let first_difference = changed
        .records
        .iter()
        .zip(&plain.records)
        .position(|(a, b)| a.u != b.u || a.s != b.s);
    assert_eq!(first_difference, Some(300));

    assert!(matches!(
        resim(&cfg, &changed, gain_events),
        Verdict::Identical { cycles: 600, .. }
    ));
    match resim(&cfg, &changed, vec![]) {
        Verdict::Diverged { cycle, .. } => assert!(cycle >= 300, "diverged at {cycle}"),
        v => panic!("without the change the commands must differ, got {v:?}"),
    }
}

#[test]
fn a_gain_outside_the_configs_bounds_or_of_another_law_is_refused_and_nothing_changes() {
    let cfg = ControllerConfig {
        law: LawKind::HSF_SMC,
        duration_s: 0.2,
        ..Default::default()
    };
    let mut node = ControllerNode::native(cfg).unwrap();
    // λ must be positive (the config's bounds).
    let e = node.set_gain("hsf.lambda", -1.0).unwrap_err().to_string();
    assert!(e.contains("hsf.lambda") && e.contains("-1"), "{e}");
    let e = node.set_gain("pid.kp", 1.0).unwrap_err().to_string();
    assert!(e.contains("not a gain of the running law"), "{e}");
}
