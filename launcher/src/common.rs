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
pub fn recording_setup(config: Option<&Path>, recording: &Path) -> Result<Setup> {
    let (config, redesign) = Config::read(config)?.at_recording_rate(recording)?;
    if let Some(r) = redesign {
        eprintln!("{}: {r}", recording.display());
    }
    Ok(config.setup()?)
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
