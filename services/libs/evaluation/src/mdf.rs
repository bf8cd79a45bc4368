//! The minimal detectable fault (issue 7): for each fault, the smallest magnitude on a
//! fine log grid that the matching observer detects in at least 95 % of R runs of the
//! reference scenario (MODEL.md 7) with no cross-detection, for a detector whose false
//! alarms are counted in N fault-free runs of the same scenario.
//!
//! The grid is 10^(i / P) for P points per decade between `min_magnitude` and the
//! fault's Table 2 magnitude (or `max_magnitude` if lower). The detection rate is taken as monotone in the magnitude, so the
//! search is a bisection on the grid index: the reported MDF passes and the grid point
//! just below it was evaluated and fails. Every point uses the same seeds S..S+R-1 (run
//! r seeded S + r, as in a campaign), the fault-free runs S..S+N-1; the result does not
//! depend on the thread count.

use crate::campaign::{run_campaign_with, Case, CaseResult};
use crate::run::ThresholdPolicy;
use rayon::prelude::*;
use serde::Serialize;
use tms_config::Setup;
use tms_plant::Fault;

/// Settings of the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MdfOptions {
    /// Runs per grid point R.
    pub runs: usize,
    /// Fault-free runs N for the false-alarm count.
    pub healthy_runs: usize,
    /// First seed S.
    pub seed: u64,
    /// Grid points per decade P.
    pub points_per_decade: usize,
    pub min_magnitude: f64,
    pub max_magnitude: f64,
    /// Detection rate that counts as detectable (0.95).
    pub rate: f64,
}

impl Default for MdfOptions {
    fn default() -> Self {
        Self {
            runs: 40,
            healthy_runs: 500,
            seed: 1,
            points_per_decade: 40,
            min_magnitude: 1e-6,
            max_magnitude: 0.9,
            rate: 0.95,
        }
    }
}

impl MdfOptions {
    /// Grid indices i with 10^(i / P) in [min, max].
    fn index_range(&self) -> (i64, i64) {
        let p = self.points_per_decade.max(1) as f64;
        let lo = (self.min_magnitude.log10() * p - 1e-9).ceil() as i64;
        let hi = (self.max_magnitude.log10() * p + 1e-9).floor() as i64;
        (lo, hi)
    }

    /// The grid magnitude of index i.
    pub fn magnitude(&self, i: i64) -> f64 {
        10f64.powf(i as f64 / self.points_per_decade.max(1) as f64)
    }

    /// Runs out of R that must detect: ceil(rate R).
    pub fn needed(&self) -> usize {
        (self.rate * self.runs as f64 - 1e-9).ceil() as usize
    }
}

/// One detector to search with: a setup (its detection statistic and observer poles)
/// and where its thresholds come from.
#[derive(Debug, Clone)]
pub struct MdfDetector {
    pub label: String,
    pub setup: Setup,
    pub policy: ThresholdPolicy,
}

/// One magnitude evaluated with R runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GridPoint {
    pub magnitude: f64,
    /// Runs in which the matching observer detected.
    pub detected: usize,
    pub runs: usize,
    /// Runs with a detection by another observer.
    pub cross_detections: usize,
    /// Runs with an alarm before the fault (fixed thresholds).
    pub early_alarms: usize,
    /// Mean delay of the matching observer over its detecting runs [s].
    pub delay_mean_s: Option<f64>,
    pub delay_std_s: Option<f64>,
    /// Passes: detected in at least rate R runs, no cross-detection, no early alarm.
    pub pass: bool,
}

impl GridPoint {
    fn from_case(c: &CaseResult, fault: Fault, runs: usize, needed: usize) -> Self {
        let own = &c.per_observer[fault as usize];
        GridPoint {
            magnitude: c.magnitude,
            detected: own.detected,
            runs,
            cross_detections: c.runs_with_cross_detection,
            early_alarms: c.runs_with_early_alarm,
            delay_mean_s: own.delay_mean_s,
            delay_std_s: own.delay_std_s,
            pass: own.detected >= needed
                && c.runs_with_cross_detection == 0
                && c.runs_with_early_alarm == 0,
        }
    }
}

/// The search result for one fault and one detector.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultMdf {
    pub fault: usize,
    pub fault_name: &'static str,
    /// The smallest passing grid magnitude; None when even the top of the grid (the
    /// Table 2 magnitude, or `max_magnitude` if lower) fails.
    pub mdf: Option<f64>,
    /// The MDF is the bottom of the grid: the true MDF may be smaller.
    pub at_grid_floor: bool,
    /// The grid point of the MDF and the one just below it (when on the grid).
    pub at_mdf: Option<GridPoint>,
    pub below_mdf: Option<GridPoint>,
    /// The fault at its Table 2 magnitude.
    pub reference: GridPoint,
    /// Every point evaluated, in search order.
    pub evaluated: Vec<GridPoint>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DetectorMdf {
    pub label: String,
    pub statistic: &'static str,
    pub lambda: [f64; 4],
    /// Fault-free runs (of N) with any alarm.
    pub false_alarms: usize,
    pub healthy_runs: usize,
    pub faults: Vec<FaultMdf>,
}

impl DetectorMdf {
    /// No false alarm in the healthy runs and no cross-detection at any MDF or at the
    /// reference magnitudes.
    pub fn clean(&self) -> bool {
        self.false_alarms == 0
            && self.faults.iter().all(|f| {
                f.reference.cross_detections == 0
                    && f.at_mdf.is_none_or(|p| p.cross_detections == 0)
            })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MdfResult {
    pub runs: usize,
    pub healthy_runs: usize,
    pub seed: u64,
    pub points_per_decade: usize,
    pub rate: f64,
    pub detectors: Vec<DetectorMdf>,
}

fn evaluate_point(d: &MdfDetector, o: &MdfOptions, fault: Fault, magnitude: f64) -> GridPoint {
    let r = run_campaign_with(
        &d.setup,
        &[Case::fault(fault, magnitude)],
        o.runs,
        o.seed,
        false,
        d.policy.clone(),
    );
    GridPoint::from_case(&r.cases[0], fault, o.runs, o.needed())
}

/// Bisection on the grid for one fault.
pub fn search_fault(d: &MdfDetector, o: &MdfOptions, fault: Fault) -> FaultMdf {
    let (lo_i, top) = o.index_range();
    // Up to the fault's Table 2 magnitude: above it the model leaves its operating
    // range (a fan at 10 % of its speed crosses the HEX temperatures) and detection need
    // not be monotone; the MDF is about small faults.
    let p = o.points_per_decade.max(1) as f64;
    let hi_i = top.min((fault.reference_magnitude().log10() * p + 1e-9).floor() as i64);
    let mut evaluated: Vec<(i64, GridPoint)> = Vec::new();
    let eval = |i: i64, ev: &mut Vec<(i64, GridPoint)>| -> GridPoint {
        if let Some((_, p)) = ev.iter().find(|(j, _)| *j == i) {
            return *p;
        }
        let p = evaluate_point(d, o, fault, o.magnitude(i));
        ev.push((i, p));
        p
    };
    let reference = evaluate_point(d, o, fault, fault.reference_magnitude());
    // A large fault may cross-detect where a small one does not (a model error excited
    // by the fault's own transient grows with it): step down a quarter decade at a time
    // to a magnitude that passes, and bisect below it. The reference column still shows
    // the cross-detections at the Table 2 magnitude.
    let stride = (o.points_per_decade as i64 / 4).max(1);
    let mut hi_i = hi_i;
    while hi_i > lo_i && !eval(hi_i, &mut evaluated).pass {
        hi_i = (hi_i - stride).max(lo_i);
    }
    let (mdf_i, floor) = if !eval(hi_i, &mut evaluated).pass {
        (None, false)
    } else if eval(lo_i, &mut evaluated).pass {
        (Some(lo_i), true)
    } else {
        // Invariant: lo fails, hi passes.
        let (mut lo, mut hi) = (lo_i, hi_i);
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if eval(mid, &mut evaluated).pass {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        (Some(hi), false)
    };
    let point = |i: i64| evaluated.iter().find(|(j, _)| *j == i).map(|(_, p)| *p);
    FaultMdf {
        fault: fault.number(),
        fault_name: fault.name(),
        mdf: mdf_i.map(|i| o.magnitude(i)),
        at_grid_floor: floor,
        at_mdf: mdf_i.and_then(point),
        below_mdf: mdf_i.and_then(|i| point(i - 1)),
        reference,
        evaluated: evaluated.iter().map(|(_, p)| *p).collect(),
    }
}

/// The MDF of every fault for one detector, and its false alarms in N fault-free runs.
pub fn search_detector(d: &MdfDetector, o: &MdfOptions) -> DetectorMdf {
    let healthy = run_campaign_with(
        &d.setup,
        &[Case::fault_free()],
        o.healthy_runs,
        o.seed,
        false,
        d.policy.clone(),
    );
    let faults: Vec<FaultMdf> = Fault::ALL
        .par_iter()
        .map(|&f| search_fault(d, o, f))
        .collect();
    DetectorMdf {
        label: d.label.clone(),
        statistic: d.setup.detection.statistic.name(),
        lambda: d.setup.design.lambdas(),
        false_alarms: healthy.false_alarms().unwrap_or(0),
        healthy_runs: o.healthy_runs,
        faults,
    }
}

/// [`search_detector`] for each detector.
pub fn search(detectors: &[MdfDetector], o: &MdfOptions) -> MdfResult {
    MdfResult {
        runs: o.runs,
        healthy_runs: o.healthy_runs,
        seed: o.seed,
        points_per_decade: o.points_per_decade,
        rate: o.rate,
        detectors: detectors
            .par_iter()
            .map(|d| search_detector(d, o))
            .collect(),
    }
}

fn sig(x: f64) -> String {
    if x >= 0.01 {
        format!("{x:.3}")
    } else {
        format!("{x:.2e}")
    }
}

fn delay(p: Option<&GridPoint>) -> String {
    match p.and_then(|p| p.delay_mean_s.zip(p.delay_std_s)) {
        Some((m, s)) => format!("{m:.3} ± {s:.3}"),
        None => "-".into(),
    }
}

/// The MDF tables as markdown: a summary (fault x detector) and the details.
pub fn mdf_table(r: &MdfResult) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "Minimal detectable fault: smallest magnitude on a {}-per-decade log grid detected by the matching observer in >= {:.0} % of R = {} runs (seeds {}..{}) with no cross-detection; false alarms in N = {} fault-free runs (seeds {}..{}) of the reference scenario with its heat step.",
        r.points_per_decade,
        100.0 * r.rate,
        r.runs,
        r.seed,
        r.seed + r.runs.saturating_sub(1) as u64,
        r.healthy_runs,
        r.seed,
        r.seed + r.healthy_runs.saturating_sub(1) as u64,
    );
    let _ = writeln!(out);
    let mut header = String::from("| fault | reference |");
    let mut rule = String::from("|---|---:|");
    for d in &r.detectors {
        let _ = write!(header, " {} |", d.label);
        rule.push_str("---:|");
    }
    let _ = writeln!(out, "{header}\n{rule}");
    for (i, f) in Fault::ALL.iter().enumerate() {
        let _ = write!(
            out,
            "| F{} {} | {} |",
            f.number(),
            f.name(),
            f.reference_magnitude()
        );
        for d in &r.detectors {
            let fm = &d.faults[i];
            let v = match fm.mdf {
                Some(m) if fm.at_grid_floor => format!("<= {}", sig(m)),
                Some(m) => sig(m),
                None => "> reference".into(),
            };
            let _ = write!(out, " {v} |");
        }
        let _ = writeln!(out);
    }
    let _ = write!(out, "| false alarms | |");
    for d in &r.detectors {
        let _ = write!(out, " {} of {} |", d.false_alarms, d.healthy_runs);
    }
    let _ = writeln!(out);
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "| detector | fault | MDF | detected at MDF | one step below | delay at MDF [s] | delay at reference [s] | cross-detection runs (MDF / reference) |"
    );
    let _ = writeln!(out, "|---|---|---:|---:|---:|---:|---:|---:|");
    for d in &r.detectors {
        for fm in &d.faults {
            let rate = |p: Option<&GridPoint>| {
                p.map_or("-".into(), |p| {
                    format!("{}/{} @ {}", p.detected, p.runs, sig(p.magnitude))
                })
            };
            let _ = writeln!(
                out,
                "| {} | F{} {} | {} | {} | {} | {} | {} | {} / {} |",
                d.label,
                fm.fault,
                fm.fault_name,
                fm.mdf.map_or("> reference".into(), sig),
                rate(fm.at_mdf.as_ref()),
                rate(fm.below_mdf.as_ref()),
                delay(fm.at_mdf.as_ref()),
                delay(Some(&fm.reference)),
                fm.at_mdf
                    .map_or("-".into(), |p| p.cross_detections.to_string()),
                fm.reference.cross_detections
            );
        }
    }
    let _ = writeln!(out);
    for d in &r.detectors {
        let _ = writeln!(
            out,
            "- {}: statistic {}, observer poles lambda = [{}]",
            d.label,
            d.statistic,
            d.lambda.map(|l| format!("{l:.6}")).join(", ")
        );
    }
    out
}
