//! Operations (issue 16): the Prometheus endpoint against `launcher status`, and
//! systemd's notify protocol (READY, WATCHDOG, STOPPING) over a socket the test opens.

mod common;
use common::{unique_name, Env, Group};
use serde_json::Value;
use std::io::{Read, Write};
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `GET /metrics` over a plain socket (None while nothing listens).
fn scrape(port: u16) -> Option<String> {
    let mut c = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    c.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        c,
        "GET /metrics HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut text = String::new();
    c.read_to_string(&mut text).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    head.starts_with("HTTP/1.1 200").then(|| body.to_string())
}

/// The value of one series (`name{labels}`, labels in the order rendered), ignoring
/// the `pipeline` label every series carries.
fn value(text: &str, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    text.lines().filter(|l| !l.starts_with('#')).find_map(|l| {
        let (series, v) = l.rsplit_once(' ')?;
        let (n, rest) = series.split_once('{').unwrap_or((series, "}"));
        let ok = n == name
            && labels
                .iter()
                .all(|(k, val)| rest.contains(&format!("{k}=\"{val}\"")));
        ok.then(|| v.parse().ok()).flatten()
    })
}

fn process<'a>(status: &'a Value, name: &str) -> &'a Value {
    status["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .unwrap_or_else(|| panic!("no {name} in {status}"))
}

#[test]
fn the_metrics_endpoint_counts_what_status_counts() {
    let env = Env::new();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("f1.csv");
    env.ok(&[
        "simulate",
        "--out",
        s(&csv),
        "--fault",
        "1",
        "--seed",
        "31",
        "--inject-at",
        "5",
        "--duration",
        "7",
    ]);
    let lines = std::fs::read_to_string(&csv).unwrap();
    let samples = lines.lines().count() as u64 - 1;
    let port = free_port();
    let cfg = dir.path().join("metrics.toml");
    std::fs::write(&cfg, format!("[metrics]\nlisten = \"127.0.0.1:{port}\"\n")).unwrap();
    let name = unique_name("metrics");
    let mut child = {
        use std::os::unix::process::CommandExt;
        env.cmd(&[
            "start",
            "--config",
            s(&cfg),
            "--feed",
            "stdin",
            "--json",
            "--name",
            &name,
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap()
    };
    let mut stdin = child.stdin.take().unwrap();
    let group = Group(child, name.clone());
    stdin.write_all(lines.as_bytes()).unwrap();
    stdin.flush().unwrap();
    // Every sample decided (stdin kept open: the pipeline then idles), then a heartbeat
    // period for the counters to settle.
    let t0 = Instant::now();
    loop {
        let st = common::status_json(&env, &name);
        if st.is_some_and(|v| {
            v["processes"].as_array().is_some_and(|ps| {
                ps.len() == 6
                    && ps.iter().any(|p| {
                        p["name"] == "aggregator" && p["samples_in"].as_u64() == Some(samples)
                    })
            })
        }) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "not all samples through"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // The aggregator reads the heartbeats when it wakes: once the pipeline idles, once a
    // second (`qos::IDLE_HEARTBEAT_MS`). Compared until the two agree, or 10 s.
    let processes = [
        "source",
        "worker-1",
        "worker-2",
        "worker-3",
        "worker-4",
        "aggregator",
    ];
    let series = [
        ("tms_samples_in_total", "samples_in"),
        ("tms_samples_out_total", "samples_out"),
        ("tms_samples_lost_total", "lost"),
    ];
    let t0 = Instant::now();
    let (status, text) = loop {
        let status = common::status_json(&env, &name).expect("status");
        let text = scrape(port).expect("the aggregator serves /metrics");
        let differ = processes.iter().find_map(|p| {
            let st = process(&status, p);
            series.iter().find_map(|(series, field)| {
                let (m, s) = (
                    value(&text, series, &[("process", p)]),
                    st[field].as_u64().map(|v| v as f64),
                );
                (m != s).then(|| format!("{series} of {p}: {m:?} against status {s:?}"))
            })
        });
        match differ {
            None => break (status, text),
            Some(d) if t0.elapsed() > Duration::from_secs(10) => {
                panic!("{d}, 10 s after the stream: {text}")
            }
            Some(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    };
    for p in processes {
        let _ = process(&status, p);
        assert_eq!(
            value(&text, "tms_process_up", &[("process", p)]),
            Some(1.0),
            "{p}"
        );
        assert_eq!(
            value(&text, "tms_process_restarts_total", &[("process", p)]),
            Some(0.0)
        );
    }
    assert_eq!(
        value(&text, "tms_samples_decided_total", &[]),
        Some(samples as f64)
    );
    assert_eq!(
        value(&text, "tms_decision_latency_seconds_count", &[]),
        Some(samples as f64)
    );
    // The clog at 5 s raised; its own observer's statistic is over its threshold.
    assert!(value(&text, "tms_alarm_events_total", &[("kind", "raise")]).unwrap() >= 1.0);
    assert!(value(&text, "tms_alarms", &[("state", "unacknowledged")]).unwrap() >= 1.0);
    assert!(
        value(&text, "tms_observer_statistic_ratio", &[("observer", "1")]).unwrap() > 1.0,
        "{text}"
    );
    assert!(text.contains(&format!("pipeline=\"{name}\"")));
    // Prometheus's own linter, where it is installed (Debian's `prometheus`; .ci/run
    // installs it).
    if let Ok(mut lint) = std::process::Command::new("promtool")
        .args(["check", "metrics"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
    {
        lint.stdin
            .take()
            .unwrap()
            .write_all(text.as_bytes())
            .unwrap();
        let out = lint.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "promtool check metrics: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    } else {
        eprintln!("promtool not installed: the naming lint did not run");
    }
    drop(stdin);
    drop(group);
}

/// The notify socket a unit's process would be given.
struct NotifySocket {
    sock: UnixDatagram,
    path: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

impl NotifySocket {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let sock = UnixDatagram::bind(&path).unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        Self {
            sock,
            path,
            _dir: dir,
        }
    }

    /// `launcher ARGS` in its own process group, told this socket and a watchdog of
    /// `watchdog_usec`, as systemd would: its pid, and the group that cleans up after it.
    fn spawn(&self, env: &Env, name: &str, args: &[&str], watchdog_usec: &str) -> (u32, Group) {
        use std::os::unix::process::CommandExt;
        let child = env
            .cmd(args)
            .env("NOTIFY_SOCKET", &self.path)
            .env("WATCHDOG_USEC", watchdog_usec)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()
            .unwrap();
        (child.id(), Group(child, name.to_string()))
    }

    /// Every message that arrives within `d`.
    fn collect(&self, d: Duration) -> Vec<String> {
        let t0 = Instant::now();
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        while t0.elapsed() < d {
            if let Ok(n) = self.sock.recv(&mut buf) {
                out.push(String::from_utf8_lossy(&buf[..n]).into_owned());
            }
        }
        out
    }

    /// Waits up to `d` for a message holding `line`; the messages until then.
    fn wait_for(&self, line: &str, d: Duration) -> Option<Vec<String>> {
        let t0 = Instant::now();
        let mut seen = Vec::new();
        let mut buf = [0u8; 4096];
        while t0.elapsed() < d {
            if let Ok(n) = self.sock.recv(&mut buf) {
                let m = String::from_utf8_lossy(&buf[..n]).into_owned();
                let hit = m.lines().any(|l| l == line);
                seen.push(m);
                if hit {
                    return Some(seen);
                }
            }
        }
        None
    }
}

fn count(msgs: &[String], line: &str) -> usize {
    msgs.iter().filter(|m| m.lines().any(|l| l == line)).count()
}

fn signal(pid: u32, sig: nix::sys::signal::Signal) {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), sig).unwrap();
}

#[test]
fn a_process_under_systemd_says_ready_and_feeds_the_watchdog_until_it_stops() {
    use nix::sys::signal::Signal;
    let env = Env::new();
    let notify = NotifySocket::new();
    let name = unique_name("notify");
    let log = env.run_dir.path().join("alarms.jsonl");
    // The aggregator alone: it opens its ports and waits for its workers (READY=1: what
    // the workers' units need before they start), its loop ticking.
    let (pid, mut group) = notify.spawn(
        &env,
        &name,
        &[
            "service",
            "aggregator",
            "--name",
            &name,
            "--alarm-log",
            s(&log),
        ],
        "200000",
    );
    let seen = notify
        .wait_for("READY=1", Duration::from_secs(10))
        .expect("READY=1 within 10 s");
    assert!(
        seen.iter()
            .any(|m| m.contains("STATUS=aggregator: waiting")),
        "{seen:?}"
    );
    // WATCHDOG=1 every half of WATCHDOG_USEC: about 10 in a second.
    let beats = count(&notify.collect(Duration::from_secs(1)), "WATCHDOG=1");
    assert!(beats >= 5, "{beats} WATCHDOG=1 in 1 s at WatchdogSec=200ms");
    // A stopped process (its loop not running) sends nothing: systemd would restart it.
    signal(pid, Signal::SIGSTOP);
    let _ = notify.collect(Duration::from_millis(150));
    let stopped = notify.collect(Duration::from_millis(600));
    assert_eq!(count(&stopped, "WATCHDOG=1"), 0, "{stopped:?}");
    signal(pid, Signal::SIGCONT);
    assert!(
        notify
            .wait_for("WATCHDOG=1", Duration::from_secs(2))
            .is_some(),
        "the watchdog resumes with the loop"
    );
    signal(pid, Signal::SIGTERM);
    common::wait_exit(&mut group, Duration::from_secs(10));
    drop(group);
}

#[test]
fn launcher_start_speaks_once_for_the_whole_pipeline() {
    use nix::sys::signal::Signal;
    let env = Env::new();
    let notify = NotifySocket::new();
    let name = unique_name("notify-start");
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let feed = format!("udp://127.0.0.1:{port}");
    let (pid, mut group) = notify.spawn(
        &env,
        &name,
        &["start", "--feed", &feed, "--name", &name],
        "400000",
    );
    let seen = notify
        .wait_for("READY=1", Duration::from_secs(20))
        .expect("READY=1 once the handshake is over");
    assert!(seen.iter().any(|m| m.contains("running")), "{seen:?}");
    let later = notify.collect(Duration::from_secs(1));
    // Only the launcher speaks: its six children did not inherit the socket.
    assert_eq!(
        count(&seen, "READY=1") + count(&later, "READY=1"),
        1,
        "{seen:?} {later:?}"
    );
    assert!(count(&later, "WATCHDOG=1") >= 3, "{later:?}");
    signal(pid, Signal::SIGTERM);
    assert!(
        notify
            .wait_for("STOPPING=1", Duration::from_secs(10))
            .is_some(),
        "STOPPING=1 on the way out"
    );
    common::wait_exit(&mut group, Duration::from_secs(15));
    drop(group);
}
