//! Probe (issue 15, F4): commission on rig flights at one rate, then run every candidate
//! detector (held or not) over healthy and leaky flights: each observer's healthy peak
//! over its threshold, and the leak's first raise and ratio at 1 s.
//! `cargo run --release -p tms-evaluation --example f4_probe -- 200 4` (rate, flights).
//! SIZES (leak sizes, comma-separated), MARGIN (commissioning's), NO_TRANSIENT; one of FITPEAK, SIDES, ANALYZE (with
//! LEAK and WINDOWS), DECOMP=T_S or TRACE runs that study instead of the candidates.

mod probe;

use probe::{env_or, fly, moving_means, onset_figures, parse, peaks, residuals, switch, Error};
use tms_config::Config;
use tms_evaluation::commission::{ratios_on, Commissioning};
use tms_evaluation::{commission, CommissionOptions};
use tms_plant::{Fault, FaultInjection, Measurement, Simulation};

const ONSET_S: f64 = 30.0;
/// Residuals before this are the observers settling, not data [s].
const SETTLE_S: f64 = 3.0;

/// What every study reads: the rate, the commissioning and its recording, the flight.
struct Probe {
    rate: f64,
    flights: u64,
    rec: Vec<Measurement>,
    c: Commissioning,
    flight: Config,
}

impl Probe {
    fn onset_k(&self) -> usize {
        (ONSET_S * self.rate) as usize
    }

    fn settle_k(&self) -> usize {
        (SETTLE_S * self.rate) as usize
    }

    /// The flight with a coolant leak of `size` at the onset, on `seed`.
    fn leak(
        &self,
        setup: &tms_config::Setup,
        cfg: &Config,
        size: f64,
        seed: u64,
    ) -> Vec<Measurement> {
        let inj = FaultInjection::step(Fault::CoolantLeak, size, self.onset_k());
        fly(setup, cfg, &[inj], seed)
    }
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().collect();
    let rate: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(200.0);
    let flights: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(4);
    let sizes: Vec<f64> = match std::env::var("SIZES") {
        Ok(v) => v
            .split(',')
            .map(|s| parse("SIZES", s))
            .collect::<Result<_, _>>()?,
        Err(_) => vec![0.5, 0.05],
    };
    let cfg = probe::rig_at(rate);
    let setup = cfg.setup()?;
    let rec: Vec<_> =
        Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 7).collect();
    let t0 = std::time::Instant::now();
    let margin = std::env::var("MARGIN").map_or(Ok(CommissionOptions::default().margin), |v| {
        parse("MARGIN", &v)
    })?;
    let options = CommissionOptions {
        margin,
        ..CommissionOptions::default()
    };
    let c = commission(&cfg, &rec, "probe", &options, &|m| {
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
    println!("calibration obs 4: {:?}", c.calibration.observers[3]);
    let mut flight = probe::two_minute_flight(&c.config);
    if switch("NO_TRANSIENT") {
        flight.observer.transient = None;
    }
    let p = Probe {
        rate,
        flights,
        rec,
        c,
        flight,
    };
    if switch("FITPEAK") {
        fit_peaks(&p)
    } else if switch("SIDES") {
        sides(&p)
    } else if switch("ANALYZE") {
        analyze(&p)
    } else if let Ok(at) = std::env::var("DECOMP") {
        decompose(&p, parse("DECOMP", &at)?)
    } else if switch("TRACE") {
        trace(&p)
    } else if switch("KERNEL") {
        kernel(&p)
    } else {
        candidates(&p, &sizes)
    }
}

/// Where observer 4's statistic peaks over the fit part, for the chosen detector: the 8
/// highest peaks at least 3 s apart, with the measurements there.
fn fit_peaks(p: &Probe) -> Result<(), Error> {
    let setup = p.c.config.setup()?;
    let source = p.c.calibration.threshold_source(&setup.detection)?;
    let cut = p.rec.partition_point(|s| s.t_s < p.c.fit_span_s[1]);
    let r = ratios_on(&setup, &source, &p.rec[..cut])?;
    let mut idx: Vec<usize> = (0..r.len()).filter(|&i| r[i].1[3].is_finite()).collect();
    idx.sort_by(|a, b| r[*b].1[3].total_cmp(&r[*a].1[3]));
    let mut shown: Vec<f64> = Vec::new();
    for &i in &idx {
        let t = r[i].0;
        if shown.iter().any(|s| (s - t).abs() < 3.0) {
            continue;
        }
        shown.push(t);
        let m = p
            .rec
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
    Ok(())
}

/// Each observer's healthy window means above and below its median, over 0.5 and 1 s.
fn sides(p: &Probe) -> Result<(), Error> {
    let setup = p.flight.setup()?;
    let runs: Vec<Vec<[f64; 4]>> = (0..p.flights)
        .map(|i| residuals(&setup, &fly(&setup, &p.flight, &[], 100 + i)))
        .collect();
    for j in 0..4 {
        let series: Vec<Vec<f64>> = runs
            .iter()
            .map(|v| v.iter().map(|r| r[j]).collect())
            .collect();
        let med = settled_median(&series, p.settle_k());
        for w_s in [0.5, 1.0] {
            let w = (w_s * p.rate) as usize;
            let (mut pos, mut neg) = (0.0f64, 0.0f64);
            for v in &series {
                for m in &moving_means(v, med, w)[p.settle_k()..] {
                    pos = pos.max(*m);
                    neg = neg.max(-m);
                }
            }
            println!(
                "observer {} window {w_s} s: healthy max above the median {pos:.4}, below {neg:.4}",
                j + 1
            );
        }
    }
    Ok(())
}

/// The median of the series past their settling.
fn settled_median(series: &[Vec<f64>], settle_k: usize) -> f64 {
    let mut all: Vec<f64> = series
        .iter()
        .flat_map(|v| v[settle_k.min(v.len())..].iter().copied())
        .collect();
    tms_detection::median(&mut all)
}

/// Observer 4's raw residual, with and without the transient model: per window, the
/// healthy flights' largest mean, when a leak's mean crosses 1.6 times it, and its mean
/// a while after the onset over it. LEAK (default 0.5) and WINDOWS (seconds,
/// comma-separated) change the study; the while is 1 s, or 10 s for a leak under 0.2.
fn analyze(p: &Probe) -> Result<(), Error> {
    let size = std::env::var("LEAK").map_or(Ok(0.5), |v| parse("LEAK", &v))?;
    let at_s: f64 = if size < 0.2 { 10.0 } else { 1.0 };
    for transient in [true, false] {
        let mut fc = p.flight.clone();
        if let Some(l) = fc.observer.sensor_lag.as_mut() {
            l.compensate = false;
        }
        if !transient {
            fc.observer.transient = None;
        }
        println!("transient model {transient}");
        let setup = fc.setup()?;
        let r4 = |size: f64, seed: u64| -> Vec<f64> {
            residuals(&setup, &p.leak(&setup, &fc, size, seed))
                .iter()
                .map(|r| r[3])
                .collect()
        };
        let healthy: Vec<Vec<f64>> = (0..p.flights).map(|i| r4(0.0, 100 + i)).collect();
        let windows: Vec<f64> = match std::env::var("WINDOWS") {
            Ok(v) => v
                .split(',')
                .map(|s| parse("WINDOWS", s))
                .collect::<Result<_, _>>()?,
            Err(_) => vec![0.1, 0.25, 0.5, 0.75, 1.0, 2.0],
        };
        let leak: Vec<Vec<f64>> = (0..p.flights).map(|i| r4(size, 100 + i)).collect();
        let med = settled_median(&healthy, p.settle_k());
        let k0 = p.onset_k();
        for &w_s in &windows {
            let w = (w_s * p.rate) as usize;
            let hmax = healthy_peak(healthy.iter().map(|v| moving_means(v, med, w)), p);
            let (times, at1): (Vec<f64>, Vec<f64>) = leak
                .iter()
                .map(|v| {
                    let m = moving_means(v, med, w);
                    let cross = crossing_s(&m, 1.6 * hmax, p);
                    let at = (k0 + (at_s * p.rate) as usize).min(m.len() - 1);
                    (cross, m[at] / hmax)
                })
                .unzip();
            println!("compensate false window {w_s} s: healthy max {hmax:.4}; leak {size} crosses 1.6x it at {times:.2?} s; at {at_s} s {at1:.2?} x healthy max");
        }
    }
    Ok(())
}

/// Observer 4's one-step error by channel, 0.1 s means, over 6 s from `at_s` on seed 102.
fn decompose(p: &Probe, at_s: f64) -> Result<(), Error> {
    let setup = p.flight.setup()?;
    let w = setup.design.observers[3].w;
    let s = fly(&setup, &p.flight, &[], 102);
    let lin = &setup.design.lin;
    let r = residuals(&setup, &s);
    let mut acc = [0.0f64; 7];
    let mut n = 0;
    for k in 1..s.len() {
        if s[k].t_s < at_s || s[k].t_s > at_s + 6.0 {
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
        acc[6] += r[k][3];
        n += 1;
        if n == (p.rate / 10.0) as usize {
            let per_channel: Vec<f64> = acc[..6]
                .iter()
                .map(|v| v / n as f64 / setup.t_s())
                .collect();
            println!(
                "t {:.2} W4.e per channel /t_s {per_channel:.3?} r4 {:.4} y {:.2?} u {:.3?}",
                s[k].t_s,
                acc[6] / n as f64,
                s[k].y.as_slice(),
                s[k].u.as_slice()
            );
            acc = [0.0; 7];
            n = 0;
        }
    }
    Ok(())
}

/// Observer 4's residual in 50 ms means from 0.5 s before to 3 s after the onset, healthy
/// and with a 0.5 leak, beside T_h_out and T_c_out.
fn trace(p: &Probe) -> Result<(), Error> {
    let setup = p.flight.setup()?;
    println!(
        "W_4 {:?} lambda {:?}",
        setup.design.observers[3].w,
        setup.design.lambdas()
    );
    for (label, size) in [("healthy", 0.0), ("leak", 0.5)] {
        let s = p.leak(&setup, &p.flight, size, 100);
        let r = residuals(&setup, &s);
        let (mut acc, mut n) = (0.0, 0);
        for (m, r) in s.iter().zip(&r) {
            if m.t_s >= ONSET_S - 0.5 && m.t_s <= ONSET_S + 3.0 {
                acc += r[3];
                n += 1;
                if n == (p.rate / 20.0) as usize {
                    println!(
                        "{label} t {:.2} r4 mean(50ms) {:.4} Th_out {:.3} Tc_out {:.3}",
                        m.t_s,
                        acc / n as f64,
                        m.y[1],
                        m.y[2]
                    );
                    (acc, n) = (0.0, 0);
                }
            }
        }
    }
    Ok(())
}

/// Every candidate over the flights: healthy peaks, and per leak size its ratio at 1 s,
/// first raise and plateau.
fn candidates(p: &Probe, sizes: &[f64]) -> Result<(), Error> {
    for cand in &p.c.candidates {
        let mut fc = p.flight.clone();
        fc.detection.statistic = cand.statistic;
        fc.detection.cusum_drifts = cand.cusum_drifts.clone();
        fc.detection.kappa = cand.kappa;
        fc.detection.window_s = cand.window_s;
        fc.detection.one_sided = cand.one_sided;
        let setup = fc.setup()?;
        let source = cand.calibration.threshold_source(&setup.detection)?;
        println!("== {}", cand.label);
        let mut peaks_all = [0.0f64; 4];
        for seed in (0..p.flights).map(|run| 100 + run) {
            let (peak, at) = peaks(&ratios_on(&setup, &source, &fly(&setup, &fc, &[], seed))?);
            for j in 0..4 {
                peaks_all[j] = peaks_all[j].max(peak[j]);
            }
            let mut line = format!("seed {seed} healthy peaks {peak:.2?} at {at:.1?};");
            for &size in sizes {
                let r = ratios_on(&setup, &source, &p.leak(&setup, &fc, size, seed))?;
                let o = onset_figures(&r, 3, ONSET_S);
                line += &format!(
                    " leak {size}: at 1 s {:.2}, first {:.2} s, plateau {:.2};",
                    o.at_1s, o.first_s, o.plateau
                );
            }
            println!("{line}");
        }
        println!("max healthy peaks {peaks_all:.2?}");
    }
    Ok(())
}

/// Observer 4's residual through a box of `w` then a box of `b` (a trapezoid kernel on the
/// one-step errors): the healthy flights' largest |mean|, when a 0.5 leak crosses 1.6 times
/// it, and its value at 1 s over it.
fn kernel(p: &Probe) -> Result<(), Error> {
    let setup = p.flight.setup()?;
    let size = env_or("LEAK", 0.5)?;
    let r4 = |size: f64, seed: u64| -> Vec<f64> {
        residuals(&setup, &p.leak(&setup, &p.flight, size, seed))
            .iter()
            .map(|r| r[3])
            .collect()
    };
    let healthy: Vec<Vec<f64>> = (0..p.flights).map(|i| r4(0.0, 100 + i)).collect();
    let leak: Vec<Vec<f64>> = (0..p.flights).map(|i| r4(size, 100 + i)).collect();
    let med = settled_median(&healthy, p.settle_k());
    let k0 = p.onset_k();
    let baseline = switch("BASELINE");
    for w_s in [0.1, 0.25, 0.5, 1.0] {
        for b_s in [0.0, 0.1, 0.25, 0.5, 2.0, 5.0, 10.0] {
            let (w, b) = ((w_s * p.rate) as usize, (b_s * p.rate) as usize);
            let stat = |v: &[f64]| {
                let m = moving_means(v, med, w);
                if baseline {
                    // The window's mean less the mean of the b samples before it.
                    let base = moving_means(v, med, b.max(1));
                    (0..m.len())
                        .map(|k| if k >= w { m[k] - base[k - w] } else { 0.0 })
                        .collect::<Vec<f64>>()
                } else {
                    moving_means(&m, 0.0, b)
                }
            };
            let hmax = healthy_peak(healthy.iter().map(|v| stat(v)), p);
            let (times, at1): (Vec<f64>, Vec<f64>) = leak
                .iter()
                .map(|v| {
                    let m = stat(v);
                    let cross = crossing_s(&m, 1.6 * hmax, p);
                    (cross, m[(k0 + p.rate as usize).min(m.len() - 1)] / hmax)
                })
                .unzip();
            let mut t = times.clone();
            t.sort_by(f64::total_cmp);
            println!(
                "w {w_s} b {b_s}: healthy max {hmax:.4}; leak {size} crosses 1.6x at median {:.2} max {:.2} s; at 1 s {:.2} (min) x",
                t[t.len() / 2],
                t[t.len() - 1],
                at1.iter().copied().fold(f64::INFINITY, f64::min)
            );
        }
    }
    Ok(())
}

/// The largest |value| of the series past their settling.
fn healthy_peak(series: impl Iterator<Item = Vec<f64>>, p: &Probe) -> f64 {
    series
        .map(|v| {
            v[p.settle_k().min(v.len())..]
                .iter()
                .fold(0.0f64, |a, b| a.max(b.abs()))
        })
        .fold(0.0f64, f64::max)
}

/// The time from the onset at which `m` first exceeds `level` [s] (NaN: never).
fn crossing_s(m: &[f64], level: f64, p: &Probe) -> f64 {
    let k0 = p.onset_k();
    (k0..m.len())
        .find(|&k| m[k] > level)
        .map_or(f64::NAN, |k| (k - k0) as f64 / p.rate)
}
