//! Vector BLF, the binary log of CANoe and CANalyzer (and python-can's `BLFWriter`).
//!
//! Little-endian throughout. A 144-byte file header (`LOGG`, its size, the application and
//! format versions, the file's and the objects' sizes, the object count, the measurement's
//! start and stop as Windows SYSTEMTIME, UTC), then objects, each `LOBJ`, its header size, header
//! version, object size and type, padded to a multiple of 4. At the top level the objects are
//! log containers (type 10: compression 0 none or 2 zlib, the uncompressed size, the data),
//! whose data is a stream of the logged objects, split across containers wherever the
//! writer's buffer ended. A logged object's header (version 1 or 2) carries its time in 10 µs
//! or ns from the measurement's start, which has milliseconds.
//!
//! Read: CAN messages (types 1 and 86), error frames (73); other objects are skipped and
//! counted; CAN FD messages (100, 101) are refused by offset. A file cut short is read up to
//! its last whole object, as far as its last container decompresses. Written: one CAN message
//! or error frame per record, ns times, zlib containers of at most 128 KiB.

use super::civil::{civil_from_days, days_from_civil, weekday};
use super::{BusEvent, BusLogWriter, BusRecord, CanLog, Direction, Position};
use std::io::{Seek, SeekFrom, Write};
use thiserror::Error;

/// What cannot be read, and where.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("BLF at byte {offset}: {problem}")]
pub struct BlfError {
    /// In the file; for a logged object, the offset of the container it starts in.
    pub offset: u64,
    pub problem: String,
}

const FILE_HEADER_SIZE: usize = 144;
const OBJECT_HEADER_BASE: usize = 16;
const LOG_CONTAINER: u32 = 10;
const CAN_MESSAGE: u32 = 1;
const CAN_ERROR_EXT: u32 = 73;
const CAN_MESSAGE2: u32 = 86;
const CAN_FD_MESSAGE: u32 = 100;
const CAN_FD_MESSAGE_64: u32 = 101;
const NO_COMPRESSION: u16 = 0;
const ZLIB: u16 = 2;
/// An object's time in ns (else in 10 µs).
const TIME_ONE_NANS: u32 = 2;
const TIME_TEN_MICS: u32 = 1;
const EXTENDED_ID: u32 = 0x8000_0000;
const DIR_TX: u8 = 0x01;
const REMOTE: u8 = 0x80;
/// Uncompressed bytes per container, as Vector's and python-can's writers use.
const CONTAINER_BYTES: usize = 128 * 1024;
const NS: u64 = 1_000_000_000;

/// Windows SYSTEMTIME (year, month, weekday, day, hour, minute, second, ms) of Unix ns, UTC.
fn systemtime(ns: u64) -> [u16; 8] {
    let secs = ns / NS;
    let days = (secs / 86_400) as i64;
    let (y, mo, d) = civil_from_days(days);
    let s = secs % 86_400;
    [
        y as u16,
        mo as u16,
        weekday(days) as u16,
        d as u16,
        (s / 3600) as u16,
        (s / 60 % 60) as u16,
        (s % 60) as u16,
        (ns % NS / 1_000_000) as u16,
    ]
}

/// Unix ns of a SYSTEMTIME; `None` for one that is not a date (an all-zero one among them).
fn unix_ns(st: [u16; 8]) -> Option<u64> {
    let days = u64::try_from(days_from_civil(
        i64::from(st[0]),
        u32::from(st[1]),
        u32::from(st[3]),
    )?)
    .ok()?;
    if st[4] > 23 || st[5] > 59 || st[6] > 60 || st[7] > 999 {
        return None;
    }
    let secs = days * 86_400 + u64::from(st[4]) * 3600 + u64::from(st[5]) * 60 + u64::from(st[6]);
    // Past the year 2554 the ns do not fit: not a date this reader takes.
    secs.checked_mul(NS)?
        .checked_add(u64::from(st[7]) * 1_000_000)
}

/// Writes a BLF log: the objects go into zlib containers as they come, and the file header,
/// which holds the sizes, the count and the start and stop, is written again at the end.
#[derive(Debug)]
pub struct BlfWriter<W: Write + Seek> {
    out: W,
    buffer: Vec<u8>,
    start_ns: Option<u64>,
    stop_ns: u64,
    objects: u32,
    /// Bytes of the file, and of what it holds uncompressed, so far.
    file_bytes: u64,
    uncompressed_bytes: u64,
    finished: bool,
}

impl<W: Write + Seek> BlfWriter<W> {
    pub fn new(mut out: W) -> std::io::Result<Self> {
        out.write_all(&[0; FILE_HEADER_SIZE])?;
        Ok(Self {
            out,
            buffer: Vec::with_capacity(CONTAINER_BYTES + 64),
            start_ns: None,
            stop_ns: 0,
            objects: 0,
            file_bytes: FILE_HEADER_SIZE as u64,
            uncompressed_bytes: FILE_HEADER_SIZE as u64,
            finished: false,
        })
    }

    pub fn into_inner(self) -> W {
        self.out
    }

    /// Start the measurement at `ns` (cut to the millisecond), not at the first record's time:
    /// a log's records are in arrival order, and one before the start would be written at it.
    pub fn starting_at(mut self, ns: u64) -> Self {
        self.start_ns = Some(ns - ns % 1_000_000);
        self
    }

    fn object(&mut self, kind: u32, time_ns: u64, body: &[u8]) -> std::io::Result<()> {
        let start = *self.start_ns.get_or_insert(time_ns - time_ns % 1_000_000);
        self.stop_ns = self.stop_ns.max(time_ns);
        let header = OBJECT_HEADER_BASE + 16;
        let size = header + body.len();
        let b = &mut self.buffer;
        b.extend_from_slice(b"LOBJ");
        b.extend_from_slice(&(header as u16).to_le_bytes());
        b.extend_from_slice(&1u16.to_le_bytes());
        b.extend_from_slice(&(size as u32).to_le_bytes());
        b.extend_from_slice(&kind.to_le_bytes());
        b.extend_from_slice(&TIME_ONE_NANS.to_le_bytes());
        b.extend_from_slice(&0u16.to_le_bytes()); // client index
        b.extend_from_slice(&0u16.to_le_bytes()); // object version
        b.extend_from_slice(&time_ns.saturating_sub(start).to_le_bytes());
        b.extend_from_slice(body);
        // Padding of `size % 4` bytes, as python-can and Vector's readers skip it.
        b.resize(b.len() + size % 4, 0);
        self.objects += 1;
        while self.buffer.len() >= CONTAINER_BYTES {
            self.container(CONTAINER_BYTES)?;
        }
        Ok(())
    }

    /// The first `n` buffered bytes as one zlib container.
    fn container(&mut self, n: usize) -> std::io::Result<()> {
        let raw: Vec<u8> = self.buffer.drain(..n).collect();
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&raw)?;
        let data = z.finish()?;
        let size = OBJECT_HEADER_BASE + 16 + data.len();
        let mut head = Vec::with_capacity(32);
        head.extend_from_slice(b"LOBJ");
        head.extend_from_slice(&(OBJECT_HEADER_BASE as u16).to_le_bytes());
        head.extend_from_slice(&1u16.to_le_bytes());
        head.extend_from_slice(&(size as u32).to_le_bytes());
        head.extend_from_slice(&LOG_CONTAINER.to_le_bytes());
        head.extend_from_slice(&ZLIB.to_le_bytes());
        head.extend_from_slice(&[0; 6]);
        head.extend_from_slice(&(raw.len() as u32).to_le_bytes());
        head.extend_from_slice(&[0; 4]);
        self.out.write_all(&head)?;
        self.out.write_all(&data)?;
        let pad = size % 4;
        self.out.write_all(&[0; 3][..pad])?;
        self.file_bytes += (size + pad) as u64;
        self.uncompressed_bytes += (OBJECT_HEADER_BASE + 16 + raw.len()) as u64;
        Ok(())
    }

    fn file_header(&self) -> [u8; FILE_HEADER_SIZE] {
        let mut h = [0u8; FILE_HEADER_SIZE];
        h[0..4].copy_from_slice(b"LOGG");
        h[4..8].copy_from_slice(&(FILE_HEADER_SIZE as u32).to_le_bytes());
        // Application 5 (as python-can's writer), version 0.0.0; BLF format 2.6.8.1.
        h[8..16].copy_from_slice(&[5, 0, 0, 0, 2, 6, 8, 1]);
        h[16..24].copy_from_slice(&self.file_bytes.to_le_bytes());
        h[24..32].copy_from_slice(&self.uncompressed_bytes.to_le_bytes());
        h[32..36].copy_from_slice(&self.objects.to_le_bytes());
        let start = self.start_ns.unwrap_or(0);
        for (i, v) in systemtime(start)
            .into_iter()
            .chain(systemtime(self.stop_ns.max(start)))
            .enumerate()
        {
            h[40 + 2 * i..42 + 2 * i].copy_from_slice(&v.to_le_bytes());
        }
        h
    }
}

impl<W: Write + Seek> BusLogWriter for BlfWriter<W> {
    fn record(&mut self, r: &BusRecord) -> std::io::Result<()> {
        let dir = if r.direction == Direction::Tx {
            DIR_TX
        } else {
            0
        };
        let raw_id = |id: u32, extended: bool| id | if extended { EXTENDED_ID } else { 0 };
        match &r.event {
            BusEvent::Data { id, extended, data } => {
                let mut body = [0u8; 16];
                body[0..2].copy_from_slice(&r.channel.to_le_bytes());
                body[2] = dir;
                body[3] = data.len().min(8) as u8;
                body[4..8].copy_from_slice(&raw_id(*id, *extended).to_le_bytes());
                let n = data.len().min(8);
                body[8..8 + n].copy_from_slice(&data[..n]);
                self.object(CAN_MESSAGE, r.time_ns, &body)
            }
            BusEvent::Remote { id, extended, dlc } => {
                let mut body = [0u8; 16];
                body[0..2].copy_from_slice(&r.channel.to_le_bytes());
                body[2] = dir | REMOTE;
                body[3] = *dlc;
                body[4..8].copy_from_slice(&raw_id(*id, *extended).to_le_bytes());
                self.object(CAN_MESSAGE, r.time_ns, &body)
            }
            BusEvent::Error => {
                // channel, length, flags, ECC, position, DLC, frame length, ID, extended
                // flags, data: all but the channel unknown to a log of error frames.
                let mut body = [0u8; 32];
                body[0..2].copy_from_slice(&r.channel.to_le_bytes());
                self.object(CAN_ERROR_EXT, r.time_ns, &body)
            }
        }
    }

    fn finish(&mut self) -> std::io::Result<()> {
        if self.finished {
            return Ok(());
        }
        if !self.buffer.is_empty() {
            self.container(self.buffer.len())?;
        }
        let header = self.file_header();
        self.out.seek(SeekFrom::Start(0))?;
        self.out.write_all(&header)?;
        self.out.seek(SeekFrom::End(0))?;
        self.finished = true;
        self.out.flush()
    }
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// The largest container this reader inflates: far above the 128 KiB writers use, and a bound
/// on what a damaged size field can make it allocate.
pub const MAX_CONTAINER_BYTES: usize = 64 << 20;

/// The largest logged object this reader takes (a CAN message is 48 bytes; text objects of
/// other tools are kilobytes): what an object cut across containers may hold in memory.
pub const MAX_OBJECT_BYTES: usize = 1 << 20;

/// Read a BLF log. Damage is an error naming the byte offset; a file cut short is read up to
/// its last whole object, and [`CanLog::truncated`] says where it ends.
pub fn parse_blf(bytes: &[u8]) -> Result<CanLog, BlfError> {
    let err = |offset: usize, problem: String| BlfError {
        offset: offset as u64,
        problem,
    };
    if bytes.get(0..4) != Some(b"LOGG") {
        return Err(err(0, "not a BLF file (no LOGG signature)".into()));
    }
    let header_size = u32_at(bytes, 4).unwrap_or(0) as usize;
    if !(72..=bytes.len()).contains(&header_size) {
        return Err(err(
            4,
            format!(
                "a file header of {header_size} bytes in a file of {}",
                bytes.len()
            ),
        ));
    }
    let st =
        |at: usize| -> [u16; 8] { std::array::from_fn(|i| u16_at(bytes, at + 2 * i).unwrap_or(0)) };
    // A start that is not a date (some writers leave it zero): times from the epoch.
    let start_ns = unix_ns(st(40)).unwrap_or(0);
    let mut log = CanLog::default();
    let mut stream = Stream::default();
    let mut at = header_size;
    loop {
        // Padding between objects: up to 3 bytes before the next signature.
        let Some(pad) = (0..4).find(|p| bytes.get(at + p..at + p + 4) == Some(b"LOBJ")) else {
            let rest = &bytes[at.min(bytes.len())..];
            if rest.iter().all(|b| *b == 0) && rest.len() < 4 {
                break;
            }
            if rest.len() < OBJECT_HEADER_BASE && b"LOBJ".starts_with(&rest[..rest.len().min(4)]) {
                log.truncated = Some(format!(
                    "the file ends inside an object header at byte {at}"
                ));
                break;
            }
            return Err(err(at, "expected an object (LOBJ)".into()));
        };
        at += pad;
        let (Some(header), Some(size), Some(kind)) = (
            u16_at(bytes, at + 4),
            u32_at(bytes, at + 8),
            u32_at(bytes, at + 12),
        ) else {
            log.truncated = Some(format!(
                "the file ends inside an object header at byte {at}"
            ));
            break;
        };
        let (header, size) = (usize::from(header), size as usize);
        if size < OBJECT_HEADER_BASE || header > size {
            return Err(err(
                at,
                format!("an object of {size} bytes with a {header}-byte header"),
            ));
        }
        let whole = at + size <= bytes.len();
        let body = &bytes[(at + header).min(bytes.len())..(at + size).min(bytes.len())];
        if kind == LOG_CONTAINER {
            let method = u16_at(body, 0);
            let raw_size = u32_at(body, 8).map(|s| s as usize);
            let (Some(method), Some(raw_size)) = (method, raw_size) else {
                log.truncated = Some(format!(
                    "the file ends inside the log container at byte {at}"
                ));
                break;
            };
            if raw_size > MAX_CONTAINER_BYTES {
                return Err(err(at, format!("a log container of {raw_size} bytes uncompressed, above the {MAX_CONTAINER_BYTES} this reader takes")));
            }
            let data = &body[16.min(body.len())..];
            let raw = match method {
                NO_COMPRESSION => data[..raw_size.min(data.len())].to_vec(),
                ZLIB => match inflate(data, raw_size) {
                    Ok(raw) => raw,
                    Err(_) if !whole => vec![],
                    Err(e) => {
                        return Err(err(at, format!("the log container does not inflate: {e}")))
                    }
                },
                m => {
                    return Err(err(
                        at,
                        format!(
                            "a log container compressed by method {m}, not 0 (none) or 2 (zlib)"
                        ),
                    ))
                }
            };
            if whole && raw.len() != raw_size {
                return Err(err(
                    at,
                    format!(
                        "the log container inflates to {} bytes, its header says {raw_size}",
                        raw.len()
                    ),
                ));
            }
            stream.feed(&raw, at, start_ns, &mut log)?;
            if !whole {
                log.truncated = Some(format!(
                    "the file ends inside the log container at byte {at}: read up to its last whole object"
                ));
                break;
            }
        } else if !whole {
            log.truncated = Some(format!("the file ends inside an object at byte {at}"));
            break;
        } else {
            // A logged object outside a container (uncompressed files of old writers).
            stream.feed(&bytes[at..at + size], at, start_ns, &mut log)?;
        }
        at += size;
        if at >= bytes.len() {
            break;
        }
    }
    // What is left after the last object is its padding, or an object cut short.
    if log.truncated.is_none() && stream.pending.iter().any(|b| *b != 0) {
        log.truncated = Some(format!(
            "the last object is cut short ({} bytes of it at the end of the last container)",
            stream.pending.len()
        ));
    }
    Ok(log)
}

/// `data` inflated: at most `limit` bytes, as much as a cut stream gives. The output grows as
/// the data inflates, so a size field alone allocates nothing.
fn inflate(data: &[u8], limit: usize) -> Result<Vec<u8>, String> {
    let mut z = flate2::Decompress::new(true);
    let mut out = Vec::new();
    loop {
        out.reserve((limit - out.len()).min(256 << 10));
        let (read, written) = (z.total_in(), z.total_out());
        let input = &data[(read as usize).min(data.len())..];
        let status = z
            .decompress_vec(input, &mut out, flate2::FlushDecompress::Finish)
            .map_err(|e| e.to_string())?;
        let stuck = z.total_in() == read && z.total_out() == written;
        if status == flate2::Status::StreamEnd || out.len() >= limit || stuck {
            return Ok(out);
        }
    }
}

/// The logged objects' stream across containers: an object may start in one and end in the
/// next.
#[derive(Debug, Default)]
struct Stream {
    pending: Vec<u8>,
}

impl Stream {
    fn feed(
        &mut self,
        raw: &[u8],
        container_at: usize,
        start_ns: u64,
        log: &mut CanLog,
    ) -> Result<(), BlfError> {
        self.pending.extend_from_slice(raw);
        let b = std::mem::take(&mut self.pending);
        let err = |problem: String| BlfError {
            offset: container_at as u64,
            problem,
        };
        let mut pos = 0;
        loop {
            let Some(pad) = (0..4).find(|p| b.get(pos + p..pos + p + 4) == Some(b"LOBJ")) else {
                // Fewer than 8 bytes: padding, or the start of an object the next container
                // goes on with.
                let rest = &b[pos.min(b.len())..];
                if rest.len() >= 8 {
                    return Err(err(format!(
                        "expected a logged object (LOBJ) {pos} bytes into the container's data"
                    )));
                }
                self.pending = rest.to_vec();
                return Ok(());
            };
            let obj = pos + pad;
            let (Some(header), Some(version), Some(size), Some(kind)) = (
                u16_at(&b, obj + 4),
                u16_at(&b, obj + 6),
                u32_at(&b, obj + 8),
                u32_at(&b, obj + 12),
            ) else {
                self.pending = b[obj..].to_vec();
                return Ok(());
            };
            let (header, size) = (usize::from(header), size as usize);
            if size < OBJECT_HEADER_BASE + 16 || header > size || size > MAX_OBJECT_BYTES {
                return Err(err(format!(
                    "a logged object of {size} bytes with a {header}-byte header (objects are {}..={MAX_OBJECT_BYTES} bytes)",
                    OBJECT_HEADER_BASE + 16
                )));
            }
            if obj + size > b.len() {
                self.pending = b[obj..].to_vec();
                return Ok(());
            }
            let o = &b[obj..obj + size];
            let (flags, time) = match version {
                1 | 2 => (u32_at(o, 16).unwrap_or(0), u64_at(o, 24).unwrap_or(0)),
                v => {
                    return Err(err(format!(
                        "a logged object with header version {v}, not 1 or 2"
                    )))
                }
            };
            let offset_ns = match flags {
                TIME_TEN_MICS => time.checked_mul(10_000),
                _ => Some(time),
            };
            let time_ns = offset_ns
                .and_then(|t| t.checked_add(start_ns))
                .ok_or_else(|| err("an object's time runs past the year 2554".into()))?;
            let body = &o[header..];
            let at = Position::Offset(container_at as u64);
            match kind {
                CAN_MESSAGE | CAN_MESSAGE2 => {
                    let (Some(channel), Some(&fl), Some(&dlc), Some(raw_id)) =
                        (u16_at(body, 0), body.get(2), body.get(3), u32_at(body, 4))
                    else {
                        return Err(err(format!("a CAN message of {} bytes", body.len())));
                    };
                    let data = body
                        .get(8..16)
                        .ok_or_else(|| err("a CAN message without its 8 data bytes".into()))?;
                    let (id, extended) = (raw_id & 0x1FFF_FFFF, raw_id & EXTENDED_ID != 0);
                    if !extended && id > 0x7FF {
                        return Err(err(format!("the 11-bit ID {id:#x} is above 0x7ff")));
                    }
                    let direction = if fl & DIR_TX != 0 {
                        Direction::Tx
                    } else {
                        Direction::Rx
                    };
                    let event = if fl & REMOTE != 0 {
                        BusEvent::Remote { id, extended, dlc }
                    } else {
                        BusEvent::Data {
                            id,
                            extended,
                            data: data[..usize::from(dlc.min(8))].to_vec(),
                        }
                    };
                    log.records.push(BusRecord {
                        time_ns,
                        channel,
                        direction,
                        event,
                        at,
                    });
                }
                CAN_ERROR_EXT => {
                    let channel = u16_at(body, 0)
                        .ok_or_else(|| err("an error frame without its channel".into()))?;
                    log.records.push(BusRecord {
                        time_ns,
                        channel,
                        direction: Direction::Rx,
                        event: BusEvent::Error,
                        at,
                    });
                }
                CAN_FD_MESSAGE | CAN_FD_MESSAGE_64 => {
                    return Err(err(
                        "a CAN FD message: this harness's bus is classic CAN".into()
                    ))
                }
                _ => log.skipped += 1,
            }
            pos = obj + size;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn records(n: u64, t0: u64) -> Vec<BusRecord> {
        (0..n)
            .map(|k| BusRecord {
                time_ns: t0 + k * 250_123,
                channel: (k % 2 + 1) as u16,
                // An error frame has no direction in the formats: Rx.
                direction: if k % 3 == 0 && k % 50 != 7 {
                    Direction::Tx
                } else {
                    Direction::Rx
                },
                event: match k % 50 {
                    7 => BusEvent::Error,
                    9 => BusEvent::Remote {
                        id: 0x123,
                        extended: false,
                        dlc: 8,
                    },
                    11 => BusEvent::Data {
                        id: 0x1ABC_DEF0,
                        extended: true,
                        data: vec![1, 2],
                    },
                    _ => BusEvent::Data {
                        id: (k * 37 % 0x800) as u32,
                        extended: false,
                        data: (0..k % 9).map(|i| (k + i) as u8).collect(),
                    },
                },
                at: Position::Offset(0),
            })
            .collect()
    }

    fn written(rs: &[BusRecord]) -> Vec<u8> {
        let mut w = BlfWriter::new(Cursor::new(Vec::new())).unwrap();
        for r in rs {
            w.record(r).unwrap();
        }
        w.finish().unwrap();
        w.into_inner().into_inner()
    }

    #[test]
    fn written_records_read_back_to_the_nanosecond_across_containers() {
        // 20 000 objects of 48 bytes: about 940 KB, so objects split across 8 containers.
        let t0 = 1_766_589_255_123_456_789;
        let rs = records(20_000, t0);
        let bytes = written(&rs);
        assert_eq!(&bytes[0..4], b"LOGG");
        assert_eq!(u32_at(&bytes, 32), Some(20_000), "the object count");
        assert_eq!(
            u64_at(&bytes, 16),
            Some(bytes.len() as u64),
            "the file size"
        );
        let back = parse_blf(&bytes).unwrap();
        assert_eq!(back.truncated, None);
        assert_eq!(back.records.len(), rs.len());
        for (a, b) in rs.iter().zip(&back.records) {
            assert_eq!(
                (a.time_ns, a.channel, a.direction, &a.event),
                (b.time_ns, b.channel, b.direction, &b.event)
            );
        }
    }

    #[test]
    fn a_cut_file_reads_to_its_last_whole_object_and_damage_names_its_offset() {
        let rs = records(20_000, 1_766_589_255_000_000_000);
        let bytes = written(&rs);
        // Cut in the middle of a container: what the whole ones before it hold, and more.
        let mut containers = vec![];
        let mut at = FILE_HEADER_SIZE;
        while at < bytes.len() {
            let size = u32_at(&bytes, at + 8).unwrap() as usize;
            containers.push((at, size, u32_at(&bytes, at + 24).unwrap() as usize));
            at += size + size % 4;
        }
        assert!(containers.len() >= 7, "{} containers", containers.len());
        let (cut_in, size, _) = containers[containers.len() / 2];
        let whole_objects: usize = containers[..containers.len() / 2]
            .iter()
            .map(|c| c.2)
            .sum::<usize>()
            / 48;
        let cut = parse_blf(&bytes[..cut_in + size / 2]).unwrap();
        assert!(cut
            .truncated
            .as_deref()
            .unwrap()
            .contains("ends inside the log container"));
        let n = cut.records.len();
        assert!(
            n > whole_objects + 100 && n < 20_000,
            "{n} records, {whole_objects} in the whole containers"
        );
        assert_eq!(cut.records[n - 1].time_ns, rs[n - 1].time_ns);
        let mut bad = bytes.clone();
        // The first container's zlib data, a few hundred bytes in.
        for b in &mut bad[FILE_HEADER_SIZE + 32 + 200..FILE_HEADER_SIZE + 32 + 260] {
            *b ^= 0x5A;
        }
        let e = parse_blf(&bad).unwrap_err();
        assert_eq!(e.offset, FILE_HEADER_SIZE as u64, "{e}");
        assert!(parse_blf(b"LOGX")
            .unwrap_err()
            .to_string()
            .contains("no LOGG"));
        let mut not_obj = bytes[..FILE_HEADER_SIZE + 8].to_vec();
        not_obj[FILE_HEADER_SIZE..FILE_HEADER_SIZE + 4].copy_from_slice(b"XXXX");
        assert!(parse_blf(&not_obj)
            .unwrap_err()
            .to_string()
            .contains("expected an object"));
    }

    /// A logged CAN message object: header version 1 or 2, time `time` in the unit `flags`
    /// says, ID 0x123 on channel 3, two bytes.
    fn can_object(version: u16, flags: u32, time: u64) -> Vec<u8> {
        let header: usize = if version == 1 { 32 } else { 40 };
        let mut o = Vec::new();
        o.extend_from_slice(b"LOBJ");
        o.extend_from_slice(&(header as u16).to_le_bytes());
        o.extend_from_slice(&version.to_le_bytes());
        o.extend_from_slice(&((header + 16) as u32).to_le_bytes());
        o.extend_from_slice(&CAN_MESSAGE.to_le_bytes());
        o.extend_from_slice(&flags.to_le_bytes());
        o.extend_from_slice(&[0; 4]); // client index or status, object version
        o.extend_from_slice(&time.to_le_bytes());
        o.resize(header, 0); // v2: the original time stamp
        o.extend_from_slice(&3u16.to_le_bytes());
        o.extend_from_slice(&[DIR_TX, 2]);
        o.extend_from_slice(&0x123u32.to_le_bytes());
        o.extend_from_slice(&[0xAB, 0xCD, 0, 0, 0, 0, 0, 0]);
        o
    }

    #[test]
    fn object_headers_of_version_2_and_times_in_10_us_read_as_the_format_says() {
        // 2026-12-24 15:14:15.123 UTC as the measurement's start.
        let start = systemtime((20_811 * 86_400 + 15 * 3600 + 14 * 60 + 15) * NS + 123_000_000);
        let mut inner = can_object(2, TIME_TEN_MICS, 12_345);
        inner.extend(can_object(1, TIME_ONE_NANS, 7));
        let mut file = vec![0u8; FILE_HEADER_SIZE];
        file[0..4].copy_from_slice(b"LOGG");
        file[4..8].copy_from_slice(&(FILE_HEADER_SIZE as u32).to_le_bytes());
        for (i, v) in start.iter().enumerate() {
            file[40 + 2 * i..42 + 2 * i].copy_from_slice(&v.to_le_bytes());
        }
        // One stored (uncompressed) container.
        file.extend_from_slice(b"LOBJ");
        file.extend_from_slice(&16u16.to_le_bytes());
        file.extend_from_slice(&1u16.to_le_bytes());
        file.extend_from_slice(&((32 + inner.len()) as u32).to_le_bytes());
        file.extend_from_slice(&LOG_CONTAINER.to_le_bytes());
        file.extend_from_slice(&NO_COMPRESSION.to_le_bytes());
        file.extend_from_slice(&[0; 6]);
        file.extend_from_slice(&(inner.len() as u32).to_le_bytes());
        file.extend_from_slice(&[0; 4]);
        file.extend_from_slice(&inner);
        let log = parse_blf(&file).unwrap();
        let t0 = unix_ns(start).unwrap();
        let times: Vec<u64> = log.records.iter().map(|r| r.time_ns - t0).collect();
        // 12 345 units of 10 µs, then 7 ns.
        assert_eq!(times, [123_450_000, 7]);
        for r in &log.records {
            assert_eq!((r.channel, r.direction), (3, Direction::Tx));
            assert_eq!(
                r.event,
                BusEvent::Data {
                    id: 0x123,
                    extended: false,
                    data: vec![0xAB, 0xCD]
                }
            );
        }
    }

    #[test]
    fn systemtime_is_the_utc_date_with_milliseconds() {
        // 2026-12-24 15:14:15.123 UTC, a Thursday (day 20 811: see civil's test).
        let ns = (20_811 * 86_400 + 15 * 3600 + 14 * 60 + 15) * NS + 123_456_789;
        assert_eq!(systemtime(ns), [2026, 12, 4, 24, 15, 14, 15, 123]);
        assert_eq!(unix_ns(systemtime(ns)), Some(ns - 456_789));
        assert_eq!(unix_ns([0; 8]), None);
        // Found by the blf fuzz target: a start in the year 65535 overflowed its ns; such a
        // start is no date, and the file's times count from the epoch.
        assert_eq!(unix_ns([65_535, 12, 0, 24, 15, 14, 15, 123]), None);
        let mut file = vec![0u8; FILE_HEADER_SIZE];
        file[0..4].copy_from_slice(b"LOGG");
        file[4..8].copy_from_slice(&(FILE_HEADER_SIZE as u32).to_le_bytes());
        file[40..56]
            .copy_from_slice(&[0xFF, 0xFF, 12, 0, 0, 0, 24, 0, 15, 0, 14, 0, 15, 0, 123, 0]);
        assert_eq!(parse_blf(&file).unwrap().records, vec![]);
    }
}
