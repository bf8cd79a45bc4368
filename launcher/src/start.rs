//! `launcher start | stop | status | tail`: the live pipeline as its users drive it.

use crate::common::{load_setup, parse_fault, FaultChoice};
use crate::pipeline::{self, Spec};
use crate::rundir;
use anyhow::{bail, Context, Result};
use nix::sys::signal::Signal;
use serde_json::{json, Value};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::{alarm_kind, role, state, AlarmMsg, Bus, ProcessStatus, Shutdown};
use tms_config::SourceKind;
use tms_detection::AlarmRecord;

/// Every flag overrides the `[pipeline]` key of the same name in the config file.
#[derive(clap::Args, Debug, Clone)]
pub struct StartArgs {
    /// TOML configuration (see deploy/default.toml and deploy/replay-csv.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Fault the simulated plant develops: 0 (none), 1..4 or a name [default: coolant-leak].
    #[arg(long, value_parser = parse_fault)]
    pub fault: Option<FaultChoice>,
    /// Fault magnitude in [0, 1) [default: the fault's Table 2 value, 0.5 for the leak].
    #[arg(long)]
    pub magnitude: Option<f64>,
    /// Time at which the fault starts [s] [default: scenario.k_inj x t_s = 4 s].
    #[arg(long)]
    pub inject_at: Option<f64>,
    /// Shape of the simulated fault: step, ramp:SECONDS (incipient) or
    /// intermittent:ON_S,OFF_S.
    #[arg(long, default_value = "step")]
    pub shape: String,
    /// One more simultaneous fault of the simulated plant:
    /// FAULT[:MAGNITUDE][@ONSET_S][/SHAPE], e.g. `coolant-leak:0.5@8` (repeatable).
    #[arg(long = "also-fault")]
    pub also_fault: Vec<String>,
    /// Sensor-noise seed of the simulated plant [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Samples to simulate [default: scenario.n_samples = 10000, 20 s].
    #[arg(long)]
    pub steps: Option<usize>,
    /// Replay pacing: realtime, max, or a factor of real time such as 10 [default: realtime].
    #[arg(long)]
    pub speed: Option<String>,
    /// Replay this canonical CSV instead of simulating the plant.
    #[arg(long, conflicts_with_all = ["fault", "magnitude", "inject_at", "steps", "seed"])]
    pub input: Option<PathBuf>,
    /// Where the samples come from: replay (the plant or --input), ingest (a live feed,
    /// --feed or [ingest] feed) or external (your program publishes them through
    /// `tms_bus_schema::feed::SampleFeed`) [default: [pipeline] source].
    #[arg(long, value_enum)]
    pub source: Option<SourceChoice>,
    /// A live feed for the ingest process: stdin, file:PATH, udp://HOST:PORT,
    /// tcp://HOST:PORT; columns and units from the config's [ingest] section.
    #[arg(long, conflicts_with_all = ["input", "fault", "magnitude", "inject_at", "steps", "seed", "speed"])]
    pub feed: Option<String>,
    /// Thresholds from a calibration file (`launcher calibrate`) instead of the first
    /// --baseline-samples of the stream.
    #[arg(long, conflicts_with = "baseline_samples")]
    pub calibration: Option<PathBuf>,
    /// Online calibration: thresholds from the first K samples of the stream, detection
    /// from K on [default: 2000]. Risk: a fault already present in those samples raises
    /// the thresholds and is masked; prefer --calibration on healthy data.
    #[arg(long)]
    pub baseline_samples: Option<usize>,
    /// Pipeline name: letters, digits, `-`; pipelines with different names never see each
    /// other [default: default].
    #[arg(long)]
    pub name: Option<String>,
    /// Alarm log (JSON lines, append-only) [default: <run dir>/alarms.jsonl].
    #[arg(long)]
    pub alarm_log: Option<PathBuf>,
    /// Record the sample stream, from its first sample, to this capture file
    /// (`launcher export F --csv` converts it; `--input F` replays it).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Print events as JSON lines (the keys of `diagnose --json`).
    #[arg(long)]
    pub json: bool,
    /// Return once the pipeline is up; it runs on in the background.
    #[arg(long)]
    pub detach: bool,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceChoice {
    Replay,
    Ingest,
    /// No source process: a program of yours publishes the samples
    /// (`tms_bus_schema::feed::SampleFeed`).
    External,
}

impl StartArgs {
    pub fn spec(&self) -> Result<Spec> {
        let setup = load_setup(self.config.as_deref())?;
        let pc = &setup.config.pipeline;
        let external = self.source == Some(SourceChoice::External);
        let ingest = self.source == Some(SourceChoice::Ingest)
            || self.feed.is_some()
            || (self.source.is_none()
                && self.input.is_none()
                && self.fault.is_none()
                && pc.source == SourceKind::Ingest);
        let feed = if ingest {
            let f = self.feed.clone().or_else(|| setup.config.ingest.feed.clone()).context(
                "the ingest source needs a feed: --feed stdin|file:PATH|udp://HOST:PORT|tcp://HOST:PORT, or [ingest] feed",
            )?;
            tms_ingest::Feed::parse(&f, setup.config.ingest.follow)?;
            Some(f)
        } else {
            None
        };
        let calibration = self.calibration.clone().or_else(|| pc.calibration.clone());
        if let Some(c) = &calibration {
            // The aggregator runs the same check; refuse here what it would refuse.
            crate::calibrate::source(c, &setup)?;
        }
        let name = self.name.clone().unwrap_or_else(|| pc.name.clone());
        tms_bus_schema::validate_pipeline_name(&name).map_err(anyhow::Error::msg)?;
        let speed = self.speed.clone().unwrap_or_else(|| pc.speed.clone());
        speed
            .parse::<tms_replay::Speed>()
            .map_err(anyhow::Error::msg)?;
        let t_s = setup.plant.p.t_s;
        // The source: a CSV named on the command line, a fault asked for on it (the
        // plant), or whatever the config says.
        let input = match (&self.input, self.fault) {
            (Some(i), _) => Some(i.clone()),
            (None, Some(_)) => None,
            (None, None) => match pc.source {
                SourceKind::Csv if !ingest => Some(pc.input.clone().context(
                    "[pipeline] source = \"csv\" needs `input`, the CSV file to replay",
                )?),
                _ => None,
            },
        };
        let fault = match (&input, self.fault) {
            (Some(_), _) => None,
            (None, Some(FaultChoice(f))) => f,
            (None, None) => {
                parse_fault(&pc.fault)
                    .map_err(|e| anyhow::anyhow!("[pipeline] fault: {e}"))?
                    .0
            }
        };
        let magnitude = fault.map(|f| {
            self.magnitude
                .or(pc.magnitude)
                .unwrap_or_else(|| f.reference_magnitude())
        });
        if let Some(m) = magnitude {
            anyhow::ensure!((0.0..1.0).contains(&m), "magnitude {m} must be in [0, 1)");
        }
        let inject_k = match self.inject_at.or(pc.inject_at_s) {
            Some(s) => {
                anyhow::ensure!(s.is_finite() && s >= 0.0, "inject-at {s} must be >= 0");
                Some((s / t_s).round() as usize)
            }
            None => None,
        };
        let seed = self.seed.unwrap_or(pc.seed);
        let k_inj = inject_k.unwrap_or(setup.config.scenario.k_inj);
        let fault = if ingest || external { None } else { fault };
        let magnitude = if ingest || external { None } else { magnitude };
        let input = if external { None } else { input };
        let source_text = match (&input, fault) {
            _ if external => format!(
                "external source (a program publishing through SampleFeed on pipeline `{name}`)"
            ),
            _ if ingest => format!("ingest of feed {}", feed.as_deref().unwrap_or("?")),
            (Some(p), _) => format!("replay of {}", p.display()),
            (None, None) => format!("simulated plant, reference scenario, no fault, seed {seed}"),
            (None, Some(f)) => format!(
                "simulated plant, reference scenario, {} {} = {} from t = {} s, seed {seed}",
                f.name(),
                f.symbol(),
                magnitude.unwrap_or(0.0),
                k_inj as f64 * t_s,
            ),
        };
        if let Some(i) = &input {
            std::fs::metadata(i).with_context(|| format!("cannot read {}", i.display()))?;
        }
        Ok(Spec {
            name,
            config_toml: setup.config.to_toml(),
            input: input.map(|p| std::fs::canonicalize(&p).unwrap_or(p)),
            fault: fault.map_or("0".into(), |f| f.number().to_string()),
            magnitude,
            inject_k,
            steps: self.steps.or(pc.steps),
            seed,
            speed,
            baseline_samples: self.baseline_samples.unwrap_or(pc.baseline_samples),
            alarm_log: self.alarm_log.clone().or_else(|| pc.alarm_log.clone()),
            feed,
            external,
            calibration: calibration.map(|p| std::fs::canonicalize(&p).unwrap_or(p)),
            restart: pc.restart,
            shape: self.shape.clone(),
            also_fault: if ingest || external {
                Vec::new()
            } else {
                self.also_fault.clone()
            },
            restart_limit: pc.restart_limit,
            restart_window_s: pc.restart_window_s,
            record: self.record.as_ref().map(|p| {
                if p.is_relative() {
                    std::env::current_dir()
                        .map(|d| d.join(p))
                        .unwrap_or_else(|_| p.clone())
                } else {
                    p.clone()
                }
            }),
            source_text,
            bridge: setup.config.bridge.enabled,
        })
    }
}

fn print_event(rec: &AlarmRecord, json: bool) {
    print_line(pipeline::Line::Alarm(rec), json);
}

/// One alarm or health event on standard output: a JSON line, or a line for a human.
fn print_line(line: pipeline::Line, json: bool) {
    let mut out = std::io::stdout().lock();
    let text = match (line, json) {
        (pipeline::Line::Alarm(rec), true) => serde_json::to_string(rec).unwrap_or_default(),
        (pipeline::Line::Alarm(rec), false) => rec.human(),
        (pipeline::Line::Health(rec), true) => serde_json::to_string(rec).unwrap_or_default(),
        (pipeline::Line::Health(rec), false) => rec.human(),
    };
    let _ = writeln!(out, "{text}");
    let _ = out.flush();
}

pub fn start(args: StartArgs) -> Result<()> {
    let spec = args.spec()?;
    if args.detach {
        return detach(&spec);
    }
    let shutdown = Shutdown::install()?;
    let pace = if spec.feed.is_some() {
        String::new()
    } else {
        format!(" at speed {}", spec.speed)
    };
    let thresholds = match &spec.calibration {
        Some(c) => format!("thresholds from {}", c.display()),
        None => format!(
            "thresholds from the first {} samples",
            spec.baseline_samples
        ),
    };
    eprintln!(
        "pipeline `{}`: {}{pace}; 4 UIO workers; aggregator ({thresholds}). Ctrl-C stops.",
        spec.name, spec.source_text
    );
    let summary = rundir::dir(&spec.name).join("summary.json");
    let _ = std::fs::remove_file(&summary);
    let json = args.json;
    let outcome = pipeline::run(&spec, &shutdown, |l| print_line(l, json), Some(&summary))?;
    if outcome.interrupted {
        eprintln!("pipeline `{}` stopped", spec.name);
        return Ok(());
    }
    if let Some(s) = outcome.summary {
        eprintln!(
            "stream done: {} samples decided, {} missing, {} event(s); decision latency p50 {} us",
            s["samples"], s["lost"], s["events"], s["latency_us"]["p50"]
        );
    }
    if let Some((_, st)) = outcome.statuses.iter().find(|(n, _)| n == "source") {
        if st.role == tms_bus_schema::role::INGEST {
            let reasons: Vec<String> = tms_bus_schema::REJECT_REASONS
                .iter()
                .zip(st.rejected)
                .map(|(r, n)| format!("{r} {n}"))
                .collect();
            eprintln!(
                "ingest: {} lines, {} samples published, rejected: {}; {} gap(s), {} missing samples",
                st.samples_in,
                st.samples_out,
                reasons.join(", "),
                st.gaps,
                st.lost
            );
        }
    }
    Ok(())
}

/// Starts a launcher of its own in the background (its own session, so a Ctrl-C in this
/// terminal does not reach it) and returns once the aggregator runs.
fn detach(spec: &Spec) -> Result<()> {
    pipeline::clean_stale(&spec.name)?;
    let dir = rundir::dir(&spec.name);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let log = dir.join("launcher.log");
    let exe = std::env::current_exe()?;
    let argv: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--detach")
        .collect();
    let mut cmd = std::process::Command::new(exe);
    cmd.args(&argv)
        .stdin(std::process::Stdio::null())
        .stdout(std::fs::File::create(&log)?)
        .stderr(std::fs::File::create(dir.join("launcher.err"))?);
    use std::os::unix::process::CommandExt;
    cmd.process_group(0);
    let mut child = cmd
        .spawn()
        .context("cannot start the background launcher")?;
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait()? {
            bail!(
                "the background launcher exited with {st}: {}",
                std::fs::read_to_string(dir.join("launcher.err")).unwrap_or_default()
            );
        }
        if let Some(statuses) = read_statuses(&spec.name, Duration::from_millis(100))? {
            if statuses
                .iter()
                .any(|(n, s)| n == "aggregator" && s.is_some_and(|s| s.state == state::RUNNING))
            {
                break;
            }
        }
        if t0.elapsed() > Duration::from_secs(20) {
            bail!(
                "pipeline `{}` did not come up within 20 s (see {})",
                spec.name,
                dir.display()
            );
        }
    }
    println!(
        "pipeline `{}` running in the background (launcher pid {}); events: {}; `launcher tail --name {} --follow`, `launcher stop --name {}`",
        spec.name,
        child.id(),
        log.display(),
        spec.name,
        spec.name
    );
    Ok(())
}

/// The latest heartbeat of each process, by name.
type Statuses = Vec<(String, Option<ProcessStatus>)>;

const NAMES: [&str; 6] = tms_bus_schema::process::PIPELINE_PROCESSES;

/// The latest heartbeat of each process of the pipeline file (the six of the pipeline,
/// and the bridge where it runs), read for up to `wait`. None if no pipeline file.
fn read_statuses(name: &str, wait: Duration) -> Result<Option<Statuses>> {
    let Some(file) = rundir::read(name)? else {
        return Ok(None);
    };
    let mut names: Vec<String> = NAMES.iter().map(|n| n.to_string()).collect();
    for p in &file.processes {
        if !names.contains(&p.name) && p.name != "recorder" {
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
    /// Zenoh endpoint to connect to, `tcp/HOST:PORT`: the fleet's router, or a bridge
    /// that listens (repeatable). Instead of the local pipeline --name.
    #[arg(long, value_name = "ENDPOINT")]
    pub remote: Vec<String>,
    /// With --remote: the pipelines to show, a glob over their names (`*`, `?`).
    #[arg(long, default_value = "*", requires = "remote", value_name = "GLOB")]
    pub pipeline: String,
    /// With --remote: the bridges' `[bridge] key_prefix`.
    #[arg(long, default_value = "tms", requires = "remote")]
    pub key_prefix: String,
}

impl RemoteArgs {
    fn remote(&self) -> tms_bridge::remote::Remote {
        tms_bridge::remote::Remote {
            connect: self.remote.clone(),
            key_prefix: self.key_prefix.clone(),
            pipeline: self.pipeline.clone(),
        }
    }
}

pub fn status(args: StatusArgs) -> Result<()> {
    if !args.remote.remote.is_empty() {
        return tms_bridge::remote::status(tms_bridge::remote::StatusOptions {
            remote: args.remote.remote(),
            json: args.json,
        });
    }
    let Some(file) = rundir::read(&args.name)? else {
        bail!("no pipeline named `{}` is running", args.name);
    };
    let launcher_alive = rundir::alive(file.launcher_pid);
    let statuses = read_statuses(&args.name, Duration::from_millis(600))?.unwrap_or_default();
    let now = tms_bus_schema::clock::monotonic_ns();
    let deadline_ms = tms_config::Config::load(Some(&file.config))
        .map(|s| s.config.pipeline.health_deadline_ms)
        .unwrap_or(tms_bus_schema::qos::HEALTH_DEADLINE_MS) as f64;
    let mut rows = Vec::new();
    for entry in &file.processes {
        let st = statuses
            .iter()
            .find(|(n, _)| *n == entry.name)
            .and_then(|(_, s)| *s);
        let alive = rundir::alive(entry.pid);
        let state_name = match (alive, st) {
            (false, Some(s)) if s.state == state::DONE => "done".to_string(),
            (false, _) => "exited".to_string(),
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
            _ if age_ms.is_nan() || age_ms > deadline_ms => "STALE",
            _ if entry.restarts > 0 => "WARN",
            _ => "OK",
        };
        let cpu_pct = if s.uptime_ns > 0 {
            100.0 * s.cpu_ns as f64 / s.uptime_ns as f64
        } else {
            0.0
        };
        rows.push(json!({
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
            "rejected": s.rejected.iter().sum::<u64>(),
            "rejected_by_reason": tms_bus_schema::REJECT_REASONS
                .iter()
                .zip(s.rejected)
                .map(|(r, n)| (r.to_string(), json!(n)))
                .collect::<serde_json::Map<String, Value>>(),
            "heartbeat_age_ms": if age_ms.is_finite() { json!(age_ms) } else { json!(null) },
            "cpu_pct": cpu_pct,
            "rss_mib": s.max_rss_kib as f64 / 1024.0,
        }));
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "pipeline": file.name,
                "launcher_pid": file.launcher_pid,
                "launcher_alive": launcher_alive,
                "launcher_level": if launcher_alive { "OK" } else { "ERROR" },
                "source": file.source,
                "alarm_log": file.alarm_log,
                "processes": rows,
            }))?
        );
        return Ok(());
    }
    println!(
        "pipeline `{}` (launcher pid {}): {}\nalarm log: {}",
        file.name,
        file.launcher_pid,
        file.source,
        file.alarm_log.display()
    );
    if !launcher_alive {
        println!(
            "launcher ERROR: pid {} is dead; its processes run unsupervised. `launcher start --name {}` cleans up and starts again",
            file.launcher_pid, file.name
        );
    }
    println!(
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
    );
    for r in rows {
        println!(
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
        );
    }
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct StopArgs {
    #[arg(long, default_value = "default")]
    pub name: String,
}

pub fn stop(args: StopArgs) -> Result<()> {
    let Some(file) = rundir::read(&args.name)? else {
        bail!("no pipeline named `{}` is running", args.name);
    };
    rundir::signal_and_wait(
        &[file.launcher_pid],
        Signal::SIGTERM,
        Duration::from_secs(10),
    );
    // A launcher that did not (or could not) stop its children: do it here.
    let pids: Vec<u32> = file.processes.iter().map(|p| p.pid).collect();
    if !rundir::signal_and_wait(&pids, Signal::SIGTERM, Duration::from_secs(5)) {
        rundir::signal_and_wait(&pids, Signal::SIGKILL, Duration::from_secs(2));
    }
    if !rundir::alive(file.launcher_pid) {
        tms_bus_schema::remove_files(&args.name);
        rundir::remove(&args.name);
    }
    eprintln!("pipeline `{}` stopped", args.name);
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct TailArgs {
    #[arg(long, default_value = "default")]
    pub name: String,
    /// JSON lines (the keys of `diagnose --json`).
    #[arg(long)]
    pub json: bool,
    /// Keep printing new events until the stream ends (or Ctrl-C); with --remote, until
    /// Ctrl-C, --timeout or --count (one pipeline's end does not end it).
    #[arg(long)]
    pub follow: bool,
    /// Exit after N alarm events.
    #[arg(long)]
    pub count: Option<usize>,
    /// Alarm events only, no health events.
    #[arg(long)]
    pub alarms_only: bool,
    /// Exit after this many seconds.
    #[arg(long)]
    pub timeout: Option<f64>,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// Prints the recent events (up to the alarm and health services' history) and, with
/// --follow, new ones as they come.
pub fn tail(args: TailArgs) -> Result<()> {
    if !args.remote.remote.is_empty() {
        return tms_bridge::remote::tail(tms_bridge::remote::TailOptions {
            remote: args.remote.remote(),
            json: args.json,
            follow: args.follow,
            count: args.count,
            alarms_only: args.alarms_only,
            timeout: args.timeout,
        });
    }
    if rundir::read(&args.name)?.is_none() {
        bail!("no pipeline named `{}` is running", args.name);
    }
    let shutdown = Shutdown::install()?;
    let bus = Bus::open(&args.name, &format!("tail-{}", std::process::id()))?;
    let alarms = bus.alarms()?;
    let sub = bus::subscriber(&alarms, "alarms")?;
    let health = bus::subscriber(&bus.health()?, "health")?;
    let events = bus::listener(&bus.event("alarms")?, "alarms")?;
    let t0 = Instant::now();
    let deadline = args
        .timeout
        .map(|s| t0 + Duration::from_secs_f64(s.max(0.0)));
    let mut printed = 0usize;
    // History arrives on connection: without --follow, read what comes within a moment.
    let settle = Duration::from_millis(300);
    loop {
        update_connections(&sub);
        update_connections(&health);
        while let Some(h) = receive::<tms_bus_schema::HealthMsg>(&health)? {
            if !args.alarms_only {
                let rec = tms_records::health_record(&h);
                print_line(pipeline::Line::Health(&rec), args.json);
            }
        }
        while let Some(m) = receive::<AlarmMsg>(&sub)? {
            if m.kind == alarm_kind::END_OF_STREAM {
                return Ok(());
            }
            print_event(&tms_records::alarm_record(&m), args.json);
            printed += 1;
            if args.count.is_some_and(|c| printed >= c) {
                return Ok(());
            }
        }
        if shutdown.requested()
            || deadline.is_some_and(|d| Instant::now() >= d)
            || (!args.follow && t0.elapsed() >= settle)
        {
            return Ok(());
        }
        if args.follow && rundir::read(&args.name)?.is_none() {
            return Ok(());
        }
        let _ = bus::wait(&events, Duration::from_millis(50));
    }
}
