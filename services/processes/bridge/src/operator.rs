//! Operator actions over the fleet (ack, shelve, unshelve), both sides.
//!
//! - The desk ([`send`], `launcher ack --remote`): puts an [`OperatorAction`] on
//!   `<prefix>/<rig>/operator/<desk>` and waits for the rig's [`ActionReceipt`] on
//!   `<prefix>/<rig>/actions`, resending the same request (same id) every second until
//!   it comes or the time is up. With TLS the desk's name is its certificate's common
//!   name (`desk:<name>`), which is what the router's access control admits to that key.
//! - The rig ([`ActionRecorder`], in the bridge): checks each action against the key it
//!   came on, appends it to the pipeline's `operator-actions.jsonl` (written and synced
//!   before the receipt goes out), logs it and answers. That file is the hand-off point to
//!   the rig's alarm journal (acknowledged and shelved states are the aggregator's), which
//!   reads it; the bridge only records.

use crate::remote::Remote;
use crate::Keys;
use anyhow::{anyhow, bail, Result};
use std::collections::VecDeque;
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tms_bus_schema::clock::monotonic_ns;
use tms_records::operator::{
    is_chunk_name, rfc3339_utc, ActionKind, ActionLine, ActionReceipt, OperatorAction,
    ACTION_EVENT, RECEIPT_EVENT,
};
use zenoh::Wait;

/// The file in a pipeline's run dir the launcher has the bridge record actions in.
pub const ACTIONS_FILE: &str = "operator-actions.jsonl";

/// Requests remembered for answering a resent one without recording it twice.
const REMEMBERED: usize = 256;

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The rig's side: checks, records and answers operator actions.
pub struct ActionRecorder {
    rig: String,
    session: String,
    /// `tls` or `tcp`: how this bridge reaches the fleet.
    link: &'static str,
    /// `operator-actions.jsonl`; none: actions are refused (nothing could read them).
    log: Option<PathBuf>,
    /// (desk, id, time recorded) of recent requests.
    seen: VecDeque<(String, String, String)>,
    pub recorded: u64,
    pub refused: u64,
    /// Actions recorded since the last [`ActionRecorder::take_recorded`]: to hand to the
    /// aggregator, which owns the alarms and journals them.
    fresh: Vec<OperatorAction>,
}

impl ActionRecorder {
    pub fn new(rig: &str, session: &str, tls: bool, log: Option<PathBuf>) -> Self {
        Self {
            rig: rig.into(),
            session: session.into(),
            link: if tls { "tls" } else { "tcp" },
            log,
            seen: VecDeque::new(),
            recorded: 0,
            refused: 0,
            fresh: Vec::new(),
        }
    }

    /// The actions recorded since the last call, once each.
    pub fn take_recorded(&mut self) -> Vec<OperatorAction> {
        std::mem::take(&mut self.fresh)
    }

    /// One received action on `key` (`.../operator/<desk>`): the receipt to send.
    pub fn handle(&mut self, key: &str, payload: &[u8]) -> ActionReceipt {
        let desk = key.rsplit('/').next().unwrap_or_default().to_string();
        let mut receipt = ActionReceipt {
            event: RECEIPT_EVENT.into(),
            id: String::new(),
            rig: self.rig.clone(),
            desk: desk.clone(),
            accepted: false,
            reason: None,
            time: None,
        };
        let a = match OperatorAction::from_wire(payload, &self.rig, &desk) {
            Ok(a) => a,
            Err(e) => {
                self.refused += 1;
                tracing::warn!("operator action on {key} refused: {e}");
                // The id, if there is a readable one, so the desk knows which request.
                receipt.id = serde_json::from_slice::<serde_json::Value>(payload)
                    .ok()
                    .and_then(|v| v["id"].as_str().map(str::to_string))
                    .filter(|id| is_chunk_name(id))
                    .unwrap_or_default();
                receipt.reason = Some(e.to_string());
                return receipt;
            }
        };
        receipt.id = a.id.clone();
        if let Some((_, _, t)) = self.seen.iter().find(|(d, i, _)| *d == desk && *i == a.id) {
            receipt.accepted = true;
            receipt.time = Some(t.clone());
            return receipt;
        }
        let Some(path) = &self.log else {
            self.refused += 1;
            receipt.reason =
                Some("this bridge records no operator actions (no --operator-log)".into());
            return receipt;
        };
        let now = unix_ns();
        let line = ActionLine {
            event: ACTION_EVENT.into(),
            time: rfc3339_utc(now),
            received_unix_ns: now,
            received_mono_ns: monotonic_ns(),
            link: self.link.into(),
            identity: crate::acl::desk_cn(&desk),
            session: self.session.clone(),
            action: a,
        };
        match append_synced(path, &line) {
            Ok(()) => {
                self.recorded += 1;
                // An audit line in the bridge's log whatever the log level (the
                // journal under systemd).
                eprintln!(
                    "operator action recorded in {} ({} link, {}): {}",
                    path.display(),
                    self.link,
                    line.time,
                    line.action.human()
                );
                receipt.accepted = true;
                receipt.time = Some(line.time.clone());
                self.fresh.push(line.action.clone());
                self.seen.push_back((desk, line.action.id, line.time));
                while self.seen.len() > REMEMBERED {
                    self.seen.pop_front();
                }
            }
            Err(e) => {
                self.refused += 1;
                tracing::error!("operator action not recorded: {e:#}");
                receipt.reason = Some(format!("the rig could not record it: {e:#}"));
            }
        }
        receipt
    }
}

/// Appends one JSON line and syncs it (and, for a new file, its directory).
fn append_synced(path: &Path, line: &ActionLine) -> Result<()> {
    let text = serde_json::to_string(line)?;
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| anyhow!("cannot open {}: {e}", path.display()))?;
    writeln!(f, "{text}")
        .and_then(|()| f.sync_data())
        .map_err(|e| anyhow!("cannot write {}: {e}", path.display()))?;
    if new {
        if let Some(dir) = path.parent() {
            std::fs::File::open(dir)
                .and_then(|d| d.sync_all())
                .map_err(|e| anyhow!("cannot sync {}: {e}", dir.display()))?;
        }
    }
    Ok(())
}

/// What a desk sends.
#[derive(Debug, Clone)]
pub struct SendOptions {
    pub remote: Remote,
    /// The rig's pipeline name.
    pub rig: String,
    pub action: ActionKind,
    pub fault: u32,
    pub shelve_s: Option<f64>,
    pub comment: Option<String>,
    /// The desk's name: required without TLS; with TLS it must be the certificate's.
    pub desk: Option<String>,
    /// How long to wait for the rig's receipt.
    pub timeout: Duration,
}

/// The desk's name: its certificate's common name `desk:<name>` with TLS, else `--desk`.
pub fn desk_name(remote: &Remote, claimed: Option<&str>) -> Result<String> {
    let name = match &remote.tls {
        Some(tls) => {
            let cn = crate::certs::common_name(&tls.cert)?;
            let Some(name) = cn.strip_prefix("desk:") else {
                bail!(
                    "fleet.tls.cert = {:?} is the certificate of {cn:?}, not of a desk (desk:<name>)",
                    tls.cert.display()
                );
            };
            if let Some(c) = claimed.filter(|c| *c != name) {
                bail!("--desk {c}: this desk's certificate is {cn:?}");
            }
            name.to_string()
        }
        None => claimed
            .ok_or_else(|| anyhow!("--desk NAME: without [fleet.tls] a desk names itself"))?
            .to_string(),
    };
    if !is_chunk_name(&name) {
        bail!("desk name {name:?}: 1 to 64 letters, digits and `-`");
    }
    Ok(name)
}

/// Sends an operator action and waits for the rig's receipt (accepted or refused).
pub fn send(o: &SendOptions) -> Result<ActionReceipt> {
    let desk = desk_name(&o.remote, o.desk.as_deref())?;
    let action = OperatorAction {
        event: ACTION_EVENT.into(),
        id: crate::random_id(),
        action: o.action,
        rig: o.rig.clone(),
        fault: o.fault,
        shelve_s: o.shelve_s,
        comment: o.comment.clone(),
        desk: desk.clone(),
        sent_unix_ms: unix_ns() / 1_000_000,
    };
    action.validate()?;
    let session = o.remote.open()?;
    let keys = Keys::new(&o.remote.key_prefix, &o.rig);
    let (tx, rx) = mpsc::channel::<ActionReceipt>();
    let id = action.id.clone();
    let _sub = session
        .declare_subscriber(keys.actions.as_str())
        .callback(move |s| {
            if let Ok(r) = serde_json::from_slice::<ActionReceipt>(&s.payload().to_bytes()) {
                if r.id == id {
                    let _ = tx.send(r);
                }
            }
        })
        .wait()
        .map_err(|e| anyhow!("zenoh: subscribe to {}: {e}", keys.actions))?;
    let publisher = session
        .declare_publisher(keys.operator_of(&desk))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow!("zenoh: declare the operator-action publisher: {e}"))?;
    let payload = serde_json::to_string(&action)?;
    let t0 = Instant::now();
    let result = loop {
        publisher
            .put(payload.clone())
            .wait()
            .map_err(|e| anyhow!("zenoh: put the operator action: {e}"))?;
        let left = o.timeout.saturating_sub(t0.elapsed());
        match rx.recv_timeout(left.min(Duration::from_secs(1))) {
            Ok(r) => break Ok(r),
            Err(_) if t0.elapsed() >= o.timeout => {
                break Err(anyhow!(
                    "no receipt from rig `{}` within {:.1} s: its bridge is not connected to {}, or the fleet refused this desk (`desk:{desk}`)",
                    o.rig,
                    o.timeout.as_secs_f64(),
                    o.remote.connect.join(", ")
                ))
            }
            Err(_) => {}
        }
    };
    drop(publisher);
    let _ = session.close().wait();
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn action(id: &str) -> Vec<u8> {
        serde_json::to_vec(&OperatorAction {
            event: ACTION_EVENT.into(),
            id: id.into(),
            action: ActionKind::Shelve,
            rig: "rig-1".into(),
            fault: 2,
            shelve_s: Some(600.0),
            comment: Some("known, pump swap at 14:00".into()),
            desk: "alice".into(),
            sent_unix_ms: 1,
        })
        .unwrap()
    }

    #[test]
    fn an_action_is_recorded_once_synced_and_a_forged_one_refused() {
        let dir = std::env::temp_dir().join(format!("tms-operator-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("operator-actions.jsonl");
        let mut r = ActionRecorder::new("rig-1", "s1", true, Some(log.clone()));
        let got = r.handle("tms/rig-1/operator/alice", &action("a1"));
        assert!(got.accepted, "{got:?}");
        assert_eq!(got.id, "a1");
        // Resent: the same receipt, one line.
        let again = r.handle("tms/rig-1/operator/alice", &action("a1"));
        assert!(again.accepted);
        assert_eq!(again.time, got.time);
        // Alice's record on Bob's key: refused, with the id.
        let forged = r.handle("tms/rig-1/operator/bob", &action("a2"));
        assert!(!forged.accepted);
        assert_eq!(forged.id, "a2");
        assert!(forged.reason.unwrap().contains("desk"));
        let bad = r.handle("tms/rig-1/operator/alice", b"{\"id\":\"x/y\"}");
        assert!(!bad.accepted);
        assert_eq!(bad.id, "");
        let lines: Vec<ActionLine> = std::fs::read_to_string(&log)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 1);
        assert_eq!(lines[0].identity, "desk:alice");
        assert_eq!(lines[0].link, "tls");
        assert_eq!(lines[0].action.shelve_s, Some(600.0));
        assert_eq!(Some(lines[0].time.clone()), got.time);
        assert_eq!((r.recorded, r.refused), (1, 2));
        // Without a log, nothing is accepted.
        let mut none = ActionRecorder::new("rig-1", "s1", false, None);
        assert!(
            !none
                .handle("tms/rig-1/operator/alice", &action("a3"))
                .accepted
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
