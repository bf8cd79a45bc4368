//! The replay source: the reference plant or a recorded CSV, onto the sample stream.
//!
//! Lossless and without spinning: it sends nothing until the aggregator's first credit
//! (which the aggregator gives only once the four workers are connected), never has more
//! than `qos::CREDIT_WINDOW` samples beyond the aggregator's last credit, and sleeps on the
//! credit event when it has to wait. At the end it sends an end-of-stream marker and stays
//! until the aggregator has processed every sample, so nothing in flight is lost.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;
use std::time::Duration;
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::{
    flags, qos, role, state, Bus, Credit, Heartbeat, SensorSample, Shutdown, ALL_VALID,
};
use tms_config::Config;
use tms_plant::{Fault, FaultInjection, Measurement, Simulation};

/// Pacing of the replay.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// One sample every t_s of wall time.
    Realtime,
    /// As fast as the pipeline takes them (credit flow control).
    Max,
    /// `Factor(f)`: f times real time.
    Factor(f64),
}

impl std::str::FromStr for Speed {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "realtime" => Ok(Speed::Realtime),
            "max" => Ok(Speed::Max),
            _ => match s.parse::<f64>() {
                Ok(f) if f.is_finite() && f > 0.0 => Ok(Speed::Factor(f)),
                _ => Err(format!(
                    "speed `{s}`: use realtime, max or a positive factor such as 2.5"
                )),
            },
        }
    }
}

impl Speed {
    /// Wall-clock seconds per second of feed time; None = unpaced.
    fn factor(self) -> Option<f64> {
        match self {
            Speed::Realtime => Some(1.0),
            Speed::Max => None,
            Speed::Factor(f) => Some(f),
        }
    }
}

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Pipeline name (isolates its bus from other pipelines on this host).
    #[arg(long, default_value = "default")]
    pub name: String,
    /// TOML configuration (plant, operating point, scenario).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Replay this recording (canonical CSV or capture file) instead of simulating the plant.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Fault of the simulated scenario: 0..4 or a fault name.
    #[arg(long, default_value = "0")]
    pub fault: String,
    /// Fault magnitude (default: the fault's Table 2 value).
    #[arg(long)]
    pub magnitude: Option<f64>,
    /// First faulty sample k_inj (default: scenario.k_inj).
    #[arg(long)]
    pub inject: Option<usize>,
    /// Samples to simulate (default: scenario.n_samples).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Sensor-noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// realtime, max, or a factor of real time.
    #[arg(long, default_value = "realtime")]
    pub speed: Speed,
}

struct Credits {
    sub: bus::Sub<Credit>,
    listener: bus::Lis,
    processed: Option<u64>,
}

impl Credits {
    fn drain(&mut self) -> Result<()> {
        while let Some(c) = receive(&self.sub)? {
            self.processed = Some(self.processed.map_or(c.processed, |p| p.max(c.processed)));
        }
        Ok(())
    }

    /// Sleeps until credit arrives or `timeout` passes.
    fn wait(&mut self, timeout: Duration) -> Result<()> {
        bus::wait(&self.listener, timeout)?;
        self.drain()
    }
}

/// The feed: simulated or read, one measurement at a time.
type Feed = Box<dyn Iterator<Item = Result<Measurement>>>;

fn feed(args: &Args, config: &Config) -> Result<Feed> {
    if let Some(path) = &args.input {
        let reader = sensor_csv::open_recording(path).map_err(anyhow::Error::msg)?;
        return Ok(Box::new(reader.map(|r| r.map_err(anyhow::Error::msg))));
    }
    let setup = config.setup()?;
    let mut scenario = config.scenario.clone();
    if let Some(n) = args.steps {
        scenario.n_samples = n;
    }
    let fault = match args.fault.as_str() {
        "0" | "none" => None,
        s => Some(Fault::parse(s).with_context(|| format!("--fault {s}: not a fault"))?),
    };
    let inj = fault.map(|f| FaultInjection {
        fault: f,
        magnitude: args.magnitude.unwrap_or_else(|| f.reference_magnitude()),
        k_inj: args.inject.unwrap_or(scenario.k_inj),
    });
    Ok(Box::new(
        Simulation::new(&setup.plant, &setup.design.lin, &scenario, inj, args.seed).map(Ok),
    ))
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let config = match &args.config {
        Some(p) => Config::load(Some(p))?.config,
        None => Config::default(),
    };
    let mut feed = feed(&args, &config)?;
    let bus = Bus::open(&args.name, "source")?;
    bus.cleanup_dead_nodes();
    let samples = bus.samples()?;
    let publisher = bus::publisher(&samples, "samples")?;
    let notifier = bus::notifier(&bus.event("samples")?, "samples")?;
    let credit_topic = bus.credit()?;
    let mut credits = Credits {
        sub: bus::subscriber(&credit_topic, "credit")?,
        listener: bus::listener(&bus.event("credit")?, "credit")?,
        processed: None,
    };
    let mut hb = Heartbeat::new(&bus, "source", role::SOURCE, 0)?;

    // Start handshake: the first credit means the workers and the aggregator are connected.
    hb.set_state(state::WAITING);
    while credits.processed.is_none() {
        if shutdown.requested() {
            return Ok(());
        }
        update_connections(&credits.sub);
        credits.wait(Duration::from_millis(10))?;
        hb.tick();
    }
    update_connections(&publisher);
    hb.set_state(state::RUNNING);

    let pace = args.speed.factor();
    let start_ns = monotonic_ns();
    let mut first_t: Option<f64> = None;
    let mut seq: u64 = 0;
    let mut sent: u64 = 0;
    let mut sequencer = sensor_csv::Sequencer::new(config.plant.t_s);
    let mut failure = None;
    loop {
        if shutdown.requested() {
            break;
        }
        let m = match feed.next() {
            None => break,
            Some(Ok(m)) => m,
            Some(Err(e)) => {
                failure = Some(e);
                break;
            }
        };
        // Sequence numbers from the timestamps, as `diagnose` numbers them: a gap in a
        // recording reaches the workers as a jump.
        let seq_here = match sequencer.place_strict(m.t_s) {
            Ok((s, _)) => s,
            Err(e) => {
                failure = Some(anyhow::anyhow!("sample {}: {e}", m.k));
                break;
            }
        };
        if let Some(f) = pace {
            // Due time of this sample, relative to the first one's feed time.
            let t0 = *first_t.get_or_insert(m.t_s);
            let due = start_ns + ((m.t_s - t0).max(0.0) / f * 1e9) as u64;
            loop {
                let now = monotonic_ns();
                if now >= due || shutdown.requested() {
                    break;
                }
                let left = Duration::from_nanos(due - now).min(Duration::from_millis(qos::POLL_MS));
                credits.wait(left)?;
                hb.tick();
            }
        }
        // Flow control: sleep on the credit event while the window is full.
        while sent.saturating_sub(credits.processed.unwrap_or(0)) >= qos::CREDIT_WINDOW {
            if shutdown.requested() {
                break;
            }
            bus::notify(&notifier);
            credits.wait(Duration::from_millis(qos::POLL_MS))?;
            hb.status.lag = sent.saturating_sub(credits.processed.unwrap_or(0));
            hb.tick();
        }
        if seq_here > seq {
            hb.status.gaps += 1;
            hb.status.lost += seq_here - seq;
        }
        seq = seq_here;
        let s = SensorSample {
            seq,
            t_s: m.t_s,
            t_pub_ns: monotonic_ns(),
            y: m.y.into(),
            u: m.u.into(),
            valid: ALL_VALID,
            flags: 0,
        };
        let delivered = bus::send(&publisher, s)?;
        if delivered < 4 {
            hb.status.lost += 1;
        }
        seq += 1;
        sent += 1;
        hb.status.samples_in = sent;
        hb.status.samples_out = sent;
        hb.status.last_seq = seq - 1;
        if pace.is_some() || sent.is_multiple_of(qos::NOTIFY_EVERY) {
            bus::notify(&notifier);
            credits.drain()?;
            hb.status.lag = sent.saturating_sub(credits.processed.unwrap_or(0));
            hb.tick();
        }
    }
    // End of stream: the marker, then stay until the aggregator has drained everything.
    bus::send(
        &publisher,
        SensorSample {
            seq,
            flags: flags::END_OF_STREAM,
            t_pub_ns: monotonic_ns(),
            ..SensorSample::default()
        },
    )?;
    bus::notify(&notifier);
    let mut idle_ms = 0;
    while credits.processed.unwrap_or(0) < sent && !shutdown.requested() && idle_ms < 10_000 {
        let before = credits.processed;
        credits.wait(Duration::from_millis(qos::POLL_MS))?;
        idle_ms = if credits.processed == before {
            idle_ms + qos::POLL_MS
        } else {
            0
        };
        hb.tick();
    }
    hb.status.lag = sent.saturating_sub(credits.processed.unwrap_or(0));
    match failure {
        Some(e) => {
            hb.set_state(state::FAILED);
            Err(e)
        }
        None => {
            hb.set_state(state::DONE);
            if credits.processed.unwrap_or(0) < sent && !shutdown.requested() {
                bail!(
                    "the aggregator processed {:?} of {sent} samples, then stopped",
                    credits.processed
                );
            }
            Ok(())
        }
    }
}
