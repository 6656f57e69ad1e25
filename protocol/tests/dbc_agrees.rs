//! `pantograph.dbc` is the single source of truth for layouts: parse it with an independent DBC
//! parser and hold the codec's catalogue to it, message by message and signal by signal.

use can_dbc::{ByteOrder, Dbc, MessageId, NumericValue, ValueType};
use protocol::messages::CATALOGUE;

fn number(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

fn dbc() -> Dbc {
    Dbc::try_from(protocol::DBC).expect("pantograph.dbc parses")
}

#[test]
fn every_dbc_message_is_in_the_catalogue_and_back() {
    let dbc = dbc();
    assert_eq!(dbc.messages.len(), CATALOGUE.len());
    for spec in CATALOGUE {
        let msg = dbc
            .messages
            .iter()
            .find(|m| m.name == spec.name)
            .unwrap_or_else(|| panic!("{} missing from the DBC", spec.name));
        assert_eq!(msg.id, MessageId::Standard(spec.id), "{}", spec.name);
        assert_eq!(msg.size as usize, spec.len, "{} length", spec.name);
        assert_eq!(
            msg.transmitter.as_deref(),
            Some(spec.sender),
            "{} sender",
            spec.name
        );
        assert_eq!(
            msg.signals.len(),
            spec.signals.len(),
            "{} signal count",
            spec.name
        );
        for s in spec.signals {
            let d = msg
                .signals
                .iter()
                .find(|d| d.name == s.name)
                .unwrap_or_else(|| panic!("{}.{} missing from the DBC", spec.name, s.name));
            let what = format!("{}.{}", spec.name, s.name);
            assert_eq!(d.start_bit, u64::from(s.start), "{what} start bit");
            assert_eq!(d.size, u64::from(s.size), "{what} size");
            assert_eq!(d.byte_order, ByteOrder::LittleEndian, "{what} byte order");
            let signed = matches!(d.value_type, ValueType::Signed);
            assert_eq!(signed, s.signed, "{what} signedness");
            assert_eq!(d.factor, s.factor, "{what} factor");
            assert_eq!(d.offset, s.offset, "{what} offset");
            assert_eq!(number(&d.min), s.min, "{what} min");
            assert_eq!(number(&d.max), s.max, "{what} max");
            assert_eq!(d.unit, s.unit, "{what} unit");
            assert!(s.end_byte() <= spec.len, "{what} runs past the payload");
        }
    }
}

#[test]
fn signals_do_not_overlap_and_ranges_fit_their_bits() {
    for spec in CATALOGUE {
        let mut used = [false; 64];
        for s in spec.signals {
            for bit in s.start..s.start + s.size {
                assert!(
                    !used[bit as usize],
                    "{}.{} overlaps at bit {bit}",
                    spec.name, s.name
                );
                used[bit as usize] = true;
            }
            let (raw_min, raw_max) = if s.signed {
                (-(1i64 << (s.size - 1)), (1i64 << (s.size - 1)) - 1)
            } else {
                (0, (1i64 << s.size) - 1)
            };
            assert!(
                s.min >= s.physical(raw_min) - 1e-9,
                "{}.{} min",
                spec.name,
                s.name
            );
            assert!(
                s.max <= s.physical(raw_max) + 1e-9,
                "{}.{} max",
                spec.name,
                s.name
            );
        }
    }
}
