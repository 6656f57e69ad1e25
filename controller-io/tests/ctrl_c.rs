//! Ctrl-C (the process-wide stop flag SIGINT sets) ends at 0 V with an e-stop and a finished log.
//! Its own test binary: the flag is process-wide.

mod common;

use bus::inproc::InProcHub;
use common::{fake_daq, tail, Script};
use controller::config::ControllerConfig;
use controller_io::run::{run, RunError, RunOptions};
use protocol::{Command, EStopReason, Message};

#[test]
fn ctrl_c_sends_zero_volts_and_an_estop_and_finishes_the_log() {
    let hub = InProcHub::new();
    let ctl = hub.endpoint("controller");
    let daq = fake_daq(hub.endpoint("daq"), Script::default());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("c.mcap");
    let stopper = std::thread::spawn(|| {
        std::thread::sleep(std::time::Duration::from_millis(300));
        bus::shutdown::request();
    });
    let cfg = ControllerConfig {
        // Long enough never to end by itself (the guard checks the whole motion first).
        duration_s: 60.0,
        mode: controller::Mode::Realtime,
        // What is tested is the operator's stop: a loaded machine that starves the fake DAQ's
        // thread must not stop the run first for stale feedback or a late heartbeat.
        safety: controller::config::SafetyConfig {
            stale_cycles: 10_000,
            heartbeat_timeout_ms: 10_000.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let result = run(
        RunOptions {
            config: cfg,
            log: Some(path.clone()),
        },
        Box::new(ctl),
    );
    stopper.join().unwrap();
    assert!(
        matches!(result, Err(RunError::Interrupted { .. })),
        "{result:?}"
    );
    let last = tail(&daq.join().unwrap(), 2);
    assert_eq!(last[0], Message::Command(Command::zero()));
    assert!(matches!(last[1], Message::EStop(e) if e.reason == EStopReason::Operator));
    let log = bus::log::read_log(&path).unwrap();
    assert!(log.summary.complete, "the log was finished");
    let records: Vec<bus::log::EventRecord> = log
        .decode::<bus::log::EventRecord>(bus::log::EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, e)| e)
        .collect();
    let events: Vec<String> = records.iter().map(|e| e.kind.clone()).collect();
    // A real-time run on a loaded machine may skip slots after a stall (`--overrun skip`):
    // re-simulation replays the logged skips, as `hil resim` does.
    let skips: Vec<controller::schedule::Skip> = records
        .iter()
        .filter(|e| e.kind == controller::schedule::CYCLES_SKIPPED)
        .map(|e| controller::schedule::Skip::parse(&e.detail).unwrap())
        .collect();
    assert!(events.contains(&"stopped".to_owned()), "{events:?}");
    // The log of an interrupted run re-simulates: its zero command and e-stop are the
    // operator's, which no frame foretells, and are not held against it.
    let cfg = controller::ControllerConfig::from_logged_json(log.summary.info("config").unwrap())
        .unwrap();
    let mut sim = controller::resim::Resimulator::native(cfg)
        .unwrap()
        .with_skips(skips);
    // In file order, the order the controller took them in, as `hil resim` reads them: a
    // received frame's time is the bus's, when it arrived, so a feedback that came just before
    // its wait ran out, but was taken after the command went without it, has an earlier time
    // than that command (sorted by time, the feedback would be used: a loaded machine
    // diverged 4 runs in 4 that way).
    let frames = log
        .decode::<bus::log::CanFrameRecord>(bus::log::FRAMES_TOPIC)
        .unwrap();
    for (_, f) in &frames {
        sim.frame(
            f.timestamp_ns,
            f.transmitted,
            &protocol::CanFrame::new(f.id as u16, &f.data).unwrap(),
        );
    }
    match sim.finish() {
        controller::resim::Verdict::Identical { cycles, commands } => {
            // Every cycle's command but the one the stop replaced (a loaded machine may have
            // skipped most slots of the 300 ms: the cycles run are fewer, never none).
            assert!(
                cycles > 10 && commands + 1 >= cycles,
                "{cycles} cycles, {commands} commands"
            )
        }
        other => panic!("an interrupted log must re-simulate: {other:?}"),
    }
}
