//! The aggregator: the detector of MODEL.md 6 on the four live residual streams.
//!
//! It aligns the streams by sequence number ([`align`]) and feeds the library's
//! `Detector::decide`, the same call `launcher diagnose` makes, so the live pipeline and
//! the offline diagnosis give the same events for the same data. The aggregator owns
//! each fault's alarm (`tms_alarms::AlarmBoard`: acknowledged, shelved, out of service,
//! chattering, flood) and takes operators' requests from the operator service. Every
//! event (detection, its health changes, operator actions, the lifecycle's own) is
//! appended to the event journal ([`journal`], synced before it is published) and
//! published on the alarm service. [`watch`] tells the health of the source and the
//! workers; credit flow control keeps the source within the buffers. The loop here only
//! moves messages between the bus and these parts.

use anyhow::{Context, Result};
use chores::{Chores, Housekeeping};
use serde::Serialize;
use std::collections::VecDeque;
use std::time::Duration;
use tms_alarms::{Action, AlarmBoard, AlarmState, Notice, RunId, ShelveEnd};
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::iceoryx2::prelude::PortFactory;
use tms_bus_schema::process::Process;
use tms_bus_schema::sched::RealTime;
use tms_bus_schema::tap::{self, Tap};
use tms_bus_schema::{
    alarm_kind, flags, health_reason, level, operator_action, qos, role, state, AlarmMsg,
    AlarmsRead, Bus, Credit, HealthMsg, Heartbeat, ObserverFrame, OperatorMsg, ProcessStatus,
    ResidualMsg, Shutdown,
};
use tms_config::{Config, Setup};
use tms_detection::{Detector, EventKind, Gap, ObserverSet, ThresholdSource};
use tms_records::{alarm_msg, journal::entry, process_name};

pub mod align;
mod args;
pub mod chores;
pub mod journal;
pub mod metrics;
pub mod persist;
pub mod watch;
use align::{Aligner, Next, Resume};
pub use args::Args;
pub use journal::{journal_files, newest_entry, JournalWriter};
pub use persist::{AggregatorState, StateFile};

/// UTC now [ns since 1970].
pub fn wall_ns() -> i128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128)
}

/// A new run id: now, and 10 bytes of the kernel's randomness (the time and pid if it
/// cannot be read).
pub fn new_run_id() -> RunId {
    use std::io::Read;
    let now = wall_ns();
    let mut random = [0u8; 10];
    let read = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut random));
    if read.is_err() {
        let fallback = (now as u64) ^ (u64::from(std::process::id()) << 32);
        random[..8].copy_from_slice(&fallback.to_le_bytes());
    }
    RunId::v7((now / 1_000_000) as u64, random)
}

/// Seconds of CLOCK_MONOTONIC: the alarm lifecycle's clock (shelves, chattering and
/// flood windows count real time, whatever the feed's pace).
fn monotonic_s() -> f64 {
    monotonic_ns() as f64 * 1e-9
}
use watch::{HealthChange, HealthWatch};

/// The source's heartbeat, heard within two heartbeat periods, is fresh and RUNNING.
fn source_running(bus: &Bus, deadline_ns: u64) -> Result<bool> {
    let sub = bus::subscriber(&bus.status("source")?, "status/source")?;
    let t0 = monotonic_ns();
    while monotonic_ns() - t0 < 2 * qos::HEARTBEAT_MS * 1_000_000 {
        update_connections(&sub);
        while let Some(st) = receive(&sub)? {
            if st.state == state::RUNNING
                && monotonic_ns().saturating_sub(st.heartbeat_ns) < deadline_ns
            {
                return Ok(true);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(false)
}

/// Latency percentiles [us] from a sample's publish time to the decision on it.
#[derive(Debug, Clone, Serialize, Default)]
pub struct LatencyUs {
    pub samples: u64,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

#[derive(Debug, Clone, Serialize, Default)]
pub struct Summary {
    pub samples: u64,
    pub lost: u64,
    /// Feed gaps, and how many of them were bridged (the others restarted the windows).
    pub gaps: u64,
    pub bridged_gaps: u64,
    /// Samples decided while the detector could not vote.
    pub not_armed_samples: u64,
    /// Detection events (raise, clear, estimate) of this run.
    pub events: u64,
    /// Events journaled in this run (detection, health, operator, lifecycle).
    pub journaled: u64,
    pub thresholds: Option<[f64; 4]>,
    pub latency_us: LatencyUs,
    pub wall_s: f64,
}

/// The aggregator's ports on the bus.
struct Ports {
    residuals: Vec<bus::Sub<ResidualMsg>>,
    wake: bus::Lis,
    alarms: bus::Pubsub<AlarmMsg>,
    alarm_pub: bus::Pub<AlarmMsg>,
    alarm_events: bus::Not,
    /// Its alarm readers' word that they read the end of the stream.
    alarms_read: bus::Sub<AlarmsRead>,
    credit_pub: bus::Pub<Credit>,
    credit_events: bus::Not,
    health_pub: bus::Pub<HealthMsg>,
    operator: bus::Sub<OperatorMsg>,
    /// The status topics of [`HealthWatch::PROCESSES`], in its order.
    status: Vec<bus::Sub<ProcessStatus>>,
    /// Decisions for a live view, decimated and lossy ([`tms_bus_schema::tap`]).
    tap: Tap<ObserverFrame>,
}

impl Ports {
    fn open(bus: &Bus) -> Result<Self> {
        let residuals = (1..=4)
            .map(|j| bus::subscriber(&bus.residuals(j)?, &format!("residuals/{j}")))
            .collect::<Result<Vec<_>, _>>()?;
        let status = HealthWatch::PROCESSES
            .iter()
            .map(|p| bus::subscriber(&bus.status(p.name())?, &format!("status/{}", p.name())))
            .collect::<Result<Vec<_>, _>>()?;
        let alarms = bus.alarms()?;
        Ok(Self {
            residuals,
            wake: bus::listener(&bus.event("residuals")?, "residuals")?,
            alarm_pub: bus::publisher(&alarms, "alarms")?,
            alarms,
            alarm_events: bus::notifier(&bus.event("alarms")?, "alarms")?,
            alarms_read: bus::subscriber(&bus.alarms_read()?, "alarms/read")?,
            credit_pub: bus::publisher(&bus.credit()?, "credit")?,
            credit_events: bus::notifier(&bus.event("credit")?, "credit")?,
            health_pub: bus::publisher(&bus.health()?, "health")?,
            operator: bus::subscriber(&bus.operator()?, "operator")?,
            status,
            tap: tap::observers(bus)?,
        })
    }

    /// Late subscribers (`launcher tail`, a source whose credit subscriber came up after
    /// the first credit) get the history, and a restarted worker's new publisher is seen.
    fn update(&self) {
        update_connections(&self.alarm_pub);
        update_connections(&self.credit_pub);
        for sub in &self.residuals {
            update_connections(sub);
        }
    }

    /// Appends what observer `j`'s stream holds to `out`.
    fn residuals_into(&self, j: usize, out: &mut Vec<ResidualMsg>) -> Result<()> {
        while let Some(r) = receive(&self.residuals[j])? {
            out.push(r);
        }
        Ok(())
    }

    fn credit(&self, processed: u64) -> Result<()> {
        bus::send(&self.credit_pub, Credit { processed })?;
        bus::notify(&self.credit_events);
        Ok(())
    }

    fn alarm(&self, msg: AlarmMsg) -> Result<()> {
        bus::send(&self.alarm_pub, msg)?;
        bus::notify(&self.alarm_events);
        Ok(())
    }

    /// The health message about `c`'s process.
    fn health_msg(c: &HealthChange, seq: u64, live: ObserverSet) -> HealthMsg {
        HealthMsg {
            t_mono_ns: monotonic_ns(),
            silent_ns: c.silent_ns,
            seq,
            role: c.role,
            index: c.index,
            pid: c.pid,
            level: c.level,
            reason: c.reason,
            reporter: role::AGGREGATOR,
            live: live.bits() as u32,
            ..HealthMsg::default()
        }
    }

    /// A health message on the health service, the launcher woken.
    fn send_health(&self, c: HealthMsg) {
        update_connections(&self.health_pub);
        let _ = bus::send(&self.health_pub, c);
        bus::notify(&self.alarm_events);
        if c.level != level::OK {
            tracing::warn!(
                "health: {} {} ({}), silent {:.0} ms",
                process_name(c.role, c.index),
                level::name(c.level),
                health_reason::name(c.reason),
                c.silent_ns as f64 * 1e-6
            );
        }
    }
}

/// The event of a lifecycle notice, at sample `k` (feed time `t_s`): a shelve that
/// ended by itself, chattering, a flood, or their ends.
pub fn notice_msg(n: Notice, board: &AlarmBoard, k: u64, t_s: f64) -> AlarmMsg {
    let policy = board.policy();
    let mut m = AlarmMsg {
        k,
        t_s,
        ..AlarmMsg::default()
    };
    match n {
        Notice::Unshelved { change, why } => {
            m.kind = match why {
                ShelveEnd::Expired => alarm_kind::SHELVE_EXPIRED,
                ShelveEnd::Cleared => alarm_kind::ONE_SHOT_CLEARED,
            };
            m.fault = change.fault as u32;
            m.from_state = change.from.code();
        }
        Notice::Chattering {
            fault,
            raises,
            started,
        } => {
            m.kind = match started {
                true => alarm_kind::CHATTERING,
                false => alarm_kind::CHATTERING_ENDED,
            };
            m.fault = fault as u32;
            m.count = raises as u32;
            m.duration_s = policy.chatter_window_s;
            m.announced = u32::from(board.announcing(fault));
        }
        Notice::Flood { alarms, started } => {
            m.kind = match started {
                true => alarm_kind::FLOOD,
                false => alarm_kind::FLOOD_ENDED,
            };
            m.count = alarms as u32;
            m.duration_s = policy.flood_window_s;
        }
    }
    m.alarm_state = board.states().map(AlarmState::code);
    m
}

/// An operator's request as the lifecycle's action; None for an action this build does
/// not know.
fn action_of(r: &OperatorMsg) -> Option<Action> {
    Some(match r.action {
        operator_action::ACK => Action::Acknowledge,
        operator_action::SHELVE => Action::Shelve(r.duration_s.is_finite().then_some(r.duration_s)),
        operator_action::UNSHELVE => Action::Unshelve,
        operator_action::OUT_OF_SERVICE => Action::OutOfService,
        operator_action::IN_SERVICE => Action::InService,
        _ => return None,
    })
}

/// The calibration's thresholds, checked against the setup as every command checks it
/// (`Setup::calibration`), before anything is opened.
fn calibrated(args: &Args, setup: &Setup) -> Result<Option<ThresholdSource>> {
    let Some(p) = &args.calibration else {
        return Ok(None);
    };
    let checked = setup.calibration(p)?;
    for w in &checked.warnings {
        tracing::warn!("calibration {}: {w}", p.display());
    }
    Ok(Some(checked.source))
}

/// Where the thresholds come from: the calibration, a predecessor's baseline thresholds,
/// or this stream's baseline.
fn threshold_source(
    calibrated: Option<ThresholdSource>,
    baseline_samples: usize,
    saved: &AggregatorState,
) -> ThresholdSource {
    match (calibrated, saved.thresholds) {
        (Some(source), _) => source,
        (None, Some(thresholds)) => ThresholdSource::Fixed {
            thresholds,
            arm_at: 0,
        },
        (None, None) => ThresholdSource::Baseline {
            samples: baseline_samples,
        },
    }
}

/// The start handshake: every worker connected (its READY arrived), the expected alarm
/// subscribers and the recorder present. Returns the residuals that came early, or None
/// if a shutdown came first.
fn handshake(
    args: &Args,
    bus: &Bus,
    ports: &Ports,
    hb: &mut Heartbeat,
    shutdown: &Shutdown,
) -> Result<Option<[Vec<ResidualMsg>; 4]>> {
    hb.set_state(state::WAITING);
    let mut early: [Vec<ResidualMsg>; 4] = Default::default();
    let mut ready = [false; 4];
    let recorder = bus::subscriber(&bus.status("recorder")?, "status/recorder")?;
    let mut recorder_ready = !args.wait_recorder;
    loop {
        update_connections(&recorder);
        while let Some(st) = receive(&recorder)? {
            recorder_ready |= st.state == state::RUNNING;
        }
        if shutdown.requested() {
            return Ok(None);
        }
        for j in 0..4 {
            update_connections(&ports.residuals[j]);
            let before = early[j].len();
            ports.residuals_into(j, &mut early[j])?;
            ready[j] |= early[j][before..]
                .iter()
                .any(|r| r.flags & flags::READY != 0);
        }
        update_connections(&ports.alarm_pub);
        let subscribers = ports.alarms.dynamic_config().number_of_subscribers();
        if ready.iter().all(|r| *r) && recorder_ready && subscribers >= args.alarm_subscribers {
            return Ok(Some(early));
        }
        bus::wait(&ports.wake, Duration::from_millis(10))?;
        hb.tick();
    }
}

/// One run of the aggregator: the parts and the counters between them.
struct Aggregation {
    ports: Ports,
    detector: Detector,
    aligner: Aligner,
    watch: HealthWatch,
    journal: JournalWriter,
    board: AlarmBoard,
    run: RunId,
    pipeline: String,
    /// Operator requests already acted on (a requester repeats its request until the
    /// answer arrives).
    handled: VecDeque<u64>,
    /// The last sample decided and its feed time [s]: where non-detection events are.
    last_k: u64,
    last_t_s: f64,
    state_file: StateFile,
    hb: Heartbeat,
    deadline_ns: u64,
    detections: u64,
    journaled: u64,
    processed: u64,
    credited: u64,
    had_thresholds: bool,
    latency_us: hdrhistogram::Histogram<u64>,
    finished: bool,
    /// Feed gaps the observers stepped through (`Gap::Bridged`).
    bridged: u64,
    /// The detector could vote on the last sample decided.
    armed: bool,
    not_armed_samples: u64,
    /// What the streams held at the last drain (reused: no allocation per wake).
    received: Vec<ResidualMsg>,
    /// The Prometheus endpoint, where `[metrics] listen` is set.
    metrics: Option<metrics::Metrics>,
}

impl Aggregation {
    fn state(&self) -> AggregatorState {
        AggregatorState {
            next_seq: self.aligner.next_seq(),
            event_seq: self.journal.next_seq(),
            thresholds: self.detector.thresholds().map(|t| t.map(|x| x.threshold)),
            run: Some(self.run),
            board: self.board.clone(),
        }
    }

    /// Stamps an event (event_seq, wall and monotonic time, run, alarm states),
    /// journals it (synced), then publishes it.
    fn publish(&mut self, mut msg: AlarmMsg) -> Result<()> {
        let wall = wall_ns();
        msg.event_seq = self.journal.next_seq();
        msg.t_wall_ns = wall.max(0) as u64;
        msg.run = self.run.0;
        msg.alarm_state = self.board.states().map(AlarmState::code);
        msg.t_pub_ns = monotonic_ns();
        let line = entry(&msg, &self.pipeline)
            .with_context(|| format!("event kind {} has no journal name", msg.kind))?
            .to_line();
        self.journal.append(&line, msg.event_seq, wall)?;
        self.journaled += 1;
        if let Some(m) = &self.metrics {
            m.event(msg.kind);
            m.alarms(&self.board.states(), self.board.flood());
        }
        self.ports.alarm(msg)?;
        self.state_file.save(&self.state())
    }

    /// A health change: journaled and on the alarm service, then on the health service.
    fn health(&mut self, c: &HealthChange, seq: u64, live: ObserverSet) -> Result<()> {
        let h = Ports::health_msg(c, seq, live);
        self.publish(AlarmMsg {
            kind: alarm_kind::HEALTH,
            k: seq,
            t_s: self.last_t_s,
            health: h,
            ..AlarmMsg::default()
        })?;
        self.ports.send_health(h);
        Ok(())
    }

    /// What the alarm lifecycle reports beside the detector: journaled and published.
    fn notice(&mut self, n: Notice) -> Result<()> {
        let m = notice_msg(n, &self.board, self.last_k, self.last_t_s);
        match n {
            Notice::Chattering { started: true, .. } | Notice::Flood { started: true, .. } => {
                tracing::warn!("alarm lifecycle: {n:?}")
            }
            _ => tracing::info!("alarm lifecycle: {n:?}"),
        }
        self.publish(m)
    }

    /// Operators' requests: each acted on once, its outcome journaled and published
    /// (the requester waits for it).
    fn operator_requests(&mut self) -> Result<()> {
        while let Some(r) = receive::<OperatorMsg>(&self.ports.operator)? {
            if self.handled.contains(&r.request) {
                continue;
            }
            self.handled.push_back(r.request);
            if self.handled.len() > 64 {
                self.handled.pop_front();
            }
            let (Some(action), Some(kind)) = (action_of(&r), alarm_kind::of_action(r.action))
            else {
                tracing::warn!(
                    "operator request {}: unknown action {}",
                    r.request,
                    r.action
                );
                continue;
            };
            let fault = r.fault as usize;
            let from = self.board.alarm(fault).map_or(0, |a| a.state.code());
            let (refusal, notices) = match self.board.act(fault, action, monotonic_s()) {
                Ok((_, notices)) => (0, notices),
                Err(why) => (why.code(), Vec::new()),
            };
            self.publish(AlarmMsg {
                kind,
                k: self.last_k,
                t_s: self.last_t_s,
                fault: r.fault,
                from_state: from,
                refusal,
                request: r.request,
                duration_s: r.duration_s,
                uid: r.uid,
                user: r.user,
                comment: r.comment,
                ..AlarmMsg::default()
            })?;
            for n in notices {
                self.notice(n)?;
            }
        }
        Ok(())
    }

    /// Time passing: timed shelves end, chattering and floods end.
    fn tick_alarms(&mut self) -> Result<()> {
        for n in self.board.tick(monotonic_s()) {
            self.notice(n)?;
        }
        Ok(())
    }

    /// Takes in every residual waiting; true if any was queued.
    fn drain(&mut self, now_ns: u64) -> Result<bool> {
        let mut got = false;
        for j in 0..4 {
            self.ports.residuals_into(j, &mut self.received)?;
            let rx = self.aligner.receive(j, self.received.drain(..), now_ns);
            if rx.queued {
                got = true;
                self.watch.observer_data(j);
            }
            if let Some(from) = rx.rejoined_at {
                // Back in the vote: its window restarts and it votes once refilled.
                self.detector.restart_observer(j, from);
            }
        }
        Ok(got)
    }

    /// Decides every sample all live observers have delivered; publishes the events.
    fn decide_ready(&mut self) -> Result<()> {
        loop {
            let s = match self.aligner.pop() {
                Next::Sample(s) => s,
                Next::End => {
                    self.finished = true;
                    return Ok(());
                }
                Next::Wait => return Ok(()),
            };
            for j in s.restart.iter() {
                self.detector.restart_observer(j, s.seq);
            }
            let decision = self
                .detector
                .decide(s.seq, &s.r, s.present, || (s.magnitude, s.band));
            self.processed += 1;
            self.last_k = s.seq;
            self.last_t_s = s.t_s;
            self.note_gap(s.seq, s.t_s, decision.step.gap);
            self.armed = decision.step.armed;
            self.not_armed_samples += u64::from(!self.armed);
            if let Some(change) = self.watch.armed(self.armed) {
                self.health(&change, s.seq, s.present)?;
            }
            let now_ns = monotonic_ns();
            let latency_ns = now_ns.saturating_sub(s.t_pub_ns);
            let _ = self.latency_us.record(latency_ns.max(1000) / 1000);
            let th = self.detector.thresholds().map(|t| t.map(|x| x.threshold));
            if let Some(m) = &self.metrics {
                m.decision(&decision.step.m, th, self.armed, latency_ns as f64 * 1e-9);
            }
            let board = &self.board;
            self.ports.tap.offer(now_ns, || ObserverFrame {
                k: s.seq,
                t_s: s.t_s,
                m: decision.step.m,
                threshold: th.unwrap_or([f64::NAN; 4]),
                magnitude: s.magnitude,
                magnitude_band: s.band,
                above: (0..4)
                    .filter(|j| decision.step.above[*j])
                    .map(|j| 1 << j)
                    .sum(),
                armed: u32::from(decision.step.armed),
                live: s.present.bits() as u32,
                alarm_state: board.states().map(AlarmState::code),
            })?;
            for e in &decision.events {
                // Announced unless every alarm it changes (an estimate: it sizes) is
                // shelved or out of service; decided before the change, so the clear
                // of a one-shot-shelved alarm is not announced either.
                let about = match e.kind {
                    EventKind::Estimate => e.observers,
                    _ => e.changed,
                };
                let announced =
                    about.is_empty() || about.numbers().any(|f| self.board.announcing(f));
                let mut active = [false; 4];
                for f in e.observers.numbers() {
                    active[f - 1] = true;
                }
                let notices = self.board.observe(active, monotonic_s());
                let mut msg = alarm_msg(e, s.t_s, 0, 0);
                msg.announced = u32::from(announced);
                self.publish(msg)?;
                self.detections += 1;
                for n in notices {
                    self.notice(n)?;
                }
            }
            if !self.had_thresholds && self.detector.thresholds().is_some() {
                self.had_thresholds = true;
                self.state_file.save(&self.state())?;
            }
            let next_seq = self.aligner.next_seq();
            if next_seq - self.credited >= qos::CREDIT_EVERY {
                self.ports.credit(next_seq)?;
                self.credited = next_seq;
            }
        }
    }

    /// Reports a feed gap: bridged (the windows went on) or restarting (the detector
    /// re-arms once the observers have settled and a window has refilled).
    fn note_gap(&mut self, seq: u64, t_s: f64, gap: Gap) {
        match gap {
            Gap::None => {}
            Gap::Bridged { missing } => {
                self.bridged += 1;
                // A loss of data all the same: in the log at the default level.
                tracing::warn!(
                    "gap before seq {seq} (t = {t_s:.4} s): {missing} sample(s) missing, bridged"
                );
            }
            Gap::Restarted { missing } => {
                // Nobody could vote on them.
                self.not_armed_samples += missing;
                let rearm = self.detector.config().restart_rearm_after(missing);
                tracing::warn!(
                    "gap before seq {seq} (t = {t_s:.4} s): {missing} sample(s) missing, longer than [detection] max_bridged_gap_s: windows restart, the detector re-arms {rearm} samples on (the observers settle, and a transient model's rates where the gap was too long to bridge them, then a window refills)"
                );
            }
        }
    }

    /// Residuals in, decisions out, until nothing more can be decided now.
    fn step(&mut self, bus: &Bus) -> Result<()> {
        loop {
            let now = monotonic_ns();
            let got = self.drain(now)?;
            match self.aligner.resume(now, self.deadline_ns) {
                Resume::Waiting => return Ok(()),
                Resume::At { seq, .. } => {
                    self.detector.resume_at(seq);
                    tracing::info!("resumed at seq {seq}");
                    // Our predecessor died: say where we took over (the windows refill
                    // for one window before anyone votes).
                    let me = HealthChange {
                        role: role::AGGREGATOR,
                        index: 0,
                        pid: std::process::id(),
                        level: level::OK,
                        reason: health_reason::RECOVERED,
                        silent_ns: 0,
                    };
                    self.health(&me, seq, ObserverSet::EMPTY)?;
                }
                Resume::Done => {}
            }
            self.decide_ready()?;
            // An observer whose residuals stopped while others' wait: decided without
            // it rather than stall the pipeline (degraded isolation).
            let dropped = self.aligner.drop_silent(now, self.deadline_ns);
            for &(j, silent_ns) in &dropped {
                let change = self.watch.observer_silent(j, silent_ns);
                let seq = self.aligner.next_seq().saturating_sub(1);
                let live = self.aligner.live_set();
                self.health(&change, seq, live)?;
                bus.cleanup_dead_nodes();
            }
            let st = &mut self.hb.status;
            st.samples_in = self.processed;
            st.samples_out = self.processed;
            st.lost = self.aligner.lost();
            // Gaps in the feed: the detector restarts its windows and re-arms after one
            // (`Detector::step_live`).
            st.gaps = self.aligner.gaps();
            st.bridged_gaps = self.bridged;
            st.not_armed = u32::from(!self.armed);
            st.last_seq = self.aligner.next_seq().saturating_sub(1);
            st.lag = self.aligner.lag();
            if let Some(m) = &mut self.metrics {
                m.status(Process::Aggregator, st);
            }
            if self.finished || (!got && dropped.is_empty()) {
                return Ok(());
            }
        }
    }

    /// What the loop does once per wake period, after deciding.
    fn housekeep(&mut self, bus: &Bus, now_ns: u64, chores: Chores) -> Result<()> {
        update_connections(&self.ports.operator);
        self.operator_requests()?;
        self.tick_alarms()?;
        self.check_health(bus, now_ns)?;
        if chores.cleanup {
            bus.cleanup_dead_nodes();
        }
        if chores.repeat_credit {
            self.credited = self.aligner.next_seq();
            self.ports.credit(self.credited)?;
        }
        self.state_file.save_periodic(&self.state(), now_ns)?;
        self.hb.tick();
        Ok(())
    }

    /// How long to sleep when nothing wakes it: the wake period while data flows and for
    /// a deadline after it stopped (so a quiet feed is reported in time), then until the
    /// first heartbeat deadline of a watched process or its own heartbeat, at most an idle
    /// heartbeat period. Samples, operator requests and signals wake it at once.
    fn sleep(&self, decided_ns: u64, wake: Duration) -> Duration {
        let now = monotonic_ns();
        let wake_ns = wake.as_nanos() as u64;
        if now.saturating_sub(decided_ns) <= self.deadline_ns + wake_ns {
            return wake;
        }
        let watch = self
            .watch
            .next_deadline_ns()
            .map_or(u64::MAX, |t| t.saturating_sub(now));
        let own = self.hb.due_in().as_nanos() as u64;
        Duration::from_nanos(
            watch
                .min(own)
                .min(qos::IDLE_HEARTBEAT_MS * 1_000_000)
                .max(wake_ns),
        )
    }

    /// Heartbeats in, health changes out.
    fn check_health(&mut self, bus: &Bus, now_ns: u64) -> Result<()> {
        for (i, sub) in self.ports.status.iter().enumerate() {
            update_connections(sub);
            while let Some(st) = receive(sub)? {
                self.watch.status(i, &st, now_ns);
                if let Some(m) = &mut self.metrics {
                    m.status(HealthWatch::PROCESSES[i], &st);
                }
            }
        }
        let warming = self.detector.warming();
        let voting = ObserverSet::from_bits(self.aligner.live_set().bits() & !warming.bits());
        let changes = self
            .watch
            .tick(now_ns, warming, self.aligner.quiet_ns(now_ns));
        let seq = self.aligner.next_seq().saturating_sub(1);
        for c in &changes {
            self.health(c, seq, voting)?;
            if let Some(m) = &mut self.metrics {
                let p = HealthWatch::PROCESSES
                    .into_iter()
                    .find(|p| p.role_index() == (c.role, c.index));
                if let Some(p) = p {
                    m.health(p, c.level);
                }
            }
            if c.lost_liveness() {
                bus.cleanup_dead_nodes();
            }
        }
        Ok(())
    }

    /// The end: everything decided is credited (the source and workers may exit), the
    /// state saved, the end of the stream announced, the summary written; then it waits
    /// for its alarm readers to have read the end ([`Aggregation::await_end_read`]).
    fn finish(mut self, args: &Args, start_ns: u64, shutdown: &Shutdown) -> Result<()> {
        let next_seq = self.aligner.next_seq();
        self.ports.credit(next_seq)?;
        self.state_file.save(&self.state())?;
        let end = self.finished.then(|| AlarmMsg {
            event_seq: self.journal.next_seq(),
            run: self.run.0,
            k: self.processed,
            kind: alarm_kind::END_OF_STREAM,
            t_pub_ns: monotonic_ns(),
            ..AlarmMsg::default()
        });
        if let Some(end) = end {
            self.ports.alarm(end)?;
        }
        if let Some(path) = &args.summary {
            let summary = self.summary(start_ns);
            std::fs::write(path, serde_json::to_string_pretty(&summary)?)
                .with_context(|| format!("cannot write summary {}", path.display()))?;
        }
        self.hb.set_state(if self.finished {
            state::DONE
        } else {
            state::RUNNING
        });
        if let Some(end) = end {
            self.await_end_read(&end, args.alarm_subscribers, shutdown)?;
        }
        Ok(())
    }

    /// Stays until `readers` alarm readers said they read `end` (at most [`END_READ_WAIT`];
    /// a shutdown ends the wait). A publisher's samples go with it when it exits: a reader
    /// that had not connected to it yet (the launcher, starved of CPU while the replay ran
    /// at full speed) would lose every event and the end of the stream.
    fn await_end_read(
        &mut self,
        end: &AlarmMsg,
        readers: usize,
        shutdown: &Shutdown,
    ) -> Result<()> {
        let until_ns = monotonic_ns() + END_READ_WAIT.as_nanos() as u64;
        let mut read = 0;
        loop {
            // A `tail` that comes now still gets the history.
            update_connections(&self.ports.alarm_pub);
            update_connections(&self.ports.alarms_read);
            while let Some(r) = receive(&self.ports.alarms_read)? {
                read += usize::from(r.event_seq >= end.event_seq);
            }
            if read >= readers || shutdown.requested() {
                return Ok(());
            }
            if monotonic_ns() >= until_ns {
                tracing::warn!(
                    "the end of the stream was read by {read} of {readers} alarm reader(s) within {} s; exiting",
                    END_READ_WAIT.as_secs()
                );
                return Ok(());
            }
            bus::wait(&self.ports.wake, Duration::from_millis(qos::POLL_MS))?;
            self.hb.tick();
        }
    }

    fn summary(&self, start_ns: u64) -> Summary {
        let h = &self.latency_us;
        let q = |p: f64| h.value_at_quantile(p) as f64;
        Summary {
            samples: self.processed,
            lost: self.aligner.lost(),
            gaps: self.aligner.gaps(),
            bridged_gaps: self.bridged,
            not_armed_samples: self.not_armed_samples,
            events: self.detections,
            journaled: self.journaled,
            thresholds: self.detector.thresholds().map(|t| t.map(|x| x.threshold)),
            latency_us: LatencyUs {
                samples: h.len(),
                p50: q(0.5),
                p99: q(0.99),
                p999: q(0.999),
                max: h.max() as f64,
            },
            wall_s: (monotonic_ns() - start_ns) as f64 * 1e-9,
        }
    }
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.pipeline.config.as_deref())?;
    let deadline_ns = setup.config.pipeline.health_deadline_ns();
    let calibrated = calibrated(&args, &setup)?;
    let bus = Bus::open(&args.pipeline.name, "aggregator")?;
    let resume = args.resume || (args.resume_if_running && source_running(&bus, deadline_ns)?);
    let (state_file, saved) = StateFile::open(args.state.as_deref(), resume)?;
    let source = threshold_source(calibrated, setup.samples(args.baseline_s), &saved);
    let detector = Detector::new(&setup.detection, source)?;
    let active = match &args.alarm_log {
        Some(p) => p.clone(),
        None => tms_alarms::state_dir(|k| std::env::var_os(k), &args.pipeline.name)?
            .join(tms_alarms::journal::ACTIVE),
    };
    let journal = JournalWriter::open(&active, setup.config.journal.clone())?;
    let run = match (args.run, resume, saved.run) {
        (Some(r), _, _) => r,
        (None, true, Some(r)) => r,
        _ => new_run_id(),
    };
    let board = match resume {
        true => AlarmBoard::resumed(saved.board.clone(), setup.config.alarms.clone()),
        false => AlarmBoard::new(setup.config.alarms.clone()),
    };
    let ports = Ports::open(&bus)?;
    let mut hb = Heartbeat::new(&bus, "aggregator", role::AGGREGATOR, 0)?;
    let early = match resume {
        true => Default::default(),
        false => match handshake(&args, &bus, &ports, &mut hb, &shutdown)? {
            Some(early) => early,
            None => return Ok(()),
        },
    };
    let start_ns = monotonic_ns();
    let mut aligner = Aligner::new(saved.next_seq, resume, start_ns);
    for (j, msgs) in early.into_iter().enumerate() {
        aligner.receive(j, msgs, start_ns);
    }
    // Resumed: the last position our predecessor saved; the source holds the max.
    ports.credit(saved.next_seq)?;
    let mut agg = Aggregation {
        had_thresholds: detector.thresholds().is_some(),
        ports,
        detector,
        aligner,
        watch: HealthWatch::new(deadline_ns),
        journal,
        board,
        run,
        pipeline: args.pipeline.name.clone(),
        handled: VecDeque::new(),
        last_k: saved.next_seq.saturating_sub(1),
        last_t_s: 0.0,
        state_file,
        hb,
        deadline_ns,
        detections: 0,
        journaled: 0,
        processed: 0,
        credited: saved.next_seq,
        latency_us: hdrhistogram::Histogram::new_with_bounds(1, 600_000_000, 3)
            .context("latency histogram")?,
        finished: false,
        bridged: 0,
        armed: false,
        not_armed_samples: 0,
        received: Vec::with_capacity(qos::STREAM_BUFFER),
        metrics: match setup.config.metrics.listen {
            Some(addr) => Some(metrics::Metrics::serve(addr, &args.pipeline.name)?),
            None => None,
        },
    };
    let wake_ms = qos::POLL_MS.min(setup.config.pipeline.health_deadline_ns() / 5_000_000);
    let wake = Duration::from_millis(wake_ms.max(5));
    let mut housekeeping = Housekeeping::new(wake.as_nanos() as u64, start_ns);
    let rt = RealTime::enter(setup.config.pipeline.rt_priority, "aggregator");
    // Running once its loop runs as it will (under FIFO when asked).
    agg.hb.set_state(state::RUNNING);
    while !agg.finished && !shutdown.requested() {
        bus::wait(&agg.ports.wake, agg.sleep(housekeeping.decided_ns(), wake))?;
        let now = monotonic_ns();
        let due = housekeeping.due(now);
        if due {
            agg.ports.update();
        }
        let processed_before = agg.processed;
        agg.step(&bus)?;
        housekeeping.decided(agg.processed - processed_before, now);
        if due {
            agg.housekeep(&bus, now, housekeeping.chores(now))?;
        }
    }
    drop(rt);
    agg.finish(&args, start_ns, &shutdown)
}

/// How long an aggregator waits, after the end of the stream, for its alarm readers to say
/// they read it: a live reader does within one of its wake-ups.
const END_READ_WAIT: Duration = Duration::from_secs(10);

#[cfg(test)]
mod tests {
    use super::*;
    use tms_alarms::AlarmPolicy;

    /// Chattering and a flood, as the board reports them, become journal lines that
    /// say so.
    #[test]
    fn chattering_and_flood_are_journal_events() {
        let mut board = AlarmBoard::new(AlarmPolicy::default());
        let mut notices = Vec::new();
        for i in 0..12 {
            let t = i as f64 * 5.0;
            let mut on = [false; 4];
            on[i % 2] = true;
            notices.extend(board.observe(on, t));
            notices.extend(board.observe([false; 4], t + 1.0));
        }
        let events: Vec<String> = notices
            .iter()
            .map(|n| {
                let m = notice_msg(*n, &board, 10, 0.02);
                tms_records::journal::entry(&m, "p").unwrap().human()
            })
            .collect();
        assert!(
            events
                .iter()
                .any(|e| e.contains("CHATTERING pump-clog: 3 raises within 60 s")),
            "{events:#?}"
        );
        assert!(
            events
                .iter()
                .any(|e| e.contains("FLOOD 11 alarms within 600 s")),
            "{events:#?}"
        );
        let m = notice_msg(notices[0], &board, 10, 0.02);
        let e = tms_records::journal::entry(&m, "p").unwrap();
        assert_eq!(e.event, "chattering");
        assert_eq!((e.k, e.t), (10, 0.02));
    }
}
