//! The pipeline's processes as typed arguments, and starting and stopping them.

use super::restarts::RestartBudget;
use super::Spec;
use crate::record::RecordArgs;
use crate::rundir;
use crate::service::Service;
use anyhow::{Context, Result};
use nix::sys::signal::Signal;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use tms_bus_schema::Process;

/// Where one run keeps its files (the run dir of [`crate::rundir`]).
pub struct RunPaths {
    pub dir: PathBuf,
    pub config: PathBuf,
    pub alarm_log: PathBuf,
}

impl RunPaths {
    pub fn log(&self, name: &str) -> PathBuf {
        self.dir.join("logs").join(format!("{name}.log"))
    }
}

/// The processes of `spec`, in the order they start: the recorder and the aggregator
/// first (they wait for the others), the workers, the source, the bridge, the view.
pub fn services(spec: &Spec, paths: &RunPaths, summary: Option<&Path>) -> Vec<Service> {
    let name = spec.name.clone();
    let config = Some(paths.config.clone());
    let mut out = Vec::new();
    if let Some(r) = &spec.record {
        out.push(Service::Recorder(RecordArgs {
            name: name.clone(),
            out: Some(r.clone()),
            mcap: None,
            count: None,
            timeout: None,
            handshake: true,
        }));
    }
    out.push(Service::Aggregator(tms_aggregator::Args {
        pipeline: tms_bus_schema::process::PipelineArgs {
            name: name.clone(),
            config: config.clone(),
        },
        baseline_s: spec.baseline_s,
        alarm_log: Some(paths.alarm_log.clone()),
        run: Some(spec.run),
        alarm_subscribers: 1,
        calibration: spec.calibration.clone(),
        wait_recorder: spec.record.is_some(),
        summary: summary.map(Path::to_path_buf),
        state: Some(paths.dir.join("aggregator-state.json")),
        resume: false,
        resume_if_running: false,
    }));
    for observer in 1..=4 {
        out.push(Service::Worker(tms_uio_worker::Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: name.clone(),
                config: config.clone(),
            },
            observer,
            // An external source may come up whenever its user starts it.
            start_timeout_s: if spec.external { 86400.0 } else { 30.0 },
        }));
    }
    if !spec.external {
        out.push(match &spec.feed {
            Some(feed) => Service::Ingest(tms_ingest::Args {
                pipeline: tms_bus_schema::process::PipelineArgs {
                    name: name.clone(),
                    config: config.clone(),
                },
                feed: Some(feed.clone()),
                resume: false,
            }),
            None => Service::Source(tms_replay::Args {
                pipeline: tms_bus_schema::process::PipelineArgs {
                    name: name.clone(),
                    config: config.clone(),
                },
                input: spec.input.clone(),
                scenario: spec.scenario.clone(),
                speed: spec.speed,
                frame_s: spec.frame_s,
                not_before_ns: spec.not_before_ns,
                resume: false,
            }),
        });
    }
    if spec.bridge {
        // Not in the start handshake: the stream starts without waiting for it.
        out.push(Service::Bridge(tms_bridge::Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: name.clone(),
                config: config.clone(),
            },
            operator_log: Some(paths.dir.join(tms_bridge::operator::ACTIONS_FILE)),
        }));
    }
    if spec.view.is_some() {
        // Nor the view: it reads the taps, whenever it is up.
        out.push(Service::View(tms_view::Args {
            pipeline: tms_bus_schema::process::PipelineArgs { name, config },
        }));
    }
    out
}

/// Starts `launcher service ...` for `service`, its standard error to its log.
pub fn spawn(service: &Service, paths: &RunPaths) -> Result<Child> {
    let name = service.process().name();
    let exe = std::env::current_exe().context("cannot find the launcher executable")?;
    let log = paths.log(name);
    let log_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log)
        .with_context(|| format!("cannot create {}", log.display()))?;
    // An ingest of stdin reads the launcher's own standard input.
    let stdin = match service {
        Service::Ingest(a) if matches!(a.feed.as_deref(), Some("stdin" | "-")) => Stdio::inherit(),
        _ => Stdio::null(),
    };
    let mut cmd = Command::new(&exe);
    // Under systemd the launcher is the unit's main process and speaks for the pipeline;
    // its children must not (tms_bus_schema::notify).
    for var in tms_bus_schema::notify::ENV {
        cmd.env_remove(var);
    }
    cmd.arg("service")
        .args(service.argv()?)
        .stdin(stdin)
        .stdout(Stdio::null())
        .stderr(log_file)
        .spawn()
        .with_context(|| format!("cannot start {name}"))
}

/// One supervised process: what it runs, its current child, and its restarts.
pub struct Proc {
    pub service: Service,
    pub child: Child,
    pub log: PathBuf,
    pub exit: Option<ExitStatus>,
    pub budget: RestartBudget,
    /// A restart waiting for its backoff to pass.
    pub restart_at: Option<Instant>,
    /// A clean exit (status 0) seen before its DONE heartbeat or the end of the stream:
    /// when it was seen (the process may have ended its stream, and the status saying so
    /// not be read yet).
    pub clean_exit_at: Option<Instant>,
}

impl Proc {
    pub fn process(&self) -> Process {
        self.service.process()
    }

    /// Exited, and not waiting for a restart.
    pub fn over(&self) -> bool {
        self.exit.is_some() && self.restart_at.is_none()
    }
}

/// Starts every service, in order; on a failure, stops those already started.
pub fn spawn_all(
    services: Vec<Service>,
    paths: &RunPaths,
    budget: &RestartBudget,
) -> Result<Vec<Proc>> {
    let mut procs: Vec<Proc> = Vec::new();
    for service in services {
        match spawn(&service, paths) {
            Ok(child) => procs.push(Proc {
                log: paths.log(service.process().name()),
                service,
                child,
                exit: None,
                budget: budget.clone(),
                restart_at: None,
                clean_exit_at: None,
            }),
            Err(e) => {
                stop(&mut procs);
                return Err(e);
            }
        }
    }
    Ok(procs)
}

/// SIGTERM to every child still running, SIGKILL after 5 s, then reaps them all.
pub fn stop(procs: &mut [Proc]) {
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

/// The last lines of a process's log, for an error message.
pub fn tail_of(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(5)..].join("\n")
}
