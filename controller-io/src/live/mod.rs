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

use std::time::Duration;
use thiserror::Error;

mod params;
mod publisher;
mod server;
mod tap;

pub use server::LiveServer;
pub use tap::{GainRequest, LiveTap};
// The parts use each other's items through `super::*`.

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

#[cfg(test)]
mod tests {
    use super::params::Gains;
    use super::publisher::{Decimator, CYCLE_KEY};
    use super::tap::{Item, Queue};
    use super::*;
    use controller::config::{ControllerConfig, Mode};
    use controller::gain_change::GainRefused;
    use foxglove::websocket::Parameter;
    use protocol::CanFrame;
    use std::sync::atomic::Ordering;
    use std::sync::mpsc::Receiver;
    use std::sync::Mutex;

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
