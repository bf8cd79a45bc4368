//! The alarm event as users read it (JSON lines of `diagnose --json`, the alarm log,
//! `tail --json`): one schema for offline and live.

use crate::{AlarmEvent, ObserverSet};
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
    /// The isolated fault 1..4 when exactly one is present; null otherwise.
    pub fault: Option<usize>,
    /// The faults present (1..4), one per detecting observer: several at once are each
    /// named.
    pub faults: Vec<usize>,
    /// Their names joined by "+" (e.g. "pump-degradation+coolant-leak"), or "none".
    pub diagnosis: String,
    /// The observers (1..4) detecting after this event.
    pub observers: Vec<usize>,
    /// Observers that raised at this event (a new fault) ...
    pub raised: Vec<usize>,
    /// ... and observers that cleared.
    pub cleared: Vec<usize>,
    /// Conditioned residual m_j of observers 1..4 at k.
    pub m: [f64; 4],
    /// Threshold TH_j of observers 1..4.
    pub threshold: [f64; 4],
    /// Estimated size of each fault (null where none), in the fault's own unit
    /// (alpha_clog, delta_pump, delta_fan, l_leak): set on "estimate" events, a window
    /// after the raise.
    pub magnitude: [Option<f64>; 4],
    /// Half-width of each estimate's band (about 3 standard deviations).
    pub magnitude_band: [Option<f64>; 4],
    /// "complete" when all four observers voted; "degraded" when some were stale, dead
    /// or refilling their window after a restart (see `live`).
    pub isolation: String,
    /// The observers (1..4) that voted at k.
    pub live: Vec<usize>,
}

impl AlarmRecord {
    pub fn new(e: &AlarmEvent, t: f64) -> Self {
        let diagnosis = if e.observers.is_empty() {
            "none".to_string()
        } else {
            e.faults().map(Fault::name).collect::<Vec<_>>().join("+")
        };
        Self {
            event: e.kind.name().to_string(),
            k: e.k,
            t,
            fault: e.fault.map(Fault::number),
            faults: e.faults().map(Fault::number).collect(),
            diagnosis,
            observers: e.observers.numbers().collect(),
            raised: ObserverSet::from_bits(e.changed.bits() & e.observers.bits())
                .numbers()
                .collect(),
            cleared: ObserverSet::from_bits(e.changed.bits() & !e.observers.bits())
                .numbers()
                .collect(),
            m: e.m,
            threshold: e.threshold,
            magnitude: e.magnitude,
            magnitude_band: e.magnitude_band,
            isolation: if e.degraded() { "degraded" } else { "complete" }.to_string(),
            live: e.live.numbers().collect(),
        }
    }

    /// One line for a terminal.
    pub fn human(&self) -> String {
        let list = |v: &[usize]| {
            v.iter()
                .map(|o| o.to_string())
                .collect::<Vec<_>>()
                .join(",")
        };
        let what = match (self.event.as_str(), self.faults.len()) {
            ("clear", _) => "CLEAR  all observers below threshold".to_string(),
            ("estimate", _) => {
                let sizes: Vec<String> = (0..4)
                    .filter_map(|j| {
                        let f = Fault::from_number(j + 1)?;
                        let v = self.magnitude[j]?;
                        let b = self.magnitude_band[j].unwrap_or(f64::NAN);
                        Some(format!("{} {} = {v:.4} +- {b:.4}", f.name(), f.symbol()))
                    })
                    .collect();
                format!("ESTIMATE {}", sizes.join(", "))
            }
            (_, 1) => format!(
                "RAISE  {} isolated (observer {})",
                self.diagnosis, self.faults[0]
            ),
            _ => {
                let mut w = format!(
                    "RAISE  {} faults isolated: {} (observers {})",
                    self.faults.len(),
                    self.diagnosis.replace('+', " + "),
                    list(&self.observers)
                );
                if !self.raised.is_empty() {
                    w += &format!(", new: {}", list(&self.raised));
                }
                if !self.cleared.is_empty() {
                    w += &format!(", cleared: {}", list(&self.cleared));
                }
                w
            }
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
