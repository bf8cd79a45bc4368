//! One run of the reference scenario through the bank and the detector.

use tms_config::Setup;
use tms_detection::{
    Calibration, CalibrationError, Detector, DetectorStep, MovingAverage, Persistence, Threshold,
    ThresholdSource, Transition,
};
use tms_observer::{BankOutput, ObserverBank, PlainObserver};
use tms_plant::{FaultInjection, Measurement, Simulation, Vector6};

/// Where a run's thresholds come from.
#[derive(Debug, Clone, PartialEq)]
pub enum ThresholdPolicy {
    /// The paper's protocol: each run's own samples k < k_inj.
    RunBaseline,
    /// From a calibration made beforehand ([`ThresholdPolicy::calibrated`]); detection
    /// armed once the first window is full (k >= M), so an alarm before the fault is a
    /// false alarm.
    Calibrated(Box<ThresholdSource>),
}

impl ThresholdPolicy {
    /// The thresholds `cal` gives the setup's statistic, derived the way `diagnose` and
    /// the live aggregator derive them ([`Calibration::threshold_source`]: the paper's
    /// thresholds for the paper statistic, the residual statistics for the others), so an
    /// evaluation measures the detector they run.
    pub fn calibrated(setup: &Setup, cal: &Calibration) -> Result<Self, CalibrationError> {
        let source = cal.threshold_source(&setup.detection)?;
        Ok(Self::Calibrated(Box::new(source)))
    }

    /// The detector's thresholds in a run whose fault starts at `k_inj`.
    fn source(&self, k_inj: usize) -> ThresholdSource {
        match self {
            Self::RunBaseline => ThresholdSource::Baseline { samples: k_inj },
            Self::Calibrated(source) => (**source).clone(),
        }
    }
}

/// What one observer did in one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverRun {
    /// First k >= k_inj completing the persistence rule.
    pub k_detect: Option<usize>,
    /// The observer raised before k_inj (possible with fixed thresholds only): a false alarm.
    pub raised_before_inj: bool,
    /// max_{k >= k_inj} m_k / TH.
    pub max_over_threshold: f64,
    pub threshold: f64,
}

/// What one run of the scenario gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunResult {
    pub seed: u64,
    pub k_inj: usize,
    pub observers: [ObserverRun; 4],
    /// The plain (non-decoupled) observer, when asked for.
    pub plain: Option<ObserverRun>,
}

/// Runs the configured scenario with an optional fault, seeded. Thresholds come from
/// the run's own baseline k < k_inj (the paper's protocol).
pub fn run_scenario(
    setup: &Setup,
    fault: Option<(tms_plant::Fault, f64)>,
    seed: u64,
    with_plain: bool,
) -> RunResult {
    run_scenario_with(setup, fault, seed, with_plain, ThresholdPolicy::RunBaseline)
}

/// [`run_scenario`] with a choice of thresholds.
pub fn run_scenario_with(
    setup: &Setup,
    fault: Option<(tms_plant::Fault, f64)>,
    seed: u64,
    with_plain: bool,
    policy: ThresholdPolicy,
) -> RunResult {
    drive(setup, fault, seed, with_plain, policy, false, |_| {})
}

/// What the scenario loop saw at one sample, for a caller that records it (the traces
/// of the figures): the same loop scores the runs, so figures and Table 4 agree.
pub(crate) struct SampleView<'a> {
    /// The true (noise-free) state x_k.
    pub x_true: &'a Vector6,
    pub meas: &'a Measurement,
    /// xhat_{j,k}, when asked for.
    pub estimates: Option<&'a [Vector6; 4]>,
    pub bank: &'a BankOutput,
    pub detector: &'a DetectorStep,
    /// The plain observer's conditioned innovation norm, when it runs.
    pub plain_m: Option<f64>,
}

/// The scenario loop: simulate, observe, detect, score; `on_sample` sees every sample.
pub(crate) fn drive(
    setup: &Setup,
    fault: Option<(tms_plant::Fault, f64)>,
    seed: u64,
    with_plain: bool,
    policy: ThresholdPolicy,
    with_estimates: bool,
    mut on_sample: impl FnMut(&SampleView),
) -> RunResult {
    let cfg = &setup.config;
    let k_inj = cfg.scenario.k_inj(setup.t_s());
    let inj = fault.map(|(fault, magnitude)| FaultInjection {
        fault,
        magnitude,
        k_inj,
        shape: tms_plant::FaultShape::Step,
    });
    let mut bank = ObserverBank::new(&setup.plant, setup.design.clone());
    let Ok(mut det) = Detector::new(&setup.detection, policy.source(k_inj)) else {
        unreachable!("detection config validated by Config::setup, thresholds by the calibration");
    };
    let mut plain = with_plain.then(|| PlainRun::new(setup, k_inj));
    let mut obs = [ObserverRun {
        k_detect: None,
        raised_before_inj: false,
        max_over_threshold: 0.0,
        threshold: f64::NAN,
    }; 4];
    let mut max_m = [0.0f64; 4];
    let mut sim = Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, inj, seed);
    // Placed on the grid by their timestamps and bridged or restarted across gaps, as
    // the live pipeline and `diagnose` do (the simulated rig may drop and jitter).
    let mut grid = sensor_csv::Sequencer::new(setup.t_s());
    loop {
        let x_true = *sim.state();
        let Some(meas) = sim.next() else { break };
        let sensor_csv::Placement::Next { seq, missing } = grid.place(meas.t_s) else {
            continue;
        };
        if missing > 0 {
            bank.across_gap(missing, &meas.y, setup.detection.max_gap_samples);
        }
        let estimates = with_estimates.then(|| bank.estimates(&meas.y));
        let out = bank.step(&meas.y, &meas.u);
        let s = det.step_seq(seq, &out.r);
        let plain_m = plain
            .as_mut()
            .map(|p| p.step(setup, meas.k, &meas.y, &meas.u));
        on_sample(&SampleView {
            x_true: &x_true,
            meas: &meas,
            estimates: estimates.as_ref(),
            bank: &out,
            detector: &s,
            plain_m,
        });
        if !s.armed {
            continue;
        }
        for j in 0..4 {
            if meas.k < k_inj {
                obs[j].raised_before_inj |= s.raised[j];
                continue;
            }
            max_m[j] = max_m[j].max(s.m[j]);
            if s.raised[j] && obs[j].k_detect.is_none() {
                obs[j].k_detect = Some(meas.k);
            }
        }
    }
    if let Some(th) = det.thresholds() {
        for j in 0..4 {
            obs[j].threshold = th[j].threshold;
            obs[j].max_over_threshold = max_m[j] / th[j].threshold;
        }
    }
    RunResult {
        seed,
        k_inj,
        observers: obs,
        plain: plain.map(PlainRun::finish),
    }
}

/// The plain observer scored like one observer of the bank: same window, threshold
/// rule and persistence, on its innovation 1-norm.
struct PlainRun {
    obs: PlainObserver,
    ma: MovingAverage,
    baseline: Vec<f64>,
    k_inj: usize,
    threshold: Option<Threshold>,
    persistence: Persistence,
    result: ObserverRun,
    max_m: f64,
}

impl PlainRun {
    fn new(setup: &Setup, k_inj: usize) -> Self {
        let d = &setup.detection;
        Self {
            obs: PlainObserver::new(&setup.plant, &setup.design),
            ma: MovingAverage::new(d.window_samples),
            baseline: Vec::with_capacity(k_inj),
            k_inj,
            threshold: None,
            persistence: Persistence::new(d.persistence_samples, d.clear_samples()),
            result: ObserverRun {
                k_detect: None,
                raised_before_inj: false,
                max_over_threshold: 0.0,
                threshold: f64::NAN,
            },
            max_m: 0.0,
        }
    }

    /// Consumes one sample; returns the conditioned innovation norm m_k.
    fn step(&mut self, setup: &Setup, k: usize, y: &Vector6, u: &tms_plant::Vector2) -> f64 {
        let m = self.ma.push(self.obs.step(y, u));
        if k < self.k_inj {
            self.baseline.push(m);
            if k + 1 == self.k_inj {
                self.threshold = Some(Threshold::from_baseline(
                    &mut self.baseline,
                    &setup.detection,
                ));
            }
            return m;
        }
        let Some(th) = self.threshold else { return m };
        self.max_m = self.max_m.max(m);
        if self.persistence.update(m > th.threshold) == Transition::Raised
            && self.result.k_detect.is_none()
        {
            self.result.k_detect = Some(k);
        }
        m
    }

    fn finish(mut self) -> ObserverRun {
        if let Some(th) = self.threshold {
            self.result.threshold = th.threshold;
            self.result.max_over_threshold = self.max_m / th.threshold;
        }
        self.result
    }
}
