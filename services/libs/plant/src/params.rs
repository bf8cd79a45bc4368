//! Plant parameters (MODEL.md section 3) and the take-off operating point.

use serde::{Deserialize, Serialize};

/// Physical parameters of the TMS plant. Every field has the spec's default, so a
/// config file only names what it changes. Unknown keys are an error (a typo would
/// otherwise silently keep the default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantParams {
    /// Sample time t_s [s].
    pub t_s: f64,
    /// Stack thermal capacity C_th,fc = m_fc c_p,fc [J/K].
    pub c_th_fc_j_per_k: f64,
    /// Air specific heat [J/(kg K)].
    pub cp_air: f64,
    /// Coolant specific heat [J/(kg K)].
    pub cp_coolant: f64,
    /// Coolant density [kg/m^3].
    pub rho_coolant: f64,
    /// Ambient air temperature entering the HEX [K].
    pub t_c_in_k: f64,
    /// HEX conductance UA [W/K].
    pub ua_w_per_k: f64,
    /// Coolant mass held in the HEX [kg].
    pub m_h_hex_kg: f64,
    /// Air mass held in the HEX core [kg].
    pub m_air_hex_kg: f64,
    /// Pump displacement k_Q [m^3/rad].
    pub k_q: f64,
    /// Pump drag coefficient k_L [N m s^2].
    pub k_l: f64,
    /// Pump rotor inertia J [kg m^2].
    pub j_pump: f64,
    /// Motor torque constant k_T [N m/A].
    pub k_t: f64,
    /// Motor back-EMF constant k_e [V s/rad].
    pub k_e: f64,
    /// Motor winding resistance [Ohm].
    pub r_m: f64,
    /// Motor winding inductance [H].
    pub l_m: f64,
    /// Supply voltage [V].
    pub v_s: f64,
    /// Fan time constant [s].
    pub tau_fan_s: f64,
    /// Fan speed at full PWM [rad/s].
    pub w_fan_max: f64,
    /// Fan flow coefficient C_fan.
    pub c_fan: f64,
    /// Fan flow exponent n_fan.
    pub n_fan: f64,
    /// Measurement noise standard deviation per output channel (units of the channel).
    pub sigma_y: [f64; 6],
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            t_s: 2e-3,
            c_th_fc_j_per_k: 6.93e5,
            cp_air: 1005.0,
            cp_coolant: 3550.0,
            rho_coolant: 1031.0,
            t_c_in_k: 303.15,
            ua_w_per_k: 2500.0,
            m_h_hex_kg: 5.0,
            m_air_hex_kg: 0.1,
            k_q: 4.85e-6,
            k_l: 4.32e-6,
            j_pump: 2.0e-3,
            k_t: 4.77e-2,
            k_e: 4.77e-2,
            r_m: 0.3,
            l_m: 3e-3,
            v_s: 48.0,
            tau_fan_s: 0.5,
            w_fan_max: 400.0,
            c_fan: 1e-3,
            n_fan: 1.5,
            sigma_y: [0.1, 0.1, 0.1, 0.0, 0.1, 0.1],
        }
    }
}

impl PlantParams {
    /// Checks what the model divides by or takes roots of; returns the offending field.
    pub fn validate(&self) -> Result<(), crate::PlantError> {
        let positive = [
            ("t_s", self.t_s),
            ("c_th_fc_j_per_k", self.c_th_fc_j_per_k),
            ("cp_air", self.cp_air),
            ("cp_coolant", self.cp_coolant),
            ("rho_coolant", self.rho_coolant),
            ("m_h_hex_kg", self.m_h_hex_kg),
            ("m_air_hex_kg", self.m_air_hex_kg),
            ("k_q", self.k_q),
            ("j_pump", self.j_pump),
            ("l_m", self.l_m),
            ("tau_fan_s", self.tau_fan_s),
            ("n_fan", self.n_fan),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::PlantError::InvalidParameter {
                    name,
                    value: v,
                    why: "must be finite and > 0",
                });
            }
        }
        let finite = [
            ("t_c_in_k", self.t_c_in_k),
            ("ua_w_per_k", self.ua_w_per_k),
            ("k_l", self.k_l),
            ("k_t", self.k_t),
            ("k_e", self.k_e),
            ("r_m", self.r_m),
            ("v_s", self.v_s),
            ("w_fan_max", self.w_fan_max),
            ("c_fan", self.c_fan),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return Err(crate::PlantError::InvalidParameter {
                    name,
                    value: v,
                    why: "must be finite",
                });
            }
        }
        for s in self.sigma_y {
            if !(s.is_finite() && s >= 0.0) {
                return Err(crate::PlantError::InvalidParameter {
                    name: "sigma_y",
                    value: s,
                    why: "each entry must be finite and >= 0",
                });
            }
        }
        Ok(())
    }
}

/// The operating point the observers are designed at (take-off, MODEL.md 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OperatingPoint {
    /// Actuator commands u0 = [pump PWM, fan PWM].
    pub u0: [f64; 2],
    /// Disturbances d0 = [Q_pemfc, Q_cond] [W].
    pub d0_w: [f64; 2],
}

impl Default for OperatingPoint {
    fn default() -> Self {
        Self {
            u0: [0.8, 0.75],
            d0_w: [100e3, 10e3],
        }
    }
}

/// The plant parameters that identification (`launcher calibrate --identify`,
/// `launcher commission`) can fit on healthy data, each with the excitation that pins
/// it: the HEX's, the pump's and motor's, and the fan's. The motor torque constant k_T
/// and the supply voltage v_s stay fixed: the pump equations only see k_L / k_T,
/// J / k_T and (R, k_e, L) / v_s, so one of each group must be known (a datasheet
/// value; the supply is measured). Every one can be made wrong in the simulator
/// (`[scenario.mismatch.scale]`), so a fit can be checked against the truth.
pub const IDENTIFIABLE: [&str; 9] = [
    "ua_w_per_k",
    "m_h_hex_kg",
    "k_l",
    "j_pump",
    "r_m",
    "k_e",
    "l_m",
    "tau_fan_s",
    "w_fan_max",
];

/// What a recording must contain for an [`IDENTIFIABLE`] parameter to be pinned.
pub fn excitation_for(key: &str) -> &'static str {
    match key {
        "ua_w_per_k" => "any steady heat load (it is seen at every operating point)",
        "m_h_hex_kg" => "strong, repeated coolant-flow steps (pump command steps of 0.1 or more)",
        "k_l" => "the pump running at two or more speeds",
        "j_pump" => "pump command steps (the pump speed accelerating)",
        "r_m" | "k_e" => "the pump at several speeds with its current measured",
        "l_m" => {
            "fast pump command steps sampled well above the motor's electrical bandwidth (>= 500 Hz)"
        }
        "tau_fan_s" => "fan command steps (the fan speed accelerating)",
        "w_fan_max" => "the fan running at a steady command",
        _ => "an excitation this model does not know",
    }
}

impl PlantParams {
    /// The value of an [`IDENTIFIABLE`] parameter by its config key.
    pub fn identifiable(&self, key: &str) -> Option<f64> {
        if !IDENTIFIABLE.contains(&key) {
            return None;
        }
        self.clone().physical_mut(key).map(|v| *v)
    }

    /// Sets an [`IDENTIFIABLE`] parameter; false for another key.
    pub fn set_identifiable(&mut self, key: &str, value: f64) -> bool {
        if !IDENTIFIABLE.contains(&key) {
            return false;
        }
        match self.physical_mut(key) {
            Some(slot) => {
                *slot = value;
                true
            }
            None => false,
        }
    }
}

/// The physical parameters of [`PlantParams`] by config key: what
/// `[scenario.mismatch.scale]` may scale (not the sample time t_s nor the noise sigma_y,
/// which describe the rig's sampling, not its plant).
pub const PHYSICAL: [&str; 20] = [
    "c_th_fc_j_per_k",
    "cp_air",
    "cp_coolant",
    "rho_coolant",
    "t_c_in_k",
    "ua_w_per_k",
    "m_h_hex_kg",
    "m_air_hex_kg",
    "k_q",
    "k_l",
    "j_pump",
    "k_t",
    "k_e",
    "r_m",
    "l_m",
    "v_s",
    "tau_fan_s",
    "w_fan_max",
    "c_fan",
    "n_fan",
];

impl PlantParams {
    /// The [`PHYSICAL`] parameter of config key `key`, to scale it; none for another key.
    pub fn physical_mut(&mut self, key: &str) -> Option<&mut f64> {
        Some(match key {
            "c_th_fc_j_per_k" => &mut self.c_th_fc_j_per_k,
            "cp_air" => &mut self.cp_air,
            "cp_coolant" => &mut self.cp_coolant,
            "rho_coolant" => &mut self.rho_coolant,
            "t_c_in_k" => &mut self.t_c_in_k,
            "ua_w_per_k" => &mut self.ua_w_per_k,
            "m_h_hex_kg" => &mut self.m_h_hex_kg,
            "m_air_hex_kg" => &mut self.m_air_hex_kg,
            "k_q" => &mut self.k_q,
            "k_l" => &mut self.k_l,
            "j_pump" => &mut self.j_pump,
            "k_t" => &mut self.k_t,
            "k_e" => &mut self.k_e,
            "r_m" => &mut self.r_m,
            "l_m" => &mut self.l_m,
            "v_s" => &mut self.v_s,
            "tau_fan_s" => &mut self.tau_fan_s,
            "w_fan_max" => &mut self.w_fan_max,
            "c_fan" => &mut self.c_fan,
            "n_fan" => &mut self.n_fan,
            _ => return None,
        })
    }
}
