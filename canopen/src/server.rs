//! An SDO server (CiA 301, 7.2.4): expedited and segmented upload and download over what a
//! device exposes, sans-IO: one request's 8 bytes in, at most one response's 8 bytes out.

use crate::sdo::{AbortCode, Direction, Initiate, SdoCommand, Segment, MAX_SEGMENTED_BYTES};

/// What an SDO server serves: a device's object dictionary behind its own rules (e.g. no PDO
/// mapping change while the PDO is valid).
pub trait SdoTarget {
    /// The value of `index:sub`.
    fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, AbortCode>;
    /// Whether `index:sub` exists and may be written at all (checked before a segmented
    /// download starts).
    fn may_download(&self, index: u16, sub: u8) -> Result<(), AbortCode>;
    /// Write `bytes` to `index:sub`.
    fn download(&mut self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), AbortCode>;
    /// The size of a fixed-size value at `index:sub`, for an expedited download that does not
    /// indicate its size.
    fn size_of(&self, index: u16, sub: u8) -> Option<usize>;
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Transfer {
    Idle,
    Upload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        sent: usize,
        toggle: bool,
    },
    Download {
        index: u16,
        sub: u8,
        size: Option<u32>,
        data: Vec<u8>,
        toggle: bool,
    },
}

/// One SDO server channel and its transfer in progress.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SdoServer {
    transfer: Transfer,
}

impl Default for SdoServer {
    fn default() -> Self {
        Self::new()
    }
}

fn abort(index: u16, sub: u8, code: AbortCode) -> SdoCommand {
    SdoCommand::Abort { index, sub, code }
}

impl SdoServer {
    pub fn new() -> Self {
        Self {
            transfer: Transfer::Idle,
        }
    }

    /// Forget a transfer in progress (a reset).
    pub fn reset(&mut self) {
        self.transfer = Transfer::Idle;
    }

    /// The response to one request (none to a client's abort).
    pub fn on_request(&mut self, request: &[u8; 8], target: &mut dyn SdoTarget) -> Option<[u8; 8]> {
        let response = match SdoCommand::decode(Direction::ClientToServer, request) {
            Ok(command) => self.serve(command, target)?,
            Err(_) => {
                self.transfer = Transfer::Idle;
                let index = u16::from_le_bytes([request[1], request[2]]);
                abort(index, request[3], AbortCode::BAD_COMMAND)
            }
        };
        if matches!(response, SdoCommand::Abort { .. }) {
            self.transfer = Transfer::Idle;
        }
        Some(response.encode())
    }

    fn serve(&mut self, command: SdoCommand, target: &mut dyn SdoTarget) -> Option<SdoCommand> {
        Some(match command {
            SdoCommand::InitiateUpload { index, sub } => match target.upload(index, sub) {
                Err(code) => abort(index, sub, code),
                Ok(data) if data.len() <= 4 && !data.is_empty() => {
                    self.transfer = Transfer::Idle;
                    SdoCommand::InitiateUploadResponse {
                        index,
                        sub,
                        initiate: Initiate::expedited(&data).expect("1 to 4 bytes"),
                    }
                }
                Ok(data) => {
                    let size = data.len() as u32;
                    self.transfer = Transfer::Upload {
                        index,
                        sub,
                        data,
                        sent: 0,
                        toggle: false,
                    };
                    SdoCommand::InitiateUploadResponse {
                        index,
                        sub,
                        initiate: Initiate::Segmented { size: Some(size) },
                    }
                }
            },
            SdoCommand::UploadSegmentRequest { toggle } => {
                let Transfer::Upload {
                    index,
                    sub,
                    data,
                    sent,
                    toggle: expected,
                } = &mut self.transfer
                else {
                    return Some(abort(0, 0, AbortCode::BAD_COMMAND));
                };
                if toggle != *expected {
                    return Some(abort(*index, *sub, AbortCode::TOGGLE_BIT));
                }
                let end = (*sent + 7).min(data.len());
                let last = end == data.len();
                let segment = Segment::new(toggle, &data[*sent..end], last).expect("7 bytes");
                *sent = end;
                *expected = !toggle;
                if last {
                    self.transfer = Transfer::Idle;
                }
                SdoCommand::UploadSegment(segment)
            }
            SdoCommand::InitiateDownload {
                index,
                sub,
                initiate,
            } => match initiate {
                Initiate::Expedited {
                    data,
                    len,
                    size_indicated,
                } => {
                    self.transfer = Transfer::Idle;
                    let len = if size_indicated {
                        usize::from(len)
                    } else {
                        target.size_of(index, sub).unwrap_or(4).min(4)
                    };
                    match target.download(index, sub, &data[..len]) {
                        Ok(()) => SdoCommand::InitiateDownloadResponse { index, sub },
                        Err(code) => abort(index, sub, code),
                    }
                }
                Initiate::Segmented { size } => match target.may_download(index, sub) {
                    Err(code) => abort(index, sub, code),
                    Ok(()) if size.is_some_and(|s| s as usize > MAX_SEGMENTED_BYTES) => {
                        abort(index, sub, AbortCode::OUT_OF_MEMORY)
                    }
                    Ok(()) => {
                        self.transfer = Transfer::Download {
                            index,
                            sub,
                            size,
                            data: vec![],
                            toggle: false,
                        };
                        SdoCommand::InitiateDownloadResponse { index, sub }
                    }
                },
            },
            SdoCommand::DownloadSegment(segment) => {
                let Transfer::Download {
                    index,
                    sub,
                    size,
                    data,
                    toggle,
                } = &mut self.transfer
                else {
                    return Some(abort(0, 0, AbortCode::BAD_COMMAND));
                };
                let (index, sub) = (*index, *sub);
                if segment.toggle != *toggle {
                    return Some(abort(index, sub, AbortCode::TOGGLE_BIT));
                }
                if data.len() + segment.bytes().len() > MAX_SEGMENTED_BYTES {
                    self.transfer = Transfer::Idle;
                    return Some(abort(index, sub, AbortCode::OUT_OF_MEMORY));
                }
                data.extend_from_slice(segment.bytes());
                *toggle = !*toggle;
                if segment.last {
                    let (size, data) = (*size, std::mem::take(data));
                    self.transfer = Transfer::Idle;
                    if size.is_some_and(|s| s as usize != data.len()) {
                        return Some(abort(index, sub, AbortCode::LENGTH_MISMATCH));
                    }
                    if let Err(code) = target.download(index, sub, &data) {
                        return Some(abort(index, sub, code));
                    }
                }
                SdoCommand::DownloadSegmentResponse {
                    toggle: segment.toggle,
                }
            }
            SdoCommand::Abort { .. } => {
                self.transfer = Transfer::Idle;
                return None;
            }
            // Server-to-client commands do not decode in this direction.
            _ => abort(0, 0, AbortCode::BAD_COMMAND),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::ObjectDictionary;

    struct Od(ObjectDictionary);

    impl SdoTarget for Od {
        fn upload(&self, index: u16, sub: u8) -> Result<Vec<u8>, AbortCode> {
            self.0.read(index, sub).map(<[u8]>::to_vec)
        }
        fn may_download(&self, index: u16, sub: u8) -> Result<(), AbortCode> {
            self.0.check_writable(index, sub).map(|_| ())
        }
        fn download(&mut self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), AbortCode> {
            self.0.write(index, sub, bytes)
        }
        fn size_of(&self, index: u16, sub: u8) -> Option<usize> {
            self.0.entry(index, sub).ok()?.data_type.size()
        }
    }

    fn target() -> Od {
        Od(crate::od::test_dictionary())
    }

    fn ask(s: &mut SdoServer, t: &mut Od, request: [u8; 8]) -> [u8; 8] {
        s.on_request(&request, t).expect("a response")
    }

    #[test]
    fn expedited_upload_and_download_are_cia_301s_bytes() {
        let (mut s, mut t) = (SdoServer::new(), target());
        assert_eq!(
            ask(&mut s, &mut t, [0x40, 0x00, 0x10, 0, 0, 0, 0, 0]),
            [0x43, 0x00, 0x10, 0x00, 0x91, 0x01, 0x08, 0x00]
        );
        // 100 ms to 0x1017 (2 bytes, 0x2B), confirmed by 0x60.
        assert_eq!(
            ask(&mut s, &mut t, [0x2B, 0x17, 0x10, 0, 100, 0, 0, 0]),
            [0x60, 0x17, 0x10, 0, 0, 0, 0, 0]
        );
        assert_eq!(t.0.number(0x1017, 0), Some(100));
        // Size not indicated (0x22): the object's 2 bytes are taken.
        assert_eq!(
            ask(&mut s, &mut t, [0x22, 0x17, 0x10, 0, 50, 0, 0xEE, 0xEE]),
            [0x60, 0x17, 0x10, 0, 0, 0, 0, 0]
        );
        assert_eq!(t.0.number(0x1017, 0), Some(50));
    }

    #[test]
    fn a_segmented_download_without_end_is_aborted_at_the_limit_not_kept_in_memory() {
        let (mut s, mut t) = (SdoServer::new(), target());
        let code = |r: [u8; 8]| (r[0], u32::from_le_bytes([r[4], r[5], r[6], r[7]]));
        // A larger size indicated is refused at once (0x21: segmented, size indicated).
        let too_big = (MAX_SEGMENTED_BYTES as u32 + 1).to_le_bytes();
        let r = ask(
            &mut s,
            &mut t,
            [
                0x21, 0x00, 0x20, 0, too_big[0], too_big[1], too_big[2], too_big[3],
            ],
        );
        assert_eq!(code(r), (0x80, 0x0504_0005));
        // Without a size (0x20), 7-byte segments that never say last: each is confirmed while
        // the bytes fit, and the one that would pass the limit is aborted.
        assert_eq!(
            ask(&mut s, &mut t, [0x20, 0x00, 0x20, 0, 0, 0, 0, 0])[0],
            0x60
        );
        let fit = MAX_SEGMENTED_BYTES / 7;
        for k in 0..=fit {
            let toggle = (k % 2) as u8;
            let r = ask(&mut s, &mut t, [toggle << 4, 1, 2, 3, 4, 5, 6, 7]);
            if k < fit {
                assert_eq!(r[0], 0x20 | toggle << 4, "segment {k}");
            } else {
                assert_eq!(code(r), (0x80, 0x0504_0005), "segment {k}");
            }
        }
        // The transfer is over: a next segment is no transfer's.
        let r = ask(&mut s, &mut t, [0x10, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(code(r), (0x80, 0x0504_0001));
    }

    #[test]
    fn aborts_carry_the_object_and_cia_301s_code() {
        let (mut s, mut t) = (SdoServer::new(), target());
        let code = |r: [u8; 8]| {
            assert_eq!(r[0], 0x80);
            u32::from_le_bytes([r[4], r[5], r[6], r[7]])
        };
        // Unknown object, unknown sub-index, read-only, wrong lengths.
        let r = ask(&mut s, &mut t, [0x40, 0x00, 0x30, 0, 0, 0, 0, 0]);
        assert_eq!(r[1..4], [0x00, 0x30, 0x00]);
        assert_eq!(code(r), 0x0602_0000);
        assert_eq!(
            code(ask(&mut s, &mut t, [0x40, 0x00, 0x10, 1, 0, 0, 0, 0])),
            0x0609_0011
        );
        assert_eq!(
            code(ask(&mut s, &mut t, [0x23, 0x00, 0x10, 0, 1, 2, 3, 4])),
            0x0601_0002
        );
        assert_eq!(
            code(ask(&mut s, &mut t, [0x23, 0x17, 0x10, 0, 1, 2, 3, 4])),
            0x0607_0012
        );
        assert_eq!(
            code(ask(&mut s, &mut t, [0x2F, 0x17, 0x10, 0, 1, 0, 0, 0])),
            0x0607_0013
        );
        // A block upload (ccs 5) and a segment request with no transfer: bad command.
        assert_eq!(
            code(ask(&mut s, &mut t, [0xA0, 0x00, 0x10, 0, 0, 0, 0, 0])),
            0x0504_0001
        );
        assert_eq!(
            code(ask(&mut s, &mut t, [0x60, 0, 0, 0, 0, 0, 0, 0])),
            0x0504_0001
        );
        // A client's abort gets no answer.
        assert_eq!(s.on_request(&[0x80, 0, 0x10, 0, 0, 0, 0, 5], &mut t), None);
    }

    #[test]
    fn segmented_upload_of_the_device_name() {
        let (mut s, mut t) = (SdoServer::new(), target());
        // 13 bytes: initiate response 0x41 with the size, then 7 bytes (0x00, more), then 6
        // (toggle 1, n = 1, last: 0x13).
        assert_eq!(
            ask(&mut s, &mut t, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]),
            [0x41, 0x08, 0x10, 0, 13, 0, 0, 0]
        );
        assert_eq!(
            ask(&mut s, &mut t, [0x60, 0, 0, 0, 0, 0, 0, 0]),
            [0x00, b'p', b'a', b'n', b't', b'o', b'g', b'r']
        );
        assert_eq!(
            ask(&mut s, &mut t, [0x70, 0, 0, 0, 0, 0, 0, 0]),
            [0x13, b'a', b'p', b'h', b' ', b'i', b'o', 0]
        );
        // A wrong toggle aborts the transfer (0x05030000).
        ask(&mut s, &mut t, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0]);
        let r = ask(&mut s, &mut t, [0x70, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(r, [0x80, 0x08, 0x10, 0, 0x00, 0x00, 0x03, 0x05]);
    }

    #[test]
    fn segmented_download_checks_toggle_and_size() {
        let (mut s, mut t) = (SdoServer::new(), target());
        // 9 bytes "hello pan": initiate 0x21 with the size, segments 0x00 (7) and 0x1B (2, last).
        assert_eq!(
            ask(&mut s, &mut t, [0x21, 0x00, 0x20, 0, 9, 0, 0, 0]),
            [0x60, 0x00, 0x20, 0, 0, 0, 0, 0]
        );
        assert_eq!(
            ask(
                &mut s,
                &mut t,
                [0x00, b'h', b'e', b'l', b'l', b'o', b' ', b'p']
            ),
            [0x20, 0, 0, 0, 0, 0, 0, 0]
        );
        assert_eq!(
            ask(&mut s, &mut t, [0x1B, b'a', b'n', 0, 0, 0, 0, 0]),
            [0x30, 0, 0, 0, 0, 0, 0, 0]
        );
        assert_eq!(t.0.read(0x2000, 0), Ok(&b"hello pan"[..]));
        // Fewer bytes than indicated: 0x06070010.
        ask(&mut s, &mut t, [0x21, 0x00, 0x20, 0, 9, 0, 0, 0]);
        let r = ask(&mut s, &mut t, [0x0B, b'a', b'n', 0, 0, 0, 0, 0]);
        assert_eq!(r, [0x80, 0x00, 0x20, 0, 0x10, 0x00, 0x07, 0x06]);
        // A repeated toggle: 0x05030000.
        ask(&mut s, &mut t, [0x21, 0x00, 0x20, 0, 14, 0, 0, 0]);
        ask(&mut s, &mut t, [0x00, 1, 2, 3, 4, 5, 6, 7]);
        let r = ask(&mut s, &mut t, [0x01, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(r, [0x80, 0x00, 0x20, 0, 0x00, 0x00, 0x03, 0x05]);
        // A segmented download to a read-only object is refused at its start.
        let r = ask(&mut s, &mut t, [0x21, 0x08, 0x10, 0, 9, 0, 0, 0]);
        assert_eq!(r, [0x80, 0x08, 0x10, 0, 0x02, 0x00, 0x01, 0x06]);
    }
}
