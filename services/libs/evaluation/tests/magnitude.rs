//! The fault-size estimate from the residual, on the reference scenario.

use tms_config::Config;
use tms_observer::MagnitudeEstimator;
use tms_plant::{Fault, FaultInjection, Simulation};

/// Estimates of fault `f` at magnitude `mag`, 1.2 s after onset and at the end of the run.
fn estimates(f: Fault, mag: f64, seed: u64) -> Vec<(f64, f64)> {
    let setup = Config::default().setup().unwrap();
    let d = &setup.design;
    let k_inj = setup.config.scenario.k_inj(setup.t_s());
    let inj = (mag > 0.0).then_some(FaultInjection {
        fault: f,
        magnitude: mag,
        k_inj,
        shape: tms_plant::FaultShape::Step,
    });
    let sim = Simulation::new(&setup.plant, &d.lin, &setup.config.scenario, inj, seed);
    let mut est = MagnitudeEstimator::for_observer(&setup.plant, d, f.number() - 1, 500);
    let mut out = Vec::new();
    for m in sim {
        est.push(&m.y, &m.u);
        if m.k == k_inj + 600 || m.k == setup.config.scenario.n_samples(setup.t_s()) - 1 {
            let e = est.estimate().unwrap();
            out.push((e.magnitude, e.band));
        }
    }
    out
}

#[test]
fn reference_magnitudes_are_estimated_within_ten_percent_inside_their_band() {
    for f in Fault::ALL {
        let mag = f.reference_magnitude();
        for seed in [1, 2, 3] {
            for (e, band) in estimates(f, mag, seed) {
                println!("{f:?} {mag} seed {seed}: {e:.4} +- {band:.4}");
                assert!(
                    (e - mag).abs() <= 0.1 * mag,
                    "{f:?} seed {seed}: {e} for {mag}"
                );
                assert!(
                    (e - mag).abs() <= band,
                    "{f:?} seed {seed}: {e} +- {band} misses {mag}"
                );
                assert!(band < 0.5 * mag, "{f:?}: band {band} says nothing");
            }
        }
    }
}

#[test]
fn small_faults_are_estimated_and_none_is_near_zero() {
    for f in Fault::ALL {
        let small = f.reference_magnitude() / 10.0;
        let (e, band) = estimates(f, small, 4)[1];
        assert!(
            (e - small).abs() <= band.max(0.1 * small),
            "{f:?}: {e} +- {band} for {small}"
        );
        let (e0, band0) = estimates(f, 0.0, 5)[1];
        assert!(e0 <= band0, "{f:?} fault-free: {e0} +- {band0}");
    }
}
