//! The MCAP reader (`hil_log::read_log_bytes`, the reader `hil report`, `resim` and `play` use)
//! on arbitrary bytes: Ok or a typed error, never a panic, and no allocation beyond what the
//! input can justify (the reader bounds a chunk by its header). Its chunks are read by a
//! parallel pipeline: the same bytes read twice give the same messages, in the same order.
#![no_main]

use bus::log::read_log_bytes;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let first = read_log_bytes(data);
    let again = read_log_bytes(data);
    match (first, again) {
        (Ok(a), Ok(b)) => {
            let key = |l: &bus::log::LogContents| -> Vec<(u16, u64, Vec<u8>)> {
                l.messages
                    .iter()
                    .map(|m| (m.channel, m.log_time_ns, m.data.clone()))
                    .collect()
            };
            assert!(key(&a) == key(&b), "two reads of the same bytes differ");
        }
        (Err(a), Err(b)) => assert_eq!(a.to_string(), b.to_string()),
        (a, b) => panic!(
            "one read passed, the other failed: {:?} / {:?}",
            a.err(),
            b.err()
        ),
    }
});
