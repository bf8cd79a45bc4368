//! The bridge process: one pipeline's alarm and health events, from the iceoryx2 bus to
//! Zenoh.
//!
//! An event the aggregator published before this bridge started (`t_pub_ns` older than
//! the bridge) is one the bus's history hands a restarted bridge: it goes into the
//! `recent` store for queries, not out live, so a remote reader that missed it while the
//! bridge was down sees the gap in `event_seq` and fetches it, in order, once.

use crate::Keys;
use anyhow::{anyhow, Context, Result};
use serde_json::{json, Value};
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::{
    alarm_kind, level, qos, role, state, AlarmMsg, Bus, HealthMsg, Heartbeat, Process,
    ProcessStatus, Shutdown,
};
use tms_config::Config;
use tms_records::{alarm_record, health_record};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct Args {
    /// Pipeline name.
    #[arg(long, default_value = "default")]
    pub name: String,
    /// TOML configuration: its [bridge] section (endpoints, key prefix, history). The
    /// bridge runs whatever `[bridge] enabled` says; `enabled` only tells the launcher
    /// whether to start it.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl Args {
    /// What the bridge would refuse before it runs: its configuration.
    pub fn check(&self) -> Result<()> {
        Config::load(self.config.as_deref())?;
        Ok(())
    }
}

#[cfg(test)]
mod args_tests {
    use super::*;
    #[test]
    fn the_rendered_command_line_parses_back_into_the_same_args() {
        let args = Args {
            name: "fleet-a".into(),
            config: Some("/etc/tms-fdd/config.toml".into()),
        };
        let argv = tms_bus_schema::to_argv(&args).unwrap();
        assert_eq!(tms_bus_schema::from_argv::<Args>(&argv).unwrap(), args);
    }
}

/// The processes whose heartbeats and health the status query reports.
const PROCESSES: [Process; 7] = Process::WITH_BRIDGE;

/// How often the bridge announces itself on `.../bridge` [ms].
const ANNOUNCE_MS: u64 = 1000;
/// After the end of the stream the bridge answers queries this long, then exits [ms].
const LINGER_MS: u64 = 1000;

#[derive(Default)]
struct ProcView {
    heartbeat: Option<ProcessStatus>,
    heard_ns: u64,
    /// The last health event about it.
    health: Option<Value>,
    health_level: Option<u32>,
}

/// What the queryables answer from (shared with Zenoh's callback threads).
struct Shared {
    pipeline: String,
    host: String,
    session: String,
    started_unix_ms: u64,
    deadline_ns: u64,
    history: usize,
    /// The last alarms, in event_seq order, as sent (or as they would have been).
    recent: VecDeque<Value>,
    last_event: Option<Value>,
    last_event_seq: Option<u64>,
    processes: BTreeMap<String, ProcView>,
    ended: bool,
    alarms_out: u64,
    health_out: u64,
}

impl Shared {
    /// Keeps an alarm for queries: sorted by event_seq, no duplicates, at most `history`.
    fn remember(&mut self, v: &Value) {
        let seq = v["event_seq"].as_u64().unwrap_or(0);
        if self.last_event_seq.is_none_or(|l| seq >= l) {
            self.last_event_seq = Some(seq);
            self.last_event = Some(v.clone());
        }
        let pos = self
            .recent
            .iter()
            .position(|r| r["event_seq"].as_u64().unwrap_or(0) >= seq);
        match pos {
            Some(i) if self.recent[i]["event_seq"].as_u64() == Some(seq) => {}
            Some(i) => self.recent.insert(i, v.clone()),
            None => self.recent.push_back(v.clone()),
        }
        while self.recent.len() > self.history {
            self.recent.pop_front();
        }
    }

    fn status(&self) -> Value {
        let now = monotonic_ns();
        let processes: Vec<Value> = self
            .processes
            .iter()
            .map(|(name, p)| {
                let hb = p.heartbeat;
                let age_ns = hb.map(|_| now.saturating_sub(p.heard_ns));
                let hb_level = match (hb, age_ns) {
                    (Some(s), _) if s.state == state::DONE => Some(level::OK),
                    (Some(_), Some(a)) if a > self.deadline_ns => Some(level::STALE),
                    (Some(_), _) => Some(level::OK),
                    _ => None,
                };
                let lvl = match (hb_level, p.health_level) {
                    (Some(a), Some(b)) => Some(a.max(b)),
                    (a, b) => a.or(b),
                };
                json!({
                    "name": name,
                    "level": lvl.map_or("unknown", level::name),
                    "state": hb.map_or("no heartbeat", |s| state::name(s.state)),
                    "pid": hb.map(|s| s.pid),
                    "heartbeat_age_ms": age_ns.map(|a| a as f64 * 1e-6),
                    "cpu_pct": hb.filter(|s| s.uptime_ns > 0)
                        .map(|s| 100.0 * s.cpu_ns as f64 / s.uptime_ns as f64),
                    "last_health": p.health,
                })
            })
            .collect();
        json!({
            "event": "status",
            "pipeline": self.pipeline,
            "host": self.host,
            "session": self.session,
            "bridge_started_unix_ms": self.started_unix_ms,
            "ended": self.ended,
            "processes": processes,
            "last_event_seq": self.last_event_seq,
            "last_event": self.last_event,
            "alarms_forwarded": self.alarms_out,
            "health_forwarded": self.health_out,
        })
    }
}

/// A session id: 16 hex digits from the process's randomly seeded hasher, the pid and
/// the time, so a restarted bridge is a new session.
fn session_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u32(std::process::id());
    h.write_u64(monotonic_ns());
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    format!("{:016x}", h.finish())
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// Adds the envelope (pipeline, host, session, bridge_seq) to a record's JSON object;
/// `bridge_seq` is null for an event this session never sent live (found in history).
fn envelope(mut v: Value, sh: &Shared, bridge_seq: Option<u64>) -> Value {
    if let Some(o) = v.as_object_mut() {
        o.insert("pipeline".into(), json!(sh.pipeline));
        o.insert("host".into(), json!(sh.host));
        o.insert("session".into(), json!(sh.session));
        o.insert("bridge_seq".into(), json!(bridge_seq));
    }
    v
}

fn alarm_value(m: &AlarmMsg) -> Result<Value> {
    let mut v = if m.kind == alarm_kind::END_OF_STREAM {
        json!({ "event": "end_of_stream", "k": m.k })
    } else {
        serde_json::to_value(alarm_record(m))?
    };
    if let Some(o) = v.as_object_mut() {
        o.insert("event_seq".into(), json!(m.event_seq));
        o.insert("t_pub_mono_ns".into(), json!(m.t_pub_ns));
    }
    Ok(v)
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.config.as_deref())?;
    let bc = setup.config.bridge.clone();
    let start_ns = monotonic_ns();
    let keys = Keys::new(&bc.key_prefix, &args.name);
    let bus = Bus::open(&args.name, "bridge")?;
    let alarm_sub = bus::subscriber(&bus.alarms()?, "alarms")?;
    let health_sub = bus::subscriber(&bus.health()?, "health")?;
    // Notified on every alarm and health publish.
    let wake = bus::listener(&bus.event("alarms")?, "alarms")?;
    let status_subs = PROCESSES[..6]
        .iter()
        .map(|p| {
            bus.status(p.name())
                .and_then(|t| bus::subscriber(&t, p.name()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut hb = Heartbeat::new(&bus, "bridge", role::BRIDGE, 0)?;

    let shared = Arc::new(Mutex::new(Shared {
        pipeline: args.name.clone(),
        host: crate::hostname(),
        session: session_id(),
        started_unix_ms: unix_ms(),
        deadline_ns: setup.config.pipeline.health_deadline_ms.max(1) * 1_000_000,
        history: bc.history,
        recent: VecDeque::new(),
        last_event: None,
        last_event_seq: None,
        processes: PROCESSES
            .iter()
            .map(|n| (n.to_string(), ProcView::default()))
            .collect(),
        ended: false,
        alarms_out: 0,
        health_out: 0,
    }));
    let lock = || shared.lock().unwrap_or_else(|e| e.into_inner());

    let zconf = crate::session_config(bc.mode, &bc.connect, &bc.listen, bc.scouting, "bridge.")?;
    let session = crate::open(zconf).with_context(|| {
        format!(
            "bridge of pipeline `{}` (connect {:?}, listen {:?})",
            args.name, bc.connect, bc.listen
        )
    })?;
    let zerr = |what: &str| {
        let what = what.to_string();
        move |e: zenoh::Error| anyhow!("zenoh: {what}: {e}")
    };
    let alarm_pub = session
        .declare_publisher(keys.alarms.clone())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr("declare the alarm publisher"))?;
    let health_pub = session
        .declare_publisher(keys.health.clone())
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(zerr("declare the health publisher"))?;
    let bridge_pub = session
        .declare_publisher(keys.bridge.clone())
        .congestion_control(CongestionControl::Drop)
        .wait()
        .map_err(zerr("declare the bridge announcement"))?;
    let recent_key = keys.recent.clone();
    let sh = Arc::clone(&shared);
    let _recent_q = session
        .declare_queryable(keys.recent.clone())
        .callback(move |q| {
            let body = {
                let s = sh.lock().unwrap_or_else(|e| e.into_inner());
                Value::Array(s.recent.iter().cloned().collect()).to_string()
            };
            if let Err(e) = q.reply(recent_key.clone(), body).wait() {
                tracing::warn!("reply to a recent-alarms query: {e}");
            }
        })
        .wait()
        .map_err(zerr("declare the recent-alarms queryable"))?;
    let status_key = keys.status.clone();
    let sh = Arc::clone(&shared);
    let _status_q = session
        .declare_queryable(keys.status.clone())
        .callback(move |q| {
            let body = sh.lock().unwrap_or_else(|e| e.into_inner()).status();
            if let Err(e) = q.reply(status_key.clone(), body.to_string()).wait() {
                tracing::warn!("reply to a status query: {e}");
            }
        })
        .wait()
        .map_err(zerr("declare the status queryable"))?;
    tracing::info!(
        "bridge of `{}` on zenoh {} (session {})",
        args.name,
        session.zid(),
        lock().session
    );
    hb.set_state(state::RUNNING);

    let mut alarm_seq = 0u64;
    let mut health_seq = 0u64;
    let mut announce_seq = 0u64;
    let mut announce_ns = 0u64;
    let mut ended_ns: Option<u64> = None;
    let mut cleanup_ns = start_ns;
    loop {
        let stopping = shutdown.requested();
        update_connections(&alarm_sub);
        update_connections(&health_sub);
        // Alarms: live (published after we started) or history (for queries only).
        while let Some(m) = receive::<AlarmMsg>(&alarm_sub)? {
            hb.status.samples_in += 1;
            let live = m.t_pub_ns >= start_ns;
            let v = alarm_value(&m)?;
            let eos = m.kind == alarm_kind::END_OF_STREAM;
            let out = {
                let mut s = lock();
                let out = envelope(v, &s, live.then_some(alarm_seq));
                if !eos {
                    s.remember(&out);
                }
                if eos {
                    s.ended = true;
                }
                if live {
                    s.alarms_out += 1;
                }
                out
            };
            if eos {
                ended_ns.get_or_insert(monotonic_ns());
            }
            if !live {
                continue;
            }
            alarm_seq += 1;
            match alarm_pub.put(out.to_string()).wait() {
                Ok(()) => hb.status.samples_out += 1,
                Err(e) => {
                    hb.status.lost += 1;
                    tracing::warn!("zenoh: publish alarm {}: {e}", m.event_seq);
                }
            }
            hb.status.last_seq = m.event_seq;
        }
        while let Some(h) = receive::<HealthMsg>(&health_sub)? {
            let rec = serde_json::to_value(health_record(&h))?;
            let live = h.t_mono_ns >= start_ns;
            let out = {
                let mut s = lock();
                let out = envelope(rec, &s, live.then_some(health_seq));
                let name = out["process"].as_str().unwrap_or("").to_string();
                if let Some(p) = s.processes.get_mut(&name) {
                    p.health = Some(out.clone());
                    p.health_level = Some(h.level);
                }
                if live {
                    s.health_out += 1;
                }
                out
            };
            if live {
                health_seq += 1;
                if let Err(e) = health_pub.put(out.to_string()).wait() {
                    tracing::warn!("zenoh: publish health: {e}");
                }
            }
        }
        let now = monotonic_ns();
        {
            let mut s = lock();
            for (i, sub) in status_subs.iter().enumerate() {
                update_connections(sub);
                while let Some(st) = receive(sub)? {
                    if let Some(p) = s.processes.get_mut(PROCESSES[i].name()) {
                        p.heartbeat = Some(st);
                        p.heard_ns = now;
                    }
                }
            }
            if let Some(p) = s.processes.get_mut("bridge") {
                p.heartbeat = Some(hb.status);
                p.heard_ns = now;
            }
        }
        if now.saturating_sub(announce_ns) >= ANNOUNCE_MS * 1_000_000 || stopping {
            announce_ns = now;
            let msg = {
                let s = lock();
                envelope(
                    json!({
                        "event": "bridge",
                        "last_event_seq": s.last_event_seq,
                        "ended": s.ended,
                        "alarms_forwarded": s.alarms_out,
                        "started_unix_ms": s.started_unix_ms,
                    }),
                    &s,
                    Some(announce_seq),
                )
            };
            announce_seq += 1;
            if let Err(e) = bridge_pub.put(msg.to_string()).wait() {
                tracing::warn!("zenoh: announce: {e}");
            }
        }
        if now.saturating_sub(cleanup_ns) > 1_000_000_000 {
            cleanup_ns = now;
            bus.cleanup_dead_nodes();
        }
        hb.tick();
        if stopping || ended_ns.is_some_and(|t| now.saturating_sub(t) > LINGER_MS * 1_000_000) {
            break;
        }
        bus::wait(&wake, Duration::from_millis(qos::POLL_MS))?;
    }
    hb.set_state(if ended_ns.is_some() {
        state::DONE
    } else {
        state::RUNNING
    });
    // What was put is in the transmission queues: close flushes them.
    let _ = session.close().wait();
    Ok(())
}
