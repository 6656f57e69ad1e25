//! The SDO client (`canopen::client::SdoClient`) fed arbitrary server answers at arbitrary
//! (increasing) times, with transfers of its own started between them: every request it
//! sends is an 8-byte frame on the server's request COB-ID that a server can decode; a
//! transfer that ends leaves it idle; what ends is the transfer that was started.
#![no_main]

use canopen::client::{SdoClient, SdoDone};
use canopen::frame::cob;
use canopen::sdo::{Direction, SdoCommand};
use canopen::NodeId;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::Bytes;
use protocol::CanFrame;

const NODE: u8 = 0x10;
const TIMEOUT_NS: u64 = 100_000_000;

fn check_requests(frames: &[CanFrame]) {
    for f in frames {
        assert_eq!(f.id(), cob::SDO_RX + u16::from(NODE), "{f}");
        let d: [u8; 8] = f.data().try_into().expect("an SDO request has 8 bytes");
        assert!(
            SdoCommand::decode(Direction::ClientToServer, &d).is_ok(),
            "request {f} does not decode"
        );
    }
}

fuzz_target!(|data: &[u8]| {
    let mut client = SdoClient::new(NodeId::new(NODE).expect("a node-ID"), TIMEOUT_NS);
    let mut now_ns = 0u64;
    let mut out = vec![];
    // The transfer under way: (upload?, index, sub).
    let mut started: Option<(bool, u16, u8)> = None;
    let mut bytes = Bytes::new(data);
    while let Some(op) = bytes.u8() {
        out.clear();
        if !client.busy() {
            let (Some(index), Some(sub), Some(len)) = (bytes.u16(), bytes.u8(), bytes.u8()) else {
                break;
            };
            let upload = op & 1 == 0;
            let frame = if upload {
                client.upload(now_ns, index, sub)
            } else {
                // At least one byte, as `download` asks; long enough for several segments.
                let value: Vec<u8> = (0..=len % 40).collect();
                client.download(now_ns, index, sub, &value)
            };
            check_requests(&[frame]);
            started = Some((upload, index, sub));
            continue;
        }
        let Some(dt) = bytes.u32() else { break };
        now_ns += u64::from(dt);
        let ended = if op & 1 == 0 {
            let Some(answer) = bytes.block8() else { break };
            client.on_response(now_ns, &answer, &mut out)
        } else {
            client.poll(now_ns, &mut out).map(Err)
        };
        check_requests(&out);
        let Some(result) = ended else {
            continue;
        };
        assert!(
            !client.busy(),
            "{result:?} ended the transfer, yet the client is busy"
        );
        let (upload, index, sub) = started.take().expect("a transfer was under way");
        match result {
            Ok(SdoDone::Uploaded {
                index: i, sub: s, ..
            }) => {
                assert!(upload, "a download ended as an upload");
                assert_eq!((i, s), (index, sub));
            }
            Ok(SdoDone::Downloaded { index: i, sub: s }) => {
                assert!(!upload, "an upload ended as a download");
                assert_eq!((i, s), (index, sub));
            }
            Err(_) => {}
        }
    }
});
