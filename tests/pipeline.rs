//! End-to-end tests of the live pipeline: the real `launcher` starts the real processes
//! (source, four UIO workers, aggregator) over iceoryx2. Each test uses its own pipeline
//! name and run directory, so tests run side by side; each checks that no process and
//! no shared-memory file of its pipeline is left.

mod common;
use common::{
    assert_nothing_left, events, spawn_group, status_json, unique_name, wait_exit, wait_outputs,
    wait_running, Env, Group,
};
use serde_json::Value;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Runs a replay at --speed max to its end and returns its events.
fn run_max(env: &Env, name: &str, extra: &[&str]) -> Vec<Value> {
    let mut args = vec!["start", "--speed", "max", "--json", "--name", name];
    args.extend_from_slice(extra);
    let out = env.ok(&args);
    assert_nothing_left(name, &[]);
    events(&out)
}

#[test]
fn each_fault_is_isolated_by_its_own_observer_only() {
    let env = Env::new();
    for j in 1..=4 {
        let name = unique_name("fault");
        let js = j.to_string();
        let ev = run_max(&env, &name, &["--fault", &js, "--seed", "3"]);
        assert!(!ev.is_empty(), "fault {j} not detected");
        assert_eq!(ev[0]["event"], "raise");
        assert_eq!(ev[0]["fault"], j, "{ev:?}");
        for e in &ev {
            let obs = e["observers"].as_array().unwrap();
            assert!(obs.iter().all(|o| o == j), "fault {j}: {e}");
        }
    }
}

#[test]
fn a_fault_free_run_raises_nothing() {
    let env = Env::new();
    let name = unique_name("healthy");
    let ev = run_max(&env, &name, &["--fault", "0", "--seed", "4"]);
    assert!(ev.is_empty(), "{ev:?}");
}

#[test]
fn replaying_a_csv_gives_exactly_the_events_of_diagnose() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    for (j, seed) in [(1, "5"), (3, "6"), (4, "7")] {
        let csv = dir.path().join(format!("f{j}.csv"));
        let csv_s = csv.to_str().unwrap();
        let js = j.to_string();
        env.ok(&["simulate", "--fault", &js, "--seed", seed, "--out", csv_s]);
        let offline = events(&env.ok(&["diagnose", csv_s, "--json"]));
        let name = unique_name("csv");
        let live = run_max(&env, &name, &["--input", csv_s]);
        assert!(!offline.is_empty());
        assert_eq!(live, offline, "fault {j}: live and offline events differ");
    }
}

#[test]
fn ctrl_c_stops_every_process_and_leaves_no_shared_memory() {
    let env = Env::new();
    let name = unique_name("ctrlc");
    let mut g = spawn_group(&env, &name, &["start", "--name", &name]);
    let pids = wait_running(&env, &name);
    // A terminal's Ctrl-C: SIGINT to the whole foreground process group.
    let pgid = nix::unistd::Pid::from_raw(g.0.id() as i32);
    nix::sys::signal::killpg(pgid, nix::sys::signal::Signal::SIGINT).unwrap();
    let st = wait_exit(&mut g, Duration::from_secs(10));
    assert!(st.success(), "launcher exit after Ctrl-C: {st}");
    assert_nothing_left(&name, &pids);
    assert!(status_json(&env, &name).is_none(), "pipeline still listed");
}

#[test]
fn sigterm_to_the_launcher_alone_stops_its_children() {
    let env = Env::new();
    let name = unique_name("term");
    let mut g = spawn_group(&env, &name, &["start", "--name", &name, "--fault", "0"]);
    let pids = wait_running(&env, &name);
    let pid = nix::unistd::Pid::from_raw(g.0.id() as i32);
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM).unwrap();
    let st = wait_exit(&mut g, Duration::from_secs(10));
    assert!(st.success(), "{st}");
    assert_nothing_left(&name, &pids);
}

#[test]
fn detach_tail_status_stop() {
    let env = Env::new();
    let name = unique_name("detach");
    let out = env.ok(&["start", "--detach", "--name", &name, "--speed", "2"]);
    assert!(out.contains("running in the background"), "{out}");
    let pids = wait_running(&env, &name);
    let v = status_json(&env, &name).unwrap();
    for p in v["processes"].as_array().unwrap() {
        for key in [
            "name",
            "pid",
            "state",
            "samples_in",
            "lost",
            "lag",
            "cpu_pct",
            "rss_mib",
        ] {
            assert!(p.get(key).is_some(), "status lacks {key}");
        }
    }
    // The default leak is isolated about 0.5 s of feed time after 4 s: at speed 2, ~2.3 s.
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
    let ev = events(&tail);
    assert_eq!(ev.len(), 1, "{tail}");
    assert_eq!(ev[0]["fault"], 4);
    // A raise means the detector could vote: the aggregator says it is armed.
    let deadline = Instant::now() + Duration::from_secs(5);
    let armed = loop {
        let v = status_json(&env, &name).unwrap();
        let agg = v["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == "aggregator")
            .cloned()
            .unwrap();
        if agg["armed"] == true || Instant::now() > deadline {
            break agg;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert_eq!(armed["armed"], true, "{armed}");
    assert!(armed["state"] != "running, not armed", "{armed}");
    env.ok(&["stop", "--name", &name]);
    assert_nothing_left(&name, &pids);
    let out = env.output(&["status", "--name", &name]);
    assert!(!out.status.success());
}

#[test]
fn two_pipelines_at_once_do_not_cross_talk() {
    let env = Env::new();
    let a = unique_name("pa");
    let b = unique_name("pb");
    let mut ga = spawn_group(
        &env,
        &a,
        &[
            "start", "--json", "--speed", "5", "--name", &a, "--fault", "1",
        ],
    );
    let mut gb = spawn_group(
        &env,
        &b,
        &[
            "start", "--json", "--speed", "5", "--name", &b, "--fault", "3",
        ],
    );
    wait_running(&env, &a);
    wait_running(&env, &b);
    let read = |g: &mut Group| -> Vec<Value> {
        let st = wait_exit(g, Duration::from_secs(30));
        assert!(st.success());
        let mut s = String::new();
        use std::io::Read;
        g.0.stdout.take().unwrap().read_to_string(&mut s).unwrap();
        events(&s)
    };
    let ea = read(&mut ga);
    let eb = read(&mut gb);
    assert!(
        !ea.is_empty() && ea.iter().all(|e| e["observers"] == serde_json::json!([1])),
        "{ea:?}"
    );
    assert!(
        !eb.is_empty() && eb.iter().all(|e| e["observers"] == serde_json::json!([3])),
        "{eb:?}"
    );
    assert_nothing_left(&a, &[]);
    assert_nothing_left(&b, &[]);
}

#[test]
fn a_second_start_of_a_running_pipeline_is_refused() {
    let env = Env::new();
    let name = unique_name("twice");
    let _g = spawn_group(&env, &name, &["start", "--name", &name, "--fault", "0"]);
    let pids = wait_running(&env, &name);
    let out = env.output(&["start", "--name", &name, "--speed", "max"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("already running"));
    env.ok(&["stop", "--name", &name]);
    assert_nothing_left(&name, &pids);
}

#[test]
fn bad_pipeline_name_and_missing_input_are_clear_errors() {
    let env = Env::new();
    let out = env.output(&["start", "--name", "a_b"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("pipeline name"));
    let missing = PathBuf::from("/nonexistent/feed.csv");
    let out = env.output(&[
        "start",
        "--input",
        missing.to_str().unwrap(),
        "--name",
        &unique_name("x"),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("feed.csv"));
}

#[test]
fn start_after_a_sigkilled_launcher_cleans_up_and_runs() {
    let env = Env::new();
    let name = unique_name("crash");
    let mut g = spawn_group(&env, &name, &["start", "--name", &name, "--fault", "0"]);
    let pids = wait_running(&env, &name);
    // The launcher dies without a word; its children are orphaned.
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(g.0.id() as i32),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    let _ = g.0.wait();
    // `status` says so at once; the orphans are still running.
    let v = status_json(&env, &name).expect("status of an orphaned pipeline");
    assert_eq!(v["launcher_alive"], false, "{v}");
    assert_eq!(v["launcher_level"], "ERROR");
    // Start again: the orphans and their files are cleaned up, the new run isolates.
    let ev = run_max(&env, &name, &["--fault", "2"]);
    assert_eq!(ev[0]["fault"], 2);
    assert!(
        ev.iter().all(|e| e["observers"] == serde_json::json!([2])),
        "{ev:?}"
    );
    assert_nothing_left(&name, &pids);
}

#[test]
fn the_replay_csv_config_replays_its_recording() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("replay-csv.toml");
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/replay-csv.toml"
    ))
    .unwrap();
    let name = unique_name("cfg");
    // Same file, its own pipeline name and full speed for the test.
    let text = shipped
        .replace("name = \"replay\"", &format!("name = \"{name}\""))
        .replace("speed = \"realtime\"", "speed = \"max\"");
    std::fs::write(&cfg, text).unwrap();
    let csv = dir.path().join("recording.csv");
    env.ok(&[
        "simulate",
        "--fault",
        "4",
        "--seed",
        "7",
        "--out",
        csv.to_str().unwrap(),
    ]);
    let offline = events(&env.ok(&["diagnose", csv.to_str().unwrap(), "--json"]));
    // Run from another directory: the input path is relative to the config file.
    let out = env
        .cmd(&["start", "--json", "--config", cfg.to_str().unwrap()])
        .current_dir("/")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(events(&String::from_utf8(out.stdout).unwrap()), offline);
    assert_nothing_left(&name, &[]);
}

/// A recording with missing rows: the replay and `diagnose` restart the observers across
/// the gap and re-arm after a window in the same way, so their events agree.
#[test]
fn a_recording_with_a_gap_gives_the_same_events_live_and_offline() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("leak.csv");
    env.ok(&[
        "simulate",
        "--fault",
        "4",
        "--seed",
        "31",
        "--out",
        src.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&src).unwrap();
    let gapped: String = text
        .lines()
        .enumerate()
        .filter(|(i, _)| !(2301..2351).contains(i))
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    let csv = dir.path().join("gapped.csv");
    std::fs::write(&csv, gapped).unwrap();
    let out = env.output(&["diagnose", csv.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("1 gap(s)"));
    let offline = events(&String::from_utf8(out.stdout).unwrap());
    assert!(!offline.is_empty());
    // No decision inside the re-arm window after the gap (samples 2350..2850).
    assert!(
        offline
            .iter()
            .all(|e| !(2350..2850).contains(&e["k"].as_u64().unwrap())),
        "{offline:?}"
    );
    let name = unique_name("gap");
    let live = run_max(&env, &name, &["--input", csv.to_str().unwrap()]);
    assert_eq!(live, offline);
}

/// Writes `toml` as a config in `dir` and simulates a coolant leak with it (`seed`,
/// `duration_s`): the config's path and the feed's.
fn leak_feed(
    env: &Env,
    dir: &std::path::Path,
    toml: &str,
    seed: &str,
    duration_s: &str,
) -> (String, String) {
    let cfg = dir.join("rig.toml").to_str().unwrap().to_string();
    std::fs::write(&cfg, toml).unwrap();
    let csv = dir.join("rig-leak.csv").to_str().unwrap().to_string();
    env.ok(&[
        "simulate",
        "--config",
        &cfg,
        "--fault",
        "4",
        "--seed",
        seed,
        "--duration",
        duration_s,
        "--out",
        &csv,
    ]);
    (cfg, csv)
}

/// A rig-like recording at 200 Hz (continuous plant, 0.2 ms timestamp jitter, a sample
/// lost every 2 s), replayed live and diagnosed with the default config: both are designed
/// at the recording's rate, bridge the same gaps and give the same events, the leak's.
#[test]
fn a_jittered_200_hz_recording_with_drops_gives_the_same_events_live_and_offline() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let (_, csv) = leak_feed(
        &env,
        dir.path(),
        "[scenario]\nrate_hz = 200.0\nintegrator = \"continuous\"\n[scenario.sensors]\njitter_s = 0.0002\ndrop_every_s = 2.0\n",
        "41",
        "14",
    );
    let csv_s = csv.as_str();
    let out = env.output(&["diagnose", csv_s, "--json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains("at 200.0 Hz") && err.contains("6 bridged, 0 restarted"),
        "{err}"
    );
    let offline = events(&String::from_utf8(out.stdout).unwrap());
    assert!(!offline.is_empty());
    assert_eq!(offline[0]["event"], "raise");
    assert_eq!(offline[0]["fault"], 4, "{offline:?}");
    let name = unique_name("rig200");
    let live = run_max(&env, &name, &["--input", csv_s]);
    assert_eq!(live, offline, "live and offline events differ");
}

/// HEX thermocouples that lag differently, compensated to one common lag (the slower led,
/// the faster lagged, as `launcher commission` does): the workers' compensation and
/// `diagnose`'s are one code path, so live and offline raise the same events.
#[test]
fn thermocouples_compensated_to_a_common_lag_give_the_same_events_live_and_offline() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, csv) = leak_feed(
        &env,
        dir.path(),
        "[scenario]\nrate_hz = 200.0\nintegrator = \"continuous\"\n[scenario.sensors]\nlag_s = [0.0, 0.8, 0.2, 0.0, 0.0, 0.0]\n[observer.sensor_lag]\nlag_s = [0.0, 0.8, 0.2, 0.0, 0.0, 0.0]\nfilter_s = 0.5\ncompensate = true\n",
        "43",
        "12",
    );
    let (cfg, csv_s) = (cfg.as_str(), csv.as_str());
    let offline = events(&env.ok(&["diagnose", "--config", cfg, csv_s, "--json"]));
    assert!(!offline.is_empty());
    assert_eq!(offline[0]["event"], "raise");
    assert_eq!(offline[0]["fault"], 4, "{offline:?}");
    let name = unique_name("lags");
    let live = run_max(&env, &name, &["--config", cfg, "--input", csv_s]);
    assert_eq!(live, offline, "live and offline events differ");
}

/// A replay in frames (a DAQ that sends blocks: the pipeline wakes once per frame) gives
/// exactly the events of `diagnose`; a frame out of range is refused on the command line
/// and in the config, naming it.
#[test]
fn a_replay_in_frames_gives_exactly_the_events_of_diagnose() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("f2.csv");
    let csv_s = csv.to_str().unwrap();
    env.ok(&["simulate", "--fault", "2", "--seed", "8", "--out", csv_s]);
    let offline = events(&env.ok(&["diagnose", csv_s, "--json"]));
    assert!(!offline.is_empty());
    let name = unique_name("framed");
    // 20x real time in 10 ms frames: 100 samples a frame.
    let out = env.ok(&[
        "start",
        "--speed",
        "20",
        "--frame-s",
        "0.01",
        "--json",
        "--name",
        &name,
        "--input",
        csv_s,
    ]);
    assert_nothing_left(&name, &[]);
    assert_eq!(
        events(&out),
        offline,
        "framed live and offline events differ"
    );

    let bad = env.output(&["start", "--frame-s", "0.5", "--input", csv_s]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("frame `0.5`"),
        "{err}"
    );
    let cfg = dir.path().join("framed.toml");
    std::fs::write(&cfg, "[pipeline]\nframe_s = -1.0\n").unwrap();
    let name = unique_name("framed-bad");
    let bad = env.output(&[
        "start",
        "--config",
        cfg.to_str().unwrap(),
        "--name",
        &name,
        "--input",
        csv_s,
    ]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("frame_s = -1 must be 0"),
        "{err}"
    );
    assert_nothing_left(&name, &[]);
}

/// The CPUs a process may run on, from /proc/PID/status (`0-1`, `0,2-3`).
fn cpus_allowed(pid: &str) -> String {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .to_string()
}

/// `[pipeline] rt_priority`: the source, the four workers and the aggregator run under
/// SCHED_FIFO at it; a process not allowed to says so in its log and runs under the
/// default scheduler. Which of the two depends on the test's privileges; each is checked.
/// `[pipeline] cpus`: the same processes run on that CPU only.
#[test]
fn rt_priority_and_cpus_put_the_decision_path_under_sched_fifo_on_one_cpu_or_say_why_not() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rt.toml");
    // The last CPU this test may run on: a CPU the host has.
    let mine = cpus_allowed("self");
    let cpu: u16 = mine
        .rsplit([',', '-'])
        .next()
        .and_then(|c| c.parse().ok())
        .unwrap();
    std::fs::write(
        &cfg,
        format!("[pipeline]\nrt_priority = 7\ncpus = [{cpu}]\n"),
    )
    .unwrap();
    let name = unique_name("rt");
    let mut g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--config",
            cfg.to_str().unwrap(),
            "--name",
            &name,
            "--fault",
            "0",
        ],
    );
    let pids = wait_running(&env, &name);
    // Allowed: root, or an RLIMIT_RTPRIO of at least 7 (CAP_SYS_NICE alone is not probed:
    // the branch below then fails, saying so).
    let (rtprio, _) =
        nix::sys::resource::getrlimit(nix::sys::resource::Resource::RLIMIT_RTPRIO).unwrap();
    let allowed = nix::unistd::geteuid().is_root() || rtprio >= 7;
    let logs = env.run_dir.path().join(&name).join("logs");
    for pid in &pids {
        // SAFETY: plain queries of another process's scheduling.
        let policy = unsafe { nix::libc::sched_getscheduler(*pid as i32) };
        let mut param = nix::libc::sched_param { sched_priority: 0 };
        assert_eq!(
            unsafe { nix::libc::sched_getparam(*pid as i32, &mut param) },
            0
        );
        assert_eq!(cpus_allowed(&pid.to_string()), cpu.to_string(), "pid {pid}");
        if allowed {
            assert_eq!(
                (policy, param.sched_priority),
                (nix::libc::SCHED_FIFO, 7),
                "pid {pid}"
            );
        } else {
            assert_eq!(policy, nix::libc::SCHED_OTHER, "pid {pid}");
        }
    }
    if !allowed {
        for log in ["source", "worker-1", "worker-4", "aggregator"] {
            let text = std::fs::read_to_string(logs.join(format!("{log}.log"))).unwrap();
            assert!(
                text.contains(&format!("{log}: cannot run under SCHED_FIFO at priority 7")),
                "{log}: {text}"
            );
        }
    }
    env.ok(&["stop", "--name", &name]);
    assert!(wait_exit(&mut g, Duration::from_secs(20)).success());
    assert_nothing_left(&name, &pids);
}

/// The files of a running pipeline (shared memory, iceoryx2 runtime files, run dir with
/// the alarm log) are neither group- nor world-writable.
#[test]
fn pipeline_files_are_not_group_or_world_writable() {
    use std::os::unix::fs::PermissionsExt;
    let env = Env::new();
    let name = unique_name("perm");
    let _g = spawn_group(&env, &name, &["start", "--name", &name, "--fault", "0"]);
    let pids = wait_running(&env, &name);
    let mut files = tms_bus_schema::pipeline_files(&name);
    for e in std::fs::read_dir(env.run_dir.path().join(&name))
        .unwrap()
        .flatten()
    {
        files.push(e.path());
    }
    assert!(files.len() > 10, "{files:?}");
    for f in &files {
        let mode = std::fs::symlink_metadata(f).unwrap().permissions().mode();
        assert_eq!(mode & 0o022, 0, "{} has mode {:o}", f.display(), mode);
    }
    env.ok(&["stop", "--name", &name]);
    assert_nothing_left(&name, &pids);
}

/// SIGKILL of the whole pipeline right after an alarm: every line of the alarm log is
/// complete, the alarm is in it, and the next start cleans up and runs.
#[test]
fn the_alarm_log_survives_a_sigkill_of_everything() {
    let env = Env::new();
    let name = unique_name("kill");
    let mut g = spawn_group(&env, &name, &["start", "--name", &name, "--speed", "2"]);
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
    assert_eq!(events(&tail)[0]["fault"], 4);
    let pgid = nix::unistd::Pid::from_raw(g.0.id() as i32);
    nix::sys::signal::killpg(pgid, nix::sys::signal::Signal::SIGKILL).unwrap();
    let _ = g.0.wait();
    let log = std::fs::read_to_string(
        env.state_dir()
            .join("tms-fdd")
            .join(&name)
            .join("journal.jsonl"),
    )
    .unwrap();
    assert!(log.ends_with('\n'), "last line incomplete: {log:?}");
    let logged = events(&log);
    assert_eq!(logged[0]["fault"], 4);
    assert_eq!(logged[0], events(&tail)[0]);
    let ev = run_max(&env, &name, &["--fault", "1"]);
    assert_eq!(ev[0]["fault"], 1);
    assert_nothing_left(&name, &pids);
}

/// SIGKILL a UIO worker in the middle of a run: the launcher restarts it, the aggregator
/// holds its vote until its window has refilled, no false alarm is raised, and the leak
/// injected after the recovery is isolated by its observer alone.
#[test]
fn a_sigkilled_worker_is_restarted_without_a_false_alarm() {
    let env = Env::new();
    let name = unique_name("wkill");
    let g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--name",
            &name,
            "--speed",
            "2",
            "--inject-at",
            "12",
            "--json",
        ],
    );
    let pids = wait_running(&env, &name);
    std::thread::sleep(Duration::from_millis(1500));
    let v = status_json(&env, &name).unwrap();
    let victim = v["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "worker-4")
        .unwrap()["pid"]
        .as_u64()
        .unwrap() as i32;
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(victim),
        nix::sys::signal::Signal::SIGKILL,
    )
    .unwrap();
    // Back within a second, with a new pid and one restart on record.
    let t0 = Instant::now();
    loop {
        let v = status_json(&env, &name).unwrap();
        let w = v["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == "worker-4")
            .unwrap()
            .clone();
        if w["restarts"] == 1 && w["state"] == "running" {
            assert_ne!(w["pid"].as_u64().unwrap() as i32, victim);
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(3),
            "worker-4 not back: {w}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut g = g;
    let (st, out, err) = wait_outputs(&mut g, Duration::from_secs(30));
    assert!(st.success());
    assert!(err.contains("health: worker-4"), "{err}");
    let ev = events(&out);
    assert!(!ev.is_empty(), "the leak was not isolated");
    assert!(
        ev.iter().all(|e| e["observers"] == serde_json::json!([4])),
        "{ev:?}"
    );
    assert!(
        ev[0]["k"].as_u64().unwrap() >= 6000,
        "alarm before the fault: {ev:?}"
    );
    let mut all = pids;
    all.push(victim as u32);
    assert_nothing_left(&name, &all);
}

/// A worker hung (SIGSTOP) for a second, then resumed: the credit window (1,024 samples,
/// 2 s at 500 Hz) absorbs it, so nothing is lost and nothing false is raised.
#[test]
fn a_worker_stopped_for_a_second_loses_nothing() {
    let env = Env::new();
    let name = unique_name("wstop");
    let g = spawn_group(
        &env,
        &name,
        &[
            "start",
            "--name",
            &name,
            "--inject-at",
            "8",
            "--duration",
            "10",
            "--json",
        ],
    );
    let pids = wait_running(&env, &name);
    std::thread::sleep(Duration::from_millis(1000));
    let v = status_json(&env, &name).unwrap();
    let victim = v["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "worker-2")
        .unwrap()["pid"]
        .as_u64()
        .unwrap() as i32;
    let pid = nix::unistd::Pid::from_raw(victim);
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGSTOP).unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGCONT).unwrap();
    let mut g = g;
    let (st, out, err) = wait_outputs(&mut g, Duration::from_secs(30));
    assert!(st.success());
    assert!(err.contains("5000 samples decided, 0 missing"), "{err}");
    let ev = events(&out);
    assert!(
        !ev.is_empty() && ev.iter().all(|e| e["observers"] == serde_json::json!([4])),
        "{ev:?}"
    );
    assert!(ev[0]["k"].as_u64().unwrap() >= 4000);
    assert_nothing_left(&name, &pids);
}

/// Two faults at different times, replayed live: the same events as `diagnose`, the
/// second fault named beside the first, and each fault's size estimate.
#[test]
fn two_faults_live_give_the_events_of_diagnose_with_both_named() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("pair.csv");
    let csv_s = csv.to_str().unwrap();
    env.ok(&[
        "simulate",
        "--fault",
        "1",
        "--inject-at",
        "5",
        "--also-fault",
        "fan-degradation:0.2@9",
        "--seed",
        "8",
        "--out",
        csv_s,
    ]);
    let offline = events(&env.ok(&["diagnose", csv_s, "--json"]));
    let name = unique_name("pair");
    let live = run_max(&env, &name, &["--input", csv_s]);
    assert_eq!(live, offline);
    let last_raise = live.iter().rev().find(|e| e["event"] == "raise").unwrap();
    assert_eq!(
        last_raise["faults"],
        serde_json::json!([1, 3]),
        "{last_raise}"
    );
    assert_eq!(
        live.iter().filter(|e| e["event"] == "estimate").count(),
        2,
        "{live:?}"
    );
}

/// The CUSUM detector on whitened residuals (deploy/cusum-whitened.toml) with a
/// calibration: live and offline agree, and a leak far below the paper's limit is
/// isolated.
#[test]
fn the_cusum_detector_runs_live_as_offline() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/cusum-whitened.toml");
    let p = |n: &str| dir.path().join(n).to_string_lossy().to_string();
    let (healthy, cal, feed) = (p("healthy.csv"), p("cal.toml"), p("leak.csv"));
    env.ok(&[
        "simulate",
        "--config",
        cfg,
        "--fault",
        "0",
        "--duration",
        "60",
        "--seed",
        "1000000",
        "--out",
        &healthy,
    ]);
    env.ok(&[
        "calibrate",
        "--config",
        cfg,
        "--from",
        &healthy,
        "--out",
        &cal,
    ]);
    env.ok(&[
        "simulate",
        "--config",
        cfg,
        "--fault",
        "4",
        "--magnitude",
        "0.02",
        "--seed",
        "11",
        "--out",
        &feed,
    ]);
    let offline = events(&env.ok(&[
        "diagnose",
        &feed,
        "--config",
        cfg,
        "--calibration",
        &cal,
        "--json",
    ]));
    let name = unique_name("cusum");
    let live = run_max(
        &env,
        &name,
        &["--config", cfg, "--calibration", &cal, "--input", &feed],
    );
    assert_eq!(live, offline);
    assert_eq!(
        live.first().map(|e| e["fault"].clone()),
        Some(4.into()),
        "{live:?}"
    );
}

/// The envelope design's bench workflow (deploy/envelope.toml): a plant whose HEX UA is
/// 10 % below the design's flies the take-off, climb and cruise profile under PI control;
/// `calibrate --identify --whiten` on its healthy recording gives the [plant] and
/// [observer] lines; with them, a 0.02 leak is isolated, live exactly as offline.
#[test]
fn the_envelope_design_with_identified_ua_runs_live_as_offline() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_string_lossy().to_string();
    let envelope = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/envelope.toml"
    ))
    .unwrap()
    .replace("cusum_drifts = [0.025, 0.25]", "cusum_drifts = [0.25]");
    let flight = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../deploy/flight.toml"
    ))
    .unwrap();
    // The bench: nominal design values, a plant with 0.9 of their UA.
    let bench = p("bench.toml");
    std::fs::write(
        &bench,
        format!("{envelope}\n{flight}\n[scenario.mismatch]\nua_scale = 0.9\n"),
    )
    .unwrap();
    let (healthy, cal, feed) = (p("healthy.csv"), p("cal.toml"), p("leak.csv"));
    env.ok(&[
        "simulate",
        "--config",
        &bench,
        "--fault",
        "0",
        "--duration",
        "60",
        "--seed",
        "1000000",
        "--out",
        &healthy,
    ]);
    let out = env.ok(&[
        "calibrate",
        "--config",
        &bench,
        "--identify",
        "ua_w_per_k",
        "--whiten",
        "--from",
        &healthy,
        "--out",
        &cal,
    ]);
    let line = |prefix: &str| {
        out.lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("no {prefix} in {out}"))
            .to_string()
    };
    let (ua, lambda) = (line("ua_w_per_k = "), line("lambda = ["));
    // The fitted design: the bench config's detector, the fitted UA and poles, no
    // simulator keys needed.
    let fitted = p("fitted.toml");
    std::fs::write(
        &fitted,
        envelope.replace(
            "[observer]\n",
            &format!("[plant]\n{ua}\n\n[observer]\n{lambda}\n"),
        ),
    )
    .unwrap();
    env.ok(&[
        "simulate",
        "--config",
        &bench,
        "--fault",
        "4",
        "--magnitude",
        "0.02",
        "--seed",
        "11",
        "--out",
        &feed,
    ]);
    let offline = events(&env.ok(&[
        "diagnose",
        &feed,
        "--config",
        &fitted,
        "--calibration",
        &cal,
        "--json",
    ]));
    let name = unique_name("envelope");
    let live = run_max(
        &env,
        &name,
        &["--config", &fitted, "--calibration", &cal, "--input", &feed],
    );
    assert_eq!(live, offline);
    assert_eq!(
        live.first()
            .map(|e| (e["event"].clone(), e["fault"].clone())),
        Some(("raise".into(), 4.into())),
        "{live:?}"
    );
}

/// One calibration check for every command and process (`Setup::calibration`): a
/// calibration that `diagnose` refuses is refused by `start` and by the aggregator as the
/// systemd unit starts it, with the same message; one that `diagnose` accepts, they run.
#[test]
fn live_and_offline_refuse_and_accept_the_same_calibrations() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_string_lossy().to_string();
    // The bench: a plant with 0.9 of the design's UA, calibrated with UA identified.
    let bench = p("bench.toml");
    std::fs::write(&bench, "[scenario.mismatch]\nua_scale = 0.9\n").unwrap();
    let (healthy, cal) = (p("healthy.csv"), p("cal.toml"));
    env.ok(&[
        "simulate", "--config", &bench, "--fault", "0", "--seed", "11", "--out", &healthy,
    ]);
    let out = env.ok(&[
        "calibrate",
        "--config",
        &bench,
        "--identify",
        "ua_w_per_k",
        "--from",
        &healthy,
        "--out",
        &cal,
    ]);
    let ua = out
        .lines()
        .find(|l| l.starts_with("ua_w_per_k = "))
        .unwrap_or_else(|| panic!("{out}"))
        .to_string();
    let config = |n: &str, text: &str| {
        std::fs::write(p(n), text).unwrap();
        p(n)
    };
    let fitted = config("fitted.toml", &format!("[plant]\n{ua}\n"));
    let refused = [
        // The defect of issue 13: the identified UA is not in the config.
        (bench.clone(), "ua_w_per_k"),
        // Other observer poles than the calibration's.
        (
            config(
                "poles.toml",
                &format!("[plant]\n{ua}\n[observer]\ntau_obs_s = 0.08\n"),
            ),
            "pole",
        ),
        // Another moving-average window.
        (
            config(
                "window.toml",
                &format!("[plant]\n{ua}\n[detection]\nwindow_s = 0.8\n"),
            ),
            "window",
        ),
    ];
    let error_line = |o: &std::process::Output| {
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        err.lines()
            .find(|l| l.starts_with("error: "))
            .unwrap_or_else(|| panic!("no error line in {err}"))
            .to_string()
    };
    for (cfg, what) in &refused {
        let name = unique_name("calcheck");
        let offline = env.output(&["diagnose", &healthy, "--config", cfg, "--calibration", &cal]);
        assert!(!offline.status.success(), "diagnose accepted {cfg}");
        let message = error_line(&offline);
        assert!(message.to_lowercase().contains(what), "{what}: {message}");
        let start = env.output(&[
            "start",
            "--name",
            &name,
            "--speed",
            "max",
            "--config",
            cfg,
            "--calibration",
            &cal,
            "--input",
            &healthy,
        ]);
        assert!(!start.status.success(), "start accepted {cfg}");
        assert_eq!(error_line(&start), message, "start, {what}");
        // The aggregator as deploy/systemd/tms-fdd-aggregator.service starts it.
        let (log, state) = (p(&format!("{name}.jsonl")), p(&format!("{name}.json")));
        let agg = env.output(&[
            "service",
            "aggregator",
            "--name",
            &name,
            "--config",
            cfg,
            "--calibration",
            &cal,
            "--alarm-log",
            &log,
            "--state",
            &state,
            "--resume-if-running",
        ]);
        assert!(!agg.status.success(), "the aggregator accepted {cfg}");
        assert_eq!(error_line(&agg), message, "aggregator, {what}");
        assert_nothing_left(&name, &[]);
    }
    // Accepted by all: diagnose and start give the same (no) events; the aggregator runs
    // (it waits for its workers) until it is stopped.
    let offline = events(&env.ok(&[
        "diagnose",
        &healthy,
        "--config",
        &fitted,
        "--calibration",
        &cal,
        "--json",
    ]));
    let name = unique_name("calcheck");
    let live = run_max(
        &env,
        &name,
        &[
            "--config",
            &fitted,
            "--calibration",
            &cal,
            "--input",
            &healthy,
        ],
    );
    assert_eq!(live, offline);
    assert!(live.is_empty(), "healthy data raised {live:?}");
    let name = unique_name("calcheck");
    let mut agg = env
        .cmd(&[
            "service",
            "aggregator",
            "--name",
            &name,
            "--config",
            &fitted,
            "--calibration",
            &cal,
            "--alarm-log",
            &p("ok.jsonl"),
            "--state",
            &p("ok.json"),
            "--resume-if-running",
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        agg.try_wait().unwrap().is_none(),
        "the aggregator refused a good calibration"
    );
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(agg.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let st = agg.wait().unwrap();
    assert!(st.success(), "aggregator exit {st}");
    std::thread::sleep(Duration::from_millis(100));
    tms_bus_schema::remove_files(&name);
    assert_nothing_left(&name, &[agg.id()]);
}

/// `launcher commission` on ten minutes of healthy rig flights (100 Hz) writes a config
/// that names its calibration; `diagnose --config DIR/rig.toml FILE` (no other flag) and the live
/// pipeline with the same config give exactly the same events on a faulty feed.
#[test]
fn the_commissioned_rig_config_runs_live_as_offline() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).to_string_lossy().to_string();
    let flights = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/rig-flights.toml");
    let (healthy, out, feed) = (p("healthy.csv"), p("rig"), p("f2.csv"));
    env.ok(&[
        "simulate",
        "--config",
        flights,
        "--rate-hz",
        "100",
        "--duration",
        "600",
        "--seed",
        "77",
        "--out",
        &healthy,
    ]);
    let report = env.ok(&[
        "commission",
        "--from",
        &healthy,
        "--config",
        concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/rig.toml"),
        "--out",
        &out,
    ]);
    assert!(
        report.contains("| k_l |") && report.contains("(chosen)"),
        "{report}"
    );
    for f in ["rig.toml", "calibration.toml", "commissioning.html"] {
        assert!(dir.path().join("rig").join(f).is_file(), "{f} not written");
    }
    let rig = p("rig/rig.toml");
    let text = std::fs::read_to_string(&rig).unwrap();
    assert!(
        text.contains("# [observer.transient]: rates of the")
            || text.contains("# [observer.transient]: none"),
        "rig.toml says which transient model it kept:\n{text}"
    );
    for fault in [
        "pump-clog 0.4",
        "pump-degradation 0.2",
        "fan-degradation 0.2",
        "coolant-leak 0.5",
    ] {
        assert!(
            text.contains(&format!("# [detection] {fault}: isolated within 1 s at ")),
            "rig.toml says how fast the held-out prediction isolates {fault}:\n{text}"
        );
    }
    // Where a Table 2 fault is not seen, it says at which commands: these flights'
    // descent has the controller's pump nearly stopped, which hides a clog and a leak.
    let blind: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("# [detection]") && l.contains("not within 10 s at"))
        .collect();
    assert!(!blind.is_empty(), "no fault blind at any onset?\n{text}");
    for l in blind {
        assert!(
            l.contains(" (pump ") && l.contains(" there)"),
            "a blind fault's commands: {l}"
        );
    }
    env.ok(&[
        "simulate",
        "--config",
        &rig,
        "--rate-hz",
        "100",
        "--fault",
        "2",
        "--inject-at",
        "8",
        "--duration",
        "14",
        "--seed",
        "5",
        "--out",
        &feed,
    ]);
    let offline = events(&env.ok(&["diagnose", "--config", &rig, &feed, "--json"]));
    assert_eq!(
        offline
            .first()
            .map(|e| (e["event"].clone(), e["fault"].clone())),
        Some(("raise".into(), 2.into())),
        "{offline:?}"
    );
    // The commissioned persistence (0.01 s: one sample at 100 Hz), not the base's 0.05 s:
    // the pump degradation moves I_pump's one-step error at once, so it raises at the
    // first sample it moves, 0.01 s after the onset (0.05 s with the base's persistence).
    assert!(
        text.contains("persistence_s = 0.01")
            && text.contains("clear_after_s = 0.05")
            && text.contains("second_raise_after_s = 0.05"),
        "rig.toml's persistence and clearing:\n{text}"
    );
    let raised_after_s = offline[0]["t"].as_f64().unwrap() - 8.0;
    assert!(
        (0.0..0.025).contains(&raised_after_s),
        "the pump degradation raised {raised_after_s} s after its onset"
    );
    let name = unique_name("commissioned");
    let live = run_max(&env, &name, &["--config", &rig, "--input", &feed]);
    assert_eq!(live, offline, "live and offline events differ");
}

/// The pid of the child of `parent` whose command line has the word `word` (the children
/// of each of its threads, as the kernel lists them).
fn child_with(parent: u32, word: &str) -> Option<u32> {
    let tasks = std::fs::read_dir(format!("/proc/{parent}/task")).ok()?;
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("children")).ok())
        .flat_map(|c| {
            c.split_whitespace()
                .filter_map(|p| p.parse().ok())
                .collect::<Vec<u32>>()
        })
        .find(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|cmd| cmd.split(|b| *b == 0).any(|a| a == word.as_bytes()))
        })
}

/// Waits (20 s at most) for the child of `parent` that runs `service`.
fn wait_child(parent: u32, service: &str) -> nix::unistd::Pid {
    let t0 = Instant::now();
    loop {
        if let Some(pid) = child_with(parent, service) {
            return nix::unistd::Pid::from_raw(pid as i32);
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no {service} started"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The launcher starved of CPU (SIGSTOP) from before its aggregator opens its ports until
/// after a full-speed replay is over: a publisher's samples go with it when it exits, and
/// a launcher that had not connected to the aggregator's alarms yet lost them all (seen on
/// CI: 2 cores, the tests side by side, "ended before its stream did"). The aggregator now
/// stays until the launcher says it read the end: every event of `diagnose` comes out and
/// the run ends cleanly, with nothing left.
#[test]
fn a_launcher_starved_until_after_the_end_still_gets_every_event() {
    use nix::sys::signal::{kill, Signal};
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("f2.csv");
    let csv_s = csv.to_str().unwrap();
    env.ok(&[
        "simulate",
        "--fault",
        "2",
        "--seed",
        "5",
        "--duration",
        "14",
        "--out",
        csv_s,
    ]);
    let offline = events(&env.ok(&["diagnose", csv_s, "--json"]));
    assert!(!offline.is_empty(), "the feed raises nothing offline");
    let name = unique_name("starved");
    let args = [
        "start", "--speed", "max", "--json", "--name", &name, "--input", csv_s,
    ];
    let mut g = spawn_group(&env, &name, &args);
    let launcher = g.0.id();
    // The aggregator held before its ports exist; the launcher spawns the rest (the source
    // last) and looks at the bus, then is stopped: it has never seen the alarm publisher.
    let aggregator = wait_child(launcher, "aggregator");
    kill(aggregator, Signal::SIGSTOP).unwrap();
    wait_child(launcher, "source");
    std::thread::sleep(Duration::from_millis(300));
    let pid = nix::unistd::Pid::from_raw(launcher as i32);
    kill(pid, Signal::SIGSTOP).unwrap();
    kill(aggregator, Signal::SIGCONT).unwrap();
    std::thread::sleep(Duration::from_secs(6));
    kill(pid, Signal::SIGCONT).unwrap();
    let (st, out, err) = wait_outputs(&mut g, Duration::from_secs(60));
    assert!(st.success(), "{err}");
    assert_eq!(events(&out), offline, "live and offline events differ");
    std::thread::sleep(Duration::from_millis(100));
    assert_nothing_left(&name, &[]);
}
