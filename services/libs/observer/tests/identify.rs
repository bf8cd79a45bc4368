//! Plant parameters fitted on healthy data: the HEX conductance is recovered from a
//! take-off recording of a plant whose UA differs from the design's; the HEX coolant
//! mass, which such a recording does not excite, is refused rather than guessed.

use tms_observer::{identify, IdentifyError, ObserverConfig};
use tms_plant::{
    OperatingPoint, PlantMismatch, PlantParams, ScenarioConfig, Simulation, TmsPlant, Vector2,
    Vector6,
};

/// 30 s of the reference scenario (heat step at 4 s) on a plant with `mismatch`.
fn recording(mismatch: PlantMismatch) -> Vec<(Vector6, Vector2)> {
    let plant = TmsPlant::new(PlantParams::default()).unwrap();
    let lin = plant.linearise(&OperatingPoint::default()).unwrap();
    let scenario = ScenarioConfig {
        duration_s: 30.0,
        mismatch,
        ..ScenarioConfig::paper()
    };
    Simulation::new(&plant, &lin, &scenario, None, 7)
        .map(|m| (m.y, m.u))
        .collect()
}

#[test]
fn ua_is_recovered_from_a_healthy_take_off_recording() {
    for truth in [0.9, 1.1] {
        let rec = recording(PlantMismatch {
            ua_scale: truth,
            ..PlantMismatch::default()
        });
        let id = identify(
            &PlantParams::default(),
            &OperatingPoint::default(),
            &ObserverConfig::paper(),
            &rec,
            &["ua_w_per_k".into()],
        )
        .unwrap();
        let p = &id.parameters[0];
        let want = PlantParams::default().ua_w_per_k * truth;
        assert!(
            (p.value - want).abs() < 0.005 * want,
            "UA x{truth}: fitted {} +- {}, truth {want}",
            p.value,
            p.sigma
        );
        assert!((p.value - want).abs() < 5.0 * p.sigma + 1.0, "{p:?}");
        // The bias was far above the noise; afterwards only noise is left.
        assert!(id.rms_before > 3.0 && id.rms_after < 1.5, "{id:?}");
        assert_eq!(id.params.ua_w_per_k, p.value);
    }
}

#[test]
fn an_unexcited_hex_mass_is_refused_and_bad_keys_are_named() {
    let rec = recording(PlantMismatch::default());
    let nominal = PlantParams::default();
    let op = OperatingPoint::default();
    let cfg = ObserverConfig::paper();
    let err = identify(&nominal, &op, &cfg, &rec, &["m_h_hex_kg".into()]).unwrap_err();
    assert!(
        matches!(
            err,
            IdentifyError::Unidentifiable {
                key: "m_h_hex_kg",
                ..
            }
        ),
        "{err}"
    );
    let err = identify(&nominal, &op, &cfg, &rec, &["t_s".into()]).unwrap_err();
    assert!(err.to_string().contains("\"t_s\""), "{err}");
    let err = identify(&nominal, &op, &cfg, &rec[..500], &["ua_w_per_k".into()]).unwrap_err();
    assert!(
        matches!(err, IdentifyError::TooShort { have: 500, .. }),
        "{err}"
    );
}

/// `identify_pinned` fits what the recording pins and refuses, with the excitation it
/// needs, what it does not: a take-off recording without pump steps pins UA and the
/// pump drag (seen at any speed), not the motor inductance.
#[test]
fn pinned_identification_fits_what_it_can_and_refuses_the_rest() {
    let mut mismatch = PlantMismatch::default();
    mismatch.scale.insert("k_l".into(), 1.05);
    mismatch.scale.insert("ua_w_per_k".into(), 0.95);
    let rec = recording(mismatch);
    let nominal = PlantParams::default();
    let keys: Vec<String> = ["ua_w_per_k", "k_l", "l_m"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let id = tms_observer::identify_pinned(
        &nominal,
        &OperatingPoint::default(),
        &ObserverConfig::paper(),
        &rec,
        &keys,
        0.02,
        |_| {},
    )
    .unwrap();
    let got = |k: &str| {
        id.fit
            .parameters
            .iter()
            .find(|p| p.key == k)
            .map(|p| p.value)
    };
    let k_l = got("k_l").expect("k_l pinned");
    assert!((k_l / (nominal.k_l * 1.05) - 1.0).abs() < 0.01, "k_l {k_l}");
    let ua = got("ua_w_per_k").expect("UA pinned");
    assert!(
        (ua / (nominal.ua_w_per_k * 0.95) - 1.0).abs() < 0.01,
        "UA {ua}"
    );
    let l_m = id
        .refused
        .iter()
        .find(|r| r.key == "l_m")
        .expect("l_m refused");
    assert!(l_m.sigma > 0.02 * l_m.value.abs() && l_m.needs.contains("pump command steps"));
    assert_eq!(
        id.fit.params.l_m, nominal.l_m,
        "a refused parameter keeps its value"
    );
}

/// 60 s of flights (heat steps, pump and fan command steps) on the design plant at 200
/// Hz, read through thermocouples of lags `lag_s` with white noise `sigma` (nothing else
/// off).
fn lagged_recording(lag_s: [f64; 6], sigma: f64) -> (PlantParams, Vec<(Vector6, Vector2)>) {
    let params = PlantParams {
        t_s: 0.005,
        sigma_y: [sigma, sigma, sigma, 0.0, 0.1, 0.1],
        ..PlantParams::default()
    };
    let plant = TmsPlant::new(params.clone()).unwrap();
    let cfg = ObserverConfig::default();
    let lin = plant
        .linearise_by(
            &OperatingPoint::default(),
            cfg.discretisation(params.t_s).unwrap(),
        )
        .unwrap();
    let mut scenario = ScenarioConfig {
        duration_s: 60.0,
        rate_hz: Some(200.0),
        command_steps: vec![
            [10.0, 0.82, 0.75],
            [15.0, 0.82, 0.72],
            [25.0, 0.8, 0.72],
            [30.0, 0.8, 0.75],
            [40.0, 0.78, 0.78],
            [50.0, 0.8, 0.75],
        ],
        ..ScenarioConfig::flight()
    };
    scenario.sensors.lag_s = lag_s;
    let rec = Simulation::new(&plant, &lin, &scenario, None, 7)
        .map(|m| (m.y, m.u))
        .collect();
    (params, rec)
}

/// Known HEX thermocouple lags are recovered within their bands from a minute of
/// simulated flights; a thermocouple that does not lag is refused (left uncompensated)
/// rather than given a lag; T_fc's is never fitted.
#[test]
fn sensor_lags_are_recovered_within_their_band_and_a_lagless_channel_is_refused() {
    for truth in [
        [0.8, 0.5, 0.3, 0.0, 0.0, 0.0],
        [0.0, 0.5, 0.0, 0.0, 0.0, 0.0],
    ] {
        let (params, rec) = lagged_recording(truth, 0.02);
        let id = tms_observer::identify_lags(
            &params,
            &OperatingPoint::default(),
            &ObserverConfig::default(),
            &rec,
            0.1,
            tms_observer::identify::LAG_MAX_RELATIVE_SIGMA,
            |_| {},
        )
        .unwrap();
        for (c, key) in [(1, "sensor_lag_s.T_h_out"), (2, "sensor_lag_s.T_c_out")] {
            let fitted = id.fitted.iter().find(|p| p.key == key);
            if truth[c] == 0.0 {
                assert!(fitted.is_none(), "{key} does not lag: {id:?}");
                assert!(id.refused.iter().any(|r| r.key == key));
                assert_eq!(id.lag.lag_s[c], 0.0);
                continue;
            }
            let p = fitted.unwrap_or_else(|| panic!("{key} not pinned: {id:?}"));
            assert!(
                (p.value - truth[c]).abs() < 3.0 * p.sigma + 0.02 * truth[c]
                    && p.sigma < 0.1 * truth[c],
                "{key}: {} +- {}, truth {}",
                p.value,
                p.sigma,
                truth[c]
            );
            assert_eq!(id.lag.lag_s[c], p.value);
        }
        assert!(id.refused.iter().any(|r| r.key == "sensor_lag_s.T_fc"));
        assert_eq!(id.lag.lag_s[0], 0.0);
        assert_eq!(id.lag.filter_s, 0.1);
        assert!(id.rms_after < id.rms_before, "{id:?}");
    }
}

/// With the rig's sensor noise (0.1 K) a minute pins T_c_out's lag, not T_h_out's:
/// whatever is returned is within its band, whatever is not is refused as unpinned.
#[test]
fn at_rig_noise_what_a_minute_does_not_pin_is_refused() {
    let truth = [0.8, 0.5, 0.3, 0.0, 0.0, 0.0];
    let (params, rec) = lagged_recording(truth, 0.1);
    let id = tms_observer::identify_lags(
        &params,
        &OperatingPoint::default(),
        &ObserverConfig::default(),
        &rec,
        0.1,
        tms_observer::identify::LAG_MAX_RELATIVE_SIGMA,
        |_| {},
    )
    .unwrap();
    let c_out = id
        .fitted
        .iter()
        .find(|p| p.key == "sensor_lag_s.T_c_out")
        .expect("T_c_out pinned");
    assert!((c_out.value - 0.3).abs() < 3.0 * c_out.sigma, "{c_out:?}");
    for r in &id.refused {
        assert!(r.sigma > 0.1 * r.value.abs(), "{r:?} refused though pinned");
    }
    for p in &id.fitted {
        assert!(p.sigma <= 0.1 * p.value, "{p:?}");
    }
}
