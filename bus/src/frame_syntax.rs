//! The `ID#HEXDATA` frame syntax of `hil-can send` (cansend's, for classic frames with an
//! 11-bit ID): `080#00010203`, `7FF#`. What [`CanFrame`]'s `Display` prints reads back here.
//!
//! Text from the command line is checked character by character: only ASCII hex digits count
//! (no sign, no whitespace), so a typo is refused instead of becoming another frame.

use protocol::frame::MAX_STANDARD_ID;
use protocol::CanFrame;
use thiserror::Error;

/// Why a text is not a frame; each variant names the text and what in it was wrong.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameSyntaxError {
    #[error("frame '{text}' is not ID#HEXDATA (e.g. 080#00010203)")]
    NoSeparator { text: String },
    #[error("bad ID '{id}' in frame '{text}': expected 1 to 3 hex digits")]
    BadId { text: String, id: String },
    #[error("ID 0x{id:X} in frame '{text}' is not an 11-bit ID (at most 0x7FF)")]
    IdOutOfRange { text: String, id: u16 },
    #[error("odd number of hex digits ({digits}) in the data of frame '{text}'")]
    OddDigits { text: String, digits: usize },
    #[error("bad data in frame '{text}': '{character}' is not a hex digit")]
    BadData { text: String, character: char },
    #[error("frame '{text}' has {bytes} data bytes; a CAN frame has at most 8")]
    TooLong { text: String, bytes: usize },
}

fn hex_value(c: u8) -> Option<u8> {
    (c as char).to_digit(16).map(|d| d as u8)
}

/// The frame `text` names, e.g. `080#00010203`.
pub fn parse_frame(text: &str) -> Result<CanFrame, FrameSyntaxError> {
    let (id_text, data) = text
        .split_once('#')
        .ok_or_else(|| FrameSyntaxError::NoSeparator { text: text.into() })?;
    let bad_id = || FrameSyntaxError::BadId {
        text: text.into(),
        id: id_text.into(),
    };
    // Three hex digits hold every 11-bit ID; more would let a leading digit pass unseen.
    if id_text.is_empty() || id_text.len() > 3 {
        return Err(bad_id());
    }
    let mut id = 0u16;
    for c in id_text.bytes() {
        id = id * 16 + u16::from(hex_value(c).ok_or_else(bad_id)?);
    }
    if id > MAX_STANDARD_ID {
        return Err(FrameSyntaxError::IdOutOfRange {
            text: text.into(),
            id,
        });
    }
    // Digits are checked before pairing: a text that is not all ASCII cannot be split in
    // two-byte steps.
    if let Some(character) = data.chars().find(|c| !c.is_ascii_hexdigit()) {
        return Err(FrameSyntaxError::BadData {
            text: text.into(),
            character,
        });
    }
    if data.len() % 2 != 0 {
        return Err(FrameSyntaxError::OddDigits {
            text: text.into(),
            digits: data.len(),
        });
    }
    let bytes: Vec<u8> = data
        .as_bytes()
        .chunks_exact(2)
        .filter_map(|pair| Some(hex_value(pair[0])? * 16 + hex_value(pair[1])?))
        .collect();
    CanFrame::new(id, &bytes).ok_or_else(|| FrameSyntaxError::TooLong {
        text: text.into(),
        bytes: bytes.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_read_as_cansend_writes_them() {
        let f = parse_frame("080#00010203").unwrap();
        assert_eq!((f.id(), f.data()), (0x080, &[0, 1, 2, 3][..]));
        let f = parse_frame("7ff#").unwrap();
        assert_eq!((f.id(), f.data()), (0x7FF, &[][..]));
        assert_eq!(parse_frame("1#aB").unwrap().data(), &[0xAB]);
    }

    #[test]
    fn what_display_prints_reads_back() {
        let f = CanFrame::new(0x123, &[0xDE, 0xAD, 0xBE, 0xEF, 0, 1, 2, 3]).unwrap();
        assert_eq!(parse_frame(&f.to_string()), Ok(f));
    }

    /// Found by the `hil_can_frame` fuzz target: the old parser sliced the data in two-byte
    /// steps, which panics inside a multi-byte character (`000ٹ1` is 6 bytes, an even count;
    /// byte 3 starts the 2-byte `ٹ`).
    #[test]
    fn a_non_ascii_character_in_the_data_is_an_error_not_a_panic() {
        assert_eq!(
            parse_frame("080#000\u{679}1"),
            Err(FrameSyntaxError::BadData {
                text: "080#000\u{679}1".into(),
                character: '\u{679}'
            })
        );
    }

    /// `from_str_radix` takes a leading `+`: the old parser read `080#+1` as the byte 0x01.
    #[test]
    fn a_sign_is_not_a_hex_digit() {
        assert!(matches!(
            parse_frame("080#+1"),
            Err(FrameSyntaxError::BadData { character: '+', .. })
        ));
        assert!(matches!(
            parse_frame("+80#01"),
            Err(FrameSyntaxError::BadId { .. })
        ));
    }

    #[test]
    fn bad_frames_name_the_text_and_the_fault() {
        let e = |t: &str| parse_frame(t).unwrap_err().to_string();
        assert_eq!(
            e("08001"),
            "frame '08001' is not ID#HEXDATA (e.g. 080#00010203)"
        );
        assert_eq!(
            e("#01"),
            "bad ID '' in frame '#01': expected 1 to 3 hex digits"
        );
        assert_eq!(
            e("0080#01"),
            "bad ID '0080' in frame '0080#01': expected 1 to 3 hex digits"
        );
        assert_eq!(
            e("800#01"),
            "ID 0x800 in frame '800#01' is not an 11-bit ID (at most 0x7FF)"
        );
        assert_eq!(
            e("080#012"),
            "odd number of hex digits (3) in the data of frame '080#012'"
        );
        assert_eq!(
            e("080#0g"),
            "bad data in frame '080#0g': 'g' is not a hex digit"
        );
        assert_eq!(
            e("080#000102030405060708"),
            "frame '080#000102030405060708' has 9 data bytes; a CAN frame has at most 8"
        );
    }
}
