//! One closed-loop run in one thread without any bus: the controller node and the emulator
//! node hand each other their frames directly, in lock-step. `hil bench` times it (the
//! compute floor) and campaigns run on it. It collects what the metrics need as it goes, so a
//! run needs no log; a log is written only when asked for, in the controller's own format.

use bus::log::{CanFrameRecord, ChannelId};
use canopen::select::DaqSelection;
use controller::config::ControllerConfig;
use controller::daq::{DaqProfile, NativeProfile};
use controller::edge::{self, Edge, Input, LoopEdge, SendFailure};
use controller::node::{Effects, NodeEvent, Outcome, RunSummary, Wake};
use controller::record::CycleRecord;
use controller::ControllerNode;
use controller_io::run::ControllerLog;
use fmu::plant::{FmuMap, FmuPlant};
use hil_analysis::metrics::{cycle_sample, RunSamples};
use plant_emulator::daq::{DaqNode, PlantSteps};
use plant_emulator::peer::{InstantPeer, Next};
use plant_emulator::plant::Plant;
use plant_emulator::profile::WireProfile;
use plant_emulator::truth::TruthRecord;
use plant_emulator::{EmulatorConfig, EmulatorNode};
use protocol::busload::{frame_bits_unstuffed, frame_bits_worst_case};
use protocol::CanFrame;
use std::path::Path;
use thiserror::Error;

/// The interface name of in-process runs, in a kept log's frame topic.
pub const IFACE: &str = "in-process";

/// Why a run could not be simulated at all.
#[derive(Debug, Error)]
pub enum SimError {
    #[error("controller: {0}")]
    Controller(#[from] controller::error::ConfigError),
    #[error("plant: {0}")]
    Plant(#[from] plant_emulator::config::EmulatorConfigError),
    #[error("log: {0}")]
    Log(#[from] bus::log::LogError),
    #[error("{0}")]
    Daq(#[from] canopen::select::SelectionError),
    #[error("plant FMU: {0}")]
    Fmu(#[from] fmu::FmuError),
    /// The plant stopped computing mid-run (an FMU's failed step).
    #[error("{0}")]
    PlantStopped(String),
}

/// The plant FMU of `plant`, behind its amplifiers and encoders, when it names one.
fn fmu_plant(plant: &EmulatorConfig) -> Result<Option<FmuPlant>, SimError> {
    let Some(path) = &plant.fmu else {
        return Ok(None);
    };
    let map = match &plant.fmu_map {
        Some(m) => FmuMap::read(m)?,
        None => FmuMap::default(),
    };
    // Unpacked and loaded once for every run of the process.
    let fmu = fmu::Fmu::open_shared(path)?;
    Ok(Some(FmuPlant::new(fmu, &map, plant)?))
}

/// A finished (or stopped) run.
#[derive(Debug)]
pub struct SimRun {
    pub outcome: Outcome,
    pub summary: RunSummary,
    /// Every cycle, as the metrics of the whole run take them.
    pub whole: RunSamples,
    /// The cycles from t0 on.
    pub after_t0: RunSamples,
    /// How the plant stepped its periods (one exact step or sub-steps).
    pub plant_steps: PlantSteps,
}

/// Frames as a controller log would hold them: counts by (sent, ID) and their bits.
#[derive(Debug, Default)]
struct Traffic {
    samples: RunSamples,
    log: Option<(ControllerLog, ChannelId)>,
}

impl Traffic {
    /// A frame at simulated time `now`, the log's time base.
    fn frame(&mut self, now: u64, frame: &CanFrame, transmitted: bool) {
        let s = &mut self.samples;
        *s.frames_by_id
            .entry((transmitted, u32::from(frame.id())))
            .or_default() += 1;
        let len = frame.data().len();
        s.bits.0 += u64::from(frame_bits_unstuffed(len));
        s.bits.1 += u64::from(frame_bits_worst_case(len));
        if let Some((log, channel)) = &self.log {
            let rec = CanFrameRecord {
                timestamp_ns: now,
                id: u32::from(frame.id()),
                data: frame.data().to_vec(),
                transmitted,
            };
            if let Err(e) = log
                .shared()
                .lock()
                .expect("log lock")
                .write(*channel, now, &rec)
            {
                tracing::error!("cannot log a frame: {e}");
            }
        }
    }
}

/// The run was abandoned: the caller's stop said so.
#[derive(Debug)]
struct Abandoned;

/// The in-process edge: the emulator node on the other side of a bus that delivers at once,
/// the simulated clock (the node's own wake-ups), the samples and the log. The log's time is
/// the plant's simulated time (a period a SYNC): in lock-step the controller's clock stands
/// still while the emulator answers at once.
struct InProcess<'a, 't, Pl: Plant, W: WireProfile> {
    peer: InstantPeer<Pl, W>,
    now: u64,
    traffic: Traffic,
    after_t0: RunSamples,
    t0: f64,
    stop: &'a dyn Fn() -> bool,
    passes: u32,
    /// Why the plant stopped computing, when it did: the run ends with it.
    plant_fault: Option<String>,
    truth: Option<&'t mut dyn FnMut(Vec<TruthRecord>)>,
}

impl<Pl: Plant, W: WireProfile> InProcess<'_, '_, Pl, W> {
    /// The log's time: the plant's simulated time.
    fn log_time(&self) -> u64 {
        self.peer.daq().now_ns()
    }
}

impl<Pl: Plant, W: WireProfile> Edge for InProcess<'_, '_, Pl, W> {
    type Error = Abandoned;

    fn now_ns(&mut self) -> u64 {
        self.now
    }

    fn send(&mut self, frame: &CanFrame, _cycle: u64) -> Result<(), SendFailure<Abandoned>> {
        self.traffic.frame(self.log_time(), frame, true);
        self.peer.deliver(frame, self.now);
        Ok(())
    }

    fn event(&mut self, e: &NodeEvent) {
        if let Some((l, _)) = &self.traffic.log {
            l.event(self.log_time(), e);
        }
    }

    fn cycle(&mut self, record: &CycleRecord) {
        if let Some((l, _)) = &self.traffic.log {
            l.cycle(self.log_time(), record);
        }
        self.traffic.samples.cycles += 1;
        if let Some(c) = cycle_sample!(record) {
            self.traffic.samples.columns.push(&c);
            if c.t >= self.t0 {
                self.after_t0.columns.push(&c);
            }
        }
    }
}

impl<Pl: Plant, W: WireProfile> LoopEdge for InProcess<'_, '_, Pl, W> {
    fn wait(&mut self, wake: Wake) -> Result<Option<Input>, Abandoned> {
        // What the emulator sent arrives first, at once; then the node's own wake-up.
        Ok(match self.peer.next(&mut self.now, wake.until_ns()) {
            Some(Next::Frame(frame)) => {
                self.traffic.frame(self.log_time(), &frame, false);
                Some(Input::Frame {
                    now_ns: self.now,
                    frame,
                })
            }
            Some(Next::Time) => Some(Input::Time { now_ns: self.now }),
            None => None,
        })
    }

    fn between<P: DaqProfile>(
        &mut self,
        _: &mut ControllerNode<P>,
        _: &mut Effects,
    ) -> Result<(), Abandoned> {
        self.passes = self.passes.wrapping_add(1);
        if self.passes % 4096 == 1 && (self.stop)() {
            return Err(Abandoned);
        }
        if let Some(fault) = self.peer.daq().plant().fault() {
            // No plant, no run: not a row of metrics over a plant that stood still.
            self.plant_fault = Some(fault);
            return Err(Abandoned);
        }
        let daq = self.peer.daq_mut();
        let _ = daq.drain_events();
        if let Some(t) = self.truth.as_mut() {
            t(daq.drain_truth());
        }
        Ok(())
    }
}

/// Run `cc` against the emulator of `plant` to its end, collecting the samples of the whole
/// run and of t ≥ `t0`, and writing a controller log to `log` when given. `stop` is asked
/// now and then: when it says yes the run is abandoned (None).
pub fn simulate(
    cc: &ControllerConfig,
    plant: &EmulatorConfig,
    t0: f64,
    log: Option<&Path>,
    stop: &dyn Fn() -> bool,
) -> Result<Option<SimRun>, SimError> {
    simulate_observed(cc, plant, t0, log, stop, None)
}

/// [`simulate`], handing the emulator's truth records to `truth` as they come (none are kept
/// without it: they were most of the loop's allocations).
pub fn simulate_observed(
    cc: &ControllerConfig,
    plant: &EmulatorConfig,
    t0: f64,
    log: Option<&Path>,
    stop: &dyn Fn() -> bool,
    truth: Option<&mut dyn FnMut(Vec<TruthRecord>)>,
) -> Result<Option<SimRun>, SimError> {
    if let Some(fmu) = fmu_plant(plant)? {
        let sides = Sides {
            controller: NativeProfile::new(),
            emulator: plant_emulator::node::native_node(plant, fmu)?,
        };
        return simulate_daq(cc, plant, sides, t0, log, stop, truth);
    }
    let sides = Sides {
        controller: NativeProfile::new(),
        emulator: EmulatorNode::new(plant.clone())?,
    };
    simulate_daq(cc, plant, sides, t0, log, stop, truth)
}

/// [`simulate`] on the DAQ profile `daq`: the native protocol, or a CANopen plant of a
/// device map on both sides (the controller's CANopen master, the emulator's CANopen DAQ).
pub fn simulate_on(
    daq: &DaqSelection,
    cc: &ControllerConfig,
    plant: &EmulatorConfig,
    t0: f64,
    log: Option<&Path>,
    stop: &dyn Fn() -> bool,
) -> Result<Option<SimRun>, SimError> {
    match daq {
        DaqSelection::Native => simulate(cc, plant, t0, log, stop),
        DaqSelection::Canopen { map, .. } => {
            let period_ns = (cc.period_ms * 1e6).round() as u64;
            if let Some(fmu) = fmu_plant(plant)? {
                let sides = Sides {
                    controller: controller::canopen::CanopenProfile::new(map.clone(), period_ns),
                    emulator: plant_emulator::canopen::canopen_node_with(plant, map, fmu)?,
                };
                return simulate_daq(cc, plant, sides, t0, log, stop, None);
            }
            let sides = Sides {
                controller: controller::canopen::CanopenProfile::new(map.clone(), period_ns),
                emulator: plant_emulator::canopen::canopen_node(plant, map)?,
            };
            simulate_daq(cc, plant, sides, t0, log, stop, None)
        }
        DaqSelection::Cia402 { map, .. } => {
            let period_ns = (cc.period_ms * 1e6).round() as u64;
            let drive_cfg = plant_emulator::cia402::drive_config(plant, map)?;
            if let Some(fmu) = fmu_plant(&drive_cfg)? {
                let sides = Sides {
                    controller: controller::cia402::Cia402Profile::new(map.clone(), period_ns),
                    emulator: plant_emulator::cia402::cia402_node_with(&drive_cfg, map, fmu)?,
                };
                return simulate_daq(cc, plant, sides, t0, log, stop, None);
            }
            let sides = Sides {
                controller: controller::cia402::Cia402Profile::new(map.clone(), period_ns),
                emulator: plant_emulator::cia402::cia402_node(plant, map)?,
            };
            simulate_daq(cc, plant, sides, t0, log, stop, None)
        }
    }
}

/// The two ends of an in-process run: the controller's DAQ profile and the emulator (of the
/// configuration given beside it) speaking the same wire.
#[derive(Debug)]
pub struct Sides<P, Pl, W: WireProfile> {
    pub controller: P,
    pub emulator: DaqNode<Pl, W>,
}

/// [`simulate_observed`] over any DAQ profile: the controller's and the emulator's sides of
/// the same wire.
pub fn simulate_daq<P: DaqProfile, Pl: Plant, W: WireProfile>(
    cc: &ControllerConfig,
    plant_config: &EmulatorConfig,
    sides: Sides<P, Pl, W>,
    t0: f64,
    log: Option<&Path>,
    stop: &dyn Fn() -> bool,
    truth: Option<&mut dyn FnMut(Vec<TruthRecord>)>,
) -> Result<Option<SimRun>, SimError> {
    let Sides {
        controller: profile,
        emulator: mut emu,
    } = sides;
    let heard = profile.receive_ids();
    let log_metadata = profile.log_metadata();
    let mut ctl = ControllerNode::new(cc.clone(), profile)?;
    emu.keep_truth(truth.is_some());
    let mut traffic = Traffic::default();
    if let Some(path) = log {
        let l = ControllerLog::create_with(path, cc, log_metadata)?;
        let ch = l.shared().lock().expect("log lock").frames_channel(IFACE)?;
        traffic.log = Some((l, ch));
    }
    let n = cc.cycles() as usize;
    traffic.samples.columns.reserve(n);
    let mut after_t0 = RunSamples::default();
    after_t0
        .columns
        .reserve(n.saturating_sub((t0 / cc.period_s()) as usize));
    let mut edge = InProcess {
        peer: InstantPeer::new(emu, plant_config, heard),
        now: 0,
        traffic,
        after_t0,
        t0,
        stop,
        passes: 0,
        plant_fault: None,
        truth,
    };
    let mut fx = Effects::default();
    let driven = edge::drive(&mut ctl, &mut fx, &mut edge);
    if let Some(fault) = edge.plant_fault.take() {
        return Err(SimError::PlantStopped(fault));
    }
    if driven.is_err() {
        return Ok(None);
    }
    let summary = ctl.summary();
    let outcome = ctl
        .outcome()
        .cloned()
        .expect("the loop ends when the node is done");
    let InProcess {
        peer,
        traffic,
        mut after_t0,
        ..
    } = edge;
    let emu = peer.into_daq();
    if let Some((l, _)) = &traffic.log {
        l.finish(&summary)?;
    }
    let mut whole = traffic.samples;
    whole.counters = Some(serde_json::to_value(&summary).expect("the summary serialises"));
    whole.complete = true;
    after_t0.cycles = whole.cycles;
    after_t0.frames_by_id = whole.frames_by_id.clone();
    after_t0.bits = whole.bits;
    after_t0.counters = whole.counters.clone();
    after_t0.complete = true;
    Ok(Some(SimRun {
        outcome,
        summary,
        whole,
        after_t0,
        plant_steps: emu.plant_steps(),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lost_feedback_is_waited_for_in_simulated_time_and_every_cycle_is_sampled() {
        let cc = ControllerConfig {
            duration_s: 0.1,
            ..Default::default()
        };
        let mut plant = EmulatorConfig::default();
        plant.faults.drop_feedback_at_cycles = vec![10, 11];
        // Each lost frame is waited for up to the lock-step timeout, of simulated time.
        let run = simulate(&cc, &plant, 0.0505, None, &|| false)
            .unwrap()
            .unwrap();
        assert_eq!(run.outcome, Outcome::Finished);
        assert_eq!(run.summary.feedback_missing, 2);
        // 100 cycles of 1 ms; from t0 = 50.5 ms, cycles 51 to 99.
        assert_eq!((run.whole.cycles, run.whole.columns.t.len()), (100, 100));
        assert_eq!(run.after_t0.columns.t.len(), 49);
        let sent = |id: u16| run.whole.frames_by_id[&(true, u32::from(id))];
        assert_eq!(sent(protocol::id::SYNC), 100);
        // A command per cycle and the closing 0 V.
        assert_eq!(sent(protocol::id::COMMAND), 101);
        assert!(simulate(&cc, &plant, 0.0, None, &|| true)
            .unwrap()
            .is_none());
    }

    /// Every message of a log: (channel, log time, bytes), in file order.
    fn messages(path: &Path) -> Vec<(u16, u64, Vec<u8>)> {
        bus::log::read_log(path)
            .unwrap()
            .messages
            .into_iter()
            .map(|m| (m.channel, m.log_time_ns, m.data))
            .collect()
    }

    #[test]
    fn two_lock_step_runs_of_one_configuration_write_the_same_log() {
        let cc = ControllerConfig {
            duration_s: 0.2,
            ..Default::default()
        };
        let plant = EmulatorConfig::default();
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
        for path in [&a, &b] {
            simulate(&cc, &plant, 0.0, Some(path), &|| false)
                .unwrap()
                .unwrap();
        }
        let (a, b) = (messages(&a), messages(&b));
        // The frames, the cycle records, the events: 200 cycles of at least a SYNC, a
        // feedback and a command each.
        assert!(a.len() > 600, "{} messages", a.len());
        // Logged at the plant's simulated time: a period a SYNC, 200 periods of 1 ms, not
        // the wall clock's epoch (and not one instant either).
        let last = a.iter().map(|m| m.1).max().unwrap();
        assert!(
            (199_000_000..=201_000_000).contains(&last),
            "last log time {last} ns"
        );
        assert!(a == b, "the two logs differ");
    }

    #[test]
    fn a_canopen_configuration_runs_in_process_to_its_end() {
        let cc = ControllerConfig {
            duration_s: 0.2,
            ..Default::default()
        };
        let daq = DaqSelection::parse("canopen").unwrap();
        let run = simulate_on(&daq, &cc, &EmulatorConfig::default(), 0.0, None, &|| false)
            .unwrap()
            .unwrap();
        assert_eq!(run.outcome, Outcome::Finished, "{:?}", run.summary.stop);
        assert_eq!(run.whole.cycles, 200);
        // CANopen's SYNC (0x080), every cycle; no native-protocol frame.
        let sent = |id: u32| run.whole.frames_by_id.get(&(true, id)).copied();
        assert_eq!(sent(0x080), Some(200));
        assert_eq!(sent(u32::from(protocol::id::COMMAND)), None);
    }

    /// The same case through two CiA 402 drives (the controller's master, the emulated
    /// drives): the walk to operation enabled, then the cycles, whose tracking is the native
    /// run's within the torque's quantisation (1 per mille of rated torque is 10 mV of the
    /// voltage model, against the native command's 1 mV).
    #[test]
    fn a_cia402_configuration_runs_in_process_and_tracks_as_the_native_run() {
        let cc = ControllerConfig {
            duration_s: 1.0,
            ..Default::default()
        };
        let plant = EmulatorConfig::default();
        let drives = simulate_on(
            &DaqSelection::parse("cia402").unwrap(),
            &cc,
            &plant,
            0.0,
            None,
            &|| false,
        )
        .unwrap()
        .unwrap();
        assert_eq!(
            drives.outcome,
            Outcome::Finished,
            "{:?}",
            drives.summary.stop
        );
        assert_eq!(drives.whole.cycles, 1000);
        // Each cycle: a SYNC, both drives' RPDO1 (0x221, 0x222); the walk's SYNCs before.
        let sent = |id: u32| drives.whole.frames_by_id.get(&(true, id)).copied();
        assert!(sent(0x080).unwrap() > 1000, "{:?}", sent(0x080));
        assert!(sent(0x221).unwrap() >= 1000 && sent(0x222).unwrap() >= 1000);
        assert_eq!(sent(u32::from(protocol::id::COMMAND)), None);
        let native = simulate(&cc, &plant, 0.0, None, &|| false)
            .unwrap()
            .unwrap();
        let rms = |r: &SimRun, j: usize| {
            let e = &r.whole.columns.e[j];
            (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
        };
        for j in 0..2 {
            let (d, n) = (rms(&drives, j), rms(&native, j));
            eprintln!(
                "joint {}: RMS error {d:.6e} through the drives, {n:.6e} native",
                j + 1
            );
            // The spec's 1 % agreement between implementations: the torque's coarser
            // quantisation is all that differs (0.01 % when this was written; 0.64 % while the
            // emulated drive 2's command came a cycle late).
            assert!(
                (d - n).abs() <= 0.01 * n,
                "joint {}: RMS error {d} through the drives, {n} native",
                j + 1
            );
        }
    }
}
