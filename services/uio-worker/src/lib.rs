//! A UIO worker: one observer of the bank (MODEL.md 5) on the live sample stream.
//!
//! It publishes, per sample, the projected residual r and the latest estimate of its
//! fault's size, tagged with the sample's sequence number: what the aggregator uses (its
//! detector conditions r itself, for whichever statistic it runs). The observer is the
//! library's `ObserverBank::single`, bit-identical to the offline bank.

use anyhow::{bail, Result};
use std::time::Duration;
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::iceoryx2::prelude::PortFactory;
use tms_bus_schema::{
    flags, qos, role, state, Bus, Credit, Heartbeat, ResidualMsg, SensorSample, Shutdown,
};
use tms_config::Config;
use tms_observer::{MagnitudeEstimator, ObserverBank};
use tms_plant::{Vector2, Vector6};

mod args;
pub use args::Args;

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.config.as_deref())?;
    let j = args.observer;
    let mut bank = ObserverBank::single(&setup.plant, setup.design.clone(), j as usize - 1);
    let mut sizer = MagnitudeEstimator::for_observer(
        &setup.plant,
        &setup.design,
        j as usize - 1,
        setup.config.detection.window_samples,
    );

    let process = format!("worker-{j}");
    let bus = Bus::open(&args.name, &process)?;
    let samples = bus.samples()?;
    let sub = bus::subscriber(&samples, "samples")?;
    let sample_events = bus::listener(&bus.event("samples")?, "samples")?;
    let out = bus::publisher(&bus.residuals(j)?, &format!("residuals/{j}"))?;
    let out_events = bus::notifier(&bus.event("residuals")?, "residuals")?;
    let credit_topic = bus.credit()?;
    let credit = bus::subscriber(&credit_topic, "credit")?;
    let credit_events = bus::listener(&bus.event("credit")?, "credit")?;
    let mut hb = Heartbeat::new(&bus, &process, role::WORKER, j)?;

    // Start handshake, part 1: attach to the source's publisher once it exists (samples
    // sent before a subscriber attaches are dropped, see the notes).
    hb.set_state(state::WAITING);
    let deadline = monotonic_ns() + (args.start_timeout_s * 1e9) as u64;
    while samples.dynamic_config().number_of_publishers() == 0 {
        if shutdown.requested() {
            return Ok(());
        }
        if monotonic_ns() > deadline {
            bail!(
                "no source on pipeline `{}` within {} s",
                args.name,
                args.start_timeout_s
            );
        }
        bus::wait(&sample_events, Duration::from_millis(5))?;
        hb.tick();
    }
    update_connections(&sub);

    let ready = ResidualMsg {
        seq: u64::MAX,
        observer: j,
        flags: flags::READY,
        ..ResidualMsg::default()
    };
    let mut expected: u64 = 0;
    let mut since_notify: u64 = 0;
    let mut first = true;
    let mut end_seq: Option<u64> = None;
    let mut connections_ns = monotonic_ns();
    let process_sample = |s: &SensorSample,
                          bank: &mut ObserverBank,
                          sizer: &mut MagnitudeEstimator|
     -> ResidualMsg {
        let y = Vector6::from(s.y);
        let u = Vector2::from(s.u);
        let o = bank.step(&y, &u);
        let size = sizer.push_seq(s.seq, &y, &u);
        let i = j as usize - 1;
        ResidualMsg {
            magnitude: size.map_or(f64::NAN, |e| e.magnitude),
            magnitude_band: size.map_or(f64::NAN, |e| e.band),
            seq: s.seq,
            t_s: s.t_s,
            t_pub_ns: s.t_pub_ns,
            observer: j,
            flags: 0,
            r: o.r[i],
        }
    };
    loop {
        if shutdown.requested() {
            break;
        }
        if first {
            // Part 2: announce readiness until the first sample proves the source started
            // (it starts only once the aggregator has heard all four workers).
            update_connections(&out);
            bus::send(&out, ready)?;
            bus::notify(&out_events);
            bus::wait(&sample_events, Duration::from_millis(10))?;
        } else {
            bus::wait(&sample_events, Duration::from_millis(qos::POLL_MS))?;
        }
        let now = monotonic_ns();
        if now.saturating_sub(connections_ns) >= qos::HEARTBEAT_MS * 1_000_000 {
            // A restarted source has a new publisher; a restarted aggregator has new
            // subscribers, which get our residual history (what its predecessor had
            // not decided) on this call.
            connections_ns = now;
            update_connections(&sub);
            update_connections(&out);
        }
        let mut sent_any = false;
        while let Some(s) = receive(&sub)? {
            if first {
                first = false;
                // A restarted worker joins the stream where it is: not a loss.
                expected = s.seq;
                hb.set_state(state::RUNNING);
            }
            if s.seq < expected {
                // A restarted source resumes at the aggregator's credit, before where
                // we are: these we have already observed.
                continue;
            }
            if s.flags & flags::END_OF_STREAM != 0 {
                bus::send(
                    &out,
                    ResidualMsg {
                        seq: s.seq,
                        observer: j,
                        flags: flags::END_OF_STREAM,
                        ..ResidualMsg::default()
                    },
                )?;
                end_seq = Some(s.seq);
                sent_any = true;
                break;
            }
            if s.seq > expected {
                // A gap: a one-step residual across it means nothing. Restart the
                // observer (at x0) and the estimator's window, as `diagnose` does.
                hb.status.lost += s.seq - expected;
                hb.status.gaps += 1;
                bank.reset();
                sizer.reset();
            }
            expected = s.seq + 1;
            hb.status.samples_in += 1;
            let r = process_sample(&s, &mut bank, &mut sizer);
            if bus::send(&out, r)? == 0 {
                hb.status.lost += 1;
            }
            hb.status.samples_out += 1;
            hb.status.last_seq = s.seq;
            sent_any = true;
            since_notify += 1;
            if since_notify >= qos::NOTIFY_EVERY {
                bus::notify(&out_events);
                since_notify = 0;
            }
        }
        if sent_any {
            bus::notify(&out_events);
            since_notify = 0;
        }
        hb.tick();
        if end_seq.is_some() {
            break;
        }
    }
    // Stay until the aggregator has consumed our residuals (they live in our segment).
    if let Some(end) = end_seq {
        let mut idle_ms = 0;
        update_connections(&credit);
        let mut processed = 0;
        while processed < end && idle_ms < 10_000 && !shutdown.requested() {
            while let Some(Credit { processed: p }) = receive(&credit)? {
                processed = processed.max(p);
            }
            if processed >= end {
                break;
            }
            bus::wait(&credit_events, Duration::from_millis(qos::POLL_MS))?;
            idle_ms += qos::POLL_MS;
            hb.tick();
        }
        hb.set_state(state::DONE);
    }
    Ok(())
}
