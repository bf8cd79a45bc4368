//! The secured fleet link, with the real processes on loopback: a CA and certificates
//! from `launcher fleet-certs`, `launcher router --config` with TLS and access control,
//! a rig's pipeline whose bridge connects over TLS, desks' `launcher tail --remote` and
//! `launcher ack --remote`. Zenoh sessions the test opens itself (through
//! `tms_bridge::link`, as the processes do) play a forging desk and a rig.
//!
//! - a desk with its certificate tails the rig's alarms, equal to the rig's alarm log;
//!   a desk with a certificate of another CA, a TLS client without a certificate and a
//!   plain-TCP client get nothing;
//! - a desk's put on a rig's alarm key never reaches a reader, nor a rig's put under
//!   another rig's key, while the rig's own put does;
//! - `launcher ack --remote` reaches the rig: its operator-actions.jsonl records the
//!   action with the desk's identity; a desk cannot put an action as another desk.

mod common;
use common::{
    assert_nothing_left, finish, free_port, spawn_group, status_json, unique_name, wait_exit, Env,
    Group, Kid,
};
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use tms_bridge::zenoh::{self, Wait};

/// A fleet on loopback: certificates for one rig and two desks, and its router.
struct Fleet {
    env: Env,
    certs: PathBuf,
    port: u16,
    /// `tls/127.0.0.1:PORT`.
    ep: String,
    rig: String,
    _router: Kid,
}

impl Fleet {
    fn new(tag: &str) -> Self {
        let env = Env::new();
        let rig = unique_name(tag);
        let certs = env.run_dir.path().join("certs");
        let c = certs.to_str().unwrap();
        env.ok(&[
            "fleet-certs",
            "--out",
            c,
            "--rig",
            &rig,
            "--desk",
            "alice",
            "--desk",
            "bob",
        ]);
        // Another fleet's CA, with a desk of the same name.
        let other = env.run_dir.path().join("other");
        env.ok(&[
            "fleet-certs",
            "--out",
            other.to_str().unwrap(),
            "--desk",
            "alice",
        ]);
        let port = free_port();
        let ep = format!("tls/127.0.0.1:{port}");
        let cfg = env.run_dir.path().join("router.toml");
        std::fs::write(
            &cfg,
            format!(
                "[fleet.tls]\nca = \"certs/ca.pem\"\ncert = \"certs/router.pem\"\nkey = \"certs/router.key\"\n\
                 [router]\nlisten = [\"{ep}\"]\nrigs = [\"{rig}\"]\ndesks = [\"alice\", \"bob\"]\n"
            ),
        )
        .unwrap();
        let log = std::fs::File::create(env.run_dir.path().join("router.log")).unwrap();
        let router = Kid(env
            .cmd(&["router", "--config", cfg.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap());
        let t0 = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "router did not listen: {}",
                std::fs::read_to_string(env.run_dir.path().join("router.log")).unwrap()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Fleet {
            env,
            certs,
            port,
            ep,
            rig,
            _router: router,
        }
    }

    /// A party's TLS files: the fleet's CA (or `ca`), its own certificate and key.
    fn tls(&self, stem: &str, ca: Option<&Path>) -> tms_config::TlsFiles {
        tms_config::TlsFiles {
            ca: ca.map_or_else(|| self.certs.join("ca.pem"), Path::to_path_buf),
            cert: self.certs.join(format!("{stem}.pem")),
            key: self.certs.join(format!("{stem}.key")),
        }
    }

    /// A config file with `[fleet.tls]` of `tls` and `extra` before it.
    fn config(&self, file: &str, tls: &tms_config::TlsFiles, extra: &str) -> PathBuf {
        let path = self.env.run_dir.path().join(file);
        std::fs::write(
            &path,
            format!(
                "{extra}[fleet.tls]\nca = {:?}\ncert = {:?}\nkey = {:?}\n",
                tls.ca, tls.cert, tls.key
            ),
        )
        .unwrap();
        path
    }

    fn desk_config(&self, desk: &str) -> PathBuf {
        self.config(
            &format!("desk-{desk}.toml"),
            &self.tls(&format!("desk-{desk}"), None),
            "",
        )
    }

    fn rig_config(&self) -> PathBuf {
        self.config(
            "rig.toml",
            &self.tls(&format!("rig-{}", self.rig), None),
            &format!("[bridge]\nenabled = true\nconnect = [\"{}\"]\n", self.ep),
        )
    }

    /// A client session of our own, configured as the desks' are.
    fn session(&self, tls: &tms_config::TlsFiles) -> zenoh::Session {
        let connect = [self.ep.clone()];
        let c = tms_bridge::link::zenoh_config(&tms_bridge::link::Link {
            role: tms_bridge::link::Role::Client,
            connect: &connect,
            listen: &[],
            scouting: false,
            tls: Some(tls),
            acl: None,
            connect_key: "test",
            listen_key: "test",
        })
        .unwrap();
        tms_bridge::open(c).unwrap()
    }

    /// `launcher tail --remote` with `args` after it, its stdout lines on a channel, its
    /// stderr in `<label>.log` of the run dir.
    fn tail(&self, label: &str, args: &[&str]) -> (Kid, mpsc::Receiver<String>) {
        let mut all = vec!["tail", "--remote"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--pipeline", &self.rig, "--follow", "--json"]);
        let mut child = self
            .env
            .cmd(&all)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(self.log(label)).unwrap())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        (Kid(child), rx)
    }

    fn start(&self, args: &[&str]) -> Group {
        let cfg = self.rig_config();
        let mut all = vec![
            "start",
            "--config",
            cfg.to_str().unwrap(),
            "--name",
            &self.rig,
        ];
        all.extend_from_slice(args);
        all.push("--json");
        spawn_group(&self.env, &self.rig, &all)
    }

    /// Waits until the pipeline's six processes and its bridge run; returns the pids.
    fn wait_running(&self) -> Vec<u32> {
        let t0 = Instant::now();
        loop {
            if let Some(v) = status_json(&self.env, &self.rig) {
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
                "pipeline did not come up"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn log(&self, label: &str) -> PathBuf {
        self.env.run_dir.path().join(format!("{label}.log"))
    }

    fn run_file(&self, name: &str) -> PathBuf {
        self.env.run_dir.path().join(&self.rig).join(name)
    }
}

fn json_lines(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Every sample a subscriber of `session` on `key` receives, as text.
fn collect(
    session: &zenoh::Session,
    key: &str,
) -> (zenoh::pubsub::Subscriber<()>, Arc<Mutex<Vec<String>>>) {
    let got = Arc::new(Mutex::new(Vec::new()));
    let g = Arc::clone(&got);
    let sub = session
        .declare_subscriber(key.to_string())
        .callback(move |s| {
            let text = String::from_utf8_lossy(&s.payload().to_bytes()).to_string();
            g.lock().unwrap().push(text);
        })
        .wait()
        .unwrap();
    (sub, got)
}

#[test]
fn a_desk_with_its_certificate_tails_the_rig_and_strangers_get_nothing() {
    let f = Fleet::new("tls-tail");
    let desk = f.desk_config("alice");
    let (mut tail, rx) = f.tail("tail-alice", &[&f.ep, "--config", desk.to_str().unwrap()]);
    // Strangers: a desk certificate of another CA (the same name, and the fleet's CA to
    // check the router by), no certificate at all, and plain TCP.
    let other = f.env.run_dir.path().join("other");
    let foreign = f.config(
        "foreign.toml",
        &tms_config::TlsFiles {
            ca: f.certs.join("ca.pem"),
            cert: other.join("desk-alice.pem"),
            key: other.join("desk-alice.key"),
        },
        "",
    );
    let (mut foreign_tail, foreign_rx) = f.tail(
        "tail-foreign",
        &[&f.ep, "--config", foreign.to_str().unwrap()],
    );
    let plain_ep = format!("tcp/127.0.0.1:{}", f.port);
    let (mut plain_tail, plain_rx) = f.tail("tail-plain", &[&plain_ep]);
    // A TLS client that checks the router but shows no certificate of its own: it never
    // connects (its open gives up after the desks' connect timeout).
    let no_cert = std::thread::spawn({
        let connect = [f.ep.clone()];
        let tls = f.tls("desk-bob", None);
        move || {
            let mut c = tms_bridge::link::zenoh_config(&tms_bridge::link::Link {
                role: tms_bridge::link::Role::Client,
                connect: &connect,
                listen: &[],
                scouting: false,
                tls: Some(&tls),
                acl: None,
                connect_key: "test",
                listen_key: "test",
            })
            .unwrap();
            c.insert_json5("transport/link/tls/enable_mtls", "false")
                .unwrap();
            match tms_bridge::open(c) {
                Ok(s) => {
                    let connected = tms_bridge::connected(&s);
                    let _ = s.close().wait();
                    Err(format!("opened a session (connected: {connected})"))
                }
                Err(e) => Ok(e.to_string()),
            }
        }
    });
    let mut g = f.start(&[
        "--speed",
        "2",
        "--duration",
        "12",
        "--fault",
        "2",
        "--inject-at",
        "6",
    ]);
    let pids = f.wait_running();
    // Queries pass too: the desk's status of the rig, through the router's rules.
    let status: Value = serde_json::from_str(&f.env.ok(&[
        "status",
        "--remote",
        &f.ep,
        "--config",
        desk.to_str().unwrap(),
        "--pipeline",
        &f.rig,
        "--json",
    ]))
    .unwrap();
    let p = &status["pipelines"][0];
    assert_eq!(p["pipeline"], f.rig.as_str(), "{status}");
    assert_eq!(p["processes"].as_array().unwrap().len(), 7, "{status}");
    let mut lines: Vec<Value> = Vec::new();
    let t0 = Instant::now();
    while !lines.iter().any(|v| v["event"] == "end_of_stream") {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "no end of stream: {lines:#?}"
        );
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(200)) {
            lines.push(serde_json::from_str(&l).unwrap());
        }
    }
    let out = finish(&mut g);
    assert!(tail.stop().success());
    // The rig's journal lines of its detection events, and the tail's without the
    // bridge's envelope.
    let local: Vec<Value> = common::journal_of(&f.env, &f.rig)
        .into_iter()
        .filter(|v| matches!(v["event"].as_str(), Some("raise" | "clear" | "estimate")))
        .collect();
    assert!(!local.is_empty(), "the rig raised nothing: {out}");
    let remote: Vec<Value> = lines
        .iter()
        .filter(|v| matches!(v["event"].as_str(), Some("raise" | "clear" | "estimate")))
        .map(|v| {
            let mut v = v.clone();
            let o = v.as_object_mut().unwrap();
            for k in ["host", "session", "bridge_seq", "t_pub_mono_ns"] {
                o.remove(k);
            }
            v
        })
        .collect();
    assert_eq!(remote, local, "the TLS tail differs from the rig's journal");
    assert_eq!(remote[0]["fault"], 2);

    // The strangers saw none of it: each gave up, refused at the TLS handshake.
    let foreign_st = foreign_tail.stop();
    let plain_st = plain_tail.stop();
    let foreign_lines: Vec<String> = foreign_rx.try_iter().collect();
    let plain_lines: Vec<String> = plain_rx.try_iter().collect();
    assert!(
        foreign_lines.is_empty(),
        "another CA's desk got {foreign_lines:?}"
    );
    assert!(
        plain_lines.is_empty(),
        "a plain-TCP client got {plain_lines:?}"
    );
    for (st, label) in [(foreign_st, "tail-foreign"), (plain_st, "tail-plain")] {
        let err = std::fs::read_to_string(f.log(label)).unwrap();
        assert!(
            !st.success() && err.contains("not connected"),
            "{label}: {err}"
        );
    }
    no_cert.join().unwrap().unwrap();
    assert_nothing_left(&f.rig, &pids);
}

#[test]
fn a_desk_cannot_publish_alarms_nor_a_rig_under_another_rig() {
    let f = Fleet::new("tls-forge");
    let reader = f.session(&f.tls("desk-bob", None));
    let rig = f.session(&f.tls(&format!("rig-{}", f.rig), None));
    let forger = f.session(&f.tls("desk-alice", None));
    assert!(tms_bridge::wait_connected(&reader, Duration::from_secs(10)));
    assert!(tms_bridge::wait_connected(&rig, Duration::from_secs(10)));
    assert!(tms_bridge::wait_connected(&forger, Duration::from_secs(10)));
    let (_sub, got) = collect(&reader, "tms/*/alarms");
    let own = format!("tms/{}/alarms", f.rig);
    // The rig's own put reaches the reader (once the route is in place).
    let t0 = Instant::now();
    while !got.lock().unwrap().iter().any(|s| s == "control-0") {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the rig's own alarm never arrived"
        );
        rig.put(own.clone(), "control-0").wait().unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    // Forgeries: a desk on the rig's alarm key; the rig under another rig's key.
    for _ in 0..5 {
        forger.put(own.clone(), "forged-by-desk").wait().unwrap();
        rig.put("tms/rig-other/alarms", "forged-by-rig")
            .wait()
            .unwrap();
    }
    std::thread::sleep(Duration::from_millis(300));
    rig.put(own.clone(), "control-1").wait().unwrap();
    let t0 = Instant::now();
    while !got.lock().unwrap().iter().any(|s| s == "control-1") {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the second control never arrived"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    let seen = got.lock().unwrap().clone();
    assert!(
        seen.iter().all(|s| s.starts_with("control-")),
        "a forged alarm passed: {seen:?}"
    );
    for s in [reader, rig, forger] {
        let _ = s.close().wait();
    }
}

#[test]
fn a_remote_ack_reaches_the_rig_with_the_desks_identity() {
    let f = Fleet::new("tls-ack");
    let mut g = f.start(&["--speed", "1", "--duration", "30", "--fault", "none"]);
    let pids = f.wait_running();
    // A desk putting an action in another desk's name: the router drops it.
    let forger = f.session(&f.tls("desk-alice", None));
    assert!(tms_bridge::wait_connected(&forger, Duration::from_secs(10)));
    let forged = serde_json::json!({
        "event": "operator_action", "id": "forged1", "action": "ack", "rig": f.rig,
        "fault": 4, "desk": "bob", "sent_unix_ms": 1,
    });
    for _ in 0..5 {
        forger
            .put(format!("tms/{}/operator/bob", f.rig), forged.to_string())
            .wait()
            .unwrap();
    }
    let _ = forger.close().wait();
    let desk = f.desk_config("alice");
    let out = f.env.ok(&[
        "ack",
        "--remote",
        &f.ep,
        "--config",
        desk.to_str().unwrap(),
        "--name",
        &f.rig,
        "coolant-leak",
        "--comment",
        "seen; crew informed",
        "--timeout",
        "10",
        "--json",
    ]);
    let receipt: Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(receipt["accepted"], true, "{receipt}");
    assert_eq!(receipt["desk"], "alice");
    // The bridge hands it to the aggregator, which journals it as the desk's (here
    // refused or not, by the alarm's state: journaled either way, with who).
    let t0 = std::time::Instant::now();
    loop {
        let lines = common::journal_of(&f.env, &f.rig);
        if lines
            .iter()
            .any(|l| l["event"] == "ack" && l.to_string().contains("desk:alice"))
        {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the remote ack is not in the rig's journal: {lines:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // A desk's certificate cannot be told to be someone else.
    let bad = f.env.output(&[
        "ack",
        "--remote",
        &f.ep,
        "--config",
        desk.to_str().unwrap(),
        "--name",
        &f.rig,
        "4",
        "--desk",
        "bob",
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("desk:alice"));
    let lines = json_lines(&f.run_file("operator-actions.jsonl"));
    f.env.ok(&["stop", "--name", &f.rig]);
    let _ = wait_exit(&mut g, Duration::from_secs(30));
    assert_eq!(lines.len(), 1, "{lines:#?}");
    let l = &lines[0];
    assert_eq!(l["identity"], "desk:alice");
    assert_eq!(l["link"], "tls");
    assert_eq!(l["action"]["action"], "ack");
    assert_eq!(l["action"]["fault"], 4);
    assert_eq!(l["action"]["desk"], "alice");
    assert_eq!(l["action"]["comment"], "seen; crew informed");
    assert_eq!(l["time"], receipt["time"]);
    assert!(l["time"].as_str().unwrap().ends_with('Z'));
    let bridge_log = std::fs::read_to_string(f.run_file("logs/bridge.log")).unwrap_or_default();
    assert!(
        bridge_log.contains("operator action recorded"),
        "{bridge_log}"
    );
    assert_nothing_left(&f.rig, &pids);
}

/// Plain TCP to another host is warned about, naming the key; TLS without certificates
/// is an error naming it.
#[test]
fn plain_tcp_beyond_loopback_is_warned_about_and_tls_needs_certificates() {
    let env = Env::new();
    // TEST-NET-1: nothing answers; the status query times out after 2 s.
    let out = env.output(&["status", "--remote", "tcp/192.0.2.1:7447"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--remote[0]") && err.contains("plain TCP"),
        "{err}"
    );
    let out = env.output(&["status", "--remote", "tcp/127.0.0.1:1"]);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("plain TCP"));
    let out = env.output(&["tail", "--remote", "tls/127.0.0.1:1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("needs [fleet.tls]"));
    let cfg = env.run_dir.path().join("rig.toml");
    std::fs::write(
        &cfg,
        "[bridge]\nenabled = true\nconnect = [\"tls/router:7447\"]\n",
    )
    .unwrap();
    let out = env.output(&[
        "start",
        "--config",
        cfg.to_str().unwrap(),
        "--name",
        "tls-bad",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bridge.connect[0]") && err.contains("[fleet.tls]"),
        "{err}"
    );
}

/// User + system CPU time of a process so far [s] (`/proc/<pid>/stat`, USER_HZ = 100).
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let rest: Vec<&str> = stat
        .rsplit_once(')')
        .unwrap()
        .1
        .split_whitespace()
        .collect();
    let ticks: u64 = rest[11].parse::<u64>().unwrap() + rest[12].parse::<u64>().unwrap();
    ticks as f64 / 100.0
}

/// One measured run: the test plays the aggregator of pipeline `name` and publishes
/// `n` alarm events at 500/s on its bus; the bridge forwards them through the router to
/// a remote tail (`tail_args`). Prints latency (the event's `t_pub_mono_ns` to the
/// moment this test reads the tail's line) and the CPU of bridge, router and tail.
fn measure(label: &str, env: &Env, name: &str, cfg: &Path, router_pid: u32, tail_args: &[&str]) {
    use tms_bus_schema::bus::{self, ServicePortFactory};
    use tms_bus_schema::clock::monotonic_ns;
    use tms_bus_schema::{alarm_kind, AlarmMsg, Bus};
    const N: u64 = 5000;
    const WARM: u64 = 50;
    let bus = Bus::open(name, "bench-aggregator").unwrap();
    let alarms = bus.alarms().unwrap();
    let publisher = bus::publisher(&alarms, "alarms").unwrap();
    let wake = bus::notifier(&bus.event("alarms").unwrap(), "alarms").unwrap();
    let mut all = vec!["tail", "--remote"];
    all.extend_from_slice(tail_args);
    all.extend_from_slice(&["--pipeline", name, "--follow", "--json"]);
    let mut child = env
        .cmd(&all)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send((monotonic_ns(), line)).is_err() {
                break;
            }
        }
    });
    let mut tail = Kid(child);
    let log =
        std::fs::File::create(env.run_dir.path().join(format!("bridge-{label}.log"))).unwrap();
    let mut bridge = Kid(env
        .cmd(&[
            "service",
            "bridge",
            "--name",
            name,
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
    std::thread::sleep(Duration::from_millis(1000));
    let send = |seq: u64| {
        let kind = if seq.is_multiple_of(2) {
            alarm_kind::RAISE
        } else {
            alarm_kind::CLEAR
        };
        let m = AlarmMsg {
            event_seq: seq,
            k: seq,
            t_s: seq as f64 * 0.002,
            kind,
            fault: u32::from(kind == alarm_kind::RAISE),
            observers: u32::from(kind == alarm_kind::RAISE),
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
    let mut got: Vec<(u64, Value)> = Vec::new();
    for seq in 0..WARM {
        send(seq);
        std::thread::sleep(Duration::from_millis(20));
    }
    let t0 = Instant::now();
    while got.len() < WARM as usize {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{label} warm-up: {got:?}"
        );
        if let Ok((t, l)) = rx.recv_timeout(Duration::from_millis(100)) {
            got.push((t, serde_json::from_str(&l).unwrap()));
        }
    }
    let pids = [bridge.0.id(), router_pid, tail.0.id()];
    let cpu0: Vec<f64> = pids.iter().map(|&p| cpu_s(p)).collect();
    let w0 = Instant::now();
    let period = Duration::from_micros(2000);
    for i in 0..N {
        let at = w0 + period * i as u32;
        if let Some(d) = at.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        send(WARM + i);
    }
    let wall = w0.elapsed().as_secs_f64();
    let cpu: Vec<f64> = pids
        .iter()
        .zip(&cpu0)
        .map(|(&p, c0)| cpu_s(p) - c0)
        .collect();
    let t0 = Instant::now();
    while got.len() < (WARM + N) as usize && t0.elapsed() < Duration::from_secs(30) {
        if let Ok((t, l)) = rx.recv_timeout(Duration::from_millis(100)) {
            got.push((t, serde_json::from_str(&l).unwrap()));
        }
    }
    tail.stop();
    bridge.stop();
    drop(wake);
    drop(publisher);
    drop(alarms);
    drop(bus);
    tms_bus_schema::remove_files(name);
    let seqs: Vec<u64> = got
        .iter()
        .map(|(_, v)| v["event_seq"].as_u64().unwrap())
        .collect();
    assert_eq!(
        seqs,
        (0..WARM + N).collect::<Vec<_>>(),
        "{label}: lost or out of order"
    );
    let mut lat_us: Vec<f64> = got[WARM as usize..]
        .iter()
        .map(|(t, v)| (t - v["t_pub_mono_ns"].as_u64().unwrap()) as f64 * 1e-3)
        .collect();
    lat_us.sort_by(f64::total_cmp);
    let q = |p: f64| lat_us[((lat_us.len() as f64 * p) as usize).min(lat_us.len() - 1)];
    let pct = |c: f64| 100.0 * c / wall;
    println!(
        "FLEET {label}: {} events at 500/s, latency aggregator publish -> remote tail line p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; CPU % of a core: bridge {:.2}, router {:.2}, tail {:.2} (over {wall:.1} s)",
        lat_us.len(),
        q(0.5),
        q(0.99),
        q(0.999),
        lat_us[lat_us.len() - 1],
        pct(cpu[0]),
        pct(cpu[1]),
        pct(cpu[2]),
    );
    assert_nothing_left(name, &pids[..1]);
}

/// Plain TCP and TLS through the same kind of router, one after the other, on loopback.
#[test]
#[ignore = "a measurement (about 40 s); run with -- --ignored --nocapture"]
fn fleet_latency_and_cpu_tcp_vs_tls() {
    let runs: usize = std::env::var("FLEET_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    for run in 0..runs {
        // Plain TCP: a router of old on a port of its own.
        let env = Env::new();
        let port = free_port();
        let tcp = format!("tcp/127.0.0.1:{port}");
        let mut router = Kid(env
            .cmd(&["router", "--listen", &tcp])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap());
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            std::thread::sleep(Duration::from_millis(20));
        }
        let name = unique_name("bench-tcp");
        let cfg = env.run_dir.path().join("tcp.toml");
        std::fs::write(
            &cfg,
            format!("[bridge]\nenabled = true\nconnect = [\"{tcp}\"]\n"),
        )
        .unwrap();
        measure(
            &format!("tcp run {run}"),
            &env,
            &name,
            &cfg,
            router.0.id(),
            &[&tcp],
        );
        router.stop();

        let f = Fleet::new("bench-tls");
        let desk = f.desk_config("alice");
        let cfg = f.rig_config();
        let router_pid = f._router.0.id();
        measure(
            &format!("tls run {run}"),
            &f.env,
            &f.rig,
            &cfg,
            router_pid,
            &[&f.ep, "--config", desk.to_str().unwrap()],
        );
    }
}
