//! The reduced Table 4 campaign (R = 5) shows the spec's pattern; the full R = 20
//! campaign is `cargo bench -p tms-evaluation` / `launcher evaluate --runs 20`.

use tms_config::Config;
use tms_evaluation::{markdown_table, run_campaign, run_scenario, Case};
use tms_observer::ObserverForm;
use tms_plant::Fault;

#[test]
fn output_injection_isolates_every_fault_with_no_false_alarm() {
    let setup = Config::default().setup().unwrap();
    let r = run_campaign(&setup, &Case::table4(), 5, 1, false);
    eprintln!("{}", markdown_table(std::slice::from_ref(&r)));
    assert_eq!(r.false_alarms(), Some(0));
    for case in r.cases.iter().filter(|c| c.fault != 0) {
        for s in &case.per_observer {
            let want = if s.observer == case.fault { 100.0 } else { 0.0 };
            assert_eq!(
                s.detected_pct, want,
                "F{} on observer {}",
                case.fault, s.observer
            );
        }
        assert_eq!(case.runs_with_cross_detection, 0);
        let own = &case.per_observer[case.fault - 1];
        // Never below (L - 1) t_s, and well inside the 16 s after injection.
        let d = own.delay_mean_s.unwrap();
        assert!(
            (24.0 * 2e-3 - 1e-12..5.0).contains(&d),
            "F{} delay {d}",
            case.fault
        );
        assert!(own.max_over_threshold > 1.0);
    }
}

#[test]
fn campaign_is_identical_whatever_the_thread_count() {
    let setup = Config::default().setup().unwrap();
    let cases = [Case::fault(Fault::CoolantLeak, 0.3), Case::fault_free()];
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| run_campaign(&setup, &cases, 4, 11, true));
    let three = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap()
        .install(|| run_campaign(&setup, &cases, 4, 11, true));
    assert_eq!(one, three);
}

#[test]
fn run_r_uses_seed_s_plus_r_for_every_case() {
    let setup = Config::default().setup().unwrap();
    let cases = [Case::fault(Fault::PumpClog, 0.4)];
    let c = run_campaign(&setup, &cases, 3, 100, false);
    let direct: Vec<_> = (0..3)
        .map(|r| run_scenario(&setup, Some((Fault::PumpClog, 0.4)), 100 + r, false))
        .collect();
    let again = tms_evaluation::aggregate(&setup, &cases, 3, 100, &direct);
    assert_eq!(c, again);
}

#[test]
fn linear_form_cross_detects_pump_degradation_on_observer_1() {
    let mut cfg = Config::default();
    cfg.observer.form = ObserverForm::Linear;
    let setup = cfg.setup().unwrap();
    let r = run_campaign(
        &setup,
        &[Case::fault(Fault::PumpDegradation, 0.2)],
        3,
        1,
        false,
    );
    eprintln!("{}", markdown_table(std::slice::from_ref(&r)));
    assert_eq!(r.cases[0].per_observer[1].detected_pct, 100.0);
    assert_eq!(r.cases[0].per_observer[0].detected_pct, 100.0);
}

#[test]
fn plain_observer_detects_with_one_residual_that_cannot_isolate() {
    let setup = Config::default().setup().unwrap();
    let r = run_campaign(
        &setup,
        &[Case::fault(Fault::PumpClog, 0.4), Case::fault_free()],
        3,
        1,
        true,
    );
    eprintln!("{}", markdown_table(std::slice::from_ref(&r)));
    // One residual for every fault: it detects the clog, but nothing in it says which
    // actuator failed; the heat step alone (fault-free case) stays below its threshold.
    let plain = r.cases[0].plain.unwrap();
    assert_eq!(plain.detected_pct, 100.0);
    assert_eq!(r.cases[1].plain.unwrap().detected_pct, 0.0);
}

/// Thresholds calibrated on a 60 s healthy recording of another seed: every fault
/// isolated, no false alarm, no alarm before the fault (reduced R; the full study is
/// `launcher evaluate --runs 500 --calibrate-seconds 60 --kappa 15,8,6`).
#[test]
fn calibrated_thresholds_isolate_every_fault_without_false_alarms() {
    let setup = Config::default().setup().unwrap();
    let cal = tms_evaluation::calibrate_simulated(&setup, 60.0, 1_000_000).unwrap();
    assert_eq!(cal.independent_windows, 59);
    assert!(cal.warnings().is_empty());
    let policy = tms_evaluation::ThresholdPolicy::calibrated(&setup, &cal).unwrap();
    let r = tms_evaluation::run_campaign_with(&setup, &Case::table4(), 5, 1, false, policy);
    assert_eq!(r.false_alarms(), Some(0));
    for case in r.cases.iter().filter(|c| c.fault != 0) {
        assert_eq!(case.runs_with_early_alarm, 0);
        assert_eq!(case.runs_with_cross_detection, 0);
        assert_eq!(case.per_observer[case.fault - 1].detected_pct, 100.0);
    }
}
