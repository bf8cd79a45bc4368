//! The bridge process: one pipeline's alarm and health events, from the iceoryx2 bus to
//! Zenoh.
//!
//! An event the aggregator published before this bridge started (`t_pub_ns` older than
//! the bridge) is one the bus's history hands a restarted bridge: it goes into the
//! `recent` store for queries, not out live, so a remote reader that missed it while the
//! bridge was down sees the gap in `event_seq` and fetches it, in order, once.

use crate::operator::ActionRecorder;
use crate::Keys;
use anyhow::{anyhow, Context, Result};
use serde_json::{json, Value};
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::{
    alarm_kind, level, operator_action, qos, role, state, text_field, AlarmMsg, Bus, HealthMsg,
    Heartbeat, OperatorMsg, Process, ProcessStatus, Shutdown,
};
use tms_config::Config;
use tms_records::health_record;
use tms_records::journal::entry;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

#[derive(clap::Args, serde::Serialize, Debug, Clone, PartialEq)]
pub struct Args {
    #[command(flatten)]
    #[serde(flatten)]
    pub pipeline: tms_bus_schema::process::PipelineArgs,
    /// Append the operator actions desks send over the fleet (ack, shelve, unshelve) to
    /// this JSON-lines file, synced before the desk gets its receipt: the hand-off to
    /// the rig's alarm journal. Without it the bridge refuses them.
    #[arg(long, value_name = "FILE")]
    pub operator_log: Option<std::path::PathBuf>,
}

impl Args {
    /// What the bridge would refuse before it runs: its configuration, its Zenoh
    /// settings and certificate files.
    pub fn check(&self) -> Result<()> {
        let setup = Config::load(self.pipeline.config.as_deref())?;
        zenoh_config(&setup.config)?;
        Ok(())
    }
}

/// The bridge's Zenoh configuration, from `[bridge]` and `[fleet]`.
fn zenoh_config(c: &Config) -> Result<zenoh::Config> {
    crate::link::zenoh_config(&link(c))
}

fn link(c: &Config) -> crate::link::Link<'_> {
    crate::link::Link {
        role: c.bridge.mode.into(),
        connect: &c.bridge.connect,
        listen: &c.bridge.listen,
        scouting: c.bridge.scouting,
        tls: c.fleet.tls.as_ref(),
        acl: None,
        connect_key: "bridge.connect",
        listen_key: "bridge.listen",
    }
}

#[cfg(test)]
mod args_tests {
    use super::*;
    #[test]
    fn the_rendered_command_line_parses_back_into_the_same_args() {
        let args = Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "fleet-a".into(),
                config: Some("/etc/tms-fdd/config.toml".into()),
            },
            operator_log: Some("/var/lib/tms-fdd/operator-actions.jsonl".into()),
        };
        let argv = tms_bus_schema::to_argv(&args).unwrap();
        assert_eq!(tms_bus_schema::from_argv::<Args>(&argv).unwrap(), args);
    }
}

/// The processes whose heartbeats and health the status query reports: the pipeline's six
/// and the bridge (a live view is local: not reported over the fleet).
const PROCESSES: [Process; 7] = [
    Process::Source,
    Process::Worker(1),
    Process::Worker(2),
    Process::Worker(3),
    Process::Worker(4),
    Process::Aggregator,
    Process::Bridge,
];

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
                    (Some(s), Some(a)) if a > s.stale_after_ns(self.deadline_ns) => {
                        Some(level::STALE)
                    }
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

/// An event of the alarm service as JSON: its journal line (every event the
/// aggregator journals, the alarm lifecycle's and its health changes too), or the end
/// of the stream.
fn alarm_value(m: &AlarmMsg, pipeline: &str) -> Result<Value> {
    let mut v = match entry(m, pipeline) {
        Some(e) => e.to_value(),
        None if m.kind == alarm_kind::END_OF_STREAM => {
            json!({ "event": "end_of_stream", "k": m.k })
        }
        None => json!({ "event": "unknown", "kind": m.kind, "k": m.k }),
    };
    if let Some(o) = v.as_object_mut() {
        o.insert("event_seq".into(), json!(m.event_seq));
        o.insert("t_pub_mono_ns".into(), json!(m.t_pub_ns));
    }
    Ok(v)
}

/// Operator actions received and not yet recorded, at most.
const OPERATOR_QUEUE: usize = 64;

/// An operator action as received: its key and payload.
type Received = (String, Vec<u8>);

/// The bridge's Zenoh side: its publishers, the queryables answering from `Shared`, and
/// the operator actions desks send (queued for the main loop, which records them).
struct Outbound<'a> {
    alarms: zenoh::pubsub::Publisher<'a>,
    health: zenoh::pubsub::Publisher<'a>,
    announce: zenoh::pubsub::Publisher<'a>,
    receipts: zenoh::pubsub::Publisher<'a>,
    _recent: zenoh::query::Queryable<()>,
    _status: zenoh::query::Queryable<()>,
    _operator: zenoh::pubsub::Subscriber<()>,
    operator: std::sync::mpsc::Receiver<Received>,
}

fn zerr(what: &str) -> impl Fn(zenoh::Error) -> anyhow::Error + '_ {
    move |e| anyhow!("zenoh: {what}: {e}")
}

impl<'a> Outbound<'a> {
    fn declare(
        session: &'a zenoh::Session,
        keys: &Keys,
        shared: &Arc<Mutex<Shared>>,
    ) -> Result<Self> {
        let publisher = |key: &str, cc: CongestionControl, what: &str| {
            session
                .declare_publisher(key.to_string())
                .congestion_control(cc)
                .wait()
                .map_err(zerr(what))
        };
        let alarms = publisher(
            &keys.alarms,
            CongestionControl::Block,
            "declare the alarm publisher",
        )?;
        let health = publisher(
            &keys.health,
            CongestionControl::Drop,
            "declare the health publisher",
        )?;
        let announce = publisher(
            &keys.bridge,
            CongestionControl::Drop,
            "declare the bridge announcement",
        )?;
        let answer = |key: &str, body: fn(&Shared) -> String, what: &'static str| {
            let (reply_key, sh) = (key.to_string(), Arc::clone(shared));
            session
                .declare_queryable(key.to_string())
                .callback(move |q| {
                    let text = body(&sh.lock().unwrap_or_else(|e| e.into_inner()));
                    if let Err(e) = q.reply(reply_key.clone(), text).wait() {
                        tracing::warn!("reply to a {what} query: {e}");
                    }
                })
                .wait()
                .map_err(zerr(what))
        };
        let recent = |s: &Shared| Value::Array(s.recent.iter().cloned().collect()).to_string();
        let receipts = publisher(
            &keys.actions,
            CongestionControl::Block,
            "declare the operator-action receipts",
        )?;
        // Bounded: a desk that floods actions faster than they are synced loses the
        // excess (it gets no receipt and resends), the bridge's memory does not grow.
        let (tx, operator) = std::sync::mpsc::sync_channel::<Received>(OPERATOR_QUEUE);
        let sub = session
            .declare_subscriber(keys.operator.clone())
            .callback(move |s| {
                let item = (s.key_expr().to_string(), s.payload().to_bytes().to_vec());
                if let Err(std::sync::mpsc::TrySendError::Full((key, _))) = tx.try_send(item) {
                    tracing::warn!("operator action on {key} dropped: {OPERATOR_QUEUE} are waiting to be recorded");
                }
            })
            .wait()
            .map_err(zerr("subscribe to operator actions"))?;
        Ok(Self {
            alarms,
            health,
            announce,
            receipts,
            _recent: answer(&keys.recent, recent, "recent-alarms")?,
            _status: answer(&keys.status, |s| s.status().to_string(), "status")?,
            _operator: sub,
            operator,
        })
    }
}

/// The bridge's bus side and its counters.
struct Inbound {
    alarms: bus::Sub<AlarmMsg>,
    health: bus::Sub<HealthMsg>,
    /// Notified on every alarm and health publish.
    wake: bus::Lis,
    status: Vec<bus::Sub<ProcessStatus>>,
    hb: Heartbeat,
    /// The pipeline's name, in each event's journal line.
    pipeline: String,
    start_ns: u64,
    alarm_seq: u64,
    health_seq: u64,
    /// When the end of the stream came through.
    ended_ns: Option<u64>,
}

impl Inbound {
    fn open(bus: &Bus, start_ns: u64) -> Result<Self> {
        let status = PROCESSES[..6]
            .iter()
            .map(|p| {
                bus.status(p.name())
                    .and_then(|t| bus::subscriber(&t, p.name()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            alarms: bus::subscriber(&bus.alarms()?, "alarms")?,
            health: bus::subscriber(&bus.health()?, "health")?,
            wake: bus::listener(&bus.event("alarms")?, "alarms")?,
            status,
            hb: Heartbeat::new(bus, "bridge", role::BRIDGE, 0)?,
            pipeline: bus.pipeline.clone(),
            start_ns,
            alarm_seq: 0,
            health_seq: 0,
            ended_ns: None,
        })
    }

    /// Alarms: live (published after we started) out on Zenoh, and every one kept for
    /// queries (history included).
    fn forward_alarms(&mut self, shared: &Mutex<Shared>, out: &Outbound) -> Result<()> {
        update_connections(&self.alarms);
        while let Some(m) = receive::<AlarmMsg>(&self.alarms)? {
            self.hb.status.samples_in += 1;
            let live = m.t_pub_ns >= self.start_ns;
            let eos = m.kind == alarm_kind::END_OF_STREAM;
            let v = alarm_value(&m, &self.pipeline)?;
            let msg = {
                let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
                let msg = envelope(v, &s, live.then_some(self.alarm_seq));
                if eos {
                    s.ended = true;
                } else {
                    s.remember(&msg);
                }
                s.alarms_out += u64::from(live);
                msg
            };
            if eos {
                self.ended_ns.get_or_insert(monotonic_ns());
            }
            if !live {
                continue;
            }
            self.alarm_seq += 1;
            match out.alarms.put(msg.to_string()).wait() {
                Ok(()) => self.hb.status.samples_out += 1,
                Err(e) => {
                    self.hb.status.lost += 1;
                    tracing::warn!("zenoh: publish alarm {}: {e}", m.event_seq);
                }
            }
            self.hb.status.last_seq = m.event_seq;
        }
        Ok(())
    }

    /// Health events: the last one per process kept for status queries, live ones out.
    fn forward_health(&mut self, shared: &Mutex<Shared>, out: &Outbound) -> Result<()> {
        update_connections(&self.health);
        while let Some(h) = receive::<HealthMsg>(&self.health)? {
            let rec = serde_json::to_value(health_record(&h))?;
            // The aggregator's own health changes are journaled: they go out with the
            // alarms (reliable, in event_seq order); kept here for status queries only.
            let live = h.t_mono_ns >= self.start_ns && h.reporter != role::AGGREGATOR;
            let msg = {
                let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
                let msg = envelope(rec, &s, live.then_some(self.health_seq));
                let name = msg["process"].as_str().unwrap_or("").to_string();
                if let Some(p) = s.processes.get_mut(&name) {
                    p.health = Some(msg.clone());
                    p.health_level = Some(h.level);
                }
                s.health_out += u64::from(live);
                msg
            };
            if live {
                self.health_seq += 1;
                if let Err(e) = out.health.put(msg.to_string()).wait() {
                    tracing::warn!("zenoh: publish health: {e}");
                }
            }
        }
        Ok(())
    }

    /// The heartbeats of the pipeline's processes (and our own), for status queries.
    fn record_heartbeats(&self, shared: &Mutex<Shared>, now_ns: u64) -> Result<()> {
        let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
        for (i, sub) in self.status.iter().enumerate() {
            update_connections(sub);
            while let Some(st) = receive(sub)? {
                if let Some(p) = s.processes.get_mut(PROCESSES[i].name()) {
                    p.heartbeat = Some(st);
                    p.heard_ns = now_ns;
                }
            }
        }
        if let Some(p) = s.processes.get_mut("bridge") {
            p.heartbeat = Some(self.hb.status);
            p.heard_ns = now_ns;
        }
        Ok(())
    }
}

/// Records the operator actions received since the last call, answers each, and hands
/// each newly recorded one to the aggregator's operator service as a request from
/// `desk:<name>` (it acts on it and journals it, as for `launcher ack` on the rig).
fn record_actions(
    out: &Outbound,
    recorder: &mut ActionRecorder,
    to_aggregator: &bus::OperatorSender,
) {
    while let Ok((key, payload)) = out.operator.try_recv() {
        let receipt = recorder.handle(&key, &payload);
        let text = serde_json::to_string(&receipt).unwrap_or_default();
        if let Err(e) = out.receipts.put(text).wait() {
            tracing::warn!("zenoh: operator-action receipt: {e}");
        }
    }
    for a in recorder.take_recorded() {
        if let Err(e) = to_aggregator.send(operator_msg(&a)) {
            tracing::warn!("operator action {} not handed to the aggregator: {e}", a.id);
        }
    }
}

/// A desk's action as the aggregator's request: its id hashed to the request number,
/// the desk's certificate name as the user.
fn operator_msg(a: &tms_records::operator::OperatorAction) -> OperatorMsg {
    use std::hash::{Hash, Hasher};
    use tms_records::operator::ActionKind;
    let mut h = std::collections::hash_map::DefaultHasher::new();
    (&a.desk, &a.id).hash(&mut h);
    let action = match a.action {
        ActionKind::Ack => operator_action::ACK,
        ActionKind::Shelve => operator_action::SHELVE,
        ActionKind::Unshelve => operator_action::UNSHELVE,
    };
    OperatorMsg {
        request: h.finish(),
        action,
        fault: a.fault,
        duration_s: a.shelve_s.unwrap_or(f64::NAN),
        t_wall_ns: a.sent_unix_ms.saturating_mul(1_000_000),
        user: text_field(&crate::acl::desk_cn(&a.desk)),
        // Cut at the field's size, on a character boundary.
        comment: text_field(a.comment.as_deref().unwrap_or_default()),
        ..OperatorMsg::default()
    }
}

/// The bridge's announcement on `.../bridge`: alive, how far it forwarded.
fn announce(shared: &Mutex<Shared>, out: &Outbound, seq: u64) {
    let msg = {
        let s = shared.lock().unwrap_or_else(|e| e.into_inner());
        envelope(
            json!({
                "event": "bridge",
                "last_event_seq": s.last_event_seq,
                "ended": s.ended,
                "alarms_forwarded": s.alarms_out,
                "started_unix_ms": s.started_unix_ms,
            }),
            &s,
            Some(seq),
        )
    };
    if let Err(e) = out.announce.put(msg.to_string()).wait() {
        tracing::warn!("zenoh: announce: {e}");
    }
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.pipeline.config.as_deref())?;
    let bc = setup.config.bridge.clone();
    let start_ns = monotonic_ns();
    let keys = Keys::new(&bc.key_prefix, &args.pipeline.name);
    let bus = Bus::open(&args.pipeline.name, "bridge")?;
    let mut inbound = Inbound::open(&bus, start_ns)?;
    let to_aggregator = bus::OperatorSender::open(&bus)?;
    let shared = Arc::new(Mutex::new(Shared {
        pipeline: args.pipeline.name.clone(),
        host: crate::hostname(),
        session: crate::random_id(),
        started_unix_ms: unix_ms(),
        deadline_ns: setup.config.pipeline.health_deadline_ns(),
        history: bc.history,
        recent: VecDeque::new(),
        last_event: None,
        last_event_seq: None,
        processes: PROCESSES
            .iter()
            .map(|p| (p.name().to_string(), ProcView::default()))
            .collect(),
        ended: false,
        alarms_out: 0,
        health_out: 0,
    }));
    let zconf = zenoh_config(&setup.config)?;
    let tls = link(&setup.config).uses_tls();
    let session = crate::open(zconf).with_context(|| {
        format!(
            "bridge of pipeline `{}` (connect {:?}, listen {:?})",
            args.pipeline.name, bc.connect, bc.listen
        )
    })?;
    let out = Outbound::declare(&session, &keys, &shared)?;
    let id = shared.lock().map(|s| s.session.clone()).unwrap_or_default();
    let mut recorder =
        ActionRecorder::new(&args.pipeline.name, &id, tls, args.operator_log.clone());
    tracing::info!(
        "bridge of `{}` on zenoh {} (session {id}, {}); operator actions on {} {}",
        args.pipeline.name,
        session.zid(),
        if tls { "TLS" } else { "plain TCP" },
        keys.operator,
        match &args.operator_log {
            Some(p) => format!("recorded in {}", p.display()),
            None => "refused (no --operator-log)".into(),
        }
    );
    inbound.hb.set_state(state::RUNNING);
    let (mut announce_seq, mut announce_ns, mut cleanup_ns) = (0u64, 0u64, start_ns);
    loop {
        let stopping = shutdown.requested();
        inbound.forward_alarms(&shared, &out)?;
        inbound.forward_health(&shared, &out)?;
        record_actions(&out, &mut recorder, &to_aggregator);
        let now = monotonic_ns();
        inbound.record_heartbeats(&shared, now)?;
        if now.saturating_sub(announce_ns) >= ANNOUNCE_MS * 1_000_000 || stopping {
            announce_ns = now;
            announce(&shared, &out, announce_seq);
            announce_seq += 1;
        }
        if now.saturating_sub(cleanup_ns) > 1_000_000_000 {
            cleanup_ns = now;
            bus.cleanup_dead_nodes();
        }
        inbound.hb.tick();
        let lingered = inbound
            .ended_ns
            .is_some_and(|t| now.saturating_sub(t) > LINGER_MS * 1_000_000);
        if stopping || lingered {
            break;
        }
        bus::wait(&inbound.wake, Duration::from_millis(qos::POLL_MS))?;
    }
    let ended = inbound.ended_ns.is_some();
    inbound
        .hb
        .set_state(if ended { state::DONE } else { state::RUNNING });
    drop(out);
    // What was put is in the transmission queues: close flushes them.
    let _ = session.close().wait();
    Ok(())
}
