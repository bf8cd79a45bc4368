//! The running observer bank: one step per sample, no allocation (except the re-design
//! every block with `Schedule::Measured`).

use crate::design::{BankDesign, ObserverForm, RowVector6, Schedule, UioDesign};
use crate::lead::LeadCompensator;
use crate::transient::RateFeatures;
use tms_plant::{Discretisation, Linearisation, Matrix6, TmsPlant, Vector2, Vector4, Vector6};

/// Residuals of the four observers for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BankOutput {
    /// Projected residual r_j = W_j (y - C xhat_j).
    pub r: [f64; 4],
}

/// How the bank computes its residuals.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Evaluation {
    /// The general matrix form of MODEL.md 5 (any C, any gains).
    Matrix,
    /// The parity identity r_k = lambda_j r_{k-1} + W (y_k - g(y_{k-1}, u_{k-1})): valid for
    /// C = I, F_j = lambda_j I (one pole per observer) and a one-dimensional residual space (T = W^T W); one model
    /// evaluation per sample serves all four observers.
    Parity,
}

/// g(y, u, d0, 0) from the measurement and command it was predicted from
/// ([`ObserverBank::nominal_prediction`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalPrediction {
    pub from: (Vector6, Vector2),
    pub next: Vector6,
}

/// The one-step prediction of the state from the measurements, shared by both paths:
/// g(y, u, d0, 0) for the output-injection form, its linearisation for the linear form.
#[derive(Debug, Clone)]
struct Predictor {
    plant: TmsPlant,
    form: ObserverForm,
    x0: Vector6,
    u0: Vector2,
    d0: Vector2,
    a: Matrix6,
    b: tms_plant::Matrix6x2,
    disc: Discretisation,
}

impl Predictor {
    fn new(plant: &TmsPlant, d: &BankDesign) -> Self {
        Self {
            plant: plant.clone(),
            disc: d.lin.discretisation,
            form: d.form,
            x0: d.lin.x0,
            u0: d.lin.u0,
            d0: d.lin.d0,
            a: d.lin.a,
            b: d.lin.b,
        }
    }

    /// x0 + A dy + B du + phi(y, u).
    #[inline]
    fn predict(&self, y: &Vector6, u: &Vector2) -> Vector6 {
        match self.form {
            ObserverForm::OutputInjection => {
                self.plant
                    .step_by(self.disc, y, u, &self.d0, &Vector4::zeros())
            }
            ObserverForm::Linear => self.x0 + self.a * (y - self.x0) + self.b * (u - self.u0),
        }
    }

    /// phi(y, u): what the linearisation misses (zero for the linear form).
    #[inline]
    fn phi(&self, y: &Vector6, u: &Vector2) -> Vector6 {
        match self.form {
            ObserverForm::OutputInjection => {
                self.plant
                    .step_by(self.disc, y, u, &self.d0, &Vector4::zeros())
                    - self.x0
                    - self.a * (y - self.x0)
                    - self.b * (u - self.u0)
            }
            ObserverForm::Linear => Vector6::zeros(),
        }
    }
}

/// `Schedule::Measured` keeps the directions where either HEX temperature difference of
/// the block's mean measured state is below this [K] (a temperature cross is near).
pub const HEX_CROSS_MARGIN_K: f64 = 1.0;

/// Four unknown-input observers run side by side on one measurement stream.
#[derive(Debug, Clone)]
pub struct ObserverBank {
    design: BankDesign,
    predictor: Predictor,
    evaluation: Evaluation,
    /// Matrix path: observer states z_j (z_0 = 0, the observer starts at x0).
    z: [Vector6; 4],
    /// Parity path: previous residuals and the prediction of the current sample.
    r: [f64; 4],
    prediction: Vector6,
    started: bool,
    /// Reset since the last sample: the parity path's first one-step error is 0 (it
    /// starts from that measurement) instead of W (y - x0).
    restarted: bool,
    /// Observers this bank runs (a UIO worker runs one); the others output 0.
    members: [bool; 4],
    /// The residual directions in use: the design's, or re-designed on the measured
    /// operating point (`Schedule::Measured`, parity path).
    w: [RowVector6; 4],
    /// Sums of y and u over the current schedule block, and its length.
    block: (Vector6, Vector2, usize),
    /// The last measurement and command stepped (the start of a bridged gap's
    /// prediction).
    last: Option<(Vector6, Vector2)>,
    /// The rates the transient model reads, when the design has one.
    rates: Option<RateFeatures>,
    /// Matrix path: the transient correction filtered by each pole, as the parity path's
    /// r carries it.
    correction: [f64; 4],
    /// The sensor-lag compensation every measurement passes first, when the design has
    /// one.
    lead: Option<LeadCompensator>,
}

impl ObserverBank {
    /// One observer of the design alone (observer `j` = 0..3), as a UIO worker runs it.
    /// Its residual is bit-identical to that observer's in the full bank.
    pub fn single(plant: &TmsPlant, design: BankDesign, j: usize) -> Self {
        let mut bank = Self::new(plant, design);
        bank.members = std::array::from_fn(|i| i == j);
        bank
    }

    /// The bank with the fastest evaluation the design allows.
    pub fn new(plant: &TmsPlant, design: BankDesign) -> Self {
        let evaluation = if Self::parity_applies(&design) {
            Evaluation::Parity
        } else {
            Evaluation::Matrix
        };
        Self::with_evaluation(plant, design, evaluation)
    }

    /// Forces an evaluation path (the matrix form always applies; parity is used only
    /// where it is exact, otherwise the matrix form is kept).
    pub fn with_evaluation(plant: &TmsPlant, design: BankDesign, evaluation: Evaluation) -> Self {
        let evaluation = if evaluation == Evaluation::Parity && !Self::parity_applies(&design) {
            Evaluation::Matrix
        } else {
            evaluation
        };
        let predictor = Predictor::new(plant, &design);
        Self {
            predictor,
            evaluation,
            z: [Vector6::zeros(); 4],
            r: [0.0; 4],
            prediction: design.lin.x0,
            started: false,
            restarted: false,
            members: [true; 4],
            w: std::array::from_fn(|j| design.observers[j].w),
            block: (Vector6::zeros(), Vector2::zeros(), 0),
            last: None,
            rates: design
                .transient
                .as_ref()
                .map(|t| RateFeatures::new(&t.scales_s, plant.p.t_s)),
            correction: [0.0; 4],
            lead: design
                .sensor_lag
                .as_ref()
                .map(|l| LeadCompensator::new(l, plant.p.t_s)),
            design,
        }
    }

    /// The residual directions W_j in use now (the design's unless scheduled).
    pub fn directions(&self) -> [RowVector6; 4] {
        self.w
    }

    /// `Schedule::Measured`: the directions W_j re-designed at the block's mean measured
    /// state and command (d0 kept: the disturbances are what W is blind to). A point
    /// where an observer cannot be designed (e.g. a stopped pump hides the leak) keeps
    /// that observer's previous W.
    fn reschedule(&mut self) {
        let (sy, su, n) = self.block;
        self.block = (Vector6::zeros(), Vector2::zeros(), 0);
        let n = n as f64;
        let (y, u) = (sy / n, su / n);
        let d = &self.design;
        let p = &self.predictor;
        // Near a temperature cross in the HEX the LMTD's slope is singular (and floored
        // past it): a design there is degenerate, and observer 4's direction jumped from
        // T_h_out to T_c_out at one (a 200 Hz rig flight at low pump and fan speed, a
        // false alarm of 38x its threshold). Every observer keeps its direction there.
        if p.plant
            .hex_differences(&y, p.d0[1])
            .iter()
            .any(|dt| *dt < HEX_CROSS_MARGIN_K)
        {
            return;
        }
        let j = p
            .plant
            .jacobians_by(p.disc, &y, &u, &p.d0, &Vector4::zeros());
        let lin = Linearisation {
            x0: y,
            u0: u,
            d0: p.d0,
            a: j.a,
            b: j.b,
            e_d: j.e_d,
            e_f: j.e_f,
            discretisation: p.disc,
        };
        for (i, o) in d.observers.iter().enumerate() {
            if !self.members[i] {
                continue;
            }
            if let Ok(u) = UioDesign::new(&lin, &d.c, o.fault, o.lambda, d.rank_rel_tol) {
                if u.w.iter().all(|v| v.is_finite()) {
                    self.w[i] = u.w;
                }
            }
        }
    }

    /// t_s times the transient model's value for observer `j` at the rates up to the
    /// previous sample (0 without a model, or at the first sample).
    #[inline]
    fn transient_correction(&self, j: usize) -> f64 {
        match (&self.rates, &self.design.transient) {
            (Some(rates), Some(t)) if self.started => {
                self.predictor.plant.p.t_s * rates.dot(&t.coefficients[j])
            }
            _ => 0.0,
        }
    }

    /// Whether a bank of this design restarts with no start transient: the parity path
    /// (it restarts from its first measurement), not the matrix form's observers, which
    /// start at x0 and settle. What the detector's restart settle time
    /// (`DetectionConfig::restart_settle_samples`, set by `Setup`) rests on.
    pub fn restarts_settled(d: &BankDesign) -> bool {
        Self::parity_applies(d)
    }

    fn parity_applies(d: &BankDesign) -> bool {
        let id = Matrix6::identity();
        d.c == id
            && d.observers.iter().all(|o| {
                let wtw = o.w.transpose() * o.w;
                (o.f - id * o.lambda).abs().max() < 1e-12 && (o.t - wtw).abs().max() < 1e-9
            })
    }

    /// The rates the transient model reads (when the design has one): what the next
    /// step's correction is computed from.
    pub fn rates(&self) -> Option<&RateFeatures> {
        self.rates.as_ref()
    }

    pub fn design(&self) -> &BankDesign {
        &self.design
    }

    pub fn evaluation(&self) -> Evaluation {
        self.evaluation
    }

    /// The nominal one-step prediction g(y, u, d0, 0) of the next sample from the last
    /// (y, u) stepped, which the magnitude estimator needs too: given to it, the model
    /// runs once per sample instead of once per estimator. None where the bank predicts
    /// something else (the linear form, a sensor-lag compensation, the matrix path) or
    /// nothing yet.
    pub fn nominal_prediction(&self) -> Option<NominalPrediction> {
        let plain = self.evaluation == Evaluation::Parity
            && self.lead.is_none()
            && self.predictor.form == ObserverForm::OutputInjection;
        match self.last {
            Some((y, u)) if plain && self.started => Some(NominalPrediction {
                from: (y, u),
                next: self.prediction,
            }),
            _ => None,
        }
    }

    /// Back to the start state: every observer at x0, as after construction, but for
    /// two things. The parity path's first one-step error after a restart is 0 (it
    /// starts from that measurement, not from W (y - x0): no start transient, so the
    /// detector re-arms a window after a restart instead of two). And the residual
    /// directions of a measured schedule: those belong to the operating
    /// point, not to the observers' state, and the last ones designed on the measured
    /// point are kept (the next block re-designs them). Put back to the take-off
    /// point's, they stayed there through a stretch near a temperature cross in the HEX,
    /// where no direction is re-designed: observer 4's one-step errors 20 times their
    /// noise for seconds after a restarting gap on a 500 Hz rig at low flow, and
    /// commissioning at 50 Hz, where a burst of three lost samples already restarts,
    /// found no detector that held.
    pub fn reset(&mut self) {
        self.restart_observers();
        if let Some(r) = self.rates.as_mut() {
            r.reset();
        }
    }

    /// [`ObserverBank::reset`] but for the transient model's rates, which go on.
    fn restart_observers(&mut self) {
        self.z = [Vector6::zeros(); 4];
        self.r = [0.0; 4];
        self.prediction = self.design.lin.x0;
        self.started = false;
        self.restarted = true;
        self.block = (Vector6::zeros(), Vector2::zeros(), 0);
        self.last = None;
        self.correction = [0.0; 4];
        if let Some(l) = self.lead.as_mut() {
            l.reset();
        }
    }

    /// Across `missing` samples that never came, before `y_next` is stepped: bridged
    /// ([`ObserverBank::bridge`]) up to `max_gap` samples, restarted at x0
    /// ([`ObserverBank::reset`]) beyond. True when bridged. The one rule of the live
    /// workers, `diagnose`, the campaigns and the calibration.
    pub fn across_gap(&mut self, missing: u64, y_next: &Vector6, max_gap: usize) -> bool {
        let bridged = missing <= max_gap as u64;
        if bridged {
            self.bridge(missing, y_next);
        } else {
            // The transient model's rates go on through a gap they can bridge (each lost
            // sample interpolated, the command held): only the observers restart, and
            // the detector waits out their settle alone
            // (`DetectionConfig::rates_bridged_samples`, the same bound).
            let t_s = self.predictor.plant.p.t_s;
            match (self.rates.as_mut(), self.design.transient.as_ref()) {
                (Some(rates), Some(t)) if missing <= t.bridged_samples(t_s) as u64 => {
                    rates.bridge(missing, y_next);
                    self.restart_observers();
                }
                _ => self.reset(),
            }
        }
        bridged
    }

    /// Bridges `missing` samples that never came, before the sample `y_next` that
    /// ends the gap is stepped: each lost measurement is interpolated (linearly in time)
    /// between the last one and `y_next`, and the observers step through them with the
    /// last command held, so their windows, poles and one-step errors go on. Not the
    /// model's open-loop prediction: a multi-step map W g^(n+1) is not blind to the other
    /// faults (a large fault leaked into every observer at each gap), and leaving the lost
    /// errors out breaks a whitened residual (an error that decays as lambda^t, a large
    /// CUSUM step when lambda is near 1). The interpolation keeps the decoupling to second
    /// order in t_s and the noise of the one-step errors as it was. Before any sample
    /// there is nothing to bridge from.
    pub fn bridge(&mut self, missing: u64, y_next: &Vector6) {
        let Some((y0, u)) = self.last else {
            return;
        };
        for a in crate::transient::gap_fractions(missing) {
            let y = y0 + (y_next - y0) * a;
            self.step(&y, &u);
        }
    }

    /// The state estimates xhat_{j,k} the observers hold for the measurement y_k, before
    /// [`step`](Self::step) consumes it (offline analysis and figures; not on the hot
    /// path). Observers outside this bank's members give x0.
    ///
    /// Matrix path: xhat = x0 + z + H (y - C x0). Parity path (C = I, T = W^T W): the
    /// innovation lies along W^T, so xhat = y - r W^T with r the residual `step` returns.
    pub fn estimates(&self, y: &Vector6) -> [Vector6; 4] {
        let y = &self.lead.as_ref().map_or(*y, |l| l.peek(y));
        let d = &self.design;
        let mut out = [d.lin.x0; 4];
        for (j, o) in d.observers.iter().enumerate() {
            if !self.members[j] {
                continue;
            }
            out[j] = match self.evaluation {
                Evaluation::Matrix => d.lin.x0 + self.z[j] + o.h * (y - d.c * d.lin.x0),
                Evaluation::Parity => {
                    let lambda = if self.started { d.lambda } else { 0.0 };
                    let w = &self.w[j];
                    let r = lambda * self.r[j] + w.dot(&(y - self.prediction).transpose());
                    y - w.transpose() * r
                }
            };
        }
        out
    }

    /// Consumes the measurement y_k and command u_k, returns the residuals r_{j,k}. With
    /// a sensor-lag compensation the observers see the compensated measurement.
    #[inline]
    pub fn step(&mut self, y: &Vector6, u: &Vector2) -> BankOutput {
        self.last = Some((*y, *u));
        let y = &match self.lead.as_mut() {
            Some(l) => l.step(y),
            None => *y,
        };
        match self.evaluation {
            Evaluation::Parity => self.step_parity(y, u),
            Evaluation::Matrix => self.step_matrix(y, u),
        }
    }

    #[inline]
    fn step_parity(&mut self, y: &Vector6, u: &Vector2) -> BankOutput {
        // q_0 = W (y_0 - x0); q_k = W (y_k - g(y_{k-1}, u_{k-1})). After a restart the
        // first measurement is the start (q = 0): no start transient to wait out.
        let e = if self.restarted {
            Vector6::zeros()
        } else {
            y - self.prediction
        };
        self.restarted = false;
        let started = self.started;
        let mut out = BankOutput::default();
        for (j, o) in self.design.observers.iter().enumerate() {
            if !self.members[j] {
                continue;
            }
            let lambda = if started { o.lambda } else { 0.0 };
            let q = self.w[j].dot(&e.transpose()) - self.transient_correction(j);
            let r = lambda * self.r[j] + q;
            self.r[j] = r;
            out.r[j] = r;
        }
        if let Some(rates) = self.rates.as_mut() {
            rates.update(y, u);
        }
        self.prediction = self.predictor.predict(y, u);
        self.started = true;
        if self.design.schedule == Schedule::Measured {
            self.block.0 += y;
            self.block.1 += u;
            self.block.2 += 1;
            if self.block.2 >= self.design.schedule_every {
                self.reschedule();
            }
        }
        out
    }

    #[inline]
    fn step_matrix(&mut self, y: &Vector6, u: &Vector2) -> BankOutput {
        let d = &self.design;
        let c = &d.c;
        let dy = y - c * d.lin.x0;
        let du = u - d.lin.u0;
        let phi = self.predictor.phi(y, u);
        let mut out = BankOutput::default();
        for (j, o) in d.observers.iter().enumerate() {
            if !self.members[j] {
                continue;
            }
            let z = &mut self.z[j];
            let dxhat = *z + o.h * dy;
            let innovation = y - c * (d.lin.x0 + dxhat);
            let lambda = if self.started { o.lambda } else { 0.0 };
            let corr = match (&self.rates, &d.transient) {
                (Some(rates), Some(t)) => {
                    lambda * self.correction[j]
                        + self.predictor.plant.p.t_s * rates.dot(&t.coefficients[j])
                }
                _ => 0.0,
            };
            self.correction[j] = corr;
            out.r[j] = o.w.dot(&innovation.transpose()) - corr;
            *z = o.f * *z + o.tb * du + o.k * dy + o.t * phi;
        }
        if let Some(rates) = self.rates.as_mut() {
            rates.update(y, u);
        }
        self.started = true;
        out
    }
}

/// The unstructured baseline (MODEL.md 5, Fig 6): one observer with F = lambda I and
/// K = A - lambda I, no decoupling, scored by its innovation 1-norm. It detects, but a
/// single residual cannot say which fault.
#[derive(Debug, Clone)]
pub struct PlainObserver {
    predictor: Predictor,
    lambda: f64,
    /// Innovation y_k - xhat_k; obeys e_{k+1} = lambda e_k + (y_{k+1} - prediction(y_k, u_k)).
    z: Vector6,
}

impl PlainObserver {
    pub fn new(plant: &TmsPlant, design: &BankDesign) -> Self {
        Self {
            predictor: Predictor::new(plant, design),
            lambda: design.lambda,
            z: Vector6::zeros(),
        }
    }

    pub fn reset(&mut self) {
        self.z = Vector6::zeros();
    }

    /// ||y_k - xhat_k||_1. xhat = x0 + z with z_{k+1} = lambda z + B du + (A - lambda I) dy + phi.
    #[inline]
    pub fn step(&mut self, y: &Vector6, u: &Vector2) -> f64 {
        let p = &self.predictor;
        let innovation = y - (p.x0 + self.z);
        let dy = y - p.x0;
        // B du + A dy + phi = prediction - x0.
        self.z = self.z * self.lambda + (p.predict(y, u) - p.x0) - dy * self.lambda;
        innovation.abs().sum()
    }
}
