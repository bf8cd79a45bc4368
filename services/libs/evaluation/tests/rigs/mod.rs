//! The two test rigs' settings beside the reference rig (`ScenarioConfig::rig()`), shared
//! by `tests/commission.rs` and the issue-15 probes (`examples/probe`), so that a probe
//! studies the rig a campaign measures.

use tms_plant::{PlantMismatch, ScenarioConfig};

/// Another rig, none of whose settings commissioning was developed on (see
/// `OTHER_RIG` in `tests/commission.rs`).
pub fn other_rig(s: &mut ScenarioConfig) {
    s.sensors.lag_s = [0.5, 0.8, 0.2, 0.0, 0.0, 0.0];
    s.sensors.quantum = [0.02, 0.02, 0.02, 2.0, 0.02, 2.0];
    s.sensors.colored_sigma = [0.08, 0.08, 0.08, 0.0, 0.03, 0.5];
    s.sensors.colored_tau_s = 1.0;
    s.sensors.jitter_s = 0.0005;
    s.sensors.drop_every_s = 0.0;
    s.sensors.drop_probability = 2e-4;
    s.sensors.drop_burst = 3;
    s.heat_walk_w_per_sqrt_s = [800.0, 80.0];
    s.mismatch.scale = PlantMismatch::scales(&[
        ("ua_w_per_k", 1.05),
        ("k_l", 0.96),
        ("tau_fan_s", 0.93),
        ("j_pump", 1.06),
        ("m_h_hex_kg", 0.97),
        ("r_m", 1.05),
    ]);
}

/// A third rig, off in parameters commissioning does not fit (see `THIRD_RIG` in
/// `tests/commission.rs`).
pub fn third_rig(s: &mut ScenarioConfig) {
    s.sensors.lag_s = [0.3, 0.6, 0.9, 0.0, 0.0, 0.0];
    s.sensors.quantum = [0.05, 0.05, 0.05, 1.0, 0.05, 1.0];
    s.sensors.colored_sigma = [0.05, 0.1, 0.05, 0.0, 0.05, 1.0];
    s.sensors.colored_tau_s = 3.0;
    s.sensors.jitter_s = 0.0002;
    s.sensors.drop_every_s = 0.0;
    s.sensors.drop_probability = 1e-4;
    s.sensors.drop_burst = 1;
    s.heat_walk_w_per_sqrt_s = [500.0, 100.0];
    s.mismatch.scale = PlantMismatch::scales(&[
        ("ua_w_per_k", 0.92),
        ("m_h_hex_kg", 1.08),
        ("k_q", 1.04),
        ("c_fan", 0.95),
        ("c_th_fc_j_per_k", 1.1),
        ("m_air_hex_kg", 1.3),
        ("k_t", 1.03),
        ("l_m", 1.1),
    ]);
}
