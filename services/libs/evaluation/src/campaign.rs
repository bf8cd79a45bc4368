//! Monte-Carlo campaigns (MODEL.md 7, Table 4): R runs per case, run r seeded S + r for
//! every case, spread over the cores, aggregated in run order so the result does not
//! depend on the thread count.

use crate::run::{run_scenario_with, ObserverRun, RunResult, ThresholdPolicy};
use rayon::prelude::*;
use serde::Serialize;
use tms_config::Setup;
use tms_plant::Fault;

/// One case of a campaign: fault-free, or one fault at one magnitude.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Case {
    /// None: fault-free (with the heat step).
    #[serde(skip)]
    pub fault: Option<Fault>,
    pub magnitude: f64,
}

impl Case {
    pub fn fault_free() -> Self {
        Self {
            fault: None,
            magnitude: 0.0,
        }
    }

    pub fn fault(fault: Fault, magnitude: f64) -> Self {
        Self {
            fault: Some(fault),
            magnitude,
        }
    }

    /// The spec's Table 4 cases: fault-free then the four faults at their Table 2 magnitudes.
    pub fn table4() -> Vec<Case> {
        std::iter::once(Case::fault_free())
            .chain(Fault::ALL.map(|f| Case::fault(f, f.reference_magnitude())))
            .collect()
    }

    /// 0 for fault-free, else 1..4.
    pub fn fault_number(&self) -> usize {
        self.fault.map_or(0, Fault::number)
    }
}

/// Statistics of one observer over the runs of one case.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ObserverStats {
    pub observer: usize,
    pub detected: usize,
    pub detected_pct: f64,
    /// Over the detecting runs; None when none detected.
    pub delay_mean_s: Option<f64>,
    /// Sample standard deviation (n - 1) over the detecting runs; 0 for one run.
    pub delay_std_s: Option<f64>,
    /// Mean over runs of max_{k >= k_inj} m / TH.
    pub max_over_threshold: f64,
    /// Smallest and largest per-run Max/theta.
    pub max_over_threshold_range: [f64; 2],
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseResult {
    pub fault: usize,
    pub fault_name: &'static str,
    pub magnitude: f64,
    pub per_observer: Vec<ObserverStats>,
    /// Runs in which any observer detected (false alarms for the fault-free case).
    pub runs_with_detection: usize,
    /// Runs in which an observer other than the matching one detected.
    pub runs_with_cross_detection: usize,
    /// Runs in which an observer raised before the fault (fixed thresholds only).
    pub runs_with_early_alarm: usize,
    pub plain: Option<ObserverStats>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CampaignResult {
    pub runs: usize,
    pub seed: u64,
    pub observer_form: &'static str,
    pub t_s: f64,
    pub k_inj: usize,
    /// None: each run's own baseline k < k_inj; otherwise how they were calibrated.
    pub thresholds: Option<String>,
    pub cases: Vec<CaseResult>,
}

impl CampaignResult {
    /// Fault-free runs with any detection, before or after k_inj.
    pub fn false_alarms(&self) -> Option<usize> {
        self.cases
            .iter()
            .find(|c| c.fault == 0)
            .map(|c| c.runs_with_detection.max(c.runs_with_early_alarm))
    }
}

fn stats(observer: usize, runs: &[ObserverRun], k_inj: usize, t_s: f64) -> ObserverStats {
    let delays: Vec<f64> = runs
        .iter()
        .filter_map(|r| r.k_detect)
        .map(|k| (k - k_inj) as f64 * t_s)
        .collect();
    let n = delays.len();
    let mean = (n > 0).then(|| delays.iter().sum::<f64>() / n as f64);
    let std = mean.map(|m| {
        if n < 2 {
            0.0
        } else {
            (delays.iter().map(|d| (d - m).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        }
    });
    let ratios: Vec<f64> = runs.iter().map(|r| r.max_over_threshold).collect();
    let lo = ratios.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    ObserverStats {
        observer,
        detected: n,
        detected_pct: if runs.is_empty() {
            0.0
        } else {
            100.0 * n as f64 / runs.len() as f64
        },
        delay_mean_s: mean,
        delay_std_s: std,
        max_over_threshold: ratios.iter().sum::<f64>() / ratios.len().max(1) as f64,
        max_over_threshold_range: [lo, hi],
    }
}

/// Runs every case R times and aggregates. `with_plain` adds the plain-observer baseline.
pub fn run_campaign(
    setup: &Setup,
    cases: &[Case],
    runs: usize,
    seed: u64,
    with_plain: bool,
) -> CampaignResult {
    run_campaign_with(
        setup,
        cases,
        runs,
        seed,
        with_plain,
        ThresholdPolicy::RunBaseline,
    )
}

/// [`run_campaign`] with a choice of thresholds.
pub fn run_campaign_with(
    setup: &Setup,
    cases: &[Case],
    runs: usize,
    seed: u64,
    with_plain: bool,
    policy: ThresholdPolicy,
) -> CampaignResult {
    run_campaign_observed(setup, cases, runs, seed, with_plain, policy, &|| {})
}

/// [`run_campaign_with`] that calls `on_run` once after each of its `cases.len() * runs`
/// runs, from whichever thread ran it (a progress bar's hook; the library does no I/O).
pub fn run_campaign_observed(
    setup: &Setup,
    cases: &[Case],
    runs: usize,
    seed: u64,
    with_plain: bool,
    policy: ThresholdPolicy,
    on_run: &(dyn Fn() + Sync),
) -> CampaignResult {
    let jobs: Vec<(usize, usize)> = (0..cases.len())
        .flat_map(|c| (0..runs).map(move |r| (c, r)))
        .collect();
    let results: Vec<RunResult> = jobs
        .par_iter()
        .map(|&(c, r)| {
            let case = cases[c];
            let result = run_scenario_with(
                setup,
                case.fault.map(|f| (f, case.magnitude)),
                seed.wrapping_add(r as u64),
                with_plain,
                policy.clone(),
            );
            on_run();
            result
        })
        .collect();
    aggregate(setup, cases, runs, seed, &results)
}

/// Aggregates results laid out case-major (case 0's R runs, then case 1's, ...).
pub fn aggregate(
    setup: &Setup,
    cases: &[Case],
    runs: usize,
    seed: u64,
    results: &[RunResult],
) -> CampaignResult {
    let t_s = setup.plant.p.t_s;
    let k_inj = setup.config.scenario.k_inj(t_s);
    let cases = cases
        .iter()
        .enumerate()
        .map(|(c, case)| {
            let rs = &results[c * runs..(c + 1) * runs];
            let per_observer = (0..4)
                .map(|j| {
                    let obs: Vec<ObserverRun> = rs.iter().map(|r| r.observers[j]).collect();
                    stats(j + 1, &obs, k_inj, t_s)
                })
                .collect();
            let detects = |r: &RunResult, j: usize| r.observers[j].k_detect.is_some();
            let own = case.fault.map(|f| f as usize);
            let plain: Vec<ObserverRun> = rs.iter().filter_map(|r| r.plain).collect();
            CaseResult {
                fault: case.fault_number(),
                fault_name: case.fault.map_or("fault-free", Fault::name),
                magnitude: case.magnitude,
                per_observer,
                runs_with_detection: rs.iter().filter(|r| (0..4).any(|j| detects(r, j))).count(),
                runs_with_cross_detection: rs
                    .iter()
                    .filter(|r| (0..4).any(|j| Some(j) != own && detects(r, j)))
                    .count(),
                runs_with_early_alarm: rs
                    .iter()
                    .filter(|r| r.observers.iter().any(|o| o.raised_before_inj))
                    .count(),
                plain: (!plain.is_empty()).then(|| stats(0, &plain, k_inj, t_s)),
            }
        })
        .collect();
    CampaignResult {
        runs,
        seed,
        observer_form: setup.design.form.name(),
        t_s,
        k_inj,
        thresholds: None,
        cases,
    }
}
