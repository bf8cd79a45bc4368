//! The simulator as a real rig: the reference scenario unchanged by default, and each
//! rig option (output rate, continuous plant, mismatch, sensors, heat walk, command
//! steps, validation, the `deploy/rig.toml` preset) doing what it says.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;
use std::collections::BTreeMap;
use tms_plant::{
    Fault, FaultInjection, Linearisation, Measurement, OperatingPoint, PiController,
    PlantIntegrator, PlantMismatch, PlantParams, ScenarioConfig, SensorConfig, Simulation,
    TmsPlant, Vector2, Vector4, Vector6, PHYSICAL,
};

fn setup(p: PlantParams) -> (TmsPlant, Linearisation) {
    let plant = TmsPlant::new(p).unwrap();
    let lin = plant.linearise(&OperatingPoint::default()).unwrap();
    (plant, lin)
}

/// The reference plant without sensor noise (the sensor effects alone are seen).
fn quiet() -> (TmsPlant, Linearisation) {
    setup(PlantParams {
        sigma_y: [0.0; 6],
        ..PlantParams::default()
    })
}

fn run(cfg: &ScenarioConfig, fault: Option<FaultInjection>, seed: u64) -> Vec<Measurement> {
    let (plant, lin) = setup(PlantParams::default());
    Simulation::new(&plant, &lin, cfg, fault, seed).collect()
}

/// The continuous plant at `rate_hz`.
fn continuous(rate_hz: f64) -> ScenarioConfig {
    ScenarioConfig {
        rate_hz: Some(rate_hz),
        integrator: PlantIntegrator::Continuous,
        ..ScenarioConfig::paper()
    }
}

/// The true state after `t` seconds (the state of the sample at t).
fn state_at(sim: &mut Simulation, t: f64) -> Vector6 {
    let n = ScenarioConfig::sample_of(t, sim.sample_time_s());
    sim.by_ref().take(n).for_each(drop);
    *sim.state()
}

/// The reference scenario as it was before the rig options: forward Euler at t_s,
/// white noise drawn six per sample from the seed's stream, commands at u0.
#[test]
fn the_paper_scenario_is_the_plain_euler_loop_bit_for_bit() {
    let (plant, lin) = setup(PlantParams::default());
    let fault = FaultInjection::step(Fault::PumpClog, 0.4, 2000);
    let got: Vec<_> =
        Simulation::new(&plant, &lin, &ScenarioConfig::paper(), Some(fault), 3).collect();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
    let mut x = lin.x0;
    let mut want = Vec::new();
    for k in 0..10_000 {
        let mut y = x;
        for i in 0..6 {
            let n: f64 = StandardNormal.sample(&mut rng);
            y[i] += plant.p.sigma_y[i] * n;
        }
        let d = lin.d0
            + if k >= 2000 {
                Vector2::new(50e3, 0.0)
            } else {
                Vector2::zeros()
            };
        let f = Vector4::new(if k >= 2000 { 0.4 } else { 0.0 }, 0.0, 0.0, 0.0);
        x = plant.step(&x, &lin.u0, &d, &f);
        want.push(Measurement {
            k,
            t_s: k as f64 * 0.002,
            y,
            u: lin.u0,
        });
    }
    assert_eq!(got, want);
    let cfg = ScenarioConfig::paper();
    assert_eq!(
        (
            cfg.n_samples(0.002),
            cfg.heat_step_k(0.002),
            cfg.k_inj(0.002)
        ),
        (10_000, 2000, 2000)
    );
    assert_eq!(cfg.output_t_s(0.002), 0.002);
}

#[test]
fn output_rate_sets_the_grid() {
    let (plant, lin) = setup(PlantParams::default());
    let sim = Simulation::new(&plant, &lin, &continuous(200.0), None, 1);
    assert_eq!((sim.sample_time_s(), sim.n_samples()), (0.005, 4000));
    assert_eq!(sim.size_hint(), (4000, Some(4000)));
    let m: Vec<_> = sim.collect();
    assert_eq!(m.len(), 4000);
    for (i, s) in m.iter().enumerate() {
        assert_eq!(s.k, i);
        assert!(
            (s.t_s - i as f64 * 0.005).abs() < 1e-12,
            "{} at k = {i}",
            s.t_s
        );
    }
}

/// The continuous plant's state at 10 s does not depend on the output rate (the heat
/// step at 4 s, a fault at 5 s and a command step at 6 s fall on every grid), while the
/// Euler plant's at the design's rate is visibly off it.
#[test]
fn continuous_plant_is_independent_of_the_output_rate() {
    let (plant, lin) = setup(PlantParams::default());
    let at = |cfg: &ScenarioConfig| {
        let t_s = cfg.output_t_s(plant.p.t_s);
        let leak =
            FaultInjection::step(Fault::CoolantLeak, 0.3, ScenarioConfig::sample_of(5.0, t_s));
        let mut sim = Simulation::new(&plant, &lin, cfg, Some(leak), 2);
        state_at(&mut sim, 10.0)
    };
    let with_step = |c: ScenarioConfig| ScenarioConfig {
        command_steps: vec![[6.0, 0.7, 0.65]],
        ..c
    };
    let reference = at(&with_step(continuous(1000.0)));
    for rate in [100.0, 200.0, 500.0] {
        let x = at(&with_step(continuous(rate)));
        for i in 0..6 {
            let err = (x[i] - reference[i]).abs() / reference[i].abs();
            assert!(
                err < 1e-9,
                "{rate} Hz: x[{i}] {} vs {} (rel {err:e})",
                x[i],
                reference[i]
            );
        }
    }
    let euler = at(&with_step(ScenarioConfig::paper()));
    let off = (0..6)
        .map(|i| ((euler[i] - reference[i]) / reference[i]).abs())
        .fold(0.0, f64::max);
    assert!(
        off > 1e-6,
        "the Euler plant matches the continuous one: {off:e}"
    );
}

fn gaps(m: &[Measurement]) -> Vec<(usize, usize)> {
    m.windows(2)
        .filter(|w| w[1].k != w[0].k + 1)
        .map(|w| (w[0].k, w[1].k - w[0].k))
        .collect()
}

/// One loss of drop_burst samples every 2 s, and the rest of the run untouched (a loss
/// is the recording's: the plant and the noise go on).
#[test]
fn periodic_drops_skip_drop_burst_samples_every_drop_every_s() {
    let mut cfg = ScenarioConfig::paper();
    let all = run(&cfg, None, 4);
    cfg.sensors.drop_every_s = 2.0;
    cfg.sensors.drop_burst = 3;
    let sim = Simulation::new(
        &setup(PlantParams::default()).0,
        &setup(PlantParams::default()).1,
        &cfg,
        None,
        4,
    );
    assert_eq!(sim.size_hint(), (0, Some(10_000)));
    let kept: Vec<_> = sim.collect();
    let g = gaps(&kept);
    assert_eq!(g.len(), 9, "{g:?}");
    for (i, (k, jump)) in g.iter().enumerate() {
        assert_eq!((*k, *jump), (1000 * (i + 1) - 1, 4));
    }
    assert_eq!(kept.len(), 10_000 - 27);
    let expected: Vec<_> = all
        .into_iter()
        .filter(|m| kept.iter().any(|k| k.k == m.k))
        .collect();
    assert_eq!(kept, expected);
}

#[test]
fn random_drops_are_seeded_and_about_as_frequent_as_asked() {
    let mut cfg = ScenarioConfig::paper();
    cfg.sensors.drop_probability = 0.01;
    cfg.sensors.drop_burst = 2;
    let a = run(&cfg, None, 5);
    assert_eq!(a, run(&cfg, None, 5));
    assert_ne!(a, run(&cfg, None, 6));
    let lost = 10_000 - a.len();
    // Each kept sample starts a loss of 2 with p = 0.01: ~2 % lost.
    assert!((120..=280).contains(&lost), "{lost} lost");
    assert!(
        gaps(&a).iter().all(|(_, j)| j % 2 == 1),
        "bursts of 2: jumps of 3, 5, ..."
    );
}

/// The clock's jitter moves the stamps, not the samples.
#[test]
fn jitter_moves_timestamps_within_the_bound_and_keeps_them_ordered() {
    let mut cfg = continuous(200.0);
    let plain = run(&cfg, None, 8);
    cfg.sensors.jitter_s = 0.001;
    let m = run(&cfg, None, 8);
    let t_s = 0.005;
    let err: Vec<f64> = m.iter().map(|s| s.t_s - s.k as f64 * t_s).collect();
    assert!(err.iter().all(|e| e.abs() <= 0.4 * t_s + 1e-12));
    assert!(m.windows(2).all(|w| w[1].t_s > w[0].t_s));
    let std = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt();
    // N(0, 1 ms) clipped at 2 ms: std 0.96 ms.
    assert!((0.00092..0.001).contains(&std), "jitter std {std}");
    for (a, b) in m.iter().zip(&plain) {
        assert_eq!((a.k, a.y, a.u), (b.k, b.y, b.u));
    }
}

#[test]
fn quantised_channels_are_multiples_of_their_quantum() {
    let q = [0.01, 0.02, 0.05, 1.0, 0.01, 2.0];
    let mut cfg = ScenarioConfig::flight();
    cfg.sensors.quantum = q;
    cfg.sensors.colored_sigma = [0.05; 6];
    let m = run(
        &cfg,
        Some(FaultInjection::step(Fault::FanDegradation, 0.2, 3000)),
        9,
    );
    for s in &m {
        for i in 0..6 {
            let r = s.y[i] / q[i];
            assert!(
                (r - r.round()).abs() < 1e-6,
                "y[{i}] = {} at k = {}",
                s.y[i],
                s.k
            );
        }
    }
    // Quantised, not constant: T_fc moves over the run.
    assert!(m.iter().any(|s| (s.y[0] - m[0].y[0]).abs() > 0.5));
}

/// Time at which T_fc measured first exceeds `level`.
fn crossing(m: &[Measurement], level: f64) -> f64 {
    m.iter()
        .find(|s| s.y[0] >= level)
        .expect("level reached")
        .t_s
}

/// A lagged T_fc sensor sees the heat step's rise later by about its time constant.
#[test]
fn lagged_sensor_sees_the_heat_step_later_by_its_time_constant() {
    let (plant, lin) = quiet();
    let mut cfg = continuous(100.0);
    cfg.duration_s = 60.0;
    let ideal: Vec<_> = Simulation::new(&plant, &lin, &cfg, None, 1).collect();
    let lag_s = 1.0;
    cfg.sensors.lag_s[0] = lag_s;
    let lagged: Vec<_> = Simulation::new(&plant, &lin, &cfg, None, 1).collect();
    let x0 = lin.x0[0];
    let rise = ideal.last().unwrap().y[0] - x0;
    assert!(rise > 1.0, "the heat step moves T_fc: {rise}");
    let level = x0 + 0.63 * rise;
    let delay = crossing(&lagged, level) - crossing(&ideal, level);
    assert!(
        (delay - lag_s).abs() < 0.2 * lag_s,
        "63 % rise delayed by {delay} s"
    );
    assert_eq!(lagged[0].y, ideal[0].y, "the sensor starts settled");
}

/// Coloured noise alone (sigma_y = 0): y - x is the AR(1) noise.
fn colored_noise(rate_hz: f64, sigma: f64, tau: f64) -> Vec<f64> {
    let (plant, lin) = quiet();
    let mut cfg = continuous(rate_hz);
    cfg.duration_s = 60.0;
    cfg.sensors.colored_sigma[1] = sigma;
    cfg.sensors.colored_tau_s = tau;
    let mut sim = Simulation::new(&plant, &lin, &cfg, None, 11);
    let mut e = Vec::new();
    loop {
        let x = *sim.state();
        let Some(m) = sim.next() else { break };
        e.push(m.y[1] - x[1]);
        assert_eq!(m.y[0], x[0], "other channels untouched");
    }
    e
}

#[test]
fn colored_noise_has_its_sigma_and_correlation_time_at_any_rate() {
    let (sigma, tau) = (0.2, 0.05);
    for rate in [100.0, 1000.0] {
        let e = colored_noise(rate, sigma, tau);
        let n = e.len() as f64;
        let mean = e.iter().sum::<f64>() / n;
        let var = e.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let lag1 = e
            .windows(2)
            .map(|w| (w[0] - mean) * (w[1] - mean))
            .sum::<f64>()
            / (n - 1.0)
            / var;
        let rho = (-1.0 / rate / tau).exp();
        assert!(
            (var.sqrt() / sigma - 1.0).abs() < 0.1,
            "{rate} Hz: std {}",
            var.sqrt()
        );
        assert!(
            (lag1 - rho).abs() < 0.03,
            "{rate} Hz: lag-1 {lag1} vs {rho}"
        );
    }
}

#[test]
fn mismatch_scale_names_an_unknown_key_and_a_bad_factor() {
    let bad = |key: &str, v: f64| PlantMismatch {
        scale: BTreeMap::from([(key.to_string(), v)]),
        ..PlantMismatch::default()
    };
    let e = bad("k_ll", 1.05).validate().unwrap_err().to_string();
    assert!(e.contains("`k_ll`") && e.contains("k_l,"), "{e}");
    let e = bad("t_s", 2.0)
        .apply(&PlantParams::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("`t_s`"), "{e}");
    for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = bad("j_pump", v).validate().unwrap_err().to_string();
        assert!(e.contains("mismatch.scale.j_pump"), "{e}");
    }
    let cfg = ScenarioConfig {
        mismatch: bad("k_ll", 1.05),
        ..ScenarioConfig::paper()
    };
    assert!(cfg.validate().unwrap_err().to_string().contains("k_ll"));
}

/// Every physical [plant] key can be scaled, and only those.
#[test]
fn every_physical_parameter_can_be_scaled() {
    let v = serde_json::to_value(PlantParams::default()).unwrap();
    let mut keys: Vec<_> = v.as_object().unwrap().keys().cloned().collect();
    keys.retain(|k| k != "t_s" && k != "sigma_y");
    let mut physical: Vec<_> = PHYSICAL.iter().map(|s| s.to_string()).collect();
    keys.sort();
    physical.sort();
    assert_eq!(keys, physical);
    for key in PHYSICAL {
        let m = PlantMismatch {
            scale: BTreeMap::from([(key.to_string(), 1.5)]),
            ..PlantMismatch::default()
        };
        let mut p = PlantParams::default();
        let before = *p.physical_mut(key).unwrap();
        let mut q = m.apply(&p).unwrap();
        assert_eq!(*q.physical_mut(key).unwrap(), 1.5 * before, "{key}");
        *q.physical_mut(key).unwrap() = before;
        *p.physical_mut(key).unwrap() = before;
        assert_eq!(q, p, "{key}: only that parameter moves");
    }
}

/// More pump drag: the mismatched plant starts at its own, slower pump equilibrium.
#[test]
fn k_l_scale_changes_the_equilibrium_pump_speed() {
    let (plant, lin) = setup(PlantParams::default());
    let mut cfg = ScenarioConfig::paper();
    cfg.mismatch.scale.insert("k_l".into(), 1.05);
    let sim = Simulation::new(&plant, &lin, &cfg, None, 0);
    let w = sim.state()[3];
    assert!(w < lin.x0[3] * 0.995, "w_pump {w} vs design {}", lin.x0[3]);
    let scaled = TmsPlant::new(cfg.mismatch.apply(&plant.p).unwrap()).unwrap();
    let x = scaled.equilibrium(&lin.u0, &lin.d0).unwrap();
    assert_eq!(*sim.state(), x);
    // Started at equilibrium: w_pump (noise-free channel) holds until the heat step.
    let m: Vec<_> = Simulation::new(&plant, &lin, &cfg, None, 0)
        .take(1000)
        .collect();
    assert!(m.iter().all(|s| (s.y[3] - w).abs() < 1e-9 * w));
}

/// The old keys still act, exactly as the same factor in `scale`.
#[test]
fn ua_scale_is_the_same_as_its_scale_entry() {
    let by_field = ScenarioConfig {
        mismatch: PlantMismatch {
            ua_scale: 0.9,
            ..PlantMismatch::default()
        },
        ..ScenarioConfig::paper()
    };
    let mut by_key = ScenarioConfig::paper();
    by_key.mismatch.scale.insert("ua_w_per_k".into(), 0.9);
    let a = run(&by_field, None, 1);
    assert_eq!(a, run(&by_key, None, 1));
    assert_ne!(a, run(&ScenarioConfig::paper(), None, 1));
}

#[test]
fn command_steps_set_the_commands_from_their_time() {
    let mut cfg = ScenarioConfig {
        command_steps: vec![[6.0, 0.7, 0.75], [8.0, 0.7, 0.6]],
        ..ScenarioConfig::paper()
    };
    let m = run(&cfg, None, 1);
    let u0 = Vector2::new(0.8, 0.75);
    assert!(m[..3000].iter().all(|s| s.u == u0));
    assert!(m[3000..4000].iter().all(|s| s.u == Vector2::new(0.7, 0.75)));
    assert!(m[4000..].iter().all(|s| s.u == Vector2::new(0.7, 0.6)));
    // With the controller, the step from u0 is added to its output.
    cfg.controller = Some(PiController::default());
    let stepped = run(&cfg, None, 1);
    cfg.command_steps.clear();
    let pi = run(&cfg, None, 1);
    assert_eq!(stepped[..3000], pi[..3000]);
    let du = stepped[3000].u - pi[3000].u;
    assert!((du - Vector2::new(-0.1, 0.0)).norm() < 1e-12, "{du}");
}

#[test]
fn heat_walk_is_seeded_and_leaves_the_sensor_noise_alone() {
    let cfg = ScenarioConfig {
        heat_walk_w_per_sqrt_s: [2000.0, 100.0],
        ..ScenarioConfig::paper()
    };
    let a = run(&cfg, None, 21);
    assert_eq!(a, run(&cfg, None, 21));
    assert_ne!(a, run(&cfg, None, 22));
    let still = run(&ScenarioConfig::paper(), None, 21);
    assert_eq!(
        a[..2],
        still[..2],
        "same white noise, the walk acts from the first step on"
    );
    assert_ne!(a[9999].y, still[9999].y);
}

/// The walk's variance after 1 s is sigma^2 t at 100 Hz and at 1000 Hz.
#[test]
fn heat_walk_scales_with_the_square_root_of_time_at_any_rate() {
    let (plant, lin) = setup(PlantParams::default());
    let sigma = 1000.0;
    for rate in [100.0, 1000.0] {
        let cfg = ScenarioConfig {
            rate_hz: Some(rate),
            duration_s: 2.0,
            inject_at_s: 1.0,
            heat_walk_w_per_sqrt_s: [sigma, 0.0],
            ..ScenarioConfig::paper()
        };
        let seeds = 400;
        let var = (0..seeds)
            .map(|seed| {
                let mut sim = Simulation::new(&plant, &lin, &cfg, None, seed);
                state_at(&mut sim, 1.0);
                assert_eq!(sim.heat_walk()[1], 0.0);
                sim.heat_walk()[0].powi(2)
            })
            .sum::<f64>()
            / seeds as f64;
        assert!(
            (var / sigma.powi(2) - 1.0).abs() < 0.25,
            "{rate} Hz: var {var}"
        );
    }
}

#[test]
fn validate_errors_name_the_key_and_the_value() {
    type Edit = fn(&mut ScenarioConfig);
    let cases: [(Edit, &str); 13] = [
        (|c| c.duration_s = 0.0, "duration_s = 0.0"),
        (|c| c.inject_at_s = 0.0, "inject_at_s = 0.0"),
        (|c| c.heat_step_s = f64::NAN, "heat_step_s = NaN"),
        (|c| c.rate_hz = Some(5.0), "rate_hz = 5.0"),
        (|c| c.rate_hz = Some(50_000.0), "rate_hz = 50000.0"),
        (
            |c| c.heat_profile = vec![[1.0, 0.0, 0.0], [0.5, 1.0, 0.0]],
            "heat_profile",
        ),
        (|c| c.command_steps = vec![[1.0, 1.5, 0.5]], "command_steps"),
        (
            |c| c.heat_walk_w_per_sqrt_s = [-1.0, 0.0],
            "heat_walk_w_per_sqrt_s",
        ),
        (|c| c.continuous_step_s = 0.0, "continuous_step_s = 0.0"),
        (|c| c.sensors.lag_s[2] = -0.5, "sensors.lag_s[2] = -0.5"),
        (
            |c| c.sensors.drop_probability = 1.0,
            "sensors.drop_probability = 1.0",
        ),
        (|c| c.sensors.drop_burst = 0, "sensors.drop_burst = 0"),
        (
            |c| {
                c.controller = Some(PiController {
                    u_min: 1.0,
                    ..PiController::default()
                })
            },
            "controller.u_min = 1.0",
        ),
    ];
    for (edit, key) in cases {
        let mut c = ScenarioConfig::paper();
        edit(&mut c);
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.starts_with("[scenario] ") && e.contains(key),
            "{key}: {e}"
        );
    }
}

#[test]
fn grid_checks_need_the_design_rate() {
    for c in [
        ScenarioConfig::paper(),
        ScenarioConfig::flight(),
        ScenarioConfig::rig(),
    ] {
        c.validate_for(0.002).unwrap();
    }
    // On the grid: an onset rounding to sample 0, periodic losses back to back.
    let mut c = ScenarioConfig {
        inject_at_s: 0.0009,
        ..ScenarioConfig::paper()
    };
    c.validate().unwrap();
    assert!(c
        .validate_for(0.002)
        .unwrap_err()
        .to_string()
        .contains("inject_at_s"));
    c.inject_at_s = 4.0;
    c.sensors.drop_every_s = 0.004;
    c.sensors.drop_burst = 2;
    assert!(c
        .validate_for(0.002)
        .unwrap_err()
        .to_string()
        .contains("sensors.drop_every_s"));
}

#[derive(Debug, serde::Deserialize)]
struct File {
    scenario: ScenarioConfig,
}

#[test]
fn deploy_rig_toml_is_the_rig_preset() {
    let f: File = toml::from_str(include_str!("../../../../deploy/rig.toml")).unwrap();
    assert_eq!(f.scenario, ScenarioConfig::rig());
    let again: ScenarioConfig =
        toml::from_str(&toml::to_string(&ScenarioConfig::rig()).unwrap()).unwrap();
    assert_eq!(again, ScenarioConfig::rig());
    let typo = "[scenario.sensors]\nlag = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n";
    assert!(toml::from_str::<File>(typo)
        .unwrap_err()
        .to_string()
        .contains("lag"));
}

/// The rig runs: 200 Hz for 20 s less the loss at 10 s, quantised, near the design's x0.
#[test]
fn rig_preset_runs_as_a_rig() {
    let cfg = ScenarioConfig::rig();
    assert_eq!(cfg.sensors, SensorConfig::rig());
    let (plant, lin) = setup(PlantParams::default());
    let m: Vec<_> = Simulation::new(&plant, &lin, &cfg, None, 3).collect();
    assert_eq!(m.len(), 3999);
    assert_eq!(gaps(&m), vec![(1999, 2)]);
    assert!(m.iter().all(|s| s.y.iter().all(|v| v.is_finite())));
    for s in &m {
        let r = s.y[0] / 0.01;
        assert!((r - r.round()).abs() < 1e-6);
        assert!((s.t_s - s.k as f64 * 0.005).abs() <= 0.002);
    }
    // Its own equilibrium: UA -6 % runs the stack ~2 K warmer, k_l +5 % the pump 1 % slower.
    let dt = m[0].y[0] - lin.x0[0];
    assert!((1.0..4.0).contains(&dt), "T_fc {dt} K off x0");
    assert_ne!(m[0].y[3], lin.x0[3], "the rig's pump is not the design's");
}

#[test]
fn error_messages_read_as_the_config_key() {
    let mut c = ScenarioConfig::rig();
    c.controller.as_mut().unwrap().ki_per_k_s[1] = -0.1;
    assert_eq!(
        c.validate().unwrap_err().to_string(),
        "[scenario] controller.ki_per_k_s = [0.02, -0.1]: gains must be finite and >= 0"
    );
    let mut c = ScenarioConfig::paper();
    c.mismatch.scale.insert("k_ll".into(), 1.05);
    let e = c.validate().unwrap_err().to_string();
    assert!(
        e.starts_with("[scenario.mismatch.scale] `k_ll` is not a physical plant parameter; one of: c_th_fc_j_per_k, "),
        "{e}"
    );
}

#[test]
fn the_steady_energy_balance_gives_the_conditioning_heat_of_an_equilibrium() {
    let (plant, lin) = setup(PlantParams::default());
    for d in [[100e3, 10e3], [70e3, 7e3], [150e3, 13e3]] {
        let x = plant
            .equilibrium(&lin.u0, &Vector2::from(d))
            .expect("an equilibrium");
        let q = plant.conditioning_heat_w(&x);
        assert!((q / d[1] - 1.0).abs() < 1e-6, "{q} for {d:?}");
    }
}

/// A design point d0 moved (as commissioning moves it to a recording's heat) with the
/// profile shifted back by as much simulates the same rig: the same start, the same
/// disturbances, the same measurements.
#[test]
fn a_shifted_design_point_with_its_profile_shifted_back_simulates_the_same_rig() {
    let (plant, lin) = setup(PlantParams::default());
    let mut cfg = ScenarioConfig::rig();
    cfg.duration_s = 20.0;
    let a: Vec<Measurement> = Simulation::new(&plant, &lin, &cfg, None, 3).collect();
    let shift = -2.5e3;
    let op = OperatingPoint {
        d0_w: [100e3, 10e3 + shift],
        ..OperatingPoint::default()
    };
    let moved = plant.linearise(&op).unwrap();
    let mut shifted = cfg.clone();
    for p in &mut shifted.heat_profile {
        p[2] -= shift;
    }
    let b: Vec<Measurement> = Simulation::new(&plant, &moved, &shifted, None, 3).collect();
    assert_eq!(a.len(), b.len());
    let worst = a
        .iter()
        .zip(&b)
        .map(|(a, b)| (a.y - b.y).amax())
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "largest difference {worst}");
    // Unshifted, the rig is another one.
    let c: Vec<Measurement> = Simulation::new(&plant, &moved, &cfg, None, 3).collect();
    let apart = a
        .iter()
        .zip(&c)
        .map(|(a, c)| (a.y - c.y).amax())
        .fold(0.0, f64::max);
    assert!(apart > 0.1, "{apart}");
}
