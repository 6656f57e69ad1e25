//! candump -L lines (`hil_log::candump::parse_candump`, what `hil play` reads): Ok or an error
//! naming a line of the text, never a panic; every frame accepted comes from a line of the
//! text, in order, with at most 8 data bytes and an 11-bit ID.
#![no_main]

use bus::log::candump::parse_candump;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::text;

fuzz_target!(|data: &[u8]| {
    let Some(text) = text(data) else { return };
    let lines = text.lines().count();
    match parse_candump(text) {
        Ok(frames) => {
            let mut before = 0;
            for f in &frames {
                assert!(
                    f.line > before && f.line <= lines,
                    "line {} of {lines}",
                    f.line
                );
                before = f.line;
                assert!(f.frame.data().len() <= 8 && f.frame.id() <= 0x7FF);
            }
        }
        Err(e) => assert!(
            e.line >= 1 && e.line <= lines,
            "error at line {} of {lines}",
            e.line
        ),
    }
});
