//! The publisher thread: decimates the tap's items to the asked rate and logs them to the
//! Foxglove channels (cycle records, events, joint states, each CAN message decoded).

use super::tap::{CycleSample, Item, Queue};
use super::{QUEUE_LEN, TIME_EVERY};
use foxglove::messages::{JointState, JointStates, Timestamp};
use foxglove::{Channel, Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use hil_schema::{EventRecord, CYCLE_TOPIC, EVENTS_TOPIC, FILE_DESCRIPTOR_SET};
use prost::Message;
use protocol::messages::{spec_of, MessageSpec, CATALOGUE};
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The server's clock broadcast, in lock-step only.
pub(super) struct ServerTime(pub(super) Option<Arc<WebSocketServerHandle>>);

/// The Foxglove channels of the live view.
pub(super) struct Channels {
    cycle: Arc<RawChannel>,
    events: Arc<RawChannel>,
    desired: Channel<JointStates>,
    measured: Channel<JointStates>,
    /// By CAN ID.
    can: HashMap<u16, (&'static MessageSpec, Arc<RawChannel>)>,
}

fn protobuf(ctx: &Arc<Context>, topic: &str, schema: &str) -> Arc<RawChannel> {
    ctx.channel_builder(topic)
        .message_encoding("protobuf")
        .schema(Schema::new(schema, "protobuf", FILE_DESCRIPTOR_SET))
        .build_raw()
        .expect("a channel with a schema and an encoding")
}

/// The JSON schema of a CAN message's channel: its cycle, direction and DBC signals.
fn can_schema(spec: &MessageSpec) -> Vec<u8> {
    let mut props = serde_json::Map::new();
    props.insert("cycle".into(), serde_json::json!({"type": "integer"}));
    props.insert("transmitted".into(), serde_json::json!({"type": "boolean"}));
    for s in spec.signals {
        props.insert(
            s.name.into(),
            serde_json::json!({"type": "number", "description": s.unit}),
        );
    }
    serde_json::to_vec(&serde_json::json!({
        "title": spec.name,
        "type": "object",
        "properties": props,
    }))
    .expect("a schema serialises")
}

impl Channels {
    pub(super) fn new(ctx: &Arc<Context>) -> Self {
        let can = CATALOGUE
            .iter()
            .map(|spec| {
                let ch = ctx
                    .channel_builder(format!("/live/can/{}", spec.name))
                    .message_encoding("json")
                    .schema(Schema::new(
                        format!("pantograph.can.{}", spec.name),
                        "jsonschema",
                        can_schema(spec),
                    ))
                    .build_raw()
                    .expect("a channel with a schema and an encoding");
                (spec.id, (spec, ch))
            })
            .collect();
        Self {
            cycle: protobuf(ctx, CYCLE_TOPIC, "pantograph.ControllerCycle"),
            events: protobuf(ctx, EVENTS_TOPIC, "pantograph.Event"),
            desired: ctx.channel_builder("/live/joints/desired").build(),
            measured: ctx.channel_builder("/live/joints/measured").build(),
            can,
        }
    }
}

/// Which messages go out at the asked rate, by run time, each channel on its own.
#[derive(Debug)]
pub(super) struct Decimator {
    /// Seconds of run time between two messages of one channel (0: every one).
    every_s: f64,
    period_s: f64,
    /// Run time of each channel's last message, by channel ([`CYCLE_KEY`], else the CAN ID).
    last: HashMap<u32, f64>,
}

impl Decimator {
    pub(super) fn new(rate_hz: Option<f64>, period_s: f64) -> Self {
        Self {
            every_s: rate_hz.map_or(0.0, |hz| 1.0 / hz),
            period_s,
            last: HashMap::new(),
        }
    }

    /// Whether the channel `key` is due at run time `t_s`; it is then marked sent.
    pub(super) fn due(&mut self, key: u32, t_s: f64) -> bool {
        match self.last.get(&key) {
            // Half a period of slack: 100 Hz of a 1 kHz run is every 10th cycle exactly.
            Some(&last) if t_s - last < self.every_s - self.period_s / 2.0 => false,
            _ => {
                self.last.insert(key, t_s);
                true
            }
        }
    }
}

/// Decimates and logs what the control thread queued.
pub(super) struct Publisher {
    pub(super) channels: Channels,
    pub(super) decimator: Decimator,
    pub(super) period_s: f64,
    pub(super) lockstep: bool,
    pub(super) server: ServerTime,
    pub(super) last_time: Option<Instant>,
}

/// The key of the cycle channels in [`Decimator::last`] (no CAN ID is that large).
pub(super) const CYCLE_KEY: u32 = u32::MAX;

impl Publisher {
    pub(super) fn run(mut self, queue: &Queue, stop: &AtomicBool) {
        let mut batch = VecDeque::with_capacity(QUEUE_LEN);
        loop {
            let stopping = stop.load(Ordering::SeqCst);
            std::mem::swap(
                &mut *queue.items.lock().expect("live queue lock"),
                &mut batch,
            );
            for item in batch.drain(..) {
                self.publish(item, queue);
            }
            if stopping {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The log time of a message at run time `t_s`, seen at `wall_ns`.
    fn log_time(&self, t_s: f64, wall_ns: u64) -> u64 {
        if self.lockstep {
            (t_s * 1e9).round() as u64
        } else {
            wall_ns
        }
    }

    fn publish(&mut self, item: Item, queue: &Queue) {
        match item {
            Item::Cycle(c) => {
                if self.decimator.due(CYCLE_KEY, c.t_s) {
                    self.cycle(&c);
                }
                queue.give_back(c);
            }
            Item::Frame {
                cycle,
                transmitted,
                frame,
                wall_ns,
            } => {
                let Some(spec) = spec_of(frame.id()) else {
                    return;
                };
                let t_s = cycle as f64 * self.period_s;
                if frame.data().len() < spec.len || !self.decimator.due(u32::from(frame.id()), t_s)
                {
                    return;
                }
                let mut msg = serde_json::Map::new();
                msg.insert("cycle".into(), cycle.into());
                msg.insert("transmitted".into(), transmitted.into());
                for s in spec.signals {
                    let raw = if s.signed {
                        s.get_signed(frame.data())
                    } else {
                        s.get(frame.data()) as i64
                    };
                    msg.insert(s.name.into(), s.physical(raw).into());
                }
                let bytes = serde_json::to_vec(&msg).expect("JSON serialises");
                let (_, ch) = &self.channels.can[&frame.id()];
                ch.log_with_meta(
                    &bytes,
                    PartialMetadata::with_log_time(self.log_time(t_s, wall_ns)),
                );
            }
            Item::Event(e, wall_ns) => {
                let at = self.log_time(e.t_s, wall_ns);
                let rec = EventRecord {
                    timestamp_ns: at,
                    time_s: e.t_s,
                    kind: e.kind.into(),
                    detail: e.detail,
                };
                self.channels
                    .events
                    .log_with_meta(&rec.encode_to_vec(), PartialMetadata::with_log_time(at));
            }
        }
    }

    fn cycle(&mut self, c: &CycleSample) {
        let at = self.log_time(c.t_s, c.wall_ns);
        let meta = PartialMetadata::with_log_time(at);
        self.channels
            .cycle
            .log_with_meta(&c.record().encode_to_vec(), meta);
        let stamp = Timestamp::new((at / 1_000_000_000) as u32, (at % 1_000_000_000) as u32);
        let joints = |angle: [f64; 2], speed: [f64; 2]| JointStates {
            timestamp: Some(stamp),
            joints: (0..2)
                .map(|j| JointState {
                    name: format!("joint{}", j + 1),
                    position: Some(angle[j]),
                    velocity: Some(speed[j]),
                    acceleration: None,
                    effort: None,
                })
                .collect(),
        };
        self.channels
            .desired
            .log_with_time(&joints(c.theta_d, c.theta_dot_d), at);
        self.channels
            .measured
            .log_with_time(&joints(c.theta_hat, c.omega_hat), at);
        if let Some(server) = &self.server.0 {
            let due = self.last_time.is_none_or(|t| t.elapsed() >= TIME_EVERY);
            if due {
                server.broadcast_time(at);
                self.last_time = Some(Instant::now());
            }
        }
    }
}
