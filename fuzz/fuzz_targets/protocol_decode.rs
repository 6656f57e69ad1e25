//! `protocol::decode` on arbitrary frames (any ID, any length, any bytes): it returns Ok or
//! Err, never panics, and a frame that decodes re-encodes to a frame that decodes to the same
//! message and counter, with every signal of the catalogue read the same from both.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::Bytes;
use protocol::messages::{decode, encode, spec_of};

fuzz_target!(|data: &[u8]| {
    let mut bytes = Bytes::new(data);
    while let Some(frame) = bytes.frame() {
        let Ok(decoded) = decode(&frame) else {
            continue;
        };
        let again = encode(&decoded.message, decoded.alive);
        assert_eq!((again.id(), again.len()), (frame.id(), frame.len()));
        assert_eq!(decode(&again), Ok(decoded), "{frame} re-encoded as {again}");
        let spec = spec_of(frame.id()).expect("a decoded frame's ID is in the catalogue");
        // The CRC covers the bits no signal uses too, which a frame may carry and an
        // encoding leaves 0: it alone may differ.
        for signal in spec.signals.iter().filter(|s| s.start != 0) {
            assert_eq!(
                signal.get(again.data()),
                signal.get(frame.data()),
                "{} of {frame} re-encoded as {again}",
                signal.name
            );
        }
    }
});
