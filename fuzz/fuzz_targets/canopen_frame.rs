//! The CANopen frame layer on arbitrary frames: `CanopenMessage::decode` (every COB-ID, every
//! length) and the SDO command layer (`SdoCommand::decode`, both directions, on any 8 bytes).
//! Each returns Ok or Err, never panics, and what decodes encodes back to itself.
#![no_main]

use canopen::sdo::{Direction, SdoCommand};
use canopen::CanopenMessage;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::Bytes;

fuzz_target!(|data: &[u8]| {
    let mut bytes = Bytes::new(data);
    while let Some(frame) = bytes.frame() {
        if let Ok(m) = CanopenMessage::decode(&frame) {
            let again = m.encode();
            assert_eq!(again.id(), frame.id(), "{m:?}");
            assert_eq!(CanopenMessage::decode(&again), Ok(m), "{frame} as {again}");
        }
        let mut d = [0u8; 8];
        d[..frame.len()].copy_from_slice(frame.data());
        for direction in [Direction::ClientToServer, Direction::ServerToClient] {
            if let Ok(c) = SdoCommand::decode(direction, &d) {
                assert_eq!(
                    SdoCommand::decode(direction, &c.encode()),
                    Ok(c),
                    "{d:02X?}"
                );
            }
        }
    }
});
