//! Equilibrium (Newton) and analytic Jacobians of g (MODEL.md 4).

use crate::discretisation::{Discretisation, Integrator};
use crate::model::{idx, Matrix6, TmsPlant, Vector2, Vector4, Vector6};
use crate::params::OperatingPoint;
use crate::PlantError;
use nalgebra::SMatrix;

pub type Matrix6x2 = SMatrix<f64, 6, 2>;
pub type Matrix6x4 = SMatrix<f64, 6, 4>;

/// Continuous-time Jacobians of f = dx/dt.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousJacobians {
    pub a: Matrix6,
    pub b: Matrix6x2,
    pub e_d: Matrix6x2,
    pub e_f: Matrix6x4,
}

/// The plant linearised at an operating point: x_{k+1} - x0 ~ A dx + B du + E_d dd + E_f f.
#[derive(Debug, Clone, PartialEq)]
pub struct Linearisation {
    pub x0: Vector6,
    pub u0: Vector2,
    pub d0: Vector2,
    /// dg/dx
    pub a: Matrix6,
    /// dg/du
    pub b: Matrix6x2,
    /// dg/dd
    pub e_d: Matrix6x2,
    /// dg/df
    pub e_f: Matrix6x4,
    /// The map g these are the Jacobians of (Euler: the reference).
    pub discretisation: Discretisation,
}

impl TmsPlant {
    /// Analytic Jacobians of dx/dt at (x, u, d, f).
    pub fn continuous_jacobians(
        &self,
        x: &Vector6,
        u: &Vector2,
        d: &Vector2,
        f: &Vector4,
    ) -> ContinuousJacobians {
        let p = &self.p;
        let h = self.hex_terms(x, d[1]);
        let cpc = p.cp_coolant;
        let cpa = p.cp_air;
        let t_fc = x[idx::T_FC];
        let t_h_out = x[idx::T_H_OUT];
        let t_c_out = x[idx::T_C_OUT];
        let w = x[idx::W_PUMP];
        let w_fan = x[idx::W_FAN];
        let dmh_dw = if w > 0.0 { p.rho_coolant * p.k_q } else { 0.0 };
        let (_, dma_dwf) = self.fan_flow(w_fan);
        let ua = p.ua_w_per_k;
        let [la, lb] = h.dlmtd;
        // dQ_hex / d(T_fc, T_h,out, T_c,out, w_pump, Q_cond)
        let dq_dtfc = ua * la;
        let dq_dthout = ua * lb;
        let dq_dtcout = -ua * la;
        let dq_dw = ua * la * h.dt_h_in_dw;
        let dq_dqc = ua * la * h.dt_h_in_dqc;
        let leak = 1.0 - f[3];
        let c_h = p.m_h_hex_kg * cpc;
        let c_a = p.m_air_hex_kg * cpa;
        let cth = p.c_th_fc_j_per_k;
        // Transport term of the HEX coolant balance, without the leak factor:
        // mdot_h cp (T_h,in - T_h,out) = mdot_h cp (T_fc - T_h,out) - Q_cond.
        let transport = h.mdot_h * cpc * (h.t_h_in - t_h_out);

        let mut a = Matrix6::zeros();
        a[(0, 0)] = -h.mdot_h * cpc / cth;
        a[(0, 1)] = h.mdot_h * cpc / cth;
        a[(0, 3)] = -dmh_dw * cpc * (t_fc - t_h_out) / cth;

        a[(1, 0)] = (leak * h.mdot_h * cpc - dq_dtfc) / c_h;
        a[(1, 1)] = (-leak * h.mdot_h * cpc - dq_dthout) / c_h;
        a[(1, 2)] = -dq_dtcout / c_h;
        a[(1, 3)] = (leak * dmh_dw * cpc * (t_fc - t_h_out) - dq_dw) / c_h;

        a[(2, 0)] = dq_dtfc / c_a;
        a[(2, 1)] = dq_dthout / c_a;
        a[(2, 2)] = (-h.mdot_air * cpa + dq_dtcout) / c_a;
        a[(2, 3)] = dq_dw / c_a;
        a[(2, 5)] = dma_dwf * cpa * (p.t_c_in_k - t_c_out) / c_a;

        a[(3, 3)] = -2.0 * p.k_l * (1.0 + f[0]) * w / p.j_pump;
        a[(3, 4)] = p.k_t / p.j_pump;

        a[(4, 3)] = -p.k_e / p.l_m;
        a[(4, 4)] = -p.r_m / p.l_m;

        a[(5, 5)] = -1.0 / p.tau_fan_s;

        let mut b = Matrix6x2::zeros();
        b[(4, 0)] = (1.0 - f[1]) * p.v_s / p.l_m;
        b[(5, 1)] = p.w_fan_max * (1.0 - f[2]) / p.tau_fan_s;

        let mut e_d = Matrix6x2::zeros();
        e_d[(0, 0)] = 1.0 / cth;
        e_d[(1, 1)] = (-leak - dq_dqc) / c_h;
        e_d[(2, 1)] = dq_dqc / c_a;

        let mut e_f = Matrix6x4::zeros();
        e_f[(3, 0)] = -p.k_l * w * w / p.j_pump;
        e_f[(4, 1)] = -u[0] * p.v_s / p.l_m;
        e_f[(5, 2)] = -p.w_fan_max * u[1] / p.tau_fan_s;
        e_f[(1, 3)] = -transport / c_h;

        ContinuousJacobians { a, b, e_d, e_f }
    }

    /// Jacobians of the Euler map g: A = I + t_s A_c, and t_s times the others.
    pub fn discrete_jacobians(
        &self,
        x: &Vector6,
        u: &Vector2,
        d: &Vector2,
        f: &Vector4,
    ) -> ContinuousJacobians {
        let c = self.continuous_jacobians(x, u, d, f);
        let t_s = self.p.t_s;
        ContinuousJacobians {
            a: Matrix6::identity() + c.a * t_s,
            b: c.b * t_s,
            e_d: c.e_d * t_s,
            e_f: c.e_f * t_s,
        }
    }

    /// Jacobians of the map g of `disc`. For RK4 they are exact: the chain rule through
    /// every stage, dk_s = A_s (dx + c_s h dk_{s-1}) + [B_s E_d,s E_f,s] at the stage's
    /// point, with the analytic continuous Jacobians (no finite differences).
    pub fn jacobians_by(
        &self,
        disc: Discretisation,
        x: &Vector6,
        u: &Vector2,
        d: &Vector2,
        f: &Vector4,
    ) -> ContinuousJacobians {
        if disc.integrator == Integrator::Euler {
            return self.discrete_jacobians(x, u, d, f);
        }
        type M14 = SMatrix<f64, 6, 14>;
        let inputs = |j: &ContinuousJacobians| -> M14 {
            let mut m = M14::zeros();
            m.fixed_view_mut::<6, 2>(0, 6).copy_from(&j.b);
            m.fixed_view_mut::<6, 2>(0, 8).copy_from(&j.e_d);
            m.fixed_view_mut::<6, 4>(0, 10).copy_from(&j.e_f);
            m
        };
        let n = disc.substeps.max(1);
        let h = self.p.t_s / n as f64;
        let mut xs = *x;
        // d x_s / d[x, u, d, f].
        let mut dx = M14::zeros();
        dx.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&Matrix6::identity());
        for _ in 0..n {
            let stage = |p: &Vector6, dp: &M14| -> (Vector6, M14) {
                let j = self.continuous_jacobians(p, u, d, f);
                (self.derivative(p, u, d, f), j.a * dp + inputs(&j))
            };
            let (k1, dk1) = stage(&xs, &dx);
            let (k2, dk2) = stage(&(xs + k1 * (h / 2.0)), &(dx + dk1 * (h / 2.0)));
            let (k3, dk3) = stage(&(xs + k2 * (h / 2.0)), &(dx + dk2 * (h / 2.0)));
            let (k4, dk4) = stage(&(xs + k3 * h), &(dx + dk3 * h));
            xs += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
            dx += (dk1 + dk2 * 2.0 + dk3 * 2.0 + dk4) * (h / 6.0);
        }
        ContinuousJacobians {
            a: dx.fixed_view::<6, 6>(0, 0).into_owned(),
            b: dx.fixed_view::<6, 2>(0, 6).into_owned(),
            e_d: dx.fixed_view::<6, 2>(0, 8).into_owned(),
            e_f: dx.fixed_view::<6, 4>(0, 10).into_owned(),
        }
    }

    /// A starting point for Newton: the pump and fan subsystems solved in closed form,
    /// temperatures from the steady energy balance.
    fn equilibrium_guess(&self, u: &Vector2, d: &Vector2) -> Vector6 {
        let p = &self.p;
        let w_fan = p.w_fan_max * u[1];
        let (qa, qb, qc) = (p.k_l * p.r_m, p.k_t * p.k_e, -p.k_t * u[0] * p.v_s);
        let w = if qa > 0.0 {
            (-qb + (qb * qb - 4.0 * qa * qc).max(0.0).sqrt()) / (2.0 * qa)
        } else if qb > 0.0 {
            -qc / qb
        } else {
            1.0
        };
        let i = (u[0] * p.v_s - p.k_e * w) / p.r_m.max(1e-9);
        let mdot_h = (p.rho_coolant * p.k_q * w).max(1e-3);
        let (mdot_air, _) = self.fan_flow(w_fan);
        let q_hex = (d[0] - d[1]).max(1.0);
        let t_c_out = p.t_c_in_k + q_hex / (mdot_air.max(1e-3) * p.cp_air);
        let t_h_out = t_c_out + 20.0;
        let t_fc = t_h_out + d[0] / (mdot_h * p.cp_coolant);
        Vector6::new(t_fc, t_h_out, t_c_out, w, i, w_fan)
    }

    /// The equilibrium g(x0, u, d, 0) = x0, by damped Newton on dx/dt = 0.
    pub fn equilibrium(&self, u: &Vector2, d: &Vector2) -> Result<Vector6, PlantError> {
        let f0 = Vector4::zeros();
        let mut x = self.equilibrium_guess(u, d);
        // Row scales so that the merit function weighs every equation alike.
        let scale = |r: &Vector6, x: &Vector6| -> f64 {
            r.iter()
                .zip(x.iter())
                .map(|(ri, xi)| (ri / (1.0 + xi.abs())).powi(2))
                .sum::<f64>()
        };
        let mut res = self.derivative(&x, u, d, &f0);
        let mut merit = scale(&res, &x);
        for _ in 0..200 {
            let jac = self.continuous_jacobians(&x, u, d, &f0).a;
            let Some(dx) = jac.lu().solve(&(-res)) else {
                return Err(PlantError::NoEquilibrium(
                    "singular Jacobian in Newton solve",
                ));
            };
            let mut step = 1.0;
            let mut accepted = false;
            for _ in 0..40 {
                let xn = x + dx * step;
                let rn = self.derivative(&xn, u, d, &f0);
                let mn = scale(&rn, &xn);
                if mn.is_finite() && mn <= merit * (1.0 - 1e-4 * step) {
                    x = xn;
                    res = rn;
                    merit = mn;
                    accepted = true;
                    break;
                }
                step *= 0.5;
            }
            let small_step = dx
                .iter()
                .zip(x.iter())
                .all(|(d, xi)| d.abs() <= 1e-13 * (1.0 + xi.abs()));
            if small_step || merit < 1e-30 {
                break;
            }
            if !accepted {
                break;
            }
        }
        let worst = res
            .iter()
            .zip(x.iter())
            .map(|(r, xi)| (r / (1.0 + xi.abs())).abs())
            .fold(0.0, f64::max);
        if !(worst.is_finite() && worst < 1e-9 && x.iter().all(|v| v.is_finite())) {
            return Err(PlantError::NoEquilibrium(
                "Newton did not converge to dx/dt = 0 (check the parameters and operating point)",
            ));
        }
        Ok(x)
    }

    /// Equilibrium and discrete Jacobians (of the reference Euler g) at an operating point.
    pub fn linearise(&self, op: &OperatingPoint) -> Result<Linearisation, PlantError> {
        self.linearise_by(op, Discretisation::EULER)
    }

    /// Equilibrium and the Jacobians of the map g of `disc` at an operating point (the
    /// equilibrium f(x0) = 0 is a fixed point of every one of these maps).
    pub fn linearise_by(
        &self,
        op: &OperatingPoint,
        disc: Discretisation,
    ) -> Result<Linearisation, PlantError> {
        let u0 = Vector2::from(op.u0);
        let d0 = Vector2::from(op.d0_w);
        let x0 = self.equilibrium(&u0, &d0)?;
        let j = self.jacobians_by(disc, &x0, &u0, &d0, &Vector4::zeros());
        Ok(Linearisation {
            discretisation: disc,
            x0,
            u0,
            d0,
            a: j.a,
            b: j.b,
            e_d: j.e_d,
            e_f: j.e_f,
        })
    }
}
