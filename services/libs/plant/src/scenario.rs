//! The scenario a simulation runs (MODEL.md 7): by default the reference one (the plant
//! starts at x0, a heat step at 4 s, an optional fault from 4 s, Gaussian sensor noise
//! from a seed, forward Euler at the design's t_s); its options make it a real rig's
//! (a continuous plant off from the design, another output rate, sensors with lags,
//! coloured noise, quantisation, jitter and drops, a wandering heat load, command steps).

pub(crate) mod validate;

use crate::discretisation::Integrator;
use crate::model::Fault;
use crate::params::PlantParams;
use crate::sensors::SensorConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

pub use validate::{ScenarioError, RATE_RANGE_HZ};

/// How the simulated plant advances over one output sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantIntegrator {
    /// One forward-Euler step of one output sample: the design's own model g (the
    /// reference; at another `rate_hz` the step is the output's sample time, unstable
    /// below ~50 Hz with the reference parameters).
    #[default]
    Euler,
    /// `rk4_substeps` RK4 sub-steps per output sample: a model-mismatch stress option.
    Rk4,
    /// A continuous plant: RK4 at a fixed internal step of at most `continuous_step_s`
    /// (an integer number per output sample), independent of the design's discretisation
    /// and of the output rate; commands and heat are held over a sample.
    Continuous,
}

impl From<Integrator> for PlantIntegrator {
    fn from(i: Integrator) -> Self {
        match i {
            Integrator::Euler => PlantIntegrator::Euler,
            Integrator::Rk4 => PlantIntegrator::Rk4,
        }
    }
}

/// Scenario settings (`[scenario]`); defaults are the reference scenario. Times are in
/// seconds and become samples of the output grid ([`ScenarioConfig::output_t_s`]),
/// rounded to the nearest sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Length of a run [s].
    pub duration_s: f64,
    /// Time of the heat step [s] (without a `heat_profile`).
    pub heat_step_s: f64,
    /// Disturbance step [dQ_pemfc, dQ_cond] [W].
    pub heat_step_w: [f64; 2],
    /// Default fault onset [s]: the samples before it are the detector's baseline.
    pub inject_at_s: f64,
    /// Rate the sensors are sampled at [Hz]; none: the design's, 1 / `[plant] t_s`.
    pub rate_hz: Option<f64>,
    /// How the simulated plant is integrated (`euler`, `rk4`, `continuous`).
    pub integrator: PlantIntegrator,
    /// RK4 sub-steps per sample (only with `integrator = "rk4"`).
    pub rk4_substeps: usize,
    /// Largest internal step of the continuous plant [s] (`integrator = "continuous"`);
    /// small against the motor's electrical time constant (~10 ms).
    pub continuous_step_s: f64,
    /// A heat profile instead of the step: points [t_s, dQ_pemfc_w, dQ_cond_w] added to
    /// d0, linear between them, held after the last (e.g. take-off, climb, cruise).
    pub heat_profile: Vec<[f64; 3]>,
    /// Random walk on [Q_pemfc, Q_cond] [W/sqrt(s)]: a load that wanders as a real stack's
    /// does; increments of std sigma sqrt(dt), so the same at any rate.
    pub heat_walk_w_per_sqrt_s: [f64; 2],
    /// Command steps [t_s, u_pump, u_fan]: from each time on, the commands are those
    /// values; with the controller, the step from u0 is added to its output.
    pub command_steps: Vec<[f64; 3]>,
    /// A PI controller moving pump and fan to hold the stack temperature (the commands
    /// then vary); none: the commands stay at u0.
    pub controller: Option<PiController>,
    /// The simulated plant differs from the model the observers were designed on.
    pub mismatch: PlantMismatch,
    /// The rig's sensors (`[scenario.sensors]`); defaults: ideal but for white noise.
    pub sensors: SensorConfig,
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

/// Scale factors on the simulated plant's parameters (1 = the design's own). A key in
/// both `ua_scale`/`m_h_hex_scale` and `scale` gets the product.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantMismatch {
    /// On the HEX conductance UA.
    pub ua_scale: f64,
    /// On the HEX coolant mass m_h,hex.
    pub m_h_hex_scale: f64,
    /// On any physical parameter by its `[plant]` key (`[scenario.mismatch.scale]`,
    /// e.g. `k_l = 1.05`); see [`crate::params::PHYSICAL`].
    pub scale: BTreeMap<String, f64>,
}

impl PlantMismatch {
    /// The `scale` map of (`[plant]` key, factor) pairs.
    pub fn scales(pairs: &[(&str, f64)]) -> BTreeMap<String, f64> {
        pairs.iter().map(|(k, v)| (k.to_string(), *v)).collect()
    }
}

impl Default for PlantMismatch {
    fn default() -> Self {
        Self {
            ua_scale: 1.0,
            m_h_hex_scale: 1.0,
            scale: BTreeMap::new(),
        }
    }
}

impl PlantMismatch {
    /// No parameter is off (the simulated plant is the design's).
    pub fn is_none(&self) -> bool {
        self.ua_scale == 1.0 && self.m_h_hex_scale == 1.0 && self.scale.values().all(|s| *s == 1.0)
    }

    /// The simulated plant's parameters: `p` with every factor applied.
    pub fn apply(&self, p: &PlantParams) -> Result<PlantParams, ScenarioError> {
        self.validate()?;
        let mut q = p.clone();
        q.ua_w_per_k *= self.ua_scale;
        q.m_h_hex_kg *= self.m_h_hex_scale;
        for (key, factor) in &self.scale {
            if let Some(v) = q.physical_mut(key) {
                *v *= factor;
            }
        }
        q.validate()?;
        Ok(q)
    }
}

impl ScenarioConfig {
    /// MODEL.md 7 as the paper has it: the plant is the Euler map g itself (what the
    /// reference vectors and the paper's Table 4 are of). The default integrates the
    /// plant as the continuous system a real one is.
    pub fn paper() -> Self {
        Self {
            integrator: PlantIntegrator::Euler,
            ..Self::default()
        }
    }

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

    /// A real rig (`deploy/rig.toml`): the flight with a wandering heat load, on a
    /// continuous plant a few percent off the design, sampled at 200 Hz by lagging,
    /// coloured-noisy, quantised sensors with clock jitter and a sample lost every 10 s,
    /// and a small pump then fan command step.
    pub fn rig() -> Self {
        let scale = [
            ("ua_w_per_k", 0.94),
            ("k_l", 1.05),
            ("tau_fan_s", 1.08),
            ("j_pump", 0.95),
            ("m_h_hex_kg", 1.04),
        ];
        Self {
            rate_hz: Some(200.0),
            integrator: PlantIntegrator::Continuous,
            heat_walk_w_per_sqrt_s: [500.0, 50.0],
            command_steps: vec![[10.0, 0.82, 0.75], [15.0, 0.82, 0.72]],
            mismatch: PlantMismatch {
                scale: PlantMismatch::scales(&scale),
                ..PlantMismatch::default()
            },
            sensors: SensorConfig::rig(),
            ..Self::flight()
        }
    }

    /// The output grid's sample time [s]: 1 / `rate_hz`, or the design's `design_t_s`.
    pub fn output_t_s(&self, design_t_s: f64) -> f64 {
        self.rate_hz.map_or(design_t_s, |r| 1.0 / r)
    }

    /// The sample of the grid of sample time `out_t_s` nearest to time `t_s` (0 before 0).
    pub fn sample_of(t_s: f64, out_t_s: f64) -> usize {
        (t_s / out_t_s).round().max(0.0) as usize
    }

    /// Samples per run N on the grid of sample time `out_t_s`.
    pub fn n_samples(&self, out_t_s: f64) -> usize {
        Self::sample_of(self.duration_s, out_t_s)
    }

    /// First sample whose disturbance includes the heat step.
    pub fn heat_step_k(&self, out_t_s: f64) -> usize {
        Self::sample_of(self.heat_step_s, out_t_s)
    }

    /// The default fault onset k_inj in samples (for [`FaultInjection::k_inj`]).
    pub fn k_inj(&self, out_t_s: f64) -> usize {
        Self::sample_of(self.inject_at_s, out_t_s)
    }
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            duration_s: 20.0,
            heat_step_s: 4.0,
            heat_step_w: [50e3, 0.0],
            inject_at_s: 4.0,
            rate_hz: None,
            integrator: PlantIntegrator::Continuous,
            rk4_substeps: 4,
            continuous_step_s: 0.00025,
            heat_profile: Vec::new(),
            heat_walk_w_per_sqrt_s: [0.0; 2],
            command_steps: Vec::new(),
            controller: None,
            mismatch: PlantMismatch::default(),
            sensors: SensorConfig::default(),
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
    /// Onset: a sample of the output grid (from seconds: [`ScenarioConfig::sample_of`]).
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
