//! The alive counter rule: every cyclic frame carries a 4-bit counter that its sender
//! increments by one (mod 16) per frame of that ID. A receiver keeps one [`CounterCheck`] per ID.

use thiserror::Error;

/// Counter modulus: the counter is 4 bits wide.
pub const COUNTER_MODULUS: u8 = 16;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum CounterError {
    /// The same counter twice in a row: a duplicated (or replayed) frame.
    #[error("repeated alive counter {counter} on ID 0x{id:03X}")]
    Repeated { id: u16, counter: u8 },
    /// A jump in the sequence: `lost` frames went missing between the last one and this one
    /// (as far as a 4-bit counter can tell: `lost` is taken mod 16).
    #[error("alive counter on ID 0x{id:03X} skipped: expected {expected}, received {received} ({lost} lost)")]
    Skipped {
        id: u16,
        expected: u8,
        received: u8,
        lost: u8,
    },
}

/// Sequence state for one CAN ID.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CounterCheck {
    last: Option<u8>,
}

impl CounterCheck {
    pub fn new() -> Self {
        Self::default()
    }

    /// Check `counter` against the sequence. The first frame after [`CounterCheck::reset`]
    /// is accepted as is. After a skip the check resynchronises on the received counter, so
    /// the next in-order frame passes; after a repeat the state is left unchanged.
    pub fn check(&mut self, id: u16, counter: u8) -> Result<(), CounterError> {
        let counter = counter % COUNTER_MODULUS;
        let Some(last) = self.last else {
            self.last = Some(counter);
            return Ok(());
        };
        if counter == last {
            return Err(CounterError::Repeated { id, counter });
        }
        let expected = (last + 1) % COUNTER_MODULUS;
        self.last = Some(counter);
        if counter == expected {
            Ok(())
        } else {
            Err(CounterError::Skipped {
                id,
                expected,
                received: counter,
                lost: (counter + COUNTER_MODULUS - expected) % COUNTER_MODULUS,
            })
        }
    }

    pub fn reset(&mut self) {
        self.last = None;
    }
}

/// The sender's side: the next counter value for one ID.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CounterSource {
    next: u8,
}

impl CounterSource {
    pub fn new() -> Self {
        Self::default()
    }

    /// The counter for the frame about to be sent; advances the source.
    pub fn next_value(&mut self) -> u8 {
        let value = self.next;
        self.next = (self.next + 1) % COUNTER_MODULUS;
        value
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_wraps() {
        let mut check = CounterCheck::new();
        let mut source = CounterSource::new();
        for _ in 0..40 {
            assert_eq!(check.check(0x80, source.next_value()), Ok(()));
        }
    }

    #[test]
    fn repeat_and_skip_carry_values() {
        let mut check = CounterCheck::new();
        check.check(0x80, 14).unwrap();
        assert_eq!(
            check.check(0x80, 14),
            Err(CounterError::Repeated {
                id: 0x80,
                counter: 14
            })
        );
        // 15 and 0 lost, 1 received.
        assert_eq!(
            check.check(0x80, 1),
            Err(CounterError::Skipped {
                id: 0x80,
                expected: 15,
                received: 1,
                lost: 2
            })
        );
        assert_eq!(check.check(0x80, 2), Ok(()));
    }
}
