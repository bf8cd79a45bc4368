//! The channels a run is looked at through: topics, JSON schemas and JSON messages, declared
//! once so an MCAP file (`launcher diagnose --mcap`, `export --mcap`) and a live view carry the
//! same topics with the same fields, and Foxglove, Lichtblick or Python's `mcap` plot them
//! without setup.
//!
//! Every message is a JSON object (message encoding [`MESSAGE_ENCODING`]) described by a JSON
//! Schema (schema encoding [`SCHEMA_ENCODING`]). Its log time is the feed time of its sample
//! in nanoseconds ([`log_time_ns`]): a live run and its offline replay lie on one time axis.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use tms_detection::DetectorStep;
use tms_plant::Measurement;

/// MCAP / Foxglove message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// MCAP / Foxglove schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// The measured channels and the commands, one message per sample.
pub const SAMPLES_TOPIC: &str = "/tms/samples";
/// Alarm and estimate events, as the alarm log and `diagnose --json` write them.
pub const ALARMS_TOPIC: &str = "/tms/alarms";
/// Health events, as `launcher start` and `tail` print them (a live source only).
pub const HEALTH_TOPIC: &str = "/tms/health";
/// The four alarms' states (ISA-18.2) and the journal's last event (the live view only).
pub const ALARM_STATES_TOPIC: &str = "/tms/alarm_states";

/// The topic of observer `j` (0-based): `/tms/observer/1` .. `/tms/observer/4`.
pub fn observer_topic(j: usize) -> String {
    format!("/tms/observer/{}", j + 1)
}

/// One channel: its topic, and its schema's name and JSON Schema text.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelDef {
    pub topic: String,
    pub schema_name: &'static str,
    pub schema: String,
}

/// What a channel carries, to pick its definition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Channel {
    Samples,
    /// Observer 0..=3.
    Observer(usize),
    Alarms,
    Health,
    /// The live view's alarm list (not in an MCAP file of a run).
    AlarmStates,
}

impl Channel {
    /// What a live view publishes: every channel of a run, and the alarms' states.
    pub const LIVE: [Channel; 8] = [
        Channel::Samples,
        Channel::Observer(0),
        Channel::Observer(1),
        Channel::Observer(2),
        Channel::Observer(3),
        Channel::Alarms,
        Channel::Health,
        Channel::AlarmStates,
    ];

    /// Every channel of a run's MCAP file, in the order a writer registers them: the live
    /// channels but the alarm states.
    pub const ALL: &'static [Channel] = Channel::LIVE.split_at(7).0;

    pub fn def(self) -> ChannelDef {
        let (topic, schema_name, schema) = match self {
            Channel::Samples => (SAMPLES_TOPIC.to_string(), "tms.Sample", sample_schema()),
            Channel::Observer(j) => (observer_topic(j), "tms.Observer", observer_schema()),
            Channel::Alarms => (ALARMS_TOPIC.to_string(), "tms.Alarm", alarm_schema()),
            Channel::Health => (HEALTH_TOPIC.to_string(), "tms.Health", health_schema()),
            Channel::AlarmStates => (
                ALARM_STATES_TOPIC.to_string(),
                "tms.AlarmStates",
                alarm_states_schema(),
            ),
        };
        ChannelDef {
            topic,
            schema_name,
            schema: schema.to_string(),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ChannelError {
    /// MCAP log times are unsigned nanoseconds.
    #[error("sample time t = {t_s} s cannot be a log time (unsigned nanoseconds from 0)")]
    LogTime { t_s: f64 },
}

/// The log time of a message of the sample at feed time `t_s` [s]: `t_s` in nanoseconds.
pub fn log_time_ns(t_s: f64) -> Result<u64, ChannelError> {
    let ns = (t_s * 1e9).round();
    // u64::MAX as f64 rounds up to 2^64, which would saturate: keep strictly below it.
    if ns.is_finite() && ns >= 0.0 && ns < u64::MAX as f64 {
        Ok(ns as u64)
    } else {
        Err(ChannelError::LogTime { t_s })
    }
}

/// A `/tms/samples` message: the six measured channels and the two commands.
#[allow(non_snake_case)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleMessage {
    /// Feed time of the sample [s].
    pub t_s: f64,
    /// 0-based sample index in the stream.
    pub k: u64,
    pub T_fc_K: f64,
    pub T_h_out_K: f64,
    pub T_c_out_K: f64,
    pub w_pump_rad_s: f64,
    pub I_pump_A: f64,
    pub w_fan_rad_s: f64,
    /// Pump command, PWM fraction 0..1.
    pub u_pump: f64,
    /// Fan command, PWM fraction 0..1.
    pub u_fan: f64,
}

impl SampleMessage {
    /// The message of sample `k` (the stream's index, which may differ from `m.k`).
    pub fn new(k: u64, m: &Measurement) -> Self {
        Self {
            t_s: m.t_s,
            k,
            T_fc_K: m.y[0],
            T_h_out_K: m.y[1],
            T_c_out_K: m.y[2],
            w_pump_rad_s: m.y[3],
            I_pump_A: m.y[4],
            w_fan_rad_s: m.y[5],
            u_pump: m.u[0],
            u_fan: m.u[1],
        }
    }
}

/// A `/tms/observer/N` message: observer N's detection statistic against its threshold at
/// one sample, and its latest fault-size estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverMessage {
    pub t_s: f64,
    pub k: u64,
    /// The statistic the detector compares (the conditioned residual m_j; a CUSUM's score
    /// for a CUSUM rule; before the thresholds are known, the moving mean).
    pub statistic: f64,
    /// TH_j; null before the thresholds are known.
    pub threshold: Option<f64>,
    /// statistic / threshold (1 is the alarm line); null while the detector is not armed.
    pub ratio: Option<f64>,
    /// Whether the detector could vote at this sample.
    pub armed: bool,
    /// statistic > threshold, as the persistence rule saw it (false while not armed).
    pub above: bool,
    /// The observer's latest fault-size estimate, in its fault's unit; null when none.
    pub estimate: Option<f64>,
    /// Half-width of the estimate's band (about 3 standard deviations).
    pub estimate_band: Option<f64>,
}

impl ObserverMessage {
    /// Observer `j`'s message for a detector step; `thresholds` None before they are known,
    /// `estimate` (value, band) when the observer has one.
    pub fn new(
        j: usize,
        t_s: f64,
        step: &DetectorStep,
        thresholds: Option<&[f64; 4]>,
        estimate: Option<(f64, f64)>,
    ) -> Self {
        Self::of(
            t_s,
            step.k,
            step.m[j],
            thresholds.map_or(f64::NAN, |th| th[j]),
            step.armed,
            step.above[j],
            estimate.unwrap_or((f64::NAN, f64::NAN)),
        )
    }

    /// From plain values, as the live view's tap carries them: NaN is "unknown" for the
    /// threshold and the estimate.
    pub fn of(
        t_s: f64,
        k: u64,
        statistic: f64,
        threshold: f64,
        armed: bool,
        above: bool,
        (estimate, band): (f64, f64),
    ) -> Self {
        let finite = |v: f64| v.is_finite().then_some(v);
        let threshold = finite(threshold);
        let ratio = threshold
            .filter(|_| armed)
            .and_then(|th| finite(statistic / th));
        Self {
            t_s,
            k,
            statistic,
            threshold,
            ratio,
            armed,
            above,
            estimate: finite(estimate),
            estimate_band: finite(estimate).and(finite(band)),
        }
    }
}

/// The four `/tms/observer/N` messages of a frame of the aggregator's view tap
/// (`tms_bus_schema::tap`): what a live view and `record --mcap` write for it.
pub fn observer_messages(f: &tms_bus_schema::ObserverFrame) -> [ObserverMessage; 4] {
    std::array::from_fn(|j| {
        ObserverMessage::of(
            f.t_s,
            f.k,
            f.m[j],
            f.threshold[j],
            f.armed != 0,
            f.above & (1 << j) != 0,
            (f.magnitude[j], f.magnitude_band[j]),
        )
    })
}

/// A `/tms/alarm_states` message: each fault's alarm state after the last decided sample
/// or journaled event, and that event's line when it is one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmStatesMessage {
    pub t_s: f64,
    pub k: u64,
    pub pump_clog: String,
    pub pump_degradation: String,
    pub fan_degradation: String,
    pub coolant_leak: String,
    /// How many alarms are active and announced (unacknowledged or acknowledged) now.
    pub active: u32,
    /// The journal's line for the event that changed them (`launcher tail`'s), or null
    /// for a periodic update.
    pub event: Option<String>,
}

impl AlarmStatesMessage {
    /// From the state codes of faults 1..4 (`tms_alarms::AlarmState::code`); an unknown
    /// code reads "unknown".
    pub fn new(t_s: f64, k: u64, codes: [u32; 4], event: Option<String>) -> Self {
        let states = codes.map(tms_alarms::AlarmState::from_code);
        let name = |i: usize| states[i].map_or("unknown", |s| s.name()).to_string();
        let active = states
            .iter()
            .flatten()
            .filter(|s| {
                matches!(
                    s,
                    tms_alarms::AlarmState::Unacknowledged | tms_alarms::AlarmState::Acknowledged
                )
            })
            .count() as u32;
        Self {
            t_s,
            k,
            pump_clog: name(0),
            pump_degradation: name(1),
            fan_degradation: name(2),
            coolant_leak: name(3),
            active,
            event,
        }
    }
}

/// The JSON text of a message. JSON has no NaN or infinity: serde_json writes them as null,
/// which the schemas allow only where a value may be unknown.
pub fn to_json(message: &impl Serialize) -> Vec<u8> {
    // Serialising these plain structs cannot fail (string keys, no custom serialisers).
    serde_json::to_vec(message).unwrap_or_default()
}

fn number(description: &str) -> Value {
    json!({ "type": "number", "description": description })
}

fn object(title: &str, description: &str, properties: Value, required: &[&str]) -> Value {
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

fn sample_schema() -> Value {
    object(
        "tms.Sample",
        "One sample of the TMS feed: the six measured channels and the two commands.",
        json!({
            "t_s": number("feed time of the sample [s]"),
            "k": { "type": "integer", "description": "0-based sample index" },
            "T_fc_K": number("fuel-cell stack temperature [K]"),
            "T_h_out_K": number("hot-side outlet temperature [K]"),
            "T_c_out_K": number("cold-side outlet temperature [K]"),
            "w_pump_rad_s": number("pump speed [rad/s]"),
            "I_pump_A": number("pump motor current [A]"),
            "w_fan_rad_s": number("fan speed [rad/s]"),
            "u_pump": number("pump command, PWM fraction 0..1"),
            "u_fan": number("fan command, PWM fraction 0..1"),
        }),
        &[
            "t_s",
            "k",
            "T_fc_K",
            "T_h_out_K",
            "T_c_out_K",
            "w_pump_rad_s",
            "I_pump_A",
            "w_fan_rad_s",
            "u_pump",
            "u_fan",
        ],
    )
}

fn observer_schema() -> Value {
    let maybe = |d: &str| json!({ "type": ["number", "null"], "description": d });
    object(
        "tms.Observer",
        "One observer's detection statistic against its threshold at one sample.",
        json!({
            "t_s": number("feed time of the sample [s]"),
            "k": { "type": "integer", "description": "0-based sample index" },
            "statistic": maybe("the statistic the detector compares (m_j, or a CUSUM score); null when the observer did not vote"),
            "threshold": maybe("TH_j; null before the thresholds are known"),
            "ratio": maybe("statistic / threshold, 1 = alarm line; null while not armed"),
            "armed": { "type": "boolean", "description": "the detector could vote" },
            "above": { "type": "boolean", "description": "statistic > threshold" },
            "estimate": maybe("latest fault-size estimate, in the fault's unit"),
            "estimate_band": maybe("half-width of the estimate's band (about 3 sigma)"),
        }),
        &[
            "t_s",
            "k",
            "statistic",
            "threshold",
            "ratio",
            "armed",
            "above",
        ],
    )
}

fn alarm_schema() -> Value {
    let observers = |d: &str| {
        json!({ "type": "array", "items": { "type": "integer", "minimum": 1, "maximum": 4 },
                "description": d })
    };
    let four = |items: Value, d: &str| json!({ "type": "array", "items": items, "minItems": 4, "maxItems": 4, "description": d });
    object(
        "tms.Alarm",
        "An alarm event (raise, clear, estimate), as the alarm log and diagnose --json write it.",
        json!({
            "event": { "type": "string", "enum": ["raise", "clear", "estimate"] },
            "k": { "type": "integer", "description": "0-based sample index" },
            "t": number("feed time of the sample [s]"),
            "fault": { "type": ["integer", "null"], "description": "the isolated fault 1..4" },
            "faults": observers("the faults present (1..4)"),
            "diagnosis": { "type": "string", "description": "fault names joined by +, or none" },
            "observers": observers("observers detecting after this event"),
            "raised": observers("observers that raised at this event"),
            "cleared": observers("observers that cleared at this event"),
            "m": four(json!({ "type": ["number", "null"] }), "m_j of observers 1..4"),
            "threshold": four(json!({ "type": ["number", "null"] }), "TH_j of observers 1..4"),
            "magnitude": four(json!({ "type": ["number", "null"] }),
                "estimated fault sizes (estimate events)"),
            "magnitude_band": four(json!({ "type": ["number", "null"] }),
                "half-widths of their bands"),
            "isolation": { "type": "string", "enum": ["complete", "degraded"] },
            "live": observers("the observers that voted"),
        }),
        &[
            "event",
            "k",
            "t",
            "fault",
            "faults",
            "diagnosis",
            "observers",
            "raised",
            "cleared",
            "m",
            "threshold",
            "magnitude",
            "magnitude_band",
            "isolation",
            "live",
        ],
    )
}

fn alarm_states_schema() -> Value {
    let names: Vec<&str> = tms_alarms::AlarmState::ALL
        .iter()
        .map(|s| s.name())
        .chain(["unknown"])
        .collect();
    let state = |d: &str| json!({ "type": "string", "enum": names, "description": d });
    object(
        "tms.AlarmStates",
        "The four alarms' ISA-18.2 states, and the journal line of the event that changed them.",
        json!({
            "t_s": number("feed time of the last sample decided [s]"),
            "k": { "type": "integer", "description": "last sample decided" },
            "pump_clog": state("alarm of fault 1"),
            "pump_degradation": state("alarm of fault 2"),
            "fan_degradation": state("alarm of fault 3"),
            "coolant_leak": state("alarm of fault 4"),
            "active": { "type": "integer", "description": "alarms active now" },
            "event": { "type": ["string", "null"], "description": "the journal line, or null" },
        }),
        &[
            "t_s",
            "k",
            "pump_clog",
            "pump_degradation",
            "fan_degradation",
            "coolant_leak",
            "active",
            "event",
        ],
    )
}

fn health_schema() -> Value {
    let text = |d: &str| json!({ "type": "string", "description": d });
    object(
        "tms.Health",
        "A health event of a live pipeline, as launcher start and tail print it.",
        json!({
            "event": { "type": "string", "enum": ["health"] },
            "process": text("source, worker-1..4, aggregator, ..."),
            "level": { "type": "string", "enum": ["OK", "WARN", "ERROR", "STALE"] },
            "reason": text("why"),
            "reporter": text("aggregator or launcher"),
            "silent_ms": number("how long it had been silent [ms]"),
            "seq": { "type": "integer", "description": "last sample decided" },
            "restarts": { "type": "integer" },
            "live": { "type": "array", "items": { "type": "integer" } },
            "pid": { "type": "integer" },
            "exit": text("code N or signal N"),
            "t_mono_s": number("CLOCK_MONOTONIC of the decision [s]"),
        }),
        &[
            "event",
            "process",
            "level",
            "reason",
            "reporter",
            "silent_ms",
            "seq",
            "restarts",
            "live",
            "pid",
            "t_mono_s",
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::HealthRecord;
    use tms_detection::{AlarmEvent, AlarmRecord, EventKind, ObserverSet};

    /// Whether `v` is of JSON Schema type `ty` ("number" takes integers too).
    fn of_type(v: &Value, ty: &str) -> bool {
        match ty {
            "number" => v.is_number(),
            "integer" => v.is_u64() || v.is_i64(),
            "boolean" => v.is_boolean(),
            "string" => v.is_string(),
            "array" => v.is_array(),
            "object" => v.is_object(),
            "null" => v.is_null(),
            _ => false,
        }
    }

    /// The subset of JSON Schema these schemas use: type, properties, required, items,
    /// min/maxItems, enum. Returns what does not conform.
    fn violations(schema: &Value, v: &Value, at: &str) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(ty) = schema.get("type") {
            let types: Vec<&str> = match ty {
                Value::String(s) => vec![s.as_str()],
                Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
                _ => vec![],
            };
            if !types.iter().any(|t| of_type(v, t)) {
                out.push(format!("{at}: {v} is not {types:?}"));
            }
        }
        if let Some(e) = schema.get("enum").and_then(Value::as_array) {
            if !e.contains(v) {
                out.push(format!("{at}: {v} not in {e:?}"));
            }
        }
        if let (Some(props), Some(obj)) = (schema.get("properties"), v.as_object()) {
            for (key, value) in obj {
                match props.get(key) {
                    Some(s) => out.extend(violations(s, value, &format!("{at}.{key}"))),
                    None => out.push(format!("{at}.{key}: not in the schema")),
                }
            }
            for r in schema["required"].as_array().into_iter().flatten() {
                if !obj.contains_key(r.as_str().unwrap_or_default()) {
                    out.push(format!("{at}: required {r} missing"));
                }
            }
        }
        if let (Some(items), Some(arr)) = (schema.get("items"), v.as_array()) {
            let n = arr.len() as u64;
            if schema
                .get("minItems")
                .and_then(Value::as_u64)
                .is_some_and(|m| n < m)
                || schema
                    .get("maxItems")
                    .and_then(Value::as_u64)
                    .is_some_and(|m| n > m)
            {
                out.push(format!("{at}: {n} items"));
            }
            for (i, x) in arr.iter().enumerate() {
                out.extend(violations(items, x, &format!("{at}[{i}]")));
            }
        }
        out
    }

    fn check(channel: Channel, message: &impl Serialize) {
        let def = channel.def();
        let schema: Value = serde_json::from_str(&def.schema).unwrap();
        let v: Value = serde_json::from_slice(&to_json(message)).unwrap();
        let bad = violations(&schema, &v, &def.topic);
        assert!(bad.is_empty(), "{bad:?}");
    }

    fn measurement() -> Measurement {
        Measurement {
            k: 3,
            t_s: 0.006,
            y: tms_plant::Vector6::new(350.0, 340.0, 330.0, 300.0, 2.5, 200.0),
            u: tms_plant::Vector2::new(0.6, 0.4),
        }
    }

    fn step(armed: bool) -> DetectorStep {
        DetectorStep {
            k: 3,
            m: [0.1, 0.2, f64::NAN, 0.4],
            armed,
            above: [false, false, false, true],
            raised: [false; 4],
            event: None,
            gap: Default::default(),
        }
    }

    #[test]
    fn topics_are_distinct_and_schemas_are_json_objects() {
        let defs: Vec<_> = Channel::LIVE.iter().map(|c| c.def()).collect();
        let mut topics: Vec<_> = defs.iter().map(|d| d.topic.as_str()).collect();
        topics.sort_unstable();
        topics.dedup();
        assert_eq!(topics.len(), 8);
        assert!(Channel::ALL.iter().all(|c| Channel::LIVE.contains(c)));
        assert!(topics.contains(&"/tms/observer/4"));
        for d in &defs {
            let s: Value = serde_json::from_str(&d.schema).unwrap();
            assert_eq!(s["type"], "object", "{}", d.topic);
            assert_eq!(s["title"], d.schema_name);
        }
    }

    #[test]
    fn every_message_conforms_to_its_schema() {
        check(Channel::Samples, &SampleMessage::new(3, &measurement()));
        let th = [1.0, 2.0, 3.0, 0.2];
        for (armed, thresholds) in [(false, None), (true, Some(&th))] {
            for j in 0..4 {
                let m = ObserverMessage::new(j, 0.006, &step(armed), thresholds, Some((0.5, 0.1)));
                check(Channel::Observer(j), &m);
            }
        }
        let e = AlarmEvent {
            kind: EventKind::Estimate,
            k: 3,
            observers: ObserverSet::EMPTY.with(3),
            fault: tms_plant::Fault::from_number(4),
            m: [0.1, 0.2, 0.3, 0.4],
            threshold: th,
            live: ObserverSet::ALL,
            changed: ObserverSet::EMPTY,
            magnitude: [None, None, None, Some(0.5)],
            magnitude_band: [None, None, None, Some(0.07)],
        };
        check(Channel::Alarms, &AlarmRecord::new(&e, 0.006));
        let states = AlarmStatesMessage::new(0.5, 250, [1, 2, 3, 99], Some("RAISE".into()));
        assert_eq!(states.pump_clog, "normal");
        assert_eq!(states.coolant_leak, "unknown");
        check(Channel::AlarmStates, &states);
        check(
            Channel::AlarmStates,
            &AlarmStatesMessage::new(0.5, 250, [1; 4], None),
        );
        check(
            Channel::Health,
            &HealthRecord {
                event: "health".into(),
                process: "worker-2".into(),
                level: "STALE".into(),
                reason: "silent".into(),
                reporter: "aggregator".into(),
                silent_ms: 120.0,
                seq: 9,
                restarts: 1,
                live: vec![1, 3, 4],
                pid: 42,
                exit: Some("signal 9".into()),
                t_mono_s: 1.5,
            },
        );
    }

    #[test]
    fn observer_ratio_is_known_only_when_armed_with_a_finite_statistic() {
        let th = [1.0, 2.0, 3.0, 0.2];
        let before = ObserverMessage::new(3, 0.0, &step(false), None, None);
        assert_eq!((before.threshold, before.ratio), (None, None));
        let armed = ObserverMessage::new(3, 0.0, &step(true), Some(&th), None);
        assert_eq!(armed.threshold, Some(0.2));
        assert!((armed.ratio.unwrap() - 2.0).abs() < 1e-12);
        assert!(armed.above);
        // A NaN statistic (an observer not voting) gives no ratio, and JSON null, not NaN.
        let nan = ObserverMessage::new(2, 0.0, &step(true), Some(&th), Some((f64::NAN, 1.0)));
        assert_eq!((nan.ratio, nan.estimate), (None, None));
        let v: Value = serde_json::from_slice(&to_json(&nan)).unwrap();
        assert!(v["statistic"].is_null());
    }

    #[test]
    fn log_time_is_the_feed_time_in_nanoseconds() {
        assert_eq!(log_time_ns(4.55), Ok(4_550_000_000));
        assert_eq!(log_time_ns(0.0), Ok(0));
        assert_eq!(log_time_ns(1.7e9), Ok(1_700_000_000_000_000_000));
        assert!(log_time_ns(-0.002).is_err());
        assert!(log_time_ns(f64::NAN).is_err());
        assert!(log_time_ns(1e11).is_err());
    }
}
