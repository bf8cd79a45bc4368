//! Publishing samples from a program of your own: the source side of the pipeline's
//! protocol (start handshake, credit flow control, end of stream) behind three calls.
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
use crate::{flags, qos, role, state, Bus, Credit, Heartbeat, SensorSample, ALL_VALID};
use std::time::{Duration, Instant};

/// A connection to a pipeline's sample stream, as its only source.
pub struct SampleFeed {
    _bus: Bus,
    publisher: Pub<SensorSample>,
    notifier: Not,
    credit: Sub<Credit>,
    credit_events: Lis,
    processed: u64,
    sent: u64,
    last_seq: Option<u64>,
    hb: Heartbeat,
}

impl SampleFeed {
    /// Connects to pipeline `pipeline` and waits (up to `timeout`) until its workers and
    /// aggregator are ready, so no sample is lost.
    pub fn connect(pipeline: &str, timeout: Duration) -> Result<Self, BusError> {
        let bus = Bus::open(pipeline, "source")?;
        bus.cleanup_dead_nodes();
        let publisher = bus::publisher(&bus.samples()?, "samples")?;
        let notifier = bus::notifier(&bus.event("samples")?, "samples")?;
        let credit = bus::subscriber(&bus.credit()?, "credit")?;
        let credit_events = bus::listener(&bus.event("credit")?, "credit")?;
        let mut hb = Heartbeat::new(&bus, "source", role::SOURCE, 0)?;
        hb.set_state(state::WAITING);
        let t0 = Instant::now();
        let mut got = None;
        while got.is_none() {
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
            processed: got.unwrap_or(0),
            sent: 0,
            last_seq: None,
            hb,
        })
    }

    fn drain_credit(&mut self) -> Result<(), BusError> {
        while let Some(c) = receive(&self.credit)? {
            self.processed = self.processed.max(c.processed);
        }
        Ok(())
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
        if self.last_seq.is_some_and(|l| seq <= l) {
            return Err(BusError::Config(format!(
                "sample seq {seq} does not follow {}",
                self.last_seq.unwrap_or(0)
            )));
        }
        if !(t_s.is_finite() && y.iter().chain(u.iter()).all(|v| v.is_finite())) {
            return Err(BusError::Config(format!("sample {seq}: non-finite value")));
        }
        while self.sent - self.processed.min(self.sent) >= qos::CREDIT_WINDOW {
            bus::notify(&self.notifier);
            bus::wait(&self.credit_events, Duration::from_millis(qos::POLL_MS))?;
            self.drain_credit()?;
            self.hb.tick();
        }
        bus::send(
            &self.publisher,
            SensorSample {
                seq,
                t_s,
                t_pub_ns: monotonic_ns(),
                y,
                u,
                valid: ALL_VALID,
                flags: 0,
            },
        )?;
        self.sent += 1;
        self.last_seq = Some(seq);
        self.hb.status.samples_in = self.sent;
        self.hb.status.samples_out = self.sent;
        self.hb.status.last_seq = seq;
        bus::notify(&self.notifier);
        self.drain_credit()?;
        self.hb.tick();
        Ok(())
    }

    /// Ends the stream and waits (up to 10 s without progress) until the aggregator has
    /// decided every sample published.
    pub fn finish(mut self) -> Result<(), BusError> {
        let end = self.last_seq.map_or(0, |l| l + 1);
        bus::send(
            &self.publisher,
            SensorSample {
                seq: end,
                flags: flags::END_OF_STREAM,
                t_pub_ns: monotonic_ns(),
                ..SensorSample::default()
            },
        )?;
        bus::notify(&self.notifier);
        let mut idle = Instant::now();
        while self.processed < self.sent {
            let before = self.processed;
            bus::wait(&self.credit_events, Duration::from_millis(qos::POLL_MS))?;
            self.drain_credit()?;
            if self.processed != before {
                idle = Instant::now();
            }
            if idle.elapsed() > Duration::from_secs(10) {
                return Err(BusError::Config(format!(
                    "the aggregator decided {} of {} samples, then stopped",
                    self.processed, self.sent
                )));
            }
        }
        self.hb.set_state(state::DONE);
        Ok(())
    }
}
