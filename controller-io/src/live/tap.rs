//! What the control thread hands the live view: cycles, frames and events into a bounded
//! queue that drops the oldest, never waiting and allocating nothing per item; and the gain
//! changes the view queued for the loop.

use super::QUEUE_LEN;
use bus::clock::wall_ns;
use controller::node::NodeEvent;
use controller::record::CycleRecord;
use protocol::CanFrame;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};

/// What the control thread hands the publisher.
#[derive(Debug)]
pub(super) enum Item {
    Cycle(Box<CycleSample>),
    Frame {
        cycle: u64,
        transmitted: bool,
        frame: CanFrame,
        wall_ns: u64,
    },
    Event(NodeEvent, u64),
}

/// A cycle record's values in fixed arrays: copied without allocating.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct CycleSample {
    cycle: u64,
    pub(super) t_s: f64,
    pub(super) wall_ns: u64,
    pub(super) theta_d: [f64; 2],
    pub(super) theta_dot_d: [f64; 2],
    pub(super) theta_hat: [f64; 2],
    pub(super) omega_hat: [f64; 2],
    e: [f64; 2],
    e_dot: [f64; 2],
    s: [f64; 2],
    u_eq: [f64; 2],
    u_sw: [f64; 2],
    u: [f64; 2],
    saturated: [bool; 2],
    xy_desired_m: [f64; 2],
    xy_measured_m: [f64; 2],
    feedback_valid: bool,
    counts: Option<[i32; 2]>,
    period_ns: u64,
    sync_to_feedback_ns: u64,
    compute_ns: u64,
    sync_to_command_ns: u64,
    deadline_missed: bool,
    frames_sent: u64,
    frames_received: u64,
    feedback_missing: u64,
}

fn pair<T: Copy + Default>(v: &[T]) -> [T; 2] {
    [
        v.first().copied().unwrap_or_default(),
        v.get(1).copied().unwrap_or_default(),
    ]
}

impl CycleSample {
    fn fill(&mut self, r: &CycleRecord, wall_ns: u64) {
        *self = CycleSample {
            cycle: r.cycle,
            t_s: r.t_s,
            wall_ns,
            theta_d: pair(&r.theta_d),
            theta_dot_d: pair(&r.theta_dot_d),
            theta_hat: pair(&r.theta_hat),
            omega_hat: pair(&r.omega_hat),
            e: pair(&r.e),
            e_dot: pair(&r.e_dot),
            s: pair(&r.s),
            u_eq: pair(&r.u_eq),
            u_sw: pair(&r.u_sw),
            u: pair(&r.u),
            saturated: pair(&r.saturated),
            xy_desired_m: pair(&r.xy_desired_m),
            xy_measured_m: pair(&r.xy_measured_m),
            feedback_valid: r.feedback_valid,
            counts: (r.counts.len() == 2).then(|| pair(&r.counts)),
            period_ns: r.period_ns,
            sync_to_feedback_ns: r.sync_to_feedback_ns,
            compute_ns: r.compute_ns,
            sync_to_command_ns: r.sync_to_command_ns,
            deadline_missed: r.deadline_missed,
            frames_sent: r.frames_sent,
            frames_received: r.frames_received,
            feedback_missing: r.feedback_missing,
        };
    }

    /// The record again, as the log holds it.
    pub(super) fn record(&self) -> CycleRecord {
        CycleRecord {
            cycle: self.cycle,
            t_s: self.t_s,
            theta_d: self.theta_d.to_vec(),
            theta_dot_d: self.theta_dot_d.to_vec(),
            theta_hat: self.theta_hat.to_vec(),
            omega_hat: self.omega_hat.to_vec(),
            e: self.e.to_vec(),
            e_dot: self.e_dot.to_vec(),
            s: self.s.to_vec(),
            u_eq: self.u_eq.to_vec(),
            u_sw: self.u_sw.to_vec(),
            u: self.u.to_vec(),
            saturated: self.saturated.to_vec(),
            xy_desired_m: self.xy_desired_m.to_vec(),
            xy_measured_m: self.xy_measured_m.to_vec(),
            feedback_valid: self.feedback_valid,
            counts: self.counts.map_or(vec![], |c| c.to_vec()),
            period_ns: self.period_ns,
            sync_to_feedback_ns: self.sync_to_feedback_ns,
            compute_ns: self.compute_ns,
            sync_to_command_ns: self.sync_to_command_ns,
            deadline_missed: self.deadline_missed,
            frames_sent: self.frames_sent,
            frames_received: self.frames_received,
            feedback_missing: self.feedback_missing,
        }
    }
}

/// The bounded queue between the control thread and the publisher: full, it drops the
/// oldest. Its buffers are allocated once (cycle samples are boxed in a pool handed back and
/// forth), so a push allocates nothing.
#[derive(Debug)]
pub(super) struct Queue {
    pub(super) items: Mutex<VecDeque<Item>>,
    /// Boxes of cycle samples the publisher is done with.
    // The boxes are what is pooled: each goes through the queue and back without allocating.
    #[allow(clippy::vec_box)]
    spare: Mutex<Vec<Box<CycleSample>>>,
    pub(super) dropped: AtomicU64,
    /// Boxes the control thread let go of (the pool's lock was taken), to allocate again.
    lost_boxes: AtomicU64,
}

impl Queue {
    pub(super) fn new() -> Self {
        Self {
            items: Mutex::new(VecDeque::with_capacity(QUEUE_LEN)),
            spare: Mutex::new((0..QUEUE_LEN / 2).map(|_| Box::default()).collect()),
            dropped: AtomicU64::new(0),
            lost_boxes: AtomicU64::new(0),
        }
    }

    /// From the control thread, never waiting: the publisher holds the lock only to swap the
    /// queue out, but a publisher preempted while holding it must not hold up a cycle (a
    /// real-time thread would wait on a lower-priority one); the item is dropped instead.
    pub(super) fn push(&self, item: Item) {
        let Ok(mut q) = self.items.try_lock() else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            if let Item::Cycle(b) = item {
                self.try_give_back(b);
            }
            return;
        };
        if q.len() == QUEUE_LEN {
            if let Some(Item::Cycle(b)) = q.pop_front() {
                self.try_give_back(b);
            }
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        q.push_back(item);
    }

    /// A box back to the pool from the control thread; with the pool's lock taken it is let
    /// go, and the publisher allocates its replacement.
    fn try_give_back(&self, b: Box<CycleSample>) {
        match self.spare.try_lock() {
            Ok(mut spare) if spare.len() < QUEUE_LEN / 2 => spare.push(b),
            Ok(_) => {}
            Err(_) => {
                self.lost_boxes.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// A box back to the pool from the publisher, with the replacements of boxes let go.
    pub(super) fn give_back(&self, b: Box<CycleSample>) {
        let mut spare = self.spare.lock().expect("live pool lock");
        for _ in 0..self.lost_boxes.swap(0, Ordering::Relaxed) {
            spare.push(Box::default());
        }
        if spare.len() < QUEUE_LEN / 2 {
            spare.push(b);
        }
    }
}

/// A gain change asked for from a client, already checked.
#[derive(Debug, Clone, PartialEq)]
pub struct GainRequest {
    pub name: String,
    pub value: f64,
}

/// The control loop's side of the live server: pushes, and the gain changes to apply.
#[derive(Debug)]
pub struct LiveTap {
    pub(super) queue: Arc<Queue>,
    /// The cycle the frames now going out or coming in belong to.
    pub(super) cycle: AtomicU64,
    pub(super) gains: Mutex<Receiver<GainRequest>>,
}

impl LiveTap {
    /// A cycle is complete.
    pub fn cycle(&self, r: &CycleRecord) {
        let now = wall_ns();
        self.cycle.store(r.cycle + 1, Ordering::Relaxed);
        // Never waits (see `Queue::push`): with the pool's lock taken, no box this cycle.
        let spare = self.queue.spare.try_lock().ok().and_then(|mut s| s.pop());
        // With no box to spare the publisher is far behind: this cycle is dropped.
        let Some(mut b) = spare else {
            self.queue.dropped.fetch_add(1, Ordering::Relaxed);
            return;
        };
        b.fill(r, now);
        self.queue.push(Item::Cycle(b));
    }

    pub fn frame(&self, frame: &CanFrame, transmitted: bool) {
        self.queue.push(Item::Frame {
            cycle: self.cycle.load(Ordering::Relaxed),
            transmitted,
            frame: *frame,
            wall_ns: wall_ns(),
        });
    }

    pub fn event(&self, e: &NodeEvent) {
        self.queue.push(Item::Event(e.clone(), wall_ns()));
    }

    /// The next gain change a client asked for, if any (never waits).
    pub fn next_gain(&self) -> Option<GainRequest> {
        self.gains.lock().expect("gain queue lock").try_recv().ok()
    }
}
