//! CRC-8 of the AUTOSAR E2E profile 1 (CRC-8/SAE-J1850: polynomial 0x1D, initial value 0xFF,
//! final XOR 0xFF, no reflection).
//!
//! Profile 1 ("variant 1A") protects the payload together with the 16-bit data ID; here the
//! data ID is the frame's CAN ID, fed low byte first, then the payload bytes after the CRC byte.

const POLY: u8 = 0x1D;

const TABLE: [u8; 256] = build_table();

const fn build_table() -> [u8; 256] {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ POLY
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
}

/// CRC-8/SAE-J1850 over `bytes`.
pub fn crc8_sae_j1850(bytes: &[u8]) -> u8 {
    crc8_update(0xFF, bytes) ^ 0xFF
}

fn crc8_update(mut crc: u8, bytes: &[u8]) -> u8 {
    for &b in bytes {
        crc = TABLE[usize::from(crc ^ b)];
    }
    crc
}

/// The E2E CRC of a frame: over the CAN ID (low byte, high byte) and `payload_after_crc`,
/// the payload without its first byte (where the CRC itself is carried).
pub fn frame_crc(can_id: u16, payload_after_crc: &[u8]) -> u8 {
    let [lo, hi] = can_id.to_le_bytes();
    crc8_update(crc8_update(0xFF, &[lo, hi]), payload_after_crc) ^ 0xFF
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    #[test]
    fn standard_check_value() {
        // The catalogued check value of CRC-8/SAE-J1850 for ASCII "123456789".
        assert_eq!(crc8_sae_j1850(b"123456789"), 0x4B);
    }

    #[test]
    fn bitwise_reference_agrees_with_table() {
        fn bitwise(bytes: &[u8]) -> u8 {
            let mut crc = 0xFFu8;
            for &b in bytes {
                crc ^= b;
                for _ in 0..8 {
                    crc = if crc & 0x80 != 0 {
                        (crc << 1) ^ 0x1D
                    } else {
                        crc << 1
                    };
                }
            }
            crc ^ 0xFF
        }
        for n in 0..=10u8 {
            let data: Vec<u8> = (0..n).map(|i| i.wrapping_mul(37).wrapping_add(n)).collect();
            assert_eq!(crc8_sae_j1850(&data), bitwise(&data));
        }
    }

    #[test]
    fn frame_crc_covers_the_id() {
        let a = frame_crc(0x100, &[1, 2, 3]);
        let b = frame_crc(0x101, &[1, 2, 3]);
        assert_ne!(a, b);
        assert_eq!(a, crc8_sae_j1850(&[0x00, 0x01, 1, 2, 3]));
    }
}
