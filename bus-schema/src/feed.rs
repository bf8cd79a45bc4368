//! The source side of the pipeline's protocol (start handshake, credit flow control,
//! end of stream) behind a few calls. The replay and ingest processes use it, and so can
//! a program of your own.
//!
//! ```no_run
//! use tms_bus_schema::feed::SampleFeed;
//! # fn main() -> Result<(), tms_bus_schema::BusError> {
//! // Pipeline started with `launcher start --source external --name rig1`.
//! let mut feed = SampleFeed::connect("rig1", std::time::Duration::from_secs(30))?;
//! for k in 0..1000u64 {
//!     let y = [353.1, 343.7, 320.4, 600.0, 32.6, 300.0]; // K, K, K, rad/s, A, rad/s
//!     let u = [0.8, 0.75];
//!     feed.publish(k, k as f64 * 2e-3, y, u)?;
//! }
//! feed.finish()?; // end of stream; returns once the aggregator has decided every sample
//! # Ok(()) }
//! ```

use crate::bus::{self, receive, update_connections, BusError, Lis, Not, Pub, Sub};
use crate::clock::monotonic_ns;
use crate::tap::{self, Tap};
use crate::{flags, qos, role, state, Bus, Credit, Heartbeat, SensorSample, Shutdown, ALL_VALID};
use std::time::{Duration, Instant};

/// A connection to a pipeline's sample stream, as its only source.
pub struct SampleFeed {
    _bus: Bus,
    publisher: Pub<SensorSample>,
    notifier: Not,
    credit: Sub<Credit>,
    credit_events: Lis,
    /// A decimated copy for a live view (lossy, never blocks).
    tap: Tap<SensorSample>,
    processed: u64,
    sent: u64,
    last_seq: Option<u64>,
    start_seq: u64,
    unnotified: u64,
    /// Wake the workers after every sample (low latency) or every `qos::NOTIFY_EVERY`
    /// (throughput; call [`SampleFeed::flush`] when a batch ends).
    pub notify_each: bool,
    shutdown: Option<Shutdown>,
    /// This source's heartbeat; its counters are the caller's to fill beyond the ones
    /// `publish` keeps (samples out, last seq, lag).
    pub hb: Heartbeat,
}

impl SampleFeed {
    /// Connects to pipeline `pipeline` and waits (up to `timeout`) until its workers and
    /// aggregator are ready, so no sample is lost.
    pub fn connect(pipeline: &str, timeout: Duration) -> Result<Self, BusError> {
        Self::connect_as(pipeline, role::SOURCE, timeout, None)
    }

    /// [`SampleFeed::connect`] for a pipeline process: its role on the status topic, and a
    /// shutdown flag that ends every wait with [`BusError::Interrupted`].
    pub fn connect_as(
        pipeline: &str,
        source_role: u32,
        timeout: Duration,
        shutdown: Option<Shutdown>,
    ) -> Result<Self, BusError> {
        let bus = Bus::open(pipeline, "source")?;
        bus.cleanup_dead_nodes();
        let publisher = bus::publisher(&bus.samples()?, "samples")?;
        let notifier = bus::notifier(&bus.event("samples")?, "samples")?;
        let credit = bus::subscriber(&bus.credit()?, "credit")?;
        let credit_events = bus::listener(&bus.event("credit")?, "credit")?;
        let tap = tap::samples(&bus)?;
        let mut hb = Heartbeat::new(&bus, "source", source_role, 0)?;
        hb.set_state(state::WAITING);
        let t0 = Instant::now();
        let mut got = None;
        while got.is_none() {
            if shutdown.as_ref().is_some_and(Shutdown::requested) {
                return Err(BusError::Interrupted);
            }
            if t0.elapsed() > timeout {
                return Err(BusError::Config(format!(
                    "pipeline `{pipeline}` did not become ready within {timeout:?} (is it started with --source external?)"
                )));
            }
            update_connections(&credit);
            bus::wait(&credit_events, Duration::from_millis(10))?;
            while let Some(c) = receive(&credit)? {
                got = Some(c.processed);
            }
            hb.tick();
        }
        update_connections(&publisher);
        hb.set_state(state::RUNNING);
        Ok(Self {
            _bus: bus,
            publisher,
            notifier,
            credit,
            credit_events,
            tap,
            processed: got.unwrap_or(0),
            sent: 0,
            last_seq: None,
            start_seq: 0,
            unnotified: 0,
            notify_each: true,
            shutdown,
            hb,
        })
    }

    fn drain_credit(&mut self) -> Result<(), BusError> {
        while let Some(c) = receive(&self.credit)? {
            self.processed = self.processed.max(c.processed);
        }
        Ok(())
    }

    fn interrupted(&self) -> bool {
        self.shutdown.as_ref().is_some_and(Shutdown::requested)
    }

    /// Sequence numbers published and not yet decided by the aggregator (the credit is
    /// a sequence number: see [`Credit`]).
    pub fn in_flight(&self) -> u64 {
        self.next_seq().saturating_sub(self.processed)
    }

    /// The sequence number after the last one published (where a resumed feed starts).
    fn next_seq(&self) -> u64 {
        self.last_seq.map_or(self.start_seq, |l| l + 1)
    }

    /// Where the aggregator stands: every seq below this is decided. A source that
    /// takes over a running pipeline (restarted after a crash) starts here, so nothing
    /// is lost and nothing decided twice.
    pub fn resume_seq(&self) -> u64 {
        self.processed
    }

    /// Publishes from `seq` on (a resumed source): nothing below it is expected.
    pub fn start_at(&mut self, seq: u64) {
        if self.last_seq.is_none() {
            self.start_seq = seq;
        }
    }

    /// Sleeps until CLOCK_MONOTONIC reaches `due_ns` (pacing a replay), keeping the
    /// heartbeat; credit is taken after it. The sleep is a high-resolution timer
    /// ([`crate::clock::sleep_until_ns`]), not a timed wait on the credit event: that
    /// wait's timeout is in scheduler ticks (4 ms at HZ = 250), which turned a 500 Hz
    /// replay into bursts of two samples every 4 ms.
    pub fn sleep_until(&mut self, due_ns: u64) -> Result<(), BusError> {
        loop {
            let now = monotonic_ns();
            if now >= due_ns {
                self.drain_credit()?;
                return Ok(());
            }
            if self.interrupted() {
                return Err(BusError::Interrupted);
            }
            crate::clock::sleep_until_ns(due_ns.min(now + qos::POLL_MS * 1_000_000));
            self.hb.tick();
        }
    }

    /// Publishes sample `seq` (strictly increasing; a jump is a gap that the observers
    /// restart across) at feed time `t_s`, SI units. Sleeps, without spinning, while the
    /// pipeline is `qos::CREDIT_WINDOW` samples behind.
    pub fn publish(
        &mut self,
        seq: u64,
        t_s: f64,
        y: [f64; 6],
        u: [f64; 2],
    ) -> Result<(), BusError> {
        if let Some(l) = self.last_seq.filter(|l| seq <= *l) {
            return Err(BusError::Config(format!(
                "sample seq {seq} does not follow {l}"
            )));
        }
        if !(t_s.is_finite() && y.iter().chain(u.iter()).all(|v| v.is_finite())) {
            return Err(BusError::Config(format!("sample {seq}: non-finite value")));
        }
        while self.in_flight() >= qos::CREDIT_WINDOW {
            if self.interrupted() {
                return Err(BusError::Interrupted);
            }
            self.flush();
            bus::wait(&self.credit_events, Duration::from_millis(qos::POLL_MS))?;
            self.drain_credit()?;
            self.hb.tick();
        }
        let now_ns = monotonic_ns();
        let sample = SensorSample {
            seq,
            t_s,
            t_pub_ns: now_ns,
            y,
            u,
            valid: ALL_VALID,
            flags: 0,
        };
        let delivered = bus::send(&self.publisher, sample)?;
        self.tap.offer(now_ns, || sample)?;
        if delivered < 4 {
            // A worker missing (dead, or not attached): it will see a gap.
            self.hb.status.lost += 1;
        }
        self.sent += 1;
        self.last_seq = Some(seq);
        self.unnotified += 1;
        let st = &mut self.hb.status;
        st.samples_in = st.samples_in.max(self.sent);
        st.samples_out = self.sent;
        st.last_seq = seq;
        if self.notify_each || self.unnotified >= qos::NOTIFY_EVERY {
            self.flush();
            self.drain_credit()?;
            self.hb.status.lag = self.in_flight();
            self.hb.tick();
        }
        Ok(())
    }

    /// Wakes the workers for what was published since the last wake-up.
    pub fn flush(&mut self) {
        if self.unnotified > 0 {
            bus::notify(&self.notifier);
            self.unnotified = 0;
        }
    }

    /// Ends the stream and waits (up to 10 s without progress) until the aggregator has
    /// decided every sample published. The heartbeat says DONE afterwards.
    pub fn finish(&mut self) -> Result<(), BusError> {
        let end = self.next_seq();
        bus::send(
            &self.publisher,
            SensorSample {
                seq: end,
                flags: flags::END_OF_STREAM,
                t_pub_ns: monotonic_ns(),
                ..SensorSample::default()
            },
        )?;
        self.unnotified += 1;
        self.flush();
        let mut idle = Instant::now();
        while self.processed < end && !self.interrupted() {
            let before = self.processed;
            bus::wait(&self.credit_events, Duration::from_millis(qos::POLL_MS))?;
            self.drain_credit()?;
            self.hb.tick();
            if self.processed != before {
                idle = Instant::now();
            }
            if idle.elapsed() > Duration::from_secs(10) {
                return Err(BusError::Config(format!(
                    "the aggregator decided up to seq {} of {end}, then stopped",
                    self.processed
                )));
            }
        }
        self.hb.status.lag = self.in_flight();
        self.hb.set_state(state::DONE);
        Ok(())
    }
}
