//! What the issue-15 probes (`f4_probe`, `lag_probe`) share: the rig at a rate, the
//! 2-minute flight, environment switches that refuse a bad value, and the figures read
//! off a detector's ratio trace (statistic over threshold, per observer).

// Each probe uses a part of this.
#![allow(dead_code)]

#[path = "../../tests/rigs/mod.rs"]
pub mod rigs;

use tms_config::{Config, Setup};
use tms_evaluation::commission::rig_flights;
use tms_plant::{FaultInjection, Measurement, Simulation};

pub type Error = Box<dyn std::error::Error>;

/// A ratio trace: (t [s], statistic / threshold per observer).
pub type Ratios = [(f64, [f64; 4])];

/// The default config at `rate_hz` on five rig flights (what `commission` is run on).
pub fn rig_at(rate_hz: f64) -> Config {
    let mut cfg = Config::default();
    cfg.plant.t_s = 1.0 / rate_hz;
    cfg.scenario = rig_flights(5);
    cfg.scenario.rate_hz = Some(rate_hz);
    if switch("OTHER") {
        rigs::other_rig(&mut cfg.scenario);
    }
    if switch("THIRD") {
        rigs::third_rig(&mut cfg.scenario);
    }
    // DRAWN=seed: that drawn rig's settings, at this rate.
    if let Some(seed) = std::env::var("DRAWN").ok().and_then(|v| v.parse().ok()) {
        cfg = rigs::drawn_rig(seed).1;
        cfg.plant.t_s = 1.0 / rate_hz;
        cfg.scenario.rate_hz = Some(rate_hz);
    }
    cfg
}

/// One 2-minute flight of the commissioned config (the campaign's test flights).
pub fn two_minute_flight(commissioned: &Config) -> Config {
    let mut flight = commissioned.clone();
    flight.scenario.duration_s = 120.0;
    flight.scenario.heat_profile.truncate(8);
    flight.scenario.command_steps.truncate(6);
    flight
}

/// The flight's samples with these faults, on `seed`.
pub fn fly(setup: &Setup, cfg: &Config, faults: &[FaultInjection], seed: u64) -> Vec<Measurement> {
    Simulation::with_faults(&setup.plant, &setup.design.lin, &cfg.scenario, faults, seed).collect()
}

/// The four residuals of the bank over `samples`.
pub fn residuals(setup: &Setup, samples: &[Measurement]) -> Vec<[f64; 4]> {
    let mut bank = tms_observer::ObserverBank::new(&setup.plant, setup.design.clone());
    samples.iter().map(|m| bank.step(&m.y, &m.u).r).collect()
}

/// An environment variable parsed as `T`, `default` when unset; a bad value is an error
/// that names the variable.
pub fn env_or<T: std::str::FromStr>(name: &str, default: T) -> Result<T, Error>
where
    T::Err: std::fmt::Display,
{
    match std::env::var(name) {
        Ok(v) => parse(name, &v),
        Err(_) => Ok(default),
    }
}

/// `v` parsed as `T`, or an error naming `what` and the value.
pub fn parse<T: std::str::FromStr>(what: &str, v: &str) -> Result<T, Error>
where
    T::Err: std::fmt::Display,
{
    v.trim()
        .parse()
        .map_err(|e| format!("{what}={v}: {e}").into())
}

/// Whether a switch (an environment variable, any value) is set.
pub fn switch(name: &str) -> bool {
    std::env::var(name).is_ok()
}

/// Each observer's peak ratio and when it came.
pub fn peaks(r: &Ratios) -> ([f64; 4], [f64; 4]) {
    let (mut peak, mut at) = ([0.0f64; 4], [0.0f64; 4]);
    for (t, v) in r {
        for j in 0..4 {
            if v[j] > peak[j] {
                peak[j] = v[j];
                at[j] = *t;
            }
        }
    }
    (peak, at)
}

/// Observer `j` after a fault at `onset_s`: its ratio 1 s after, the delay of its first
/// ratio above 1 (NaN if none), and its peak 5 to 10 s after.
pub struct OnsetFigures {
    pub at_1s: f64,
    pub first_s: f64,
    pub plateau: f64,
}

pub fn onset_figures(r: &Ratios, j: usize, onset_s: f64) -> OnsetFigures {
    OnsetFigures {
        at_1s: r
            .iter()
            .find(|(t, _)| *t >= onset_s + 1.0)
            .map_or(f64::NAN, |(_, v)| v[j]),
        first_s: r
            .iter()
            .find(|(t, v)| *t >= onset_s && v[j] > 1.0)
            .map_or(f64::NAN, |(t, _)| t - onset_s),
        plateau: r
            .iter()
            .filter(|(t, _)| *t >= onset_s + 5.0 && *t <= onset_s + 10.0)
            .map(|(_, v)| v[j])
            .fold(0.0, f64::max),
    }
}

/// The moving mean of `v - centre` over `w` samples (over what there is at the start).
pub fn moving_means(v: &[f64], centre: f64, w: usize) -> Vec<f64> {
    let w = w.max(1);
    let mut acc = 0.0;
    (0..v.len())
        .map(|k| {
            acc += v[k] - centre;
            if k >= w {
                acc -= v[k - w] - centre;
            }
            acc / w.min(k + 1) as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peaks_and_onset_figures_read_the_trace() {
        let r: Vec<(f64, [f64; 4])> = (0..200)
            .map(|k| {
                let t = k as f64 * 0.1;
                let x = if t >= 2.5 { (t - 2.0).min(3.0) } else { 0.0 };
                (t, [0.1, 0.2, x, 0.0])
            })
            .collect();
        let (peak, at) = peaks(&r);
        assert_eq!(peak[2], 3.0);
        assert!((at[2] - 5.0).abs() < 1e-9, "{at:?}");
        let f = onset_figures(&r, 2, 2.0);
        assert!((f.at_1s - 1.0).abs() < 1e-9);
        assert!((f.first_s - 1.1).abs() < 1e-9, "{}", f.first_s);
        assert_eq!(f.plateau, 3.0);
        assert!(onset_figures(&r, 3, 2.0).first_s.is_nan());
    }

    #[test]
    fn moving_means_average_what_there_is_then_the_window() {
        let m = moving_means(&[1.0, 3.0, 5.0, 7.0], 1.0, 2);
        assert_eq!(m, [0.0, 1.0, 3.0, 5.0]);
    }

    #[test]
    fn a_bad_value_names_its_variable() {
        let e = parse::<f64>("WINDOW_S", "half").unwrap_err().to_string();
        assert!(e.starts_with("WINDOW_S=half:"), "{e}");
        assert_eq!(parse::<u64>("N", " 3 ").unwrap(), 3);
    }
}
