//! The design away from the reference comfort: observers designed on the RK4 map for an
//! RK4 plant, and residual directions scheduled on the measured operating point when the
//! flight profile moves it. Noise-free, so what remains in a residual is model error.

use tms_observer::{BankDesign, ObserverBank, ObserverConfig, Schedule};
use tms_plant::{
    Fault, FaultInjection, Integrator, OperatingPoint, PlantParams, ScenarioConfig, Simulation,
    TmsPlant,
};

fn quiet_plant() -> TmsPlant {
    TmsPlant::new(PlantParams {
        sigma_y: [0.0; 6],
        ..PlantParams::default()
    })
    .unwrap()
}

fn bank(plant: &TmsPlant, cfg: &ObserverConfig) -> ObserverBank {
    let lin = plant
        .linearise_by(
            &OperatingPoint::default(),
            cfg.discretisation(plant.p.t_s).unwrap(),
        )
        .unwrap();
    ObserverBank::new(plant, BankDesign::new(&lin, plant.p.t_s, cfg).unwrap())
}

/// Largest |r_j| after the first 10 samples, per observer, over a run.
fn peaks(bank: &mut ObserverBank, sim: Simulation) -> [f64; 4] {
    let mut peak = [0.0f64; 4];
    for m in sim {
        let out = bank.step(&m.y, &m.u);
        if m.k > 10 {
            for j in 0..4 {
                peak[j] = peak[j].max(out.r[j].abs());
            }
        }
    }
    peak
}

#[test]
fn an_rk4_design_keeps_the_pump_fault_out_of_observer_1_on_an_rk4_plant() {
    let plant = quiet_plant();
    let scenario = ScenarioConfig {
        integrator: tms_plant::PlantIntegrator::Rk4,
        ..ScenarioConfig::paper()
    };
    let fault = FaultInjection::step(Fault::PumpDegradation, 0.2, scenario.k_inj(plant.p.t_s));
    let run = |cfg: &ObserverConfig| {
        let mut b = bank(&plant, cfg);
        let sim = Simulation::new(&plant, &b.design().lin, &scenario, Some(fault), 1);
        peaks(&mut b, sim)
    };
    let euler = run(&ObserverConfig::paper());
    let rk4 = run(&ObserverConfig {
        integrator: Integrator::Rk4,
        ..ObserverConfig::paper()
    });
    // Both see the fault on observer 2; the Euler design leaks it into observer 1 (0.41,
    // three times the sensor noise), the RK4 design 500 times less.
    assert!(euler[1] > 1.0 && rk4[1] > 1.0, "{euler:?} {rk4:?}");
    assert!(
        rk4[0] < 1e-2 * euler[0],
        "observer 1 under F2: Euler design {:e}, RK4 design {:e}",
        euler[0],
        rk4[0]
    );
}

#[test]
fn a_measured_schedule_keeps_the_leak_observer_blind_to_the_cruise_heat_change() {
    let plant = quiet_plant();
    let flight = ScenarioConfig::flight();
    let scenario = ScenarioConfig {
        heat_profile: flight.heat_profile,
        controller: flight.controller,
        ..ScenarioConfig::paper()
    };
    let run = |cfg: &ObserverConfig| {
        let mut b = bank(&plant, cfg);
        let sim = Simulation::new(&plant, &b.design().lin, &scenario, None, 1);
        peaks(&mut b, sim)
    };
    let fixed = run(&ObserverConfig::paper());
    let measured = run(&ObserverConfig {
        schedule: Schedule::Measured,
        ..ObserverConfig::paper()
    });
    let leak_gain = bank(&plant, &ObserverConfig::paper()).design().observers[3].target_sensitivity;
    // In leak units: the fixed design sees the cruise as a leak of about 2e-3.
    let (f, m) = (fixed[3] / leak_gain, measured[3] / leak_gain);
    assert!(f > 1e-3, "fixed design's cruise bias {f:e}");
    assert!(m < 0.1 * f, "measured schedule {m:e} vs fixed {f:e}");
}
