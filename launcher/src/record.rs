//! `launcher record` and `launcher export`: capture files of the live sample stream.

use anyhow::{bail, Context, Result};
use sensor_csv::capture::{CaptureHeader, CaptureRecord, CaptureWriter};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::iceoryx2::prelude::PortFactory;
use tms_bus_schema::{flags, qos, role, state, Bus, Heartbeat, Process, Shutdown};

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct RecordArgs {
    /// Pipeline to record.
    #[arg(long, default_value = "default")]
    pub name: String,
    /// Capture file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after N samples.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub timeout: Option<f64>,
    /// Take part in the start handshake (the aggregator waits for this recorder), so the
    /// capture holds the stream from its first sample. Set by `launcher start --record`.
    #[arg(long, hide = true)]
    pub handshake: bool,
}

pub fn record(args: RecordArgs) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let dir = crate::rundir::dir(&args.name);
    let config_toml = std::fs::read_to_string(dir.join("config.toml")).unwrap_or_default();
    let t_s = tms_config::Config::from_toml(&config_toml)
        .map(|c| c.plant.t_s)
        .unwrap_or(2e-3);
    let bus = Bus::open(&args.name, &format!("recorder-{}", std::process::id()))?;
    let samples = bus.samples()?;
    let sub = bus::subscriber(&samples, "samples")?;
    let events = bus::listener(&bus.event("samples")?, "samples")?;
    let mut hb = if args.handshake {
        Some(Heartbeat::new(
            &bus,
            Process::Recorder.name(),
            role::RECORDER,
            0,
        )?)
    } else {
        None
    };
    let t0 = Instant::now();
    while samples.dynamic_config().number_of_publishers() == 0 {
        if shutdown.requested() {
            return Ok(());
        }
        if t0.elapsed() > Duration::from_secs(30) {
            bail!("no source on pipeline `{}` within 30 s", args.name);
        }
        bus::wait(&events, Duration::from_millis(5))?;
    }
    update_connections(&sub);
    if let Some(h) = hb.as_mut() {
        h.set_state(state::RUNNING);
    }
    let created = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut w = CaptureWriter::new(
        std::io::BufWriter::new(file),
        &CaptureHeader::new(t_s, &args.name, &config_toml, created),
    )?;
    let deadline = args
        .timeout
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let (mut n, mut missing, mut next) = (0u64, 0u64, None::<u64>);
    'outer: loop {
        if shutdown.requested() || deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        bus::wait(&events, Duration::from_millis(qos::POLL_MS))?;
        while let Some(s) = receive(&sub)? {
            if s.flags & flags::END_OF_STREAM != 0 {
                break 'outer;
            }
            if let Some(e) = next {
                missing += s.seq.saturating_sub(e);
            }
            next = Some(s.seq + 1);
            w.write(&CaptureRecord {
                seq: s.seq,
                t_s: s.t_s,
                y: s.y,
                u: s.u,
                valid: s.valid,
            })?;
            n += 1;
            if args.count.is_some_and(|c| n >= c) {
                break 'outer;
            }
        }
        if let Some(h) = hb.as_mut() {
            h.status.samples_in = n;
            h.status.lost = missing;
            h.tick();
        }
    }
    w.finish()?;
    if let Some(h) = hb.as_mut() {
        h.set_state(state::DONE);
    }
    eprintln!(
        "recorded {n} samples ({missing} missing in the stream) to {}",
        args.out.display()
    );
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// Capture file (or canonical CSV) to convert.
    pub file: PathBuf,
    /// Write canonical CSV (the only format so far).
    #[arg(long)]
    pub csv: bool,
    /// Output file [default: standard output].
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn export(args: ExportArgs) -> Result<()> {
    anyhow::ensure!(args.csv, "give the output format: --csv");
    let rows: Vec<_> = sensor_csv::open_recording(&args.file)
        .and_then(|r| r.collect::<Result<_, _>>())
        .map_err(anyhow::Error::msg)?;
    match &args.out {
        Some(p) => sensor_csv::write_csv(
            std::io::BufWriter::new(
                std::fs::File::create(p)
                    .with_context(|| format!("cannot create {}", p.display()))?,
            ),
            rows,
        )?,
        None => sensor_csv::write_csv(std::io::stdout().lock(), rows)?,
    }
    Ok(())
}
