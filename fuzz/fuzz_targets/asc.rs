//! Vector ASC logs (`hil_log::canlog::asc::parse_asc`, what `hil convert` and `hil play`
//! read): Ok or an error naming a line of the text, never a panic; every record accepted
//! comes from a line of the text, in order, a classic frame of at most 8 bytes with an ID in
//! range; and the records written back as ASC read back to the same events.
#![no_main]

use bus::log::canlog::asc::{parse_asc, AscWriter};
use bus::log::canlog::{BusEvent, BusLogWriter, Position};
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::text;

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
                match &r.event {
                    BusEvent::Data { id, extended, data } => {
                        assert!(data.len() <= 8);
                        assert!(*id <= if *extended { 0x1FFF_FFFF } else { 0x7FF });
                    }
                    BusEvent::Remote { id, extended, .. } => {
                        assert!(*id <= if *extended { 0x1FFF_FFFF } else { 0x7FF });
                    }
                    BusEvent::Error => {}
                }
            }
            let mut w = AscWriter::new(Vec::new(), &[]);
            for r in &log.records {
                w.record(r).unwrap();
            }
            w.finish().unwrap();
            let again = parse_asc(std::str::from_utf8(&w.into_inner()).unwrap()).unwrap();
            let events = |l: &bus::log::canlog::CanLog| {
                l.records
                    .iter()
                    .map(|r| (r.channel, r.direction, r.event.clone()))
                    .collect::<Vec<_>>()
            };
            assert_eq!(events(&again), events(&log));
        }
        Err(e) => assert!(e.line >= 1 && e.line <= lines, "error at line {} of {lines}", e.line),
    }
});
