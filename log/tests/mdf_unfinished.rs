//! An MDF 4 file whose writer died before `finish` (its counts and its data block's length
//! never written, the file marked unfinished) is read to its last whole record by asammdf, as
//! it is by this crate's reader: asammdf is the independent check that the marking is the
//! standard's, not this reader's own convention.

use hil_log::canlog::mdf::{parse_mf4, Mf4Writer};
use hil_log::canlog::{BusEvent, BusLogWriter, BusRecord, Direction, Position};

mod support;

#[test]
fn asammdf_reads_an_unfinished_mdf4_to_its_last_record() {
    if !support::python_with(&["can", "asammdf"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("died.mf4");
    let t0 = 1_798_000_000_000_000_000u64;
    let records: Vec<BusRecord> = (0..40u32)
        .map(|k| BusRecord {
            time_ns: t0 + u64::from(k) * 250_000,
            channel: 1,
            direction: if k % 3 == 0 {
                Direction::Tx
            } else {
                Direction::Rx
            },
            event: BusEvent::Data {
                id: 0x100 + k,
                extended: false,
                data: (0..(k % 9) as u8).collect(),
            },
            at: Position::Offset(0),
        })
        .collect();
    let mut w = Mf4Writer::new(
        std::fs::File::create(&path).unwrap(),
        &[(1, "vcan0".to_owned())],
    )
    .unwrap();
    for r in &records {
        w.record(r).unwrap();
    }
    // Dropped without `finish`: as a killed process leaves it.
    drop(w);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"UnFinMF ");
    let ours = parse_mf4(&bytes).unwrap();
    assert_eq!(ours.records.len(), records.len());
    let script = r#"
import sys, can, asammdf
m = asammdf.MDF(sys.argv[1])
g = next(i for i, g in enumerate(m.groups) if "CAN_DataFrame" in [c.name for c in g.channels])
ids = m.get("CAN_DataFrame.ID", group=g)
n = m.get("CAN_DataFrame.DataLength", group=g)
for k in range(len(ids)):
    print(round(ids.timestamps[k] * 1e9), int(ids.samples[k]), int(n.samples[k]))
"#;
    let out = support::python(script, &[path.to_str().unwrap()]);
    let got: Vec<(u64, u32, usize)> = out
        .lines()
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            (
                w[0].parse().unwrap(),
                w[1].parse().unwrap(),
                w[2].parse().unwrap(),
            )
        })
        .collect();
    let want: Vec<(u64, u32, usize)> = records
        .iter()
        .map(|r| match &r.event {
            BusEvent::Data { id, data, .. } => (r.time_ns - t0, *id, data.len()),
            _ => unreachable!(),
        })
        .collect();
    assert_eq!(got, want, "asammdf's reading of the unfinished file");
}
