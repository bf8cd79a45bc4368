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
        Config::from_toml(&text)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_spec_defaults() {
        assert_eq!(Config::from_toml("").unwrap(), Config::default());
    }

    #[test]
    fn unknown_key_is_named_with_its_line() {
        let err = Config::from_toml("[detection]\nkappa = 6.0\nkapa = 1.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("kapa"), "{err}");
        assert!(err.contains("line 3"), "{err}");
    }

    #[test]
    fn unknown_section_is_named() {
        let err = Config::from_toml("[detecton]\nkappa = 6.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("detecton"), "{err}");
    }

    #[test]
    fn wrong_type_is_named() {
        let err = Config::from_toml("[plant]\nua_w_per_k = \"big\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("ua_w_per_k") || err.contains("line 2"),
            "{err}"
        );
    }

    #[test]
    fn round_trips_through_toml() {
        let c = Config::default();
        assert_eq!(Config::from_toml(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn bad_scenario_is_an_error_not_a_panic() {
        let c = Config::from_toml("[scenario]\nk_inj = 20000\n").unwrap();
        assert!(matches!(c.setup(), Err(ConfigError::Scenario(_))));
    }
}
