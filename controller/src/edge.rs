//! The one seam between the controller node and whatever drives it. An [`Edge`] is what a
//! loop gives the node: the clock, a way to send a frame, a place for events and cycle
//! records; a [`LoopEdge`] also brings the next input (a frame, the time, a bus error).
//! [`deliver`] hands a call's effects to an edge, cycle bookkeeping included; [`drive`] runs a
//! node to its end over a loop edge. The real-time and lock-step loop over a bus, the in-process run, `hil resim` and the
//! tests are edges: none of them repeats what a finished cycle takes.

use crate::daq::DaqProfile;
use crate::node::{ControllerNode, Effects, NodeEvent, Outcome, Wake};
use crate::record::CycleRecord;
use protocol::can_error::ErrorClass;
use protocol::CanFrame;

/// Why a frame did not leave.
#[derive(Debug)]
pub enum SendFailure<E> {
    /// The transmit queue was full: the node judges it (it tolerates this for up to its
    /// stale-feedback limit), the transport counts it.
    QueueFull(E),
    /// Anything else: the loop ends with this error.
    Failed(E),
}

/// What the edge hands the node next.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// A frame received at `now_ns`.
    Frame { now_ns: u64, frame: CanFrame },
    /// Time passed: it is now `now_ns`.
    Time { now_ns: u64 },
    /// The bus reported errors of these classes.
    BusError(Vec<ErrorClass>),
}

/// What a loop gives the node.
pub trait Edge {
    type Error;

    /// The time now, on the clock the node runs on (monotonic, or simulated), ns.
    fn now_ns(&mut self) -> u64;

    /// Send one frame, in the order the node produced it, in (or, past the last, after) its
    /// `cycle`.
    fn send(&mut self, frame: &CanFrame, cycle: u64) -> Result<(), SendFailure<Self::Error>>;

    /// A lifecycle or safety event of the node's.
    fn event(&mut self, event: &NodeEvent);

    /// A cycle is complete: its command went out.
    fn cycle(&mut self, record: &CycleRecord);
}

/// An edge that also drives the node: it waits as the node asks and brings what came.
pub trait LoopEdge: Edge {
    /// Wait as the node asks and say what happened; `None` ends the loop (the node is done
    /// and nothing is left to hand it).
    fn wait(&mut self, wake: Wake) -> Result<Option<Input>, Self::Error>;

    /// Between two waits, once the effects are delivered: a stop request, a gain change, an
    /// abandoned run. The default does nothing.
    fn between<P: DaqProfile>(
        &mut self,
        _node: &mut ControllerNode<P>,
        _fx: &mut Effects,
    ) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// Hand what the node produced to the edge: its frames in order, its events, and when a
/// cycle is computed, the cycle's completion at the edge's time once its command is out (and
/// whatever that completion produces in turn). `fx` is empty afterwards, but on an error:
/// then its events are still there, for the caller to log with the stop it sends.
pub fn deliver<P: DaqProfile, E: Edge>(
    node: &mut ControllerNode<P>,
    fx: &mut Effects,
    edge: &mut E,
) -> Result<(), E::Error> {
    loop {
        send_all(node, fx, edge)?;
        // The command is out: the cycle's timing is taken now, before any logging.
        if std::mem::take(&mut fx.cycle_done) && node.outcome().is_none() {
            let now = edge.now_ns();
            edge.cycle(node.cycle_sent(now, fx));
            continue;
        }
        for e in fx.events.drain(..) {
            edge.event(&e);
        }
        return Ok(());
    }
}

/// Send the frames in `fx`, in order. A frame the full transmit queue refused is the node's to
/// judge; any other failure ends the run.
fn send_all<P: DaqProfile, E: Edge>(
    node: &mut ControllerNode<P>,
    fx: &mut Effects,
    edge: &mut E,
) -> Result<(), E::Error> {
    let mut i = 0;
    while i < fx.frames.len() {
        let frame = fx.frames[i];
        i += 1;
        match edge.send(&frame, node.cycle()) {
            Ok(()) => node.on_send_ok(),
            Err(SendFailure::QueueFull(e)) => {
                // The frames of a stop or a finish (0 V, the e-stop, the disable) are not to
                // be dropped: the loop's error path sends them again one by one. Once the bus
                // is lost they are tried and counted, and the error says the DAQ's watchdog
                // stops the motors.
                match node.outcome() {
                    Some(Outcome::BusLost { .. }) => continue,
                    Some(_) => {
                        fx.frames.clear();
                        return Err(e);
                    }
                    None => {}
                }
                let now = edge.now_ns();
                if node.on_send_failed(now, fx) {
                    // The bus is lost: the node put the stop's frames in place of the rest.
                    i = 0;
                }
            }
            Err(SendFailure::Failed(e)) => {
                fx.frames.clear();
                return Err(e);
            }
        }
    }
    fx.frames.clear();
    Ok(())
}

/// Run `node` over `edge` to its end: start it at the edge's time, then deliver its effects,
/// let the edge act between waits, and hand the node what each wait brought. On an error the
/// node is left as it was: the caller decides what a failing edge still owes the DAQ.
pub fn drive<P: DaqProfile, E: LoopEdge>(
    node: &mut ControllerNode<P>,
    fx: &mut Effects,
    edge: &mut E,
) -> Result<(), E::Error> {
    let now = edge.now_ns();
    node.start(now, fx);
    resume(node, fx, edge)
}

/// Drive a started `node` until the edge's wait says `None`: at its end, or where an edge
/// that runs the node a piece at a time (an exported FMU, a cycle a step) pauses it, to call
/// this again later.
pub fn resume<P: DaqProfile, E: LoopEdge>(
    node: &mut ControllerNode<P>,
    fx: &mut Effects,
    edge: &mut E,
) -> Result<(), E::Error> {
    loop {
        deliver(node, fx, edge)?;
        edge.between(node, fx)?;
        deliver(node, fx, edge)?;
        match edge.wait(node.wake())? {
            None => return Ok(()),
            Some(Input::Frame { now_ns, frame }) => node.on_frame(now_ns, &frame, fx),
            Some(Input::Time { now_ns }) => node.on_time(now_ns, fx),
            Some(Input::BusError(classes)) => node.on_bus_error(&classes, fx),
        }
    }
}
