//! The remote side: `launcher tail --remote` and `launcher status --remote`.
//!
//! The tail keeps, per pipeline, the next `event_seq` it expects. An alarm beyond it, or
//! a bridge announcing a later `last_event_seq` (a bridge restarted after an outage, a
//! link that came back), is a gap: it prints a `gap` line, fetches the missed events from
//! the pipeline's `.../alarms/recent` queryable and prints them in order, each once.

use crate::{glob_match, Keys};
use anyhow::{anyhow, Context, Result};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::Write;
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tms_bus_schema::Shutdown;
use tms_detection::AlarmRecord;
use tms_records::HealthRecord;
use zenoh::query::ConsolidationMode;
use zenoh::Wait;

/// How a remote reader reaches the fleet.
#[derive(Debug, Clone)]
pub struct Remote {
    /// Endpoints to connect to (a router, or a bridge that listens).
    pub connect: Vec<String>,
    /// Key prefix of the bridges (`[bridge] key_prefix`).
    pub key_prefix: String,
    /// Pipelines to show: a glob over their names.
    pub pipeline: String,
    /// The desk's certificates (`[fleet.tls]` of `--config`): needed for `tls/`.
    pub tls: Option<tms_config::TlsFiles>,
}

/// Replies to wait for at most.
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);

impl Remote {
    pub(crate) fn open(&self) -> Result<zenoh::Session> {
        for (i, e) in self.connect.iter().enumerate() {
            tms_config::check_endpoint(&format!("--remote[{i}]"), e)?;
        }
        crate::check_glob(&self.pipeline)?;
        let c = crate::link::zenoh_config(&crate::link::Link {
            role: crate::link::Role::Client,
            connect: &self.connect,
            listen: &[],
            scouting: false,
            tls: self.tls.as_ref(),
            acl: None,
            connect_key: "--remote",
            listen_key: "--remote",
        })?;
        let s = crate::open(c).with_context(|| {
            format!(
                "not connected to {} within {:.0} s: the router is down or unreachable, or it refused this desk (tls/: the fleet's CA and a certificate it signed, in [fleet.tls] of --config)",
                self.connect.join(", "),
                crate::link::CLIENT_CONNECT_MS as f64 / 1e3
            )
        })?;
        if !crate::wait_connected(&s, Duration::from_secs(3)) {
            eprintln!(
                "warning: not connected to {} yet (retrying in the background)",
                self.connect.join(", ")
            );
        }
        Ok(s)
    }

    fn wanted(&self, v: &Value) -> Option<String> {
        let p = v["pipeline"].as_str()?;
        glob_match(&self.pipeline, p).then(|| p.to_string())
    }

    /// Every JSON reply to a query on `key`, from every bridge that answers.
    fn query(&self, s: &zenoh::Session, key: &str) -> Result<Vec<Value>> {
        let replies = s
            .get(key)
            .consolidation(ConsolidationMode::None)
            .timeout(QUERY_TIMEOUT)
            .wait()
            .map_err(|e| anyhow!("zenoh query {key}: {e}"))?;
        let mut out = Vec::new();
        while let Ok(r) = replies.recv() {
            match r.result() {
                Ok(sample) => match serde_json::from_slice::<Value>(&sample.payload().to_bytes()) {
                    Ok(v) => out.push(v),
                    Err(e) => tracing::warn!("{key}: a reply is not JSON: {e}"),
                },
                Err(e) => tracing::warn!("{key}: error reply {:?}", e.payload().to_bytes()),
            }
        }
        Ok(out)
    }

    /// The recent alarms of the pipelines `pattern` (a key chunk: a name or `*`), by
    /// pipeline, in event_seq order.
    fn recent(&self, s: &zenoh::Session, pattern: &str) -> Result<BTreeMap<String, Vec<Value>>> {
        let mut by: BTreeMap<String, Vec<Value>> = BTreeMap::new();
        for reply in self.query(s, &Keys::new(&self.key_prefix, pattern).recent)? {
            for v in reply.as_array().into_iter().flatten() {
                if let Some(p) = self.wanted(v) {
                    by.entry(p).or_default().push(v.clone());
                }
            }
        }
        for list in by.values_mut() {
            list.sort_by_key(|v| v["event_seq"].as_u64().unwrap_or(0));
            list.dedup_by_key(|v| v["event_seq"].as_u64());
        }
        Ok(by)
    }
}

#[derive(Debug, Clone)]
pub struct TailOptions {
    pub remote: Remote,
    pub json: bool,
    pub follow: bool,
    pub count: Option<usize>,
    pub alarms_only: bool,
    pub timeout: Option<f64>,
}

enum In {
    Alarm(Value),
    Health(Value),
    Bridge(Value),
}

/// What a subscriber's samples become on the tail's queue.
type Wrap = fn(Value) -> In;

struct Track {
    /// The next event_seq to print.
    next: u64,
    session: Option<String>,
}

struct Tail<'a> {
    o: &'a TailOptions,
    session: &'a zenoh::Session,
    tracks: BTreeMap<String, Track>,
    printed: usize,
}

fn out(line: &str) -> Result<()> {
    let mut o = std::io::stdout().lock();
    writeln!(o, "{line}")?;
    o.flush()?;
    Ok(())
}

impl Tail<'_> {
    fn done(&self) -> bool {
        self.o.count.is_some_and(|c| self.printed >= c)
    }

    /// The pipeline's track; true if it is the first contact.
    /// The track of pipeline `p`, made on first use.
    fn track_mut(&mut self, p: &str) -> &mut Track {
        self.tracks.entry(p.to_string()).or_insert(Track {
            next: 0,
            session: None,
        })
    }

    fn track(&mut self, p: &str) -> bool {
        if self.tracks.contains_key(p) {
            return false;
        }
        self.tracks.insert(
            p.to_string(),
            Track {
                next: 0,
                session: None,
            },
        );
        true
    }

    /// Notes the bridge session a message came from: a new one is a restarted bridge.
    fn session_of(&mut self, p: &str, v: &Value) -> Result<()> {
        let Some(new) = v["session"].as_str() else {
            return Ok(());
        };
        let t = self.track_mut(p);
        let old = t.session.replace(new.to_string());
        if let Some(old) = old.filter(|o| o != new) {
            let line = json!({
                "event": "session",
                "pipeline": p,
                "host": v["host"],
                "session": new,
                "previous_session": old,
            });
            if self.o.json {
                out(&line.to_string())?;
            } else {
                out(&format!(
                    "[{p}] bridge session {new} (was {old}): a new bridge process"
                ))?;
            }
        }
        Ok(())
    }

    fn print_alarm(&mut self, v: &Value) -> Result<()> {
        // The aggregator's journaled health changes come in order with the alarms; they
        // are health lines, not counted towards --count.
        if v["event"] == "health" {
            if !self.o.alarms_only {
                if self.o.json {
                    out(&v.to_string())?;
                } else if let Ok(e) = tms_records::journal::Entry::from_value(v.clone()) {
                    out(&format!(
                        "[{}] {}",
                        v["pipeline"].as_str().unwrap_or("?"),
                        e.human()
                    ))?;
                }
            }
            return Ok(());
        }
        if self.o.json {
            out(&v.to_string())?;
        } else {
            let p = v["pipeline"].as_str().unwrap_or("?");
            match tms_records::journal::Entry::from_value(v.clone()) {
                Ok(e) => out(&format!("[{p}] {}", e.human()))?,
                Err(_) => match serde_json::from_value::<AlarmRecord>(v.clone()) {
                    Ok(r) => out(&format!("[{p}] {}", r.human()))?,
                    Err(_) => out(&format!("[{p}] {v}"))?,
                },
            }
        }
        self.printed += 1;
        Ok(())
    }

    /// Fetches and prints events `next..upto` of pipeline `p`; reports the gap unless
    /// this is the first contact (then they are just the recent history).
    fn recover(&mut self, p: &str, upto: u64, first: bool) -> Result<()> {
        let from = self.tracks[p].next;
        if upto <= from {
            return Ok(());
        }
        let got: Vec<Value> = self
            .o
            .remote
            .recent(self.session, p)?
            .remove(p)
            .unwrap_or_default()
            .into_iter()
            .filter(|v| {
                v["event_seq"]
                    .as_u64()
                    .is_some_and(|e| e >= from && e < upto)
            })
            .collect();
        let missed = upto - from;
        if !first {
            let line = json!({
                "event": "gap",
                "pipeline": p,
                "session": self.tracks[p].session,
                "missed": [from, upto - 1],
                "recovered": got.len(),
                "lost": missed - got.len() as u64,
            });
            if self.o.json {
                out(&line.to_string())?;
            } else {
                out(&format!(
                    "[{p}] GAP: events {from}..={} not received live; {} recovered from the bridge's history, {} lost",
                    upto - 1,
                    got.len(),
                    missed - got.len() as u64
                ))?;
            }
        }
        for v in &got {
            if self.done() {
                break;
            }
            self.print_alarm(v)?;
        }
        self.track_mut(p).next = upto;
        Ok(())
    }

    fn alarm(&mut self, v: Value) -> Result<()> {
        let Some(p) = self.o.remote.wanted(&v) else {
            return Ok(());
        };
        let first = self.track(&p);
        self.session_of(&p, &v)?;
        let Some(e) = v["event_seq"].as_u64() else {
            return Ok(());
        };
        let next = self.tracks[&p].next;
        if v["event"] == "end_of_stream" {
            // Its event_seq is the number of events of the run.
            self.recover(&p, e, first)?;
            if self.o.json {
                out(&v.to_string())?;
            } else {
                out(&format!("[{p}] END of stream ({e} events)"))?;
            }
            return Ok(());
        }
        if e < next {
            return Ok(()); // already printed (recovered, or a replay)
        }
        self.recover(&p, e, first)?;
        if !self.done() {
            self.print_alarm(&v)?;
        }
        self.track_mut(&p).next = e + 1;
        Ok(())
    }

    fn bridge(&mut self, v: Value) -> Result<()> {
        let Some(p) = self.o.remote.wanted(&v) else {
            return Ok(());
        };
        let first = self.track(&p);
        self.session_of(&p, &v)?;
        if let Some(last) = v["last_event_seq"].as_u64() {
            self.recover(&p, last + 1, first)?;
        }
        Ok(())
    }

    fn health(&mut self, v: Value) -> Result<()> {
        let Some(p) = self.o.remote.wanted(&v) else {
            return Ok(());
        };
        self.track(&p);
        self.session_of(&p, &v)?;
        if self.o.json {
            out(&v.to_string())
        } else {
            match serde_json::from_value::<HealthRecord>(v.clone()) {
                Ok(r) => out(&format!("[{p}] {}", r.human())),
                Err(_) => out(&format!("[{p}] {v}")),
            }
        }
    }
}

/// `launcher tail --remote`: the recent alarms of the matching pipelines and, with
/// `follow`, every new event as it comes.
pub fn tail(o: TailOptions) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let session = o.remote.open()?;
    let (tx, rx) = mpsc::channel::<In>();
    let all = Keys::new(&o.remote.key_prefix, "*");
    let mut subs = Vec::new();
    if o.follow {
        let kinds: [(&str, Wrap); 3] = [
            (&all.alarms, In::Alarm),
            (&all.bridge, In::Bridge),
            (&all.health, In::Health),
        ];
        for (key, wrap) in kinds {
            if o.alarms_only && key == all.health {
                continue;
            }
            let tx = tx.clone();
            let sub = session
                .declare_subscriber(key)
                .callback(
                    move |s| match serde_json::from_slice::<Value>(&s.payload().to_bytes()) {
                        Ok(v) => {
                            let _ = tx.send(wrap(v));
                        }
                        Err(e) => tracing::warn!("{}: not JSON: {e}", s.key_expr()),
                    },
                )
                .wait()
                .map_err(|e| anyhow!("zenoh: subscribe to {key}: {e}"))?;
            subs.push(sub);
        }
    }
    drop(tx);
    let mut t = Tail {
        o: &o,
        session: &session,
        tracks: BTreeMap::new(),
        printed: 0,
    };
    // What the bridges hold now: the recent history, as a local tail shows it.
    for (p, list) in o.remote.recent(&session, "*")? {
        let first = t.track(&p);
        if let Some(e0) = list.first().and_then(|v| v["event_seq"].as_u64()) {
            if first {
                t.track_mut(&p).next = e0;
            }
        }
        for v in list {
            t.alarm(v)?;
            if t.done() {
                return Ok(());
            }
        }
    }
    if !o.follow {
        return Ok(());
    }
    let deadline = o
        .timeout
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    while !shutdown.requested() && !t.done() {
        let wait = deadline.map_or(Duration::from_millis(200), |d| {
            d.saturating_duration_since(Instant::now())
                .min(Duration::from_millis(200))
        });
        if deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        match rx.recv_timeout(wait) {
            Ok(In::Alarm(v)) => t.alarm(v)?,
            Ok(In::Bridge(v)) => t.bridge(v)?,
            Ok(In::Health(v)) => t.health(v)?,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
    }
    drop(subs);
    let _ = session.close().wait();
    Ok(())
}

#[derive(Debug, Clone)]
pub struct StatusOptions {
    pub remote: Remote,
    pub json: bool,
}

/// `launcher status --remote`: every matching pipeline's processes and last event.
pub fn status(o: StatusOptions) -> Result<()> {
    let session = o.remote.open()?;
    let mut list: Vec<Value> = o
        .remote
        .query(&session, &Keys::new(&o.remote.key_prefix, "*").status)?
        .into_iter()
        .filter(|v| o.remote.wanted(v).is_some())
        .collect();
    list.sort_by(|a, b| {
        (a["pipeline"].as_str(), a["host"].as_str())
            .cmp(&(b["pipeline"].as_str(), b["host"].as_str()))
    });
    let _ = session.close().wait();
    if o.json {
        out(&serde_json::to_string_pretty(
            &json!({ "pipelines": list }),
        )?)?;
        return Ok(());
    }
    if list.is_empty() {
        out(&format!(
            "no pipeline matching `{}` answered on {} within {} s",
            o.remote.pipeline,
            o.remote.connect.join(", "),
            QUERY_TIMEOUT.as_secs()
        ))?;
        return Ok(());
    }
    for p in &list {
        let last = match serde_json::from_value::<AlarmRecord>(p["last_event"].clone()) {
            Ok(r) => format!("#{} {}", p["last_event_seq"], r.human()),
            Err(_) => "none".into(),
        };
        out(&format!(
            "pipeline `{}` on {} (bridge session {}){}\n  last event: {last}",
            p["pipeline"].as_str().unwrap_or("?"),
            p["host"].as_str().unwrap_or("?"),
            p["session"].as_str().unwrap_or("?"),
            if p["ended"] == true {
                ", stream ended"
            } else {
                ""
            },
        ))?;
        out(&format!(
            "  {:<11} {:<7} {:<13} {:>8} {:>13}  last health",
            "process", "level", "state", "pid", "heartbeat ms"
        ))?;
        for r in p["processes"].as_array().into_iter().flatten() {
            let h = &r["last_health"];
            let health = if h.is_object() {
                format!(
                    "{} {} ({})",
                    h["level"].as_str().unwrap_or(""),
                    h["reason"].as_str().unwrap_or(""),
                    h["reporter"].as_str().unwrap_or("")
                )
            } else {
                String::new()
            };
            out(&format!(
                "  {:<11} {:<7} {:<13} {:>8} {:>13}  {health}",
                r["name"].as_str().unwrap_or(""),
                r["level"].as_str().unwrap_or(""),
                r["state"].as_str().unwrap_or(""),
                r["pid"].as_u64().map_or("-".into(), |p| p.to_string()),
                r["heartbeat_age_ms"]
                    .as_f64()
                    .map_or("-".into(), |a| format!("{a:.0}")),
            ))?;
        }
    }
    Ok(())
}
