//! What every subcommand shares: the config file, fault names on the command line.

use anyhow::{bail, Result};
use std::path::Path;
use tms_config::{Config, Setup};
use tms_plant::Fault;

/// Reads and checks the config file (or the embedded defaults), designs the bank.
pub fn load_setup(path: Option<&Path>) -> Result<Setup> {
    Ok(Config::load(path)?)
}

/// A fault as typed on the command line; None is fault-free.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultChoice(pub Option<Fault>);

/// A fault as typed: 0 / none for fault-free, 1..4 or a name.
pub fn parse_fault(s: &str) -> Result<FaultChoice, String> {
    if s == "0" || s == "none" {
        return Ok(FaultChoice(None));
    }
    Fault::parse(s)
        .map(|f| FaultChoice(Some(f)))
        .ok_or_else(|| {
            format!(
                "`{s}` is not a fault: use 0 (none), 1..4 or one of {}",
                Fault::ALL.map(Fault::name).join(", ")
            )
        })
}

pub fn parse_magnitude(s: &str) -> Result<f64, String> {
    let x: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !(0.0..1.0).contains(&x) {
        return Err(format!("magnitude {x} must be in [0, 1)"));
    }
    Ok(x)
}

pub fn ensure_fault_magnitude(fault: Option<Fault>, magnitude: Option<f64>) -> Result<f64> {
    match (fault, magnitude) {
        (None, Some(m)) if m != 0.0 => bail!("--magnitude {m} given without a fault (--fault 0)"),
        (None, _) => Ok(0.0),
        (Some(f), m) => Ok(m.unwrap_or_else(|| f.reference_magnitude())),
    }
}
