//! A controller stand-in for the emulator's tests: frames numbered as a controller numbers them.

use protocol::messages::{ControlRequest, NodeControl};
use protocol::{decode, CanFrame, Command, Feedback, Message, Sender, Sync};

#[derive(Debug, Default)]
pub struct Ctl {
    tx: Sender,
}

impl Ctl {
    pub fn frame(&mut self, m: Message) -> CanFrame {
        self.tx.encode(&m)
    }
    pub fn sync(&mut self, cycle: u16) -> CanFrame {
        self.frame(Message::Sync(Sync { cycle }))
    }
    pub fn command(&mut self, v: [f64; 2]) -> CanFrame {
        self.frame(Message::Command(Command::from_volts(true, v)))
    }
    pub fn enable(&mut self) -> CanFrame {
        self.frame(Message::NodeControl(NodeControl {
            request: ControlRequest::Enable,
            watchdog_ms: 0,
        }))
    }
}

/// The feedback frames among `frames`, decoded.
pub fn feedbacks(frames: &[CanFrame]) -> Vec<Feedback> {
    frames
        .iter()
        .filter_map(|f| match decode(f).ok()?.message {
            Message::Feedback(fb) => Some(fb),
            _ => None,
        })
        .collect()
}
