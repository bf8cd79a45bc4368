//! Offline evaluation of the observer bank (MODEL.md 7).
//!
//! Pure computation: a run is the reference scenario simulated, observed and detected
//! with the same library code the live pipeline uses; a campaign is many such runs,
//! deterministic given its seed whatever the number of threads.
//!
//! What was measured with it (robustness, minimal detectable faults, speed), each figure
//! with its command: README.md beside this crate.

pub mod calibrate;
pub mod campaign;
pub mod commission;
pub mod mdf;
pub mod report;
pub mod robustness;
pub mod run;
pub mod trace;

pub use calibrate::{
    calibrate, calibrate_simulated, identify_parameters, identify_simulated, whiten_simulated,
    whitening_poles, IdentifyFailure,
};
pub use campaign::{
    aggregate, run_campaign, run_campaign_observed, run_campaign_with, CampaignResult, Case,
    CaseResult, ObserverStats,
};
pub use commission::{commission, CommissionError, CommissionOptions, Commissioning};
pub use mdf::{mdf_table, MdfDetector, MdfOptions, MdfResult};
pub use report::{markdown_table, sweep_table};
pub use run::{run_scenario, run_scenario_with, ObserverRun, RunResult, ThresholdPolicy};
pub use trace::{
    linearisation_trace, trace_scenario, Excitation, LinearisationTrace, ScenarioTrace,
    TraceOptions,
};
