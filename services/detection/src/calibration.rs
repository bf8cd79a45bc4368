//! Thresholds calibrated beforehand on a healthy recording (the robust alternative to the
//! paper's per-run 4 s baseline, MODEL.md 6): the same median/MAD rule over many more
//! independent windows, kept in a file that the live pipeline and `diagnose` load.

use crate::threshold::Threshold;
use crate::DetectionConfig;
use serde::{Deserialize, Serialize};

/// Fewer independent windows than this and the MAD estimate scatters several-fold from
/// one recording to the next (MODEL.md 6: the 4 s baseline has only about four).
pub const MIN_TRUSTED_WINDOWS: usize = 30;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObserverCalibration {
    /// Observer 1..4.
    pub observer: usize,
    pub median: f64,
    pub mad: f64,
    pub threshold: f64,
}

/// Per-observer thresholds and the statistics they rest on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// What the recording was (file name, or a description of a simulated run).
    pub source: String,
    /// Samples whose conditioned residuals entered the statistics.
    pub samples_used: usize,
    /// Samples skipped at the start while the observers and the window settle.
    pub warmup_skipped: usize,
    /// Moving-average window M the residuals were conditioned with [samples].
    pub window_samples: usize,
    /// samples_used / M: how many non-overlapping windows, i.e. independent values of m.
    pub independent_windows: usize,
    pub kappa: f64,
    pub c_mad: f64,
    pub threshold_min: f64,
    pub observers: Vec<ObserverCalibration>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrationError {
    #[error("calibration: the recording has {got} samples; at least {need} are needed (warm-up {warmup} + one window {window})")]
    TooShort {
        got: usize,
        need: usize,
        warmup: usize,
        window: usize,
    },
    #[error("calibration file: {0}")]
    Parse(String),
    #[error("calibration file: {0}")]
    Invalid(String),
    #[error(
        "calibration was made with a {cal}-sample window but the detection config uses {cfg}: recalibrate, or set detection.window_samples = {cal}"
    )]
    WindowMismatch { cal: usize, cfg: usize },
}

impl Calibration {
    /// From the conditioned residuals m_j of a healthy recording, warm-up already removed.
    pub fn from_conditioned(
        mut m: [Vec<f64>; 4],
        cfg: &DetectionConfig,
        warmup_skipped: usize,
        source: &str,
    ) -> Result<Self, CalibrationError> {
        let n = m[0].len();
        if n < cfg.window_samples.max(1) {
            return Err(CalibrationError::TooShort {
                got: n + warmup_skipped,
                need: warmup_skipped + cfg.window_samples,
                warmup: warmup_skipped,
                window: cfg.window_samples,
            });
        }
        let observers = m
            .iter_mut()
            .enumerate()
            .map(|(j, v)| {
                let t = Threshold::from_baseline(v, cfg);
                ObserverCalibration {
                    observer: j + 1,
                    median: t.median,
                    mad: t.mad,
                    threshold: t.threshold,
                }
            })
            .collect();
        Ok(Self {
            source: source.to_string(),
            samples_used: n,
            warmup_skipped,
            window_samples: cfg.window_samples,
            independent_windows: n / cfg.window_samples.max(1),
            kappa: cfg.kappa,
            c_mad: cfg.c_mad,
            threshold_min: cfg.threshold_min,
            observers,
        })
    }

    pub fn thresholds(&self) -> [f64; 4] {
        std::array::from_fn(|j| self.observers[j].threshold)
    }

    /// The same statistics with another kappa (for a sensitivity study).
    pub fn with_kappa(&self, kappa: f64) -> Self {
        let mut c = self.clone();
        c.kappa = kappa;
        for o in &mut c.observers {
            o.threshold = (o.median + kappa * c.c_mad * o.mad).max(c.threshold_min);
        }
        c
    }

    /// What a user should know before trusting these thresholds.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        if self.independent_windows < MIN_TRUSTED_WINDOWS {
            w.push(format!(
                "only {} independent {}-sample windows (at least {MIN_TRUSTED_WINDOWS} wanted): the MAD, and so the thresholds, may be off several-fold; record longer",
                self.independent_windows, self.window_samples
            ));
        }
        w
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    pub fn from_toml(text: &str) -> Result<Self, CalibrationError> {
        let c: Calibration =
            toml::from_str(text).map_err(|e| CalibrationError::Parse(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), CalibrationError> {
        if self.observers.len() != 4 {
            return Err(CalibrationError::Invalid(format!(
                "{} [[observers]] entries, 4 needed",
                self.observers.len()
            )));
        }
        for (j, o) in self.observers.iter().enumerate() {
            if o.observer != j + 1 {
                return Err(CalibrationError::Invalid(format!(
                    "entry {} has observer = {}, expected {}",
                    j + 1,
                    o.observer,
                    j + 1
                )));
            }
            if !(o.threshold.is_finite() && o.threshold > 0.0) {
                return Err(CalibrationError::Invalid(format!(
                    "observer {}: threshold = {} must be finite and > 0",
                    o.observer, o.threshold
                )));
            }
        }
        if self.window_samples == 0 {
            return Err(CalibrationError::Invalid(
                "window_samples must be >= 1".into(),
            ));
        }
        Ok(())
    }

    /// The calibration is only valid with the window it was made with.
    pub fn check_against(&self, cfg: &DetectionConfig) -> Result<(), CalibrationError> {
        if self.window_samples != cfg.window_samples {
            return Err(CalibrationError::WindowMismatch {
                cal: self.window_samples,
                cfg: cfg.window_samples,
            });
        }
        Ok(())
    }
}
