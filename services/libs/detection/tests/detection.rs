use proptest::prelude::*;
use tms_detection::{
    median, DetectionConfig, Detector, Diagnosis, EventKind, Gap, MovingAverage, ObserverSet,
    Persistence, Threshold, ThresholdSource, Transition,
};
use tms_plant::Fault;

fn naive_mean(v: &[f64], k: usize, m: usize) -> f64 {
    let lo = (k + 1).saturating_sub(m);
    v[lo..=k].iter().sum::<f64>() / (k + 1 - lo) as f64
}

proptest! {
    #[test]
    fn moving_average_is_the_windowed_mean(
        v in prop::collection::vec(0.0f64..1e3, 1..400),
        m in 1usize..50,
    ) {
        let mut ma = MovingAverage::new(m);
        for k in 0..v.len() {
            let got = ma.push(v[k]);
            let want = naive_mean(&v, k, m);
            prop_assert!((got - want).abs() <= 1e-9 * (1.0 + want.abs()), "k {k}: {got} vs {want}");
        }
    }

    #[test]
    fn median_matches_sorting(mut v in prop::collection::vec(-1e6f64..1e6, 1..200)) {
        let mut s = v.clone();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let want = if n % 2 == 1 { s[n / 2] } else { 0.5 * (s[n / 2 - 1] + s[n / 2]) };
        prop_assert_eq!(median(&mut v), want);
    }
}

/// After a huge transient the windowed mean of small values must come back exactly:
/// a plain running sum keeps an error of order 1e10 * eps for ever.
#[test]
fn moving_average_does_not_drift_after_a_large_transient() {
    let m = 500;
    let mut ma = MovingAverage::new(m);
    let mut naive_sum = 0.0f64;
    let mut ring = vec![0.0f64; m];
    let mut last = (0.0, 0.0);
    for k in 0..2_000_000usize {
        let x = if (1000..1010).contains(&k) {
            1e10 + k as f64 * 0.37
        } else {
            1e-3 * (1.0 + ((k * 7919) % 13) as f64 / 13.0)
        };
        let got = ma.push(x);
        // Naive running sum for contrast.
        naive_sum += x - ring[k % m];
        ring[k % m] = x;
        last = (got, naive_sum / m as f64);
    }
    // Window of the last 500 values, exactly.
    let exact: f64 = (2_000_000 - m..2_000_000)
        .map(|k| 1e-3 * (1.0 + ((k * 7919) % 13) as f64 / 13.0))
        .sum::<f64>()
        / m as f64;
    assert!((last.0 - exact).abs() < 1e-15, "drift {:e}", last.0 - exact);
    // The naive sum is visibly wrong, which is why the split sum exists.
    assert!(
        (last.1 - exact).abs() > 1e-9,
        "naive sum unexpectedly exact"
    );
}

#[test]
fn threshold_is_median_plus_kappa_scaled_mad_with_a_floor() {
    let cfg = DetectionConfig::default();
    let mut m: Vec<f64> = (1..=5).map(|i| i as f64).collect(); // median 3, MAD 1
    let t = Threshold::from_baseline(&mut m, &cfg);
    assert_eq!(t.median, 3.0);
    assert!((t.mad - (1.0 + cfg.eps)).abs() < 1e-15);
    assert!((t.threshold - (3.0 + 15.0 * 1.4826 * (1.0 + 1e-12))).abs() < 1e-9);
    let mut tiny = vec![1e-6; 10];
    assert_eq!(Threshold::from_baseline(&mut tiny, &cfg).threshold, 1e-3);
}

#[test]
fn persistence_needs_l_consecutive_samples_each_way() {
    let mut p = Persistence::new(3, 2);
    let seq = [
        true, true, false, true, true, true, false, true, false, false,
    ];
    let got: Vec<_> = seq.iter().map(|&a| p.update(a)).collect();
    use Transition::*;
    assert_eq!(
        got,
        [None, None, None, None, None, Raised, None, None, None, Cleared]
    );
}

fn cfg(l: usize) -> DetectionConfig {
    DetectionConfig {
        window_samples: 1,
        persistence_samples: l,
        ..DetectionConfig::default()
    }
}

#[test]
fn detector_raises_isolates_and_clears() {
    let mut d = Detector::new(
        &cfg(3),
        ThresholdSource::Fixed {
            thresholds: [1.0; 4],
            arm_at: 0,
        },
    )
    .unwrap();
    let mut events = vec![];
    let mut feed = |r: [f64; 4], n: usize, d: &mut Detector| {
        for _ in 0..n {
            if let Some(e) = d.step(&r).event {
                events.push(e);
            }
        }
    };
    feed([0.5, 0.5, 0.5, 0.5], 5, &mut d);
    feed([0.5, 0.5, 0.5, 2.0], 3, &mut d); // observer 4 raises at the 3rd sample (k = 7)
    feed([2.0, 0.5, 0.5, 2.0], 3, &mut d); // observer 1 joins at k = 10: not isolated
    feed([0.5, 0.5, 0.5, 0.5], 3, &mut d); // both clear at k = 13
    assert_eq!(events.len(), 3, "{events:?}");
    assert_eq!((events[0].kind, events[0].k), (EventKind::Raise, 7));
    assert_eq!(events[0].fault, Some(Fault::CoolantLeak));
    assert_eq!(events[1].k, 10);
    assert_eq!(events[1].fault, None);
    assert_eq!(
        events[1].observers.numbers().collect::<Vec<_>>(),
        vec![1, 4]
    );
    assert_eq!(
        Diagnosis::from_set(events[1].observers),
        Diagnosis::Multiple(ObserverSet::EMPTY.with(0).with(3))
    );
    assert_eq!((events[2].kind, events[2].k), (EventKind::Clear, 13));
    assert!(events[2].observers.is_empty());
}

/// With a second raise count, an observer raises after one sample when none is raised but
/// needs four beside a raised one: a three-sample brush of another threshold is not told
/// as a second fault, a four-sample one is; two crossing at once raise together.
#[test]
fn a_second_observer_beside_a_raised_one_needs_its_own_persistence() {
    let c = DetectionConfig {
        second_raise_after_samples: Some(4),
        ..cfg(1)
    };
    let th = ThresholdSource::Fixed {
        thresholds: [1.0; 4],
        arm_at: 0,
    };
    let mut d = Detector::new(&c, th.clone()).unwrap();
    let mut events = vec![];
    let mut feed = |r: [f64; 4], n: usize, d: &mut Detector| {
        for _ in 0..n {
            if let Some(e) = d.step(&r).event {
                events.push(e);
            }
        }
    };
    feed([0.5, 0.5, 0.5, 2.0], 1, &mut d); // observer 4 raises at once (k = 0)
    feed([2.0, 0.5, 0.5, 2.0], 3, &mut d); // observer 1 brushes for 3 samples: nothing
    feed([0.5, 0.5, 0.5, 2.0], 2, &mut d);
    feed([2.0, 0.5, 0.5, 2.0], 4, &mut d); // 4 samples: it joins at the 4th (k = 9)
    assert_eq!(events.len(), 2, "{events:?}");
    assert_eq!((events[0].kind, events[0].k), (EventKind::Raise, 0));
    assert_eq!(events[0].fault, Some(Fault::CoolantLeak));
    assert_eq!(events[1].k, 9);
    assert_eq!(
        events[1].observers.numbers().collect::<Vec<_>>(),
        vec![1, 4]
    );
    let mut d = Detector::new(&c, th).unwrap();
    let e = d
        .step(&[2.0, 0.5, 0.5, 2.0])
        .event
        .expect("both raise at once");
    assert_eq!(e.observers.numbers().collect::<Vec<_>>(), vec![1, 4]);
}

#[test]
fn baseline_samples_never_vote_and_set_the_thresholds() {
    let c = DetectionConfig {
        window_samples: 1,
        persistence_samples: 2,
        kappa: 1.0,
        c_mad: 1.0,
        threshold_min: 0.0,
        ..DetectionConfig::default()
    };
    let mut d = Detector::new(&c, ThresholdSource::Baseline { samples: 4 }).unwrap();
    // A huge baseline value is in-sample: it moves the threshold, never raises.
    for r in [1.0, 3.0, 100.0, 2.0] {
        let s = d.step(&[r; 4]);
        assert!(!s.armed && s.event.is_none());
    }
    let th = d.thresholds().unwrap()[0];
    assert_eq!(th.median, 2.5);
    assert!((th.threshold - (2.5 + 1.0 + 1e-12)).abs() < 1e-9); // MAD of {1.5,0.5,97.5,0.5} = 1
    assert!(d.step(&[3.6; 4]).event.is_none());
    let e = d.step(&[3.6; 4]).event.unwrap();
    assert_eq!((e.k, e.observers.len()), (5, 4));
}

#[test]
fn bad_detection_config_is_an_error() {
    let c = DetectionConfig {
        kappa: f64::NAN,
        ..DetectionConfig::default()
    };
    let err = Detector::new(&c, ThresholdSource::Baseline { samples: 10 }).unwrap_err();
    assert!(err.to_string().contains("kappa"));
    let err = Detector::new(
        &DetectionConfig::default(),
        ThresholdSource::Fixed {
            thresholds: [1.0, 0.0, 1.0, 1.0],
            arm_at: 0,
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("observer 2"));
}

mod calibration {
    use tms_detection::{Calibration, CalibrationError, DetectionConfig};

    fn cal(n: usize) -> Result<Calibration, CalibrationError> {
        let cfg = DetectionConfig {
            window_samples: 10,
            ..DetectionConfig::default()
        };
        let m: [Vec<f64>; 4] = std::array::from_fn(|j| {
            (0..n)
                .map(|i| (j + 1) as f64 + (i % 7) as f64 * 0.01)
                .collect()
        });
        Calibration::from_conditioned(m, &cfg, 10, "test")
    }

    #[test]
    fn round_trips_and_warns_when_short() {
        let c = cal(100).unwrap();
        assert_eq!(c.independent_windows, 10);
        assert!(!c.warnings().is_empty(), "10 windows must warn");
        assert!(cal(1000).unwrap().warnings().is_empty());
        assert_eq!(Calibration::from_toml(&c.to_toml()).unwrap(), c);
        assert!(c.with_kappa(5.0).thresholds()[0] < c.thresholds()[0]);
    }

    #[test]
    fn too_short_and_bad_files_are_errors() {
        assert!(matches!(cal(5), Err(CalibrationError::TooShort { .. })));
        let mut text = cal(100).unwrap().to_toml();
        text = text.replacen("threshold = ", "threshold = -", 1);
        let err = Calibration::from_toml(&text).unwrap_err().to_string();
        assert!(
            err.contains("observer 1") && err.contains("threshold"),
            "{err}"
        );
        let err = Calibration::from_toml("source = 1")
            .unwrap_err()
            .to_string();
        assert!(err.contains("calibration file"), "{err}");
        let c = cal(100).unwrap();
        assert!(matches!(
            c.check_against(&DetectionConfig::default()),
            Err(CalibrationError::WindowMismatch { cal: 10, cfg: 500 })
        ));
    }
}

#[test]
fn a_short_gap_is_bridged_and_the_windows_go_on() {
    let c = DetectionConfig {
        window_samples: 4,
        persistence_samples: 2,
        max_gap_samples: 3,
        ..DetectionConfig::default()
    };
    let mut d = Detector::new(
        &c,
        ThresholdSource::Fixed {
            thresholds: [1.0; 4],
            arm_at: 0,
        },
    )
    .unwrap();
    for k in 0..10 {
        assert_eq!(d.step_seq(k, &[0.1; 4]).gap, Gap::None);
    }
    // Samples 10..=12 missing (3, the limit): the window keeps its samples and the
    // detector votes at once.
    let s = d.step_seq(13, &[0.1; 4]);
    assert_eq!(s.gap, Gap::Bridged { missing: 3 });
    assert!(s.armed);
    assert!((s.m[0] - 0.1).abs() < 1e-12, "the window went on");
    // Persistence counts across a bridged gap too: 2 samples above raise.
    assert!(d.step_seq(14, &[5.0; 4]).event.is_none());
    let s = d.step_seq(16, &[5.0; 4]);
    assert_eq!(s.gap, Gap::Bridged { missing: 1 });
    // m = mean(0.1, 0.1, 5, 5) = 2.55 > 1 twice (14: mean 1.325 > 1, 16).
    assert!(s.event.is_some() && s.armed);
}

/// A detector (window 4, persistence 2, gaps of up to 3 bridged, restart settle
/// `settle`) armed at once on fixed thresholds 1, fed samples 0..10 at 0.1: the gap tests
/// leave samples 10..19 out, the restart tests go on at 10.
fn before_a_long_gap(settle: Option<usize>) -> Detector {
    fed_to_ten(&long_gap_config(settle))
}

/// The config of [`before_a_long_gap`].
fn long_gap_config(settle: Option<usize>) -> DetectionConfig {
    DetectionConfig {
        window_samples: 4,
        persistence_samples: 2,
        max_gap_samples: 3,
        restart_settle_samples: settle,
        ..DetectionConfig::default()
    }
}

/// A detector of `c` armed at once on fixed thresholds 1, fed samples 0..10 at 0.1.
fn fed_to_ten(c: &DetectionConfig) -> Detector {
    let mut d = Detector::new(
        c,
        ThresholdSource::Fixed {
            thresholds: [1.0; 4],
            arm_at: 0,
        },
    )
    .unwrap();
    for k in 0..10 {
        d.step_seq(k, &[0.1; 4]);
    }
    d
}

#[test]
fn a_long_gap_restarts_the_windows_and_suspends_voting_for_two_windows() {
    let mut d = before_a_long_gap(None);
    // Samples 10..19 missing; the first after the gap is 20. The bank restarted there:
    // its start transient (here 9.0) decays over one window (20..23), then the windows
    // restart empty at 24 and refill; nobody votes before 28.
    for k in 20..28 {
        let r = if k < 24 { 9.0 } else { 5.0 };
        let s = d.step_seq(k, &[r; 4]);
        assert!(!s.armed && s.event.is_none(), "k {k}");
        if k == 20 {
            assert_eq!(s.m, [9.0; 4], "the window restarted empty");
            assert_eq!(s.gap, Gap::Restarted { missing: 10 });
        }
        if k == 24 {
            assert_eq!(s.m, [5.0; 4], "and again once the start has decayed");
        }
    }
    let s = d.step_seq(28, &[5.0; 4]);
    assert!(s.armed && s.event.is_none());
    let e = d.step_seq(29, &[5.0; 4]).event.unwrap();
    assert_eq!(e.k, 29);
}

/// A parity bank restarts from its first measurement (no start transient,
/// `restart_settle_samples = 0`, as `Setup` sets it): the windows restart at once and the
/// detector votes again a window after the gap, not two.
#[test]
fn after_a_restart_with_nothing_to_settle_voting_resumes_a_window_on() {
    let mut d = before_a_long_gap(Some(0));
    assert_eq!(d.config().restart_rearm_samples(), 4);
    for k in 20..24 {
        let s = d.step_seq(k, &[5.0; 4]);
        assert!(!s.armed && s.event.is_none(), "k {k}");
        assert_eq!(s.m, [5.0; 4], "the window restarted empty at the gap");
        if k == 20 {
            assert_eq!(s.gap, Gap::Restarted { missing: 10 });
        }
    }
    let s = d.step_seq(24, &[5.0; 4]);
    assert!(s.armed && s.event.is_none());
    let e = d.step_seq(25, &[5.0; 4]).event.unwrap();
    assert_eq!(e.k, 25);
}

#[test]
fn a_restarted_observer_holds_its_vote_for_a_window() {
    let mut d = before_a_long_gap(None);
    d.restart_observer(3, 10);
    assert_eq!(d.warming().numbers().collect::<Vec<_>>(), vec![4]);
    // Its start transient (huge, decaying) neither votes nor stays in its window.
    for k in 10..14 {
        let s = d.step_seq(k, &[0.1, 0.1, 0.1, 1e6]);
        assert!(s.event.is_none() && !s.above[3], "k {k}");
    }
    for k in 14..18 {
        let s = d.step_seq(k, &[0.1; 4]);
        assert!(s.event.is_none() && !s.above[3], "k {k}");
    }
    assert!(d.warming().is_empty());
    let s = d.step_seq(18, &[0.1; 4]);
    assert!(!s.above[3], "the transient has left the window");
    let s = d.step_seq(19, &[0.1, 0.1, 0.1, 9.0]);
    assert!(s.above[3]);
}

/// With a settle longer than a window (a transient model's rates), a restarted observer
/// waits that out, then a window.
#[test]
fn a_restarted_observer_waits_out_a_longer_settle() {
    let mut d = before_a_long_gap(Some(10));
    d.restart_observer(3, 10);
    for k in 10..24 {
        assert_eq!(d.warming().numbers().collect::<Vec<_>>(), vec![4], "k {k}");
        let r = if k < 20 { 1e6 } else { 0.1 };
        let s = d.step_seq(k, &[0.1, 0.1, 0.1, r]);
        assert!(s.event.is_none() && !s.above[3], "k {k}");
    }
    assert!(d.warming().is_empty());
    let s = d.step_seq(24, &[0.1; 4]);
    assert!(!s.above[3], "what it settled through is gone");
    let s = d.step_seq(25, &[0.1, 0.1, 0.1, 9.0]);
    assert!(s.above[3]);
}

fn fixed(window: usize, persistence: usize) -> Detector {
    let c = DetectionConfig {
        window_samples: window,
        persistence_samples: persistence,
        ..DetectionConfig::default()
    };
    Detector::new(
        &c,
        ThresholdSource::Fixed {
            thresholds: [1.0; 4],
            arm_at: 0,
        },
    )
    .unwrap()
}

#[test]
fn a_stale_observer_neither_votes_nor_moves_and_events_say_degraded() {
    let mut d = fixed(4, 2);
    for k in 0..10 {
        d.step_seq(k, &[0.1; 4]);
    }
    let without_4 = ObserverSet::ALL.without(3);
    // Observer 4's "residual" is garbage while it is stale: it must not count.
    let mut event = None;
    for k in 10..20 {
        let s = d.step_live(k, &[9.0, 0.1, 0.1, f64::NAN], without_4);
        assert!(!s.above[3] && s.m[3].is_finite(), "k {k}");
        event = event.or(s.event);
    }
    let e = event.expect("observer 1 raises");
    assert_eq!(e.fault, Some(Fault::PumpClog));
    assert!(e.degraded());
    assert_eq!(e.live, without_4);
    // Back with all four (observer 4 restarted): observer 1 clears while observer 4
    // still warms up (degraded); once it has refilled, events are complete again.
    d.restart_observer(3, 20);
    let clear = (20..28)
        .find_map(|k| d.step_seq(k, &[0.1; 4]).event)
        .expect("a clear");
    assert_eq!(clear.kind, EventKind::Clear);
    assert!(clear.degraded() && !clear.live.contains(3));
    let e = (28..40)
        .find_map(|k| d.step_seq(k, &[0.1, 9.0, 0.1, 0.1]).event)
        .expect("observer 2 raises");
    assert_eq!(e.fault, Some(Fault::PumpDegradation));
    assert!(!e.degraded());
}

#[test]
fn a_resumed_detector_refills_before_it_votes_and_keeps_sample_numbers() {
    let mut d = fixed(4, 1);
    d.resume_at(1000);
    for k in 1000..1004 {
        let s = d.step_seq(k, &[9.0; 4]);
        assert!(!s.armed && s.event.is_none(), "k {k}");
    }
    let e = d
        .step_seq(1004, &[9.0; 4])
        .event
        .expect("armed after a window");
    assert_eq!(e.k, 1004);
}

#[test]
fn a_resumed_detector_without_thresholds_takes_its_baseline_from_where_it_starts() {
    let c = DetectionConfig {
        window_samples: 4,
        persistence_samples: 1,
        ..DetectionConfig::default()
    };
    let mut d = Detector::new(&c, ThresholdSource::Baseline { samples: 20 }).unwrap();
    d.resume_at(5000);
    for k in 5000..5020 {
        assert!(!d.step_seq(k, &[0.1; 4]).armed, "k {k}");
    }
    assert!(d.thresholds().is_some());
    assert_eq!(d.arm_at(), 5020);
    let e = (5020..5040)
        .find_map(|k| d.step_seq(k, &[50.0; 4]).event)
        .expect("a raise on the new baseline");
    assert!(e.k >= 5020);
}

#[test]
fn durations_in_seconds_mean_the_same_time_at_any_rate() {
    let s = tms_detection::DetectionSettings::default();
    let at500 = s.at_rate(0.002).unwrap();
    assert_eq!(
        (
            at500.window_samples,
            at500.persistence_samples,
            at500.max_gap_samples
        ),
        (500, 25, 25)
    );
    assert_eq!(
        at500,
        DetectionConfig::default(),
        "MODEL.md's numbers at 500 Hz"
    );
    let at200 = s.at_rate(0.005).unwrap();
    assert_eq!(
        (
            at200.window_samples,
            at200.persistence_samples,
            at200.max_gap_samples
        ),
        (200, 10, 10)
    );
    assert!((at200.cusum_arl0_samples - 4e9).abs() < 1.0);
    let at50 = s.at_rate(0.02).unwrap();
    assert_eq!((at50.window_samples, at50.max_gap_samples), (50, 2));
    let bad = tms_detection::DetectionSettings {
        persistence_s: 0.0,
        ..s
    };
    assert!(bad
        .at_rate(0.002)
        .unwrap_err()
        .to_string()
        .contains("persistence_s"));
}

/// A bank whose settle is longer than a window (a transient model's rates, as `Setup`
/// sets it) is waited out at the start too: calibrated thresholds arm at the settle and
/// a window, not at two windows; with nothing to settle, at two windows as before.
#[test]
fn calibrated_thresholds_arm_after_the_banks_settle_when_it_is_longer() {
    for (settle, arm) in [(Some(10), 14u64), (Some(0), 8), (None, 8)] {
        let c = DetectionConfig {
            window_samples: 4,
            persistence_samples: 2,
            restart_settle_samples: settle,
            ..DetectionConfig::default()
        };
        let mut d = Detector::new(&c, ThresholdSource::calibrated([1.0; 4], &c)).unwrap();
        assert_eq!(d.arm_at(), arm, "settle {settle:?}");
        for k in 0..arm {
            let s = d.step(&[5.0; 4]);
            assert!(!s.armed && s.event.is_none(), "settle {settle:?}, k {k}");
        }
        assert!(d.step(&[5.0; 4]).armed);
        let e = d
            .step(&[5.0; 4])
            .event
            .expect("raises once armed and persistent");
        assert_eq!(e.k, arm + 1, "settle {settle:?}");
    }
}

/// A gap the bank bridged a transient model's rates across restarts with the observers'
/// settle alone; a longer one waits out the rates' settle too (`rates_*`, set by `Setup`).
#[test]
fn a_restart_waits_out_the_rates_settle_only_when_the_gap_was_too_long_to_bridge_them() {
    for (missing, settle) in [(6u64, 0u64), (12, 10)] {
        let c = DetectionConfig {
            rates_settle_samples: 10,
            rates_bridged_samples: 6,
            ..long_gap_config(Some(0))
        };
        assert_eq!(c.restart_settle_after(missing), settle as usize);
        let mut d = fed_to_ten(&c);
        let first = 10 + missing;
        let rearm = first + settle + 4;
        for k in first..rearm {
            let s = d.step_seq(k, &[5.0; 4]);
            assert!(!s.armed && s.event.is_none(), "gap {missing}, k {k}");
        }
        assert!(d.step_seq(rearm, &[5.0; 4]).armed, "gap {missing}");
    }
}
