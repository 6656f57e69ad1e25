//! The emulator as two CiA 402 drives, frames in and out as a master sends them: the power
//! state machine walked by RPDO controlwords and read back from the TPDO statusword (its bits
//! as CiA 402 gives them), cyclic synchronous torque set by SDO, torque commands reaching the
//! servo model as volts, and the lost master stopping the motor per the abort connection
//! option.

use canopen::drives::DriveMap;
use plant_emulator::cia402::{cia402_node, drive_eds, Cia402Node};
use plant_emulator::EmulatorConfig;
use protocol::CanFrame;

const DRIVES: [u16; 2] = [0x21, 0x22];
const MS: u64 = 1_000_000;
/// CiA 402's statusword patterns (mask 0x6F, or 0x4F where bit 5 does not count).
const READY_TO_SWITCH_ON: (u16, u16) = (0x6F, 0x21);
const SWITCHED_ON: (u16, u16) = (0x6F, 0x23);
const OPERATION_ENABLED: (u16, u16) = (0x6F, 0x27);
const SWITCH_ON_DISABLED: (u16, u16) = (0x4F, 0x40);
const FAULT: (u16, u16) = (0x4F, 0x08);

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::new(id, data).unwrap()
}

fn node(cfg: &EmulatorConfig) -> Cia402Node {
    node_of(cfg, &DriveMap::default())
}

fn node_of(cfg: &EmulatorConfig, map: &DriveMap) -> Cia402Node {
    let mut n = cia402_node(cfg, map).unwrap();
    let boot = n.startup();
    assert_eq!(boot, vec![frame(0x721, &[0]), frame(0x722, &[0])]);
    n
}

/// An expedited SDO download to drive `d`; its answer must be a confirmation.
fn write(n: &mut Cia402Node, d: u16, index: u16, sub: u8, value: &[u8], t: u64) {
    let command = [0x2F, 0x2B, 0x27, 0x23][value.len() - 1];
    let [i0, i1] = index.to_le_bytes();
    let mut data = [command, i0, i1, sub, 0, 0, 0, 0];
    data[4..4 + value.len()].copy_from_slice(value);
    let out = n.on_frame(&frame(0x600 + d, &data), t);
    let answer = out.iter().find(|f| f.id() == 0x580 + d).expect("an answer");
    assert_eq!(answer.data()[0], 0x60, "0x{index:04X} written: {answer:?}");
}

/// RPDO1 of both drives: controlword and target torque.
fn rpdo(n: &mut Cia402Node, controlword: u16, torque: [i16; 2], t: u64) -> Vec<CanFrame> {
    let mut out = vec![];
    for (i, d) in DRIVES.iter().enumerate() {
        let [a, b] = controlword.to_le_bytes();
        let [c, e] = torque[i].to_le_bytes();
        out.extend(n.on_frame(&frame(0x200 + d, &[a, b, c, e]), t));
    }
    out
}

/// A SYNC; each drive's TPDO1: statusword and position actual value.
fn sync(n: &mut Cia402Node, t: u64) -> [(u16, i32); 2] {
    let out = n.on_frame(&frame(0x080, &[]), t);
    DRIVES.map(|d| {
        let tpdo = out
            .iter()
            .find(|f| f.id() == 0x180 + d)
            .unwrap_or_else(|| panic!("no TPDO1 from 0x{d:02X}: {out:?}"));
        let b = tpdo.data();
        assert_eq!(b.len(), 6);
        (
            u16::from_le_bytes([b[0], b[1]]),
            i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
        )
    })
}

fn is(word: u16, (mask, value): (u16, u16)) -> bool {
    word & mask == value
}

/// Started, cyclic synchronous torque (10) set in 0x6060, walked to operation enabled.
fn enabled(cfg: &EmulatorConfig) -> Cia402Node {
    enabled_of(cfg, &DriveMap::default())
}

fn enabled_of(cfg: &EmulatorConfig, map: &DriveMap) -> Cia402Node {
    let mut n = node_of(cfg, map);
    n.on_frame(&frame(0x000, &[0x01, 0]), 0);
    for d in DRIVES {
        write(&mut n, d, 0x6060, 0, &[10], 0);
    }
    for (controlword, state) in [
        (0x06, READY_TO_SWITCH_ON),
        (0x07, SWITCHED_ON),
        (0x0F, OPERATION_ENABLED),
    ] {
        rpdo(&mut n, controlword, [0, 0], 0);
        for (word, _) in sync(&mut n, 0) {
            assert!(is(word, state), "after {controlword:#04x}: {word:#06x}");
        }
    }
    // The word that enabled operation enabled the outputs at 0 V; the next one drives them.
    assert!(!n.output_enabled());
    rpdo(&mut n, 0x0F, [0, 0], 0);
    assert!(n.output_enabled());
    n
}

#[test]
fn the_drives_walk_the_state_machine_and_their_torque_drives_the_servos() {
    let mut n = node(&EmulatorConfig::default());
    // Not operational: no PDOs; switch on disabled, bit 9 (remote) set.
    n.on_frame(&frame(0x000, &[0x01, 0]), 0);
    for (word, _) in sync(&mut n, 0) {
        assert!(is(word, SWITCH_ON_DISABLED), "{word:#06x}");
        assert_ne!(word & 0x0200, 0, "remote");
    }
    // Enable operation straight from switch on disabled is no CiA 402 transition: ignored.
    rpdo(&mut n, 0x0F, [0, 0], 0);
    for (word, _) in sync(&mut n, 0) {
        assert!(is(word, SWITCH_ON_DISABLED), "{word:#06x}");
    }
    // Walked to operation enabled without the torque mode: the outputs stay off.
    for controlword in [0x06, 0x07, 0x0F] {
        rpdo(&mut n, controlword, [0, 0], 0);
    }
    for (word, _) in sync(&mut n, 0) {
        assert!(is(word, OPERATION_ENABLED), "{word:#06x}");
    }
    assert!(!n.output_enabled(), "no torque mode, no torque");

    let mut n = enabled(&EmulatorConfig::default());
    n.keep_truth(true);
    // 500 ‰ and -250 ‰ of rated torque: 5 V and -2.5 V of the voltage model (rated = 10 V).
    let mut last = [0; 2];
    for k in 1..=200u64 {
        rpdo(&mut n, 0x0F, [500, -250], k * MS);
        let tpdo = sync(&mut n, k * MS);
        last = [tpdo[0].1, tpdo[1].1];
    }
    let truth = n.drain_truth().pop().unwrap();
    assert_eq!(truth.command_v, [5.0, -2.5]);
    // The TPDO carries the encoders' counts (4096 increments a revolution, 0x608F).
    assert_eq!(
        last.to_vec(),
        truth.counts,
        "TPDO positions are the encoders'"
    );
    assert!(
        last[0] > 100 && last[1] < -50,
        "the servos turned each its way: {last:?}"
    );
    // Disable operation: switched on, outputs off.
    rpdo(&mut n, 0x07, [500, -250], 201 * MS);
    for (word, _) in sync(&mut n, 201 * MS) {
        assert!(is(word, SWITCHED_ON), "{word:#06x}");
    }
    assert!(!n.output_enabled());
}

#[test]
fn a_lost_master_stops_the_motor_by_the_abort_connection_option_and_a_fault_resets() {
    // A patient command watchdog: the heartbeat consumer is what stops the motor here.
    let cfg = EmulatorConfig {
        mode: plant_emulator::Mode::Realtime,
        watchdog_ms: 10_000.0,
        ..Default::default()
    };
    for (option, after) in [
        (3i16, SWITCH_ON_DISABLED),
        (2, SWITCH_ON_DISABLED),
        (1, FAULT),
    ] {
        let mut n = enabled(&cfg);
        for d in DRIVES {
            // The master (node 1) watched for 50 ms; the abort connection option.
            write(&mut n, d, 0x1016, 1, &((1u32 << 16) | 50).to_le_bytes(), 0);
            write(&mut n, d, 0x6007, 0, &option.to_le_bytes(), 0);
        }
        rpdo(&mut n, 0x0F, [300, 300], MS);
        n.on_frame(&frame(0x701, &[0x05]), 10 * MS);
        // Silent since 10 ms: until 60 ms the drives drive; past it they stop the motor.
        n.on_tick(55 * MS);
        assert!(n.output_enabled(), "option {option}: still driven at 55 ms");
        let out = n.on_tick(100 * MS);
        assert!(!n.output_enabled(), "option {option}");
        let emcy: Vec<_> = out.iter().filter(|f| f.id() & !0x7F == 0x080).collect();
        if option == 1 {
            assert_eq!(emcy.len(), 2, "an EMCY 0x8130 from each drive: {out:?}");
            assert!(emcy.iter().all(|f| f.data()[..2] == [0x30, 0x81]));
        } else {
            assert!(emcy.is_empty(), "{out:?}");
        }
        for (word, _) in sync(&mut n, 110 * MS) {
            assert!(is(word, after), "option {option}: {word:#06x}");
        }
        let stop = n
            .drain_events()
            .into_iter()
            .find(|e| e.kind == "heartbeat_consumer_timeout")
            .expect("the timeout event");
        assert!((60 * MS..=61 * MS).contains(&stop.time_ns), "{stop:?}");
        if option == 1 {
            // Fault reset: a rising edge of bit 7, then the walk again.
            n.on_frame(&frame(0x701, &[0x05]), 120 * MS);
            rpdo(&mut n, 0x80, [0, 0], 120 * MS);
            for (word, _) in sync(&mut n, 121 * MS) {
                assert!(is(word, SWITCH_ON_DISABLED), "{word:#06x}");
            }
            // The master is back: the walk enables them again.
            for (k, w) in [0x06u16, 0x07, 0x0F].into_iter().enumerate() {
                let t = (122 + k as u64) * MS;
                n.on_frame(&frame(0x701, &[0x05]), t);
                rpdo(&mut n, w, [0, 0], t);
            }
            for (word, _) in sync(&mut n, 125 * MS) {
                assert!(is(word, OPERATION_ENABLED), "after the reset: {word:#06x}");
            }
        }
    }
}

#[test]
fn the_committed_drive_eds_is_the_emulators_object_dictionary() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../canopen/eds/drive.eds");
    let text = drive_eds(&DriveMap::default());
    if std::env::var_os("PANTOGRAPH_WRITE_EDS").is_some() {
        std::fs::write(&path, &text).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == text,
        "drive.eds differs from the emulator's object dictionary; \
         PANTOGRAPH_WRITE_EDS=1 cargo test -p plant-emulator --test cia402 rewrites it"
    );
}

/// The master's start-up of a drive plant ([`canopen::configure::Configurator::for_drives`])
/// against the emulated drives, frames handed back and forth: every check passes, every write
/// lands, the NMT start makes both operational in cyclic synchronous torque; a map that
/// expects another encoder resolution is refused naming the drive and the object.
#[test]
fn the_masters_start_up_configures_the_emulated_drives() {
    use canopen::configure::{Configurator, ConfigureError, Progress};
    use canopen::CanopenMessage;

    /// Frames back and forth until the configurator is done: its last progress, or its error.
    fn run(n: &mut Cia402Node, map: &DriveMap) -> Result<Vec<Progress>, ConfigureError> {
        let mut c = Configurator::for_drives(map, 200 * MS, 2000 * MS);
        let mut to_node = vec![];
        c.start(0, &mut to_node);
        let mut progress = vec![];
        let mut configured = false;
        for _ in 0..1000 {
            let mut to_master = vec![];
            for f in to_node.drain(..) {
                to_master.extend(n.on_frame(&f, 0));
            }
            for f in to_master {
                let Ok(m) = CanopenMessage::decode(&f) else {
                    continue;
                };
                if let Some(p) = c.on_message(0, &m, &mut to_node)? {
                    progress.push(p.clone());
                    if p == Progress::AllBooted && !configured {
                        configured = true;
                        progress.extend(c.configure(0, &mut to_node));
                    }
                    if p == Progress::Started {
                        for f in to_node.drain(..) {
                            n.on_frame(&f, 0);
                        }
                        return Ok(progress);
                    }
                }
            }
        }
        panic!("the start-up did not end: {progress:?}");
    }

    let map = DriveMap::default();
    let mut n = node(&EmulatorConfig::default());
    let progress = run(&mut n, &map).unwrap();
    let identified = progress
        .iter()
        .filter(|p| matches!(p, Progress::Identified { device_type, .. } if device_type & 0xFFFF == 0x0192))
        .count();
    assert_eq!(identified, 2, "{progress:?}");
    for d in n.wire().devices() {
        let od = d.od();
        assert_eq!(d.state(), canopen::nmt::SlaveState::Operational);
        assert_eq!(od.number(0x6061, 0), Some(10), "the mode displayed");
        assert_eq!(od.number(0x1016, 1), Some((1 << 16) | 50));
        assert_eq!(od.number(0x1017, 0), Some(100));
        assert_eq!(od.number(0x6007, 0), Some(3), "quick stop on a lost master");
        assert_eq!(od.number(0x1600, 1), Some(0x6040_0010));
        assert_eq!(od.number(0x1600, 2), Some(0x6071_0010));
        assert_eq!(od.number(0x1A00, 1), Some(0x6041_0010));
        assert_eq!(od.number(0x1A00, 2), Some(0x6064_0020));
    }
    // The walk from here is the master's: the next controlword from each statusword.
    for (word, _) in sync(&mut n, MS) {
        assert!(is(word, SWITCH_ON_DISABLED), "{word:#06x}");
    }

    let mut wrong = DriveMap::default();
    wrong.drives[0].increments_per_revolution = 8192;
    let mut n = node(&EmulatorConfig::default());
    let e = run(&mut n, &wrong).unwrap_err().to_string();
    assert!(
        e.contains("node 0x21") && e.contains("0x608F") && e.contains("4096") && e.contains("8192"),
        "{e}"
    );
}

/// Found by an independent review: ways the outputs stayed driven after the motor should
/// have stopped, and a second drive's command a cycle late.
#[test]
fn no_path_leaves_the_outputs_driven_when_the_profile_says_the_motor_is_off() {
    let patient = EmulatorConfig {
        mode: plant_emulator::Mode::Realtime,
        watchdog_ms: 10_000.0,
        ..Default::default()
    };
    // A lost master with quick stop option 6 (stay in quick stop active): the RPDOs that keep
    // coming (enable operation) do not enable the drive again until the master's heartbeat
    // is back and the walk is done again.
    let mut n = enabled(&patient);
    for d in DRIVES {
        write(&mut n, d, 0x1016, 1, &((1u32 << 16) | 50).to_le_bytes(), 0);
        write(&mut n, d, 0x605A, 0, &6i16.to_le_bytes(), 0);
    }
    n.on_frame(&frame(0x701, &[0x05]), MS);
    for k in 2..=150u64 {
        rpdo(&mut n, 0x0F, [300, 300], k * MS);
        n.on_tick(k * MS);
    }
    assert!(
        !n.output_enabled(),
        "re-enabled by RPDOs without the master's heartbeat"
    );
    for (word, _) in sync(&mut n, 151 * MS) {
        assert!(is(word, SWITCH_ON_DISABLED), "{word:#06x}");
    }
    n.on_frame(&frame(0x701, &[0x05]), 152 * MS);
    for controlword in [0x06, 0x07, 0x0F, 0x0F] {
        rpdo(&mut n, controlword, [0, 0], 152 * MS);
    }
    assert!(
        n.output_enabled(),
        "the master back, the walk again: enabled"
    );

    // 0x605A written by SDO is the drive's option: 6 holds a quick stop active.
    let mut n = enabled(&patient);
    for d in DRIVES {
        write(&mut n, d, 0x605A, 0, &6i16.to_le_bytes(), 0);
    }
    rpdo(&mut n, 0x02, [0, 0], MS);
    for (word, _) in sync(&mut n, MS) {
        assert!(is(word, (0x6F, 0x07)), "quick stop active: {word:#06x}");
    }
    assert!(!n.output_enabled());

    // Walked to operation enabled by SDO while pre-operational: no torque.
    let mut n = node(&patient);
    for d in DRIVES {
        write(&mut n, d, 0x6060, 0, &[10], 0);
        for w in [0x06u16, 0x07, 0x0F] {
            write(&mut n, d, 0x6040, 0, &w.to_le_bytes(), 0);
        }
        write(&mut n, d, 0x6071, 0, &400i16.to_le_bytes(), 0);
    }
    assert!(!n.output_enabled(), "pre-operational drives drive nothing");

    // A mode the drive lacks (8, cyclic synchronous position) is displayed as none: the
    // outputs go off.
    let mut n = enabled(&patient);
    write(&mut n, 0x21, 0x6060, 0, &[8], MS);
    assert!(!n.output_enabled(), "no torque mode, no torque");

    // Both drives' torques of one SYNC reach the amplifiers in that SYNC.
    let mut n = enabled(&patient);
    n.keep_truth(true);
    sync(&mut n, MS);
    rpdo(&mut n, 0x0F, [500, 0], 2 * MS);
    sync(&mut n, 2 * MS);
    assert_eq!(n.drain_truth().pop().unwrap().command_v, [5.0, 0.0]);
    rpdo(&mut n, 0x0F, [0, -250], 3 * MS);
    sync(&mut n, 3 * MS);
    assert_eq!(n.drain_truth().pop().unwrap().command_v, [0.0, -2.5]);
    assert_eq!(n.rejected_total(), 0, "{:?}", n.rejected());

    // The DAQ's command watchdog trips (no RPDO for 20 ms of lock-step time): the drives
    // show it, each with its fault bit and EMCY 0x8250 (RPDO timeout).
    let mut n = enabled(&EmulatorConfig::default());
    let mut emcy = vec![];
    let mut words = [0; 2];
    for k in 1..=30u64 {
        let out = n.on_frame(&frame(0x080, &[]), k * MS);
        emcy.extend(out.iter().filter(|f| f.id() & !0x7F == 0x080).cloned());
        for (j, d) in DRIVES.iter().enumerate() {
            if let Some(t) = out.iter().find(|f| f.id() == 0x180 + d) {
                words[j] = u16::from_le_bytes([t.data()[0], t.data()[1]]);
            }
        }
    }
    assert!(!n.output_enabled());
    assert!(words.iter().all(|w| is(*w, FAULT)), "{words:04X?}");
    assert_eq!(emcy.len(), 2, "{emcy:?}");
    assert!(emcy.iter().all(|f| f.data()[..2] == [0x50, 0x82]));
}

/// The EMCY frames of `out`: (node, error code).
fn emcys(out: &[CanFrame]) -> Vec<(u16, u16)> {
    out.iter()
        .filter(|f| f.id() & !0x7F == 0x080 && f.id() != 0x080)
        .map(|f| {
            (
                f.id() - 0x080,
                u16::from_le_bytes([f.data()[0], f.data()[1]]),
            )
        })
        .collect()
}

#[test]
fn a_position_beyond_the_software_limit_faults_the_drive_and_a_fault_reset_clears_it() {
    // Drive 0x21 limited to ±50 increments (0x607D), 0x22 without a limit.
    let mut map = DriveMap::default();
    map.drives[0].position_limit_increments = [-50, 50];
    let mut n = enabled_of(&EmulatorConfig::default(), &map);
    n.keep_truth(true);
    let mut faulted_at = None;
    let mut emcy = vec![];
    for k in 1..=300u64 {
        let mut out = rpdo(&mut n, 0x0F, [500, 500], k * MS);
        out.extend(n.on_frame(&frame(0x080, &[]), k * MS));
        emcy.extend(emcys(&out));
        let tpdo = out.iter().find(|f| f.id() == 0x1A1).expect("TPDO1 of 0x21");
        let b = tpdo.data();
        let (word, position) = (
            u16::from_le_bytes([b[0], b[1]]),
            i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
        );
        if is(word, FAULT) {
            // It reports the sample that crossed the limit, with the fault bit.
            assert!(position > 50, "faulted at {position}");
            faulted_at = Some(k);
            break;
        }
        assert!(
            (-50..=50).contains(&position),
            "k {k}: {position} beyond the limit without a fault"
        );
    }
    let k = faulted_at.expect("500 ‰ for 300 ms turns the servo past 50 increments");
    assert_eq!(emcy, [(0x21, 0x8612)], "one EMCY, reference limit");
    // The outputs are off at once, for both servos (the DAQ drives both or neither).
    assert!(!n.output_enabled());
    let truth = n.drain_truth().pop().unwrap();
    assert_eq!(truth.command_v, [0.0, 0.0], "at cycle {k}");
    let fault = n
        .drain_events()
        .into_iter()
        .find(|e| e.kind == "drive_fault")
        .expect("the fault is logged");
    assert!(
        fault
            .detail
            .contains("outside its software limit [-50, 50]"),
        "{fault:?}"
    );
    // Fault reset: the error clears (EMCY 0x0000) and the drive is switch on disabled.
    let t = (k + 1) * MS;
    let out = rpdo(&mut n, 0x80, [0, 0], t);
    assert_eq!(emcys(&out), [(0x21, 0x0000)]);
    let words = sync(&mut n, t);
    assert!(is(words[0].0, SWITCH_ON_DISABLED), "{:#06x}", words[0].0);
}

#[test]
fn torque_beyond_rated_held_past_the_overload_time_faults_the_drive() {
    // Max torque 200 % of rated; the motor takes more than rated for 50 ms.
    let mut map = DriveMap::default();
    for d in &mut map.drives {
        d.max_torque_per_mille = 2000;
        d.overload_ms = 50;
    }
    // Rated torque is not an overload, however long.
    let mut n = enabled_of(&EmulatorConfig::default(), &map);
    for k in 1..=200u64 {
        rpdo(&mut n, 0x0F, [1000, -1000], k * MS);
        sync(&mut n, k * MS);
    }
    assert!(n.output_enabled());
    // 1500 ‰ on drive 0x22 from 201 ms: more than 50 ms past that, at the command of 252 ms,
    // it faults.
    let mut emcy = vec![];
    let mut stopped = None;
    for k in 201..=300u64 {
        let out = rpdo(&mut n, 0x0F, [0, 1500], k * MS);
        emcy.extend(emcys(&out));
        if !n.output_enabled() {
            stopped = Some(k);
            break;
        }
        sync(&mut n, k * MS);
    }
    assert_eq!(stopped, Some(252));
    assert_eq!(emcy, [(0x22, 0x8311)], "excess torque, from 0x22 alone");
    let words = sync(&mut n, 252 * MS);
    assert!(
        is(words[1].0, FAULT) && !is(words[0].0, FAULT),
        "{words:04X?}"
    );

    // Found by a review: the time above rated is counted while driving only. 30 ms of it, a
    // shutdown, the walk back: the next 1500 ‰ starts a new count, and faults only more than
    // 50 ms into it.
    let mut n = enabled_of(&EmulatorConfig::default(), &map);
    for k in 1..=30u64 {
        rpdo(&mut n, 0x0F, [1500, 0], k * MS);
        sync(&mut n, k * MS);
    }
    for (k, w) in [0x06u16, 0x07, 0x0F].into_iter().enumerate() {
        let t = (31 + k as u64) * MS;
        rpdo(&mut n, w, [0, 0], t);
        sync(&mut n, t);
    }
    let mut stopped = None;
    for k in 40..=120u64 {
        let out = rpdo(&mut n, 0x0F, [1500, 0], k * MS);
        if !emcys(&out).is_empty() {
            stopped = Some(k);
            break;
        }
        sync(&mut n, k * MS);
    }
    // The walk's last word (33 ms) enabled the outputs at 0 V; the command at 40 ms drives
    // them and starts the count, which runs out more than 50 ms later, at 91 ms (counted from
    // the first 1 ms, it would fault at once, at 40 ms).
    assert_eq!(stopped, Some(91));
}

#[test]
fn the_velocity_actual_value_follows_the_positions_and_tpdo2_carries_it_once_enabled() {
    let mut n = enabled(&EmulatorConfig::default());
    // TPDO2 is not valid until the master enables it.
    rpdo(&mut n, 0x0F, [400, -400], MS);
    let out = n.on_frame(&frame(0x080, &[]), MS);
    assert!(!out.iter().any(|f| f.id() & !0x7F == 0x280), "{out:?}");
    for d in DRIVES {
        write(
            &mut n,
            d,
            0x1801,
            1,
            &u32::from(0x280 + d).to_le_bytes(),
            MS,
        );
    }
    let mut last: Option<[i32; 2]> = None;
    let mut moving = 0;
    for k in 2..=100u64 {
        rpdo(&mut n, 0x0F, [400, -400], k * MS);
        let out = n.on_frame(&frame(0x080, &[]), k * MS);
        let mut positions = [0; 2];
        for (j, d) in DRIVES.iter().enumerate() {
            let p = out.iter().find(|f| f.id() == 0x180 + d).unwrap().data();
            positions[j] = i32::from_le_bytes([p[2], p[3], p[4], p[5]]);
            let v = out
                .iter()
                .find(|f| f.id() == 0x280 + d)
                .expect("TPDO2")
                .data();
            assert_eq!(v.len(), 6, "velocity (4) and torque actual value (2)");
            let velocity = i32::from_le_bytes([v[0], v[1], v[2], v[3]]);
            let torque = i16::from_le_bytes([v[4], v[5]]);
            assert_eq!(torque, if j == 0 { 400 } else { -400 });
            if let Some(l) = last {
                // Increments per second over the 1 ms between two SYNCs.
                assert_eq!(
                    velocity,
                    (positions[j] - l[j]) * 1000,
                    "k {k}, drive {d:#x}"
                );
                moving += usize::from(velocity != 0);
            }
        }
        last = Some(positions);
    }
    assert!(moving > 100, "the servos turned: {moving} moving samples");
}

/// The drive's current loop: a torque step reaches the servo through a first-order lag of
/// τ = 1/(2π·f_c). For the nominal servo (Km 1.53 rad/(V·s), Tm 25.4 ms, no friction), a step
/// of V volts at t = 0 through the lag gives, solving ω' = (Km·u − ω)/Tm with
/// u = V·(1 − e^(−t/τ)):
///   ω(t) = Km·V·[1 − (Tm·e^(−t/Tm) − τ·e^(−t/τ)) / (Tm − τ)].
/// The emulator holds each 0.1 ms sub-step at the lag's mean: its speed may differ from that
/// by (Km/Tm²)·(h²/4) times the lag's change within each sub-step; the lag rises monotonically
/// by V in all, so the sum is at most (Km/Tm²)·h²·V/4 = 3.0e-5 rad/s, within the test's
/// 1e-5·Km·V = 7.7e-5 rad/s.
#[test]
fn a_torque_step_reaches_the_servo_through_the_current_loop() {
    let (km, tm, volts) = (1.53, 0.0254, 5.0);
    let cfg = EmulatorConfig {
        profile: "nominal".into(),
        ..Default::default()
    };
    // 500 Hz, slower than a drive's, so the lag spans several SYNCs.
    let mut map = DriveMap::default();
    map.drives[0].current_loop_hz = 500.0;
    map.drives[1].current_loop_hz = 0.0;
    let tau = 1.0 / (2.0 * std::f64::consts::PI * 500.0);
    let mut n = enabled_of(&cfg, &map);
    n.keep_truth(true);
    sync(&mut n, 0);
    let t_step = n.drain_truth().pop().unwrap().time_s;
    let lagged =
        |t: f64| km * volts * (1.0 - (tm * (-t / tm).exp() - tau * (-t / tau).exp()) / (tm - tau));
    let direct = |t: f64| km * volts * (1.0 - (-t / tm).exp());
    let mut worst = 0.0f64;
    for k in 1..=20u64 {
        rpdo(&mut n, 0x0F, [500, 500], k * MS);
        sync(&mut n, k * MS);
        let truth = n.drain_truth().pop().unwrap();
        let t = truth.time_s - t_step;
        let [lag_omega, direct_omega] = [truth.omega_rad_s[0], truth.omega_rad_s[1]];
        worst = worst.max((lag_omega - lagged(t)).abs());
        assert!(
            (lag_omega - lagged(t)).abs() < 1e-5 * km * volts,
            "t {t}: {lag_omega} against {}",
            lagged(t)
        );
        // The drive without a loop is the voltage model's step response.
        assert!(
            (direct_omega - direct(t)).abs() < 1e-9 * km * volts,
            "t {t}"
        );
        if k == 1 {
            // 1 ms in, the lag shows: by Km·V·τ·(1 − e^(−t/Tm))/Tm roughly, 0.02 rad/s.
            assert!(
                direct_omega - lag_omega > 0.01,
                "{direct_omega} {lag_omega}"
            );
        }
    }
    println!("current loop: worst speed error {worst:.2e} rad/s against the closed form");
}
