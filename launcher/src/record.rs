//! `launcher record` and `launcher export`: capture files of the live sample stream.

use anyhow::{bail, Context, Result};
use sensor_csv::capture::{CaptureHeader, CaptureRecord, CaptureWriter};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::iceoryx2::prelude::PortFactory;
use tms_bus_schema::{
    alarm_kind, flags, qos, role, state, AlarmMsg, Bus, HealthMsg, Heartbeat, Process, Shutdown,
};

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct RecordArgs {
    /// Pipeline to record.
    #[arg(long, default_value = "default")]
    pub name: String,
    /// Capture file to write (this, --mcap, or both).
    #[arg(long, required_unless_present = "mcap")]
    pub out: Option<PathBuf>,
    /// Write an MCAP file (LZ4 chunks, indexed) of the samples (/tms/samples, every one),
    /// each observer's statistic, threshold and estimate (/tms/observer/1..4, from the
    /// aggregator's view tap: at most 50 per second of wall time) and the alarm and
    /// health events (/tms/alarms, /tms/health) as they come; log time = the sample's
    /// feed time [ns] (a health event: that of the latest sample recorded). For every
    /// sample's statistics, `launcher diagnose --mcap` of the capture.
    #[arg(long, value_name = "OUT")]
    pub mcap: Option<PathBuf>,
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
    // The events only for an MCAP file: a capture holds samples.
    let event_subs = match &args.mcap {
        Some(_) => Some((
            bus::subscriber(&bus.alarms()?, "alarms")?,
            bus::subscriber(&bus.health()?, "health")?,
            bus::subscriber(&bus.observer_tap()?, "tap/observers")?,
        )),
        None => None,
    };
    let events = bus::listener(&bus.event("samples")?, "samples")?;
    let mut hb = match args.handshake {
        true => Some(Heartbeat::new(
            &bus,
            Process::Recorder.name(),
            role::RECORDER,
            0,
        )?),
        false => None,
    };
    if !wait_for_source(&samples, &events, &shutdown, &args.name)? {
        return Ok(());
    }
    update_connections(&sub);
    if let Some(h) = hb.as_mut() {
        h.set_state(state::RUNNING);
    }
    let mut out = Outputs::open(&args, t_s, &config_toml)?;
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
            out.sample(&s)?;
            n += 1;
            if args.count.is_some_and(|c| n >= c) {
                break 'outer;
            }
        }
        if let Some(subs) = &event_subs {
            out.events(subs)?;
        }
        if let Some(h) = hb.as_mut() {
            h.status.samples_in = n;
            h.status.lost = missing;
            h.tick();
        }
    }
    out.finish(&args, event_subs.as_ref(), &shutdown, n, missing)?;
    if let Some(h) = hb.as_mut() {
        h.set_state(state::DONE);
    }
    Ok(())
}

/// Waits for the pipeline's source to publish; false on shutdown.
fn wait_for_source(
    samples: &tms_bus_schema::Pubsub<tms_bus_schema::SensorSample>,
    events: &bus::Lis,
    shutdown: &Shutdown,
    name: &str,
) -> Result<bool> {
    let t0 = Instant::now();
    while samples.dynamic_config().number_of_publishers() == 0 {
        if shutdown.requested() {
            return Ok(false);
        }
        if t0.elapsed() > Duration::from_secs(30) {
            bail!("no source on pipeline `{name}` within 30 s");
        }
        bus::wait(events, Duration::from_millis(5))?;
    }
    Ok(true)
}

/// What a recording writes: a capture file, an MCAP file, or both.
struct Outputs {
    capture: Option<CaptureWriter<std::io::BufWriter<std::fs::File>>>,
    mcap: Option<crate::mcap_out::McapOut>,
    /// The feed time of the latest sample (a health event's log time in the MCAP file).
    t_last: f64,
    alarms_written: u64,
}

impl Outputs {
    fn open(args: &RecordArgs, t_s: f64, config_toml: &str) -> Result<Self> {
        let created = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let capture = match &args.out {
            Some(out) => {
                let file = std::fs::File::create(out)
                    .with_context(|| format!("cannot create {}", out.display()))?;
                Some(CaptureWriter::new(
                    std::io::BufWriter::new(file),
                    &CaptureHeader::new(t_s, &args.name, config_toml, created),
                )?)
            }
            None => None,
        };
        let mcap = match &args.mcap {
            Some(p) => {
                let mut meta =
                    crate::mcap_out::metadata("record", &format!("pipeline `{}`", args.name));
                meta.insert("sample_time_s".into(), t_s.to_string());
                Some(crate::mcap_out::McapOut::create(p, meta)?)
            }
            None => None,
        };
        Ok(Self {
            capture,
            mcap,
            t_last: 0.0,
            alarms_written: 0,
        })
    }

    fn sample(&mut self, s: &tms_bus_schema::SensorSample) -> Result<()> {
        let rec = CaptureRecord {
            seq: s.seq,
            t_s: s.t_s,
            y: s.y,
            u: s.u,
            valid: s.valid,
        };
        if let Some(w) = self.capture.as_mut() {
            w.write(&rec)?;
        }
        if let Some(m) = self.mcap.as_mut() {
            m.sample(s.seq, &rec.measurement(s.seq as usize))?;
            self.t_last = s.t_s;
        }
        Ok(())
    }

    /// The events received so far; whether the aggregator's end of stream came.
    fn events(&mut self, subs: &EventSubs) -> Result<bool> {
        let Some(m) = self.mcap.as_mut() else {
            return Ok(false);
        };
        let (written, ended) = drain_events(m, subs, self.t_last)?;
        self.alarms_written += written;
        Ok(ended)
    }

    fn finish(
        mut self,
        args: &RecordArgs,
        subs: Option<&EventSubs>,
        shutdown: &Shutdown,
        n: u64,
        missing: u64,
    ) -> Result<()> {
        if let Some(w) = self.capture.take() {
            w.finish()?;
        }
        if let (Some(subs), Some(p)) = (subs, &args.mcap) {
            // The last samples' events are decided after the samples' end: wait for the
            // aggregator's end of stream, for a moment at most.
            let until = Instant::now() + Duration::from_secs(2);
            while !self.events(subs)? && Instant::now() < until && !shutdown.requested() {
                std::thread::sleep(Duration::from_millis(qos::POLL_MS));
            }
            if let Some(m) = self.mcap.take() {
                let written = m.finish()?;
                eprintln!(
                    "recorded {n} samples and {} alarm events to {} ({} bytes, MCAP)",
                    self.alarms_written,
                    p.display(),
                    written.bytes
                );
            }
        }
        if let Some(out) = &args.out {
            eprintln!(
                "recorded {n} samples ({missing} missing in the stream) to {}",
                out.display()
            );
        }
        Ok(())
    }
}

type EventSubs = (
    bus::Sub<AlarmMsg>,
    bus::Sub<HealthMsg>,
    bus::Sub<tms_bus_schema::ObserverFrame>,
);

/// The alarm and health events and the observers' frames received so far, into the MCAP
/// file: how many alarm events, and whether the aggregator's end of stream came.
fn drain_events(
    m: &mut crate::mcap_out::McapOut,
    (alarms, health, observers): &EventSubs,
    t_last: f64,
) -> Result<(u64, bool)> {
    update_connections(alarms);
    update_connections(health);
    update_connections(observers);
    while let Some(f) = receive(observers)? {
        m.observer_frame(&f)?;
    }
    while let Some(h) = receive::<HealthMsg>(health)? {
        m.health(&tms_records::health_record(&h), t_last)?;
    }
    let mut n = 0;
    while let Some(a) = receive::<AlarmMsg>(alarms)? {
        match a.kind {
            alarm_kind::END_OF_STREAM => return Ok((n, true)),
            // The alarm service also journals health changes (on the health service as
            // well), operator actions and lifecycle notices: only the detector's events go
            // to /tms/alarms, as `diagnose` writes them.
            alarm_kind::RAISE | alarm_kind::CLEAR | alarm_kind::ESTIMATE => {
                m.alarm(&tms_records::alarm_record(&a))?;
                n += 1;
            }
            _ => {}
        }
    }
    Ok((n, false))
}

#[derive(clap::Args, Debug)]
pub struct ExportArgs {
    /// Capture file (or canonical CSV) to convert.
    pub file: PathBuf,
    /// Write canonical CSV.
    #[arg(long)]
    pub csv: bool,
    /// Output file of --csv [default: standard output].
    #[arg(long, requires = "csv")]
    pub out: Option<PathBuf>,
    /// Write an MCAP file instead (LZ4 chunks, indexed): the samples on /tms/samples, k the
    /// row's index, log time its feed time [ns]. A capture holds samples only: for the
    /// statistics and events, `launcher diagnose --mcap`.
    #[arg(long, value_name = "OUT", conflicts_with = "csv")]
    pub mcap: Option<PathBuf>,
}

pub fn export(args: ExportArgs) -> Result<()> {
    if let Some(out) = &args.mcap {
        return export_mcap(&args.file, out);
    }
    anyhow::ensure!(args.csv, "give the output format: --csv or --mcap OUT");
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

/// The recording's samples to an MCAP file, row by row (a bad row ends it with an error).
fn export_mcap(file: &std::path::Path, out: &std::path::Path) -> Result<()> {
    let rows = sensor_csv::open_recording(file).map_err(anyhow::Error::msg)?;
    let mut w = crate::mcap_out::McapOut::create(
        out,
        crate::mcap_out::metadata("export", &file.display().to_string()),
    )?;
    let mut n = 0u64;
    for row in rows {
        let m = row
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("rejected after {n} good samples"))?;
        w.sample(m.k as u64, &m)?;
        n += 1;
    }
    let written = w.finish()?;
    eprintln!(
        "exported {n} samples to {} ({} bytes, MCAP, LZ4 chunks, indexed)",
        out.display(),
        written.bytes
    );
    Ok(())
}
