//! The replay source: the reference plant or a recorded CSV, onto the sample stream.
//!
//! Lossless and without spinning: it sends nothing until the aggregator's first credit
//! (which the aggregator gives only once the four workers are connected), never has more
//! than `qos::CREDIT_WINDOW` samples beyond the aggregator's last credit, and sleeps on the
//! credit event when it has to wait. At the end it sends an end-of-stream marker and stays
//! until the aggregator has processed every sample, so nothing in flight is lost.

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Duration;
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::feed::SampleFeed;
use tms_bus_schema::{role, state, BusError, Shutdown};
use tms_config::Config;
use tms_plant::{Fault, Measurement, Simulation};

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
    /// Shape of the fault: step, ramp:SECONDS or intermittent:ON_S,OFF_S.
    #[arg(long, default_value = "step")]
    pub shape: String,
    /// One more simultaneous fault: FAULT[:MAGNITUDE][@ONSET_S][/SHAPE] (repeatable).
    #[arg(long = "also-fault")]
    pub also_fault: Vec<String>,
    /// Take over a running pipeline (this source was restarted): skip what the
    /// aggregator has already decided and go on from there. The feed is deterministic
    /// (same seed, same recording), so the stream continues as if nothing happened.
    #[arg(long)]
    pub resume: bool,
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
    let t_s = setup.plant.p.t_s;
    let k_inj = args.inject.unwrap_or(scenario.k_inj);
    let faults = tms_plant::fault_list(
        fault.map(|f| (f, args.magnitude.unwrap_or_else(|| f.reference_magnitude()))),
        k_inj,
        &args.shape,
        &args.also_fault,
        t_s,
    )
    .map_err(anyhow::Error::msg)?;
    Ok(Box::new(
        Simulation::with_faults(
            &setup.plant,
            &setup.design.lin,
            &scenario,
            &faults,
            args.seed,
        )
        .map(Ok),
    ))
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let config = match &args.config {
        Some(p) => Config::load(Some(p))?.config,
        None => Config::default(),
    };
    let mut feed = feed(&args, &config)?;
    // Handshake: returns once the workers and the aggregator are connected.
    let mut out = match SampleFeed::connect_as(
        &args.name,
        role::SOURCE,
        Duration::from_secs(3600),
        Some(shutdown.clone()),
    ) {
        Ok(f) => f,
        Err(BusError::Interrupted) => return Ok(()),
        Err(e) => return Err(e.into()),
    };
    let pace = args.speed.factor();
    out.notify_each = pace.is_some();
    let resume_from = if args.resume { out.resume_seq() } else { 0 };
    out.start_at(resume_from);
    if resume_from > 0 {
        tracing::info!("resuming at seq {resume_from}");
    }
    let start_ns = monotonic_ns();
    let mut first_t: Option<f64> = None;
    let mut next_seq: u64 = 0;
    let mut sequencer = sensor_csv::Sequencer::new(config.plant.t_s);
    let mut failure = None;
    let result = (|| -> Result<(), BusError> {
        while !shutdown.requested() {
            let m = match feed.next() {
                None => break,
                Some(Ok(m)) => m,
                Some(Err(e)) => {
                    failure = Some(e);
                    break;
                }
            };
            // Sequence numbers from the timestamps, as `diagnose` numbers them: a gap in
            // a recording reaches the workers as a jump.
            let seq = match sequencer.place_strict(m.t_s) {
                Ok((s, _)) => s,
                Err(e) => {
                    failure = Some(anyhow::anyhow!("sample {}: {e}", m.k));
                    break;
                }
            };
            if seq < resume_from {
                next_seq = seq + 1;
                continue;
            }
            if let Some(f) = pace {
                let t0 = *first_t.get_or_insert(m.t_s);
                out.sleep_until(start_ns + ((m.t_s - t0).max(0.0) / f * 1e9) as u64)?;
            }
            if seq > next_seq {
                out.hb.status.gaps += 1;
                out.hb.status.lost += seq - next_seq;
            }
            next_seq = seq + 1;
            out.publish(seq, m.t_s, m.y.into(), m.u.into())?;
        }
        out.flush();
        // End of stream: stay until the aggregator has decided everything in flight.
        out.finish()
    })();
    match (result, failure) {
        (Err(BusError::Interrupted), _) => Ok(()),
        (Err(e), _) => {
            out.hb.set_state(state::FAILED);
            Err(e.into())
        }
        (Ok(()), Some(e)) => {
            out.hb.set_state(state::FAILED);
            Err(e)
        }
        (Ok(()), None) => Ok(()),
    }
}
