//! What the fuzz targets share: a reader of the fuzzer's bytes as frames, numbers and times.
//!
//! Inputs are plain byte layouts rather than `Arbitrary` structures, so that a corpus file can
//! be written by hand from the frames of the project's tests.

use bus::log::canlog::{max_id, BusEvent, CanLog, Direction};
use protocol::CanFrame;

/// What holds of every record a CAN log reader accepts: a frame of at most 8 bytes, its ID in
/// range for its kind.
pub fn assert_records_in_range(log: &CanLog) {
    for r in &log.records {
        match &r.event {
            BusEvent::Data { id, extended, data } => {
                assert!(data.len() <= 8);
                assert!(*id <= max_id(*extended));
            }
            BusEvent::Remote { id, extended, .. } => assert!(*id <= max_id(*extended)),
            BusEvent::Error => {}
        }
    }
}

/// The records' channels, directions and events: what writing a log and reading it back keep.
pub fn events(log: &CanLog) -> Vec<(u16, Direction, BusEvent)> {
    log.records
        .iter()
        .map(|r| (r.channel, r.direction, r.event.clone()))
        .collect()
}

/// The fuzzer's bytes, read front to back; every read is `None` once they run out.
#[derive(Debug)]
pub struct Bytes<'a> {
    rest: &'a [u8],
}

impl<'a> Bytes<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Self { rest: data }
    }

    pub fn is_empty(&self) -> bool {
        self.rest.is_empty()
    }

    pub fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.rest.len() < n {
            return None;
        }
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Some(head)
    }

    pub fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|b| b[0])
    }

    pub fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|b| u16::from_le_bytes([b[0], b[1]]))
    }

    pub fn u32(&mut self) -> Option<u32> {
        self.take(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    pub fn block8(&mut self) -> Option<[u8; 8]> {
        self.take(8).map(|b| b.try_into().expect("8 bytes"))
    }

    /// A classic frame: 2 bytes of ID (little-endian, taken mod 0x800), 1 byte of length
    /// (mod 9), then the data.
    pub fn frame(&mut self) -> Option<CanFrame> {
        let id = self.u16()? & 0x7FF;
        let len = usize::from(self.u8()? % 9);
        let data = self.take(len)?;
        Some(CanFrame::new(id, data).expect("11-bit ID, at most 8 bytes"))
    }

    /// Everything not read yet.
    pub fn rest(&mut self) -> &'a [u8] {
        std::mem::take(&mut self.rest)
    }
}

/// The bytes as text, when they are UTF-8 (every text parser takes `&str`).
pub fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}
