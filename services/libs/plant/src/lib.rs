//! The TMS plant of a PEMFC propulsion unit (MODEL.md sections 1-4 and 7).
//!
//! Pure: no I/O, no globals; the scenario noise is deterministic given a seed.

pub use nalgebra;

pub mod discretisation;
pub mod linearise;
pub mod model;
pub mod params;
pub mod scenario;
pub mod sensors;
pub mod simulation;

pub use discretisation::{Discretisation, Integrator};
pub use linearise::{ContinuousJacobians, Linearisation, Matrix6x2, Matrix6x4};
pub use model::{idx, Fault, Matrix6, TmsPlant, Vector2, Vector4, Vector6};
pub use params::{excitation_for, OperatingPoint, PlantParams, IDENTIFIABLE, PHYSICAL};
pub use scenario::{
    fault_list, FaultInjection, FaultListError, FaultShape, FaultSpecError, PiController,
    PlantIntegrator, PlantMismatch, ScenarioConfig, ScenarioError,
};
pub use sensors::SensorConfig;
pub use simulation::{Measurement, Simulation};

/// Whole samples in `seconds` at sample time `t_s`, at least one: how every duration of
/// the configuration (windows, persistence, baseline, blocks) becomes a count.
pub fn samples_in(seconds: f64, t_s: f64) -> usize {
    ((seconds / t_s).round() as usize).max(1)
}

/// Channel names of y in the canonical order (also the canonical CSV's columns).
pub const CHANNELS: [&str; 6] = ["T_fc", "T_h_out", "T_c_out", "w_pump", "I_pump", "w_fan"];
/// SI units of the six channels.
pub const CHANNEL_UNITS: [&str; 6] = ["K", "K", "K", "rad/s", "A", "rad/s"];

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlantError {
    #[error("plant parameter `{name}` = {value}: {why}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error("no equilibrium: {0}")]
    NoEquilibrium(&'static str),
}
