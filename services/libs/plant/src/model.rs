//! The nonlinear continuous-time model (MODEL.md 2) and its Euler discretisation g (MODEL.md 4).

use crate::params::PlantParams;
use nalgebra::{SMatrix, SVector};

pub type Vector6 = SVector<f64, 6>;
pub type Vector2 = SVector<f64, 2>;
pub type Vector4 = SVector<f64, 4>;
pub type Matrix6 = SMatrix<f64, 6, 6>;

/// Floor on each LMTD temperature difference [K]: a temperature cross in the HEX
/// (dT <= 0) would make the log undefined, so the model clamps instead of producing NaN.
pub const LMTD_DT_FLOOR_K: f64 = 1e-6;
/// Floor on the coolant mass flow used in the conditioning term Q_cond / (mdot_h c_p)
/// [kg/s]: with the pump stopped the division would be by zero.
pub const MDOT_H_FLOOR_KG_S: f64 = 1e-3;

/// Indices of the six states, also the six measured channels (C = I).
pub mod idx {
    pub const T_FC: usize = 0;
    pub const T_H_OUT: usize = 1;
    pub const T_C_OUT: usize = 2;
    pub const W_PUMP: usize = 3;
    pub const I_PUMP: usize = 4;
    pub const W_FAN: usize = 5;
}

/// The four actuator faults, in the spec's order f1..f4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Fault {
    PumpClog,
    PumpDegradation,
    FanDegradation,
    CoolantLeak,
}

impl Fault {
    pub const ALL: [Fault; 4] = [
        Fault::PumpClog,
        Fault::PumpDegradation,
        Fault::FanDegradation,
        Fault::CoolantLeak,
    ];

    /// 1-based index as in the spec (f1..f4).
    pub fn number(self) -> usize {
        self as usize + 1
    }

    /// Fault from its 1-based number.
    pub fn from_number(n: usize) -> Option<Fault> {
        Fault::ALL.get(n.checked_sub(1)?).copied()
    }

    /// Short machine name, as accepted on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Fault::PumpClog => "pump-clog",
            Fault::PumpDegradation => "pump-degradation",
            Fault::FanDegradation => "fan-degradation",
            Fault::CoolantLeak => "coolant-leak",
        }
    }

    /// Fault from its number ("1".."4") or its name.
    pub fn parse(s: &str) -> Option<Fault> {
        if let Ok(n) = s.parse::<usize>() {
            return Fault::from_number(n);
        }
        Fault::ALL.into_iter().find(|f| f.name() == s)
    }

    /// The symbol of the fault parameter in the spec.
    pub fn symbol(self) -> &'static str {
        match self {
            Fault::PumpClog => "alpha_clog",
            Fault::PumpDegradation => "delta_pump",
            Fault::FanDegradation => "delta_fan",
            Fault::CoolantLeak => "l_leak",
        }
    }

    /// Table 2 magnitude used by the reference scenario.
    pub fn reference_magnitude(self) -> f64 {
        match self {
            Fault::PumpClog => 0.4,
            Fault::PumpDegradation => 0.2,
            Fault::FanDegradation => 0.2,
            Fault::CoolantLeak => 0.5,
        }
    }
}

/// Quantities derived from a state that several equations share.
#[derive(Debug, Clone, Copy)]
pub(crate) struct HexTerms {
    pub mdot_h: f64,
    pub mdot_air: f64,
    pub t_h_in: f64,
    pub q_hex: f64,
    /// dLMTD/d dT1 and dLMTD/d dT2 (0 where a difference is clamped).
    pub dlmtd: [f64; 2],
    /// dT_h,in / d w_pump and dT_h,in / d Q_cond.
    pub dt_h_in_dw: f64,
    pub dt_h_in_dqc: f64,
}

/// Log-mean temperature difference and its two partial derivatives.
/// Near-equal differences use the limit (LMTD = dT1, both partials 1/2).
fn lmtd(dt1: f64, dt2: f64) -> (f64, [f64; 2]) {
    let (a, da) = if dt1 > LMTD_DT_FLOOR_K {
        (dt1, 1.0)
    } else {
        (LMTD_DT_FLOOR_K, 0.0)
    };
    let (b, db) = if dt2 > LMTD_DT_FLOOR_K {
        (dt2, 1.0)
    } else {
        (LMTD_DT_FLOOR_K, 0.0)
    };
    let diff = a - b;
    if diff.abs() < 1e-9 * a.abs().max(b.abs()).max(1.0) {
        return (a, [0.5 * da, 0.5 * db]);
    }
    let ln = (a / b).ln();
    let l = diff / ln;
    let dl_da = 1.0 / ln - diff / (a * ln * ln);
    let dl_db = -1.0 / ln + diff / (b * ln * ln);
    (l, [dl_da * da, dl_db * db])
}

/// The nonlinear plant. Holds only parameters; every method is a pure function.
#[derive(Debug, Clone, PartialEq)]
pub struct TmsPlant {
    pub p: PlantParams,
    /// n_fan == 1.5 lets the fan flow use w sqrt(w) instead of powf (3x cheaper).
    fan_exp_is_three_halves: bool,
}

impl TmsPlant {
    pub fn new(p: PlantParams) -> Result<Self, crate::PlantError> {
        p.validate()?;
        let fan_exp_is_three_halves = p.n_fan == 1.5;
        Ok(Self {
            p,
            fan_exp_is_three_halves,
        })
    }

    /// Fan air mass flow C_fan max(w, 0)^n and its derivative.
    #[inline]
    pub(crate) fn fan_flow(&self, w_fan: f64) -> (f64, f64) {
        let w = w_fan.max(0.0);
        if self.fan_exp_is_three_halves {
            let s = w.sqrt();
            (self.p.c_fan * w * s, self.p.c_fan * 1.5 * s)
        } else {
            let n = self.p.n_fan;
            let dm = if w > 0.0 {
                self.p.c_fan * n * w.powf(n - 1.0)
            } else {
                0.0
            };
            (self.p.c_fan * w.powf(n), dm)
        }
    }

    #[inline]
    pub(crate) fn hex_terms(&self, x: &Vector6, q_cond_w: f64) -> HexTerms {
        let p = &self.p;
        let w_pump = x[idx::W_PUMP];
        let mdot_h = p.rho_coolant * p.k_q * w_pump.max(0.0);
        let (mdot_air, _) = self.fan_flow(x[idx::W_FAN]);
        let (mdot_div, dmdot_div) = if mdot_h > MDOT_H_FLOOR_KG_S {
            (mdot_h, p.rho_coolant * p.k_q)
        } else {
            (MDOT_H_FLOOR_KG_S, 0.0)
        };
        let cond_drop = q_cond_w / (mdot_div * p.cp_coolant);
        let t_h_in = x[idx::T_FC] - cond_drop;
        let dt_h_in_dw = cond_drop / mdot_div * dmdot_div;
        let dt_h_in_dqc = -1.0 / (mdot_div * p.cp_coolant);
        let dt1 = t_h_in - x[idx::T_C_OUT];
        let dt2 = x[idx::T_H_OUT] - p.t_c_in_k;
        let (l, dlmtd) = lmtd(dt1, dt2);
        HexTerms {
            mdot_h,
            mdot_air,
            t_h_in,
            q_hex: p.ua_w_per_k * l,
            dlmtd,
            dt_h_in_dw,
            dt_h_in_dqc,
        }
    }

    /// The two HEX temperature differences [dT1, dT2] = [T_h,in - T_c,out, T_h,out -
    /// T_c,in] at state `x` with conditioning heat `q_cond_w` [K], before the LMTD's floor:
    /// where either is near zero (a temperature cross) the LMTD's slope is singular.
    pub fn hex_differences(&self, x: &Vector6, q_cond_w: f64) -> [f64; 2] {
        let h = self.hex_terms(x, q_cond_w);
        [
            h.t_h_in - x[idx::T_C_OUT],
            x[idx::T_H_OUT] - self.p.t_c_in_k,
        ]
    }

    /// The conditioning heat Q_cond [W] that the healthy model's steady state at `x`
    /// implies: the heat the coolant carries out of the stack, mdot_h c_p (T_fc -
    /// T_h,out), less what the HEX gives the air, mdot_air c_p,air (T_c,out - T_c,in)
    /// (MODEL.md 2 with every derivative zero). Neither UA nor the HEX masses enter, so
    /// the mean over a healthy recording estimates the rig's mean Q_cond before anything
    /// is fitted: the design point the observers' decoupling of it is exact at.
    /// Commissioning does not move its design point to it yet (branch `exp-design-heat`
    /// and the evaluation README, "On another rig", say what that did).
    pub fn conditioning_heat_w(&self, x: &Vector6) -> f64 {
        let p = &self.p;
        let h = self.hex_terms(x, 0.0);
        h.mdot_h * p.cp_coolant * (x[idx::T_FC] - x[idx::T_H_OUT])
            - h.mdot_air * p.cp_air * (x[idx::T_C_OUT] - p.t_c_in_k)
    }

    /// dx/dt = f(x, u, d, faults) (MODEL.md 2). `f` = [alpha_clog, delta_pump, delta_fan, l_leak].
    pub fn derivative(&self, x: &Vector6, u: &Vector2, d: &Vector2, f: &Vector4) -> Vector6 {
        let p = &self.p;
        let h = self.hex_terms(x, d[1]);
        let t_fc = x[idx::T_FC];
        let t_h_out = x[idx::T_H_OUT];
        let t_c_out = x[idx::T_C_OUT];
        let w = x[idx::W_PUMP];
        let i = x[idx::I_PUMP];
        let w_fan = x[idx::W_FAN];
        let cpc = p.cp_coolant;
        Vector6::new(
            (d[0] - h.mdot_h * cpc * (t_fc - t_h_out)) / p.c_th_fc_j_per_k,
            ((1.0 - f[3]) * h.mdot_h * cpc * (h.t_h_in - t_h_out) - h.q_hex) / (p.m_h_hex_kg * cpc),
            (h.mdot_air * p.cp_air * (p.t_c_in_k - t_c_out) + h.q_hex)
                / (p.m_air_hex_kg * p.cp_air),
            (p.k_t * i - p.k_l * (1.0 + f[0]) * w * w) / p.j_pump,
            -(p.r_m * i + p.k_e * w - (1.0 - f[1]) * u[0] * p.v_s) / p.l_m,
            -w_fan / p.tau_fan_s + (p.w_fan_max / p.tau_fan_s) * (1.0 - f[2]) * u[1],
        )
    }

    /// One forward-Euler step: the reference discrete plant g (MODEL.md 4).
    #[inline]
    pub fn step(&self, x: &Vector6, u: &Vector2, d: &Vector2, f: &Vector4) -> Vector6 {
        x + self.derivative(x, u, d, f) * self.p.t_s
    }

    /// Classical RK4 over one sample with `substeps` sub-steps: a model-mismatch stress
    /// option only (it breaks the exact decoupling of the Euler-based observers).
    pub fn step_rk4(
        &self,
        x: &Vector6,
        u: &Vector2,
        d: &Vector2,
        f: &Vector4,
        substeps: usize,
    ) -> Vector6 {
        let n = substeps.max(1);
        let h = self.p.t_s / n as f64;
        let mut x = *x;
        for _ in 0..n {
            x = self.rk4_substep(&x, u, d, f, h);
        }
        x
    }

    /// One classical RK4 step of `h` seconds with u, d and f held (the simulator's
    /// continuous plant takes several per sample, tracking its sensors between them).
    #[inline]
    pub fn rk4_substep(
        &self,
        x: &Vector6,
        u: &Vector2,
        d: &Vector2,
        f: &Vector4,
        h: f64,
    ) -> Vector6 {
        let k1 = self.derivative(x, u, d, f);
        let k2 = self.derivative(&(x + k1 * (h / 2.0)), u, d, f);
        let k3 = self.derivative(&(x + k2 * (h / 2.0)), u, d, f);
        let k4 = self.derivative(&(x + k3 * h), u, d, f);
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
    }
}
