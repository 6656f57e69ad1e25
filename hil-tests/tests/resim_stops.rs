//! `hil resim` on logs that end in a stop the DAQ caused: a latched fault in its heartbeat, and
//! an e-stop frame from it. Both stops are decided by the controller node, and re-simulation
//! goes through the same node, so the logged zero commands after the stop must be reproduced
//! bit for bit (a re-simulation that ignored those stops would go on driving and diverge).

use bus::inproc::InProcHub;
use bus::{BusError, BusEvent, CanBus, RxFrame, TxStats};
use controller_io::run::{RunError, RunOptions};
use hil_tests::hil;
use protocol::messages::EStop;
use protocol::{encode, CanFrame, EStopReason, Message, NodeId};
use std::path::Path;
use std::time::Duration;

/// What the wrapped DAQ bus does once it has received `after` frames.
#[derive(Debug, Clone, Copy)]
enum Fault {
    /// Hand the emulator an e-stop that the controller never sees: the emulator latches it and
    /// its next heartbeat reports the latched fault.
    LatchInDaq,
    /// The DAQ sends an e-stop of its own (its e-stop button).
    EStopFromDaq,
}

/// The emulator's bus endpoint with a fault injected after a number of received frames.
struct Faulty {
    inner: Box<dyn CanBus>,
    seen: u64,
    after: u64,
    fault: Fault,
    /// A real frame held back while the injected one is handed over first.
    held: Option<BusEvent>,
}

fn estop(source: NodeId) -> CanFrame {
    encode(
        &Message::EStop(EStop {
            source: source as u8,
            reason: EStopReason::Operator,
        }),
        0,
    )
}

impl CanBus for Faulty {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.inner.send(frame)
    }
    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
        if let Some(ev) = self.held.take() {
            return Ok(Some(ev));
        }
        let ev = self.inner.recv(timeout)?;
        if matches!(ev, Some(BusEvent::Frame(_))) {
            self.seen += 1;
            if self.seen == self.after {
                match self.fault {
                    Fault::LatchInDaq => {
                        self.held = ev;
                        return Ok(Some(BusEvent::Frame(RxFrame {
                            frame: estop(NodeId::Controller),
                            timestamp_ns: 0,
                        })));
                    }
                    Fault::EStopFromDaq => self.inner.send(&estop(NodeId::Daq))?,
                }
            }
        }
        Ok(ev)
    }
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn tx_stats(&self) -> TxStats {
        self.inner.tx_stats()
    }
}

/// A lock-step case-2 run in one process whose DAQ faults after 600 received frames (about
/// 300 cycles); the controller's log and how the run ended.
fn faulted_run(dir: &Path, fault: Fault) -> (std::path::PathBuf, RunError) {
    let hub = InProcHub::new();
    let ctl = hub.endpoint("controller");
    let daq = Faulty {
        inner: Box::new(hub.endpoint("daq")),
        seen: 0,
        after: 600,
        fault,
        held: None,
    };
    let plant = plant_emulator_io::run::EmulatorThread::spawn(
        plant_emulator::EmulatorConfig::default(),
        None,
        Box::new(daq),
    );
    let log = dir.join(format!("{fault:?}.mcap"));
    let result = controller_io::run::run(
        RunOptions {
            config: controller::ControllerConfig {
                duration_s: 2.0,
                ..Default::default()
            },
            log: Some(log.clone()),
        },
        Box::new(ctl),
    );
    plant.stop().unwrap();
    (log, result.expect_err("the DAQ's fault must stop the run"))
}

fn resim_matches(log: &Path) {
    let out = hil(&["resim", log.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("identical"),
        "resim of {}: {text}{}",
        log.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_log_ending_on_a_latched_daq_fault_resimulates_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (log, err) = faulted_run(dir.path(), Fault::LatchInDaq);
    match &err {
        RunError::SafetyStop { reason, detail, .. } => {
            assert_eq!(*reason, EStopReason::PeerFault, "{err}");
            assert!(detail.contains("latched fault"), "{err}");
        }
        other => panic!("expected a safety stop, got {other}"),
    }
    resim_matches(&log);
}

#[test]
fn a_log_ending_on_an_estop_from_the_daq_resimulates_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let (log, err) = faulted_run(dir.path(), Fault::EStopFromDaq);
    match &err {
        RunError::SafetyStop { reason, detail, .. } => {
            assert_eq!(*reason, EStopReason::PeerFault, "{err}");
            assert!(detail.contains("e-stop from node"), "{err}");
        }
        other => panic!("expected a safety stop, got {other}"),
    }
    resim_matches(&log);
}
