//! The configuration file: every section optional, every field defaulting to MODEL.md.
//!
//! ```toml
//! [plant]
//! ua_w_per_k = 2500.0
//! [operating_point]
//! u0 = [0.8, 0.75]
//! [observer]
//! form = "output-injection"   # or "linear"
//! [detection]
//! window_s = 1.0              # every duration in seconds, whatever the feed's rate
//! [scenario]
//! inject_at_s = 4.0
//! ```
//!
//! Parsing and checking are pure; [`Config::load`] (a configuration) and
//! [`load_calibration`] (a calibration, which [`Setup::calibration`] checks against the
//! setup) are the only functions that read a file.

use serde::{Deserialize, Serialize};
use tms_detection::{DetectionConfig, DetectionSettings};
use tms_observer::{BankDesign, ObserverConfig, ObserverError};
use tms_plant::{OperatingPoint, PlantError, PlantParams, ScenarioConfig, TmsPlant};

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub plant: PlantParams,
    pub operating_point: OperatingPoint,
    pub observer: ObserverConfig,
    pub detection: DetectionSettings,
    pub scenario: ScenarioConfig,
    pub pipeline: PipelineConfig,
    pub ingest: IngestConfig,
    pub bridge: BridgeConfig,
    pub metrics: MetricsConfig,
    pub view: ViewConfig,
    /// Alarm management: the longest shelve, chattering and flood limits.
    pub alarms: tms_alarms::AlarmPolicy,
    /// The event journal's rotation.
    pub journal: tms_alarms::RotationPolicy,
    pub fleet: FleetConfig,
    pub router: RouterConfig,
}

/// The Prometheus endpoint (`[metrics]`), served by the aggregator: the pipeline's
/// counters, each process's health, each observer's statistic against its threshold,
/// alarms and the decision latency.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MetricsConfig {
    /// Address of `GET /metrics`, e.g. `127.0.0.1:9464`; none (off) by default. Keep it on
    /// loopback (a scraper on the host, or a tunnel): it has no authentication, and the
    /// aggregator warns when it is not.
    pub listen: Option<std::net::SocketAddr>,
}

/// The live view (`[view]`, or `launcher start --view`): a process that serves the
/// Foxglove WebSocket protocol from the pipeline's view taps (samples, each observer's
/// statistic against its threshold, alarms, health), outside the lossless path.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ViewConfig {
    /// Address of the WebSocket server, e.g. `127.0.0.1:8765`; none (off) by default.
    /// Keep it on loopback (or a tunnel): the protocol has no authentication, and the
    /// view warns when it is not.
    pub listen: Option<std::net::SocketAddr>,
}

/// How a Zenoh session joins the network (`[bridge] mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ZenohMode {
    /// Talks to routers and to other peers directly; may listen.
    #[default]
    Peer,
    /// Talks to one router (or peer) it connects to; never listens.
    Client,
}

/// The Zenoh bridge (`launcher service bridge`): the pipeline's alarm and health events
/// republished on Zenoh for readers on other hosts (`launcher tail --remote`,
/// `launcher status --remote`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BridgeConfig {
    /// The launcher starts the bridge as one more supervised process.
    pub enabled: bool,
    pub mode: ZenohMode,
    /// Zenoh endpoints to connect to, `tls/HOST:PORT` (with `[fleet] tls`) or
    /// `tcp/HOST:PORT` (plain: loopback only, or a warning), a router or the desk's peer.
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on, `tls/ADDR:PORT` or `tcp/ADDR:PORT`; none by default.
    pub listen: Vec<String>,
    /// Multicast and gossip scouting (find peers and routers on the LAN by themselves).
    pub scouting: bool,
    /// First chunk(s) of every key: `<key_prefix>/<pipeline>/alarms` ...
    pub key_prefix: String,
    /// Recent alarm events held per pipeline for queries (`.../alarms/recent`).
    pub history: usize,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: ZenohMode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            scouting: false,
            key_prefix: "tms".into(),
            history: 64,
        }
    }
}

/// The fleet link's security, for whichever party this host is (a rig's bridge, the
/// router, a desk's `--remote` commands): its TLS files. With them every `tls/` endpoint
/// is TLS with mutual authentication: each side proves itself with a certificate of the
/// fleet's CA, and the router admits a party by its certificate's common name
/// (`rig:<pipeline>`, `desk:<name>`, `router`; `launcher fleet-certs` makes them).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FleetConfig {
    pub tls: Option<TlsFiles>,
}

/// PEM files; relative to the config file, and confined like its other paths.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFiles {
    /// The fleet's CA certificate: the only one a peer's certificate may be signed by.
    pub ca: std::path::PathBuf,
    /// This party's certificate, signed by `ca`.
    pub cert: std::path::PathBuf,
    /// Its private key (PKCS#8, readable by its owner only).
    pub key: std::path::PathBuf,
}

impl TlsFiles {
    /// Reads each file and checks it holds what its key says (a PEM certificate or
    /// private key), so a wrong path is an error naming the key and the file rather than
    /// a TLS handshake that fails later. The one check of the files that touches the disk.
    pub fn check_files(&self) -> Result<(), ConfigError> {
        for (key, path, marker) in [
            ("fleet.tls.ca", &self.ca, "-----BEGIN CERTIFICATE-----"),
            ("fleet.tls.cert", &self.cert, "-----BEGIN CERTIFICATE-----"),
            ("fleet.tls.key", &self.key, "PRIVATE KEY-----"),
        ] {
            let text = std::fs::read_to_string(path).map_err(|e| {
                ConfigError::Fleet(format!("{key} = {:?}: cannot read: {e}", path.display()))
            })?;
            if !text.contains(marker) {
                return Err(ConfigError::Fleet(format!(
                    "{key} = {:?}: not a PEM {}",
                    path.display(),
                    if key == "fleet.tls.key" {
                        "private key"
                    } else {
                        "certificate"
                    }
                )));
            }
        }
        Ok(())
    }
}

/// `launcher router --config`: where the router listens and whom it admits. With
/// `[fleet] tls` its access control is on and denies by default: the bridge of rig `R`
/// (certificate `rig:R`) may publish only under `<key_prefix>/R/`, a desk (`desk:D`) may
/// read every rig and send operator actions as `D` and nothing else.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RouterConfig {
    /// Endpoints to listen on, `tls/ADDR:PORT` or `tcp/ADDR:PORT` (the `--listen` flag
    /// replaces them); default `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Other routers to connect to (`--connect` replaces them).
    pub connect: Vec<String>,
    /// The rigs (their `[pipeline] name`) whose bridges it admits, as `rig:<name>`.
    pub rigs: Vec<String>,
    /// The desks it admits, as `desk:<name>`.
    pub desks: Vec<String>,
}

/// Common names are `rig:` or `desk:` and a name of letters, digits and `-`: the same
/// characters as a pipeline name, so a name is one key chunk.
pub fn check_party_name(key: &str, name: &str) -> Result<(), ConfigError> {
    if name.is_empty()
        || name.len() > 64
        || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-')
    {
        return Err(ConfigError::Fleet(format!(
            "{key} = {name:?}: 1 to 64 letters, digits and `-`"
        )));
    }
    Ok(())
}

impl RouterConfig {
    /// The checks of every config: endpoints and names valid, names unique; rigs and
    /// desks need TLS (they are told apart by their certificates).
    pub fn validate(&self, fleet: &FleetConfig) -> Result<(), ConfigError> {
        for (list, name) in [(&self.listen, "listen"), (&self.connect, "connect")] {
            for (i, e) in list.iter().enumerate() {
                let ep = parse_endpoint(&format!("router.{name}[{i}]"), e)?;
                if ep.transport == Transport::Tls && fleet.tls.is_none() {
                    return Err(ConfigError::Fleet(format!(
                        "router.{name}[{i}] = {e:?}: a tls/ endpoint needs [fleet.tls] (ca, cert, key)"
                    )));
                }
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for (list, name, cn) in [(&self.rigs, "rigs", "rig"), (&self.desks, "desks", "desk")] {
            for (i, n) in list.iter().enumerate() {
                check_party_name(&format!("router.{name}[{i}]"), n)?;
                if !seen.insert(format!("{cn}:{n}")) {
                    return Err(ConfigError::Fleet(format!(
                        "router.{name}[{i}] = {n:?}: listed twice"
                    )));
                }
            }
        }
        if fleet.tls.is_none() && !(self.rigs.is_empty() && self.desks.is_empty()) {
            return Err(ConfigError::Fleet(
                "router.rigs / router.desks: parties are told apart by their certificates; set [fleet.tls]".into(),
            ));
        }
        Ok(())
    }

    /// What the router itself adds to [`RouterConfig::validate`]: with TLS, someone to
    /// admit (a rig's config has `[fleet] tls` and no lists, and is fine).
    pub fn check_admits(&self, fleet: &FleetConfig) -> Result<(), ConfigError> {
        self.validate(fleet)?;
        if fleet.tls.is_some() && self.rigs.is_empty() && self.desks.is_empty() {
            return Err(ConfigError::Fleet(
                "router.rigs and router.desks are empty: with [fleet.tls] the router's access control admits only the parties listed there".into(),
            ));
        }
        Ok(())
    }
}

/// A Zenoh transport this build has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Tcp,
    Tls,
}

/// A Zenoh endpoint, `tcp/HOST:PORT` or `tls/HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    pub transport: Transport,
    pub host: String,
    pub port: u16,
}

impl Endpoint {
    /// 127.0.0.0/8, ::1 or `localhost`: a plain TCP link that never leaves the host.
    pub fn is_loopback(&self) -> bool {
        self.host == "localhost"
            || self
                .host
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback())
    }

    /// Plain TCP to or from another host: readable and forgeable by anyone on the path.
    pub fn plain_off_loopback(&self) -> bool {
        self.transport == Transport::Tcp && !self.is_loopback()
    }
}

/// Parses a Zenoh endpoint `tcp/HOST:PORT` or `tls/HOST:PORT` (the transports built in);
/// `key` names the config key in the error.
pub fn parse_endpoint(key: &str, e: &str) -> Result<Endpoint, ConfigError> {
    let bad = |why: &str| ConfigError::Bridge(format!("{key} = {e:?}: {why}"));
    let Some((proto, addr)) = e.split_once('/') else {
        return Err(bad("expected `tcp/HOST:PORT` or `tls/HOST:PORT`"));
    };
    let transport = match proto {
        "tcp" => Transport::Tcp,
        "tls" => Transport::Tls,
        _ => {
            return Err(bad(
                "only the `tcp` and `tls` transports are built in (expected `tcp/HOST:PORT` or `tls/HOST:PORT`)",
            ))
        }
    };
    // Zenoh's own suffixes (`?iface=..`, `#...`) are not needed here.
    let Some((host, port)) = addr.rsplit_once(':') else {
        return Err(bad(&format!(
            "expected `{proto}/HOST:PORT` (the port is missing)"
        )));
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty()
        || !host
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':'))
    {
        return Err(bad("the host must be a name or an IP address"));
    }
    let Ok(port) = port.parse::<u16>() else {
        return Err(bad("the port must be a number 0..65535"));
    };
    Ok(Endpoint {
        transport,
        host: host.to_string(),
        port,
    })
}

/// Checks a Zenoh endpoint ([`parse_endpoint`]); `key` names the config key in the error.
pub fn check_endpoint(key: &str, e: &str) -> Result<(), ConfigError> {
    parse_endpoint(key, e).map(|_| ())
}

impl BridgeConfig {
    /// `fleet`: a `tls/` endpoint needs its certificates.
    pub fn validate(&self, fleet: &FleetConfig) -> Result<(), ConfigError> {
        for (list, name) in [(&self.connect, "connect"), (&self.listen, "listen")] {
            for (i, e) in list.iter().enumerate() {
                let ep = parse_endpoint(&format!("bridge.{name}[{i}]"), e)?;
                if ep.transport == Transport::Tls && fleet.tls.is_none() {
                    return Err(ConfigError::Fleet(format!(
                        "bridge.{name}[{i}] = {e:?}: a tls/ endpoint needs [fleet.tls] (ca, cert, key)"
                    )));
                }
            }
        }
        let p = &self.key_prefix;
        if p.is_empty()
            || p.starts_with('/')
            || p.ends_with('/')
            || p.contains("//")
            || p.chars().any(|c| "*$?#".contains(c) || c.is_whitespace())
        {
            return Err(ConfigError::Bridge(format!(
                "bridge.key_prefix = {p:?}: chunks separated by `/`, no wildcards (*, $, ?, #)"
            )));
        }
        if !(1..=100_000).contains(&self.history) {
            return Err(ConfigError::Bridge(format!(
                "bridge.history = {}: must be in 1..100000",
                self.history
            )));
        }
        Ok(())
    }
}

/// Where the ingest process takes a sample's time from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TimestampSource {
    /// The feed's time column: gaps, repeats and time going backwards are detected.
    #[default]
    Feed,
    /// The arrival time: every accepted line is the next sample (no gap detection).
    Arrival,
}

/// A real sensor feed (`source = "ingest"`): where it comes from and how to read it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IngestConfig {
    /// `stdin`, `file:PATH`, `udp://HOST:PORT` or `tcp://HOST:PORT` (ingest listens).
    /// `udp://:PORT` binds to loopback (127.0.0.1).
    pub feed: Option<String>,
    /// Let UDP/TCP ingest bind to an address other than loopback (accept a feed from
    /// the network). Off by default: a sensor feed is local unless said otherwise.
    pub allow_remote: bool,
    /// With `file:`: keep reading as the file grows, like `tail -f`.
    pub follow: bool,
    pub timestamp: TimestampSource,
    /// End the stream after this many seconds without data (UDP/TCP/follow); none: never.
    pub end_after_idle_s: Option<f64>,
    /// Column names, units and plausible ranges of the feed (default: canonical CSV).
    pub format: sensor_csv::FeedFormat,
}

/// Where the live pipeline's samples come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SourceKind {
    /// The plant model running the reference scenario.
    #[default]
    Plant,
    /// A canonical-CSV recording (`input`).
    Csv,
    /// A live feed read by the ingest process (`[ingest] feed`).
    Ingest,
}

/// CPU numbers of `[pipeline] cpus` are below this (glibc's CPU_SETSIZE).
pub const MAX_CPUS: u16 = 1024;

/// The longest replay frame, `[pipeline] frame_s` [s]: longer would hold samples back for
/// a good part of the detector's own delay.
pub const MAX_FRAME_S: f64 = 0.1;

/// `launcher start` settings; each is overridden by the command-line flag of the same name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Pipeline name: letters, digits and `-`.
    pub name: String,
    pub source: SourceKind,
    /// CSV to replay with `source = "csv"`; relative to the config file.
    pub input: Option<std::path::PathBuf>,
    /// "realtime", "max" or a factor of real time such as "10".
    pub speed: String,
    /// A paced replay publishes in frames of this many seconds, as a DAQ that sends
    /// blocks: the pipeline wakes once per frame, a sample waits up to a frame [s];
    /// 0: each sample at its own time.
    pub frame_s: f64,
    /// Fault the simulated plant develops: "none", "1".."4" or a fault name.
    pub fault: String,
    /// Fault magnitude; default: the fault's Table 2 value (0.5 for the leak).
    pub magnitude: Option<f64>,
    /// Fault start [s]; default: scenario.inject_at_s (4 s).
    pub inject_at_s: Option<f64>,
    /// Sensor-noise seed of the simulated plant.
    pub seed: u64,
    /// Time to simulate [s]; default: scenario.duration_s.
    pub duration_s: Option<f64>,
    /// Thresholds from the first `baseline_s` of the stream [s].
    pub baseline_s: f64,
    /// Alarm log (JSON lines); default: <run dir>/alarms.jsonl; relative to the config file.
    pub alarm_log: Option<std::path::PathBuf>,
    /// Thresholds from this calibration file (`launcher calibrate`) instead of the
    /// baseline; relative to the config file.
    pub calibration: Option<std::path::PathBuf>,
    /// What the launcher does when one of its processes (source, UIO worker,
    /// aggregator) exits: "on-failure" (the default) restarts it after a crash or a
    /// kill, "always" also after a clean exit before the stream ended, "never" stops
    /// the pipeline. A source that finished its stream is never restarted.
    pub restart: RestartPolicy,
    /// At most this many restarts of one process within `restart_window_s`.
    pub restart_limit: u32,
    pub restart_window_s: f64,
    /// A process or stream silent this long is reported STALE, and the aggregator
    /// decides without the silent observer (isolation "degraded") [s].
    pub health_deadline_s: f64,
    /// The streaming loops of the processes on the decision path (source, UIO workers,
    /// aggregator) run under SCHED_FIFO at this priority, 1..=99 (0: the default
    /// scheduler); their set-up and teardown run under the default scheduler. Under load
    /// the default scheduler leaves a woken process waiting behind others for
    /// milliseconds; the kernel's RT throttling keeps 5 % of each core for the rest. Needs root,
    /// CAP_SYS_NICE or an RLIMIT_RTPRIO of at least this; without, a process says so in
    /// its log and runs under the default scheduler.
    pub rt_priority: u8,
    /// The processes on the decision path (source, UIO workers, aggregator) run on these
    /// CPUs only (sched_setaffinity); empty: wherever the kernel puts them. One CPU for a
    /// pipeline keeps its wake-ups on that core: on a VM a wake-up on another core is an
    /// inter-processor interrupt, and at 500 Hz each sample wakes five processes. A CPU
    /// that the host does not have is said in each process's log, which then runs anywhere.
    pub cpus: Vec<u16>,
    /// Directories, besides the config file's own, that the paths of this file
    /// (`input`, `alarm_log`, `calibration`, `[ingest] feed = "file:..."`) may point
    /// into; relative to the config file. A path outside them is an error, so a config
    /// cannot send the processes to read or write elsewhere.
    pub allowed_dirs: Vec<std::path::PathBuf>,
}

impl PipelineConfig {
    /// `health_deadline_s` in nanoseconds (at least 1 ms).
    pub fn health_deadline_ns(&self) -> u64 {
        ((self.health_deadline_s * 1e9) as u64).max(1_000_000)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    #[default]
    OnFailure,
    Always,
    Never,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            name: "default".into(),
            source: SourceKind::Plant,
            input: None,
            speed: "realtime".into(),
            frame_s: 0.0,
            fault: "coolant-leak".into(),
            magnitude: None,
            inject_at_s: None,
            seed: 1,
            duration_s: None,
            baseline_s: 4.0,
            alarm_log: None,
            calibration: None,
            restart: RestartPolicy::OnFailure,
            restart_limit: 5,
            restart_window_s: 60.0,
            health_deadline_s: 0.25,
            rt_priority: 0,
            cpus: Vec::new(),
            allowed_dirs: Vec::new(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The TOML message names the line, column and key.
    #[error("{0}")]
    Parse(String),
    #[error(transparent)]
    Plant(#[from] PlantError),
    #[error(transparent)]
    Observer(#[from] ObserverError),
    #[error(transparent)]
    Detection(#[from] tms_detection::DetectionError),
    #[error("{0}")]
    Scenario(String),
    #[error("{0}")]
    Bridge(String),
    /// `[alarms]` or `[journal]`: the message names the key.
    #[error("{0}")]
    Alarms(String),
    #[error("{0}")]
    Fleet(String),
    #[error("pipeline: {0}")]
    Pipeline(String),
    #[error("{0}")]
    Recording(String),
    // The io error is in the message and deliberately not a `source`: a chain printer
    // (`{:#}`) would say it twice.
    #[error("cannot read config file {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("cannot read calibration file {path}: {error}")]
    CalibrationIo { path: String, error: std::io::Error },
    #[error("invalid config file {path}: {source}")]
    InFile {
        path: String,
        source: Box<ConfigError>,
    },
    #[error("{key} = {path:?} is outside the directories this config may name ({allowed}); add its directory to [pipeline] allowed_dirs")]
    PathOutside {
        key: &'static str,
        path: String,
        allowed: String,
    },
    #[error("calibration {path}: {source}")]
    Calibration {
        path: String,
        source: tms_detection::CalibrationError,
    },
}

/// Reads a calibration file (`launcher calibrate`) and checks it against the detection
/// settings it will be used with. Errors name the file.
pub fn load_calibration(
    path: &std::path::Path,
    detection: &DetectionConfig,
) -> Result<tms_detection::Calibration, ConfigError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|error| ConfigError::CalibrationIo {
        path: name.clone(),
        error,
    })?;
    let cal = tms_detection::Calibration::from_toml(&text)
        .and_then(|c| c.check_against(detection).map(|()| c))
        .map_err(|source| ConfigError::Calibration { path: name, source })?;
    Ok(cal)
}

/// A calibration file accepted for a setup: what the detector takes its thresholds from,
/// and what its user should know before trusting them.
#[derive(Debug, Clone)]
pub struct CheckedCalibration {
    pub calibration: tms_detection::Calibration,
    /// The thresholds for the configured statistic (paper, signed mean, CUSUM).
    pub source: tms_detection::ThresholdSource,
    /// Short calibrations, CUSUM drifts below the median's error, ...
    pub warnings: Vec<String>,
}

impl Setup {
    /// Reads a calibration file and checks it against this setup: window and statistic
    /// ([`load_calibration`]), the observer poles it was made with, and the plant
    /// parameters it identified. The one check of record: `diagnose`, `start`, the
    /// aggregator (however it is started) and `evaluate` all call it, so live and offline
    /// accept and refuse the same files with the same message.
    pub fn calibration(&self, path: &std::path::Path) -> Result<CheckedCalibration, ConfigError> {
        let calibration = load_calibration(path, &self.detection)?;
        let named = |source| ConfigError::Calibration {
            path: path.display().to_string(),
            source,
        };
        calibration.check_rate(self.plant.p.t_s).map_err(named)?;
        calibration
            .check_lambda(self.design.lambdas())
            .map_err(named)?;
        calibration
            .check_identified(|k| self.config.plant.identifiable(k))
            .map_err(named)?;
        let source = calibration
            .threshold_source(&self.detection)
            .map_err(named)?;
        let warnings = calibration.warnings_for(&self.detection);
        Ok(CheckedCalibration {
            calibration,
            source,
            warnings,
        })
    }
}

/// The plant and the observer bank designed from a configuration at one sample time
/// (`[plant] t_s`, which [`Config::at_feed_rate`] sets from a feed), ready to run.
#[derive(Debug, Clone)]
pub struct Setup {
    pub config: Config,
    pub plant: TmsPlant,
    pub design: BankDesign,
    /// `[detection]` in samples at this sample time.
    pub detection: DetectionConfig,
}

impl Setup {
    /// The design's sample time [s].
    pub fn t_s(&self) -> f64 {
        self.plant.p.t_s
    }

    /// Whole samples in `seconds` at the design's rate (at least one).
    pub fn samples(&self, seconds: f64) -> usize {
        tms_detection::samples_in(seconds, self.t_s())
    }
}

/// Keys that were in samples (or milliseconds) and are now in seconds: a file that
/// still has one gets the new key's name rather than a bare "unknown field".
const RENAMED_KEYS: [(&str, &str); 11] = [
    ("window_samples", "[detection] window_s = 1.0 (seconds)"),
    (
        "persistence_samples",
        "[detection] persistence_s = 0.05 (seconds)",
    ),
    ("clear_after_samples", "[detection] clear_after_s (seconds)"),
    (
        "cusum_arl0_samples",
        "[detection] cusum_arl0_s = 2e7 (seconds)",
    ),
    (
        "schedule_every",
        "[observer] schedule_every_s = 0.05 (seconds)",
    ),
    (
        "rk4_substeps",
        "[observer] rk4_step_s = 0.002 (the longest sub-step, seconds)",
    ),
    ("baseline_samples", "[pipeline] baseline_s = 4.0 (seconds)"),
    (
        "health_deadline_ms",
        "[pipeline] health_deadline_s = 0.25 (seconds)",
    ),
    ("n_samples", "[scenario] duration_s = 20.0 (seconds)"),
    ("heat_step_k", "[scenario] heat_step_s = 4.0 (seconds)"),
    ("k_inj", "[scenario] inject_at_s = 4.0 (seconds)"),
];

/// The rate a feed was sampled at against the design's, when they differ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Redesign {
    pub feed_t_s: f64,
    pub config_t_s: f64,
}

impl std::fmt::Display for Redesign {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the feed is sampled every {} s ({:.1} Hz): the observers are designed and the detector's durations counted at that rate ([plant] t_s = {} s is for feeds that do not say)",
            self.feed_t_s,
            1.0 / self.feed_t_s,
            self.config_t_s
        )
    }
}

impl Config {
    /// MODEL.md as the paper has it: the reference plant is the Euler map g and the
    /// observers are designed on it (deploy/paper.toml). The default instead simulates
    /// the plant as a continuous system and designs on RK4, as a real rig needs.
    pub fn paper() -> Self {
        Self {
            observer: ObserverConfig::paper(),
            scenario: ScenarioConfig::paper(),
            ..Self::default()
        }
    }

    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| {
            let msg = e.to_string();
            match RENAMED_KEYS
                .iter()
                .find(|(old, _)| msg.contains(&format!("unknown field `{old}`")))
            {
                Some((old, new)) => ConfigError::Parse(format!("{msg}\n`{old}` is now {new}")),
                None => ConfigError::Parse(msg),
            }
        })
    }

    /// This configuration for a feed sampled every `feed_t_s` (measured from its
    /// timestamps, or the simulated plant's output rate): `[plant] t_s` becomes the
    /// feed's, so the design and every duration follow the feed. `Some` says what
    /// changed, for the user to see.
    pub fn at_feed_rate(mut self, feed_t_s: Option<f64>) -> (Self, Option<Redesign>) {
        let Some(feed) = feed_t_s.filter(|t| t.is_finite() && *t > 0.0) else {
            return (self, None);
        };
        let config_t_s = self.plant.t_s;
        if ((feed - config_t_s) / config_t_s).abs() <= 1e-9 {
            return (self, None);
        }
        self.plant.t_s = feed;
        let note = Redesign {
            feed_t_s: feed,
            config_t_s,
        };
        (self, Some(note))
    }

    /// This configuration for its own simulated plant, which is sampled at `[scenario]
    /// rate_hz` (by default `[plant] t_s`): the design follows, as for any feed.
    pub fn at_simulated_rate(self) -> (Self, Option<Redesign>) {
        let t_s = self.scenario.output_t_s(self.plant.t_s);
        self.at_feed_rate(Some(t_s))
    }

    /// This configuration for the recording at `path`: designed at the rate of its
    /// timestamps ([`Config::at_feed_rate`]). What `diagnose`, `calibrate` and
    /// `start --input` all do, so a recording gives the same design offline and live.
    pub fn at_recording_rate(
        self,
        path: &std::path::Path,
    ) -> Result<(Self, Option<Redesign>), ConfigError> {
        let t_s = sensor_csv::recording_sample_time(path)
            .map_err(|e| ConfigError::Recording(e.to_string()))?;
        Ok(self.at_feed_rate(t_s))
    }

    /// Reads a config file (the embedded defaults for None) without designing: its
    /// paths resolved and confined. Errors name the file.
    pub fn read(path: Option<&std::path::Path>) -> Result<Config, ConfigError> {
        let Some(path) = path else {
            return Ok(Config::default());
        };
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: name.clone(),
            error,
        })?;
        let base = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(
                || std::path::PathBuf::from("."),
                std::path::Path::to_path_buf,
            );
        Config::from_toml(&text)
            .and_then(|c| c.confine_paths(&base))
            .and_then(|c| c.check().map(|()| c))
            .map_err(|e| ConfigError::InFile {
                path: name,
                source: Box::new(e),
            })
    }

    /// Reads a config file (the embedded defaults for None) and designs the bank at its
    /// `[plant] t_s`. Errors name the file.
    pub fn load(path: Option<&std::path::Path>) -> Result<Setup, ConfigError> {
        Config::read(path)?.setup_from(path)
    }

    /// [`Config::setup`] of a configuration read from `path`: errors name the file.
    pub fn setup_from(&self, path: Option<&std::path::Path>) -> Result<Setup, ConfigError> {
        self.setup().map_err(|e| match path {
            Some(p) => ConfigError::InFile {
                path: p.display().to_string(),
                source: Box::new(e),
            },
            None => e,
        })
    }

    /// Resolves the file's paths relative to its directory `base` and checks that each
    /// lies inside `base` or one of `[pipeline] allowed_dirs`. Afterwards every path is
    /// absolute and `allowed_dirs` holds the directories as resolved, so the effective
    /// config that the launcher hands to its processes passes the same check.
    fn confine_paths(mut self, base: &std::path::Path) -> Result<Self, ConfigError> {
        let base = normalise(base);
        let mut allowed = vec![base.clone()];
        for d in &self.pipeline.allowed_dirs {
            allowed.push(normalise(&base.join(d)));
        }
        let check = |key: &'static str, p: &std::path::Path| {
            let full = normalise(&base.join(p));
            if allowed.iter().any(|a| full.starts_with(a)) {
                Ok(full)
            } else {
                Err(ConfigError::PathOutside {
                    key,
                    path: p.display().to_string(),
                    allowed: allowed
                        .iter()
                        .map(|a| a.display().to_string())
                        .collect::<Vec<_>>()
                        .join(", "),
                })
            }
        };
        let pc = &mut self.pipeline;
        for (key, slot) in [
            ("pipeline.input", &mut pc.input),
            ("pipeline.alarm_log", &mut pc.alarm_log),
            ("pipeline.calibration", &mut pc.calibration),
        ] {
            if let Some(p) = slot.as_mut() {
                *p = check(key, p)?;
            }
        }
        if let Some(t) = self.fleet.tls.as_mut() {
            for (key, p) in [
                ("fleet.tls.ca", &mut t.ca),
                ("fleet.tls.cert", &mut t.cert),
                ("fleet.tls.key", &mut t.key),
            ] {
                *p = check(key, p)?;
            }
        }
        if let Some(f) = self.ingest.feed.as_mut() {
            if let Some(p) = f.strip_prefix("file:") {
                *f = format!(
                    "file:{}",
                    check("ingest.feed", std::path::Path::new(p))?.display()
                );
            }
        }
        self.pipeline.allowed_dirs = allowed;
        Ok(self)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Validates every section and designs the bank (equilibrium, Jacobians, UIOs).
    pub fn setup(&self) -> Result<Setup, ConfigError> {
        self.check()?;
        let plant = TmsPlant::new(self.plant.clone())?;
        let t_s = plant.p.t_s;
        let lin = plant.linearise_by(&self.operating_point, self.observer.discretisation(t_s)?)?;
        let design = BankDesign::new(&lin, t_s, &self.observer)?;
        let mut detection = self.detection.at_rate(t_s)?;
        if tms_observer::ObserverBank::restarts_settled(&design) {
            detection.restart_settle_samples = Some(0);
        }
        // The transient model's rates are wrong until its filters have settled
        // (`TransientModel::settle_s`): nobody votes before, at the start (the threshold
        // source arms after the longest re-arm) or after a gap too long for the bank to
        // bridge the rates across (`TransientModel::bridged_gap_s`).
        if let Some(tm) = self.observer.transient.as_ref() {
            detection.rates_settle_samples = tm.settle_samples(t_s);
            detection.rates_bridged_samples = tm.bridged_samples(t_s);
        }
        Ok(Setup {
            config: self.clone(),
            detection,
            plant,
            design,
        })
    }

    /// The checks that need no design: every section's values.
    pub fn check(&self) -> Result<(), ConfigError> {
        self.detection.at_rate(self.plant.t_s)?;
        self.bridge.validate(&self.fleet)?;
        self.router.validate(&self.fleet)?;
        self.alarms
            .validate()
            .and_then(|()| self.journal.validate())
            .map_err(|e| ConfigError::Alarms(e.to_string()))?;
        if !(self.pipeline.baseline_s.is_finite() && self.pipeline.baseline_s > 0.0) {
            return Err(ConfigError::Pipeline(format!(
                "baseline_s = {} must be a duration > 0 [s]",
                self.pipeline.baseline_s
            )));
        }
        if !(self.pipeline.health_deadline_s.is_finite() && self.pipeline.health_deadline_s > 0.0) {
            return Err(ConfigError::Pipeline(format!(
                "health_deadline_s = {} must be a duration > 0 [s]",
                self.pipeline.health_deadline_s
            )));
        }
        if !(self.pipeline.frame_s.is_finite()
            && (0.0..=MAX_FRAME_S).contains(&self.pipeline.frame_s))
        {
            return Err(ConfigError::Pipeline(format!(
                "frame_s = {} must be 0 (each sample at its time) to {MAX_FRAME_S} [s]",
                self.pipeline.frame_s
            )));
        }
        if self.pipeline.rt_priority > 99 {
            return Err(ConfigError::Pipeline(format!(
                "rt_priority = {} must be 0 (the default scheduler) to 99",
                self.pipeline.rt_priority
            )));
        }
        if let Some(c) = self.pipeline.cpus.iter().find(|c| **c >= MAX_CPUS) {
            return Err(ConfigError::Pipeline(format!(
                "cpus = {:?}: CPU {c} is not a CPU number (0 to {})",
                self.pipeline.cpus,
                MAX_CPUS - 1
            )));
        }
        self.scenario
            .validate_for(self.plant.t_s)
            .map_err(|e| ConfigError::Scenario(e.to_string()))?;
        Ok(())
    }
}

/// An absolute path with `.` and `..` resolved and symbolic links of its existing part
/// followed (`std::fs::canonicalize` of the longest existing ancestor): a link inside
/// an allowed directory that points out of it is seen for what it is.
fn normalise(p: &std::path::Path) -> std::path::PathBuf {
    use std::path::{Component, PathBuf};
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    let mut out = PathBuf::new();
    for c in abs.components() {
        match c {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    // Follow links on the part that exists.
    let mut existing = out.clone();
    let mut rest = Vec::new();
    while !existing.exists() {
        match existing.file_name() {
            Some(n) => rest.push(n.to_os_string()),
            None => break,
        }
        if !existing.pop() {
            break;
        }
    }
    let mut resolved = std::fs::canonicalize(&existing).unwrap_or(existing);
    for n in rest.into_iter().rev() {
        resolved.push(n);
    }
    resolved
}
