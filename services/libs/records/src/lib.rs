//! The pipeline's events as a user reads them, and their bus messages.
//!
//! The aggregator publishes [`AlarmMsg`] and [`HealthMsg`]; the launcher, `tail` and the
//! bridge turn them back into the records `diagnose` prints. One conversion each way, in a
//! library, so no reader depends on the aggregator process. [`operator`]: the operator
//! actions a desk sends over the fleet link, and what the rig records of them.

pub mod operator;

pub mod channels;
pub mod journal;

use serde::{Deserialize, Serialize};
use tms_bus_schema::{alarm_kind, health_reason, level, role, AlarmMsg, HealthMsg};
use tms_detection::{AlarmEvent, AlarmRecord, EventKind, ObserverSet};
use tms_plant::Fault;

/// The alarm event as a user reads it, from its bus message.
pub fn alarm_record(m: &AlarmMsg) -> AlarmRecord {
    let kind = match m.kind {
        alarm_kind::CLEAR => EventKind::Clear,
        alarm_kind::ESTIMATE => EventKind::Estimate,
        _ => EventKind::Raise,
    };
    let observers = ObserverSet::from_bits(m.observers as u8);
    AlarmRecord::new(
        &AlarmEvent {
            kind,
            k: m.k,
            observers,
            fault: Fault::from_number(m.fault as usize),
            m: m.m,
            threshold: m.threshold,
            live: ObserverSet::from_bits(m.live as u8),
            changed: ObserverSet::from_bits(m.changed as u8),
            magnitude: m.magnitude.map(|v| v.is_finite().then_some(v)),
            magnitude_band: m.magnitude_band.map(|v| v.is_finite().then_some(v)),
        },
        m.t_s,
    )
}

/// A health event as a user reads it (`launcher start` and `tail` print these as JSON
/// lines beside the alarm events).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HealthRecord {
    /// Always "health".
    pub event: String,
    /// The process: source, worker-1..4, aggregator.
    pub process: String,
    /// OK, WARN, ERROR or STALE.
    pub level: String,
    pub reason: String,
    /// Who noticed: "aggregator" (streams, heartbeats) or "launcher" (exits, restarts).
    pub reporter: String,
    /// How long it had been silent when reported STALE [ms].
    pub silent_ms: f64,
    /// The last sample decided when this was published.
    pub seq: u64,
    pub restarts: u32,
    /// Observers voting after this change (aggregator reports only).
    pub live: Vec<usize>,
    pub pid: u32,
    /// "code N" or "signal N" for an exit.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exit: Option<String>,
    /// CLOCK_MONOTONIC of the decision [s] (to time detection against a kill).
    pub t_mono_s: f64,
}

/// The process name of a health message's subject.
pub fn process_name(role: u32, index: u32) -> String {
    if role == role::WORKER {
        format!("worker-{index}")
    } else {
        role::name(role).to_string()
    }
}

pub fn health_record(h: &HealthMsg) -> HealthRecord {
    HealthRecord {
        event: "health".into(),
        process: process_name(h.role, h.index),
        level: level::name(h.level).into(),
        reason: health_reason::name(h.reason).into(),
        reporter: role::name(h.reporter).into(),
        silent_ms: h.silent_ns as f64 * 1e-6,
        seq: h.seq,
        restarts: h.restarts,
        live: ObserverSet::from_bits(h.live as u8).numbers().collect(),
        pid: h.pid,
        exit: match (h.reason, h.exit_signal, h.exit_code) {
            (health_reason::EXITED | health_reason::RESTART_LIMIT, 0, c) => {
                Some(format!("code {c}"))
            }
            (health_reason::EXITED | health_reason::RESTART_LIMIT, sig, _) => {
                Some(format!("signal {sig}"))
            }
            _ => None,
        },
        t_mono_s: h.t_mono_ns as f64 * 1e-9,
    }
}

impl HealthRecord {
    /// One line for a terminal.
    pub fn human(&self) -> String {
        let mut s = format!(
            "HEALTH {:<5} {:<10} {}",
            self.level, self.process, self.reason
        );
        if self.silent_ms > 0.0 {
            s += &format!(" (silent {:.0} ms)", self.silent_ms);
        }
        if let Some(e) = &self.exit {
            s += &format!(" ({e})");
        }
        if self.restarts > 0 {
            s += &format!(", restarts {}", self.restarts);
        }
        if self.reporter == "aggregator" {
            let live: Vec<String> = self.live.iter().map(|o| o.to_string()).collect();
            s += &format!(", live observers [{}] at k={}", live.join(","), self.seq);
        }
        s
    }
}

/// The bus message of an alarm event: `t_s` the feed time of its sample, `t_pub_ns` the
/// monotonic time it is published at.
pub fn alarm_msg(e: &AlarmEvent, t_s: f64, event_seq: u64, t_pub_ns: u64) -> AlarmMsg {
    AlarmMsg {
        event_seq,
        k: e.k,
        t_s,
        kind: match e.kind {
            EventKind::Raise => alarm_kind::RAISE,
            EventKind::Clear => alarm_kind::CLEAR,
            EventKind::Estimate => alarm_kind::ESTIMATE,
        },
        fault: e.fault.map_or(0, |f| f.number() as u32),
        observers: e.observers.bits() as u32,
        live: e.live.bits() as u32,
        changed: e.changed.bits() as u32,
        magnitude: e.magnitude.map(|v| v.unwrap_or(f64::NAN)),
        magnitude_band: e.magnitude_band.map(|v| v.unwrap_or(f64::NAN)),
        m: e.m,
        threshold: e.threshold,
        t_pub_ns,
        ..AlarmMsg::default()
    }
}
