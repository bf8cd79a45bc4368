//! End-to-end tests of real sensor feeds: the ingest process in place of replay, with
//! the workers and aggregator unchanged.

mod common;
use common::{events, unique_name};
use serde_json::Value;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

struct Env {
    run_dir: tempfile::TempDir,
    dir: tempfile::TempDir,
}

impl Env {
    fn new() -> Self {
        Self {
            run_dir: tempfile::tempdir().unwrap(),
            dir: tempfile::tempdir().unwrap(),
        }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_launcher"));
        // The journals go under the test's own directory, not the user's ~/.local/state.
        c.args(args)
            .env("TMS_FDD_RUN_DIR", self.run_dir.path())
            .env("XDG_STATE_HOME", self.dir.path().join("state"))
            .env_remove("STATE_DIRECTORY");
        c
    }

    fn ok(&self, args: &[&str]) -> String {
        let out = self.cmd(args).output().unwrap();
        assert!(
            out.status.success(),
            "launcher {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    }

    fn simulate(&self, name: &str, extra: &[&str]) -> PathBuf {
        let f = self.path(name);
        let mut a = vec!["simulate", "--out", s(&f)];
        a.extend_from_slice(extra);
        self.ok(&a);
        f
    }

    /// A calibration from 60 s of healthy data of its own seed.
    fn calibration(&self) -> PathBuf {
        let healthy = self.simulate(
            "healthy60.csv",
            &["--fault", "0", "--seed", "500", "--duration", "60"],
        );
        let cal = self.path("cal.toml");
        self.ok(&["calibrate", "--from", s(&healthy), "--out", s(&cal)]);
        cal
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// (k, fault, event) of each event: what must agree between feeds.
fn decisions(ev: &[Value]) -> Vec<(u64, Value, Value)> {
    ev.iter()
        .map(|e| {
            (
                e["k"].as_u64().unwrap(),
                e["fault"].clone(),
                e["event"].clone(),
            )
        })
        .collect()
}

/// A launcher started in the background, in its own process group: if the test fails
/// before it ends, the whole group is killed and the pipeline's files removed.
struct Running {
    child: Option<std::process::Child>,
    name: String,
}

impl Running {
    fn spawn(mut cmd: Command, name: &str) -> Self {
        use std::os::unix::process::CommandExt;
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0)
            .spawn()
            .unwrap();
        Self {
            child: Some(child),
            name: name.to_string(),
        }
    }

    fn stdin(&mut self) -> std::process::ChildStdin {
        self.child.as_mut().unwrap().stdin.take().unwrap()
    }

    fn wait(mut self) -> Output {
        self.child.take().unwrap().wait_with_output().unwrap()
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let pgid = nix::unistd::Pid::from_raw(c.id() as i32);
            let _ = nix::sys::signal::killpg(pgid, nix::sys::signal::Signal::SIGKILL);
            let _ = c.wait();
            std::thread::sleep(Duration::from_millis(100));
            tms_bus_schema::remove_files(&self.name);
        }
    }
}

fn finish(out: Output, name: &str) -> (Vec<Value>, String) {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "{err}");
    assert!(
        tms_bus_schema::pipeline_files(name).is_empty(),
        "files left"
    );
    (events(&String::from_utf8(out.stdout).unwrap()), err)
}

#[test]
fn stdin_feed_is_diagnosed_exactly_as_diagnose() {
    let env = Env::new();
    let cal = env.calibration();
    let csv = env.simulate(
        "f2.csv",
        &[
            "--fault",
            "2",
            "--seed",
            "21",
            "--inject-at",
            "2",
            "--duration",
            "6",
        ],
    );
    let offline = events(&env.ok(&["diagnose", s(&csv), "--calibration", s(&cal), "--json"]));
    assert_eq!(offline[0]["fault"], 2);
    let name = unique_name("stdin");
    let mut child = Running::spawn(
        {
            let mut c = env.cmd(&[
                "start",
                "--feed",
                "stdin",
                "--calibration",
                s(&cal),
                "--json",
                "--name",
                &name,
            ]);
            c.stdin(Stdio::piped());
            c
        },
        &name,
    );
    let text = std::fs::read(&csv).unwrap();
    child.stdin().write_all(&text).unwrap();
    let (live, _) = finish(child.wait(), &name);
    assert_eq!(
        live, offline,
        "bit-identical events (m and thresholds included)"
    );
}

#[test]
fn udp_feed_at_500_hz_is_diagnosed_exactly_as_diagnose() {
    let env = Env::new();
    let cal = env.calibration();
    let csv = env.simulate(
        "f1.csv",
        &[
            "--fault",
            "1",
            "--seed",
            "22",
            "--inject-at",
            "2",
            "--duration",
            "3",
        ],
    );
    let offline = events(&env.ok(&["diagnose", s(&csv), "--calibration", s(&cal), "--json"]));
    assert_eq!(offline[0]["fault"], 1);
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = env.path("udp.toml");
    std::fs::write(&cfg, "[ingest]\nend_after_idle_s = 1.0\n").unwrap();
    let name = unique_name("udp");
    let feed = format!("udp://127.0.0.1:{port}");
    let child = Running::spawn(
        {
            let c = env.cmd(&[
                "start",
                "--config",
                s(&cfg),
                "--feed",
                &feed,
                "--calibration",
                s(&cal),
                "--json",
                "--name",
                &name,
            ]);
            c
        },
        &name,
    );
    // Wait until the pipeline runs, then send one line per datagram every 2 ms.
    let t0 = Instant::now();
    loop {
        let st = env
            .cmd(&["status", "--name", &name, "--json"])
            .output()
            .unwrap();
        if st.status.success() {
            let v: Value = serde_json::from_slice(&st.stdout).unwrap();
            // The source runs once the aggregator gave credit (the workers wait for data).
            if v["processes"]
                .as_array()
                .unwrap()
                .iter()
                .any(|p| p["name"] == "source" && p["state"] == "running")
            {
                break;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "pipeline did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    let start = Instant::now();
    for (i, line) in text.lines().enumerate() {
        let due = start + Duration::from_micros(2000 * i as u64);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        sock.send_to(line.as_bytes(), ("127.0.0.1", port)).unwrap();
    }
    let (live, err) = finish(child.wait(), &name);
    assert!(
        err.contains("0 gap(s)"),
        "datagrams lost on loopback? {err}"
    );
    assert_eq!(live, offline);
}

/// The same recording in the user's own columns, degrees Celsius, rpm and percent.
#[test]
fn own_column_names_in_celsius_and_rpm_give_the_same_alarms() {
    let env = Env::new();
    let csv = env.simulate("f4.csv", &["--fault", "4", "--seed", "23"]);
    let offline = events(&env.ok(&["diagnose", s(&csv), "--json"]));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut own = String::from(
        "time_ms;stack_C;hex_out_C;air_out_C;pump_rpm;pump_A;fan_rpm;pump_pct;fan_pct;note\n",
    );
    let rpm = 60.0 / (2.0 * std::f64::consts::PI);
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        own.push_str(&format!(
            "{};{};{};{};{};{};{};{};{};ok\n",
            v[0] * 1e3,
            v[1] - 273.15,
            v[2] - 273.15,
            v[3] - 273.15,
            v[4] * rpm,
            v[5],
            v[6] * rpm,
            v[7] * 100.0,
            v[8] * 100.0
        ));
    }
    let feed = env.path("own.txt");
    std::fs::write(&feed, own).unwrap();
    let cfg = env.path("own.toml");
    std::fs::write(
        &cfg,
        r#"[ingest.format]
separator = ";"
[ingest.format.columns]
t = { column = "time_ms", unit = "ms" }
T_fc = { column = "stack_C", unit = "deg-c" }
T_h_out = { column = "hex_out_C", unit = "deg-c" }
T_c_out = { column = "air_out_C", unit = "deg-c" }
w_pump = { column = "pump_rpm", unit = "rpm" }
I_pump = { column = "pump_A" }
w_fan = { column = "fan_rpm", unit = "rpm" }
u_pump = { column = "pump_pct", unit = "percent" }
u_fan = { column = "fan_pct", unit = "percent" }
"#,
    )
    .unwrap();
    let name = unique_name("own");
    let feed_arg = format!("file:{}", s(&feed));
    let out = env
        .cmd(&[
            "start",
            "--config",
            s(&cfg),
            "--feed",
            &feed_arg,
            "--json",
            "--name",
            &name,
        ])
        .output()
        .unwrap();
    let (live, err) = finish(out, &name);
    assert!(
        err.contains("rejected: malformed 0, not_a_number 0"),
        "{err}"
    );
    // Unit round trips change the last bits, not the decisions.
    assert_eq!(decisions(&live), decisions(&offline));
}

/// Garbage, NaN, duplicated and missing samples in a healthy feed: the pipeline keeps
/// running, counts each kind, restarts its windows across the gaps and raises nothing.
#[test]
fn a_salted_healthy_feed_keeps_running_reports_rejections_and_raises_nothing() {
    let env = Env::new();
    let cal = env.calibration();
    let csv = env.simulate(
        "healthy.csv",
        &["--fault", "0", "--seed", "24", "--duration", "16"],
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut salted = String::new();
    for (i, line) in text.lines().enumerate() {
        if i > 0 && (3000..3040).contains(&i) {
            continue; // 40 missing samples
        }
        if i > 0 && (6000..6003).contains(&i) {
            continue; // 3 more
        }
        salted.push_str(line);
        salted.push('\n');
        if i > 0 && i % 700 == 0 {
            salted.push_str("garbage line without commas\n");
            salted.push_str(&line.replacen(',', ",NaN,", 1).replacen(",NaN,", ",", 0));
            salted.push('\n'); // one field too many
            let mut cells: Vec<&str> = line.split(',').collect();
            cells[2] = "NaN";
            salted.push_str(&cells.join(","));
            salted.push('\n');
            cells[2] = "12x";
            salted.push_str(&cells.join(","));
            salted.push('\n');
            cells[2] = "5000";
            salted.push_str(&cells.join(","));
            salted.push('\n');
            salted.push_str(line); // duplicate
            salted.push('\n');
        }
    }
    salted.push_str("\u{1}\u{2}\n");
    let feed = env.path("salted.csv");
    std::fs::write(&feed, salted).unwrap();
    let name = unique_name("salt");
    let feed_arg = format!("file:{}", s(&feed));
    let out = env
        .cmd(&[
            "start",
            "--feed",
            &feed_arg,
            "--calibration",
            s(&cal),
            "--json",
            "--name",
            &name,
        ])
        .output()
        .unwrap();
    let (live, err) = finish(out, &name);
    assert!(live.is_empty(), "false alarm on healthy data: {live:?}");
    let n = 8000 / 700;
    for want in [
        format!("malformed {}", 2 * n + 1),
        format!("not_a_number {n}"),
        format!("non_finite {n}"),
        format!("out_of_range {n}"),
        format!("repeated_time {n}"),
        "2 gap(s), 43 missing samples".to_string(),
    ] {
        assert!(err.contains(&want), "expected `{want}` in: {err}");
    }
}

#[test]
fn a_feed_whose_header_lacks_a_column_is_a_clear_error() {
    let env = Env::new();
    let feed = env.path("bad.csv");
    std::fs::write(&feed, "t,T_fc\n0,350\n").unwrap();
    let name = unique_name("hdr");
    let feed_arg = format!("file:{}", s(&feed));
    let out = env
        .cmd(&["start", "--feed", &feed_arg, "--name", &name])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no column `T_h_out`"), "{err}");
    assert!(tms_bus_schema::pipeline_files(&name).is_empty());
}

/// `start --record` captures the stream from its first sample; the capture exports to
/// the very CSV that was simulated, and replays with the same events.
#[test]
fn record_export_and_replay_a_capture() {
    let env = Env::new();
    let name = unique_name("rec");
    let cap = env.path("run.cap");
    let live = events(&env.ok(&[
        "start",
        "--speed",
        "max",
        "--fault",
        "3",
        "--seed",
        "25",
        "--json",
        "--name",
        &name,
        "--record",
        s(&cap),
    ]));
    assert_eq!(live[0]["fault"], 3);
    let csv = env.path("exported.csv");
    env.ok(&["export", s(&cap), "--csv", "--out", s(&csv)]);
    let simulated = env.simulate("sim.csv", &["--fault", "3", "--seed", "25"]);
    assert_eq!(
        std::fs::read(&csv).unwrap(),
        std::fs::read(&simulated).unwrap()
    );
    assert_eq!(events(&env.ok(&["diagnose", s(&cap), "--json"])), live);
    let name2 = unique_name("recplay");
    let replayed = events(&env.ok(&[
        "start",
        "--speed",
        "max",
        "--json",
        "--name",
        &name2,
        "--input",
        s(&cap),
    ]));
    assert_eq!(replayed, live);
    // A damaged capture is a clear error, not a panic.
    let mut bytes = std::fs::read(&cap).unwrap();
    bytes.truncate(20);
    let bad = env.path("bad.cap");
    std::fs::write(&bad, &bytes).unwrap();
    let out = env.cmd(&["diagnose", s(&bad)]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad.cap"));
}

/// A program of the user's own publishes the samples through `SampleFeed`. It publishes
/// unpaced, beside the other tests' pipelines on two cores: a worker starved for the
/// default 250 ms health deadline would rightly be decided without ("degraded"), so the
/// deadline here is long enough that the events are exactly `diagnose`'s (CI saw observer
/// 1 left out of one decision at the default).
#[test]
fn an_external_program_publishes_through_sample_feed() {
    let env = Env::new();
    let cal = env.calibration();
    let slow_host = env.path("slow-host.toml");
    std::fs::write(&slow_host, "[pipeline]\nhealth_deadline_s = 10.0\n").unwrap();
    let csv = env.simulate(
        "f4x.csv",
        &[
            "--fault",
            "4",
            "--seed",
            "26",
            "--inject-at",
            "2",
            "--duration",
            "6",
        ],
    );
    let offline = events(&env.ok(&["diagnose", s(&csv), "--calibration", s(&cal), "--json"]));
    let name = unique_name("ext");
    let child = Running::spawn(
        {
            let c = env.cmd(&[
                "start",
                "--source",
                "external",
                "--calibration",
                s(&cal),
                "--config",
                s(&slow_host),
                "--json",
                "--name",
                &name,
            ]);
            c
        },
        &name,
    );
    let mut feed =
        tms_bus_schema::feed::SampleFeed::connect(&name, Duration::from_secs(20)).unwrap();
    for (k, m) in sensor_csv::open_recording(&csv).unwrap().enumerate() {
        let m = m.unwrap();
        feed.publish(k as u64, m.t_s, m.y.into(), m.u.into())
            .unwrap();
    }
    feed.finish().unwrap();
    let (live, _) = finish(child.wait(), &name);
    assert_eq!(live, offline);
}

#[test]
fn tcp_feed_is_diagnosed_exactly_as_diagnose() {
    let env = Env::new();
    let cal = env.calibration();
    let csv = env.simulate(
        "f3t.csv",
        &[
            "--fault",
            "3",
            "--seed",
            "27",
            "--inject-at",
            "2",
            "--duration",
            "4",
        ],
    );
    let offline = events(&env.ok(&["diagnose", s(&csv), "--calibration", s(&cal), "--json"]));
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cfg = env.path("tcp.toml");
    std::fs::write(&cfg, "[ingest]\nend_after_idle_s = 1.0\n").unwrap();
    let name = unique_name("tcp");
    let feed = format!("tcp://127.0.0.1:{port}");
    let child = Running::spawn(
        {
            let c = env.cmd(&[
                "start",
                "--config",
                s(&cfg),
                "--feed",
                &feed,
                "--calibration",
                s(&cal),
                "--json",
                "--name",
                &name,
            ]);
            c
        },
        &name,
    );
    let t0 = Instant::now();
    let mut conn = loop {
        if let Ok(c) = std::net::TcpStream::connect(("127.0.0.1", port)) {
            break c;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "ingest did not listen"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    conn.write_all(&std::fs::read(&csv).unwrap()).unwrap();
    drop(conn);
    let (live, _) = finish(child.wait(), &name);
    assert_eq!(live, offline);
}
