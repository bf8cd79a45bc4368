//! Sensor-lag compensation: a causal lead filter on each lagging measured channel,
//! applied to the measurements before the observers see them.
//!
//! A thermocouple in its well reads its temperature through a first-order lag,
//! y = x / (tau s + 1). The observers' one-step errors then see a fault that moves x only
//! through that lag: a leak's step in dT_h_out/dt reaches observer 4 as a ramp of time
//! constant 0.5 s on the rig, which costs about half a second of detection. The lead
//!
//! ```text
//! v = (tau s + 1) / (tau_f s + 1) y
//! ```
//!
//! replaces the sensor's lag tau by the filter's tau_f (< tau); its high-frequency gain,
//! about tau / tau_f, amplifies the white part of the sensor noise, which is why tau_f is
//! not zero (the thresholds are calibrated on the compensated data, so the trade is
//! measured: `launcher commission`).
//!
//! Discretised so that it inverts the sampled lag exactly: a lag sampled at t_s is
//! z_k = a z_{k-1} + (1 - a) x_k with a = exp(-t_s / tau), and the compensator
//!
//! ```text
//! v_k = b v_{k-1} + (1 - b) / (1 - a) (y_k - a y_{k-1}),  b = exp(-t_s / tau_f)
//! ```
//!
//! turns it into v_k = b v_{k-1} + (1 - b) x_k, the same lag with tau_f (tau_f = 0: b = 0,
//! the exact inverse). Unit gain at DC; a channel with tau = 0 passes unchanged.

use serde::{Deserialize, Serialize};
use tms_plant::Vector6;

/// The fitted sensor lags and the compensation's filter (`[observer.sensor_lag]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorLag {
    /// Per channel (T_fc, T_h_out, T_c_out, w_pump, I_pump, w_fan), the first-order lag
    /// time constant of its sensor [s]; 0 = none (the channel is not compensated).
    pub lag_s: [f64; 6],
    /// The time constant tau_f the compensated channels are left with [s] (0: the exact
    /// inverse, with the largest noise gain).
    pub filter_s: f64,
    /// Whether the bank compensates the lags (false: they are recorded, e.g. as
    /// commissioning measured them, and what a fault's signature goes through, but the
    /// measurements go in as they come).
    #[serde(default = "yes")]
    pub compensate: bool,
}

fn yes() -> bool {
    true
}

/// The longest sensor lag a config may give [s].
pub const MAX_LAG_S: f64 = 60.0;

impl SensorLag {
    /// Finite, non-negative lags of at most [`MAX_LAG_S`]; a filter in [0, MAX_LAG_S].
    pub fn validate(&self) -> Result<(), String> {
        for (i, v) in self.lag_s.iter().enumerate() {
            if !(v.is_finite() && (0.0..=MAX_LAG_S).contains(v)) {
                return Err(format!(
                    "lag_s[{i}] = {v} must be finite, in [0, {MAX_LAG_S}] [s]"
                ));
            }
        }
        let f = self.filter_s;
        if !(f.is_finite() && (0.0..=MAX_LAG_S).contains(&f)) {
            return Err(format!(
                "filter_s = {f} must be finite, in [0, {MAX_LAG_S}] [s]"
            ));
        }
        Ok(())
    }

    /// Whether any channel is compensated.
    pub fn any(&self) -> bool {
        self.compensate && self.lag_s.iter().any(|t| *t > 0.0)
    }

    /// The first-order lag each channel's reading still has before the observers [s]:
    /// the filter's on a compensated channel, the sensor's otherwise.
    pub fn effective_s(&self) -> [f64; 6] {
        std::array::from_fn(|i| {
            if self.compensate && self.lag_s[i] > 0.0 {
                self.filter_s
            } else {
                self.lag_s[i]
            }
        })
    }

    /// The compensation's gain at the Nyquist frequency per channel (1: none): how much
    /// it amplifies white noise at the top of the band.
    pub fn nyquist_gain(&self, t_s: f64) -> [f64; 6] {
        let b = decay(self.filter_s, t_s);
        std::array::from_fn(|i| {
            if self.lag_s[i] > 0.0 {
                let a = decay(self.lag_s[i], t_s);
                (1.0 + a) * (1.0 - b) / ((1.0 - a) * (1.0 + b))
            } else {
                1.0
            }
        })
    }
}

/// exp(-t_s / tau), 0 for tau = 0.
fn decay(tau: f64, t_s: f64) -> f64 {
    if tau > 0.0 {
        (-t_s / tau).exp()
    } else {
        0.0
    }
}

/// The running compensator of a [`SensorLag`] at sample time t_s: one step per sample,
/// no allocation.
#[derive(Debug, Clone, PartialEq)]
pub struct LeadCompensator {
    on: [bool; 6],
    /// a = exp(-t_s / tau) per channel, b = exp(-t_s / tau_f), (1 - b) / (1 - a).
    a: [f64; 6],
    b: f64,
    gain: [f64; 6],
    /// The last input and output (None before the first sample: it starts settled).
    last: Option<(Vector6, Vector6)>,
}

impl LeadCompensator {
    pub fn new(lag: &SensorLag, t_s: f64) -> Self {
        let b = decay(lag.filter_s, t_s);
        let a = lag.lag_s.map(|tau| decay(tau, t_s));
        Self {
            on: lag.lag_s.map(|tau| tau > 0.0),
            a,
            b,
            gain: a.map(|a| (1.0 - b) / (1.0 - a)),
            last: None,
        }
    }

    /// Back to the start: the next sample is taken as settled.
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The compensated sample for measurement `y`, without consuming it.
    #[inline]
    pub fn peek(&self, y: &Vector6) -> Vector6 {
        let Some((y1, v1)) = &self.last else {
            return *y;
        };
        let mut v = *y;
        for i in 0..6 {
            if self.on[i] {
                v[i] = self.b * v1[i] + self.gain[i] * (y[i] - self.a[i] * y1[i]);
            }
        }
        v
    }

    /// Consumes measurement `y`, returns the compensated sample.
    #[inline]
    pub fn step(&mut self, y: &Vector6) -> Vector6 {
        let v = self.peek(y);
        self.last = Some((*y, v));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lag(tau: f64, filter_s: f64) -> SensorLag {
        SensorLag {
            lag_s: [tau, 0.0, 0.0, 0.0, 0.0, 0.0],
            filter_s,
            compensate: true,
        }
    }

    /// A step through the sampled lag tau, then through the compensator: what comes out
    /// is the same step through a lag of tau_f.
    #[test]
    fn it_turns_a_lagged_step_into_a_step_lagged_by_the_filter() {
        let t_s = 0.005;
        for (tau, tau_f) in [(0.8, 0.1), (0.5, 0.0), (0.3, 0.05)] {
            let mut c = LeadCompensator::new(&lag(tau, tau_f), t_s);
            let (a, b) = (decay(tau, t_s), decay(tau_f, t_s));
            let (mut z, mut want) = (300.0, 300.0);
            let mut worst: f64 = 0.0;
            for k in 0..2000 {
                let x = if k >= 10 { 310.0 } else { 300.0 };
                z = a * z + (1.0 - a) * x;
                want = b * want + (1.0 - b) * x;
                let mut y = Vector6::zeros();
                y[0] = z;
                y[1] = z;
                let v = c.step(&y);
                worst = worst.max((v[0] - want).abs());
                assert_eq!(v[1], z, "a channel without lag passes unchanged");
            }
            assert!(worst < 1e-9, "tau {tau}, tau_f {tau_f}: off by {worst}");
        }
    }

    /// Without compensation, 63 % of the step shows after tau; with it, after tau_f.
    #[test]
    fn the_compensated_step_reaches_63_percent_at_the_filter_time() {
        let t_s = 0.001;
        let (tau, tau_f) = (0.5, 0.05);
        let mut c = LeadCompensator::new(&lag(tau, tau_f), t_s);
        let a = decay(tau, t_s);
        let mut z = 0.0;
        let mut at = None;
        for k in 0..2000 {
            z = a * z + (1.0 - a) * 1.0;
            let mut y = Vector6::zeros();
            y[0] = z;
            if c.step(&y)[0] >= 1.0 - (-1.0f64).exp() && at.is_none() {
                at = Some(k as f64 * t_s);
            }
        }
        let at = at.unwrap();
        assert!((at - tau_f).abs() < 2.0 * t_s, "63 % at {at} s");
    }

    #[test]
    fn it_starts_settled_has_unit_dc_gain_and_resets() {
        let mut c = LeadCompensator::new(&lag(0.8, 0.1), 0.01);
        let y = Vector6::from_element(350.0);
        for _ in 0..100 {
            assert!((c.step(&y) - y).amax() < 1e-9);
        }
        c.step(&Vector6::from_element(360.0));
        c.reset();
        assert_eq!(c.step(&y), y, "after a reset the next sample is settled");
    }

    #[test]
    fn the_noise_gain_is_about_tau_over_tau_f() {
        let l = lag(0.8, 0.1);
        let g = l.nyquist_gain(0.001);
        assert!((g[0] / 8.0 - 1.0).abs() < 0.01, "{}", g[0]);
        assert_eq!(g[1], 1.0);
    }

    #[test]
    fn validation_names_the_bad_entry() {
        let mut l = lag(0.8, 0.1);
        assert!(l.validate().is_ok());
        l.lag_s[2] = -1.0;
        assert!(l.validate().unwrap_err().contains("lag_s[2]"));
        l.lag_s[2] = 0.0;
        l.filter_s = f64::NAN;
        assert!(l.validate().unwrap_err().contains("filter_s"));
    }
}
