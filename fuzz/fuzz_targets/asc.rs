//! Vector ASC logs (`hil_log::canlog::asc::parse_asc`, what `hil convert` and `hil play`
//! read): Ok or an error naming a line of the text, never a panic; every record accepted
//! comes from a line of the text, in order, a classic frame of at most 8 bytes with an ID in
//! range; and the records written back as ASC read back to the same events.
#![no_main]

use bus::log::canlog::asc::{parse_asc, AscWriter};
use bus::log::canlog::{BusLogWriter, Position};
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::{assert_records_in_range, events, text};

fuzz_target!(|data: &[u8]| {
    let Some(text) = text(data) else { return };
    let lines = text.lines().count();
    match parse_asc(text) {
        Ok(log) => {
            let mut before = 0;
            for r in &log.records {
                let Position::Line(line) = r.at else {
                    panic!("a text record placed by {:?}", r.at)
                };
                assert!(line > before && line <= lines, "line {line} of {lines}");
                before = line;
            }
            assert_records_in_range(&log);
            let mut w = AscWriter::new(Vec::new(), &[]);
            for r in &log.records {
                w.record(r).unwrap();
            }
            w.finish().unwrap();
            let again = parse_asc(std::str::from_utf8(&w.into_inner()).unwrap()).unwrap();
            assert_eq!(events(&again), events(&log));
        }
        Err(e) => assert!(
            e.line >= 1 && e.line <= lines,
            "error at line {} of {lines}",
            e.line
        ),
    }
});
