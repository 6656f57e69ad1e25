//! The emulator's I/O loop over an in-process bus: what only the loop can do.

use bus::inproc::{InProcBus, InProcHub};
use bus::{BusEvent, CanBus};
use plant_emulator::config::{EmulatorConfig, Mode};
use plant_emulator_io::run::{run, EmulatorRunOptions};
use protocol::{decode, Heartbeat, Message, NodeId, NodeState};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use testkit::stand_in::Ctl;

/// The first message from the DAQ that `pick` takes, within `wait` of wall time.
fn first_from_daq<T>(
    bus: &mut InProcBus,
    wait: Duration,
    mut pick: impl FnMut(Message) -> Option<T>,
) -> Option<T> {
    let end = Instant::now() + wait;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        if let Some(BusEvent::Frame(rx)) = bus.recv(Some(left)).unwrap() {
            if let Some(t) = decode(&rx.frame).ok().and_then(|d| pick(d.message)) {
                return Some(t);
            }
        }
    }
    None
}

#[test]
fn a_lock_step_emulator_whose_controller_falls_silent_on_the_wall_clock_trips_to_zero_volts() {
    let hub = InProcHub::new();
    let daq = Box::new(hub.endpoint("daq"));
    let mut bus = hub.endpoint("controller");
    let config = EmulatorConfig {
        mode: Mode::Lockstep,
        // Longer than a shared machine's stalls, so only the silence below trips it.
        peer_silence_ms: 400.0,
        ..Default::default()
    };
    let stop = Arc::new(AtomicBool::new(false));
    let emulator = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            run(
                EmulatorRunOptions {
                    log: None,
                    config,
                    max_wall: Some(Duration::from_secs(60)),
                    stop: Some(stop),
                    cpu: None,
                    daq: Default::default(),
                },
                daq,
            )
        })
    };
    let mut c = Ctl::default();
    let answer = Duration::from_secs(10);
    let feedback_of = |k: u16| {
        move |m: Message| match m {
            Message::Feedback(f) if f.sync_echo == k as u8 => Some(f),
            _ => None,
        }
    };
    let daq_heartbeat = |m: Message| match m {
        Message::Heartbeat(h) if h.node == NodeId::Daq => Some(h),
        _ => None,
    };
    bus.send(&c.sync(0)).unwrap();
    first_from_daq(&mut bus, answer, feedback_of(0)).expect("feedback of SYNC 0");
    bus.send(&c.enable()).unwrap();
    let mut last = None;
    for k in 1..=20u16 {
        bus.send(&c.command([1.0, 1.0])).unwrap();
        bus.send(&c.sync(k)).unwrap();
        last = first_from_daq(&mut bus, answer, feedback_of(k));
    }
    assert_eq!(
        last.map(|f| f.status.output_disabled),
        Some(false),
        "driving before the silence"
    );
    // Silence. Node time stands still in lock-step (20 ms, the last command at 19 ms, the
    // 20 ms command watchdog not due before 39 ms), so only the wall clock can trip it.
    let tripped: Option<Heartbeat> = first_from_daq(&mut bus, answer, |m| {
        daq_heartbeat(m).filter(|h| h.faults.watchdog_tripped)
    });
    let tripped = tripped.expect("a heartbeat reporting the trip");
    assert_eq!(tripped.state, NodeState::Fault);
    // Latched: the next SYNC is answered with the outputs off, the command ignored.
    bus.send(&c.command([1.0, 1.0])).unwrap();
    bus.send(&c.sync(21)).unwrap();
    let after = first_from_daq(&mut bus, answer, feedback_of(21)).expect("feedback of SYNC 21");
    assert!(after.status.output_disabled);
    stop.store(true, Ordering::SeqCst);
    let summary = emulator.join().unwrap().unwrap();
    assert!(
        summary.node_time_s < 0.039,
        "node time {} s: the command watchdog could have tripped",
        summary.node_time_s
    );
    assert_eq!(
        summary.ignored.get("command_while_not_operational"),
        Some(&1)
    );
}
