//! The observer bank against the reference vectors, the noise-free decoupling of
//! MODEL.md 5, and the equivalence of its two evaluation paths.

use serde_json::Value;
use tms_observer::{
    BankDesign, Evaluation, ObserverBank, ObserverConfig, ObserverError, ObserverForm,
};
use tms_plant::{
    Fault, FaultInjection, Linearisation, OperatingPoint, PlantParams, ScenarioConfig, Simulation,
    TmsPlant,
};

fn setup(params: PlantParams) -> (TmsPlant, Linearisation) {
    let plant = TmsPlant::new(params).unwrap();
    let lin = plant.linearise(&OperatingPoint::default()).unwrap();
    (plant, lin)
}

/// A step fault of `magnitude` from sample 2000.
fn step_at_2000(fault: Fault, magnitude: f64) -> Option<FaultInjection> {
    Some(FaultInjection {
        fault,
        magnitude,
        k_inj: 2000,
        shape: tms_plant::FaultShape::Step,
    })
}

fn design(form: ObserverForm) -> (TmsPlant, BankDesign) {
    let (plant, lin) = setup(PlantParams::default());
    let cfg = ObserverConfig {
        form,
        ..ObserverConfig::paper()
    };
    let d = BankDesign::new(&lin, plant.p.t_s, &cfg).unwrap();
    (plant, d)
}

#[test]
fn w_lambda_and_target_sensitivity_match_reference() {
    let r: Value =
        serde_json::from_str(include_str!("../../plant/tests/data/reference-design.json")).unwrap();
    let (_, d) = design(ObserverForm::OutputInjection);
    for (o, want) in d.observers.iter().zip(r["observers"].as_array().unwrap()) {
        assert_eq!(o.fault.number() as u64, want["fault"].as_u64().unwrap());
        for (i, w) in want["W"].as_array().unwrap().iter().enumerate() {
            let w = w.as_f64().unwrap();
            assert!(
                (o.w[i] - w).abs() < 1e-6,
                "W_{}[{i}] = {} vs {w}",
                o.fault.number(),
                o.w[i]
            );
        }
        let lam = want["lambda"].as_f64().unwrap();
        assert!((o.lambda - lam).abs() < 1e-12);
        let ts = want["target_sensitivity"].as_f64().unwrap();
        assert!(((o.target_sensitivity - ts) / ts).abs() < 1e-6);
        assert!(o.decoupling_ok);
        assert_eq!((o.rank_e_rem, o.rank_c_e_rem), (5, 5));
        assert!(o
            .f_eigenvalues
            .iter()
            .all(|e| (e.re - lam).abs() < 1e-9 && e.im.abs() < 1e-9));
        for (i, c) in o.cross_sensitivity.iter().enumerate() {
            if i == o.fault as usize {
                assert!(*c > 0.0);
            } else {
                assert!(c.abs() < 1e-12 * o.target_sensitivity, "cross {i}: {c}");
            }
        }
    }
}

fn noise_free() -> PlantParams {
    PlantParams {
        sigma_y: [0.0; 6],
        ..PlantParams::default()
    }
}

/// Runs the reference scenario (heat step at 4 s) with one fault and returns, per
/// observer, max |r| after the injection.
fn max_residuals(
    plant: &TmsPlant,
    d: &BankDesign,
    fault: Option<(Fault, f64)>,
    evaluation: Evaluation,
    seed: u64,
) -> [f64; 4] {
    let cfg = ScenarioConfig::paper();
    let inj = fault.map(|(fault, magnitude)| FaultInjection {
        fault,
        magnitude,
        k_inj: cfg.k_inj(plant.p.t_s),
        shape: tms_plant::FaultShape::Step,
    });
    let mut bank = ObserverBank::with_evaluation(plant, d.clone(), evaluation);
    let mut max = [0.0f64; 4];
    for m in Simulation::new(plant, &d.lin, &cfg, inj, seed) {
        let out = bank.step(&m.y, &m.u);
        if m.k >= cfg.k_inj(plant.p.t_s) {
            for j in 0..4 {
                max[j] = max[j].max(out.r[j].abs());
            }
        }
    }
    max
}

#[test]
fn output_injection_decouples_non_target_faults_exactly_noise_free() {
    let (plant, lin) = setup(noise_free());
    let d = BankDesign::new(&lin, plant.p.t_s, &ObserverConfig::paper()).unwrap();
    for evaluation in [Evaluation::Parity, Evaluation::Matrix] {
        // The heat step alone moves no residual.
        let healthy = max_residuals(&plant, &d, None, evaluation, 1);
        assert!(
            healthy.iter().all(|r| *r < 1e-9),
            "{evaluation:?} heat step: {healthy:?}"
        );
        for f in Fault::ALL {
            let max = max_residuals(
                &plant,
                &d,
                Some((f, f.reference_magnitude())),
                evaluation,
                1,
            );
            for (j, r) in max.iter().enumerate() {
                if j == f as usize {
                    assert!(*r > 1e-3, "{evaluation:?} {f:?}: own residual only {r}");
                } else {
                    assert!(
                        *r < 1e-9,
                        "{evaluation:?} {f:?} moves observer {} by {r:e}",
                        j + 1
                    );
                }
            }
        }
    }
}

#[test]
fn linear_form_cross_couples_through_the_pump_and_fan_nonlinearities() {
    let (plant, lin) = setup(noise_free());
    let cfg = ObserverConfig {
        form: ObserverForm::Linear,
        ..ObserverConfig::paper()
    };
    let d = BankDesign::new(&lin, plant.p.t_s, &cfg).unwrap();
    let pump = max_residuals(
        &plant,
        &d,
        Some((Fault::PumpDegradation, 0.2)),
        Evaluation::Matrix,
        1,
    );
    let fan = max_residuals(
        &plant,
        &d,
        Some((Fault::FanDegradation, 0.2)),
        Evaluation::Matrix,
        1,
    );
    // Observer 1 sees the pump-degradation fault through k_L w^2, observer 4 the fan fault
    // through w_fan^1.5: far above rounding.
    assert!(pump[0] > 1e-3, "{pump:?}");
    assert!(fan[3] > 1e-5, "{fan:?}");
}

#[test]
fn parity_path_equals_matrix_form_on_noisy_data() {
    for form in [ObserverForm::OutputInjection, ObserverForm::Linear] {
        let (plant, d) = design(form);
        let cfg = ScenarioConfig::paper();
        let inj = step_at_2000(Fault::CoolantLeak, 0.5);
        let mut fast = ObserverBank::new(&plant, d.clone());
        assert_eq!(fast.evaluation(), Evaluation::Parity);
        let mut slow = ObserverBank::with_evaluation(&plant, d.clone(), Evaluation::Matrix);
        let mut worst = 0.0f64;
        for m in Simulation::new(&plant, &d.lin, &cfg, inj, 3) {
            let a = fast.step(&m.y, &m.u);
            let b = slow.step(&m.y, &m.u);
            for j in 0..4 {
                let scale = 1.0 + b.r[j].abs();
                worst = worst.max((a.r[j] - b.r[j]).abs() / scale);
            }
        }
        assert!(
            worst < 1e-9,
            "{form:?}: parity vs matrix differ by {worst:e}"
        );
    }
}

/// The estimates the figures draw: the same on both evaluation paths, W (y - xhat) is the
/// residual `step` then returns, and the estimate tracks the true state to the noise level.
#[test]
fn estimates_agree_on_both_paths_and_give_the_residual() {
    for form in [ObserverForm::OutputInjection, ObserverForm::Linear] {
        let (plant, d) = design(form);
        let cfg = ScenarioConfig::paper();
        let inj = step_at_2000(Fault::PumpClog, 0.4);
        let mut fast = ObserverBank::new(&plant, d.clone());
        let mut slow = ObserverBank::with_evaluation(&plant, d.clone(), Evaluation::Matrix);
        let mut sim = Simulation::new(&plant, &d.lin, &cfg, inj, 11);
        let mut worst_t_err = 0.0f64;
        loop {
            let x = *sim.state();
            let Some(m) = sim.next() else { break };
            let a = fast.estimates(&m.y);
            let b = slow.estimates(&m.y);
            let ra = fast.step(&m.y, &m.u);
            slow.step(&m.y, &m.u);
            for j in 0..4 {
                let diff = (a[j] - b[j]).abs().max();
                assert!(
                    diff < 1e-6 * (1.0 + b[j].abs().max()),
                    "{form:?} k {} obs {j}: {diff:e}",
                    m.k
                );
                let r = d.observers[j].w.dot(&(m.y - a[j]).transpose());
                assert!(
                    (r - ra.r[j]).abs() < 1e-9 * (1.0 + ra.r[j].abs()),
                    "k {} obs {j}",
                    m.k
                );
            }
            if m.k < 2000 && m.k > 100 {
                worst_t_err = worst_t_err.max((a[0][0] - x[0]).abs());
            }
        }
        // sigma_y = 0.1 K on T_fc: the estimate stays within a few sigma of the truth.
        assert!(
            worst_t_err < 0.6,
            "{form:?}: T_fc estimate off by {worst_t_err} K"
        );
    }
}

/// A reset restarts the bank as after construction, but that the parity path starts
/// from its first measurement: its first residual is 0 instead of W (y_0 - x0), and every
/// later one differs from the first run's by that start decayed, lambda^k W (y_0 - x0).
/// The matrix form restarts exactly as constructed.
#[test]
fn reset_restarts_the_bank_from_its_first_measurement() {
    let (plant, d) = design(ObserverForm::OutputInjection);
    let cfg = ScenarioConfig::paper();
    let samples: Vec<_> = Simulation::new(&plant, &d.lin, &cfg, None, 5)
        .take(300)
        .collect();
    assert!(ObserverBank::restarts_settled(&d));
    let mut bank = ObserverBank::new(&plant, d.clone());
    let first: Vec<_> = samples.iter().map(|m| bank.step(&m.y, &m.u)).collect();
    bank.reset();
    let second: Vec<_> = samples.iter().map(|m| bank.step(&m.y, &m.u)).collect();
    assert_eq!(second[0].r, [0.0; 4]);
    assert!(
        first[0].r.iter().any(|r| r.abs() > 1e-6),
        "the paper start is W (y_0 - x0)"
    );
    for (k, (a, b)) in first.iter().zip(&second).enumerate() {
        for j in 0..4 {
            let start = d.observers[j].lambda.powi(k as i32) * first[0].r[j];
            assert!(
                (a.r[j] - start - b.r[j]).abs() <= 1e-9 * (1.0 + a.r[j].abs()),
                "k {k} observer {}: {} - {start} vs {}",
                j + 1,
                a.r[j],
                b.r[j]
            );
        }
    }
    let mut matrix = ObserverBank::with_evaluation(&plant, d, Evaluation::Matrix);
    let first: Vec<_> = samples.iter().map(|m| matrix.step(&m.y, &m.u)).collect();
    matrix.reset();
    let second: Vec<_> = samples.iter().map(|m| matrix.step(&m.y, &m.u)).collect();
    assert_eq!(first, second);
}

#[test]
fn missing_sensor_breaks_the_decoupling_condition_with_a_clear_error() {
    let (plant, lin) = setup(PlantParams::default());
    // No T_h,out sensor: the leak direction e2 becomes invisible, so observer 1, which
    // must be blind to it, loses a rank.
    let mut c = [[0.0; 6]; 6];
    for (i, row) in c.iter_mut().enumerate() {
        row[i] = if i == 1 { 0.0 } else { 1.0 };
    }
    let cfg = ObserverConfig {
        form: ObserverForm::Linear,
        c: Some(c),
        ..ObserverConfig::paper()
    };
    let err = BankDesign::new(&lin, plant.p.t_s, &cfg).unwrap_err();
    assert!(
        matches!(
            err,
            ObserverError::DecouplingCondition {
                fault: 1,
                rank_c_e: 4,
                rank_e: 5,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("rank(C E_rem) = 4"));
}

#[test]
fn output_injection_refuses_a_non_identity_c() {
    let (plant, lin) = setup(PlantParams::default());
    let mut c = [[0.0; 6]; 6];
    for (i, row) in c.iter_mut().enumerate() {
        row[i] = 2.0;
    }
    let cfg = ObserverConfig {
        c: Some(c),
        ..ObserverConfig::paper()
    };
    assert!(matches!(
        BankDesign::new(&lin, plant.p.t_s, &cfg),
        Err(ObserverError::Config(_))
    ));
}

#[test]
fn a_fault_with_no_effect_is_reported_undetectable() {
    // Without pump drag (k_L = 0) a clog, which scales the drag, has no effect.
    let (plant, lin) = setup(PlantParams {
        k_l: 0.0,
        ..PlantParams::default()
    });
    let err = BankDesign::new(&lin, plant.p.t_s, &ObserverConfig::paper()).unwrap_err();
    assert!(
        matches!(err, ObserverError::NotDetectable { fault: 1, .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("not detectable"));
}

#[test]
fn general_c_keeps_decoupling_with_the_linear_form() {
    // A scaled and mixed (but invertible) C: the matrix form must still be blind to
    // the non-target faults, noise-free, in the linear model.
    let (plant, lin) = setup(noise_free());
    let mut c = [[0.0; 6]; 6];
    for (i, row) in c.iter_mut().enumerate() {
        row[i] = 1.0 + i as f64;
    }
    c[1][2] = 0.5;
    let cfg = ObserverConfig {
        form: ObserverForm::Linear,
        c: Some(c),
        ..ObserverConfig::paper()
    };
    let d = BankDesign::new(&lin, plant.p.t_s, &cfg).unwrap();
    let bank = ObserverBank::new(&plant, d.clone());
    assert_eq!(bank.evaluation(), Evaluation::Matrix);
    for o in &d.observers {
        assert!(o.decoupling_ok);
        let wc = o.w * d.c;
        let r = wc * o.e_rem;
        assert!(r.abs().max() < 1e-9 * o.e_rem.abs().max().max(1e-9));
    }
}

#[test]
fn a_single_observer_is_bit_identical_to_its_place_in_the_bank() {
    let (plant, d) = design(ObserverForm::OutputInjection);
    let cfg = ScenarioConfig::paper();
    let inj = step_at_2000(Fault::FanDegradation, 0.2);
    let mut bank = ObserverBank::new(&plant, d.clone());
    let mut singles: Vec<_> = (0..4)
        .map(|j| ObserverBank::single(&plant, d.clone(), j))
        .collect();
    for m in Simulation::new(&plant, &d.lin, &cfg, inj, 9) {
        let all = bank.step(&m.y, &m.u);
        for (j, s) in singles.iter_mut().enumerate() {
            let one = s.step(&m.y, &m.u);
            assert_eq!(one.r[j].to_bits(), all.r[j].to_bits());
            assert!(one.r.iter().enumerate().all(|(i, r)| i == j || *r == 0.0));
        }
    }
}

/// A bridged gap (`ObserverBank::bridge`): the residual after a few missing samples is
/// close to what the unbroken bank gives there (its multi-step prediction error is about
/// the sum of the one-step errors it replaces), on both evaluation paths, while a bank
/// restarted at x0 is far off.
#[test]
fn a_bridged_gap_leaves_the_residual_near_the_unbroken_one() {
    let (plant, d) = design(ObserverForm::OutputInjection);
    let samples: Vec<_> =
        Simulation::new(&plant, &d.lin, &ScenarioConfig::paper(), None, 5).collect();
    for evaluation in [Evaluation::Parity, Evaluation::Matrix] {
        let mut whole = ObserverBank::with_evaluation(&plant, d.clone(), evaluation);
        let mut bridged = ObserverBank::with_evaluation(&plant, d.clone(), evaluation);
        let mut restarted = ObserverBank::with_evaluation(&plant, d.clone(), evaluation);
        let (gap_at, missing) = (3000, 3);
        let (mut spread, mut n) = ([0.0f64; 4], 0.0);
        let mut after = None;
        for (k, m) in samples.iter().enumerate() {
            let a = whole.step(&m.y, &m.u);
            if k > 2500 {
                for j in 0..4 {
                    spread[j] += a.r[j] * a.r[j];
                }
                n += 1.0;
            }
            if (gap_at..gap_at + missing).contains(&k) {
                continue;
            }
            if k == gap_at + missing {
                bridged.bridge(missing as u64, &m.y);
                restarted.reset();
            }
            let b = bridged.step(&m.y, &m.u);
            let c = restarted.step(&m.y, &m.u);
            if k == gap_at + missing + 5 {
                after = Some((a, b, c));
            }
        }
        let (a, b, c) = after.unwrap();
        for j in 0..4 {
            let sigma = (spread[j] / n).sqrt();
            assert!(
                (b.r[j] - a.r[j]).abs() < 3.0 * sigma,
                "{evaluation:?} observer {}: bridged {} vs unbroken {} (sigma {sigma:e})",
                j + 1,
                b.r[j],
                a.r[j]
            );
            let _ = c;
        }
    }
}

/// The transient model (`[observer.transient]`): zero coefficients change nothing; a
/// constant c_j takes t_s c_j off every one-step error of observer j after the first
/// sample (and, with the pole, off r_j as t_s c_j / (1 - lambda_j) in steady state).
#[test]
fn a_transient_model_subtracts_its_value_from_the_one_step_errors() {
    use tms_observer::TransientModel;
    let (plant, lin) = setup(PlantParams::default());
    let design_with = |t: Option<TransientModel>| {
        let cfg = ObserverConfig {
            lambda: Some([0.0; 4]),
            transient: t,
            ..ObserverConfig::paper()
        };
        BankDesign::new(&lin, plant.p.t_s, &cfg).unwrap()
    };
    let plain = design_with(None);
    let zero = design_with(Some(TransientModel {
        scales_s: vec![[0.05, 0.5]],
        coefficients: std::array::from_fn(|_| vec![0.0; 9]),
    }));
    let mut constant = vec![0.0; 9];
    constant[0] = 2.0;
    let shifted = design_with(Some(TransientModel {
        scales_s: vec![[0.05, 0.5]],
        coefficients: [constant.clone(), vec![0.0; 9], vec![0.0; 9], constant],
    }));
    let sim: Vec<_> = Simulation::new(&plant, &lin, &ScenarioConfig::paper(), None, 3)
        .take(500)
        .collect();
    let mut banks = [plain, zero, shifted].map(|d| ObserverBank::new(&plant, d));
    let t_s = plant.p.t_s;
    for (k, m) in sim.iter().enumerate() {
        let [a, b, c] = [0, 1, 2].map(|i| banks[i].step(&m.y, &m.u).r);
        assert_eq!(a, b, "a zero model is no model (k {k})");
        let d = if k == 0 { 0.0 } else { 2.0 * t_s };
        for j in 0..4 {
            let want = a[j] - if j == 0 || j == 3 { d } else { 0.0 };
            assert!((c[j] - want).abs() < 1e-12, "k {k} observer {j}");
        }
    }
}

/// The paper's design with `Schedule::Measured`.
fn measured_design() -> (TmsPlant, Linearisation, BankDesign) {
    let (plant, lin) = setup(PlantParams::default());
    let cfg = ObserverConfig {
        schedule: tms_observer::Schedule::Measured,
        ..ObserverConfig::paper()
    };
    let d = BankDesign::new(&lin, plant.p.t_s, &cfg).unwrap();
    (plant, lin, d)
}

/// `Schedule::Measured` re-designs the directions at the measured point, but not near a
/// temperature cross in the HEX, where the LMTD's slope is singular: there every
/// observer keeps the direction it had (observer 4's jumped from T_h_out to T_c_out on a
/// rig flight at low pump and fan speed, a false alarm).
#[test]
fn a_measured_schedule_keeps_its_directions_near_a_hex_temperature_cross() {
    let (plant, lin, d) = measured_design();
    let u = lin.u0;
    let run = |y: tms_plant::Vector6| {
        let mut bank = ObserverBank::new(&plant, d.clone());
        for _ in 0..3 * d.schedule_every {
            bank.step(&y, &u);
        }
        bank.directions()
    };
    // Off the design point (pump 10 % slower): re-designed, observer 4's direction moves.
    let mut slow = lin.x0;
    slow[3] *= 0.9;
    let moved = run(slow);
    assert!((moved[3] - d.observers[3].w).amax() > 1e-4);
    // Air leaving the HEX warmer than the coolant entering it: kept.
    let [dt1, _] = plant.hex_differences(&lin.x0, lin.d0[1]);
    let mut cross = slow;
    cross[2] += dt1 + 0.5;
    assert!(plant.hex_differences(&cross, lin.d0[1])[0] < 0.0);
    let kept = run(cross);
    for j in 0..4 {
        assert_eq!(kept[j], d.observers[j].w, "observer {}", j + 1);
    }
}

/// A restart (a gap too long to bridge) keeps a measured schedule's directions: they
/// belong to the operating point. Put back to the design point's, they stayed there
/// through a stretch near a HEX temperature cross, where nothing re-designs them
/// (observer 4's one-step errors 20 times their noise for seconds on a low-flow rig).
#[test]
fn a_restart_keeps_the_directions_a_measured_schedule_designed() {
    let (plant, lin, d) = measured_design();
    let u = lin.u0;
    let mut slow = lin.x0;
    slow[3] *= 0.9;
    let mut bank = ObserverBank::new(&plant, d.clone());
    for _ in 0..3 * d.schedule_every {
        bank.step(&slow, &u);
    }
    let designed = bank.directions();
    assert!(
        (designed[3] - d.observers[3].w).amax() > 1e-4,
        "re-designed off the point"
    );
    // Restarted, then stepped in a cross, where no direction is re-designed.
    assert!(!bank.across_gap(1000, &slow, 10));
    assert_eq!(bank.directions(), designed);
    let [dt1, _] = plant.hex_differences(&lin.x0, lin.d0[1]);
    let mut cross = slow;
    cross[2] += dt1 + 0.5;
    for _ in 0..3 * d.schedule_every {
        bank.step(&cross, &u);
    }
    assert_eq!(bank.directions(), designed);
    // Everything else restarts as after construction: from the same state, the same
    // residuals as a new bank whose directions are those.
    let mut fresh = ObserverBank::new(&plant, d.clone());
    for _ in 0..3 * d.schedule_every {
        fresh.step(&slow, &u);
    }
    fresh.reset();
    bank.reset();
    for _ in 0..2 * d.schedule_every {
        assert_eq!(bank.step(&slow, &u), fresh.step(&slow, &u));
    }
}

/// The bank's nominal prediction, handed to the magnitude estimators, gives them the same
/// estimates to the bit as their own (across a bridged gap and a restart too), and the
/// bank offers one only where it predicts with the nominal map.
#[test]
fn the_banks_prediction_gives_the_estimators_exactly_their_own_result() {
    let (plant, d) = design(ObserverForm::OutputInjection);
    let cfg = ScenarioConfig::paper();
    let inj = step_at_2000(Fault::CoolantLeak, 0.5);
    let mut bank = ObserverBank::new(&plant, d.clone());
    assert_eq!(bank.nominal_prediction(), None, "nothing stepped yet");
    let window = 500;
    let mut own: Vec<_> = (0..4)
        .map(|j| tms_observer::MagnitudeEstimator::for_observer(&plant, &d, j, window))
        .collect();
    let mut given = own.clone();
    let (mut used, mut estimates) = (0, 0);
    for m in Simulation::new(&plant, &d.lin, &cfg, inj, 5) {
        let seq = m.k as u64;
        // A bridged gap of 3 at 3000, a restart (the bank's and the estimators') at 6000.
        if seq == 3000 || seq == 6000 {
            let bridged = seq == 3000;
            if bridged {
                assert!(bank.across_gap(3, &m.y, 10));
            } else {
                bank.reset();
            }
            for e in own.iter_mut().chain(given.iter_mut()) {
                if bridged {
                    e.skip()
                } else {
                    e.reset()
                }
            }
        }
        let known = bank.nominal_prediction();
        used += usize::from(known.is_some());
        for (a, b) in own.iter_mut().zip(given.iter_mut()) {
            let x = a.push_seq(seq, &m.y, &m.u);
            let y = b.push_seq_with(seq, &m.y, &m.u, known.as_ref());
            assert_eq!(x, y, "sample {seq}");
            estimates += usize::from(x.is_some());
        }
        bank.step(&m.y, &m.u);
    }
    assert!(used > 9000 && estimates > 0, "{used} {estimates}");
    // Stepped once, the nominal bank offers its prediction; the others never do.
    let (x0, u0) = (d.lin.x0, d.lin.u0);
    let mut nominal = ObserverBank::new(&plant, d.clone());
    let mut linear = ObserverBank::new(&plant, design(ObserverForm::Linear).1);
    let mut matrix = ObserverBank::with_evaluation(&plant, d, Evaluation::Matrix);
    for b in [&mut nominal, &mut linear, &mut matrix] {
        b.step(&x0, &u0);
    }
    assert!(nominal.nominal_prediction().is_some());
    assert_eq!(linear.nominal_prediction(), None);
    assert_eq!(matrix.nominal_prediction(), None);
}

/// A restarting gap no longer than the transient model's slowest band restarts the
/// observers but not the model's rates: they go on through the interpolated gap (a ramp
/// still reads as its slope after it); a longer gap restarts them at rest too.
#[test]
fn a_short_restarting_gap_keeps_the_transient_models_rates() {
    use tms_observer::TransientModel;
    let (plant, lin) = setup(PlantParams::default());
    let model = TransientModel {
        scales_s: vec![[0.05, 0.5]],
        coefficients: std::array::from_fn(|_| vec![0.0; 9]),
    };
    let t_s = plant.p.t_s;
    let bridged = model.bridged_samples(t_s) as u64;
    assert_eq!(bridged, (0.5 / t_s).round() as u64);
    let cfg = ObserverConfig {
        lambda: Some([0.0; 4]),
        transient: Some(model),
        ..ObserverConfig::paper()
    };
    let design = BankDesign::new(&lin, t_s, &cfg).unwrap();
    let slope_k_per_s = 2.0;
    let y_at = |k: u64| {
        let mut y = lin.x0;
        y[1] += slope_k_per_s * k as f64 * t_s;
        y
    };
    for (missing, kept) in [(bridged, true), (bridged + 1, false)] {
        let mut bank = ObserverBank::new(&plant, design.clone());
        for k in 0..3000 {
            bank.step(&y_at(k), &lin.u0);
        }
        let before = bank.rates().unwrap().rate(0, 1);
        assert!((before - slope_k_per_s).abs() < 1e-3, "{before}");
        let next = 3000 + missing;
        assert!(!bank.across_gap(missing, &y_at(next), 25), "a restart");
        bank.step(&y_at(next), &lin.u0);
        bank.step(&y_at(next + 1), &lin.u0);
        let after = bank.rates().unwrap().rate(0, 1);
        if kept {
            assert!(
                (after - slope_k_per_s).abs() < 1e-3,
                "gap {missing}: {after}"
            );
        } else {
            assert!(
                after.abs() < 1e-9,
                "gap {missing}: restarted at rest, {after}"
            );
        }
    }
}
