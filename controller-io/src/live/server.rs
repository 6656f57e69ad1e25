//! The server: the Foxglove WebSocket server, its channels and the publisher thread, up for as
//! long as the run.

use super::params::Gains;
use super::publisher::{Channels, Decimator, Publisher, ServerTime};
use super::tap::{LiveTap, Queue};
use super::{LiveError, LiveOptions};
use controller::config::{ControllerConfig, Mode};
use controller::gain_change::GainRefused;
use foxglove::websocket::Capability;
use foxglove::{Context, WebSocketServerHandle};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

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
