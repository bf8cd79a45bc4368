//! The event journal's line: what the aggregator appends (and syncs) before it
//! publishes, what `start --json` and `tail --json` print, what the bridge forwards and
//! what `launcher alarms` reads back. Made from the published [`AlarmMsg`] by [`entry`],
//! so the journal and the bus cannot disagree.
//!
//! Every line carries `time` (UTC, RFC 3339, nanoseconds), `t_mono_ns`, `run`,
//! `pipeline`, `event_seq` (per pipeline, over its runs), `event`, `k` and `t` (the
//! sample and its feed time), `alarm_state` (each fault's alarm after the event) and
//! `announced`; then the event's own fields: those of `diagnose --json` for detection
//! events, of the health record for health, and the operator's or the lifecycle's.

use crate::{alarm_record, health_record, HealthRecord};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use tms_alarms::{rfc3339_ns, AlarmState, Refusal, RunId};
use tms_bus_schema::{alarm_kind, field_text, AlarmMsg};
use tms_detection::AlarmRecord;
use tms_plant::Fault;

/// An operator's action as journaled: who, what, and what became of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorRecord {
    pub fault: usize,
    pub diagnosis: String,
    /// The user name the requester ran as, and its uid.
    pub user: String,
    pub uid: u32,
    pub comment: String,
    /// Shelve: its duration [s], null for one-shot (until the alarm clears).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shelve_s: Option<f64>,
    /// "done" or "refused".
    pub outcome: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refusal: Option<String>,
    /// The alarm's state before and after (the same when refused).
    pub from: AlarmState,
    pub to: AlarmState,
    pub request: u64,
}

/// The lifecycle's own events: a shelve that ended by itself, chattering, a flood.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoticeRecord {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diagnosis: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub from: Option<AlarmState>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub to: Option<AlarmState>,
    /// Chattering: raises; flood: alarms announced; within `window_s`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub count: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub window_s: Option<f64>,
}

/// What an event is, beyond the fields every line has. (A few lines a second at most:
/// the size of the largest variant does not matter.)
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)]
pub enum Body {
    Alarm(AlarmRecord),
    Health(HealthRecord),
    Operator(OperatorRecord),
    Notice(NoticeRecord),
}

/// One journal line.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    /// UTC when journaled, RFC 3339 with nanoseconds.
    pub time: String,
    /// CLOCK_MONOTONIC when published [ns].
    pub t_mono_ns: u64,
    pub run: RunId,
    pub pipeline: String,
    pub event_seq: u64,
    pub event: String,
    pub k: u64,
    /// Feed time of sample k [s].
    pub t: f64,
    /// The state of the alarm of faults 1..4 after this event.
    pub alarm_state: [AlarmState; 4],
    /// False if its alarm was shelved or out of service: journaled, not announced.
    pub announced: bool,
    pub body: Body,
}

/// The fields every line has, read first to know how to read the rest.
#[derive(Deserialize)]
struct Header {
    time: String,
    t_mono_ns: u64,
    run: RunId,
    pipeline: String,
    event_seq: u64,
    event: String,
    k: u64,
    t: f64,
    alarm_state: [AlarmState; 4],
    announced: bool,
}

/// The journal's event names of the kinds of [`alarm_kind`].
pub fn event_name(kind: u32) -> Option<&'static str> {
    Some(match kind {
        alarm_kind::RAISE => "raise",
        alarm_kind::CLEAR => "clear",
        alarm_kind::ESTIMATE => "estimate",
        alarm_kind::HEALTH => "health",
        alarm_kind::ACK => "ack",
        alarm_kind::SHELVE => "shelve",
        alarm_kind::UNSHELVE => "unshelve",
        alarm_kind::OUT_OF_SERVICE => "out-of-service",
        alarm_kind::IN_SERVICE => "in-service",
        alarm_kind::SHELVE_EXPIRED => "shelve-expired",
        alarm_kind::ONE_SHOT_CLEARED => "one-shot-cleared",
        alarm_kind::CHATTERING => "chattering",
        alarm_kind::CHATTERING_ENDED => "chattering-ended",
        alarm_kind::FLOOD => "flood",
        alarm_kind::FLOOD_ENDED => "flood-ended",
        _ => return None,
    })
}

fn fault_name(f: usize) -> String {
    Fault::from_number(f).map_or_else(|| format!("fault {f}"), |f| f.name().to_string())
}

fn state(code: u32) -> AlarmState {
    AlarmState::from_code(code).unwrap_or_default()
}

/// The journal line of a published event of pipeline `pipeline`; None for the end of
/// the stream (not an event) and for kinds this build does not know.
pub fn entry(m: &AlarmMsg, pipeline: &str) -> Option<Entry> {
    let event = event_name(m.kind)?;
    let fault = m.fault as usize;
    let body = match m.kind {
        alarm_kind::RAISE | alarm_kind::CLEAR | alarm_kind::ESTIMATE => {
            Body::Alarm(alarm_record(m))
        }
        alarm_kind::HEALTH => Body::Health(health_record(&m.health)),
        alarm_kind::ACK..=alarm_kind::IN_SERVICE => {
            let refusal = Refusal::from_code(m.refusal);
            Body::Operator(OperatorRecord {
                fault,
                diagnosis: fault_name(fault),
                user: field_text(&m.user),
                uid: m.uid,
                comment: field_text(&m.comment),
                shelve_s: (m.kind == alarm_kind::SHELVE && m.duration_s.is_finite())
                    .then_some(m.duration_s),
                outcome: if refusal.is_some() { "refused" } else { "done" }.into(),
                refusal: refusal.map(|r| r.to_string()),
                from: state(m.from_state),
                to: state(
                    m.alarm_state
                        .get(fault.wrapping_sub(1))
                        .copied()
                        .unwrap_or(0),
                ),
                request: m.request,
            })
        }
        _ => {
            let about_fault = fault != 0;
            let changes = matches!(
                m.kind,
                alarm_kind::SHELVE_EXPIRED | alarm_kind::ONE_SHOT_CLEARED
            );
            let counted = !changes;
            Body::Notice(NoticeRecord {
                fault: about_fault.then_some(fault),
                diagnosis: about_fault.then(|| fault_name(fault)),
                from: changes.then(|| state(m.from_state)),
                to: changes.then(|| state(m.alarm_state[(fault.max(1) - 1).min(3)])),
                count: counted.then_some(m.count),
                window_s: counted.then_some(m.duration_s),
            })
        }
    };
    Some(Entry {
        time: rfc3339_ns(i128::from(m.t_wall_ns)).unwrap_or_default(),
        t_mono_ns: m.t_pub_ns,
        run: RunId(m.run),
        pipeline: pipeline.to_string(),
        event_seq: m.event_seq,
        event: event.to_string(),
        k: m.k,
        t: m.t_s,
        alarm_state: m.alarm_state.map(state),
        announced: m.announced != 0,
        body,
    })
}

impl Entry {
    /// The line as JSON: the common fields, then the event's own.
    pub fn to_value(&self) -> Value {
        let body = match &self.body {
            Body::Alarm(r) => serde_json::to_value(r),
            Body::Health(r) => serde_json::to_value(r),
            Body::Operator(r) => serde_json::to_value(r),
            Body::Notice(r) => serde_json::to_value(r),
        };
        let mut o = Map::new();
        o.insert("time".into(), Value::from(self.time.clone()));
        o.insert("t_mono_ns".into(), Value::from(self.t_mono_ns));
        o.insert("run".into(), Value::from(self.run.to_string()));
        o.insert("pipeline".into(), Value::from(self.pipeline.clone()));
        o.insert("event_seq".into(), Value::from(self.event_seq));
        o.insert("event".into(), Value::from(self.event.clone()));
        o.insert("k".into(), Value::from(self.k));
        o.insert("t".into(), Value::from(self.t));
        o.insert(
            "alarm_state".into(),
            Value::from(self.alarm_state.map(|s| s.name()).to_vec()),
        );
        o.insert("announced".into(), Value::from(self.announced));
        if let Ok(Value::Object(b)) = body {
            for (k, v) in b {
                o.entry(k).or_insert(v);
            }
        }
        Value::Object(o)
    }

    /// One JSON line (no newline).
    pub fn to_line(&self) -> String {
        self.to_value().to_string()
    }

    /// A line read back (a journal line, a `tail --json` line, a bridge's message).
    pub fn from_value(v: Value) -> Result<Entry, serde_json::Error> {
        let h: Header = serde_json::from_value(v.clone())?;
        let body = match h.event.as_str() {
            "raise" | "clear" | "estimate" => Body::Alarm(serde_json::from_value(v)?),
            "health" => Body::Health(serde_json::from_value(v)?),
            "ack" | "shelve" | "unshelve" | "out-of-service" | "in-service" => {
                Body::Operator(serde_json::from_value(v)?)
            }
            _ => Body::Notice(serde_json::from_value(v)?),
        };
        Ok(Entry {
            time: h.time,
            t_mono_ns: h.t_mono_ns,
            run: h.run,
            pipeline: h.pipeline,
            event_seq: h.event_seq,
            event: h.event,
            k: h.k,
            t: h.t,
            alarm_state: h.alarm_state,
            announced: h.announced,
            body,
        })
    }

    /// The faults this event is about (none for health and floods).
    pub fn faults(&self) -> Vec<usize> {
        match &self.body {
            Body::Alarm(r) => r.faults.clone(),
            Body::Operator(r) => vec![r.fault],
            Body::Notice(r) => r.fault.into_iter().collect(),
            Body::Health(_) => Vec::new(),
        }
    }

    /// UTC [ns since 1970], from `time`.
    pub fn wall_ns(&self) -> Option<i128> {
        tms_alarms::parse_rfc3339(&self.time).ok()
    }

    /// One line for a terminal.
    pub fn human(&self) -> String {
        let at = format!("k={:<6} t={:>8.3} s  ", self.k, self.t);
        match &self.body {
            Body::Alarm(r) if self.announced => r.human(),
            Body::Alarm(r) => {
                let why = self
                    .faults()
                    .first()
                    .map_or("shelved", |f| self.alarm_state[(f - 1).min(3)].name());
                format!("{}  [{why}: not announced]", r.human())
            }
            Body::Health(r) => r.human(),
            Body::Operator(r) => {
                let who = format!("by {} (uid {})", r.user, r.uid);
                let what = match (self.event.as_str(), r.shelve_s) {
                    ("shelve", Some(s)) => format!("SHELVE for {s} s"),
                    ("shelve", None) => "SHELVE one-shot (until it clears)".to_string(),
                    (e, _) => e.to_uppercase(),
                };
                let result = match &r.refusal {
                    Some(why) => format!("REFUSED: {why} (alarm {})", r.from),
                    None => format!("alarm {} -> {}", r.from, r.to),
                };
                let comment = if r.comment.is_empty() {
                    String::new()
                } else {
                    format!(": {:?}", r.comment)
                };
                format!("{at}{what} {} {who}{comment}; {result}", r.diagnosis)
            }
            Body::Notice(r) => {
                let name = r.diagnosis.clone().unwrap_or_default();
                let count = r.count.unwrap_or(0);
                let window = r.window_s.unwrap_or(0.0);
                let to = r.to.map_or(String::new(), |s| s.name().to_string());
                let what = match self.event.as_str() {
                    "shelve-expired" => format!("SHELVE EXPIRED {name}: alarm {to}"),
                    "one-shot-cleared" => {
                        format!("SHELVE ENDED {name} (one-shot, it cleared): alarm {to}")
                    }
                    "chattering" => {
                        format!("CHATTERING {name}: {count} raises within {window} s")
                    }
                    "chattering-ended" => format!("CHATTERING ENDED {name}"),
                    "flood" => format!(
                        "FLOOD {count} alarms within {window} s (EEMUA 191: more than 10 in 10 min)"
                    ),
                    "flood-ended" => format!("FLOOD ENDED ({count} alarms within {window} s)"),
                    other => other.to_string(),
                };
                format!("{at}{what}")
            }
        }
    }
}

/// A journal line that is not one; names the file and line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: not a journal line: {why}")]
pub struct JournalError {
    pub file: String,
    pub line: usize,
    pub why: String,
}

/// A journal file's lines.
#[derive(Debug, Clone, PartialEq)]
pub struct JournalText {
    pub entries: Vec<Entry>,
    /// The file ended in a line without its newline: a write under way, or cut short by
    /// a crash before it was synced (and so before it was published). Left out.
    pub partial_tail: bool,
}

/// The lines of journal file `file` (named in errors).
pub fn parse(text: &str, file: &str) -> Result<JournalText, JournalError> {
    let partial_tail = !text.is_empty() && !text.ends_with('\n');
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => "",
    };
    let mut entries = Vec::new();
    for (i, line) in complete.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |why: String| JournalError {
            file: file.to_string(),
            line: i + 1,
            why,
        };
        let v: Value = serde_json::from_str(line).map_err(|e| bad(e.to_string()))?;
        entries.push(Entry::from_value(v).map_err(|e| bad(e.to_string()))?);
    }
    Ok(JournalText {
        entries,
        partial_tail,
    })
}

/// Which lines `launcher alarms` prints.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Filter {
    /// UTC [ns since 1970], inclusive.
    pub since_ns: Option<i128>,
    pub until_ns: Option<i128>,
    pub run: Option<RunId>,
    pub fault: Option<usize>,
    /// Events after which one of their faults' alarm is in this state.
    pub state: Option<AlarmState>,
}

impl Filter {
    pub fn matches(&self, e: &Entry) -> bool {
        let t = e.wall_ns();
        let within = |bound: Option<i128>, ok: fn(i128, i128) -> bool| {
            bound.is_none_or(|b| t.is_some_and(|t| ok(t, b)))
        };
        let faults = e.faults();
        within(self.since_ns, |t, b| t >= b)
            && within(self.until_ns, |t, b| t <= b)
            && self.run.is_none_or(|r| r == e.run)
            && self.fault.is_none_or(|f| faults.contains(&f))
            && self.state.is_none_or(|s| {
                faults
                    .iter()
                    .any(|f| e.alarm_state.get(f.wrapping_sub(1)) == Some(&s))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tms_bus_schema::text_field;

    fn raise() -> AlarmMsg {
        AlarmMsg {
            event_seq: 7,
            k: 2275,
            t_s: 4.55,
            kind: alarm_kind::RAISE,
            fault: 4,
            observers: 0b1000,
            changed: 0b1000,
            live: 0xf,
            m: [0.4, 0.5, 0.6, 1.1],
            threshold: [1.0; 4],
            magnitude: [f64::NAN; 4],
            magnitude_band: [f64::NAN; 4],
            t_pub_ns: 123,
            t_wall_ns: 1_797_243_330_123_456_789,
            run: RunId::v7(1_797_243_330_000, [1; 10]).0,
            alarm_state: [1, 1, 1, 2],
            ..AlarmMsg::default()
        }
    }

    #[test]
    fn a_raise_is_the_diagnose_record_with_the_journal_fields() {
        let e = entry(&raise(), "rig").unwrap();
        let v = e.to_value();
        assert_eq!(v["time"], "2026-12-14T10:15:30.123456789Z");
        assert_eq!(v["event"], "raise");
        assert_eq!(v["event_seq"], 7);
        assert_eq!(v["pipeline"], "rig");
        assert_eq!(v["alarm_state"][3], "unacknowledged");
        assert_eq!(v["announced"], true);
        let rec = serde_json::to_value(alarm_record(&raise())).unwrap();
        for (k, want) in rec.as_object().unwrap() {
            assert_eq!(&v[k], want, "{k}");
        }
        let back = Entry::from_value(v).unwrap();
        assert_eq!(back.to_line(), e.to_line());
        assert_eq!(back.faults(), vec![4]);
        assert!(e.human().starts_with("k=2275"), "{}", e.human());
    }

    #[test]
    fn an_operator_action_records_who_what_and_the_outcome() {
        let m = AlarmMsg {
            kind: alarm_kind::ACK,
            fault: 4,
            from_state: AlarmState::Unacknowledged.code(),
            alarm_state: [1, 1, 1, AlarmState::Acknowledged.code()],
            uid: 1000,
            user: text_field("alice"),
            comment: text_field("checked the pump"),
            request: 99,
            ..raise()
        };
        let e = entry(&m, "rig").unwrap();
        let Body::Operator(r) = &e.body else {
            panic!("{e:?}")
        };
        assert_eq!(
            (r.from, r.to),
            (AlarmState::Unacknowledged, AlarmState::Acknowledged)
        );
        assert_eq!(r.outcome, "done");
        let h = e.human();
        assert!(h.contains("ACK coolant-leak by alice (uid 1000)"), "{h}");
        assert!(h.contains("unacknowledged -> acknowledged"), "{h}");
        let refused = AlarmMsg {
            refusal: Refusal::NothingToAcknowledge.code(),
            ..m
        };
        let e = entry(&refused, "rig").unwrap();
        assert!(
            e.human().contains("REFUSED: nothing to acknowledge"),
            "{}",
            e.human()
        );
        assert_eq!(Entry::from_value(e.to_value()).unwrap(), e);
    }

    #[test]
    fn a_shelved_raise_says_it_was_not_announced() {
        let m = AlarmMsg {
            announced: 0,
            alarm_state: [1, 1, 1, AlarmState::Shelved.code()],
            ..raise()
        };
        let h = entry(&m, "rig").unwrap().human();
        assert!(h.ends_with("[shelved: not announced]"), "{h}");
    }

    #[test]
    fn a_partial_last_line_is_left_out_and_a_bad_line_named() {
        let line = entry(&raise(), "rig").unwrap().to_line();
        let text = format!("{line}\n{line}\n{}", &line[..20]);
        let j = parse(&text, "journal.jsonl").unwrap();
        assert_eq!(j.entries.len(), 2);
        assert!(j.partial_tail);
        let e = parse(&format!("{line}\n{{\"time\": 1}}\n"), "j.jsonl").unwrap_err();
        assert_eq!((e.file.as_str(), e.line), ("j.jsonl", 2));
        assert!(
            e.to_string().starts_with("j.jsonl:2: not a journal line"),
            "{e}"
        );
    }

    #[test]
    fn the_filter_reads_time_run_fault_and_state() {
        let e = entry(&raise(), "rig").unwrap();
        let t = e.wall_ns().unwrap();
        assert!(Filter::default().matches(&e));
        assert!(Filter {
            since_ns: Some(t),
            ..Filter::default()
        }
        .matches(&e));
        assert!(!Filter {
            since_ns: Some(t + 1),
            ..Filter::default()
        }
        .matches(&e));
        assert!(!Filter {
            until_ns: Some(t - 1),
            ..Filter::default()
        }
        .matches(&e));
        assert!(Filter {
            fault: Some(4),
            ..Filter::default()
        }
        .matches(&e));
        assert!(!Filter {
            fault: Some(1),
            ..Filter::default()
        }
        .matches(&e));
        assert!(Filter {
            run: Some(e.run),
            ..Filter::default()
        }
        .matches(&e));
        assert!(!Filter {
            run: Some(RunId::default()),
            ..Filter::default()
        }
        .matches(&e));
        let unacked = Filter {
            state: Some(AlarmState::Unacknowledged),
            ..Filter::default()
        };
        assert!(unacked.matches(&e));
        assert!(!Filter {
            state: Some(AlarmState::Normal),
            ..Filter::default()
        }
        .matches(&e));
    }
}
