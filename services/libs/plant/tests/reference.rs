//! The plant against the independent implementation's test vectors
//! (`data/reference-design.json`, a copy of shared/spec/reference-design.json) and
//! against central finite differences.

use serde_json::Value;
use tms_plant::{Discretisation, OperatingPoint, PlantParams, TmsPlant, Vector2, Vector4, Vector6};

fn reference() -> Value {
    serde_json::from_str(include_str!("data/reference-design.json")).unwrap()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

fn assert_close(name: &str, got: f64, want: f64, scale: f64) {
    let tol = 1e-6 * scale.max(want.abs()) + 1e-15;
    assert!(
        (got - want).abs() <= tol,
        "{name}: got {got:e}, want {want:e} (tol {tol:e})"
    );
}

fn plant() -> TmsPlant {
    TmsPlant::new(PlantParams::default()).unwrap()
}

#[test]
fn equilibrium_matches_reference_and_is_a_fixed_point_of_g() {
    let p = plant();
    let lin = p.linearise(&OperatingPoint::default()).unwrap();
    let r = reference();
    for (i, want) in r["x0"].as_array().unwrap().iter().enumerate() {
        assert_close(&format!("x0[{i}]"), lin.x0[i], want.as_f64().unwrap(), 0.0);
    }
    let g = p.step(&lin.x0, &lin.u0, &lin.d0, &Vector4::zeros());
    for i in 0..6 {
        assert!((g[i] - lin.x0[i]).abs() < 1e-9 * (1.0 + lin.x0[i].abs()));
    }
    // The spec's four-significant-digit check values.
    let expect = [353.1, 343.7, 320.4, 600.0, 32.60, 300.0];
    for i in 0..6 {
        assert!(
            ((lin.x0[i] - expect[i]) / expect[i]).abs() < 5e-4,
            "x0[{i}]"
        );
    }
}

#[test]
fn jacobians_match_reference_vectors() {
    let p = plant();
    let lin = p.linearise(&OperatingPoint::default()).unwrap();
    let r = reference();
    let check = |name: &str, m: &dyn Fn(usize, usize) -> f64, want: Vec<Vec<f64>>| {
        let scale = want.iter().flatten().fold(0.0f64, |a, b| a.max(b.abs()));
        for (i, row) in want.iter().enumerate() {
            for (j, w) in row.iter().enumerate() {
                assert_close(&format!("{name}[{i},{j}]"), m(i, j), *w, 1e-3 * scale);
            }
        }
    };
    check("A", &|i, j| lin.a[(i, j)], rows(&r["A"]));
    check("B", &|i, j| lin.b[(i, j)], rows(&r["B"]));
    check("E_d", &|i, j| lin.e_d[(i, j)], rows(&r["E_d"]));
    check("E_f", &|i, j| lin.e_f[(i, j)], rows(&r["E_f"]));
}

/// Central differences of g in every argument, at x0 and at a state away from it
/// (with a fault present, so the fault-dependent entries are exercised too).
#[test]
fn analytic_jacobians_match_central_differences() {
    check_jacobians(Discretisation::EULER);
}

/// The RK4 map's chain-rule Jacobians (the design of observers for a continuous plant)
/// against central differences of the RK4 map itself.
#[test]
fn rk4_jacobians_match_central_differences_of_the_rk4_map() {
    check_jacobians(Discretisation::rk4(1));
    check_jacobians(Discretisation::rk4(4));
}

fn check_jacobians(disc: Discretisation) {
    let p = plant();
    let lin = p.linearise(&OperatingPoint::default()).unwrap();
    let away = (
        lin.x0 + Vector6::new(3.0, -2.0, 1.5, -40.0, 2.0, 25.0),
        Vector2::new(0.7, 0.6),
        Vector2::new(130e3, 8e3),
        Vector4::new(0.1, 0.05, 0.15, 0.2),
    );
    for (x, u, d, f) in [(lin.x0, lin.u0, lin.d0, Vector4::zeros()), away] {
        let j = p.jacobians_by(disc, &x, &u, &d, &f);
        let g = |x: &Vector6, u: &Vector2, d: &Vector2, f: &Vector4| p.step_by(disc, x, u, d, f);
        let fd = |col: usize, which: u8| -> Vector6 {
            let mut xp = x;
            let mut xm = x;
            let mut up = u;
            let mut um = u;
            let mut dp = d;
            let mut dm = d;
            let mut fp = f;
            let mut fm = f;
            let h;
            match which {
                0 => {
                    h = 1e-6 * (1.0 + x[col].abs());
                    xp[col] += h;
                    xm[col] -= h;
                }
                1 => {
                    h = if disc == Discretisation::EULER {
                        1e-7
                    } else {
                        1e-4
                    };
                    up[col] += h;
                    um[col] -= h;
                }
                2 => {
                    h = 10.0;
                    dp[col] += h;
                    dm[col] -= h;
                }
                _ => {
                    // Euler's g is affine in each fault parameter: a large step has no
                    // truncation error; RK4's is not.
                    h = if disc == Discretisation::EULER {
                        1e-3
                    } else {
                        1e-5
                    };
                    fp[col] += h;
                    fm[col] -= h;
                }
            }
            (g(&xp, &up, &dp, &fp) - g(&xm, &um, &dm, &fm)) / (2.0 * h)
        };
        for c in 0..6 {
            let num = fd(c, 0);
            for r in 0..6 {
                let a = j.a[(r, c)];
                assert!(
                    (a - num[r]).abs() <= 1e-6 * (1.0 + a.abs()),
                    "{}: A[{r},{c}] analytic {a:e} vs numeric {:e}",
                    disc.name(),
                    num[r]
                );
            }
        }
        for (which, cols) in [(1u8, 2usize), (2, 2), (3, 4)] {
            for c in 0..cols {
                let num = fd(c, which);
                for r in 0..6 {
                    let a = match which {
                        1 => j.b[(r, c)],
                        2 => j.e_d[(r, c)],
                        _ => j.e_f[(r, c)],
                    };
                    // RK4 spreads u, d and f over every state, with entries as small as
                    // the rounding of g over the step: allow that rounding.
                    let rounding = if disc == Discretisation::EULER {
                        0.0
                    } else {
                        let h = [0.0, 1e-4, 10.0, 1e-5][which as usize];
                        8.0 * f64::EPSILON * x[r].abs() / h
                    };
                    assert!(
                        (a - num[r]).abs() <= 1e-6 * (1e-6 + a.abs()) + 1e-12 + rounding,
                        "{}: jacobian {which} [{r},{c}] analytic {a:e} vs numeric {:e}",
                        disc.name(),
                        num[r]
                    );
                }
            }
        }
    }
}

#[test]
fn model_stays_finite_through_a_temperature_cross_and_a_stopped_pump() {
    let p = plant();
    let x = Vector6::new(300.0, 310.0, 330.0, 0.0, 0.0, -5.0);
    let dx = p.derivative(
        &x,
        &Vector2::new(0.0, 0.0),
        &Vector2::new(1e5, 1e4),
        &Vector4::zeros(),
    );
    assert!(dx.iter().all(|v| v.is_finite()), "{dx:?}");
    let j = p.continuous_jacobians(
        &x,
        &Vector2::new(0.0, 0.0),
        &Vector2::new(1e5, 1e4),
        &Vector4::zeros(),
    );
    assert!(j.a.iter().all(|v| v.is_finite()));
}

#[test]
fn invalid_parameters_are_named() {
    let p = PlantParams {
        l_m: 0.0,
        ..PlantParams::default()
    };
    let err = TmsPlant::new(p).unwrap_err().to_string();
    assert!(err.contains("l_m"), "{err}");
}

#[test]
fn unknown_parameter_key_is_rejected_by_name() {
    let err = toml::from_str::<PlantParams>("ua_w_per_k = 2000.0\nuaa = 1.0\n").unwrap_err();
    assert!(err.to_string().contains("uaa"), "{err}");
}

#[test]
fn scenario_is_deterministic_given_a_seed_and_starts_at_x0() {
    use tms_plant::{Fault, FaultInjection, ScenarioConfig, Simulation};
    let p = plant();
    let lin = p.linearise(&OperatingPoint::default()).unwrap();
    let cfg = ScenarioConfig::default();
    let inj = Some(FaultInjection {
        fault: Fault::CoolantLeak,
        magnitude: 0.5,
        k_inj: 2000,
        shape: tms_plant::FaultShape::Step,
    });
    let a: Vec<_> = Simulation::new(&p, &lin, &cfg, inj, 7).collect();
    let b: Vec<_> = Simulation::new(&p, &lin, &cfg, inj, 7).collect();
    let c: Vec<_> = Simulation::new(&p, &lin, &cfg, inj, 8).collect();
    assert_eq!(a.len(), 10_000);
    assert_eq!(a, b);
    assert_ne!(a, c);
    // Before the heat step the mean of y is x0 (noise is zero-mean).
    let mean_tfc: f64 = a[..2000].iter().map(|m| m.y[0]).sum::<f64>() / 2000.0;
    assert!((mean_tfc - lin.x0[0]).abs() < 0.02);
    // w_pump has sigma 0: exactly x0 until the fault.
    assert_eq!(a[1999].y[3], lin.x0[3]);
    // The leak moves the coolant temperature leaving the HEX well beyond the noise,
    // relative to the same seed without the fault.
    let healthy: Vec<_> = Simulation::new(&p, &lin, &cfg, None, 7).collect();
    let tail_mean =
        |v: &[tms_plant::Measurement]| v[9000..].iter().map(|m| m.y[1]).sum::<f64>() / 1000.0;
    assert!((tail_mean(&a) - tail_mean(&healthy)).abs() > 0.5);
    assert_eq!(a[..2001], healthy[..2001]);
}

#[test]
fn fault_shapes_and_specs() {
    use tms_plant::{FaultInjection, FaultShape};
    let t_s = 0.002;
    let ramp = FaultInjection::parse("coolant-leak:0.4@2/ramp:1", t_s, 0).unwrap();
    assert_eq!(ramp.k_inj, 1000);
    assert_eq!(ramp.shape, FaultShape::Ramp { samples: 500 });
    assert_eq!(ramp.magnitude_at(999), 0.0);
    assert!((ramp.magnitude_at(1249) - 0.2).abs() < 1e-12);
    assert_eq!(ramp.magnitude_at(5000), 0.4);
    let int = FaultInjection::parse("2@0/intermittent:0.1,0.2", t_s, 0).unwrap();
    assert_eq!(int.magnitude, 0.2);
    assert_eq!(int.magnitude_at(49), 0.2);
    assert_eq!(int.magnitude_at(50), 0.0);
    assert_eq!(int.magnitude_at(150), 0.2);
    let step = FaultInjection::parse("fan-degradation", t_s, 2000).unwrap();
    assert_eq!((step.k_inj, step.shape), (2000, FaultShape::Step));
    for bad in [
        "9",
        "1:1.5",
        "1@-2",
        "1/ramp:0",
        "1/wobble",
        "1/intermittent:1",
    ] {
        assert!(FaultInjection::parse(bad, t_s, 0).is_err(), "{bad}");
    }
}

/// The errors name what was given, how to write it, and (from `fault_list`) the option.
#[test]
fn fault_spec_errors_name_the_spec_and_the_option() {
    use tms_plant::{fault_list, FaultInjection, FaultShape};
    let t_s = 0.002;
    let msg = |e: &dyn std::fmt::Display| e.to_string();
    assert_eq!(
        msg(&FaultShape::parse("wobble", t_s).unwrap_err()),
        "fault shape `wobble`: use step, ramp:SECONDS or intermittent:ON_S,OFF_S"
    );
    assert_eq!(
        msg(&FaultInjection::parse("9", t_s, 0).unwrap_err()),
        "fault `9`: `9` is not a fault"
    );
    assert_eq!(
        msg(&FaultInjection::parse("1:1.5", t_s, 0).unwrap_err()),
        "fault `1:1.5`: magnitude `1.5` must be in [0, 1)"
    );
    assert_eq!(
        msg(&FaultInjection::parse("1@-2", t_s, 0).unwrap_err()),
        "fault `1@-2`: onset `-2` is not a time >= 0 [s]"
    );
    assert_eq!(
        msg(&fault_list(None, 0, "ramp:0", &[], t_s).unwrap_err()),
        "--shape: `0` is not a positive number of seconds"
    );
    assert_eq!(
        msg(&fault_list(None, 0, "step", &["1/intermittent:1".into()], t_s).unwrap_err()),
        "--also-fault: intermittent:1: use intermittent:ON_S,OFF_S"
    );
}
