//! Probe (issue 15, the general case): rigs drawn at random, none of them a setting the
//! product was developed on. Each is commissioned on 10 minutes of healthy flight, then
//! flies healthy flights and flights with each Table 2 fault (and a tenth of it) at 30 s;
//! one line per rig says what commissioning did and what the detector raised.
//! `cargo run --release -p tms-evaluation --example random_rigs -- RIGS FLIGHTS FIRST`
//! (default 8 rigs, 4 flights of each kind, first rig seed 1).
//! What is drawn: `tests/rigs/mod.rs`, `drawn_rig`. RIGS (comma-separated seeds) runs
//! only those; START prints a healthy flight's first 3 s, RAISES each fault's raises.

mod probe;

use probe::{fly, two_minute_flight, Error};
use tms_config::Config;
use tms_evaluation::commission::raises_on;
use tms_evaluation::{commission, CommissionOptions};
use tms_plant::{Fault, FaultInjection, Simulation};

const ONSET_S: f64 = 30.0;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |i: usize, default: u64| -> Result<u64, Error> {
        args.get(i)
            .map_or(Ok(default), |a| probe::parse("argument", a))
    };
    let (rigs, flights, first) = (arg(1, 8)?, arg(2, 4)?, arg(3, 1)?);
    let only: Option<Vec<u64>> = std::env::var("RIGS")
        .ok()
        .map(|v| v.split(',').map(|s| probe::parse("RIGS", s)).collect())
        .transpose()?;
    for rig in first..first + rigs {
        if only.as_ref().is_some_and(|o| !o.contains(&rig)) {
            continue;
        }
        let (rate, cfg, about) = probe::rigs::drawn_rig(rig);
        println!("rig {rig}: {about}");
        let setup = cfg.setup()?;
        let rec: Vec<_> =
            Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 7).collect();
        let t0 = std::time::Instant::now();
        let c = match commission(
            &cfg,
            &rec,
            "drawn rig",
            &CommissionOptions::default(),
            &|_| {},
        ) {
            Ok(c) => c,
            Err(e) => {
                println!("rig {rig}: commission refused: {e}");
                continue;
            }
        };
        let took = t0.elapsed().as_secs_f64();
        let flight = two_minute_flight(&c.config);
        let fsetup = flight.setup()?;
        let source = c.calibration.threshold_source(&fsetup.detection)?;
        if probe::switch("START") {
            for m in rec.iter().step_by((0.25 * rate) as usize).take(12) {
                println!(
                    "  recording t {:.2} y {:.2?} u {:.3?}",
                    m.t_s,
                    &m.y.as_slice()[..3],
                    m.u.as_slice()
                );
            }
            start_trace(&fsetup, &flight, &source)?;
        }
        let (mut false_alarms, mut fast, mut tenth) = (0, [0; 4], [0; 4]);
        let mut delays: [Vec<f64>; 4] = Default::default();
        let k = (ONSET_S * rate) as usize;
        for run in 0..flights {
            let seed = 100 + run;
            let healthy = raises_on(&fsetup, &source, &fly(&fsetup, &flight, &[], seed))?;
            if let Some((t, set)) = healthy.first() {
                false_alarms += 1;
                println!("rig {rig}: healthy flight {seed} raised {set:?} at {t:.2} s");
            }
            for f in Fault::ALL {
                let own = tms_detection::ObserverSet::EMPTY.with(f as usize);
                for (size, within_s) in [(1.0, 1.0), (0.1, 10.0)] {
                    let inj = FaultInjection::step(f, size * f.reference_magnitude(), k);
                    let samples = fly(&fsetup, &flight, &[inj], seed);
                    let raises = raises_on(&fsetup, &source, &samples)?;
                    if probe::switch("RAISES") && seed == 100 {
                        let at = |t: f64| samples.iter().find(|m| m.t_s >= t).map(|m| m.u);
                        println!(
                            "  {f:?} x{size}: raises {:.2?}; u at 29.9 s {:.3?}, 31 s {:.3?}",
                            &raises[..raises.len().min(4)],
                            at(29.9),
                            at(31.0)
                        );
                    }
                    let first = raises
                        .first()
                        .filter(|(t, set)| *set == own && *t >= ONSET_S);
                    if let Some((t, _)) = first {
                        if size == 1.0 {
                            delays[f as usize].push(t - ONSET_S);
                        }
                        if *t <= ONSET_S + within_s {
                            if size == 1.0 {
                                fast[f as usize] += 1;
                            } else {
                                tenth[f as usize] += 1;
                            }
                        }
                    }
                }
            }
        }
        let max_delay = delays.map(|d| {
            if d.len() as u64 == flights {
                format!("{:.2}", d.iter().copied().fold(0.0, f64::max))
            } else {
                format!("{} missed", flights - d.len() as u64)
            }
        });
        println!(
            "rig {rig}: commissioned in {took:.1} s, chosen {}; {false_alarms} false alarm(s) in {flights} healthy; Table 2 within 1 s {fast:?}, slowest {max_delay:?}; a tenth within 10 s {tenth:?}; predicted median MDF {:?}",
            c.chosen().label,
            c.chosen().predicted_mdf.map(|m| m.median.map(|v| (v * 1000.0).round() / 1000.0))
        );
    }
    Ok(())
}

/// The first 3 s of a healthy flight (seed 100): each observer's statistic over its
/// threshold and raw residual, in 0.05 s means.
fn start_trace(
    setup: &tms_config::Setup,
    flight: &Config,
    source: &tms_detection::ThresholdSource,
) -> Result<(), Error> {
    let s = fly(setup, flight, &[], 100);
    let r = tms_evaluation::commission::ratios_on(setup, source, &s)?;
    let res = probe::residuals(setup, &s);
    let every = ((0.05 / setup.t_s()) as usize).max(1);
    for i in (0..r.len().min((3.0 / setup.t_s()) as usize)).step_by(every) {
        println!(
            "  t {:.2} ratio {:.2?} r {:.4?} y {:.2?} u {:.3?}",
            r[i].0,
            r[i].1,
            res[i],
            &s[i].y.as_slice()[..3],
            s[i].u.as_slice()
        );
    }
    Ok(())
}
