//! Operator actions from a desk over the fleet link: the wire record a desk sends, the
//! rig's receipt, and the line the rig's bridge appends to `operator-actions.jsonl`.
//!
//! A desk (`launcher ack --remote`, `shelve`, `unshelve`) puts an [`OperatorAction`] as
//! JSON on `<key_prefix>/<rig>/operator/<desk>`. The router's access control lets only
//! the certificate `desk:<desk>` put on that key, so the key's last chunk is the desk's
//! identity as authenticated; the bridge refuses a record whose `desk` differs from it
//! ([`OperatorAction::from_wire`]). The bridge appends an [`ActionLine`] to the run
//! dir's `operator-actions.jsonl` (written and synced before it answers) and answers on
//! `<key_prefix>/<rig>/actions` with an [`ActionReceipt`]. That file is the hand-off to
//! the rig's alarm journal, which owns alarm state (acknowledged, shelved).

use serde::{Deserialize, Serialize};
use tms_plant::Fault;

/// What an operator does to a fault's alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionKind {
    /// Acknowledge: the operator has seen it.
    Ack,
    /// Suppress its announcement for `shelve_s`, or until it clears (one-shot).
    Shelve,
    /// End a shelve.
    Unshelve,
}

impl ActionKind {
    pub fn name(self) -> &'static str {
        match self {
            ActionKind::Ack => "ack",
            ActionKind::Shelve => "shelve",
            ActionKind::Unshelve => "unshelve",
        }
    }
}

/// The `event` of every operator-action record on the wire and in the file.
pub const ACTION_EVENT: &str = "operator_action";
/// The `event` of the rig's answer.
pub const RECEIPT_EVENT: &str = "operator_action_receipt";

/// What a desk sends on `<key_prefix>/<rig>/operator/<desk>`, as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorAction {
    /// Always [`ACTION_EVENT`].
    pub event: String,
    /// The desk's id for this request (letters, digits, `-`), echoed in the receipt; a
    /// resent request keeps its id, and the rig records it once.
    pub id: String,
    pub action: ActionKind,
    /// The rig's pipeline name.
    pub rig: String,
    /// The fault whose alarm this is about, 1..4 (as in the alarm events).
    pub fault: u32,
    /// Shelve only: for how long [s]; none: until the alarm clears (one-shot).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shelve_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub comment: Option<String>,
    /// Who: the desk's name (its certificate's common name is `desk:<desk>`).
    pub desk: String,
    /// The desk's wall clock when it sent this [ms since the Unix epoch].
    pub sent_unix_ms: u64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActionError {
    #[error("payload of {0} bytes (at most {max})", max = OperatorAction::MAX_BYTES)]
    TooLarge(usize),
    #[error("not an operator action: {0}")]
    Parse(String),
    #[error("{field} = {value:?}: {why}")]
    Field {
        field: &'static str,
        value: String,
        why: String,
    },
}

fn field(field: &'static str, value: impl std::fmt::Display, why: &str) -> ActionError {
    ActionError::Field {
        field,
        value: value.to_string(),
        why: why.into(),
    }
}

/// A name that is one key chunk: 1 to 64 letters, digits and `-` (a pipeline name, a
/// desk's name, a request id).
pub fn is_chunk_name(s: &str) -> bool {
    !s.is_empty() && s.len() <= 64 && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
}

impl OperatorAction {
    /// The largest payload a rig reads.
    pub const MAX_BYTES: usize = 4096;
    /// The longest comment [characters].
    pub const MAX_COMMENT: usize = 1000;

    /// Checks every field's value (not who sent it: [`OperatorAction::from_wire`]).
    pub fn validate(&self) -> Result<(), ActionError> {
        if self.event != ACTION_EVENT {
            return Err(field("event", &self.event, "must be \"operator_action\""));
        }
        for (name, v) in [("id", &self.id), ("rig", &self.rig), ("desk", &self.desk)] {
            if !is_chunk_name(v) {
                return Err(field(name, v, "1 to 64 letters, digits and `-`"));
            }
        }
        if Fault::from_number(self.fault as usize).is_none() {
            return Err(field("fault", self.fault, "a fault number 1..4"));
        }
        match (self.action, self.shelve_s) {
            (ActionKind::Shelve, Some(s)) if !(s.is_finite() && s > 0.0) => {
                return Err(field("shelve_s", s, "a duration > 0 [s]"));
            }
            (ActionKind::Ack | ActionKind::Unshelve, Some(s)) => {
                return Err(field("shelve_s", s, "only a shelve has a duration"));
            }
            _ => {}
        }
        if let Some(c) = &self.comment {
            if c.chars().count() > Self::MAX_COMMENT {
                return Err(field(
                    "comment",
                    format!("{}...", c.chars().take(20).collect::<String>()),
                    &format!("at most {} characters", Self::MAX_COMMENT),
                ));
            }
            if c.chars().any(char::is_control) {
                return Err(field("comment", c, "no control characters (one line)"));
            }
        }
        Ok(())
    }

    /// Parses a received payload and checks it against where it came from: this rig
    /// (`rig`), and the desk the key names (`key_desk`, the chunk after `operator/`,
    /// which only that desk's certificate may put on).
    pub fn from_wire(payload: &[u8], rig: &str, key_desk: &str) -> Result<Self, ActionError> {
        if payload.len() > Self::MAX_BYTES {
            return Err(ActionError::TooLarge(payload.len()));
        }
        let a: OperatorAction =
            serde_json::from_slice(payload).map_err(|e| ActionError::Parse(e.to_string()))?;
        a.validate()?;
        if a.rig != rig {
            return Err(field("rig", &a.rig, &format!("this is rig `{rig}`")));
        }
        if a.desk != key_desk {
            return Err(field(
                "desk",
                &a.desk,
                &format!("sent on the key of desk `{key_desk}`"),
            ));
        }
        Ok(a)
    }

    /// One line for a terminal or a log.
    pub fn human(&self) -> String {
        let fault = Fault::from_number(self.fault as usize).map_or("?", Fault::name);
        let mut s = format!(
            "{} fault {} ({fault}) by desk `{}`",
            self.action.name().to_uppercase(),
            self.fault,
            self.desk
        );
        match (self.action, self.shelve_s) {
            (ActionKind::Shelve, Some(d)) => s += &format!(" for {d} s"),
            (ActionKind::Shelve, None) => s += " until it clears",
            _ => {}
        }
        if let Some(c) = &self.comment {
            s += &format!(": {c:?}");
        }
        s
    }
}

/// One line of `operator-actions.jsonl`: the action as received, and how and when.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionLine {
    /// Always [`ACTION_EVENT`].
    pub event: String,
    /// When the rig's bridge received it, UTC, RFC 3339 with nanoseconds.
    pub time: String,
    pub received_unix_ns: u64,
    /// CLOCK_MONOTONIC at reception [ns], comparable with the alarms' `t_pub_mono_ns`.
    pub received_mono_ns: u64,
    /// `tls` (the router admitted only `desk:<desk>` to the key) or `tcp` (the desk's
    /// name is its own claim).
    pub link: String,
    /// The identity the key stands for: `desk:<desk>`.
    pub identity: String,
    /// The bridge session that received it.
    pub session: String,
    pub action: OperatorAction,
}

/// The rig's answer on `<key_prefix>/<rig>/actions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionReceipt {
    /// Always [`RECEIPT_EVENT`].
    pub event: String,
    /// The request's id (empty if the request was not readable).
    pub id: String,
    pub rig: String,
    /// The desk the key named.
    pub desk: String,
    /// Recorded in `operator-actions.jsonl` (a resent id is recorded once).
    pub accepted: bool,
    /// Why not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The recorded line's time (accepted only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<String>,
}

/// UTC date and time of `unix_ns`, RFC 3339 with nanoseconds
/// (`2026-12-20T11:30:00.123456789Z`).
pub fn rfc3339_utc(unix_ns: u64) -> String {
    let secs = unix_ns / 1_000_000_000;
    let nanos = unix_ns % 1_000_000_000;
    let (y, m, d) = civil_from_days((secs / 86_400) as i64);
    let t = secs % 86_400;
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{nanos:09}Z",
        t / 3600,
        t / 60 % 60,
        t % 60
    )
}

/// The proleptic Gregorian date of a day count since 1970-01-01 (H. Hinnant's
/// `civil_from_days`).
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ack() -> OperatorAction {
        OperatorAction {
            event: ACTION_EVENT.into(),
            id: "0123abcd".into(),
            action: ActionKind::Ack,
            rig: "rig-1".into(),
            fault: 4,
            shelve_s: None,
            comment: Some("seen, crew informed".into()),
            desk: "alice".into(),
            sent_unix_ms: 1_790_000_000_000,
        }
    }

    #[test]
    fn a_valid_action_round_trips_through_the_wire() {
        let a = ack();
        let wire = serde_json::to_vec(&a).unwrap();
        assert_eq!(
            OperatorAction::from_wire(&wire, "rig-1", "alice").unwrap(),
            a
        );
        let text = String::from_utf8(wire).unwrap();
        assert!(text.contains("\"action\":\"ack\""), "{text}");
        assert!(!text.contains("shelve_s"), "{text}");
    }

    #[test]
    fn a_desk_cannot_speak_for_another_or_to_another_rig() {
        let wire = serde_json::to_vec(&ack()).unwrap();
        let e = OperatorAction::from_wire(&wire, "rig-1", "bob").unwrap_err();
        assert!(e.to_string().starts_with("desk = \"alice\""), "{e}");
        let e = OperatorAction::from_wire(&wire, "rig-2", "alice").unwrap_err();
        assert!(e.to_string().starts_with("rig = \"rig-1\""), "{e}");
    }

    #[test]
    fn bad_fields_are_named() {
        type Change = fn(&mut OperatorAction);
        let cases: [(Change, &str); 8] = [
            (|a| a.fault = 0, "fault"),
            (|a| a.fault = 5, "fault"),
            (|a| a.id = "a/b".into(), "id"),
            (|a| a.event = "raise".into(), "event"),
            (|a| a.shelve_s = Some(60.0), "shelve_s"),
            (
                |a| {
                    a.action = ActionKind::Shelve;
                    a.shelve_s = Some(f64::NAN)
                },
                "shelve_s",
            ),
            (|a| a.comment = Some("two\nlines".into()), "comment"),
            (|a| a.comment = Some("x".repeat(1001)), "comment"),
        ];
        for (change, name) in cases {
            let mut a = ack();
            change(&mut a);
            let e = a.validate().unwrap_err();
            assert!(e.to_string().starts_with(name), "{name}: {e}");
        }
        let mut a = ack();
        a.action = ActionKind::Shelve;
        a.shelve_s = Some(600.0);
        a.validate().unwrap();
        assert!(a.human().contains("for 600 s"), "{}", a.human());
    }

    #[test]
    fn garbage_and_unknown_fields_and_floods_are_refused() {
        assert!(matches!(
            OperatorAction::from_wire(b"\xff\x00", "rig-1", "alice"),
            Err(ActionError::Parse(_))
        ));
        let mut v = serde_json::to_value(ack()).unwrap();
        v["admin"] = true.into();
        let e = OperatorAction::from_wire(v.to_string().as_bytes(), "rig-1", "alice");
        assert!(matches!(e, Err(ActionError::Parse(m)) if m.contains("admin")));
        let big = vec![b' '; OperatorAction::MAX_BYTES + 1];
        assert_eq!(
            OperatorAction::from_wire(&big, "rig-1", "alice"),
            Err(ActionError::TooLarge(4097))
        );
    }

    #[test]
    fn rfc3339_of_known_instants() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00.000000000Z");
        // 2000-02-29 (a leap day of a century leap year) 12:34:56.000000789
        assert_eq!(
            rfc3339_utc(951_827_696_000_000_789),
            "2000-02-29T12:34:56.000000789Z"
        );
        assert_eq!(
            rfc3339_utc(1_798_761_599_999_999_999),
            "2026-12-31T23:59:59.999999999Z"
        );
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
    }
}
