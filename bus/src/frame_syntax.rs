//! The `ID#HEXDATA` frame syntax of `hil-can send` (cansend's, for classic frames with an
//! 11-bit ID): `080#00010203`, `7FF#`. What [`CanFrame`]'s `Display` prints reads back here.
//! In the library, not the tool, so that it can be fuzzed.

use protocol::CanFrame;
use thiserror::Error;

/// Why a text is not a frame; each variant names the text.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameSyntaxError {
    #[error("frame '{text}' is not ID#HEXDATA")]
    NoSeparator { text: String },
    #[error("bad ID in frame '{text}'")]
    BadId { text: String },
    #[error("odd number of hex digits in frame '{text}'")]
    OddDigits { text: String },
    #[error("bad data in frame '{text}'")]
    BadData { text: String },
    #[error("frame '{text}' out of range (11-bit ID, at most 8 bytes)")]
    OutOfRange { text: String },
}

/// The frame `text` names, e.g. `080#00010203`.
pub fn parse_frame(text: &str) -> Result<CanFrame, FrameSyntaxError> {
    let (id, data) = text
        .split_once('#')
        .ok_or_else(|| FrameSyntaxError::NoSeparator { text: text.into() })?;
    let id =
        u16::from_str_radix(id, 16).map_err(|_| FrameSyntaxError::BadId { text: text.into() })?;
    if data.len() % 2 != 0 {
        return Err(FrameSyntaxError::OddDigits { text: text.into() });
    }
    let bytes = (0..data.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&data[i..i + 2], 16))
        .collect::<Result<Vec<u8>, _>>()
        .map_err(|_| FrameSyntaxError::BadData { text: text.into() })?;
    CanFrame::new(id, &bytes).ok_or_else(|| FrameSyntaxError::OutOfRange { text: text.into() })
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
    }

    #[test]
    fn what_display_prints_reads_back() {
        let f = CanFrame::new(0x123, &[0xDE, 0xAD, 0xBE, 0xEF, 0, 1, 2, 3]).unwrap();
        assert_eq!(parse_frame(&f.to_string()), Ok(f));
    }
}
