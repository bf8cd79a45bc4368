//! MCAP files of a run (`diagnose --mcap`, `export --mcap`), read back with the `mcap` crate
//! and, where it is installed, with Python's `mcap` package through deploy/mcap_plot.py.

mod common;

use common::Env;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const OBSERVERS: [&str; 4] = [
    "/tms/observer/1",
    "/tms/observer/2",
    "/tms/observer/3",
    "/tms/observer/4",
];
const TOPICS: [&str; 7] = [
    "/tms/samples",
    "/tms/observer/1",
    "/tms/observer/2",
    "/tms/observer/3",
    "/tms/observer/4",
    "/tms/alarms",
    "/tms/health",
];

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The reference scenario with a coolant leak from 4 s: 20 s at 500 Hz, 10 000 samples.
fn leak_csv(env: &Env, dir: &Path) -> PathBuf {
    let f = dir.join("leak.csv");
    env.ok(&["simulate", "--fault", "4", "--seed", "7", "--out", s(&f)]);
    f
}

/// A file's summary (message counts per topic, time range) and its messages per topic,
/// decoded, in file order.
struct Read {
    summary: mcap::Summary,
    counts: BTreeMap<String, u64>,
    messages: BTreeMap<String, Vec<(u64, Value)>>,
}

fn read(path: &Path) -> Read {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes)
        .expect("summary parses")
        .expect("the file has a summary");
    let stats = summary.stats.clone().expect("statistics record");
    let counts = summary
        .channels
        .iter()
        .map(|(id, c)| {
            (
                c.topic.clone(),
                stats.channel_message_counts.get(id).copied().unwrap_or(0),
            )
        })
        .collect();
    let mut messages: BTreeMap<String, Vec<(u64, Value)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: Value = serde_json::from_slice(&m.data).expect("message is JSON");
        messages
            .entry(m.channel.topic.clone())
            .or_default()
            .push((m.log_time, v));
    }
    Read {
        summary,
        counts,
        messages,
    }
}

fn events(stdout: &str) -> Vec<Value> {
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn diagnose_mcap_holds_every_statistic_and_the_events_diagnose_prints() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let csv = leak_csv(&env, dir.path());
    let plain = env.ok(&["diagnose", s(&csv), "--json"]);
    let out = dir.path().join("leak.mcap");
    let started = std::time::Instant::now();
    let with = env.ok(&["diagnose", s(&csv), "--json", "--mcap", s(&out)]);
    eprintln!(
        "diagnose --mcap of 20 s: {:.2} s, {} bytes",
        started.elapsed().as_secs_f64(),
        std::fs::metadata(&out).unwrap().len()
    );
    // The file changes nothing diagnose prints.
    assert_eq!(plain, with);
    let printed = events(&with);
    assert!(
        printed
            .iter()
            .any(|e| e["event"] == "raise" && e["fault"] == 4),
        "{printed:?}"
    );

    let r = read(&out);
    // Every channel declared, with its JSON schema, whether it has messages or not.
    let topics: Vec<&str> = r.counts.keys().map(String::as_str).collect();
    let mut want = TOPICS.to_vec();
    want.sort_unstable();
    assert_eq!(topics, want);
    for c in r.summary.channels.values() {
        assert_eq!(c.message_encoding, "json", "{}", c.topic);
        let schema = c.schema.as_ref().expect("a schema");
        assert_eq!(schema.encoding, "jsonschema");
        let s: Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(s["type"], "object");
    }
    // One message per sample per channel, one per event; no health source offline.
    assert_eq!(r.counts["/tms/samples"], 10_000);
    for o in OBSERVERS {
        assert_eq!(r.counts[o], 10_000, "{o}");
    }
    assert_eq!(r.counts["/tms/alarms"], printed.len() as u64);
    assert_eq!(r.counts["/tms/health"], 0);
    // Time range: the feed's times, 0 to 19.998 s, in ns.
    let stats = r.summary.stats.as_ref().unwrap();
    assert_eq!(stats.message_start_time, 0);
    assert_eq!(stats.message_end_time, 19_998_000_000);
    // Compressed chunks with an index.
    assert!(!r.summary.chunk_indexes.is_empty());
    assert!(r
        .summary
        .chunk_indexes
        .iter()
        .all(|c| c.compression == "lz4" && c.compressed_size < c.uncompressed_size));

    // The events in the file are the ones printed, each at its sample's log time.
    let alarms = &r.messages["/tms/alarms"];
    let in_file: Vec<&Value> = alarms.iter().map(|(_, v)| v).collect();
    assert_eq!(in_file, printed.iter().collect::<Vec<_>>());
    for (t, e) in alarms {
        assert_eq!(*t, (e["t"].as_f64().unwrap() * 1e9).round() as u64);
    }
    // The statistics in the file are those the events were decided on.
    let by_k = |topic: &str| -> BTreeMap<u64, Value> {
        r.messages[topic]
            .iter()
            .map(|(_, v)| (v["k"].as_u64().unwrap(), v.clone()))
            .collect()
    };
    let observers: Vec<_> = OBSERVERS.iter().map(|o| by_k(o)).collect();
    for e in &printed {
        let k = e["k"].as_u64().unwrap();
        for j in 0..4 {
            let o = &observers[j][&k];
            assert_eq!(o["statistic"], e["m"][j], "observer {} at k = {k}", j + 1);
            assert_eq!(o["threshold"], e["threshold"][j]);
        }
        for raised in e["raised"].as_array().unwrap() {
            let o = &observers[raised.as_u64().unwrap() as usize - 1][&k];
            assert!(o["ratio"].as_f64().unwrap() > 1.0, "{o}");
        }
    }
    // Not armed during the 4 s baseline: no threshold yet; armed after it.
    let o4 = &observers[3];
    assert!(o4[&100]["threshold"].is_null() && o4[&100]["armed"] == false);
    assert!(o4[&5_000]["threshold"].as_f64().unwrap() > 0.0 && o4[&5_000]["armed"] == true);
    // The estimate event's size is the observer's latest estimate at that sample.
    let est = printed.iter().find(|e| e["event"] == "estimate").unwrap();
    let k = est["k"].as_u64().unwrap();
    assert_eq!(o4[&k]["estimate"], est["magnitude"][3]);

    // The samples are the CSV's rows.
    let text = std::fs::read_to_string(&csv).unwrap();
    let row: Vec<f64> = text
        .lines()
        .nth(101)
        .unwrap()
        .split(',')
        .map(|c| c.parse().unwrap())
        .collect();
    let sample = &by_k("/tms/samples")[&100];
    let fields = [
        "t_s",
        "T_fc_K",
        "T_h_out_K",
        "T_c_out_K",
        "w_pump_rad_s",
        "I_pump_A",
        "w_fan_rad_s",
        "u_pump",
        "u_fan",
    ];
    for (f, v) in fields.iter().zip(&row) {
        assert_eq!(sample[f].as_f64().unwrap(), *v, "{f}");
    }

    python_reads(&out, printed.len());
}

/// Python's `mcap` package reads the file, through the deploy example in summary mode.
fn python_reads(file: &Path, events: usize) {
    let have = std::process::Command::new("python3")
        .args(["-c", "import mcap"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        eprintln!("NOTE: python3 with the `mcap` package not found (pip install mcap): Python read-back skipped");
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/mcap_plot.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(file)
        .arg("--summary")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{text}");
    for o in OBSERVERS {
        assert!(
            text.contains(&format!(
                "{o}: 10000 messages, t 0.000..19.998 s, threshold"
            )),
            "{text}"
        );
    }
    assert!(text.contains(&format!("/tms/alarms: {events} messages")));
    // The leak's observer goes above its threshold; observer 1 (pump clog) stays below.
    let line = |o: &str| text.lines().find(|l| l.starts_with(o)).unwrap().to_string();
    assert!(line(OBSERVERS[3]).contains("above from t = 4."), "{text}");
    assert!(line(OBSERVERS[0]).contains("never above"), "{text}");
}

#[test]
fn export_mcap_of_a_capture_and_of_its_csv_hold_the_same_samples() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("short.csv");
    env.ok(&[
        "simulate",
        "--fault",
        "0",
        "--duration",
        "1",
        "--seed",
        "3",
        "--out",
        s(&f),
    ]);
    // A capture file of the same samples, as `launcher record` writes one.
    let rows: Vec<_> = sensor_csv::open_recording(&f)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let cap = dir.path().join("short.cap");
    let mut w = sensor_csv::capture::CaptureWriter::new(
        std::fs::File::create(&cap).unwrap(),
        &sensor_csv::capture::CaptureHeader::new(2e-3, "test", "", 0),
    )
    .unwrap();
    for m in &rows {
        w.write(&sensor_csv::capture::CaptureRecord {
            seq: m.k as u64,
            t_s: m.t_s,
            y: std::array::from_fn(|i| m.y[i]),
            u: std::array::from_fn(|i| m.u[i]),
            valid: u32::MAX,
        })
        .unwrap();
    }
    w.finish().unwrap();

    let (from_cap, from_csv) = (dir.path().join("cap.mcap"), dir.path().join("csv.mcap"));
    env.ok(&["export", s(&cap), "--mcap", s(&from_cap)]);
    env.ok(&["export", s(&f), "--mcap", s(&from_csv)]);
    let (a, b) = (read(&from_cap), read(&from_csv));
    assert_eq!(a.counts["/tms/samples"], 500);
    assert_eq!(a.counts["/tms/alarms"], 0);
    assert_eq!(a.counts.len(), 7);
    let stats = a.summary.stats.as_ref().unwrap();
    assert_eq!(
        (stats.message_start_time, stats.message_end_time),
        (0, 998_000_000)
    );
    assert_eq!(a.messages, b.messages);
    // Each message is its row.
    let (t, last) = &a.messages["/tms/samples"][499];
    assert_eq!((*t, last["k"].as_u64()), (998_000_000, Some(499)));
    assert_eq!(last["T_fc_K"].as_f64(), Some(rows[499].y[0]));
}

#[test]
fn an_mcap_file_that_cannot_be_created_is_named() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("short.csv");
    env.ok(&["simulate", "--duration", "1", "--out", s(&f)]);
    let bad = dir.path().join("no-such-dir").join("x.mcap");
    for args in [
        vec!["diagnose", s(&f), "--mcap", s(&bad)],
        vec!["export", s(&f), "--mcap", s(&bad)],
    ] {
        let out = env.output(&args);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("no-such-dir/x.mcap"), "{args:?}: {err}");
    }
    // --csv and --mcap together is a usage error.
    let out = env.output(&["export", s(&f), "--csv", "--mcap", s(&bad)]);
    assert_eq!(out.status.code(), Some(2));
}

/// `record --mcap` of a running pipeline and `diagnose --mcap` of the same feed, simulated
/// offline: the samples the recorder saw and the alarm events are the same, so the two
/// files lie over each other in a viewer.
#[test]
fn record_mcap_of_a_running_pipeline_lies_over_diagnose_mcap_of_the_same_feed() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let name = common::unique_name("mcaprec");
    let scenario = ["--fault", "4", "--seed", "7", "--duration", "8"];
    let mut start = vec!["start", "--detach", "--name", &name];
    start.extend_from_slice(&scenario);
    env.ok(&start);
    let live = dir.path().join("live.mcap");
    // Attaches a moment after the start and ends with the stream (8 s of feed time).
    env.ok(&[
        "record",
        "--name",
        &name,
        "--mcap",
        s(&live),
        "--timeout",
        "30",
    ]);
    let csv = dir.path().join("same.csv");
    let mut sim = vec!["simulate", "--out", s(&csv)];
    sim.extend_from_slice(&scenario);
    env.ok(&sim);
    let offline = dir.path().join("offline.mcap");
    env.ok(&["diagnose", s(&csv), "--mcap", s(&offline)]);

    let (l, o) = (read(&live), read(&offline));
    let samples = &l.messages["/tms/samples"];
    let first = samples[0].1["k"].as_u64().unwrap();
    // From where it attached to the end, none lost.
    assert!(first < 1_000, "attached at k = {first}");
    assert_eq!(samples.len() as u64, 4_000 - first);
    let off = &o.messages["/tms/samples"];
    for (i, (t, v)) in samples.iter().enumerate() {
        assert_eq!(
            (t, v),
            (&off[first as usize + i].0, &off[first as usize + i].1)
        );
    }
    assert_eq!(l.counts["/tms/alarms"], o.counts["/tms/alarms"]);
    assert_eq!(l.messages["/tms/alarms"], o.messages["/tms/alarms"]);
    assert!(l.messages["/tms/alarms"]
        .iter()
        .any(|(_, e)| e["event"] == "raise" && e["fault"] == 4));
    // The live file has the health events, and the statistics from the view tap (at most
    // 50 frames a second of wall time: 8 s in real time), equal to the offline run's at
    // the same samples.
    assert!(l.counts["/tms/health"] >= 1, "{:?}", l.counts);
    for topic in OBSERVERS {
        let (live, off) = (&l.messages[topic], &o.messages[topic]);
        assert!(
            (100..=8 * 50 + 10).contains(&live.len()),
            "{topic}: {} frames",
            live.len()
        );
        for (t, v) in live {
            let k = v["k"].as_u64().unwrap() as usize;
            assert_eq!((t, v), (&off[k].0, &off[k].1), "{topic} at k = {k}");
        }
    }
}
