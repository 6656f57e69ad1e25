//! A device's object dictionary (CiA 301, 7.4): objects by index, entries by sub-index, each
//! with its data type, access, value, default, optional limits and whether a PDO may map it.
//!
//! Writes through [`ObjectDictionary::write`] are an SDO client's: they are checked for
//! existence, access, length and range and refused with the abort code CiA 301 gives for each.
//! The device itself sets values with [`ObjectDictionary::set`].

use crate::sdo::AbortCode;
use std::collections::BTreeMap;

protocol::wire_enum! {
    /// The data types of CiA 301 (table 44) this project's devices use, by their code.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum DataType: u16 {
        Boolean = 0x0001,
        Integer8 = 0x0002,
        Integer16 = 0x0003,
        Integer32 = 0x0004,
        Unsigned8 = 0x0005,
        Unsigned16 = 0x0006,
        Unsigned32 = 0x0007,
        VisibleString = 0x0009,
    }
}

impl DataType {
    /// Bytes of a value of this type; `None` for a string (any length).
    pub fn size(self) -> Option<usize> {
        match self {
            Self::Boolean | Self::Integer8 | Self::Unsigned8 => Some(1),
            Self::Integer16 | Self::Unsigned16 => Some(2),
            Self::Integer32 | Self::Unsigned32 => Some(4),
            Self::VisibleString => None,
        }
    }

    pub fn code(self) -> u16 {
        self as u16
    }

    fn signed(self) -> bool {
        matches!(self, Self::Integer8 | Self::Integer16 | Self::Integer32)
    }

    /// The number little-endian `bytes` of this type hold (`None` for a string).
    pub fn number(self, bytes: &[u8]) -> Option<i64> {
        let n = self.size()?;
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(bytes.get(..n)?);
        let unsigned = u64::from_le_bytes(b);
        Some(if self.signed() {
            let shift = 64 - 8 * n as u32;
            ((unsigned << shift) as i64) >> shift
        } else {
            unsigned as i64
        })
    }
}

/// An entry's access type (the EDS `AccessType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Access {
    ReadOnly,
    ReadWrite,
    /// Read-only and never changes.
    Const,
}

impl Access {
    pub fn eds(self) -> &'static str {
        match self {
            Self::ReadOnly => "ro",
            Self::ReadWrite => "rw",
            Self::Const => "const",
        }
    }
}

/// One sub-index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    pub name: String,
    pub data_type: DataType,
    pub access: Access,
    /// Little-endian bytes (a string's characters).
    pub value: Vec<u8>,
    /// The value after a reset.
    pub default: Vec<u8>,
    /// Inclusive limits on a number written by SDO.
    pub min: Option<i64>,
    pub max: Option<i64>,
    pub pdo_mappable: bool,
    /// The default is this much plus the node-ID (an EDS writes it `$NODEID+...`), e.g. a
    /// PDO's COB-ID.
    pub node_relative: Option<u32>,
}

impl Entry {
    /// A number of `data_type` whose default is `value`.
    pub fn number(name: &str, data_type: DataType, access: Access, value: i64) -> Self {
        let size = data_type.size().expect("a number type");
        let bytes = value.to_le_bytes()[..size].to_vec();
        Self {
            name: name.into(),
            data_type,
            access,
            value: bytes.clone(),
            default: bytes,
            min: None,
            max: None,
            pdo_mappable: false,
            node_relative: None,
        }
    }

    pub fn string(name: &str, access: Access, text: &str) -> Self {
        Self {
            name: name.into(),
            data_type: DataType::VisibleString,
            access,
            value: text.as_bytes().to_vec(),
            default: text.as_bytes().to_vec(),
            min: None,
            max: None,
            pdo_mappable: false,
            node_relative: None,
        }
    }

    pub fn limits(mut self, min: i64, max: i64) -> Self {
        self.min = Some(min);
        self.max = Some(max);
        self
    }

    pub fn mappable(mut self) -> Self {
        self.pdo_mappable = true;
        self
    }

    /// The default is `offset` plus `node`, written `$NODEID+offset` in an EDS.
    pub fn plus_node(mut self, offset: u32, node: u8) -> Self {
        let value = i64::from(offset + u32::from(node));
        let size = self.data_type.size().expect("a number type");
        self.value = value.to_le_bytes()[..size].to_vec();
        self.default = self.value.clone();
        self.node_relative = Some(offset);
        self
    }

    /// The value as a number (`None` for a string).
    pub fn as_number(&self) -> Option<i64> {
        self.data_type.number(&self.value)
    }
}

protocol::wire_enum! {
    /// How an object's sub-indices are organised (the EDS `ObjectType`).
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
    pub enum ObjectKind: u8 {
        /// One value at sub-index 0.
        Var = 0x7,
        /// Sub-index 0 the count, then entries of one type.
        Array = 0x8,
        /// Sub-index 0 the highest sub-index, then entries of any types.
        Record = 0x9,
    }
}

impl ObjectKind {
    pub fn code(self) -> u8 {
        self as u8
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Object {
    pub name: String,
    pub kind: ObjectKind,
    pub entries: BTreeMap<u8, Entry>,
}

/// The objects of one device, by index.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ObjectDictionary {
    objects: BTreeMap<u16, Object>,
}

impl ObjectDictionary {
    pub fn new() -> Self {
        Self::default()
    }

    /// Add a VAR object.
    pub fn var(&mut self, index: u16, entry: Entry) -> &mut Self {
        let name = entry.name.clone();
        self.insert(index, &name, ObjectKind::Var, [(0, entry)])
    }

    /// Add an ARRAY or RECORD: `entries` from sub-index 1; sub-index 0 (UNSIGNED8, the
    /// highest sub-index) is added, read-only unless `count_writable`.
    pub fn compound(
        &mut self,
        index: u16,
        name: &str,
        kind: ObjectKind,
        count_writable: bool,
        entries: impl IntoIterator<Item = Entry>,
    ) -> &mut Self {
        let entries: Vec<(u8, Entry)> = entries
            .into_iter()
            .enumerate()
            .map(|(i, e)| (i as u8 + 1, e))
            .collect();
        let access = if count_writable {
            Access::ReadWrite
        } else {
            Access::ReadOnly
        };
        let highest = entries.len() as i64;
        let mut sub0 = Entry::number(
            "Highest sub-index supported",
            DataType::Unsigned8,
            access,
            highest,
        );
        if count_writable {
            sub0 = sub0.limits(0, highest);
        }
        self.insert(index, name, kind, std::iter::once((0, sub0)).chain(entries))
    }

    fn insert(
        &mut self,
        index: u16,
        name: &str,
        kind: ObjectKind,
        entries: impl IntoIterator<Item = (u8, Entry)>,
    ) -> &mut Self {
        self.objects.insert(
            index,
            Object {
                name: name.into(),
                kind,
                entries: entries.into_iter().collect(),
            },
        );
        self
    }

    /// Replace the entry at `index:sub` (e.g. a mapping's count, which is not its highest
    /// sub-index).
    pub fn replace_entry(&mut self, index: u16, sub: u8, entry: Entry) -> &mut Self {
        if let Some(o) = self.objects.get_mut(&index) {
            o.entries.insert(sub, entry);
        }
        self
    }

    pub fn objects(&self) -> impl Iterator<Item = (u16, &Object)> {
        self.objects.iter().map(|(i, o)| (*i, o))
    }

    pub fn contains(&self, index: u16) -> bool {
        self.objects.contains_key(&index)
    }

    /// The entry at `index:sub`, or the abort code saying which part is missing.
    pub fn entry(&self, index: u16, sub: u8) -> Result<&Entry, AbortCode> {
        let object = self.objects.get(&index).ok_or(AbortCode::NO_OBJECT)?;
        object.entries.get(&sub).ok_or(AbortCode::NO_SUBINDEX)
    }

    fn entry_mut(&mut self, index: u16, sub: u8) -> Result<&mut Entry, AbortCode> {
        let object = self.objects.get_mut(&index).ok_or(AbortCode::NO_OBJECT)?;
        object.entries.get_mut(&sub).ok_or(AbortCode::NO_SUBINDEX)
    }

    /// An SDO client's read.
    pub fn read(&self, index: u16, sub: u8) -> Result<&[u8], AbortCode> {
        Ok(&self.entry(index, sub)?.value)
    }

    /// The value at `index:sub` as a number, for the device's own use.
    pub fn number(&self, index: u16, sub: u8) -> Option<i64> {
        self.entry(index, sub).ok()?.as_number()
    }

    /// Whether an SDO client may write `index:sub`.
    pub fn check_writable(&self, index: u16, sub: u8) -> Result<&Entry, AbortCode> {
        let e = self.entry(index, sub)?;
        match e.access {
            Access::ReadWrite => Ok(e),
            Access::ReadOnly | Access::Const => Err(AbortCode::READ_ONLY),
        }
    }

    /// Whether `bytes` is a value an SDO client may write to `index:sub`: access, length,
    /// limits.
    pub fn check_write(&self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), AbortCode> {
        let e = self.check_writable(index, sub)?;
        if let Some(size) = e.data_type.size() {
            if bytes.len() > size {
                return Err(AbortCode::LENGTH_TOO_HIGH);
            }
            if bytes.len() < size {
                return Err(AbortCode::LENGTH_TOO_LOW);
            }
            let n = e.data_type.number(bytes).expect("a number");
            if e.min.is_some_and(|min| n < min) {
                return Err(AbortCode::VALUE_TOO_LOW);
            }
            if e.max.is_some_and(|max| n > max) {
                return Err(AbortCode::VALUE_TOO_HIGH);
            }
            if e.data_type == DataType::Boolean && n > 1 {
                return Err(AbortCode::VALUE_RANGE);
            }
        }
        Ok(())
    }

    /// An SDO client's write: checked ([`Self::check_write`]), then stored.
    pub fn write(&mut self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), AbortCode> {
        self.check_write(index, sub, bytes)?;
        self.entry_mut(index, sub)?.value = bytes.to_vec();
        Ok(())
    }

    /// The device's own update of a value (a sampled input, a received PDO), unchecked but
    /// for the length of a number.
    pub fn set(&mut self, index: u16, sub: u8, bytes: &[u8]) -> Result<(), AbortCode> {
        let e = self.entry_mut(index, sub)?;
        match e.data_type.size() {
            Some(size) if size != bytes.len() => Err(AbortCode::LENGTH_MISMATCH),
            _ => {
                e.value = bytes.to_vec();
                Ok(())
            }
        }
    }

    /// Every entry whose index is in `range` back to its default (the reset services).
    pub fn restore_defaults(&mut self, range: std::ops::RangeInclusive<u16>) {
        for (_, object) in self.objects.range_mut(range) {
            for e in object.entries.values_mut() {
                e.value = e.default.clone();
            }
        }
    }
}

/// The one dictionary the crate's unit tests use: a small I/O module with an object of every
/// kind and access they exercise.
#[cfg(test)]
pub(crate) fn test_dictionary() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    od.var(
        0x1000,
        Entry::number(
            "Device type",
            DataType::Unsigned32,
            Access::Const,
            0x0008_0191,
        ),
    )
    .var(
        0x1008,
        Entry::string("Manufacturer device name", Access::Const, "pantograph io"),
    )
    .var(
        0x1017,
        Entry::number(
            "Producer heartbeat time",
            DataType::Unsigned16,
            Access::ReadWrite,
            0,
        ),
    )
    .compound(
        0x1800,
        "TPDO1 communication parameter",
        ObjectKind::Record,
        false,
        [
            Entry::number("COB-ID", DataType::Unsigned32, Access::ReadWrite, 0)
                .plus_node(0x180, 0x11),
        ],
    )
    .var(0x2000, Entry::string("Scratch", Access::ReadWrite, ""))
    .compound(
        0x6411,
        "Write analogue output 16-bit",
        ObjectKind::Array,
        false,
        [
            Entry::number("Output 1", DataType::Integer16, Access::ReadWrite, 0),
            Entry::number("Output 2", DataType::Integer16, Access::ReadWrite, 0),
        ],
    )
    .compound(
        0x6443,
        "Error mode",
        ObjectKind::Array,
        false,
        [Entry::number("Output 1", DataType::Unsigned8, Access::ReadWrite, 1).limits(0, 1)],
    );
    od
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_and_writes_are_refused_with_cia_301s_abort_codes() {
        let mut od = test_dictionary();
        assert_eq!(od.read(0x1000, 0), Ok(&[0x91, 0x01, 0x08, 0x00][..]));
        assert_eq!(od.read(0x2100, 0), Err(AbortCode::NO_OBJECT));
        assert_eq!(od.read(0x6411, 3), Err(AbortCode::NO_SUBINDEX));
        assert_eq!(od.write(0x1000, 0, &[0; 4]), Err(AbortCode::READ_ONLY));
        assert_eq!(od.write(0x6411, 0, &[5]), Err(AbortCode::READ_ONLY));
        assert_eq!(od.write(0x1017, 0, &[1]), Err(AbortCode::LENGTH_TOO_LOW));
        assert_eq!(
            od.write(0x1017, 0, &[1, 0, 0]),
            Err(AbortCode::LENGTH_TOO_HIGH)
        );
        assert_eq!(od.write(0x6443, 1, &[2]), Err(AbortCode::VALUE_TOO_HIGH));
        assert_eq!(od.write(0x1017, 0, &[100, 0]), Ok(()));
        assert_eq!(od.number(0x1017, 0), Some(100));
        // INTEGER16 is signed: 0xFFFF is -1.
        assert_eq!(od.write(0x6411, 2, &[0xFF, 0xFF]), Ok(()));
        assert_eq!(od.number(0x6411, 2), Some(-1));
        assert_eq!(od.number(0x6411, 0), Some(2), "the highest sub-index");
        od.restore_defaults(0x1000..=0x1FFF);
        assert_eq!(od.number(0x1017, 0), Some(0));
        assert_eq!(od.number(0x6411, 2), Some(-1), "outside the range restored");
    }
}
