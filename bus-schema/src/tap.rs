//! The view taps: a decimated copy of the stream for a live view, off the lossless path.
//!
//! The source puts a sample, and the aggregator a decided sample's [`ObserverFrame`], on
//! a "latest" topic (safe overflow) at most every [`qos::TAP_PERIOD_NS`] of
//! CLOCK_MONOTONIC, and wakes the `tap` event. Nothing on it can slow the pipeline: a
//! reader that stops reading loses frames, and with no reader a frame costs one copy into
//! shared memory 50 times a second.

use crate::bus::{self, update_connections, BusError, Not, Pub};
use crate::{qos, Bus, ObserverFrame, SensorSample};
use iceoryx2::prelude::ZeroCopySend;
use std::fmt::Debug;

/// When the next frame is due: at most one per `period_ns`, on an injected clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decimator {
    period_ns: u64,
    next_ns: Option<u64>,
}

impl Decimator {
    pub fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            next_ns: None,
        }
    }

    /// True if a frame is due at `now_ns` (the first call always is). Frames keep to a
    /// grid of one period (so a 500 Hz caller gives 50 frames a second at 20 ms, not one
    /// per period plus the wait for the next call); after a pause, or a clock that jumps
    /// back, the grid restarts at the call.
    pub fn due(&mut self, now_ns: u64) -> bool {
        let p = self.period_ns;
        match self.next_ns {
            Some(next) if now_ns < next && next - now_ns <= p => false,
            Some(next) if now_ns >= next && now_ns - next < p => {
                self.next_ns = Some(next.saturating_add(p));
                true
            }
            _ => {
                self.next_ns = Some(now_ns.saturating_add(p));
                true
            }
        }
    }
}

/// A publisher on one view tap, with its decimation.
pub struct Tap<T: Debug + ZeroCopySend + Copy + 'static> {
    publisher: Pub<T>,
    wake: Not,
    decimator: Decimator,
    sent: u64,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Tap<T> {
    fn open(bus: &Bus, topic: bus::Pubsub<T>, what: &str) -> Result<Self, BusError> {
        Ok(Self {
            publisher: bus::publisher(&topic, what)?,
            wake: bus::notifier(&bus.event("tap")?, "tap")?,
            decimator: Decimator::new(qos::TAP_PERIOD_NS),
            sent: 0,
        })
    }

    /// Puts `make()` on the tap if a frame is due at `now_ns`; true if it did. Whoever
    /// reads the tap, this never blocks.
    pub fn offer(&mut self, now_ns: u64, make: impl FnOnce() -> T) -> Result<bool, BusError> {
        if !self.decimator.due(now_ns) {
            return Ok(false);
        }
        if self.sent.is_multiple_of(64) {
            // A view that started after us: seen within about a second.
            update_connections(&self.publisher);
        }
        bus::send(&self.publisher, make())?;
        bus::notify(&self.wake);
        self.sent += 1;
        Ok(true)
    }

    /// Frames put on the tap so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

/// The source's tap of the sample stream.
pub fn samples(bus: &Bus) -> Result<Tap<SensorSample>, BusError> {
    Tap::open(bus, bus.sample_tap()?, "tap/samples")
}

/// The aggregator's tap of its decisions.
pub fn observers(bus: &Bus) -> Result<Tap<ObserverFrame>, BusError> {
    Tap::open(bus, bus.observer_tap()?, "tap/observers")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_most_one_frame_per_period_whatever_the_calls() {
        let mut d = Decimator::new(20);
        // A 500 Hz stream (a call every 2 ns here) for 200 ns: 10 frames.
        let frames = (0..100).filter(|i| d.due(i * 2)).count();
        assert_eq!(frames, 10);
        // Calls rarer than the period: each one a frame.
        let mut d = Decimator::new(20);
        assert!((0..5).all(|i| d.due(i * 50)));
        // A caller every 3 ns: frames on the 20 ns grid, not every 21 ns.
        let mut d = Decimator::new(20);
        assert_eq!((0..1000).filter(|i| d.due(i * 3)).count(), 150);
    }

    #[test]
    fn a_clock_that_jumps_back_does_not_silence_the_tap() {
        let mut d = Decimator::new(20);
        assert!(d.due(1_000));
        assert!(!d.due(1_010));
        // Back by more than a period: due at once, then paced from there.
        assert!(d.due(100));
        assert!(!d.due(110));
        assert!(d.due(120));
    }
}
