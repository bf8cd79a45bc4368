//! Helpers shared by the end-to-end tests.
// Each test binary uses some of these helpers.
#![allow(dead_code)]

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A pipeline name no other test (or test run) uses.
pub fn unique_name(tag: &str) -> String {
    format!(
        "{tag}-{}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::SeqCst)
    )
}

/// The keys a journal line has besides the event's own (when, which run, which
/// pipeline, its number, the alarms' states and whether it was announced).
pub const JOURNAL_KEYS: [&str; 7] = [
    "time",
    "t_mono_ns",
    "run",
    "pipeline",
    "event_seq",
    "alarm_state",
    "announced",
];

/// The detection events (raise, clear, estimate) of JSON lines (`start --json`, `tail
/// --json`, a journal), as `diagnose --json` prints them: the journal's own keys
/// removed, so live and offline compare on what was detected.
pub fn events(stdout: &str) -> Vec<Value> {
    journal(stdout)
        .into_iter()
        .filter(|v| matches!(v["event"].as_str(), Some("raise" | "clear" | "estimate")))
        .map(|mut v| {
            let o = v.as_object_mut().unwrap();
            for k in JOURNAL_KEYS {
                o.remove(k);
            }
            v
        })
        .collect()
}

/// Every JSON line as it is (journal lines and the launcher's health lines).
pub fn journal(stdout: &str) -> Vec<Value> {
    lines(stdout)
}

/// The journal of pipeline `name` in the test's state directory, every file in order.
pub fn journal_of(env: &Env, name: &str) -> Vec<Value> {
    let dir = env.state_dir().join("tms-fdd").join(name);
    let Ok(rd) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let names = rd.flatten().map(|e| e.file_name().into_string().unwrap());
    let mut out = Vec::new();
    for f in tms_alarms::reading_order("journal.jsonl", names) {
        let text = std::fs::read_to_string(dir.join(f)).unwrap();
        // A line being written (no newline yet) is not one yet.
        let complete = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
        out.extend(lines(complete));
    }
    out
}

/// Health events printed as JSON lines.
#[allow(dead_code)]
pub fn health(stdout: &str) -> Vec<Value> {
    lines(stdout)
        .into_iter()
        .filter(|v| v["event"] == "health")
        .collect()
}

fn lines(stdout: &str) -> Vec<Value> {
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).expect("event line is JSON"))
        .collect()
}

/// A child that is SIGKILLed and reaped if the test ends early.
pub struct Kid(pub Child);

impl Drop for Kid {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Kid {
    /// SIGTERM, then waits for the exit (SIGKILL after 10 s).
    pub fn stop(&mut self) -> std::process::ExitStatus {
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(self.0.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.0.try_wait().unwrap() {
                return st;
            }
            if t0.elapsed() > Duration::from_secs(10) {
                let _ = self.0.kill();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// A loopback TCP port free now (the OS's pick), for a test's own router.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

pub struct Env {
    pub run_dir: tempfile::TempDir,
}

impl Env {
    pub fn new() -> Self {
        Self {
            run_dir: tempfile::tempdir().expect("temp dir"),
        }
    }

    /// XDG_STATE_HOME of the launchers this test runs: the journals go there.
    pub fn state_dir(&self) -> std::path::PathBuf {
        self.run_dir.path().join("state")
    }

    pub fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_launcher"));
        c.args(args)
            .env("TMS_FDD_RUN_DIR", self.run_dir.path())
            .env("XDG_STATE_HOME", self.state_dir())
            .env_remove("STATE_DIRECTORY");
        c
    }

    pub fn output(&self, args: &[&str]) -> Output {
        self.cmd(args).output().expect("launcher runs")
    }

    pub fn ok(&self, args: &[&str]) -> String {
        let out = self.output(args);
        assert!(
            out.status.success(),
            "launcher {args:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).expect("utf-8")
    }
}

/// Kills the whole process group of a background launcher, and removes its pipeline's
/// files, if a test fails midway.
pub struct Group(pub Child, pub String);

impl Drop for Group {
    fn drop(&mut self) {
        let pgid = nix::unistd::Pid::from_raw(self.0.id() as i32);
        let _ = nix::sys::signal::killpg(pgid, nix::sys::signal::Signal::SIGKILL);
        let _ = self.0.wait();
        std::thread::sleep(Duration::from_millis(100));
        tms_bus_schema::remove_files(&self.1);
    }
}

pub fn assert_nothing_left(name: &str, pids: &[u32]) {
    for pid in pids {
        assert!(
            !Path::new(&format!("/proc/{pid}")).exists()
                || std::fs::read_to_string(format!("/proc/{pid}/stat"))
                    .is_ok_and(|s| s.contains(") Z")),
            "process {pid} of pipeline {name} still runs"
        );
    }
    let files = tms_bus_schema::pipeline_files(name);
    assert!(files.is_empty(), "pipeline {name} left files: {files:?}");
}

pub fn status_json(env: &Env, name: &str) -> Option<Value> {
    let out = env.output(&["status", "--name", name, "--json"]);
    out.status
        .success()
        .then(|| serde_json::from_str(&String::from_utf8_lossy(&out.stdout)).ok())
        .flatten()
}

/// Waits until the source has published sample `seq`.
pub fn wait_source_at(env: &Env, name: &str, seq: u64) {
    let t0 = Instant::now();
    loop {
        let at = status_json(env, name).and_then(|v| {
            v["processes"]
                .as_array()?
                .iter()
                .find(|p| p["name"] == "source")?["last_seq"]
                .as_u64()
        });
        if at.is_some_and(|k| k >= seq) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{name}: the source did not reach sample {seq} ({at:?})"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The pid `launcher status` gives for one process of a running pipeline.
pub fn pid_of(env: &Env, name: &str, process: &str) -> u32 {
    let v = status_json(env, name).expect("status");
    v["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == process)
        .unwrap_or_else(|| panic!("no {process} in {v}"))["pid"]
        .as_u64()
        .unwrap() as u32
}

/// Waits until every process of the pipeline reports `running`; returns their pids.
pub fn wait_running(env: &Env, name: &str) -> Vec<u32> {
    let t0 = Instant::now();
    loop {
        if let Some(v) = status_json(env, name) {
            let procs = v["processes"].as_array().unwrap();
            if procs.len() == 6 && procs.iter().all(|p| p["state"] == "running") {
                return procs
                    .iter()
                    .map(|p| p["pid"].as_u64().unwrap() as u32)
                    .collect();
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "pipeline {name} did not come up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

pub fn spawn_group(env: &Env, name: &str, args: &[&str]) -> Group {
    use std::os::unix::process::CommandExt;
    let child = env
        .cmd(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .expect("launcher starts");
    Group(child, name.to_string())
}

/// Waits (2 min at most) for a background launcher to exit; asserts that it succeeded and
/// returns its stdout.
pub fn finish(g: &mut Group) -> String {
    let (st, out, err) = wait_outputs(g, Duration::from_secs(120));
    assert!(st.success(), "pipeline failed: {err}");
    out
}

/// Waits for a background launcher to exit (at most `limit`); its exit status, stdout and
/// stderr.
pub fn wait_outputs(g: &mut Group, limit: Duration) -> (std::process::ExitStatus, String, String) {
    use std::io::Read;
    let st = wait_exit(g, limit);
    let (mut out, mut err) = (String::new(), String::new());
    if let Some(mut o) = g.0.stdout.take() {
        o.read_to_string(&mut out).unwrap();
    }
    if let Some(mut e) = g.0.stderr.take() {
        e.read_to_string(&mut err).unwrap();
    }
    (st, out, err)
}

pub fn wait_exit(g: &mut Group, limit: Duration) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(st) = g.0.try_wait().unwrap() {
            return st;
        }
        assert!(
            t0.elapsed() < limit,
            "launcher did not exit within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
