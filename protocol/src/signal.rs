//! Signals: little-endian (Intel) bit fields of a payload, described exactly as a DBC does,
//! so the codec and `pantograph.dbc` can be checked against each other field by field.

/// One signal of a message, in DBC terms: `start` is the LSB's bit index (byte·8 + bit),
/// the byte order is always little-endian (Intel, `@1` in a DBC).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalSpec {
    pub name: &'static str,
    pub start: u8,
    pub size: u8,
    pub signed: bool,
    pub factor: f64,
    pub offset: f64,
    pub min: f64,
    pub max: f64,
    pub unit: &'static str,
}

impl SignalSpec {
    /// An unsigned raw field (factor 1, offset 0) covering its whole raw range.
    pub const fn raw(name: &'static str, start: u8, size: u8) -> Self {
        Self {
            name,
            start,
            size,
            signed: false,
            factor: 1.0,
            offset: 0.0,
            min: 0.0,
            max: ((1u64 << size) - 1) as f64,
            unit: "",
        }
    }

    /// The field's bits within the payload read as one little-endian 64-bit word.
    fn mask(&self) -> u64 {
        let ones = if self.size >= 64 {
            u64::MAX
        } else {
            (1u64 << self.size) - 1
        };
        ones << self.start
    }

    /// The first `end_byte()` bytes of `data` as a little-endian word (the rest zero).
    fn word(&self, data: &[u8]) -> u64 {
        let n = self.end_byte();
        assert!(
            n <= data.len() && n <= 8,
            "signal {} needs {n} bytes, the payload has {}",
            self.name,
            data.len()
        );
        let mut w = [0u8; 8];
        w[..n].copy_from_slice(&data[..n]);
        u64::from_le_bytes(w)
    }

    /// The low `size` bits of `raw` at the field's place in a little-endian payload word:
    /// a message is encoded by OR-ing its fields' places.
    pub fn place(&self, raw: u64) -> u64 {
        (raw << self.start) & self.mask()
    }

    /// Write the low `size` bits of `raw` into `data`. One masked word operation: the
    /// payload is little-endian, so bit `start` of the DBC is bit `start` of the word.
    pub fn put(&self, data: &mut [u8], raw: u64) {
        let mask = self.mask();
        let w = (self.word(data) & !mask) | ((raw << self.start) & mask);
        let n = self.end_byte();
        data[..n].copy_from_slice(&w.to_le_bytes()[..n]);
    }

    /// Read the field as an unsigned raw value.
    pub fn get(&self, data: &[u8]) -> u64 {
        (self.word(data) & self.mask()) >> self.start
    }

    /// Read the field sign-extended when the signal is signed.
    pub fn get_signed(&self, data: &[u8]) -> i64 {
        let raw = self.get(data);
        if self.signed && self.size < 64 && (raw >> (self.size - 1)) & 1 == 1 {
            (raw | (!0u64 << self.size)) as i64
        } else {
            raw as i64
        }
    }

    pub fn put_signed(&self, data: &mut [u8], value: i64) {
        self.put(data, value as u64);
    }

    pub fn put_bool(&self, data: &mut [u8], value: bool) {
        self.put(data, u64::from(value));
    }

    pub fn get_bool(&self, data: &[u8]) -> bool {
        self.get(data) != 0
    }

    /// Physical value of a raw value: `raw · factor + offset`.
    pub fn physical(&self, raw: i64) -> f64 {
        raw as f64 * self.factor + self.offset
    }

    /// The last byte this signal touches, plus one: the minimum payload length it needs.
    pub fn end_byte(&self) -> usize {
        (usize::from(self.start) + usize::from(self.size)).div_ceil(8)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packs_across_bytes_little_endian() {
        let s = SignalSpec {
            signed: true,
            ..SignalSpec::raw("x", 12, 16)
        };
        let mut data = [0u8; 4];
        s.put_signed(&mut data, -2);
        // -2 = 0xFFFE in 16 bits, starting at bit 12: bits 12..28.
        assert_eq!(data, [0x00, 0xE0, 0xFF, 0x0F]);
        assert_eq!(s.get_signed(&data), -2);
        assert_eq!(s.get(&data), 0xFFFE);
    }

    #[test]
    fn put_does_not_disturb_neighbours() {
        let s = SignalSpec::raw("n", 8, 4);
        let mut data = [0xAA, 0xFF, 0x55];
        s.put(&mut data, 0x3);
        assert_eq!(data, [0xAA, 0xF3, 0x55]);
    }
}
