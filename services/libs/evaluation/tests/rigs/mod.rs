//! The two test rigs' settings beside the reference rig (`ScenarioConfig::rig()`), shared
//! by `tests/commission.rs` and the issue-15 probes (`examples/probe`), so that a probe
//! studies the rig a campaign measures.

use tms_config::Config;
use tms_evaluation::commission::rig_flights;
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

/// SplitMix64: a seeded stream of uniforms, enough to draw a rig.
struct Draw(u64);

impl Draw {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    fn within(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }

    fn pick<T: Copy>(&mut self, of: &[T]) -> T {
        of[((self.next() * of.len() as f64) as usize).min(of.len() - 1)]
    }
}

/// The rig of seed `seed`, none of them a setting the product was developed on: its rate,
/// the config of five flights on it (10 minutes, what `commission` is run on), and what
/// was drawn. Drawn (uniform unless said): the rate from 100, 200, 250, 400, 500, 1000 Hz;
/// each thermocouple's lag in [0, 1] s; the ADC quanta (0.01 / 0.02 / 0.05 K, 1 / 2
/// rad/s); coloured noise up to 0.1 K on the temperatures, 0.05 A and 1 rad/s on the
/// current and fan speed, with a correlation time in [0.3, 3] s; timestamp jitter up to
/// a fifth of a sample; lost samples (probability up to 3e-4, bursts of 1 to 4); the heat
/// loads' random walk (200-1000 and 20-120 W/sqrt(s)); and each of ten plant parameters,
/// with probability 1/2, off by up to 8 %.
pub fn drawn_rig(seed: u64) -> (f64, Config, String) {
    let mut d = Draw(seed.wrapping_mul(0x2545_F491_4F6C_DD1D));
    let rate = d.pick(&[100.0, 200.0, 250.0, 400.0, 500.0, 1000.0]);
    let mut cfg = Config::default();
    cfg.plant.t_s = 1.0 / rate;
    cfg.scenario = rig_flights(5);
    cfg.scenario.rate_hz = Some(rate);
    let s = &mut cfg.scenario.sensors;
    for c in 0..3 {
        s.lag_s[c] = (d.within(0.0, 1.0) * 100.0).round() / 100.0;
        s.quantum[c] = d.pick(&[0.01, 0.02, 0.05]);
        s.colored_sigma[c] = (d.within(0.0, 0.1) * 1000.0).round() / 1000.0;
    }
    s.quantum[3] = d.pick(&[1.0, 2.0]);
    s.quantum[5] = d.pick(&[1.0, 2.0]);
    s.colored_sigma[4] = d.within(0.0, 0.05);
    s.colored_sigma[5] = d.within(0.0, 1.0);
    s.colored_tau_s = (d.within(0.3, 3.0) * 10.0).round() / 10.0;
    s.jitter_s = d.within(0.0, 0.2) / rate;
    s.drop_every_s = 0.0;
    s.drop_probability = d.within(0.0, 3e-4);
    s.drop_burst = d.pick(&[1, 2, 3, 4]);
    let lags = s.lag_s;
    cfg.scenario.heat_walk_w_per_sqrt_s = [d.within(200.0, 1000.0), d.within(20.0, 120.0)];
    let keys = [
        "ua_w_per_k",
        "k_l",
        "tau_fan_s",
        "j_pump",
        "m_h_hex_kg",
        "r_m",
        "k_q",
        "c_fan",
        "m_air_hex_kg",
        "k_t",
    ];
    let mut scales = Vec::new();
    for k in keys {
        if d.next() < 0.5 {
            scales.push((k, (d.within(0.92, 1.08) * 1000.0).round() / 1000.0));
        }
    }
    cfg.scenario.mismatch.scale = PlantMismatch::scales(&scales);
    let about = format!(
        "{rate} Hz, lags {:?} s, coloured {:?} K over {} s, mismatch {:?}",
        &lags[..3],
        &cfg.scenario.sensors.colored_sigma[..3],
        cfg.scenario.sensors.colored_tau_s,
        scales
    );
    (rate, cfg, about)
}
