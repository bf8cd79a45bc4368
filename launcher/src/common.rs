//! What every subcommand shares: the config file, fault names on the command line.

use anyhow::{bail, Result};
use std::path::Path;
use tms_config::{Config, Setup};
use tms_plant::Fault;

/// Reads and checks the config file (or the embedded defaults), designs the bank.
pub fn load_setup(path: Option<&Path>) -> Result<Setup> {
    Ok(Config::load(path)?)
}

/// The setup for a recording: the config file (or the defaults) designed at the rate of
/// the recording's timestamps, with a note on stderr when that is not `[plant] t_s`.
/// `diagnose`, `calibrate` and `start --input` all use it.
pub fn recording_setup(path: Option<&Path>, recording: &Path) -> Result<Setup> {
    let (config, redesign) = Config::read(path)?.at_recording_rate(recording)?;
    if let Some(r) = redesign {
        eprintln!("{}: {r}", recording.display());
    }
    Ok(config.setup_from(path)?)
}

/// The simulated plant's sampling and integration, over the config's `[scenario]`:
/// declared once for `simulate` and `evaluate`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct PlantArgs {
    /// Sample the simulated sensors at this rate [Hz]; the observers are designed at it
    /// [default: [scenario] rate_hz, else 1 / [plant] t_s].
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// The simulated plant's integrator: euler (the reference discrete plant), rk4 (one
    /// RK4 step per sample) or continuous (fine RK4, independent of the rate)
    /// [default: [scenario] integrator, continuous].
    #[arg(long, value_parser = parse_integrator)]
    pub integrator: Option<tms_plant::PlantIntegrator>,
}

fn parse_integrator(s: &str) -> Result<tms_plant::PlantIntegrator, String> {
    serde_json::from_value(serde_json::Value::String(s.into()))
        .map_err(|_| format!("`{s}`: use euler, rk4 or continuous"))
}

impl PlantArgs {
    /// These flags applied to the config's `[scenario]`.
    pub fn apply(&self, config: &mut Config) {
        if let Some(r) = self.rate_hz {
            config.scenario.rate_hz = Some(r);
        }
        if let Some(i) = self.integrator {
            config.scenario.integrator = i;
        }
    }
}

/// The setup for the simulated plant of a config: designed at its `[scenario] rate_hz`
/// (by default `[plant] t_s`), after `adjust` (command-line flags). `evaluate`,
/// `simulate` and `start` on the plant use it.
pub fn simulated_setup(path: Option<&Path>, adjust: impl FnOnce(&mut Config)) -> Result<Setup> {
    let mut config = Config::read(path)?;
    adjust(&mut config);
    let (config, redesign) = config.at_simulated_rate();
    if let Some(r) = redesign {
        eprintln!("simulated plant: {r}");
    }
    Ok(config.setup_from(path)?)
}

/// The fault, magnitude and onset parsers of the replay, so that `start`, `simulate` and
/// the replay accept the same values.
pub use tms_replay::{parse_fault, FaultChoice};

pub fn ensure_fault_magnitude(fault: Option<Fault>, magnitude: Option<f64>) -> Result<f64> {
    match (fault, magnitude) {
        (None, Some(m)) if m != 0.0 => bail!("--magnitude {m} given without a fault (--fault 0)"),
        (None, _) => Ok(0.0),
        (Some(f), m) => Ok(m.unwrap_or_else(|| f.reference_magnitude())),
    }
}
