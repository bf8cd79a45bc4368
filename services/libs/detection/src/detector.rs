//! The detector of one observer bank: conditioning, thresholds, persistence, isolation,
//! and the raise/clear events a user sees.

use crate::moving_average::MovingAverage;
use crate::persistence::{Persistence, Transition};
use crate::statistic::{CusumState, ResidualStats, Rule, Statistic};
use crate::threshold::Threshold;
use crate::{DetectionConfig, DetectionError, ObserverSet};
use tms_plant::Fault;

/// Where the thresholds come from.
#[derive(Debug, Clone, PartialEq)]
pub enum ThresholdSource {
    /// The paper's protocol: the first `samples` conditioned residuals of the stream are
    /// the baseline; detection starts at sample index `samples`.
    Baseline { samples: usize },
    /// Thresholds calibrated beforehand; detection starts at sample index `arm_at`.
    /// The paper statistic only (the others need the residual statistics).
    Fixed { thresholds: [f64; 4], arm_at: usize },
    /// Residual statistics calibrated beforehand, for any [`Statistic`]; detection starts
    /// at sample index `arm_at`.
    Calibrated {
        stats: [ResidualStats; 4],
        arm_at: usize,
    },
}

impl ThresholdSource {
    /// Calibrated thresholds, armed after two windows: the first lets the observers'
    /// start decay (they start at x0, so q_0 = W (y_0 - x0), large when the stream
    /// begins away from the design point, mid-flight), then the windows restart empty
    /// and refill with settled residuals only (as after a worker restart). Later if the
    /// bank's settle is longer than a window ([`DetectionConfig::restart_settle`], a
    /// transient model's rates): a restart's re-arm.
    pub fn calibrated(thresholds: [f64; 4], cfg: &DetectionConfig) -> Self {
        ThresholdSource::Fixed {
            thresholds,
            arm_at: (2 * cfg.window_samples).max(cfg.restart_rearm_samples()),
        }
    }

    /// Calibrated residual statistics (a calibration file with them), armed like
    /// [`ThresholdSource::calibrated`].
    pub fn calibrated_stats(stats: [ResidualStats; 4], cfg: &DetectionConfig) -> Self {
        ThresholdSource::Calibrated {
            stats,
            arm_at: (2 * cfg.window_samples).max(cfg.restart_rearm_samples()),
        }
    }
}

/// What the set of detecting observers means (MODEL.md 6, isolation).
///
/// Observer j is blind to the disturbances and to every fault but f_j, so the set of
/// observers that fire is the set of faults present: several observers are several
/// faults, each named by its own observer. (That rests on the decoupling; the linear
/// observer form cross-detects some faults, which `launcher evaluate` measures.)
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Diagnosis {
    Healthy,
    /// Exactly one observer detects: its fault.
    Isolated(Fault),
    /// Several observers detect: their faults, all present.
    Multiple(ObserverSet),
}

impl Diagnosis {
    pub fn from_set(set: ObserverSet) -> Self {
        match set.single() {
            _ if set.is_empty() => Diagnosis::Healthy,
            Some(f) => Diagnosis::Isolated(f),
            None => Diagnosis::Multiple(set),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// The set of detecting observers changed and is not empty.
    Raise,
    /// The last detecting observer cleared.
    Clear,
    /// A window after an observer raised: the size of its fault (`magnitude`).
    Estimate,
}

impl EventKind {
    pub fn name(self) -> &'static str {
        match self {
            EventKind::Raise => "raise",
            EventKind::Clear => "clear",
            EventKind::Estimate => "estimate",
        }
    }
}

/// An alarm event: emitted whenever the set of detecting observers changes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlarmEvent {
    pub kind: EventKind,
    /// 0-based index of the sample that completed the persistence rule.
    pub k: u64,
    /// The observers detecting after this event (empty for a clear).
    pub observers: ObserverSet,
    /// The isolated fault: Some only when exactly one observer detects.
    pub fault: Option<Fault>,
    /// Detection statistics m_j at k (the paper's: moving mean of |r|; see
    /// [`crate::statistic`] for the others), compared with `threshold`.
    pub m: [f64; 4],
    pub threshold: [f64; 4],
    /// The observers whose state changed at k: raised (in `observers`) or cleared.
    pub changed: ObserverSet,
    /// Estimated size of each detected fault (None: none); see `EventKind::Estimate`.
    pub magnitude: [Option<f64>; 4],
    /// Half-width of each estimate's band (about 3 standard deviations).
    pub magnitude_band: [Option<f64>; 4],
    /// The observers that voted at k (live and past their warm-up). Fewer than four:
    /// isolation is degraded — a fault is still named only by its own observer, but a
    /// fault whose observer is missing cannot be seen.
    pub live: ObserverSet,
}

impl AlarmEvent {
    /// The faults present: one per detecting observer.
    pub fn faults(&self) -> impl Iterator<Item = Fault> + '_ {
        self.observers.numbers().filter_map(Fault::from_number)
    }

    /// Not every observer voted: the diagnosis covers only the live ones.
    pub fn degraded(&self) -> bool {
        self.live != ObserverSet::ALL
    }
}

/// Result of one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorStep {
    pub k: u64,
    /// Detection statistics m_{j,k} (the paper's conditioned residuals; before the
    /// thresholds are known, the moving means).
    pub m: [f64; 4],
    /// Thresholds are known (baseline complete or fixed) and detection is armed.
    pub armed: bool,
    /// m_j > TH_j (false while not armed).
    pub above: [bool; 4],
    /// Observer j completed its persistence rule at this sample.
    pub raised: [bool; 4],
    pub event: Option<AlarmEvent>,
    /// Samples missing just before this one, and what was done about them.
    pub gap: Gap,
}

/// Samples missing before a sample (MODEL.md 6 has none; a real feed drops some).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Gap {
    #[default]
    None,
    /// Up to `max_gap_samples`: the observers stepped through it
    /// (`ObserverBank::bridge`) and the windows went on.
    Bridged { missing: u64 },
    /// Longer: the observers restarted; nobody votes until their start has decayed (one
    /// window) and the windows, restarted empty, have refilled (another).
    Restarted { missing: u64 },
}

/// A sample decided by [`Detector::decide`]: its step (with `event` taken out) and its
/// events in the order they are published.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub step: DetectorStep,
    pub events: Vec<AlarmEvent>,
}

/// Detection for a bank of four observers, one residual sample at a time.
#[derive(Debug, Clone)]
pub struct Detector {
    cfg: DetectionConfig,
    source: ThresholdSource,
    ma: [MovingAverage; 4],
    baseline: [Vec<f64>; 4],
    thresholds: Option<[Threshold; 4]>,
    /// The decision of each observer, known with the thresholds.
    rules: Option<[Rule; 4]>,
    cusum: [CusumState; 4],
    persistence: [Persistence; 4],
    active: ObserverSet,
    k: u64,
    /// After a gap the windows refill before anyone votes again: armed from this sample.
    rearm_at: u64,
    /// The same for one observer whose stream restarted (a worker that came back).
    observer_rearm_at: [u64; 4],
    /// Where that observer's window restarts once its start transient has decayed.
    observer_refill_at: [Option<u64>; 4],
    /// First sample of the baseline (0, or where a resumed detector started).
    baseline_from: u64,
    /// Where each observer last raised (for the estimate a window later).
    raised_at: [Option<u64>; 4],
}

impl Detector {
    pub fn new(cfg: &DetectionConfig, source: ThresholdSource) -> Result<Self, DetectionError> {
        cfg.validate()?;
        let (baseline, thresholds, rules) = match &source {
            ThresholdSource::Baseline { samples } => {
                if *samples == 0 {
                    return Err(DetectionError::Config(
                        "baseline needs at least one sample".into(),
                    ));
                }
                (
                    std::array::from_fn(|_| Vec::with_capacity(*samples)),
                    None,
                    None,
                )
            }
            ThresholdSource::Fixed { thresholds, .. } => {
                if let Some((j, t)) = thresholds
                    .iter()
                    .enumerate()
                    .find(|(_, t)| !(t.is_finite() && **t > 0.0))
                {
                    return Err(DetectionError::Config(format!(
                        "threshold of observer {} = {t} must be finite and > 0",
                        j + 1
                    )));
                }
                if cfg.statistic != Statistic::Paper {
                    return Err(DetectionError::Config(format!(
                        "statistic \"{}\" needs the residual statistics of a calibration, not thresholds alone: recalibrate (`launcher calibrate`) and load it with ThresholdSource::calibrated_stats",
                        cfg.statistic.name()
                    )));
                }
                (
                    std::array::from_fn(|_| Vec::new()),
                    Some(thresholds.map(Threshold::fixed)),
                    Some(thresholds.map(|threshold| Rule::Paper { threshold })),
                )
            }
            ThresholdSource::Calibrated { stats, .. } => {
                let rules = stats.map(|s| Rule::from_stats(cfg, &s));
                if let Some((j, r)) = rules.iter().enumerate().find(|(_, r)| {
                    let t = r.reported(0.0, 0).threshold;
                    !(t.is_finite() && t > 0.0)
                }) {
                    return Err(DetectionError::Config(format!(
                        "observer {}: calibrated {:?} has no finite positive threshold",
                        j + 1,
                        r
                    )));
                }
                let thresholds = std::array::from_fn(|j| {
                    let (median, mad) = match cfg.statistic {
                        Statistic::Paper => (f64::NAN, f64::NAN),
                        Statistic::SignedMean => (stats[j].mean_median, stats[j].mean_mad),
                        Statistic::Cusum => (stats[j].r_median, stats[j].r_sigma / cfg.c_mad),
                    };
                    Threshold {
                        median,
                        mad,
                        ..rules[j].reported(0.0, 0)
                    }
                });
                (
                    std::array::from_fn(|_| Vec::new()),
                    Some(thresholds),
                    Some(rules),
                )
            }
        };
        // A calibrated detector armed later than one window refills its windows one
        // window before it arms (the start transient then lies outside them).
        let refill = match &source {
            ThresholdSource::Fixed { arm_at, .. } | ThresholdSource::Calibrated { arm_at, .. }
                if *arm_at > cfg.window_samples =>
            {
                Some((arm_at - cfg.window_samples) as u64)
            }
            _ => None,
        };
        Ok(Self {
            ma: std::array::from_fn(|_| MovingAverage::new(cfg.window_samples)),
            persistence: [Persistence::new(cfg.persistence_samples, cfg.clear_samples())
                .with_second_raise(cfg.second_raise_samples()); 4],
            cfg: cfg.clone(),
            source,
            baseline,
            thresholds,
            rules,
            cusum: [CusumState::default(); 4],
            active: ObserverSet::EMPTY,
            k: 0,
            rearm_at: 0,
            observer_rearm_at: [0; 4],
            observer_refill_at: [refill; 4],
            baseline_from: 0,
            raised_at: [None; 4],
        })
    }

    pub fn config(&self) -> &DetectionConfig {
        &self.cfg
    }

    /// The thresholds, once the baseline is complete (or fixed).
    pub fn thresholds(&self) -> Option<&[Threshold; 4]> {
        self.thresholds.as_ref()
    }

    /// The observers currently detecting.
    pub fn active(&self) -> ObserverSet {
        self.active
    }

    pub fn diagnosis(&self) -> Diagnosis {
        Diagnosis::from_set(self.active)
    }

    /// Sample index at which detection starts.
    pub fn arm_at(&self) -> u64 {
        match self.source {
            ThresholdSource::Baseline { samples } => self.baseline_from + samples as u64,
            ThresholdSource::Fixed { arm_at, .. } | ThresholdSource::Calibrated { arm_at, .. } => {
                arm_at as u64
            }
        }
    }

    /// A detector that takes over a stream at sample `seq` (the aggregator restarted):
    /// its windows fill from `seq` and nobody votes before a whole window has; without
    /// thresholds yet, the baseline is the `samples` samples from `seq` on.
    pub fn resume_at(&mut self, seq: u64) {
        self.k = seq;
        self.rearm_at = seq + self.cfg.window_samples as u64;
        if self.thresholds.is_none() {
            self.baseline_from = seq;
        }
    }

    /// Observer `j` (0-based) restarts at sample `seq` (its worker came back, its
    /// observer restarted cold): it does not vote, its persistence state held, for two
    /// windows. The first lets the observer's start transient decay (lambda^M is about
    /// 1e-9 at the defaults), then its window restarts empty and refills with settled
    /// residuals only. The others go on; they are blind to its fault, so nothing is
    /// isolated wrongly meanwhile. A settle longer than a window (a transient model's
    /// rates, [`DetectionConfig::restart_settle`]) is waited out instead of the first.
    pub fn restart_observer(&mut self, j: usize, seq: u64) {
        if let Some(ma) = self.ma.get_mut(j) {
            ma.reset();
            self.cusum[j].reset();
            let m = self.cfg.window_samples as u64;
            let settle = m.max(self.cfg.restart_settle() as u64);
            self.observer_refill_at[j] = Some(seq + settle);
            self.observer_rearm_at[j] = seq + settle + m;
        }
    }

    /// The detecting observers that raised exactly one window before sample `k`: their
    /// fault's size can now be estimated from a window of faulty samples only.
    pub fn due_estimates(&self, k: u64) -> ObserverSet {
        let m = self.cfg.window_samples as u64;
        (0..4)
            .filter(|&j| self.active.contains(j) && self.raised_at[j].is_some_and(|r| r + m == k))
            .fold(ObserverSet::EMPTY, ObserverSet::with)
    }

    /// The estimate event at `step` for the observers `due` (from
    /// [`Detector::due_estimates`]), with their faults' sizes and bands; None when no
    /// due observer has an estimate (its estimator restarted across a gap).
    pub fn estimate_event(
        &self,
        step: &DetectorStep,
        due: ObserverSet,
        magnitude: [f64; 4],
        band: [f64; 4],
    ) -> Option<AlarmEvent> {
        let keep = |v: [f64; 4]| -> [Option<f64>; 4] {
            std::array::from_fn(|j| (due.contains(j) && v[j].is_finite()).then_some(v[j]))
        };
        let magnitude = keep(magnitude);
        if magnitude.iter().all(Option::is_none) {
            return None;
        }
        Some(AlarmEvent {
            kind: EventKind::Estimate,
            k: step.k,
            observers: self.active,
            fault: self.active.single(),
            m: step.m,
            threshold: self
                .thresholds
                .as_ref()
                .map_or([f64::NAN; 4], |t| t.map(|x| x.threshold)),
            magnitude,
            magnitude_band: keep(band),
            live: (0..4)
                .filter(|&j| self.k > self.observer_rearm_at[j])
                .fold(ObserverSet::EMPTY, ObserverSet::with),
            changed: due,
        })
    }

    /// One sample decided, as the live aggregator and `diagnose` both run it: the step,
    /// then its events (a raise or clear, then the size estimate of the observers that
    /// raised a window ago). `sizes` gives each observer's latest fault-size estimate and
    /// band (NaN: none); it is asked only when an estimate is due.
    pub fn decide(
        &mut self,
        seq: u64,
        r: &[f64; 4],
        live: ObserverSet,
        sizes: impl FnOnce() -> ([f64; 4], [f64; 4]),
    ) -> Decision {
        let mut step = self.step_live(seq, r, live);
        let mut events: Vec<AlarmEvent> = step.event.take().into_iter().collect();
        let due = self.due_estimates(step.k);
        if !due.is_empty() {
            let (magnitude, band) = sizes();
            events.extend(self.estimate_event(&step, due, magnitude, band));
        }
        Decision { step, events }
    }

    /// Observers still refilling their window after a restart.
    pub fn warming(&self) -> ObserverSet {
        (0..4)
            .filter(|&j| self.k < self.observer_rearm_at[j])
            .fold(ObserverSet::EMPTY, ObserverSet::with)
    }

    /// Consumes the residuals r_{j,k} of the next sample.
    #[inline]
    pub fn step(&mut self, r: &[f64; 4]) -> DetectorStep {
        self.step_seq(self.k, r)
    }

    /// Consumes the residuals of sample `seq` (a sequence number on the nominal sample
    /// grid). A jump over missing samples is a gap. Up to `max_gap_samples` it is
    /// bridged: the observers stepped through it (`ObserverBank::bridge`) and the
    /// windows go on. A longer one restarts: the moving averages restart empty once the
    /// observers have settled and nobody votes until a whole window has refilled
    /// (`restart_settle` then `window_samples`); alarms already
    /// raised hold their state through it, and the observers must restart too
    /// (`ObserverBank::reset`). Either way [`DetectorStep::gap`] says which.
    #[inline]
    pub fn step_seq(&mut self, seq: u64, r: &[f64; 4]) -> DetectorStep {
        self.step_live(seq, r, ObserverSet::ALL)
    }

    /// [`Detector::step_seq`] with only the observers in `live` delivering (the others'
    /// workers are stale or dead): the missing observers' windows and persistence hold,
    /// they do not vote, and the event says which observers did. Restart an observer
    /// that comes back with [`Detector::restart_observer`].
    #[inline]
    pub fn step_live(&mut self, seq: u64, r: &[f64; 4], live: ObserverSet) -> DetectorStep {
        let gap = self.gap_before(seq);
        let k = seq.max(self.k);
        self.k = k + 1;
        let mut m = [0.0; 4];
        for j in 0..4 {
            if self.observer_refill_at[j].is_some_and(|at| k >= at) {
                self.observer_refill_at[j] = None;
                self.ma[j].reset();
                self.cusum[j].reset();
            }
            m[j] = if live.contains(j) {
                self.ma[j].push(self.cfg.statistic.ma_input(r[j]))
            } else {
                self.ma[j].mean()
            };
        }
        let mut out = DetectorStep {
            k,
            m,
            armed: false,
            above: [false; 4],
            raised: [false; 4],
            event: None,
            gap,
        };
        if self.in_baseline(k, r, &m, live) {
            return out;
        }
        let (Some(_), Some(rules)) = (self.thresholds.as_ref(), self.rules.as_ref()) else {
            return out;
        };
        for j in 0..4 {
            out.m[j] = rules[j].score(m[j], &self.cusum[j]);
        }
        if k < self.arm_at() || k < self.rearm_at {
            return out;
        }
        out.armed = true;
        self.vote(&mut out, &m, r, live);
        out
    }

    /// What the samples missing before `seq` do: a short gap is bridged (the observers
    /// stepped through it), a long one restarts the windows and re-arms once the
    /// observers have settled ([`DetectionConfig::restart_settle`]) and a window has
    /// refilled.
    fn gap_before(&mut self, seq: u64) -> Gap {
        let missing = seq.saturating_sub(self.k);
        if missing == 0 {
            return Gap::None;
        }
        if self.cfg.bridges(missing) {
            return Gap::Bridged { missing };
        }
        for ma in &mut self.ma {
            ma.reset();
        }
        for c in &mut self.cusum {
            c.reset();
        }
        // The bank restarted: its start transient decays (a window for observers that
        // start at x0, none for a parity bank that starts from its first measurement),
        // then the windows restart empty and refill before anyone votes again.
        let (settle, w) = (
            self.cfg.restart_settle_after(missing) as u64,
            self.cfg.window_samples as u64,
        );
        self.observer_refill_at = [Some(seq + settle); 4];
        self.rearm_at = seq + settle + w;
        Gap::Restarted { missing }
    }

    /// A baseline source before its thresholds are known: takes sample `k` in, sets the
    /// thresholds at its end; true while `k` is still in the baseline.
    fn in_baseline(&mut self, k: u64, r: &[f64; 4], m: &[f64; 4], live: ObserverSet) -> bool {
        let ThresholdSource::Baseline { samples } = self.source else {
            return false;
        };
        if self.thresholds.is_some() {
            return false;
        }
        let end = self.baseline_from + samples as u64;
        let in_baseline = k < end;
        if in_baseline {
            // The CUSUM is calibrated on r itself, the others on the moving mean.
            let raw = self.cfg.statistic == Statistic::Cusum;
            for j in (0..4).filter(|&j| live.contains(j)) {
                self.baseline[j].push(if raw { r[j] } else { m[j] });
            }
        }
        // The baseline ends at sample K, or earlier if a gap jumped over K.
        if (!in_baseline || k + 1 == end) && self.baseline.iter().all(|b| !b.is_empty()) {
            let cfg = &self.cfg;
            let b = &mut self.baseline;
            let both: [(Rule, Threshold); 4] =
                std::array::from_fn(|j| Rule::from_baseline(cfg, &mut b[j]));
            self.rules = Some(both.map(|(r, _)| r));
            self.thresholds = Some(both.map(|(_, t)| t));
            self.baseline = std::array::from_fn(|_| Vec::new());
        }
        in_baseline
    }

    /// The armed vote at `out.k`: each live observer's rule and persistence, and the event
    /// if the set of detecting observers changed.
    fn vote(&mut self, out: &mut DetectorStep, m: &[f64; 4], r: &[f64; 4], live: ObserverSet) {
        let (Some(th), Some(rules)) = (self.thresholds.as_ref(), self.rules.as_ref()) else {
            return;
        };
        let k = out.k;
        let before = self.active;
        let mut voting = ObserverSet::EMPTY;
        for j in 0..4 {
            if !live.contains(j) || k < self.observer_rearm_at[j] {
                continue;
            }
            voting = voting.with(j);
            let (score, above) = rules[j].decide(m[j], r[j], &mut self.cusum[j]);
            out.m[j] = score;
            out.above[j] = above;
            // A second observer beside one already raised needs its own persistence.
            let beside = !before.without(j).is_empty();
            match self.persistence[j].update_beside(above, beside) {
                Transition::Raised => {
                    out.raised[j] = true;
                    self.active = self.active.with(j);
                    self.raised_at[j] = Some(k);
                }
                Transition::Cleared => self.active = self.active.without(j),
                Transition::None => {}
            }
        }
        if self.active != before {
            let kind = if self.active.is_empty() {
                EventKind::Clear
            } else {
                EventKind::Raise
            };
            out.event = Some(AlarmEvent {
                kind,
                k,
                observers: self.active,
                fault: self.active.single(),
                m: out.m,
                threshold: th.map(|t| t.threshold),
                live: voting,
                changed: ObserverSet::from_bits(self.active.bits() ^ before.bits()),
                magnitude: [None; 4],
                magnitude_band: [None; 4],
            });
        }
    }
}
