//! The device side of CANopen (`canopen::device::Device`, with its SDO server) fed sequences
//! of arbitrary frames at arbitrary (increasing) node times, SYNCs between: the plant's I/O
//! module as the emulator builds it. Every request it serves gets exactly one answer, and
//! every answer is an 8-byte frame on its SDO response COB-ID that a client can decode.
#![no_main]

use canopen::device::Device;
use canopen::frame::cob;
use canopen::nmt::SlaveState;
use canopen::sdo::{Direction, SdoCommand};
use canopen::DeviceMap;
use libfuzzer_sys::fuzz_target;
use pantograph_fuzz::Bytes;
use protocol::CanFrame;

fuzz_target!(|data: &[u8]| {
    let map = DeviceMap::default();
    let mut device = Device::new(map.io_node(), plant_emulator::canopen::io_module_od(&map));
    let node = u16::from(map.io_node().get());
    let (mut out, mut events) = (vec![], vec![]);
    let mut now_ns = 0u64;
    device.boot(now_ns, &mut out);
    let mut bytes = Bytes::new(data);
    while let Some(op) = bytes.u8() {
        out.clear();
        let expected_answers = match op % 4 {
            0 => {
                let Some(request) = bytes.block8() else { break };
                let frame = CanFrame::new(cob::SDO_RX + node, &request).expect("8 bytes");
                let served = device.state() != SlaveState::Stopped
                    && SdoCommand::decode(Direction::ClientToServer, &request)
                        .map_or(true, |c| !matches!(c, SdoCommand::Abort { .. }));
                device.on_frame(&frame, now_ns, &mut out, &mut events);
                Some(usize::from(served))
            }
            1 => {
                let Some(frame) = bytes.frame() else { break };
                device.on_frame(&frame, now_ns, &mut out, &mut events);
                None
            }
            2 => {
                let Some(ms) = bytes.u16() else { break };
                now_ns += u64::from(ms) * 1_000_000;
                device.on_time(now_ns, &mut out, &mut events);
                None
            }
            _ => {
                device.on_sync(&mut out);
                None
            }
        };
        let answers: Vec<&CanFrame> = out
            .iter()
            .filter(|f| f.id() == cob::SDO_TX + node)
            .collect();
        for a in &answers {
            let d: [u8; 8] = a.data().try_into().expect("an SDO answer has 8 bytes");
            assert!(
                SdoCommand::decode(Direction::ServerToClient, &d).is_ok(),
                "answer {a} does not decode"
            );
        }
        if let Some(n) = expected_answers {
            assert_eq!(
                answers.len(),
                n,
                "answers {answers:?} in state {:?}",
                device.state()
            );
        }
        events.clear();
    }
});
