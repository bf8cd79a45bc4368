//! The robustness study (`launcher evaluate --robustness`) at R = 1, N = 1, and the one
//! derivation of calibrated thresholds the evaluation shares with the live detector.

use tms_config::Config;
use tms_detection::{CalibrationError, Statistic, ThresholdSource};
use tms_evaluation::{calibrate_simulated, robustness, ThresholdPolicy};

#[test]
fn the_cases_start_from_the_reference_and_change_one_thing_each() {
    let reference = Config::default().scenario;
    let cases = robustness::cases(&reference);
    let names: Vec<_> = cases.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        names,
        [
            "reference",
            "flight profile + PI control",
            "UA +10 %",
            "UA -10 %",
            "HEX coolant mass +20 %",
            "HEX coolant mass -20 %",
            "RK4 plant"
        ]
    );
    assert_eq!(cases[0].1, reference);
    assert_eq!(cases[3].1.mismatch.ua_scale, 0.9);
    assert_eq!(cases[5].1.mismatch.m_h_hex_scale, 0.8);
    assert_eq!(cases[6].1.integrator, tms_plant::PlantIntegrator::Rk4);
    assert!(cases[1].1.controller.is_some());
}

#[test]
fn every_case_gives_a_row_and_the_reference_isolates_every_fault() {
    let setup = Config::default().setup().unwrap();
    let rows = robustness::evaluate(&setup, 1, 1, 1);
    assert_eq!(rows.len(), 7);
    let r = &rows[0];
    assert_eq!(
        (r.case, r.false_alarms, r.runs, r.healthy_runs),
        ("reference", 0, 1, 1)
    );
    assert_eq!(r.detected_pct, [100.0; 4]);
    assert_eq!(r.cross_detections, [0; 4]);
    let table = robustness::markdown(&rows);
    assert!(
        table.starts_with("| case | false alarms | F1 clog |"),
        "{table}"
    );
    assert!(table.contains("| RK4 plant | "), "{table}");
    assert!(table.contains("Table 2 magnitudes, 1 runs each"), "{table}");
}

/// `ThresholdPolicy::calibrated` is `Calibration::threshold_source`: the paper's
/// thresholds for the paper statistic, the residual statistics for the others, and a
/// calibration of another window refused with the detector's own message.
#[test]
fn calibrated_policy_is_the_detectors_threshold_source() {
    let setup = Config::default().setup().unwrap();
    let cal = calibrate_simulated(&setup, 20.0, 1_000_000).unwrap();
    let window = setup.detection.window_samples;
    assert_eq!(
        ThresholdPolicy::calibrated(&setup, &cal).unwrap(),
        ThresholdPolicy::Calibrated(Box::new(ThresholdSource::Fixed {
            thresholds: cal.thresholds(),
            // Two windows: the observers' start decays, then the windows refill.
            arm_at: 2 * window
        }))
    );
    let mut cusum = setup.clone();
    cusum.detection.statistic = Statistic::Cusum;
    assert_eq!(
        ThresholdPolicy::calibrated(&cusum, &cal).unwrap(),
        ThresholdPolicy::Calibrated(Box::new(ThresholdSource::Calibrated {
            stats: cal.residual_stats().unwrap(),
            arm_at: 2 * window
        }))
    );
    let mut other = setup.clone();
    other.detection.window_samples = window + 1;
    assert_eq!(
        ThresholdPolicy::calibrated(&other, &cal).unwrap_err(),
        CalibrationError::WindowMismatch {
            cal: window,
            cfg: window + 1
        }
    );
}
