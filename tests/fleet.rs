//! The fleet view over Zenoh, with the real processes: two pipelines with different
//! names, each with its bridge, a Zenoh router (`launcher router`) and a remote tail, in
//! separate processes that talk only over Zenoh on loopback TCP (different pipelines
//! share no iceoryx2 service). Faults of both arrive at the remote tail, tagged with
//! their pipeline, in order, none lost (compared with each pipeline's own alarm log); a
//! bridge SIGKILLed mid-run is restarted by the launcher, and the remote tail reports
//! the gap and recovers what it missed; so it does after a link outage (the router
//! stopped and started again).
//!
//! `fleet_latency_and_bridge_cpu` (ignored; run it with `--release -- --ignored
//! --nocapture`) measures an alarm's latency from the aggregator's publish to the remote
//! tail and the bridge's CPU at 500 alarm events/s.

mod common;
use common::{
    assert_nothing_left, finish, free_port, pid_of, spawn_group, status_json, unique_name, Env,
    Group, Kid,
};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// `launcher router` on a free loopback port; returns it and its endpoint.
fn router(env: &Env) -> (Kid, String) {
    router_on(env, free_port())
}

fn router_on(env: &Env, port: u16) -> (Kid, String) {
    let ep = format!("tcp/127.0.0.1:{port}");
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(env.run_dir.path().join("router.log"))
        .unwrap();
    let kid = Kid(env
        .cmd(&["router", "--listen", &ep])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap());
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "router did not listen"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    (kid, ep)
}

/// `launcher tail --remote EP --pipeline GLOB --follow --json`: its lines, each with the
/// CLOCK_MONOTONIC time it was read at.
fn remote_tail(env: &Env, ep: &str, glob: &str) -> (Kid, mpsc::Receiver<(u64, String)>) {
    let mut child = env
        .cmd(&[
            "tail",
            "--remote",
            ep,
            "--pipeline",
            glob,
            "--follow",
            "--json",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx
                .send((tms_bus_schema::clock::monotonic_ns(), line))
                .is_err()
            {
                break;
            }
        }
    });
    (Kid(child), rx)
}

/// A config with the bridge on, connecting to `ep`.
fn fleet_config(env: &Env, ep: &str) -> PathBuf {
    let path = env.run_dir.path().join("fleet.toml");
    std::fs::write(
        &path,
        format!("[bridge]\nenabled = true\nconnect = [\"{ep}\"]\n"),
    )
    .unwrap();
    path
}

fn start(env: &Env, name: &str, cfg: &Path, fault: &str, duration_s: &str, inject: &str) -> Group {
    spawn_group(
        env,
        name,
        &[
            "start",
            "--config",
            cfg.to_str().unwrap(),
            "--name",
            name,
            "--speed",
            "2",
            "--duration",
            duration_s,
            "--fault",
            fault,
            "--inject-at",
            inject,
            "--json",
        ],
    )
}

/// Waits until the pipeline's six processes and its bridge run; returns the pids.
fn wait_running_with_bridge(env: &Env, name: &str) -> Vec<u32> {
    let t0 = Instant::now();
    loop {
        if let Some(v) = status_json(env, name) {
            let procs = v["processes"].as_array().unwrap();
            if procs.len() == 7 && procs.iter().all(|p| p["state"] == "running") {
                return procs
                    .iter()
                    .map(|p| p["pid"].as_u64().unwrap() as u32)
                    .collect();
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "pipeline {name} did not come up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Collects the tail's lines until each pipeline's end of stream came.
fn until_ends(rx: &mpsc::Receiver<(u64, String)>, names: &[&str], into: &mut Vec<Value>) {
    let t0 = Instant::now();
    let ended = |lines: &Vec<Value>, n: &str| {
        lines
            .iter()
            .any(|v| v["event"] == "end_of_stream" && v["pipeline"] == n)
    };
    while !names.iter().all(|n| ended(into, n)) {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no end of stream from all of {names:?}: {into:#?}"
        );
        if let Ok((_, l)) = rx.recv_timeout(Duration::from_millis(200)) {
            into.push(serde_json::from_str(&l).expect("tail line is JSON"));
        }
    }
}

/// The detection events (raise, clear, estimate) of pipeline `name`'s journal, as its
/// journal lines.
fn alarm_log(env: &Env, name: &str) -> Vec<Value> {
    common::journal_of(env, name)
        .into_iter()
        .filter(|v| matches!(v["event"].as_str(), Some("raise" | "clear" | "estimate")))
        .collect()
}

/// The alarm events (raise, clear, estimate) the remote tail printed for `name`, and
/// the same without the bridge's envelope: the local journal line.
fn remote_alarms(lines: &[Value], name: &str) -> (Vec<Value>, Vec<Value>) {
    let with: Vec<Value> = lines
        .iter()
        .filter(|v| {
            v["pipeline"] == name
                && matches!(v["event"].as_str(), Some("raise" | "clear" | "estimate"))
        })
        .cloned()
        .collect();
    let bare = with
        .iter()
        .map(|v| {
            let mut v = v.clone();
            let o = v.as_object_mut().unwrap();
            for k in ["host", "session", "bridge_seq", "t_pub_mono_ns"] {
                assert!(o.remove(k).is_some(), "no `{k}` in a remote alarm");
            }
            v
        })
        .collect();
    (with, bare)
}

/// Alarm events in event_seq order (the journal's health lines take numbers between
/// them).
fn assert_in_order(with: &[Value], name: &str) {
    let seqs: Vec<u64> = with
        .iter()
        .map(|v| v["event_seq"].as_u64().unwrap())
        .collect();
    assert!(
        seqs.windows(2).all(|w| w[0] < w[1]),
        "{name}: event_seq not in order: {seqs:?}"
    );
}

#[test]
fn two_pipelines_reach_one_remote_tail_tagged_in_order_none_lost() {
    let env = Env::new();
    let (mut router, ep) = router(&env);
    let (mut tail, rx) = remote_tail(&env, &ep, "fleet-*");
    let cfg = fleet_config(&env, &ep);
    let a = unique_name("fleet-a");
    let b = unique_name("fleet-b");
    let mut ga = start(&env, &a, &cfg, "2", "12", "6");
    let mut gb = start(&env, &b, &cfg, "4", "12", "6");
    let pa = wait_running_with_bridge(&env, &a);
    let pb = wait_running_with_bridge(&env, &b);
    let mut lines = Vec::new();
    until_ends(&rx, &[&a, &b], &mut lines);
    let out_a = finish(&mut ga);
    let out_b = finish(&mut gb);
    assert!(tail.stop().success());
    router.stop();

    assert!(
        !lines.iter().any(|v| v["event"] == "gap"),
        "gap on a healthy link: {lines:#?}"
    );
    for (name, fault, out) in [(&a, 2, &out_a), (&b, 4, &out_b)] {
        let (with, bare) = remote_alarms(&lines, name);
        let local = alarm_log(&env, name);
        assert!(!local.is_empty(), "{name} raised nothing: {out}");
        assert_eq!(
            bare, local,
            "{name}: remote events differ from its alarm log"
        );
        assert_in_order(&with, name);
        assert_eq!(with[0]["fault"], fault, "{name}: {with:#?}");
        assert!(with
            .iter()
            .all(|v| v["host"].as_str().is_some_and(|h| !h.is_empty())));
        // Bridge sequence numbers: one session, consecutive.
        let s0 = &with[0]["session"];
        assert!(with.iter().all(|v| &v["session"] == s0));
        let bs: Vec<u64> = with
            .iter()
            .map(|v| v["bridge_seq"].as_u64().unwrap())
            .collect();
        assert!(bs.windows(2).all(|w| w[1] == w[0] + 1), "{bs:?}");
    }
    assert_nothing_left(&a, &pa);
    assert_nothing_left(&b, &pb);
}

#[test]
fn a_bridge_killed_mid_run_is_a_gap_the_remote_tail_recovers() {
    let env = Env::new();
    let (mut router, ep) = router(&env);
    let cfg = fleet_config(&env, &ep);
    let name = unique_name("fleet-kill");
    let (mut tail, rx) = remote_tail(&env, &ep, &name);
    // The fault at 14 s of feed, the bridge stopped at 5 s (by the feed's clock: start-up
    // under load varies): its alarm comes while the bridge is stopped, and the bridge is
    // killed with it undelivered.
    let mut g = start(&env, &name, &cfg, "3", "24", "14");
    let pids = wait_running_with_bridge(&env, &name);
    let bridge = pid_of(&env, &name, "bridge");
    common::wait_source_at(&env, &name, 2500);
    assert!(
        alarm_log(&env, &name).is_empty(),
        "an alarm before the fault"
    );
    kill(Pid::from_raw(bridge as i32), Signal::SIGSTOP).unwrap();
    let t0 = Instant::now();
    while alarm_log(&env, &name).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(30), "no alarm");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));
    kill(Pid::from_raw(bridge as i32), Signal::SIGKILL).unwrap();
    // The launcher restarts it.
    let t0 = Instant::now();
    loop {
        let v = status_json(&env, &name).expect("status");
        let b = v["processes"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == "bridge")
            .cloned()
            .unwrap();
        if b["restarts"] == 1 && b["pid"].as_u64() != Some(bridge as u64) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "bridge not restarted: {v}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut lines = Vec::new();
    until_ends(&rx, &[&name], &mut lines);
    let out = finish(&mut g);
    assert!(tail.stop().success());
    router.stop();

    let gap = lines
        .iter()
        .find(|v| v["event"] == "gap")
        .unwrap_or_else(|| panic!("no gap reported: {lines:#?}"));
    assert_eq!(gap["pipeline"], name.as_str());
    let first_alarm = alarm_log(&env, &name)[0]["event_seq"].clone();
    assert!(gap["missed"][0].as_u64() <= first_alarm.as_u64(), "{gap}");
    assert!(gap["missed"][1].as_u64() >= first_alarm.as_u64(), "{gap}");
    assert!(gap["recovered"].as_u64().unwrap() >= 1, "{gap}");
    assert_eq!(gap["lost"], 0, "{gap}");
    assert!(
        lines
            .iter()
            .any(|v| v["event"] == "session" && v["pipeline"] == name.as_str()),
        "the new bridge session is not reported: {lines:#?}"
    );
    let (with, bare) = remote_alarms(&lines, &name);
    let local = alarm_log(&env, &name);
    assert_eq!(
        bare, local,
        "remote events differ from the alarm log: {out}"
    );
    assert_in_order(&with, &name);
    assert_eq!(with[0]["fault"], 3);
    assert_nothing_left(&name, &pids);
    // The killed bridge is gone too.
    assert!(
        !Path::new(&format!("/proc/{bridge}/stat")).exists()
            || std::fs::read_to_string(format!("/proc/{bridge}/stat"))
                .is_ok_and(|s| s.contains(") Z"))
    );
}

/// The link down (the router stopped) while an alarm is raised: the bridge keeps
/// running, and once the router is back the remote tail learns from the bridge's
/// announcement that it missed an event, reports the gap and fetches it.
#[test]
fn a_link_outage_is_a_gap_the_remote_tail_recovers() {
    let env = Env::new();
    let (mut router, ep) = router(&env);
    let port: u16 = ep.rsplit_once(':').unwrap().1.parse().unwrap();
    let cfg = fleet_config(&env, &ep);
    let name = unique_name("fleet-link");
    let (mut tail, rx) = remote_tail(&env, &ep, &name);
    // The fault at 14 s of feed, the router stopped at 5 s (by the feed's clock: start-up
    // under load varies), the end at 28 s: the bridge's reconnection (retried every 2 s at
    // most) comes well before the end.
    let mut g = start(&env, &name, &cfg, "1", "28", "14");
    let pids = wait_running_with_bridge(&env, &name);
    common::wait_source_at(&env, &name, 2500);
    assert!(
        alarm_log(&env, &name).is_empty(),
        "an alarm before the fault"
    );
    router.stop();
    let t0 = Instant::now();
    while alarm_log(&env, &name).is_empty() {
        assert!(t0.elapsed() < Duration::from_secs(30), "no alarm");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (mut router, _) = router_on(&env, port);
    let mut lines = Vec::new();
    until_ends(&rx, &[&name], &mut lines);
    finish(&mut g);
    tail.stop();
    router.stop();
    let gap = lines
        .iter()
        .find(|v| v["event"] == "gap")
        .unwrap_or_else(|| panic!("no gap reported: {lines:#?}"));
    let first_alarm = alarm_log(&env, &name)[0]["event_seq"].clone();
    assert!(gap["missed"][0].as_u64() <= first_alarm.as_u64(), "{gap}");
    assert!(gap["missed"][1].as_u64() >= first_alarm.as_u64(), "{gap}");
    assert_eq!(gap["lost"], 0, "{gap}");
    let (with, bare) = remote_alarms(&lines, &name);
    assert_eq!(bare, alarm_log(&env, &name));
    assert_in_order(&with, &name);
    assert_eq!(with[0]["fault"], 1);
    assert_nothing_left(&name, &pids);
}

#[test]
fn a_bad_endpoint_is_an_error_naming_the_key() {
    let env = Env::new();
    let cfg = env.run_dir.path().join("bad.toml");
    std::fs::write(
        &cfg,
        "[bridge]\nenabled = true\nconnect = [\"udp/10.0.0.1\"]\n",
    )
    .unwrap();
    let out = env.output(&["start", "--config", cfg.to_str().unwrap(), "--name", "bad"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bridge.connect[0]"), "{err}");
    let out = env.output(&["tail", "--remote", "tcp/localhost"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--remote[0]") && err.contains("port"), "{err}");
    let out = env.output(&["status", "--remote", "tcp/127.0.0.1:1", "--pipeline", "a/b"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--pipeline"));
}

/// User + system CPU time of a process so far [s] (`/proc/<pid>/stat`).
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let rest: Vec<&str> = stat
        .rsplit_once(')')
        .unwrap()
        .1
        .split_whitespace()
        .collect();
    let ticks: u64 = rest[11].parse::<u64>().unwrap() + rest[12].parse::<u64>().unwrap();
    // /proc counts in USER_HZ, 100 per second on Linux.
    ticks as f64 / 100.0
}

/// The test plays the aggregator: it publishes alarm events on the bus of a pipeline
/// whose bridge (`launcher service bridge`) forwards them through a router to a remote
/// tail, all on loopback. Latency: from the publish (the event's `t_pub_mono_ns`) to the
/// moment this test reads the tail's line. CPU: the bridge's, at 500 events/s.
#[test]
#[ignore = "a measurement (about 20 s); run with --release -- --ignored --nocapture"]
fn fleet_latency_and_bridge_cpu() {
    use tms_bus_schema::bus::{self, ServicePortFactory};
    use tms_bus_schema::clock::monotonic_ns;
    use tms_bus_schema::{alarm_kind, AlarmMsg, Bus};
    const N: u64 = 5000;
    const WARM: u64 = 50;
    let env = Env::new();
    let (mut router, ep) = router(&env);
    let name = unique_name("fleet-bench");
    let cfg = fleet_config(&env, &ep);
    let bus = Bus::open(&name, "bench-aggregator").unwrap();
    let alarms = bus.alarms().unwrap();
    let publisher = bus::publisher(&alarms, "alarms").unwrap();
    let wake = bus::notifier(&bus.event("alarms").unwrap(), "alarms").unwrap();
    let (mut tail, rx) = remote_tail(&env, &ep, &name);
    let log = std::fs::File::create(env.run_dir.path().join("bridge.log")).unwrap();
    let mut bridge = Kid(env
        .cmd(&[
            "service",
            "bridge",
            "--name",
            &name,
            "--config",
            cfg.to_str().unwrap(),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap());
    let t0 = Instant::now();
    while alarms.dynamic_config().number_of_subscribers() < 1 {
        assert!(t0.elapsed() < Duration::from_secs(20), "no bridge");
        bus::update_connections(&publisher);
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(500));
    let send = |seq: u64, kind: u32| {
        let m = AlarmMsg {
            event_seq: seq,
            k: seq,
            t_s: seq as f64 * 0.002,
            kind,
            fault: if kind == alarm_kind::RAISE { 1 } else { 0 },
            observers: if kind == alarm_kind::RAISE { 1 } else { 0 },
            live: 0xf,
            m: [2.0, 0.1, 0.1, 0.1],
            threshold: [1.0; 4],
            t_pub_ns: monotonic_ns(),
            ..AlarmMsg::default()
        };
        bus::update_connections(&publisher);
        bus::send(&publisher, m).unwrap();
        bus::notify(&wake);
    };
    let kind = |seq: u64| {
        if seq.is_multiple_of(2) {
            alarm_kind::RAISE
        } else {
            alarm_kind::CLEAR
        }
    };
    // Warm-up: the tail's first contact, the routes in place.
    let mut got: Vec<(u64, Value)> = Vec::new();
    for seq in 0..WARM {
        send(seq, kind(seq));
        std::thread::sleep(Duration::from_millis(20));
    }
    let t0 = Instant::now();
    while got.len() < WARM as usize {
        assert!(t0.elapsed() < Duration::from_secs(20), "warm-up: {got:?}");
        if let Ok((t, l)) = rx.recv_timeout(Duration::from_millis(100)) {
            got.push((t, serde_json::from_str(&l).unwrap()));
        }
    }
    // 500 events/s on an absolute schedule.
    let bridge_pid = bridge.0.id();
    let cpu0 = cpu_s(bridge_pid);
    let w0 = Instant::now();
    let period = Duration::from_micros(2000);
    for i in 0..N {
        let at = w0 + period * i as u32;
        if let Some(d) = at.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        send(WARM + i, kind(WARM + i));
    }
    let wall = w0.elapsed().as_secs_f64();
    let cpu = cpu_s(bridge_pid) - cpu0;
    let t0 = Instant::now();
    while got.len() < (WARM + N) as usize && t0.elapsed() < Duration::from_secs(30) {
        if let Ok((t, l)) = rx.recv_timeout(Duration::from_millis(100)) {
            got.push((t, serde_json::from_str(&l).unwrap()));
        }
    }
    tail.stop();
    bridge.stop();
    router.stop();
    drop(wake);
    drop(publisher);
    drop(alarms);
    drop(bus);
    tms_bus_schema::remove_files(&name);

    let seqs: Vec<u64> = got
        .iter()
        .map(|(_, v)| v["event_seq"].as_u64().unwrap())
        .collect();
    assert_eq!(
        seqs,
        (0..WARM + N).collect::<Vec<_>>(),
        "lost or out of order"
    );
    assert!(!got.iter().any(|(_, v)| v["event"] == "gap"));
    let mut lat_us: Vec<f64> = got[WARM as usize..]
        .iter()
        .map(|(t, v)| (t - v["t_pub_mono_ns"].as_u64().unwrap()) as f64 * 1e-3)
        .collect();
    lat_us.sort_by(f64::total_cmp);
    let q = |p: f64| lat_us[((lat_us.len() as f64 * p) as usize).min(lat_us.len() - 1)];
    println!(
        "FLEET latency aggregator publish -> remote tail line, {} events at 500/s over loopback TCP via a router: p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; bridge CPU {:.2} % of a core ({:.2} s CPU over {:.1} s)",
        lat_us.len(),
        q(0.5),
        q(0.99),
        q(0.999),
        lat_us[lat_us.len() - 1],
        100.0 * cpu / wall,
        cpu,
        wall
    );
    assert_nothing_left(&name, &[bridge_pid]);
}
