//! `launcher diagnose`: the observer bank and the detector on a recorded feed.

use crate::common::load_setup;
use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::PathBuf;
use tms_detection::{AlarmRecord, Detector, ThresholdSource};
use tms_observer::{MagnitudeEstimator, ObserverBank};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Recording: a canonical sensor CSV (t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan)
    /// or a capture file from `launcher record`.
    pub file: PathBuf,
    /// Thresholds from the first K samples (the paper's protocol); detection starts at K.
    #[arg(long, default_value_t = 2000)]
    pub baseline_samples: usize,
    /// Thresholds from this calibration file (`launcher calibrate`) instead of a baseline;
    /// detection is armed once the first window is full.
    #[arg(long, conflicts_with = "baseline_samples")]
    pub calibration: Option<PathBuf>,
    /// Print one JSON object per event: event (raise, clear, estimate), k, t, fault, faults,
    /// diagnosis, observers, raised, cleared, m, threshold, magnitude, magnitude_band,
    /// isolation, live.
    #[arg(long)]
    pub json: bool,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let setup = load_setup(args.config.as_deref())?;
    let name = args.file.display().to_string();
    let reader = sensor_csv::open_recording(&args.file).map_err(anyhow::Error::msg)?;
    let mut bank = ObserverBank::new(&setup.plant, setup.design.clone());
    let source = match &args.calibration {
        Some(p) => crate::calibrate::source(p, &setup)?,
        None => ThresholdSource::Baseline {
            samples: args.baseline_samples,
        },
    };
    let mut det = Detector::new(&setup.config.detection, source).context("thresholds")?;
    // The fault-size estimators of the four observers, as the live workers run them.
    let window = setup.config.detection.window_samples;
    let mut sizers: Vec<MagnitudeEstimator> = (0..4)
        .map(|j| MagnitudeEstimator::for_observer(&setup.plant, &setup.design, j, window))
        .collect();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut n = 0usize;
    let mut events = 0usize;
    let mut seqs = sensor_csv::Sequencer::new(setup.plant.p.t_s);
    let mut gaps = 0usize;
    // Samples on which the detector could vote (thresholds known, windows full).
    let mut armed = 0usize;
    for row in reader {
        // Events already printed stay printed: a bad row ends the run with an error.
        let m = row
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("rejected after {n} good samples"))?;
        let (seq, missing) = seqs
            .place_strict(m.t_s)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("{name}: data row {}", m.k + 1))?;
        n += 1;
        if missing > 0 {
            // Across a gap the observers restart and the detector re-arms after a window
            // (the live pipeline does the same).
            gaps += 1;
            bank.reset();
            sizers.iter_mut().for_each(MagnitudeEstimator::reset);
        }
        let r = bank.step(&m.y, &m.u);
        let sizes: Vec<_> = sizers
            .iter_mut()
            .map(|e| e.push_seq(seq, &m.y, &m.u))
            .collect();
        let decision = det.decide(seq, &r.r, tms_detection::ObserverSet::ALL, || {
            (
                std::array::from_fn(|j| sizes[j].map_or(f64::NAN, |e| e.magnitude)),
                std::array::from_fn(|j| sizes[j].map_or(f64::NAN, |e| e.band)),
            )
        });
        armed += usize::from(decision.step.armed);
        for e in &decision.events {
            events += 1;
            let rec = AlarmRecord::new(e, m.t_s);
            if args.json {
                writeln!(out, "{}", serde_json::to_string(&rec)?)?;
            } else {
                writeln!(out, "{}", rec.human())?;
            }
            out.flush()?;
        }
    }
    let Some(th) = det.thresholds() else {
        bail!(
            "{name}: only {n} samples, the baseline needs {} (--baseline-samples)",
            args.baseline_samples
        );
    };
    let th: Vec<String> = th.iter().map(|t| format!("{:.4e}", t.threshold)).collect();
    // Never "healthy" when nothing could be decided: say what could not be done.
    let t_s = setup.plant.p.t_s;
    let (total_s, unarmed_s) = (n as f64 * t_s, (n - armed) as f64 * t_s);
    if armed == 0 {
        bail!(
            "{name}: {n} samples, {gaps} gap(s): not armed for {total_s:.1} s of {total_s:.1} s, no sample could be decided (after the thresholds and after each gap the {window}-sample windows must refill before anyone votes): nothing can be said of this recording"
        );
    }
    let from = match &args.calibration {
        Some(p) => format!("from {}", p.display()),
        None => format!("from samples 0..{}", args.baseline_samples),
    };
    eprintln!(
        "{name}: {n} samples, {gaps} gap(s), thresholds {from} = [{}], {events} event(s), final state: {}; not armed for {unarmed_s:.1} s of {total_s:.1} s",
        th.join(", "),
        match det.diagnosis() {
            tms_detection::Diagnosis::Healthy => "healthy".to_string(),
            tms_detection::Diagnosis::Isolated(f) => format!("{} isolated", f.name()),
            tms_detection::Diagnosis::Multiple(s) => format!(
                "{} isolated",
                s.numbers()
                    .filter_map(tms_plant::Fault::from_number)
                    .map(|f| f.name())
                    .collect::<Vec<_>>()
                    .join(" + ")
            ),
        }
    );
    Ok(())
}
