//! The frame plan of a CANopen plant, for `hil busload --daq canopen`: what the loop puts on
//! the bus every second, in the native plan's terms (`protocol::busload`), so both loads are
//! computed and printed alike.

use crate::drives::DriveMap;
use crate::frame::cob;
use crate::map::DeviceMap;
use protocol::busload::PlannedFrame;

/// Payload bytes of the SYNC: no counter (0x1019 left at 0).
pub const SYNC_LEN: usize = 0;
/// Payload bytes of the I/O module's RPDO1: both analogue outputs, INTEGER16 each.
pub const RPDO1_LEN: usize = 4;
/// Payload bytes of an encoder's TPDO1: its position value 0x6004, UNSIGNED32.
pub const TPDO1_LEN: usize = 4;
/// Payload bytes of a heartbeat: the NMT state.
pub const HEARTBEAT_LEN: usize = 1;
/// Payload bytes of a drive's RPDO1 (controlword, target torque) and TPDO1 (statusword,
/// position actual value).
pub const DRIVE_RPDO1_LEN: usize = 4;
pub const DRIVE_TPDO1_LEN: usize = 6;
/// TPDO2 of a drive: velocity actual value (4) and torque actual value (2).
pub const DRIVE_TPDO2_LEN: usize = 6;

/// The heartbeats of (name, node, producer time ms): none for a time of 0, which turns a
/// heartbeat off.
fn heartbeats(list: impl IntoIterator<Item = (&'static str, u8, u16)>) -> Vec<PlannedFrame> {
    list.into_iter()
        .filter(|&(_, _, ms)| ms > 0)
        .map(|(name, node, ms)| PlannedFrame {
            name,
            id: cob::HEARTBEAT + u16::from(node),
            len: HEARTBEAT_LEN,
            per_second: 1000.0 / f64::from(ms),
        })
        .collect()
}

/// The loop's frames at `loop_hz` through the drives of `map`: per SYNC the SYNC, each
/// drive's RPDO1 and TPDO1; the master's and the drives' heartbeats.
pub fn drive_frame_plan(map: &DriveMap, loop_hz: f64) -> Vec<PlannedFrame> {
    const NAMES: [(&str, &str, &str, &str); 2] = [
        (
            "RPDO1 drive 1",
            "TPDO1 drive 1",
            "HEARTBEAT drive 1",
            "TPDO2 drive 1",
        ),
        (
            "RPDO1 drive 2",
            "TPDO1 drive 2",
            "HEARTBEAT drive 2",
            "TPDO2 drive 2",
        ),
    ];
    let mut plan = vec![PlannedFrame {
        name: "SYNC",
        id: cob::SYNC,
        len: SYNC_LEN,
        per_second: loop_hz,
    }];
    for (d, (rpdo, tpdo, _, tpdo2)) in map.drives.iter().zip(NAMES) {
        let node = u16::from(d.node);
        plan.push(PlannedFrame {
            name: rpdo,
            id: cob::RPDO[0] + node,
            len: DRIVE_RPDO1_LEN,
            per_second: loop_hz,
        });
        plan.push(PlannedFrame {
            name: tpdo,
            id: cob::TPDO[0] + node,
            len: DRIVE_TPDO1_LEN,
            per_second: loop_hz,
        });
        if d.velocity_in_tpdo {
            plan.push(PlannedFrame {
                name: tpdo2,
                id: cob::TPDO[1] + node,
                len: DRIVE_TPDO2_LEN,
                per_second: loop_hz,
            });
        }
    }
    plan.extend(heartbeats(
        std::iter::once(("HEARTBEAT master", map.master_node, map.master_heartbeat_ms)).chain(
            map.drives
                .iter()
                .zip(NAMES)
                .map(|(d, (_, _, name, _))| (name, d.node, d.heartbeat_ms)),
        ),
    ));
    plan
}

/// The loop's frames at `loop_hz` on the plant of `map`: per SYNC the SYNC, the RPDO1 to the
/// I/O module and one TPDO1 per encoder; every node's heartbeat and the master's at their
/// producer times (none for a producer time of 0, which turns a heartbeat off).
pub fn frame_plan(map: &DeviceMap, loop_hz: f64) -> Vec<PlannedFrame> {
    let io = u16::from(map.io_module.node);
    let encoder = |i: usize| u16::from(map.encoders[i].node);
    let mut plan = vec![
        PlannedFrame {
            name: "SYNC",
            id: cob::SYNC,
            len: SYNC_LEN,
            per_second: loop_hz,
        },
        PlannedFrame {
            name: "RPDO1 I/O module",
            id: cob::RPDO[0] + io,
            len: RPDO1_LEN,
            per_second: loop_hz,
        },
        PlannedFrame {
            name: "TPDO1 encoder 1",
            id: cob::TPDO[0] + encoder(0),
            len: TPDO1_LEN,
            per_second: loop_hz,
        },
        PlannedFrame {
            name: "TPDO1 encoder 2",
            id: cob::TPDO[0] + encoder(1),
            len: TPDO1_LEN,
            per_second: loop_hz,
        },
    ];
    let heartbeats_of = [
        ("HEARTBEAT master", map.master_node, map.master_heartbeat_ms),
        (
            "HEARTBEAT I/O module",
            map.io_module.node,
            map.io_module.heartbeat_ms,
        ),
        (
            "HEARTBEAT encoder 1",
            map.encoders[0].node,
            map.encoders[0].heartbeat_ms,
        ),
        (
            "HEARTBEAT encoder 2",
            map.encoders[1].node,
            map.encoders[1].heartbeat_ms,
        ),
    ];
    plan.extend(heartbeats(heartbeats_of));
    plan
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::busload::bus_load;

    #[test]
    fn the_default_plant_loads_a_megabit_bus_as_the_frame_lengths_say() {
        let plan = frame_plan(&DeviceMap::default(), 1000.0);
        let ids: Vec<u16> = plan.iter().map(|f| f.id).collect();
        assert_eq!(
            ids,
            [0x080, 0x210, 0x191, 0x192, 0x701, 0x710, 0x711, 0x712]
        );
        // A classic frame with an 11-bit ID is 47 + 8·n bits unstuffed (SOF 1, ID 11, RTR,
        // IDE, r0, DLC 4, CRC 15 + delimiter, ACK 2, EOF 7, intermission 3), and stuffing
        // adds at most (34 + 8·n − 1) / 4 bits. Per SYNC at 1 kHz: a SYNC (n = 0: 47 to 55
        // bits), an RPDO and two TPDOs (n = 4: 79 to 95 bits each); the master's heartbeat
        // every 10 ms and three node heartbeats every 100 ms (n = 1: 55 to 65 bits).
        let unstuffed = 1000.0 * (47.0 + 3.0 * 79.0) + (100.0 + 3.0 * 10.0) * 55.0;
        let worst = 1000.0 * (55.0 + 3.0 * 95.0) + (100.0 + 3.0 * 10.0) * 65.0;
        for bitrate in [1e6, 5e5] {
            let (lo, hi) = bus_load(&plan, bitrate);
            assert!((lo - unstuffed / bitrate).abs() < 1e-12, "{lo}");
            assert!((hi - worst / bitrate).abs() < 1e-12, "{hi}");
        }
        // 29.1 % to 34.8 % of 1 Mbit/s: it fits at 500 kbit/s only without the worst case.
        assert!((unstuffed / 1e6 - 0.29115).abs() < 1e-9);
        assert!((worst / 5e5 - 0.6969).abs() < 1e-9);
    }

    /// Per SYNC at 1 kHz: a SYNC (n = 0: 47 to 55 bits), two RPDOs (n = 4: 79 to 95) and two
    /// TPDOs (n = 6: 95 to 115, stuffing at most (34 + 48 − 1) / 4 = 20 bits); the master's
    /// heartbeat every 10 ms and the two drives' every 100 ms (n = 1: 55 to 65 bits).
    #[test]
    fn two_drives_load_a_megabit_bus_as_the_frame_lengths_say() {
        let plan = drive_frame_plan(&DriveMap::default(), 1000.0);
        let ids: Vec<u16> = plan.iter().map(|f| f.id).collect();
        assert_eq!(
            ids,
            [0x080, 0x221, 0x1A1, 0x222, 0x1A2, 0x701, 0x721, 0x722]
        );
        let unstuffed = 1000.0 * (47.0 + 2.0 * 79.0 + 2.0 * 95.0) + (100.0 + 2.0 * 10.0) * 55.0;
        let worst = 1000.0 * (55.0 + 2.0 * 95.0 + 2.0 * 115.0) + (100.0 + 2.0 * 10.0) * 65.0;
        let (lo, hi) = bus_load(&plan, 1e6);
        assert!((lo - unstuffed / 1e6).abs() < 1e-12, "{lo}");
        assert!((hi - worst / 1e6).abs() < 1e-12, "{hi}");
    }

    #[test]
    fn the_plan_follows_the_map() {
        let map = DeviceMap::from_toml(
            "master_node = 5\n[io_module]\nnode = 0x20\nheartbeat_ms = 200\n[[encoders]]\nnode = 0x21\nheartbeat_ms = 50\n[[encoders]]\nnode = 0x22\n",
        )
        .unwrap();
        let plan = frame_plan(&map, 2000.0);
        let got: Vec<(u16, f64)> = plan.iter().map(|f| (f.id, f.per_second)).collect();
        assert_eq!(
            got,
            [
                (0x080, 2000.0),
                (0x220, 2000.0),
                (0x1A1, 2000.0),
                (0x1A2, 2000.0),
                (0x705, 100.0),
                (0x720, 5.0),
                (0x721, 20.0),
                (0x722, 10.0),
            ]
        );
    }
}
