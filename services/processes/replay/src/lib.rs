//! The replay source: the reference plant or a recorded CSV, onto the sample stream.
//!
//! Lossless and without spinning: it sends nothing until the aggregator's first credit
//! (which the aggregator gives only once the four workers are connected), never has more
//! than `qos::CREDIT_WINDOW` samples beyond the aggregator's last credit, and sleeps on the
//! credit event when it has to wait. At the end it sends an end-of-stream marker and stays
//! until the aggregator has processed every sample, so nothing in flight is lost.

use anyhow::Result;
use std::time::Duration;
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::feed::SampleFeed;
use tms_bus_schema::sched::RealTime;
use tms_bus_schema::{role, state, BusError, Permanent, Shutdown};
use tms_config::Config;
use tms_plant::{Measurement, Simulation};

mod args;
mod hold;
pub use args::*;
pub use hold::FrameHold;

/// The feed: simulated or read, one measurement at a time.
type Feed = Box<dyn Iterator<Item = Result<Measurement>>>;

fn feed(args: &Args, config: &Config) -> Result<Feed> {
    if let Some(path) = &args.input {
        let reader = sensor_csv::open_recording(path).map_err(anyhow::Error::msg)?;
        return Ok(Box::new(reader.map(|r| r.map_err(anyhow::Error::msg))));
    }
    let setup = config.setup()?;
    let mut scenario = config.scenario.clone();
    let t_s = setup.t_s();
    if let Some(d) = args.scenario.duration {
        scenario.duration_s = d;
    }
    let faults = args.faults(t_s, args.k_inj(t_s, scenario.k_inj(t_s)))?;
    Ok(Box::new(
        Simulation::with_faults(
            &setup.plant,
            &setup.design.lin,
            &scenario,
            &faults,
            args.scenario.seed(),
        )
        .map(Ok),
    ))
}

/// Publishes sample `seq`, counting the samples a recording skipped before it.
fn publish(
    out: &mut SampleFeed,
    next_seq: &mut u64,
    seq: u64,
    m: &Measurement,
) -> Result<(), BusError> {
    if seq > *next_seq {
        out.hb.status.gaps += 1;
        out.hb.status.lost += seq - *next_seq;
    }
    *next_seq = seq + 1;
    out.publish(seq, m.t_s, m.y.into(), m.u.into())
}

/// A frame at its release, in one go and one wake-up; then sleeps `prepare_after_ns`
/// more (a frame: the next one's release), so that the next frame is computed once the
/// pipeline has had this one to itself, not beside its work on it.
fn release(
    out: &mut SampleFeed,
    next_seq: &mut u64,
    (release_ns, frame): hold::Released<(u64, Measurement)>,
    prepare_after_ns: u64,
) -> Result<(), BusError> {
    out.sleep_until(release_ns)?;
    for (seq, m) in &frame {
        publish(out, next_seq, *seq, m)?;
    }
    out.flush();
    out.sleep_until(release_ns + prepare_after_ns)
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let config = match &args.pipeline.config {
        Some(p) => Config::load(Some(p))?.config,
        None => Config::default(),
    };
    // The simulated plant is sampled at its scenario's rate, and so designed.
    let config = match &args.input {
        Some(_) => config,
        None => config.at_simulated_rate().0,
    };
    let mut feed = feed(&args, &config)?;
    // Handshake: returns once the workers and the aggregator are connected.
    let mut out = match SampleFeed::connect_as(
        &args.pipeline.name,
        role::SOURCE,
        Duration::from_secs(3600),
        Some(shutdown.clone()),
    ) {
        Ok(f) => f,
        Err(BusError::Interrupted) => return Ok(()),
        Err(e) => return Err(e.into()),
    };
    let pace = args.speed.factor();
    // Paced sample by sample, each wakes the workers; framed or unpaced, a wake-up
    // carries what was published since the last (`SampleFeed::flush`).
    out.notify_each = pace.is_some() && !args.frame_s.is_framed();
    let resume_from = if args.resume { out.resume_seq() } else { 0 };
    out.start_at(resume_from);
    if resume_from > 0 {
        tracing::info!("resuming at seq {resume_from}");
    }
    if let Some(t) = args.not_before_ns {
        let early_s = (t as f64 - monotonic_ns() as f64) * 1e-9;
        if early_s < 0.0 {
            tracing::warn!("up {:.2} s after the common start of the streams", -early_s);
        } else {
            tracing::info!("up {early_s:.2} s before the common start of the streams");
        }
        match out.sleep_until(t) {
            Err(BusError::Interrupted) => return Ok(()),
            r => r?,
        }
    }
    let start_ns = monotonic_ns();
    let mut first_t: Option<f64> = None;
    let mut next_seq: u64 = 0;
    let mut sequencer = sensor_csv::Sequencer::new(config.plant.t_s);
    let mut failure = None;
    let framed = pace.is_some() && args.frame_s.is_framed();
    let mut hold = FrameHold::default();
    let result = (|| -> Result<(), BusError> {
        let rt = RealTime::enter(config.pipeline.rt_priority, "source");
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
                let due_ns = start_ns + ((m.t_s - t0).max(0.0) / f * 1e9) as u64;
                let release_ns = args.frame_s.release_ns(start_ns, due_ns);
                if framed {
                    if let Some(done) = hold.push(release_ns, (seq, m)) {
                        release(&mut out, &mut next_seq, done, args.frame_s.ns())?;
                    }
                    continue;
                }
                if release_ns > monotonic_ns() {
                    out.sleep_until(release_ns)?;
                }
            }
            publish(&mut out, &mut next_seq, seq, &m)?;
        }
        // What was read before the end (or a bad line) is published, not lost.
        if let Some(done) = hold.take() {
            release(&mut out, &mut next_seq, done, 0)?;
        }
        out.flush();
        drop(rt);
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
            // A recording it cannot read is the same after a restart.
            Err(Permanent(format!("{e:#}")).into())
        }
        (Ok(()), None) => Ok(()),
    }
}
