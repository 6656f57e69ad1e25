//! A bus wrapper that logs every frame sent and received, and every error frame, to MCAP.

use crate::log::{BusErrorRecord, CanFrameRecord, ChannelId, SharedLog};
use crate::{clock::wall_ns, BusError, BusEvent, CanBus};
use protocol::CanFrame;
use std::time::Duration;

#[derive(Debug)]
pub struct RecordingBus<B: CanBus> {
    inner: B,
    log: SharedLog,
    frames: ChannelId,
    errors: ChannelId,
    log_failed: bool,
}

impl<B: CanBus> RecordingBus<B> {
    pub fn new(inner: B, log: SharedLog) -> Result<Self, crate::log::LogError> {
        let (frames, errors) = {
            let mut l = log.lock().expect("log lock");
            (
                l.frames_channel(inner.name())?,
                l.errors_channel(inner.name())?,
            )
        };
        Ok(Self {
            inner,
            log,
            frames,
            errors,
            log_failed: false,
        })
    }

    pub fn inner(&self) -> &B {
        &self.inner
    }

    pub fn log(&self) -> &SharedLog {
        &self.log
    }

    fn record(&mut self, frame: &CanFrame, timestamp_ns: u64, transmitted: bool) {
        let rec = CanFrameRecord {
            timestamp_ns,
            id: u32::from(frame.id()),
            data: frame.data().to_vec(),
            transmitted,
        };
        let result = self
            .log
            .lock()
            .expect("log lock")
            .write(self.frames, timestamp_ns, &rec);
        self.note(result);
    }

    fn note(&mut self, result: Result<(), crate::log::LogError>) {
        // A failing log must not stop a control loop; say so once, loudly.
        if let Err(e) = result {
            if !self.log_failed {
                tracing::error!("logging stopped working: {e}");
                self.log_failed = true;
            }
        }
    }
}

impl<B: CanBus> CanBus for RecordingBus<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let at = wall_ns();
        self.inner.send(frame)?;
        self.record(frame, at, true);
        Ok(())
    }

    fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<BusEvent>, BusError> {
        let event = self.inner.recv(timeout)?;
        match &event {
            Some(BusEvent::Frame(rx)) => self.record(&rx.frame, rx.timestamp_ns, false),
            Some(BusEvent::Error(e)) => {
                let rec = BusErrorRecord {
                    timestamp_ns: e.timestamp_ns,
                    class: e.class,
                    description: e.description.clone(),
                    data: e.data.to_vec(),
                    classes: e.classes().iter().map(|c| c.name().to_owned()).collect(),
                };
                let result =
                    self.log
                        .lock()
                        .expect("log lock")
                        .write(self.errors, e.timestamp_ns, &rec);
                self.note(result);
            }
            None => {}
        }
        Ok(event)
    }

    crate::pass_through_bus_info!(|this| &this.inner);
}
