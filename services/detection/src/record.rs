//! The alarm event as users read it (JSON lines of `diagnose --json`, the alarm log,
//! `tail --json`): one schema for offline and live.

use crate::{AlarmEvent, EventKind};
use serde::{Deserialize, Serialize};
use tms_plant::Fault;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmRecord {
    /// "raise" or "clear".
    pub event: String,
    /// 0-based sample index in the stream.
    pub k: u64,
    /// Sample time [s], as the feed stamped it.
    pub t: f64,
    /// Isolated fault 1..4; null when none or several observers detect.
    pub fault: Option<usize>,
    /// Name of the isolated fault, or "not-isolated" / "none".
    pub diagnosis: String,
    /// The observers (1..4) detecting after this event.
    pub observers: Vec<usize>,
    /// Conditioned residual m_j of observers 1..4 at k.
    pub m: [f64; 4],
    /// Threshold TH_j of observers 1..4.
    pub threshold: [f64; 4],
    /// "complete" when all four observers voted; "degraded" when some were stale, dead
    /// or refilling their window after a restart (see `live`).
    pub isolation: String,
    /// The observers (1..4) that voted at k.
    pub live: Vec<usize>,
}

impl AlarmRecord {
    pub fn new(e: &AlarmEvent, t: f64) -> Self {
        let diagnosis = match (e.kind, e.fault) {
            (EventKind::Clear, _) => "none".to_string(),
            (_, Some(f)) => f.name().to_string(),
            (_, None) => "not-isolated".to_string(),
        };
        Self {
            event: e.kind.name().to_string(),
            k: e.k,
            t,
            fault: e.fault.map(Fault::number),
            diagnosis,
            observers: e.observers.numbers().collect(),
            m: e.m,
            threshold: e.threshold,
            isolation: if e.degraded() { "degraded" } else { "complete" }.to_string(),
            live: e.live.numbers().collect(),
        }
    }

    /// One line for a terminal.
    pub fn human(&self) -> String {
        let what = match (self.event.as_str(), self.fault) {
            ("clear", _) => "CLEAR  all observers below threshold".to_string(),
            (_, Some(f)) => format!("RAISE  {} isolated (observer {f})", self.diagnosis),
            _ => format!(
                "RAISE  not isolated: observers {}",
                self.observers
                    .iter()
                    .map(|o| o.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            ),
        };
        let ratios: Vec<String> = self
            .m
            .iter()
            .zip(self.threshold.iter())
            .map(|(m, t)| format!("{:.2}", m / t))
            .collect();
        let degraded = if self.isolation == "degraded" {
            format!(
                "  DEGRADED (live observers {})",
                self.live
                    .iter()
                    .map(|o| o.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            )
        } else {
            String::new()
        };
        format!(
            "k={:<6} t={:>8.3} s  {what}  m/TH=[{}]{degraded}",
            self.k,
            self.t,
            ratios.join(", ")
        )
    }
}
