//! A running scenario: the simulated plant, its commands and disturbances, and the
//! sensors that turn its state into the measurements an iterator yields.

use crate::linearise::Linearisation;
use crate::model::{TmsPlant, Vector2, Vector4, Vector6};
use crate::scenario::{FaultInjection, PlantIntegrator, ScenarioConfig};
use crate::sensors::{SensorStreams, Sensors};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

/// One measured sample as the sensors deliver it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// 0-based index on the output grid ([`Simulation::sample_time_s`]); it jumps over
    /// lost samples.
    pub k: usize,
    /// The sample's timestamp [s]: k t_s, plus the clock's jitter if any.
    pub t_s: f64,
    pub y: Vector6,
    pub u: Vector2,
}

/// How the plant advances over one output sample: one Euler step, or `substeps` RK4
/// steps of `h` seconds.
#[derive(Debug, Clone, Copy)]
struct Stepper {
    euler: bool,
    substeps: usize,
    h: f64,
}

impl Stepper {
    fn new(cfg: &ScenarioConfig, t_s: f64) -> Self {
        let substeps = match cfg.integrator {
            PlantIntegrator::Euler => 1,
            PlantIntegrator::Rk4 => cfg.rk4_substeps.max(1),
            // The fewest sub-steps of at most continuous_step_s (1e-9: 0.005 / 0.00025
            // must be 20, not 21).
            PlantIntegrator::Continuous => {
                ((t_s / cfg.continuous_step_s - 1e-9).ceil() as usize).max(1)
            }
        };
        Self {
            euler: cfg.integrator == PlantIntegrator::Euler,
            substeps,
            h: t_s / substeps as f64,
        }
    }
}

/// A random walk on the disturbances (zero and never drawn when off).
#[derive(Debug, Clone)]
struct HeatWalk {
    w: Vector2,
    /// Increment std per output sample, sigma sqrt(t_s).
    step: Vector2,
    on: bool,
    rng: Xoshiro256PlusPlus,
}

impl HeatWalk {
    fn new(sigma: [f64; 2], t_s: f64, rng: Xoshiro256PlusPlus) -> Self {
        Self {
            w: Vector2::zeros(),
            step: Vector2::from(sigma) * t_s.sqrt(),
            on: sigma.iter().any(|s| *s > 0.0),
            rng,
        }
    }

    fn advance(&mut self) {
        if self.on {
            for i in 0..2 {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                self.w[i] += self.step[i] * n;
            }
        }
    }
}

/// A running simulation of one scenario: an iterator of measurements. Owns copies of
/// the (small) plant and scenario, so it can outlive them.
#[derive(Debug, Clone)]
pub struct Simulation {
    /// The simulated plant: the design's with the mismatch, its t_s the output's.
    plant: TmsPlant,
    cfg: ScenarioConfig,
    faults: Vec<FaultInjection>,
    x: Vector6,
    u: Vector2,
    d0: Vector2,
    sigma: Vector6,
    k: usize,
    n: usize,
    t_s: f64,
    heat_step_k: usize,
    stepper: Stepper,
    /// The white sensor noise (the reference scenario's only random stream).
    rng: Xoshiro256PlusPlus,
    walk: HeatWalk,
    sensors: Sensors,
    u0: Vector2,
    /// T_fc setpoint and the PI integral state (with a controller).
    t_ref: f64,
    integral: [f64; 2],
}

/// The heat at the start: d0 moved by the profile's first point (a design point d0 moved
/// off a rig's heat, with the profile shifted back, simulates the same rig).
fn start_heat(lin: &Linearisation, cfg: &ScenarioConfig) -> Vector2 {
    match cfg.heat_profile.first() {
        Some(p) => lin.d0 + Vector2::new(p[1], p[2]),
        None => lin.d0,
    }
}

/// The simulated plant (its t_s the output's) and its initial state: x0, or a
/// mismatched plant's own equilibrium, at the heat of the first sample.
fn true_plant(
    plant: &TmsPlant,
    lin: &Linearisation,
    cfg: &ScenarioConfig,
    d_start: &Vector2,
    t_s: f64,
) -> (TmsPlant, Vector6) {
    let scaled = if cfg.mismatch.is_none() {
        None
    } else {
        cfg.mismatch.apply(&plant.p).ok()
    };
    let mismatched = scaled.is_some();
    let mut p = scaled.unwrap_or_else(|| plant.p.clone());
    p.t_s = t_s;
    let Ok(tp) = TmsPlant::new(p) else {
        return (plant.clone(), lin.x0);
    };
    let x = if mismatched || *d_start != lin.d0 {
        tp.equilibrium(&lin.u0, d_start).unwrap_or(lin.x0)
    } else {
        lin.x0
    };
    (tp, x)
}

/// The controller's setpoint T_fc [K]: [`crate::PiController::t_ref_k`], or where it is
/// not set the design's equilibrium T_fc at the starting heat (x0's, unless the design
/// point was moved off the start). It depends on the design, so a config whose [plant]
/// changed (commissioning's) keeps the same rig's controller only if it sets it.
pub fn controller_reference_k(plant: &TmsPlant, lin: &Linearisation, cfg: &ScenarioConfig) -> f64 {
    let d_start = start_heat(lin, cfg);
    cfg.controller
        .as_ref()
        .and_then(|c| c.t_ref_k)
        .unwrap_or_else(|| {
            if d_start == lin.d0 {
                lin.x0[0]
            } else {
                plant
                    .equilibrium(&lin.u0, &d_start)
                    .map_or(lin.x0[0], |x| x[0])
            }
        })
}

/// Independent streams from `rng` (2^128 draws apart).
fn streams<const N: usize>(rng: &Xoshiro256PlusPlus) -> [Xoshiro256PlusPlus; N] {
    let mut r = rng.clone();
    std::array::from_fn(|_| {
        r.jump();
        r.clone()
    })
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
    /// Every random stream derives from `seed`; a mismatch that [`ScenarioConfig::validate`]
    /// would refuse is ignored.
    pub fn with_faults(
        plant: &TmsPlant,
        lin: &Linearisation,
        cfg: &ScenarioConfig,
        faults: &[FaultInjection],
        seed: u64,
    ) -> Self {
        let t_s = cfg.output_t_s(plant.p.t_s);
        let d_start = start_heat(lin, cfg);
        let (true_plant, x) = true_plant(plant, lin, cfg, &d_start, t_s);
        let stepper = Stepper::new(cfg, t_s);
        let rng = Xoshiro256PlusPlus::seed_from_u64(seed);
        let [walk_rng, colored, jitter, drops] = streams(&rng);
        let sensor_rngs: SensorStreams = [colored, jitter, drops];
        let t_ref = controller_reference_k(plant, lin, cfg);
        Self {
            plant: true_plant,
            cfg: cfg.clone(),
            faults: faults.to_vec(),
            x,
            u: lin.u0,
            d0: lin.d0,
            sigma: Vector6::from(plant.p.sigma_y),
            k: 0,
            n: cfg.n_samples(t_s),
            t_s,
            heat_step_k: cfg.heat_step_k(t_s),
            stepper,
            rng,
            walk: HeatWalk::new(cfg.heat_walk_w_per_sqrt_s, t_s, walk_rng),
            sensors: Sensors::new(&cfg.sensors, &x, stepper.h, t_s, sensor_rngs),
            u0: lin.u0,
            t_ref,
            integral: [0.0; 2],
        }
    }

    /// The true (noise-free) state x_k of the next sample on the grid.
    pub fn state(&self) -> &Vector6 {
        &self.x
    }

    /// The output grid's sample time [s] (1 / `rate_hz`, or the plant's t_s).
    pub fn sample_time_s(&self) -> f64 {
        self.t_s
    }

    /// Samples on the grid, N (the iterator yields fewer if samples are lost).
    pub fn n_samples(&self) -> usize {
        self.n
    }

    /// The heat random walk's current value [W] (added to [`Self::disturbance`]).
    pub fn heat_walk(&self) -> Vector2 {
        self.walk.w
    }

    /// Disturbance acting on sample k: d0 with the heat step or profile (without the
    /// random walk, see [`Self::heat_walk`]).
    pub fn disturbance(&self, k: usize) -> Vector2 {
        let mut d = self.d0;
        let profile = &self.cfg.heat_profile;
        if profile.is_empty() {
            if k >= self.heat_step_k {
                d += Vector2::from(self.cfg.heat_step_w);
            }
            return d;
        }
        let t = k as f64 * self.t_s;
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

    /// The `command_steps` commands acting on sample k, if one has started.
    fn command_step(&self, k: usize) -> Option<Vector2> {
        self.cfg
            .command_steps
            .iter()
            .rev()
            .find(|p| k >= ScenarioConfig::sample_of(p[0], self.t_s))
            .map(|p| Vector2::new(p[1], p[2]))
    }

    /// The commands for sample k from its measurement: the steps, or the PI controller
    /// around u0 moved by the steps.
    fn command(&mut self, k: usize, y: &Vector6) -> Vector2 {
        let step = self.command_step(k);
        let Some(c) = &self.cfg.controller else {
            return step.unwrap_or(self.u);
        };
        let base = step.unwrap_or(self.u0);
        let e = y[0] - self.t_ref;
        let t_s = self.t_s;
        let mut u = self.u0;
        for i in 0..2 {
            let unclamped =
                base[i] + c.kp_per_k[i] * e + c.ki_per_k_s[i] * (self.integral[i] + e * t_s);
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

    /// The plant over one output sample with u, d and f held; the sensor lags follow
    /// at each internal step.
    #[inline]
    fn advance(&mut self, d: &Vector2, f: &Vector4) {
        let s = self.stepper;
        if s.euler {
            self.x = self.plant.step(&self.x, &self.u, d, f);
            self.sensors.track(&self.x);
            return;
        }
        for _ in 0..s.substeps {
            self.x = self.plant.rk4_substep(&self.x, &self.u, d, f, s.h);
            self.sensors.track(&self.x);
        }
    }

    /// Sample k: measure, command, advance the plant (whether or not the sample is then
    /// lost: a loss is the recording's, the rig's controller still ran).
    #[inline]
    fn sample(&mut self) -> Measurement {
        let k = self.k;
        let mut white = Vector6::zeros();
        for i in 0..6 {
            let n: f64 = StandardNormal.sample(&mut self.rng);
            white[i] = self.sigma[i] * n;
        }
        let y = self.sensors.measure(&self.x, &white);
        self.u = self.command(k, &y);
        let mut d = self.disturbance(k);
        if self.walk.on {
            d += self.walk.w;
        }
        let f = self.fault_vector(k);
        self.advance(&d, &f);
        self.walk.advance();
        self.k += 1;
        Measurement {
            k,
            t_s: self.sensors.stamp(k, self.t_s),
            y,
            u: self.u,
        }
    }
}

impl Iterator for Simulation {
    type Item = Measurement;

    #[inline]
    fn next(&mut self) -> Option<Measurement> {
        while self.k < self.n {
            let m = self.sample();
            if !self.sensors.dropped(m.k) {
                return Some(m);
            }
        }
        None
    }

    /// Exact without losses; with them, the upper bound is the samples left on the grid.
    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = self.n.saturating_sub(self.k);
        let low = if self.sensors.may_drop() { 0 } else { n };
        (low, Some(n))
    }
}
