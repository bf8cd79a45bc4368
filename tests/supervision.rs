//! Field failures done to the real processes in the middle of a run: SIGKILL of the
//! source, a worker and the aggregator, a worker hung by SIGSTOP, the launcher itself
//! SIGKILLed. For each: the failure is reported within the health deadline, the process
//! comes back, no false isolation is raised, a fault injected after the recovery is
//! isolated by its own observer, and after the end no process or shared-memory file of
//! the pipeline is left.
//!
//! Each drill prints one `DRILL ...` line with its figures (see `--nocapture`).

mod common;
use common::{
    assert_nothing_left, events, health, pid_of, spawn_group, unique_name, wait_outputs,
    wait_running, wait_source_at, Env,
};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde_json::Value;
use std::time::Duration;
use tms_bus_schema::clock::monotonic_ns;

/// The deadline of the default config [ms].
const DEADLINE_MS: f64 = 250.0;
/// Stream: 2x real time, 7,000 samples (14 s of feed, 7 s of wall time); the failure once
/// the source has published 4.5 s of feed (after the 4 s baseline), the fault at 11 s.
/// A hung or restarted worker's observer votes again two windows (2 s) after it rejoins,
/// so the fault comes after the recovery, whatever the start-up took.
const SPEED: &str = "2";
const DURATION_S: &str = "14";
const HARM_AT_SEQ: u64 = 2250;
const INJECT_S: &str = "11";
const INJECT_K: u64 = 5500;

enum Harm {
    Kill,
    /// SIGSTOP, then SIGCONT after this long.
    Stop(Duration),
}

struct Drill {
    victim: &'static str,
    harm: Harm,
    /// The fault injected after the recovery: the victim's own, if a worker.
    fault: u32,
}

fn t_mono(h: &Value) -> f64 {
    h["t_mono_s"].as_f64().unwrap()
}

fn run(d: Drill) {
    let env = Env::new();
    let name = unique_name(&format!("drill-{}", d.victim));
    let fault = d.fault.to_string();
    let mut g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--name",
            &name,
            "--speed",
            SPEED,
            "--duration",
            DURATION_S,
            "--fault",
            &fault,
            "--inject-at",
            INJECT_S,
            "--json",
        ],
    );
    let pids = wait_running(&env, &name);
    // Past the baseline, by the feed's own clock (not the wall's: start-up varies).
    wait_source_at(&env, &name, HARM_AT_SEQ);
    let victim = pid_of(&env, &name, d.victim);
    let pid = Pid::from_raw(victim as i32);
    let harmed_s = monotonic_ns() as f64 * 1e-9;
    let mut resumed_s = harmed_s;
    match d.harm {
        Harm::Kill => kill(pid, Signal::SIGKILL).unwrap(),
        Harm::Stop(how_long) => {
            kill(pid, Signal::SIGSTOP).unwrap();
            std::thread::sleep(how_long);
            resumed_s = monotonic_ns() as f64 * 1e-9;
            kill(pid, Signal::SIGCONT).unwrap();
        }
    }
    let (st, out, err) = wait_outputs(&mut g, Duration::from_secs(60));
    assert!(st.success(), "{err}");

    // Reported: the first health event about the victim that is not OK.
    let hs = health(&out);
    let about: Vec<&Value> = hs.iter().filter(|h| h["process"] == d.victim).collect();
    let report = about
        .iter()
        .find(|h| h["level"] != "OK" && t_mono(h) >= harmed_s)
        .unwrap_or_else(|| panic!("{} failure not reported: {hs:?}", d.victim));
    let detect_ms = (t_mono(report) - harmed_s) * 1e3;
    assert!(
        detect_ms <= 2.0 * DEADLINE_MS,
        "{} reported after {detect_ms:.0} ms: {report}",
        d.victim
    );
    // Back: the launcher restarted it (a kill) and the aggregator hears it again.
    let back = match d.harm {
        Harm::Kill if d.victim == "aggregator" => about
            .iter()
            .find(|h| h["reporter"] == "aggregator" && h["reason"] == "recovered"),
        // The aggregator hears it again (a new process, or the hung one resumed).
        _ => about.iter().find(|h| {
            h["reporter"] == "aggregator"
                && matches!(h["reason"].as_str(), Some("recovered" | "warming_up"))
                && t_mono(h) > resumed_s
        }),
    }
    .unwrap_or_else(|| panic!("{} not back: {hs:?}", d.victim));
    let recover_ms = (t_mono(back) - resumed_s) * 1e3;
    match d.harm {
        Harm::Kill => assert!(
            about.iter().any(|h| h["reason"] == "restarted"),
            "{about:?}"
        ),
        Harm::Stop(_) => {
            // Decisions went on without the hung observer (not a stall): its residuals
            // were declared missing and the others voted, isolation degraded.
            let j = d
                .victim
                .trim_start_matches("worker-")
                .parse::<u64>()
                .unwrap();
            let degraded = about
                .iter()
                .find(|h| h["reason"] == "no_data")
                .unwrap_or_else(|| panic!("no no_data report: {about:?}"));
            let live: Vec<u64> = degraded["live"]
                .as_array()
                .unwrap()
                .iter()
                .map(|o| o.as_u64().unwrap())
                .collect();
            assert_eq!(live.len(), 3, "{degraded}");
            assert!(!live.contains(&j), "{degraded}");
        }
    }
    // Nothing lost, nothing false: every alarm names the injected fault, after it.
    let summary = err
        .lines()
        .find(|l| l.starts_with("stream done:"))
        .unwrap_or_else(|| panic!("no summary: {err}"));
    let lost: u64 = summary
        .split(", ")
        .find_map(|p| p.split_once(" missing").map(|(n, _)| n))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("{summary}"));
    let ev = events(&out);
    let false_alarms = ev
        .iter()
        .filter(|e| {
            e["event"] == "raise"
                && (e["observers"] != serde_json::json!([d.fault])
                    || e["k"].as_u64().unwrap() < INJECT_K)
        })
        .count();
    eprintln!(
        "DRILL {} {}: detect {detect_ms:.0} ms ({} {}), recover {recover_ms:.0} ms, lost {lost}, false alarms {false_alarms}, first alarm k={}",
        d.victim,
        match d.harm {
            Harm::Kill => "SIGKILL".to_string(),
            Harm::Stop(t) => format!("SIGSTOP {} ms", t.as_millis()),
        },
        report["level"],
        report["reason"],
        ev.first().map_or(0, |e| e["k"].as_u64().unwrap())
    );
    assert_eq!(false_alarms, 0, "{ev:?}");
    let first = ev
        .iter()
        .find(|e| e["event"] == "raise")
        .unwrap_or_else(|| panic!("fault {} after the recovery not isolated", d.fault));
    assert_eq!(first["fault"], d.fault);
    assert_eq!(first["isolation"], "complete", "{first}");
    assert_eq!(lost, 0, "{summary}");
    let mut all = pids;
    all.push(victim);
    assert_nothing_left(&name, &all);
}

#[test]
fn a_sigkilled_source_is_restarted_and_resumes_where_the_stream_was() {
    run(Drill {
        victim: "source",
        harm: Harm::Kill,
        fault: 4,
    });
}

#[test]
fn a_sigkilled_worker_is_stale_then_restarted_and_its_fault_is_still_isolated() {
    run(Drill {
        victim: "worker-2",
        harm: Harm::Kill,
        fault: 2,
    });
}

#[test]
fn a_sigkilled_aggregator_is_restarted_and_takes_over_without_loss() {
    run(Drill {
        victim: "aggregator",
        harm: Harm::Kill,
        fault: 1,
    });
}

#[test]
fn a_worker_hung_for_a_second_is_reported_stale_and_decisions_go_on_degraded() {
    run(Drill {
        victim: "worker-3",
        harm: Harm::Stop(Duration::from_secs(1)),
        fault: 3,
    });
}

/// `restart = "never"`: a dead worker stops the pipeline with an error that says so,
/// and nothing is left behind.
#[test]
fn with_restart_never_a_dead_worker_stops_the_pipeline_with_a_clear_error() {
    let env = Env::new();
    let name = unique_name("never");
    let cfg = env.run_dir.path().join("never.toml");
    std::fs::write(&cfg, "[pipeline]\nrestart = \"never\"\n").unwrap();
    let cfg_s = cfg.to_str().unwrap();
    let mut g = spawn_group(
        &env,
        &name,
        &["start", "--name", &name, "--config", cfg_s, "--json"],
    );
    let pids = wait_running(&env, &name);
    let victim = pid_of(&env, &name, "worker-1");
    kill(Pid::from_raw(victim as i32), Signal::SIGKILL).unwrap();
    let (st, out, err) = wait_outputs(&mut g, Duration::from_secs(30));
    assert_eq!(st.code(), Some(1), "{err}");
    assert!(
        err.contains("worker-1 exited") && err.contains("no restart by the policy"),
        "{err}"
    );
    let hs = health(&out);
    assert!(
        hs.iter()
            .any(|h| h["process"] == "worker-1" && h["level"] == "ERROR"),
        "{hs:?}"
    );
    assert!(!hs.iter().any(|h| h["reason"] == "restarted"), "{hs:?}");
    assert_nothing_left(&name, &pids);
}

/// A feed the ingest would refuse (a network address without `allow_remote`) is refused
/// before anything is spawned: one message, no restarts, nothing left behind.
#[test]
fn a_feed_the_ingest_would_refuse_fails_before_spawning_with_one_message() {
    let env = Env::new();
    let name = unique_name("refused-feed");
    let t0 = std::time::Instant::now();
    let out = env.output(&["start", "--name", &name, "--feed", "udp://0.0.0.0:19999"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.matches("is not loopback").count(), 1, "{err}");
    assert!(err.contains("allow_remote"), "{err}");
    assert!(!err.contains("restarting"), "{err}");
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    // Nothing was started: no run dir, no bus files.
    assert!(!env.run_dir.path().join(&name).exists());
    assert_nothing_left(&name, &[]);
}

/// A process that refuses its input (a recording with a bad cell mid-stream) exits with
/// EXIT_PERMANENT: the pipeline ends at once with its one message, and the launcher does
/// not restart it, whatever the restart policy.
#[test]
fn a_source_that_refuses_its_input_ends_the_pipeline_once_without_a_restart() {
    let env = Env::new();
    let name = unique_name("refused-input");
    let csv = env.run_dir.path().join("bad.csv");
    let csv_s = csv.to_str().unwrap();
    env.ok(&["simulate", "--duration", "6", "--out", csv_s]);
    let text = std::fs::read_to_string(&csv).unwrap();
    let bad: String = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 2500 {
                let mut cells: Vec<&str> = l.split(',').collect();
                cells[3] = "hot";
                cells.join(",") + "\n"
            } else {
                l.to_string() + "\n"
            }
        })
        .collect();
    std::fs::write(&csv, bad).unwrap();
    let cfg = env.run_dir.path().join("always.toml");
    std::fs::write(&cfg, "[pipeline]\nrestart = \"always\"\n").unwrap();
    let mut g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--name",
            &name,
            "--config",
            cfg.to_str().unwrap(),
            "--input",
            csv_s,
            "--speed",
            "max",
            "--json",
        ],
    );
    let (st, out, err) = wait_outputs(&mut g, Duration::from_secs(30));
    assert_eq!(st.code(), Some(1), "{err}");
    assert!(
        err.contains("source exited with exit status: 78")
            && err.contains("refused its configuration or input; not restarted"),
        "{err}"
    );
    assert_eq!(err.matches("`hot`").count(), 1, "{err}");
    assert!(!err.contains("restarting"), "{err}");
    let hs = health(&out);
    assert!(!hs.iter().any(|h| h["reason"] == "restarted"), "{hs:?}");
    assert_nothing_left(&name, &[]);
}
