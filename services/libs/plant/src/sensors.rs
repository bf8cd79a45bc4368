//! The rig's sensors between the plant's true state and a measurement: a first-order lag,
//! coloured (Ornstein-Uhlenbeck) noise on top of the white noise sigma_y, quantisation,
//! timestamp jitter and dropped samples. The defaults have none of them.

use crate::model::Vector6;
use crate::scenario::validate::{check, non_negative, positive};
use crate::scenario::ScenarioError;
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

/// `[scenario.sensors]`. Arrays are per channel, in the order of [`crate::CHANNELS`]
/// (T_fc, T_h_out, T_c_out, w_pump, I_pump, w_fan) and in the channel's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// First-order lag time constant [s], 0 = none (a thermocouple in its well): exact
    /// (exponential) update at the plant's internal step, so the same at any rate.
    pub lag_s: [f64; 6],
    /// Quantisation step, 0 = none (the ADC's LSB): y = round(y / q) q, applied last.
    pub quantum: [f64; 6],
    /// Stationary std of the coloured noise added to the white sigma_y (drift, pickup).
    pub colored_sigma: [f64; 6],
    /// Correlation time of the coloured noise [s]: exact AR(1) at the output rate, so
    /// its std is `colored_sigma` and its lag-1 correlation exp(-t_s / tau) at any rate.
    pub colored_tau_s: f64,
    /// Std of the timestamp error [s], Gaussian clipped to +-0.4 sample (samples stay
    /// ordered). The plant is sampled on the grid; only the reported `t_s` is off, as a
    /// rig's clock stamping is.
    pub jitter_s: f64,
    /// One loss every this many seconds [s], 0 = none (deterministic, first at this time).
    pub drop_every_s: f64,
    /// Probability that a sample starts a loss (seeded).
    pub drop_probability: f64,
    /// Samples lost at each loss.
    pub drop_burst: usize,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            lag_s: [0.0; 6],
            quantum: [0.0; 6],
            colored_sigma: [0.0; 6],
            colored_tau_s: 1.0,
            jitter_s: 0.0,
            drop_every_s: 0.0,
            drop_probability: 0.0,
            drop_burst: 1,
        }
    }
}

impl SensorConfig {
    /// The rig preset's sensors ([`crate::ScenarioConfig::rig`]).
    pub fn rig() -> Self {
        Self {
            lag_s: [0.8, 0.5, 0.3, 0.0, 0.0, 0.0],
            quantum: [0.01, 0.01, 0.01, 1.0, 0.01, 1.0],
            colored_sigma: [0.05, 0.05, 0.05, 0.0, 0.02, 0.3],
            colored_tau_s: 0.5,
            jitter_s: 0.0002,
            drop_every_s: 10.0,
            drop_probability: 0.0,
            drop_burst: 1,
        }
    }

    /// Every key in range; errors name `sensors.KEY[channel]`.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let arrays = [
            ("lag_s", self.lag_s),
            ("quantum", self.quantum),
            ("colored_sigma", self.colored_sigma),
        ];
        for (name, values) in arrays {
            for (i, v) in values.iter().enumerate() {
                let key = format!("sensors.{name}[{i}]");
                check(non_negative(*v), key, v, "must be finite and >= 0")?;
            }
        }
        let tau = self.colored_tau_s;
        check(
            positive(tau),
            "sensors.colored_tau_s",
            tau,
            "must be finite and > 0 [s]",
        )?;
        let jitter = self.jitter_s;
        check(
            non_negative(jitter),
            "sensors.jitter_s",
            jitter,
            "must be finite and >= 0 [s]",
        )?;
        let every = self.drop_every_s;
        check(
            non_negative(every),
            "sensors.drop_every_s",
            every,
            "must be finite and >= 0 [s]",
        )?;
        let p = self.drop_probability;
        check(
            (0.0..1.0).contains(&p),
            "sensors.drop_probability",
            p,
            "must be in [0, 1)",
        )?;
        check(
            self.drop_burst >= 1,
            "sensors.drop_burst",
            self.drop_burst,
            "must be >= 1",
        )
    }
}

/// The sensors' state in a running simulation: lag outputs, coloured noise, drops.
#[derive(Debug, Clone)]
pub(crate) struct Sensors {
    cfg: SensorConfig,
    /// Lag: exp(-h / tau) per channel at the internal step h (1 where there is none).
    lag_a: [f64; 6],
    lagged: bool,
    z: Vector6,
    /// Coloured noise: AR(1) coefficient at the output rate, innovation std, state.
    ar: f64,
    innovation: [f64; 6],
    colored: Vector6,
    colored_on: bool,
    colored_rng: Xoshiro256PlusPlus,
    jitter_rng: Xoshiro256PlusPlus,
    drop_rng: Xoshiro256PlusPlus,
    /// Samples between periodic losses (0: none); samples still to drop.
    drop_period: usize,
    drop_left: usize,
}

/// The three random streams of the sensors (coloured noise, jitter, drops).
pub(crate) type SensorStreams = [Xoshiro256PlusPlus; 3];

impl Sensors {
    /// Sensors reading `x0` settled, for internal step `h` and output sample time `t_s`.
    pub(crate) fn new(
        cfg: &SensorConfig,
        x0: &Vector6,
        h: f64,
        t_s: f64,
        rngs: SensorStreams,
    ) -> Self {
        let [mut colored_rng, jitter_rng, drop_rng] = rngs;
        let lag_a = cfg
            .lag_s
            .map(|tau| if tau > 0.0 { (-h / tau).exp() } else { 1.0 });
        let ar = (-t_s / cfg.colored_tau_s).exp();
        let innovation = cfg.colored_sigma.map(|s| s * (1.0 - ar * ar).sqrt());
        let colored_on = cfg.colored_sigma.iter().any(|s| *s > 0.0);
        // Stationary from the first sample.
        let mut colored = Vector6::zeros();
        if colored_on {
            for i in 0..6 {
                let n: f64 = StandardNormal.sample(&mut colored_rng);
                colored[i] = cfg.colored_sigma[i] * n;
            }
        }
        Self {
            cfg: *cfg,
            lag_a,
            lagged: cfg.lag_s.iter().any(|t| *t > 0.0),
            z: *x0,
            ar,
            innovation,
            colored,
            colored_on,
            colored_rng,
            jitter_rng,
            drop_rng,
            drop_period: crate::ScenarioConfig::sample_of(cfg.drop_every_s, t_s),
            drop_left: 0,
        }
    }

    /// Moves the lags on by one internal step towards the plant's new state `x`.
    #[inline]
    pub(crate) fn track(&mut self, x: &Vector6) {
        if !self.lagged {
            return;
        }
        for i in 0..6 {
            self.z[i] = x[i] + self.lag_a[i] * (self.z[i] - x[i]);
        }
    }

    /// The sample the sensors deliver for true state `x` with white noise `white`; then
    /// moves the coloured noise on by one output sample.
    pub(crate) fn measure(&mut self, x: &Vector6, white: &Vector6) -> Vector6 {
        let mut y = *x;
        for i in 0..6 {
            if self.cfg.lag_s[i] > 0.0 {
                y[i] = self.z[i];
            }
            y[i] += white[i];
        }
        if self.colored_on {
            y += self.colored;
            for i in 0..6 {
                let n: f64 = StandardNormal.sample(&mut self.colored_rng);
                self.colored[i] = self.ar * self.colored[i] + self.innovation[i] * n;
            }
        }
        for (v, q) in y.iter_mut().zip(self.cfg.quantum) {
            if q > 0.0 {
                *v = (*v / q).round() * q;
            }
        }
        y
    }

    /// The timestamp of sample `k` of the grid of sample time `t_s`.
    #[inline]
    pub(crate) fn stamp(&mut self, k: usize, t_s: f64) -> f64 {
        let t = k as f64 * t_s;
        if self.cfg.jitter_s <= 0.0 {
            return t;
        }
        let n: f64 = StandardNormal.sample(&mut self.jitter_rng);
        t + (self.cfg.jitter_s * n).clamp(-0.4 * t_s, 0.4 * t_s)
    }

    /// Whether sample `k` is lost (called once per sample, in order).
    pub(crate) fn dropped(&mut self, k: usize) -> bool {
        if self.drop_left == 0 {
            let periodic = self.drop_period > 0 && k > 0 && k.is_multiple_of(self.drop_period);
            let p = self.cfg.drop_probability;
            if periodic || (p > 0.0 && self.drop_rng.random::<f64>() < p) {
                self.drop_left = self.cfg.drop_burst.max(1);
            }
        }
        if self.drop_left == 0 {
            return false;
        }
        self.drop_left -= 1;
        true
    }

    /// Samples may be lost (the iterator's length is then an upper bound).
    pub(crate) fn may_drop(&self) -> bool {
        self.drop_period > 0 || self.cfg.drop_probability > 0.0
    }
}
