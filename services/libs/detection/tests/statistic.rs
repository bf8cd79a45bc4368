//! The signed-mean and CUSUM statistics (issue 7) through the same `Detector` API as the
//! paper's, and the calibration files that carry their statistics.

use tms_detection::{
    cusum_thresholds, siegmund_arl0, Calibration, CalibrationError, DetectionConfig, Detector,
    ResidualStats, Statistic, ThresholdSource,
};

/// A deterministic standard-normal sequence (Box-Muller on xorshift).
fn normal(seed: u64, n: usize) -> Vec<f64> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut u = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        ((x >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| (-2.0 * u().ln()).sqrt() * (2.0 * std::f64::consts::PI * u()).cos())
        .collect()
}

fn cfg(statistic: Statistic) -> DetectionConfig {
    DetectionConfig {
        statistic,
        window_samples: 100,
        persistence_samples: 5,
        kappa: 6.0,
        ..DetectionConfig::default()
    }
}

/// Residual statistics of unit white noise.
fn white_stats(c: &DetectionConfig) -> [ResidualStats; 4] {
    let r = normal(7, 200_000);
    let mut cal = [r.clone(), r.clone(), r.clone(), r];
    for (j, v) in cal.iter_mut().enumerate() {
        v.rotate_left(j * 1000);
    }
    Calibration::from_residuals(&cal, c, 100, [0.0; 4], "white")
        .unwrap()
        .residual_stats()
        .unwrap()
}

/// First raise of observer 1 on `r1` (the others get noise), from sample `from` on.
fn first_raise(c: &DetectionConfig, r1: &[f64], from: usize) -> Option<usize> {
    let stats = white_stats(c);
    let mut d = Detector::new(c, ThresholdSource::calibrated_stats(stats, c)).unwrap();
    let others = normal(99, r1.len());
    (0..r1.len()).find(|&k| {
        let s = d.step(&[r1[k], others[k], -others[k], others[k] * 0.5]);
        k >= from && s.raised[0]
    })
}

#[test]
fn a_small_shift_is_seen_by_the_signed_statistics_and_not_by_the_paper_one() {
    // 0.3 sigma from sample 2000 on.
    let mut r = normal(3, 20_000);
    for x in &mut r[2000..] {
        *x += 0.3;
    }
    let healthy = normal(3, 20_000);
    for s in [Statistic::Paper, Statistic::SignedMean, Statistic::Cusum] {
        let c = cfg(s);
        assert_eq!(first_raise(&c, &healthy, 0), None, "{s:?} false alarm");
        let k = first_raise(&c, &r, 0);
        match s {
            Statistic::Paper => assert_eq!(k, None, "E|r| barely moves for 0.3 sigma"),
            _ => assert!(k.is_some_and(|k| k > 2000 && k < 4000), "{s:?}: {k:?}"),
        }
    }
    // A negative shift is seen too (two-sided).
    let neg: Vec<f64> = r.iter().map(|x| -x).collect();
    assert!(first_raise(&cfg(Statistic::Cusum), &neg, 0).is_some());
}

#[test]
fn cusum_thresholds_follow_siegmund_and_reports_are_relative() {
    let c = cfg(Statistic::Cusum);
    let h = cusum_thresholds(&c);
    assert_eq!(h.len(), 2);
    // Four one-sided CUSUMs share ARL0: each gets 4 ARL0.
    for (k, h) in c.cusum_drifts.iter().zip(&h) {
        let arl = siegmund_arl0(*k, *h);
        assert!((arl / (4.0 * c.cusum_arl0_samples) - 1.0).abs() < 1e-6);
    }
    assert!(h[0] > h[1], "the smaller drift needs the larger h");
    let stats = white_stats(&c);
    let d = Detector::new(&c, ThresholdSource::calibrated_stats(stats, &c)).unwrap();
    assert_eq!(d.thresholds().unwrap()[0].threshold, 1.0, "m is max g / h");
}

#[test]
fn a_gap_restarts_the_cusum() {
    let c = cfg(Statistic::Cusum);
    let stats = white_stats(&c);
    let mut d = Detector::new(&c, ThresholdSource::calibrated_stats(stats, &c)).unwrap();
    for k in 0..300u64 {
        d.step_seq(k, &[1.0, 0.0, 0.0, 0.0]);
    }
    let before = d.step_seq(300, &[1.0, 0.0, 0.0, 0.0]).m[0];
    assert!(before > 0.0);
    // Jump: the sums restart at 0 and nobody votes for a window.
    let s = d.step_seq(1000, &[1.0, 0.0, 0.0, 0.0]);
    assert!(!s.armed);
    assert_eq!(s.m[0], 0.0);
}

#[test]
fn thresholds_alone_do_not_serve_a_signed_statistic() {
    let c = cfg(Statistic::Cusum);
    let err = Detector::new(
        &c,
        ThresholdSource::Fixed {
            thresholds: [1.0; 4],
            arm_at: 0,
        },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("cusum") && err.contains("calibrat"), "{err}");
    let bad = DetectionConfig {
        cusum_drifts: vec![],
        ..c.clone()
    };
    assert!(bad.validate().is_err());
    let bad = DetectionConfig {
        cusum_drifts: vec![0.1, -1.0],
        ..c
    };
    assert!(bad.validate().is_err());
}

#[test]
fn the_paper_statistic_on_calibrated_stats_is_the_paper_detector_on_its_thresholds() {
    let c = DetectionConfig {
        window_samples: 100,
        ..DetectionConfig::default()
    };
    let stats = white_stats(&c);
    let th = stats.map(|s| s.paper_threshold);
    let mut a = Detector::new(&c, ThresholdSource::calibrated_stats(stats, &c)).unwrap();
    let mut b = Detector::new(&c, ThresholdSource::calibrated(th, &c)).unwrap();
    let mut r = normal(11, 5000);
    for x in &mut r[3000..] {
        *x *= 3.0;
    }
    for x in &r {
        let v = [*x, 0.5 * x, -x, 0.1];
        assert_eq!(a.step(&v), b.step(&v));
    }
}

#[test]
fn calibration_files_carry_the_residual_statistics_and_old_files_still_read() {
    let c = cfg(Statistic::Cusum);
    let r: [Vec<f64>; 4] = std::array::from_fn(|j| normal(j as u64 + 1, 50_000));
    let cal = Calibration::from_residuals(&r, &c, 100, [0.0, 0.8, 0.99, 0.99], "t").unwrap();
    let back = Calibration::from_toml(&cal.to_toml()).unwrap();
    assert_eq!(back, cal);
    let s = back.residual_stats().unwrap();
    for o in s {
        assert!((o.r_sigma - 1.0).abs() < 0.03, "{o:?}");
        assert!((o.r_lrv_ratio - 1.0).abs() < 0.3, "{o:?}");
    }
    assert!(back.threshold_source(&c).is_ok());
    assert!(back.check_lambda([0.0, 0.8, 0.99, 0.99]).is_ok());
    assert!(matches!(
        back.check_lambda([0.96; 4]),
        Err(CalibrationError::LambdaMismatch { .. })
    ));
    // A 50 000-sample recording is too short for drift 0.025: it warns.
    assert!(back.warnings_for(&c).iter().any(|w| w.contains("drift")));
    // A file written before the residual statistics: paper yes, cusum no.
    let old: String = cal
        .to_toml()
        .lines()
        .filter(|l| {
            !["mean_", "r_median", "r_sigma", "r_lrv", "lambda"]
                .iter()
                .any(|k| l.starts_with(k))
        })
        .map(|l| format!("{l}\n"))
        .collect();
    let old = Calibration::from_toml(&old).unwrap();
    assert!(old.residual_stats().is_none());
    assert!(old
        .threshold_source(&DetectionConfig {
            window_samples: 100,
            ..DetectionConfig::default()
        })
        .is_ok());
    assert!(matches!(
        old.threshold_source(&c),
        Err(CalibrationError::NoResidualStats("cusum"))
    ));
}
