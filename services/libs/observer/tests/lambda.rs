//! Per-observer poles F_j = lambda_j I (issue 7): the parity fast path still applies
//! observer by observer, equals the matrix form, and a single observer equals its place
//! in the bank.

use tms_observer::{BankDesign, Evaluation, ObserverBank, ObserverConfig, ObserverError};
use tms_plant::{
    Fault, FaultInjection, OperatingPoint, PlantParams, ScenarioConfig, Simulation, TmsPlant,
};

const POLES: [f64; 4] = [0.0, 0.8, 0.996, 0.994];

fn design(lambda: Option<[f64; 4]>) -> Result<(TmsPlant, BankDesign), ObserverError> {
    let plant = TmsPlant::new(PlantParams::default()).unwrap();
    let lin = plant.linearise(&OperatingPoint::default()).unwrap();
    let cfg = ObserverConfig {
        lambda,
        ..ObserverConfig::paper()
    };
    let d = BankDesign::new(&lin, plant.p.t_s, &cfg)?;
    Ok((plant, d))
}

#[test]
fn per_observer_poles_keep_the_parity_path_and_equal_the_matrix_form() {
    let (plant, d) = design(Some(POLES)).unwrap();
    assert_eq!(d.lambdas(), POLES);
    // The scalar default stays the plain observer's pole.
    assert!((d.lambda - (-0.002f64 / 0.05).exp()).abs() < 1e-15);
    let mut fast = ObserverBank::new(&plant, d.clone());
    assert_eq!(fast.evaluation(), Evaluation::Parity);
    let mut slow = ObserverBank::with_evaluation(&plant, d.clone(), Evaluation::Matrix);
    let mut single: Vec<ObserverBank> = (0..4)
        .map(|j| ObserverBank::single(&plant, d.clone(), j))
        .collect();
    let inj = Some(FaultInjection {
        fault: Fault::FanDegradation,
        magnitude: 0.01,
        k_inj: 2000,
        shape: tms_plant::FaultShape::Step,
    });
    let mut worst = 0.0f64;
    for m in Simulation::new(&plant, &d.lin, &ScenarioConfig::paper(), inj, 5) {
        let a = fast.step(&m.y, &m.u);
        let b = slow.step(&m.y, &m.u);
        for j in 0..4 {
            worst = worst.max((a.r[j] - b.r[j]).abs() / (1.0 + b.r[j].abs()));
            assert_eq!(single[j].step(&m.y, &m.u).r[j], a.r[j]);
        }
    }
    assert!(worst < 1e-9, "parity vs matrix differ by {worst:e}");
}

#[test]
fn the_default_poles_are_tau_obs_and_a_bad_pole_is_an_error() {
    let (_, d) = design(None).unwrap();
    assert_eq!(d.lambdas(), [d.lambda; 4]);
    for bad in [1.0, -0.1, f64::NAN] {
        let err = design(Some([0.5, bad, 0.5, 0.5])).unwrap_err().to_string();
        assert!(err.contains("lambda[1]"), "{err}");
    }
}
