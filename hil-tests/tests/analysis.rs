//! The log tools on the committed golden logs (regenerate with golden/regenerate.sh): report,
//! compare, export, resim and play, checked against independent readers where there are some.

use bus::log::{read_log, CanFrameRecord, EventRecord, LogWriter, Topic};
use bus::{BusEvent, BusSpec};
use controller::record::CycleRecord;
use hil_tests::*;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden")
        .join(format!("{name}.mcap"))
}

fn stdout(args: &[&str]) -> String {
    String::from_utf8(hil_ok(args).stdout).unwrap()
}

#[test]
fn report_json_has_the_documented_fields_and_agrees_with_the_official_reader() {
    let path = golden("case2-hsf-smc");
    let json: serde_json::Value =
        serde_json::from_str(&stdout(&["report", path.to_str().unwrap(), "--json"])).unwrap();
    for j in json["joints"].as_array().unwrap() {
        for k in [
            "rms_rad",
            "max_rad",
            "convergence_s",
            "tv_u_per_s",
            "hf_u_rms_v",
            "s_zero_crossings_per_s",
            "saturation_duty",
        ] {
            assert!(j.get(k).is_some(), "joints[].{k} missing");
        }
    }
    assert_eq!(json["joints"].as_array().unwrap().len(), 2);
    for k in ["rms_mm", "max_mm"] {
        assert!(json["task"][k].is_number(), "task.{k}");
    }
    for k in ["period_jitter_us", "latency_us"] {
        for p in ["p50", "p99", "max"] {
            assert!(json["timing"][k][p].is_number(), "timing.{k}.{p}");
        }
    }
    assert_eq!(json["frames"]["sent.SYNC"], 500);
    if python_with(&["mcap", "mcap_protobuf"]) {
        // RMS and max of e per joint, straight from the log with the official MCAP reader.
        let script = r#"
import sys, math
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
es = [[], []]
with open(sys.argv[1], "rb") as f:
    for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/controller/cycle"]):
        es[0].append(m.e[0]); es[1].append(m.e[1])
for e in es:
    print(repr(math.sqrt(sum(v * v for v in e) / len(e))), repr(max(abs(v) for v in e)))
"#;
        let out = python(script, &[path.to_str().unwrap()]);
        for (j, line) in out.lines().enumerate() {
            let v: Vec<f64> = line
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            let rms = json["joints"][j]["rms_rad"].as_f64().unwrap();
            let max = json["joints"][j]["max_rad"].as_f64().unwrap();
            assert!(
                (rms - v[0]).abs() <= 1e-12 * v[0].max(1e-12),
                "joint {}: {rms} vs {}",
                j + 1,
                v[0]
            );
            assert_eq!(max, v[1], "joint {}", j + 1);
        }
    }
}

#[test]
fn compare_lays_the_runs_out_like_table_3() {
    let a = golden("case2-hsf-smc");
    let b = golden("case2-smc");
    let table = stdout(&["compare", a.to_str().unwrap(), b.to_str().unwrap()]);
    let header = table.lines().next().unwrap();
    assert!(
        header.contains("HSF-SMC") && header.contains("SMC"),
        "{table}"
    );
    assert!(table.lines().any(|l| l.trim() == "case2"), "{table}");
    let rms = |p: &Path| {
        let j: serde_json::Value =
            serde_json::from_str(&stdout(&["report", p.to_str().unwrap(), "--json"])).unwrap();
        j["joints"][1]["rms_rad"].as_f64().unwrap()
    };
    let row = table
        .lines()
        .find(|l| l.contains("RMS e, joint 2"))
        .unwrap();
    assert!(
        row.contains(&format!("{:.5}", rms(&a))) && row.contains(&format!("{:.5}", rms(&b))),
        "{row}"
    );
    for r in ["convergence, joint 2", "TV(u) per s", "S zero crossings"] {
        assert!(table.contains(r), "{r} row missing");
    }
}

#[test]
fn csv_export_has_the_documented_columns_one_row_per_cycle() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("c.csv");
    stdout(&[
        "export",
        golden("case2-smc").to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&csv).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    // README "Logs and tools": the columns, with units in their names.
    for col in [
        "cycle",
        "t_s",
        "theta_d1_rad",
        "theta_hat2_rad",
        "omega_hat1_rad_s",
        "e1_rad",
        "e2_rad",
        "s1_rad_s",
        "u1_V",
        "u2_V",
        "x_desired_m",
        "y_measured_m",
        "counts1",
        "sync_to_command_us",
    ] {
        assert!(header.contains(&col), "column {col} missing");
    }
    let rows: Vec<Vec<&str>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 500);
    assert!(rows.iter().all(|r| r.len() == header.len()));
    let log = read_log(&golden("case2-smc")).unwrap();
    let records = cycles(&log);
    let e2 = header.iter().position(|c| *c == "e2_rad").unwrap();
    for (r, rec) in rows.iter().zip(&records) {
        assert_eq!(
            r[e2].parse::<f64>().unwrap(),
            rec.e[1],
            "exact values, not rounded ones"
        );
    }
}

fn log_frames(path: &Path) -> Vec<(u32, Vec<u8>)> {
    let log = read_log(path).unwrap();
    let mut all: Vec<(u64, u32, Vec<u8>)> = vec![];
    for t in log.topics_of(Topic::Frames) {
        all.extend(
            log.decode::<CanFrameRecord>(&t)
                .unwrap()
                .into_iter()
                .map(|(at, f)| (at, f.id, f.data)),
        );
    }
    all.sort_by_key(|f| f.0);
    all.into_iter().map(|(_, id, d)| (id, d)).collect()
}

#[test]
fn candump_export_reimports_the_same_frames() {
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("c.log");
    stdout(&[
        "export",
        golden("case2-hsf-smc").to_str().unwrap(),
        "--candump",
        dump.to_str().unwrap(),
    ]);
    let expected = log_frames(&golden("case2-hsf-smc"));
    assert!(expected.len() > 1500);
    // candump -L: one line per frame.
    let text = std::fs::read_to_string(&dump).unwrap();
    assert_eq!(text.lines().count(), expected.len());
    if python_with(&["can"]) {
        // python-can's reader of candump -L logs.
        let script = r#"
import sys, can
for m in can.CanutilsLogReader(sys.argv[1]):
    print("%03X %s %.6f" % (m.arbitration_id, m.data.hex().upper(), m.timestamp))
"#;
        let out = python(script, &[dump.to_str().unwrap()]);
        let got: Vec<(u32, Vec<u8>)> = out
            .lines()
            .map(|l| {
                let mut p = l.split_whitespace();
                let id = u32::from_str_radix(p.next().unwrap(), 16).unwrap();
                let hex = p.next().unwrap_or("");
                let data = (0..hex.len() / 2)
                    .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap())
                    .collect();
                (id, data)
            })
            .collect();
        assert_same_frames(
            "python-can's reading of the candump export",
            &got,
            &expected,
        );
    }
}

/// Frames heard on `bus` while `hil play FILE` runs, until a second of silence.
fn play_and_record(file: &Path, extra: &[&str]) -> (Vec<(u32, Vec<u8>)>, String) {
    let spec = test_bus("play");
    let mut rec = BusSpec::parse(&spec).unwrap().open(&[]).unwrap();
    let mut args = vec![
        "play".to_owned(),
        file.to_str().unwrap().to_owned(),
        "--bus".into(),
        spec.clone(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let child = std::process::Command::new(binary("hil"))
        .args(&args)
        .stdout(std::process::Stdio::piped())
        .spawn_owned()
        .unwrap();
    let mut got = vec![];
    let mut started = false;
    loop {
        let timeout = if started {
            Duration::from_secs(1)
        } else {
            Duration::from_secs(10)
        };
        match rec.recv(Some(timeout)).unwrap() {
            Some(BusEvent::Frame(f)) => {
                started = true;
                got.push((u32::from(f.frame.id()), f.frame.data().to_vec()));
            }
            Some(BusEvent::Error(_)) => {}
            None => break,
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    (got, String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn play_puts_the_same_frames_back_in_the_same_order() {
    let path = golden("case2-smc");
    let (got, report) = play_and_record(&path, &[]);
    println!("{report}");
    assert!(
        report.contains("timing error against the log p50"),
        "{report}"
    );
    assert_same_frames("played and recorded", &got, &log_frames(&path));
    // A subset, from the candump export (the project's own candump reader).
    let dir = tempfile::tempdir().unwrap();
    let dump = dir.path().join("c.log");
    stdout(&[
        "export",
        path.to_str().unwrap(),
        "--candump",
        dump.to_str().unwrap(),
    ]);
    let (only, _) = play_and_record(&dump, &["--only", "080,180"]);
    let want: Vec<(u32, Vec<u8>)> = log_frames(&path)
        .into_iter()
        .filter(|(id, _)| *id == 0x80 || *id == 0x180)
        .collect();
    assert_same_frames("the SYNC and FEEDBACK subset from candump", &only, &want);
}

/// A copy of a controller log with the command of `cycle` changed to `mv` on both axes (none
/// when `cycle` is past the end), its chunks closed every `flush_every` messages, written with
/// this harness's writer: the CAN channels of an older log land on today's `/can` (the
/// interface in the channel's metadata).
fn altered_copy(src: &Path, dst: &Path, cycle: u64, mv: i16, flush_every: usize) {
    let log = read_log(src).unwrap();
    let mut w = LogWriter::create_manual(dst, "controller", log.info("config").unwrap()).unwrap();
    let mut syncs = 0u64;
    let mut done = false;
    let mut msgs: Vec<_> = log.messages.clone();
    msgs.sort_by_key(|m| m.log_time_ns);
    for (i, m) in msgs.into_iter().enumerate() {
        if i % flush_every == flush_every - 1 {
            w.flush().unwrap();
        }
        let channel = &log.summary.channels[&m.channel];
        let topic = channel.topic.clone();
        use prost::Message as _;
        if channel.kind() == Topic::Frames {
            let mut f = CanFrameRecord::decode(m.data.as_slice()).unwrap();
            if f.transmitted && f.id == 0x80 {
                syncs += 1;
            }
            if f.transmitted && f.id == 0x100 && Some(syncs) == cycle.checked_add(1) && !done {
                let frame = protocol::CanFrame::new(0x100, &f.data).unwrap();
                let d = protocol::decode(&frame).unwrap();
                let protocol::Message::Command(mut c) = d.message else {
                    unreachable!()
                };
                c.millivolts = [mv, mv];
                f.data = protocol::encode(&protocol::Message::Command(c), d.alive)
                    .data()
                    .to_vec();
                done = true;
            }
            let ch = w.frames_channel(channel.interface().unwrap()).unwrap();
            w.write(ch, m.log_time_ns, &f).unwrap();
        } else if topic == controller::record::RECORD_TOPIC {
            let ch = w.channel::<CycleRecord>(&topic).unwrap();
            w.write(
                ch,
                m.log_time_ns,
                &CycleRecord::decode(m.data.as_slice()).unwrap(),
            )
            .unwrap();
        } else if topic == bus::log::EVENTS_TOPIC {
            let ch = w.channel::<EventRecord>(&topic).unwrap();
            w.write(
                ch,
                m.log_time_ns,
                &EventRecord::decode(m.data.as_slice()).unwrap(),
            )
            .unwrap();
        }
    }
    // The records written after the messages (the run's summary), as they were.
    for (name, entries) in &log.summary.metadata {
        if name != "pantograph" {
            w.metadata(name, entries.clone()).unwrap();
        }
    }
    w.finish().unwrap();
    assert_eq!(done, cycle < syncs);
}

#[test]
fn resim_reproduces_a_lockstep_log_and_names_an_altered_cycle() {
    let out = stdout(&["resim", golden("case2-hsf-smc").to_str().unwrap()]);
    assert!(out.contains("500 cycles, every command identical"), "{out}");
    let dir = tempfile::tempdir().unwrap();
    let altered = dir.path().join("altered.mcap");
    altered_copy(&golden("case2-hsf-smc"), &altered, 321, 1234, usize::MAX);
    let res = hil(&["resim", altered.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&res.stdout);
    assert_eq!(res.status.code(), Some(1), "{text}");
    assert!(
        text.contains("diverge first at cycle 321") && text.contains("logged [1234, 1234]"),
        "{text}"
    );
}

#[test]
fn a_log_with_the_older_topic_names_reads_as_its_copy_on_the_fixed_topics() {
    let old = golden("case2-hsf-smc");
    let old_log = read_log(&old).unwrap();
    // The golden logs predate the fixed topics (CAN topics named after the bus instance) and
    // stay so: every test above reads the older format.
    let old_frames = old_log.topics_of(Topic::Frames);
    assert_eq!(old_frames.len(), 1);
    let iface = old_frames[0].strip_prefix("/can/").unwrap();
    assert!(iface.starts_with("local-golden-"), "{iface}");
    let dir = tempfile::tempdir().unwrap();
    let new = dir.path().join("fixed-topics.mcap");
    altered_copy(&old, &new, u64::MAX, 0, usize::MAX);
    let new_log = read_log(&new).unwrap();
    assert_eq!(new_log.topics(), ["/can", "/controller/cycle", "/events"]);
    let can = new_log
        .summary
        .channels
        .values()
        .find(|c| c.topic == "/can")
        .unwrap();
    assert_eq!(can.interface(), Some(iface), "the bus instance is kept");
    // Every tool gives the same answer on both.
    let out = |log: &Path, tool: &[&str]| {
        let name = log.to_str().unwrap();
        let mut args = vec![tool[0], name];
        args.extend(&tool[1..]);
        stdout(&args).replace(name, "LOG")
    };
    for tool in [vec!["report", "--json"], vec!["report"], vec!["resim"]] {
        assert_eq!(out(&old, &tool), out(&new, &tool), "hil {tool:?}");
    }
    for export in ["--csv", "--candump"] {
        let file = |log: &Path| {
            let to = dir.path().join("export");
            out(log, &["export", export, to.to_str().unwrap()]);
            std::fs::read_to_string(&to).unwrap()
        };
        let (a, b) = (file(&old), file(&new));
        assert!(a.lines().count() >= 500, "{export}");
        assert_eq!(a, b, "hil export {export}");
    }
}

#[test]
fn golden_logs_from_before_newer_settings_still_report_and_resimulate() {
    for name in ["case2-hsf-smc", "case2-smc"] {
        let path = golden(name);
        let log = read_log(&path).unwrap();
        let stored: serde_json::Value =
            serde_json::from_str(log.summary.info("config").unwrap()).unwrap();
        // Written before the error angle was a setting: the field is absent, and the run used
        // the estimator's angle, which a measured-angle replay would not reproduce.
        assert!(stored.get("error_angle").is_none(), "{name}: {stored}");
        let cfg = controller::ControllerConfig::from_logged_json(&stored.to_string()).unwrap();
        assert_eq!(cfg.error_angle, controller::config::ErrorAngle::Estimated);
        let out = stdout(&["resim", path.to_str().unwrap()]);
        assert!(out.contains("every command identical"), "{name}: {out}");
        let report = stdout(&["report", path.to_str().unwrap(), "--json"]);
        assert!(report.contains("\"joints\""), "{name}: {report}");
    }
}

#[test]
fn bad_logs_get_one_clear_line_and_a_truncated_one_is_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let not_mcap = dir.path().join("notes.mcap");
    std::fs::write(&not_mcap, "not a log at all").unwrap();
    for tool in [
        vec!["report"],
        vec!["resim"],
        vec!["export", "--candump", "/dev/null"],
    ] {
        let mut args = vec![tool[0], not_mcap.to_str().unwrap()];
        args.extend(&tool[1..]);
        let out = hil(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{tool:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains("notes.mcap is not an MCAP file"), "{err}");
    }
    // A controller log of many chunks cut in the middle of its data, as a killed writer
    // leaves it.
    let chunked = dir.path().join("chunked.mcap");
    altered_copy(&golden("case2-smc"), &chunked, u64::MAX, 0, 200);
    let bytes = std::fs::read(&chunked).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = hil(&["report", cut.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("has no footer") && err.contains("recovered"),
        "{err}"
    );
    let report = String::from_utf8_lossy(&out.stdout);
    let cycles: u64 = report
        .split(", ")
        .find_map(|p| p.strip_suffix(" cycles"))
        .and_then(|n| n.split(' ').next_back()?.parse().ok())
        .unwrap();
    println!("cut at 2/3 of the file: {cycles} of 500 cycles recovered");
    assert!(cycles > 100 && cycles < 500, "{report}");

    // Cut before anything but the header: one line saying there is nothing to recover.
    let stub = dir.path().join("stub.mcap");
    std::fs::write(&stub, &bytes[..40]).unwrap();
    let out = hil(&["report", stub.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("stub.mcap ends before the harness's metadata"),
        "{err}"
    );
}

#[test]
fn plot_draws_the_four_figures_as_png_and_svg_with_a_legend_per_law() {
    let dir = tempfile::tempdir().unwrap();
    let out = stdout(&[
        "plot",
        golden("case2-hsf-smc").to_str().unwrap(),
        golden("case2-smc").to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
        "--zoom",
        "0.1:0.4",
    ]);
    let files: Vec<&str> = out.lines().collect();
    assert_eq!(files.len(), 8, "{out}");
    for name in [
        "tracking",
        "joint_errors",
        "control_inputs",
        "sliding_surfaces",
    ] {
        let png = std::fs::read(dir.path().join(format!("{name}_zoom_0.1-0.4.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{name}: not a PNG");
        // IHDR: width and height, big-endian, right after the signature and chunk header.
        let (w, h) = (
            u32::from_be_bytes(png[16..20].try_into().unwrap()),
            u32::from_be_bytes(png[20..24].try_into().unwrap()),
        );
        assert_eq!((w, h), (1200, 900));
        let svg =
            std::fs::read_to_string(dir.path().join(format!("{name}_zoom_0.1-0.4.svg"))).unwrap();
        assert!(
            svg.contains("HSF-SMC (case2)") && svg.contains("SMC (case2)") && svg.contains("t [s]"),
            "{name}: legend or axis missing"
        );
    }
    let bad = hil(&[
        "plot",
        golden("case2-smc").to_str().unwrap(),
        "-o",
        dir.path().to_str().unwrap(),
        "--zoom",
        "3:1",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("T0 < T1"));
}
