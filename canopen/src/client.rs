//! An SDO client, sans-IO: one transfer at a time with one server, expedited or segmented,
//! upload (read) or download (write). Requests go out as frames, the server's responses come
//! in as their 8 bytes, and the time is passed in: a server silent for the timeout ends the
//! transfer with an abort of our own (0x05040000), as CiA 301 asks of the client.

use crate::frame::{CanopenMessage, NodeId};
use crate::sdo::{AbortCode, Direction, Initiate, SdoCommand, Segment, MAX_SEGMENTED_BYTES};
use protocol::CanFrame;

/// A transfer that completed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoDone {
    /// The value read.
    Uploaded {
        index: u16,
        sub: u8,
        data: Vec<u8>,
    },
    Downloaded {
        index: u16,
        sub: u8,
    },
}

/// A transfer that failed, with the node, the object and the abort code.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SdoError {
    /// The server aborted the transfer.
    #[error("node {node}, object 0x{index:04X} sub {sub}: the device aborted the SDO transfer with {code}")]
    Aborted {
        node: NodeId,
        index: u16,
        sub: u8,
        code: AbortCode,
    },
    /// This client aborted it (no answer in time, a toggle bit not alternated, an answer
    /// that does not fit the request); the abort frame went out.
    #[error("node {node}, object 0x{index:04X} sub {sub}: SDO transfer aborted by the controller with {code}")]
    AbortedByClient {
        node: NodeId,
        index: u16,
        sub: u8,
        code: AbortCode,
    },
}

impl SdoError {
    pub fn code(&self) -> AbortCode {
        match self {
            Self::Aborted { code, .. } | Self::AbortedByClient { code, .. } => *code,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Transfer {
    Idle,
    /// Waiting for the initiate response of a read.
    UploadInitiated,
    /// Reading segments; `toggle` is the one requested last.
    UploadSegments {
        toggle: bool,
        size: Option<u32>,
        data: Vec<u8>,
    },
    /// Waiting for the initiate response of a write of `data` (segmented when longer than 4).
    DownloadInitiated {
        data: Vec<u8>,
    },
    /// `sent` bytes of `data` are in segments sent; the last one carried `toggle`.
    DownloadSegments {
        toggle: bool,
        data: Vec<u8>,
        sent: usize,
    },
}

/// The client side of one server's SDO channel (0x600 + node out, 0x580 + node in).
#[derive(Debug, Clone)]
pub struct SdoClient {
    node: NodeId,
    timeout_ns: u64,
    index: u16,
    sub: u8,
    deadline_ns: u64,
    transfer: Transfer,
}

impl SdoClient {
    pub fn new(node: NodeId, timeout_ns: u64) -> Self {
        Self {
            node,
            timeout_ns,
            index: 0,
            sub: 0,
            deadline_ns: 0,
            transfer: Transfer::Idle,
        }
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    /// When the transfer under way times out.
    pub fn deadline_ns(&self) -> Option<u64> {
        self.busy().then_some(self.deadline_ns)
    }

    /// A transfer is under way.
    pub fn busy(&self) -> bool {
        self.transfer != Transfer::Idle
    }

    fn request(&mut self, now_ns: u64, command: SdoCommand) -> CanFrame {
        self.deadline_ns = now_ns + self.timeout_ns;
        CanopenMessage::SdoRequest {
            node: self.node,
            data: command.encode(),
        }
        .encode()
    }

    /// Read `index:sub`: the initiate request to send.
    pub fn upload(&mut self, now_ns: u64, index: u16, sub: u8) -> CanFrame {
        debug_assert!(!self.busy(), "one transfer at a time");
        (self.index, self.sub) = (index, sub);
        self.transfer = Transfer::UploadInitiated;
        self.request(now_ns, SdoCommand::InitiateUpload { index, sub })
    }

    /// Write `data` (at least one byte) to `index:sub`: the initiate request to send,
    /// expedited up to 4 bytes, segmented beyond.
    pub fn download(&mut self, now_ns: u64, index: u16, sub: u8, data: &[u8]) -> CanFrame {
        debug_assert!(!self.busy(), "one transfer at a time");
        (self.index, self.sub) = (index, sub);
        let initiate = Initiate::expedited(data).unwrap_or(Initiate::Segmented {
            size: Some(data.len() as u32),
        });
        self.transfer = Transfer::DownloadInitiated {
            data: data.to_vec(),
        };
        self.request(
            now_ns,
            SdoCommand::InitiateDownload {
                index,
                sub,
                initiate,
            },
        )
    }

    /// Abort the transfer with `code`: the abort frame into `out`, the error out.
    fn abort(&mut self, code: AbortCode, out: &mut Vec<CanFrame>) -> SdoError {
        let (index, sub) = (self.index, self.sub);
        out.push(self.request(0, SdoCommand::Abort { index, sub, code }));
        self.transfer = Transfer::Idle;
        SdoError::AbortedByClient {
            node: self.node,
            index,
            sub,
            code,
        }
    }

    /// The time is `now_ns`: a transfer whose server stayed silent past the timeout is
    /// aborted.
    pub fn poll(&mut self, now_ns: u64, out: &mut Vec<CanFrame>) -> Option<SdoError> {
        (self.busy() && now_ns >= self.deadline_ns).then(|| self.abort(AbortCode::TIMEOUT, out))
    }

    /// The server's response `data` (a frame on 0x580 + node) at `now_ns`: the next request
    /// into `out`, and the transfer's end when it ends. A response with no transfer under way
    /// is ignored.
    pub fn on_response(
        &mut self,
        now_ns: u64,
        data: &[u8; 8],
        out: &mut Vec<CanFrame>,
    ) -> Option<Result<SdoDone, SdoError>> {
        if !self.busy() {
            return None;
        }
        let command = match SdoCommand::decode(Direction::ServerToClient, data) {
            Ok(c) => c,
            Err(_) => return Some(Err(self.abort(AbortCode::BAD_COMMAND, out))),
        };
        let (index, sub) = (self.index, self.sub);
        let ours = |i: u16, s: u8| i == index && s == sub;
        let transfer = std::mem::replace(&mut self.transfer, Transfer::Idle);
        match (transfer, command) {
            (_, SdoCommand::Abort { code, .. }) => Some(Err(SdoError::Aborted {
                node: self.node,
                index,
                sub,
                code,
            })),
            (
                Transfer::UploadInitiated,
                SdoCommand::InitiateUploadResponse {
                    index: i,
                    sub: s,
                    initiate,
                },
            ) if ours(i, s) => match initiate {
                Initiate::Expedited { .. } => Some(Ok(SdoDone::Uploaded {
                    index,
                    sub,
                    data: initiate.expedited_bytes().expect("expedited").to_vec(),
                })),
                Initiate::Segmented { size }
                    if size.is_some_and(|s| s as usize > MAX_SEGMENTED_BYTES) =>
                {
                    Some(Err(self.abort(AbortCode::OUT_OF_MEMORY, out)))
                }
                Initiate::Segmented { size } => {
                    self.transfer = Transfer::UploadSegments {
                        toggle: false,
                        size,
                        data: Vec::new(),
                    };
                    out.push(
                        self.request(now_ns, SdoCommand::UploadSegmentRequest { toggle: false }),
                    );
                    None
                }
            },
            (
                Transfer::UploadSegments {
                    toggle,
                    size,
                    mut data,
                },
                SdoCommand::UploadSegment(seg),
            ) => {
                if seg.toggle != toggle {
                    return Some(Err(self.abort(AbortCode::TOGGLE_BIT, out)));
                }
                if data.len() + seg.bytes().len() > MAX_SEGMENTED_BYTES {
                    return Some(Err(self.abort(AbortCode::OUT_OF_MEMORY, out)));
                }
                data.extend_from_slice(seg.bytes());
                if !seg.last {
                    self.transfer = Transfer::UploadSegments {
                        toggle: !toggle,
                        size,
                        data,
                    };
                    out.push(
                        self.request(now_ns, SdoCommand::UploadSegmentRequest { toggle: !toggle }),
                    );
                    return None;
                }
                if size.is_some_and(|s| s as usize != data.len()) {
                    return Some(Err(self.abort(AbortCode::LENGTH_MISMATCH, out)));
                }
                Some(Ok(SdoDone::Uploaded { index, sub, data }))
            }
            (
                Transfer::DownloadInitiated { data },
                SdoCommand::InitiateDownloadResponse { index: i, sub: s },
            ) if ours(i, s) => {
                if data.len() <= 4 {
                    return Some(Ok(SdoDone::Downloaded { index, sub }));
                }
                self.next_segment(now_ns, false, data, 0, out);
                None
            }
            (
                Transfer::DownloadSegments { toggle, data, sent },
                SdoCommand::DownloadSegmentResponse { toggle: t },
            ) => {
                if t != toggle {
                    return Some(Err(self.abort(AbortCode::TOGGLE_BIT, out)));
                }
                if sent == data.len() {
                    return Some(Ok(SdoDone::Downloaded { index, sub }));
                }
                self.next_segment(now_ns, !toggle, data, sent, out);
                None
            }
            // An answer that does not belong to the request.
            _ => Some(Err(self.abort(AbortCode::BAD_COMMAND, out))),
        }
    }

    fn next_segment(
        &mut self,
        now_ns: u64,
        toggle: bool,
        data: Vec<u8>,
        from: usize,
        out: &mut Vec<CanFrame>,
    ) {
        let to = (from + 7).min(data.len());
        let seg = Segment::new(toggle, &data[from..to], to == data.len()).expect("7 bytes");
        out.push(self.request(now_ns, SdoCommand::DownloadSegment(seg)));
        self.transfer = Transfer::DownloadSegments {
            toggle,
            data,
            sent: to,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NODE: u8 = 0x10;
    const TIMEOUT: u64 = 100_000_000;

    fn client() -> SdoClient {
        SdoClient::new(NodeId::new(NODE).unwrap(), TIMEOUT)
    }

    fn request(f: &CanFrame) -> [u8; 8] {
        assert_eq!(f.id(), 0x600 + u16::from(NODE));
        f.data().try_into().unwrap()
    }

    #[test]
    fn an_expedited_read_is_one_request_and_one_answer() {
        let mut c = client();
        let mut out = vec![];
        // CiA 301: ccs 2 = 0x40, index little-endian, sub.
        assert_eq!(
            request(&c.upload(0, 0x1000, 0)),
            [0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]
        );
        // scs 2, expedited, size indicated, n = 0: 0x43.
        let done = c.on_response(
            5,
            &[0x43, 0x00, 0x10, 0x00, 0x91, 0x01, 0x08, 0x00],
            &mut out,
        );
        assert_eq!(
            done,
            Some(Ok(SdoDone::Uploaded {
                index: 0x1000,
                sub: 0,
                data: vec![0x91, 0x01, 0x08, 0x00]
            }))
        );
        assert!(out.is_empty() && !c.busy());
    }

    #[test]
    fn an_expedited_write_of_two_bytes_says_its_size() {
        let mut c = client();
        let mut out = vec![];
        // ccs 1, n = 2, e = 1, s = 1: 0x2B.
        assert_eq!(
            request(&c.download(0, 0x1017, 0, &100u16.to_le_bytes())),
            [0x2B, 0x17, 0x10, 0x00, 100, 0, 0, 0]
        );
        let done = c.on_response(1, &[0x60, 0x17, 0x10, 0x00, 0, 0, 0, 0], &mut out);
        assert_eq!(
            done,
            Some(Ok(SdoDone::Downloaded {
                index: 0x1017,
                sub: 0
            }))
        );
    }

    #[test]
    fn a_segmented_read_alternates_the_toggle_and_joins_the_segments() {
        let mut c = client();
        let mut out = vec![];
        c.upload(0, 0x1008, 0);
        // Segmented, size 10 indicated: 0x41.
        assert_eq!(
            c.on_response(1, &[0x41, 0x08, 0x10, 0x00, 10, 0, 0, 0], &mut out),
            None
        );
        assert_eq!(request(&out.remove(0)), [0x60, 0, 0, 0, 0, 0, 0, 0]);
        // Toggle 0, 7 bytes, not last: 0x00.
        assert_eq!(
            c.on_response(
                2,
                &[0x00, b'p', b'a', b'n', b't', b'o', b'g', b'r'],
                &mut out
            ),
            None
        );
        assert_eq!(request(&out.remove(0)), [0x70, 0, 0, 0, 0, 0, 0, 0]);
        // Toggle 1, 3 bytes (n = 4), last: 0x19.
        let done = c.on_response(3, &[0x19, b'a', b'p', b'h', 0, 0, 0, 0], &mut out);
        assert_eq!(
            done,
            Some(Ok(SdoDone::Uploaded {
                index: 0x1008,
                sub: 0,
                data: b"pantograph".to_vec()
            }))
        );
    }

    #[test]
    fn a_segment_with_the_wrong_toggle_is_aborted_with_the_toggle_code() {
        let mut c = client();
        let mut out = vec![];
        c.upload(0, 0x1008, 0);
        c.on_response(1, &[0x41, 0x08, 0x10, 0x00, 10, 0, 0, 0], &mut out);
        out.clear();
        // Toggle 1 where 0 was asked for.
        let done = c.on_response(2, &[0x10, 1, 2, 3, 4, 5, 6, 7], &mut out);
        assert!(matches!(
            done,
            Some(Err(SdoError::AbortedByClient { code, index: 0x1008, .. })) if code == AbortCode::TOGGLE_BIT
        ));
        // The abort (cs 4) with 0x05030000 little-endian.
        assert_eq!(
            request(&out[0]),
            [0x80, 0x08, 0x10, 0x00, 0x00, 0x00, 0x03, 0x05]
        );
    }

    #[test]
    fn a_segmented_read_without_end_is_aborted_at_the_limit() {
        let mut c = client();
        let mut out = vec![];
        let aborted = |done: Option<Result<SdoDone, SdoError>>| {
            matches!(
                done,
                Some(Err(SdoError::AbortedByClient { code, .. })) if code == AbortCode::OUT_OF_MEMORY
            )
        };
        // A larger size indicated is refused at once.
        c.upload(0, 0x1008, 0);
        let size = (MAX_SEGMENTED_BYTES as u32 + 1).to_le_bytes();
        let done = c.on_response(
            1,
            &[0x41, 0x08, 0x10, 0x00, size[0], size[1], size[2], size[3]],
            &mut out,
        );
        assert!(aborted(done));
        // No size, then 7-byte segments that never say last: the one past the limit aborts.
        c.upload(0, 0x1008, 0);
        out.clear();
        assert_eq!(
            c.on_response(1, &[0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0], &mut out),
            None
        );
        let fit = MAX_SEGMENTED_BYTES / 7;
        for k in 0..=fit {
            let toggle = (k % 2) as u8;
            let done = c.on_response(2, &[toggle << 4, 1, 2, 3, 4, 5, 6, 7], &mut out);
            if k < fit {
                assert_eq!(done, None, "segment {k}");
            } else {
                assert!(aborted(done), "segment {k}");
            }
        }
        assert!(!c.busy());
    }

    #[test]
    fn a_segmented_write_sends_seven_bytes_a_segment_and_marks_the_last() {
        let mut c = client();
        let mut out = vec![];
        // 9 bytes: segmented, size indicated (0x21).
        let data = b"123456789";
        assert_eq!(
            request(&c.download(0, 0x1008, 0, data)),
            [0x21, 0x08, 0x10, 0x00, 9, 0, 0, 0]
        );
        c.on_response(1, &[0x60, 0x08, 0x10, 0x00, 0, 0, 0, 0], &mut out);
        // Toggle 0, 7 bytes, not last: 0x00.
        assert_eq!(
            request(&out.remove(0)),
            [0x00, b'1', b'2', b'3', b'4', b'5', b'6', b'7']
        );
        assert_eq!(
            c.on_response(2, &[0x20, 0, 0, 0, 0, 0, 0, 0], &mut out),
            None
        );
        // Toggle 1, 2 bytes (n = 5), last: 0x10 | 5 << 1 | 1 = 0x1B.
        assert_eq!(request(&out.remove(0)), [0x1B, b'8', b'9', 0, 0, 0, 0, 0]);
        assert_eq!(
            c.on_response(3, &[0x30, 0, 0, 0, 0, 0, 0, 0], &mut out),
            Some(Ok(SdoDone::Downloaded {
                index: 0x1008,
                sub: 0
            }))
        );
    }

    #[test]
    fn the_devices_abort_names_node_object_and_code() {
        let mut c = client();
        let mut out = vec![];
        c.download(0, 0x6443, 1, &[0]);
        let err = c
            .on_response(
                1,
                &[0x80, 0x43, 0x64, 0x01, 0x30, 0x00, 0x09, 0x06],
                &mut out,
            )
            .unwrap()
            .unwrap_err();
        assert_eq!(err.code(), AbortCode::VALUE_RANGE);
        assert_eq!(
            err.to_string(),
            "node 0x10, object 0x6443 sub 1: the device aborted the SDO transfer with 0x06090030 (invalid value for parameter)"
        );
        assert!(out.is_empty(), "no abort answers an abort");
    }

    #[test]
    fn a_silent_server_times_out_with_an_abort_of_ours() {
        let mut c = client();
        let mut out = vec![];
        c.upload(1_000, 0x1018, 1);
        assert_eq!(c.poll(1_000 + TIMEOUT - 1, &mut out), None);
        let err = c.poll(1_000 + TIMEOUT, &mut out).unwrap();
        assert_eq!(err.code(), AbortCode::TIMEOUT);
        assert_eq!(
            request(&out[0]),
            [0x80, 0x18, 0x10, 0x01, 0x00, 0x00, 0x04, 0x05]
        );
        assert!(!c.busy());
        // A late answer is ignored.
        assert_eq!(
            c.on_response(2, &[0x43, 0x18, 0x10, 0x01, 1, 0, 0, 0], &mut out),
            None
        );
    }

    #[test]
    fn an_answer_for_another_object_is_refused() {
        let mut c = client();
        let mut out = vec![];
        c.upload(0, 0x1000, 0);
        let done = c.on_response(1, &[0x43, 0x18, 0x10, 0x00, 1, 0, 0, 0], &mut out);
        assert!(matches!(
            done,
            Some(Err(SdoError::AbortedByClient { code, .. })) if code == AbortCode::BAD_COMMAND
        ));
    }
}
