//! The live view: a Foxglove WebSocket server beside the control loop, an I/O edge like the
//! log. The control thread only pushes what happened (cycles, frames, events) into a bounded
//! queue that drops the oldest, never waiting and allocating nothing for a cycle or a frame;
//! a publisher thread decimates to the asked rate and logs to the Foxglove channels. Gains
//! set from Foxglove's Parameters panel are checked here, against the config's bounds, and
//! queued for the loop, which hands them to the node at a cycle boundary.
//!
//! Channels (log time: the simulated clock k·T in lock-step, the wall clock in real time):
//! - [`CYCLE_TOPIC`]: the cycle record, as the log has it (its `cycle` field);
//! - [`EVENTS_TOPIC`]: the events, as the log has them (`time_s` = cycle·T);
//! - `/live/joints/desired`, `/live/joints/measured`: `foxglove.JointStates` (θd, θ̂, with
//!   θ̇d and ω̂), stamped with the same log time as the cycle record;
//! - `/live/can/<MESSAGE>`: each CAN message of the DBC decoded to its signals (JSON, fields
//!   named as in the DBC) with its cycle and direction.

use bus::clock::wall_ns;
use controller::config::{ControllerConfig, Mode};
use controller::gain_change::{self, GainRefused};
use controller::node::NodeEvent;
use controller::record::CycleRecord;
use foxglove::messages::{JointState, JointStates, Timestamp};
use foxglove::websocket::{
    AnyClient, Capability, GetParametersResponder, Parameter, ParameterHandler, ParameterValue,
    SetParametersResponder,
};
use foxglove::{Channel, Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use hil_log::{EventRecord, CYCLE_TOPIC, EVENTS_TOPIC, FILE_DESCRIPTOR_SET};
use prost::Message;
use protocol::messages::{spec_of, MessageSpec, CATALOGUE};
use protocol::CanFrame;
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use thiserror::Error;

/// The default address: loopback only, since whoever reaches the port can change gains.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// The default rate of each channel, Hz.
pub const DEFAULT_RATE_HZ: f64 = 100.0;

/// Items the queue holds: about 2 s of a 1 kHz run's cycles and frames.
const QUEUE_LEN: usize = 8192;

/// In lock-step, the simulated clock is broadcast at most this often (wall time): each
/// broadcast takes a place in every client's control queue, and a full one drops the client.
const TIME_EVERY: Duration = Duration::from_millis(100);

/// How the live server runs.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveOptions {
    pub host: String,
    pub port: u16,
    /// Messages per second per channel; none: every cycle.
    pub rate_hz: Option<f64>,
    /// Refuse every gain change.
    pub read_only: bool,
}

impl LiveOptions {
    /// `HOST:PORT` (default [`DEFAULT_ADDR`]), `HZ` (`full` or 0: every cycle).
    pub fn parse(addr: &str, rate: &str, read_only: bool) -> Result<Self, LiveError> {
        let bad_addr = || LiveError::BadAddress(addr.to_owned());
        let (host, port) = addr.rsplit_once(':').ok_or_else(bad_addr)?;
        let port: u16 = port.parse().map_err(|_| bad_addr())?;
        if host.is_empty() {
            return Err(bad_addr());
        }
        let rate_hz = match rate {
            "full" => None,
            r => match r.parse::<f64>() {
                Ok(0.0) => None,
                Ok(hz) if hz.is_finite() && hz > 0.0 => Some(hz),
                _ => return Err(LiveError::BadRate(rate.to_owned())),
            },
        };
        Ok(Self {
            host: host
                .trim_start_matches('[')
                .trim_end_matches(']')
                .to_owned(),
            port,
            rate_hz,
            read_only,
        })
    }

    fn addr(&self) -> String {
        format!("{}:{}", self.host, self.port)
    }
}

#[derive(Debug, Error)]
pub enum LiveError {
    #[error("--live takes HOST:PORT (e.g. {DEFAULT_ADDR}), got '{0}'")]
    BadAddress(String),
    #[error("--live-rate takes messages per second per channel (a positive number), or full or 0 for every cycle, got '{0}'")]
    BadRate(String),
    #[error("cannot serve the live view on {addr}: {detail}")]
    Bind { addr: String, detail: String },
}

/// Whether the server could listen where `opts` says, for a program that starts it in
/// another process: a taken port then fails before anything starts (the port is let go
/// again at once).
pub fn check_free(opts: &LiveOptions) -> Result<(), LiveError> {
    std::net::TcpListener::bind((opts.host.as_str(), opts.port))
        .map(drop)
        .map_err(|e| LiveError::Bind {
            addr: opts.addr(),
            detail: e.to_string(),
        })
}

/// What the control thread hands the publisher.
#[derive(Debug)]
enum Item {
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
struct CycleSample {
    cycle: u64,
    t_s: f64,
    wall_ns: u64,
    theta_d: [f64; 2],
    theta_dot_d: [f64; 2],
    theta_hat: [f64; 2],
    omega_hat: [f64; 2],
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
    fn record(&self) -> CycleRecord {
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
struct Queue {
    items: Mutex<VecDeque<Item>>,
    /// Boxes of cycle samples the publisher is done with.
    // The boxes are what is pooled: each goes through the queue and back without allocating.
    #[allow(clippy::vec_box)]
    spare: Mutex<Vec<Box<CycleSample>>>,
    dropped: AtomicU64,
    /// Boxes the control thread let go of (the pool's lock was taken), to allocate again.
    lost_boxes: AtomicU64,
}

impl Queue {
    fn new() -> Self {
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
    fn push(&self, item: Item) {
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
    fn give_back(&self, b: Box<CycleSample>) {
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
    queue: Arc<Queue>,
    /// The cycle the frames now going out or coming in belong to.
    cycle: AtomicU64,
    gains: Mutex<Receiver<GainRequest>>,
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

/// The Parameters capability: the running law's gains; a set is checked against the config's
/// bounds and queued for the loop, or refused with the reason (to the asking client).
struct Gains {
    cfg: Mutex<ControllerConfig>,
    /// Why every change is refused, when it is.
    refused: Option<GainRefused>,
    to_loop: SyncSender<GainRequest>,
}

impl Gains {
    fn current(&self, names: &[String]) -> Vec<Parameter> {
        let cfg = self.cfg.lock().expect("gains lock");
        gain_change::live_gains(&cfg)
            .into_iter()
            .filter(|(n, _)| names.is_empty() || names.iter().any(|m| m == n))
            .map(|(n, v)| Parameter::float64(n, v))
            .collect()
    }

    fn set_one(&self, p: &Parameter) -> Result<(), GainRefused> {
        if let Some(why) = &self.refused {
            return Err(why.clone());
        }
        let value = match &p.value {
            Some(ParameterValue::Float64(v)) => *v,
            Some(ParameterValue::Integer(i)) => *i as f64,
            other => {
                return Err(GainRefused::NotANumber {
                    name: p.name.clone(),
                    got: format!("{other:?}"),
                })
            }
        };
        let mut cfg = self.cfg.lock().expect("gains lock");
        let gains = gain_change::check(&cfg, &p.name, value)?;
        match self.to_loop.try_send(GainRequest {
            name: p.name.clone(),
            value,
        }) {
            Ok(()) => {
                cfg.gains = gains;
                Ok(())
            }
            Err(TrySendError::Full(_)) => Err(GainRefused::Busy),
            Err(TrySendError::Disconnected(_)) => Err(GainRefused::RunOver),
        }
    }
}

impl ParameterHandler for Gains {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        responder.respond(self.current(&names));
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        for p in &parameters {
            if let Err(why) = self.set_one(p) {
                tracing::warn!("live gain change {} refused: {why}", p.name);
                client.send_error(format!("{} not changed: {why}", p.name));
            }
        }
        // The values as they now stand (a refused one unchanged).
        let names: Vec<String> = parameters.into_iter().map(|p| p.name).collect();
        responder.respond(self.current(&names));
    }
}

/// The running server and its publisher thread.
#[derive(Debug)]
pub struct LiveServer {
    tap: LiveTap,
    server: Option<Arc<WebSocketServerHandle>>,
    publisher: Option<std::thread::JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    /// The SDK context of the server and the channels: they close when it is dropped.
    _context: Arc<Context>,
    host: String,
    port: u16,
}

impl LiveServer {
    /// Listen now (so that a taken port fails before anything moves) for a run of `cfg`.
    pub fn start(opts: &LiveOptions, cfg: &ControllerConfig) -> Result<Self, LiveError> {
        let ctx = Context::new();
        let (to_loop, from_clients) = std::sync::mpsc::sync_channel(64);
        let lockstep = cfg.mode == Mode::Lockstep;
        let refused = if opts.read_only {
            Some(GainRefused::ReadOnly)
        } else if lockstep {
            Some(GainRefused::LockStep)
        } else {
            None
        };
        let mut capabilities = vec![Capability::Parameters];
        if lockstep {
            capabilities.push(Capability::Time);
        }
        let server = ctx
            .websocket_server()
            .name("pantograph controller")
            .bind(opts.host.clone(), opts.port)
            .capabilities(capabilities)
            .parameter_handler(Arc::new(Gains {
                cfg: Mutex::new(cfg.clone()),
                refused,
                to_loop,
            }))
            .start_blocking()
            .map_err(|e| LiveError::Bind {
                addr: opts.addr(),
                detail: match e {
                    foxglove::FoxgloveError::Bind(io) => io.to_string(),
                    other => other.to_string(),
                },
            })?;
        let port = server.port();
        let server = Arc::new(server);
        let queue = Arc::new(Queue::new());
        let stop = Arc::new(AtomicBool::new(false));
        let channels = Channels::new(&ctx);
        let publisher = {
            let (queue, stop) = (queue.clone(), stop.clone());
            let decimator = Decimator::new(opts.rate_hz, cfg.period_s());
            let period_s = cfg.period_s();
            let server = ServerTime(lockstep.then(|| server.clone()));
            std::thread::Builder::new()
                .name("live-publisher".into())
                .spawn(move || {
                    Publisher {
                        channels,
                        decimator,
                        period_s,
                        lockstep,
                        server,
                        last_time: None,
                    }
                    .run(&queue, &stop)
                })
                .expect("spawn the live publisher")
        };
        tracing::info!("live view on ws://{}:{port}", opts.host);
        Ok(Self {
            tap: LiveTap {
                queue,
                cycle: AtomicU64::new(0),
                gains: Mutex::new(from_clients),
            },
            server: Some(server),
            publisher: Some(publisher),
            stop,
            _context: ctx,
            host: opts.host.clone(),
            port,
        })
    }

    /// The port it listens on (the one asked, or the one given for port 0).
    pub fn port(&self) -> u16 {
        self.port
    }

    /// HOST:PORT it listens on.
    pub fn addr(&self) -> String {
        format!("{}:{}", self.host, self.port)
    }

    pub fn tap(&self) -> &LiveTap {
        &self.tap
    }

    /// Publish what is queued, then stop serving.
    pub fn finish(mut self) {
        self.shut();
    }

    fn shut(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(p) = self.publisher.take() {
            let _ = p.join();
        }
        let dropped = self.tap.queue.dropped.load(Ordering::Relaxed);
        if dropped > 0 {
            tracing::info!("live view: {dropped} item(s) dropped from the full queue");
        }
        // The publisher, joined, held the only other reference.
        if let Some(s) = self.server.take().and_then(Arc::into_inner) {
            // Clients get their close frames; one that does not read is not waited for long.
            let shutdown = s.stop();
            let (done, wait) = std::sync::mpsc::channel();
            std::thread::spawn(move || {
                shutdown.wait_blocking();
                let _ = done.send(());
            });
            let _ = wait.recv_timeout(Duration::from_secs(1));
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shut();
    }
}

/// The server's clock broadcast, in lock-step only.
struct ServerTime(Option<Arc<WebSocketServerHandle>>);

/// The Foxglove channels of the live view.
struct Channels {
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
    fn new(ctx: &Arc<Context>) -> Self {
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
struct Decimator {
    /// Seconds of run time between two messages of one channel (0: every one).
    every_s: f64,
    period_s: f64,
    /// Run time of each channel's last message, by channel ([`CYCLE_KEY`], else the CAN ID).
    last: HashMap<u32, f64>,
}

impl Decimator {
    fn new(rate_hz: Option<f64>, period_s: f64) -> Self {
        Self {
            every_s: rate_hz.map_or(0.0, |hz| 1.0 / hz),
            period_s,
            last: HashMap::new(),
        }
    }

    /// Whether the channel `key` is due at run time `t_s`; it is then marked sent.
    fn due(&mut self, key: u32, t_s: f64) -> bool {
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
struct Publisher {
    channels: Channels,
    decimator: Decimator,
    period_s: f64,
    lockstep: bool,
    server: ServerTime,
    last_time: Option<Instant>,
}

/// The key of the cycle channels in [`Decimator::last`] (no CAN ID is that large).
const CYCLE_KEY: u32 = u32::MAX;

impl Publisher {
    fn run(mut self, queue: &Queue, stop: &AtomicBool) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_parse_and_bad_ones_name_the_value() {
        let o = LiveOptions::parse(DEFAULT_ADDR, "100", false).unwrap();
        assert_eq!(
            (o.host.as_str(), o.port, o.rate_hz),
            ("127.0.0.1", 8765, Some(100.0))
        );
        assert_eq!(
            LiveOptions::parse("[::1]:9000", "full", true).unwrap().host,
            "::1"
        );
        assert_eq!(
            LiveOptions::parse("0.0.0.0:1", "0", false).unwrap().rate_hz,
            None
        );
        let e = LiveOptions::parse("localhost", "100", false).unwrap_err();
        assert!(e.to_string().contains("'localhost'"), "{e}");
        let e = LiveOptions::parse(DEFAULT_ADDR, "-3", false).unwrap_err();
        assert!(e.to_string().contains("'-3'"), "{e}");
    }

    fn gains(refused: Option<GainRefused>) -> (Gains, Receiver<GainRequest>) {
        let (to_loop, rx) = std::sync::mpsc::sync_channel(4);
        let cfg = ControllerConfig {
            law: controller::laws::LawKind::SMC,
            mode: Mode::Realtime,
            ..Default::default()
        };
        (
            Gains {
                cfg: Mutex::new(cfg),
                refused,
                to_loop,
            },
            rx,
        )
    }

    #[test]
    fn a_set_is_checked_then_queued_for_the_loop_and_a_read_only_server_refuses_all() {
        let (g, rx) = gains(None);
        g.set_one(&Parameter::float64("smc.k", 10.0)).unwrap();
        assert_eq!(
            rx.try_recv().unwrap(),
            GainRequest {
                name: "smc.k".into(),
                value: 10.0
            }
        );
        assert_eq!(
            g.current(&["smc.k".into()]),
            [Parameter::float64("smc.k", 10.0)]
        );
        // K may not be negative (the law's range), nor leave its live range nor more than
        // double or halve at once (the config's [live] limits); a string is not a number.
        assert!(matches!(
            g.set_one(&Parameter::float64("smc.k", -1.0)),
            Err(GainRefused::Invalid(_))
        ));
        assert!(matches!(
            g.set_one(&Parameter::float64("smc.k", 1e12)),
            Err(GainRefused::OutOfBounds { .. })
        ));
        assert!(matches!(
            g.set_one(&Parameter::float64("smc.k", 40.0)),
            Err(GainRefused::StepTooLarge { .. })
        ));
        assert!(matches!(
            g.set_one(&Parameter::string("smc.k", "3")),
            Err(GainRefused::NotANumber { .. })
        ));
        assert!(rx.try_recv().is_err(), "nothing refused reaches the loop");
        let (ro, rx) = gains(Some(GainRefused::ReadOnly));
        let e = ro.set_one(&Parameter::float64("smc.k", 10.0)).unwrap_err();
        assert!(e.to_string().contains("--live-read-only"), "{e}");
        assert!(rx.try_recv().is_err());
    }

    #[test]
    fn a_full_queue_drops_the_oldest_and_counts_it() {
        let q = Queue::new();
        let frame = CanFrame::new(0x80, &[]).unwrap();
        for cycle in 0..QUEUE_LEN as u64 + 10 {
            q.push(Item::Frame {
                cycle,
                transmitted: true,
                frame,
                wall_ns: 0,
            });
        }
        let items = q.items.lock().unwrap();
        assert_eq!(items.len(), QUEUE_LEN);
        assert!(matches!(items.front(), Some(Item::Frame { cycle: 10, .. })));
        assert_eq!(q.dropped.load(Ordering::Relaxed), 10);
    }

    #[test]
    fn channels_are_decimated_by_run_time_per_channel() {
        // 100 Hz of a 1 kHz loop: cycles 0, 10, 20, ...; each channel on its own.
        let mut d = Decimator::new(Some(100.0), 1e-3);
        let cycles: Vec<u64> = (0..35)
            .filter(|&k| d.due(CYCLE_KEY, k as f64 * 1e-3))
            .collect();
        assert_eq!(cycles, [0, 10, 20, 30]);
        assert!(d.due(0x100, 0.003));
        let mut full = Decimator::new(None, 1e-3);
        assert!((0..5).all(|k| full.due(CYCLE_KEY, k as f64 * 1e-3)));
    }
}
