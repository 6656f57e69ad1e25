//! Logs of other CAN tools, both ways, against python-can's own ASC and BLF readers and
//! writers and asammdf's MDF 4: a golden log exported as ASC or BLF reads back in python-can
//! with every frame, its direction and its time (to the microsecond), and as MDF 4 decodes in
//! asammdf with the DBC to the values of the CSV export; a log python-can writes converts to an
//! MCAP log of the same frames; a cut or a damaged file gives a partial read with a note, or one
//! line and exit 2.

use bus::log::{decode_as, read_log, BusErrorRecord, CanFrameRecord, Topic};
use hil_tests::*;
use std::path::{Path, PathBuf};

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden")
        .join(format!("{name}.mcap"))
}

/// python-can reads ASC dates as local time: UTC here, as the harness writes them.
const UTC: &str = "import os, time\nos.environ['TZ'] = 'UTC'\ntime.tzset()\n";

/// Every frame of an MCAP log in file order: (µs since the epoch, sent, ID, data), with the
/// interface of its channel.
fn mcap_frames(path: &Path) -> Vec<(u64, bool, u32, Vec<u8>, String)> {
    let log = read_log(path).unwrap();
    log.messages
        .iter()
        .filter_map(|m| {
            let channel = &log.summary.channels[&m.channel];
            (channel.kind() == Topic::Frames).then(|| {
                let f = decode_as::<CanFrameRecord>(&channel.topic, &m.data).unwrap();
                let iface = channel.interface().unwrap_or_default().to_owned();
                (f.timestamp_ns / 1000, f.transmitted, f.id, f.data, iface)
            })
        })
        .collect()
}

#[test]
fn an_asc_export_reads_in_python_can_with_every_frame_direction_and_time() {
    let dir = tempfile::tempdir().unwrap();
    let asc = dir.path().join("run.asc");
    let log = golden("case2-hsf-smc");
    hil_ok(&[
        "export",
        log.to_str().unwrap(),
        "--asc",
        asc.to_str().unwrap(),
    ]);
    let expected = mcap_frames(&log);
    assert!(expected.len() > 1500, "{} frames", expected.len());
    assert!(python_with(&["can"]));
    let script = format!(
        r#"{UTC}import sys, can
for m in can.ASCReader(sys.argv[1], relative_timestamp=False):
    assert not m.is_error_frame and not m.is_extended_id and not m.is_remote_frame
    print(round(m.timestamp * 1e6), int(not m.is_rx), m.channel, "%X" % m.arbitration_id, m.data.hex())
"#
    );
    let out = python(&script, &[asc.to_str().unwrap()]);
    let got: Vec<(u64, bool, u32, Vec<u8>)> = out
        .lines()
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            // One bus: ASC channel 1, python-can's channel 0.
            assert_eq!(w[2], "0", "{l}");
            let hex = w.get(4).copied().unwrap_or("");
            (
                w[0].parse().unwrap(),
                w[1] == "1",
                u32::from_str_radix(w[3], 16).unwrap(),
                (0..hex.len() / 2)
                    .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
                    .collect(),
            )
        })
        .collect();
    let want: Vec<(u64, bool, u32, Vec<u8>)> = expected
        .iter()
        .map(|(t, tx, id, d, _)| (*t, *tx, *id, d.clone()))
        .collect();
    assert_same_frames("python-can's reading of the ASC export", &got, &want);
}

#[test]
fn an_asc_log_written_by_python_can_converts_to_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let asc = dir.path().join("bench.asc");
    assert!(python_with(&["can"]));
    // Frames the test makes: two buses, both directions, 0 to 8 bytes, an error frame; the
    // first at a whole millisecond (the trigger block's date has milliseconds), then every
    // 250 µs.
    let script = format!(
        r#"{UTC}import sys, can
t0 = 1766589255.123
with can.ASCWriter(sys.argv[1]) as w:
    for k in range(300):
        t = t0 + k * 0.00025
        if k == 150:
            w.on_message_received(can.Message(timestamp=t, is_error_frame=True, channel=1))
            continue
        n = k % 9
        w.on_message_received(can.Message(timestamp=t, arbitration_id=(k * 37) % 0x800,
            is_extended_id=False, data=bytes((k + i) % 256 for i in range(n)),
            is_rx=(k % 3 != 0), channel=k % 2))
"#
    );
    python(&script, &[asc.to_str().unwrap()]);
    let mcap = dir.path().join("bench.mcap");
    let out = hil(&[
        "convert",
        asc.to_str().unwrap(),
        "-o",
        mcap.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = mcap_frames(&mcap);
    assert_eq!(got.len(), 299);
    // The times python-can was given, to the microsecond: t0 = 1 766 589 255.123 s.
    let t0_us: u64 = 1_766_589_255_123_000;
    for (k, (t, tx, id, data, iface)) in (0..300u64).filter(|k| *k != 150).zip(&got) {
        let want_t = t0_us + k * 250;
        assert!(
            t.abs_diff(want_t) <= 1,
            "frame {k}: {t} µs, wanted {want_t}"
        );
        assert_eq!(*tx, k % 3 == 0, "frame {k}'s direction");
        assert_eq!(u64::from(*id), (k * 37) % 0x800, "frame {k}'s ID");
        let want: Vec<u8> = (0..k % 9).map(|i| ((k + i) % 256) as u8).collect();
        assert_eq!(data, &want, "frame {k}'s data");
        // python-can's channel 0 is ASC channel 1; the file names none.
        assert_eq!(iface, &format!("can{}", k % 2 + 1), "frame {k}'s bus");
    }
    let log = read_log(&mcap).unwrap();
    let errors = log
        .decode::<BusErrorRecord>(bus::log::ERRORS_TOPIC)
        .unwrap();
    assert_eq!(errors.len(), 1);
    assert!((errors[0].1.timestamp_ns / 1000).abs_diff(t0_us + 150 * 250) <= 1);
    assert_eq!(log.info("kind"), Some("converted"));
    assert!(
        log.summary
            .attachments
            .iter()
            .any(|(n, _)| n.ends_with(".dbc")),
        "the DBC is attached"
    );
}

#[test]
fn a_cut_asc_log_is_read_to_its_last_whole_line_and_a_damaged_one_is_named_by_line() {
    let dir = tempfile::tempdir().unwrap();
    let asc = dir.path().join("run.asc");
    let log = golden("case2-smc");
    hil_ok(&[
        "export",
        log.to_str().unwrap(),
        "--asc",
        asc.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&asc).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    // The header is 6 lines with the comment naming the bus, then "Start of measurement".
    let first_frame = lines
        .iter()
        .position(|l| l.contains(" Rx ") || l.contains(" Tx "))
        .unwrap();
    // Cut in the middle of the line after 100 frames.
    let cut_at: usize = lines[..first_frame + 100]
        .iter()
        .map(|l| l.len() + 1)
        .sum::<usize>()
        + 7;
    let cut = dir.path().join("cut.asc");
    std::fs::write(&cut, &text[..cut_at]).unwrap();
    let out_mcap = dir.path().join("cut.mcap");
    let out = hil(&[
        "convert",
        cut.to_str().unwrap(),
        "-o",
        out_mcap.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(&format!("line {} is cut short", first_frame + 101)),
        "{err}"
    );
    assert_eq!(mcap_frames(&out_mcap).len(), 100);
    assert_eq!(
        mcap_frames(&out_mcap)[..],
        mcap_frames(&log)[..100],
        "the same 100 frames"
    );

    // A data byte that is not hex, on the 50th frame's line.
    let mut bad_lines = lines.clone();
    let damaged = format!(
        "{} ZZ",
        bad_lines[first_frame + 49].rsplit_once(' ').unwrap().0
    );
    bad_lines[first_frame + 49] = &damaged;
    let bad = dir.path().join("bad.asc");
    std::fs::write(&bad, bad_lines.join("\n") + "\n").unwrap();
    let out = hil(&[
        "convert",
        bad.to_str().unwrap(),
        "-o",
        dir.path().join("bad.mcap").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let line = last_line(&out.stderr);
    assert!(
        line.contains(&format!("ASC line {}", first_frame + 50)) && line.contains("\"ZZ\""),
        "{line}"
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stderr).trim().lines().count(),
        1
    );
    assert!(!dir.path().join("bad.mcap").exists(), "no partial log left");
}

/// python-can's reading of a BLF file: (ns since the epoch, sent, channel, ID, data) per
/// frame; its times are floats, good to a few hundred ns.
fn python_can_blf(path: &Path) -> Vec<(u64, bool, u16, u32, Vec<u8>)> {
    assert!(python_with(&["can"]));
    let script = r#"
import sys, can
for m in can.BLFReader(sys.argv[1]):
    assert not m.is_error_frame and not m.is_extended_id and not m.is_remote_frame
    print(round(m.timestamp * 1e9), int(not m.is_rx), m.channel, "%X" % m.arbitration_id, m.data.hex())
"#;
    python(script, &[path.to_str().unwrap()])
        .lines()
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            let hex = w.get(4).copied().unwrap_or("");
            (
                w[0].parse().unwrap(),
                w[1] == "1",
                w[2].parse().unwrap(),
                u32::from_str_radix(w[3], 16).unwrap(),
                (0..hex.len() / 2)
                    .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
                    .collect(),
            )
        })
        .collect()
}

#[test]
fn a_blf_export_reads_in_python_can_and_a_python_can_blf_converts_back() {
    let dir = tempfile::tempdir().unwrap();
    let blf = dir.path().join("run.blf");
    let log = golden("case2-hsf-smc");
    hil_ok(&[
        "export",
        log.to_str().unwrap(),
        "--blf",
        blf.to_str().unwrap(),
    ]);
    let expected = mcap_frames(&log);
    let got = python_can_blf(&blf);
    assert_eq!(got.len(), expected.len());
    for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
        // The log's times are µs here (mcap_frames); python-can's float, to ±1 µs.
        assert!(
            (g.0 / 1000).abs_diff(e.0) <= 1,
            "frame {i}: python-can {} ns, the log {} µs",
            g.0,
            e.0
        );
        // One bus: BLF channel 1, python-can's channel 0.
        assert_eq!((g.1, g.2, g.3, &g.4), (e.1, 0, e.2, &e.3), "frame {i}");
    }

    // python-can's writer, compressed containers of its default size, frames the test makes.
    let theirs = dir.path().join("theirs.blf");
    let script = r#"
import sys, can
t0 = 1766589255.123
with can.BLFWriter(sys.argv[1]) as w:
    for k in range(5000):
        t = t0 + k * 0.00025
        if k == 150:
            w.on_message_received(can.Message(timestamp=t, is_error_frame=True, channel=1))
            continue
        w.on_message_received(can.Message(timestamp=t, arbitration_id=(k * 37) % 0x800,
            is_extended_id=False, data=bytes((k + i) % 256 for i in range(k % 9)),
            is_rx=(k % 3 != 0), channel=k % 2))
"#;
    python(script, &[theirs.to_str().unwrap()]);
    let mcap = dir.path().join("theirs.mcap");
    hil_ok(&[
        "convert",
        theirs.to_str().unwrap(),
        "-o",
        mcap.to_str().unwrap(),
    ]);
    let frames = mcap_frames(&mcap);
    assert_eq!(frames.len(), 4999);
    let t0_us: u64 = 1_766_589_255_123_000;
    for (k, (t, tx, id, data, iface)) in (0..5000u64).filter(|k| *k != 150).zip(&frames) {
        assert!(t.abs_diff(t0_us + k * 250) <= 1, "frame {k}: {t} µs");
        assert_eq!(*tx, k % 3 == 0, "frame {k}'s direction");
        assert_eq!(u64::from(*id), (k * 37) % 0x800, "frame {k}'s ID");
        let want: Vec<u8> = (0..k % 9).map(|i| ((k + i) % 256) as u8).collect();
        assert_eq!(data, &want, "frame {k}'s data");
        assert_eq!(iface, &format!("can{}", k % 2 + 1), "frame {k}'s bus");
    }
    let errors = read_log(&mcap)
        .unwrap()
        .decode::<BusErrorRecord>(bus::log::ERRORS_TOPIC)
        .unwrap();
    assert_eq!(errors.len(), 1);

    // Cut in the last third: read up to the last whole object, with a note; damaged: one line
    // naming the byte offset, exit 2, no log left.
    let bytes = std::fs::read(&theirs).unwrap();
    let cut = dir.path().join("cut.blf");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let cut_mcap = dir.path().join("cut.mcap");
    let out = hil(&[
        "convert",
        cut.to_str().unwrap(),
        "-o",
        cut_mcap.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("ends inside"), "{err}");
    let partial = mcap_frames(&cut_mcap);
    // The first container holds the objects that start in its 128 KiB, 48 bytes each: 2731.
    assert!(
        partial.len() > 2731 + 100 && partial.len() < 4999,
        "{} frames",
        partial.len()
    );
    assert_eq!(
        partial[..],
        frames[..partial.len()],
        "the frames before the cut"
    );
    let mut bad = bytes.clone();
    // The first container's compressed data: 144 bytes of file header, 32 of its own.
    for b in &mut bad[144 + 32 + 100..144 + 32 + 140] {
        *b ^= 0x5A;
    }
    let bad_path = dir.path().join("bad.blf");
    std::fs::write(&bad_path, &bad).unwrap();
    let bad_mcap = dir.path().join("bad.mcap");
    let out = hil(&[
        "convert",
        bad_path.to_str().unwrap(),
        "-o",
        bad_mcap.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("BLF at byte 144"), "{stderr}");
    assert!(!bad_mcap.exists(), "no partial log left");
}

#[test]
fn a_log_that_fails_part_way_through_its_conversion_leaves_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let asc = dir.path().join("ext.asc");
    assert!(python_with(&["can"]));
    // 50 classic frames, then one with an extended ID, which this harness's logs cannot hold.
    let script = format!(
        r#"{UTC}import sys, can
with can.ASCWriter(sys.argv[1]) as w:
    for k in range(51):
        w.on_message_received(can.Message(timestamp=1766589255.0 + k * 0.001,
            arbitration_id=0x100 + k if k < 50 else 0x1ABCDEF, is_extended_id=(k == 50),
            data=b"\x01"))
"#
    );
    python(&script, &[asc.to_str().unwrap()]);
    let out_path = dir.path().join("ext.mcap");
    let out = hil(&[
        "convert",
        asc.to_str().unwrap(),
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let line = last_line(&out.stderr);
    // Its line: the header's 4, "Start of measurement", then the 51st frame.
    assert!(
        line.contains("line 56") && line.contains("extended (29-bit) ID"),
        "{line}"
    );
    assert!(!out_path.exists(), "the partial log is removed");
}

#[test]
fn the_report_of_an_asc_blf_or_mdf4_log_is_the_buss_and_counts_what_the_controller_counted() {
    let dir = tempfile::tempdir().unwrap();
    let log = golden("case2-hsf-smc");
    let (asc, blf, mf4) = (
        dir.path().join("run.asc"),
        dir.path().join("run.blf"),
        dir.path().join("run.mf4"),
    );
    hil_ok(&[
        "export",
        log.to_str().unwrap(),
        "--asc",
        asc.to_str().unwrap(),
        "--blf",
        blf.to_str().unwrap(),
        "--mf4",
        mf4.to_str().unwrap(),
    ]);
    // The controller's own counters, kept by its node as it ran (not read from the frames).
    let node: serde_json::Value =
        serde_json::from_slice(&hil_ok(&["report", log.to_str().unwrap(), "--json"]).stdout)
            .unwrap();
    let counted: serde_json::Map<String, serde_json::Value> = node["frames"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.starts_with("sent.") || k.starts_with("received."))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    assert!(counted["sent.SYNC"].as_u64().unwrap() >= 500);
    for file in [&asc, &blf, &mf4] {
        let bus: serde_json::Value =
            serde_json::from_slice(&hil_ok(&["report", file.to_str().unwrap(), "--json"]).stdout)
                .unwrap();
        assert_eq!(
            bus["by_kind"].as_object().unwrap(),
            &counted,
            "{}",
            file.display()
        );
        assert_eq!(bus["lost_by_counter"], 0);
        assert_eq!(bus["rejected"].as_object().unwrap().len(), 0);
    }
    // A candump -L export says no direction: every frame reads as received, each kind the
    // same count.
    let dump = dir.path().join("run.log");
    hil_ok(&[
        "export",
        log.to_str().unwrap(),
        "--candump",
        dump.to_str().unwrap(),
    ]);
    let bus: serde_json::Value =
        serde_json::from_slice(&hil_ok(&["report", dump.to_str().unwrap(), "--json"]).stdout)
            .unwrap();
    let undirected: std::collections::BTreeMap<String, u64> = counted
        .iter()
        .map(|(k, v)| (k.split_once('.').unwrap().1.to_owned(), v.as_u64().unwrap()))
        .collect();
    let got: std::collections::BTreeMap<String, u64> = bus["by_kind"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            (
                k.strip_prefix("received.").unwrap().to_owned(),
                v.as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(got, undirected);

    // One FEEDBACK taken out of the ASC: one frame lost by its counter, one fewer counted.
    let text = std::fs::read_to_string(&asc).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let feedback: Vec<usize> = (0..lines.len())
        .filter(|&i| lines[i].contains(" 180 ") && lines[i].contains(" Rx "))
        .collect();
    let drop = feedback[feedback.len() / 2];
    let kept: Vec<&str> = (0..lines.len())
        .filter(|&i| i != drop)
        .map(|i| lines[i])
        .collect();
    let gap = dir.path().join("gap.asc");
    std::fs::write(&gap, kept.join("\n") + "\n").unwrap();
    let bus: serde_json::Value =
        serde_json::from_slice(&hil_ok(&["report", gap.to_str().unwrap(), "--json"]).stdout)
            .unwrap();
    assert_eq!(bus["lost_by_counter"], 1);
    assert_eq!(
        bus["by_kind"]["received.FEEDBACK"].as_u64().unwrap() + 1,
        counted["received.FEEDBACK"].as_u64().unwrap()
    );
}

/// Every frame of an MCAP log in file order: (ns since the epoch, sent, ID, data).
fn mcap_frames_ns(path: &Path) -> Vec<(u64, bool, u32, Vec<u8>)> {
    let log = read_log(path).unwrap();
    log.messages
        .iter()
        .filter_map(|m| {
            let channel = &log.summary.channels[&m.channel];
            (channel.kind() == Topic::Frames).then(|| {
                let f = decode_as::<CanFrameRecord>(&channel.topic, &m.data).unwrap();
                (f.timestamp_ns, f.transmitted, f.id, f.data)
            })
        })
        .collect()
}

#[test]
fn an_mdf4_export_decodes_in_asammdf_with_the_dbc_to_the_csv_exports_values() {
    let dir = tempfile::tempdir().unwrap();
    let (mf4, csv) = (dir.path().join("run.mf4"), dir.path().join("run.csv"));
    let log = golden("case2-hsf-smc");
    hil_ok(&[
        "export",
        log.to_str().unwrap(),
        "--mf4",
        mf4.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    // python-can before asammdf: asammdf imports it, and its MF4 module imports asammdf.
    assert!(python_with(&["can", "asammdf"]));
    let dbc = Path::new(env!("CARGO_MANIFEST_DIR")).join("../protocol/pantograph.dbc");
    // asammdf's own reading: every frame's bus, direction, ID, data and time in ns from the
    // file's start; then its bus-logging decoder with the project's DBC.
    let script = r#"
import sys, can, asammdf
m = asammdf.MDF(sys.argv[1])
g = next(i for i, g in enumerate(m.groups) if "CAN_DataFrame" in [c.name for c in g.channels])
get = lambda n: m.get("CAN_DataFrame." + n, group=g)
ids, bus, d, n, data = get("ID"), get("BusChannel"), get("Dir"), get("DataLength"), get("DataBytes")
for k in range(len(ids)):
    print("frame", round(ids.timestamps[k] * 1e9), int(bus.samples[k]), int(d.samples[k]),
          int(ids.samples[k]), bytes(data.samples[k][:n.samples[k]]).hex())
dec = m.extract_bus_logging({"CAN": [(sys.argv[2], 0)]})
for name in ["Cmd_Voltage1", "Cmd_Voltage2", "Fb_Counts1", "Fb_Counts2"]:
    print(name, *(repr(float(v)) for v in dec.get(name).samples))
"#;
    let out = python(script, &[mf4.to_str().unwrap(), dbc.to_str().unwrap()]);
    let expected = mcap_frames_ns(&log);
    let start = expected.iter().map(|f| f.0).min().unwrap();
    let mut got = Vec::new();
    let mut signals = std::collections::BTreeMap::new();
    for line in out.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        if w[0] == "frame" {
            // One bus, channel 1.
            assert_eq!(w[2], "1", "{line}");
            let hex = w.get(5).copied().unwrap_or("");
            got.push((
                start + w[1].parse::<u64>().unwrap(),
                w[3] == "1",
                w[4].parse::<u32>().unwrap(),
                (0..hex.len() / 2)
                    .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
                    .collect::<Vec<u8>>(),
            ));
        } else {
            let values: Vec<f64> = w[1..].iter().map(|v| v.parse().unwrap()).collect();
            signals.insert(w[0].to_owned(), values);
        }
    }
    // To the ns: the times are seconds from the start as f64, exact to far below 1 ns here.
    assert_same_frames("asammdf's reading of the MDF4 export", &got, &expected);
    // The decoded commands and counts are the CSV's cycle by cycle: the k-th COMMAND frame
    // carries cycle k's voltages (mV on the wire, as the CSV gives them), the k-th FEEDBACK
    // frame the counts cycle k used; the run ends with one more COMMAND, at 0 V.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| -> Vec<f64> {
        let i = header.iter().position(|h| *h == name).unwrap();
        text.lines()
            .skip(1)
            .map(|l| l.split(',').nth(i).unwrap().parse().unwrap())
            .collect()
    };
    let cycles = column("u1_V").len();
    assert!(cycles >= 500, "{cycles} cycles");
    for (signal, col) in [
        ("Cmd_Voltage1", "u1_V"),
        ("Cmd_Voltage2", "u2_V"),
        ("Fb_Counts1", "counts1"),
        ("Fb_Counts2", "counts2"),
    ] {
        let decoded = &signals[signal];
        let want = column(col);
        assert_eq!(&decoded[..cycles], &want[..], "{signal} against {col}");
        if signal.starts_with("Cmd") {
            assert_eq!(&decoded[cycles..], &[0.0], "{signal} after the last cycle");
        } else {
            assert_eq!(decoded.len(), cycles, "{signal}");
        }
    }
    assert!(
        signals["Cmd_Voltage1"].iter().any(|v| v.abs() > 1.0),
        "the run drove its motors"
    );
}

#[test]
fn an_mdf4_log_written_by_python_can_converts_to_the_same_frames_and_a_cut_one_reads_in_part() {
    let dir = tempfile::tempdir().unwrap();
    assert!(python_with(&["can", "asammdf"]));
    // python-can's MF4Writer through asammdf: three channel groups (data, error and remote
    // frames), deflated after transposition (its default) and stored, frames the test makes:
    // two buses, both directions, 0 to 8 bytes, an error frame, every 250 µs.
    let script = format!(
        r#"{UTC}import sys, can
t0 = 1766589255.123
with can.MF4Writer(sys.argv[1], compression_level=int(sys.argv[2])) as w:
    for k in range(3000):
        t = t0 + k * 0.00025
        if k == 150:
            w.on_message_received(can.Message(timestamp=t, is_error_frame=True, channel=1))
            continue
        w.on_message_received(can.Message(timestamp=t, arbitration_id=(k * 37) % 0x800,
            is_extended_id=False, data=bytes((k + i) % 256 for i in range(k % 9)),
            is_rx=(k % 3 != 0), channel=k % 2 + 1))
"#
    );
    let t0_us: u64 = 1_766_589_255_123_000;
    let check = |frames: &[(u64, bool, u32, Vec<u8>, String)], what: &str| {
        for (k, (t, tx, id, data, iface)) in (0..3000u64).filter(|k| *k != 150).zip(frames) {
            // python-can's floats: the start and the offsets from it, each a double.
            assert!(
                t.abs_diff(t0_us + k * 250) <= 1,
                "{what}: frame {k}: {t} µs"
            );
            assert_eq!(*tx, k % 3 == 0, "{what}: frame {k}'s direction");
            assert_eq!(u64::from(*id), (k * 37) % 0x800, "{what}: frame {k}'s ID");
            let want: Vec<u8> = (0..k % 9).map(|i| ((k + i) % 256) as u8).collect();
            assert_eq!(data, &want, "{what}: frame {k}'s data");
            assert_eq!(
                iface,
                &format!("can{}", k % 2 + 1),
                "{what}: frame {k}'s bus"
            );
        }
    };
    for compression in ["2", "0"] {
        let theirs = dir.path().join(format!("theirs{compression}.mf4"));
        python(&script, &[theirs.to_str().unwrap(), compression]);
        let mcap = dir.path().join(format!("theirs{compression}.mcap"));
        hil_ok(&[
            "convert",
            theirs.to_str().unwrap(),
            "-o",
            mcap.to_str().unwrap(),
        ]);
        let frames = mcap_frames(&mcap);
        assert_eq!(frames.len(), 2999, "compression {compression}");
        check(&frames, &format!("compression {compression}"));
        let errors = read_log(&mcap)
            .unwrap()
            .decode::<BusErrorRecord>(bus::log::ERRORS_TOPIC)
            .unwrap();
        assert_eq!(errors.len(), 1);
        assert!((errors[0].1.timestamp_ns / 1000).abs_diff(t0_us + 150 * 250) <= 1);
    }

    // This harness's MDF4 has its blocks first and its records after them, so a file cut
    // short (a writer that died) reads up to its last whole record, with a note; damage is one
    // line naming the byte, exit 2, no log left.
    let ours = dir.path().join("ours.mf4");
    let golden_log = golden("case2-smc");
    hil_ok(&[
        "export",
        golden_log.to_str().unwrap(),
        "--mf4",
        ours.to_str().unwrap(),
    ]);
    let whole = mcap_frames(&golden_log);
    let bytes = std::fs::read(&ours).unwrap();
    let cut = dir.path().join("cut.mf4");
    std::fs::write(&cut, &bytes[..bytes.len() - 1000]).unwrap();
    let cut_mcap = dir.path().join("cut.mcap");
    let out = hil(&[
        "convert",
        cut.to_str().unwrap(),
        "-o",
        cut_mcap.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("ends inside a record"), "{err}");
    let partial = mcap_frames(&cut_mcap);
    // 26 bytes a record (its ID, then 25): 1000 bytes are 38 or 39 of them, with the cut one.
    let lost = whole.len() - partial.len();
    assert!((38..=39).contains(&lost), "{lost} frames lost");
    assert_eq!(
        partial[..],
        whole[..partial.len()],
        "the frames before the cut"
    );
    let mut bad = bytes.clone();
    // The header's link to its first data group, at byte 64 + 24, into the middle of a block.
    bad[88..96].copy_from_slice(&1000u64.to_le_bytes());
    let bad_path = dir.path().join("bad.mf4");
    std::fs::write(&bad_path, &bad).unwrap();
    let bad_mcap = dir.path().join("bad.mcap");
    let out = hil(&[
        "convert",
        bad_path.to_str().unwrap(),
        "-o",
        bad_mcap.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("MDF at byte 1000"), "{stderr}");
    assert!(!bad_mcap.exists(), "no partial log left");
}

/// `hil play` of another tool's log puts its frames on the bus in its order: the exports of a
/// golden log as ASC, BLF and MDF 4, each heard back on a bus of its own.
#[test]
fn hil_play_of_an_asc_blf_or_mdf4_export_sends_the_logs_frames_in_order() {
    use bus::{BusEvent, BusSpec};
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let log = golden("case2-smc");
    let files = ["run.asc", "run.blf", "run.mf4"].map(|f| dir.path().join(f));
    hil_ok(&[
        "export",
        log.to_str().unwrap(),
        "--asc",
        files[0].to_str().unwrap(),
        "--blf",
        files[1].to_str().unwrap(),
        "--mf4",
        files[2].to_str().unwrap(),
    ]);
    let want: Vec<(u32, Vec<u8>)> = mcap_frames(&log)
        .into_iter()
        .map(|(_, _, id, data, _)| (id, data))
        .collect();
    for file in &files {
        let spec = test_bus("play-foreign");
        let mut heard = BusSpec::parse(&spec).unwrap().open(&[]).unwrap();
        let player = std::process::Command::new(binary("hil"))
            .args([
                "play",
                file.to_str().unwrap(),
                "--bus",
                &spec,
                "--speed",
                "20",
            ])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn_owned()
            .unwrap();
        let mut got = Vec::new();
        // Until a second of silence after the first frame (10 s for the first).
        let mut wait = Duration::from_secs(10);
        while let Some(event) = heard.recv(Some(wait)).unwrap() {
            if let BusEvent::Frame(f) = event {
                wait = Duration::from_secs(1);
                got.push((u32::from(f.frame.id()), f.frame.data().to_vec()));
            }
        }
        let out = player.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            file.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        assert_same_frames(&format!("hil play {}", file.display()), &got, &want);
    }
}
