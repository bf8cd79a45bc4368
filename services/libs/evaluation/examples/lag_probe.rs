//! Probe (issue 15): commission on rig flights at one rate, with or without the sensor-lag
//! compensation, and print what the leak does in the first second and what healthy flights
//! peak at. `cargo run --release -p tms-evaluation --example lag_probe -- 200 0.1 3`
//! (rate, lag filter [s] or "none", flights). Switches: WINDOW_S, GIVEN_LAG (six lags,
//! comma-separated), ONSET (the faults' onset [s]), CROSS_TRACE (a fault number: its
//! ratios every 50 ms from the onset), SCALES (`lo,hi;lo,hi;...`), FORCE_FIXED,
//! NO_TRANSIENT, NO_DROP, and TRACE_SEED (with TRACE_FROM, TRACE_EVERY) for one healthy
//! flight's trace instead.

mod probe;

use probe::{env_or, fly, onset_figures, parse, peaks, switch, two_minute_flight, Error};
use tms_config::{Config, Setup};
use tms_detection::ThresholdSource;
use tms_evaluation::commission::{ratios_on, Commissioning};
use tms_evaluation::{commission, CommissionOptions};
use tms_plant::{Fault, FaultInjection, Simulation};

/// The faults' onset [s] unless ONSET gives another.
const ONSET_S: f64 = 30.0;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().collect();
    let rate: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(200.0);
    let filter: Option<f64> = args.get(2).and_then(|a| a.parse().ok());
    let flights: u64 = args.get(3).and_then(|a| a.parse().ok()).unwrap_or(3);
    let mut cfg = probe::rig_at(rate);
    cfg.detection.window_s = env_or("WINDOW_S", cfg.detection.window_s)?;
    let setup = cfg.setup()?;
    let rec: Vec<_> =
        Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 7).collect();
    let o = options(filter)?;
    let t0 = std::time::Instant::now();
    let c = commission(&cfg, &rec, "probe", &o, &|m| {
        eprintln!("[{:6.1}] {m}", t0.elapsed().as_secs_f64())
    })?;
    println!(
        "chosen {} peaks {:?} predicted {:?}",
        c.chosen().label,
        c.chosen().peak,
        c.chosen().predicted_mdf.map(|m| m.median)
    );
    let mut flight = two_minute_flight(&c.config);
    if switch("FORCE_FIXED") {
        flight.observer.schedule = tms_observer::Schedule::Fixed;
    }
    if switch("NO_TRANSIENT") {
        flight.observer.transient = None;
    }
    if switch("NO_DROP") {
        flight.scenario.sensors.drop_every_s = 0.0;
    }
    let setup = flight.setup()?;
    let source = c.calibration.threshold_source(&setup.detection)?;
    match std::env::var("TRACE_SEED") {
        Ok(seed) => trace(&c, &flight, &setup, &source, parse("TRACE_SEED", &seed)?),
        Err(_) => sweep(&flight, &setup, &source, rate, flights),
    }
}

/// The commissioning options the switches give.
fn options(filter: Option<f64>) -> Result<CommissionOptions, Error> {
    let sensor_lag_given = match std::env::var("GIVEN_LAG") {
        Ok(v) => {
            let mut l = [0.0; 6];
            for (i, x) in v.split(',').enumerate().take(6) {
                l[i] = parse("GIVEN_LAG", x)?;
            }
            Some(l)
        }
        Err(_) => None,
    };
    let scales_s = match std::env::var("SCALES") {
        Ok(v) => v
            .split(';')
            .map(|p| match p.split_once(',') {
                Some((lo, hi)) => Ok([parse("SCALES", lo)?, parse("SCALES", hi)?]),
                None => Err(format!("SCALES={v}: `{p}` is not `lo,hi`").into()),
            })
            .collect::<Result<_, Error>>()?,
        Err(_) => CommissionOptions::default().scales_s,
    };
    Ok(CommissionOptions {
        sensor_lag_filter_s: filter,
        sensor_lag_given,
        scales_s,
        ..CommissionOptions::default()
    })
}

/// One healthy flight from TRACE_FROM for 1.2 s: the ratios, then observer 4's residual and
/// direction beside the measurements.
fn trace(
    c: &Commissioning,
    flight: &Config,
    setup: &Setup,
    source: &ThresholdSource,
    seed: u64,
) -> Result<(), Error> {
    let from: f64 = env_or("TRACE_FROM", 69.9)?;
    let every: usize = env_or("TRACE_EVERY", 1)?;
    let healthy = fly(setup, flight, &[], seed);
    let r = ratios_on(setup, source, &healthy)?;
    for (t, v) in r
        .iter()
        .filter(|(t, _)| *t >= from && *t <= from + 1.2)
        .step_by(every.max(1))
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
    Ok(())
}

/// Per flight: the healthy peaks, then each fault at Table 2 and a tenth of it.
fn sweep(
    flight: &Config,
    setup: &Setup,
    source: &ThresholdSource,
    rate: f64,
    flights: u64,
) -> Result<(), Error> {
    let onset_s: f64 = env_or("ONSET", ONSET_S)?;
    for seed in (0..flights).map(|run| 100 + run) {
        let r = ratios_on(setup, source, &fly(setup, flight, &[], seed))?;
        let (peak, at) = peaks(&r);
        println!("seed {seed} healthy peaks {peak:.2?} at {at:.2?}");
        for f in Fault::ALL {
            for scale in [1.0, 0.1] {
                let k = (onset_s * rate) as usize;
                let inj = FaultInjection::step(f, f.reference_magnitude() * scale, k);
                let r = ratios_on(setup, source, &fly(setup, flight, &[inj], seed))?;
                let j = f as usize;
                // Each other observer's largest ratio over the 10 s after the onset.
                let mut each = [0.0f64; 4];
                for (_, v) in r
                    .iter()
                    .filter(|(t, _)| *t >= onset_s && *t <= onset_s + 10.0)
                {
                    for i in (0..4).filter(|i| *i != j) {
                        each[i] = each[i].max(v[i]);
                    }
                }
                let cross = format!("{each:.2?}");
                // CROSS_TRACE=fault number (1-4): that fault's ratios every 50 ms from the onset.
                if scale == 1.0 && std::env::var("CROSS_TRACE").ok() == Some(format!("{}", j + 1)) {
                    for (t, v) in r
                        .iter()
                        .filter(|(t, _)| *t >= onset_s - 0.1 && *t <= onset_s + 3.0)
                        .step_by((rate / 20.0).max(1.0) as usize)
                    {
                        println!("    t {t:.3} ratios {v:.2?}");
                    }
                }
                let o = onset_figures(&r, j, onset_s);
                println!(
                    "  {f:?} x{scale}: ratio at 1 s {:.2}, first > 1 at {:.2} s, plateau(5-10 s) {:.2}, others max {cross}",
                    o.at_1s, o.first_s, o.plateau
                );
            }
        }
    }
    Ok(())
}
