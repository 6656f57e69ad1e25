//! ASAM MDF 4 bus logging, the measurement file of CANape, asammdf and most hardware loggers.
//!
//! An MDF 4 file is a 64-byte identification block, then blocks anywhere in the file, each
//! `##XX`, its length, its links (file offsets, 0 for none) and its data, little-endian. The
//! header (`HD`, at byte 64) links the data groups (`DG`); a data group links its channel
//! groups (`CG`) and its data (one `DT` block, or a list `DL` of `DT` or deflated `DZ` blocks,
//! maybe under a header list `HL`). A channel group's records are of one size; its channels
//! (`CN`) say where in the record each value lies. Several channel groups in one data group
//! ("unsorted") prefix each record with the group's record ID.
//!
//! Bus logging lays a CAN frame out as a channel group of the bus-event kind: a time master
//! channel (`Timestamp`, seconds from the header's start) and a structure channel
//! `CAN_DataFrame` (or `CAN_ErrorFrame`, `CAN_RemoteFrame`) whose members are `.BusChannel`,
//! `.ID`, `.IDE`, `.DLC`, `.DataLength`, `.DataBytes` and `.Dir` (0 received, 1 sent).
//!
//! Read: sorted and unsorted data groups, DT, DL, HL and DZ (deflate, and deflate after
//! transposition), a master channel of floats or integers with an identity, linear or rational
//! conversion, `DataBytes` fixed in the record or of variable length (signal data, or a VLSD
//! channel group), `Dir` as a number or as the text `Rx`/`Tx`. Groups of other channels are
//! skipped and counted. The frames of all groups come out in time order, each group's in its
//! own order. CAN FD frames are refused by offset. A file cut short is read up to its last whole
//! record, as far as its data reaches.
//!
//! Written: MDF 4.10, one unsorted data group with three channel groups per bus (data, error
//! and remote frames), the bus named in the group's source and acquisition name; the records
//! stream into one `DT` block, and `finish` writes its length and the groups' counts. Until
//! then the file says it is unfinished, and a reader takes what was written.

use super::{BusEvent, BusLogWriter, BusRecord, CanLog, Direction, Position};
use std::collections::{BTreeMap, HashSet};
use std::io::{Read, Seek, SeekFrom, Write};
use thiserror::Error;

/// What cannot be read, and where.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("MDF at byte {offset}: {problem}")]
pub struct MdfError {
    /// Of the block (or record) the problem is in.
    pub offset: u64,
    pub problem: String,
}

fn err<T>(offset: u64, problem: impl Into<String>) -> Result<T, MdfError> {
    Err(MdfError {
        offset,
        problem: problem.into(),
    })
}

const ID_SIZE: usize = 64;
const HEADER_AT: u64 = 64;
const BLOCK_HEADER: usize = 24;
/// The identification of a finished and an unfinished file.
const FINISHED: &[u8; 8] = b"MDF     ";
const UNFINISHED: &[u8; 8] = b"UnFinMF ";
/// Unfinished because the channel groups' counts and the last DT's length are not written.
const UNFIN_CYCLE_COUNTS: u16 = 0x01;
const UNFIN_DT_LENGTH: u16 = 0x04;

// Channel types, sync types and data types.
const CN_FIXED: u8 = 0;
const CN_VLSD: u8 = 1;
const CN_MASTER: u8 = 2;
const CN_VIRTUAL_MASTER: u8 = 3;
const SYNC_TIME: u8 = 1;
const UINT_LE: u8 = 0;
const UINT_BE: u8 = 1;
const INT_LE: u8 = 2;
const INT_BE: u8 = 3;
const FLOAT_LE: u8 = 4;
const FLOAT_BE: u8 = 5;
const STRING_LATIN1: u8 = 6;
const STRING_UTF8: u8 = 7;
const BYTE_ARRAY: u8 = 10;
// Flags.
const CG_VLSD: u16 = 0x01;
const CG_BUS_EVENT: u16 = 0x02;
const CG_PLAIN_BUS_EVENT: u16 = 0x04;
const CN_BUS_EVENT: u32 = 1 << 10;
// Source information: a bus, CAN.
const SOURCE_BUS: u8 = 2;
const BUS_CAN: u8 = 2;
// Conversions: identity, linear, rational.
const CC_IDENTITY: u8 = 0;
const CC_LINEAR: u8 = 1;
const CC_RATIONAL: u8 = 2;
// Deflate, and deflate after transposition.
const ZIP_DEFLATE: u8 = 0;
const ZIP_TRANSPOSE_DEFLATE: u8 = 1;
const NS: f64 = 1e9;

/// The three frame groups of bus logging, by the name of their structure channel.
const FRAME_KINDS: [&str; 3] = ["CAN_DataFrame", "CAN_ErrorFrame", "CAN_RemoteFrame"];

// ---------------------------------------------------------------------------------------------
// Writing

/// Where each member of a written frame lies in its record: after the 8-byte time, the
/// structure channel's 17 bytes. Classic CAN: 8 data bytes.
const MEMBERS: [(&str, u32, u32, u8); 7] = [
    ("BusChannel", 8, 8, UINT_LE),
    ("ID", 9, 32, UINT_LE),
    ("IDE", 13, 8, UINT_LE),
    ("DLC", 14, 8, UINT_LE),
    ("DataLength", 15, 8, UINT_LE),
    ("DataBytes", 16, 64, BYTE_ARRAY),
    ("Dir", 24, 8, UINT_LE),
];
const RECORD_BYTES: usize = 25;
const STRUCT_AT: u32 = 8;

/// The blocks before the data, built in memory: each block after the ones it links, so a
/// link is known when it is written; the header's links are set last.
#[derive(Default)]
struct Blocks {
    bytes: Vec<u8>,
}

impl Blocks {
    /// Append a block at the next 8-byte boundary; its file offset.
    fn add(&mut self, id: &[u8; 2], links: &[u64], data: &[u8]) -> u64 {
        let at = self.bytes.len() as u64;
        let length = BLOCK_HEADER + 8 * links.len() + data.len();
        self.bytes.extend_from_slice(b"##");
        self.bytes.extend_from_slice(id);
        self.bytes.extend_from_slice(&[0; 4]);
        self.bytes.extend_from_slice(&(length as u64).to_le_bytes());
        self.bytes
            .extend_from_slice(&(links.len() as u64).to_le_bytes());
        for l in links {
            self.bytes.extend_from_slice(&l.to_le_bytes());
        }
        self.bytes.extend_from_slice(data);
        self.bytes.resize(self.bytes.len().next_multiple_of(8), 0);
        at
    }

    /// A text block, zero-terminated.
    fn text(&mut self, kind: &[u8; 2], s: &str) -> u64 {
        let mut data = s.as_bytes().to_vec();
        data.push(0);
        self.add(kind, &[], &data)
    }

    fn set(&mut self, at: u64, value: &[u8]) {
        let at = at as usize;
        self.bytes[at..at + value.len()].copy_from_slice(value);
    }

    /// A channel: its links (next, composition, name, source, conversion, data, unit,
    /// comment) and its type, place and flags.
    #[allow(clippy::too_many_arguments)]
    fn channel(
        &mut self,
        next: u64,
        composition: u64,
        name: &str,
        unit: u64,
        (cn_type, sync, data_type): (u8, u8, u8),
        byte_offset: u32,
        bit_count: u32,
    ) -> u64 {
        let name = self.text(b"TX", name);
        let mut data = Vec::with_capacity(72);
        data.extend_from_slice(&[cn_type, sync, data_type, 0]);
        data.extend_from_slice(&byte_offset.to_le_bytes());
        data.extend_from_slice(&bit_count.to_le_bytes());
        data.extend_from_slice(&CN_BUS_EVENT.to_le_bytes());
        data.extend_from_slice(&0u32.to_le_bytes()); // invalidation bit
        data.extend_from_slice(&[0, 0, 0, 0]); // precision, reserved, attachments
        data.resize(72, 0); // ranges and limits, unused
        self.add(b"CN", &[next, composition, name, 0, 0, 0, unit, 0], &data)
    }
}

/// The offsets of what `finish` writes into a channel group: its record count.
#[derive(Debug)]
struct GroupSlot {
    channel: u16,
    kind: usize,
    record_id: u8,
    count_at: u64,
    count: u64,
}

/// Writes an MDF 4.10 bus log. The file is unfinished until [`BusLogWriter::finish`].
#[derive(Debug)]
pub struct Mf4Writer<W: Write + Seek> {
    out: W,
    groups: Vec<GroupSlot>,
    start_ns: Option<u64>,
    /// Where the header holds the start, and whether it is written: at the first record or
    /// the start given, so a file whose writer died has its times.
    start_at: u64,
    start_written: bool,
    data_at: u64,
    data_bytes: u64,
    finished: bool,
}

impl<W: Write + Seek> Mf4Writer<W> {
    /// A writer of the buses `channels` (number, name): three channel groups each, which is
    /// why they are needed before the first record. A record of another channel is refused.
    pub fn new(mut out: W, channels: &[(u16, String)]) -> std::io::Result<Self> {
        let mut b = Blocks::default();
        b.bytes.resize(ID_SIZE, 0);
        let header = b.add(b"HD", &[0; 6], &[0; 32]);
        debug_assert_eq!(header, HEADER_AT);
        let comment = b.text(
            b"MD",
            concat!(
                "<FHcomment><TX>written by hil</TX><tool_id>hil</tool_id>",
                "<tool_vendor>pantograph</tool_vendor><tool_version>",
                env!("CARGO_PKG_VERSION"),
                "</tool_version></FHcomment>"
            ),
        );
        let history = b.add(b"FH", &[0, comment], &[0; 16]);
        let seconds = b.text(b"TX", "s");
        if channels.len() * FRAME_KINDS.len() > usize::from(u8::MAX) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "MDF: {} buses are more than one data group's 255 record IDs hold",
                    channels.len()
                ),
            ));
        }
        // Channel groups last to first, so each links the one after it.
        let mut next_group = 0;
        let mut groups = Vec::new();
        for (bus, (channel, name)) in channels.iter().enumerate().rev() {
            let bus_name = b.text(b"TX", name);
            let mut si = vec![SOURCE_BUS, BUS_CAN];
            si.resize(8, 0);
            let source = b.add(b"SI", &[bus_name, 0, 0], &si);
            for kind in (0..FRAME_KINDS.len()).rev() {
                let frame = FRAME_KINDS[kind];
                let mut member = 0;
                for (field, at, bits, data_type) in MEMBERS.iter().rev() {
                    member = b.channel(
                        member,
                        0,
                        &format!("{frame}.{field}"),
                        0,
                        (CN_FIXED, 0, *data_type),
                        *at,
                        *bits,
                    );
                }
                let whole = b.channel(
                    0,
                    member,
                    frame,
                    0,
                    (CN_FIXED, 0, BYTE_ARRAY),
                    STRUCT_AT,
                    (RECORD_BYTES as u32 - STRUCT_AT) * 8,
                );
                let time = b.channel(
                    whole,
                    0,
                    "Timestamp",
                    seconds,
                    (CN_MASTER, SYNC_TIME, FLOAT_LE),
                    0,
                    64,
                );
                let record_id = (bus * FRAME_KINDS.len() + kind + 1) as u8;
                let mut data = Vec::with_capacity(32);
                data.extend_from_slice(&u64::from(record_id).to_le_bytes());
                data.extend_from_slice(&0u64.to_le_bytes()); // count, at finish
                data.extend_from_slice(&(CG_BUS_EVENT | CG_PLAIN_BUS_EVENT).to_le_bytes());
                data.extend_from_slice(&u16::from(b'.').to_le_bytes());
                data.extend_from_slice(&[0; 4]);
                data.extend_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
                data.extend_from_slice(&0u32.to_le_bytes());
                next_group = b.add(b"CG", &[next_group, time, bus_name, source, 0, 0], &data);
                groups.push(GroupSlot {
                    channel: *channel,
                    kind,
                    record_id,
                    count_at: next_group + BLOCK_HEADER as u64 + 6 * 8 + 8,
                    count: 0,
                });
            }
        }
        let mut dg = vec![1u8]; // one-byte record IDs
        dg.resize(8, 0);
        let data_group = b.add(b"DG", &[0, next_group, 0, 0], &dg);
        let data_at = b.bytes.len() as u64;
        b.set(
            data_group + BLOCK_HEADER as u64 + 16,
            &data_at.to_le_bytes(),
        );
        b.set(HEADER_AT + BLOCK_HEADER as u64, &data_group.to_le_bytes());
        b.set(HEADER_AT + BLOCK_HEADER as u64 + 8, &history.to_le_bytes());
        // Identification: unfinished until `finish`.
        b.set(0, UNFINISHED);
        b.set(8, b"4.10    ");
        b.set(16, b"hil     ");
        b.set(28, &410u16.to_le_bytes());
        b.set(60, &(UNFIN_CYCLE_COUNTS | UNFIN_DT_LENGTH).to_le_bytes());
        // The data block, empty until `finish` writes its length; meanwhile the file's
        // unfinished flags say so, and a reader of a file whose writer died (this one's,
        // asammdf's) reads the records to the file's end.
        let dt = b.add(b"DT", &[], &[]);
        debug_assert_eq!(dt, data_at);
        b.bytes.truncate(data_at as usize + BLOCK_HEADER);
        out.write_all(&b.bytes)?;
        Ok(Self {
            out,
            groups,
            start_ns: None,
            start_at: HEADER_AT + BLOCK_HEADER as u64 + 6 * 8,
            start_written: false,
            data_at,
            data_bytes: 0,
            finished: false,
        })
    }

    pub fn into_inner(self) -> W {
        self.out
    }

    /// Start the measurement at `ns`, not at the first record's time: a log's records are in
    /// arrival order, and one before the start has a negative time, which not every reader
    /// takes.
    pub fn starting_at(mut self, ns: u64) -> Self {
        self.start_ns = Some(ns);
        self
    }

    fn write_start(&mut self, ns: u64) -> std::io::Result<()> {
        self.out.seek(SeekFrom::Start(self.start_at))?;
        self.out.write_all(&ns.to_le_bytes())?;
        self.out.seek(SeekFrom::End(0))?;
        self.start_written = true;
        Ok(())
    }
}

impl<W: Write + Seek> BusLogWriter for Mf4Writer<W> {
    fn record(&mut self, r: &BusRecord) -> std::io::Result<()> {
        let start = *self.start_ns.get_or_insert(r.time_ns);
        if !self.start_written {
            self.write_start(start)?;
        }
        let kind = match r.event {
            BusEvent::Data { .. } => 0,
            BusEvent::Error => 1,
            BusEvent::Remote { .. } => 2,
        };
        let Some(group) = self
            .groups
            .iter_mut()
            .find(|g| g.channel == r.channel && g.kind == kind)
        else {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "MDF: a record of channel {}, not one of the file's buses",
                    r.channel
                ),
            ));
        };
        let channel = u8::try_from(r.channel).map_err(|_| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "MDF: channel {}: bus logging numbers buses up to 255",
                    r.channel
                ),
            )
        })?;
        let mut rec = [0u8; 1 + RECORD_BYTES];
        rec[0] = group.record_id;
        // A record before the start (records come in arrival order) is at a negative time.
        let seconds = (i128::from(r.time_ns) - i128::from(start)) as f64 / NS;
        rec[1..9].copy_from_slice(&seconds.to_le_bytes());
        let f = &mut rec[1..];
        f[8] = channel;
        let (id, extended, dlc, data): (u32, bool, u8, &[u8]) = match &r.event {
            BusEvent::Data { id, extended, data } => {
                (*id, *extended, data.len().min(8) as u8, data)
            }
            BusEvent::Remote { id, extended, dlc } => (*id, *extended, *dlc, &[]),
            BusEvent::Error => (0, false, 0, &[]),
        };
        f[9..13].copy_from_slice(&id.to_le_bytes());
        f[13] = u8::from(extended);
        f[14] = dlc;
        let n = data.len().min(8);
        f[15] = n as u8;
        f[16..16 + n].copy_from_slice(&data[..n]);
        f[24] = u8::from(r.direction == Direction::Tx);
        group.count += 1;
        self.data_bytes += rec.len() as u64;
        self.out.write_all(&rec)
    }

    fn finish(&mut self) -> std::io::Result<()> {
        if self.finished {
            return Ok(());
        }
        let mut patch = |at: u64, value: &[u8]| -> std::io::Result<()> {
            self.out.seek(SeekFrom::Start(at))?;
            self.out.write_all(value)
        };
        patch(
            self.data_at + 8,
            &(BLOCK_HEADER as u64 + self.data_bytes).to_le_bytes(),
        )?;
        for g in &self.groups {
            patch(g.count_at, &g.count.to_le_bytes())?;
        }
        patch(self.start_at, &self.start_ns.unwrap_or(0).to_le_bytes())?;
        // Time flags: none (the start is UTC, no zone offsets).
        patch(0, FINISHED)?;
        patch(60, &0u16.to_le_bytes())?;
        self.out.seek(SeekFrom::End(0))?;
        self.finished = true;
        self.out.flush()
    }
}

// ---------------------------------------------------------------------------------------------
// Reading

/// One block: its offset, links and data.
struct Block<'a> {
    at: u64,
    id: [u8; 2],
    links: Vec<u64>,
    data: &'a [u8],
}

impl Block<'_> {
    fn link(&self, i: usize) -> u64 {
        self.links.get(i).copied().unwrap_or(0)
    }

    fn u8_at(&self, i: usize) -> u8 {
        self.data.get(i).copied().unwrap_or(0)
    }

    fn u16_at(&self, i: usize) -> u16 {
        self.data
            .get(i..i + 2)
            .map_or(0, |b| u16::from_le_bytes(b.try_into().unwrap()))
    }

    fn u32_at(&self, i: usize) -> u32 {
        self.data
            .get(i..i + 4)
            .map_or(0, |b| u32::from_le_bytes(b.try_into().unwrap()))
    }

    fn u64_at(&self, i: usize) -> u64 {
        self.data
            .get(i..i + 8)
            .map_or(0, |b| u64::from_le_bytes(b.try_into().unwrap()))
    }

    fn f64_at(&self, i: usize) -> f64 {
        f64::from_bits(self.u64_at(i))
    }

    fn needs(&self, bytes: usize) -> Result<(), MdfError> {
        if self.data.len() < bytes {
            return err(
                self.at,
                format!(
                    "a {} block of {} data bytes, fewer than its {bytes}",
                    self.name(),
                    self.data.len()
                ),
            );
        }
        Ok(())
    }

    fn name(&self) -> String {
        String::from_utf8_lossy(&self.id).into_owned()
    }
}

struct File<'a> {
    bytes: &'a [u8],
    /// Notes of what was cut short.
    truncated: Vec<String>,
    /// The file says its last DT block's length was not written (unfinished, flag bit 2): a
    /// DT block then reaches to the next block known, or the file's end.
    dt_length_unwritten: bool,
    /// Every link read so far: where the blocks are, for a DT block of unwritten length.
    links_seen: std::collections::BTreeSet<u64>,
    /// The data blocks read: each at most once, so a list that repeats a block cannot make a
    /// small file fill memory.
    data_blocks_read: HashSet<u64>,
    /// What DZ blocks may still inflate to: a bound on memory that a deflate stream (which
    /// can expand a thousandfold) cannot talk past.
    inflate_budget: u64,
}

/// How many times its own size a file's DZ blocks may inflate to (CAN bus logs deflate about
/// 5 to 50 times), and at least this many bytes.
const INFLATE_RATIO: u64 = 256;
const INFLATE_FLOOR: u64 = 16 << 20;

impl<'a> File<'a> {
    /// The block at `at`. A data block may reach past the file's end (a file cut short): its
    /// data is what there is, noted. Any other block must be whole. Its links must lie inside
    /// the file, so an error about a linked block names a byte of it.
    fn block(&mut self, at: u64) -> Result<Block<'a>, MdfError> {
        let start = usize::try_from(at).unwrap_or(usize::MAX);
        let Some(head) = self.bytes.get(start..start.saturating_add(BLOCK_HEADER)) else {
            return err(
                at,
                format!(
                    "a block cut short by the file's end ({} bytes)",
                    self.bytes.len()
                ),
            );
        };
        if &head[0..2] != b"##" {
            return err(at, "a link to something that is not a block");
        }
        let id = [head[2], head[3]];
        let length = u64::from_le_bytes(head[8..16].try_into().unwrap());
        let link_count = u64::from_le_bytes(head[16..24].try_into().unwrap());
        let name = String::from_utf8_lossy(&id).into_owned();
        let links_end = (BLOCK_HEADER as u64).saturating_add(link_count.saturating_mul(8));
        if length < links_end {
            return err(
                at,
                format!("a {name} block of {length} bytes cannot hold its {link_count} links"),
            );
        }
        let available = (self.bytes.len() - start) as u64;
        let length = if &id == b"DT" && self.dt_length_unwritten {
            // Its writer never wrote the length: to the next block this reader knows of, or
            // the file's end.
            let end = self
                .links_seen
                .range(at + 1..)
                .next()
                .map_or(available, |next| next - at);
            if end > length {
                self.truncated.push(format!(
                    "the DT block at byte {at} says {length} bytes, but the file says that \
                     length was never written: read to byte {}",
                    at + end
                ));
            }
            end.max(links_end)
        } else if length > available {
            if !matches!(&id, b"DT" | b"SD" | b"DZ") || links_end > available {
                return err(
                    at,
                    format!(
                        "a {name} block of {length} bytes past the file's end ({} bytes)",
                        self.bytes.len()
                    ),
                );
            }
            self.truncated.push(format!(
                "the {name} block at byte {at} has {length} bytes, the file ends {available} \
                 bytes after its start: read as far as its data reaches"
            ));
            available
        } else {
            length
        };
        let links: Vec<u64> = self.bytes[start + BLOCK_HEADER..start + links_end as usize]
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        self.links_seen.extend(links.iter().filter(|l| **l != 0));
        if let Some((i, l)) = links
            .iter()
            .enumerate()
            .find(|(_, l)| **l >= self.bytes.len() as u64)
        {
            return err(
                at,
                format!(
                    "link {i} of a {name} block is byte {l}, past the file's end ({} bytes)",
                    self.bytes.len()
                ),
            );
        }
        Ok(Block {
            at,
            id,
            links,
            data: &self.bytes[start + links_end as usize..start + length as usize],
        })
    }

    /// The kind of the block at `at`, without reading it.
    fn id_at(&self, at: u64) -> Option<&'a [u8; 2]> {
        let at = usize::try_from(at).ok()?;
        let head = self.bytes.get(at..at.checked_add(4)?)?;
        (&head[..2] == b"##").then(|| head[2..4].try_into().unwrap())
    }

    fn expect(&mut self, at: u64, id: &[u8; 2]) -> Result<Block<'a>, MdfError> {
        let b = self.block(at)?;
        if &b.id != id {
            return err(
                at,
                format!(
                    "a {} block where a {} block belongs",
                    b.name(),
                    String::from_utf8_lossy(id)
                ),
            );
        }
        Ok(b)
    }

    /// A TX or MD block's text; "" for no link.
    fn text(&mut self, at: u64) -> Result<String, MdfError> {
        if at == 0 {
            return Ok(String::new());
        }
        let b = self.block(at)?;
        if !matches!(&b.id, b"TX" | b"MD") {
            return err(at, format!("a {} block where text belongs", b.name()));
        }
        let end = b.data.iter().position(|&c| c == 0).unwrap_or(b.data.len());
        Ok(String::from_utf8_lossy(&b.data[..end]).into_owned())
    }

    /// The blocks of a linked list from `first`, each found by `next` link `next_link`.
    fn list(
        &mut self,
        first: u64,
        id: &[u8; 2],
        next_link: usize,
    ) -> Result<Vec<Block<'a>>, MdfError> {
        let mut seen = HashSet::new();
        let mut out = Vec::new();
        let mut at = first;
        while at != 0 {
            if !seen.insert(at) {
                return err(at, "a list of blocks that loops back on itself");
            }
            let b = self.expect(at, id)?;
            at = b.link(next_link);
            out.push(b);
        }
        Ok(out)
    }

    /// The bytes a data link holds (DT, SD, DZ, DL or HL), concatenated, with the file
    /// offset each piece started at.
    fn data(&mut self, at: u64) -> Result<Data, MdfError> {
        let mut data = Data::default();
        if at == 0 {
            return Ok(data);
        }
        let blocks = match self.id_at(at) {
            Some(b"HL") => {
                let dl = self.expect(at, b"HL")?.link(0);
                self.data_list(dl)?
            }
            Some(b"DL") => self.data_list(at)?,
            _ => vec![at],
        };
        for b in blocks {
            if !self.data_blocks_read.insert(b) {
                return err(
                    b,
                    "a data block linked a second time (by a list or a group that repeats it)",
                );
            }
            let block = self.block(b)?;
            let before = self.truncated.len();
            let bytes = match &block.id {
                b"DT" | b"SD" | b"RD" => block.data.to_vec(),
                b"DZ" => self.inflate(&block)?,
                _ => return err(b, format!("a {} block where data belongs", block.name())),
            };
            data.pieces.push((data.bytes.len(), b, block.id == *b"DZ"));
            data.bytes.extend_from_slice(&bytes);
            if self.truncated.len() > before {
                // What follows a cut block is not there.
                break;
            }
        }
        Ok(data)
    }

    /// The data blocks of a DL list and the lists after it.
    fn data_list(&mut self, first: u64) -> Result<Vec<u64>, MdfError> {
        let lists = self.list(first, b"DL", 0)?;
        Ok(lists
            .iter()
            .flat_map(|l| {
                let count = l.u32_at(4) as usize;
                // Its links: the next list, then its blocks (none, in a damaged one).
                l.links.iter().skip(1).take(count).copied()
            })
            .filter(|&l| l != 0)
            .collect())
    }

    /// A DZ block's data, inflated and transposed back. A cut one gives what inflates of it
    /// (plain deflate only), noted.
    fn inflate(&mut self, b: &Block) -> Result<Vec<u8>, MdfError> {
        b.needs(24)?;
        let zip_type = b.u8_at(2);
        let columns = b.u32_at(4) as usize;
        let original = b.u64_at(8);
        let stored = b.u64_at(16);
        let input = &b.data[24..];
        if original > self.inflate_budget {
            return err(
                b.at,
                format!(
                    "a DZ block that says it inflates to {original} bytes: more than this \
                     reader takes of a {}-byte file",
                    self.bytes.len()
                ),
            );
        }
        let cut = (input.len() as u64) < stored;
        let mut out = Vec::new();
        // The output grows with the data, up to what the block says it holds.
        let read = flate2::read::ZlibDecoder::new(&input[..input.len().min(stored as usize)])
            .take(original)
            .read_to_end(&mut out);
        self.inflate_budget -= out.len() as u64;
        match (read, cut) {
            (Ok(_), false) if out.len() as u64 == original => {}
            (Ok(_), false) => {
                return err(
                    b.at,
                    format!(
                        "a DZ block inflates to {} bytes, not the {original} it says",
                        out.len()
                    ),
                )
            }
            (Err(e), false) => return err(b.at, format!("a DZ block that does not inflate: {e}")),
            (_, true) => {
                self.truncated.push(format!(
                    "the DZ block at byte {} is cut short: {} of its {original} bytes inflate",
                    b.at,
                    out.len()
                ));
                if zip_type != ZIP_DEFLATE {
                    // Transposed data is only whole when all of it is there.
                    out.clear();
                }
            }
        }
        match zip_type {
            ZIP_DEFLATE => Ok(out),
            ZIP_TRANSPOSE_DEFLATE if columns == 0 => {
                err(b.at, "a transposed DZ block of 0 columns")
            }
            ZIP_TRANSPOSE_DEFLATE => {
                let rows = out.len() / columns;
                let mut back = out.clone();
                for r in 0..rows {
                    for c in 0..columns {
                        back[r * columns + c] = out[c * rows + r];
                    }
                }
                Ok(back)
            }
            other => err(
                b.at,
                format!("a DZ block of compression {other}, not 0 or 1"),
            ),
        }
    }
}

/// A data stream and where in the file each piece of it came from.
#[derive(Default)]
struct Data {
    bytes: Vec<u8>,
    /// (start in `bytes`, file offset of its block, compressed)
    pieces: Vec<(usize, u64, bool)>,
}

impl Data {
    /// The file offset of the byte at `i` of the stream: exact in a stored block, the block's
    /// own offset in a compressed one.
    fn position(&self, i: usize) -> u64 {
        let p = self.pieces.partition_point(|(start, _, _)| *start <= i);
        match p.checked_sub(1).map(|p| self.pieces[p]) {
            Some((start, at, false)) => at + BLOCK_HEADER as u64 + (i - start) as u64,
            Some((_, at, true)) => at,
            None => 0,
        }
    }
}

/// Where a value lies in a record, and what it is.
#[derive(Debug, Clone, Copy)]
struct Field {
    at: u64,
    cn_type: u8,
    data_type: u8,
    byte_offset: usize,
    bit_offset: u32,
    bit_count: u32,
    /// The signal data of a variable-length channel: a data link, or (4.2) a VLSD group.
    data_link: u64,
}

impl Field {
    fn of(b: &Block) -> Result<Self, MdfError> {
        b.needs(24)?;
        Ok(Self {
            at: b.at,
            cn_type: b.u8_at(0),
            data_type: b.u8_at(2),
            bit_offset: u32::from(b.u8_at(3)),
            byte_offset: b.u32_at(4) as usize,
            bit_count: b.u32_at(8),
            data_link: b.link(5),
        })
    }

    /// The bytes of the value in `record`.
    fn bytes<'r>(&self, record: &'r [u8]) -> Result<&'r [u8], MdfError> {
        let n = (self.bit_offset as usize + self.bit_count as usize).div_ceil(8);
        record
            .get(self.byte_offset..self.byte_offset.saturating_add(n))
            .ok_or(MdfError {
                offset: self.at,
                problem: format!(
                    "a channel at bytes {}..{} of a {}-byte record",
                    self.byte_offset,
                    self.byte_offset.saturating_add(n),
                    record.len()
                ),
            })
    }

    /// An unsigned value of up to 64 bits.
    fn uint(&self, record: &[u8]) -> Result<u64, MdfError> {
        let bytes = self.bytes(record)?;
        if self.bit_count == 0 || self.bit_count > 64 || bytes.len() > 8 {
            return err(
                self.at,
                format!(
                    "a number of {} bits at bit {}: not one this reader takes",
                    self.bit_count, self.bit_offset
                ),
            );
        }
        let big = matches!(self.data_type, UINT_BE | INT_BE | FLOAT_BE);
        if big && (self.bit_offset != 0 || !self.bit_count.is_multiple_of(8)) {
            return err(self.at, "a big-endian number that is not whole bytes");
        }
        let mut v = 0u64;
        for (i, &byte) in bytes.iter().enumerate() {
            let shift = if big {
                8 * (bytes.len() - 1 - i)
            } else {
                8 * i
            };
            v |= u64::from(byte) << shift;
        }
        v >>= self.bit_offset;
        if self.bit_count < 64 {
            v &= (1 << self.bit_count) - 1;
        }
        Ok(v)
    }

    /// The value as a number: an integer of the channel's type, or a float.
    fn number(&self, record: &[u8]) -> Result<f64, MdfError> {
        let raw = self.uint(record)?;
        Ok(match (self.data_type, self.bit_count) {
            (UINT_LE | UINT_BE, _) => raw as f64,
            (INT_LE | INT_BE, 64) => raw as i64 as f64,
            (INT_LE | INT_BE, n) => {
                let sign = 1u64 << (n - 1);
                ((raw ^ sign).wrapping_sub(sign)) as i64 as f64
            }
            (FLOAT_LE | FLOAT_BE, 64) => f64::from_bits(raw),
            (FLOAT_LE | FLOAT_BE, 32) => f64::from(f32::from_bits(raw as u32)),
            (t, n) => {
                return err(
                    self.at,
                    format!("a number of data type {t} and {n} bits: not one this reader takes"),
                )
            }
        })
    }
}

/// How a master channel's raw value becomes seconds.
#[derive(Debug, Clone, Copy)]
enum Conversion {
    Identity,
    Linear(f64, f64),
    Rational([f64; 6]),
}

impl Conversion {
    fn of(file: &mut File, at: u64) -> Result<Self, MdfError> {
        if at == 0 {
            return Ok(Self::Identity);
        }
        let b = file.expect(at, b"CC")?;
        b.needs(24)?;
        let values = b.u16_at(6) as usize;
        let value = |i: usize| b.f64_at(24 + 8 * i);
        match b.u8_at(0) {
            CC_IDENTITY => Ok(Self::Identity),
            CC_LINEAR if values >= 2 => {
                b.needs(40)?;
                Ok(Self::Linear(value(0), value(1)))
            }
            CC_RATIONAL if values >= 6 => {
                b.needs(72)?;
                Ok(Self::Rational(std::array::from_fn(value)))
            }
            t => err(
                at,
                format!("a time conversion of type {t}: this reader takes identity, linear and rational"),
            ),
        }
    }

    fn apply(self, x: f64) -> f64 {
        match self {
            Self::Identity => x,
            Self::Linear(a, b) => a + b * x,
            Self::Rational(p) => {
                (p[0] * x * x + p[1] * x + p[2]) / (p[3] * x * x + p[4] * x + p[5])
            }
        }
    }
}

/// A frame group's layout: where its time and members lie.
struct FrameGroup {
    kind: usize,
    time: Field,
    conversion: Conversion,
    members: BTreeMap<&'static str, Field>,
    /// The bytes of a variable-length `DataBytes`.
    signal_data: Option<Data>,
    source_name: String,
}

/// A channel group, as the data of its data group is split.
struct Group {
    at: u64,
    record_id: u64,
    /// Bytes per record (data and invalidation bytes), or `None` for a VLSD group.
    record_bytes: Option<usize>,
    count: u64,
    frames: Option<FrameGroup>,
    /// A VLSD group's records, each as its length and bytes.
    vlsd: Vec<u8>,
    records: Vec<(usize, usize)>,
}

const MEMBER_NAMES: [&str; 8] = [
    "BusChannel",
    "ID",
    "IDE",
    "DLC",
    "DataLength",
    "DataBytes",
    "Dir",
    "EDL",
];

/// The layout of a channel group when it holds frames of bus logging; `None` when it holds
/// something else.
fn frame_group(file: &mut File, cg: &Block) -> Result<Option<FrameGroup>, MdfError> {
    // Every channel, the members of structures among them, each once.
    let mut channels = Vec::new();
    let mut seen = HashSet::new();
    let mut stack = vec![cg.link(1)];
    while let Some(at) = stack.pop() {
        if at == 0 {
            continue;
        }
        if !seen.insert(at) {
            return err(at, "channels that link back to one already read");
        }
        let cn = file.block(at)?;
        if &cn.id != b"CN" {
            // A composition of an array (CA) or of something else: no frame member.
            continue;
        }
        let name = file.text(cn.link(2))?;
        stack.push(cn.link(0));
        stack.push(cn.link(1));
        channels.push((name, cn));
    }
    // The structure channel, or (a writer that lays the members out flat) only its members.
    let Some(kind) = FRAME_KINDS.iter().position(|k| {
        channels.iter().any(|(n, _)| {
            n.strip_prefix(k)
                .is_some_and(|r| r.is_empty() || r.starts_with('.'))
        })
    }) else {
        return Ok(None);
    };
    let frame = FRAME_KINDS[kind];
    let Some((_, master)) = channels.iter().find(|(_, cn)| {
        matches!(cn.u8_at(0), CN_MASTER | CN_VIRTUAL_MASTER) && cn.u8_at(1) == SYNC_TIME
    }) else {
        return err(
            cg.at,
            format!("a {frame} group without a time master channel"),
        );
    };
    let time = Field::of(master)?;
    if time.cn_type == CN_VIRTUAL_MASTER {
        return err(
            master.at,
            "a virtual time master (the record index as time): no frame times",
        );
    }
    let conversion = Conversion::of(file, master.link(4))?;
    let mut members = BTreeMap::new();
    for (name, cn) in &channels {
        if let Some(field) = name
            .strip_prefix(frame)
            .and_then(|n| n.strip_prefix('.'))
            .and_then(|n| MEMBER_NAMES.iter().find(|m| **m == n))
        {
            members.insert(*field, Field::of(cn)?);
        }
    }
    let needed: &[&str] = match kind {
        0 => &["ID", "DataBytes"],
        2 => &["ID"],
        _ => &[],
    };
    if let Some(missing) = needed.iter().find(|m| !members.contains_key(*m)) {
        return err(
            cg.at,
            format!("a {frame} group without its {frame}.{missing} channel"),
        );
    }
    let signal_data = match members.get("DataBytes") {
        Some(f) if f.cn_type == CN_VLSD => {
            let link = f.data_link;
            // A link to a channel group (a VLSD group) is filled in from the data group's records.
            if file.id_at(link) == Some(b"CG") {
                None
            } else {
                Some(file.data(link)?)
            }
        }
        _ => None,
    };
    let source_name = match cg.link(3) {
        0 => String::new(),
        at => {
            let si = file.expect(at, b"SI")?;
            file.text(si.link(0))?
        }
    };
    Ok(Some(FrameGroup {
        kind,
        time,
        conversion,
        members,
        signal_data,
        source_name,
    }))
}

/// Read an MDF 4 bus log. Damage is an error naming the byte offset; a file cut short is read
/// up to its last whole record, and [`CanLog::truncated`] says where it ends.
pub fn parse_mf4(bytes: &[u8]) -> Result<CanLog, MdfError> {
    if bytes.len() < ID_SIZE {
        return err(
            0,
            format!(
                "{} bytes, fewer than the 64 of the identification block",
                bytes.len()
            ),
        );
    }
    let finished = match &bytes[0..8] {
        b if b == FINISHED => true,
        b if b == UNFINISHED => false,
        _ => return err(0, "not an MDF file (no \"MDF\" identification)"),
    };
    let version = u16::from_le_bytes([bytes[28], bytes[29]]);
    if !(400..500).contains(&version) {
        return err(
            28,
            format!("MDF version {version}: this reader takes MDF 4"),
        );
    }
    let unfinished_flags = u16::from_le_bytes([bytes[60], bytes[61]]);
    let mut file = File {
        bytes,
        truncated: Vec::new(),
        dt_length_unwritten: !finished && unfinished_flags & UNFIN_DT_LENGTH != 0,
        links_seen: Default::default(),
        data_blocks_read: HashSet::new(),
        inflate_budget: (bytes.len() as u64)
            .saturating_mul(INFLATE_RATIO)
            .max(INFLATE_FLOOR),
    };
    if !finished {
        file.truncated.push(
            "the file says it is unfinished (its writer did not finish it): read what it holds"
                .into(),
        );
    }
    let hd = file.expect(HEADER_AT, b"HD")?;
    hd.needs(8)?;
    let start_ns = hd.u64_at(0);
    let mut log = CanLog::default();
    // Each data group's frames, in its own order.
    let mut streams: Vec<Vec<BusRecord>> = Vec::new();
    for dg in file.list(hd.link(0), b"DG", 0)? {
        dg.needs(1)?;
        let id_size = dg.u8_at(0) as usize;
        if !matches!(id_size, 0 | 1 | 2 | 4 | 8) {
            return err(
                dg.at,
                format!("record IDs of {id_size} bytes, not 0, 1, 2, 4 or 8"),
            );
        }
        let mut groups = Vec::new();
        for cg in file.list(dg.link(1), b"CG", 0)? {
            cg.needs(32)?;
            let flags = cg.u16_at(16);
            let frames = if flags & CG_VLSD != 0 {
                None
            } else {
                frame_group(&mut file, &cg)?
            };
            if frames.is_none() && flags & CG_VLSD == 0 {
                log.skipped += 1;
            }
            groups.push(Group {
                at: cg.at,
                record_id: cg.u64_at(0),
                record_bytes: (flags & CG_VLSD == 0)
                    .then(|| cg.u32_at(24) as usize + cg.u32_at(28) as usize),
                count: cg.u64_at(8),
                frames,
                vlsd: Vec::new(),
                records: Vec::new(),
            });
        }
        if groups.iter().all(|g| g.frames.is_none()) {
            continue;
        }
        if id_size == 0 && groups.len() > 1 {
            return err(
                dg.at,
                format!(
                    "{} channel groups in a data group without record IDs",
                    groups.len()
                ),
            );
        }
        let data = file.data(dg.link(2))?;
        split_records(&data, id_size, &mut groups, dg.at, &mut file.truncated)?;
        // The VLSD groups' bytes, for the groups whose DataBytes link them.
        let vlsd: BTreeMap<u64, Vec<u8>> = groups
            .iter_mut()
            .filter(|g| g.record_bytes.is_none())
            .map(|g| (g.at, std::mem::take(&mut g.vlsd)))
            .collect();
        let mut stream = Vec::new();
        // Unsorted groups' records interleave in the data: take them in the data's order.
        let mut order: Vec<(usize, usize, usize)> = groups
            .iter()
            .enumerate()
            .filter(|(_, g)| g.frames.is_some())
            .flat_map(|(gi, g)| g.records.iter().map(move |&(s, n)| (s, n, gi)))
            .collect();
        order.sort_unstable_by_key(|&(s, _, _)| s);
        for (start, len, gi) in order {
            let g = &groups[gi];
            let f = g.frames.as_ref().unwrap();
            let record = &data.bytes[start..start + len];
            let position = data.position(start - id_size);
            let signal = match &f.signal_data {
                Some(d) => Some(&d.bytes[..]),
                None => f
                    .members
                    .get("DataBytes")
                    .and_then(|m| vlsd.get(&m.data_link))
                    .map(|v| &v[..]),
            };
            let r = frame(f, record, signal, start_ns, position)?;
            if !f.source_name.is_empty() {
                log.channel_names
                    .entry(r.channel)
                    .or_insert_with(|| f.source_name.clone());
            }
            stream.push(r);
        }
        for g in &groups {
            let n = g.records.len() as u64;
            if g.frames.is_some() && n != g.count && (finished || g.count != 0) {
                file.truncated.push(format!(
                    "the channel group at byte {} says it has {} records, its data holds {n}",
                    g.at, g.count
                ));
            }
        }
        streams.push(stream);
    }
    // The data groups merged by time, each group's frames in its own order: the earliest
    // head of a group next, the first group on a tie.
    let total = streams.iter().map(Vec::len).sum();
    log.records.reserve(total);
    let mut streams: Vec<_> = streams.into_iter().map(Vec::into_iter).collect();
    let mut heads: Vec<Option<BusRecord>> = streams.iter_mut().map(Iterator::next).collect();
    let mut queue: std::collections::BinaryHeap<std::cmp::Reverse<(u64, usize)>> = heads
        .iter()
        .enumerate()
        .filter_map(|(s, h)| h.as_ref().map(|r| std::cmp::Reverse((r.time_ns, s))))
        .collect();
    while let Some(std::cmp::Reverse((_, s))) = queue.pop() {
        let record = heads[s].take().expect("a queued head");
        heads[s] = streams[s].next();
        if let Some(r) = &heads[s] {
            queue.push(std::cmp::Reverse((r.time_ns, s)));
        }
        log.records.push(record);
    }
    if !file.truncated.is_empty() {
        log.truncated = Some(file.truncated.join("; "));
    }
    Ok(log)
}

/// Split a data group's data into its groups' records: (start, length) each, and a VLSD
/// group's bytes. A record cut at the end of the data is noted, not read.
fn split_records(
    data: &Data,
    id_size: usize,
    groups: &mut [Group],
    dg_at: u64,
    truncated: &mut Vec<String>,
) -> Result<(), MdfError> {
    let b = &data.bytes;
    if let [Group {
        at,
        record_bytes: Some(0),
        ..
    }] = groups
    {
        if id_size == 0 && !b.is_empty() {
            // Records of no bytes and no ID would never end the data.
            return err(*at, "a channel group of 0-byte records, with data");
        }
    }
    let by_id: std::collections::HashMap<u64, usize> = groups
        .iter()
        .enumerate()
        .map(|(g, group)| (group.record_id, g))
        .collect();
    let mut i = 0;
    let cut = |i: usize, truncated: &mut Vec<String>| {
        truncated.push(format!(
            "the data of the data group at byte {dg_at} ends inside a record at byte {}",
            data.position(i)
        ))
    };
    while i < b.len() {
        let g = if id_size == 0 {
            0
        } else {
            let Some(raw) = b.get(i..i + id_size) else {
                cut(i, truncated);
                break;
            };
            let mut id = [0u8; 8];
            id[..id_size].copy_from_slice(raw);
            let id = u64::from_le_bytes(id);
            match by_id.get(&id) {
                Some(&g) => g,
                None => {
                    return err(
                        data.position(i),
                        format!(
                            "a record of ID {id}, which no channel group of its data group has"
                        ),
                    )
                }
            }
        };
        let start = i + id_size;
        match groups[g].record_bytes {
            Some(n) => {
                if start + n > b.len() {
                    cut(i, truncated);
                    break;
                }
                groups[g].records.push((start, n));
                i = start + n;
            }
            None => {
                let Some(len) = b.get(start..start + 4) else {
                    cut(i, truncated);
                    break;
                };
                let n = u32::from_le_bytes(len.try_into().unwrap()) as usize;
                let Some(value) = b.get(start..start + 4 + n) else {
                    cut(i, truncated);
                    break;
                };
                groups[g].vlsd.extend_from_slice(value);
                i = start + 4 + n;
            }
        }
    }
    Ok(())
}

/// One frame of a frame group's record.
fn frame(
    f: &FrameGroup,
    record: &[u8],
    signal: Option<&[u8]>,
    start_ns: u64,
    position: u64,
) -> Result<BusRecord, MdfError> {
    let at = |problem: String| MdfError {
        offset: position,
        problem,
    };
    let seconds = f.conversion.apply(f.time.number(record)?);
    // Seconds from the start, which may be negative: python-can's writer starts the file when
    // it is opened, and a frame given an earlier time lies before it.
    let since_start = (seconds * NS).round();
    let time_ns = (since_start.is_finite() && since_start.abs() < 1e20)
        .then(|| i128::from(start_ns) + since_start as i128)
        .and_then(|t| u64::try_from(t).ok())
        .ok_or_else(|| {
            at(format!(
                "a frame at {seconds} s from the file's start, outside 1970 to 2554"
            ))
        })?;
    let uint = |name: &str| f.members.get(name).map(|m| m.uint(record)).transpose();
    let channel = uint("BusChannel")?.unwrap_or(1);
    let channel = u16::try_from(channel).map_err(|_| at(format!("bus channel {channel}")))?;
    let direction = match f.members.get("Dir") {
        None => Direction::Rx,
        Some(d) if matches!(d.data_type, STRING_LATIN1 | STRING_UTF8) => {
            match d.bytes(record)?.split(|&c| c == 0).next().unwrap_or(&[]) {
                b"Tx" => Direction::Tx,
                b"Rx" => Direction::Rx,
                other => {
                    return Err(at(format!(
                        "a direction '{}', not Rx or Tx",
                        String::from_utf8_lossy(other)
                    )))
                }
            }
        }
        Some(d) => match d.uint(record)? {
            0 => Direction::Rx,
            1 => Direction::Tx,
            other => return Err(at(format!("a direction {other}, not 0 (Rx) or 1 (Tx)"))),
        },
    };
    let id_of = || -> Result<(u32, bool), MdfError> {
        let raw = uint("ID")?.unwrap_or(0);
        let extended = match uint("IDE")? {
            Some(ide) => ide != 0,
            // Without an IDE channel, bit 31 of the ID says it.
            None => raw & 0x8000_0000 != 0,
        };
        let id = (raw & 0x1FFF_FFFF) as u32;
        if id > super::max_id(extended) {
            return Err(at(format!(
                "ID {id:#x}, too large for a {} ID",
                if extended { "29-bit" } else { "11-bit" }
            )));
        }
        Ok((id, extended))
    };
    let event = match f.kind {
        0 => {
            let (id, extended) = id_of()?;
            let bytes = f.members["DataBytes"];
            let data: &[u8] = if bytes.cn_type == CN_VLSD {
                let offset = bytes.uint(record)? as usize;
                let signal = signal.ok_or_else(|| {
                    at("variable-length data bytes without their signal data".into())
                })?;
                let len = signal
                    .get(offset..offset.saturating_add(4))
                    .map(|l| u32::from_le_bytes(l.try_into().unwrap()) as usize)
                    .ok_or_else(|| {
                        at(format!(
                            "data bytes at offset {offset} past their signal data's end"
                        ))
                    })?;
                signal
                    .get(offset + 4..(offset + 4).saturating_add(len))
                    .ok_or_else(|| {
                        at(format!(
                            "{len} data bytes at offset {offset} past their signal data's end"
                        ))
                    })?
            } else {
                bytes.bytes(record)?
            };
            let length = match (uint("DataLength")?, uint("DLC")?) {
                (Some(n), _) | (None, Some(n)) => n as usize,
                (None, None) => data.len(),
            };
            if uint("EDL")?.unwrap_or(0) != 0 || length > 8 {
                return Err(at(format!(
                    "a CAN FD frame of {length} bytes: this reader takes classic CAN"
                )));
            }
            let data = data.get(..length).ok_or_else(|| {
                at(format!(
                    "a frame of {length} bytes, of which {} are in the file",
                    data.len()
                ))
            })?;
            BusEvent::Data {
                id,
                extended,
                data: data.to_vec(),
            }
        }
        1 => BusEvent::Error,
        _ => {
            let (id, extended) = id_of()?;
            let dlc = uint("DLC")?.unwrap_or(0);
            BusEvent::Remote {
                id,
                extended,
                dlc: u8::try_from(dlc)
                    .ok()
                    .filter(|d| *d <= 15)
                    .ok_or_else(|| at(format!("a remote frame's DLC {dlc}")))?,
            }
        }
    };
    Ok(BusRecord {
        time_ns,
        channel,
        direction,
        event,
        at: Position::Offset(position),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    const T0: u64 = 1_798_000_000_123_456_789;

    fn records() -> Vec<BusRecord> {
        let r = |time_ns, channel, direction, event| BusRecord {
            time_ns,
            channel,
            direction,
            event,
            at: Position::Offset(0),
        };
        vec![
            r(
                T0,
                1,
                Direction::Tx,
                BusEvent::Data {
                    id: 0x80,
                    extended: false,
                    data: vec![],
                },
            ),
            r(
                T0 + 1,
                2,
                Direction::Rx,
                BusEvent::Data {
                    id: 0x7FF,
                    extended: false,
                    data: (1..=8).collect(),
                },
            ),
            r(T0 + 999_999_999, 1, Direction::Rx, BusEvent::Error),
            r(
                T0 + 3_600_000_000_007,
                2,
                Direction::Tx,
                BusEvent::Remote {
                    id: 0x1234_5678,
                    extended: true,
                    dlc: 3,
                },
            ),
            r(
                T0 + 3_600_000_000_008,
                1,
                Direction::Rx,
                BusEvent::Data {
                    id: 0x1FFF_FFFF,
                    extended: true,
                    data: vec![0xAA, 0x55],
                },
            ),
        ]
    }

    fn names() -> Vec<(u16, String)> {
        vec![(1, "vcan0".into()), (2, "can1".into())]
    }

    fn write(records: &[BusRecord], finish: bool) -> Vec<u8> {
        let mut w = Mf4Writer::new(Cursor::new(Vec::new()), &names()).unwrap();
        for r in records {
            w.record(r).unwrap();
        }
        if finish {
            w.finish().unwrap();
        }
        w.into_inner().into_inner()
    }

    /// The records without their places, which the reader sets.
    fn bare(log: &CanLog) -> Vec<BusRecord> {
        log.records
            .iter()
            .map(|r| BusRecord {
                at: Position::Offset(0),
                ..r.clone()
            })
            .collect()
    }

    #[test]
    fn what_is_written_is_read_back_to_the_ns() {
        let bytes = write(&records(), true);
        assert_eq!(&bytes[0..8], FINISHED);
        let log = parse_mf4(&bytes).unwrap();
        assert_eq!(log.truncated, None);
        assert_eq!(bare(&log), records());
        assert_eq!(log.channel_names, names().into_iter().collect());
        // Each record's place is its own: its ID byte, after the blocks, 26 bytes apart.
        let places: Vec<_> = log.records.iter().map(|r| r.at).collect();
        let first = match places[0] {
            Position::Offset(o) => o,
            p => panic!("{p:?}"),
        };
        for (i, p) in places.iter().enumerate() {
            assert_eq!(*p, Position::Offset(first + 26 * i as u64));
        }
    }

    #[test]
    fn a_file_whose_writer_died_is_read_as_far_as_it_was_written() {
        let bytes = write(&records(), false);
        assert_eq!(&bytes[0..8], UNFINISHED);
        let log = parse_mf4(&bytes).unwrap();
        assert_eq!(bare(&log), records());
        assert!(log.truncated.unwrap().contains("unfinished"));
    }

    #[test]
    fn a_file_cut_inside_a_record_is_read_to_the_record_before() {
        let bytes = write(&records(), true);
        let cut = &bytes[..bytes.len() - 30];
        let log = parse_mf4(cut).unwrap();
        assert_eq!(bare(&log), records()[..3]);
        let note = log.truncated.unwrap();
        assert!(note.contains("ends inside a record"), "{note}");
        assert!(
            note.contains("says it has 1 records, its data holds 0"),
            "{note}"
        );
    }

    #[test]
    fn damage_is_one_error_naming_the_byte() {
        let bytes = write(&records(), true);
        // The header's link to the first data group, pointed into the middle of a block.
        let mut bad = bytes.clone();
        bad[88..96].copy_from_slice(&100u64.to_le_bytes());
        let e = parse_mf4(&bad).unwrap_err();
        assert_eq!(e.offset, 100, "{e}");
        // A link past the file's end is named by the block that holds it (found by the fuzzer:
        // it was named by the byte it pointed to, outside the file).
        let mut bad = bytes.clone();
        bad[88..96].copy_from_slice(&(bytes.len() as u64 + 100).to_le_bytes());
        let e = parse_mf4(&bad).unwrap_err();
        assert_eq!(e.offset, HEADER_AT, "{e}");
        assert!(e.problem.contains("past the file's end"), "{e}");
        // A record ID no channel group has.
        let mut bad = bytes.clone();
        let log = parse_mf4(&bytes).unwrap();
        let Position::Offset(first) = log.records[0].at else {
            unreachable!()
        };
        bad[first as usize] = 77;
        let e = parse_mf4(&bad).unwrap_err();
        assert_eq!(e.offset, first, "{e}");
        assert!(e.problem.contains("ID 77"), "{e}");
        // Not MDF, and MDF 3.
        assert!(parse_mf4(&[0; 64])
            .unwrap_err()
            .problem
            .contains("not an MDF file"));
        let mut v3 = bytes.clone();
        v3[28..30].copy_from_slice(&330u16.to_le_bytes());
        assert!(parse_mf4(&v3).unwrap_err().problem.contains("version 330"));
    }

    #[test]
    fn a_list_that_loops_is_refused() {
        let mut bytes = write(&records(), true);
        // The data group's next link, to itself.
        let dg = u64::from_le_bytes(bytes[88..96].try_into().unwrap());
        let at = dg as usize + BLOCK_HEADER;
        bytes[at..at + 8].copy_from_slice(&dg.to_le_bytes());
        let e = parse_mf4(&bytes).unwrap_err();
        assert!(e.problem.contains("loops"), "{e}");
    }

    /// Deflate and transposition, as asammdf writes them: the DT of a sorted group of 3-byte
    /// records inflated and transposed back.
    #[test]
    fn a_transposed_deflated_block_is_read_back() {
        let records: Vec<u8> = (0..10u8)
            .flat_map(|i| [i, 100 + i, 200 + i])
            .chain([7, 7])
            .collect();
        let rows = 10;
        let mut transposed: Vec<u8> = (0..3)
            .flat_map(|c| (0..rows).map(move |r| (r, c)))
            .map(|(r, c)| records[r * 3 + c])
            .collect();
        transposed.extend_from_slice(&records[30..]);
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&transposed).unwrap();
        let packed = z.finish().unwrap();
        let mut data = b"DT".to_vec();
        data.extend_from_slice(&[ZIP_TRANSPOSE_DEFLATE, 0]);
        data.extend_from_slice(&3u32.to_le_bytes());
        data.extend_from_slice(&(records.len() as u64).to_le_bytes());
        data.extend_from_slice(&(packed.len() as u64).to_le_bytes());
        data.extend_from_slice(&packed);
        let mut b = Blocks::default();
        // Offset 0 is no link.
        b.bytes.resize(64, 0);
        let dz = b.add(b"DZ", &[], &data);
        // A list of it twice, and a list without links (found by the fuzzer: it was sliced
        // past its end), which holds nothing.
        let mut list = vec![0u8; 4];
        list.extend_from_slice(&2u32.to_le_bytes());
        list.extend_from_slice(&(records.len() as u64).to_le_bytes());
        let twice = b.add(b"DL", &[0, dz, dz], &list);
        let empty = b.add(b"DL", &[], &[0; 16]);
        let file = |bytes| File {
            bytes,
            truncated: vec![],
            dt_length_unwritten: false,
            links_seen: Default::default(),
            data_blocks_read: HashSet::new(),
            inflate_budget: INFLATE_FLOOR,
        };
        assert_eq!(file(&b.bytes).data(dz).unwrap().bytes, records);
        // A list naming one block twice would read it twice: refused, naming the block.
        let e = file(&b.bytes).data(twice).err().unwrap();
        assert_eq!(
            (e.offset, e.problem.contains("second time")),
            (dz, true),
            "{e}"
        );
        assert!(file(&b.bytes).data(empty).unwrap().bytes.is_empty());
        // A block that says it inflates past the budget is refused before inflating.
        let mut small = file(&b.bytes);
        small.inflate_budget = records.len() as u64 - 1;
        assert!(small
            .data(dz)
            .err()
            .unwrap()
            .problem
            .contains("more than this reader takes"));
    }

    /// A member channel of a hand-built file: name, byte offset, bit offset, bits, data type,
    /// channel type.
    type Member<'a> = (&'a str, u32, u8, u32, u8, u8);

    /// A sorted data group of one channel group, laid out as other writers do: flat member
    /// channels (no structure), a master of `master` (data type, bits) with a linear
    /// conversion, signal data for the variable-length channels.
    fn sorted_file(
        record_bytes: u32,
        master: (u8, u32, [f64; 2]),
        members: &[Member],
        data: &[u8],
        signal_data: &[u8],
    ) -> Vec<u8> {
        let mut b = Blocks::default();
        b.bytes.resize(ID_SIZE, 0);
        b.set(0, FINISHED);
        b.set(28, &410u16.to_le_bytes());
        let hd = b.add(b"HD", &[0; 6], &[0; 32]);
        b.set(hd + BLOCK_HEADER as u64 + 48, &T0.to_le_bytes());
        let mut cc = vec![CC_LINEAR, 0, 0, 0, 0, 0, 2, 0];
        cc.resize(24, 0);
        cc.extend(master.2.iter().flat_map(|v| v.to_le_bytes()));
        let cc = b.add(b"CC", &[0, 0, 0, 0], &cc);
        let sd = b.add(b"SD", &[], signal_data);
        let dt = b.add(b"DT", &[], data);
        let cn =
            |b: &mut Blocks, next, name: &str, cc, data_link, m: (u8, u8, u8, u8, u32, u32)| {
                let name = b.text(b"TX", name);
                let mut d = vec![m.0, m.1, m.2, m.3];
                d.extend_from_slice(&m.4.to_le_bytes());
                d.extend_from_slice(&m.5.to_le_bytes());
                d.resize(72, 0);
                b.add(b"CN", &[next, 0, name, 0, cc, data_link, 0, 0], &d)
            };
        let mut next = 0;
        for (name, byte, bit, bits, data_type, cn_type) in members.iter().rev() {
            let link = if *cn_type == CN_VLSD { sd } else { 0 };
            next = cn(
                &mut b,
                next,
                name,
                0,
                link,
                (*cn_type, 0, *data_type, *bit, *byte, *bits),
            );
        }
        let first = cn(
            &mut b,
            next,
            "t",
            cc,
            0,
            (CN_MASTER, SYNC_TIME, master.0, 0, 0, master.1),
        );
        let mut cg = Vec::new();
        cg.extend_from_slice(&0u64.to_le_bytes());
        cg.extend_from_slice(
            &((data.len() as u64)
                .checked_div(u64::from(record_bytes))
                .unwrap_or(0))
            .to_le_bytes(),
        );
        cg.extend_from_slice(&[0; 8]);
        cg.extend_from_slice(&record_bytes.to_le_bytes());
        cg.extend_from_slice(&0u32.to_le_bytes());
        let cg = b.add(b"CG", &[0, first, 0, 0, 0, 0], &cg);
        let dg = b.add(b"DG", &[0, cg, dt, 0], &[0; 8]);
        b.set(hd + BLOCK_HEADER as u64, &dg.to_le_bytes());
        b.bytes
    }

    /// Another writer's layout: flat channels, a master of integer µs with an offset, the ID's
    /// bit 31 for an extended one (no IDE), the direction as text, the data bytes of variable
    /// length, the DLC as 4 bits in the middle of a byte.
    #[test]
    fn a_sorted_group_of_flat_channels_text_directions_and_signal_data_reads() {
        let members: [Member; 5] = [
            ("CAN_DataFrame.ID", 4, 0, 32, UINT_LE, CN_FIXED),
            ("CAN_DataFrame.Dir", 8, 0, 16, STRING_LATIN1, CN_FIXED),
            ("CAN_DataFrame.DataBytes", 10, 0, 64, UINT_LE, CN_VLSD),
            ("CAN_DataFrame.BusChannel", 18, 0, 8, UINT_LE, CN_FIXED),
            ("CAN_DataFrame.DLC", 19, 4, 4, UINT_LE, CN_FIXED),
        ];
        let record = |us: u32, id: u32, dir: &[u8; 2], sd_at: u64, bus: u8, dlc: u8| {
            let mut r = us.to_le_bytes().to_vec();
            r.extend_from_slice(&id.to_le_bytes());
            r.extend_from_slice(dir);
            r.extend_from_slice(&sd_at.to_le_bytes());
            r.extend_from_slice(&[bus, dlc << 4 | 0x0F]);
            r
        };
        let mut data = record(1000, 0x123, b"Tx", 0, 3, 2);
        data.extend(record(2500, 0x8000_0000 | 0x1A_BCDE, b"Rx", 6, 1, 0));
        let signal: Vec<u8> = [
            2u32.to_le_bytes().to_vec(),
            vec![0xAA, 0xBB],
            0u32.to_le_bytes().to_vec(),
        ]
        .concat();
        // t = 0.5 s + 1 µs per count.
        let bytes = sorted_file(20, (UINT_LE, 32, [0.5, 1e-6]), &members, &data, &signal);
        let log = parse_mf4(&bytes).unwrap();
        assert_eq!(log.truncated, None);
        let r = |time_ns, channel, direction, event| BusRecord {
            time_ns,
            channel,
            direction,
            event,
            at: Position::Offset(0),
        };
        assert_eq!(
            bare(&log),
            [
                r(
                    T0 + 501_000_000,
                    3,
                    Direction::Tx,
                    BusEvent::Data {
                        id: 0x123,
                        extended: false,
                        data: vec![0xAA, 0xBB]
                    }
                ),
                r(
                    T0 + 502_500_000,
                    1,
                    Direction::Rx,
                    BusEvent::Data {
                        id: 0x1A_BCDE,
                        extended: true,
                        data: vec![]
                    }
                ),
            ]
        );
        // A direction that is neither, named by its record's byte.
        let mut bad = data.clone();
        bad[28..30].copy_from_slice(b"Up");
        let bytes = sorted_file(20, (UINT_LE, 32, [0.5, 1e-6]), &members, &bad, &signal);
        let e = parse_mf4(&bytes).unwrap_err();
        assert!(e.problem.contains("'Up', not Rx or Tx"), "{e}");
        assert_eq!(
            &bytes[e.offset as usize..e.offset as usize + 4],
            &2500u32.to_le_bytes()
        );
    }

    /// Found by the fuzzer: a sorted group of 0-byte records never ended its data.
    #[test]
    fn a_group_of_zero_byte_records_with_data_is_refused() {
        let members: [Member; 2] = [
            ("CAN_DataFrame.ID", 0, 0, 32, UINT_LE, CN_FIXED),
            ("CAN_DataFrame.DataBytes", 0, 0, 64, BYTE_ARRAY, CN_FIXED),
        ];
        let bytes = sorted_file(0, (FLOAT_LE, 64, [0.0, 1.0]), &members, &[0; 10], &[]);
        let e = parse_mf4(&bytes).unwrap_err();
        assert!(e.problem.contains("0-byte records"), "{e}");
        assert_eq!(&bytes[e.offset as usize..e.offset as usize + 4], b"##CG");
    }
}
