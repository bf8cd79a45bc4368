//! `launcher start`: the pipeline's processes as children of the launcher.

use crate::rundir::{self, PipelineFile, ProcessEntry};
use anyhow::{bail, Context, Result};
use nix::sys::signal::Signal;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::{
    alarm_kind, health_reason, level, role, state, AlarmMsg, Bus, HealthMsg, Shutdown,
};
use tms_config::RestartPolicy;
use tms_detection::AlarmRecord;
use tms_records::{alarm_record, health_record, HealthRecord};

/// What the pipeline tells its user as it runs: alarm events and health changes.
#[derive(Debug, Clone, Copy)]
pub enum Line<'a> {
    Alarm(&'a AlarmRecord),
    Health(&'a HealthRecord),
}

/// Everything that defines one pipeline run.
#[derive(Debug, Clone)]
pub struct Spec {
    pub name: String,
    /// The effective configuration, written to the run dir and given to every process.
    pub config_toml: String,
    pub input: Option<PathBuf>,
    pub fault: String,
    pub magnitude: Option<f64>,
    pub inject_k: Option<usize>,
    /// Shape of the simulated fault (step, ramp:S, intermittent:ON,OFF).
    pub shape: String,
    /// More simultaneous faults of the simulated plant (`FAULT[:MAG][@S][/SHAPE]`).
    pub also_fault: Vec<String>,
    pub steps: Option<usize>,
    pub seed: u64,
    pub speed: String,
    pub baseline_samples: usize,
    pub alarm_log: Option<PathBuf>,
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
}

/// One child process.
pub struct Proc {
    pub name: String,
    pub child: Child,
    pub log: PathBuf,
    pub exit: Option<std::process::ExitStatus>,
    args: Vec<String>,
    /// When it was restarted, within the restart window.
    restarts: Vec<Instant>,
    /// Restarts since the pipeline started.
    restarts_total: u32,
    /// A restart waiting for its backoff to pass.
    restart_at: Option<Instant>,
}

impl Proc {
    fn role_index(&self) -> (u32, u32) {
        match self.name.strip_prefix("worker-") {
            Some(j) => (role::WORKER, j.parse().unwrap_or(0)),
            None if self.name == "aggregator" => (role::AGGREGATOR, 0),
            None if self.name == "recorder" => (role::RECORDER, 0),
            None if self.name == "bridge" => (role::BRIDGE, 0),
            None => (role::SOURCE, 0),
        }
    }
}

/// How a run ended.
#[derive(Debug)]
pub struct Outcome {
    pub events: Vec<AlarmRecord>,
    pub health: Vec<HealthRecord>,
    pub end_of_stream: bool,
    pub interrupted: bool,
    pub summary: Option<serde_json::Value>,
    pub statuses: Vec<(String, tms_bus_schema::ProcessStatus)>,
}

/// SIGTERM to every child still running, SIGKILL after 5 s, then reaps them all.
fn stop_children(procs: &mut [Proc]) {
    let pids: Vec<u32> = procs
        .iter()
        .filter(|p| p.exit.is_none())
        .map(|p| p.child.id())
        .collect();
    if !rundir::signal_and_wait(&pids, Signal::SIGTERM, Duration::from_secs(5)) {
        rundir::signal_and_wait(&pids, Signal::SIGKILL, Duration::from_secs(2));
    }
    for p in procs.iter_mut().filter(|p| p.exit.is_none()) {
        p.exit = p.child.wait().ok();
    }
}

fn tail_of(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(5)..].join("\n")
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

fn replay_args(spec: &Spec, cfg: &str) -> Vec<String> {
    let mut src = vec![
        "source".to_string(),
        "--name".into(),
        spec.name.clone(),
        "--config".into(),
        cfg.to_string(),
        "--speed".into(),
        spec.speed.clone(),
        "--seed".into(),
        spec.seed.to_string(),
        "--fault".into(),
        spec.fault.clone(),
    ];
    if let Some(m) = spec.magnitude {
        src.push("--magnitude".into());
        src.push(m.to_string());
    }
    src.push("--shape".into());
    src.push(spec.shape.clone());
    for a in &spec.also_fault {
        src.push(format!("--also-fault={a}"));
    }
    if let Some(k) = spec.inject_k {
        src.push("--inject".into());
        src.push(k.to_string());
    }
    if let Some(n) = spec.steps {
        src.push("--steps".into());
        src.push(n.to_string());
    }
    src
}

/// Runs the pipeline to its end (replay done and drained), or until SIGINT/SIGTERM.
/// `on_event` sees every alarm event as it comes. `extra_status` lists process names
/// whose last heartbeats the outcome should carry (for `bench`).
pub fn run(
    spec: &Spec,
    shutdown: &Shutdown,
    mut on_line: impl FnMut(Line),
    summary_path: Option<&Path>,
) -> Result<Outcome> {
    tms_bus_schema::validate_pipeline_name(&spec.name).map_err(anyhow::Error::msg)?;
    clean_stale(&spec.name)?;
    let dir = rundir::dir(&spec.name);
    std::fs::create_dir_all(dir.join("logs"))
        .with_context(|| format!("cannot create run dir {}", dir.display()))?;
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, &spec.config_toml)
        .with_context(|| format!("cannot write {}", config_path.display()))?;
    let alarm_log = spec
        .alarm_log
        .clone()
        .unwrap_or_else(|| dir.join("alarms.jsonl"));

    // Our own alarm subscriber exists before the aggregator starts; the aggregator waits
    // for it, so no event is lost to a late start.
    let bus = Bus::open(&spec.name, "launcher")?;
    let alarms = bus.alarms()?;
    let alarm_sub = bus::subscriber(&alarms, "alarms")?;
    let alarm_events = bus::listener(&bus.event("alarms")?, "alarms")?;
    let alarm_wake = bus::notifier(&bus.event("alarms")?, "alarms")?;
    let health_topic = bus.health()?;
    let health_sub = bus::subscriber(&health_topic, "health")?;
    let health_pub = bus::publisher(&health_topic, "health")?;
    let names = tms_bus_schema::process::PROCESSES_AND_BRIDGE;
    let status_subs = names
        .iter()
        .map(|n| bus.status(n).and_then(|t| bus::subscriber(&t, n)))
        .collect::<Result<Vec<_>, _>>()?;

    let exe = std::env::current_exe().context("cannot find the launcher executable")?;
    let cfg = config_path.to_string_lossy().to_string();
    let mut commands: Vec<(String, Vec<String>)> = Vec::new();
    let mut agg = vec![
        "aggregator".to_string(),
        "--name".into(),
        spec.name.clone(),
        "--config".into(),
        cfg.clone(),
        "--baseline-samples".into(),
        spec.baseline_samples.to_string(),
        "--alarm-log".into(),
        alarm_log.to_string_lossy().to_string(),
        "--alarm-subscribers".into(),
        "1".into(),
        "--state".into(),
        dir.join("aggregator-state.json")
            .to_string_lossy()
            .to_string(),
    ];
    if let Some(s) = summary_path {
        agg.push("--summary".into());
        agg.push(s.to_string_lossy().to_string());
    }
    if let Some(c) = &spec.calibration {
        agg.push("--calibration".into());
        agg.push(c.to_string_lossy().to_string());
    }
    if let Some(r) = &spec.record {
        agg.push("--wait-recorder".into());
        commands.push((
            "recorder".into(),
            vec![
                "recorder".into(),
                "--name".into(),
                spec.name.clone(),
                "--out".into(),
                r.to_string_lossy().to_string(),
                "--handshake".into(),
            ],
        ));
    }
    commands.push(("aggregator".into(), agg));
    for j in 1..=4 {
        commands.push((
            format!("worker-{j}"),
            vec![
                "worker".into(),
                "--name".into(),
                spec.name.clone(),
                "--config".into(),
                cfg.clone(),
                "--observer".into(),
                j.to_string(),
                // An external source may come up whenever its user starts it.
                "--start-timeout-s".into(),
                if spec.external { "86400" } else { "30" }.into(),
            ],
        ));
    }
    let mut src = if let Some(feed) = &spec.feed {
        vec![
            "ingest".to_string(),
            "--name".into(),
            spec.name.clone(),
            "--config".into(),
            cfg.clone(),
            "--feed".into(),
            feed.clone(),
        ]
    } else {
        replay_args(spec, &cfg)
    };
    if spec.feed.is_none() {
        if let Some(i) = &spec.input {
            src.push("--input".into());
            src.push(i.to_string_lossy().to_string());
        }
    }
    if !spec.external {
        commands.push(("source".into(), src));
    }
    if spec.bridge {
        // Not in the start handshake: the stream starts without waiting for it.
        commands.push((
            "bridge".into(),
            vec![
                "bridge".into(),
                "--name".into(),
                spec.name.clone(),
                "--config".into(),
                cfg.clone(),
            ],
        ));
    }

    let spawn = |name: &str, args: &[String]| -> Result<(Child, PathBuf)> {
        let log = dir.join("logs").join(format!("{name}.log"));
        let log_file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log)
            .with_context(|| format!("cannot create {}", log.display()))?;
        // An ingest of stdin reads the launcher's own standard input.
        let stdin = if name == "source"
            && spec
                .feed
                .as_deref()
                .is_some_and(|f| f == "stdin" || f == "-")
        {
            Stdio::inherit()
        } else {
            Stdio::null()
        };
        let child = Command::new(&exe)
            .arg("service")
            .args(args)
            .stdin(stdin)
            .stdout(Stdio::null())
            .stderr(log_file)
            .spawn()
            .with_context(|| format!("cannot start {name}"))?;
        Ok((child, log))
    };
    let mut procs: Vec<Proc> = Vec::new();
    for (name, args) in commands {
        match spawn(&name, &args) {
            Ok((child, log)) => procs.push(Proc {
                name,
                child,
                log,
                exit: None,
                args,
                restarts: Vec::new(),
                restarts_total: 0,
                restart_at: None,
            }),
            Err(e) => {
                stop_children(&mut procs);
                return Err(e);
            }
        }
    }
    let started_unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let write_pipeline_file = |procs: &[Proc]| {
        rundir::write(&PipelineFile {
            name: spec.name.clone(),
            launcher_pid: std::process::id(),
            processes: procs
                .iter()
                .map(|p| ProcessEntry {
                    name: p.name.clone(),
                    pid: p.child.id(),
                    restarts: p.restarts_total,
                })
                .collect(),
            alarm_log: alarm_log.clone(),
            config: config_path.clone(),
            source: spec.source_text.clone(),
            started_unix_s,
        })
    };
    write_pipeline_file(&procs)?;

    let mut outcome = Outcome {
        events: Vec::new(),
        health: Vec::new(),
        end_of_stream: false,
        interrupted: false,
        summary: None,
        statuses: Vec::new(),
    };
    let mut last_status: Vec<Option<tms_bus_schema::ProcessStatus>> = vec![None; names.len()];
    let mut failure: Option<String> = None;
    let mut end_at: Option<Instant> = None;
    let mut cleanup_at = Instant::now();
    // When everything but the bridge had exited: it gets a moment to forward the end.
    let mut core_done_at: Option<Instant> = None;
    let publish_health = |p: &Proc, lvl: u32, reason: u32, st: Option<std::process::ExitStatus>| {
        use std::os::unix::process::ExitStatusExt;
        let (r, index) = p.role_index();
        let msg = HealthMsg {
            t_mono_ns: monotonic_ns(),
            role: r,
            index,
            pid: p.child.id(),
            level: lvl,
            reason,
            restarts: p.restarts_total,
            reporter: role::LAUNCHER,
            exit_code: st.and_then(|s| s.code()).unwrap_or(0),
            exit_signal: st.and_then(|s| s.signal()).unwrap_or(0),
            ..HealthMsg::default()
        };
        update_connections(&health_pub);
        let _ = bus::send(&health_pub, msg);
        bus::notify(&alarm_wake);
    };
    loop {
        update_connections(&alarm_sub);
        update_connections(&health_sub);
        let _ = bus::wait(&alarm_events, Duration::from_millis(20));
        while let Some(m) = receive::<AlarmMsg>(&alarm_sub)? {
            if m.kind == alarm_kind::END_OF_STREAM {
                outcome.end_of_stream = true;
                end_at.get_or_insert_with(Instant::now);
                continue;
            }
            let rec = alarm_record(&m);
            on_line(Line::Alarm(&rec));
            outcome.events.push(rec);
        }
        while let Some(h) = receive::<HealthMsg>(&health_sub)? {
            let rec = health_record(&h);
            on_line(Line::Health(&rec));
            outcome.health.push(rec);
        }
        for (i, s) in status_subs.iter().enumerate() {
            update_connections(s);
            while let Some(st) = receive(s)? {
                last_status[i] = Some(st);
            }
        }
        let mut changed = false;
        for p in procs.iter_mut() {
            if let Some(at) = p.restart_at {
                if Instant::now() < at || shutdown.requested() {
                    continue;
                }
                p.restart_at = None;
                // A restarted source or aggregator takes over where the stream is.
                let mut args = p.args.clone();
                if matches!(p.name.as_str(), "source" | "aggregator") {
                    args.push("--resume".into());
                }
                match spawn(&p.name, &args) {
                    Ok((child, _)) => {
                        p.child = child;
                        p.exit = None;
                        p.restarts.push(Instant::now());
                        p.restarts_total += 1;
                        publish_health(p, level::OK, health_reason::RESTARTED, None);
                        changed = true;
                    }
                    Err(e) => {
                        failure = Some(format!("{}: restart failed: {e:#}", p.name));
                    }
                }
                continue;
            }
            if p.exit.is_some() {
                continue;
            }
            p.exit = p.child.try_wait().ok().flatten();
            let Some(st) = p.exit else { continue };
            if shutdown.requested() {
                continue;
            }
            // Its last heartbeat said it finished its stream: a normal end.
            let finished = names
                .iter()
                .position(|n| *n == p.name)
                .and_then(|i| last_status[i])
                .is_some_and(|s| s.state == state::DONE);
            let normal_end = st.success() && (finished || outcome.end_of_stream);
            if normal_end {
                continue;
            }
            // The dead process's ports would hold the others up: clean at once.
            bus.cleanup_dead_nodes();
            publish_health(p, level::ERROR, health_reason::EXITED, Some(st));
            let wanted = match spec.restart {
                RestartPolicy::Never => false,
                RestartPolicy::OnFailure => !st.success(),
                RestartPolicy::Always => true,
            } && p.name != "recorder"
                && !outcome.end_of_stream;
            let bridge = p.name == "bridge";
            let window = Duration::from_secs_f64(spec.restart_window_s.max(0.0));
            p.restarts.retain(|t| t.elapsed() < window);
            if wanted && (p.restarts.len() as u32) < spec.restart_limit {
                let backoff = Duration::from_millis(100 << p.restarts.len().min(5));
                eprintln!(
                    "health: {} (pid {}) exited with {st}; restarting in {} ms ({} of {} in {} s)",
                    p.name,
                    p.child.id(),
                    backoff.as_millis(),
                    p.restarts.len() + 1,
                    spec.restart_limit,
                    spec.restart_window_s
                );
                p.restart_at = Some(Instant::now() + backoff);
                continue;
            }
            if wanted {
                publish_health(p, level::ERROR, health_reason::RESTART_LIMIT, Some(st));
            }
            if bridge {
                // Only the view from other hosts is lost: alarms go on locally.
                eprintln!(
                    "health: the bridge (pid {}) exited with {st} and is not restarted; the pipeline and its local alarms go on. Its log {}:\n{}",
                    p.child.id(),
                    p.log.display(),
                    tail_of(&p.log)
                );
                continue;
            }
            if failure.is_none() {
                let why = if wanted {
                    format!(
                        "{} restarts within {} s",
                        spec.restart_limit, spec.restart_window_s
                    )
                } else {
                    "no restart by the policy".to_string()
                };
                failure = Some(format!(
                    "{} exited with {st} ({why}); its log {}:\n{}",
                    p.name,
                    p.log.display(),
                    tail_of(&p.log)
                ));
            }
        }
        if changed {
            let _ = write_pipeline_file(&procs);
        }
        if cleanup_at.elapsed() > Duration::from_secs(1) {
            cleanup_at = Instant::now();
            bus.cleanup_dead_nodes();
        }
        if shutdown.requested() {
            outcome.interrupted = true;
            break;
        }
        let over = |p: &Proc| p.exit.is_some() && p.restart_at.is_none();
        if procs.iter().filter(|p| p.name != "bridge").all(over) {
            core_done_at.get_or_insert_with(Instant::now);
        }
        if failure.is_some()
            || procs.iter().all(over)
            || core_done_at.is_some_and(|t| t.elapsed() > Duration::from_secs(3))
        {
            break;
        }
        // After the end of the stream the processes exit by themselves; give them time.
        if end_at.is_some_and(|t| t.elapsed() > Duration::from_secs(15)) {
            break;
        }
    }
    // Health events published just before the end.
    while let Some(h) = receive::<HealthMsg>(&health_sub)? {
        let rec = health_record(&h);
        on_line(Line::Health(&rec));
        outcome.health.push(rec);
    }
    stop_children(&mut procs);
    drop(alarm_sub);
    drop(health_sub);
    drop(health_pub);
    drop(health_topic);
    drop(alarm_wake);
    drop(status_subs);
    drop(alarms);
    drop(bus);
    tms_bus_schema::remove_files(&spec.name);
    rundir::remove(&spec.name);
    outcome.statuses = names
        .iter()
        .zip(last_status)
        .filter_map(|(n, s)| s.map(|s| (n.to_string(), s)))
        .collect();
    if let Some(p) = summary_path {
        outcome.summary = std::fs::read_to_string(p)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
    }
    if let Some(f) = failure {
        bail!("pipeline `{}` failed: {f}", spec.name);
    }
    if !outcome.interrupted && !outcome.end_of_stream {
        bail!("pipeline `{}` ended before its stream did", spec.name);
    }
    let _ = std::io::stdout().flush();
    Ok(outcome)
}
