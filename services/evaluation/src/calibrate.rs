//! Calibration on a healthy recording: the bank and the moving averages over the
//! recording, the first window skipped (observer start and partial windows), then the
//! median/MAD rule over everything else.

use tms_config::Setup;
use tms_detection::{Calibration, CalibrationError, MovingAverage};
use tms_observer::ObserverBank;
use tms_plant::{Measurement, ScenarioConfig, Simulation};

/// Thresholds from a healthy measurement stream.
pub fn calibrate(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
    source: &str,
) -> Result<Calibration, CalibrationError> {
    let d = &setup.config.detection;
    let warmup = d.window_samples;
    let mut bank = ObserverBank::new(&setup.plant, setup.design.clone());
    let mut ma: [MovingAverage; 4] = std::array::from_fn(|_| MovingAverage::new(d.window_samples));
    let mut m: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::new());
    for (k, s) in samples.into_iter().enumerate() {
        let out = bank.step(&s.y, &s.u);
        for j in 0..4 {
            let v = ma[j].push(out.r[j].abs());
            if k >= warmup {
                m[j].push(v);
            }
        }
    }
    Calibration::from_conditioned(m, d, warmup, source)
}

/// Calibration on a simulated healthy recording of `seconds` (the reference scenario's
/// heat step included), sensor-noise seed `seed`.
pub fn calibrate_simulated(
    setup: &Setup,
    seconds: f64,
    seed: u64,
) -> Result<Calibration, CalibrationError> {
    let scenario = ScenarioConfig {
        n_samples: (seconds / setup.plant.p.t_s).round().max(1.0) as usize,
        ..setup.config.scenario.clone()
    };
    let sim = Simulation::new(&setup.plant, &setup.design.lin, &scenario, None, seed);
    calibrate(
        setup,
        sim,
        &format!("simulated healthy run, {seconds} s, seed {seed}"),
    )
}
