//! Vector BLF logs (`hil_log::canlog::blf::parse_blf`, what `hil convert` and `hil play`
//! read): Ok or an error naming a byte offset inside the file, never a panic and no allocation
//! a size field alone decides; every record accepted is a classic frame of at most 8 bytes with
//! an ID in range; and the records written back as BLF read back the same.
#![no_main]

use bus::log::canlog::blf::{parse_blf, BlfWriter};
use bus::log::canlog::BusLogWriter;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::{assert_records_in_range, events};

fuzz_target!(|data: &[u8]| {
    match parse_blf(data) {
        Ok(log) => {
            assert_records_in_range(&log);
            let mut w = BlfWriter::new(std::io::Cursor::new(Vec::new())).unwrap();
            for r in &log.records {
                w.record(r).unwrap();
            }
            w.finish().unwrap();
            let again = parse_blf(&w.into_inner().into_inner()).unwrap();
            assert_eq!(events(&again), events(&log));
        }
        Err(e) => assert!(
            e.offset <= data.len() as u64,
            "offset {} of {}",
            e.offset,
            data.len()
        ),
    }
});
