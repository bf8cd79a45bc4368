//! `launcher status`: the processes of a running pipeline, or of remote ones.

use crate::rundir::{self, PipelineFile, ProcessEntry};
use anyhow::{bail, Result};
use serde_json::{json, Value};
use std::io::Write;
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::{role, state, Bus, Process, ProcessStatus};

/// The latest heartbeat of each process, by name.
pub type Statuses = Vec<(String, Option<ProcessStatus>)>;

/// The latest heartbeat of each process of the pipeline file (the six of the pipeline,
/// and the bridge where it runs), read for up to `wait`. None if no pipeline file.
pub fn read_statuses(name: &str, wait: Duration) -> Result<Option<Statuses>> {
    let Some(file) = rundir::read(name)? else {
        return Ok(None);
    };
    let mut names: Vec<String> = Process::PIPELINE
        .iter()
        .map(|p| p.name().to_string())
        .collect();
    for p in &file.processes {
        let recorder = p.name.parse() == Ok(Process::Recorder);
        if !names.contains(&p.name) && !recorder {
            names.push(p.name.clone());
        }
    }
    let bus = Bus::open(name, &format!("status-{}", std::process::id()))?;
    let subs = names
        .iter()
        .map(|n| bus.status(n).and_then(|t| bus::subscriber(&t, n)))
        .collect::<Result<Vec<_>, _>>()?;
    let mut latest: Vec<Option<ProcessStatus>> = vec![None; names.len()];
    let t0 = Instant::now();
    while t0.elapsed() < wait {
        for (i, s) in subs.iter().enumerate() {
            update_connections(s);
            while let Some(st) = receive(s)? {
                latest[i] = Some(st);
            }
        }
        if latest.iter().all(|s| s.is_some()) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(Some(names.into_iter().zip(latest).collect()))
}

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    #[arg(long, default_value = "default")]
    pub name: String,
    /// One JSON object with a `processes` array (with --remote: a `pipelines` array).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// Reading pipelines on other hosts over Zenoh, through their bridges.
#[derive(clap::Args, Debug, Clone)]
pub struct RemoteArgs {
    /// Zenoh endpoint to connect to, `tls/HOST:PORT` (with --config) or `tcp/HOST:PORT`
    /// (plain: for loopback; warned about elsewhere): the fleet's router, or a bridge
    /// that listens (repeatable). Instead of the local pipeline --name.
    #[arg(long, value_name = "ENDPOINT")]
    pub remote: Vec<String>,
    /// With --remote: the pipelines to show, a glob over their names (`*`, `?`).
    #[arg(long, default_value = "*", requires = "remote", value_name = "GLOB")]
    pub pipeline: String,
    /// With --remote: the bridges' `[bridge] key_prefix`.
    #[arg(long, default_value = "tms", requires = "remote")]
    pub key_prefix: String,
    /// With --remote: this desk's config, whose `[fleet.tls]` (the fleet's CA, the desk's
    /// certificate and key, as `launcher fleet-certs` makes them) a `tls/` endpoint needs.
    #[arg(long, requires = "remote", value_name = "FILE")]
    pub config: Option<std::path::PathBuf>,
}

impl RemoteArgs {
    pub fn remote(&self) -> Result<tms_bridge::remote::Remote> {
        remote_of(
            &self.remote,
            &self.key_prefix,
            &self.pipeline,
            self.config.as_deref(),
        )
    }
}

/// How a desk reaches the fleet: endpoints, keys, and the TLS files of `config`.
pub fn remote_of(
    endpoints: &[String],
    key_prefix: &str,
    pipeline: &str,
    config: Option<&std::path::Path>,
) -> Result<tms_bridge::remote::Remote> {
    let tls = match config {
        Some(p) => tms_config::Config::read(Some(p))?.fleet.tls,
        None => None,
    };
    Ok(tms_bridge::remote::Remote {
        connect: endpoints.to_vec(),
        key_prefix: key_prefix.to_string(),
        pipeline: pipeline.to_string(),
        tls,
    })
}

pub fn status(args: StatusArgs) -> Result<()> {
    if !args.remote.remote.is_empty() {
        return tms_bridge::remote::status(tms_bridge::remote::StatusOptions {
            remote: args.remote.remote()?,
            json: args.json,
        });
    }
    let Some(file) = rundir::read(&args.name)? else {
        bail!("no pipeline named `{}` is running", args.name);
    };
    let launcher_alive = rundir::alive(file.launcher_pid);
    let statuses = read_statuses(&args.name, Duration::from_millis(600))?.unwrap_or_default();
    let now = tms_bus_schema::clock::monotonic_ns();
    let deadline_ms = tms_config::Config::read(Some(&file.config))
        .map(|c| c.pipeline.health_deadline_s * 1e3)
        .unwrap_or(tms_bus_schema::qos::HEALTH_DEADLINE_MS as f64);
    let alarms = alarm_summary(&file);
    let rows: Vec<Value> = file
        .processes
        .iter()
        .map(|entry| {
            let st = statuses
                .iter()
                .find(|(n, _)| *n == entry.name)
                .and_then(|(_, s)| *s);
            row(entry, st, now, deadline_ms)
        })
        .collect();
    if args.json {
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "{}",
            serde_json::to_string_pretty(&json!({
                "pipeline": file.name,
                "launcher_pid": file.launcher_pid,
                "launcher_alive": launcher_alive,
                "launcher_level": if launcher_alive { "OK" } else { "ERROR" },
                "source": file.source,
                "alarm_log": file.alarm_log,
                "run": file.run.map(|r| r.to_string()),
                "alarms": alarms,
                "processes": rows,
            }))?
        )?;
        return Ok(());
    }
    print_table(&file, launcher_alive, &rows, &alarms)?;
    Ok(())
}

/// Each fault's alarm state after the journal's newest line (what the aggregator last
/// journaled), and that line's event_seq and time; null fields without a journal.
fn alarm_summary(file: &PipelineFile) -> Value {
    match tms_aggregator::newest_entry(&file.alarm_log) {
        Ok(Some(e)) => json!({
            "state": tms_plant::Fault::ALL
                .iter()
                .zip(e.alarm_state)
                .map(|(f, s)| json!({ "fault": f.number(), "name": f.name(), "state": s.name() }))
                .collect::<Vec<Value>>(),
            "event_seq": e.event_seq,
            "time": e.time,
            "event": e.event,
        }),
        Ok(None) => json!({ "state": null }),
        Err(e) => json!({ "state": null, "error": format!("{e:#}") }),
    }
}

/// One process's row: its heartbeat's counters and a health level.
fn row(entry: &ProcessEntry, st: Option<ProcessStatus>, now: u64, deadline_ms: f64) -> Value {
    let alive = rundir::alive(entry.pid);
    let state_name = match (alive, st) {
        (false, Some(s)) if s.state == state::DONE => "done".to_string(),
        (false, _) => "exited".to_string(),
        // The detector cannot vote: say so rather than "running".
        (true, Some(s)) if s.not_armed != 0 && s.state == state::RUNNING => {
            "running, not armed".to_string()
        }
        (true, Some(s)) => state::name(s.state).to_string(),
        (true, None) => "no heartbeat".to_string(),
    };
    let s = st.unwrap_or_default();
    let age_ms = if st.is_some() {
        (now.saturating_sub(s.heartbeat_ns)) as f64 / 1e6
    } else {
        f64::NAN
    };
    // ROS-diagnostics levels: a process that died or failed is ERROR, one whose
    // heartbeat is older than the deadline STALE, one restarted WARN.
    let level = match state_name.as_str() {
        "done" => "OK",
        "exited" | "failed" => "ERROR",
        // An idle process beats slower and says so: its own period counts.
        _ if age_ms.is_nan()
            || age_ms > s.stale_after_ns((deadline_ms * 1e6) as u64) as f64 / 1e6 =>
        {
            "STALE"
        }
        _ if entry.restarts > 0 || s.not_armed != 0 => "WARN",
        _ => "OK",
    };
    let cpu_pct = if s.uptime_ns > 0 {
        100.0 * s.cpu_ns as f64 / s.uptime_ns as f64
    } else {
        0.0
    };
    json!({
        "name": entry.name,
        "level": level,
        "restarts": entry.restarts,
        "role": role::name(s.role),
        "pid": entry.pid,
        "state": state_name,
        "samples_in": s.samples_in,
        "samples_out": s.samples_out,
        "lost": s.lost,
        "last_seq": s.last_seq,
        "lag": s.lag,
        "gaps": s.gaps,
        "bridged_gaps": s.bridged_gaps,
        // Whether the detector can vote: the aggregator's to say.
        "armed": if s.role == role::AGGREGATOR && st.is_some() {
            json!(s.not_armed == 0)
        } else {
            json!(null)
        },
        "rejected": s.rejected.iter().sum::<u64>(),
        "rejected_by_reason": tms_bus_schema::REJECT_REASONS
            .iter()
            .zip(s.rejected)
            .map(|(r, n)| (r.to_string(), json!(n)))
            .collect::<serde_json::Map<String, Value>>(),
        "heartbeat_age_ms": if age_ms.is_finite() { json!(age_ms) } else { json!(null) },
        "cpu_pct": cpu_pct,
        "rss_mib": s.max_rss_kib as f64 / 1024.0,
    })
}

/// The rows for a human.
fn print_table(
    file: &PipelineFile,
    launcher_alive: bool,
    rows: &[Value],
    alarms: &Value,
) -> std::io::Result<()> {
    // A closed pipe (`| head`) is an error the caller ends quietly on, not a panic.
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "pipeline `{}` (launcher pid {}): {}\nrun {}; journal: {}",
        file.name,
        file.launcher_pid,
        file.source,
        file.run.map_or("?".to_string(), |r| r.to_string()),
        file.alarm_log.display()
    )?;
    if let Some(states) = alarms["state"].as_array() {
        let list: Vec<String> = states
            .iter()
            .map(|a| {
                format!(
                    "{} {}",
                    a["name"].as_str().unwrap_or("?"),
                    a["state"].as_str().unwrap_or("?")
                )
            })
            .collect();
        writeln!(
            out,
            "alarms: {} (after event {} at {})",
            list.join(", "),
            alarms["event_seq"],
            alarms["time"].as_str().unwrap_or("?")
        )?;
    }
    if !launcher_alive {
        writeln!(
            out,
            "launcher ERROR: pid {} is dead; its processes run unsupervised. `launcher start --name {}` cleans up and starts again",
            file.launcher_pid, file.name
        )?;
    }
    writeln!(
        out,
        "{:<11} {:<6} {:>8} {:>8} {:<12} {:>10} {:>10} {:>6} {:>6} {:>8} {:>6} {:>7} {:>8}",
        "process",
        "level",
        "restarts",
        "pid",
        "state",
        "in",
        "out",
        "lost",
        "gaps",
        "rejected",
        "lag",
        "cpu %",
        "rss MiB"
    )?;
    for r in rows {
        writeln!(
            out,
            "{:<11} {:<6} {:>8} {:>8} {:<12} {:>10} {:>10} {:>6} {:>6} {:>8} {:>6} {:>7.2} {:>8.1}",
            r["name"].as_str().unwrap_or(""),
            r["level"].as_str().unwrap_or(""),
            r["restarts"].as_u64().unwrap_or(0),
            r["pid"].as_u64().unwrap_or(0),
            r["state"].as_str().unwrap_or(""),
            r["samples_in"].as_u64().unwrap_or(0),
            r["samples_out"].as_u64().unwrap_or(0),
            r["lost"].as_u64().unwrap_or(0),
            r["gaps"].as_u64().unwrap_or(0),
            r["rejected"].as_u64().unwrap_or(0),
            r["lag"].as_u64().unwrap_or(0),
            r["cpu_pct"].as_f64().unwrap_or(0.0),
            r["rss_mib"].as_f64().unwrap_or(0.0)
        )?;
    }
    Ok(())
}
