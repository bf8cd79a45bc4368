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
use tms_bus_schema::sched::RealTime;
use tms_bus_schema::{
    flags, qos, role, state, Bus, Credit, Heartbeat, ResidualMsg, SensorSample, Shutdown,
};
use tms_config::Config;
use tms_observer::{MagnitudeEstimator, ObserverBank};
use tms_plant::{Vector2, Vector6};

mod args;
pub use args::Args;

/// One observer on the sample stream (pure: no bus). It joins the stream where it is,
/// skips what a restarted source repeats, steps through a short gap and restarts
/// across a long one (`[detection] max_bridged_gap_s`), as `diagnose` does.
pub struct StreamObserver {
    observer: u32,
    bank: ObserverBank,
    sizer: MagnitudeEstimator,
    /// `[detection] max_bridged_gap_s` in samples.
    max_gap: usize,
    /// The next sequence number expected; None before the first sample.
    expected: Option<u64>,
}

/// What one sample gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observed {
    /// Already observed (a restarted source resumes before where we are).
    Repeat,
    /// The end-of-stream marker, to pass on.
    End(ResidualMsg),
    /// The residual, after `gap` samples that never came.
    Residual { msg: ResidualMsg, gap: u64 },
}

impl StreamObserver {
    /// Observer `observer` (1..=4) of the configured bank.
    pub fn new(setup: &tms_config::Setup, observer: u32) -> Self {
        let i = observer as usize - 1;
        Self {
            observer,
            bank: ObserverBank::single(&setup.plant, setup.design.clone(), i),
            sizer: MagnitudeEstimator::for_observer(
                &setup.plant,
                &setup.design,
                i,
                setup.detection.window_samples,
            ),
            max_gap: setup.detection.max_gap_samples,
            expected: None,
        }
    }

    pub fn started(&self) -> bool {
        self.expected.is_some()
    }

    pub fn observe(&mut self, s: &SensorSample) -> Observed {
        // A restarted worker joins the stream where it is: not a loss.
        let expected = *self.expected.get_or_insert(s.seq);
        if s.seq < expected {
            return Observed::Repeat;
        }
        if s.flags & flags::END_OF_STREAM != 0 {
            return Observed::End(ResidualMsg {
                seq: s.seq,
                observer: self.observer,
                flags: flags::END_OF_STREAM,
                ..ResidualMsg::default()
            });
        }
        let gap = s.seq - expected;
        let y = Vector6::from(s.y);
        let u = Vector2::from(s.u);
        if gap > 0 {
            // Bridged: the estimator drops one pair; restarted: its window too.
            if self.bank.across_gap(gap, &y, self.max_gap) {
                self.sizer.skip();
            } else {
                self.sizer.reset();
            }
        }
        self.expected = Some(s.seq + 1);
        let known = self.bank.nominal_prediction();
        let size = self.sizer.push_seq_with(s.seq, &y, &u, known.as_ref());
        let o = self.bank.step(&y, &u);
        let msg = ResidualMsg {
            magnitude: size.map_or(f64::NAN, |e| e.magnitude),
            magnitude_band: size.map_or(f64::NAN, |e| e.band),
            seq: s.seq,
            t_s: s.t_s,
            t_pub_ns: s.t_pub_ns,
            observer: self.observer,
            flags: 0,
            r: o.r[self.observer as usize - 1],
        };
        Observed::Residual { msg, gap }
    }
}

/// Start handshake, part 1: attach to the source's publisher once it exists (samples
/// sent before a subscriber attaches are dropped, see the notes). False on shutdown.
fn wait_for_source(
    args: &Args,
    samples: &bus::Pubsub<SensorSample>,
    events: &bus::Lis,
    hb: &mut Heartbeat,
    shutdown: &Shutdown,
) -> Result<bool> {
    hb.set_state(state::WAITING);
    let deadline = monotonic_ns() + (args.start_timeout_s * 1e9) as u64;
    while samples.dynamic_config().number_of_publishers() == 0 {
        if shutdown.requested() {
            return Ok(false);
        }
        if monotonic_ns() > deadline {
            bail!(
                "no source on pipeline `{}` within {} s",
                args.pipeline.name,
                args.start_timeout_s
            );
        }
        bus::wait(events, Duration::from_millis(5))?;
        hb.tick();
    }
    Ok(true)
}

/// Stay until the aggregator has consumed our residuals up to `end` (they live in our
/// segment), at most 10 s without progress. The credit subscriber exists from the start:
/// the aggregator's last credit may come before our end is sent.
fn wait_for_credit(
    (credit, credit_events): &(bus::Sub<Credit>, bus::Lis),
    end: u64,
    hb: &mut Heartbeat,
    shutdown: &Shutdown,
) -> Result<()> {
    update_connections(credit);
    let mut idle_ms = 0;
    let mut processed = 0;
    while processed < end && idle_ms < 10_000 && !shutdown.requested() {
        while let Some(Credit { processed: p }) = receive(credit)? {
            processed = processed.max(p);
        }
        if processed >= end {
            break;
        }
        bus::wait(credit_events, Duration::from_millis(qos::POLL_MS))?;
        idle_ms += qos::POLL_MS;
        hb.tick();
    }
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.pipeline.config.as_deref())?;
    let j = args.observer;
    let mut observer = StreamObserver::new(&setup, j);
    let process = format!("worker-{j}");
    let bus = Bus::open(&args.pipeline.name, &process)?;
    let samples = bus.samples()?;
    let sub = bus::subscriber(&samples, "samples")?;
    let sample_events = bus::listener(&bus.event("samples")?, "samples")?;
    let out = bus::publisher(&bus.residuals(j)?, &format!("residuals/{j}"))?;
    let out_events = bus::notifier(&bus.event("residuals")?, "residuals")?;
    let credit = (
        bus::subscriber(&bus.credit()?, "credit")?,
        bus::listener(&bus.event("credit")?, "credit")?,
    );
    let mut hb = Heartbeat::new(&bus, &process, role::WORKER, j)?;
    let progress = tms_bus_schema::progress::Progress::open(&args.pipeline.name)?;
    if !wait_for_source(&args, &samples, &sample_events, &mut hb, &shutdown)? {
        return Ok(());
    }
    update_connections(&sub);
    let ready = ResidualMsg {
        seq: u64::MAX,
        observer: j,
        flags: flags::READY,
        ..ResidualMsg::default()
    };
    let mut end_seq: Option<u64> = None;
    let mut connections_ns = monotonic_ns();
    let rt = RealTime::enter(setup.config.pipeline.rt_priority, &process);
    // The aggregator's first credit: it heard all four workers (its start handshake).
    let mut heard = false;
    while end_seq.is_none() && !shutdown.requested() {
        if !observer.started() && !heard {
            // Part 2: announce readiness until the aggregator has heard us (it credits
            // the source once it heard all four) or the first sample comes.
            update_connections(&out);
            bus::send(&out, ready)?;
            bus::notify(&out_events);
            bus::wait(&sample_events, Duration::from_millis(10))?;
            update_connections(&credit.0);
            heard = receive(&credit.0)?.is_some();
        } else {
            // Samples wake it; idle, it wakes for its heartbeat only, at the idle pace
            // once nothing moved (a signal ends the wait at once).
            bus::wait(&sample_events, hb.due_in())?;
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
        let mut since_notify: u64 = 0;
        let mut sent_any = false;
        let mut last_residual = None;
        while let Some(s) = receive(&sub)? {
            let was_started = observer.started();
            match observer.observe(&s) {
                Observed::Repeat => continue,
                Observed::End(msg) => {
                    bus::send(&out, msg)?;
                    end_seq = Some(msg.seq);
                    sent_any = true;
                    break;
                }
                Observed::Residual { msg, gap } => {
                    if !was_started {
                        hb.set_state(state::RUNNING);
                    }
                    if gap > 0 {
                        hb.status.lost += gap;
                        hb.status.gaps += 1;
                    }
                    hb.status.samples_in += 1;
                    hb.status.lost += u64::from(bus::send(&out, msg)? == 0);
                    hb.status.samples_out += 1;
                    hb.status.last_seq = msg.seq;
                    last_residual = Some(msg.seq);
                }
            }
            sent_any = true;
            since_notify += 1;
            if since_notify >= qos::NOTIFY_EVERY {
                bus::notify(&out_events);
                since_notify = 0;
            }
        }
        // The aggregator is woken by the worker that completes the sample's four
        // residuals (`progress`), and by every end of stream.
        let completes = end_seq.is_some()
            || match last_residual {
                Some(seq) => progress.published(j, seq),
                None => true,
            };
        if sent_any && completes {
            bus::notify(&out_events);
        }
        hb.tick();
    }
    drop(rt);
    if let Some(end) = end_seq {
        wait_for_credit(&credit, end, &mut hb, &shutdown)?;
        hb.set_state(state::DONE);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(setup: &tms_config::Setup, n: usize) -> Vec<SensorSample> {
        let sim = tms_plant::Simulation::new(
            &setup.plant,
            &setup.design.lin,
            &setup.config.scenario,
            None,
            1,
        );
        sim.take(n)
            .enumerate()
            .map(|(k, m)| SensorSample {
                seq: k as u64,
                t_s: m.t_s,
                y: m.y.into(),
                u: m.u.into(),
                ..SensorSample::default()
            })
            .collect()
    }

    fn residual(o: Observed) -> (ResidualMsg, u64) {
        match o {
            Observed::Residual { msg, gap } => (msg, gap),
            other => panic!("expected a residual, got {other:?}"),
        }
    }

    #[test]
    fn the_worker_gives_the_offline_banks_residual_for_its_observer() {
        let setup = tms_config::Config::default().setup().unwrap();
        let feed = samples(&setup, 50);
        let mut bank = ObserverBank::new(&setup.plant, setup.design.clone());
        let mut worker = StreamObserver::new(&setup, 3);
        for s in &feed {
            let offline = bank.step(&Vector6::from(s.y), &Vector2::from(s.u));
            let (msg, gap) = residual(worker.observe(s));
            assert_eq!((msg.seq, msg.observer, gap), (s.seq, 3, 0));
            assert_eq!(msg.r.to_bits(), offline.r[2].to_bits(), "bit-identical");
        }
    }

    #[test]
    fn it_joins_where_the_stream_is_skips_repeats_bridges_a_short_gap_and_restarts_across_a_long_one(
    ) {
        let setup = tms_config::Config::default().setup().unwrap();
        let long = setup.detection.max_gap_samples + 1;
        let feed = samples(&setup, 20 + long);
        let mut worker = StreamObserver::new(&setup, 1);
        assert!(!worker.started());
        // Joining at sample 5 is no loss.
        assert_eq!(residual(worker.observe(&feed[5])).1, 0);
        assert!(worker.started());
        assert_eq!(residual(worker.observe(&feed[6])).1, 0);
        // A restarted source repeats what we have observed.
        assert_eq!(worker.observe(&feed[4]), Observed::Repeat);
        // Samples 7..=9 never come: the observer steps through them, as the offline
        // bank bridging the same gap does.
        let (after_gap, gap) = residual(worker.observe(&feed[10]));
        assert_eq!(gap, 3);
        let mut offline = ObserverBank::new(&setup.plant, setup.design.clone());
        for s in &feed[5..=6] {
            offline.step(&Vector6::from(s.y), &Vector2::from(s.u));
        }
        offline.bridge(3, &Vector6::from(feed[10].y));
        let r = offline.step(&Vector6::from(feed[10].y), &Vector2::from(feed[10].u));
        assert_eq!(after_gap.r.to_bits(), r.r[0].to_bits());
        // A gap longer than max_bridged_gap_s: it restarts from that sample (its first
        // residual 0, where a fresh observer's is the spec's start W (y - x0)), as the
        // offline bank restarting across the same gap does.
        let next = 11 + long;
        let (after_long, gap) = residual(worker.observe(&feed[next]));
        assert_eq!(gap, long as u64);
        assert_eq!(after_long.r, 0.0);
        let mut fresh = StreamObserver::new(&setup, 1);
        assert_ne!(residual(fresh.observe(&feed[next])).0.r, 0.0);
        assert!(!offline.across_gap(long as u64, &Vector6::from(feed[next].y), long - 1));
        let r = offline.step(&Vector6::from(feed[next].y), &Vector2::from(feed[next].u));
        assert_eq!(r.r[0], after_long.r);
        let end = SensorSample {
            seq: next as u64 + 1,
            flags: flags::END_OF_STREAM,
            ..SensorSample::default()
        };
        match worker.observe(&end) {
            Observed::End(m) => {
                assert_eq!((m.seq, m.flags), (next as u64 + 1, flags::END_OF_STREAM))
            }
            other => panic!("{other:?}"),
        }
    }
}
