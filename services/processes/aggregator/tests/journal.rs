//! The event journal on disk: rotation under a burst loses nothing, and neither does a
//! SIGKILL in the middle of rotations (a child process writes, the test kills it).

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tms_aggregator::JournalWriter;
use tms_alarms::journal::{reading_order, ACTIVE};
use tms_alarms::{RotationPolicy, RunId};
use tms_bus_schema::{alarm_kind, AlarmMsg};
use tms_records::journal::{entry, parse};

/// The line of event `seq`, as the aggregator makes it.
fn line(seq: u64, wall_ns: i128) -> String {
    let m = AlarmMsg {
        event_seq: seq,
        k: seq * 10,
        t_s: seq as f64 * 0.02,
        kind: if seq.is_multiple_of(2) {
            alarm_kind::RAISE
        } else {
            alarm_kind::CLEAR
        },
        fault: 4,
        observers: if seq.is_multiple_of(2) { 0b1000 } else { 0 },
        changed: 0b1000,
        live: 0xf,
        threshold: [1.0; 4],
        t_wall_ns: wall_ns as u64,
        run: RunId::v7(1, [3; 10]).0,
        alarm_state: [1; 4],
        ..AlarmMsg::default()
    };
    entry(&m, "burst").unwrap().to_line()
}

/// Every event_seq in the journal of `dir`, oldest file first; and whether the active
/// file ended in a partial line.
fn read_all(dir: &Path) -> (Vec<u64>, usize, bool) {
    let names = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().into_string().unwrap());
    let files = reading_order(ACTIVE, names);
    let mut seqs = Vec::new();
    let mut partial = false;
    for f in &files {
        let text = std::fs::read_to_string(dir.join(f)).unwrap();
        let j = parse(&text, f).unwrap();
        partial |= j.partial_tail;
        assert!(
            !j.partial_tail || f == ACTIVE,
            "{f}: a rotated file ends in a partial line"
        );
        seqs.extend(j.entries.iter().map(|e| e.event_seq));
    }
    (seqs, files.len(), partial)
}

#[test]
fn rotation_under_a_burst_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let active = dir.path().join(ACTIVE);
    let policy = RotationPolicy {
        rotate_bytes: 4096,
        rotate_age_s: 3600.0,
    };
    let mut w = JournalWriter::open(&active, policy.clone()).unwrap();
    const N: u64 = 3000;
    for seq in 0..N {
        w.append(&line(seq, 1_000_000_000 * seq as i128), seq, 0)
            .unwrap();
    }
    let (seqs, files, partial) = read_all(dir.path());
    assert_eq!(
        seqs,
        (0..N).collect::<Vec<_>>(),
        "lines in = lines out, in order"
    );
    assert!(files > 100, "only {files} files: rotation did not happen");
    assert!(!partial);
    // Reopened, it carries on from the last line.
    let w = JournalWriter::open(&active, policy).unwrap();
    assert_eq!(w.next_seq(), N);
}

#[test]
fn rotation_by_age_starts_a_new_file() {
    let dir = tempfile::tempdir().unwrap();
    let active = dir.path().join(ACTIVE);
    let policy = RotationPolicy {
        rotate_bytes: 1 << 30,
        rotate_age_s: 60.0,
    };
    let mut w = JournalWriter::open(&active, policy).unwrap();
    let s = 1_000_000_000i128;
    for (seq, t) in [(0, 0), (1, 30 * s), (2, 61 * s), (3, 62 * s)] {
        w.append(&line(seq, t), seq, t).unwrap();
    }
    let (seqs, files, _) = read_all(dir.path());
    assert_eq!(seqs, vec![0, 1, 2, 3]);
    assert_eq!(files, 2, "the file begun at 0 s was rotated at 61 s");
    assert!(dir
        .path()
        .join("journal-00000000000000000000.jsonl")
        .exists());
}

#[test]
fn a_line_cut_short_by_a_crash_is_removed_on_open() {
    let dir = tempfile::tempdir().unwrap();
    let active = dir.path().join(ACTIVE);
    {
        let mut w = JournalWriter::open(&active, RotationPolicy::default()).unwrap();
        w.append(&line(0, 0), 0, 0).unwrap();
    }
    let half = &line(1, 0)[..40];
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(&active)
        .unwrap();
    f.write_all(half.as_bytes()).unwrap();
    let mut w = JournalWriter::open(&active, RotationPolicy::default()).unwrap();
    assert_eq!(w.next_seq(), 1, "the half line was never an event");
    w.append(&line(1, 0), 1, 0).unwrap();
    let (seqs, _, partial) = read_all(dir.path());
    assert_eq!(seqs, vec![0, 1]);
    assert!(!partial);
}

/// The writer child: appends lines with a one-byte rotation size (every append
/// rotates: rename, new file, directory syncs) and prints each event_seq once synced.
fn write_until_killed(dir: &Path) -> ! {
    let active = dir.join(ACTIVE);
    let policy = RotationPolicy {
        rotate_bytes: 1,
        rotate_age_s: 3600.0,
    };
    let mut w = JournalWriter::open(&active, policy).unwrap();
    let mut out = std::io::stdout().lock();
    loop {
        let seq = w.next_seq();
        w.append(&line(seq, 0), seq, 0).unwrap();
        writeln!(out, "synced {seq}").unwrap();
        out.flush().unwrap();
    }
}

const CHILD: &str = "TMS_JOURNAL_WRITER_CHILD_DIR";

/// SIGKILL a writer in the middle of a burst of rotations, three times over the same
/// journal: every line it reported synced is there exactly once, the event_seqs run
/// without a hole or a repeat, and each new writer carries on after the last line.
#[test]
fn a_sigkill_during_rotation_loses_nothing() {
    if let Some(dir) = std::env::var_os(CHILD) {
        write_until_killed(Path::new(&dir));
    }
    let dir = tempfile::tempdir().unwrap();
    let mut reported_max = None;
    for (round, kill_after) in [150u64, 400, 77].into_iter().enumerate() {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "a_sigkill_during_rotation_loses_nothing",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD, dir.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let t0 = Instant::now();
        let mut seen = 0;
        let mut last = None;
        while seen < kill_after {
            let l = lines.next().expect("the writer ended").unwrap();
            if let Some(n) = l.strip_prefix("synced ") {
                let n: u64 = n.parse().unwrap();
                if let Some(prev) = reported_max {
                    assert!(n > prev, "round {round}: {n} after {prev}");
                }
                last = Some(n);
                seen += 1;
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "writer too slow");
        }
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(child.id() as i32),
            nix::sys::signal::Signal::SIGKILL,
        )
        .unwrap();
        // What it printed before it died was synced too.
        for l in lines {
            if let Some(n) = l.unwrap().strip_prefix("synced ") {
                last = Some(n.parse().unwrap());
            }
        }
        let st = child.wait().unwrap();
        assert!(!st.success(), "round {round}: killed, not ended");
        let last = last.unwrap();
        reported_max = Some(last);
        let (seqs, files, _) = read_all(dir.path());
        assert!(
            seqs.len() as u64 > last,
            "round {round}: synced up to {last}, journal holds {}",
            seqs.len()
        );
        assert_eq!(
            seqs,
            (0..seqs.len() as u64).collect::<Vec<_>>(),
            "round {round}: every line exactly once, in order"
        );
        assert!(files as u64 > last / 2, "round {round}: {files} files");
        // The next writer, as a restarted aggregator would open it.
        let w = JournalWriter::open(&dir.path().join(ACTIVE), RotationPolicy::default()).unwrap();
        assert_eq!(w.next_seq(), seqs.len() as u64, "round {round}");
    }
}
