//! Calibration on a healthy recording: the bank and the moving averages over the
//! recording, the first window skipped (observer start and partial windows), then the
//! median/MAD rule over everything else.

use tms_config::{ConfigError, Setup};
use tms_detection::{fit_whitening_pole, Calibration, CalibrationError};
use tms_observer::ObserverBank;
use tms_plant::{Measurement, ScenarioConfig, Simulation};

/// The residuals r_j of the bank of `setup` over a measurement stream.
fn residuals(setup: &Setup, samples: impl IntoIterator<Item = Measurement>) -> [Vec<f64>; 4] {
    let mut bank = ObserverBank::new(&setup.plant, setup.design.clone());
    let mut r: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::new());
    for s in samples {
        let out = bank.step(&s.y, &s.u);
        for j in 0..4 {
            r[j].push(out.r[j]);
        }
    }
    r
}

/// Thresholds and residual statistics from a healthy measurement stream (the paper's
/// thresholds are those of MODEL.md 6 over the recording, as before).
pub fn calibrate(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
    source: &str,
) -> Result<Calibration, CalibrationError> {
    let d = &setup.config.detection;
    let r = residuals(setup, samples);
    Calibration::from_residuals(&r, d, d.window_samples, setup.design.lambdas(), source)
}

/// The whitening poles lambda_j (MODEL.md 5): the MA(1) root of each observer's
/// one-step parity residual q_j on a healthy stream (the bank run with F_j = 0, so
/// r_j = q_j), fitted by least squares ([`fit_whitening_pole`]); the first window is
/// skipped. With F_j = lambda_j I the residual r_j is then white.
pub fn whitening_poles(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
) -> Result<[f64; 4], ConfigError> {
    let mut cfg = setup.config.clone();
    cfg.observer.lambda = Some([0.0; 4]);
    let parity = cfg.setup()?;
    let q = residuals(&parity, samples);
    let skip = setup.config.detection.window_samples;
    Ok(std::array::from_fn(|j| {
        fit_whitening_pole(q[j].get(skip..).unwrap_or(&[]))
    }))
}

/// The healthy recording of `seconds` that calibrations simulate.
fn healthy_simulation(setup: &Setup, seconds: f64, seed: u64) -> Simulation {
    let scenario = ScenarioConfig {
        n_samples: (seconds / setup.plant.p.t_s).round().max(1.0) as usize,
        ..setup.config.scenario.clone()
    };
    Simulation::new(&setup.plant, &setup.design.lin, &scenario, None, seed)
}

/// [`whitening_poles`] on a simulated healthy recording (as [`calibrate_simulated`]).
pub fn whiten_simulated(setup: &Setup, seconds: f64, seed: u64) -> Result<[f64; 4], ConfigError> {
    whitening_poles(setup, healthy_simulation(setup, seconds, seed))
}

/// Calibration on a simulated healthy recording of `seconds` (the reference scenario's
/// heat step included), sensor-noise seed `seed`.
pub fn calibrate_simulated(
    setup: &Setup,
    seconds: f64,
    seed: u64,
) -> Result<Calibration, CalibrationError> {
    let sim = healthy_simulation(setup, seconds, seed);
    calibrate(
        setup,
        sim,
        &format!("simulated healthy run, {seconds} s, seed {seed}"),
    )
}
