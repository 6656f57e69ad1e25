//! The bytes a log is read from, and what is read before the walk: the front matter, and the
//! tail (footer, summary and chunk index) that says where each chunk is.

use super::pipeline::{item_of, Item};
use super::{Damage, DamagedPart, LogSummary};
use crate::LogError;
use mcap::records::{op, Record};
use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::Path;
/// The bytes a log is read from: a file, read at offsets by every worker, or memory.
pub(super) trait Source: Sync {
    fn size(&self) -> u64;
    fn read_at(&self, buf: &mut [u8], at: u64) -> std::io::Result<()>;
}

pub(super) struct FileSource {
    file: std::fs::File,
    len: u64,
}

impl Source for FileSource {
    fn size(&self) -> u64 {
        self.len
    }
    fn read_at(&self, buf: &mut [u8], at: u64) -> std::io::Result<()> {
        self.file.read_exact_at(buf, at)
    }
}

pub(super) struct BytesSource<'a>(&'a [u8]);

impl Source for BytesSource<'_> {
    fn size(&self) -> u64 {
        self.0.len() as u64
    }
    fn read_at(&self, buf: &mut [u8], at: u64) -> std::io::Result<()> {
        let range = usize::try_from(at)
            .ok()
            .and_then(|a| Some(a..a.checked_add(buf.len())?));
        match range.and_then(|r| self.0.get(r)) {
            Some(bytes) => {
                buf.copy_from_slice(bytes);
                Ok(())
            }
            None => Err(std::io::ErrorKind::UnexpectedEof.into()),
        }
    }
}

/// Open `path` as an MCAP file, or a clear error when it is not one.
pub(super) fn open_mcap(path: &Path) -> Result<FileSource, LogError> {
    let read_err = |source| LogError::Read {
        path: path.display().to_string(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(read_err)?;
    let mut magic = [0u8; 8];
    let got = file.read(&mut magic).map_err(read_err)?;
    if got < 8 || magic != *mcap::MAGIC {
        return Err(LogError::NotMcap {
            path: path.display().to_string(),
        });
    }
    let len = file.metadata().map_err(read_err)?.len();
    Ok(FileSource { file, len })
}

/// The name of an in-memory log in errors.
pub(super) const BYTES_NAME: &str = "the log bytes";

pub(super) fn bytes_source(bytes: &[u8]) -> Result<BytesSource<'_>, LogError> {
    if bytes.get(..8) != Some(mcap::MAGIC) {
        return Err(LogError::NotMcap {
            path: BYTES_NAME.into(),
        });
    }
    Ok(BytesSource(bytes))
}

/// The opcode and body length of the record at byte `at`, if a whole header is there.
pub(super) fn record_header<S: Source + ?Sized>(
    src: &S,
    at: u64,
    end: u64,
) -> std::io::Result<Option<(u8, u64)>> {
    if end.saturating_sub(at) < 9 {
        return Ok(None);
    }
    let mut header = [0u8; 9];
    src.read_at(&mut header, at)?;
    let len = u64::from_le_bytes(header[1..9].try_into().expect("8 bytes"));
    Ok(Some((header[0], len)))
}

/// `len` bytes of `src` from `at`, after checking they are inside it.
pub(super) fn read_vec<S: Source + ?Sized>(src: &S, at: u64, len: u64) -> std::io::Result<Vec<u8>> {
    let fits = at.checked_add(len).is_some_and(|end| end <= src.size());
    let len = usize::try_from(len).ok().filter(|_| fits);
    let Some(len) = len else {
        return Err(std::io::ErrorKind::UnexpectedEof.into());
    };
    let mut buf = vec![0u8; len];
    src.read_at(&mut buf, at)?;
    Ok(buf)
}

/// The metadata and attachments written before a log's first message: what this harness's
/// writer puts there (its kind and configuration, the DBC), read without touching the data,
/// so a tool can refuse a log of the wrong kind before doing any work.
pub fn front_matter(path: &Path) -> Result<LogSummary, LogError> {
    let src = open_mcap(path)?;
    front_matter_of(&src).map_err(|source| LogError::Read {
        path: path.display().to_string(),
        source,
    })
}

fn front_matter_of<S: Source + ?Sized>(src: &S) -> std::io::Result<LogSummary> {
    let file_len = src.size();
    let mut summary = LogSummary::default();
    let mut at = mcap::MAGIC.len() as u64;
    while let Some((opcode, len)) = record_header(src, at, file_len)? {
        let body_at = at + 9;
        if [op::CHUNK, op::MESSAGE, op::DATA_END].contains(&opcode) || len > file_len - body_at {
            break;
        }
        if opcode == op::METADATA || opcode == op::ATTACHMENT {
            let body = read_vec(src, body_at, len)?;
            match item_of(opcode, &body, 0) {
                Ok(Some(Item::Metadata(name, m))) => summary.metadata.push((name, m)),
                Ok(Some(Item::Attachment(name, data))) => summary.attachments.push((name, data)),
                _ => {}
            }
        }
        at = body_at + len;
    }
    Ok(summary)
}

/// The largest decompressed chunk this reader takes: far above the 1 MiB chunks this harness
/// writes (and the `mcap` tools' defaults), and a bound on what a chunk header read from a file
/// can make it allocate.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// The size of a Data End record (opcode, length, CRC) and of a Footer record.
const DATA_END_RECORD: u64 = 9 + 4;
const FOOTER_RECORD: u64 = 9 + 20;

/// What the end of a finished file says: where its data section ends and its CRC, and the
/// summary's chunk index and channels.
#[derive(Default)]
pub(super) struct Tail {
    /// The data section ends here: at the Data End record, or the footer without one.
    pub(super) data_end: u64,
    /// The data section's CRC as its Data End record gives it (0: not computed).
    pub(super) data_crc: u32,
    /// The chunks' offsets from the summary's chunk index, ascending (empty: no index).
    pub(super) chunks: Vec<u64>,
    /// The summary's schema and channel records.
    pub(super) items: Vec<Item>,
    /// The summary's CRC does not match, or its records do not parse.
    pub(super) damage: Option<Damage>,
}

/// The footer, Data End and summary of a file that ends with a footer and the end magic;
/// `None` when it does not (its writer was killed before finishing it).
pub(super) fn read_tail<S: Source + ?Sized>(src: &S) -> std::io::Result<Option<Tail>> {
    let size = src.size();
    let magic = mcap::MAGIC.len() as u64;
    if size < 2 * magic + FOOTER_RECORD {
        return Ok(None);
    }
    let footer_at = size - magic - FOOTER_RECORD;
    let mut end = [0u8; (FOOTER_RECORD + 8) as usize];
    src.read_at(&mut end, footer_at)?;
    let le64 = |b: &[u8]| u64::from_le_bytes(b.try_into().expect("8 bytes"));
    if end[0] != op::FOOTER || le64(&end[1..9]) != 20 || end[29..] != *mcap::MAGIC {
        return Ok(None);
    }
    let summary_start = le64(&end[9..17]);
    let offsets_start = le64(&end[17..25]);
    let summary_crc = u32::from_le_bytes(end[25..29].try_into().expect("4 bytes"));
    let mut tail = Tail {
        data_end: footer_at,
        ..Tail::default()
    };
    let summary_damage = |detail: String| Damage {
        part: DamagedPart::Summary,
        offset: summary_start,
        detail,
        messages: None,
        time_ns: None,
        bytes_skipped: footer_at.saturating_sub(summary_start),
    };
    let summary_end = if offsets_start == 0 {
        footer_at
    } else {
        offsets_start
    };
    if summary_start != 0 {
        if !(magic..=summary_end).contains(&summary_start) || summary_end > footer_at {
            tail.damage = Some(summary_damage(format!(
                "the footer places it at bytes {summary_start} to {summary_end}, outside the {size} bytes of the file"
            )));
            return Ok(Some(tail));
        }
        tail.data_end = summary_start;
    }
    // The Data End record just before the summary (or the footer) holds the data's CRC.
    if let Some(at) = tail
        .data_end
        .checked_sub(DATA_END_RECORD)
        .filter(|a| *a >= magic)
    {
        let mut record = [0u8; DATA_END_RECORD as usize];
        src.read_at(&mut record, at)?;
        if record[0] == op::DATA_END && le64(&record[1..9]) == 4 {
            tail.data_end = at;
            tail.data_crc = u32::from_le_bytes(record[9..13].try_into().expect("4 bytes"));
        }
    }
    if summary_start == 0 {
        return Ok(Some(tail));
    }
    // The CRC covers the summary up to the footer's CRC field.
    let covered = read_vec(src, summary_start, footer_at + 9 + 16 - summary_start)?;
    if summary_crc != 0 {
        let crc = crc32fast::hash(&covered);
        if crc != summary_crc {
            tail.damage = Some(summary_damage(format!(
                "CRC mismatch: computed {crc:#010x}, stored {summary_crc:#010x}"
            )));
            return Ok(Some(tail));
        }
    }
    let records = &covered[..usize::try_from(summary_end - summary_start).unwrap_or(0)];
    let mut chunks = vec![];
    let mut at = 0usize;
    while at < records.len() {
        let Some(header) = records.get(at..at + 9) else {
            tail.damage = Some(summary_damage(format!(
                "a record header is cut at byte {}",
                summary_start + at as u64
            )));
            return Ok(Some(tail));
        };
        let (opcode, len) = (header[0], le64(&header[1..9]));
        let body = usize::try_from(len)
            .ok()
            .and_then(|l| records.get(at + 9..(at + 9).checked_add(l)?));
        let Some(body) = body else {
            tail.damage = Some(summary_damage(format!(
                "a record of {len} bytes at byte {} overruns it",
                summary_start + at as u64
            )));
            return Ok(Some(tail));
        };
        let parsed = match opcode {
            op::CHUNK_INDEX => mcap::parse_record(opcode, body).map(|r| {
                if let Record::ChunkIndex(c) = r {
                    chunks.push(c.chunk_start_offset);
                }
            }),
            op::SCHEMA | op::CHANNEL => match item_of(opcode, body, 0) {
                Ok(item) => {
                    tail.items.extend(item);
                    Ok(())
                }
                Err(detail) => {
                    tail.damage = Some(summary_damage(detail));
                    return Ok(Some(tail));
                }
            },
            _ => Ok(()),
        };
        if let Err(e) = parsed {
            tail.damage = Some(summary_damage(format!(
                "its chunk index does not parse: {e}"
            )));
            tail.items.clear();
            return Ok(Some(tail));
        }
        at += 9 + body.len();
    }
    if chunks.windows(2).all(|w| w[0] < w[1]) && chunks.iter().all(|c| *c < tail.data_end) {
        tail.chunks = chunks;
    } else {
        tail.damage = Some(summary_damage(
            "its chunk index lists chunks out of order or past the data".into(),
        ));
    }
    Ok(Some(tail))
}

/// The CRC of `src`'s bytes `0..end`, read in blocks.
pub(super) fn crc_of<S: Source + ?Sized>(src: &S, end: u64) -> std::io::Result<u32> {
    const BLOCK: u64 = 4 << 20;
    let mut hasher = crc32fast::Hasher::new();
    let mut buf = vec![0u8; BLOCK.min(end) as usize];
    let mut at = 0;
    while at < end {
        let n = (end - at).min(BLOCK) as usize;
        src.read_at(&mut buf[..n], at)?;
        hasher.update(&buf[..n]);
        at += n as u64;
    }
    Ok(hasher.finalize())
}
