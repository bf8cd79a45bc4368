//! What every pipeline process shares: its name ([`Process`]), its command line
//! ([`to_argv`]), the exit code of a permanent error, a shutdown flag set by
//! SIGINT/SIGTERM, and the heartbeat that carries its counters to `launcher status`.

use crate::bus::{publisher, send, Bus, BusError, Pub};
use crate::clock::{monotonic_ns, process_usage};
use crate::messages::{role, state, ProcessStatus};
use crate::qos;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The exit code of a process that refuses its configuration or its input (sysexits'
/// `EX_CONFIG`): restarting it cannot help, so its supervisor (the launcher, systemd's
/// `RestartPreventExitStatus=`) ends the pipeline with its one message instead.
pub const EXIT_PERMANENT: u8 = 78;

/// An error that no restart cures (a configuration, an input the process refuses). A
/// process whose error chain holds one exits with [`EXIT_PERMANENT`].
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Permanent(pub String);

/// The processes of a pipeline. Each has one name: its heartbeat's status topic, its
/// log file, its `launcher status` row and the subject of health events about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Process {
    /// The replay or the ingest: whatever publishes the sample stream.
    Source,
    /// The UIO worker of observer 1..=4 (build it with [`Process::worker`]).
    Worker(u8),
    Aggregator,
    /// `launcher start --record`: a recorder in the start handshake.
    Recorder,
    /// The Zenoh bridge, where `[bridge] enabled`.
    Bridge,
    /// The live view (Foxglove WebSocket), where `[view] listen` is set.
    View,
}

impl Process {
    /// [`Process::PIPELINE`], the bridge and the view: every process with a heartbeat
    /// that `status` and the bridge report.
    pub const MONITORED: [Process; 8] = [
        Process::Source,
        Process::Worker(1),
        Process::Worker(2),
        Process::Worker(3),
        Process::Worker(4),
        Process::Aggregator,
        Process::Bridge,
        Process::View,
    ];

    /// The six processes every pipeline runs (the source, the workers, the aggregator).
    pub const PIPELINE: &[Process] = Process::MONITORED.split_at(6).0;

    /// The worker of observer `j` (1..=4).
    pub fn worker(j: u32) -> Option<Process> {
        (1..=4).contains(&j).then_some(Process::Worker(j as u8))
    }

    pub const fn name(self) -> &'static str {
        match self {
            Process::Source => "source",
            Process::Worker(1) => "worker-1",
            Process::Worker(2) => "worker-2",
            Process::Worker(3) => "worker-3",
            Process::Worker(4) => "worker-4",
            Process::Worker(_) => "worker-?",
            Process::Aggregator => "aggregator",
            Process::Recorder => "recorder",
            Process::Bridge => "bridge",
            Process::View => "view",
        }
    }

    /// The role and index its health messages carry (see [`crate::role`]).
    pub fn role_index(self) -> (u32, u32) {
        match self {
            Process::Source => (role::SOURCE, 0),
            Process::Worker(j) => (role::WORKER, u32::from(j)),
            Process::Aggregator => (role::AGGREGATOR, 0),
            Process::Recorder => (role::RECORDER, 0),
            Process::Bridge => (role::BRIDGE, 0),
            Process::View => (role::VIEW, 0),
        }
    }

    /// The bridge and the view: outside the start handshake, and their failure never
    /// stops the pipeline.
    pub fn optional(self) -> bool {
        matches!(self, Process::Bridge | Process::View)
    }

    /// A restarted source or aggregator takes over where the stream is (`--resume`).
    pub fn resumes(self) -> bool {
        matches!(self, Process::Source | Process::Aggregator)
    }
}

impl std::fmt::Display for Process {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is no process of a pipeline.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a process of a pipeline")]
pub struct UnknownProcess(pub String);

impl std::str::FromStr for Process {
    type Err = UnknownProcess;
    fn from_str(s: &str) -> Result<Self, UnknownProcess> {
        [Process::Recorder]
            .into_iter()
            .chain(Process::MONITORED)
            .find(|p| p.name() == s)
            .ok_or_else(|| UnknownProcess(s.to_string()))
    }
}

/// What every pipeline process is told first: which pipeline, and its configuration.
/// Declared once; each service's `Args` flattens it.
#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct PipelineArgs {
    /// Pipeline name (isolates its bus from other pipelines on this host).
    #[arg(long, default_value = "default")]
    pub name: String,
    /// TOML configuration (`launcher start` passes the effective configuration it wrote
    /// to the run directory).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
}

/// The command line of a typed `Args` value: `--long=value` for each field that has a
/// value, `--flag` for a set flag, one `--long=item` per item of a list. The long names
/// come from the clap definition itself and the values from serde, so a rendered value
/// parses back into the same value (each service tests that) and the flags are written
/// once, in the `Args` struct.
pub fn to_argv<A: clap::Args + serde::Serialize>(args: &A) -> Result<Vec<String>, ArgvError> {
    let value = serde_json::to_value(args).map_err(|e| ArgvError(e.to_string()))?;
    let fields = value
        .as_object()
        .ok_or_else(|| ArgvError("not a struct".into()))?;
    let cmd = A::augment_args(clap::Command::new("argv"));
    let mut argv = Vec::new();
    for arg in cmd.get_arguments() {
        let id = arg.get_id().as_str();
        let long = arg
            .get_long()
            .ok_or_else(|| ArgvError(format!("`{id}` has no long flag")))?;
        let scalar = |v: &serde_json::Value| match v {
            serde_json::Value::String(s) => Ok(s.clone()),
            serde_json::Value::Number(n) => Ok(n.to_string()),
            other => Err(ArgvError(format!("--{long}: {other} is not a value"))),
        };
        match fields.get(id) {
            None => return Err(ArgvError(format!("`{id}` is not a field"))),
            Some(serde_json::Value::Null | serde_json::Value::Bool(false)) => {}
            Some(serde_json::Value::Bool(true)) => argv.push(format!("--{long}")),
            Some(serde_json::Value::Array(items)) => {
                for item in items {
                    argv.push(format!("--{long}={}", scalar(item)?));
                }
            }
            Some(v) => argv.push(format!("--{long}={}", scalar(v)?)),
        }
    }
    Ok(argv)
}

/// Parses a command line (without the program name) into a typed `Args` value, as the
/// process's own clap parser does.
pub fn from_argv<A: clap::Args + clap::FromArgMatches>(argv: &[String]) -> Result<A, clap::Error> {
    let cmd = A::augment_args(clap::Command::new("argv").no_binary_name(true));
    A::from_arg_matches(&cmd.try_get_matches_from(argv)?)
}

/// An `Args` value [`to_argv`] cannot render (a bug of its definition: a test catches it).
#[derive(Debug, thiserror::Error)]
#[error("cannot render the command line: {0}")]
pub struct ArgvError(String);

/// Serializes a typed command-line value as the text its `FromStr` parses.
#[macro_export]
macro_rules! serialize_as_text {
    ($($t:ty),*) => {$(
        impl $crate::serde::Serialize for $t {
            fn serialize<S: $crate::serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.collect_str(self)
            }
        }
    )*};
}

/// Set once SIGINT or SIGTERM arrived. Every wait in the processes is bounded by
/// `qos::POLL_MS`, so a process notices within that time.
#[derive(Clone)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&flag))?;
        }
        Ok(Self(flag))
    }

    /// A flag no signal sets: a caller's own stop (`request`), e.g. to end a supervisor
    /// running in a thread.
    pub fn new_flag() -> Self {
        Self(Arc::new(AtomicBool::new(false)))
    }

    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    pub fn request(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// When a heartbeat is due and the period it announces (pure, on an injected clock):
/// every `qos::HEARTBEAT_MS` while the process's counters move, every `idle_ms` once they
/// stood still since the last heartbeat. A heartbeat never comes later than the period
/// the one before it announced, so a watcher that allows 2.5 announced periods
/// (`ProcessStatus::stale_after_ns`) never takes a live process for a hung one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeartbeatPace {
    idle_ms: u64,
    last_ns: Option<u64>,
    announced_ms: u64,
    /// The counters at the last heartbeat: a change is activity.
    activity: [u64; 4],
}

impl HeartbeatPace {
    pub fn new(idle_ms: u64) -> Self {
        Self {
            idle_ms: idle_ms.max(qos::HEARTBEAT_MS),
            last_ns: None,
            announced_ms: qos::HEARTBEAT_MS,
            activity: [0; 4],
        }
    }

    /// Whether a heartbeat is due at `now_ns` with these counters; if so, the period it
    /// announces [ms], and it counts as sent.
    pub fn due(&mut self, now_ns: u64, activity: [u64; 4]) -> Option<u32> {
        let last = self.last_ns?;
        let wait_ms = match activity != self.activity {
            true => qos::HEARTBEAT_MS.min(self.announced_ms),
            false => self.announced_ms,
        };
        (now_ns.saturating_sub(last) >= wait_ms * 1_000_000).then(|| self.sent(now_ns, activity))
    }

    /// A heartbeat sent at `now_ns` whatever the pace (the first, a state change): the
    /// period it announces [ms]. Idle (nothing moved since the last one) it announces
    /// the idle period.
    pub fn sent(&mut self, now_ns: u64, activity: [u64; 4]) -> u32 {
        let idle = self.last_ns.is_some() && activity == self.activity;
        self.announced_ms = if idle {
            self.idle_ms
        } else {
            qos::HEARTBEAT_MS
        };
        self.last_ns = Some(now_ns);
        self.activity = activity;
        self.announced_ms as u32
    }

    /// How long from `now_ns` until the next heartbeat is due if nothing moves [ns]: how
    /// long an idle loop may sleep.
    pub fn due_in_ns(&self, now_ns: u64) -> u64 {
        self.last_ns.map_or(0, |l| {
            (l + self.announced_ms * 1_000_000).saturating_sub(now_ns)
        })
    }
}

/// A process's status topic, published at the pace of [`HeartbeatPace`] unless forced.
/// Run as a systemd unit, it also speaks for the process to systemd: READY=1 once the
/// process waits for its peers or runs (its ports exist: what the units' `After=` needs),
/// WATCHDOG=1 as the loop ticks, STOPPING=1 when it is done.
pub struct Heartbeat {
    publisher: Pub<ProcessStatus>,
    pub status: ProcessStatus,
    start_ns: u64,
    pace: HeartbeatPace,
    systemd: Option<crate::notify::Systemd>,
    process: String,
}

impl Heartbeat {
    pub fn new(bus: &Bus, process: &str, role: u32, index: u32) -> Result<Self, BusError> {
        let topic = bus.status(process)?;
        let publisher = publisher(&topic, &format!("status/{process}"))?;
        let now = monotonic_ns();
        let systemd = crate::notify::Systemd::from_env();
        // Idle, it still keeps systemd's watchdog fed.
        let idle_ms = systemd
            .as_ref()
            .and_then(|s| s.watchdog())
            .map_or(qos::IDLE_HEARTBEAT_MS, |w| {
                qos::IDLE_HEARTBEAT_MS.min(w.period_ns() / 1_000_000)
            });
        let mut hb = Self {
            publisher,
            status: ProcessStatus {
                pid: std::process::id(),
                role,
                index,
                state: state::STARTING,
                ..ProcessStatus::default()
            },
            start_ns: now,
            pace: HeartbeatPace::new(idle_ms),
            systemd,
            process: process.to_string(),
        };
        hb.publish();
        Ok(hb)
    }

    pub fn set_state(&mut self, s: u32) {
        if self.status.state != s {
            self.status.state = s;
            self.publish();
            if let Some(sd) = &mut self.systemd {
                let line = format!("{}: {}", self.process, state::name(s));
                match s {
                    state::WAITING | state::RUNNING => {
                        sd.ready(&line);
                        sd.status(&line);
                    }
                    state::DONE | state::FAILED => sd.stopping(&line),
                    _ => sd.status(&line),
                }
            }
        }
    }

    /// The counters whose change is activity.
    fn activity(&self) -> [u64; 4] {
        let s = &self.status;
        [s.samples_in, s.samples_out, s.lost, s.last_seq]
    }

    /// Publishes if a heartbeat is due (and keeps systemd's watchdog fed): call it from
    /// the loop, however often.
    pub fn tick(&mut self) {
        let now = monotonic_ns();
        if let Some(sd) = &mut self.systemd {
            sd.tick(now);
        }
        if let Some(period_ms) = self.pace.due(now, self.activity()) {
            self.send(now, period_ms);
        }
    }

    /// How long an idle loop may sleep before its next [`Heartbeat::tick`].
    pub fn due_in(&self) -> std::time::Duration {
        std::time::Duration::from_nanos(self.pace.due_in_ns(monotonic_ns()).max(1_000_000))
    }

    /// Publishes now.
    pub fn publish(&mut self) {
        let now = monotonic_ns();
        let period_ms = self.pace.sent(now, self.activity());
        self.send(now, period_ms);
    }

    fn send(&mut self, now: u64, period_ms: u32) {
        let (cpu, rss) = process_usage();
        self.status.heartbeat_ns = now;
        self.status.heartbeat_period_ms = period_ms;
        self.status.uptime_ns = now - self.start_ns;
        self.status.cpu_ns = cpu;
        self.status.max_rss_kib = rss;
        // Deliver the history to readers that joined since (`launcher status`).
        crate::bus::update_connections(&self.publisher);
        let _ = send(&self.publisher, self.status);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn an_idle_process_beats_at_the_idle_period_and_never_later_than_it_announced() {
        let mut p = HeartbeatPace::new(1000);
        // The first heartbeat announces the busy period.
        assert_eq!(p.sent(0, [0; 4]), 100);
        assert_eq!(p.due_in_ns(0), 100 * MS);
        // Data moves: every 100 ms, announcing 100 ms.
        assert_eq!(p.due(50 * MS, [5, 5, 0, 5]), None);
        assert_eq!(p.due(100 * MS, [10, 10, 0, 10]), Some(100));
        // Nothing moved since: the heartbeat due at 200 ms announces the idle period.
        assert_eq!(p.due(150 * MS, [10, 10, 0, 10]), None);
        assert_eq!(p.due(200 * MS, [10, 10, 0, 10]), Some(1000));
        assert_eq!(p.due_in_ns(200 * MS), 1000 * MS);
        // Idle: nothing due before 1 s has passed, then the idle period again.
        assert_eq!(p.due(700 * MS, [10, 10, 0, 10]), None);
        assert_eq!(p.due(1200 * MS, [10, 10, 0, 10]), Some(1000));
        // Data again: a heartbeat as soon as 100 ms passed since the last, back to the
        // busy period.
        assert_eq!(p.due(1250 * MS, [11, 11, 0, 11]), None);
        assert_eq!(p.due(1300 * MS, [12, 12, 0, 12]), Some(100));
        assert_eq!(p.due_in_ns(1300 * MS), 100 * MS);
    }

    #[test]
    fn a_forced_heartbeat_announces_idle_only_when_nothing_moved() {
        let mut p = HeartbeatPace::new(1000);
        p.sent(0, [0; 4]);
        assert_eq!(p.sent(10 * MS, [0; 4]), 1000, "a state change while idle");
        assert_eq!(p.sent(20 * MS, [1, 0, 0, 0]), 100, "after data");
        // An idle period shorter than the busy one is the busy one.
        assert_eq!(HeartbeatPace::new(10).sent(0, [0; 4]), 100);
    }

    #[test]
    fn the_stale_time_follows_the_announced_period() {
        let st = |p| ProcessStatus {
            heartbeat_period_ms: p,
            ..ProcessStatus::default()
        };
        assert_eq!(st(100).stale_after_ns(250 * MS), 250 * MS);
        assert_eq!(st(0).stale_after_ns(250 * MS), 250 * MS);
        assert_eq!(st(1000).stale_after_ns(250 * MS), 2500 * MS);
        assert_eq!(st(1000).stale_after_ns(4000 * MS), 4000 * MS);
    }

    #[test]
    fn every_process_parses_from_its_name_and_workers_carry_their_observer() {
        for p in Process::MONITORED.into_iter().chain([Process::Recorder]) {
            assert_eq!(p.name().parse::<Process>(), Ok(p));
        }
        assert_eq!(Process::worker(3), Some(Process::Worker(3)));
        assert_eq!(Process::worker(0), None);
        assert_eq!(Process::worker(5), None);
        assert_eq!(Process::Worker(2).role_index(), (role::WORKER, 2));
        assert!("worker-5".parse::<Process>().is_err());
        assert!("ingest".parse::<Process>().is_err());
    }

    #[derive(clap::Args, serde::Serialize, Debug, PartialEq)]
    struct Demo {
        #[arg(long)]
        name: String,
        #[arg(long)]
        limit_s: Option<f64>,
        #[arg(long = "also")]
        also: Vec<String>,
        #[arg(long)]
        resume: bool,
        #[arg(long)]
        quiet: bool,
    }

    #[test]
    fn a_rendered_command_line_parses_back_into_the_same_value() {
        let demo = Demo {
            name: "-odd".into(),
            limit_s: Some(0.1),
            also: vec!["a".into(), "b=c".into()],
            resume: true,
            quiet: false,
        };
        let argv = to_argv(&demo).unwrap();
        assert_eq!(
            argv,
            [
                "--name=-odd",
                "--limit-s=0.1",
                "--also=a",
                "--also=b=c",
                "--resume"
            ]
        );
        assert_eq!(from_argv::<Demo>(&argv).unwrap(), demo);
    }
}
