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
//! Parsing and checking are pure; [`Config::load`] is the one function that reads a file.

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
            .map(std::path::Path::to_path_buf)
            .unwrap_or_default();
        Config::from_toml(&text)
            .map(|mut c| {
                // Paths in a config file are relative to the file, not to the caller.
                for p in [&mut c.pipeline.input, &mut c.pipeline.alarm_log]
                    .into_iter()
                    .flatten()
                {
                    if p.is_relative() {
                        *p = base.join(&*p);
                    }
                }
                c
            })
            .and_then(|c| c.setup())
            .map_err(|e| ConfigError::InFile {
                path: name,
                source: Box::new(e),
            })
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Validates every section and designs the bank (equilibrium, Jacobians, UIOs).
    pub fn setup(&self) -> Result<Setup, ConfigError> {
        self.detection.validate()?;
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
        let plant = TmsPlant::new(self.plant.clone())?;
        let lin = plant.linearise(&self.operating_point)?;
        let design = BankDesign::new(&lin, plant.p.t_s, &self.observer)?;
        Ok(Setup {
            config: self.clone(),
            plant,
            design,
        })
    }
}
