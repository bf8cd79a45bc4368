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
    alarm_kind, flags, qos, role, state, AlarmMsg, Bus, Credit, Heartbeat, ResidualMsg, Shutdown,
};
use tms_config::Config;
use tms_detection::{AlarmEvent, AlarmRecord, Detector, EventKind, ObserverSet, ThresholdSource};
use tms_plant::Fault;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Pipeline name.
    #[arg(long, default_value = "default")]
    pub name: String,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Thresholds from the first K samples of the stream (the paper's protocol).
    #[arg(long, default_value_t = 2000)]
    pub baseline_samples: usize,
    /// Append-only JSON-lines alarm log.
    #[arg(long)]
    pub alarm_log: PathBuf,
    /// Wait for this many alarm subscribers before starting the stream (the launcher
    /// that prints the events counts as one).
    #[arg(long, default_value_t = 0)]
    pub alarm_subscribers: usize,
    /// Thresholds from this calibration file instead of the baseline; detection armed
    /// once the first window is full.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Wait for a recorder (`launcher start --record`) before starting the stream.
    #[arg(long)]
    pub wait_recorder: bool,
    /// Write a JSON summary (counters, thresholds, latency percentiles) here at the end.
    #[arg(long)]
    pub summary: Option<PathBuf>,
}

/// The alarm event as a user reads it, from its bus message.
pub fn alarm_record(m: &AlarmMsg) -> AlarmRecord {
    let kind = if m.kind == alarm_kind::CLEAR {
        EventKind::Clear
    } else {
        EventKind::Raise
    };
    let observers = ObserverSet::from_bits(m.observers as u8);
    AlarmRecord::new(
        &AlarmEvent {
            kind,
            k: m.k,
            observers,
            fault: Fault::from_number(m.fault as usize),
            m: m.m,
            threshold: m.threshold,
        },
        m.t_s,
    )
}

fn alarm_msg(e: &AlarmEvent, t_s: f64, event_seq: u64) -> AlarmMsg {
    AlarmMsg {
        event_seq,
        k: e.k,
        t_s,
        kind: match e.kind {
            EventKind::Raise => alarm_kind::RAISE,
            EventKind::Clear => alarm_kind::CLEAR,
        },
        fault: e.fault.map_or(0, |f| f.number() as u32),
        observers: e.observers.bits() as u32,
        _reserved: 0,
        m: e.m,
        threshold: e.threshold,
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

pub fn run(args: Args) -> Result<()> {
    let shutdown = Shutdown::install()?;
    let setup = Config::load(args.config.as_deref())?;
    let source = match &args.calibration {
        Some(p) => ThresholdSource::calibrated(
            tms_config::load_calibration(p, &setup.config.detection)?.thresholds(),
            &setup.config.detection,
        ),
        None => ThresholdSource::Baseline {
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

    let bus = Bus::open(&args.name, "aggregator")?;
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
    let mut hb = Heartbeat::new(&bus, "aggregator", role::AGGREGATOR, 0)?;

    // Start handshake: every worker connected (its READY arrived) and the expected alarm
    // subscribers present; then the first credit lets the source start.
    hb.set_state(state::WAITING);
    let mut queues: [VecDeque<ResidualMsg>; 4] =
        std::array::from_fn(|_| VecDeque::with_capacity(qos::STREAM_BUFFER));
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
    update_connections(&credit_pub);
    let give_credit = |processed: u64| -> Result<()> {
        bus::send(&credit_pub, Credit { processed })?;
        bus::notify(&credit_events);
        Ok(())
    };
    give_credit(0)?;
    hb.set_state(state::RUNNING);

    let start_ns = monotonic_ns();
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 600_000_000, 3)
        .context("latency histogram")?;
    let mut processed: u64 = 0;
    let mut credited: u64 = 0;
    let mut next_seq: u64 = 0;
    let mut event_seq: u64 = 0;
    let mut lost: u64 = 0;
    let mut skipped = [false; 4];
    let mut finished = false;
    while !finished && !shutdown.requested() {
        bus::wait(&events_in, Duration::from_millis(qos::POLL_MS))?;
        // A subscriber that joined late (`launcher tail`, a source whose credit subscriber
        // came up after the first credit) gets the history on our side's connection update.
        update_connections(&alarm_pub);
        update_connections(&credit_pub);
        // A worker that restarted has a new publisher on its residual service.
        for sub in &subs {
            update_connections(sub);
        }
        let processed_before = processed;
        loop {
            let mut got = false;
            for (j, s) in subs.iter().enumerate() {
                while let Some(r) = receive(s)? {
                    if r.flags & flags::READY == 0 {
                        queues[j].push_back(r);
                        got = true;
                    }
                }
            }
            // Align: decide every sequence number all four observers have delivered.
            while queues.iter().all(|q| !q.is_empty()) {
                let heads: [ResidualMsg; 4] = std::array::from_fn(|j| queues[j][0]);
                if heads.iter().all(|h| h.flags & flags::END_OF_STREAM != 0) {
                    finished = true;
                    break;
                }
                let lowest = heads.iter().map(|h| h.seq).min().unwrap_or(next_seq);
                if heads.iter().any(|h| h.seq != lowest) {
                    // A stream skipped this sample (its worker died and came back): drop
                    // it from the others, count it, and restart that observer's window
                    // once the streams are aligned again.
                    for (j, q) in queues.iter_mut().enumerate() {
                        if q.front().is_some_and(|h| h.seq == lowest) {
                            q.pop_front();
                        } else {
                            skipped[j] = true;
                        }
                    }
                    lost += 1;
                    next_seq = lowest + 1;
                    continue;
                }
                for q in queues.iter_mut() {
                    q.pop_front();
                }
                if lowest > next_seq {
                    // A gap in the feed (all four skip it): the detector restarts its
                    // windows and re-arms after one (`Detector::step_seq`).
                    lost += lowest - next_seq;
                    hb.status.gaps += 1;
                }
                next_seq = lowest + 1;
                for (j, sk) in skipped.iter_mut().enumerate() {
                    if std::mem::take(sk) {
                        detector.restart_observer(j, lowest);
                    }
                }
                let r = heads.map(|h| h.r);
                let step = detector.step_seq(lowest, &r);
                processed += 1;
                let now = monotonic_ns();
                let _ = hist.record(now.saturating_sub(heads[0].t_pub_ns).max(1000) / 1000);
                if let Some(e) = step.event {
                    let rec = AlarmRecord::new(&e, heads[0].t_s);
                    let line = serde_json::to_string(&rec)?;
                    writeln!(log, "{line}").context("writing the alarm log")?;
                    log.flush().context("flushing the alarm log")?;
                    log.sync_data().context("syncing the alarm log")?;
                    bus::send(&alarm_pub, alarm_msg(&e, heads[0].t_s, event_seq))?;
                    bus::notify(&alarm_events);
                    event_seq += 1;
                }
                if processed - credited >= qos::CREDIT_EVERY {
                    give_credit(processed)?;
                    credited = processed;
                }
            }
            hb.status.samples_in = processed;
            hb.status.samples_out = processed;
            hb.status.lost = lost;
            hb.status.last_seq = next_seq.saturating_sub(1);
            hb.status.lag = queues.iter().map(|q| q.len() as u64).max().unwrap_or(0);
            if !got || finished {
                break;
            }
        }
        if processed == processed_before {
            // Idle wake: repeat the credit, so a source that missed it cannot stall.
            give_credit(processed)?;
            credited = processed;
        }
        hb.tick();
    }
    // The end: everything processed is credited, so the source and workers may exit.
    give_credit(processed.max(next_seq))?;
    if finished {
        bus::send(
            &alarm_pub,
            AlarmMsg {
                event_seq,
                k: processed,
                kind: alarm_kind::END_OF_STREAM,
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
