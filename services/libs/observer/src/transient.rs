//! What the identified model still gets wrong in transients, measured on healthy data
//! and taken out of the residuals.
//!
//! A real rig's one-step parity error q_j = W_j (y_k - g(y_{k-1}, u_{k-1})) is not white
//! noise around zero in a transient: a thermocouple that lags its temperature by tau
//! makes y = x - tau dx/dt, so q picks up about tau t_s W (A_c - d/dt) dy/dt, and a time
//! constant the fit could not pin leaves a term in the rate of its state. Both are
//! linear in the rates of the measured channels and vanish in steady state. So each
//! observer's q is corrected by a linear model in smoothed rates of the measurements and
//! commands, fitted by least squares on healthy data (`launcher commission`):
//!
//! q_j <- q_j - t_s (c_j0 + sum_s sum_c c_jsc D_sc),  D_sc = (LP_fast(v_c) - LP_slow(v_c)) / (slow - fast)
//!
//! for the eight channels v = (y, u) and each band [fast_s, slow_s] of `scales_s`: D is
//! the rate of v_c seen through a band-pass (a ramp of slope a gives D = a). The rates are
//! those up to sample k-2: q_k holds the noise of y_k and y_{k-1}, and a correction that
//! held them too would be fitted to the noise (errors in the variables) rather than to
//! the transient. A
//! steady fault is not absorbed: in steady state every D is zero and the fault's offset
//! in q stays whole; only during its first transient does the model move q.
//!
//! Coefficients are per second of q (q / t_s), so one model holds at any feed rate.

use serde::{Deserialize, Serialize};
use tms_plant::{Vector2, Vector6};

/// Channels a rate is taken of: the six measurements and the two commands.
pub const CHANNELS: usize = 8;

/// The transient model of a bank (`[observer.transient]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransientModel {
    /// Band-pass time constants [fast_s, slow_s] of each rate feature [s].
    pub scales_s: Vec<[f64; 2]>,
    /// Per observer: the constant, then for each scale the eight channels' coefficients
    /// (T_fc, T_h_out, T_c_out, w_pump, I_pump, w_fan, u_pump, u_fan), per second of q.
    pub coefficients: [Vec<f64>; 4],
}

/// The slowest band's time constants a model's rates need after a (re)start before they
/// are the rates: its filters start at rest on the first sample, and a band-pass rate
/// started inside a ramp falls short of the ramp's slope by about e^(-t / slow) (a
/// seventh after two). Until then the correction is wrong by as much as the transient
/// it should take out: measured at 1000 Hz on the reference rig, observer 4 at 1.18 of
/// its threshold 1 s into every healthy flight's take-off, 0.35 at most once armed after
/// the settle.
pub const SETTLE_TIME_CONSTANTS: f64 = 2.0;

impl TransientModel {
    /// How long after a restart of its rates they are not yet to be trusted [s]
    /// (`Setup` makes the detector wait it out, at the start and after a gap too long
    /// to bridge them).
    pub fn settle_s(&self) -> f64 {
        SETTLE_TIME_CONSTANTS * self.slowest_s()
    }

    /// [`TransientModel::settle_s`] in samples of `t_s` (rounded up).
    pub fn settle_samples(&self, t_s: f64) -> usize {
        (self.settle_s() / t_s - 1e-9).ceil().max(0.0) as usize
    }

    /// The longest gap the bank bridges the rates across, interpolated, when the
    /// observers restart [s]: the slowest band's time constant. A straight line through
    /// a gap that short is what its band sees of most transients; a longer one restarts
    /// the rates too, and the detector waits out their settle again.
    pub fn bridged_gap_s(&self) -> f64 {
        self.slowest_s()
    }

    /// [`TransientModel::bridged_gap_s`] in samples of `t_s` (rounded down).
    pub fn bridged_samples(&self, t_s: f64) -> usize {
        (self.bridged_gap_s() / t_s + 1e-9).floor() as usize
    }

    fn slowest_s(&self) -> f64 {
        self.scales_s.iter().map(|[_, s]| *s).fold(0.0, f64::max)
    }

    /// Features per observer: the constant and eight rates per scale.
    pub fn features(&self) -> usize {
        1 + CHANNELS * self.scales_s.len()
    }

    /// The checks a config needs: positive, ordered time constants and one coefficient
    /// per feature, all finite.
    pub fn validate(&self) -> Result<(), String> {
        if self.scales_s.is_empty() || self.scales_s.len() > 4 {
            return Err(format!(
                "scales_s has {} bands; 1 to 4 are allowed",
                self.scales_s.len()
            ));
        }
        for (i, [f, s]) in self.scales_s.iter().enumerate() {
            if !(f.is_finite() && s.is_finite() && *f > 0.0 && s > f) {
                return Err(format!(
                    "scales_s[{i}] = [{f}, {s}] must be two durations 0 < fast < slow [s]"
                ));
            }
        }
        for (j, c) in self.coefficients.iter().enumerate() {
            if c.len() != self.features() {
                return Err(format!(
                    "coefficients[{j}] has {} entries; {} scales need {}",
                    c.len(),
                    self.scales_s.len(),
                    self.features()
                ));
            }
            if let Some(v) = c.iter().find(|v| !v.is_finite()) {
                return Err(format!("coefficients[{j}] has a non-finite entry {v}"));
            }
        }
        Ok(())
    }
}

/// The running band-pass filters of a [`TransientModel`]: two first-order low-passes per
/// scale and channel. No allocation after construction.
#[derive(Debug, Clone)]
pub struct RateFeatures {
    /// Per scale: (alpha_fast, alpha_slow, 1 / (lag_slow - lag_fast)).
    gains: Vec<(f64, f64, f64)>,
    /// Per scale: the fast and slow low-pass states of each channel.
    lp: Vec<([f64; CHANNELS], [f64; CHANNELS])>,
    /// The same one sample earlier: what the rates are read from.
    lagged: Vec<([f64; CHANNELS], [f64; CHANNELS])>,
    /// The last sample taken in (what a bridged gap is interpolated from).
    last: [f64; CHANNELS],
    started: bool,
}

impl RateFeatures {
    /// Filters for the scales of `model` at sample time `t_s`.
    pub fn new(scales_s: &[[f64; 2]], t_s: f64) -> Self {
        let alpha = |tau: f64| 1.0 - (-t_s / tau).exp();
        // A discrete low-pass of gain a lags a ramp by t_s (1 - a) / a (about tau).
        let lag = |a: f64| t_s * (1.0 - a) / a;
        Self {
            gains: scales_s
                .iter()
                .map(|[f, s]| {
                    let (af, asl) = (alpha(*f), alpha(*s));
                    (af, asl, 1.0 / (lag(asl) - lag(af)))
                })
                .collect(),
            lp: vec![([0.0; CHANNELS], [0.0; CHANNELS]); scales_s.len()],
            lagged: vec![([0.0; CHANNELS], [0.0; CHANNELS]); scales_s.len()],
            last: [0.0; CHANNELS],
            started: false,
        }
    }

    /// Back to the start: the next sample initialises every filter (all rates zero).
    pub fn reset(&mut self) {
        self.started = false;
    }

    fn channels(y: &Vector6, u: &Vector2) -> [f64; CHANNELS] {
        [y[0], y[1], y[2], y[3], y[4], y[5], u[0], u[1]]
    }

    /// Takes in one sample.
    #[inline]
    pub fn update(&mut self, y: &Vector6, u: &Vector2) {
        self.take(Self::channels(y, u));
    }

    /// Goes on through `missing` samples that never came, before `y_next`: each one
    /// interpolated (linearly in time) from the last sample taken to `y_next`, the
    /// commands held. Nothing to bridge from before the first sample.
    pub fn bridge(&mut self, missing: u64, y_next: &Vector6) {
        if !self.started {
            return;
        }
        let from = self.last;
        let held = Vector2::new(from[6], from[7]);
        let to = Self::channels(y_next, &held);
        for a in gap_fractions(missing) {
            self.take(std::array::from_fn(|c| from[c] + (to[c] - from[c]) * a));
        }
    }

    #[inline]
    fn take(&mut self, v: [f64; CHANNELS]) {
        self.last = v;
        if !self.started {
            for (f, s) in self.lp.iter_mut() {
                *f = v;
                *s = v;
            }
            self.lagged.clone_from(&self.lp);
            self.started = true;
            return;
        }
        self.lagged.clone_from(&self.lp);
        for ((af, asl, _), (f, s)) in self.gains.iter().zip(self.lp.iter_mut()) {
            for c in 0..CHANNELS {
                f[c] += af * (v[c] - f[c]);
                s[c] += asl * (v[c] - s[c]);
            }
        }
    }

    /// The rate of channel `c` in band `scale` [unit/s] up to the sample before the
    /// latest (0 before two samples).
    #[inline]
    pub fn rate(&self, scale: usize, c: usize) -> f64 {
        let (f, s) = &self.lagged[scale];
        (f[c] - s[c]) * self.gains[scale].2
    }

    /// The feature vector: 1, then every scale's eight rates.
    pub fn vector(&self, out: &mut [f64]) {
        out[0] = 1.0;
        let mut i = 1;
        for scale in 0..self.lp.len() {
            for c in 0..CHANNELS {
                out[i] = self.rate(scale, c);
                i += 1;
            }
        }
    }

    /// c . features, the model's value of q / t_s.
    #[inline]
    pub fn dot(&self, coefficients: &[f64]) -> f64 {
        let mut acc = coefficients[0];
        let mut i = 1;
        for scale in 0..self.lp.len() {
            for c in 0..CHANNELS {
                acc += coefficients[i] * self.rate(scale, c);
                i += 1;
            }
        }
        acc
    }
}

/// Where each of `missing` lost samples lies between the last one and the next, as a
/// fraction of the way (linear in time): what a bridged gap is interpolated at.
pub(crate) fn gap_fractions(missing: u64) -> impl Iterator<Item = f64> {
    let n = missing.min(1 << 20);
    (1..=n).map(move |i| i as f64 / (n + 1) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramp_reads_as_its_slope_and_a_level_as_zero() {
        let t_s = 0.005;
        let mut f = RateFeatures::new(&[[0.05, 0.5]], t_s);
        let u = Vector2::new(0.8, 0.75);
        for k in 0..4000 {
            let t = k as f64 * t_s;
            let mut y = Vector6::repeat(300.0);
            y[1] += 2.0 * t; // 2 K/s on T_h_out
            f.update(&y, &u);
        }
        assert!((f.rate(0, 1) - 2.0).abs() < 1e-6, "{}", f.rate(0, 1));
        let before = f.rate(0, 1);
        let mut y = Vector6::repeat(300.0);
        y[1] = 1e6;
        f.update(&y, &u);
        assert_eq!(f.rate(0, 1), before, "the latest sample is not read yet");
        assert!(f.rate(0, 0).abs() < 1e-9 && f.rate(0, 6).abs() < 1e-9);
        let mut c = vec![0.0; 9];
        c[0] = 0.5;
        c[2] = 3.0;
        assert!((f.dot(&c) - (0.5 + 6.0)).abs() < 1e-5);
        f.reset();
        f.update(&Vector6::repeat(1.0), &u);
        assert_eq!(f.rate(0, 1), 0.0, "a restart starts from rest");
    }

    #[test]
    fn a_model_is_checked_key_by_key() {
        let ok = TransientModel {
            scales_s: vec![[0.05, 0.5]],
            coefficients: std::array::from_fn(|_| vec![0.0; 9]),
        };
        assert!(ok.validate().is_ok());
        let mut bad = ok.clone();
        bad.scales_s[0] = [0.5, 0.05];
        assert!(bad.validate().unwrap_err().contains("scales_s[0]"));
        let mut bad = ok.clone();
        bad.coefficients[2].pop();
        assert!(bad.validate().unwrap_err().contains("coefficients[2]"));
        let mut bad = ok;
        bad.coefficients[1][3] = f64::NAN;
        assert!(bad.validate().unwrap_err().contains("non-finite"));
    }
}
