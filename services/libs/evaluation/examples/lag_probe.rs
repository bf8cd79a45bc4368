//! Probe (issue 15): commission on rig flights at one rate, with or without the sensor-lag
//! compensation, and print what the leak does in the first second and what healthy flights
//! peak at. `cargo run --release -p tms-evaluation --example lag_probe -- 200 0.1 3`
//! (rate, lag filter [s] or "none", flights).

use tms_config::Config;
use tms_evaluation::commission::{ratios_on, rig_flights};
use tms_evaluation::{commission, CommissionOptions};
use tms_plant::{Fault, FaultInjection, Simulation};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let rate: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(200.0);
    let filter: Option<f64> = args.get(2).and_then(|a| a.parse().ok());
    let flights: u64 = args.get(3).and_then(|a| a.parse().ok()).unwrap_or(3);
    let mut cfg = Config::default();
    cfg.plant.t_s = 1.0 / rate;
    cfg.scenario = rig_flights(5);
    cfg.scenario.rate_hz = Some(rate);
    if let Ok(w) = std::env::var("WINDOW_S") {
        cfg.detection.window_s = w.parse().unwrap();
    }
    let setup = cfg.setup().unwrap();
    let rec: Vec<_> =
        Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 7).collect();
    let o = CommissionOptions {
        sensor_lag_filter_s: filter,
        sensor_lag_given: std::env::var("GIVEN_LAG").ok().map(|v| {
            let mut l = [0.0; 6];
            for (i, x) in v.split(',').enumerate().take(6) {
                l[i] = x.trim().parse().unwrap();
            }
            l
        }),
        scales_s: std::env::var("SCALES").map_or_else(
            |_| CommissionOptions::default().scales_s,
            |v| {
                v.split(';')
                    .map(|p| {
                        let mut it = p.split(',').map(|x| x.trim().parse::<f64>().unwrap());
                        [it.next().unwrap(), it.next().unwrap()]
                    })
                    .collect()
            },
        ),
        ..CommissionOptions::default()
    };
    let t0 = std::time::Instant::now();
    let c = commission(&cfg, &rec, "probe", &o, &|m| {
        eprintln!("[{:6.1}] {m}", t0.elapsed().as_secs_f64())
    })
    .unwrap();
    println!(
        "chosen {} peaks {:?} predicted {:?}",
        c.chosen().label,
        c.chosen().peak,
        c.chosen().predicted_mdf.map(|m| m.median)
    );
    let mut flight = c.config.clone();
    flight.scenario.duration_s = 120.0;
    flight.scenario.heat_profile.truncate(8);
    flight.scenario.command_steps.truncate(6);
    if std::env::var("FORCE_FIXED").is_ok() {
        flight.observer.schedule = tms_observer::Schedule::Fixed;
    }
    if std::env::var("NO_TRANSIENT").is_ok() {
        flight.observer.transient = None;
    }
    if std::env::var("NO_DROP").is_ok() {
        flight.scenario.sensors.drop_every_s = 0.0;
    }
    let setup = flight.setup().unwrap();
    let source = c.calibration.threshold_source(&setup.detection).unwrap();
    let onset = 30.0;
    if let Ok(seed) = std::env::var("TRACE_SEED") {
        let seed: u64 = seed.parse().unwrap();
        let from: f64 = std::env::var("TRACE_FROM").map_or(69.9, |v| v.parse().unwrap());
        let healthy: Vec<_> =
            Simulation::with_faults(&setup.plant, &setup.design.lin, &flight.scenario, &[], seed)
                .collect();
        let r = ratios_on(&setup, &source, &healthy).unwrap();
        let every: usize = std::env::var("TRACE_EVERY").map_or(1, |v| v.parse().unwrap());
        for (t, v) in r
            .iter()
            .filter(|(t, _)| *t >= from && *t <= from + 1.2)
            .step_by(every)
        {
            println!("{t:.3} {:.3} {:.3} {:.3} {:.3}", v[0], v[1], v[2], v[3]);
        }
        let mut bank = tms_observer::ObserverBank::new(&setup.plant, setup.design.clone());
        for m in &healthy {
            let w = bank.directions()[3];
            let r = bank.step(&m.y, &m.u).r[3];
            let k = (m.t_s / setup.t_s()).round() as usize;
            if m.t_s >= from && m.t_s <= from + 0.6 && k.is_multiple_of(5) {
                println!(
                    "t {:.3} y {:.3?} u {:.3?} r4 {r:.4} W4 {:.4?}",
                    m.t_s,
                    m.y.as_slice(),
                    m.u.as_slice(),
                    w.as_slice()
                );
            }
        }
        println!(
            "transient model: {:?}",
            c.transient.as_ref().map(|t| &t.coefficients[3])
        );
        return;
    }
    for run in 0..flights {
        let seed = 100 + run;
        let healthy: Vec<_> =
            Simulation::with_faults(&setup.plant, &setup.design.lin, &flight.scenario, &[], seed)
                .collect();
        let r = ratios_on(&setup, &source, &healthy).unwrap();
        let mut peak = [0.0f64; 4];
        let mut at = [0.0f64; 4];
        for (t, v) in &r {
            for j in 0..4 {
                if v[j] > peak[j] {
                    peak[j] = v[j];
                    at[j] = *t;
                }
            }
        }
        println!("seed {seed} healthy peaks {peak:.2?} at {at:.2?}");
        for f in Fault::ALL {
            for scale in [1.0, 0.1] {
                let k = (onset * rate) as usize;
                let inj = FaultInjection::step(f, f.reference_magnitude() * scale, k);
                let s: Vec<_> = Simulation::with_faults(
                    &setup.plant,
                    &setup.design.lin,
                    &flight.scenario,
                    &[inj],
                    seed,
                )
                .collect();
                let r = ratios_on(&setup, &source, &s).unwrap();
                let j = f as usize;
                let at1 = r
                    .iter()
                    .find(|(t, _)| *t >= onset + 1.0)
                    .map_or(f64::NAN, |(_, v)| v[j]);
                let cross = r
                    .iter()
                    .filter(|(t, _)| *t >= onset && *t <= onset + 10.0)
                    .map(|(_, v)| (0..4).filter(|i| *i != j).map(|i| v[i]).fold(0.0, f64::max))
                    .fold(0.0, f64::max);
                let first = r
                    .iter()
                    .find(|(t, v)| *t >= onset && v[j] > 1.0)
                    .map_or(f64::NAN, |(t, _)| t - onset);
                let plateau = r
                    .iter()
                    .filter(|(t, _)| *t >= onset + 5.0 && *t <= onset + 10.0)
                    .map(|(_, v)| v[j])
                    .fold(0.0, f64::max);
                println!(
                    "  {f:?} x{scale}: ratio at 1 s {at1:.2}, first > 1 at {first:.2} s, plateau(5-10 s) {plateau:.2}, others max {cross:.2}"
                );
            }
        }
    }
}
