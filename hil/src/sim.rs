//! One closed-loop run in one thread without any bus: the controller node and the emulator
//! node hand each other their frames directly, in lock-step. `hil bench` times it (the
//! compute floor) and campaigns run on it. It collects what the metrics need as it goes, so a
//! run needs no log; a log is written only when asked for, in the controller's own format.

use crate::metrics::{cycle_sample, RunSamples};
use bus::clock::wall_ns;
use bus::log::{CanFrameRecord, ChannelId};
use controller::config::ControllerConfig;
use controller::daq::{DaqProfile, NativeProfile};
use controller::node::{Effects, Outcome, RunSummary, Wake};
use controller::run::ControllerLog;
use controller::ControllerNode;
use plant_emulator::daq::PlantSteps;
use plant_emulator::truth::TruthRecord;
use plant_emulator::{EmulatorConfig, EmulatorNode};
use protocol::busload::{frame_bits_unstuffed, frame_bits_worst_case};
use protocol::CanFrame;
use std::collections::VecDeque;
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
    Plant(#[from] plant_emulator::config::ConfigError),
    #[error("log: {0}")]
    Log(#[from] bus::log::LogError),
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
    fn frame(&mut self, frame: &CanFrame, transmitted: bool) {
        let s = &mut self.samples;
        *s.frames_by_id
            .entry((transmitted, u32::from(frame.id())))
            .or_default() += 1;
        let len = frame.data().len();
        s.bits.0 += u64::from(frame_bits_unstuffed(len));
        s.bits.1 += u64::from(frame_bits_worst_case(len));
        if let Some((log, channel)) = &self.log {
            let now = wall_ns();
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
    mut truth: Option<&mut dyn FnMut(Vec<TruthRecord>)>,
) -> Result<Option<SimRun>, SimError> {
    let profile = NativeProfile::new();
    // The controller hears only what its bus filter lets through, as on a real bus.
    let heard = profile.receive_ids();
    let mut ctl = ControllerNode::new(cc.clone(), profile)?;
    let mut emu = EmulatorNode::new(plant.clone())?;
    emu.keep_truth(truth.is_some());
    let mut traffic = Traffic::default();
    if let Some(path) = log {
        let l = ControllerLog::create(path, cc)?;
        let ch = l.shared().lock().expect("log lock").frames_channel(IFACE)?;
        traffic.log = Some((l, ch));
    }
    let mut after_t0 = RunSamples::default();
    let n = cc.cycles() as usize;
    traffic.samples.columns.reserve(n);
    after_t0
        .columns
        .reserve(n.saturating_sub((t0 / cc.period_s()) as usize));
    let mut fx = Effects::default();
    let mut inbox: VecDeque<CanFrame> = emu.startup().into();
    ctl.start(0, &mut fx);
    let mut now = 0;
    let mut pass = 0u32;
    loop {
        pass = pass.wrapping_add(1);
        if pass % 4096 == 1 && stop() {
            return Ok(None);
        }
        for f in fx.frames.drain(..) {
            traffic.frame(&f, true);
            inbox.extend(emu.on_frame(&f, emu.now_ns()));
            // As the emulator's loop does after every frame: release what is due.
            inbox.extend(emu.on_tick(emu.now_ns()));
        }
        let _ = emu.drain_events();
        if let Some(t) = truth.as_mut() {
            t(emu.drain_truth());
        }
        if let Some((l, _)) = &traffic.log {
            fx.events.iter().for_each(|e| l.event(e));
        }
        fx.events.clear();
        if std::mem::take(&mut fx.cycle_done) {
            let record = ctl.cycle_sent(now, &mut fx);
            if let Some((l, _)) = &traffic.log {
                l.cycle(record);
            }
            traffic.samples.cycles += 1;
            if let Some(c) = cycle_sample!(record) {
                traffic.samples.columns.push(&c);
                if c.t >= t0 {
                    after_t0.columns.push(&c);
                }
            }
        } else if let Some(f) = inbox.pop_front() {
            if heard.contains(&f.id()) {
                traffic.frame(&f, false);
                ctl.on_frame(now, &f, &mut fx);
            }
        } else {
            match ctl.wake() {
                Wake::Done => break,
                Wake::Sleep { until_ns } | Wake::Listen { until_ns } => {
                    now = now.max(until_ns);
                    ctl.on_time(now, &mut fx);
                }
            }
        }
    }
    let summary = ctl.summary();
    let outcome = ctl
        .outcome()
        .cloned()
        .expect("the loop ends when the node is done");
    if let Some((l, _)) = &traffic.log {
        fx.events.iter().for_each(|e| l.event(e));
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
}
