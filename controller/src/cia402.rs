//! The CiA 402 plant: the controller as NMT master and SYNC producer of two servo drives in
//! cyclic synchronous torque mode, as a [`Plant`] of the CANopen master.
//!
//! - start-up: the master's ([`canopen::configure::Configurator::for_drives`]): each drive
//!   checked (profile 402, the torque mode supported, the encoder resolution), set to cyclic
//!   synchronous torque, its stop options, PDOs and heartbeats written, then the NMT start;
//! - then the power state machine, walked from each drive's statusword: every period a SYNC
//!   and each drive's RPDO1 with the next controlword toward operation enabled
//!   ([`canopen::cia402::next_controlword`]) and 0 torque; the cycles begin only once both
//!   report operation enabled, within 1 s, else the run is refused naming the drive and its
//!   state;
//! - each cycle: SYNC, both TPDO1s (statusword and position actual value), RPDO1 of each drive
//!   with enable operation and the torque, per mille of rated torque for the law's volts
//!   ([`canopen::drives::ServoDrive::per_mille_of`]);
//! - a drive whose statusword leaves operation enabled, or shows its fault bit, stops the run;
//! - stop: quick stop, then disable voltage (an e-stop or a fault); finish: 0 torque, shutdown,
//!   disable voltage; then (the master's) NMT stop of both.

use crate::canopen::{CanopenMaster, Plant, TpdoIn, BOOT_TIMEOUT_NS, SDO_TIMEOUT_NS};
use canopen::cia402::{controlword, next_controlword, statusword, PowerState};
use canopen::configure::{Configurator, Role};
use canopen::drives::DriveMap;
use canopen::frame::cob;
use canopen::{CanopenMessage, NodeId};
use protocol::CanFrame;

/// The metadata record of the controller's log that holds the drive map (TOML).
pub const DRIVE_MAP_METADATA: &str = "cia402-drive-map";

/// Two CiA 402 drives of a [`DriveMap`].
#[derive(Debug, Clone)]
pub struct DrivePlant {
    map: DriveMap,
    nodes: [NodeId; 2],
    /// Each drive's last statusword.
    statuswords: [Option<u16>; 2],
    /// The controlword each drive was sent last.
    sent: [u16; 2],
    /// Both reported operation enabled: the torque is the law's.
    ready: bool,
}

/// The drives of `map` (validated), run at a period of `period_ns`.
pub type Cia402Profile = CanopenMaster<DrivePlant>;

impl CanopenMaster<DrivePlant> {
    pub fn new(map: DriveMap, period_ns: u64) -> Self {
        Self::of(DrivePlant::new(map), period_ns)
    }

    pub fn drive_map(&self) -> &DriveMap {
        &self.plant().map
    }
}

impl DrivePlant {
    /// The drives of `map` (validated), not yet walked.
    pub fn new(map: DriveMap) -> Self {
        let nodes = [0, 1].map(|i| NodeId::new(map.drives[i].node).expect("a validated map"));
        Self {
            map,
            nodes,
            statuswords: [None; 2],
            sent: [controlword::DISABLE_VOLTAGE; 2],
            ready: false,
        }
    }

    pub fn map(&self) -> &DriveMap {
        &self.map
    }

    /// Each drive's node and last statusword.
    pub fn statuswords(&self) -> [(NodeId, Option<u16>); 2] {
        [0, 1].map(|j| (self.nodes[j], self.statuswords[j]))
    }

    /// Send `word` to both drives, at 0 torque.
    pub fn controlword(&mut self, word: u16, out: &mut Vec<CanFrame>) {
        for j in 0..2 {
            self.rpdo(j, word, 0, out);
        }
    }

    fn rpdo(&mut self, j: usize, word: u16, torque: i16, out: &mut Vec<CanFrame>) {
        let mut data = [0u8; 8];
        data[..2].copy_from_slice(&word.to_le_bytes());
        data[2..4].copy_from_slice(&torque.to_le_bytes());
        self.sent[j] = word;
        out.push(
            CanopenMessage::Rpdo {
                node: self.nodes[j],
                number: 1,
                data,
                len: 4,
            }
            .encode(),
        );
    }

    fn state(&self, j: usize) -> Option<PowerState> {
        self.statuswords[j].and_then(PowerState::of_statusword)
    }

    fn describe(&self, j: usize) -> String {
        let node = self.nodes[j];
        match self.statuswords[j] {
            None => format!("drive {node} (joint {}) sent no statusword", j + 1),
            Some(w) => match PowerState::of_statusword(w) {
                Some(s) => format!(
                    "drive {node} (joint {}) is in {s} (statusword 0x{w:04X})",
                    j + 1
                ),
                None => format!(
                    "drive {node} (joint {}) sent statusword 0x{w:04X}, no CiA 402 state",
                    j + 1
                ),
            },
        }
    }
}

impl Plant for DrivePlant {
    fn name(&self) -> &'static str {
        "cia402"
    }

    fn metadata(&self) -> (&'static str, String) {
        (
            DRIVE_MAP_METADATA,
            toml::to_string(&self.map).expect("the map serialises"),
        )
    }

    fn configurator(&self) -> Configurator {
        Configurator::for_drives(&self.map, SDO_TIMEOUT_NS, BOOT_TIMEOUT_NS)
    }

    fn master(&self) -> NodeId {
        NodeId::new(self.map.master_node).expect("a validated map")
    }

    fn master_heartbeat_ms(&self) -> u16 {
        self.map.master_heartbeat_ms
    }

    fn heartbeat_ms(&self, role: Role) -> u16 {
        match role {
            Role::Drive(j) => self.map.drives[usize::from(j) - 1].heartbeat_ms,
            other => unreachable!("a drive plant has no {other}"),
        }
    }

    fn master_timeout_ms(&self) -> u16 {
        self.map
            .drives
            .iter()
            .map(|d| d.master_timeout_ms)
            .max()
            .unwrap_or(0)
    }

    fn receive_ids(&self) -> Vec<u16> {
        let mut ids: Vec<u16> = self
            .nodes
            .iter()
            .zip(&self.map.drives)
            .flat_map(|(n, d)| {
                let n = u16::from(n.get());
                [
                    cob::EMCY + n,
                    cob::SDO_TX + n,
                    cob::HEARTBEAT + n,
                    cob::TPDO[0] + n,
                ]
                .into_iter()
                // Velocity and torque actual value: logged, not needed by the laws.
                .chain(d.velocity_in_tpdo.then_some(cob::TPDO[1] + n))
            })
            .collect();
        ids.sort_unstable();
        ids
    }

    fn quantise(&self, volts: [f64; 2]) -> [f64; 2] {
        [0, 1].map(|j| {
            let d = &self.map.drives[j];
            d.volts_of(d.per_mille_of(volts[j]))
        })
    }

    fn drive(&mut self, volts: Option<[f64; 2]>, out: &mut Vec<CanFrame>) {
        for j in 0..2 {
            // Torque only once both drives are enabled; before, the walk's word at 0.
            let (word, torque) = match volts.filter(|_| self.ready) {
                Some(v) => (
                    controlword::ENABLE_OPERATION_CMD,
                    self.map.drives[j].per_mille_of(v[j]),
                ),
                None => (self.sent[j], 0),
            };
            self.rpdo(j, word, torque, out);
        }
    }

    fn stop(&mut self, emergency: bool, out: &mut Vec<CanFrame>) {
        let words: &[u16] = if emergency {
            &[controlword::QUICK_STOP_CMD, controlword::DISABLE_VOLTAGE]
        } else {
            &[controlword::SHUTDOWN, controlword::DISABLE_VOLTAGE]
        };
        for &w in words {
            for j in 0..2 {
                self.rpdo(j, w, 0, out);
            }
        }
        self.ready = false;
    }

    fn tpdo(&mut self, node: NodeId, data: &[u8]) -> TpdoIn {
        let Some(j) = self.nodes.iter().position(|&n| n == node) else {
            return TpdoIn::NotOurs;
        };
        let (Some(word), Some(counts)) = (
            data.get(..2).map(|b| u16::from_le_bytes([b[0], b[1]])),
            data.get(2..).and_then(canopen::pdo::position),
        ) else {
            return TpdoIn::Malformed;
        };
        self.statuswords[j] = Some(word);
        if self.ready
            && (word & statusword::FAULT != 0
                || PowerState::of_statusword(word) != Some(PowerState::OperationEnabled))
        {
            // No torque from here; told once.
            self.ready = false;
            return TpdoIn::Fault {
                joint: j,
                counts,
                reason: format!("{}: no longer operation enabled", self.describe(j)),
            };
        }
        if !self.ready && (0..2).all(|i| self.state(i) == Some(PowerState::OperationEnabled)) {
            self.ready = true;
        }
        TpdoIn::Position { joint: j, counts }
    }

    fn ready(&self) -> bool {
        self.ready
    }

    fn prepare(&mut self, out: &mut Vec<CanFrame>) {
        out.push(CanopenMessage::Sync { counter: None }.encode());
        for j in 0..2 {
            let word = self
                .state(j)
                .and_then(|s| next_controlword(s, self.sent[j]))
                .unwrap_or(self.sent[j]);
            self.rpdo(j, word, 0, out);
        }
    }

    fn not_ready(&self) -> String {
        let j = (0..2)
            .find(|&j| self.state(j) != Some(PowerState::OperationEnabled))
            .unwrap_or(0);
        format!(
            "{}: not operation enabled 1 s after the NMT start; the controller walked it \
             with CiA 402's controlwords",
            self.describe(j)
        )
    }

    fn is_command(&self, frame: &CanFrame) -> bool {
        matches!(CanopenMessage::decode(frame), Ok(CanopenMessage::Rpdo { node, number: 1, .. }) if self.nodes.contains(&node))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ControllerConfig, Mode};
    use crate::node::{ControllerNode, Effects};
    use canopen::NmtState;

    const MS: u64 = 1_000_000;

    /// Two drives' SDO servers as the stock drive answers reads (402, the torque mode, 4096
    /// increments, mode 10 displayed) and accepts every write.
    fn answer(frame: &CanFrame) -> Option<CanFrame> {
        crate::canopen::tests::sdo_answer(frame, |_, index| match index {
            0x1000 => 0x0002_0192u32.to_le_bytes().to_vec(),
            0x6502 => (1u32 << 9).to_le_bytes().to_vec(),
            0x608F => 4096u32.to_le_bytes().to_vec(),
            0x6061 => vec![10],
            _ => vec![1, 0, 0, 0],
        })
    }

    fn tpdo(node: u8, statusword: u16, position: i32) -> CanFrame {
        let mut data = [0u8; 8];
        data[..2].copy_from_slice(&statusword.to_le_bytes());
        data[2..6].copy_from_slice(&position.to_le_bytes());
        CanopenMessage::Tpdo {
            node: NodeId::new(node).unwrap(),
            number: 1,
            data,
            len: 6,
        }
        .encode()
    }

    fn heartbeat(node: u8, state: NmtState) -> CanFrame {
        CanopenMessage::Heartbeat {
            node: NodeId::new(node).unwrap(),
            state,
        }
        .encode()
    }

    /// Time moved on, wake-up by wake-up (a heartbeat's among them), to the next SYNC the node
    /// sends: when.
    fn to_next_sync(node: &mut ControllerNode<Cia402Profile>, fx: &mut Effects) -> u64 {
        for _ in 0..100 {
            let (crate::node::Wake::Sleep { until_ns } | crate::node::Wake::Listen { until_ns }) =
                node.wake()
            else {
                panic!("the node does not wait: {:?}", node.outcome());
            };
            let before = fx.frames.len();
            node.on_time(until_ns, fx);
            if fx.frames[before..].iter().any(|f| f.id() == 0x080) {
                return until_ns;
            }
        }
        panic!("no SYNC");
    }

    /// (ID, data) of each frame, for comparisons.
    fn ids(frames: &[CanFrame]) -> Vec<(u16, Vec<u8>)> {
        frames.iter().map(|f| (f.id(), f.data().to_vec())).collect()
    }

    /// A controller on the stock drive map, booted and configured at time 0: started.
    fn started() -> (ControllerNode<Cia402Profile>, Effects) {
        started_in(Mode::Realtime)
    }

    fn started_in(mode: Mode) -> (ControllerNode<Cia402Profile>, Effects) {
        let cfg = ControllerConfig {
            mode,
            duration_s: 1.0,
            ..Default::default()
        };
        let mut node =
            ControllerNode::new(cfg, Cia402Profile::new(DriveMap::default(), MS)).unwrap();
        let mut fx = Effects::default();
        node.start(0, &mut fx);
        for n in [0x21, 0x22] {
            node.on_frame(10, &heartbeat(n, NmtState::BootUp), &mut fx);
        }
        let mut other = vec![];
        while let Some(f) = (!fx.frames.is_empty()).then(|| fx.frames.remove(0)) {
            match answer(&f) {
                Some(reply) => node.on_frame(20, &reply, &mut fx),
                None => other.push(f),
            }
        }
        assert!(
            other
                .iter()
                .any(|f| f.id() == 0 && f.data() == [0x01, 0x22]),
            "NMT start: {other:?}"
        );
        (node, fx)
    }

    /// A period of the walk: its SYNC and controlwords, each drive answering in `statusword`.
    fn walk_step(
        node: &mut ControllerNode<Cia402Profile>,
        fx: &mut Effects,
        t: u64,
        statusword: [u16; 2],
    ) -> Vec<(u16, Vec<u8>)> {
        fx.frames.clear();
        node.on_time(t, fx);
        let sent = ids(&fx.frames);
        for (n, w) in [0x21, 0x22].into_iter().zip(statusword) {
            node.on_frame(t + 10, &heartbeat(n, NmtState::Operational), fx);
            node.on_frame(t + 20, &tpdo(n, w, 0), fx);
        }
        sent
    }

    /// Found by the identification of a drive rig under load: in lock-step, a step's TPDOs
    /// still in flight when the cycles began were taken as the first cycle's, and every
    /// cycle's measurement after it was one cycle old.
    #[test]
    fn in_lock_step_each_step_toward_ready_waits_for_its_syncs_answers() {
        for mode in [Mode::Lockstep, Mode::Realtime] {
            // The first step's SYNC went out with the NMT start; the drives do not answer it
            // for 5 periods. In real time the walk goes on each period; in lock-step it waits.
            let (mut node, mut fx) = started_in(mode);
            fx.frames.clear();
            for k in 1..=5 {
                node.on_time(20 + k * MS, &mut fx);
            }
            let syncs = fx.frames.iter().filter(|f| f.id() == 0x080).count();
            match mode {
                Mode::Lockstep => assert_eq!(syncs, 0, "{:?}", ids(&fx.frames)),
                Mode::Realtime => assert_eq!(syncs, 5, "{:?}", ids(&fx.frames)),
            }
            if mode == Mode::Lockstep {
                // Answered, enabled: the cycles begin, and the next SYNC is the first cycle's.
                fx.frames.clear();
                let t = 20 + 5 * MS + 10;
                for n in [0x21, 0x22] {
                    node.on_frame(t, &heartbeat(n, NmtState::Operational), &mut fx);
                    node.on_frame(t, &tpdo(n, 0x0237, 0), &mut fx);
                }
                let t = to_next_sync(&mut node, &mut fx);
                assert!(
                    fx.events.iter().any(|e| e.kind == "started"),
                    "the cycles began at {t}: {:?}",
                    fx.events
                );
            }
        }
    }

    #[test]
    fn the_walk_is_cia_402s_controlwords_from_each_statusword_then_torque() {
        let (mut node, mut fx) = started();
        // Each period a SYNC, then each drive's next word: from switch on disabled (0x0240)
        // shutdown, from ready (0x0231) switch on, from switched on (0x0233) enable operation.
        let mut t = 20;
        walk_step(&mut node, &mut fx, t, [0x0240; 2]);
        for (status, word) in [(0x0231, 0x06), (0x0233, 0x07), (0x0237, 0x0F)] {
            t += MS;
            let sent = walk_step(&mut node, &mut fx, t, [status; 2]);
            assert_eq!(
                sent,
                [
                    (0x080, vec![]),
                    (0x221, vec![word, 0, 0, 0]),
                    (0x222, vec![word, 0, 0, 0])
                ],
                "before statusword {status:#06x}"
            );
            assert!(
                !fx.events.iter().any(|e| e.kind == "started") || status == 0x0237,
                "no cycle before both are enabled"
            );
        }
        // Both operation enabled (0x0237): the cycles run; each RPDO1 enable operation and the
        // law's torque, per mille of rated (10 V), the observer seeing its quantisation.
        assert!(
            fx.events.iter().any(|e| e.kind == "started"),
            "{:?}",
            fx.events
        );
        fx.frames.clear();
        let t = to_next_sync(&mut node, &mut fx);
        assert_eq!(
            ids(&fx.frames).last(),
            Some(&(0x080, vec![])),
            "the first cycle's SYNC"
        );
        node.on_frame(t + 10, &tpdo(0x21, 0x0237, 5), &mut fx);
        node.on_frame(t + 20, &tpdo(0x22, 0x0237, -3), &mut fx);
        assert!(fx.cycle_done);
        let r = node.cycle_sent(t + 30, &mut fx).clone();
        assert_eq!(r.counts, [5, -3]);
        assert!(
            r.u.iter().any(|u| u.abs() > 0.01),
            "the law drives: {:?}",
            r.u
        );
        for (j, id) in [(0, 0x221u16), (1, 0x222)] {
            let rpdo = fx.frames.iter().find(|f| f.id() == id).unwrap();
            assert_eq!(u16::from_le_bytes([rpdo.data()[0], rpdo.data()[1]]), 0x0F);
            let torque = i16::from_le_bytes([rpdo.data()[2], rpdo.data()[3]]);
            assert_eq!(
                f64::from(torque),
                (r.u[j] / 10.0 * 1000.0).round(),
                "joint {}",
                j + 1
            );
            assert_eq!(
                r.u[j],
                f64::from(torque) / 1000.0 * 10.0,
                "the applied volts"
            );
        }
    }

    #[test]
    fn a_drive_that_never_enables_is_refused_naming_it_and_its_state() {
        let (mut node, mut fx) = started();
        // Drive 0x22 stays in switch on disabled, whatever it is sent.
        let mut t = 20;
        while node.outcome().is_none() && t < 2000 * MS {
            walk_step(&mut node, &mut fx, t, [0x0237, 0x0240]);
            t += MS;
        }
        let line = node.outcome().expect("refused").to_string();
        assert!(
            line.contains("drive 0x22 (joint 2) is in switch on disabled (statusword 0x0240)")
                && line.contains("not operation enabled 1 s after the NMT start"),
            "{line}"
        );
        // About 1 s of periods, not the enable's own 3 s time-out.
        assert!((1000 * MS..1100 * MS).contains(&t), "refused at {t} ns");
        // No torque was ever sent; the drives were stopped.
        assert!(!fx
            .frames
            .iter()
            .any(|f| matches!(f.id(), 0x221 | 0x222) && f.data()[2..4] != [0, 0]));
    }

    #[test]
    fn a_fault_in_a_run_stops_it_by_quick_stop_disable_voltage_and_nmt_stop() {
        let (mut node, mut fx) = started();
        let mut t = 20;
        for w in [0x0240, 0x0231, 0x0233, 0x0237] {
            walk_step(&mut node, &mut fx, t, [w; 2]);
            t += MS;
        }
        assert!(fx.events.iter().any(|e| e.kind == "started"));
        let t = to_next_sync(&mut node, &mut fx);
        node.on_frame(t + 10, &tpdo(0x21, 0x0237, 0), &mut fx);
        node.on_frame(t + 20, &tpdo(0x22, 0x0237, 0), &mut fx);
        node.cycle_sent(t + 30, &mut fx);
        fx.frames.clear();
        fx.cycle_done = false;
        // Drive 0x21's fault bit (0x0208: fault).
        let t = to_next_sync(&mut node, &mut fx);
        node.on_frame(t + 10, &tpdo(0x21, 0x0208, 0), &mut fx);
        node.on_frame(t + 20, &tpdo(0x22, 0x0237, 0), &mut fx);
        // Stopped at the cycle's end: its deadline, as no more TPDOs come.
        for _ in 0..10 {
            if fx.cycle_done {
                fx.cycle_done = false;
                node.cycle_sent(t + 30, &mut fx);
            }
            if node.outcome().is_some() {
                break;
            }
            if let crate::node::Wake::Listen { until_ns } | crate::node::Wake::Sleep { until_ns } =
                node.wake()
            {
                node.on_time(until_ns, &mut fx);
            }
        }
        let line = node.outcome().expect("stopped").to_string();
        assert!(
            line.contains("drive 0x21 (joint 1) is in fault (statusword 0x0208)"),
            "{line}"
        );
        let sent = ids(&fx.frames);
        let stop: Vec<_> = sent
            .iter()
            .filter(|(id, _)| matches!(id, 0x000 | 0x221 | 0x222))
            .cloned()
            .collect();
        assert_eq!(
            stop[stop.len() - 6..],
            [
                (0x221, vec![0x02, 0, 0, 0]),
                (0x222, vec![0x02, 0, 0, 0]),
                (0x221, vec![0x00, 0, 0, 0]),
                (0x222, vec![0x00, 0, 0, 0]),
                (0x000, vec![0x02, 0x21]),
                (0x000, vec![0x02, 0x22]),
            ]
        );
    }
}
