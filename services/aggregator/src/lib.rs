//! The aggregator: the detector of MODEL.md 6 on the four live residual streams.
//!
//! It aligns the streams by sequence number and feeds the library's `Detector`, the same
//! code `launcher diagnose` runs, so the live pipeline and the offline diagnosis give the
//! same events for the same data. Each event is appended to the JSON-lines alarm log
//! (flushed and synced before it is published) and published on the alarm service.

use anyhow::{Context, Result};
use serde::Serialize;
use std::collections::VecDeque;
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;
use tms_bus_schema::bus::{self, receive, update_connections};
use tms_bus_schema::clock::monotonic_ns;
use tms_bus_schema::iceoryx2::prelude::PortFactory;
use tms_bus_schema::{
    alarm_kind, flags, health_reason, level, qos, role, state, AlarmMsg, Bus, Credit, HealthMsg,
    Heartbeat, ProcessStatus, ResidualMsg, Shutdown,
};
use tms_config::Config;
use tms_detection::{AlarmRecord, Detector, ObserverSet, ThresholdSource};
pub use tms_records::{alarm_msg, alarm_record, health_record, process_name, HealthRecord};

mod args;
pub use args::Args;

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

/// What a restarted aggregator needs from its predecessor, kept beside the alarm log.
#[derive(Debug, Clone, Serialize, serde::Deserialize, Default)]
pub struct AggregatorState {
    /// Every seq below this was decided.
    pub next_seq: u64,
    /// Events published so far (the next event's number).
    pub event_seq: u64,
    /// The baseline thresholds, once known.
    pub thresholds: Option<[f64; 4]>,
}

impl AggregatorState {
    fn load(path: &std::path::Path) -> Result<Option<Self>> {
        match std::fs::read_to_string(path) {
            Ok(t) => serde_json::from_str(&t)
                .map(Some)
                .with_context(|| format!("aggregator state {} is not valid", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
        }
    }

    /// Write-then-rename: a crash leaves the old state or the new, never half of one.
    fn save(&self, path: &std::path::Path) -> Result<()> {
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, serde_json::to_vec(self)?)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
    }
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
    pub events: u64,
    pub thresholds: Option<[f64; 4]>,
    pub latency_us: LatencyUs,
    pub wall_s: f64,
}

/// One process the aggregator watches (the source and the four workers): its last
/// heartbeat and its health level as last published.
struct Watch {
    name: String,
    role: u32,
    index: u32,
    sub: bus::Sub<ProcessStatus>,
    /// When its last heartbeat arrived (0: never heard).
    heard_ns: u64,
    state: u32,
    pid: u32,
    /// Heartbeat older than the deadline.
    hb_stale: bool,
    /// Worker: its residuals stopped while others' kept coming. Source: no data at all.
    data_silent: bool,
    level: u32,
}

impl Watch {
    fn level(&self) -> u32 {
        if self.hb_stale || (self.data_silent && self.role == role::WORKER) {
            level::STALE
        } else if self.data_silent {
            level::WARN
        } else {
            level::OK
        }
    }
}

/// Publishes health changes on the bus (and wakes the launcher with the alarm event).
struct HealthOut<'a> {
    publisher: bus::Pub<HealthMsg>,
    wake: &'a bus::Not,
}

impl HealthOut<'_> {
    fn publish(&self, w: &Watch, reason: u32, silent_ns: u64, seq: u64, live: ObserverSet) {
        self.publish_for(
            (w.role, w.index, w.pid),
            w.level,
            reason,
            silent_ns,
            seq,
            live,
        );
        tracing::warn!(
            "health: {} {} ({}), silent {:.0} ms",
            w.name,
            level::name(w.level),
            health_reason::name(reason),
            silent_ns as f64 * 1e-6
        );
    }

    /// A health message about process (role, index, pid).
    fn publish_for(
        &self,
        (role, index, pid): (u32, u32, u32),
        lvl: u32,
        reason: u32,
        silent_ns: u64,
        seq: u64,
        live: ObserverSet,
    ) {
        let msg = HealthMsg {
            t_mono_ns: monotonic_ns(),
            silent_ns,
            seq,
            role,
            index,
            pid,
            level: lvl,
            reason,
            reporter: role::AGGREGATOR,
            live: live.bits() as u32,
            ..HealthMsg::default()
        };
        update_connections(&self.publisher);
        let _ = bus::send(&self.publisher, msg);
        bus::notify(self.wake);
    }
}

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.config.as_deref())?;
    let deadline_ns = setup.config.pipeline.health_deadline_ms.max(1) * 1_000_000;
    let bus = Bus::open(&args.name, "aggregator")?;
    let resume = args.resume || (args.resume_if_running && source_running(&bus, deadline_ns)?);
    let saved = match (&args.state, resume) {
        (Some(p), true) => AggregatorState::load(p)?,
        _ => None,
    };
    if let (Some(p), false) = (&args.state, resume) {
        // A fresh run: a state left by another run means nothing here.
        let _ = std::fs::remove_file(p);
    }
    let source = match (&args.calibration, saved.as_ref().and_then(|s| s.thresholds)) {
        (Some(p), _) => {
            // The statistic of the config (paper, signed mean, CUSUM) with the
            // calibration's statistics, made with the same observer poles.
            let checked = setup.calibration(p)?;
            for w in &checked.warnings {
                tracing::warn!("calibration {}: {w}", p.display());
            }
            checked.source
        }
        (None, Some(thresholds)) => ThresholdSource::Fixed {
            thresholds,
            arm_at: 0,
        },
        (None, None) => ThresholdSource::Baseline {
            samples: args.baseline_samples,
        },
    };
    let mut detector = Detector::new(&setup.config.detection, source)?;
    if let Some(dir) = args.alarm_log.parent() {
        std::fs::create_dir_all(dir).ok();
    }
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&args.alarm_log)
        .with_context(|| format!("cannot open alarm log {}", args.alarm_log.display()))?;

    let mut subs = Vec::with_capacity(4);
    for j in 1..=4 {
        subs.push(bus::subscriber(
            &bus.residuals(j)?,
            &format!("residuals/{j}"),
        )?);
    }
    let events_in = bus::listener(&bus.event("residuals")?, "residuals")?;
    let alarms = bus.alarms()?;
    let alarm_pub = bus::publisher(&alarms, "alarms")?;
    let alarm_events = bus::notifier(&bus.event("alarms")?, "alarms")?;
    let credit_pub = bus::publisher(&bus.credit()?, "credit")?;
    let credit_events = bus::notifier(&bus.event("credit")?, "credit")?;
    let health = HealthOut {
        publisher: bus::publisher(&bus.health()?, "health")?,
        wake: &alarm_events,
    };
    let mut hb = Heartbeat::new(&bus, "aggregator", role::AGGREGATOR, 0)?;
    let mut watches = Vec::with_capacity(5);
    for (name, r, index) in [
        ("source", role::SOURCE, 0),
        ("worker-1", role::WORKER, 1),
        ("worker-2", role::WORKER, 2),
        ("worker-3", role::WORKER, 3),
        ("worker-4", role::WORKER, 4),
    ] {
        watches.push(Watch {
            name: name.into(),
            role: r,
            index,
            sub: bus::subscriber(&bus.status(name)?, &format!("status/{name}"))?,
            heard_ns: 0,
            state: state::STARTING,
            pid: 0,
            hb_stale: false,
            data_silent: false,
            level: level::OK,
        });
    }

    let mut queues: [VecDeque<ResidualMsg>; 4] =
        std::array::from_fn(|_| VecDeque::with_capacity(qos::STREAM_BUFFER));
    if !resume {
        // Start handshake: every worker connected (its READY arrived) and the expected
        // alarm subscribers present; then the first credit lets the source start.
        hb.set_state(state::WAITING);
        let mut ready = [false; 4];
        let recorder_status = bus::subscriber(&bus.status("recorder")?, "status/recorder")?;
        let mut recorder_ready = !args.wait_recorder;
        loop {
            update_connections(&recorder_status);
            while let Some(st) = receive(&recorder_status)? {
                recorder_ready |= st.state == state::RUNNING;
            }
            if shutdown.requested() {
                return Ok(());
            }
            for (j, s) in subs.iter().enumerate() {
                update_connections(s);
                while let Some(r) = receive(s)? {
                    if r.flags & flags::READY != 0 {
                        ready[j] = true;
                    } else {
                        queues[j].push_back(r);
                    }
                }
            }
            update_connections(&alarm_pub);
            if ready.iter().all(|r| *r)
                && recorder_ready
                && alarms.dynamic_config().number_of_subscribers() >= args.alarm_subscribers
            {
                break;
            }
            bus::wait(&events_in, Duration::from_millis(10))?;
            hb.tick();
        }
    }
    update_connections(&credit_pub);
    let give_credit = |processed: u64| -> Result<()> {
        bus::send(&credit_pub, Credit { processed })?;
        bus::notify(&credit_events);
        Ok(())
    };
    // Resumed: the last position our predecessor saved; the source holds the max.
    let mut next_seq: u64 = saved.as_ref().map_or(0, |s| s.next_seq);
    let mut event_seq: u64 = saved.as_ref().map_or(0, |s| s.event_seq);
    give_credit(next_seq)?;
    hb.set_state(state::RUNNING);
    // A resumed aggregator takes over at the first sample all four histories hold.
    let mut resume_pending = resume;

    let start_ns = monotonic_ns();
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 600_000_000, 3)
        .context("latency histogram")?;
    let mut processed: u64 = 0;
    let mut credited: u64 = next_seq;
    let mut lost: u64 = 0;
    // Data liveness per observer: a stale one is left out of the decisions.
    let mut live = [true; 4];
    let mut rx_ns = [start_ns; 4];
    let mut any_data = false;
    let mut skipped = [false; 4];
    let mut finished = false;
    let mut cleanup_ns = start_ns;
    let mut saved_ns = 0u64;
    let mut saved_seq = u64::MAX;
    let mut had_thresholds = detector.thresholds().is_some();
    let mut was_warming = ObserverSet::EMPTY;
    let wake = Duration::from_millis(
        qos::POLL_MS
            .min(setup.config.pipeline.health_deadline_ms / 5)
            .max(5),
    );
    let save_state = |next_seq: u64, event_seq: u64, detector: &Detector| -> Result<()> {
        if let Some(p) = &args.state {
            AggregatorState {
                next_seq,
                event_seq,
                thresholds: detector.thresholds().map(|t| t.map(|x| x.threshold)),
            }
            .save(p)?;
        }
        Ok(())
    };
    let live_set = |live: &[bool; 4]| {
        (0..4)
            .filter(|&j| live[j])
            .fold(ObserverSet::EMPTY, ObserverSet::with)
    };
    while !finished && !shutdown.requested() {
        bus::wait(&events_in, wake)?;
        // A subscriber that joined late (`launcher tail`, a source whose credit subscriber
        // came up after the first credit) gets the history on our side's connection update.
        update_connections(&alarm_pub);
        update_connections(&credit_pub);
        // A restarted worker has a new publisher on its residual service.
        for sub in &subs {
            update_connections(sub);
        }
        let processed_before = processed;
        loop {
            let now = monotonic_ns();
            let mut got = false;
            for (j, s) in subs.iter().enumerate() {
                let mut got_j = false;
                while let Some(r) = receive(s)? {
                    if r.flags & flags::READY != 0 {
                        continue;
                    }
                    if !resume_pending && r.seq < next_seq {
                        // Decided without it (it was stale), or already decided.
                        continue;
                    }
                    queues[j].push_back(r);
                    got_j = true;
                }
                if got_j {
                    got = true;
                    any_data = true;
                    rx_ns[j] = now;
                    watches[j + 1].data_silent = false;
                    if !live[j] && !resume_pending {
                        // Back: its window restarts and it votes once refilled.
                        live[j] = true;
                        let from = queues[j].front().map_or(next_seq, |h| h.seq.max(next_seq));
                        detector.restart_observer(j, from);
                    }
                }
            }
            if resume_pending {
                let all = queues.iter().all(|q| !q.is_empty());
                if all || (any_data && now.saturating_sub(start_ns) > deadline_ns) {
                    let common = queues
                        .iter()
                        .filter_map(|q| q.front().map(|h| h.seq))
                        .max()
                        .unwrap_or(next_seq)
                        .max(next_seq);
                    for q in queues.iter_mut() {
                        while q.front().is_some_and(|h| h.seq < common) {
                            q.pop_front();
                        }
                    }
                    // What lay between the saved position and the oldest residual
                    // still held (none when the history reaches back far enough).
                    lost += common - next_seq;
                    next_seq = common;
                    detector.resume_at(common);
                    resume_pending = false;
                    tracing::info!("resumed at seq {common}");
                    // Our predecessor died: say where we took over (the windows refill
                    // for one window before anyone votes).
                    health.publish_for(
                        (role::AGGREGATOR, 0, std::process::id()),
                        level::OK,
                        health_reason::RECOVERED,
                        0,
                        common,
                        ObserverSet::EMPTY,
                    );
                } else {
                    break;
                }
            }
            // Decide every sequence number all live observers have delivered.
            let voters = live_set(&live);
            while !voters.is_empty() && (0..4).all(|j| !voters.contains(j) || !queues[j].is_empty())
            {
                let heads: Vec<(usize, ResidualMsg)> = (0..4)
                    .filter(|&j| voters.contains(j))
                    .map(|j| (j, queues[j][0]))
                    .collect();
                if heads
                    .iter()
                    .all(|(_, h)| h.flags & flags::END_OF_STREAM != 0)
                {
                    finished = true;
                    break;
                }
                let lowest = heads.iter().map(|(_, h)| h.seq).min().unwrap_or(next_seq);
                let mut present = ObserverSet::EMPTY;
                let mut r = [0.0; 4];
                let mut t_s = 0.0;
                let mut t_pub_ns = 0;
                for &(j, h) in &heads {
                    if h.seq == lowest {
                        queues[j].pop_front();
                        present = present.with(j);
                        r[j] = h.r;
                        t_s = h.t_s;
                        t_pub_ns = h.t_pub_ns;
                    } else {
                        // Its stream lacks this sample (its worker died and came
                        // back): decided without it; its window restarts when it has
                        // caught up.
                        skipped[j] = true;
                    }
                }
                if lowest > next_seq {
                    // A gap in the feed (every live stream skips it): the detector
                    // restarts its windows and re-arms after one (`Detector::step_seq`).
                    lost += lowest - next_seq;
                    hb.status.gaps += 1;
                }
                next_seq = lowest + 1;
                for j in 0..4 {
                    if present.contains(j) && std::mem::take(&mut skipped[j]) {
                        detector.restart_observer(j, lowest);
                    }
                }
                let step = detector.step_live(lowest, &r, present);
                processed += 1;
                let now = monotonic_ns();
                let _ = hist.record(now.saturating_sub(t_pub_ns).max(1000) / 1000);
                let due = detector.due_estimates(step.k);
                let estimate = (!due.is_empty())
                    .then(|| {
                        let mut mag = [f64::NAN; 4];
                        let mut band = [f64::NAN; 4];
                        for &(j, h) in heads.iter().filter(|(_, h)| h.seq == lowest) {
                            mag[j] = h.magnitude;
                            band[j] = h.magnitude_band;
                        }
                        detector.estimate_event(&step, due, mag, band)
                    })
                    .flatten();
                for e in step.event.into_iter().chain(estimate) {
                    let rec = AlarmRecord::new(&e, t_s);
                    let line = serde_json::to_string(&rec)?;
                    writeln!(log, "{line}").context("writing the alarm log")?;
                    log.flush().context("flushing the alarm log")?;
                    log.sync_data().context("syncing the alarm log")?;
                    bus::send(&alarm_pub, alarm_msg(&e, t_s, event_seq, monotonic_ns()))?;
                    bus::notify(&alarm_events);
                    event_seq += 1;
                    save_state(next_seq, event_seq, &detector)?;
                }
                if !had_thresholds && detector.thresholds().is_some() {
                    had_thresholds = true;
                    save_state(next_seq, event_seq, &detector)?;
                }
                if next_seq - credited >= qos::CREDIT_EVERY {
                    give_credit(next_seq)?;
                    credited = next_seq;
                }
            }
            // An observer whose residuals stopped while others' wait: stale. Decide
            // without it rather than stall the pipeline (degraded isolation).
            let mut dropped = false;
            for j in 0..4 {
                let others_waiting = (0..4).any(|i| i != j && live[i] && !queues[i].is_empty());
                let silent = now.saturating_sub(rx_ns[j]);
                if live[j] && queues[j].is_empty() && others_waiting && silent > deadline_ns {
                    live[j] = false;
                    skipped[j] = false;
                    // Published even if already STALE by its heartbeat: that the vote
                    // goes on without it is news.
                    let w = &mut watches[j + 1];
                    w.data_silent = true;
                    w.level = w.level();
                    health.publish(
                        w,
                        health_reason::NO_DATA,
                        silent,
                        next_seq.saturating_sub(1),
                        live_set(&live),
                    );
                    bus.cleanup_dead_nodes();
                    dropped = true;
                }
            }
            hb.status.samples_in = processed;
            hb.status.samples_out = processed;
            hb.status.lost = lost;
            hb.status.last_seq = next_seq.saturating_sub(1);
            hb.status.lag = queues.iter().map(|q| q.len() as u64).max().unwrap_or(0);
            if !(got || dropped) || finished {
                break;
            }
        }
        // Heartbeats: a process silent beyond the deadline is STALE (hung or dead).
        let now = monotonic_ns();
        let newest_rx = rx_ns.iter().copied().max().unwrap_or(start_ns);
        let warming = detector.warming();
        let voting = (0..4)
            .filter(|&j| live[j] && !warming.contains(j))
            .fold(ObserverSet::EMPTY, ObserverSet::with);
        for (i, w) in watches.iter_mut().enumerate() {
            update_connections(&w.sub);
            let mut new_process = false;
            while let Some(st) = receive(&w.sub)? {
                w.heard_ns = now;
                w.state = st.state;
                new_process |= w.pid != 0 && st.pid != w.pid;
                w.pid = st.pid;
            }
            if new_process && w.level == level::OK {
                // Restarted before it went stale: say that we hear the new one.
                health.publish(
                    w,
                    health_reason::RECOVERED,
                    0,
                    next_seq.saturating_sub(1),
                    voting,
                );
            }
            if i > 0 {
                // An observer whose vote is held while its window refills, and its
                // return to the vote.
                let j = i - 1;
                if warming.contains(j) != was_warming.contains(j) {
                    let (lvl, reason) = if warming.contains(j) {
                        (level::WARN, health_reason::WARMING_UP)
                    } else {
                        (level::OK, health_reason::RECOVERED)
                    };
                    health.publish_for(
                        (w.role, w.index, w.pid),
                        lvl,
                        reason,
                        0,
                        next_seq.saturating_sub(1),
                        voting,
                    );
                }
            }
            let ended = matches!(w.state, state::DONE | state::FAILED);
            let silent = now.saturating_sub(w.heard_ns);
            w.hb_stale = w.heard_ns > 0 && !ended && silent > deadline_ns;
            if i == 0 {
                // The source: nothing at all arrives although it says it is running
                // (a feed that went quiet, or a source stuck on its input).
                w.data_silent = any_data
                    && w.state == state::RUNNING
                    && queues.iter().all(VecDeque::is_empty)
                    && now.saturating_sub(newest_rx) > deadline_ns;
            }
            let lvl = w.level();
            if lvl != w.level {
                w.level = lvl;
                let (reason, silent) = if w.hb_stale {
                    (health_reason::NO_HEARTBEAT, silent)
                } else if w.data_silent {
                    (health_reason::NO_DATA, now.saturating_sub(newest_rx))
                } else {
                    (health_reason::RECOVERED, 0)
                };
                health.publish(w, reason, silent, next_seq.saturating_sub(1), voting);
                if lvl != level::OK {
                    bus.cleanup_dead_nodes();
                }
            }
        }
        was_warming = warming;
        if now.saturating_sub(cleanup_ns) > 1_000_000_000 {
            // Dead nodes (a SIGKILLed process) would hold their ports for ever.
            cleanup_ns = now;
            bus.cleanup_dead_nodes();
        }
        if processed == processed_before {
            // Idle wake: repeat the credit, so a source that missed it cannot stall.
            give_credit(next_seq)?;
            credited = next_seq;
        }
        if next_seq != saved_seq && now.saturating_sub(saved_ns) > 200_000_000 {
            save_state(next_seq, event_seq, &detector)?;
            saved_seq = next_seq;
            saved_ns = now;
        }
        hb.tick();
    }
    // The end: everything processed is credited, so the source and workers may exit.
    give_credit(next_seq)?;
    save_state(next_seq, event_seq, &detector)?;
    if finished {
        bus::send(
            &alarm_pub,
            AlarmMsg {
                event_seq,
                k: processed,
                kind: alarm_kind::END_OF_STREAM,
                t_pub_ns: monotonic_ns(),
                ..AlarmMsg::default()
            },
        )?;
        bus::notify(&alarm_events);
    }
    let q = |p: f64| hist.value_at_quantile(p) as f64;
    let summary = Summary {
        samples: processed,
        lost,
        events: event_seq,
        thresholds: detector.thresholds().map(|t| t.map(|x| x.threshold)),
        latency_us: LatencyUs {
            samples: hist.len(),
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max: hist.max() as f64,
        },
        wall_s: (monotonic_ns() - start_ns) as f64 * 1e-9,
    };
    if let Some(path) = &args.summary {
        std::fs::write(path, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("cannot write summary {}", path.display()))?;
    }
    hb.set_state(if finished {
        state::DONE
    } else {
        state::RUNNING
    });
    Ok(())
}
