//! Thresholds calibrated beforehand on a healthy recording (the robust alternative to the
//! paper's per-run 4 s baseline, MODEL.md 6): the same median/MAD rule over many more
//! independent windows, kept in a file that the live pipeline and `diagnose` load.

use crate::detector::ThresholdSource;
use crate::moving_average::MovingAverage;
use crate::statistic::{ResidualStats, Statistic};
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
    /// The residual statistics of the signed-mean and CUSUM statistics
    /// ([`ResidualStats`]); absent in files written before they existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_median: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_mad: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_threshold: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_median: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_sigma: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r_lrv_ratio: Option<f64>,
}

impl ObserverCalibration {
    /// The residual statistics, when the file has them.
    pub fn residual_stats(&self) -> Option<ResidualStats> {
        Some(ResidualStats {
            paper_threshold: self.threshold,
            mean_median: self.mean_median?,
            mean_mad: self.mean_mad?,
            mean_threshold: self.mean_threshold?,
            r_median: self.r_median?,
            r_sigma: self.r_sigma?,
            r_lrv_ratio: self.r_lrv_ratio?,
        })
    }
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
    /// The observer poles lambda_j the residuals were computed with (the statistics of
    /// r depend on them); absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda: Option<[f64; 4]>,
    /// Plant parameters fitted on the recording (`launcher calibrate --identify`) that
    /// the residuals were computed with, by config key of `[plant]`.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub identified: std::collections::BTreeMap<String, f64>,
    /// The recording's sample time [s]: residual statistics hold at that rate only.
    /// Absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_time_s: Option<f64>,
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
    #[error("calibration file has no residual statistics (written before the signed-mean and cusum statistics existed); statistic \"{0}\" needs them: recalibrate")]
    NoResidualStats(&'static str),
    #[error("calibration was made with the identified [plant] {key} = {cal} but the config has {config}: recalibrate, or set [plant] {key} = {cal}")]
    PlantMismatch { key: String, cal: f64, config: f64 },
    #[error("calibration was made with observer poles {cal:?} but the design uses {design:?}: recalibrate, or set [observer] lambda = {cal:?}")]
    LambdaMismatch { cal: [f64; 4], design: [f64; 4] },
    #[error(
        "calibration was made with a {cal}-sample window but the detection config uses {cfg} samples: recalibrate, or set [detection] window_s to the calibration's"
    )]
    WindowMismatch { cal: usize, cfg: usize },
    #[error(
        "calibration was made at t_s = {cal} s ({cal_hz:.1} Hz) but the feed is sampled every {feed} s ({feed_hz:.1} Hz): its thresholds hold at its own rate only; recalibrate on a recording at this rate"
    )]
    RateMismatch {
        cal: f64,
        cal_hz: f64,
        feed: f64,
        feed_hz: f64,
    },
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
                    mean_median: None,
                    mean_mad: None,
                    mean_threshold: None,
                    r_median: None,
                    r_sigma: None,
                    r_lrv_ratio: None,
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
            lambda: None,
            identified: Default::default(),
            sample_time_s: None,
            observers,
        })
    }

    /// From the residuals r_j of a whole healthy recording (observer poles `lambda`):
    /// the moving means as the detector computes them, the first `warmup` samples
    /// skipped, then the paper's thresholds and the [`ResidualStats`] of every statistic.
    pub fn from_residuals(
        r: &[Vec<f64>; 4],
        cfg: &DetectionConfig,
        warmup: usize,
        lambda: [f64; 4],
        source: &str,
    ) -> Result<Self, CalibrationError> {
        let conditioned = |abs: bool| -> [Vec<f64>; 4] {
            std::array::from_fn(|j| {
                let mut ma = MovingAverage::new(cfg.window_samples);
                r[j].iter()
                    .map(|&x| ma.push(if abs { x.abs() } else { x }))
                    .skip(warmup)
                    .collect()
            })
        };
        let mut abs_mean = conditioned(true);
        let mut mean = conditioned(false);
        let mut cal = Self::from_conditioned(abs_mean.clone(), cfg, warmup, source)?;
        for (j, o) in cal.observers.iter_mut().enumerate() {
            let s = ResidualStats::from_healthy(
                r[j].get(warmup..).unwrap_or(&[]),
                &mut abs_mean[j],
                &mut mean[j],
                cfg,
            );
            o.mean_median = Some(s.mean_median);
            o.mean_mad = Some(s.mean_mad);
            o.mean_threshold = Some(s.mean_threshold);
            o.r_median = Some(s.r_median);
            o.r_sigma = Some(s.r_sigma);
            o.r_lrv_ratio = Some(s.r_lrv_ratio);
        }
        cal.lambda = Some(lambda);
        Ok(cal)
    }

    /// The residual statistics of the four observers, when the file has them.
    pub fn residual_stats(&self) -> Option<[ResidualStats; 4]> {
        let v: Option<Vec<ResidualStats>> = self
            .observers
            .iter()
            .map(ObserverCalibration::residual_stats)
            .collect();
        v.and_then(|v| v.try_into().ok())
    }

    /// Where a detector with `cfg` takes its thresholds from with this calibration: the
    /// paper's thresholds alone for `statistic = "paper"` (as before), the residual
    /// statistics for the others.
    pub fn threshold_source(
        &self,
        cfg: &DetectionConfig,
    ) -> Result<ThresholdSource, CalibrationError> {
        self.check_against(cfg)?;
        if cfg.statistic == Statistic::Paper {
            return Ok(ThresholdSource::calibrated(self.thresholds(), cfg));
        }
        let stats = self
            .residual_stats()
            .ok_or(CalibrationError::NoResidualStats(cfg.statistic.name()))?;
        Ok(ThresholdSource::calibrated_stats(stats, cfg))
    }

    /// The calibration is only valid with the observer poles it was made with (files
    /// without poles are taken on trust, as before).
    pub fn check_lambda(&self, design: [f64; 4]) -> Result<(), CalibrationError> {
        match self.lambda {
            Some(cal) if cal.iter().zip(&design).any(|(a, b)| (a - b).abs() > 1e-9) => {
                Err(CalibrationError::LambdaMismatch { cal, design })
            }
            _ => Ok(()),
        }
    }

    /// The calibration is only valid with the plant parameters it identified;
    /// `config(key)` gives the config's value.
    pub fn check_identified(
        &self,
        config: impl Fn(&str) -> Option<f64>,
    ) -> Result<(), CalibrationError> {
        for (key, &cal) in &self.identified {
            let c = config(key).unwrap_or(f64::NAN);
            let close = (c - cal).abs() <= 1e-9 * cal.abs().max(1.0);
            if !close {
                return Err(CalibrationError::PlantMismatch {
                    key: key.clone(),
                    cal,
                    config: c,
                });
            }
        }
        Ok(())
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
            if let Some(mad) = o.mean_mad {
                o.mean_threshold = Some(kappa * c.c_mad * mad);
            }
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

    /// [`Calibration::warnings`] plus what the statistic of `cfg` needs: the CUSUM's
    /// smallest drift k must dwarf the error of the calibrated median (about
    /// 1.25 sqrt(lrv / n) in units of the spread); below k / 15 the in-control run length
    /// falls short of the theory by orders of magnitude.
    pub fn warnings_for(&self, cfg: &DetectionConfig) -> Vec<String> {
        let mut w = self.warnings();
        if cfg.statistic != Statistic::Cusum {
            return w;
        }
        let kmin = cfg
            .cusum_drifts
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        for o in &self.observers {
            let lrv = o.r_lrv_ratio.unwrap_or(1.0).max(1.0);
            let err = 1.2533 * (lrv / self.samples_used.max(1) as f64).sqrt();
            if err > kmin / 15.0 {
                let need = (1.2533 * 15.0 / kmin).powi(2) * lrv;
                w.push(format!(
                    "observer {}: the calibrated median of r is known to about {err:.4} spreads, more than 1/15 of the smallest CUSUM drift {kmin}: record at least {need:.0} samples, or raise the drift",
                    o.observer
                ));
            }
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

    /// The calibration is only valid at the sample time it was made at (when it says).
    pub fn check_rate(&self, t_s: f64) -> Result<(), CalibrationError> {
        match self.sample_time_s {
            Some(cal) if ((cal - t_s) / t_s).abs() > 1e-6 => Err(CalibrationError::RateMismatch {
                cal,
                cal_hz: 1.0 / cal,
                feed: t_s,
                feed_hz: 1.0 / t_s,
            }),
            _ => Ok(()),
        }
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
