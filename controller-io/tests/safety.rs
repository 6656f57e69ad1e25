//! The supervisor ends every bad situation at 0 V with an e-stop, checked on the bus.

mod common;

use bus::inproc::InProcHub;
use common::{fake_daq, tail, Script};
use controller::config::ControllerConfig;
use controller_io::run::{run, RunError, RunOptions};
use protocol::{Command, EStopReason, Message};

fn run_against(
    script: Script,
    cfg: ControllerConfig,
) -> (
    Result<controller_io::run::RunSummary, RunError>,
    Vec<Message>,
) {
    let hub = InProcHub::new();
    // The controller's endpoint first, so it hears the DAQ's first heartbeat.
    let ctl = hub.endpoint("controller");
    let daq = fake_daq(hub.endpoint("daq"), script);
    let result = run(
        RunOptions {
            config: cfg,
            log: None,
        },
        Box::new(ctl),
    );
    let heard = daq.join().unwrap();
    (result, tail(&heard, 2))
}

/// The cycle, reason and detail of the safety stop that `result` must be.
fn safety_stop(
    result: Result<controller_io::run::RunSummary, RunError>,
) -> (u64, EStopReason, String) {
    match result {
        Err(RunError::SafetyStop {
            cycle,
            reason,
            detail,
        }) => (cycle, reason, detail),
        other => panic!("expected a safety stop, got {other:?}"),
    }
}

fn short() -> ControllerConfig {
    ControllerConfig {
        duration_s: 2.0,
        safety: controller::config::SafetyConfig {
            lockstep_feedback_timeout_ms: 20.0,
            ..Default::default()
        },
        ..Default::default()
    }
}

fn assert_safe_stop(last: &[Message], reason: EStopReason) {
    assert_eq!(last.len(), 2, "{last:?}");
    assert_eq!(
        last[0],
        Message::Command(Command::zero()),
        "0 V, disabled, before the e-stop"
    );
    match last[1] {
        Message::EStop(e) => assert_eq!((e.reason, e.source), (reason, 1)),
        ref other => panic!("expected the e-stop last, got {other:?}"),
    }
}

#[test]
fn stale_feedback_stops_after_five_cycles() {
    let (result, last) = run_against(
        Script {
            silent_from: Some(300),
            ..Default::default()
        },
        short(),
    );
    let (cycle, reason, detail) = safety_stop(result);
    // Cycles 300..=304 have no feedback: the fifth missing one is cycle 304.
    assert_eq!((cycle, reason), (304, EStopReason::StaleFeedback));
    assert!(
        detail.contains("no valid feedback for 5 cycles"),
        "{detail}"
    );
    assert_safe_stop(&last, EStopReason::StaleFeedback);
}

#[test]
fn a_lost_heartbeat_stops_the_run() {
    let (result, last) = run_against(
        Script {
            no_heartbeat_from: Some(500),
            ..Default::default()
        },
        short(),
    );
    // The last heartbeat came at cycle 400; the timeout is 350 ms of node time.
    let (cycle, reason, _) = safety_stop(result);
    assert_eq!(reason, EStopReason::HeartbeatLost);
    assert_eq!(cycle, 751);
    assert_safe_stop(&last, EStopReason::HeartbeatLost);
}

#[test]
fn a_latched_daq_fault_stops_the_run() {
    let (result, last) = run_against(
        Script {
            fault_from: Some(250),
            ..Default::default()
        },
        short(),
    );
    let (cycle, reason, detail) = safety_stop(result);
    assert_eq!((cycle, reason), (250, EStopReason::PeerFault));
    assert!(detail.contains("watchdog tripped: true"), "{detail}");
    assert_safe_stop(&last, EStopReason::PeerFault);
}

#[test]
fn a_joint_at_its_hard_stop_stops_the_run() {
    let (result, last) = run_against(
        Script {
            at_stop_from: Some(300),
            ..Default::default()
        },
        short(),
    );
    // Heartbeats go out every 100 cycles, before that cycle's feedback: the one of cycle 300
    // flags the stop, and cycle 300 sends 0 V.
    let (cycle, reason, detail) = safety_stop(result);
    assert_eq!((cycle, reason), (300, EStopReason::LimitViolated));
    assert!(detail.contains("joint 2 against its hard stop"), "{detail}");
    assert_safe_stop(&last, EStopReason::LimitViolated);
}

#[test]
fn a_normal_end_disables_the_daq_without_an_estop() {
    let (result, last) = run_against(Script::default(), short());
    let s = result.unwrap();
    assert_eq!(s.cycles, 2000);
    assert_eq!(last[0], Message::Command(Command::zero()));
    assert!(
        matches!(last[1], Message::NodeControl(nc) if nc.request == protocol::ControlRequest::Disable)
    );
}

#[test]
fn no_daq_is_a_clear_error() {
    let hub = InProcHub::new();
    let cfg = ControllerConfig {
        safety: controller::config::SafetyConfig {
            startup_timeout_ms: 200.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let err = run(
        RunOptions {
            config: cfg,
            log: None,
        },
        Box::new(hub.endpoint("c")),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("no heartbeat from the DAQ on inproc:c within 200 ms"),
        "{err}"
    );
}

/// 1.5 rad from the start pose is 1.5 / (2π/4096) = 977.8 counts.
fn beyond_the_soft_limit(k: u16) -> [i16; 2] {
    if k < 200 {
        [0, 0]
    } else {
        [0, 1000]
    }
}

#[test]
fn leaving_the_soft_joint_limits_stops_the_run() {
    let (result, last) = run_against(
        Script {
            counts: Some(beyond_the_soft_limit),
            ..Default::default()
        },
        short(),
    );
    // The measured angle decides (error angle "measured"): the first cycle out stops.
    let (cycle, reason, detail) = safety_stop(result);
    assert_eq!(
        (cycle, reason),
        (200, EStopReason::LimitViolated),
        "{detail}"
    );
    assert!(
        detail.contains("joint 2") && detail.contains("soft limits"),
        "{detail}"
    );
    assert_safe_stop(&last, EStopReason::LimitViolated);
}

/// 10 counts per 1 ms cycle is 10 · 2π/4096 / 1e-3 = 15.3 rad/s, beyond the 12 rad/s limit;
/// the soft limit (978 counts) would take 98 cycles to reach.
fn too_fast(k: u16) -> [i16; 2] {
    [k.saturating_sub(200) as i16 * 10, 0]
}

#[test]
fn exceeding_the_speed_limit_stops_the_run() {
    // The speed from the counts alone (the observer also believes the commanded voltage,
    // which here brakes against the motion).
    let cfg = ControllerConfig {
        estimator: controller::estimator::EstimatorConfig::FilteredDifference { cutoff_hz: 50.0 },
        ..short()
    };
    let (result, last) = run_against(
        Script {
            counts: Some(too_fast),
            ..Default::default()
        },
        cfg,
    );
    let (cycle, reason, detail) = safety_stop(result);
    assert_eq!(reason, EStopReason::LimitViolated, "{detail}");
    assert!(detail.contains("joint 1 speed"), "{detail}");
    // A 50 Hz first-order filter (τ = 3.2 ms) passes 12 of 15.3 rad/s after
    // τ·ln(15.3/3.3) = 4.9 ms: within ten cycles, long before the soft limit.
    assert!(
        (201..212).contains(&cycle),
        "stopped at cycle {cycle}: {detail}"
    );
    assert_safe_stop(&last, EStopReason::LimitViolated);
}

#[test]
fn the_run_itself_refuses_a_motion_the_guard_rejects_before_anything_is_sent() {
    let hub = InProcHub::new();
    let mut quiet = hub.endpoint("daq");
    let cfg = ControllerConfig {
        // A circle of 6 in radius around (5, 5) in leaves the reach of 5 in links.
        trajectory: controller::trajectory::Trajectory::Circle {
            center_in: [5.0, 5.0],
            radius_in: 6.0,
            period_s: 2.0,
            phase_rad: 0.0,
        },
        ..short()
    };
    let err = run(
        RunOptions {
            config: cfg,
            log: None,
        },
        Box::new(hub.endpoint("controller")),
    )
    .unwrap_err();
    assert!(
        matches!(&err, RunError::Rejected(_)) && err.to_string().contains("kinematic guard"),
        "{err}"
    );
    use bus::CanBus;
    let heard = quiet
        .recv(Some(std::time::Duration::from_millis(50)))
        .unwrap();
    assert!(heard.is_none(), "the controller sent {heard:?}");
}

#[test]
fn the_controller_heartbeat_reports_what_it_rejected() {
    use controller_io::run::RunSummary;
    let hub = InProcHub::new();
    let ctl = hub.endpoint("controller");
    let daq = fake_daq(
        hub.endpoint("daq"),
        Script {
            corrupt_at: Some(150),
            ..Default::default()
        },
    );
    let summary: RunSummary = run(
        RunOptions {
            config: ControllerConfig {
                duration_s: 0.5,
                ..short()
            },
            log: None,
        },
        Box::new(ctl),
    )
    .unwrap();
    assert_eq!(summary.rejected.get("bad_crc"), Some(&1), "{summary:?}");
    let heard = daq.join().unwrap();
    let heartbeats: Vec<protocol::Heartbeat> = heard
        .iter()
        .filter_map(|f| match protocol::decode(f).map(|d| d.message) {
            Ok(Message::Heartbeat(h)) if h.node == protocol::NodeId::Controller => Some(h),
            _ => None,
        })
        .collect();
    // One at start-up, then every 100 cycles: after cycles 99, 199, 299, 399 and 499.
    assert_eq!(heartbeats.len(), 6, "{heartbeats:?}");
    for h in &heartbeats[..2] {
        assert_eq!(h.rejected_frames, 0, "before the bad frame: {h:?}");
        assert!(!h.faults.crc_errors_seen, "{h:?}");
    }
    for h in &heartbeats[2..] {
        assert_eq!(h.rejected_frames, 1, "after the bad frame: {h:?}");
        assert!(h.faults.crc_errors_seen, "{h:?}");
    }
}

/// A bus whose transmit queue fills for good after `ok_sends` frames: every later send is
/// refused as a real full queue refuses one (ENOBUFS after the retries), and counted.
struct QueueFullAfter {
    inner: bus::inproc::InProcBus,
    ok_sends: u64,
    stats: bus::TxStats,
}

impl bus::CanBus for QueueFullAfter {
    fn send(&mut self, frame: &protocol::CanFrame) -> Result<(), bus::BusError> {
        if self.stats.sent >= self.ok_sends {
            self.stats.dropped += 1;
            return Err(bus::BusError::TxQueueFull {
                bus: "test".into(),
                attempts: bus::socketcan::TX_ATTEMPTS,
            });
        }
        self.inner.send(frame)?;
        self.stats.sent += 1;
        Ok(())
    }
    fn recv(
        &mut self,
        timeout: Option<std::time::Duration>,
    ) -> Result<Option<bus::BusEvent>, bus::BusError> {
        self.inner.recv(timeout)
    }
    fn name(&self) -> &str {
        "test"
    }
    fn tx_stats(&self) -> bus::TxStats {
        self.stats
    }
}

#[test]
fn a_transmit_queue_that_stays_full_loses_the_bus_counted_not_silent() {
    let hub = InProcHub::new();
    let ctl = hub.endpoint("controller");
    let daq = fake_daq(hub.endpoint("daq"), Script::default());
    // Before the first SYNC: the controller's heartbeat and the enable; then a SYNC and a
    // command per cycle (its next heartbeat only after cycle 99): 2 + 2 · 50 frames go out,
    // and cycle 50's SYNC is the first the queue refuses.
    let ok_sends = 2 + 2 * 50;
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("ctl.mcap");
    let result = run(
        RunOptions {
            config: short(),
            log: Some(log.clone()),
        },
        Box::new(QueueFullAfter {
            inner: ctl,
            ok_sends,
            stats: Default::default(),
        }),
    );
    let heard = daq.join().unwrap();
    assert_eq!(
        heard.len() as u64,
        ok_sends,
        "nothing got out after the queue filled"
    );
    let e = result.unwrap_err();
    match &e {
        RunError::BusLost { cycle, detail } => {
            assert_eq!(*cycle, 50);
            assert!(
                detail.contains("longer than the stale-feedback limit"),
                "{detail}"
            );
        }
        other => panic!("expected the bus lost, got {other:?}"),
    }
    assert!(e
        .to_string()
        .contains("the DAQ's watchdog is now what stops the motors"));
    // Every refused frame is counted in the log's summary, and the first is an event.
    let l = bus::log::read_log(&log).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&l.summary.metadata_named("controller-summary").unwrap()["summary"])
            .unwrap();
    // The cycle's SYNC and command, then the stop's command and e-stop: at least four.
    assert!(
        summary["transport"]["dropped"].as_u64().unwrap() >= 4,
        "{summary}"
    );
    let events: Vec<String> = l
        .decode::<bus::log::EventRecord>(bus::log::EVENTS_TOPIC)
        .unwrap()
        .into_iter()
        .map(|(_, e)| e.kind)
        .collect();
    assert!(events.iter().any(|k| k == "send_failed"), "{events:?}");
}

#[test]
fn a_finish_whose_frames_the_full_queue_refuses_says_the_watchdog_stops_the_motors() {
    let hub = InProcHub::new();
    let ctl = hub.endpoint("controller");
    let daq = fake_daq(hub.endpoint("daq"), Script::default());
    // 2 s at 1 kHz: the heartbeat and the enable, a SYNC and a command for each of the 2000
    // cycles, and a heartbeat after every 100th; then the finish's frames (0 V, the disable)
    // are the first the queue refuses.
    let cycles = 2000;
    let ok_sends = 2 + 2 * cycles + cycles / 100;
    let result = run(
        RunOptions {
            config: short(),
            log: None,
        },
        Box::new(QueueFullAfter {
            inner: ctl,
            ok_sends,
            stats: Default::default(),
        }),
    );
    assert_eq!(daq.join().unwrap().len() as u64, ok_sends);
    let e = result.unwrap_err();
    assert!(
        matches!(e, RunError::StopUnsent { unsent, .. } if unsent > 0),
        "expected the stop unsent, got {e:?}"
    );
    assert!(
        e.to_string()
            .contains("the DAQ's watchdog is now what stops the motors"),
        "{e}"
    );
}
