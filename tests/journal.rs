//! The event journal and the alarm lifecycle through real pipelines: every event has a
//! journal line with a wall-clock time, runs are told apart, `launcher alarms` finds
//! events across runs and rotated files, and `launcher ack` / `shelve` reach the
//! running aggregator and are journaled. Each test uses its own pipeline name, run
//! directory and state directory, and leaves no process or shared-memory file behind.

mod common;
use common::{
    assert_nothing_left, journal, journal_of, spawn_group, unique_name, wait_exit, wait_running,
    Env,
};
use serde_json::Value;
use std::time::Duration;

/// The journal lines of `start --json` output (the launcher's own health lines, which
/// are not journaled, left out).
fn printed(stdout: &str) -> Vec<Value> {
    journal(stdout)
        .into_iter()
        .filter(|v| v.get("event_seq").is_some())
        .collect()
}

fn alarms(env: &Env, args: &[&str]) -> Vec<Value> {
    let mut a = vec!["alarms", "--json"];
    a.extend_from_slice(args);
    journal(&env.ok(&a))
}

/// Two runs of one pipeline with a tiny rotation size: every event of each has a
/// journal line with a parseable UTC time, event_seq runs on across both runs, the two
/// runs have different ids, the journal holds what `start` printed, and `alarms`
/// selects by run, time and fault across the rotated files.
#[test]
fn two_runs_are_journaled_told_apart_and_queried_across_rotations() {
    let env = Env::new();
    let name = unique_name("journal");
    let cfg = env.run_dir.path().join("rotate.toml");
    std::fs::write(&cfg, "[journal]\nrotate_bytes = 1500\n").unwrap();
    let run = |fault: &str| {
        let out = env.ok(&[
            "start",
            "--config",
            cfg.to_str().unwrap(),
            "--speed",
            "max",
            "--json",
            "--name",
            &name,
            "--fault",
            fault,
        ]);
        assert_nothing_left(&name, &[]);
        printed(&out)
    };
    let first = run("4");
    let mid_ns = tms_aggregator::wall_ns();
    std::thread::sleep(Duration::from_millis(20));
    let second = run("2");
    let lines = journal_of(&env, &name);
    assert_eq!(lines.len(), first.len() + second.len(), "{lines:#?}");
    assert_eq!(
        lines[..first.len()],
        first[..],
        "run 1: printed = journaled"
    );
    assert_eq!(
        lines[first.len()..],
        second[..],
        "run 2: printed = journaled"
    );
    let seqs: Vec<u64> = lines
        .iter()
        .map(|v| v["event_seq"].as_u64().unwrap())
        .collect();
    assert_eq!(
        seqs,
        (0..lines.len() as u64).collect::<Vec<_>>(),
        "event_seq across runs"
    );
    for v in &lines {
        let t = v["time"].as_str().unwrap();
        tms_alarms::parse_rfc3339(t).unwrap_or_else(|e| panic!("{v}: {e}"));
        assert_eq!(t.len(), 30, "nanoseconds: {t}");
        assert!(
            v["t_mono_ns"].as_u64().is_some() && v["k"].as_u64().is_some(),
            "{v}"
        );
    }
    let (r1, r2) = (first[0]["run"].clone(), second[0]["run"].clone());
    assert_ne!(r1, r2, "two runs, two ids");
    assert!(first.iter().all(|v| v["run"] == r1) && second.iter().all(|v| v["run"] == r2));
    for (run, want) in [(&r1, 4), (&r2, 2)] {
        let raise = lines
            .iter()
            .find(|v| &v["run"] == run && v["event"] == "raise")
            .unwrap_or_else(|| panic!("no raise in run {run}"));
        assert_eq!(raise["fault"], want);
        assert_eq!(raise["alarm_state"][want - 1], "unacknowledged");
    }
    let dir = env.state_dir().join("tms-fdd").join(&name);
    let files = std::fs::read_dir(&dir).unwrap().count();
    assert!(files >= 4, "rotated into {files} files only");

    // Queries read every file.
    assert_eq!(alarms(&env, &["--name", &name]), lines);
    let by_run = alarms(&env, &["--name", &name, "--run", r1.as_str().unwrap()]);
    assert_eq!(by_run, first);
    let since = tms_alarms::rfc3339_ns(mid_ns).unwrap();
    let later = alarms(&env, &["--name", &name, "--since", &since]);
    assert_eq!(later, second, "--since {since}");
    let earlier = alarms(&env, &["--name", &name, "--until", &since]);
    assert_eq!(earlier, first, "--until {since}");
    assert_eq!(alarms(&env, &["--name", &name, "--since", "1h"]), lines);
    let leak = alarms(&env, &["--name", &name, "--fault", "coolant-leak"]);
    assert!(
        !leak.is_empty() && leak.iter().all(|v| v["run"] == r1),
        "{leak:#?}"
    );
    let unacked = alarms(&env, &["--name", &name, "--state", "unacknowledged"]);
    assert!(unacked.iter().any(|v| v["event"] == "raise"));
    // The table for a human: one line per event and a header.
    let table = env.ok(&["alarms", "--name", &name]);
    assert_eq!(table.lines().count(), lines.len() + 1, "{table}");
    assert!(table.contains("RAISE  coolant-leak isolated"), "{table}");
    // A bad time is a clear error.
    let bad = env.output(&["alarms", "--name", &name, "--since", "yesterday"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("RFC 3339"));
}

/// The one JSON line an operator command printed.
fn answer(out: &str) -> Value {
    let v = journal(out);
    assert_eq!(v.len(), 1, "{out}");
    v.into_iter().next().unwrap()
}

/// A raised alarm acknowledged with `launcher ack` on a running pipeline: the answer is
/// the journaled event with who and the comment, the state is acknowledged in the
/// journal and in `status`, and a second ack is refused (and journaled as refused).
#[test]
fn launcher_ack_acknowledges_a_raised_alarm_and_the_journal_records_it() {
    let env = Env::new();
    let name = unique_name("ack");
    let mut g = spawn_group(
        &env,
        &name,
        &["start", "--name", &name, "--speed", "2", "--duration", "40"],
    );
    let pids = wait_running(&env, &name);
    let tail = env.ok(&[
        "tail",
        "--name",
        &name,
        "--json",
        "--follow",
        "--count",
        "1",
        "--timeout",
        "20",
    ]);
    let raise = printed(&tail)
        .into_iter()
        .find(|v| v["event"] == "raise")
        .unwrap();
    assert_eq!(raise["fault"], 4);
    let ack = env
        .cmd(&[
            "ack",
            "coolant-leak",
            "--name",
            &name,
            "--comment",
            "pump checked",
            "--json",
        ])
        .env("USER", "alice")
        .output()
        .unwrap();
    assert!(
        ack.status.success(),
        "{}",
        String::from_utf8_lossy(&ack.stderr)
    );
    let a = answer(&String::from_utf8_lossy(&ack.stdout));
    assert_eq!(a["event"], "ack");
    assert_eq!(a["user"], "alice");
    assert_eq!(a["comment"], "pump checked");
    assert_eq!(
        (a["from"].as_str(), a["to"].as_str()),
        (Some("unacknowledged"), Some("acknowledged"))
    );
    assert!(a["event_seq"].as_u64() > raise["event_seq"].as_u64());
    let status = common::status_json(&env, &name).unwrap();
    assert_eq!(
        status["alarms"]["state"][3]["state"], "acknowledged",
        "{status}"
    );
    let again = env.output(&["ack", "4", "--name", &name]);
    assert!(!again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("nothing to acknowledge"), "{err}");
    env.ok(&["stop", "--name", &name]);
    let _ = wait_exit(&mut g, Duration::from_secs(10));
    assert_nothing_left(&name, &pids);
    let lines = journal_of(&env, &name);
    let acks: Vec<&Value> = lines.iter().filter(|v| v["event"] == "ack").collect();
    assert_eq!(acks.len(), 2, "{lines:#?}");
    assert_eq!(acks[0], &a, "the answer is the journal line");
    assert_eq!(acks[1]["outcome"], "refused");
    assert_eq!(
        alarms(
            &env,
            &["--name", &name, "--state", "acknowledged", "--fault", "4"]
        )[0],
        a
    );
}

/// An alarm shelved before its fault appears: the raise is journaled (and published)
/// but not announced; unshelved while the fault is present, it is announced again as
/// unacknowledged.
#[test]
fn a_shelved_alarm_is_journaled_but_not_announced() {
    let env = Env::new();
    let name = unique_name("shelve");
    let mut g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--name",
            &name,
            "--speed",
            "2",
            "--duration",
            "40",
            "--inject-at",
            "8",
        ],
    );
    let pids = wait_running(&env, &name);
    let shelve = env.ok(&["shelve", "4", "--name", &name, "--for", "10m", "--json"]);
    assert_eq!(answer(&shelve)["to"], "shelved");
    let refused = env.output(&["shelve", "4", "--name", &name, "--for", "9h"]);
    assert!(!refused.status.success(), "beyond [alarms] max_shelve_s");
    let tail = env.ok(&[
        "tail",
        "--name",
        &name,
        "--json",
        "--follow",
        "--count",
        "2",
        "--timeout",
        "30",
    ]);
    let raise = printed(&tail)
        .into_iter()
        .find(|v| v["event"] == "raise")
        .unwrap();
    assert_eq!(raise["announced"], false, "{raise}");
    assert_eq!(raise["alarm_state"][3], "shelved");
    let human = env.ok(&["tail", "--name", &name]);
    assert!(human.contains("[shelved: not announced]"), "{human}");
    let un = answer(&env.ok(&["unshelve", "4", "--name", &name, "--json"]));
    assert_eq!(
        (un["from"].as_str(), un["to"].as_str()),
        (Some("shelved"), Some("unacknowledged"))
    );
    env.ok(&["stop", "--name", &name]);
    let _ = wait_exit(&mut g, Duration::from_secs(10));
    assert_nothing_left(&name, &pids);
    let lines = journal_of(&env, &name);
    assert!(lines
        .iter()
        .any(|v| v["event"] == "raise" && v["announced"] == false));
}
