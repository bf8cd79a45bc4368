//! The minimal-detectable-fault search (issue 7) at a reduced size (R = 10, N = 30, a
//! 10-per-decade grid, 60 s of calibration); the full search is
//! `launcher evaluate --mdf` (README).

use tms_config::{Config, Setup};
use tms_detection::Statistic;
use tms_evaluation::mdf::{search, search_fault, MdfDetector, MdfOptions};
use tms_evaluation::{calibrate_simulated, whiten_simulated, ThresholdPolicy};
use tms_plant::Fault;

const CAL_SECONDS: f64 = 60.0;
const CAL_SEED: u64 = 1_000_000;

fn options() -> MdfOptions {
    MdfOptions {
        runs: 10,
        healthy_runs: 30,
        seed: 1,
        points_per_decade: 10,
        ..MdfOptions::default()
    }
}

fn paper() -> MdfDetector {
    MdfDetector {
        label: "paper".into(),
        setup: Config::paper().setup().unwrap(),
        policy: ThresholdPolicy::RunBaseline,
    }
}

/// CUSUM with drift 0.25 alone (60 s of calibration is enough for it) on whitening
/// poles fitted on the calibration recording.
fn cusum_white() -> MdfDetector {
    let mut cfg = Config::paper();
    cfg.detection.statistic = Statistic::Cusum;
    cfg.detection.cusum_drifts = vec![0.25];
    let base: Setup = cfg.setup().unwrap();
    let lambda = whiten_simulated(&base, CAL_SECONDS, CAL_SEED).unwrap();
    assert_eq!(lambda[0], 0.0, "q_1 is white already");
    assert!((0.7..0.9).contains(&lambda[1]), "{lambda:?}");
    assert!(lambda[2] > 0.98 && lambda[3] > 0.98, "{lambda:?}");
    cfg.observer.lambda = Some(lambda);
    let setup = cfg.setup().unwrap();
    let cal = calibrate_simulated(&setup, CAL_SECONDS, CAL_SEED).unwrap();
    MdfDetector {
        label: "cusum-white".into(),
        policy: ThresholdPolicy::calibrated(&setup, &cal).unwrap(),
        setup,
    }
}

#[test]
fn cusum_on_whitened_residuals_beats_the_paper_with_no_false_alarm_and_the_grid_brackets_it() {
    let o = options();
    let r = search(&[paper(), cusum_white()], &o);
    eprintln!("{}", tms_evaluation::mdf_table(&r));
    let (p, c) = (&r.detectors[0], &r.detectors[1]);
    assert_eq!(p.false_alarms, 0);
    assert_eq!(c.false_alarms, 0);
    assert!(c.clean());
    for (fp, fc) in p.faults.iter().zip(&c.faults) {
        let (Some(mp), Some(mc)) = (fp.mdf, fc.mdf) else {
            panic!("F{}: no MDF ({:?}, {:?})", fp.fault, fp.mdf, fc.mdf)
        };
        assert!(mc < mp, "F{}: cusum {mc} vs paper {mp}", fp.fault);
        for f in [fp, fc] {
            assert!(!f.at_grid_floor);
            let at = f.at_mdf.unwrap();
            let below = f.below_mdf.unwrap();
            assert!(at.pass && at.detected >= o.needed() && at.cross_detections == 0);
            assert!(!below.pass, "F{} just below the MDF passes", f.fault);
            assert!((below.magnitude / at.magnitude - 10f64.powf(-0.1)).abs() < 1e-9);
        }
    }
    // The leak, the paper's hard case, by more than an order of magnitude.
    let leak = Fault::CoolantLeak as usize;
    assert!(c.faults[leak].mdf.unwrap() * 10.0 < p.faults[leak].mdf.unwrap());
}

#[test]
fn the_search_is_deterministic_whatever_the_thread_count() {
    let o = MdfOptions {
        runs: 4,
        points_per_decade: 5,
        ..options()
    };
    let d = paper();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| search_fault(&d, &o, Fault::PumpDegradation));
    let two = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap()
        .install(|| search_fault(&d, &o, Fault::PumpDegradation));
    assert_eq!(one, two);
}
