//! The bus's floor for `launcher bench`: a bare iceoryx2 path of the pipeline's shape, in
//! processes of its own (`launcher bench-floor`, hidden): one source publishing samples at
//! the pipeline's rate, four relays that republish each one as a residual, one sink that
//! waits for all four. The same services, QoS, wait primitives and notifications as the
//! pipeline (`tms_bus_schema::Bus`), and no computation: the pipeline's latency over this,
//! measured in the same run, is what the pipeline itself costs.

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::{monotonic_ns, process_usage};
use tms_bus_schema::iceoryx2::prelude::PortFactory;
use tms_bus_schema::{flags, qos, Bus, ResidualMsg, SensorSample};

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Source,
    Relay,
    Sink,
}

#[derive(clap::Args, Debug, Clone)]
pub struct NodeArgs {
    #[arg(long, value_enum)]
    pub role: Role,
    /// The floor's own pipeline name (its bus is apart from every pipeline's).
    #[arg(long)]
    pub name: String,
    /// Relay 1..4.
    #[arg(long, default_value_t = 1)]
    pub observer: u32,
    #[arg(long)]
    pub samples: u64,
    #[arg(long)]
    pub rate_hz: f64,
    /// Publish in frames of this many seconds, one wake-up per frame (the replay's
    /// `--frame-s`).
    #[arg(long, default_value_t = tms_replay::Frame::EACH_SAMPLE, value_parser = tms_replay::parse_frame_s)]
    pub frame_s: tms_replay::Frame,
    /// SCHED_FIFO at this priority, as the pipeline's `[pipeline] rt_priority` (0: off).
    #[arg(long, default_value_t = 0)]
    pub rt_priority: u8,
    /// On these CPUs only, as the pipeline's `[pipeline] cpus` (none: anywhere).
    #[arg(long, value_delimiter = ',')]
    pub cpus: Vec<u16>,
    /// Where the node writes what it measured (JSON).
    #[arg(long)]
    pub out: PathBuf,
}

/// What a node measured: its CPU over its lifetime, and the sink's latencies [us].
fn write(out: &Path, extra: Value, t0_ns: u64) -> Result<()> {
    let (cpu_ns, rss_kib) = process_usage();
    let mut v = json!({
        "cpu_ns": cpu_ns,
        "uptime_ns": monotonic_ns() - t0_ns,
        "max_rss_kib": rss_kib,
    });
    if let (Some(o), Value::Object(e)) = (v.as_object_mut(), extra) {
        o.extend(e);
    }
    std::fs::write(out, v.to_string()).with_context(|| format!("cannot write {}", out.display()))
}

pub fn node(a: NodeArgs) -> Result<()> {
    let t0 = monotonic_ns();
    tms_bus_schema::sched::pin(&a.cpus, "the floor's node");
    tms_bus_schema::sched::run_fifo(a.rt_priority, "the floor's node");
    let bus = Bus::open(
        &a.name,
        &format!("floor-{:?}-{}", a.role, a.observer).to_lowercase(),
    )?;
    let extra = match a.role {
        Role::Source => source(&bus, &a)?,
        Role::Relay => relay(&bus, a.observer)?,
        Role::Sink => sink(&bus)?,
    };
    write(&a.out, extra, t0)
}

/// Publishes `samples` at `rate_hz` once the relays and the sink are attached, then the
/// end of the stream.
fn source(bus: &Bus, a: &NodeArgs) -> Result<Value> {
    let samples = bus.samples()?;
    let publisher = bus::publisher(&samples, "samples")?;
    let wake = bus::notifier(&bus.event("samples")?, "samples")?;
    // Attaching is polled on a listener nobody notifies; the pacing is the replay's
    // (`clock::sleep_until_ns`).
    let pace = bus::listener(&bus.event("floor-pace")?, "floor-pace")?;
    let residuals: Vec<_> = (1..=4)
        .map(|j| bus.residuals(j))
        .collect::<Result<_, _>>()?;
    let t = Instant::now();
    while samples.dynamic_config().number_of_subscribers() < 4
        || residuals
            .iter()
            .any(|r| r.dynamic_config().number_of_subscribers() < 1)
    {
        if t.elapsed() > Duration::from_secs(20) {
            bail!("the floor's relays and sink did not attach within 20 s");
        }
        bus::wait(&pace, Duration::from_millis(5))?;
    }
    // Every port updates its connections at least every 100 ms.
    bus::wait(&pace, Duration::from_millis(300))?;
    update_connections(&publisher);
    let period_ns = (1e9 / a.rate_hz) as u64;
    let start = monotonic_ns();
    let mut unnotified = false;
    for k in 0..a.samples {
        let due = a.frame_s.release_ns(start, start + k * period_ns);
        if monotonic_ns() < due && unnotified {
            // The replay's rule: the frame before is complete, one wake-up for it.
            bus::notify(&wake);
            unnotified = false;
        }
        while monotonic_ns() < due {
            tms_bus_schema::clock::sleep_until_ns(due);
        }
        bus::send(
            &publisher,
            SensorSample {
                seq: k,
                t_pub_ns: monotonic_ns(),
                ..SensorSample::default()
            },
        )?;
        if a.frame_s.is_framed() {
            unnotified = true;
        } else {
            bus::notify(&wake);
        }
    }
    bus::send(
        &publisher,
        SensorSample {
            seq: a.samples,
            flags: flags::END_OF_STREAM,
            ..SensorSample::default()
        },
    )?;
    bus::notify(&wake);
    Ok(json!({}))
}

/// Republishes every sample as residual `j` (the worker's loop without the observer).
fn relay(bus: &Bus, j: u32) -> Result<Value> {
    let sub = bus::subscriber(&bus.samples()?, "samples")?;
    let events = bus::listener(&bus.event("samples")?, "samples")?;
    let out = bus::publisher(&bus.residuals(j)?, "residuals")?;
    let out_events = bus::notifier(&bus.event("residuals")?, "residuals")?;
    let progress = tms_bus_schema::progress::Progress::open(&bus.pipeline)?;
    let mut connections_ns = 0;
    loop {
        bus::wait(&events, Duration::from_millis(qos::POLL_MS))?;
        let now = monotonic_ns();
        if now.saturating_sub(connections_ns) >= qos::HEARTBEAT_MS * 1_000_000 {
            connections_ns = now;
            update_connections(&sub);
            update_connections(&out);
        }
        let mut sent = None;
        while let Some(s) = receive(&sub)? {
            bus::send(
                &out,
                ResidualMsg {
                    seq: s.seq,
                    t_pub_ns: s.t_pub_ns,
                    observer: j,
                    flags: s.flags,
                    ..ResidualMsg::default()
                },
            )?;
            sent = Some(s.seq);
            if s.flags & flags::END_OF_STREAM != 0 {
                bus::notify(&out_events);
                return Ok(json!({}));
            }
        }
        // The worker's rule: the relay that completes the sample wakes the sink.
        if sent.is_some_and(|seq| progress.published(j, seq)) {
            bus::notify(&out_events);
        }
    }
}

/// Waits for all four residuals of each sample; the latency from the sample's publish to
/// the fourth's arrival.
fn sink(bus: &Bus) -> Result<Value> {
    let subs: Vec<_> = (1..=4)
        .map(|j| bus::subscriber(&bus.residuals(j)?, "residuals"))
        .collect::<Result<_, _>>()?;
    let wake = bus::listener(&bus.event("residuals")?, "residuals")?;
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 600_000_000, 3)?;
    // Per seq (mod the ring): how many of the four arrived.
    const RING: usize = 4096;
    let mut count = vec![0u8; RING];
    let mut ended = [false; 4];
    let mut connections_ns = 0;
    while !ended.iter().all(|e| *e) {
        bus::wait(&wake, Duration::from_millis(qos::POLL_MS))?;
        let now = monotonic_ns();
        if now.saturating_sub(connections_ns) >= qos::HEARTBEAT_MS * 1_000_000 {
            connections_ns = now;
            subs.iter().for_each(update_connections);
        }
        for (j, sub) in subs.iter().enumerate() {
            while let Some(r) = receive(sub)? {
                if r.flags & flags::END_OF_STREAM != 0 {
                    ended[j] = true;
                    continue;
                }
                let c = &mut count[r.seq as usize % RING];
                *c += 1;
                if *c == 4 {
                    *c = 0;
                    let ns = monotonic_ns().saturating_sub(r.t_pub_ns);
                    let _ = hist.record((ns / 1000).max(1));
                }
            }
        }
    }
    let q = |p: f64| hist.value_at_quantile(p);
    Ok(json!({
        "latency_us": { "samples": hist.len(), "p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": hist.max() },
    }))
}

/// How the floor runs: as the pipeline beside it.
pub struct FloorRun {
    pub samples: u64,
    pub rate_hz: f64,
    pub frame: tms_replay::Frame,
    pub rt_priority: u8,
    pub cpus: Vec<u16>,
}

/// Runs the floor: six processes, `samples` at `rate_hz` in frames of `frame`; the sink's
/// latencies and every node's CPU [% of a core].
pub fn measure(run: &FloorRun) -> Result<Value> {
    let FloorRun {
        samples,
        rate_hz,
        frame,
        rt_priority,
        ref cpus,
    } = *run;
    // `--cpus 0,1`, or nothing for anywhere (an empty list is no value to clap).
    let cpu_args: Vec<String> = if cpus.is_empty() {
        Vec::new()
    } else {
        let list: Vec<String> = cpus.iter().map(u16::to_string).collect();
        vec!["--cpus".into(), list.join(",")]
    };
    let name = format!("floor-{}", std::process::id());
    let dir = crate::rundir::dir(&name);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let exe = std::env::current_exe().context("cannot find the launcher executable")?;
    let spawn = |role: &str, j: u32| -> Result<(Child, PathBuf)> {
        let out = dir.join(format!("{role}-{j}.json"));
        let child = Command::new(&exe)
            .args(["bench-floor", "--role", role, "--name", &name])
            .args([
                "--observer",
                &j.to_string(),
                "--samples",
                &samples.to_string(),
            ])
            .args(["--frame-s", &frame.to_string()])
            .args(["--rt-priority", &rt_priority.to_string()])
            .args(&cpu_args)
            .args(["--rate-hz", &rate_hz.to_string(), "--out"])
            .arg(&out)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start the floor's {role}"))?;
        Ok((child, out))
    };
    let mut nodes = vec![("sink", spawn("sink", 0)?)];
    for j in 1..=4 {
        nodes.push(("relay", spawn("relay", j)?));
    }
    nodes.push(("source", spawn("source", 0)?));
    let mut results = Vec::new();
    let mut failed = None;
    for (role, (mut child, out)) in nodes {
        let st = child.wait()?;
        if !st.success() {
            failed.get_or_insert(format!(
                "the floor's {role} (pid {}) exited with {st}",
                child.id()
            ));
            continue;
        }
        let v: Value = serde_json::from_str(&std::fs::read_to_string(&out)?)?;
        results.push(v);
    }
    tms_bus_schema::remove_files(&name);
    let _ = std::fs::remove_dir_all(&dir);
    if let Some(f) = failed {
        bail!(f);
    }
    let cpu: Vec<f64> = results
        .iter()
        .map(|v| {
            100.0 * v["cpu_ns"].as_f64().unwrap_or(0.0)
                / v["uptime_ns"].as_f64().unwrap_or(f64::NAN)
        })
        .collect();
    Ok(json!({
        "latency_us": results[0]["latency_us"].clone(),
        "cpu_pct_total": cpu.iter().sum::<f64>(),
        "cpu_pct": cpu,
    }))
}
