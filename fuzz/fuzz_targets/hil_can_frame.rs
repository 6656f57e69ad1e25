//! `hil-can`'s command-line syntax on arbitrary text: frames `ID#HEXDATA`
//! (`bus::frame_syntax::parse_frame`) and bus names (`bus::BusSpec::parse`). Ok or Err, never
//! a panic, and what is accepted prints as text that reads back to it.
#![no_main]

use bus::frame_syntax::parse_frame;
use bus::BusSpec;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::text;

fuzz_target!(|data: &[u8]| {
    let Some(text) = text(data) else { return };
    if let Ok(frame) = parse_frame(text) {
        assert_eq!(parse_frame(&frame.to_string()), Ok(frame), "'{text}'");
    }
    if let Ok(spec) = BusSpec::parse(text) {
        assert_eq!(
            BusSpec::parse(&spec.to_string()).ok(),
            Some(spec),
            "'{text}'"
        );
    }
});
