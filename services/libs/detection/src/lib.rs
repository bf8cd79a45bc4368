//! Residual conditioning and detection (MODEL.md 6).
//!
//! Pure: no I/O, no globals. [`Detector`] turns the four residual streams of an
//! observer bank into raise/clear [`AlarmEvent`]s; its parts ([`MovingAverage`],
//! [`Threshold`], [`Persistence`]) are public for offline analysis.
//!
//! The rule, the alarm events' fields and the statistics: README.md beside this crate.

pub mod calibration;
pub mod detector;
pub mod moving_average;
pub mod persistence;
pub mod record;
pub mod statistic;
pub mod threshold;

pub use calibration::{Calibration, CalibrationError, ObserverCalibration};
pub use detector::{
    AlarmEvent, Decision, Detector, DetectorStep, Diagnosis, EventKind, Gap, ThresholdSource,
};
pub use moving_average::MovingAverage;
pub use persistence::{Persistence, Transition};
pub use record::AlarmRecord;
pub use statistic::{
    cusum_threshold, cusum_thresholds, fit_whitening_pole, siegmund_arl0, CusumState,
    ResidualStats, Rule, Statistic,
};
pub use threshold::{median, Threshold};

use serde::{Deserialize, Serialize};
use tms_plant::Fault;

/// `[detection]` as a user writes it (MODEL.md 6): every duration in seconds, so one
/// file means the same detector at any feed rate. [`DetectionSettings::at_rate`] turns
/// it into the sample counts the detector runs on ([`DetectionConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectionSettings {
    /// Moving-average window M [s].
    pub window_s: f64,
    /// Persistence L [s]: how long a statistic stays above its threshold to raise.
    pub persistence_s: f64,
    /// How long below the threshold to clear [s] (default: the persistence).
    pub clear_after_s: Option<f64>,
    /// How long an observer stays above its threshold to raise while another one is
    /// raised [s] (default: the persistence): telling a second fault beside the first
    /// takes at least the evidence the first took, and a fault's own transient may brush
    /// another observer's threshold.
    pub second_raise_after_s: Option<f64>,
    pub kappa: f64,
    pub c_mad: f64,
    pub eps: f64,
    /// Floor of the paper statistic's thresholds.
    pub threshold_min: f64,
    pub statistic: Statistic,
    /// CUSUM drifts k_i in units of the residual's robust spread, OR'ed.
    pub cusum_drifts: Vec<f64>,
    /// In-control average run length per observer [s] (sets the CUSUM thresholds).
    pub cusum_arl0_s: f64,
    /// The longest run of missing samples the observers step through [s] (the
    /// windows go on); a longer gap restarts them and the detector re-arms after two
    /// windows (the observers settle, then the windows refill).
    pub max_bridged_gap_s: f64,
    /// Test only the sign a fault moves the residual (signed mean and CUSUM): each W_j
    /// is signed so that its own fault, which is never negative, raises r_j, so an
    /// excursion below the centre is model error, never that fault. False: two-sided.
    pub one_sided: bool,
}

impl Default for DetectionSettings {
    fn default() -> Self {
        Self {
            window_s: 1.0,
            persistence_s: 0.05,
            clear_after_s: None,
            second_raise_after_s: None,
            kappa: 15.0,
            c_mad: 1.4826,
            eps: 1e-12,
            threshold_min: 1e-3,
            statistic: Statistic::Paper,
            cusum_drifts: vec![0.025, 0.25],
            cusum_arl0_s: 2e7,
            max_bridged_gap_s: 0.05,
            one_sided: false,
        }
    }
}

pub use tms_plant::samples_in;

impl DetectionSettings {
    /// The detector's sample counts at sample time `t_s` (each duration rounded to whole
    /// samples, at least one). Errors name the key.
    pub fn at_rate(&self, t_s: f64) -> Result<DetectionConfig, DetectionError> {
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(DetectionError::Config(format!(
                    "{key} = {v} must be a finite duration > 0 [s]"
                )))
            }
        };
        if !(t_s.is_finite() && t_s > 0.0) {
            return Err(DetectionError::Config(format!(
                "sample time {t_s} s must be > 0"
            )));
        }
        let window = positive("window_s", self.window_s)?;
        let persistence = positive("persistence_s", self.persistence_s)?;
        let optional = |key: &str, v: Option<f64>| {
            v.map(|v| positive(key, v).map(|v| samples_in(v, t_s)))
                .transpose()
        };
        let clear = optional("clear_after_s", self.clear_after_s)?;
        let second = optional("second_raise_after_s", self.second_raise_after_s)?;
        let arl0 = positive("cusum_arl0_s", self.cusum_arl0_s)?;
        if !(self.max_bridged_gap_s.is_finite() && self.max_bridged_gap_s >= 0.0) {
            return Err(DetectionError::Config(format!(
                "max_bridged_gap_s = {} must be a finite duration >= 0 [s]",
                self.max_bridged_gap_s
            )));
        }
        let cfg = DetectionConfig {
            window_samples: samples_in(window, t_s),
            persistence_samples: samples_in(persistence, t_s),
            clear_after_samples: clear,
            second_raise_after_samples: second,
            kappa: self.kappa,
            c_mad: self.c_mad,
            eps: self.eps,
            threshold_min: self.threshold_min,
            statistic: self.statistic,
            cusum_drifts: self.cusum_drifts.clone(),
            cusum_arl0_samples: (arl0 / t_s).max(1.0),
            // A gap of n missing samples lasts n t_s.
            max_gap_samples: (self.max_bridged_gap_s / t_s + 1e-9).floor() as usize,
            one_sided: self.one_sided,
            restart_settle_samples: None,
            rates_settle_samples: 0,
            rates_bridged_samples: 0,
        };
        cfg.validate()?;
        Ok(cfg)
    }
}

/// The detector's parameters in samples of one feed rate (MODEL.md 6's M, L, ...), from
/// [`DetectionSettings::at_rate`]; defaults are MODEL.md's at 500 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectionConfig {
    /// Moving-average window M [samples].
    pub window_samples: usize,
    /// Persistence L [samples]: consecutive samples above threshold to detect.
    pub persistence_samples: usize,
    /// Consecutive samples below threshold to clear (default: L).
    pub clear_after_samples: Option<usize>,
    /// Consecutive samples above threshold to raise while another observer is raised
    /// (default: L; see [`DetectionSettings::second_raise_after_s`]).
    pub second_raise_after_samples: Option<usize>,
    pub kappa: f64,
    pub c_mad: f64,
    pub eps: f64,
    /// Floor of the paper statistic's thresholds (not of the signed ones, whose
    /// threshold is a spread around a median that may be near 0).
    pub threshold_min: f64,
    /// The detection statistic (see [`statistic`]): "paper" (MODEL.md 6, the default),
    /// "signed-mean" or "cusum".
    pub statistic: Statistic,
    /// CUSUM drifts k_i in units of the residual's robust spread, OR'ed.
    pub cusum_drifts: Vec<f64>,
    /// In-control average run length per observer [samples] that sets the CUSUM
    /// thresholds h_i (Siegmund's approximation, shared over the drifts and both sides).
    pub cusum_arl0_samples: f64,
    /// Missing samples the observers step through and the windows go on across; a
    /// longer gap restarts them.
    pub max_gap_samples: usize,
    /// Only excursions above the centre count (signed mean and CUSUM; see
    /// [`DetectionSettings::one_sided`]).
    pub one_sided: bool,
    /// Samples after a restarting gap before the windows restart empty: the observers'
    /// start transient. None: a window (observers that start at x0 and settle, the
    /// matrix form); 0 for a parity bank, which restarts from its first measurement
    /// with no start transient (`Setup` sets it from the design).
    pub restart_settle_samples: Option<usize>,
    /// A transient model's rates start at rest: samples they need before they are the
    /// rates again after they restart (at the start, after a long gap); 0 without one
    /// (`Setup` sets both from the model).
    pub rates_settle_samples: usize,
    /// The longest restarting gap [samples] the bank bridges its rates across (the
    /// observers restart, the rates go on through the interpolated gap), so only
    /// [`DetectionConfig::restart_settle_samples`] is waited out after it.
    pub rates_bridged_samples: usize,
}

impl Default for DetectionConfig {
    /// The default settings at MODEL.md's 500 Hz.
    fn default() -> Self {
        let d = DetectionSettings::default();
        Self {
            window_samples: 500,
            persistence_samples: 25,
            clear_after_samples: None,
            second_raise_after_samples: None,
            kappa: d.kappa,
            c_mad: d.c_mad,
            eps: d.eps,
            threshold_min: d.threshold_min,
            statistic: d.statistic,
            cusum_drifts: d.cusum_drifts,
            cusum_arl0_samples: 1e10,
            max_gap_samples: 25,
            one_sided: d.one_sided,
            restart_settle_samples: None,
            rates_settle_samples: 0,
            rates_bridged_samples: 0,
        }
    }
}

impl DetectionConfig {
    pub fn clear_samples(&self) -> usize {
        self.clear_after_samples.unwrap_or(self.persistence_samples)
    }

    /// Samples above threshold to raise while another observer is raised.
    pub fn second_raise_samples(&self) -> usize {
        self.second_raise_after_samples
            .unwrap_or(self.persistence_samples)
    }

    /// Samples after a restarting gap of `missing` samples before the windows restart
    /// empty (see [`DetectionConfig::restart_settle_samples`]), at least the rates'
    /// settle where the gap was too long to bridge them; nobody votes until a window
    /// after.
    pub fn restart_settle_after(&self, missing: u64) -> usize {
        let observers = self.restart_settle_samples.unwrap_or(self.window_samples);
        if missing > self.rates_bridged_samples as u64 {
            observers.max(self.rates_settle_samples)
        } else {
            observers
        }
    }

    /// The longest settle: at the start, or after a gap too long to bridge the rates.
    pub fn restart_settle(&self) -> usize {
        self.restart_settle_after(u64::MAX)
    }

    /// Samples from a restarting gap of `missing` samples to the first vote: the
    /// settle, then a window.
    pub fn restart_rearm_after(&self, missing: u64) -> usize {
        self.restart_settle_after(missing) + self.window_samples
    }

    /// The longest re-arm (at the start, or after a gap too long to bridge the rates).
    pub fn restart_rearm_samples(&self) -> usize {
        self.restart_rearm_after(u64::MAX)
    }

    /// A run of `missing` samples is bridged (observers step through it, windows go
    /// on) rather than restarting everything.
    pub fn bridges(&self, missing: u64) -> bool {
        missing <= self.max_gap_samples as u64
    }

    pub fn validate(&self) -> Result<(), DetectionError> {
        let bad = |what: &str| Err(DetectionError::Config(what.to_string()));
        if self.window_samples == 0 {
            return bad("window_samples must be >= 1");
        }
        if self.persistence_samples == 0 {
            return bad("persistence_samples must be >= 1");
        }
        if self.clear_after_samples == Some(0) {
            return bad("clear_after_samples must be >= 1");
        }
        if self.second_raise_after_samples == Some(0) {
            return bad("second_raise_after_samples must be >= 1");
        }
        if self.one_sided && self.statistic == Statistic::Paper {
            return bad("one_sided needs statistic = \"signed-mean\" or \"cusum\" (the paper's statistic is a mean of |r|)");
        }
        for (name, v) in [
            ("kappa", self.kappa),
            ("c_mad", self.c_mad),
            ("eps", self.eps),
            ("threshold_min", self.threshold_min),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(DetectionError::Config(format!(
                    "{name} = {v} must be finite and >= 0"
                )));
            }
        }
        statistic::validate(self)
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DetectionError {
    #[error("detection config: {0}")]
    Config(String),
}

/// A set of observers (1..4) as a bit mask.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct ObserverSet(u8);

impl ObserverSet {
    pub const EMPTY: ObserverSet = ObserverSet(0);
    /// All four observers.
    pub const ALL: ObserverSet = ObserverSet(0x0f);

    pub fn from_bits(bits: u8) -> Self {
        ObserverSet(bits & 0x0f)
    }

    pub fn bits(self) -> u8 {
        self.0
    }

    /// With observer `j` (0-based).
    pub fn with(self, j: usize) -> Self {
        ObserverSet(self.0 | (1 << j))
    }

    pub fn without(self, j: usize) -> Self {
        ObserverSet(self.0 & !(1 << j))
    }

    /// The observers in either set.
    pub fn union(self, other: ObserverSet) -> Self {
        ObserverSet(self.0 | other.0)
    }

    /// The observers of this set that are not in `other`.
    pub fn minus(self, other: ObserverSet) -> Self {
        ObserverSet(self.0 & !other.0)
    }

    /// The 1-based observer numbers joined by `sep` ("1, 4"), "-" for none.
    pub fn joined(self, sep: &str) -> String {
        let v: Vec<String> = self.numbers().map(|n| n.to_string()).collect();
        if v.is_empty() {
            "-".into()
        } else {
            v.join(sep)
        }
    }

    pub fn contains(self, j: usize) -> bool {
        self.0 & (1 << j) != 0
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub fn len(self) -> usize {
        self.0.count_ones() as usize
    }

    /// The fault of the only observer in the set.
    pub fn single(self) -> Option<Fault> {
        if self.len() == 1 {
            Fault::from_number(self.0.trailing_zeros() as usize + 1)
        } else {
            None
        }
    }

    /// 0-based observer indices, ascending.
    pub fn iter(self) -> impl Iterator<Item = usize> + Clone {
        (0..4).filter(move |&j| self.contains(j))
    }

    /// 1-based observer numbers, ascending.
    pub fn numbers(self) -> impl Iterator<Item = usize> {
        (0..4).filter(move |&j| self.contains(j)).map(|j| j + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::ObserverSet;

    #[test]
    fn observer_sets_combine_and_print_by_number() {
        let a = ObserverSet::EMPTY.with(0).with(3);
        let b = ObserverSet::EMPTY.with(3).with(1);
        assert_eq!(a.union(b), ObserverSet::EMPTY.with(0).with(1).with(3));
        assert_eq!(a.minus(b), ObserverSet::EMPTY.with(0));
        assert_eq!(a.joined(", "), "1, 4");
        assert_eq!(a.minus(a).joined("+"), "-");
    }
}
