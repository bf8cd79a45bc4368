//! Robust thresholds from a baseline (MODEL.md 6): TH = max(med + kappa c_MAD MAD, TH_min).

use crate::DetectionConfig;
use serde::{Deserialize, Serialize};

/// A threshold and the statistics it rests on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    pub median: f64,
    /// MAD including eps.
    pub mad: f64,
    pub threshold: f64,
    /// Baseline samples the statistics used.
    pub samples: usize,
}

/// Median of a slice (mean of the two middle values for an even count); reorders it.
/// Returns NaN for an empty slice.
pub fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    let (_, &mut hi, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        return hi;
    }
    // The largest of the lower half is the other middle value.
    let lo = v[..n / 2].iter().copied().fold(f64::NEG_INFINITY, f64::max);
    0.5 * (lo + hi)
}

impl Threshold {
    /// From the conditioned residuals m of a baseline. `scratch` is reordered.
    pub fn from_baseline(m: &mut [f64], cfg: &DetectionConfig) -> Self {
        let samples = m.len();
        let med = median(m);
        for x in m.iter_mut() {
            *x = (*x - med).abs();
        }
        let mad = median(m) + cfg.eps;
        let threshold = (med + cfg.kappa * cfg.c_mad * mad).max(cfg.threshold_min);
        Self {
            median: med,
            mad,
            threshold,
            samples,
        }
    }

    /// A threshold given directly (from a calibration file).
    pub fn fixed(threshold: f64) -> Self {
        Self {
            median: f64::NAN,
            mad: f64::NAN,
            threshold,
            samples: 0,
        }
    }
}
