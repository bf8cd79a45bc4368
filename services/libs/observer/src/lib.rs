//! Unknown-input observer bank for the TMS (MODEL.md 5).
//!
//! Pure: no I/O, no bus, no globals. [`BankDesign`] builds and checks the four
//! observers; [`ObserverBank`] runs them on a measurement stream, one allocation-free
//! step per sample; [`PlainObserver`] is the non-decoupled baseline.
//!
//! The design options, the fault-size estimator's measured accuracy and what differs from
//! the paper: README.md beside this crate.

pub mod bank;
pub mod design;
pub mod identify;
pub mod lead;
pub mod magnitude;
pub mod transient;

pub use bank::{BankOutput, Evaluation, NominalPrediction, ObserverBank, PlainObserver};
pub use design::{
    BankDesign, ObserverConfig, ObserverError, ObserverForm, RowVector6, Schedule, UioDesign,
};
pub use identify::{
    identify, identify_lags, identify_pinned, FittedParameter, Identification, IdentifyError,
    LagIdentification, PinnedIdentification, RefusedParameter,
};
pub use lead::{LeadCompensator, SensorLag};
pub use magnitude::{MagnitudeEstimate, MagnitudeEstimator, ESTIMATE_EVERY};
pub use transient::{RateFeatures, TransientModel};
