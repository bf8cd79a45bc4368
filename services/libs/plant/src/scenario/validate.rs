//! The checks of `[scenario]`: every key, each error naming the key and the bad value.

use super::{PlantIntegrator, PlantMismatch, ScenarioConfig};
use crate::params::PHYSICAL;
use crate::PlantError;
use std::fmt::Debug;

/// The output rates a scenario may have [Hz].
pub const RATE_RANGE_HZ: std::ops::RangeInclusive<f64> = 10.0..=20_000.0;

/// A `[scenario]` setting out of its range; the message names the key and the value.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    #[error("[scenario] {key} = {value}: {why}")]
    Value {
        /// The key under `[scenario]`, dotted for sub-tables (`sensors.lag_s`).
        key: String,
        value: String,
        why: &'static str,
    },
    #[error("[scenario.mismatch.scale] `{0}` is not a physical plant parameter; one of: {list}", list = PHYSICAL.join(", "))]
    UnknownParameter(String),
    #[error("[scenario.mismatch] the scaled plant: {0}")]
    Plant(#[from] PlantError),
}

/// `Ok` if `ok`, else the error naming `key` and `value`.
pub(crate) fn check(
    ok: bool,
    key: impl Into<String>,
    value: impl Debug,
    why: &'static str,
) -> Result<(), ScenarioError> {
    if ok {
        return Ok(());
    }
    Err(ScenarioError::Value {
        key: key.into(),
        value: format!("{value:?}"),
        why,
    })
}

pub(crate) fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

pub(crate) fn non_negative(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

/// Finite, and times (column 0) >= 0 and strictly increasing.
fn times_increasing<const N: usize>(points: &[[f64; N]]) -> bool {
    points.iter().flatten().all(|v| v.is_finite())
        && points.first().is_none_or(|p| p[0] >= 0.0)
        && points.windows(2).all(|w| w[1][0] > w[0][0])
}

impl PlantMismatch {
    /// Every factor finite and > 0, every `scale` key a [`PHYSICAL`] parameter.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let why = "a scale factor must be finite and > 0";
        check(
            positive(self.ua_scale),
            "mismatch.ua_scale",
            self.ua_scale,
            why,
        )?;
        check(
            positive(self.m_h_hex_scale),
            "mismatch.m_h_hex_scale",
            self.m_h_hex_scale,
            why,
        )?;
        for (key, factor) in &self.scale {
            if !PHYSICAL.contains(&key.as_str()) {
                return Err(ScenarioError::UnknownParameter(key.clone()));
            }
            check(
                positive(*factor),
                format!("mismatch.scale.{key}"),
                factor,
                why,
            )?;
        }
        Ok(())
    }
}

impl ScenarioConfig {
    /// Checks every key on its own (the grid-dependent ones: [`Self::validate_for`]).
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.validate_times()?;
        self.validate_heat()?;
        self.validate_plant()?;
        self.validate_commands()?;
        self.mismatch.validate()?;
        self.sensors.validate()
    }

    /// [`Self::validate`], then what depends on the output grid of a design at
    /// `design_t_s`: the fault onset on a sample in 1..N (the samples before it are the
    /// baseline), the periodic drops leaving samples between them.
    pub fn validate_for(&self, design_t_s: f64) -> Result<(), ScenarioError> {
        self.validate()?;
        let t_s = self.output_t_s(design_t_s);
        let n = self.n_samples(t_s);
        check(
            n >= 2,
            "duration_s",
            self.duration_s,
            "must hold at least two samples",
        )?;
        let k = self.k_inj(t_s);
        check(
            k >= 1,
            "inject_at_s",
            self.inject_at_s,
            "must fall on a sample after the first: the samples before it are the baseline",
        )?;
        let s = &self.sensors;
        let period = Self::sample_of(s.drop_every_s, t_s);
        check(
            s.drop_every_s == 0.0 || period > s.drop_burst,
            "sensors.drop_every_s",
            s.drop_every_s,
            "must be longer than drop_burst samples",
        )
    }

    fn validate_times(&self) -> Result<(), ScenarioError> {
        check(
            positive(self.duration_s),
            "duration_s",
            self.duration_s,
            "must be finite and > 0 [s]",
        )?;
        check(
            positive(self.inject_at_s),
            "inject_at_s",
            self.inject_at_s,
            "must be > 0 [s]: the samples before it are the baseline (an onset after the end injects nothing)",
        )?;
        if let Some(r) = self.rate_hz {
            check(
                RATE_RANGE_HZ.contains(&r),
                "rate_hz",
                r,
                "must be in 10..=20000 [Hz]",
            )?;
        }
        Ok(())
    }

    fn validate_heat(&self) -> Result<(), ScenarioError> {
        check(
            non_negative(self.heat_step_s),
            "heat_step_s",
            self.heat_step_s,
            "must be finite and >= 0 [s]",
        )?;
        check(
            self.heat_step_w.iter().all(|v| v.is_finite()),
            "heat_step_w",
            self.heat_step_w,
            "must be finite [W]",
        )?;
        check(
            times_increasing(&self.heat_profile),
            "heat_profile",
            &self.heat_profile,
            "points [t_s, dQ_pemfc_w, dQ_cond_w], finite, times >= 0 and increasing",
        )?;
        check(
            self.heat_walk_w_per_sqrt_s.iter().all(|v| non_negative(*v)),
            "heat_walk_w_per_sqrt_s",
            self.heat_walk_w_per_sqrt_s,
            "must be finite and >= 0 [W/sqrt(s)]",
        )
    }

    fn validate_plant(&self) -> Result<(), ScenarioError> {
        if self.integrator == PlantIntegrator::Rk4 {
            check(
                (1..=64).contains(&self.rk4_substeps),
                "rk4_substeps",
                self.rk4_substeps,
                "must be in 1..=64",
            )?;
        }
        check(
            positive(self.continuous_step_s) && self.continuous_step_s <= 1e-3,
            "continuous_step_s",
            self.continuous_step_s,
            "must be in (0, 0.001] [s]",
        )
    }

    fn validate_commands(&self) -> Result<(), ScenarioError> {
        check(
            times_increasing(&self.command_steps)
                && self
                    .command_steps
                    .iter()
                    .all(|p| (0.0..=1.0).contains(&p[1]) && (0.0..=1.0).contains(&p[2])),
            "command_steps",
            &self.command_steps,
            "points [t_s, u_pump, u_fan], finite, times >= 0 and increasing, commands in [0, 1]",
        )?;
        let Some(c) = &self.controller else {
            return Ok(());
        };
        for (key, gains) in [("kp_per_k", c.kp_per_k), ("ki_per_k_s", c.ki_per_k_s)] {
            let ok = gains.iter().all(|g| non_negative(*g));
            check(
                ok,
                format!("controller.{key}"),
                gains,
                "gains must be finite and >= 0",
            )?;
        }
        check(
            (0.0..1.0).contains(&c.u_min),
            "controller.u_min",
            c.u_min,
            "must be in [0, 1)",
        )?;
        check(
            c.t_ref_k.is_none_or(positive),
            "controller.t_ref_k",
            c.t_ref_k,
            "must be finite and > 0 [K]",
        )
    }
}
