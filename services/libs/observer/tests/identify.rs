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
