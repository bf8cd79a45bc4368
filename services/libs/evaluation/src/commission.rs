//! Commissioning on a healthy recording of a rig (`launcher commission`, issue 15).
//!
//! A rig is not the design model: parameters are off by a few percent, the thermocouples
//! lag, the noise is coloured and quantised. Thresholds calibrated on such a rig's healthy
//! data are not enough: a model error shows as a bias that moves with the operating point
//! and a burst at every command or heat step, and a sensitive statistic (the CUSUM) reads
//! both as faults. Commissioning therefore, on the first part of the recording (the fit
//! part):
//!
//! 1. identifies every plant parameter the recording pins ([`identify_pinned`]), and
//!    refuses the others with the excitation that would pin them;
//! 2. chooses the schedule (fixed or measured directions) whose one-step errors are then
//!    closest to noise;
//! 3. fits the transient model ([`TransientModel`]): what the identified model still gets
//!    wrong in transients (sensor lags, time constants not pinned), linear in smoothed
//!    rates of the measurements, subtracted from each one-step error;
//! 4. fits the whitening poles and calibrates each candidate detector;
//!
//! (each linear statistic's threshold at least `margin` times its own peak over the fit
//! part, so that no transient seen there comes near it), then, on the rest (the held-out
//! part, never fitted on), validates each candidate: its false alarms, each observer's
//! peak statistic against its threshold, and the smallest fault of each kind it
//! isolates when the fault is added to the held-out healthy data as the identified model
//! says the plant would carry it (its effect on the state propagated from the onset,
//! read through the sensors' lags). A candidate that raises, or comes within
//! `validation_margin` of a threshold, is not taken. Of those that hold, the one that
//! isolates the Table 2 faults within `fast_within_s` at the most onsets (worst fault
//! first) is chosen, and of equals the one with the smallest predicted faults.

use crate::calibrate::{bank_pass, calibrate_on, residuals, BankSample};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use tms_config::{Config, ConfigError, Setup};
use tms_detection::{
    fit_whitening_pole, Calibration, CalibrationError, Detector, DetectorStep, EventKind,
    Statistic, ThresholdSource,
};
use tms_observer::{
    identify_lags, identify_pinned, IdentifyError, LagIdentification, MagnitudeEstimator,
    ObserverBank, PinnedIdentification, Schedule, TransientModel,
};
use tms_plant::{Fault, Integrator, Measurement, Vector2, Vector4, Vector6, IDENTIFIABLE};

/// A Table 2 fault's predicted delay to isolation counts up to this many times
/// [`CommissionOptions::fast_within_s`] (a leak read through long lags takes 2-4 s).
pub const DELAY_CAP: f64 = 4.0;

/// The time constant a compensated sensor is left with by default [s]: measured on the
/// rig (see [`CommissionOptions::sensor_lag_filter_s`]).
pub const DEFAULT_LAG_FILTER_S: f64 = 0.1;

/// The persistence a commissioned detector raises after [s] (see
/// [`CommissionOptions::persistence_s`]).
pub const COMMISSIONED_PERSISTENCE_S: f64 = 0.01;

/// Settings of a commissioning.
#[derive(Debug, Clone, PartialEq)]
pub struct CommissionOptions {
    /// The last fraction of the recording (by time) held out for validation.
    pub holdout_fraction: f64,
    /// A parameter known to worse than this (relative standard deviation) is refused.
    pub max_relative_sigma: f64,
    /// Each linear statistic's threshold is at least this many times the peak of the
    /// statistic over the fit part (its worst transient there).
    pub margin: f64,
    /// A candidate holds when it raises nothing on either part and every observer's
    /// held-out peak stays below threshold / validation_margin (a CUSUM's below
    /// threshold / margin: its thresholds are not set from the fit part's peaks).
    pub validation_margin: f64,
    /// Band-pass time constants of the transient model's rate features [s].
    pub scales_s: Vec<[f64; 2]>,
    /// Predicted-fault onsets on the held-out data, one every this many seconds [s].
    pub onset_every_s: f64,
    /// A predicted fault counts as isolated when its own observer alone raises within
    /// this time of the onset [s].
    pub detect_within_s: f64,
    /// Points per decade of the predicted-MDF grid.
    pub points_per_decade: usize,
    /// Fraction of the onsets that must isolate for a magnitude to count (0.95).
    pub rate: f64,
    /// The sensor lags: fitted on the thermocouples and compensated before the observers,
    /// leaving each compensated channel this time constant [s] (the lead's noise gain is
    /// about lag / this), unless [`CommissionOptions::equalize_hex_lags`] brings the two
    /// HEX thermocouples to their common lag instead; None: no lag fitted, the
    /// measurements go in as they come. Compensated or not is decided on the held-out part.
    pub sensor_lag_filter_s: Option<f64>,
    /// The sensors' lags known beforehand (a datasheet's, per channel [s]): compensated
    /// with `sensor_lag_filter_s` as they are, not fitted.
    pub sensor_lag_given: Option<[f64; 6]>,
    /// Sensor lags from a datasheet, each with its standard deviation: weighed with the
    /// recording's fit of it ([`LagIdentification::with_datasheet`]).
    pub sensor_lag_datasheet: Vec<tms_observer::identify::LagDatasheet>,
    /// The kappa of the most sensitive signed-mean candidate. The default kappa (15) is
    /// for thresholds from a short per-run baseline, whose MAD scatters several-fold;
    /// commissioning floors every linear threshold at `margin` times the fit part's own
    /// peak, a measured bound, so a lower kappa only says how far below that the noise
    /// alone may put it.
    pub low_kappa: f64,
    /// A Table 2 fault should be isolated within this time [s] (the 1 s): a
    /// candidate that does so at more of the held-out onsets is preferred to a more
    /// sensitive one (see [`Candidate::rank`]).
    pub fast_within_s: f64,
    /// Moving-average windows tried besides the base config's, as fractions of it: a
    /// shorter window follows a slowly arriving fault (a leak read through lagging
    /// thermocouples) sooner, at the price of more noise; the held-out data decides.
    pub window_fractions: Vec<f64>,
    /// Also try the one-sided signed mean with every threshold at `margin` times the fit
    /// part's peak alone (kappa [`FLOOR_ONLY_KAPPA`], below any peak): where the noise
    /// spread's kappa bound sits far above the peaks a rig reaches (measured: healthy flights
    /// at 0.2 of observer 4's threshold on a drawn rig), it is what keeps a leak late.
    pub floor_only: bool,
    /// Compensate the two HEX thermocouples to their common lag (see
    /// [`CommissionOptions::sensor_lag_filter_s`] for the others) when both lags are
    /// known, fitted or estimated; false: each fitted one to `sensor_lag_filter_s`.
    pub equalize_hex_lags: bool,
    /// The persistence of the commissioned detector [s] (None: the base config's). Its
    /// statistics are means over a window (0.5-1 s), which move by 1/N of a sample's
    /// change per sample: a crossing is already a window's worth of evidence, and the
    /// thresholds sit at `margin` times the fit part's peaks, validated on the held-out
    /// part (peaks, not persistence). The paper's 0.05 s guarded a threshold from a short
    /// baseline's noise; here it only delays every alarm by 0.04 s. The clearing and a
    /// second observer's raise beside a raised one keep the base config's times
    /// (`clear_after_s` and `second_raise_after_s`, or its persistence): an alarm does not
    /// chatter, and a fault's transient brushing another observer's threshold is not told
    /// as a second fault.
    pub persistence_s: Option<f64>,
}

impl Default for CommissionOptions {
    fn default() -> Self {
        Self {
            holdout_fraction: 1.0 / 3.0,
            max_relative_sigma: tms_observer::identify::MAX_RELATIVE_SIGMA,
            margin: 2.0,
            validation_margin: 1.25,
            scales_s: vec![[0.05, 0.5], [0.5, 2.5]],
            onset_every_s: 10.0,
            detect_within_s: 10.0,
            points_per_decade: 10,
            rate: 0.95,
            sensor_lag_filter_s: Some(DEFAULT_LAG_FILTER_S),
            sensor_lag_given: None,
            sensor_lag_datasheet: Vec::new(),
            low_kappa: 6.0,
            fast_within_s: 1.0,
            window_fractions: vec![0.5],
            floor_only: true,
            equalize_hex_lags: true,
            persistence_s: Some(COMMISSIONED_PERSISTENCE_S),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CommissionError {
    #[error("the recording spans {have_s:.1} s; commissioning needs at least {need_s:.0} s of healthy data (a fit part and a held-out part of {holdout_need_s:.0} s or more)")]
    TooShort {
        have_s: f64,
        need_s: f64,
        holdout_need_s: f64,
    },
    #[error("commissioning option {0}")]
    Options(String),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("identification: {0}")]
    Identify(#[from] IdentifyError),
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    #[error("detector: {0}")]
    Detection(#[from] tms_detection::DetectionError),
}

/// One design the commissioning compared (step 1).
#[derive(Debug, Clone, PartialEq)]
pub struct DesignChoice {
    pub integrator: Integrator,
    pub schedule: Schedule,
    /// RMS of the one-step errors' block means over their noise level, on the fit part
    /// at the design parameters (1: nothing but noise).
    pub rms: f64,
}

/// How much of the residuals' block means the model explains, per observer: RMS of the
/// block means over their noise level (1: nothing but noise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelFit {
    pub design: [f64; 4],
    pub identified: [f64; 4],
    pub with_transient: [f64; 4],
}

/// What commissioning minimises, in order ([`Candidate::rank`]): onsets read by another
/// observer too, onsets of the worst fault not isolated fast, all such onsets, the score,
/// the summed Table 2 delays [s].
pub type Rank = (usize, usize, usize, f64, f64);

/// A candidate detector and how it did on the held-out data.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub label: String,
    pub statistic: Statistic,
    pub cusum_drifts: Vec<f64>,
    pub kappa: f64,
    /// The moving-average window [s].
    pub window_s: f64,
    /// Only excursions in the fault's direction count.
    pub one_sided: bool,
    /// Raises on the held-out healthy data (each a false alarm).
    pub false_alarms: usize,
    /// Each observer's peak statistic over its threshold on the held-out data (armed
    /// samples).
    pub peak: [f64; 4],
    /// No false alarm and every peak below 1 / margin.
    pub holds: bool,
    /// Factor each observer's calibrated threshold was widened by (1: as calibrated).
    pub widened: [f64; 4],
    /// The smallest magnitude of each fault isolated from the held-out onsets, when the
    /// candidate holds (its median and 95 % only when `mdf_predicted`).
    pub predicted_mdf: [PredictedMdf; 4],
    /// The MDFs were predicted: the candidate holds and ranked best on fast isolation.
    pub mdf_predicted: bool,
    #[doc(hidden)]
    pub calibration: Calibration,
}

impl Candidate {
    /// Mean over the faults of log10(median MDF / Table 2): lower is more sensitive; a
    /// fault not isolated at Table 2 counts as twice it.
    pub fn score(&self) -> f64 {
        Fault::ALL
            .iter()
            .zip(&self.predicted_mdf)
            .map(|(f, m)| {
                m.median
                    .map_or(2f64.log10(), |m| (m / f.reference_magnitude()).log10())
            })
            .sum::<f64>()
            / 4.0
    }

    /// What commissioning minimises: the held-out onsets at which a Table 2 fault is
    /// predicted read by another observer too (a wrong diagnosis is worse than a slow
    /// one), then those at which the Table 2 size is not predicted isolated within
    /// [`CommissionOptions::fast_within_s`], for the worst fault (every Table 2 fault
    /// must be fast), then summed over the faults, then [`Candidate::score`], then the
    /// Table 2 faults' summed mean delays ([`PredictedMdf::table2_delay_s`]: of two that
    /// miss alike, the nearer).
    pub fn rank(&self) -> Rank {
        let missed = self.predicted_mdf.map(|m| m.onsets - m.fast_onsets);
        (
            self.predicted_mdf.iter().map(|m| m.crossed_onsets).sum(),
            missed.iter().copied().max().unwrap_or(0),
            missed.iter().sum(),
            self.score(),
            self.predicted_mdf.iter().map(|m| m.table2_delay_s).sum(),
        )
    }
}

/// The held-out statistic of the chosen detector over its threshold, binned in time
/// (the peak of each bin), for the report's figure.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RatioTrace {
    pub t_s: Vec<f64>,
    pub ratio: [Vec<f64>; 4],
}

/// Block means of the one-step errors over the held-out part before and after the fit
/// (each over its noise level), for the report's figure.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BlockTrace {
    pub t_s: Vec<f64>,
    pub design: [Vec<f64>; 4],
    pub fitted: [Vec<f64>; 4],
}

/// Everything a commissioning decided and measured.
#[derive(Debug, Clone)]
pub struct Commissioning {
    pub source: String,
    pub t_s: f64,
    pub samples: usize,
    pub fit_span_s: [f64; 2],
    pub holdout_span_s: [f64; 2],
    pub designs: Vec<DesignChoice>,
    pub identification: PinnedIdentification,
    /// The sensor lags fitted and refused (None: not asked for).
    pub sensor_lags: Option<LagIdentification>,
    /// Whether the fitted lags are compensated, and the measurement that decided it
    /// (empty: nothing was compensated or compared).
    pub lag_compensation_note: String,
    pub transient: Option<TransientModel>,
    /// Why the transient model was kept or dropped.
    pub transient_note: String,
    pub fit: ModelFit,
    pub holdout_fit: ModelFit,
    pub lambda: [f64; 4],
    pub candidates: Vec<Candidate>,
    /// Index of the chosen candidate.
    pub chosen: usize,
    /// Half-width of the size estimate's band that the model error adds (3 robust
    /// standard deviations of the estimates on healthy held-out data), per observer.
    pub size_uncertainty: [f64; 4],
    /// The complete configuration of the commissioned detector (its calibration path
    /// left for the caller to set).
    pub config: Config,
    pub calibration: Calibration,
    pub ratio_trace: RatioTrace,
    pub block_trace: BlockTrace,
    /// The operating envelope the fit part covered: per channel (T_fc, T_h_out,
    /// T_c_out, w_pump, I_pump, w_fan, u_pump, u_fan) its 1st and 99th percentile. The
    /// validation says nothing of operation outside it.
    pub envelope: [[f64; 2]; 8],
}

impl Commissioning {
    pub fn chosen(&self) -> &Candidate {
        &self.candidates[self.chosen]
    }
}

/// The samples of a recording on its t_s grid, a lost sample filled by linear
/// interpolation (commands held), for the identification's block means.
fn gridded(samples: &[Measurement], t_s: f64) -> Vec<(Vector6, Vector2)> {
    let mut grid = sensor_csv::Sequencer::new(t_s);
    let mut out: Vec<(Vector6, Vector2)> = Vec::with_capacity(samples.len());
    for s in samples {
        let sensor_csv::Placement::Next { missing, .. } = grid.place(s.t_s) else {
            continue;
        };
        if let Some(&(y0, u0)) = out.last() {
            let n = missing.min(1 << 16);
            for i in 1..=n {
                let a = i as f64 / (n + 1) as f64;
                out.push((y0 + (s.y - y0) * a, u0));
            }
        }
        out.push((s.y, s.u));
    }
    out
}

/// Block means of each observer's residual series (blocks of `block` samples), but the
/// first.
fn block_means(r: &[Vec<f64>; 4], block: usize) -> Vec<[f64; 4]> {
    let n = r.iter().map(Vec::len).min().unwrap_or(0) / block.max(1);
    // The first block holds the bank's start (q_0 = W (y_0 - x0)): left out.
    (1..n)
        .map(|b| {
            std::array::from_fn(|j| {
                r[j][b * block..(b + 1) * block].iter().sum::<f64>() / block as f64
            })
        })
        .collect()
}

/// RMS over the blocks of each observer's block mean (its median removed) over `scale`.
fn rms_over(m: &[[f64; 4]], scale: &[f64; 4]) -> [f64; 4] {
    std::array::from_fn(|j| {
        let mut v: Vec<f64> = m.iter().map(|b| b[j]).collect();
        let med = tms_detection::median(&mut v);
        (m.iter()
            .map(|b| ((b[j] - med) / scale[j]).powi(2))
            .sum::<f64>()
            / m.len().max(1) as f64)
            .sqrt()
    })
}

/// The one-step errors q_j (poles 0) of a config over a stream, gap-aware.
fn parity_errors(cfg: &Config, samples: &[Measurement]) -> Result<[Vec<f64>; 4], ConfigError> {
    let mut c = cfg.clone();
    c.observer.lambda = Some([0.0; 4]);
    let setup = c.setup()?;
    Ok(residuals(&setup, samples.iter().copied()))
}

/// The channels whose rates a transient model is fitted on.
///
/// All eight fit healthy transients best, but a command step moves u, I_pump and w_pump
/// together, so the least squares' split between them is not the plant's: a pump
/// degradation (I_pump and w_pump without u) or a fan degradation (w_fan without u_fan)
/// then reads as a correction of another observer (measured on the reference rig: the
/// Table 2 pump and fan degradations read by observer 4 too in 20 of 20 flights at 100 and
/// 1000 Hz). A pump or fan fault moves the speeds and the current first and the
/// temperatures only through the flow, so a model in the temperatures' and the commands'
/// rates cannot read it at its onset; it fits the thermocouples' lags, not an unpinned
/// time constant of the pump or fan. Which holds better on a rig, the held-out
/// prediction decides ([`without_the_speeds_and_current`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RateChannels {
    /// The six measurements and the two commands.
    All,
    /// T_fc, T_h_out, T_c_out, u_pump and u_fan.
    TemperaturesAndCommands,
}

impl RateChannels {
    /// Channel `c` of [`tms_observer::transient::CHANNELS`]' layout is fitted.
    pub fn includes(self, c: usize) -> bool {
        match self {
            RateChannels::All => true,
            RateChannels::TemperaturesAndCommands => matches!(c, 0..=2 | 6 | 7),
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            RateChannels::All => "rates of the measurements and commands",
            RateChannels::TemperaturesAndCommands => "rates of the temperatures and commands only",
        }
    }
}

/// Least-squares fit of the transient model on the fit part: q_j / t_s against the rate
/// features the bank computes (a zero model gives the raw q and the features), columns
/// scaled and a tiny ridge so that a feature the data does not move stays at zero; only
/// the rates of `channels` (the others' coefficients are zero).
fn fit_transient(
    cfg: &Config,
    samples: &[Measurement],
    scales_s: &[[f64; 2]],
    channels: RateChannels,
) -> Result<TransientModel, ConfigError> {
    let zero = TransientModel {
        scales_s: scales_s.to_vec(),
        coefficients: std::array::from_fn(|_| vec![0.0; 1 + 8 * scales_s.len()]),
    };
    let nf = zero.features();
    let mut c = cfg.clone();
    c.observer.lambda = Some([0.0; 4]);
    c.observer.transient = Some(zero.clone());
    let setup = c.setup()?;
    let t_s = setup.t_s();
    let mut bank = ObserverBank::new(&setup.plant, setup.design.clone());
    let mut grid = sensor_csv::Sequencer::new(t_s);
    let settle = tms_observer::identify::block_samples(t_s);
    let mut since_start = 0usize;
    let mut ata = DMatrix::<f64>::zeros(nf, nf);
    let mut atb = DMatrix::<f64>::zeros(nf, 4);
    let mut phi = vec![0.0; nf];
    for s in samples {
        let sensor_csv::Placement::Next { missing, .. } = grid.place(s.t_s) else {
            continue;
        };
        if missing > 0 && !bank.across_gap(missing, &s.y, setup.detection.max_gap_samples) {
            since_start = 0;
        }
        if let Some(rates) = bank.rates() {
            rates.vector(&mut phi);
        }
        let r = bank.step(&s.y, &s.u).r;
        since_start += 1;
        if since_start <= settle {
            continue;
        }
        let p = DVector::from_column_slice(&phi);
        ata += &p * p.transpose();
        for j in 0..4 {
            let q = r[j] / t_s;
            for i in 0..nf {
                atb[(i, j)] += phi[i] * q;
            }
        }
    }
    // Scale each column to unit norm (a channel left out: zero, so the ridge keeps its
    // coefficient at zero), add a small ridge, solve, unscale.
    let d: Vec<f64> = (0..nf)
        .map(|i| {
            let v = ata[(i, i)].sqrt();
            let used = i == 0 || channels.includes((i - 1) % tms_observer::transient::CHANNELS);
            if used && v > 0.0 && v.is_finite() {
                1.0 / v
            } else {
                0.0
            }
        })
        .collect();
    let mut a = DMatrix::<f64>::from_fn(nf, nf, |i, k| ata[(i, k)] * d[i] * d[k]);
    for i in 0..nf {
        a[(i, i)] += 1e-6;
    }
    let Some(ch) = a.cholesky() else {
        return Ok(zero);
    };
    let mut coefficients: [Vec<f64>; 4] = std::array::from_fn(|_| vec![0.0; nf]);
    for (j, c) in coefficients.iter_mut().enumerate() {
        let b = DVector::from_fn(nf, |i, _| atb[(i, j)] * d[i]);
        let x = ch.solve(&b);
        for i in 0..nf {
            c[i] = x[i] * d[i];
        }
    }
    Ok(TransientModel {
        scales_s: scales_s.to_vec(),
        coefficients,
    })
}

/// Raise events of a pass: (time [s], observers raised after it).
pub type Raises = Vec<(f64, tms_detection::ObserverSet)>;

/// What happened on one pass of a detector over held-out data.
struct Pass {
    raises: Raises,
    peak: [f64; 4],
}

/// The bank and detector of a setup over a stream, sample by sample, as `diagnose` runs
/// them (gaps bridged or restarting), with an optional fault added to the measurements
/// as the identified model says the plant would carry it (see [`Runner::step`]). Clone it
/// to branch a faulty run off a healthy one at any sample.
#[derive(Clone)]
struct Runner<'a> {
    setup: &'a Setup,
    bank: ObserverBank,
    det: Detector,
    grid: sensor_csv::Sequencer,
    /// What the fault has done to the plant's state since its onset: the identified
    /// model run with and without it along the measured trajectory.
    fault_dx: Vector6,
    /// The same as the sensors read it: each channel through its sensor's first-order
    /// lag, exp(-t_s / lag) per channel ([`SignatureLags`]).
    fault_dy: Vector6,
    lag_a: [f64; 6],
}

/// The first-order lag of each sensor [s] that a predicted fault's signature is read
/// through: the fitted lags and the best estimates of those refused (a lag known to 15 %
/// is still a better model of the sensor than none), whether or not the bank compensates
/// them (the compensation acts on the measurements, signature included).
pub type SignatureLags = [f64; 6];

impl<'a> Runner<'a> {
    fn new(
        setup: &'a Setup,
        source: &ThresholdSource,
        lags: &SignatureLags,
    ) -> Result<Self, CommissionError> {
        Ok(Self {
            setup,
            bank: ObserverBank::new(&setup.plant, setup.design.clone()),
            det: Detector::new(&setup.detection, source.clone())?,
            grid: sensor_csv::Sequencer::new(setup.t_s()),
            fault_dx: Vector6::zeros(),
            fault_dy: Vector6::zeros(),
            lag_a: lags.map(|tau| {
                if tau > 0.0 {
                    (-setup.t_s() / tau).exp()
                } else {
                    0.0
                }
            }),
        })
    }

    /// One sample period of the fault's effect on the state and on the sensors'
    /// readings, from the healthy measured state of `s` (see [`Runner::step`]).
    fn propagate(&mut self, s: &Measurement, f: &Vector4) {
        let setup = self.setup;
        let lin = &setup.design.lin;
        let d = lin.discretisation;
        let x = s.y + self.fault_dx;
        let healthy = setup
            .plant
            .step_by(d, &s.y, &s.u, &lin.d0, &Vector4::zeros())
            - s.y;
        let faulty = setup.plant.step_by(d, &x, &s.u, &lin.d0, f) - x;
        self.fault_dx += faulty - healthy;
        for c in 0..6 {
            self.fault_dy[c] =
                self.lag_a[c] * self.fault_dy[c] + (1.0 - self.lag_a[c]) * self.fault_dx[c];
        }
    }

    /// One sample, with fault vector `f` present (None: healthy): the detector's step
    /// and its thresholds, or None for a sample off the grid (repeated, backwards).
    ///
    /// A fault present moves the plant away from the healthy recording: its effect dx on
    /// the state is propagated with the identified nonlinear model along the measured
    /// trajectory y, dx' = dx + [g(y + dx, u, d0, f) - (y + dx)] - [g(y, u, d0, 0) - y],
    /// from dx = 0 at the onset, so that the signature grows as the faulty state drifts
    /// (a leak's grows as T_h_out falls) rather than staying the one-step effect at the
    /// healthy state; the sensors read dx through their lags, and the bank gets the
    /// healthy measurement plus that (its own lead compensation, schedule and transient
    /// model see the fault as they would a real one). The disturbances are unknown:
    /// the design's d0 stands in (Q_pemfc cancels from the difference; Q_cond moves
    /// T_h_in by under 1 K). A closed-loop controller's reaction to the fault is not
    /// modelled (the commands are the recording's).
    fn step(&mut self, s: &Measurement, f: Option<&Vector4>) -> Option<(DetectorStep, [f64; 4])> {
        let sensor_csv::Placement::Next { seq, missing } = self.grid.place(s.t_s) else {
            return None;
        };
        let setup = self.setup;
        if let Some(f) = f {
            // The plant went on through lost samples (read at this sample's y).
            for _ in 0..missing.min(setup.detection.max_gap_samples as u64 + 1) {
                self.propagate(s, f);
            }
        }
        let y = s.y + self.fault_dy;
        if missing > 0 {
            // Bridged or restarting, as diagnose does; the fault acts on regardless.
            self.bank
                .across_gap(missing, &y, setup.detection.max_gap_samples);
        }
        let r = self.bank.step(&y, &s.u).r;
        if let Some(f) = f {
            self.propagate(s, f);
        }
        let step = self.det.step_seq(seq, &r);
        let th: [f64; 4] = self
            .det
            .thresholds()
            .map_or([f64::NAN; 4], |t| std::array::from_fn(|j| t[j].threshold));
        Some((step, th))
    }
}

/// Runs `setup` with thresholds `source` over `samples` (healthy); `each` sees every step.
fn replay(
    setup: &Setup,
    source: &ThresholdSource,
    samples: &[Measurement],
    each: impl FnMut(f64, &DetectorStep, &[f64; 4]),
) -> Result<Pass, CommissionError> {
    replay_pass(
        setup,
        source,
        &bank_pass(setup, samples.iter().copied()),
        each,
    )
}

/// [`replay`] on a [`bank_pass`] of `setup`'s observer design: the detector alone, so
/// candidates that differ only in their detectors share one pass of the bank.
fn replay_pass(
    setup: &Setup,
    source: &ThresholdSource,
    bank: &[BankSample],
    mut each: impl FnMut(f64, &DetectorStep, &[f64; 4]),
) -> Result<Pass, CommissionError> {
    let mut det = Detector::new(&setup.detection, source.clone())?;
    let mut pass = Pass {
        raises: Vec::new(),
        peak: [0.0; 4],
    };
    // The first window after the detector arms (at the start, after a restarting gap)
    // still holds the bank's start (q_0 = W (y_0 - x0), meaningless): one sample at most
    // and it cannot raise, but it is no measure of the margin.
    let window = setup.detection.window_samples as u64;
    let mut armed_at: Option<u64> = None;
    for s in bank {
        let step = det.step_seq(s.seq, &s.r);
        let th: [f64; 4] = det
            .thresholds()
            .map_or([f64::NAN; 4], |t| std::array::from_fn(|j| t[j].threshold));
        armed_at = match (step.armed, armed_at) {
            (false, _) => None,
            (true, None) => Some(step.k),
            (true, a) => a,
        };
        if armed_at.is_some_and(|a| step.k >= a + window) {
            for j in 0..4 {
                pass.peak[j] = pass.peak[j].max(step.m[j] / th[j]);
            }
        }
        if let Some(e) = step.event.filter(|e| e.kind == EventKind::Raise) {
            pass.raises.push((s.t_s, e.observers));
        }
        each(s.t_s, &step, &th);
    }
    Ok(pass)
}

/// The raises (time, observers after it) of `setup` with thresholds `source` over a
/// stream, as `diagnose` runs it: every one on healthy data is a false alarm.
pub fn raises_on(
    setup: &Setup,
    source: &ThresholdSource,
    samples: &[Measurement],
) -> Result<Raises, CommissionError> {
    Ok(replay(setup, source, samples, |_, _, _| {})?.raises)
}

/// [`raises_on`] and each observer's largest statistic over its threshold, from a window
/// after the detector armed, as [`Candidate::peak`] is measured on the held-out part (how
/// close a healthy stream came to raising), from one replay.
pub fn raises_and_peaks_on(
    setup: &Setup,
    source: &ThresholdSource,
    samples: &[Measurement],
) -> Result<(Raises, [f64; 4]), CommissionError> {
    let pass = replay(setup, source, samples, |_, _, _| {})?;
    Ok((pass.raises, pass.peak))
}

/// Each observer's statistic over its threshold at every sample of a stream (time,
/// ratios; NaN while not armed), as `diagnose` runs it: what the report's and the
/// tests' traces are read from.
pub fn ratios_on(
    setup: &Setup,
    source: &ThresholdSource,
    samples: &[Measurement],
) -> Result<Vec<(f64, [f64; 4])>, CommissionError> {
    let mut out = Vec::with_capacity(samples.len());
    replay(setup, source, samples, |t, step, th| {
        let r = std::array::from_fn(|j| {
            if step.armed {
                step.m[j] / th[j]
            } else {
                f64::NAN
            }
        });
        out.push((t, r));
    })?;
    Ok(out)
}

/// The healthy held-out pass, stopped at every onset (one each `onset_every_s` once the
/// detector is armed and quiet): the sample index there and the runner's state, to
/// branch a faulty run from.
fn onsets<'a>(
    setup: &'a Setup,
    source: &ThresholdSource,
    holdout: &[Measurement],
    lags: &SignatureLags,
    o: &CommissionOptions,
) -> Result<Vec<(usize, Runner<'a>)>, CommissionError> {
    let mut run = Runner::new(setup, source, lags)?;
    let mut out = Vec::new();
    let Some(last) = holdout.last() else {
        return Ok(out);
    };
    let mut next = holdout[0].t_s + setup.config.detection.window_s + 2.0;
    for (i, s) in holdout.iter().enumerate() {
        if s.t_s >= next && s.t_s + o.detect_within_s <= last.t_s {
            // Only where nothing is raised: a fault there could not be told apart.
            if run.det.active().is_empty() {
                out.push((i, run.clone()));
            }
            next += o.onset_every_s;
        }
        run.step(s, None);
    }
    Ok(out)
}

/// How long after its own observer raised a fault is watched for another observer
/// raising [s]: a fault's first transient (a pump step read through rates another
/// observer's transient model uses) reaches the others within the slow rate band.
pub const CROSS_WATCH_S: f64 = 3.0;

/// What a predicted fault did at one onset ([`isolation_delay`]).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Isolation {
    /// Its own observer alone raised, this long after the onset [s], and no other in
    /// the [`CROSS_WATCH_S`] after.
    Isolated(f64),
    /// These other observers raised (first or after its own): two faults told.
    Crossed(tms_detection::ObserverSet),
    /// Nothing raised in time.
    Missed,
}

impl Isolation {
    fn delay(self) -> Option<f64> {
        match self {
            Isolation::Isolated(d) => Some(d),
            _ => None,
        }
    }
}

/// Whether fault vector `f`, added as the model's signature from the healthy state
/// `start` at sample `i`, is isolated: the first raise within `within_s` is its own
/// observer `own` alone, and no raise in the [`CROSS_WATCH_S`] after it names another.
fn isolation_delay(
    start: &Runner,
    i: usize,
    holdout: &[Measurement],
    f: &Vector4,
    own: tms_detection::ObserverSet,
    within_s: f64,
) -> Isolation {
    let mut run = start.clone();
    let t0 = holdout[i].t_s;
    let mut until = t0 + within_s;
    let mut first: Option<f64> = None;
    for s in &holdout[i..] {
        if s.t_s > until {
            break;
        }
        if let Some((step, _)) = run.step(s, Some(f)) {
            if let Some(e) = step.event.filter(|e| e.kind == EventKind::Raise) {
                if e.observers != own {
                    return Isolation::Crossed(e.observers.minus(own));
                }
                if first.is_none() {
                    first = Some(s.t_s - t0);
                    until = s.t_s + CROSS_WATCH_S;
                }
            }
        }
    }
    first.map_or(Isolation::Missed, Isolation::Isolated)
}

/// The predicted smallest isolated fault over the held-out onsets: the median onset's,
/// and the one isolated at `o.rate` of them (None: not even Table 2).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PredictedMdf {
    pub median: Option<f64>,
    pub at_rate: Option<f64>,
    /// Onsets at which even the Table 2 size was not isolated (e.g. a clog while the
    /// controller has the pump nearly stopped: its drag is then too small to see).
    pub blind_onsets: usize,
    /// The pump's and the fan's command at those onsets, each as [lowest, highest]
    /// (None: no blind onset): a pump fault is blind where the controller has the pump
    /// nearly stopped, a fan fault where the fan is; the user reads where this rig
    /// cannot see a fault.
    pub blind_commands: Option<[[f64; 2]; 2]>,
    pub onsets: usize,
    /// Onsets at which the Table 2 size is isolated within
    /// [`CommissionOptions::fast_within_s`] (the 1 s).
    pub fast_onsets: usize,
    /// The Table 2 size's mean delay to isolation over the onsets [s], each counted at
    /// most [`DELAY_CAP`] times `fast_within_s` (not isolated by then: that): how near a candidate
    /// that misses the fast mark comes to it.
    pub table2_delay_s: f64,
    /// The other observers that raised at some onset of the Table 2 size (a second fault
    /// told that is not there; that onset counts as not isolated), and at how many onsets.
    pub crossed: tms_detection::ObserverSet,
    pub crossed_onsets: usize,
}

/// For each held-out onset, the smallest grid magnitude 10^(i / P) (up to Table 2) of
/// `fault` that is isolated from there (bisection on the grid: at one onset isolation
/// is taken as monotone in the size); then their median and `o.rate` quantile.
fn predicted_mdf(
    starts: &[(usize, Runner)],
    holdout: &[Measurement],
    fault: Fault,
    o: &CommissionOptions,
    bisect: bool,
) -> PredictedMdf {
    let p = o.points_per_decade.max(1) as f64;
    let mag = |i: i64| 10f64.powf(i as f64 / p);
    let own = tms_detection::ObserverSet::EMPTY.with(fault as usize);
    let hi0 = (fault.reference_magnitude().log10() * p + 1e-9).floor() as i64;
    let lo0 = (-4.0 * p) as i64;
    let mut per_onset: Vec<f64> = Vec::with_capacity(starts.len());
    let mut fast_onsets = 0;
    let cap_s = DELAY_CAP * o.fast_within_s;
    let mut delay_sum_s = 0.0;
    let mut crossed = tms_detection::ObserverSet::EMPTY;
    let mut crossed_onsets = 0;
    let mut blind_commands: Option<[[f64; 2]; 2]> = None;
    for (i, start) in starts {
        let mut table2 = Vector4::zeros();
        table2[fault as usize] = fault.reference_magnitude();
        let outcome = isolation_delay(start, *i, holdout, &table2, own, cap_s);
        if let Isolation::Crossed(others) = outcome {
            crossed = crossed.union(others);
            crossed_onsets += 1;
        }
        let delay = outcome.delay();
        fast_onsets += usize::from(delay.is_some_and(|d| d <= o.fast_within_s));
        delay_sum_s += delay.unwrap_or(cap_s);
        if !bisect {
            continue;
        }
        let iso = |k: i64| {
            let mut f = Vector4::zeros();
            f[fault as usize] = mag(k);
            isolation_delay(start, *i, holdout, &f, own, o.detect_within_s)
                .delay()
                .is_some()
        };
        if !iso(hi0) {
            per_onset.push(f64::INFINITY);
            let u = holdout[*i].u;
            let r = blind_commands.get_or_insert([[u[0], u[0]], [u[1], u[1]]]);
            for (c, range) in r.iter_mut().enumerate() {
                range[0] = range[0].min(u[c]);
                range[1] = range[1].max(u[c]);
            }
            continue;
        }
        let (mut lo, mut hi) = (lo0, hi0);
        if iso(lo) {
            per_onset.push(mag(lo));
            continue;
        }
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if iso(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        per_onset.push(mag(hi));
    }
    per_onset.sort_by(f64::total_cmp);
    let quantile = |q: f64| -> Option<f64> {
        let n = per_onset.len();
        if n == 0 {
            return None;
        }
        let k = ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
        Some(per_onset[k]).filter(|v| v.is_finite())
    };
    PredictedMdf {
        median: quantile(0.5),
        at_rate: quantile(o.rate),
        blind_onsets: per_onset.iter().filter(|v| v.is_infinite()).count(),
        blind_commands,
        onsets: starts.len(),
        fast_onsets,
        table2_delay_s: delay_sum_s / starts.len().max(1) as f64,
        crossed,
        crossed_onsets,
    }
}

/// One detector setting commissioning tries.
#[derive(Debug, Clone, PartialEq)]
struct CandidateSetting {
    label: String,
    statistic: Statistic,
    drifts: Vec<f64>,
    kappa: f64,
    window_s: f64,
    one_sided: bool,
}

/// The kappa of the floor-only candidates ([`CommissionOptions::floor_only`]): one MAD,
/// under any statistic's peak over a fit part, so `margin` times that peak sets every
/// threshold.
pub const FLOOR_ONLY_KAPPA: f64 = 1.0;

/// The candidates tried: the two CUSUMs, the signed mean at the low kappa (two-sided and
/// one-sided, at the base window and each of `o.window_fractions` of it), one-sided with
/// the thresholds at the fit part's peaks alone (the same windows) and at the base kappa,
/// the paper's.
fn candidate_settings(base: &Config, o: &CommissionOptions) -> Vec<CandidateSetting> {
    let d = &base.detection;
    let w = d.window_s;
    let set = |label: String, statistic, drifts: Vec<f64>, kappa, window_s| CandidateSetting {
        label,
        statistic,
        drifts,
        kappa,
        window_s,
        one_sided: false,
    };
    let mut v = vec![
        set(
            format!("cusum, drifts {:?}", d.cusum_drifts),
            Statistic::Cusum,
            d.cusum_drifts.clone(),
            d.kappa,
            w,
        ),
        set(
            "cusum, drifts [0.1, 0.5]".into(),
            Statistic::Cusum,
            vec![0.1, 0.5],
            d.kappa,
            w,
        ),
    ];
    if o.low_kappa < d.kappa {
        for one_sided in [false, true] {
            for window_s in std::iter::once(w).chain(o.window_fractions.iter().map(|f| f * w)) {
                let mut label = format!("signed mean, kappa {}", o.low_kappa);
                if window_s != w {
                    label += &format!(", window {window_s} s");
                }
                if one_sided {
                    label += ", one-sided";
                }
                v.push(CandidateSetting {
                    one_sided,
                    ..set(
                        label,
                        Statistic::SignedMean,
                        d.cusum_drifts.clone(),
                        o.low_kappa,
                        window_s,
                    )
                });
            }
        }
    }
    if o.floor_only {
        for window_s in std::iter::once(w).chain(o.window_fractions.iter().map(|f| f * w)) {
            let mut label = "signed mean, thresholds at the fit part's peaks".to_string();
            if window_s != w {
                label += &format!(", window {window_s} s");
            }
            label += ", one-sided";
            v.push(CandidateSetting {
                one_sided: true,
                ..set(
                    label,
                    Statistic::SignedMean,
                    d.cusum_drifts.clone(),
                    FLOOR_ONLY_KAPPA,
                    window_s,
                )
            });
        }
    }
    v.push(set(
        format!("signed mean, kappa {}", d.kappa),
        Statistic::SignedMean,
        d.cusum_drifts.clone(),
        d.kappa,
        w,
    ));
    v.push(set(
        format!("paper, kappa {}", d.kappa),
        Statistic::Paper,
        d.cusum_drifts.clone(),
        d.kappa,
        w,
    ));
    v
}

/// The calibration with each observer's threshold of `statistic` multiplied by `by`.
fn widen(cal: &mut Calibration, statistic: Statistic, by: &[f64; 4]) {
    for (ob, f) in cal.observers.iter_mut().zip(by) {
        match statistic {
            Statistic::SignedMean => {
                if let Some(t) = ob.mean_threshold.as_mut() {
                    *t *= f;
                }
            }
            Statistic::Paper => ob.threshold *= f,
            Statistic::Cusum => {}
        }
    }
}

impl CommissionOptions {
    /// Checks the fractions and margins.
    pub fn validate(&self) -> Result<(), CommissionError> {
        let o = self;
        if !(o.holdout_fraction > 0.05 && o.holdout_fraction < 0.95) {
            return Err(CommissionError::Options(format!(
                "holdout fraction {} must be in (0.05, 0.95)",
                o.holdout_fraction
            )));
        }
        if !(o.margin.is_finite() && o.margin >= 1.0) {
            return Err(CommissionError::Options(format!(
                "margin {} must be >= 1",
                o.margin
            )));
        }
        if !(o.validation_margin.is_finite() && o.validation_margin >= 1.0) {
            return Err(CommissionError::Options(format!(
                "validation margin {} must be >= 1",
                o.validation_margin
            )));
        }
        if !(o.fast_within_s.is_finite() && o.fast_within_s > 0.0) {
            return Err(CommissionError::Options(format!(
                "fast isolation time {} s must be > 0",
                o.fast_within_s
            )));
        }
        if let Some(f) = o
            .window_fractions
            .iter()
            .find(|f| !(f.is_finite() && **f > 0.0 && **f <= 1.0))
        {
            return Err(CommissionError::Options(format!(
                "window fraction {f} must be in (0, 1]"
            )));
        }
        if !(o.low_kappa.is_finite() && o.low_kappa > 0.0) {
            return Err(CommissionError::Options(format!(
                "low kappa {} must be > 0",
                o.low_kappa
            )));
        }
        if let Some(p) = o.persistence_s {
            if !(p.is_finite() && p > 0.0) {
                return Err(CommissionError::Options(format!(
                    "persistence {p} s must be > 0"
                )));
            }
        }
        if let Some(f) = o.sensor_lag_filter_s {
            if !(f.is_finite() && (0.0..10.0).contains(&f)) {
                return Err(CommissionError::Options(format!(
                    "sensor-lag filter {f} s must be in [0, 10) s"
                )));
            }
        }
        let sheets = &o.sensor_lag_datasheet;
        let twice = sheets.iter().enumerate().find_map(|(i, d)| {
            let first = sheets[..i].iter().position(|e| e.channel == d.channel)?;
            Some((first, i, d))
        });
        if let Some((first, i, d)) = twice {
            return Err(CommissionError::Options(format!(
                "datasheet lag {} given twice for {} (entries {} and {})",
                d.lag_s,
                tms_plant::CHANNELS[d.channel],
                first + 1,
                i + 1
            )));
        }
        if !sheets.is_empty() && (o.sensor_lag_filter_s.is_none() || o.sensor_lag_given.is_some()) {
            return Err(CommissionError::Options(
                "datasheet lags need the lag fit (a sensor-lag filter, and no lags given outright)"
                    .into(),
            ));
        }
        Ok(())
    }
}

/// The schedule (fixed or measured directions) whose one-step errors are closest to
/// noise at the parameters of `cfg`, and every one compared.
fn choose_schedule(
    cfg: &Config,
    fit: &[Measurement],
    block: usize,
) -> Result<(Vec<DesignChoice>, DesignChoice), CommissionError> {
    let mut designs = Vec::new();
    for schedule in [Schedule::Fixed, Schedule::Measured] {
        let mut c = cfg.clone();
        c.observer.schedule = schedule;
        let m = block_means(&parity_errors(&c, fit)?, block);
        let rms = rms_over(&m, &tms_observer::identify::block_noise(&m));
        let rms = (rms.iter().map(|v| v * v).sum::<f64>() / 4.0).sqrt();
        designs.push(DesignChoice {
            integrator: cfg.observer.integrator,
            schedule,
            rms,
        });
    }
    let best = designs
        .iter()
        .min_by(|a, b| a.rms.total_cmp(&b.rms))
        .cloned()
        .unwrap_or(DesignChoice {
            integrator: cfg.observer.integrator,
            schedule: Schedule::Fixed,
            rms: f64::NAN,
        });
    Ok((designs, best))
}

/// The statistic over its threshold of `setup` on `holdout`, the peak of each 0.1 s bin.
fn ratio_trace(
    setup: &Setup,
    th: &ThresholdSource,
    holdout: &[Measurement],
) -> Result<RatioTrace, CommissionError> {
    let mut ratio_trace = RatioTrace::default();
    let bin = 0.1;
    let mut cur: Option<(f64, [f64; 4])> = None;
    replay(setup, th, holdout, |t, step, thr| {
        let b = (t / bin).floor() * bin;
        let v: [f64; 4] = std::array::from_fn(|j| {
            if step.armed {
                step.m[j] / thr[j]
            } else {
                f64::NAN
            }
        });
        match cur.as_mut() {
            Some((tb, peak)) if (*tb - b).abs() < 1e-9 => {
                for j in 0..4 {
                    peak[j] = peak[j].max(v[j]);
                }
            }
            _ => {
                if let Some((tb, peak)) = cur.take() {
                    ratio_trace.t_s.push(tb);
                    for j in 0..4 {
                        ratio_trace.ratio[j].push(peak[j]);
                    }
                }
                cur = Some((b, v));
            }
        }
    })?;
    Ok(ratio_trace)
}

/// Each channel's 1st and 99th percentile over `samples` (see
/// [`Commissioning::envelope`]).
pub fn operating_envelope(samples: &[Measurement]) -> [[f64; 2]; 8] {
    std::array::from_fn(|c| {
        let mut v: Vec<f64> = samples
            .iter()
            .map(|s| if c < 6 { s.y[c] } else { s.u[c - 6] })
            .collect();
        v.sort_by(f64::total_cmp);
        let q = |f: f64| {
            v.get(((v.len() as f64 * f) as usize).min(v.len().saturating_sub(1)))
                .copied()
                .unwrap_or(f64::NAN)
        };
        [q(0.01), q(0.99)]
    })
}

/// What step 3 decided and measured.
struct TransientStage {
    transient: Option<TransientModel>,
    transient_note: String,
    fit_stats: ModelFit,
    holdout_fit: ModelFit,
    block_trace: BlockTrace,
}

/// Step 3: the transient model fitted on the fit part and kept per observer where it
/// lowers the held-out block means; and how far from noise the design, the identified
/// plant and the transient model leave the block means on both parts (each part's noise
/// level measured once, at the design `base`).
fn transient_stage(
    base: &Config,
    cfg: &Config,
    (fit, holdout): (&[Measurement], &[Measurement]),
    (block, split): (usize, f64),
    channels: RateChannels,
    o: &CommissionOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<TransientStage, CommissionError> {
    // How far from noise each stage leaves the block means, on both parts; the noise
    // level of each part measured once, at the design.
    let m_design_fit = block_means(&parity_errors(base, fit)?, block);
    let m_design_hold = block_means(&parity_errors(base, holdout)?, block);
    let (scale_fit, scale_hold) = (
        tms_observer::identify::block_noise(&m_design_fit),
        tms_observer::identify::block_noise(&m_design_hold),
    );
    let m_id_fit = block_means(&parity_errors(cfg, fit)?, block);
    let m_id_hold = block_means(&parity_errors(cfg, holdout)?, block);

    // 3. The transient model, kept only if it helps on the held-out part.
    progress(&format!(
        "fitting the transient model ({})",
        channels.describe()
    ));
    let model = fit_transient(cfg, fit, &o.scales_s, channels)?;
    let mut with = cfg.clone();
    with.observer.transient = Some(model.clone());
    let m_tr_fit = block_means(&parity_errors(&with, fit)?, block);
    let m_tr_hold = block_means(&parity_errors(&with, holdout)?, block);
    // Kept observer by observer: where it does not lower the held-out block means, that
    // observer's coefficients are zeroed.
    let (before, after) = (
        rms_over(&m_id_hold, &scale_hold),
        rms_over(&m_tr_hold, &scale_hold),
    );
    let mut model = model;
    let kept: Vec<usize> = (0..4).filter(|&j| after[j] < before[j]).collect();
    for j in 0..4 {
        if !kept.contains(&j) {
            model.coefficients[j].iter_mut().for_each(|c| *c = 0.0);
        }
    }
    let keep = !kept.is_empty();
    let transient_note = format!(
        "{}; held-out block-mean RMS (over noise) per observer {} without, {} with it: kept for observer(s) {}",
        channels.describe(),
        before.map(|v| format!("{v:.2}")).join("/"),
        after.map(|v| format!("{v:.2}")).join("/"),
        if keep {
            kept.iter().map(|j| (j + 1).to_string()).collect::<Vec<_>>().join(", ")
        } else {
            "none (dropped)".into()
        }
    );
    progress(&format!("transient model: {transient_note}"));
    let transient = keep.then_some(model);
    let mut cfg = cfg.clone();
    cfg.observer.transient = transient.clone();
    let m_tr_hold = if keep {
        block_means(&parity_errors(&cfg, holdout)?, block)
    } else {
        m_id_hold.clone()
    };
    let fitted_hold = &m_tr_hold;
    let fit_stats = ModelFit {
        design: rms_over(&m_design_fit, &scale_fit),
        identified: rms_over(&m_id_fit, &scale_fit),
        with_transient: rms_over(&m_tr_fit, &scale_fit),
    };
    let holdout_fit = ModelFit {
        design: rms_over(&m_design_hold, &scale_hold),
        identified: rms_over(&m_id_hold, &scale_hold),
        with_transient: rms_over(&m_tr_hold, &scale_hold),
    };
    let block_s = block as f64 * cfg.plant.t_s;
    let block_trace = BlockTrace {
        t_s: (0..m_design_hold.len().min(fitted_hold.len()))
            .map(|b| split + (b as f64 + 1.5) * block_s)
            .collect(),
        design: std::array::from_fn(|j| {
            m_design_hold.iter().map(|b| b[j] / scale_hold[j]).collect()
        }),
        fitted: std::array::from_fn(|j| fitted_hold.iter().map(|b| b[j] / scale_hold[j]).collect()),
    };

    Ok(TransientStage {
        transient,
        transient_note,
        fit_stats,
        holdout_fit,
        block_trace,
    })
}

/// A candidate with the setup and thresholds it ran with.
type Tried = (Candidate, Setup, ThresholdSource);

/// Steps 5 and 6: every candidate calibrated on the fit part and validated on the
/// held-out part, the predicted MDFs of those that hold, and the index of the chosen one.
fn candidates(
    cfg: &Config,
    (fit, holdout): (&[Measurement], &[Measurement]),
    lags: &SignatureLags,
    source: &str,
    o: &CommissionOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<(Vec<Tried>, usize), CommissionError> {
    // 5. Candidates: calibrated on the fit part, validated on the held-out part; each on
    // its own, so side by side (in their order: the result does not depend on the cores).
    let settings = candidate_settings(cfg, o);
    // They differ only in their detectors: one pass of the bank over each part serves all.
    let setup = cfg.setup()?;
    let passes = rayon::join(
        || bank_pass(&setup, fit.iter().copied()),
        || bank_pass(&setup, holdout.iter().copied()),
    );
    let results: Vec<Result<Tried, CommissionError>> = settings
        .into_par_iter()
        .map(|setting| try_candidate(cfg, setting, (&passes.0, &passes.1), source, o))
        .collect();
    let mut tried: Vec<Tried> = Vec::new();
    for c in results {
        let c = c?;
        progress(&format!(
            "candidate {}: {} false alarm(s) held out, peaks {:?} of threshold{}",
            c.0.label,
            c.0.false_alarms,
            c.0.peak.map(|p| (p * 1000.0).round() / 1000.0),
            if c.0.holds { ": holds" } else { "" }
        ));
        tried.push(c);
    }

    // 6. Predicted fast isolation of every candidate that holds, then the predicted
    // MDFs of those that rank best on it (the score only breaks their tie).
    progress("predicting how fast each candidate that holds isolates the Table 2 faults");
    predict(&mut tried, holdout, lags, o, false, |c| c.holds)?;
    let best = tried
        .iter()
        .filter(|c| c.0.holds)
        .map(|c| {
            let r = c.0.rank();
            (r.0, r.1, r.2)
        })
        .min();
    progress("predicting the smallest isolated fault of the candidates that rank best");
    predict(&mut tried, holdout, lags, o, true, |c| {
        c.holds && {
            let r = c.rank();
            Some((r.0, r.1, r.2)) == best
        }
    })?;
    for (c, _, _) in tried.iter().filter(|c| c.0.holds) {
        progress(&format!(
            "candidate {}: predicted median MDF {}; Table 2 isolated within {} s at {} of {} onsets; read by another observer at {} ({})",
            c.label,
            if c.mdf_predicted {
                c.predicted_mdf
                    .map(|m| m.median.map_or("none".into(), |v| format!("{v:.3}")))
                    .join("/")
            } else {
                "not predicted (ranked lower on fast isolation)".into()
            },
            o.fast_within_s,
            c.predicted_mdf.map(|m| m.fast_onsets.to_string()).join("/"),
            c.predicted_mdf[0].onsets,
            c.predicted_mdf.map(|m| m.crossed_onsets.to_string()).join("/"),
            c.predicted_mdf
                .map(|m| m.crossed.joined("+"))
                .join("/")
        ));
    }
    let chosen = tried
        .iter()
        .enumerate()
        .filter(|(_, c)| c.0.holds)
        .min_by(|a, b| {
            let (ra, rb) = (a.1 .0.rank(), b.1 .0.rank());
            ra.0.cmp(&rb.0)
                .then(ra.1.cmp(&rb.1))
                .then(ra.2.cmp(&rb.2))
                .then(ra.3.total_cmp(&rb.3))
                .then(ra.4.total_cmp(&rb.4))
        })
        .map(|(i, _)| i);
    let Some(chosen) = chosen else {
        return Err(CommissionError::Options(
            "no candidate detector held on the held-out data (each raised there, or came within the validation margin of a threshold although set above the fit part's own peaks): the held-out part has transients the fit part did not; record longer, or check that the recording is healthy".into(),
        ));
    };
    Ok((tried, chosen))
}

/// The predictions of the candidates that `which` selects, fault by fault in parallel:
/// fast isolation only, or (`bisect`) the MDFs too.
fn predict(
    tried: &mut [Tried],
    holdout: &[Measurement],
    lags: &SignatureLags,
    o: &CommissionOptions,
    bisect: bool,
    which: impl Fn(&Candidate) -> bool,
) -> Result<(), CommissionError> {
    let jobs: Vec<usize> = (0..tried.len()).filter(|&i| which(&tried[i].0)).collect();
    type Job = (usize, Result<[PredictedMdf; 4], CommissionError>);
    let shared: &[Tried] = tried;
    let mdfs: Vec<Job> = jobs
        .par_iter()
        .map(|&i| {
            let (_, setup, source) = &shared[i];
            let m = onsets(setup, source, holdout, lags, o)
                .map(|starts| Fault::ALL.map(|f| predicted_mdf(&starts, holdout, f, o, bisect)));
            (i, m)
        })
        .collect();
    for (i, m) in mdfs {
        tried[i].0.predicted_mdf = m?;
        tried[i].0.mdf_predicted = bisect;
    }
    Ok(())
}

/// One candidate: calibrated on the fit part, validated on the held-out part.
fn try_candidate(
    cfg: &Config,
    setting: CandidateSetting,
    (fit, holdout): (&[BankSample], &[BankSample]),
    source: &str,
    o: &CommissionOptions,
) -> Result<(Candidate, Setup, ThresholdSource), CommissionError> {
    let CandidateSetting {
        label,
        statistic,
        drifts,
        kappa,
        window_s,
        one_sided,
    } = setting;
    let mut c = cfg.clone();
    c.detection.statistic = statistic;
    c.detection.cusum_drifts = drifts.clone();
    c.detection.kappa = kappa;
    c.detection.window_s = window_s;
    c.detection.one_sided = one_sided;
    let setup = c.setup()?;
    let mut cal = calibrate_on(&setup, fit, source)?;
    // The fit part's own worst moments (its transients) set a floor under each linear
    // threshold: `margin` times the peak of its statistic there.
    let th = cal.threshold_source(&setup.detection)?;
    let on_fit = replay_pass(&setup, &th, fit, |_, _, _| {})?;
    let by: [f64; 4] = match statistic {
        Statistic::Cusum => [1.0; 4],
        Statistic::SignedMean | Statistic::Paper => on_fit.peak.map(|p| {
            if p.is_finite() {
                (p * o.margin).max(1.0)
            } else {
                1.0
            }
        }),
    };
    widen(&mut cal, statistic, &by);
    let th = cal.threshold_source(&setup.detection)?;
    let fit_raises = if by == [1.0; 4] {
        on_fit.raises.len()
    } else {
        replay_pass(&setup, &th, fit, |_, _, _| {})?.raises.len()
    };
    let pass = replay_pass(&setup, &th, holdout, |_, _, _| {})?;
    // A CUSUM's thresholds cannot be set from the fit part's peaks (its sums grow with
    // the time they run), so its held-out peak must keep the whole margin itself.
    let keep = match statistic {
        Statistic::Cusum => o.margin.max(o.validation_margin),
        Statistic::SignedMean | Statistic::Paper => o.validation_margin,
    };
    let holds =
        fit_raises == 0 && pass.raises.is_empty() && pass.peak.iter().all(|p| *p <= 1.0 / keep);
    let label = if by == [1.0; 4] {
        label
    } else {
        format!(
            "{label}, thresholds x[{}] (fit-part peaks x{})",
            by.map(|f| format!("{f:.1}")).join(", "),
            o.margin
        )
    };
    Ok((
        Candidate {
            label,
            statistic,
            cusum_drifts: drifts,
            kappa,
            window_s,
            one_sided,
            false_alarms: pass.raises.len(),
            peak: pass.peak,
            holds,
            widened: by,
            predicted_mdf: [PredictedMdf::default(); 4],
            mdf_predicted: false,
            calibration: cal,
        },
        setup,
        th,
    ))
}

/// Commissions the detector of `base` (already at the recording's rate) on the healthy
/// recording `samples`. `progress` hears what it is doing.
pub fn commission(
    base: &Config,
    samples: &[Measurement],
    source: &str,
    o: &CommissionOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Commissioning, CommissionError> {
    o.validate()?;
    let parts = split_recording(base, samples, o)?;
    let (fit, holdout) = (parts.fit, parts.holdout);
    progress(&format!(
        "{source}: {} samples at {:.1} Hz; fitting on {:.0} s, holding out {:.0} s",
        samples.len(),
        1.0 / base.plant.t_s,
        parts.split - parts.span[0],
        parts.span[1] - parts.split
    ));

    let (mut cfg, identification) = identify_stage(base, fit, o, progress)?;
    if let Some(p) = o.persistence_s {
        let d = &mut cfg.detection;
        d.clear_after_s = Some(d.clear_after_s.unwrap_or(d.persistence_s));
        d.second_raise_after_s = Some(d.second_raise_after_s.unwrap_or(d.persistence_s));
        d.persistence_s = p;
    }
    let sensor_lags = lag_stage(&mut cfg, fit, o, progress)?;
    let signature_lags = signature_lags(&cfg, sensor_lags.as_ref());
    let run = |cfg: Config, channels: RateChannels| {
        detector_stage(
            base,
            (cfg, channels),
            &signature_lags,
            (fit, holdout),
            (parts.split, source),
            o,
            progress,
        )
    };
    let plain = |cfg: Config| run(cfg, RateChannels::All);
    let stage = match cfg.observer.sensor_lag.clone().filter(|l| l.any()) {
        None => plain(cfg.clone())?,
        Some(lag) => with_or_without_lag_compensation(cfg.clone(), lag, &plain, o, progress)?,
    };
    let stage = without_the_speeds_and_current(stage, &cfg, &run, progress)?;
    progress(&format!("chosen: {}", stage.tried[stage.chosen].0.label));
    assemble(
        stage,
        &parts,
        (samples.len(), source),
        identification,
        sensor_lags,
    )
}

/// A recording cut into the fit part and the held-out part (by time).
struct Parts<'s> {
    fit: &'s [Measurement],
    holdout: &'s [Measurement],
    /// First and last sample time, and where the held-out part starts [s].
    span: [f64; 2],
    split: f64,
}

/// The fit and held-out parts of `samples`, or why the recording is too short for a
/// held-out part that fits the onsets of the predicted MDF.
fn split_recording<'s>(
    base: &Config,
    samples: &'s [Measurement],
    o: &CommissionOptions,
) -> Result<Parts<'s>, CommissionError> {
    let span = match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => [a.t_s, b.t_s],
        _ => [0.0, 0.0],
    };
    let [t0, t1] = span;
    let holdout_need_s =
        3.0 * (base.detection.window_s + 2.0) + o.detect_within_s + o.onset_every_s;
    let need_s = holdout_need_s / o.holdout_fraction;
    if t1 - t0 < need_s {
        return Err(CommissionError::TooShort {
            have_s: t1 - t0,
            need_s,
            holdout_need_s,
        });
    }
    let split = t0 + (1.0 - o.holdout_fraction) * (t1 - t0);
    let cut = samples.partition_point(|s| s.t_s < split);
    let (fit, holdout) = samples.split_at(cut);
    Ok(Parts {
        fit,
        holdout,
        span,
        split,
    })
}

/// The detector stage run with the fitted lags compensated and without (they stay
/// recorded: a fault's predicted signature still goes through them), and the one kept
/// by [`Candidate::rank`]: the lead takes the lag out of the faults' signatures but
/// amplifies the sensors' white noise by about lag / filter, and the thresholds are
/// calibrated on what comes out, so only the held-out prediction can tell.
fn with_or_without_lag_compensation(
    cfg: Config,
    lag: tms_observer::SensorLag,
    run: &dyn Fn(Config) -> Result<DetectorStage, CommissionError>,
    o: &CommissionOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<DetectorStage, CommissionError> {
    progress(&format!(
        "detector with the sensor-lag compensation (lags {:?} s, filter {} s)",
        lag.lag_s, lag.filter_s
    ));
    let with = run(cfg.clone());
    progress("detector without it");
    let mut plain = cfg;
    plain.observer.sensor_lag = Some(tms_observer::SensorLag {
        compensate: false,
        ..lag
    });
    let without = run(plain);
    let rank = |d: &Result<DetectorStage, CommissionError>| match d {
        Ok(d) => Some(d.tried[d.chosen].0.rank()),
        Err(_) => None,
    };
    let (sw, so) = (rank(&with), rank(&without));
    let take_with = match (sw, so) {
        (Some(a), Some(b)) => a < b,
        (Some(_), None) => true,
        _ => false,
    };
    let fmt = |v: Option<Rank>| v.map_or("nothing held".into(), rank_text);
    let note = format!(
        "held-out onsets at which a Table 2 fault is read by another observer too, then at which it is not predicted isolated within {} s, then score (mean log10 of predicted MDF / Table 2, lower is better), then the Table 2 faults' mean delays summed (each at most {} s): {} with the compensation, {} without: {}",
        o.fast_within_s,
        DELAY_CAP * o.fast_within_s,
        fmt(sw),
        fmt(so),
        if take_with { "compensated" } else { "not compensated" }
    );
    progress(&format!("sensor-lag compensation: {note}"));
    let mut d = if take_with { with? } else { without? };
    d.lag_note = note;
    Ok(d)
}

/// A [`Candidate::rank`] in words.
fn rank_text((x, w, n, s, d): Rank) -> String {
    format!("{x} read by another observer, {w} for the worst fault, {n} in all, score {s:.3}, delays {d:.2} s")
}

/// The [`Commissioning`] of the chosen detector: its held-out trace, the size band the
/// model error adds, the complete config.
fn assemble(
    stage: DetectorStage,
    parts: &Parts,
    (samples, source): (usize, &str),
    identification: PinnedIdentification,
    sensor_lags: Option<LagIdentification>,
) -> Result<Commissioning, CommissionError> {
    let DetectorStage {
        designs,
        stage,
        lambda,
        tried,
        chosen,
        lag_note,
    } = stage;
    let TransientStage {
        transient,
        transient_note,
        fit_stats,
        holdout_fit,
        block_trace,
    } = stage;
    let (cand, setup, th) = &tried[chosen];
    // The chosen detector's held-out trace, binned at 0.1 s.
    let ratio_trace = ratio_trace(setup, th, parts.holdout)?;
    // The size estimates on healthy held-out data: their spread is the model's error.
    let size_uncertainty = healthy_size_spread(setup, parts.holdout);
    let mut config = setup.config.clone();
    config.observer.size_uncertainty = Some(size_uncertainty);
    let calibration = cand.calibration.clone();
    let t_s = setup.config.plant.t_s;
    let candidates = tried.into_iter().map(|c| c.0).collect();
    Ok(Commissioning {
        source: source.to_string(),
        t_s,
        samples,
        fit_span_s: [parts.span[0], parts.split],
        holdout_span_s: [parts.split, parts.span[1]],
        designs,
        identification,
        sensor_lags,
        lag_compensation_note: lag_note,
        transient,
        transient_note,
        fit: fit_stats,
        holdout_fit,
        lambda,
        candidates,
        chosen,
        size_uncertainty,
        config,
        calibration,
        ratio_trace,
        block_trace,
        envelope: operating_envelope(parts.fit),
    })
}

/// Steps 2 to 6 on the identified config `cfg`: what [`commission`] runs once, or twice
/// (with and without the sensor-lag compensation) to choose by measurement.
struct DetectorStage {
    designs: Vec<DesignChoice>,
    stage: TransientStage,
    lambda: [f64; 4],
    tried: Vec<Tried>,
    chosen: usize,
    lag_note: String,
}

fn detector_stage(
    base: &Config,
    (mut cfg, channels): (Config, RateChannels),
    lags: &SignatureLags,
    (fit, holdout): (&[Measurement], &[Measurement]),
    (split, source): (f64, &str),
    o: &CommissionOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<DetectorStage, CommissionError> {
    let t_s = base.plant.t_s;
    let block = tms_observer::identify::block_samples(t_s);
    // 2. The schedule whose one-step errors are closest to noise at the fitted parameters
    // (it moves only the observers whose directions depend on the operating point).
    let (designs, best) = choose_schedule(&cfg, fit, block)?;
    cfg.observer.schedule = best.schedule;
    progress(&format!(
        "design: {} map, schedule {} (block-mean RMS over noise: {})",
        integrator_name(best.integrator),
        schedule_name(best.schedule),
        designs
            .iter()
            .map(|d| format!("{} {:.2}", schedule_name(d.schedule), d.rms))
            .collect::<Vec<_>>()
            .join(", ")
    ));

    // 3. The transient model, in the rates of `channels`.
    let stage = transient_stage(
        base,
        &cfg,
        (fit, holdout),
        (block, split),
        channels,
        o,
        progress,
    )?;
    cfg.observer.transient = stage.transient.clone();

    // 4. Whitening poles of the corrected one-step errors.
    let q = parity_errors(&cfg, fit)?;
    let skip = tms_detection::samples_in(cfg.detection.window_s, t_s);
    let lambda: [f64; 4] = std::array::from_fn(|j| {
        (fit_whitening_pole(q[j].get(skip..).unwrap_or(&[])) * 1e6).round() / 1e6
    });
    cfg.observer.lambda = Some(lambda);
    progress(&format!("whitening poles {lambda:?}"));

    let (tried, chosen) = candidates(&cfg, (fit, holdout), lags, source, o, progress)?;
    Ok(DetectorStage {
        designs,
        stage,
        lambda,
        tried,
        chosen,
        lag_note: String::new(),
    })
}

/// The detector stage again on the chosen sensor-lag setting with the transient model in
/// the temperatures' and commands' rates only ([`RateChannels`]), kept; the two ranks on
/// the held-out onsets are reported. Why not the better-ranked one: the prediction adds
/// the identified model's fault signature, so on a plant the model does not match it can
/// miss a pump fault that a correction in the speeds' and current's rates reads into
/// another observer. Measured on the third rig with its datasheet lags: the model in
/// every rate ranked first, with no second observer predicted, and in the flights the
/// pump degradation was read by a second observer too in 4 of 20 at 30 s and 5 at 75 s
/// (none with the temperatures only). Where that model had been kept without a datasheet
/// (the other rig at 250 Hz) the temperatures only gave the same counts.
fn without_the_speeds_and_current(
    all: DetectorStage,
    cfg: &Config,
    run: &dyn Fn(Config, RateChannels) -> Result<DetectorStage, CommissionError>,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<DetectorStage, CommissionError> {
    let (_, setup, _) = &all.tried[all.chosen];
    let mut again = cfg.clone();
    again.observer.sensor_lag = setup.config.observer.sensor_lag.clone();
    let other = run(again, RateChannels::TemperaturesAndCommands)?;
    let (a, b) = (
        all.tried[all.chosen].0.rank(),
        other.tried[other.chosen].0.rank(),
    );
    progress(&format!(
        "transient model in the {}: {}; in the {}: {} (held-out onsets): {} kept",
        RateChannels::All.describe(),
        rank_text(a),
        RateChannels::TemperaturesAndCommands.describe(),
        rank_text(b),
        RateChannels::TemperaturesAndCommands.describe()
    ));
    Ok(DetectorStage {
        lag_note: all.lag_note,
        ..other
    })
}

/// Step 1: the parameters the recording pins, on the base config's discretisation (RK4
/// by default: the map of a continuous plant) with the fixed schedule (one design per
/// candidate, not one per block: the fit evaluates hundreds). The config it returns has
/// the fitted [plant], a [scenario] that still simulates the recording's rig
/// ([`crate::calibrate::keep_the_rig`]) and no transient model or poles yet.
fn identify_stage(
    base: &Config,
    fit: &[Measurement],
    o: &CommissionOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<(Config, PinnedIdentification), CommissionError> {
    let mut cfg = base.clone();
    cfg.observer.schedule = Schedule::Fixed;
    cfg.observer.transient = None;
    cfg.observer.lambda = None;
    let keys: Vec<String> = IDENTIFIABLE.iter().map(|k| k.to_string()).collect();
    let rec = gridded(fit, base.plant.t_s);
    let identification = identify_pinned(
        &cfg.plant,
        &cfg.operating_point,
        &cfg.observer,
        &rec,
        &keys,
        o.max_relative_sigma,
        |m| progress(&format!("identification: {m}")),
    )?;
    cfg.plant = identification.fit.params.clone();
    crate::calibrate::keep_the_rig(&mut cfg, &base.setup()?, &identification.fit.parameters);
    Ok((cfg, identification))
}

/// The sensor lags a predicted fault's signature is read through ([`SignatureLags`]):
/// those compensated or recorded in `cfg`, the pinned ones (fitted, or weighed with a
/// datasheet) and the estimates of the refused ones, each at its value, not at the bound
/// the common lag takes.
fn signature_lags(cfg: &Config, lags: Option<&LagIdentification>) -> SignatureLags {
    let mut out = cfg
        .observer
        .sensor_lag
        .as_ref()
        .map_or([0.0; 6], |l| l.lag_s);
    if let Some(l) = lags {
        for (c, v) in out.iter_mut().enumerate() {
            if l.lag.lag_s[c] > 0.0 {
                *v = l.lag.lag_s[c];
            } else if let Some(e) = refused_lag_estimate(l, c) {
                *v = e;
            }
        }
    }
    out
}

/// Channel `c`'s refused lag fit, when the data moved it at all (finite value and sigma,
/// positive value): not pinned, but a better model of the sensor than none.
fn refused_lag(lags: &LagIdentification, c: usize) -> Option<&tms_observer::RefusedParameter> {
    lags.refused
        .iter()
        .find(|r| r.key == tms_observer::identify::LAG_KEYS[c])
        .filter(|r| r.value.is_finite() && r.sigma.is_finite() && r.value > 0.0)
}

/// Channel `c`'s lag as the refused fit estimated it [s] ([`refused_lag`]).
fn refused_lag_estimate(lags: &LagIdentification, c: usize) -> Option<f64> {
    refused_lag(lags, c).map(|r| r.value)
}

/// That estimate less [`LAG_BOUND_SIGMAS`] standard deviations [s].
fn refused_lag_bound(lags: &LagIdentification, c: usize) -> Option<f64> {
    refused_lag(lags, c).map(|r| r.value - LAG_BOUND_SIGMAS * r.sigma)
}

/// Step 1b: the thermocouples' lags at the fitted parameters (fixed schedule, no
/// transient model), and the compensation of those pinned in `cfg` for every later step.
fn lag_stage(
    cfg: &mut Config,
    fit: &[Measurement],
    o: &CommissionOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Option<LagIdentification>, CommissionError> {
    let Some(filter_s) = o.sensor_lag_filter_s else {
        return Ok(None);
    };
    if let Some(lag_s) = o.sensor_lag_given {
        let lag = tms_observer::SensorLag {
            lag_s,
            filter_s,
            compensate: true,
        };
        lag.validate().map_err(CommissionError::Options)?;
        progress(&format!("sensor lags given: {lag_s:?} s, not fitted"));
        cfg.observer.sensor_lag = lag.any().then_some(lag);
        return Ok(None);
    }
    let rec = gridded(fit, cfg.plant.t_s);
    let lags = identify_lags(
        &cfg.plant,
        &cfg.operating_point,
        &cfg.observer,
        &rec,
        filter_s,
        tms_observer::identify::LAG_MAX_RELATIVE_SIGMA,
        |m| progress(&format!("identification: {m}")),
    )?
    .with_datasheet(
        &o.sensor_lag_datasheet,
        tms_observer::identify::LAG_MAX_RELATIVE_SIGMA,
    );
    for w in &lags.datasheet {
        progress(&format!("sensor lags: {}", datasheet_text(w)));
    }
    progress(&format!(
        "sensor lags: {}{}; block-mean RMS over noise {:.2} without compensation, {:.2} with",
        lags.fitted
            .iter()
            .map(|p| format!("{} {:.3} +- {:.3} s", p.key, p.value, p.sigma))
            .collect::<Vec<_>>()
            .join(", "),
        lags.refused
            .iter()
            .map(|r| format!(", {} refused", r.key))
            .collect::<String>(),
        lags.rms_before,
        lags.rms_after
    ));
    let lag = match o
        .equalize_hex_lags
        .then(|| equalized_hex_lags(&lags))
        .flatten()
    {
        Some(eq) => {
            progress(&format!(
                "sensor lags: the HEX thermocouples compensated to their common lag {:.3} s (T_h_out {:.3} s, T_c_out {:.3} s: each fitted, or weighed with a datasheet or refused, its estimate less {LAG_BOUND_SIGMAS} sigmas)",
                eq.filter_s, eq.lag_s[1], eq.lag_s[2]
            ));
            eq
        }
        None => lags.lag.clone(),
    };
    cfg.observer.sensor_lag = lag.any().then_some(lag);
    Ok(Some(lags))
}

/// How a datasheet lag was weighed with the recording's: "T_h_out: datasheet 0.500 +-
/// 0.050 s, recording 0.290 +- 0.080 s (2.2 sigmas apart): weighed 0.441 +- 0.042 s".
pub fn datasheet_text(w: &tms_observer::identify::LagWeighed) -> String {
    let d = &w.datasheet;
    let recording = match w.recording {
        Some([v, sg]) => format!(
            ", recording {v:.3} +- {sg:.3} s ({:.1} sigmas apart{})",
            w.disagreement_sigmas,
            if w.disagreement_sigmas > 3.0 {
                ", more than their spreads explain: the fit also takes up the model's own HEX timing, or the datasheet is not this sensor's"
            } else {
                ""
            }
        ),
        None if d.sigma_s == 0.0 => " (exact: the recording is not asked)".into(),
        None => " (the recording does not estimate it)".into(),
    };
    format!(
        "{}: datasheet {:.3} +- {:.3} s{recording}: weighed {:.3} +- {:.3} s",
        tms_plant::CHANNELS[d.channel],
        d.lag_s,
        d.sigma_s,
        w.combined[0],
        w.combined[1]
    )
}

/// A refused lag estimate, or one weighed with a datasheet, enters the common lag at this
/// many of its standard deviations below its value (see [`equalized_hex_lags`]).
pub const LAG_BOUND_SIGMAS: f64 = 2.0;

/// The two HEX thermocouples (T_h_out, T_c_out) brought to one common lag, the mean of
/// their lags ([`hex_lag_for_lead`]: each fitted, or weighed with a datasheet or not
/// pinned by the recording, its estimate less [`LAG_BOUND_SIGMAS`] standard deviations):
/// the fast one lagged, the slow one led.
/// Why: observer 4 weighs T_h_out's one-step error against
/// the air side's, and with lags that differ a leak's first second reads as the air side
/// cooling before the coolant does, which the model explains away (on a rig with 0.8 and
/// 0.2 s the leak's residual stayed at its healthy level for the first second). With one
/// lag the readings keep the plant's timing between them, and the lead on the slower
/// sensor amplifies its noise by only slow / common. None: either lag is unknown.
///
/// Why the lower bound: a lead on a sensor that lags less than assumed overshoots every
/// step, and the overshoot reads as a fault; one that lags more is only left slower.
/// Measured on the reference rig (T_h_out 0.5 s): the recordings of seeds 7-10 put
/// T_h_out's refused estimate anywhere from 0.29 to 1.13 s (+-0.08-0.24 s), and at
/// 1000 Hz the 0.73 s of seed 8, taken as it came, led T_h_out past its lag; every
/// low-flow step then read as a leak, and one of 20 healthy flights raised observer 4
/// at 1.15 times its threshold (without the common lag, 0.53). A datasheet can be as far
/// off: given as 0.6 +- 0.06 s there and led to its weighed 0.61 s, the same flight
/// raised. The bound is not the whole guard: led to it (0.50 s, the rig's lag) and kept
/// compensated regardless, that flight still raised (1.04 of threshold); the held-out
/// prediction, which declined the compensation there, is what kept it quiet.
fn equalized_hex_lags(lags: &LagIdentification) -> Option<tms_observer::SensorLag> {
    let (h, c) = (hex_lag_for_lead(lags, 1)?, hex_lag_for_lead(lags, 2)?);
    let mut lag_s = [0.0; 6];
    lag_s[1] = h;
    lag_s[2] = c;
    Some(tms_observer::SensorLag {
        lag_s,
        filter_s: 0.5 * (h + c),
        compensate: true,
    })
}

/// HEX thermocouple `c`'s lag as the common lag takes it [s]: one weighed with a
/// datasheet, or refused, at its estimate less [`LAG_BOUND_SIGMAS`] standard deviations
/// (an exact datasheet's sigma is 0: as it is); a fitted one as fitted. None: unknown, or
/// the bound is not above 0.
pub fn hex_lag_for_lead(lags: &LagIdentification, c: usize) -> Option<f64> {
    let weighed = lags.datasheet.iter().find(|w| w.datasheet.channel == c);
    let lag = match weighed {
        Some(w) => Some(w.combined[0] - LAG_BOUND_SIGMAS * w.combined[1]),
        None if lags.lag.lag_s[c] > 0.0 => Some(lags.lag.lag_s[c]),
        None => refused_lag_bound(lags, c),
    };
    lag.filter(|v| *v > 0.0 && *v <= tms_observer::lead::MAX_LAG_S)
}

/// The channels of [`Commissioning::envelope`], with their units.
pub const CHANNEL_NAMES: [&str; 8] = [
    "T_fc [K]",
    "T_h_out [K]",
    "T_c_out [K]",
    "w_pump [rad/s]",
    "I_pump [A]",
    "w_fan [rad/s]",
    "u_pump",
    "u_fan",
];

/// The config name of a schedule.
pub fn schedule_name(s: Schedule) -> &'static str {
    match s {
        Schedule::Fixed => "fixed",
        Schedule::Measured => "measured",
    }
}

/// The config name of an integrator.
pub fn integrator_name(i: Integrator) -> &'static str {
    match i {
        Integrator::Euler => "euler",
        Integrator::Rk4 => "rk4",
    }
}

/// The 99.7th percentile (about 3 standard deviations) of each observer's fault size
/// estimate over healthy data: what the model's remaining error and the noise make a
/// fault of size zero read as (the estimates are clamped at 0, so not a MAD).
fn healthy_size_spread(setup: &Setup, samples: &[Measurement]) -> [f64; 4] {
    let window = setup.detection.window_samples;
    let mut est: Vec<MagnitudeEstimator> = (0..4)
        .map(|j| MagnitudeEstimator::for_observer(&setup.plant, &setup.design, j, window))
        .collect();
    let mut grid = sensor_csv::Sequencer::new(setup.t_s());
    let mut v: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::new());
    for s in samples {
        let sensor_csv::Placement::Next { seq, missing } = grid.place(s.t_s) else {
            continue;
        };
        if missing > 0 {
            est.iter_mut().for_each(MagnitudeEstimator::reset);
        }
        for (j, e) in est.iter_mut().enumerate() {
            if let Some(m) = e.push_seq(seq, &s.y, &s.u) {
                if seq % tms_observer::ESTIMATE_EVERY == 0 && m.magnitude.is_finite() {
                    v[j].push(m.magnitude);
                }
            }
        }
    }
    std::array::from_fn(|j| {
        if v[j].len() < 10 {
            return f64::NAN;
        }
        v[j].sort_by(f64::total_cmp);
        let i = ((v[j].len() as f64 * 0.997) as usize).min(v[j].len() - 1);
        v[j][i]
    })
}

/// `flights` healthy rig flights of 120 s back to back (`deploy/rig-flights.toml` has
/// five): the rig of [`ScenarioConfig::rig`] flying take-off, climb, cruise and descent,
/// with its pump and fan command steps and one more pair per flight: the kind of
/// recording commissioning is made for (tests and `launcher bench --commission`).
pub fn rig_flights(flights: usize) -> tms_plant::ScenarioConfig {
    let mut s = tms_plant::ScenarioConfig::rig();
    s.duration_s = 120.0 * flights as f64;
    s.heat_profile.clear();
    s.command_steps.clear();
    let extra = [
        (0.02, 0.0),
        (0.0, -0.03),
        (-0.02, 0.0),
        (0.0, 0.03),
        (0.03, 0.0),
    ];
    for i in 0..flights {
        let t0 = 120.0 * i as f64;
        for p in [
            [0.0, 0.0, 0.0],
            [3.998, 0.0, 0.0],
            [4.0, 50e3, 0.0],
            [8.0, 50e3, 0.0],
            [12.0, -30e3, -3e3],
            [100.0, -30e3, -3e3],
            [110.0, 0.0, 0.0],
            [119.9, 0.0, 0.0],
        ] {
            s.heat_profile.push([t0 + p[0], p[1], p[2]]);
        }
        let (dp, df) = extra[i % extra.len()];
        for c in [
            [10.0, 0.82, 0.75],
            [15.0, 0.82, 0.72],
            [40.0, 0.8 + dp, 0.75 + df],
            [70.0, 0.8, 0.75],
            [90.0, 0.78, 0.78],
            [110.0, 0.8, 0.75],
        ] {
            s.command_steps.push([t0 + c[0], c[1], c[2]]);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use tms_plant::{FaultInjection, Simulation};

    /// The HEX thermocouples go to the mean of their lags, a refused one at its estimate
    /// less two sigmas; an estimate the data does not move at all (infinite sigma), or
    /// whose bound is not above zero, is no lag to equalise.
    #[test]
    fn the_hex_lags_are_equalised_to_their_mean_with_a_refused_ones_estimate() {
        let keys = tms_observer::identify::LAG_KEYS;
        let refused = |c: usize, value: f64, sigma: f64| tms_observer::RefusedParameter {
            key: keys[c],
            value,
            sigma,
            needs: "",
        };
        let mut lag_s = [0.0; 6];
        lag_s[2] = 0.2;
        let mut lags = LagIdentification {
            fitted: Vec::new(),
            refused: vec![refused(0, f64::NAN, f64::INFINITY), refused(1, 0.8, 0.15)],
            lag: tms_observer::SensorLag {
                lag_s,
                filter_s: DEFAULT_LAG_FILTER_S,
                compensate: true,
            },
            iterations: 0,
            blocks: 0,
            rms_before: 1.0,
            rms_after: 1.0,
            datasheet: Vec::new(),
        };
        let eq = equalized_hex_lags(&lags).unwrap();
        // The refused 0.8 +- 0.15 s enters at its lower bound, 0.5 s.
        assert_eq!(eq.lag_s[0], 0.0);
        assert!((eq.lag_s[1] - 0.5).abs() < 1e-12, "{:?}", eq.lag_s);
        assert_eq!(eq.lag_s[2], 0.2);
        assert!((eq.filter_s - 0.35).abs() < 1e-12);
        assert!(eq.compensate);
        // The compensated channels are left with the common lag.
        assert_eq!(eq.effective_s()[1], eq.effective_s()[2]);
        // A lower bound at or under zero says nothing of the lag: nothing to equalise.
        lags.refused[1].sigma = 0.4;
        assert_eq!(equalized_hex_lags(&lags), None);
        lags.refused[1].sigma = f64::INFINITY;
        assert_eq!(equalized_hex_lags(&lags), None);

        // Weighed with a datasheet: pinned, yet led only to its lower bound (a datasheet
        // can be off too); an exact one as it is.
        lags.refused[1].sigma = 0.15;
        let sheet = |s: &str| -> tms_observer::identify::LagDatasheet { s.parse().unwrap() };
        let l = lags
            .clone()
            .with_datasheet(&[sheet("T_h_out=0.5+-0.03")], 0.1);
        let [v, sg] = l.datasheet[0].combined;
        assert!(l.lag.lag_s[1] == v && sg < 0.03, "pinned: {l:?}");
        let eq = equalized_hex_lags(&l).unwrap();
        assert!((eq.lag_s[1] - (v - LAG_BOUND_SIGMAS * sg)).abs() < 1e-12);
        let l = lags.with_datasheet(&[sheet("T_h_out=0.45")], 0.1);
        assert_eq!(equalized_hex_lags(&l).unwrap().lag_s[1], 0.45);
    }

    /// The predicted signature is the fault's effect on the plant, not its one-step
    /// effect at the healthy state: on a noise-free plant that is the model, the
    /// propagated effect follows the difference of a faulty and a healthy run as the
    /// leak pulls T_h_out down over seconds.
    #[test]
    fn a_predicted_leak_signature_follows_the_simulated_leak() {
        let mut cfg = Config::default();
        cfg.plant.sigma_y = [0.0; 6];
        let setup = cfg.setup().unwrap();
        let k = 2000;
        let inj = FaultInjection::step(Fault::CoolantLeak, 0.5, k);
        let healthy: Vec<_> =
            Simulation::with_faults(&setup.plant, &setup.design.lin, &cfg.scenario, &[], 1)
                .collect();
        let faulty: Vec<_> =
            Simulation::with_faults(&setup.plant, &setup.design.lin, &cfg.scenario, &[inj], 1)
                .collect();
        let source = ThresholdSource::Baseline { samples: 1000 };
        let mut run = Runner::new(&setup, &source, &[0.0; 6]).unwrap();
        let mut f = Vector4::zeros();
        f[Fault::CoolantLeak as usize] = 0.5;
        let after = (3.0 / setup.t_s()) as usize;
        for (i, s) in healthy.iter().enumerate().take(k + after + 1) {
            run.step(s, (i >= k).then_some(&f));
        }
        let truth = faulty[k + after + 1].y - healthy[k + after + 1].y;
        let predicted = run.fault_dy;
        // Several kelvin on T_h_out after 3 s, followed to a few percent.
        assert!(truth[1] < -2.0, "the leak moved T_h_out by {}", truth[1]);
        assert!(
            (predicted[1] / truth[1] - 1.0).abs() < 0.05,
            "T_h_out: predicted {} vs simulated {}",
            predicted[1],
            truth[1]
        );
        assert!(
            (predicted[0] - truth[0]).abs() < 0.05 * truth[0].abs().max(0.1),
            "T_fc: predicted {} vs simulated {}",
            predicted[0],
            truth[0]
        );
    }

    /// A model in the temperatures' and commands' rates has no coefficient on the
    /// speeds' and the current's (what a pump or fan fault moves first), where the fit on
    /// all eight uses them, and it is fitted, not zero.
    #[test]
    fn a_transient_model_without_the_speeds_and_current_has_none_of_their_rates() {
        let mut cfg = Config {
            scenario: rig_flights(1),
            ..Config::default()
        };
        cfg.scenario.duration_s = 60.0;
        let setup = cfg.setup().unwrap();
        let rec: Vec<_> =
            Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 3).collect();
        let scales = CommissionOptions::default().scales_s;
        let all = fit_transient(&cfg, &rec, &scales, RateChannels::All).unwrap();
        let some =
            fit_transient(&cfg, &rec, &scales, RateChannels::TemperaturesAndCommands).unwrap();
        let channels = tms_observer::transient::CHANNELS;
        let on = |m: &TransientModel, j: usize, wanted: &dyn Fn(usize) -> bool| {
            m.coefficients[j]
                .iter()
                .enumerate()
                .skip(1)
                .filter(|(i, _)| wanted((i - 1) % channels))
                .map(|(_, c)| c.abs())
                .fold(0.0, f64::max)
        };
        let speeds_and_current = |c: usize| (3..=5).contains(&c);
        let temperatures_and_commands = |c: usize| !speeds_and_current(c);
        for j in 0..4 {
            assert_eq!(on(&some, j, &speeds_and_current), 0.0, "observer {}", j + 1);
            assert!(
                on(&some, j, &temperatures_and_commands) > 0.0,
                "observer {}: fitted",
                j + 1
            );
        }
        assert!(
            (0..4).any(|j| on(&all, j, &speeds_and_current) > 0.0),
            "the fit on all eight uses them"
        );
    }

    /// A sensor lag delays the signature as the sensor delays the temperature.
    #[test]
    fn a_predicted_signature_is_read_through_the_sensor_lag() {
        let mut cfg = Config::default();
        cfg.plant.sigma_y = [0.0; 6];
        let setup = cfg.setup().unwrap();
        let healthy: Vec<_> =
            Simulation::with_faults(&setup.plant, &setup.design.lin, &cfg.scenario, &[], 1)
                .collect();
        let source = ThresholdSource::Baseline { samples: 1000 };
        let mut f = Vector4::zeros();
        f[Fault::CoolantLeak as usize] = 0.5;
        let after = (0.5 / setup.t_s()) as usize;
        let at = |lags: &SignatureLags| {
            let mut run = Runner::new(&setup, &source, lags).unwrap();
            for (i, s) in healthy.iter().enumerate().take(2000 + after) {
                run.step(s, (i >= 2000).then_some(&f));
            }
            (run.fault_dx[1], run.fault_dy[1])
        };
        let (dx, dy) = at(&[0.0; 6]);
        assert_eq!(dx, dy, "no lag: read as it is");
        let (dx_lag, dy_lag) = at(&[0.0, 0.5, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(dx, dx_lag, "the lag is the sensor's, not the plant's");
        // A ramp-like fall read through a 0.5 s lag at 0.5 s: well under half of it.
        assert!(dy_lag.abs() < 0.5 * dx.abs() && dy_lag.abs() > 0.1 * dx.abs());
    }

    #[test]
    fn datasheet_lags_are_checked_and_said_as_weighed() {
        let sheet = |s: &str| -> tms_observer::identify::LagDatasheet { s.parse().unwrap() };
        let twice = CommissionOptions {
            sensor_lag_datasheet: vec![sheet("T_h_out=0.5+-0.05"), sheet("T_h_out=0.6+-0.05")],
            ..CommissionOptions::default()
        };
        let e = twice.validate().unwrap_err().to_string();
        assert!(
            e.contains("given twice for T_h_out (entries 1 and 2)"),
            "{e}"
        );
        let without_fit = CommissionOptions {
            sensor_lag_datasheet: vec![sheet("T_h_out=0.5+-0.05")],
            sensor_lag_filter_s: None,
            ..CommissionOptions::default()
        };
        assert!(without_fit.validate().is_err());

        let w = |recording, disagreement_sigmas| tms_observer::identify::LagWeighed {
            datasheet: sheet("T_c_out=0.3+-0.03"),
            recording,
            combined: [0.385, 0.015],
            disagreement_sigmas,
        };
        let t = datasheet_text(&w(Some([0.412, 0.017]), 3.27));
        assert!(
            t.starts_with("T_c_out: datasheet 0.300 +- 0.030 s, recording 0.412 +- 0.017 s (3.3 sigmas apart, more than")
                && t.ends_with(": weighed 0.385 +- 0.015 s"),
            "{t}"
        );
        let t = datasheet_text(&w(Some([0.33, 0.02]), 0.8));
        assert!(t.contains("(0.8 sigmas apart): weighed 0.385"), "{t}");
        assert!(datasheet_text(&w(None, 0.0)).contains("the recording does not estimate it"));
    }
}
