//! `hil-can`: candump and cansend for every bus of the harness (the user-space bus included),
//! and a minimal protocol responder for checking a bus end to end.

use anyhow::{bail, Result};
use bus::can_error::ErrorClass;
use bus::{BusEvent, BusSpec, CanBus};
use clap::{Parser, Subcommand};
use protocol::messages::{Feedback, FeedbackStatus, Heartbeat, NodeState, PROTOCOL_VERSION};
use protocol::{encode, CanFrame, FaultBits, Message, NodeId, Receiver, SkipPolicy};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    version,
    about = "Dump, send and answer CAN frames on any bus of the pantograph harness"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print frames as they arrive, one per line in candump's `-L` style.
    Dump {
        /// socketcan:IFACE or local[:NAME]
        #[arg(long)]
        bus: BusSpec,
        /// Stop after this many frames.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds without a frame.
        #[arg(long)]
        idle_timeout: Option<f64>,
    },
    /// Send frames given as ID#HEXDATA (e.g. 080#00010203).
    Send {
        #[arg(long)]
        bus: BusSpec,
        #[arg(required = true)]
        frames: Vec<String>,
    },
    /// Put seeded random frames (random IDs, lengths and payloads) on the bus at a rate: foreign
    /// traffic for robustness tests.
    Flood {
        #[arg(long)]
        bus: BusSpec,
        /// Frames per second.
        #[arg(long, default_value_t = 5000.0)]
        rate: f64,
        #[arg(long)]
        seconds: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Write CAN error frames (CAN_ERR_FLAG set) of these classes, one frame each, as a
    /// controller's driver reports them (SocketCAN only; on vcan every reader gets them):
    /// error-warning, error-passive, error-active, bus-off, restarted, no-ack,
    /// lost-arbitration, controller, protocol, tx-timeout, transceiver, bus-error.
    Error {
        #[arg(long)]
        bus: BusSpec,
        #[arg(required = true, value_parser = parse_class)]
        classes: Vec<ErrorClass>,
    },
    /// Answer every valid SYNC with a FEEDBACK frame whose counts are the SYNC cycle and its
    /// negation; announce itself with a DAQ heartbeat first. For bus checks, not a plant.
    Respond {
        #[arg(long)]
        bus: BusSpec,
        /// Exit after answering this many SYNCs.
        #[arg(long)]
        count: u64,
        /// Give up after this many seconds without a SYNC.
        #[arg(long, default_value_t = 10.0)]
        idle_timeout: f64,
    },
}

fn parse_class(name: &str) -> Result<ErrorClass, String> {
    ErrorClass::from_name(name).ok_or_else(|| {
        let all: Vec<&str> = ErrorClass::ALL.iter().map(|c| c.name()).collect();
        format!(
            "unknown error class '{name}': expected one of {}",
            all.join(", ")
        )
    })
}

fn inject_errors(spec: &BusSpec, classes: &[ErrorClass]) -> Result<()> {
    let BusSpec::SocketCan { interface } = spec else {
        bail!("error frames exist only on SocketCAN, not on {spec}");
    };
    let b = bus::socketcan::SocketCanBus::open(interface, &[])?;
    for c in classes {
        let (bits, data) = c.frame();
        b.send_error_frame(bits, &data)?;
    }
    Ok(())
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Cmd::Dump {
            bus,
            count,
            idle_timeout,
        } => {
            let mut b = bus.open(&[])?;
            let mut n = 0u64;
            let idle = idle_timeout.map(Duration::from_secs_f64);
            while count.is_none_or(|c| n < c) {
                match b.recv(idle)? {
                    Some(BusEvent::Frame(f)) => {
                        println!(
                            "({}.{:06}) {} {}",
                            f.timestamp_ns / 1_000_000_000,
                            (f.timestamp_ns % 1_000_000_000) / 1000,
                            b.name(),
                            f.frame
                        );
                        n += 1;
                    }
                    Some(BusEvent::Error(e)) => println!("error frame: {}", e.description),
                    None => break,
                }
            }
        }
        Cmd::Send { bus, frames } => {
            let frames = frames
                .iter()
                .map(|f| bus::frame_syntax::parse_frame(f))
                .collect::<Result<Vec<_>, _>>()?;
            let mut b = bus.open(&[])?;
            for f in &frames {
                b.send(f)?;
            }
        }
        Cmd::Error { bus, classes } => inject_errors(&bus, &classes)?,
        Cmd::Respond {
            bus,
            count,
            idle_timeout,
        } => respond(bus, count, idle_timeout)?,
        Cmd::Flood {
            bus,
            rate,
            seconds,
            seed,
        } => flood(bus, rate, seconds, seed)?,
    }
    Ok(())
}

fn flood(spec: BusSpec, rate: f64, seconds: f64, seed: u64) -> Result<()> {
    if !(rate.is_finite() && rate > 0.0 && seconds.is_finite() && seconds > 0.0) {
        bail!("rate and seconds must be positive, got {rate} and {seconds}");
    }
    let mut b = spec.open(&[])?;
    // xorshift64*: a few lines, seeded, enough for junk frames.
    let mut x = seed.max(1);
    let mut next = || {
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    };
    let period_ns = (1e9 / rate) as u64;
    let start = bus::clock::monotonic_ns();
    let n = (rate * seconds) as u64;
    for k in 0..n {
        bus::clock::sleep_until_monotonic(start + k * period_ns);
        let r = next();
        let id = (r & 0x7FF) as u16;
        let len = ((r >> 11) % 9) as usize;
        let data = next().to_le_bytes();
        b.send(&CanFrame::new(id, &data[..len]).expect("11-bit ID, at most 8 bytes"))?;
    }
    eprintln!("sent {n} foreign frames");
    Ok(())
}

fn respond(spec: BusSpec, count: u64, idle_timeout: f64) -> Result<()> {
    let mut b = spec.open(&protocol::id::ALL)?;
    let hb = Message::Heartbeat(Heartbeat {
        node: NodeId::Daq,
        state: NodeState::Ready,
        faults: FaultBits::default(),
        rejected_frames: 0,
        protocol_version: PROTOCOL_VERSION,
    });
    let mut rx = Receiver::new(SkipPolicy::AcceptAndCount);
    let mut alive = 0u8;
    let mut answered = 0u64;
    let mut last_hello = Instant::now() - Duration::from_secs(1);
    let mut last_sync = Instant::now();
    while answered < count {
        // Announce until the first SYNC arrives, so a peer that joins late still sees us.
        if answered == 0 && last_hello.elapsed() > Duration::from_millis(20) {
            b.send(&encode(&hb, alive))?;
            alive = alive.wrapping_add(1);
            last_hello = Instant::now();
        }
        if last_sync.elapsed().as_secs_f64() > idle_timeout {
            bail!("no SYNC for {idle_timeout} s after {answered} answers");
        }
        let Some(BusEvent::Frame(f)) = b.recv(Some(Duration::from_millis(5)))? else {
            continue;
        };
        if let Ok(a) = rx.accept(&f.frame) {
            if let Message::Sync(s) = a.message {
                last_sync = Instant::now();
                let fb = Message::Feedback(Feedback {
                    sync_echo: s.cycle as u8,
                    counts: [s.cycle as i16, (s.cycle as i16).wrapping_neg()],
                    status: FeedbackStatus::default(),
                });
                b.send(&encode(&fb, answered as u8))?;
                answered += 1;
            }
        }
    }
    eprintln!(
        "answered {answered} SYNCs; rejected {}",
        rx.stats().rejected_total()
    );
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("hil-can: {e:#}");
        std::process::exit(2);
    }
}
