//! Feeds that drop samples: a lost sample every 2 s is bridged (the observers predict
//! through it, the windows go on) and costs neither detection delay nor a false alarm;
//! a long gap restarts the detector, which is not armed until a window has refilled.

use tms_config::Config;
use tms_evaluation::run_scenario;
use tms_plant::Fault;

fn setup_dropping(every_s: f64, burst: usize) -> tms_config::Setup {
    let mut cfg = Config::default();
    cfg.scenario.sensors.drop_every_s = every_s;
    cfg.scenario.sensors.drop_burst = burst;
    cfg.setup().unwrap()
}

#[test]
fn a_sample_lost_every_2_s_costs_no_delay_and_no_false_alarm() {
    let whole = Config::default().setup().unwrap();
    let dropping = setup_dropping(2.0, 1);
    for seed in 1..=3 {
        let healthy = run_scenario(&dropping, None, seed, false);
        for (j, o) in healthy.observers.iter().enumerate() {
            assert!(
                o.k_detect.is_none() && !o.raised_before_inj,
                "seed {seed}: observer {} raised on a healthy run with drops",
                j + 1
            );
        }
        for f in Fault::ALL {
            let fault = Some((f, f.reference_magnitude()));
            let a = run_scenario(&whole, fault, seed, false);
            let b = run_scenario(&dropping, fault, seed, false);
            let j = f.number() - 1;
            let (ka, kb) = (a.observers[j].k_detect, b.observers[j].k_detect);
            let (ka, kb) = (
                ka.expect("detected without drops"),
                kb.expect("detected with drops"),
            );
            // Another noise realisation around the crossing moves it by a few samples.
            assert!(
                kb.abs_diff(ka) <= 10,
                "{f:?} seed {seed}: detected at k = {kb} with drops, {ka} without"
            );
            for i in (0..4).filter(|&i| i != j) {
                assert!(
                    b.observers[i].k_detect.is_none(),
                    "{f:?} seed {seed}: observer {} cross-detects with drops",
                    i + 1
                );
            }
        }
    }
}

#[test]
fn a_long_gap_restarts_and_the_detector_re_arms_a_window_later() {
    // 100 samples (0.2 s) lost every 5 s: longer than max_bridged_gap_s (0.05 s).
    let long = setup_dropping(5.0, 100);
    assert!(!long.detection.bridges(100));
    let leak = Some((Fault::CoolantLeak, 0.5));
    let r = run_scenario(&long, leak, 2, false);
    let k = r.observers[3].k_detect.expect("the leak is still found");
    // The gap at 5 s (k = 2500) restarts the windows: nobody votes for a window after it.
    assert!(
        !(2600..3100).contains(&k),
        "voted at k = {k} inside the re-arm window"
    );
    let healthy = run_scenario(&long, None, 2, false);
    assert!(healthy.observers.iter().all(|o| o.k_detect.is_none()));
}
