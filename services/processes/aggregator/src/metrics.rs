//! The Prometheus endpoint (`[metrics] listen`): the aggregator sees every process's
//! heartbeat, every decision and every event, so it serves them all, under systemd
//! (one unit per process) as under `launcher start`.
//!
//! Names follow Prometheus's conventions: the `tms_` prefix, `_total` counters, base
//! units (seconds, bytes). Each series is registered once and updated through its
//! handle (an atomic store per sample); the exporter's HTTP listener runs on its own
//! thread and renders only when scraped, so a sample's cost does not depend on scrapes.

use anyhow::{Context, Result};
use metrics::{Counter, Gauge, Histogram};
use std::net::SocketAddr;
use tms_alarms::AlarmState;
use tms_bus_schema::{level, process::Process, ProcessStatus, REJECT_REASONS};

/// The upper bounds of the decision-latency histogram's buckets [s]: 50 us to 1 s.
const LATENCY_BUCKETS_S: [f64; 14] = [
    50e-6, 100e-6, 150e-6, 200e-6, 300e-6, 500e-6, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3, 0.2, 1.0,
];

/// The series of one process (from its heartbeats).
struct ProcessSeries {
    samples_in: Counter,
    samples_out: Counter,
    lost: Counter,
    gaps: Counter,
    /// The source's rejected input lines, by reason (none for the others).
    rejected: Vec<Counter>,
    restarts: Counter,
    health: Gauge,
    cpu_s: Gauge,
    rss_bytes: Gauge,
    up: Gauge,
    pid: u32,
}

impl ProcessSeries {
    fn new(p: Process) -> Self {
        let name = p.name();
        Self {
            samples_in: metrics::counter!("tms_samples_in_total", "process" => name),
            samples_out: metrics::counter!("tms_samples_out_total", "process" => name),
            lost: metrics::counter!("tms_samples_lost_total", "process" => name),
            gaps: metrics::counter!("tms_stream_gaps_total", "process" => name),
            rejected: match p {
                Process::Source => REJECT_REASONS
                    .iter()
                    .map(|r| {
                        metrics::counter!("tms_samples_rejected_total", "process" => name, "reason" => *r)
                    })
                    .collect(),
                _ => Vec::new(),
            },
            restarts: metrics::counter!("tms_process_restarts_total", "process" => name),
            health: metrics::gauge!("tms_process_health_level", "process" => name),
            cpu_s: metrics::gauge!("tms_process_cpu_seconds", "process" => name),
            rss_bytes: metrics::gauge!("tms_process_max_resident_memory_bytes", "process" => name),
            up: metrics::gauge!("tms_process_up", "process" => name),
            pid: 0,
        }
    }

    fn status(&mut self, st: &ProcessStatus) {
        self.samples_in.absolute(st.samples_in);
        self.samples_out.absolute(st.samples_out);
        self.lost.absolute(st.lost);
        self.gaps.absolute(st.gaps);
        for (c, n) in self.rejected.iter().zip(st.rejected) {
            c.absolute(n);
        }
        self.cpu_s.set(st.cpu_ns as f64 * 1e-9);
        self.rss_bytes.set(st.max_rss_kib as f64 * 1024.0);
        self.up.set(1.0);
        // A heartbeat from another pid: the process was restarted (by the launcher or by
        // systemd alike).
        if self.pid != 0 && st.pid != self.pid {
            self.restarts.increment(1);
        }
        self.pid = st.pid;
    }
}

/// Each observer's series.
struct ObserverSeries {
    statistic: Gauge,
    threshold: Gauge,
    ratio: Gauge,
}

/// The pipeline's series, updated by the aggregator's loop.
pub struct Metrics {
    processes: Vec<(Process, ProcessSeries)>,
    observers: [ObserverSeries; 4],
    armed: Gauge,
    decided: Counter,
    latency_s: Histogram,
    events: Vec<(u32, Counter)>,
    alarms: [(AlarmState, Gauge); AlarmState::ALL.len()],
    flood: Gauge,
}

impl Metrics {
    /// Starts the endpoint on `listen` for pipeline `name` (every series carries it as
    /// the `pipeline` label).
    pub fn serve(listen: SocketAddr, name: &str) -> Result<Self> {
        if !listen.ip().is_loopback() {
            tracing::warn!(
                "[metrics] listen = {listen} is not loopback: the endpoint has no authentication"
            );
        }
        metrics_exporter_prometheus::PrometheusBuilder::new()
            .with_http_listener(listen)
            .add_global_label("pipeline", name)
            .set_buckets_for_metric(
                metrics_exporter_prometheus::Matcher::Full("tms_decision_latency_seconds".into()),
                &LATENCY_BUCKETS_S,
            )
            .context("latency buckets")?
            .install()
            .with_context(|| format!("cannot serve metrics on {listen} ([metrics] listen)"))?;
        Ok(Self::registered())
    }

    /// The series, registered with whatever recorder is installed.
    fn registered() -> Self {
        use tms_bus_schema::alarm_kind;
        describe();
        let observer = |j: usize| {
            let o = (j + 1).to_string();
            ObserverSeries {
                statistic: metrics::gauge!("tms_observer_statistic", "observer" => o.clone()),
                threshold: metrics::gauge!("tms_observer_threshold", "observer" => o.clone()),
                ratio: metrics::gauge!("tms_observer_statistic_ratio", "observer" => o),
            }
        };
        let kinds = [
            (alarm_kind::RAISE, "raise"),
            (alarm_kind::CLEAR, "clear"),
            (alarm_kind::ESTIMATE, "estimate"),
            (alarm_kind::HEALTH, "health"),
            (alarm_kind::ACK, "ack"),
            (alarm_kind::SHELVE, "shelve"),
            (alarm_kind::UNSHELVE, "unshelve"),
            (alarm_kind::OUT_OF_SERVICE, "out_of_service"),
            (alarm_kind::IN_SERVICE, "in_service"),
            (alarm_kind::SHELVE_EXPIRED, "shelve_expired"),
            (alarm_kind::ONE_SHOT_CLEARED, "one_shot_cleared"),
            (alarm_kind::CHATTERING, "chattering"),
            (alarm_kind::CHATTERING_ENDED, "chattering_ended"),
            (alarm_kind::FLOOD, "flood"),
            (alarm_kind::FLOOD_ENDED, "flood_ended"),
        ];
        Self {
            processes: Process::PIPELINE
                .iter()
                .map(|&p| (p, ProcessSeries::new(p)))
                .collect(),
            observers: std::array::from_fn(observer),
            armed: metrics::gauge!("tms_detector_armed"),
            decided: metrics::counter!("tms_samples_decided_total"),
            latency_s: metrics::histogram!("tms_decision_latency_seconds"),
            events: kinds
                .into_iter()
                .map(|(k, name)| {
                    (
                        k,
                        metrics::counter!("tms_alarm_events_total", "kind" => name),
                    )
                })
                .collect(),
            alarms: AlarmState::ALL
                .map(|st| (st, metrics::gauge!("tms_alarms", "state" => st.name()))),
            flood: metrics::gauge!("tms_alarm_flood"),
        }
    }

    /// A heartbeat of `p` (the aggregator's own included).
    pub fn status(&mut self, p: Process, st: &ProcessStatus) {
        if let Some((_, s)) = self.processes.iter_mut().find(|(q, _)| *q == p) {
            s.status(st);
        }
    }

    /// A health change about `p`: its level (0 OK, 1 WARN, 2 ERROR, 3 STALE).
    pub fn health(&mut self, p: Process, lvl: u32) {
        if let Some((_, s)) = self.processes.iter_mut().find(|(q, _)| *q == p) {
            s.health.set(f64::from(lvl));
            if lvl == level::STALE {
                s.up.set(0.0);
            }
        }
    }

    /// One decided sample: each observer's statistic and threshold (NaN: not known
    /// yet), whether the detector could vote, and the time from the source's publish.
    pub fn decision(&self, m: &[f64; 4], threshold: Option<[f64; 4]>, armed: bool, latency_s: f64) {
        for (j, o) in self.observers.iter().enumerate() {
            o.statistic.set(m[j]);
            match threshold {
                Some(th) => {
                    o.threshold.set(th[j]);
                    o.ratio.set(m[j] / th[j]);
                }
                None => {
                    o.threshold.set(f64::NAN);
                    o.ratio.set(f64::NAN);
                }
            }
        }
        self.armed.set(if armed { 1.0 } else { 0.0 });
        self.decided.increment(1);
        self.latency_s.record(latency_s);
    }

    /// An event journaled and published.
    pub fn event(&self, kind: u32) {
        if let Some((_, c)) = self.events.iter().find(|(k, _)| *k == kind) {
            c.increment(1);
        }
    }

    /// The four alarms' states after an event (how many in each), and the flood.
    pub fn alarms(&self, states: &[AlarmState], flood: bool) {
        for (st, g) in &self.alarms {
            g.set(states.iter().filter(|s| *s == st).count() as f64);
        }
        self.flood.set(if flood { 1.0 } else { 0.0 });
    }
}

/// HELP lines, so that a scrape says what each series is.
fn describe() {
    use metrics::{describe_counter, describe_gauge, describe_histogram, Unit};
    describe_counter!("tms_samples_in_total", "Samples a process took in.");
    describe_counter!(
        "tms_samples_out_total",
        "Samples (or residuals) a process sent on."
    );
    describe_counter!(
        "tms_samples_lost_total",
        "Samples missing from a process's input stream or not delivered."
    );
    describe_counter!("tms_stream_gaps_total", "Gaps in a process's input stream.");
    describe_counter!(
        "tms_samples_rejected_total",
        "Input lines the source rejected, by reason."
    );
    describe_counter!(
        "tms_process_restarts_total",
        "Restarts of a process seen by the aggregator (a new pid on its heartbeat)."
    );
    describe_gauge!(
        "tms_process_health_level",
        "Health of a process: 0 OK, 1 WARN, 2 ERROR, 3 STALE (nothing heard)."
    );
    describe_gauge!(
        "tms_process_cpu_seconds",
        Unit::Seconds,
        "CPU time a process used so far (user + system)."
    );
    describe_gauge!(
        "tms_process_max_resident_memory_bytes",
        Unit::Bytes,
        "Peak resident set size of a process."
    );
    describe_gauge!(
        "tms_process_up",
        "1 while the process's heartbeat arrives, 0 once it is stale."
    );
    describe_gauge!(
        "tms_observer_statistic",
        "Each observer's detection statistic on the last decided sample."
    );
    describe_gauge!("tms_observer_threshold", "Each observer's threshold.");
    describe_gauge!(
        "tms_observer_statistic_ratio",
        "Each observer's statistic over its threshold (above 1: over threshold)."
    );
    describe_gauge!("tms_detector_armed", "1 while the detector can vote.");
    describe_counter!(
        "tms_samples_decided_total",
        "Samples the aggregator decided."
    );
    describe_histogram!(
        "tms_decision_latency_seconds",
        Unit::Seconds,
        "From the source's publish of a sample to the aggregator's decision on it."
    );
    describe_counter!(
        "tms_alarm_events_total",
        "Events the aggregator published, by kind."
    );
    describe_gauge!(
        "tms_alarms",
        "Alarms (one per fault) in each ISA-18.2 state after the last event."
    );
    describe_gauge!(
        "tms_alarm_flood",
        "1 during an alarm flood (EEMUA 191: more than 10 alarms in 10 minutes)."
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use metrics_exporter_prometheus::PrometheusBuilder;

    fn scrape(f: impl FnOnce(&mut Metrics)) -> String {
        let recorder = PrometheusBuilder::new()
            .set_buckets_for_metric(
                metrics_exporter_prometheus::Matcher::Full("tms_decision_latency_seconds".into()),
                &LATENCY_BUCKETS_S,
            )
            .unwrap()
            .build_recorder();
        let handle = recorder.handle();
        metrics::with_local_recorder(&recorder, || {
            let mut m = Metrics::registered();
            f(&mut m);
        });
        handle.render()
    }

    fn value(text: &str, series: &str) -> Option<f64> {
        text.lines()
            .find(|l| l.starts_with(series) && l[series.len()..].starts_with(' '))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
    }

    #[test]
    fn heartbeats_decisions_and_events_land_in_their_series() {
        let text = scrape(|m| {
            let st = ProcessStatus {
                pid: 10,
                samples_in: 500,
                samples_out: 499,
                lost: 1,
                cpu_ns: 2_500_000_000,
                rejected: [0, 3, 0, 0, 0, 0],
                ..ProcessStatus::default()
            };
            m.status(Process::Source, &st);
            // The same process under a new pid: one restart.
            m.status(Process::Source, &ProcessStatus { pid: 11, ..st });
            m.health(Process::Worker(2), level::STALE);
            m.decision(
                &[0.5, 1.0, 3.0, 0.0],
                Some([1.0, 2.0, 2.0, 1.0]),
                true,
                120e-6,
            );
            m.event(tms_bus_schema::alarm_kind::RAISE);
            m.alarms(
                &[
                    AlarmState::Unacknowledged,
                    AlarmState::Normal,
                    AlarmState::Normal,
                    AlarmState::Shelved,
                ],
                false,
            );
        });
        assert_eq!(
            value(&text, "tms_samples_in_total{process=\"source\"}"),
            Some(500.0)
        );
        assert_eq!(
            value(&text, "tms_samples_lost_total{process=\"source\"}"),
            Some(1.0)
        );
        assert_eq!(
            value(
                &text,
                "tms_samples_rejected_total{process=\"source\",reason=\"not_a_number\"}"
            ),
            Some(3.0)
        );
        assert_eq!(
            value(&text, "tms_process_restarts_total{process=\"source\"}"),
            Some(1.0)
        );
        assert_eq!(
            value(&text, "tms_process_cpu_seconds{process=\"source\"}"),
            Some(2.5)
        );
        assert_eq!(
            value(&text, "tms_process_health_level{process=\"worker-2\"}"),
            Some(3.0)
        );
        assert_eq!(
            value(&text, "tms_process_up{process=\"worker-2\"}"),
            Some(0.0)
        );
        assert_eq!(
            value(&text, "tms_observer_statistic_ratio{observer=\"3\"}"),
            Some(1.5)
        );
        assert_eq!(
            value(&text, "tms_alarm_events_total{kind=\"raise\"}"),
            Some(1.0)
        );
        assert_eq!(
            value(&text, "tms_alarms{state=\"unacknowledged\"}"),
            Some(1.0)
        );
        assert_eq!(value(&text, "tms_alarms{state=\"normal\"}"), Some(2.0));
        assert_eq!(value(&text, "tms_alarms{state=\"shelved\"}"), Some(1.0));
        assert_eq!(value(&text, "tms_alarm_flood"), Some(0.0));
        assert_eq!(
            value(&text, "tms_decision_latency_seconds_bucket{le=\"0.00015\"}"),
            Some(1.0)
        );
        assert_eq!(
            value(&text, "tms_decision_latency_seconds_bucket{le=\"0.0001\"}"),
            Some(0.0)
        );
        assert!(
            text.contains("# TYPE tms_samples_in_total counter"),
            "{text}"
        );
        assert!(text.contains("# HELP tms_observer_threshold"), "{text}");
    }
}
