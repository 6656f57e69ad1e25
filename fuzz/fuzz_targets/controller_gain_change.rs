//! Live gain changes on arbitrary input: a gain name and value as a Foxglove client sets them
//! (`gain_change::check`, for the law the first byte picks) and a logged `gain_changed`
//! event's detail (`GainChange::parse`, read by `hil resim`). Ok or Err, never a panic; an
//! accepted change sets that gain, to that value, within bounds; a detail that parses reads
//! back from the detail it prints, bit for bit.
#![no_main]

use controller::gain_change::{check, GainChange};
use controller::laws::LawKind;
use controller::ControllerConfig;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::Bytes;

fuzz_target!(|data: &[u8]| {
    let mut bytes = Bytes::new(data);
    let (Some(law), Some(value)) = (bytes.u8(), bytes.take(8)) else {
        return;
    };
    let value = f64::from_le_bytes(value.try_into().expect("8 bytes"));
    let Ok(text) = std::str::from_utf8(bytes.rest()) else {
        return;
    };
    let cfg = ControllerConfig {
        law: LawKind::ALL[usize::from(law) % LawKind::ALL.len()],
        ..ControllerConfig::default()
    };
    if let Ok(gains) = check(&cfg, text, value) {
        assert_eq!(gains.get(text).map(f64::to_bits), Some(value.to_bits()));
        gains
            .validate()
            .expect("an accepted change is within bounds");
    }
    if let Ok(change) = GainChange::parse(text) {
        let back = GainChange::parse(&change.detail(value)).expect("its own detail parses");
        assert_eq!(
            (back.cycle, &back.name, back.value.to_bits()),
            (change.cycle, &change.name, change.value.to_bits())
        );
    }
});
