//! `launcher start`: the pipeline's processes as children of the launcher, supervised.
//!
//! [`run`] is a short loop around three parts: the processes as typed arguments
//! ([`children`]), the restart decisions ([`restarts`], pure), and the launcher's own
//! bus ports ([`Ports`]) that carry the events to print and the health it reports.

mod children;
mod exits;
mod restarts;

use crate::rundir::{self, PipelineFile, ProcessEntry};
use anyhow::{bail, Context, Result};
use children::{Proc, RunPaths};
use nix::sys::signal::Signal;
use restarts::{Decision, ExitKind, GiveUp, RestartBudget};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::time::{Duration, Instant};
use tms_alarms::RunId;
use tms_bus_schema::bus::{self, receive, update_connections, Lis, Not, Pub, Pubsub, Sub};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::{
    alarm_kind, health_reason, level, role, state, AlarmMsg, AlarmsRead, Bus, HealthMsg, Process,
    ProcessStatus, Shutdown,
};
use tms_config::RestartPolicy;
use tms_records::journal::{entry, Entry};
use tms_records::{health_record, HealthRecord};
use tms_replay::Speed;

/// What the pipeline tells its user as it runs: the events the aggregator journaled
/// (alarms, its health changes, operator actions, the alarm lifecycle's), and the
/// launcher's own health notices (exits, restarts).
#[derive(Debug, Clone, Copy)]
pub enum Line<'a> {
    Event(&'a Entry),
    Health(&'a HealthRecord),
}

impl Line<'_> {
    /// On standard output: a JSON line (a journal line; a detection event has the keys
    /// of `diagnose --json` besides the journal's), or a line for a human.
    pub fn print(self, json: bool) {
        let text = match (self, json) {
            (Line::Event(e), true) => e.to_line(),
            (Line::Event(e), false) => e.human(),
            (Line::Health(rec), true) => serde_json::to_string(rec).unwrap_or_default(),
            (Line::Health(rec), false) => rec.human(),
        };
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{text}");
        let _ = out.flush();
    }
}

/// Everything that defines one pipeline run.
#[derive(Debug, Clone)]
pub struct Spec {
    pub name: String,
    /// The effective configuration, written to the run dir and given to every process.
    pub config_toml: String,
    pub input: Option<PathBuf>,
    /// The simulated plant's scenario, resolved against the config (the replay's own
    /// typed arguments).
    pub scenario: tms_replay::ScenarioArgs,
    pub speed: Speed,
    /// A paced replay's frame (`tms_replay::Args::frame_s`).
    pub frame_s: tms_replay::Frame,
    /// The replay publishes nothing before CLOCK_MONOTONIC reaches this [ns].
    pub not_before_ns: Option<u64>,
    pub baseline_s: f64,
    /// The design's sample time [s]: the recording's or the simulated plant's rate.
    pub t_s: f64,
    /// The journal's active file; None: `journal.jsonl` in the pipeline's state
    /// directory (`tms_alarms::state_dir`).
    pub alarm_log: Option<PathBuf>,
    /// This start's run id, given to the aggregator and written in every journal line.
    pub run: RunId,
    /// A live feed for the ingest process instead of replay.
    pub feed: Option<String>,
    /// No source process: an external program publishes (`SampleFeed`).
    pub external: bool,
    /// Calibrated thresholds instead of the baseline.
    pub calibration: Option<PathBuf>,
    /// Record the stream to this capture file (a recorder in the start handshake).
    pub record: Option<PathBuf>,
    /// When to restart a process that exits (at most `restart_limit` times per window).
    pub restart: RestartPolicy,
    pub restart_limit: u32,
    pub restart_window_s: f64,
    /// A human description of the source, for the banner and `status`.
    pub source_text: String,
    /// Run the Zenoh bridge (`[bridge] enabled`): supervised like the others, but outside
    /// the start handshake, and its failure never stops the pipeline.
    pub bridge: bool,
    /// Serve the live view on this address (`[view] listen`, `--view`): supervised like
    /// the bridge, outside the start handshake and the lossless path.
    pub view: Option<std::net::SocketAddr>,
}

/// How a run ended.
#[derive(Debug)]
pub struct Outcome {
    pub events: Vec<Entry>,
    pub health: Vec<HealthRecord>,
    pub end_of_stream: bool,
    pub interrupted: bool,
    pub summary: Option<serde_json::Value>,
    pub statuses: Vec<(String, ProcessStatus)>,
}

/// Stops what a crashed launcher left of pipeline `name`: its children and bus files.
pub fn clean_stale(name: &str) -> Result<()> {
    if let Some(f) = rundir::read(name)? {
        if rundir::alive(f.launcher_pid) && f.launcher_pid != std::process::id() {
            bail!(
                "pipeline `{name}` is already running (launcher pid {}); `launcher stop --name {name}` first",
                f.launcher_pid
            );
        }
        let pids: Vec<u32> = f.processes.iter().map(|p| p.pid).collect();
        rundir::signal_and_wait(&pids, Signal::SIGKILL, Duration::from_secs(2));
        rundir::remove(name);
        // Nothing the crashed launcher started runs now: its bus files are stale.
        tms_bus_schema::remove_files(name);
    }
    // Files of dead nodes only: an external source may already be connected.
    if let Ok(bus) = Bus::open(name, "janitor") {
        bus.cleanup_dead_nodes();
    }
    Ok(())
}

/// The run dir, cleaned of a crashed predecessor, with the effective config in it.
fn prepare(spec: &Spec) -> Result<RunPaths> {
    tms_bus_schema::validate_pipeline_name(&spec.name).map_err(anyhow::Error::msg)?;
    clean_stale(&spec.name)?;
    let dir = rundir::dir(&spec.name);
    std::fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("cannot create run dir {}", dir.display()))?;
    let config = dir.join("config.toml");
    std::fs::write(&config, &spec.config_toml)
        .with_context(|| format!("cannot write {}", config.display()))?;
    let alarm_log = match &spec.alarm_log {
        Some(p) => p.clone(),
        None => tms_alarms::state_dir(|k| std::env::var_os(k), &spec.name)?
            .join(tms_alarms::journal::ACTIVE),
    };
    Ok(RunPaths {
        alarm_log,
        config,
        dir,
    })
}

/// The launcher's own ports. Its alarm subscriber exists before the aggregator starts;
/// the aggregator waits for it, so no event is lost to a late start. The bus is the last
/// field: dropped after its ports.
struct Ports {
    alarm_sub: Sub<AlarmMsg>,
    alarm_events: Lis,
    alarm_wake: Not,
    /// The word to the aggregator that the end of the stream is read, and its wake-up.
    alarms_read: Pub<AlarmsRead>,
    aggregator_wake: Not,
    health_sub: Sub<HealthMsg>,
    health_pub: Pub<HealthMsg>,
    /// The heartbeats of [`Process::MONITORED`], in that order.
    status_subs: Vec<Sub<ProcessStatus>>,
    last_status: Vec<Option<ProcessStatus>>,
    _topics: (Pubsub<AlarmMsg>, Pubsub<HealthMsg>),
    bus: Bus,
}

impl Ports {
    fn open(name: &str) -> Result<Self> {
        let bus = Bus::open(name, "launcher")?;
        let alarms = bus.alarms()?;
        let health = bus.health()?;
        let status_subs = Process::MONITORED
            .iter()
            .map(|p| {
                bus.status(p.name())
                    .and_then(|t| bus::subscriber(&t, p.name()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            alarm_sub: bus::subscriber(&alarms, "alarms")?,
            alarm_events: bus::listener(&bus.event("alarms")?, "alarms")?,
            alarm_wake: bus::notifier(&bus.event("alarms")?, "alarms")?,
            alarms_read: bus::publisher(&bus.alarms_read()?, "alarms/read")?,
            aggregator_wake: bus::notifier(&bus.event("residuals")?, "residuals")?,
            health_sub: bus::subscriber(&health, "health")?,
            health_pub: bus::publisher(&health, "health")?,
            last_status: vec![None; status_subs.len()],
            status_subs,
            _topics: (alarms, health),
            bus,
        })
    }

    /// Prints and keeps what arrived: alarm events (the end of the stream sets
    /// `end_of_stream`), health events, the latest heartbeats.
    fn drain(&mut self, out: &mut Outcome, on_line: &mut impl FnMut(Line)) -> Result<()> {
        update_connections(&self.alarm_sub);
        while let Some(m) = receive::<AlarmMsg>(&self.alarm_sub)? {
            if m.kind == alarm_kind::END_OF_STREAM {
                out.end_of_stream = true;
                // The aggregator stays until it hears this (`--alarm-subscribers`).
                update_connections(&self.alarms_read);
                let read = AlarmsRead {
                    event_seq: m.event_seq,
                };
                let _ = bus::send(&self.alarms_read, read);
                bus::notify(&self.aggregator_wake);
                continue;
            }
            if let Some(e) = entry(&m, &self.bus.pipeline) {
                on_line(Line::Event(&e));
                out.events.push(e);
            }
        }
        self.drain_health(out, on_line)?;
        for (i, s) in self.status_subs.iter().enumerate() {
            update_connections(s);
            while let Some(st) = receive(s)? {
                self.last_status[i] = Some(st);
            }
        }
        Ok(())
    }

    fn drain_health(&self, out: &mut Outcome, on_line: &mut impl FnMut(Line)) -> Result<()> {
        update_connections(&self.health_sub);
        while let Some(h) = receive::<HealthMsg>(&self.health_sub)? {
            if h.reporter == role::AGGREGATOR {
                // Journaled: it comes on the alarm service with the journal's fields.
                continue;
            }
            let rec = health_record(&h);
            on_line(Line::Health(&rec));
            out.health.push(rec);
        }
        Ok(())
    }

    /// The last heartbeat of `p`.
    fn last(&self, p: Process) -> Option<ProcessStatus> {
        let i = Process::MONITORED.iter().position(|q| *q == p)?;
        self.last_status[i]
    }

    /// Its last heartbeat said it finished its stream.
    fn finished(&self, p: Process) -> bool {
        self.last(p).is_some_and(|s| s.state == state::DONE)
    }

    /// The start handshake is over: the aggregator runs (or already finished).
    fn handshake_done(&self) -> bool {
        self.last(Process::Aggregator)
            .is_some_and(|s| matches!(s.state, state::RUNNING | state::DONE))
    }

    /// A health event about `p`, as its supervisor sees it.
    fn publish_health(&self, p: &Proc, lvl: u32, reason: u32, st: Option<ExitStatus>) {
        use std::os::unix::process::ExitStatusExt;
        let (r, index) = p.process().role_index();
        let msg = HealthMsg {
            t_mono_ns: monotonic_ns(),
            role: r,
            index,
            pid: p.child.id(),
            level: lvl,
            reason,
            restarts: p.budget.total(),
            reporter: role::LAUNCHER,
            exit_code: st.and_then(|s| s.code()).unwrap_or(0),
            exit_signal: st.and_then(|s| s.signal()).unwrap_or(0),
            ..HealthMsg::default()
        };
        update_connections(&self.health_pub);
        let _ = bus::send(&self.health_pub, msg);
        bus::notify(&self.alarm_wake);
    }

    fn statuses(&self) -> Vec<(String, ProcessStatus)> {
        Process::MONITORED
            .iter()
            .zip(&self.last_status)
            .filter_map(|(p, s)| s.map(|s| (p.name().to_string(), s)))
            .collect()
    }
}

/// What the supervision loop runs with.
struct Supervisor<'a> {
    spec: &'a Spec,
    paths: RunPaths,
    ports: Ports,
    started_unix_s: u64,
}

/// What became of one process in one pass of the loop.
enum Step {
    Same,
    Restarted,
    /// It ended the pipeline: the message says why.
    Failed(String),
}

impl Supervisor<'_> {
    fn write_pipeline_file(&self, procs: &[Proc]) -> Result<()> {
        rundir::write(&PipelineFile {
            name: self.spec.name.clone(),
            launcher_pid: std::process::id(),
            processes: procs
                .iter()
                .map(|p| ProcessEntry {
                    name: p.process().name().to_string(),
                    pid: p.child.id(),
                    restarts: p.budget.total(),
                })
                .collect(),
            alarm_log: self.paths.alarm_log.clone(),
            run: Some(self.spec.run),
            config: self.paths.config.clone(),
            source: self.spec.source_text.clone(),
            started_unix_s: self.started_unix_s,
        })
    }

    /// A restart whose backoff has passed.
    fn restart(&self, p: &mut Proc, now: Instant) -> Step {
        p.restart_at = None;
        let service = if p.process().resumes() {
            p.service.resumed()
        } else {
            p.service.clone()
        };
        match children::spawn(&service, &self.paths) {
            Ok(child) => {
                p.child = child;
                p.exit = None;
                p.budget.restarted(now);
                self.ports
                    .publish_health(p, level::OK, health_reason::RESTARTED, None);
                Step::Restarted
            }
            Err(e) => Step::Failed(format!("{}: restart failed: {e:#}", p.process())),
        }
    }

    /// Looks at one process: restarts it when due, notices its exit and decides.
    fn step(&self, p: &mut Proc, now: Instant, out: &Outcome, stopping: bool) -> Step {
        if let Some(at) = p.restart_at {
            if now < at || stopping {
                return Step::Same;
            }
            return self.restart(p, now);
        }
        if p.exit.is_some() && p.clean_exit_at.is_none() {
            return Step::Same;
        }
        if p.exit.is_none() {
            p.exit = p.child.try_wait().ok().flatten();
        }
        let Some(st) = p.exit else {
            return Step::Same;
        };
        // A recorder exits 0 only at its normal end (end of stream, its count, its
        // deadline); its DONE status may not have been read yet when its exit is seen.
        let finished = self.ports.finished(p.process())
            || out.end_of_stream
            || p.process() == Process::Recorder;
        if stopping || (st.success() && finished) {
            p.clean_exit_at = None;
            return Step::Same;
        }
        // A clean exit whose DONE status (or the end of the stream) is not read yet: the
        // next rounds read them; after a second it is an early exit.
        if st.success() {
            let seen = *p.clean_exit_at.get_or_insert(now);
            if now.duration_since(seen) < CLEAN_EXIT_GRACE {
                return Step::Same;
            }
        }
        p.clean_exit_at = None;
        // The dead process's ports would hold the others up: clean at once.
        self.ports.bus.cleanup_dead_nodes();
        self.ports
            .publish_health(p, level::ERROR, health_reason::EXITED, Some(st));
        let restartable = p.process() != Process::Recorder && !out.end_of_stream;
        let why = match p.budget.on_exit(now, ExitKind::of(st), restartable) {
            Decision::Restart { after, nth } => {
                eprintln!(
                    "health: {} (pid {}) exited with {st}; restarting in {} ms ({nth} of {} in {} s)",
                    p.process(),
                    p.child.id(),
                    after.as_millis(),
                    self.spec.restart_limit,
                    self.spec.restart_window_s
                );
                p.restart_at = Some(now + after);
                return Step::Same;
            }
            Decision::GiveUp(why) => why,
        };
        if why == GiveUp::Limit {
            self.ports
                .publish_health(p, level::ERROR, health_reason::RESTART_LIMIT, Some(st));
        }
        if p.process().optional() {
            // Only a view is lost (other hosts', or the live one): alarms go on locally.
            eprintln!(
                "health: the {} (pid {}) exited with {st} and is not restarted; the pipeline and its local alarms go on. Its log {}:\n{}",
                p.process(),
                p.child.id(),
                p.log.display(),
                children::tail_of(&p.log)
            );
            return Step::Same;
        }
        let why = match why {
            GiveUp::Permanent => "it refused its configuration or input; not restarted".into(),
            GiveUp::Policy => "no restart by the policy".into(),
            GiveUp::Limit => format!(
                "{} restarts within {} s",
                self.spec.restart_limit, self.spec.restart_window_s
            ),
        };
        Step::Failed(format!(
            "{} exited with {st} ({why}); its log {}:\n{}",
            p.process(),
            p.log.display(),
            children::tail_of(&p.log)
        ))
    }

    /// Supervises until the stream is over, a process fails or shutdown is requested.
    /// Returns the failure, if any.
    fn supervise(
        &mut self,
        procs: &mut [Proc],
        shutdown: &Shutdown,
        out: &mut Outcome,
        on_line: &mut impl FnMut(Line),
    ) -> Result<Option<String>> {
        let mut end_at: Option<Instant> = None;
        let mut cleanup_at = Instant::now();
        // When everything but the bridge and the view had exited: they get a moment to
        // forward the end.
        let mut core_done_at: Option<Instant> = None;
        // Run as a systemd unit (`Type=notify`), the launcher speaks for the pipeline:
        // READY=1 once the start handshake is over, WATCHDOG=1 from this loop.
        let mut systemd = tms_bus_schema::notify::Systemd::from_env();
        let mut sleep = Duration::ZERO;
        loop {
            // Events and child exits (`exits::ChildExits`) wake it at once; otherwise it
            // sleeps until a timer of its own is due.
            let _ = bus::wait(&self.ports.alarm_events, sleep);
            self.ports.drain(out, on_line)?;
            if let Some(sd) = &mut systemd {
                sd.tick(monotonic_ns());
                if self.ports.handshake_done() {
                    sd.ready(&format!("pipeline `{}` running", self.spec.name));
                }
            }
            let now = Instant::now();
            if out.end_of_stream {
                end_at.get_or_insert(now);
            }
            let mut changed = false;
            for p in procs.iter_mut() {
                match self.step(p, now, out, shutdown.requested()) {
                    Step::Same => {}
                    Step::Restarted => changed = true,
                    Step::Failed(why) => return Ok(Some(why)),
                }
            }
            if changed {
                let _ = self.write_pipeline_file(procs);
            }
            let watchdog = systemd
                .as_ref()
                .and_then(|s| s.watchdog())
                .map(|w| now + Duration::from_nanos(w.period_ns()));
            sleep = exits::sleep_for(
                now,
                procs
                    .iter()
                    .flat_map(|p| [p.restart_at, p.clean_exit_at.map(|t| t + CLEAN_EXIT_GRACE)])
                    .chain([watchdog])
                    .flatten(),
            );
            // A child that dies is cleaned up when its exit is seen (`step`); this is for
            // the others (an external source).
            if cleanup_at.elapsed() > Duration::from_secs(10) {
                cleanup_at = now;
                self.ports.bus.cleanup_dead_nodes();
            }
            if shutdown.requested() {
                out.interrupted = true;
                return Ok(None);
            }
            if procs
                .iter()
                .filter(|p| !p.process().optional())
                .all(Proc::over)
            {
                core_done_at.get_or_insert(now);
            }
            // After the end of the stream the processes exit by themselves; give them time.
            if procs.iter().all(Proc::over)
                || core_done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(3))
                || end_at.is_some_and(|t| t.elapsed() > Duration::from_secs(15))
            {
                return Ok(None);
            }
        }
    }
}

/// A clean exit seen before the process's DONE status or the end of the stream is an early
/// exit if neither is read within this time.
const CLEAN_EXIT_GRACE: Duration = Duration::from_secs(1);

/// Runs the pipeline to its end (replay done and drained), or until SIGINT/SIGTERM.
/// `on_line` sees every alarm and health event as it comes; the aggregator writes its
/// summary to `summary_path`.
pub fn run(
    spec: &Spec,
    shutdown: &Shutdown,
    mut on_line: impl FnMut(Line),
    summary_path: Option<&Path>,
) -> Result<Outcome> {
    let paths = prepare(spec)?;
    let services = children::services(spec, &paths, summary_path);
    // Refuse here, once, what a process would refuse: it would only be restarted.
    for s in &services {
        s.check()
            .with_context(|| format!("pipeline `{}`: {}", spec.name, s.process()))?;
    }
    let ports = Ports::open(&spec.name)?;
    let budget = RestartBudget::new(spec.restart, spec.restart_limit, spec.restart_window_s);
    // Before the children: an exit at their start wakes the supervisor too.
    let exits =
        exits::ChildExits::watch(&spec.name).context("cannot watch the children's exits")?;
    let mut procs = children::spawn_all(services, &paths, &budget)?;
    let mut sv = Supervisor {
        spec,
        paths,
        ports,
        started_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs()),
    };
    let mut out = Outcome {
        events: Vec::new(),
        health: Vec::new(),
        end_of_stream: false,
        interrupted: false,
        summary: None,
        statuses: Vec::new(),
    };
    let failure = match sv.write_pipeline_file(&procs) {
        Ok(()) => sv.supervise(&mut procs, shutdown, &mut out, &mut on_line),
        Err(e) => Err(e),
    };
    if let Some(sd) = tms_bus_schema::notify::Systemd::from_env() {
        sd.stopping(&format!("pipeline `{}` stopping", spec.name));
    }
    // What was published just before the end: the supervision loop stops once it sees
    // every process over, and an alarm (the end of the stream among them) published
    // between its last drain and the aggregator's exit would be lost. Seen under
    // overload: `bench --pipelines 16` under SCHED_FIFO, a pipeline whose 10,000 samples
    // were all decided reported "ended before its stream did".
    let _ = sv.ports.drain(&mut out, &mut on_line);
    children::stop(&mut procs);
    out.statuses = sv.ports.statuses();
    drop(exits);
    drop(sv);
    tms_bus_schema::remove_files(&spec.name);
    rundir::remove(&spec.name);
    if let Some(p) = summary_path {
        out.summary = std::fs::read_to_string(p)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    }
    if let Some(f) = failure? {
        bail!("pipeline `{}` failed: {f}", spec.name);
    }
    if !out.interrupted && !out.end_of_stream {
        let said = out
            .statuses
            .iter()
            .find(|(n, _)| n == Process::Aggregator.name())
            .map_or("no status heard".to_string(), |(_, s)| {
                format!(
                    "its last status {}, {} samples decided",
                    state::name(s.state),
                    s.samples_in
                )
            });
        let log = procs
            .iter()
            .find(|p| p.process() == Process::Aggregator)
            .map(|p| {
                format!(
                    "; its log {}:\n{}",
                    p.log.display(),
                    children::tail_of(&p.log)
                )
            })
            .unwrap_or_default();
        bail!(
            "pipeline `{}` ended before its stream did: the aggregator's end of the stream never reached the launcher (aggregator: {said}){log}",
            spec.name
        );
    }
    let _ = std::io::stdout().flush();
    Ok(out)
}
