//! The fixed-size messages of the pipeline. `#[repr(C)]`, plain numbers only, with an
//! explicit type name carrying the schema version: a process built against another
//! version fails to open the service instead of misreading bytes.

use iceoryx2::prelude::ZeroCopySend;

/// The version in every service name (`tms/<pipeline>/v2/...`). A message's layout is
/// versioned in its own type name (`tms.v3.Residual`): iceoryx2 compares type name, size
/// and alignment when a process opens a service, so a process built against another
/// layout fails to open it, loudly. Bump this only when the set of services or their
/// meaning changes; bumping it for a layout would instead let old and new processes
/// miss each other silently, each waiting on its own service.
pub const SCHEMA_VERSION: u32 = 2;

/// Flags of a [`SensorSample`] or a [`ResidualMsg`].
pub mod flags {
    /// The last message of a replay: no data, the stream ends after it.
    pub const END_OF_STREAM: u32 = 1;
    /// A worker announcing that its sample subscriber is connected (start handshake).
    pub const READY: u32 = 2;
}

/// Validity mask with every channel (six outputs, two commands) valid.
pub const ALL_VALID: u32 = 0xff;

/// One 500 Hz sensor sample: the six measured channels and the two commands.
/// SI units, as the canonical CSV (`T_fc, T_h_out, T_c_out` K, `w_pump` rad/s,
/// `I_pump` A, `w_fan` rad/s, `u_pump, u_fan` fraction).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v2.SensorSample")]
pub struct SensorSample {
    /// 0-based sample index of the stream; consecutive.
    pub seq: u64,
    /// Sample time of the feed [s].
    pub t_s: f64,
    /// CLOCK_MONOTONIC when the sample was published [ns] (latency measurement).
    pub t_pub_ns: u64,
    pub y: [f64; 6],
    pub u: [f64; 2],
    /// Bit i set: channel i valid (y0..y5, then u0, u1).
    pub valid: u32,
    pub flags: u32,
}

/// The residual of one observer for one sample: what the aggregator's detector and
/// estimate events take from a worker (the conditioning is the detector's own, for
/// whichever statistic it runs).
///
/// Its layout version is its own (v3: `m` and the innovation norm dropped); the service
/// names keep `SCHEMA_VERSION`, see there.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v3.Residual")]
pub struct ResidualMsg {
    /// Sequence number of the sample it was computed from.
    pub seq: u64,
    pub t_s: f64,
    /// The sample's publish time, passed through [ns].
    pub t_pub_ns: u64,
    /// Observer 1..4.
    pub observer: u32,
    pub flags: u32,
    /// Projected residual r = W (y - C xhat).
    pub r: f64,
    /// The latest estimate of this observer's fault size (NaN until a window is in) and
    /// its band's half-width (`tms_observer::MagnitudeEstimator`).
    pub magnitude: f64,
    pub magnitude_band: f64,
}

/// One decided sample's detector state on the view tap (`tap/observers`), for a live
/// view: what the aggregator decided, at most every `qos::TAP_PERIOD_NS`. Not on the
/// lossless path (a "latest" topic with safe overflow): a slow reader loses frames and
/// never holds the aggregator.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v1.ObserverFrame")]
pub struct ObserverFrame {
    /// The sample decided.
    pub k: u64,
    pub t_s: f64,
    /// Each observer's statistic (NaN: it did not vote).
    pub m: [f64; 4],
    /// TH_j; NaN before the thresholds are known.
    pub threshold: [f64; 4],
    /// The latest fault-size estimates and their bands' half-widths (NaN: none).
    pub magnitude: [f64; 4],
    pub magnitude_band: [f64; 4],
    /// Bit j: observer j + 1 above its threshold, as the persistence rule saw it.
    pub above: u32,
    /// 1 if the detector could vote on this sample.
    pub armed: u32,
    /// Observers that voted, as a bit mask.
    pub live: u32,
    /// The alarm state of faults 1..4 (`tms_alarms::AlarmState::code`).
    pub alarm_state: [u32; 4],
}

/// Kinds of [`AlarmMsg`]: every event the aggregator journals, in journal order.
pub mod alarm_kind {
    pub const RAISE: u32 = 1;
    pub const CLEAR: u32 = 2;
    /// The stream ended and the aggregator drained it: no more events will come.
    pub const END_OF_STREAM: u32 = 3;
    /// A fault's size, a window after its raise.
    pub const ESTIMATE: u32 = 4;
    /// A health change the aggregator decided (its `health` field), journaled; the
    /// same change is on the health service too.
    pub const HEALTH: u32 = 5;
    /// Operator actions ([`super::OperatorMsg`]): done or refused (`refusal`).
    pub const ACK: u32 = 6;
    pub const SHELVE: u32 = 7;
    pub const UNSHELVE: u32 = 8;
    pub const OUT_OF_SERVICE: u32 = 9;
    pub const IN_SERVICE: u32 = 10;
    /// A timed shelve ran out.
    pub const SHELVE_EXPIRED: u32 = 11;
    /// A one-shot shelve ended: its alarm cleared.
    pub const ONE_SHOT_CLEARED: u32 = 12;
    /// A fault raised `count` times within `duration_s`, and when that stopped.
    pub const CHATTERING: u32 = 13;
    pub const CHATTERING_ENDED: u32 = 14;
    /// More than the flood limit announced within `duration_s` (`count`), and its end.
    pub const FLOOD: u32 = 15;
    pub const FLOOD_ENDED: u32 = 16;

    /// The event kind an operator action is journaled as.
    pub fn of_action(action: u32) -> Option<u32> {
        (1..=5).contains(&action).then_some(ACK + action - 1)
    }
}

/// A string in a fixed-size, NUL-padded field, cut at a character boundary if too long.
pub fn text_field<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&s.as_bytes()[..end]);
    out
}

/// The string of a [`text_field`] (up to its first NUL).
pub fn field_text(b: &[u8]) -> String {
    let end = b.iter().position(|c| *c == 0).unwrap_or(b.len());
    String::from_utf8_lossy(&b[..end]).into_owned()
}

/// An event as journaled and published by the aggregator: detection events (raise,
/// clear, estimate), its health changes, operator actions and the alarm lifecycle's
/// own events (see [`alarm_kind`]). The journal line is made from this message
/// (`tms_records::journal`), so the journal and the bus say the same.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v3.AlarmEvent")]
pub struct AlarmMsg {
    /// Event number of this pipeline, over all its runs (persisted in its journal).
    pub event_seq: u64,
    /// Sample index k the event was decided at (the last decided one for events that
    /// are not detection events).
    pub k: u64,
    /// Its feed time [s].
    pub t_s: f64,
    pub kind: u32,
    /// Isolated fault 1..4, 0 for none; the alarm concerned for lifecycle events.
    pub fault: u32,
    /// Detecting observers as a bit mask (bit j: observer j + 1).
    pub observers: u32,
    /// Observers that voted at k as a bit mask; not all four: isolation is degraded.
    pub live: u32,
    /// Observers whose state changed at k (raised or cleared), as a bit mask.
    pub changed: u32,
    /// 1 if announced to the operator; 0 if its alarm is shelved or out of service
    /// (journaled and published all the same).
    pub announced: u32,
    pub m: [f64; 4],
    pub threshold: [f64; 4],
    /// Estimated magnitude of each detected fault (NaN: none yet).
    pub magnitude: [f64; 4],
    /// Half-width of its band (about 3 standard deviations of the estimate).
    pub magnitude_band: [f64; 4],
    /// CLOCK_MONOTONIC when the aggregator published it [ns]: a bridge tells the events
    /// it finds in the service's history (published before it started) from new ones,
    /// and a reader on the same host can time the delivery.
    pub t_pub_ns: u64,
    /// UTC when it was journaled [ns since 1970].
    pub t_wall_ns: u64,
    /// The run (one `launcher start`): a UUID.
    pub run: [u8; 16],
    /// The alarm state of faults 1..4 after this event (`tms_alarms::AlarmState::code`).
    pub alarm_state: [u32; 4],
    /// Lifecycle events: the state of `fault`'s alarm before it.
    pub from_state: u32,
    /// Operator events: 0 done, else why refused (`tms_alarms::Refusal::code`).
    pub refusal: u32,
    /// Operator events: the request's id, which the requester waits for.
    pub request: u64,
    /// SHELVE: its duration [s], NaN for one-shot. CHATTERING, FLOOD: the window [s].
    pub duration_s: f64,
    /// CHATTERING: raises within the window. FLOOD: alarms within the window.
    pub count: u32,
    /// Operator events: who asked (user id, and name in `user`).
    pub uid: u32,
    pub user: [u8; 32],
    pub comment: [u8; 128],
    /// HEALTH: the change journaled.
    pub health: HealthMsg,
}

impl Default for AlarmMsg {
    fn default() -> Self {
        Self {
            event_seq: 0,
            k: 0,
            t_s: 0.0,
            kind: 0,
            fault: 0,
            observers: 0,
            live: 0,
            changed: 0,
            announced: 1,
            m: [0.0; 4],
            threshold: [0.0; 4],
            magnitude: [0.0; 4],
            magnitude_band: [0.0; 4],
            t_pub_ns: 0,
            t_wall_ns: 0,
            run: [0; 16],
            alarm_state: [0; 4],
            from_state: 0,
            refusal: 0,
            request: 0,
            duration_s: 0.0,
            count: 0,
            uid: 0,
            user: [0; 32],
            comment: [0; 128],
            health: HealthMsg::default(),
        }
    }
}

/// Operator actions of [`OperatorMsg`].
pub mod operator_action {
    pub const ACK: u32 = 1;
    pub const SHELVE: u32 = 2;
    pub const UNSHELVE: u32 = 3;
    pub const OUT_OF_SERVICE: u32 = 4;
    pub const IN_SERVICE: u32 = 5;
}

/// An operator's request to the aggregator, which owns alarm state (`launcher ack`,
/// `shelve`, `unshelve`, `out-of-service`, `in-service`). The requester sends it again
/// until the journaled answer (an [`AlarmMsg`] with its `request`) comes back; the
/// aggregator acts on each `request` once.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v1.Operator")]
pub struct OperatorMsg {
    /// Unique per request (the requester's pid and time).
    pub request: u64,
    pub action: u32,
    /// Fault 1..4.
    pub fault: u32,
    /// SHELVE: for this long [s]; NaN: one-shot (until the alarm clears).
    pub duration_s: f64,
    /// UTC when the operator asked [ns since 1970].
    pub t_wall_ns: u64,
    pub uid: u32,
    pub _reserved: u32,
    pub user: [u8; 32],
    pub comment: [u8; 128],
}

impl Default for OperatorMsg {
    fn default() -> Self {
        Self {
            request: 0,
            action: 0,
            fault: 0,
            duration_s: f64::NAN,
            t_wall_ns: 0,
            uid: 0,
            _reserved: 0,
            user: [0; 32],
            comment: [0; 128],
        }
    }
}

/// Credit returned by the aggregator to the source: flow control without spinning.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v2.Credit")]
pub struct Credit {
    /// Every sample with seq < processed is decided (or known lost): a sequence number,
    /// not a count, so gaps and a restarted aggregator keep it exact.
    pub processed: u64,
}

/// An alarm reader (the launcher) -> the aggregator: it has read the alarm stream up to and
/// including `event_seq`. A publisher's samples go with it when it exits, and a reader that
/// had not yet connected to it would lose them; so an aggregator told to wait for readers
/// (`--alarm-subscribers`) stays, after the end of the stream, until they say they read it.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v1.AlarmsRead")]
pub struct AlarmsRead {
    /// `AlarmMsg::event_seq` of the last alarm read (numbered over all of a pipeline's
    /// runs, so it also tells which end was read).
    pub event_seq: u64,
}

/// Health levels, as in ROS diagnostics (`diagnostic_msgs/DiagnosticStatus`).
pub mod level {
    pub const OK: u32 = 0;
    pub const WARN: u32 = 1;
    pub const ERROR: u32 = 2;
    /// Nothing heard within the deadline: its state is unknown.
    pub const STALE: u32 = 3;

    pub fn name(level: u32) -> &'static str {
        match level {
            OK => "OK",
            WARN => "WARN",
            ERROR => "ERROR",
            STALE => "STALE",
            _ => "unknown",
        }
    }
}

/// Why a [`HealthMsg`] was published.
pub mod health_reason {
    /// Data and heartbeat are back within the deadline.
    pub const RECOVERED: u32 = 1;
    /// No residual (worker) or sample (source) within the deadline while the others
    /// delivered: decisions go on without it, degraded.
    pub const NO_DATA: u32 = 2;
    /// No heartbeat within the deadline (hung or dead).
    pub const NO_HEARTBEAT: u32 = 3;
    /// The process exited abnormally (the launcher saw it).
    pub const EXITED: u32 = 4;
    /// The launcher started it again.
    pub const RESTARTED: u32 = 5;
    /// It died more often than the restart policy allows: the pipeline stops.
    pub const RESTART_LIMIT: u32 = 6;
    /// Restarted: refilling its window; it votes again once the window is full.
    pub const WARMING_UP: u32 = 7;
    /// The detector cannot vote (thresholds not known yet, windows refilling after a
    /// long gap): nothing it says now means healthy.
    pub const NOT_ARMED: u32 = 8;
    /// The detector can vote again (thresholds known, windows full).
    pub const ARMED: u32 = 9;

    pub fn name(reason: u32) -> &'static str {
        match reason {
            RECOVERED => "recovered",
            NO_DATA => "no_data",
            NO_HEARTBEAT => "no_heartbeat",
            EXITED => "exited",
            RESTARTED => "restarted",
            RESTART_LIMIT => "restart_limit",
            WARMING_UP => "warming_up",
            NOT_ARMED => "not_armed",
            ARMED => "armed",
            _ => "unknown",
        }
    }
}

/// A change of one process's health, published by the aggregator (what it sees on the
/// streams and heartbeats) and by the launcher (exits and restarts).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v2.Health")]
pub struct HealthMsg {
    /// CLOCK_MONOTONIC when it was decided [ns].
    pub t_mono_ns: u64,
    /// Time since the process was last heard (data or heartbeat) [ns]; 0 if not relevant.
    pub silent_ns: u64,
    /// Last sequence number decided by the aggregator when this was published.
    pub seq: u64,
    /// The process: [`role`] and, for a worker, its observer 1..4.
    pub role: u32,
    pub index: u32,
    pub pid: u32,
    pub level: u32,
    pub reason: u32,
    /// Restarts of this process so far.
    pub restarts: u32,
    /// The publisher: [`role::AGGREGATOR`] or [`role::LAUNCHER`].
    pub reporter: u32,
    /// Observers voting after this change, as a bit mask (aggregator only).
    pub live: u32,
    /// Exit code, or the signal number when `exit_signal` != 0 (launcher only).
    pub exit_code: i32,
    pub exit_signal: i32,
}

/// Roles of the processes.
pub mod role {
    pub const SOURCE: u32 = 1;
    pub const WORKER: u32 = 2;
    pub const AGGREGATOR: u32 = 3;
    pub const INGEST: u32 = 4;
    pub const RECORDER: u32 = 5;
    pub const LAUNCHER: u32 = 6;
    /// The Zenoh bridge (services/processes/bridge): alarms and health to other hosts.
    pub const BRIDGE: u32 = 7;
    /// The live view (services/processes/view): the Foxglove WebSocket server.
    pub const VIEW: u32 = 8;

    pub fn name(role: u32) -> &'static str {
        match role {
            SOURCE => "source",
            INGEST => "ingest",
            RECORDER => "recorder",
            WORKER => "uio-worker",
            AGGREGATOR => "aggregator",
            LAUNCHER => "launcher",
            BRIDGE => "bridge",
            VIEW => "view",
            _ => "unknown",
        }
    }
}

/// Process states reported in [`ProcessStatus`].
pub mod state {
    pub const STARTING: u32 = 1;
    /// Waiting for the start handshake.
    pub const WAITING: u32 = 2;
    pub const RUNNING: u32 = 3;
    /// Finished its stream normally.
    pub const DONE: u32 = 4;
    pub const FAILED: u32 = 5;

    pub fn name(state: u32) -> &'static str {
        match state {
            STARTING => "starting",
            WAITING => "waiting",
            RUNNING => "running",
            DONE => "done",
            FAILED => "failed",
            _ => "unknown",
        }
    }
}

/// A process's heartbeat with its counters (published a few times a second).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("tms.v4.ProcessStatus")]
pub struct ProcessStatus {
    pub pid: u32,
    pub role: u32,
    /// Observer 1..4 for a worker, 0 otherwise.
    pub index: u32,
    pub state: u32,
    pub samples_in: u64,
    pub samples_out: u64,
    /// Samples missing from the input stream (sequence gaps) or not delivered.
    pub lost: u64,
    /// Highest sequence number handled.
    pub last_seq: u64,
    /// Source: samples sent but not yet processed by the aggregator. Others: samples
    /// waiting in the input buffer after the last drain.
    pub lag: u64,
    /// CLOCK_MONOTONIC of this heartbeat [ns].
    pub heartbeat_ns: u64,
    /// CPU time used so far (user + system) [ns].
    pub cpu_ns: u64,
    /// Peak resident set size [KiB].
    pub max_rss_kib: u64,
    /// Since the process started [ns].
    pub uptime_ns: u64,
    /// Gaps in the input stream (each one or more missing samples).
    pub gaps: u64,
    /// Of those, the ones short enough to be bridged (`[detection] max_bridged_gap_s`):
    /// the observers stepped through them and the windows went on.
    pub bridged_gaps: u64,
    /// Aggregator: 1 while the detector cannot vote (thresholds not yet known, windows
    /// refilling after a long gap or a restart), 0 once it can.
    pub not_armed: u32,
    /// The longest this process lets pass before its next heartbeat [ms]:
    /// `qos::HEARTBEAT_MS` while data moves through it, `qos::IDLE_HEARTBEAT_MS` while
    /// idle (0 from a process that does not say: take `qos::HEARTBEAT_MS`).
    pub heartbeat_period_ms: u32,
    /// Input lines rejected, by reason: see [`REJECT_REASONS`].
    pub rejected: [u64; 6],
}

impl ProcessStatus {
    /// How long after this heartbeat the process counts as STALE if nothing newer comes
    /// [ns]: the health deadline, or two and a half of the periods it announced (an idle
    /// process beats slower), whichever is longer.
    pub fn stale_after_ns(&self, deadline_ns: u64) -> u64 {
        let period_ms = match self.heartbeat_period_ms {
            0 => crate::qos::HEARTBEAT_MS,
            p => u64::from(p),
        };
        deadline_ns.max(period_ms * 2_500_000)
    }
}

/// The reasons of `ProcessStatus::rejected`, in order.
pub const REJECT_REASONS: [&str; 6] = [
    "malformed",
    "not_a_number",
    "non_finite",
    "out_of_range",
    "repeated_time",
    "backwards_time",
];
