//! The traces behind the figures agree with the evaluation and show what MODEL.md says
//! the figures should show.

use tms_config::Config;
use tms_evaluation::{linearisation_trace, run_scenario, trace_scenario, Excitation, TraceOptions};
use tms_plant::Fault;

const ALL: TraceOptions = TraceOptions {
    estimates: true,
    plain: true,
};

#[test]
fn a_trace_is_scored_exactly_like_the_evaluation_run_of_the_same_seed() {
    let setup = Config::default().setup().unwrap();
    for fault in [
        None,
        Some((Fault::PumpClog, 0.4)),
        Some((Fault::CoolantLeak, 0.5)),
    ] {
        let t = trace_scenario(&setup, fault, 5, ALL);
        assert_eq!(t.result, run_scenario(&setup, fault, 5, true), "{fault:?}");
        let n = setup.config.scenario.n_samples(setup.t_s());
        assert_eq!(t.time_s.len(), n);
        assert_eq!(t.plain_m.len(), n);
        for j in 0..4 {
            assert_eq!(
                (t.m[j].len(), t.r[j].len(), t.estimates[j].len()),
                (n, n, n)
            );
            // Max/theta recomputed from the recorded m.
            let max = t.m[j][t.k_inj..].iter().copied().fold(0.0, f64::max);
            let th = t.result.observers[j].threshold;
            assert!((max / th - t.result.observers[j].max_over_threshold).abs() < 1e-12);
        }
    }
}

#[test]
fn fault_free_nothing_crosses_and_each_fault_crosses_only_its_observer() {
    let setup = Config::default().setup().unwrap();
    let ff = trace_scenario(&setup, None, 1, TraceOptions::default());
    assert!(
        ff.crossing_observers().is_empty(),
        "{:?}",
        ff.crossing_observers()
    );
    for f in Fault::ALL {
        let t = trace_scenario(
            &setup,
            Some((f, f.reference_magnitude())),
            1,
            TraceOptions::default(),
        );
        assert_eq!(t.crossing_observers(), vec![f as usize], "{f:?}");
        let d = t.delay_s(f as usize).expect("detected");
        assert!(
            d >= 24.0 * t.sample_period_s - 1e-12 && d < 5.0,
            "{f:?}: {d}"
        );
    }
}

#[test]
fn observer_estimates_track_the_true_temperatures_to_the_noise_level() {
    let setup = Config::default().setup().unwrap();
    let t = trace_scenario(&setup, None, 2, ALL);
    for j in 0..4 {
        let rmse = t.estimate_rmse(j, 500).unwrap();
        for i in 0..3 {
            // sigma_y = 0.1 K; an estimate that lost the state would be kelvins off.
            assert!(
                rmse[i] > 0.0 && rmse[i] < 0.2,
                "observer {j} state {i}: {rmse:?}"
            );
        }
    }
}

#[test]
fn the_linearisation_is_nearly_exact_for_the_heat_step_and_not_for_the_pump_faults() {
    let setup = Config::default().setup().unwrap();
    let heat = linearisation_trace(&setup, Excitation::HeatStep);
    let n = setup.config.scenario.n_samples(setup.t_s());
    assert_eq!((heat.nonlinear.len(), heat.linear.len()), (n, n));
    // Before the step both sit at x0.
    for k in 0..heat.k_step {
        for i in 0..6 {
            assert!((heat.nonlinear[k][i] - heat.x0[i]).abs() < 1e-6 * (1.0 + heat.x0[i].abs()));
            assert_eq!(heat.linear[k][i], heat.x0[i]);
        }
    }
    // The temperatures move by kelvins and the linear model follows them closely.
    for i in 0..3 {
        let nr = heat.nrmse_range[i].expect("temperature moves under the heat step");
        assert!(nr < 0.05, "heat step, state {i}: NRMSE {nr}");
    }
    // A pump degradation moves w_pump by ~100 rad/s, where k_L w^2 is far from linear.
    let pump = linearisation_trace(&setup, Excitation::Fault(Fault::PumpDegradation, 0.2));
    let w = tms_plant::idx::W_PUMP;
    assert!(
        pump.rmse[w] > 10.0 * heat.rmse[w].max(1e-6),
        "{} vs {}",
        pump.rmse[w],
        heat.rmse[w]
    );
    let moved = pump.nonlinear.last().unwrap()[w] - pump.x0[w];
    assert!(moved < -50.0, "w_pump moved by {moved}");
}
