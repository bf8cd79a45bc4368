//! What every pipeline process shares: a shutdown flag set by SIGINT/SIGTERM, and the
//! heartbeat that carries its counters to `launcher status`.

use crate::bus::{publisher, send, Bus, BusError, Pub};
use crate::clock::{monotonic_ns, process_usage};
use crate::messages::{state, ProcessStatus};
use crate::qos;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The processes of a pipeline, by the names their heartbeats carry.
pub const PIPELINE_PROCESSES: [&str; 6] = [
    "source",
    "worker-1",
    "worker-2",
    "worker-3",
    "worker-4",
    "aggregator",
];

/// [`PIPELINE_PROCESSES`] and the Zenoh bridge, which runs where it is enabled.
pub const PROCESSES_AND_BRIDGE: [&str; 7] = [
    "source",
    "worker-1",
    "worker-2",
    "worker-3",
    "worker-4",
    "aggregator",
    "bridge",
];

/// Set once SIGINT or SIGTERM arrived. Every wait in the processes is bounded by
/// `qos::POLL_MS`, so a process notices within that time.
#[derive(Clone)]
pub struct Shutdown(Arc<AtomicBool>);

impl Shutdown {
    pub fn install() -> std::io::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&flag))?;
        }
        Ok(Self(flag))
    }

    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    pub fn request(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A process's status topic; publishes at most every `qos::HEARTBEAT_MS` unless forced.
pub struct Heartbeat {
    publisher: Pub<ProcessStatus>,
    pub status: ProcessStatus,
    start_ns: u64,
    last_ns: u64,
}

impl Heartbeat {
    pub fn new(bus: &Bus, process: &str, role: u32, index: u32) -> Result<Self, BusError> {
        let topic = bus.status(process)?;
        let publisher = publisher(&topic, &format!("status/{process}"))?;
        let now = monotonic_ns();
        let mut hb = Self {
            publisher,
            status: ProcessStatus {
                pid: std::process::id(),
                role,
                index,
                state: state::STARTING,
                ..ProcessStatus::default()
            },
            start_ns: now,
            last_ns: 0,
        };
        hb.publish();
        Ok(hb)
    }

    pub fn set_state(&mut self, s: u32) {
        if self.status.state != s {
            self.status.state = s;
            self.publish();
        }
    }

    /// Publishes if the heartbeat period has passed.
    pub fn tick(&mut self) {
        if monotonic_ns().saturating_sub(self.last_ns) >= qos::HEARTBEAT_MS * 1_000_000 {
            self.publish();
        }
    }

    pub fn publish(&mut self) {
        let now = monotonic_ns();
        let (cpu, rss) = process_usage();
        self.status.heartbeat_ns = now;
        self.status.uptime_ns = now - self.start_ns;
        self.status.cpu_ns = cpu;
        self.status.max_rss_kib = rss;
        self.last_ns = now;
        // Deliver the history to readers that joined since (`launcher status`).
        crate::bus::update_connections(&self.publisher);
        let _ = send(&self.publisher, self.status);
    }
}
