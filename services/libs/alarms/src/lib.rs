//! Alarm management for the pipeline, pure (no I/O, no clock of its own):
//!
//! - [`lifecycle`]: each fault's alarm through the ISA-18.2 / IEC 62682 states
//!   (unacknowledged, acknowledged, returned-to-normal unacknowledged, normal, shelved,
//!   out of service), with chattering and flood (EEMUA 191) detection, on the caller's
//!   clock.
//! - [`journal`]: when the event journal rotates, what its files are called, in which
//!   order they are read, and where it lives (a state directory that survives reboots).
//! - [`wall`]: RFC 3339 stamps, the durations and times people type, run ids.

pub mod journal;
pub mod lifecycle;
pub mod wall;

pub use journal::{reading_order, rotated_name, state_dir, RotationPolicy};
pub use lifecycle::{
    Action, Alarm, AlarmBoard, AlarmPolicy, AlarmState, Change, Notice, PolicyError, Refusal,
    Shelve, ShelveEnd, FAULTS,
};
pub use wall::{parse_duration_s, parse_instant, parse_rfc3339, rfc3339_ns, RunId, TimeError};
