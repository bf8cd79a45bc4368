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
//! kappa = 15.0
//! [scenario]
//! k_inj = 2000
//! ```
//!
//! Parsing and checking are pure; [`Config::load`] (a configuration) and
//! [`load_calibration`] (a calibration, which [`Setup::calibration`] checks against the
//! setup) are the only functions that read a file.

use serde::{Deserialize, Serialize};
use tms_detection::DetectionConfig;
use tms_observer::{BankDesign, ObserverConfig, ObserverError};
use tms_plant::{OperatingPoint, PlantError, PlantParams, ScenarioConfig, TmsPlant};

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub plant: PlantParams,
    pub operating_point: OperatingPoint,
    pub observer: ObserverConfig,
    pub detection: DetectionConfig,
    pub scenario: ScenarioConfig,
    pub pipeline: PipelineConfig,
    pub ingest: IngestConfig,
    pub bridge: BridgeConfig,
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
    /// Zenoh endpoints to connect to, `tcp/HOST:PORT` (a router, or the desk's peer).
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on, `tcp/ADDR:PORT`; none by default.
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

/// Checks a Zenoh endpoint of the form `tcp/HOST:PORT` (the one transport built in);
/// `key` names the config key in the error.
pub fn check_endpoint(key: &str, e: &str) -> Result<(), ConfigError> {
    let bad = |why: &str| Err(ConfigError::Bridge(format!("{key} = {e:?}: {why}")));
    let Some((proto, addr)) = e.split_once('/') else {
        return bad("expected `tcp/HOST:PORT`");
    };
    if proto != "tcp" {
        return bad("only the `tcp` transport is built in (expected `tcp/HOST:PORT`)");
    }
    // Zenoh's own suffixes (`?iface=..`, `#...`) are not needed here.
    let Some((host, port)) = addr.rsplit_once(':') else {
        return bad("expected `tcp/HOST:PORT` (the port is missing)");
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty()
        || !host
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':'))
    {
        return bad("the host must be a name or an IP address");
    }
    if port.parse::<u16>().is_err() {
        return bad("the port must be a number 0..65535");
    }
    Ok(())
}

impl BridgeConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (list, name) in [(&self.connect, "connect"), (&self.listen, "listen")] {
            for (i, e) in list.iter().enumerate() {
                check_endpoint(&format!("bridge.{name}[{i}]"), e)?;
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
    /// Fault the simulated plant develops: "none", "1".."4" or a fault name.
    pub fault: String,
    /// Fault magnitude; default: the fault's Table 2 value (0.5 for the leak).
    pub magnitude: Option<f64>,
    /// Fault start [s]; default: scenario.k_inj x t_s (4 s).
    pub inject_at_s: Option<f64>,
    /// Sensor-noise seed of the simulated plant.
    pub seed: u64,
    /// Samples to simulate; default: scenario.n_samples.
    pub steps: Option<usize>,
    /// Thresholds from the first K samples of the stream.
    pub baseline_samples: usize,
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
    /// decides without the silent observer (isolation "degraded") [ms].
    pub health_deadline_ms: u64,
    /// Directories, besides the config file's own, that the paths of this file
    /// (`input`, `alarm_log`, `calibration`, `[ingest] feed = "file:..."`) may point
    /// into; relative to the config file. A path outside them is an error, so a config
    /// cannot send the processes to read or write elsewhere.
    pub allowed_dirs: Vec<std::path::PathBuf>,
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
            fault: "coolant-leak".into(),
            magnitude: None,
            inject_at_s: None,
            seed: 1,
            steps: None,
            baseline_samples: 2000,
            alarm_log: None,
            calibration: None,
            restart: RestartPolicy::OnFailure,
            restart_limit: 5,
            restart_window_s: 60.0,
            health_deadline_ms: 250,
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
    #[error("scenario: {0}")]
    Scenario(String),
    #[error("{0}")]
    Bridge(String),
    #[error("cannot read config file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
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
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        path: name.clone(),
        source,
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
        let calibration = load_calibration(path, &self.config.detection)?;
        let named = |source| ConfigError::Calibration {
            path: path.display().to_string(),
            source,
        };
        calibration
            .check_lambda(self.design.lambdas())
            .map_err(named)?;
        calibration
            .check_identified(|k| self.config.plant.identifiable(k))
            .map_err(named)?;
        let source = calibration
            .threshold_source(&self.config.detection)
            .map_err(named)?;
        let warnings = calibration.warnings_for(&self.config.detection);
        Ok(CheckedCalibration {
            calibration,
            source,
            warnings,
        })
    }
}

/// The plant and the observer bank designed from a configuration, ready to run.
#[derive(Debug, Clone)]
pub struct Setup {
    pub config: Config,
    pub plant: TmsPlant,
    pub design: BankDesign,
}

impl Config {
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))
    }

    /// Reads a config file (the embedded defaults for None) and designs the bank.
    /// Errors name the file.
    pub fn load(path: Option<&std::path::Path>) -> Result<Setup, ConfigError> {
        let Some(path) = path else {
            return Config::default().setup();
        };
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: name.clone(),
            source,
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
            .and_then(|c| c.setup())
            .map_err(|e| ConfigError::InFile {
                path: name,
                source: Box::new(e),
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
        self.detection.validate()?;
        self.bridge.validate()?;
        let s = &self.scenario;
        if s.n_samples == 0 {
            return Err(ConfigError::Scenario("n_samples must be >= 1".into()));
        }
        if s.k_inj == 0 || s.k_inj >= s.n_samples {
            return Err(ConfigError::Scenario(format!(
                "k_inj = {} must be in 1..n_samples ({}): the samples before it are the baseline",
                s.k_inj, s.n_samples
            )));
        }
        if !s.heat_step_w.iter().all(|v| v.is_finite()) {
            return Err(ConfigError::Scenario("heat_step_w must be finite".into()));
        }
        if s.heat_profile.iter().flatten().any(|v| !v.is_finite())
            || s.heat_profile.windows(2).any(|w| w[1][0] <= w[0][0])
        {
            return Err(ConfigError::Scenario(
                "heat_profile: points [t_s, dQ_pemfc_w, dQ_cond_w], finite, times increasing"
                    .into(),
            ));
        }
        if let Some(c) = &s.controller {
            let gains = c.kp_per_k.iter().chain(c.ki_per_k_s.iter());
            if gains.clone().any(|g| !g.is_finite() || *g < 0.0)
                || !(0.0..1.0).contains(&c.u_min)
                || c.t_ref_k.is_some_and(|t| !(t.is_finite() && t > 0.0))
            {
                return Err(ConfigError::Scenario(
                    "controller: gains finite and >= 0, u_min in [0, 1), t_ref_k > 0".into(),
                ));
            }
        }
        let m = &s.mismatch;
        if !(m.ua_scale.is_finite()
            && m.ua_scale > 0.0
            && m.m_h_hex_scale.is_finite()
            && m.m_h_hex_scale > 0.0)
        {
            return Err(ConfigError::Scenario(
                "mismatch: ua_scale and m_h_hex_scale must be finite and > 0".into(),
            ));
        }
        let plant = TmsPlant::new(self.plant.clone())?;
        let lin = plant.linearise_by(&self.operating_point, self.observer.discretisation())?;
        let design = BankDesign::new(&lin, plant.p.t_s, &self.observer)?;
        Ok(Setup {
            config: self.clone(),
            plant,
            design,
        })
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
