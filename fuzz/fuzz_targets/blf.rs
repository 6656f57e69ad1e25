//! Vector BLF logs (`hil_log::canlog::blf::parse_blf`, what `hil convert` and `hil play`
//! read): Ok or an error naming a byte offset inside the file, never a panic and no allocation
//! a size field alone decides; every record accepted is a classic frame of at most 8 bytes with
//! an ID in range; and the records written back as BLF read back the same.
#![no_main]

use bus::log::canlog::blf::{parse_blf, BlfWriter};
use bus::log::canlog::{BusEvent, BusLogWriter};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    match parse_blf(data) {
        Ok(log) => {
            for r in &log.records {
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
            let mut w = BlfWriter::new(std::io::Cursor::new(Vec::new())).unwrap();
            for r in &log.records {
                w.record(r).unwrap();
            }
            w.finish().unwrap();
            let again = parse_blf(&w.into_inner().into_inner()).unwrap();
            let events = |l: &bus::log::canlog::CanLog| {
                l.records
                    .iter()
                    .map(|r| (r.channel, r.direction, r.event.clone()))
                    .collect::<Vec<_>>()
            };
            assert_eq!(events(&again), events(&log));
        }
        Err(e) => assert!(e.offset <= data.len() as u64, "offset {} of {}", e.offset, data.len()),
    }
});
