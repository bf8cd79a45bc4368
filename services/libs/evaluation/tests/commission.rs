//! Commissioning on a simulated rig (issue 15): every imperfection of
//! `ScenarioConfig::rig()` on (parameters off by several percent, lagging, coloured,
//! quantised sensors, jitter, lost samples), a healthy recording of several flights,
//! then healthy and faulty flights of other seeds through the commissioned detector; and
//! the same on another rig whose every imperfection is set otherwise ([`OTHER_RIG`]), and
//! on a third whose plant is off in parameters commissioning cannot fit ([`THIRD_RIG`]);
//! and on rigs drawn at random (`rigs::drawn_rig`), none a setting it was developed on.
//! The default run is a short version of the first two and of the drawn rigs (10 minutes;
//! 3 flights at 200 Hz, 2 of the other rig at 500 Hz, 2 of drawn rig 7); `cargo test -p tms-evaluation --release --test
//! commission -- --ignored --nocapture` runs 100, 200 and 1000 Hz, the other rig at 250
//! and 500 Hz and the third at 400 Hz, with 10 minutes and 20 flights each and prints
//! what each fault did, and 8 drawn rigs with 4 flights each.

mod rigs;

use tms_config::Config;
use tms_evaluation::commission::{raises_and_peaks_on, raises_on, rig_flights};
use tms_evaluation::{commission, CommissionOptions};
use tms_plant::{Fault, FaultInjection, Simulation};

struct Outcome {
    false_alarms: usize,
    /// The first raise of each healthy flight that raised: (seed, time, observer bits).
    false_alarm_at: Vec<(u64, f64, u8)>,
    /// Each observer's largest statistic over its threshold in the healthy flights, and
    /// on the held-out part commissioning validated on.
    healthy_peak: [f64; 4],
    holdout_peak: [f64; 4],
    /// Per Table 2 fault: runs isolated by its own observer within 1 s of the onset, no
    /// other observer raising later in the flight ([`isolated_after`]).
    isolated_1s: [usize; 4],
    /// Per Table 2 fault: runs in which another observer raised after the onset (with
    /// its own or instead of it): a second fault told that is not there.
    crossed: [usize; 4],
    /// The same two at the cruise onset ([`CRUISE_ONSET_S`]: the commands off their
    /// take-off saturation, where the pump and fan faults reach the other observers if
    /// anywhere).
    isolated_1s_cruise: [usize; 4],
    crossed_cruise: [usize; 4],
    /// Per fault at a tenth of Table 2: runs isolated by its own observer within 10 s of
    /// the onset ([`isolated_after`]).
    isolated_tenth: [usize; 4],
    /// What commissioning predicted: the median onset's smallest isolated size, and the
    /// one isolated at 95 % of the held-out onsets.
    predicted: [Option<f64>; 4],
    predicted_at_rate: [Option<f64>; 4],
    /// Per Table 2 fault: the delay to isolation in each run isolated ([`isolated_after`]), s.
    delays: [Vec<f64>; 4],
    /// Per fault and scanned size: runs isolated by its own observer within 10 s
    /// ([`isolated_after`]) of an onset at 30 s and at [`CRUISE_ONSET_S`].
    size_scan: [Vec<(f64, [usize; 2])>; 4],
    /// The thermocouple lags it fitted or refused, and whether it compensates them.
    lags: String,
    /// The detector commissioning chose.
    chosen: String,
    /// The pump and fan commands at the onset of each healthy flight (where the faults'
    /// flights are injected: the rig's controller sets them).
    u_at_onset: Vec<[f64; 2]>,
}

impl Outcome {
    /// The commands at the onset, "pump min-max, fan min-max" over the flights.
    fn commands_at_onset(&self) -> String {
        let range = |i: usize| {
            let v = self.u_at_onset.iter().map(|u| u[i]);
            let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            });
            format!("{lo:.2}-{hi:.2}")
        };
        format!("pump {}, fan {}", range(0), range(1))
    }

    /// Per fault and onset (30 s, cruise): the smallest scanned size isolated within 10 s
    /// in at least 95 % of `flights`, with every larger scanned size (None: not even the
    /// largest); what the campaign measures of the MDF commissioning predicted.
    fn measured_mdf(&self, flights: usize) -> [[Option<f64>; 2]; 4] {
        let need = (0.95 * flights as f64).ceil() as usize;
        std::array::from_fn(|f| {
            let mut largest_first = self.size_scan[f].clone();
            largest_first.sort_by(|a, b| b.0.total_cmp(&a.0));
            std::array::from_fn(|at| {
                largest_first
                    .iter()
                    .take_while(|(_, n)| n[at] >= need)
                    .last()
                    .map(|(size, _)| *size)
            })
        })
    }
}

/// A simulated rig: what it changes of [`rig_flights`] (the reference rig, `deploy/rig.toml`).
struct Rig {
    name: &'static str,
    /// Applied to the scenario of the recording and of every flight.
    alter: fn(&mut tms_plant::ScenarioConfig),
    /// How close the fitted UA must come to the rig's (relative).
    ua_within: f64,
    /// From which rate [Hz] the recording's fan steps must pin the fan's time constant
    /// (infinite: never required).
    tau_fan_pinned_from_hz: f64,
}

/// The rig of `deploy/rig-flights.toml`.
const REFERENCE_RIG: Rig = Rig {
    name: "reference rig",
    alter: |_| {},
    ua_within: 0.01,
    // At 50 Hz the fan steps do not pin it (measured: refused), and that is not required.
    tau_fan_pinned_from_hz: 100.0,
};

/// Another rig, none of whose settings commissioning was developed on: the thermocouple
/// lags in another order and longer, coarser ADCs, more and slower coloured noise, more
/// jitter, random bursts of lost samples instead of one every 10 s, a more wandering
/// heat load, and its parameters off in other directions (UA +5 %, pump drag -4 %, fan
/// time constant -7 %, pump inertia +6 %, HEX coolant mass -3 %, motor resistance +5 %).
/// UA comes out about 1.3 % high: the conditioning heat, 7 kW for most of a flight,
/// is decoupled exactly only at the design point's 10 kW (the evaluation README, "On
/// another rig"). Its fan time constant is refused: the coarser, noisier fan speed does
/// not pin it to 2 %.
const OTHER_RIG: Rig = Rig {
    name: "other rig",
    ua_within: 0.02,
    tau_fan_pinned_from_hz: f64::INFINITY,
    alter: rigs::other_rig,
};

/// A third rig, with what commissioning cannot fit off too: the pump's flow coefficient
/// (+4 %), the fan's air-flow coefficient (-5 %), the stack's heat capacity (+10 %), the
/// air held in the HEX (+30 %) and the pump's torque constant (+3 %), beside UA -8 %, HEX
/// coolant mass +8 % and motor inductance +10 %; the lags longest on T_c_out (0.3 / 0.6 /
/// 0.9 s), coarse ADCs (0.05 K), slow coloured noise (3 s), single lost samples. The
/// flows are not measured, so UA comes out as what explains the HEX temperatures with
/// the flows as designed (x0.967 against the rig's 0.92: hence the wide `ua_within`),
/// and k_l as k_l / k_t (only their ratio sets the pump's speed).
const THIRD_RIG: Rig = Rig {
    name: "third rig",
    ua_within: 0.1,
    tau_fan_pinned_from_hz: f64::INFINITY,
    alter: rigs::third_rig,
};

#[test]
#[ignore = "long: 10 minutes of 400 Hz data of a third rig, 20 flights (cargo test -- --ignored)"]
fn commissioned_on_a_third_rig_at_400_hz_it_raises_nothing_on_20_flights() {
    campaign(&THIRD_RIG, "400");
}

/// The config of `flights` reference-rig flights at `rate_hz` with `alter` applied, and
/// its healthy recording (seed 7, or COMMISSION_SEED): what commissioning is run on.
fn rig_recording(
    rate_hz: f64,
    flights: usize,
    alter: impl FnOnce(&mut Config),
) -> (Config, Vec<tms_plant::Measurement>) {
    let mut cfg = Config::default();
    cfg.plant.t_s = 1.0 / rate_hz;
    cfg.scenario = rig_flights(flights);
    alter(&mut cfg);
    cfg.scenario.rate_hz = Some(rate_hz);
    let setup = cfg.setup().unwrap();
    let seed = std::env::var("COMMISSION_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(7);
    let rec = Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, seed).collect();
    (cfg, rec)
}

/// The default options, with the datasheet lags of COMMISSION_LAG_DATASHEET
/// (`T_h_out=0.5+-0.05`, comma-separated) when set: `launcher commission --sensor-lag-s`.
fn campaign_options() -> CommissionOptions {
    let sheets = std::env::var("COMMISSION_LAG_DATASHEET").unwrap_or_default();
    CommissionOptions {
        sensor_lag_datasheet: sheets
            .split(',')
            .filter(|e| !e.trim().is_empty())
            .map(|e| {
                e.parse()
                    .unwrap_or_else(|m| panic!("COMMISSION_LAG_DATASHEET: {m}"))
            })
            .collect(),
        ..CommissionOptions::default()
    }
}

/// Commissioning's progress lines, printed with COMMISSION_PROGRESS=1.
fn progress(m: &str) {
    if std::env::var_os("COMMISSION_PROGRESS").is_some() {
        eprintln!("  {m}");
    }
}

/// A commissioned config cut to one 2-minute flight (its own [scenario] is the same rig:
/// commissioning rescaled the mismatch to the fitted [plant]).
fn one_flight(commissioned: &Config) -> Config {
    let mut flight = commissioned.clone();
    flight.scenario.duration_s = 120.0;
    flight.scenario.heat_profile.truncate(8);
    flight.scenario.command_steps.truncate(6);
    flight
}

/// A flight of `flight` (set up as `setup`) with `faults`, seed `seed`.
fn fly(
    setup: &tms_config::Setup,
    flight: &Config,
    faults: &[FaultInjection],
    seed: u64,
) -> Vec<tms_plant::Measurement> {
    Simulation::with_faults(
        &setup.plant,
        &setup.design.lin,
        &flight.scenario,
        faults,
        seed,
    )
    .collect()
}

/// Commissions on `commission_flights` healthy flights of `rig` at `rate_hz` (seed 7),
/// then flies `flights` healthy flights and as many with each Table 2 fault at 30 s
/// (seeds 100..).
fn commission_and_fly(
    rig: &Rig,
    rate_hz: f64,
    commission_flights: usize,
    flights: usize,
    scan: &SizeScan,
) -> Outcome {
    let (cfg, rec) = rig_recording(rate_hz, commission_flights, |c| {
        (rig.alter)(&mut c.scenario)
    });
    let scale_of = |key: &str| cfg.scenario.mismatch.scale.get(key).copied().unwrap_or(1.0);
    // The model fits k_l with k_t as designed: only their ratio is seen (the pump's
    // steady speed balances k_t I against k_l w^2).
    let (k_l_scale, ua_scale, tau_fan_scale) = (
        scale_of("k_l") / scale_of("k_t"),
        scale_of("ua_w_per_k"),
        scale_of("tau_fan_s"),
    );
    let c = commission(&cfg, &rec, rig.name, &campaign_options(), &progress).unwrap();

    // What the rig's plant is: the fit must find the parameters the simulator scaled.
    let truth = |key: &str, scale: f64| {
        let mut p = tms_plant::PlantParams::default();
        *p.physical_mut(key).unwrap() * scale
    };
    let fitted = |key: &str| {
        c.identification
            .fit
            .parameters
            .iter()
            .find(|p| p.key == key)
    };
    eprintln!(
        "{}, {rate_hz} Hz: fitted {:?}; refused {:?}",
        rig.name,
        c.identification
            .fit
            .parameters
            .iter()
            .map(|p| format!(
                "{} {:.4e} +- {:.2e} (x{:.4})",
                p.key,
                p.value,
                p.sigma,
                p.value / p.nominal
            ))
            .collect::<Vec<_>>(),
        c.identification
            .refused
            .iter()
            .map(|r| r.key)
            .collect::<Vec<_>>()
    );
    let k_l = fitted("k_l").expect("k_l is pinned by any flight");
    assert!(
        (k_l.value / truth("k_l", k_l_scale) - 1.0).abs() < 0.01,
        "k_l {}",
        k_l.value
    );
    let ua = fitted("ua_w_per_k").expect("UA is pinned by any flight");
    assert!(
        (ua.value / truth("ua_w_per_k", ua_scale) - 1.0).abs() < rig.ua_within,
        "UA {}",
        ua.value
    );
    match fitted("tau_fan_s") {
        Some(tau) => assert!(
            (tau.value / truth("tau_fan_s", tau_fan_scale) - 1.0).abs() < 0.03,
            "tau_fan {}",
            tau.value
        ),
        None => assert!(
            rate_hz < rig.tau_fan_pinned_from_hz,
            "the fan steps pin its time constant"
        ),
    }
    for r in &c.identification.refused {
        assert!(
            r.sigma > 0.02 * r.value.abs(),
            "{} refused though pinned",
            r.key
        );
    }
    assert!(c.chosen().holds && c.chosen().false_alarms == 0);
    fly_commissioned(&c, rate_hz, flights, scan)
}

/// A second onset of the Table 2 faults [s]: in cruise (the heat steps down at 12 s; at
/// 30 s the stack's 65 s time constant still has the controller saturated on the
/// reference rig), where the commands have left their take-off saturation. At 30 s alone the
/// campaign missed that the plain transient model reads a pump degradation into observer
/// 4 at 1.2-6.6 times its threshold at 60 and 90 s (100 and 1000 Hz): two faults told.
const CRUISE_ONSET_S: f64 = 75.0;

/// The fault sizes a campaign flies besides Table 2 and its tenth, to measure the MDF:
/// the pump's and fan's as fractions of Table 2, the leak's as sizes.
struct SizeScan {
    fractions: Vec<f64>,
    leak_sizes: Vec<f64>,
}

impl SizeScan {
    const NONE: SizeScan = SizeScan {
        fractions: Vec::new(),
        leak_sizes: Vec::new(),
    };

    /// COMMISSION_FRACTIONS (default 0.005,0.01,0.02,0.05,0.1) and COMMISSION_LEAK_SIZES (default
    /// 0.2,0.3,0.4); "" scans none.
    fn from_env() -> Self {
        SizeScan {
            fractions: env_list("COMMISSION_FRACTIONS", "0.005,0.01,0.02,0.05,0.1"),
            leak_sizes: env_list("COMMISSION_LEAK_SIZES", "0.2,0.3,0.4"),
        }
    }

    fn sizes(&self, f: Fault) -> Vec<f64> {
        match f {
            Fault::CoolantLeak => self.leak_sizes.clone(),
            _ => self
                .fractions
                .iter()
                .map(|x| x * f.reference_magnitude())
                .collect(),
        }
    }
}

/// The comma-separated numbers of environment variable `key` (`default` when unset; ""
/// gives none).
fn env_list<T: std::str::FromStr>(key: &str, default: &str) -> Vec<T> {
    std::env::var(key)
        .unwrap_or_else(|_| default.into())
        .split(',')
        .filter_map(|r| r.trim().parse().ok())
        .collect()
}

/// The delay from the onset to the isolation of a fault whose own observers are `own`
/// in a flight's raises: the first raise is `own` alone, at or after the onset, and no
/// later raise of the flight names another observer (a fault read by a second observer
/// seconds later is told as two faults: not isolated). None: not isolated.
fn isolated_after(
    raises: &[(f64, tms_detection::ObserverSet)],
    own: tms_detection::ObserverSet,
    onset_s: f64,
) -> Option<f64> {
    let (t, set) = raises.first()?;
    (*set == own && *t >= onset_s && raises.iter().all(|(_, s)| *s == own)).then(|| t - onset_s)
}

/// `flights` healthy flights of other seeds (100..) through the commissioned detector,
/// and as many with each Table 2 fault and a tenth of it at 30 s, each of `scan`'s sizes
/// at 30 s and at [`CRUISE_ONSET_S`]
/// (its own [scenario] is the same rig: commissioning rescaled the mismatch to the fitted
/// [plant] and kept the controller's setpoint).
fn fly_commissioned(
    c: &tms_evaluation::Commissioning,
    rate_hz: f64,
    flights: usize,
    scan: &SizeScan,
) -> Outcome {
    let flight = one_flight(&c.config);
    let setup = flight.setup().unwrap();
    let source = c.calibration.threshold_source(&setup.detection).unwrap();
    let sim = |faults: &[FaultInjection], seed| fly(&setup, &flight, faults, seed);
    let mut out = Outcome {
        false_alarms: 0,
        false_alarm_at: Vec::new(),
        healthy_peak: [0.0; 4],
        holdout_peak: c.chosen().peak,
        isolated_1s: [0; 4],
        crossed: [0; 4],
        isolated_1s_cruise: [0; 4],
        crossed_cruise: [0; 4],
        isolated_tenth: [0; 4],
        predicted: c.chosen().predicted_mdf.map(|m| m.median),
        predicted_at_rate: c.chosen().predicted_mdf.map(|m| m.at_rate),
        delays: std::array::from_fn(|_| Vec::new()),
        size_scan: std::array::from_fn(|f| {
            scan.sizes(Fault::ALL[f])
                .into_iter()
                .map(|s| (s, [0; 2]))
                .collect()
        }),
        chosen: c.chosen().label.clone(),
        u_at_onset: Vec::new(),
        lags: format!(
            "fitted {:?}; refused {:?}; {}",
            c.sensor_lags
                .iter()
                .flat_map(|l| &l.fitted)
                .map(|p| (p.key, p.value, p.sigma))
                .collect::<Vec<_>>(),
            c.sensor_lags
                .iter()
                .flat_map(|l| &l.refused)
                .map(|r| (r.key, r.value, r.sigma))
                .collect::<Vec<_>>(),
            c.lag_compensation_note
        ),
    };
    let onset_s = 30.0;
    for run in 0..flights as u64 {
        let healthy = sim(&[], 100 + run);
        if let Some(m) = healthy.iter().find(|m| m.t_s >= onset_s) {
            out.u_at_onset.push([m.u[0], m.u[1]]);
        }
        let (raises, peak) = raises_and_peaks_on(&setup, &source, &healthy).unwrap();
        for (h, p) in out.healthy_peak.iter_mut().zip(peak) {
            *h = h.max(p);
        }
        out.false_alarms += usize::from(!raises.is_empty());
        if let Some((t, set)) = raises.first() {
            out.false_alarm_at.push((100 + run, *t, set.bits()));
        }
        for f in Fault::ALL {
            let k = (onset_s * rate_hz) as usize;
            let own = tms_detection::ObserverSet::EMPTY.with(f as usize);
            // The Table 2 size from `at` [s]: whether another observer raised, the delay
            // to isolation.
            let table2_at = |at: f64| {
                let k = (at * rate_hz) as usize;
                let inj = FaultInjection::step(f, f.reference_magnitude(), k);
                let raises = raises_on(&setup, &source, &sim(&[inj], 100 + run)).unwrap();
                (
                    raises.iter().any(|(t, set)| *t >= at && *set != own),
                    isolated_after(&raises, own, at),
                )
            };
            let (crossed, isolated) = table2_at(onset_s);
            out.crossed[f as usize] += usize::from(crossed);
            if let Some(d) = isolated {
                out.delays[f as usize].push(d);
                out.isolated_1s[f as usize] += usize::from(d <= 1.0);
            }
            let inj = FaultInjection::step(f, f.reference_magnitude() / 10.0, k);
            let raises = raises_on(&setup, &source, &sim(&[inj], 100 + run)).unwrap();
            if isolated_after(&raises, own, onset_s).is_some_and(|d| d <= 10.0) {
                out.isolated_tenth[f as usize] += 1;
            }
            let (crossed, isolated) = table2_at(CRUISE_ONSET_S);
            out.crossed_cruise[f as usize] += usize::from(crossed);
            out.isolated_1s_cruise[f as usize] += usize::from(isolated.is_some_and(|d| d <= 1.0));
        }
        for f in Fault::ALL {
            let own = tms_detection::ObserverSet::EMPTY.with(f as usize);
            for (size, n) in out.size_scan[f as usize].iter_mut() {
                for (i, at) in [onset_s, CRUISE_ONSET_S].into_iter().enumerate() {
                    let inj = FaultInjection::step(f, *size, (at * rate_hz) as usize);
                    let raises = raises_on(&setup, &source, &sim(&[inj], 100 + run)).unwrap();
                    if isolated_after(&raises, own, at).is_some_and(|d| d <= 10.0) {
                        n[i] += 1;
                    }
                }
            }
        }
    }
    out
}

#[test]
fn commissioned_on_a_200_hz_rig_it_raises_nothing_healthy_and_isolates_the_pump_faults() {
    // Ten minutes, as `launcher commission` asks: with six (three flights) the kappa-6
    // detector chosen raised observer 4 once in three healthy flights (seed 102, 78.9 s, a
    // low-flow stretch the shorter recording's fit part did not cover).
    quiet_and_fast_on_the_pump_faults(
        &commission_and_fly(&REFERENCE_RIG, 200.0, 5, 3, &SizeScan::NONE),
        3,
    );
}

/// No healthy flight raised, and the Table 2 pump clog and pump degradation were isolated
/// within 1 s in each of the `flights` runs.
fn quiet_and_fast_on_the_pump_faults(o: &Outcome, flights: usize) {
    assert_eq!(
        o.false_alarms, 0,
        "healthy flights must not alarm: (seed, t, observers) {:?}; chosen {}",
        o.false_alarm_at, o.chosen
    );
    assert_eq!(o.isolated_1s[0], flights, "a 0.4 clog isolated within 1 s");
    assert_eq!(
        o.isolated_1s[1], flights,
        "a 0.2 pump degradation isolated within 1 s"
    );
}

#[test]
fn commissioned_at_50_hz_a_pump_or_fan_fault_is_not_read_by_a_second_observer() {
    // At 50 Hz the plain transient model read a Table 2 pump degradation into observer 4
    // at 3.9 times its threshold (and the fan's at 1.3 times), 0.2 s after observer 2
    // raised: two faults told. The prediction sees it, and observer 4's model is fitted
    // blind to the other faults' rates.
    let o = commission_and_fly(&REFERENCE_RIG, 50.0, 5, 2, &SizeScan::NONE);
    quiet_and_fast_on_the_pump_faults(&o, 2);
    assert_eq!(
        (o.crossed, o.crossed_cruise),
        ([0; 4], [0; 4]),
        "a second observer raised during a Table 2 fault (flights per fault, at 30 s and in cruise)"
    );
    assert_eq!(
        o.isolated_1s[2], 2,
        "a 0.2 fan degradation isolated within 1 s"
    );
}

#[test]
#[ignore = "long: 10 minutes of 100, 200 and 1000 Hz rig data, 20 flights each (cargo test -- --ignored)"]
fn commissioned_at_100_200_and_1000_hz_it_raises_nothing_on_20_flights() {
    campaign(&REFERENCE_RIG, "100,200,1000");
}

#[test]
#[ignore = "long: 10 minutes of 250 and 500 Hz data of another rig, 20 flights each (cargo test -- --ignored)"]
fn commissioned_on_another_rig_at_250_and_500_hz_it_raises_nothing_on_20_flights() {
    campaign(&OTHER_RIG, "250,500");
}

#[test]
fn commissioned_on_another_rig_at_500_hz_it_raises_nothing_healthy_and_isolates_the_pump_faults() {
    quiet_and_fast_on_the_pump_faults(
        &commission_and_fly(&OTHER_RIG, 500.0, 5, 2, &SizeScan::NONE),
        2,
    );
}

#[test]
#[ignore = "long: 8 rigs drawn at random, 10 minutes each, 4 flights of each kind (cargo test -- --ignored)"]
fn commissioned_on_8_drawn_rigs_it_raises_nothing_and_isolates_the_pump_and_fan_faults() {
    // COMMISSION_DRAWN=1,2,9 runs those rigs' seeds.
    let seeds: Vec<u64> = env_list("COMMISSION_DRAWN", "1,2,3,4,5,6,7,8");
    on_drawn_rigs(&seeds, 4);
}

/// The short version: drawn rig 7 (100 Hz, 0.72/0.48/0.08 s lags, UA +5 %, HEX coolant
/// mass +7 %, pump flow +7 %; it throttles to 6-11 % pump and 5-6 % fan in cruise), 2
/// flights of each kind.
#[test]
fn commissioned_on_a_drawn_rig_it_raises_nothing_and_isolates_the_pump_and_fan_faults() {
    on_drawn_rigs(&[7], 2);
}

/// Each drawn rig of `seeds` commissioned on 10 minutes and flown `flights` times of each
/// kind, printed; none may raise when healthy, miss a Table 2 pump fault within 1 s, or the
/// fan's within 10 s.
fn on_drawn_rigs(seeds: &[u64], flights: usize) {
    let mut failed = Vec::new();
    for &seed in seeds {
        let (rate, cfg, about) = rigs::drawn_rig(seed);
        let setup = cfg.setup().unwrap();
        let rec: Vec<_> =
            Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 7).collect();
        let c = commission(
            &cfg,
            &rec,
            "drawn rig",
            &CommissionOptions::default(),
            &progress,
        )
        .unwrap_or_else(|e| panic!("drawn rig {seed} ({about}): commission refused: {e}"));
        let o = fly_commissioned(&c, rate, flights, &SizeScan::NONE);
        eprintln!(
            "drawn rig {seed} ({about}): {} false alarm(s) in {flights} healthy flights; commands at the onset {}; isolated (of {flights}, F1..F4): Table 2 within 1 s {:?}, within 10 s {:?}, another observer raised too {:?}, at {CRUISE_ONSET_S} s within 1 s {:?} (another observer too {:?}), a tenth within 10 s {:?}; predicted MDF median {:?}; chosen {}",
            o.false_alarms,
            o.commands_at_onset(),
            o.isolated_1s,
            o.delays.iter().map(|d| d.iter().filter(|t| **t <= 10.0).count()).collect::<Vec<_>>(),
            o.crossed,
            o.isolated_1s_cruise,
            o.crossed_cruise,
            o.isolated_tenth,
            o.predicted,
            o.chosen
        );
        // What holds on every rig: silence when healthy, the pump faults within 1 s, the
        // fan's within 10 s (within 1 s where the fan runs: at a few % of its command
        // its fault moves it by a few rad/s). The leak is printed, not required.
        let fan_10s = o.delays[2].iter().filter(|t| **t <= 10.0).count();
        if o.false_alarms > 0
            || o.isolated_1s[0] < flights
            || o.isolated_1s[1] < flights
            || fan_10s < flights
        {
            failed.push((seed, o.false_alarm_at.clone()));
        }
    }
    assert!(failed.is_empty(), "drawn rigs that raised when healthy or missed a pump or fan fault: (seed, false alarms) {failed:?}");
}

/// 20 healthy and faulty flights of `rig` at each of `default_rates` (or
/// COMMISSION_RATES), printed; no healthy flight may raise.
fn campaign(rig: &Rig, default_rates: &str) {
    let mut healthy = Vec::new();
    let scan = SizeScan::from_env();
    // COMMISSION_RATES=200 runs one rate.
    let rates: Vec<f64> = env_list("COMMISSION_RATES", default_rates);
    for &rate in &rates {
        let o = commission_and_fly(rig, rate, 5, 20, &scan);
        let spread = |v: &[f64]| {
            let mut v = v.to_vec();
            v.sort_by(f64::total_cmp);
            match (v.first(), v.get(v.len() / 2), v.last()) {
                (Some(a), Some(m), Some(b)) => format!("{a:.2}/{m:.2}/{b:.2}"),
                _ => "none".into(),
            }
        };
        eprintln!(
            "{}, {rate} Hz: {} false alarm(s) in 20 healthy flights {:?}; isolated (of 20, F1..F4): Table 2 within 1 s {:?} (another observer raised too in {:?}), at {CRUISE_ONSET_S} s {:?} (another observer too {:?}), a tenth of Table 2 within 10 s {:?}; Table 2 delay min/median/max [s] {:?}; predicted MDF median {:?}, at 95 % of onsets {:?}",
            rig.name,
            o.false_alarms,
            o.false_alarm_at,
            o.isolated_1s,
            o.crossed,
            o.isolated_1s_cruise,
            o.crossed_cruise,
            o.isolated_tenth,
            o.delays.iter().map(|d| spread(d)).collect::<Vec<_>>(),
            o.predicted,
            o.predicted_at_rate,
        );
        let sizes = |f: usize| {
            o.size_scan[f]
                .iter()
                .map(|(s, n)| format!("{s:.3}: {}/{}", n[0], n[1]))
                .collect::<Vec<_>>()
                .join(", ")
        };
        eprintln!(
            "  sizes isolated within 10 s (size: of 20 at 30 s / at {CRUISE_ONSET_S} s): F1 {}; F2 {}; F3 {}; F4 {}",
            sizes(0),
            sizes(1),
            sizes(2),
            sizes(3)
        );
        let size = |v: Option<f64>| v.map_or("none".to_string(), |v| format!("{v:.4}"));
        let mdf: Vec<String> = (0..4)
            .map(|f| {
                let [a, b] = o.measured_mdf(20)[f];
                format!(
                    "F{} {} / {} (predicted {} / {})",
                    f + 1,
                    size(a),
                    size(b),
                    size(o.predicted[f]),
                    size(o.predicted_at_rate[f])
                )
            })
            .collect();
        eprintln!(
            "  MDF measured (smallest scanned size isolated within 10 s in 95 % of the flights, and every larger one), at 30 s / at {CRUISE_ONSET_S} s, against the predicted median / at 95 % of the held-out onsets: {}",
            mdf.join("; ")
        );
        eprintln!(
            "  largest statistic / threshold, healthy flights {:.2?}, held-out part {:.2?}; commands at the onset: {}; chosen: {}; sensor lags: {}",
            o.healthy_peak,
            o.holdout_peak,
            o.commands_at_onset(),
            o.chosen,
            o.lags
        );
        if !o.false_alarm_at.is_empty() {
            eprintln!(
                "  false alarms (seed, t [s], observers): {:?}",
                o.false_alarm_at
            );
        }
        healthy.push(o.false_alarms);
    }
    assert!(healthy.iter().all(|n| *n == 0), "false alarms: {healthy:?}");
}

/// A change to the reference rig's config (the floor measurement's settings).
type RigSetting = fn(&mut Config);

/// What one rig setting leaves of a tenth-size leak against observer 4's healthy floor.
struct Floor {
    /// The window [s] and, at it, the leak's window mean (median over the flights, 1 s
    /// after the window has filled) and the largest healthy |window mean - median|.
    windows: Vec<(f64, f64, f64)>,
}

/// Observer 4's residual over a stream, as `diagnose` runs the bank (gaps bridged or
/// restarting): (time, r4).
fn observer_4_residual(
    setup: &tms_config::Setup,
    samples: &[tms_plant::Measurement],
) -> Vec<(f64, f64)> {
    let mut bank = tms_observer::ObserverBank::new(&setup.plant, setup.design.clone());
    let mut grid = sensor_csv::Sequencer::new(setup.t_s());
    let mut out = Vec::with_capacity(samples.len());
    for s in samples {
        let sensor_csv::Placement::Next { missing, .. } = grid.place(s.t_s) else {
            continue;
        };
        if missing > 0 {
            bank.across_gap(missing, &s.y, setup.detection.max_gap_samples);
        }
        out.push((s.t_s, bank.step(&s.y, &s.u).r[Fault::CoolantLeak as usize]));
    }
    out
}

/// Commissions on 10 minutes of the reference rig at 200 Hz with `alter` applied, then
/// reads observer 4's residual (before any detector) on the recording and on six healthy
/// flights, and on the same flights with a leak of a tenth of Table 2 (0.05) at 30 s.
fn leak_floor(alter: RigSetting) -> Floor {
    let rate_hz = 200.0;
    let (cfg, rec) = rig_recording(rate_hz, 5, alter);
    let c = commission(
        &cfg,
        &rec,
        "floor",
        &CommissionOptions::default(),
        &progress,
    )
    .unwrap();
    let flight = one_flight(&c.config);
    let setup = flight.setup().unwrap();
    let sim = |faults: &[FaultInjection], seed| fly(&setup, &flight, faults, seed);
    // The first 10 s hold the bank's start.
    let settled = |r: &[(f64, f64)]| -> Vec<(f64, f64)> {
        r.iter().filter(|x| x.0 > 10.0).copied().collect()
    };
    let recording = settled(&observer_4_residual(&setup, &rec));
    let mut r: Vec<f64> = recording.iter().map(|x| x.1).collect();
    let median = tms_detection::median(&mut r);
    let onset_s = 30.0;
    let k = (onset_s * rate_hz) as usize;
    let flights: Vec<_> = (100..106u64)
        .map(|seed| {
            let healthy = settled(&observer_4_residual(&setup, &sim(&[], seed)));
            let inj = FaultInjection::step(Fault::CoolantLeak, 0.05, k);
            let leak = settled(&observer_4_residual(&setup, &sim(&[inj], seed)));
            (healthy, leak)
        })
        .collect();
    let windows = [0.5, 1.0, 2.0, 4.0, 8.0]
        .iter()
        .map(|&w_s| {
            let w = (w_s * rate_hz) as usize;
            let means = |r: &[(f64, f64)]| -> Vec<(f64, f64)> {
                r.windows(w)
                    .map(|win| {
                        (
                            win[w - 1].0,
                            win.iter().map(|x| x.1).sum::<f64>() / w as f64 - median,
                        )
                    })
                    .collect()
            };
            let peak = |r: &[(f64, f64)]| means(r).iter().map(|x| x.1.abs()).fold(0.0, f64::max);
            let mut floor = peak(&recording);
            let mut signal = Vec::new();
            for (healthy, leak) in &flights {
                floor = floor.max(peak(healthy));
                let at = |r: &[(f64, f64)]| {
                    means(r)
                        .iter()
                        .find(|x| x.0 >= onset_s + w_s + 1.0)
                        .map_or(f64::NAN, |x| x.1)
                };
                signal.push(at(leak) - at(healthy));
            }
            signal.sort_by(f64::total_cmp);
            (w_s, signal[signal.len() / 2], floor)
        })
        .collect();
    Floor { windows }
}

/// Why a tenth-size leak is not isolated on the rig (the evaluation README, "How small a
/// leak"): observer 4's residual carries a 0.05 leak at about the size of its healthy
/// floor even averaged over 8 s, because of the coloured sensor noise and of the
/// plant-side wander (heat walk, conditioning heat, parameters off) each; with white
/// noise only the same leak stands several times above it. Prints each setting.
#[test]
#[ignore = "long: six commissionings at 200 Hz (cargo test -- --ignored)"]
fn a_tenth_size_leak_is_at_observer_4s_floor_on_the_rig_and_clear_of_it_with_white_noise() {
    let settings: [(&str, RigSetting); 6] = [
        ("the rig as it is", |_| {}),
        ("no conditioning-heat step or wander", |c| {
            for h in c.scenario.heat_profile.iter_mut() {
                h[2] = 0.0;
            }
            c.scenario.heat_walk_w_per_sqrt_s[1] = 0.0;
        }),
        ("no sensor lag, coloured noise or quantisation", |c| {
            let s = &mut c.scenario.sensors;
            s.lag_s = [0.0; 6];
            s.colored_sigma = [0.0; 6];
            s.quantum = [0.0; 6];
        }),
        (
            "no plant-side wander (heat walk, conditioning heat, parameters as designed)",
            |c| {
                for h in c.scenario.heat_profile.iter_mut() {
                    h[2] = 0.0;
                }
                c.scenario.heat_walk_w_per_sqrt_s = [0.0; 2];
                c.scenario.mismatch.scale.clear();
            },
        ),
        ("neither plant-side wander nor coloured noise", |c| {
            for h in c.scenario.heat_profile.iter_mut() {
                h[2] = 0.0;
            }
            c.scenario.heat_walk_w_per_sqrt_s = [0.0; 2];
            c.scenario.mismatch.scale.clear();
            c.scenario.sensors.colored_sigma = [0.0; 6];
        }),
        (
            "white noise only (no plant-side wander, sensor lag, colour or quantisation)",
            |c| {
                for h in c.scenario.heat_profile.iter_mut() {
                    h[2] = 0.0;
                }
                c.scenario.heat_walk_w_per_sqrt_s = [0.0; 2];
                c.scenario.mismatch.scale.clear();
                let s = &mut c.scenario.sensors;
                s.lag_s = [0.0; 6];
                s.colored_sigma = [0.0; 6];
                s.quantum = [0.0; 6];
            },
        ),
    ];
    let mut ratio_8s = Vec::new();
    for (name, alter) in settings {
        let f = leak_floor(alter);
        eprintln!(
            "{name}: window [s], 0.05 leak's window mean, healthy floor, ratio: {}",
            f.windows
                .iter()
                .map(|(w, s, fl)| format!("{w} {s:.2e} {fl:.2e} {:.2}", s / fl))
                .collect::<Vec<_>>()
                .join("; ")
        );
        let (_, s, fl) = f.windows[f.windows.len() - 1];
        ratio_8s.push(s / fl);
    }
    assert!(
        ratio_8s[0] < 1.0,
        "the rig's tenth-size leak over 8 s: {ratio_8s:?}"
    );
    assert!(ratio_8s[5] > 3.0, "with white noise only: {ratio_8s:?}");
}
