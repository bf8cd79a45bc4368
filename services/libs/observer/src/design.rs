//! Design of one unknown-input observer per fault (MODEL.md 5).

use nalgebra::{Complex, RowSVector, SMatrix};
use serde::{Deserialize, Serialize};
use tms_plant::{Discretisation, Fault, Integrator, Linearisation, Matrix6, Matrix6x2, Vector6};

pub type RowVector6 = RowSVector<f64, 6>;
type Matrix6x5 = SMatrix<f64, 6, 5>;

/// Which nonlinear term the observer adds to its linear prediction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ObserverForm {
    /// phi(y, u) = g(y, u, d0, 0) - x0 - A dy - B du: the decoupling is exact away from x0.
    #[default]
    OutputInjection,
    /// The paper's linear UIO, phi = 0: linearisation error leaks across observers.
    Linear,
}

impl ObserverForm {
    pub fn name(self) -> &'static str {
        match self {
            ObserverForm::OutputInjection => "output-injection",
            ObserverForm::Linear => "linear",
        }
    }
}

/// Observer design settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObserverConfig {
    pub form: ObserverForm,
    /// Time constant of the error dynamics: F = lambda I, lambda = exp(-t_s / tau_obs).
    pub tau_obs_s: f64,
    /// Per-observer poles lambda_j in [0, 1), F_j = lambda_j I (MODEL.md 5 allows any
    /// stable F_j); overrides `tau_obs_s` for the bank (the plain observer keeps
    /// `tau_obs_s`). The whitening poles (the MA(1) root of each healthy one-step parity
    /// residual q_j, which makes r_j white) are fitted on healthy data by
    /// `launcher calibrate --whiten`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lambda: Option<[f64; 4]>,
    /// Relative singular-value tolerance of the rank tests and pseudoinverses
    /// (applied after normalising the columns of E_rem).
    pub rank_rel_tol: f64,
    /// Output matrix C as rows (default: identity, all six states measured).
    /// The output-injection form needs C = I, since it evaluates the model on y.
    pub c: Option<[[f64; 6]; 6]>,
    /// The discrete map g the observers are designed on and predict with: "euler" (the
    /// reference g of MODEL.md 4) or "rk4" (closer to a continuous plant: with the
    /// simulator's RK4 plant an Euler design lets the pump fault into observer 1).
    pub integrator: Integrator,
    /// The longest RK4 sub-step [s] (only with `integrator = "rk4"`): each sample takes
    /// ceil(t_s / rk4_step_s) sub-steps, so the map stays as exact at any feed rate.
    pub rk4_step_s: f64,
    /// Where the residual directions W_j come from: "fixed" (designed once at x0, the
    /// paper) or "measured" (re-designed every `schedule_every_s` at the mean
    /// measured state and command of the last block, so the disturbances stay decoupled
    /// where the flight envelope moves the operating point).
    pub schedule: Schedule,
    /// Time between re-designs with `schedule = "measured"` [s].
    pub schedule_every_s: f64,
    /// What the model still gets wrong in transients, fitted on healthy data by
    /// `launcher commission` and subtracted from each one-step error
    /// ([`crate::transient`]); none: nothing is subtracted.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub transient: Option<crate::TransientModel>,
    /// Per observer, the half-width that the model's error adds to a fault-size band
    /// (combined with the noise's in quadrature): measured by `launcher commission` as
    /// what the estimates read on healthy held-out data. None: the band is noise only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub size_uncertainty: Option<[f64; 4]>,
    /// The sensors' first-order lags, fitted on healthy data by `launcher commission`,
    /// and the lead filter that compensates them before the observers
    /// ([`crate::lead`]); none: the measurements go in as they come.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sensor_lag: Option<crate::SensorLag>,
}

/// Where the residual directions W_j are designed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Once, at the operating point x0 (MODEL.md 5).
    #[default]
    Fixed,
    /// At the measured operating point, block by block.
    Measured,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            form: ObserverForm::OutputInjection,
            tau_obs_s: 0.05,
            lambda: None,
            rank_rel_tol: 1e-8,
            c: None,
            integrator: Integrator::Rk4,
            rk4_step_s: 0.002,
            schedule: Schedule::Fixed,
            schedule_every_s: 0.05,
            transient: None,
            size_uncertainty: None,
            sensor_lag: None,
        }
    }
}

impl ObserverConfig {
    /// MODEL.md 5 as the paper has it: designed on the Euler map g of MODEL.md 4 (the
    /// reference vectors; right for the reference simulation, whose plant is g itself).
    /// The default designs on RK4 instead, the near-exact map of a continuous plant.
    pub fn paper() -> Self {
        Self {
            integrator: Integrator::Euler,
            ..Self::default()
        }
    }

    /// The discrete map of `integrator` at sample time `t_s`; an RK4 map needs 1..=64
    /// sub-steps a sample (checked here, before anything integrates with them: a
    /// config with a tiny `rk4_step_s` or a huge `t_s` would otherwise run for hours).
    pub fn discretisation(&self, t_s: f64) -> Result<Discretisation, ObserverError> {
        match self.integrator {
            Integrator::Euler => Ok(Discretisation::EULER),
            Integrator::Rk4 => {
                let n = self.rk4_substeps(t_s);
                if !(self.rk4_step_s.is_finite()
                    && self.rk4_step_s > 0.0
                    && t_s.is_finite()
                    && (1..=64).contains(&n))
                {
                    return Err(ObserverError::Config(format!(
                        "rk4_step_s = {} must be > 0 and give 1..=64 sub-steps per sample of {t_s} s",
                        self.rk4_step_s
                    )));
                }
                Ok(Discretisation::rk4(n))
            }
        }
    }

    /// RK4 sub-steps per sample at `t_s`.
    pub fn rk4_substeps(&self, t_s: f64) -> usize {
        ((t_s / self.rk4_step_s - 1e-9).ceil() as usize).max(1)
    }

    /// Samples per re-design at `t_s`.
    pub fn schedule_every_samples(&self, t_s: f64) -> usize {
        tms_plant::samples_in(self.schedule_every_s, t_s)
    }

    pub fn c_matrix(&self) -> Matrix6 {
        match &self.c {
            None => Matrix6::identity(),
            Some(rows) => Matrix6::from_fn(|i, j| rows[i][j]),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ObserverError {
    #[error(
        "observer {fault} ({name}): decoupling condition fails, rank(C E_rem) = {rank_c_e} but rank(E_rem) = {rank_e}; \
         the disturbances and the other faults cannot be decoupled with these outputs"
    )]
    DecouplingCondition {
        fault: usize,
        name: &'static str,
        rank_c_e: usize,
        rank_e: usize,
    },
    #[error(
        "observer {fault} ({name}): C E_rem has full row rank, so no residual direction W is blind to the other faults"
    )]
    NoResidualDirection { fault: usize, name: &'static str },
    #[error(
        "observer {fault} ({name}): the fault is not detectable, W C E_f(:, {fault}) = {sensitivity:e} \
         (its direction lies in the span of the decoupled disturbances and faults)"
    )]
    NotDetectable {
        fault: usize,
        name: &'static str,
        sensitivity: f64,
    },
    #[error("observer {fault} ({name}): F is not stable (spectral radius {radius})")]
    Unstable {
        fault: usize,
        name: &'static str,
        radius: f64,
    },
    #[error("observer config: {0}")]
    Config(String),
}

/// One designed UIO and the checks a TMS engineer reviews before trusting it.
#[derive(Debug, Clone, PartialEq)]
pub struct UioDesign {
    pub fault: Fault,
    /// Disturbance and non-target fault directions the observer is blind to, [E_d, E_f(:, != j)].
    pub e_rem: Matrix6x5,
    pub rank_e_rem: usize,
    pub rank_c_e_rem: usize,
    pub h: Matrix6,
    pub t: Matrix6,
    pub f: Matrix6,
    pub k: Matrix6,
    /// T B, the input gain of the observer state.
    pub tb: Matrix6x2,
    pub lambda: f64,
    /// Unit-norm residual direction, W C E_rem = 0, W C E_f(:, j) > 0.
    pub w: RowVector6,
    pub target_sensitivity: f64,
    /// W C E_f(:, i) for i = 1..4.
    pub cross_sensitivity: [f64; 4],
    /// max |W C E_rem(:, i)| / |E_rem(:, i)| over the decoupled columns: 0 up to rounding.
    pub decoupling_residual: f64,
    pub decoupling_ok: bool,
    pub f_eigenvalues: Vec<Complex<f64>>,
}

/// Columns scaled to unit norm (zero columns kept as zero). E_d is O(1e-9) per watt while
/// E_f is O(1): without this a rank test would call the disturbance columns zero.
fn normalise_columns<const C: usize>(m: &SMatrix<f64, 6, C>) -> SMatrix<f64, 6, C> {
    let mut n = *m;
    for mut col in n.column_iter_mut() {
        let norm = col.norm();
        if norm > 0.0 {
            col /= norm;
        }
    }
    n
}

/// Rank and Moore-Penrose pseudoinverse of a 6x5 matrix with a relative tolerance.
fn rank_and_pinv(m: &Matrix6x5, rel_tol: f64) -> (usize, SMatrix<f64, 5, 6>) {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        unreachable!("SVD computed with u and v_t requested");
    };
    let smax = svd.singular_values.max();
    let mut pinv = SMatrix::<f64, 5, 6>::zeros();
    let mut rank = 0;
    for (i, &s) in svd.singular_values.iter().enumerate() {
        if smax > 0.0 && s > rel_tol * smax {
            rank += 1;
            pinv += v_t.row(i).transpose() * u.column(i).transpose() / s;
        }
    }
    (rank, pinv)
}

/// Orthonormal basis of the left nullspace of a 6x5 matrix, as rows.
fn left_nullspace(m: &Matrix6x5, rel_tol: f64) -> Vec<RowVector6> {
    // Pad to 6x6 so the SVD returns the full U.
    let mut sq = Matrix6::zeros();
    sq.fixed_view_mut::<6, 5>(0, 0).copy_from(m);
    let svd = sq.svd(true, false);
    let Some(u) = svd.u else {
        unreachable!("SVD computed with u requested");
    };
    let smax = svd.singular_values.max();
    svd.singular_values
        .iter()
        .enumerate()
        .filter(|(_, &s)| !(smax > 0.0 && s > rel_tol * smax))
        .map(|(i, _)| u.column(i).transpose())
        .collect()
}

impl UioDesign {
    /// Designs the observer blind to everything but fault `fault` (MODEL.md 5).
    pub fn new(
        lin: &Linearisation,
        c: &Matrix6,
        fault: Fault,
        lambda: f64,
        rel_tol: f64,
    ) -> Result<Self, ObserverError> {
        let j = fault as usize;
        let number = fault.number();
        let name = fault.name();
        let mut e_rem = Matrix6x5::zeros();
        e_rem.fixed_view_mut::<6, 2>(0, 0).copy_from(&lin.e_d);
        for (col, i) in (2..).zip((0..4).filter(|&i| i != j)) {
            e_rem.set_column(col, &lin.e_f.column(i));
        }
        let e_n = normalise_columns(&e_rem);
        let ce_n = c * e_n;
        let (rank_e, _) = rank_and_pinv(&e_n, rel_tol);
        let (rank_ce, ce_pinv) = rank_and_pinv(&ce_n, rel_tol);
        if rank_ce != rank_e {
            return Err(ObserverError::DecouplingCondition {
                fault: number,
                name,
                rank_c_e: rank_ce,
                rank_e,
            });
        }
        // H = E_rem (C E_rem)^+, computed on normalised columns: E_rem = E_n D with D diagonal
        // and C E_n of full column rank gives E_n D (C E_n D)^+ = E_n (C E_n)^+.
        let h = e_n * ce_pinv;
        let t = Matrix6::identity() - h * c;
        let a1 = t * lin.a;
        // F = lambda I: K1 C = A1 - lambda I, solved with C^+ (exact for invertible C).
        let c_pinv = c
            .svd(true, true)
            .pseudo_inverse(1e-12)
            .map_err(|e| ObserverError::Config(format!("C has no pseudoinverse: {e}")))?;
        let k1 = (a1 - Matrix6::identity() * lambda) * c_pinv;
        let f = a1 - k1 * c;
        let k = k1 + f * h;
        let tb = t * lin.b;

        let null = left_nullspace(&ce_n, rel_tol);
        if null.is_empty() {
            return Err(ObserverError::NoResidualDirection {
                fault: number,
                name,
            });
        }
        // W: the unit row in the left nullspace with the largest |W C E_f(:, j)|, i.e. the
        // normalised projection of C E_f(:, j) on that nullspace (for a one-dimensional
        // nullspace, its basis row).
        let target_dir: Vector6 = c * lin.e_f.column(j);
        let mut w = RowVector6::zeros();
        for n in &null {
            w += *n * (n * target_dir)[0];
        }
        let wn = w.norm();
        let scale = target_dir.norm().max(f64::MIN_POSITIVE);
        if wn <= rel_tol {
            return Err(ObserverError::NotDetectable {
                fault: number,
                name,
                sensitivity: (null[0] * target_dir)[0],
            });
        }
        let mut w = w / wn;
        let mut target = (w * target_dir)[0];
        if target < 0.0 {
            w = -w;
            target = -target;
        }
        if target <= rel_tol * scale {
            return Err(ObserverError::NotDetectable {
                fault: number,
                name,
                sensitivity: target,
            });
        }
        let mut cross = [0.0; 4];
        for (i, c_i) in cross.iter_mut().enumerate() {
            *c_i = (w * c * lin.e_f.column(i))[0];
        }
        let decoupling_residual = (w * ce_n).abs().max();
        let f_eigenvalues: Vec<Complex<f64>> = f.complex_eigenvalues().iter().copied().collect();
        let radius = f_eigenvalues.iter().map(|e| e.norm()).fold(0.0, f64::max);
        if radius.is_nan() || radius >= 1.0 {
            return Err(ObserverError::Unstable {
                fault: number,
                name,
                radius,
            });
        }
        Ok(Self {
            fault,
            e_rem,
            rank_e_rem: rank_e,
            rank_c_e_rem: rank_ce,
            h,
            t,
            f,
            k,
            tb,
            lambda,
            w,
            target_sensitivity: target,
            cross_sensitivity: cross,
            decoupling_residual,
            decoupling_ok: decoupling_residual < 1e-9,
            f_eigenvalues,
        })
    }
}

/// The four observers of the bank, in fault order.
#[derive(Debug, Clone, PartialEq)]
pub struct BankDesign {
    pub lin: Linearisation,
    pub c: Matrix6,
    pub form: ObserverForm,
    /// exp(-t_s / tau_obs_s): the pole of the plain observer, and of every UIO unless
    /// `ObserverConfig::lambda` sets them one by one (see `UioDesign::lambda`).
    pub lambda: f64,
    pub observers: [UioDesign; 4],
    pub schedule: Schedule,
    pub schedule_every: usize,
    pub rank_rel_tol: f64,
    /// The transient model subtracted from the one-step errors (`[observer.transient]`).
    pub transient: Option<crate::TransientModel>,
    /// What the model's error adds to each fault-size band (`[observer] size_uncertainty`).
    pub size_uncertainty: Option<[f64; 4]>,
    /// The sensor-lag compensation applied to every measurement (`[observer.sensor_lag]`).
    pub sensor_lag: Option<crate::SensorLag>,
}

impl BankDesign {
    /// The pole lambda_j of each observer, F_j = lambda_j I.
    pub fn lambdas(&self) -> [f64; 4] {
        std::array::from_fn(|j| self.observers[j].lambda)
    }
}

impl BankDesign {
    pub fn new(lin: &Linearisation, t_s: f64, cfg: &ObserverConfig) -> Result<Self, ObserverError> {
        if !(cfg.tau_obs_s.is_finite() && cfg.tau_obs_s > 0.0) {
            return Err(ObserverError::Config(format!(
                "tau_obs_s = {} must be finite and > 0",
                cfg.tau_obs_s
            )));
        }
        if !(cfg.rank_rel_tol > 0.0 && cfg.rank_rel_tol < 1e-2) {
            return Err(ObserverError::Config(format!(
                "rank_rel_tol = {} must be in (0, 1e-2)",
                cfg.rank_rel_tol
            )));
        }
        let c = cfg.c_matrix();
        if !c.iter().all(|v| v.is_finite()) {
            return Err(ObserverError::Config("C has a non-finite entry".into()));
        }
        if cfg.form == ObserverForm::OutputInjection && c != Matrix6::identity() {
            return Err(ObserverError::Config(
                "the output-injection form evaluates the model on the measurements and needs C = I; use form = \"linear\" with another C".into(),
            ));
        }
        let lambda = (-t_s / cfg.tau_obs_s).exp();
        if let Some(l) = &cfg.lambda {
            if let Some((j, v)) = l
                .iter()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && (0.0..1.0).contains(*v)))
            {
                return Err(ObserverError::Config(format!(
                    "lambda[{j}] = {v} must be in [0, 1) (a stable pole F = lambda I)"
                )));
            }
        }
        let disc = cfg.discretisation(t_s)?;
        if lin.discretisation != disc {
            return Err(ObserverError::Config(format!(
                "the linearisation is of the {} map but the observer config asks for {}",
                lin.discretisation.name(),
                disc.name()
            )));
        }
        if cfg.schedule == Schedule::Measured {
            if !(cfg.schedule_every_s.is_finite()
                && cfg.schedule_every_s > 0.0
                && cfg.schedule_every_samples(t_s) <= 100_000)
            {
                return Err(ObserverError::Config(format!(
                    "schedule_every_s = {} must be a duration > 0 of at most 100000 samples",
                    cfg.schedule_every_s
                )));
            }
            if cfg.form != ObserverForm::OutputInjection {
                return Err(ObserverError::Config(
                    "schedule = \"measured\" needs form = \"output-injection\" (it re-designs W on the measured state, C = I)".into(),
                ));
            }
        }
        if let Some(t) = &cfg.transient {
            t.validate()
                .map_err(|e| ObserverError::Config(format!("transient: {e}")))?;
        }
        if let Some(l) = &cfg.sensor_lag {
            l.validate()
                .map_err(|e| ObserverError::Config(format!("sensor_lag: {e}")))?;
        }
        if let Some((j, v)) = cfg
            .size_uncertainty
            .iter()
            .flatten()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
        {
            return Err(ObserverError::Config(format!(
                "size_uncertainty[{j}] = {v} must be finite and >= 0"
            )));
        }
        let lambdas = cfg.lambda.unwrap_or([lambda; 4]);
        let d = |f: Fault| UioDesign::new(lin, &c, f, lambdas[f as usize], cfg.rank_rel_tol);
        Ok(Self {
            lin: lin.clone(),
            c,
            form: cfg.form,
            lambda,
            observers: [
                d(Fault::PumpClog)?,
                d(Fault::PumpDegradation)?,
                d(Fault::FanDegradation)?,
                d(Fault::CoolantLeak)?,
            ],
            schedule: cfg.schedule,
            schedule_every: cfg.schedule_every_samples(t_s),
            rank_rel_tol: cfg.rank_rel_tol,
            transient: cfg.transient.clone(),
            size_uncertainty: cfg.size_uncertainty,
            // No channel lagging: nothing to compensate (the same bank as without).
            sensor_lag: cfg.sensor_lag.clone().filter(crate::SensorLag::any),
        })
    }
}
