//! An electronic data sheet (CiA 306 EDS, version 4.0) written from an object dictionary, so
//! the file describes exactly the objects a device implements.

use crate::od::{DataType, Entry, ObjectDictionary, ObjectKind};
use std::fmt::Write;

/// What an EDS says of the device besides its objects.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeviceInfo {
    pub file_name: String,
    pub description: String,
    pub vendor_name: String,
    pub vendor_number: u32,
    pub product_name: String,
    pub product_number: u32,
    pub revision_number: u32,
    pub rx_pdos: u8,
    pub tx_pdos: u8,
}

/// CiA 306's mandatory objects; the rest of 0x1000..=0x1FFF and 0x6000..=0x9FFF are
/// optional, 0x2000..=0x5FFF the manufacturer's.
const MANDATORY: [u16; 3] = [0x1000, 0x1001, 0x1018];

fn value_text(e: &Entry, bytes: &[u8]) -> String {
    match e.data_type {
        DataType::VisibleString => String::from_utf8_lossy(bytes).into_owned(),
        t => {
            let n = t.number(bytes).unwrap_or(0);
            if let Some(offset) = e.node_relative {
                return format!("$NODEID+0x{offset:X}");
            }
            if n < 0 {
                n.to_string()
            } else {
                format!("0x{n:X}")
            }
        }
    }
}

fn entry_section(text: &mut String, section: &str, e: &Entry) {
    let _ = writeln!(text, "[{section}]");
    let _ = writeln!(text, "ParameterName={}", e.name);
    let _ = writeln!(text, "ObjectType=0x7");
    let _ = writeln!(text, "DataType=0x{:04X}", e.data_type.code());
    let _ = writeln!(text, "AccessType={}", e.access.eds());
    if let Some(min) = e.min {
        let _ = writeln!(text, "LowLimit={}", limit_text(min));
    }
    if let Some(max) = e.max {
        let _ = writeln!(text, "HighLimit={}", limit_text(max));
    }
    let _ = writeln!(text, "DefaultValue={}", value_text(e, &e.default));
    let _ = writeln!(text, "PDOMapping={}", u8::from(e.pdo_mappable));
    text.push('\n');
}

fn limit_text(n: i64) -> String {
    if n < 0 {
        n.to_string()
    } else {
        format!("0x{n:X}")
    }
}

fn object_list(text: &mut String, section: &str, indices: &[u16]) {
    let _ = writeln!(text, "[{section}]");
    let _ = writeln!(text, "SupportedObjects={}", indices.len());
    for (i, index) in indices.iter().enumerate() {
        let _ = writeln!(text, "{}=0x{index:04X}", i + 1);
    }
    text.push('\n');
}

/// The EDS text of `od` (lines end in `\n`).
pub fn write_eds(info: &DeviceInfo, od: &ObjectDictionary) -> String {
    let mut t = String::new();
    let _ = writeln!(t, "[FileInfo]");
    let _ = writeln!(t, "FileName={}", info.file_name);
    let _ = writeln!(t, "FileVersion=1");
    let _ = writeln!(t, "FileRevision=0");
    let _ = writeln!(t, "EDSVersion=4.0");
    let _ = writeln!(t, "Description={}", info.description);
    let _ = writeln!(t, "CreatedBy=pantograph plant-emulator");
    t.push('\n');
    let _ = writeln!(t, "[DeviceInfo]");
    let _ = writeln!(t, "VendorName={}", info.vendor_name);
    let _ = writeln!(t, "VendorNumber=0x{:08X}", info.vendor_number);
    let _ = writeln!(t, "ProductName={}", info.product_name);
    let _ = writeln!(t, "ProductNumber=0x{:08X}", info.product_number);
    let _ = writeln!(t, "RevisionNumber=0x{:08X}", info.revision_number);
    for rate in [10, 20, 50, 125, 250, 500, 800] {
        let _ = writeln!(t, "BaudRate_{rate}=0");
    }
    let _ = writeln!(t, "BaudRate_1000=1");
    let _ = writeln!(t, "SimpleBootUpMaster=0");
    let _ = writeln!(t, "SimpleBootUpSlave=1");
    let _ = writeln!(t, "Granularity=8");
    let _ = writeln!(t, "DynamicChannelsSupported=0");
    let _ = writeln!(t, "GroupMessaging=0");
    let _ = writeln!(t, "NrOfRXPDO={}", info.rx_pdos);
    let _ = writeln!(t, "NrOfTXPDO={}", info.tx_pdos);
    let _ = writeln!(t, "LSS_Supported=0");
    t.push('\n');
    let _ = writeln!(t, "[DummyUsage]");
    for i in 1..=7 {
        let _ = writeln!(t, "Dummy{i:04}=0");
    }
    t.push('\n');
    let indices: Vec<u16> = od.objects().map(|(i, _)| i).collect();
    let of = |f: &dyn Fn(u16) -> bool| indices.iter().copied().filter(|&i| f(i)).collect();
    let mandatory: Vec<u16> = of(&|i| MANDATORY.contains(&i));
    let manufacturer: Vec<u16> = of(&|i| (0x2000..=0x5FFF).contains(&i));
    let optional: Vec<u16> = of(&|i| !MANDATORY.contains(&i) && !(0x2000..=0x5FFF).contains(&i));
    object_list(&mut t, "MandatoryObjects", &mandatory);
    object_list(&mut t, "OptionalObjects", &optional);
    object_list(&mut t, "ManufacturerObjects", &manufacturer);
    for (index, object) in od.objects() {
        let section = format!("{index:04X}");
        match object.kind {
            ObjectKind::Var => entry_section(&mut t, &section, &object.entries[&0]),
            kind => {
                let _ = writeln!(t, "[{section}]");
                let _ = writeln!(t, "ParameterName={}", object.name);
                let _ = writeln!(t, "ObjectType=0x{:X}", kind.code());
                let _ = writeln!(t, "SubNumber={}", object.entries.len());
                t.push('\n');
                for (sub, e) in &object.entries {
                    entry_section(&mut t, &format!("{section}sub{sub:X}"), e);
                }
            }
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_object_becomes_cia_306_sections() {
        let od = crate::od::test_dictionary();
        let info = DeviceInfo {
            file_name: "x.eds".into(),
            description: "d".into(),
            vendor_name: "v".into(),
            vendor_number: 0,
            product_name: "p".into(),
            product_number: 1,
            revision_number: 2,
            rx_pdos: 0,
            tx_pdos: 1,
        };
        let eds = write_eds(&info, &od);
        assert!(eds.contains(
            "[1000]\nParameterName=Device type\nObjectType=0x7\nDataType=0x0007\n\
             AccessType=const\nDefaultValue=0x80191\nPDOMapping=0\n"
        ));
        assert!(eds.contains(
            "[1800]\nParameterName=TPDO1 communication parameter\nObjectType=0x9\nSubNumber=2\n"
        ));
        assert!(eds.contains("[1800sub1]\nParameterName=COB-ID\n"));
        assert!(eds.contains("DefaultValue=$NODEID+0x180\n"));
        assert!(eds.contains("[MandatoryObjects]\nSupportedObjects=1\n1=0x1000\n"));
        assert!(eds.contains(
            "[OptionalObjects]\nSupportedObjects=5\n1=0x1008\n2=0x1017\n3=0x1800\n4=0x6411\n5=0x6443\n"
        ));
        assert!(eds.contains("[ManufacturerObjects]\nSupportedObjects=1\n1=0x2000\n"));
    }
}
