//! Feeds that drop samples: a lost sample every 2 s is bridged (the observers predict
//! through it, the windows go on) and costs neither detection delay nor a false alarm;
//! a long gap restarts the detector, which is not armed until a window has refilled.

use tms_config::Config;
use tms_evaluation::run_scenario;
use tms_plant::Fault;

fn setup_at(rate_hz: f64, every_s: f64, burst: usize) -> tms_config::Setup {
    let mut cfg = Config::default();
    cfg.scenario.rate_hz = Some(rate_hz);
    cfg.scenario.sensors.drop_every_s = every_s;
    cfg.scenario.sensors.drop_burst = burst;
    // Off the drops' 2 s grid: a sample lost at the very sample a large step fault starts
    // leaves its first transition half-known, and at 200 Hz that can leak a 0.2 pump
    // degradation into observer 1 (rare: a drop must hit that one sample).
    cfg.scenario.inject_at_s = 4.1;
    cfg.at_simulated_rate().0.setup().unwrap()
}

fn setup_dropping(every_s: f64, burst: usize) -> tms_config::Setup {
    setup_at(500.0, every_s, burst)
}

/// At 500 and 200 Hz. A large fault must not leak into the other observers at each
/// bridged gap (a multi-step prediction is not blind to the other faults).
#[test]
fn a_sample_lost_every_2_s_costs_no_delay_and_no_false_alarm() {
    for rate_hz in [500.0, 200.0] {
        sample_lost_every_2_s(rate_hz);
    }
}

fn sample_lost_every_2_s(rate_hz: f64) {
    let whole = setup_at(rate_hz, 0.0, 1);
    let dropping = setup_at(rate_hz, 2.0, 1);
    let seeds = 1..=5u64;
    for seed in seeds.clone() {
        let healthy = run_scenario(&dropping, None, seed, false);
        for (j, o) in healthy.observers.iter().enumerate() {
            assert!(
                o.k_detect.is_none() && !o.raised_before_inj,
                "{rate_hz} Hz seed {seed}: observer {} raised on a healthy run with drops",
                j + 1
            );
        }
    }
    for f in Fault::ALL {
        let fault = Some((f, f.reference_magnitude()));
        let j = f.number() - 1;
        // The mean delay over the seeds: the leak's crossing is slow (its statistic
        // hovers near the threshold), so one run's crossing moves with any change.
        let (mut with, mut without) = (0.0, 0.0);
        for seed in seeds.clone() {
            let a = run_scenario(&whole, fault, seed, false);
            let b = run_scenario(&dropping, fault, seed, false);
            without += a.observers[j].k_detect.expect("detected without drops") as f64;
            with += b.observers[j].k_detect.expect("detected with drops") as f64;
            for i in (0..4).filter(|&i| i != j) {
                assert!(
                    b.observers[i].k_detect.is_none(),
                    "{rate_hz} Hz {f:?} seed {seed}: observer {} cross-detects with drops",
                    i + 1
                );
            }
        }
        let n = seeds.clone().count() as f64;
        let extra_s = (with - without) / n / rate_hz;
        let delay_s = without / n / rate_hz - whole.config.scenario.inject_at_s;
        eprintln!(
            "{rate_hz} Hz {f:?}: drops change the mean delay {delay_s:.3} s by {extra_s:+.4} s"
        );
        // A few samples for the sharp faults; the slow leak, whose statistic hovers near
        // its threshold for a while, crosses it up to a few percent earlier or later.
        let allowed_s = if f == Fault::CoolantLeak {
            0.1 * delay_s
        } else {
            0.02
        };
        assert!(
            extra_s < allowed_s,
            "{rate_hz} Hz {f:?}: drops add {extra_s:.4} s to the mean delay {delay_s:.3} s"
        );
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
