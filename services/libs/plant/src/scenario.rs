//! The reference scenario (MODEL.md 7): the plant starts at x0, a heat step at k = 2000,
//! an optional fault from k_inj, Gaussian sensor noise from a seed.

use crate::discretisation::{Discretisation, Integrator};
use crate::linearise::Linearisation;
use crate::model::{Fault, TmsPlant, Vector2, Vector4, Vector6};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

/// Scenario settings; defaults are the reference scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Samples per run N.
    pub n_samples: usize,
    /// First sample k whose disturbance includes the heat step.
    pub heat_step_k: usize,
    /// Disturbance step [dQ_pemfc, dQ_cond] [W].
    pub heat_step_w: [f64; 2],
    /// First sample k whose fault vector is non-zero, k_inj.
    pub k_inj: usize,
    pub integrator: Integrator,
    /// RK4 sub-steps per sample (only with `integrator = "rk4"`).
    pub rk4_substeps: usize,
    /// A heat profile instead of the step: points [t_s, dQ_pemfc_w, dQ_cond_w] added to
    /// d0, linear between them, held after the last (e.g. take-off, climb, cruise).
    pub heat_profile: Vec<[f64; 3]>,
    /// A PI controller moving pump and fan to hold the stack temperature (the commands
    /// then vary); none: the commands stay at u0.
    pub controller: Option<PiController>,
    /// The simulated plant differs from the model the observers were designed on.
    pub mismatch: PlantMismatch,
}

/// PI control of T_fc by both actuators: u = u0 + kp e + ki integral(e), e = T_fc - T_ref,
/// on the measured T_fc, clamped to [u_min, 1] (the integral stops where u saturates).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PiController {
    /// Setpoint [K]; none: T_fc of the equilibrium x0.
    pub t_ref_k: Option<f64>,
    /// Proportional gain per actuator (pump, fan) [1/K].
    pub kp_per_k: [f64; 2],
    /// Integral gain per actuator [1/(K s)].
    pub ki_per_k_s: [f64; 2],
    pub u_min: f64,
}

impl Default for PiController {
    fn default() -> Self {
        Self {
            t_ref_k: None,
            kp_per_k: [0.05, 0.05],
            ki_per_k_s: [0.02, 0.02],
            u_min: 0.05,
        }
    }
}

/// Scale factors on the simulated plant's parameters (1 = the design's own).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantMismatch {
    /// On the HEX conductance UA.
    pub ua_scale: f64,
    /// On the HEX coolant mass m_h,hex.
    pub m_h_hex_scale: f64,
}

impl Default for PlantMismatch {
    fn default() -> Self {
        Self {
            ua_scale: 1.0,
            m_h_hex_scale: 1.0,
        }
    }
}

impl PlantMismatch {
    pub fn is_none(&self) -> bool {
        self.ua_scale == 1.0 && self.m_h_hex_scale == 1.0
    }
}

impl ScenarioConfig {
    /// Take-off (the reference heat step to +50 kW at 4 s), climb (down to 30 kW below
    /// the take-off point over 8-12 s) and cruise, with the PI controller on.
    pub fn flight() -> Self {
        Self {
            heat_profile: vec![
                [0.0, 0.0, 0.0],
                [3.998, 0.0, 0.0],
                [4.0, 50e3, 0.0],
                [8.0, 50e3, 0.0],
                [12.0, -30e3, -3e3],
            ],
            controller: Some(PiController::default()),
            ..Self::default()
        }
    }
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            n_samples: 10_000,
            heat_step_k: 2000,
            heat_step_w: [50e3, 0.0],
            k_inj: 2000,
            integrator: Integrator::Euler,
            rk4_substeps: 4,
            heat_profile: Vec::new(),
            controller: None,
            mismatch: PlantMismatch::default(),
        }
    }
}

/// How a fault's size develops from its onset k_inj.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum FaultShape {
    /// Full size from k_inj on.
    #[default]
    Step,
    /// An incipient fault: grows linearly to full size over `samples`.
    Ramp { samples: usize },
    /// Present for `on` samples, absent for `off`, repeating.
    Intermittent { on: usize, off: usize },
}

impl FaultShape {
    /// The fraction of the full size acting `since` samples after the onset.
    pub fn fraction(self, since: usize) -> f64 {
        match self {
            FaultShape::Step => 1.0,
            FaultShape::Ramp { samples } => ((since + 1) as f64 / samples.max(1) as f64).min(1.0),
            FaultShape::Intermittent { on, off } => {
                if since % (on + off).max(1) < on {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

/// One fault of one magnitude, acting on f_k for k >= k_inj with its shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultInjection {
    pub fault: Fault,
    pub magnitude: f64,
    pub k_inj: usize,
    pub shape: FaultShape,
}

impl FaultInjection {
    /// A step of `magnitude` from `k_inj` on (the spec's scenario).
    pub fn step(fault: Fault, magnitude: f64, k_inj: usize) -> Self {
        Self {
            fault,
            magnitude,
            k_inj,
            shape: FaultShape::Step,
        }
    }

    /// Its size at sample k.
    pub fn magnitude_at(&self, k: usize) -> f64 {
        if k < self.k_inj {
            0.0
        } else {
            self.magnitude * self.shape.fraction(k - self.k_inj)
        }
    }
}

/// One measured sample as the sensors deliver it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// 0-based sample index.
    pub k: usize,
    pub t_s: f64,
    pub y: Vector6,
    pub u: Vector2,
}

/// A running simulation of one scenario: an iterator of measurements. Owns copies of
/// the (small) plant and scenario, so it can outlive them.
#[derive(Debug, Clone)]
pub struct Simulation {
    plant: TmsPlant,
    cfg: ScenarioConfig,
    faults: Vec<FaultInjection>,
    x: Vector6,
    u: Vector2,
    d0: Vector2,
    sigma: Vector6,
    k: usize,
    rng: Xoshiro256PlusPlus,
    u0: Vector2,
    /// T_fc setpoint and the PI integral state (with a controller).
    t_ref: f64,
    integral: [f64; 2],
}

impl Simulation {
    /// Starts at the equilibrium x0 of `lin`, with commands u0 throughout.
    pub fn new(
        plant: &TmsPlant,
        lin: &Linearisation,
        cfg: &ScenarioConfig,
        fault: Option<FaultInjection>,
        seed: u64,
    ) -> Self {
        Self::with_faults(plant, lin, cfg, fault.as_slice(), seed)
    }

    /// Several faults, each with its own onset, size and shape (at most one per kind
    /// matters: a later entry of the same kind replaces an earlier one where both act).
    pub fn with_faults(
        plant: &TmsPlant,
        lin: &Linearisation,
        cfg: &ScenarioConfig,
        faults: &[FaultInjection],
        seed: u64,
    ) -> Self {
        // A mismatched plant starts at its own equilibrium (the design's x0 otherwise).
        let mut true_plant = plant.clone();
        let mut x = lin.x0;
        if !cfg.mismatch.is_none() {
            let mut p = plant.p.clone();
            p.ua_w_per_k *= cfg.mismatch.ua_scale;
            p.m_h_hex_kg *= cfg.mismatch.m_h_hex_scale;
            if let Ok(tp) = TmsPlant::new(p) {
                x = tp.equilibrium(&lin.u0, &lin.d0).unwrap_or(lin.x0);
                true_plant = tp;
            }
        }
        let t_ref = cfg
            .controller
            .as_ref()
            .and_then(|c| c.t_ref_k)
            .unwrap_or(lin.x0[0]);
        Self {
            plant: true_plant,
            cfg: cfg.clone(),
            faults: faults.to_vec(),
            x,
            u: lin.u0,
            d0: lin.d0,
            sigma: Vector6::from(plant.p.sigma_y),
            k: 0,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            u0: lin.u0,
            t_ref,
            integral: [0.0; 2],
        }
    }

    /// The true (noise-free) state x_k of the next sample to be emitted.
    pub fn state(&self) -> &Vector6 {
        &self.x
    }

    /// Disturbance acting on sample k.
    pub fn disturbance(&self, k: usize) -> Vector2 {
        let mut d = self.d0;
        let profile = &self.cfg.heat_profile;
        if profile.is_empty() {
            if k >= self.cfg.heat_step_k {
                d += Vector2::from(self.cfg.heat_step_w);
            }
            return d;
        }
        let t = k as f64 * self.plant.p.t_s;
        let last = profile[profile.len() - 1];
        let (q0, q1) = match profile.windows(2).find(|w| t < w[1][0]) {
            Some(w) if t <= w[0][0] => (w[0][1], w[0][2]),
            Some(w) => {
                let a = (t - w[0][0]) / (w[1][0] - w[0][0]).max(1e-12);
                (
                    w[0][1] + a * (w[1][1] - w[0][1]),
                    w[0][2] + a * (w[1][2] - w[0][2]),
                )
            }
            None => (last[1], last[2]),
        };
        d[0] += q0;
        d[1] += q1;
        d
    }

    /// The commands for sample k from its measurement (the PI controller, if any).
    fn command(&mut self, y: &Vector6) -> Vector2 {
        let Some(c) = &self.cfg.controller else {
            return self.u;
        };
        let e = y[0] - self.t_ref;
        let t_s = self.plant.p.t_s;
        let mut u = self.u0;
        for i in 0..2 {
            let unclamped =
                self.u0[i] + c.kp_per_k[i] * e + c.ki_per_k_s[i] * (self.integral[i] + e * t_s);
            let v = unclamped.clamp(c.u_min, 1.0);
            if v == unclamped {
                self.integral[i] += e * t_s;
            }
            u[i] = v;
        }
        u
    }

    /// Fault vector acting on sample k.
    pub fn fault_vector(&self, k: usize) -> Vector4 {
        let mut f = Vector4::zeros();
        for inj in &self.faults {
            if k >= inj.k_inj {
                f[inj.fault as usize] = inj.magnitude_at(k);
            }
        }
        f
    }
}

impl Iterator for Simulation {
    type Item = Measurement;

    #[inline]
    fn next(&mut self) -> Option<Measurement> {
        if self.k >= self.cfg.n_samples {
            return None;
        }
        let k = self.k;
        let mut y = self.x;
        for i in 0..6 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            y[i] += self.sigma[i] * n;
        }
        self.u = self.command(&y);
        let d = self.disturbance(k);
        let f = self.fault_vector(k);
        let disc = Discretisation {
            integrator: self.cfg.integrator,
            substeps: self.cfg.rk4_substeps,
        };
        self.x = self.plant.step_by(disc, &self.x, &self.u, &d, &f);
        self.k += 1;
        Some(Measurement {
            k,
            t_s: k as f64 * self.plant.p.t_s,
            y,
            u: self.u,
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.cfg.n_samples.saturating_sub(self.k);
        (n, Some(n))
    }
}

/// A fault or fault shape on a command line that does not parse. The messages name what
/// was given and how to write it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultSpecError {
    #[error("`{0}` is not a positive number of seconds")]
    NotSeconds(String),
    #[error("intermittent:{0}: use intermittent:ON_S,OFF_S")]
    Intermittent(String),
    #[error("fault shape `{0}`: use step, ramp:SECONDS or intermittent:ON_S,OFF_S")]
    Shape(String),
    #[error("fault `{spec}`: onset `{onset}` is not a time >= 0 [s]")]
    Onset { spec: String, onset: String },
    #[error("fault `{spec}`: `{name}` is not a fault")]
    UnknownFault { spec: String, name: String },
    #[error("fault `{spec}`: magnitude `{magnitude}` must be in [0, 1)")]
    Magnitude { spec: String, magnitude: String },
}

/// A [`FaultSpecError`] in one command-line option of [`fault_list`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{option}: {error}")]
pub struct FaultListError {
    /// `--shape` or `--also-fault`.
    pub option: &'static str,
    pub error: FaultSpecError,
}

impl FaultShape {
    /// `step`, `ramp:SECONDS` or `intermittent:ON_S,OFF_S`, with sample time `t_s`.
    pub fn parse(s: &str, t_s: f64) -> Result<Self, FaultSpecError> {
        let samples = |v: &str| -> Result<usize, FaultSpecError> {
            match v.trim().parse::<f64>() {
                Ok(x) if x.is_finite() && x > 0.0 => Ok(((x / t_s).round() as usize).max(1)),
                _ => Err(FaultSpecError::NotSeconds(v.to_string())),
            }
        };
        match s.split_once(':') {
            None if s == "step" => Ok(FaultShape::Step),
            Some(("ramp", v)) => Ok(FaultShape::Ramp {
                samples: samples(v)?,
            }),
            Some(("intermittent", v)) => {
                let (on, off) = v
                    .split_once(',')
                    .ok_or_else(|| FaultSpecError::Intermittent(v.to_string()))?;
                Ok(FaultShape::Intermittent {
                    on: samples(on)?,
                    off: samples(off)?,
                })
            }
            _ => Err(FaultSpecError::Shape(s.to_string())),
        }
    }
}

impl FaultInjection {
    /// `FAULT[:MAGNITUDE][@ONSET_S][/SHAPE]`, e.g. `coolant-leak:0.3@8/ramp:2` or `2@6`:
    /// a fault by number or name, its size (default: Table 2), onset time (default
    /// `default_k` samples) and shape (default step).
    pub fn parse(s: &str, t_s: f64, default_k: usize) -> Result<Self, FaultSpecError> {
        let (head, shape) = match s.split_once('/') {
            Some((h, sh)) => (h, FaultShape::parse(sh, t_s)?),
            None => (s, FaultShape::Step),
        };
        let (head, onset) = match head.split_once('@') {
            Some((h, t)) => match t.parse::<f64>() {
                Ok(x) if x.is_finite() && x >= 0.0 => (h, (x / t_s).round() as usize),
                _ => {
                    return Err(FaultSpecError::Onset {
                        spec: s.to_string(),
                        onset: t.to_string(),
                    })
                }
            },
            None => (head, default_k),
        };
        let (name, mag) = match head.split_once(':') {
            Some((n, m)) => (n, Some(m)),
            None => (head, None),
        };
        let fault = Fault::parse(name).ok_or_else(|| FaultSpecError::UnknownFault {
            spec: s.to_string(),
            name: name.to_string(),
        })?;
        let magnitude = match mag {
            None => fault.reference_magnitude(),
            Some(m) => match m.parse::<f64>() {
                Ok(x) if (0.0..1.0).contains(&x) => x,
                _ => {
                    return Err(FaultSpecError::Magnitude {
                        spec: s.to_string(),
                        magnitude: m.to_string(),
                    })
                }
            },
        };
        Ok(Self {
            fault,
            magnitude,
            k_inj: onset,
            shape,
        })
    }
}

/// The faults of a scenario as a command line gives them: an optional primary fault of
/// `magnitude` from `k_inj` with the shape `shape` (see [`FaultShape::parse`]), and more
/// faults as [`FaultInjection::parse`] specs. Errors name the option.
pub fn fault_list(
    primary: Option<(Fault, f64)>,
    k_inj: usize,
    shape: &str,
    also: &[String],
    t_s: f64,
) -> Result<Vec<FaultInjection>, FaultListError> {
    let in_option = |option| move |error| FaultListError { option, error };
    let shape = FaultShape::parse(shape, t_s).map_err(in_option("--shape"))?;
    let mut faults: Vec<FaultInjection> = primary
        .map(|(fault, magnitude)| FaultInjection {
            fault,
            magnitude,
            k_inj,
            shape,
        })
        .into_iter()
        .collect();
    for spec in also {
        faults.push(FaultInjection::parse(spec, t_s, k_inj).map_err(in_option("--also-fault"))?);
    }
    Ok(faults)
}
