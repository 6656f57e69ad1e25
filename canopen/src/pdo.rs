//! The plant's process data as the master maps it: RPDO1 of the I/O module carries both
//! outputs (0x6411 sub 1 and 2, INTEGER16, little-endian), TPDO1 of each encoder its position
//! (0x6004, UNSIGNED32). One place for the controller and `hil conformance`.

use crate::frame::CanopenMessage;
use crate::map::DeviceMap;
use protocol::CanFrame;

/// RPDO1 to the I/O module with the output counts of amplifiers 1 and 2.
pub fn outputs_rpdo(map: &DeviceMap, counts: [i16; 2]) -> CanFrame {
    let mut data = [0u8; 8];
    data[..2].copy_from_slice(&counts[0].to_le_bytes());
    data[2..4].copy_from_slice(&counts[1].to_le_bytes());
    CanopenMessage::Rpdo {
        node: map.io_node(),
        number: 1,
        data,
        len: 4,
    }
    .encode()
}

/// The encoder counts a TPDO1's data carries: the UNSIGNED32 position as its two's
/// complement; `None` for fewer than 4 bytes.
pub fn position(data: &[u8]) -> Option<i32> {
    let bytes = <[u8; 4]>::try_from(data.get(..4)?).ok()?;
    Some(u32::from_le_bytes(bytes) as i32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_and_positions_are_the_mapped_bytes() {
        let map = DeviceMap::default();
        let f = outputs_rpdo(&map, [0x1234, -2]);
        assert_eq!(f.id(), 0x210);
        assert_eq!(f.data(), [0x34, 0x12, 0xFE, 0xFF]);
        assert_eq!(position(&[0xFF, 0xFF, 0xFF, 0xFF]), Some(-1));
        assert_eq!(position(&[0x00, 0x10, 0, 0, 9]), Some(4096));
        assert_eq!(position(&[1, 2, 3]), None);
    }
}
