//! Calibration on a healthy recording: the bank and the moving averages over the
//! recording, the first window skipped (observer start and partial windows), then the
//! median/MAD rule over everything else.

use tms_config::{Config, ConfigError, Setup};
use tms_detection::{fit_whitening_pole, Calibration, CalibrationError, DetectionConfig};
use tms_observer::ObserverBank;
use tms_plant::{Measurement, ScenarioConfig, Simulation};

/// One sample of the bank of a setup over a measurement stream ([`bank_pass`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct BankSample {
    pub t_s: f64,
    /// The sample's place on the t_s grid.
    pub seq: u64,
    /// Samples lost just before it (bridged or restarting: `DetectionConfig::bridges`).
    pub missing: u64,
    pub r: [f64; 4],
}

/// The bank of `setup` over a measurement stream, placed on the t_s grid by its
/// timestamps as the live pipeline places it (a short gap bridged, a long one
/// restarting the bank); repeated or backwards timestamps are skipped. The bank does not
/// depend on the detector: one pass serves every detector of the same observer design
/// (commissioning's candidates, the calibration and the replays of each).
pub(crate) fn bank_pass(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
) -> Vec<BankSample> {
    let mut out = Vec::new();
    bank_each(setup, samples, |s| out.push(s));
    out
}

/// [`bank_pass`] handing each sample to `each` as it comes (nothing kept).
fn bank_each(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
    mut each: impl FnMut(BankSample),
) {
    let mut bank = ObserverBank::new(&setup.plant, setup.design.clone());
    let mut grid = sensor_csv::Sequencer::new(setup.t_s());
    for s in samples {
        let sensor_csv::Placement::Next { seq, missing } = grid.place(s.t_s) else {
            continue;
        };
        if missing > 0 {
            bank.across_gap(missing, &s.y, setup.detection.max_gap_samples);
        }
        each(BankSample {
            t_s: s.t_s,
            seq,
            missing,
            r: bank.step(&s.y, &s.u).r,
        });
    }
}

/// The residuals r_j a detector of `d` votes on, gathered sample by sample: after a
/// restarting gap the bank's start transient (what the detector waits out,
/// `restart_settle`) is left out.
struct SettledResiduals<'d> {
    d: &'d DetectionConfig,
    settling: usize,
    r: [Vec<f64>; 4],
}

impl<'d> SettledResiduals<'d> {
    fn new(d: &'d DetectionConfig) -> Self {
        Self {
            d,
            settling: 0,
            r: std::array::from_fn(|_| Vec::new()),
        }
    }

    fn push(&mut self, s: &BankSample) {
        if !self.d.bridges(s.missing) {
            self.settling = self.d.restart_settle_after(s.missing);
        }
        if self.settling > 0 {
            self.settling -= 1;
            return;
        }
        for j in 0..4 {
            self.r[j].push(s.r[j]);
        }
    }
}

/// The residuals r_j of a [`bank_pass`] that a detector of `d` votes on
/// ([`SettledResiduals`]).
pub(crate) fn settled_residuals(d: &DetectionConfig, pass: &[BankSample]) -> [Vec<f64>; 4] {
    let mut out = SettledResiduals::new(d);
    pass.iter().for_each(|s| out.push(s));
    out.r
}

/// The residuals r_j of the bank of `setup` over a measurement stream as a detector of
/// `setup` votes on them, without keeping the pass (a long recording's calibration).
pub(crate) fn residuals(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
) -> [Vec<f64>; 4] {
    let mut out = SettledResiduals::new(&setup.detection);
    bank_each(setup, samples, |s| out.push(&s));
    out.r
}

/// Thresholds and residual statistics from a healthy measurement stream (the paper's
/// thresholds are those of MODEL.md 6 over the recording, as before).
pub fn calibrate(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
    source: &str,
) -> Result<Calibration, CalibrationError> {
    calibrate_residuals(setup, residuals(setup, samples), source)
}

/// [`calibrate`] on a [`bank_pass`] of `setup`'s observer design.
pub(crate) fn calibrate_on(
    setup: &Setup,
    pass: &[BankSample],
    source: &str,
) -> Result<Calibration, CalibrationError> {
    calibrate_residuals(setup, settled_residuals(&setup.detection, pass), source)
}

/// The calibration of `setup` on its settled residuals `r`.
fn calibrate_residuals(
    setup: &Setup,
    r: [Vec<f64>; 4],
    source: &str,
) -> Result<Calibration, CalibrationError> {
    let d = &setup.detection;
    // The first window, or the bank's settle if longer (a transient model's rates):
    // what the detector waits out before it votes.
    let warmup = d.window_samples.max(d.restart_settle());
    let mut cal = Calibration::from_residuals(&r, d, warmup, setup.design.lambdas(), source)?;
    cal.sample_time_s = Some(setup.t_s());
    Ok(cal)
}

/// The whitening poles lambda_j (MODEL.md 5): the MA(1) root of each observer's
/// one-step parity residual q_j on a healthy stream (the bank run with F_j = 0, so
/// r_j = q_j), fitted by least squares ([`fit_whitening_pole`]); the first window is
/// skipped. With F_j = lambda_j I the residual r_j is then white.
pub fn whitening_poles(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
) -> Result<[f64; 4], ConfigError> {
    let mut cfg = setup.config.clone();
    cfg.observer.lambda = Some([0.0; 4]);
    let parity = cfg.setup()?;
    let q = residuals(&parity, samples);
    let skip = setup.detection.window_samples;
    Ok(std::array::from_fn(|j| {
        fit_whitening_pole(q[j].get(skip..).unwrap_or(&[]))
    }))
}

/// The healthy recording of `seconds` that calibrations simulate.
fn healthy_simulation(setup: &Setup, seconds: f64, seed: u64) -> Simulation {
    let scenario = ScenarioConfig {
        duration_s: seconds,
        ..setup.config.scenario.clone()
    };
    Simulation::new(&setup.plant, &setup.design.lin, &scenario, None, seed)
}

/// [`whitening_poles`] on a simulated healthy recording (as [`calibrate_simulated`]).
pub fn whiten_simulated(setup: &Setup, seconds: f64, seed: u64) -> Result<[f64; 4], ConfigError> {
    whitening_poles(setup, healthy_simulation(setup, seconds, seed))
}

/// Calibration on a simulated healthy recording of `seconds` (the reference scenario's
/// heat step included), sensor-noise seed `seed`.
pub fn calibrate_simulated(
    setup: &Setup,
    seconds: f64,
    seed: u64,
) -> Result<Calibration, CalibrationError> {
    let sim = healthy_simulation(setup, seconds, seed);
    calibrate(
        setup,
        sim,
        &format!("simulated healthy run, {seconds} s, seed {seed}"),
    )
}

/// The model parameters `keys` fitted on a healthy measurement stream
/// ([`tms_observer::identify`]), and the setup re-designed with them.
pub fn identify_parameters(
    setup: &Setup,
    samples: impl IntoIterator<Item = Measurement>,
    keys: &[String],
) -> Result<(Setup, tms_observer::Identification), IdentifyFailure> {
    let rec: Vec<_> = samples.into_iter().map(|m| (m.y, m.u)).collect();
    let c = &setup.config;
    let id = tms_observer::identify(&c.plant, &c.operating_point, &c.observer, &rec, keys)?;
    let mut cfg = c.clone();
    cfg.plant = id.params.clone();
    keep_the_rig(&mut cfg, setup, &id.parameters);
    Ok((cfg.setup()?, id))
}

/// `cfg` (its [plant] moved to a fit of `fitted`) made to simulate the rig that `base`
/// simulates. The simulator's plant is [plant] scaled by the mismatch, so the mismatch is
/// rescaled by the fit; and the rig's PI controller keeps its setpoint, which where unset
/// follows the design's equilibrium: the fit would move it, and a flight would hold the
/// stack elsewhere than the recording did (on a rig off the design, start with its
/// actuators driven to saturation, a transient the recording never had).
pub fn keep_the_rig(cfg: &mut Config, base: &Setup, fitted: &[tms_observer::FittedParameter]) {
    let m = &mut cfg.scenario.mismatch;
    for p in fitted {
        *m.scale.entry(p.key.to_string()).or_insert(1.0) *= p.nominal / p.value;
    }
    if let Some(c) = cfg.scenario.controller.as_mut() {
        if c.t_ref_k.is_none() {
            c.t_ref_k = Some(tms_plant::simulation::controller_reference_k(
                &base.plant,
                &base.design.lin,
                &base.config.scenario,
            ));
        }
    }
}

/// [`identify_parameters`] on a simulated healthy recording (as [`calibrate_simulated`]).
/// The returned setup simulates the same plant as `setup` (its mismatch is rescaled).
pub fn identify_simulated(
    setup: &Setup,
    seconds: f64,
    seed: u64,
    keys: &[String],
) -> Result<(Setup, tms_observer::Identification), IdentifyFailure> {
    identify_parameters(setup, healthy_simulation(setup, seconds, seed), keys)
}

#[derive(Debug, thiserror::Error)]
pub enum IdentifyFailure {
    #[error(transparent)]
    Identify(#[from] tms_observer::IdentifyError),
    #[error("the identified parameters do not give a design: {0}")]
    Config(#[from] ConfigError),
}

#[cfg(test)]
mod tests {
    use super::*;
    use tms_plant::{PiController, PlantMismatch};

    /// A rig off the design, with its controller: what a recording of it is made of.
    fn rig() -> Config {
        let mut c = Config::default();
        c.plant.t_s = 1.0 / 100.0;
        c.scenario.rate_hz = Some(100.0);
        c.scenario.duration_s = 6.0;
        c.scenario.controller = Some(PiController::default());
        c.scenario.mismatch.scale = PlantMismatch::scales(&[("ua_w_per_k", 1.06), ("k_l", 0.95)]);
        c
    }

    fn fly(c: &Config) -> Vec<Measurement> {
        let s = c.setup().unwrap();
        Simulation::new(&s.plant, &s.design.lin, &c.scenario, None, 3).collect()
    }

    #[test]
    fn a_config_moved_to_a_fit_flies_the_same_rig_as_its_base() {
        let base = rig();
        let setup = base.setup().unwrap();
        // A fit that moved UA and k_l to the rig's values.
        let fitted: Vec<tms_observer::FittedParameter> = [("ua_w_per_k", 1.06), ("k_l", 0.95)]
            .iter()
            .map(|&(key, scale)| {
                let nominal = *base.plant.clone().physical_mut(key).unwrap();
                tms_observer::FittedParameter {
                    key,
                    nominal,
                    value: nominal * scale,
                    sigma: 0.0,
                }
            })
            .collect();
        let mut moved = base.clone();
        for p in &fitted {
            *moved.plant.physical_mut(p.key).unwrap() = p.value;
        }
        keep_the_rig(&mut moved, &setup, &fitted);
        // Without the setpoint kept, the moved design's equilibrium is another T_fc and the
        // controller holds the rig there: another flight.
        let mut mismatch_only = moved.clone();
        if let Some(c) = mismatch_only.scenario.controller.as_mut() {
            c.t_ref_k = None;
        }
        let (a, b, c) = (fly(&base), fly(&moved), fly(&mismatch_only));
        let last = |v: &[Measurement]| v.last().map(|m| m.u).unwrap();
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert!(
                (x.y - y.y).abs().max() < 1e-6,
                "at {} s: {} vs {}",
                x.t_s,
                x.y,
                y.y
            );
            assert!((x.u - y.u).abs().max() < 1e-9);
        }
        assert!(
            (last(&a) - last(&c)).abs().max() > 1e-3,
            "the setpoint matters to this rig's flight"
        );
    }
}
