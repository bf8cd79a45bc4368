//! Fault size from the residual: the input a fault-tolerant controller needs.
//!
//! With C = I the residual of observer j filters the one-step parity error
//! q_k = W_j (y_k - g(y_{k-1}, u_{k-1}, d0, 0)) (MODEL.md 5). Under fault j of size theta,
//! y_k = g(x_{k-1}, u_{k-1}, d, theta e_j) + noise, so the mean of q over a window is
//! phi(theta) = W_j (g(ybar, ubar, d0, theta e_j) - g(ybar, ubar, d0, 0)) at the window's
//! mean state, and theta is found by inverting phi. Evaluating the model at the measured
//! state, not only the steady-state gain at x0, matters: the leak's effect grows as the
//! temperatures move (a linear gain at x0 overestimates a 0.5 leak by 80 %) and the clog
//! is nonlinear in its size. The disturbance cancels: W_j E_d = 0 and d enters g linearly.
//!
//! The band is 3 standard deviations of the estimate under the sensor-noise model
//! (`plant.sigma_y`): q_k = W n_k - W A n_{k-1} + ... is MA(1) with a root near -1, so its
//! window sum telescopes to W n_N - W A n_0 + sum (W - W A) n_k, whose variance follows
//! from the design. (Estimating it from the window itself fails: gamma_0 + 2 gamma_1 is a
//! small difference of large, noisy terms.) Divided by the slope of phi at the estimate.

use tms_plant::{Fault, TmsPlant, Vector2, Vector4, Vector6};

use crate::bank::NominalPrediction;
use crate::design::RowVector6;

/// An estimate of one fault's size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagnitudeEstimate {
    pub magnitude: f64,
    /// Half-width of the band, about 3 standard deviations.
    pub band: f64,
}

/// An estimate is recomputed every this many samples (at seq % ESTIMATE_EVERY == 0), so
/// the live worker and the offline diagnosis hold the same value at every sample.
pub const ESTIMATE_EVERY: u64 = 25;

/// Windowed magnitude estimator of one observer's fault. Allocates once.
#[derive(Debug, Clone)]
pub struct MagnitudeEstimator {
    plant: TmsPlant,
    fault: Fault,
    w: RowVector6,
    d0: Vector2,
    disc: tms_plant::Discretisation,
    window: usize,
    /// Variance of the window mean of q from sensor noise alone.
    var_mean: f64,
    /// Half-width the model's error adds to the band (in quadrature), in fault units.
    model_band: f64,
    /// Ring of (q_k, y_{k-1}, u_{k-1}).
    ring: Vec<(f64, Vector6, Vector2)>,
    pos: usize,
    prev: Option<(Vector6, Vector2)>,
    latest: Option<MagnitudeEstimate>,
}

impl MagnitudeEstimator {
    /// `a` is dg/dx at the operating point (the discrete A of the linearisation).
    pub fn new(
        plant: &TmsPlant,
        fault: Fault,
        w: RowVector6,
        lin: &tms_plant::Linearisation,
        window: usize,
    ) -> Self {
        let window = window.max(2);
        let sigma = Vector6::from(plant.p.sigma_y);
        let spread = |row: RowVector6| -> f64 {
            row.iter()
                .zip(sigma.iter())
                .map(|(r, s)| (r * s) * (r * s))
                .sum()
        };
        let wa = w * lin.a;
        let n = window as f64;
        let var_mean = (spread(w) + spread(wa) + (n - 1.0) * spread(w - wa)) / (n * n);
        Self {
            plant: plant.clone(),
            fault,
            w,
            d0: lin.d0,
            disc: lin.discretisation,
            window,
            var_mean,
            model_band: 0.0,
            ring: Vec::with_capacity(window),
            pos: 0,
            prev: None,
            latest: None,
        }
    }

    /// For observer `j` (0-based) of a designed bank.
    pub fn for_observer(
        plant: &TmsPlant,
        design: &crate::BankDesign,
        j: usize,
        window: usize,
    ) -> Self {
        let o = &design.observers[j];
        let mut e = Self::new(plant, o.fault, o.w, &design.lin, window);
        e.model_band = design.size_uncertainty.map_or(0.0, |u| u[j]);
        e
    }

    /// Forgets everything (a gap: the one-step error across it means nothing).
    pub fn reset(&mut self) {
        self.ring.clear();
        self.pos = 0;
        self.prev = None;
        self.latest = None;
    }

    /// Samples went missing (a bridged gap): the one-step error across them is not
    /// one step, so the next sample starts a new pair; the window keeps what it holds.
    pub fn skip(&mut self) {
        self.prev = None;
    }

    fn fault_vector(&self, theta: f64) -> Vector4 {
        let mut f = Vector4::zeros();
        f[self.fault.number() - 1] = theta;
        f
    }

    /// phi(theta): the one-step effect of the fault on the projected output, from the
    /// healthy step `g0` = g(y, u, d0, 0).
    fn phi(&self, g0: &Vector6, y: &Vector6, u: &Vector2, theta: f64) -> f64 {
        let g = self
            .plant
            .step_by(self.disc, y, u, &self.d0, &self.fault_vector(theta));
        (self.w * (g - g0))[0]
    }

    /// Adds measurement k.
    pub fn push(&mut self, y: &Vector6, u: &Vector2) {
        self.push_with(y, u, None);
    }

    /// Adds measurement k, with the bank's prediction of it when it has one
    /// ([`ObserverBank::nominal_prediction`](crate::ObserverBank::nominal_prediction)):
    /// used only if made from this estimator's previous pair, so the result is the same
    /// to the bit either way.
    pub fn push_with(&mut self, y: &Vector6, u: &Vector2, known: Option<&NominalPrediction>) {
        if let Some((yp, up)) = self.prev {
            let pred = match known {
                Some(p) if p.from == (yp, up) => p.next,
                _ => self
                    .plant
                    .step_by(self.disc, &yp, &up, &self.d0, &Vector4::zeros()),
            };
            let q = (self.w * (y - pred))[0];
            if self.ring.len() < self.window {
                self.ring.push((q, yp, up));
            } else {
                self.ring[self.pos] = (q, yp, up);
                self.pos = (self.pos + 1) % self.window;
            }
        }
        self.prev = Some((*y, *u));
    }

    /// Adds measurement `seq` and returns the latest estimate, recomputed every
    /// [`ESTIMATE_EVERY`] samples once the window is full (2-3 us each time).
    pub fn push_seq(&mut self, seq: u64, y: &Vector6, u: &Vector2) -> Option<MagnitudeEstimate> {
        self.push_seq_with(seq, y, u, None)
    }

    /// [`push_seq`](Self::push_seq) with the bank's prediction ([`push_with`](Self::push_with)).
    pub fn push_seq_with(
        &mut self,
        seq: u64,
        y: &Vector6,
        u: &Vector2,
        known: Option<&NominalPrediction>,
    ) -> Option<MagnitudeEstimate> {
        self.push_with(y, u, known);
        if seq.is_multiple_of(ESTIMATE_EVERY) {
            self.latest = self.estimate();
        }
        self.latest
    }

    /// True once a whole window of one-step errors is in.
    pub fn is_full(&self) -> bool {
        self.ring.len() == self.window
    }

    /// The fault size that explains the window's mean one-step error, in [0, 1), with
    /// its band. None until the window is full. Sums are taken afresh (O(window)): call
    /// it when an estimate is wanted, not every sample.
    pub fn estimate(&self) -> Option<MagnitudeEstimate> {
        if !self.is_full() {
            return None;
        }
        let n = self.ring.len() as f64;
        let mut q_sum = 0.0;
        let mut y_sum = Vector6::zeros();
        let mut u_sum = Vector2::zeros();
        for (q, y, u) in &self.ring {
            q_sum += q;
            y_sum += y;
            u_sum += u;
        }
        let q_mean = q_sum / n;
        let (y, u) = (y_sum / n, u_sum / n);
        let g0 = self
            .plant
            .step_by(self.disc, &y, &u, &self.d0, &Vector4::zeros());
        let phi = |theta: f64| self.phi(&g0, &y, &u, theta);
        // Invert phi on [0, 1): phi is monotone in theta for every fault, and phi(0) = 0.
        let hi = 0.999;
        let hi_v = phi(hi);
        let rising = hi_v > 0.0;
        let theta = if (rising && q_mean <= 0.0) || (!rising && q_mean >= 0.0) {
            0.0
        } else if (rising && q_mean >= hi_v) || (!rising && q_mean <= hi_v) {
            hi
        } else {
            invert(phi, q_mean, hi, hi_v)
        };
        let h = 1e-4;
        let t0 = (theta - h).max(0.0);
        let t1 = (theta + h).min(hi);
        let slope = (phi(t1) - phi(t0)) / (t1 - t0);
        let band = if slope.abs() > 0.0 {
            (3.0 * self.var_mean.sqrt() / slope.abs()).hypot(self.model_band)
        } else {
            f64::INFINITY
        };
        Some(MagnitudeEstimate {
            magnitude: theta,
            band,
        })
    }
}

/// The theta in (0, hi) where phi(theta) = target, given phi(0) = 0 and phi(hi) = phi_hi on
/// the other side of the target: the Illinois variant of regula falsi, to a bracket of
/// 1e-10. phi is smooth and nearly linear in theta (linear for the Euler map), so this
/// takes one to eight model steps where bisection took 50: an estimate went from about
/// 27 us to 2-3 us, and it runs in every worker at the same sample every
/// [`ESTIMATE_EVERY`] samples, which delayed that frame's decisions.
fn invert(phi: impl Fn(f64) -> f64, target: f64, hi: f64, phi_hi: f64) -> f64 {
    const WIDTH: f64 = 1e-10;
    let (mut a, mut fa, mut b, mut fb) = (0.0, -target, hi, phi_hi - target);
    // Which end the last step kept (Illinois: one kept twice has its value halved, so
    // the next point lands on its other side).
    let mut kept_a = None;
    for _ in 0..100 {
        let mut c = (a * fb - b * fa) / (fb - fa);
        if !(c > a && c < b) {
            c = 0.5 * (a + b);
        }
        let fc = phi(c) - target;
        if fc == 0.0 {
            return c;
        }
        if (fc > 0.0) == (fb > 0.0) {
            (b, fb) = (c, fc);
            if kept_a == Some(true) {
                fa *= 0.5;
            }
            kept_a = Some(true);
        } else {
            (a, fa) = (c, fc);
            if kept_a == Some(false) {
                fb *= 0.5;
            }
            kept_a = Some(false);
        }
        if b - a <= WIDTH {
            break;
        }
    }
    0.5 * (a + b)
}

#[cfg(test)]
mod tests {
    use super::invert;

    /// Bisection to the last bit: what the estimate took before.
    fn bisect(phi: impl Fn(f64) -> f64, target: f64, rising: bool) -> f64 {
        let (mut a, mut b) = (0.0, 0.999);
        for _ in 0..60 {
            let m = 0.5 * (a + b);
            if (phi(m) < target) == rising {
                a = m;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    }

    /// Rising and falling, linear and curved (a clog's drag is not linear in its size),
    /// and a root near either end: the same root as bisection, in few evaluations.
    #[test]
    fn regula_falsi_finds_bisections_root_in_few_evaluations() {
        type Shape = (&'static str, fn(f64) -> f64);
        let shapes: [Shape; 4] = [
            ("linear", |t| 3e-3 * t),
            ("falling", |t| -2e-2 * t * (1.0 + 0.3 * t)),
            ("convex", |t| 1e-3 * (t.exp() - 1.0)),
            ("steep at the end", |t| 1e-3 * t / (1.001 - t)),
        ];
        for (name, phi) in shapes {
            let hi_v = phi(0.999);
            for root in [1e-6, 0.013, 0.4, 0.9, 0.998] {
                let target = phi(root);
                let calls = std::cell::Cell::new(0);
                let counted = |t: f64| {
                    calls.set(calls.get() + 1);
                    phi(t)
                };
                let got = invert(counted, target, 0.999, hi_v);
                let want = bisect(phi, target, hi_v > 0.0);
                assert!(
                    (got - want).abs() < 1e-9,
                    "{name}, root {root}: {got} against bisection's {want}"
                );
                assert!(
                    calls.get() <= 20,
                    "{name}, root {root}: {} calls",
                    calls.get()
                );
            }
        }
    }
}
