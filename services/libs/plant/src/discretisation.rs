//! How one sample of the continuous model dx/dt = f becomes the discrete map g: the
//! integrator and its sub-steps. Its own module because both the simulator (scenario)
//! and the design's linearisation need it, and neither should import the other for it.

use crate::model::{TmsPlant, Vector2, Vector4, Vector6};
use serde::{Deserialize, Serialize};

/// The integrator of one sample: the simulated plant's (`ScenarioConfig::integrator`) and
/// a design's ([`Discretisation`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Integrator {
    /// Forward Euler at t_s: the reference plant g, the model the observers are built on.
    #[default]
    Euler,
    /// RK4 with sub-steps: a model-mismatch stress option, never the reference.
    Rk4,
}

/// How one sample of the continuous model dx/dt = f is turned into the discrete map g.
/// Forward Euler is the reference g of MODEL.md 4; RK4 is what a design for a plant that
/// is continuous (a real one, or the simulator's RK4 option) should use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Discretisation {
    pub integrator: Integrator,
    /// RK4 sub-steps per sample (ignored by Euler).
    pub substeps: usize,
}

impl Default for Discretisation {
    fn default() -> Self {
        Self::EULER
    }
}

impl Discretisation {
    pub const EULER: Discretisation = Discretisation {
        integrator: Integrator::Euler,
        substeps: 1,
    };

    pub fn rk4(substeps: usize) -> Self {
        Self {
            integrator: Integrator::Rk4,
            substeps: substeps.max(1),
        }
    }

    pub fn name(&self) -> String {
        match self.integrator {
            Integrator::Euler => "euler".into(),
            Integrator::Rk4 => format!("rk4 ({} sub-steps)", self.substeps),
        }
    }
}

impl TmsPlant {
    /// One sample of the model discretised by `disc` (Euler: [`TmsPlant::step`]).
    #[inline]
    pub fn step_by(
        &self,
        disc: Discretisation,
        x: &Vector6,
        u: &Vector2,
        d: &Vector2,
        f: &Vector4,
    ) -> Vector6 {
        match disc.integrator {
            Integrator::Euler => self.step(x, u, d, f),
            Integrator::Rk4 => self.step_rk4(x, u, d, f, disc.substeps),
        }
    }
}
