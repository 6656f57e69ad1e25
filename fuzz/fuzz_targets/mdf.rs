//! ASAM MDF 4 bus logs (`hil_log::canlog::mdf::parse_mf4`, what `hil convert`, `hil play` and
//! `hil report` read): Ok or an error naming a byte offset inside the file, never a panic, no
//! endless walk of looping links and no allocation a size field alone decides; every record
//! accepted is a classic frame of at most 8 bytes with an ID in range; and the records written
//! back as MDF 4 read back the same.
#![no_main]

use bus::log::canlog::mdf::{parse_mf4, Mf4Writer};
use bus::log::canlog::BusLogWriter;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::{assert_records_in_range, events};

fuzz_target!(|data: &[u8]| {
    match parse_mf4(data) {
        Ok(log) => {
            assert_records_in_range(&log);
            let mut channels: Vec<u16> = log.records.iter().map(|r| r.channel).collect();
            channels.sort_unstable();
            channels.dedup();
            // What the format can hold: buses numbered up to 255, 85 of them in one group.
            if channels.len() > 85 || channels.iter().any(|c| *c > 255) {
                return;
            }
            let names: Vec<(u16, String)> =
                channels.iter().map(|c| (*c, format!("can{c}"))).collect();
            let mut w = Mf4Writer::new(std::io::Cursor::new(Vec::new()), &names).unwrap();
            for r in &log.records {
                w.record(r).unwrap();
            }
            w.finish().unwrap();
            let again = parse_mf4(&w.into_inner().into_inner()).unwrap();
            assert_eq!(again.truncated, None);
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
