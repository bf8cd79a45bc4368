//! Probe (issue 15, F4): commission on rig flights at one rate, then run every candidate
//! detector (held or not) over healthy and leaky flights: each observer's healthy peak
//! over its threshold, and the leak's first raise and ratio at 1 s.
//! `cargo run --release -p tms-evaluation --example f4_probe -- 200 4` (rate, flights).

use tms_config::Config;
use tms_evaluation::commission::{ratios_on, rig_flights};
use tms_evaluation::{commission, CommissionOptions};
use tms_plant::{Fault, FaultInjection, Simulation};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let rate: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(200.0);
    let flights: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(4);
    let sizes: Vec<f64> = std::env::var("SIZES")
        .unwrap_or_else(|_| "0.5,0.05".into())
        .split(',')
        .filter_map(|v| v.parse().ok())
        .collect();
    let mut cfg = Config::default();
    cfg.plant.t_s = 1.0 / rate;
    cfg.scenario = rig_flights(5);
    cfg.scenario.rate_hz = Some(rate);
    let setup = cfg.setup()?;
    let rec: Vec<_> =
        Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 7).collect();
    let t0 = std::time::Instant::now();
    let c = commission(&cfg, &rec, "probe", &CommissionOptions::default(), &|m| {
        eprintln!("[{:6.1}] {m}", t0.elapsed().as_secs_f64())
    })?;
    for cand in &c.candidates {
        println!(
            "candidate {} holds {} peaks {:.3?} predicted median {:?} at rate {:?}",
            cand.label,
            cand.holds,
            cand.peak,
            cand.predicted_mdf.map(|m| m.median),
            cand.predicted_mdf.map(|m| m.at_rate)
        );
    }
    let mut flight = c.config.clone();
    flight.scenario.duration_s = 120.0;
    flight.scenario.heat_profile.truncate(8);
    flight.scenario.command_steps.truncate(6);
    if std::env::var("NO_TRANSIENT").is_ok() {
        flight.observer.transient = None;
    }
    let onset = 30.0;
    println!("calibration obs 4: {:?}", c.calibration.observers[3]);
    if std::env::var("FITPEAK").is_ok() {
        // Where observer 4's statistic peaks over the fit part, for the chosen detector.
        let setup = c.config.setup()?;
        let source = c.calibration.threshold_source(&setup.detection)?;
        let cut = rec.partition_point(|s| s.t_s < c.fit_span_s[1]);
        let r = ratios_on(&setup, &source, &rec[..cut])?;
        let mut idx: Vec<usize> = (0..r.len()).filter(|&i| r[i].1[3].is_finite()).collect();
        idx.sort_by(|a, b| r[*b].1[3].total_cmp(&r[*a].1[3]));
        let mut shown: Vec<f64> = Vec::new();
        for &i in &idx {
            let t = r[i].0;
            if shown.iter().any(|s| (s - t).abs() < 3.0) {
                continue;
            }
            shown.push(t);
            let m = rec
                .iter()
                .find(|m| m.t_s >= t)
                .ok_or_else(|| format!("no sample at or after t = {t} s"))?;
            println!(
                "fit part: observer 4 at {:.3} of threshold at t {t:.2} s; y {:.2?} u {:.3?}",
                r[i].1[3],
                m.y.as_slice(),
                m.u.as_slice()
            );
            if shown.len() >= 8 {
                break;
            }
        }
        return Ok(());
    }
    if std::env::var("SIDES").is_ok() {
        let setup = flight.setup()?;
        let runs: Vec<Vec<[f64; 4]>> = (0..flights)
            .map(|i| {
                let s: Vec<_> = Simulation::with_faults(
                    &setup.plant,
                    &setup.design.lin,
                    &flight.scenario,
                    &[],
                    100 + i,
                )
                .collect();
                let mut bank = tms_observer::ObserverBank::new(&setup.plant, setup.design.clone());
                s.iter().map(|m| bank.step(&m.y, &m.u).r).collect()
            })
            .collect();
        for j in 0..4 {
            let mut all: Vec<f64> = runs
                .iter()
                .flat_map(|v| v[(3.0 * rate) as usize..].iter().map(|r| r[j]))
                .collect();
            let med = tms_detection::median(&mut all);
            for w_s in [0.5, 1.0] {
                let w = (w_s * rate) as usize;
                let (mut pos, mut neg) = (0.0f64, 0.0f64);
                for v in &runs {
                    let mut acc = 0.0;
                    for k in 0..v.len() {
                        acc += v[k][j] - med;
                        if k >= w {
                            acc -= v[k - w][j] - med;
                        }
                        if k > (3.0 * rate) as usize {
                            let m = acc / w as f64;
                            pos = pos.max(m);
                            neg = neg.max(-m);
                        }
                    }
                }
                println!("observer {} window {w_s} s: healthy max above the median {pos:.4}, below {neg:.4}", j + 1);
            }
        }
        return Ok(());
    }
    if std::env::var("ANALYZE").is_ok() {
        for (compensate, transient) in [(false, true), (false, false)] {
            let mut fc = flight.clone();
            if let Some(l) = fc.observer.sensor_lag.as_mut() {
                l.compensate = compensate;
            }
            if !transient {
                fc.observer.transient = None;
            }
            println!("transient model {transient}");
            let setup = fc.setup()?;
            let r4 = |size: f64, seed: u64| -> Vec<f64> {
                let k = (onset * rate) as usize;
                let inj = FaultInjection::step(Fault::CoolantLeak, size, k);
                let s: Vec<_> = Simulation::with_faults(
                    &setup.plant,
                    &setup.design.lin,
                    &fc.scenario,
                    &[inj],
                    seed,
                )
                .collect();
                let mut bank = tms_observer::ObserverBank::new(&setup.plant, setup.design.clone());
                s.iter().map(|m| bank.step(&m.y, &m.u).r[3]).collect()
            };
            let healthy: Vec<Vec<f64>> = (0..flights).map(|i| r4(0.0, 100 + i)).collect();
            let leak: Vec<Vec<f64>> = (0..flights).map(|i| r4(0.5, 100 + i)).collect();
            let mut all: Vec<f64> = healthy
                .iter()
                .flat_map(|v| v[(3.0 * rate) as usize..].iter().copied())
                .collect();
            let med = tms_detection::median(&mut all);
            for w_s in [0.1, 0.25, 0.5, 0.75, 1.0, 2.0] {
                let w = (w_s * rate) as usize;
                let means = |v: &[f64]| -> Vec<f64> {
                    let mut out = vec![0.0; v.len()];
                    let mut acc = 0.0;
                    for k in 0..v.len() {
                        acc += v[k] - med;
                        if k >= w {
                            acc -= v[k - w] - med;
                        }
                        out[k] = acc / w.min(k + 1) as f64;
                    }
                    out
                };
                let hmax = healthy
                    .iter()
                    .map(|v| {
                        means(v)[(3.0 * rate) as usize..]
                            .iter()
                            .fold(0.0f64, |a, b| a.max(b.abs()))
                    })
                    .fold(0.0f64, f64::max);
                let k0 = (onset * rate) as usize;
                let times: Vec<f64> = leak
                    .iter()
                    .map(|v| {
                        let m = means(v);
                        (k0..m.len())
                            .find(|&k| m[k] > 1.6 * hmax)
                            .map_or(f64::NAN, |k| (k - k0) as f64 / rate)
                    })
                    .collect();
                let at1: Vec<f64> = leak
                    .iter()
                    .map(|v| means(v)[k0 + rate as usize] / hmax)
                    .collect();
                println!("compensate {compensate} window {w_s} s: healthy max {hmax:.4}; leak 0.5 crosses 1.6x it at {times:.2?} s; at 1 s {at1:.2?} x healthy max");
            }
        }
        return Ok(());
    }
    if let Ok(at) = std::env::var("DECOMP") {
        // Observer 4's one-step error by channel, 0.1 s means, over 6 s from `at` on seed 102.
        let at: f64 = at
            .parse()
            .map_err(|e| format!("DECOMP={at}: not a time in seconds: {e}"))?;
        let setup = flight.setup()?;
        let w = setup.design.observers[3].w;
        let s: Vec<_> =
            Simulation::with_faults(&setup.plant, &setup.design.lin, &flight.scenario, &[], 102)
                .collect();
        let lin = &setup.design.lin;
        let mut acc = [0.0f64; 7];
        let mut n = 0;
        let mut bank = tms_observer::ObserverBank::new(&setup.plant, setup.design.clone());
        for k in 1..s.len() {
            let r = bank.step(&s[k].y, &s[k].u).r[3];
            if s[k].t_s < at || s[k].t_s > at + 6.0 {
                continue;
            }
            let pred = setup.plant.step_by(
                lin.discretisation,
                &s[k - 1].y,
                &s[k - 1].u,
                &lin.d0,
                &tms_plant::Vector4::zeros(),
            );
            let e = s[k].y - pred;
            for c in 0..6 {
                acc[c] += w[c] * e[c];
            }
            acc[6] += r;
            n += 1;
            if n == (rate / 10.0) as usize {
                println!(
                    "t {:.2} W4.e per channel /t_s {:.3?} r4 {:.4} y {:.2?} u {:.3?}",
                    s[k].t_s,
                    acc[..6]
                        .iter()
                        .map(|v| v / n as f64 / setup.t_s())
                        .collect::<Vec<_>>(),
                    acc[6] / n as f64,
                    s[k].y.as_slice(),
                    s[k].u.as_slice()
                );
                acc = [0.0; 7];
                n = 0;
            }
        }
        return Ok(());
    }
    if std::env::var("TRACE").is_ok() {
        let setup = flight.setup()?;
        println!(
            "W_4 {:?} lambda {:?}",
            setup.design.observers[3].w,
            setup.design.lambdas()
        );
        for (label, size) in [("healthy", 0.0), ("leak", 0.5)] {
            let k = (onset * rate) as usize;
            let inj = FaultInjection::step(Fault::CoolantLeak, size, k);
            let s: Vec<_> = Simulation::with_faults(
                &setup.plant,
                &setup.design.lin,
                &flight.scenario,
                &[inj],
                100,
            )
            .collect();
            let mut bank = tms_observer::ObserverBank::new(&setup.plant, setup.design.clone());
            let mut acc = 0.0;
            let mut n = 0;
            for m in &s {
                let r = bank.step(&m.y, &m.u).r[3];
                if m.t_s >= onset - 0.5 && m.t_s <= onset + 3.0 {
                    acc += r;
                    n += 1;
                    if n == (rate / 20.0) as usize {
                        println!(
                            "{label} t {:.2} r4 mean(50ms) {:.4} Th_out {:.3} Tc_out {:.3}",
                            m.t_s,
                            acc / n as f64,
                            m.y[1],
                            m.y[2]
                        );
                        acc = 0.0;
                        n = 0;
                    }
                }
            }
        }
        return Ok(());
    }
    for cand in &c.candidates {
        let mut fc = flight.clone();
        fc.detection.statistic = cand.statistic;
        fc.detection.cusum_drifts = cand.cusum_drifts.clone();
        fc.detection.kappa = cand.kappa;
        let setup = fc.setup()?;
        let source = cand.calibration.threshold_source(&setup.detection)?;
        println!("== {}", cand.label);
        let mut peaks = [0.0f64; 4];
        for run in 0..flights {
            let seed = 100 + run;
            let sim = |faults: &[FaultInjection]| -> Vec<_> {
                Simulation::with_faults(&setup.plant, &setup.design.lin, &fc.scenario, faults, seed)
                    .collect()
            };
            let r = ratios_on(&setup, &source, &sim(&[]))?;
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
            for j in 0..4 {
                peaks[j] = peaks[j].max(peak[j]);
            }
            let mut line = format!("seed {seed} healthy peaks {peak:.2?} at {at:.1?};");
            for &size in &sizes {
                let k = (onset * rate) as usize;
                let inj = FaultInjection::step(Fault::CoolantLeak, size, k);
                let r = ratios_on(&setup, &source, &sim(&[inj]))?;
                let at1 = r
                    .iter()
                    .find(|(t, _)| *t >= onset + 1.0)
                    .map_or(f64::NAN, |(_, v)| v[3]);
                let first = r
                    .iter()
                    .find(|(t, v)| *t >= onset && v[3] > 1.0)
                    .map_or(f64::NAN, |(t, _)| t - onset);
                let plateau = r
                    .iter()
                    .filter(|(t, _)| *t >= onset + 5.0 && *t <= onset + 10.0)
                    .map(|(_, v)| v[3])
                    .fold(0.0, f64::max);
                line += &format!(
                    " leak {size}: at 1 s {at1:.2}, first {first:.2} s, plateau {plateau:.2};"
                );
            }
            println!("{line}");
        }
        println!("max healthy peaks {peaks:.2?}");
    }
    Ok(())
}
