//! Time series behind the figures (the paper's Figures 3 to 7), as pure functions.
//!
//! A [`ScenarioTrace`] is one run of the reference scenario recorded sample by sample by
//! the very loop that scores the Table 4 runs ([`crate::run_scenario_with`]), so its
//! thresholds and detection times are those of the evaluation for the same seed. A
//! [`LinearisationTrace`] compares the nonlinear plant with its linearisation (Fig 3).

use crate::run::{drive, RunResult, ThresholdPolicy};
use tms_config::Setup;
use tms_plant::{Fault, Simulation, Vector2, Vector6};

/// What the linearisation check excites.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Excitation {
    /// The scenario's heat step alone (no fault).
    HeatStep,
    /// One fault at one magnitude from k_inj, alone (no heat step), so the mismatch shown
    /// is the fault's own nonlinearity.
    Fault(Fault, f64),
}

impl Excitation {
    /// The heat step, then the four faults at their Table 2 magnitudes.
    pub fn reference_set() -> Vec<Excitation> {
        std::iter::once(Excitation::HeatStep)
            .chain(Fault::ALL.map(|f| Excitation::Fault(f, f.reference_magnitude())))
            .collect()
    }

    /// A file-name-safe label: `heat-step` or `f1-pump-clog`.
    pub fn slug(&self) -> String {
        match self {
            Excitation::HeatStep => "heat-step".into(),
            Excitation::Fault(f, _) => format!("f{}-{}", f.number(), f.name()),
        }
    }

    /// A human label: `heat step +50 kW` or `F1 pump-clog alpha_clog = 0.4`.
    pub fn label(&self, heat_step_w: [f64; 2]) -> String {
        match self {
            Excitation::HeatStep => format!(
                "heat step dQ_pemfc = {:+} kW, dQ_cond = {:+} kW",
                heat_step_w[0] / 1e3,
                heat_step_w[1] / 1e3
            ),
            Excitation::Fault(f, m) => {
                format!(
                    "F{} {} {} = {m} (no heat step)",
                    f.number(),
                    f.name(),
                    f.symbol()
                )
            }
        }
    }
}

/// Nonlinear plant against its linearisation at (x0, u0, d0), noise-free (paper Fig 3).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearisationTrace {
    pub excitation: Excitation,
    /// First sample the excitation acts on.
    pub k_step: usize,
    pub sample_period_s: f64,
    pub time_s: Vec<f64>,
    /// x_k of the nonlinear plant g (the scenario's integrator).
    pub nonlinear: Vec<[f64; 6]>,
    /// x0 + dx_k with dx_{k+1} = A dx_k + B du_k + E_d dd_k + E_f f_k.
    pub linear: Vec<[f64; 6]>,
    pub x0: [f64; 6],
    /// Paper Eq 27 over all N samples.
    pub rmse: [f64; 6],
    /// Paper Eq 28: RMSE / (max_k x - min_k x) of the nonlinear trajectory; None when
    /// the state does not move (a range below 1e-9 of its scale).
    pub nrmse_range: [Option<f64>; 6],
    /// RMSE / |x_i*| (normalised by the steady value before the step).
    pub nrmse_steady: [f64; 6],
}

/// Simulates the nonlinear plant and its linearisation side by side.
pub fn linearisation_trace(setup: &Setup, excitation: Excitation) -> LinearisationTrace {
    let lin = &setup.design.lin;
    let mut scenario = setup.config.scenario.clone();
    let t_s = setup.t_s();
    let (fault, k_step) = match excitation {
        Excitation::HeatStep => (None, scenario.heat_step_k(t_s)),
        Excitation::Fault(f, m) => {
            scenario.heat_step_w = [0.0; 2];
            (
                Some(tms_plant::FaultInjection {
                    fault: f,
                    magnitude: m,
                    k_inj: scenario.k_inj(t_s),
                    shape: tms_plant::FaultShape::Step,
                }),
                scenario.k_inj(t_s),
            )
        }
    };
    let mut sim = Simulation::new(&setup.plant, lin, &scenario, fault, 0);
    let n = scenario.n_samples(t_s);
    let mut time_s = Vec::with_capacity(n);
    let mut nonlinear = Vec::with_capacity(n);
    let mut linear = Vec::with_capacity(n);
    let mut dx = Vector6::zeros();
    // The scenario holds the commands at u0 throughout.
    let du = Vector2::zeros();
    for k in 0..n {
        let x = *sim.state();
        time_s.push(k as f64 * t_s);
        nonlinear.push(to_array(&x));
        linear.push(to_array(&(lin.x0 + dx)));
        let dd = sim.disturbance(k) - lin.d0;
        let f = sim.fault_vector(k);
        dx = lin.a * dx + lin.b * du + lin.e_d * dd + lin.e_f * f;
        if sim.next().is_none() {
            break;
        }
    }
    let x0 = to_array(&lin.x0);
    let mut rmse = [0.0; 6];
    let mut nrmse_range = [None; 6];
    let mut nrmse_steady = [0.0; 6];
    for i in 0..6 {
        let m = nonlinear.len().max(1) as f64;
        rmse[i] = (nonlinear
            .iter()
            .zip(&linear)
            .map(|(a, b)| (a[i] - b[i]).powi(2))
            .sum::<f64>()
            / m)
            .sqrt();
        let (lo, hi) = nonlinear
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                (lo.min(x[i]), hi.max(x[i]))
            });
        let range = hi - lo;
        nrmse_range[i] = (range > 1e-9 * (1.0 + x0[i].abs())).then(|| rmse[i] / range);
        nrmse_steady[i] = rmse[i] / x0[i].abs().max(f64::MIN_POSITIVE);
    }
    LinearisationTrace {
        excitation,
        k_step,
        sample_period_s: t_s,
        time_s,
        nonlinear,
        linear,
        x0,
        rmse,
        nrmse_range,
        nrmse_steady,
    }
}

/// What a scenario trace records beyond residuals and conditioned residuals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TraceOptions {
    /// The four observers' state estimates xhat_j (Fig 4).
    pub estimates: bool,
    /// The plain (non-decoupled) observer (Fig 6).
    pub plain: bool,
}

/// One run of the reference scenario, sample by sample (Figs 4 to 7).
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioTrace {
    pub seed: u64,
    pub fault: Option<(Fault, f64)>,
    pub sample_period_s: f64,
    pub k_inj: usize,
    pub heat_step_k: usize,
    pub time_s: Vec<f64>,
    /// True (noise-free) state x_k.
    pub x_true: Vec<[f64; 6]>,
    /// Measurement y_k = x_k + v_k.
    pub y: Vec<[f64; 6]>,
    /// Per-channel noise standard deviation sigma_y.
    pub sigma_y: [f64; 6],
    /// xhat_{j,k} per observer (empty unless asked for).
    pub estimates: [Vec<[f64; 6]>; 4],
    /// Projected residual r_{j,k}.
    pub r: [Vec<f64>; 4],
    /// Conditioned residual m_{j,k} (moving average of |r|).
    pub m: [Vec<f64>; 4],
    /// The plain observer's conditioned innovation 1-norm (empty unless asked for).
    pub plain_m: Vec<f64>,
    /// The run as the evaluation scores it: thresholds, detection samples, Max/theta.
    pub result: RunResult,
}

impl ScenarioTrace {
    /// Detection delay of observer `j` (0-based), (k_det - k_inj) t_s.
    pub fn delay_s(&self, j: usize) -> Option<f64> {
        self.result.observers[j]
            .k_detect
            .map(|k| (k - self.k_inj) as f64 * self.sample_period_s)
    }

    /// Detection delay of the plain observer.
    pub fn plain_delay_s(&self) -> Option<f64> {
        self.result
            .plain
            .and_then(|p| p.k_detect)
            .map(|k| (k - self.k_inj) as f64 * self.sample_period_s)
    }

    /// Observers (0-based) whose m crosses their threshold at some k >= k_inj.
    pub fn crossing_observers(&self) -> Vec<usize> {
        (0..4)
            .filter(|&j| {
                let th = self.result.observers[j].threshold;
                self.m[j][self.k_inj.min(self.m[j].len())..]
                    .iter()
                    .any(|&m| m > th)
            })
            .collect()
    }

    /// RMSE of observer `j`'s estimate of each state against the true state, over the
    /// samples from `from_k` (the observers start at x0 and settle in a few tau_obs).
    pub fn estimate_rmse(&self, j: usize, from_k: usize) -> Option<[f64; 6]> {
        let est = &self.estimates[j];
        if est.len() <= from_k {
            return None;
        }
        let n = (est.len() - from_k) as f64;
        Some(std::array::from_fn(|i| {
            (est[from_k..]
                .iter()
                .zip(&self.x_true[from_k..])
                .map(|(e, x)| (e[i] - x[i]).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        }))
    }
}

/// Records one run of the configured scenario, thresholds from the run's own baseline
/// (the paper's protocol), exactly as [`crate::run_scenario`] scores it.
pub fn trace_scenario(
    setup: &Setup,
    fault: Option<(Fault, f64)>,
    seed: u64,
    options: TraceOptions,
) -> ScenarioTrace {
    let n = setup.config.scenario.n_samples(setup.t_s());
    let mut time_s = Vec::with_capacity(n);
    let mut x_true = Vec::with_capacity(n);
    let mut y = Vec::with_capacity(n);
    let mut estimates: [Vec<[f64; 6]>; 4] = std::array::from_fn(|_| Vec::new());
    let mut r: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut m: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut plain_m = Vec::new();
    let result = drive(
        setup,
        fault,
        seed,
        options.plain,
        ThresholdPolicy::RunBaseline,
        options.estimates,
        |s| {
            time_s.push(s.meas.t_s);
            x_true.push(to_array(s.x_true));
            y.push(to_array(&s.meas.y));
            if let Some(e) = s.estimates {
                for j in 0..4 {
                    estimates[j].push(to_array(&e[j]));
                }
            }
            for j in 0..4 {
                r[j].push(s.bank.r[j]);
                m[j].push(s.detector.m[j]);
            }
            if let Some(p) = s.plain_m {
                plain_m.push(p);
            }
        },
    );
    ScenarioTrace {
        seed,
        fault,
        sample_period_s: setup.plant.p.t_s,
        k_inj: setup.config.scenario.k_inj(setup.t_s()),
        heat_step_k: setup.config.scenario.heat_step_k(setup.t_s()),
        time_s,
        x_true,
        y,
        sigma_y: setup.plant.p.sigma_y,
        estimates,
        r,
        m,
        plain_m,
        result,
    }
}

fn to_array(v: &Vector6) -> [f64; 6] {
    std::array::from_fn(|i| v[i])
}
