//! `launcher diagnose`: the observer bank and the detector on a recorded feed.

use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::PathBuf;
use tms_detection::{
    AlarmEvent, AlarmRecord, Detector, DetectorStep, Diagnosis, ObserverSet, ThresholdSource,
};
use tms_observer::{MagnitudeEstimator, ObserverBank};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Recording: a canonical sensor CSV (t,T_fc,T_h_out,T_c_out,w_pump,I_pump,w_fan,u_pump,u_fan)
    /// or a capture file from `launcher record`. Its sample rate is read from its
    /// timestamps; the observers are designed at that rate.
    pub file: PathBuf,
    /// Thresholds from the first S seconds (the paper's protocol); detection starts then
    /// [s] [default: [pipeline] baseline_s = 4].
    #[arg(long = "baseline", value_name = "S")]
    pub baseline: Option<f64>,
    /// Thresholds from this calibration file (`launcher calibrate`) instead of a baseline;
    /// detection is armed once the first window is full [default: the config's
    /// [pipeline] calibration, if it names one].
    #[arg(long, conflicts_with = "baseline")]
    pub calibration: Option<PathBuf>,
    /// Print one JSON object per event: event (raise, clear, estimate), k, t, fault, faults,
    /// diagnosis, observers, raised, cleared, m, threshold, magnitude, magnitude_band,
    /// isolation, live.
    #[arg(long)]
    pub json: bool,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also write the run to this MCAP file (LZ4 chunks, indexed): /tms/samples, each
    /// observer's statistic, threshold and size estimate per sample on /tms/observer/1..4,
    /// and the events on /tms/alarms; log time = the sample's feed time [ns]. What is
    /// printed does not change.
    #[arg(long, value_name = "OUT")]
    pub mcap: Option<PathBuf>,
}

/// Gaps reported one by one before they are only counted.
const GAP_LINES: usize = 20;

/// What the recording's gaps were.
#[derive(Debug, Default)]
struct Gaps {
    bridged: usize,
    restarted: usize,
    /// Samples lost in gaps, and in restarting ones (on which nobody could vote).
    missing: u64,
    missing_restarted: u64,
}

impl Gaps {
    /// Reports one gap (the first [`GAP_LINES`] of them), bridged or not, and counts it.
    fn report(
        &mut self,
        name: &str,
        t: f64,
        missing: u64,
        bridged: bool,
        setup: &tms_config::Setup,
    ) {
        let n = self.bridged + self.restarted;
        if n < GAP_LINES {
            let what = if bridged {
                "bridged (the observers stepped through it)".to_string()
            } else {
                format!(
                    "longer than [detection] max_bridged_gap_s = {} s: the observers restart and the detector re-arms {:.4} s on (the observers settle, and a transient model's rates where the gap was too long to bridge them, then a window refills)",
                    setup.config.detection.max_bridged_gap_s,
                    setup.detection.restart_rearm_after(missing) as f64 * setup.t_s()
                )
            };
            eprintln!(
                "{name}: gap before t = {t:.4} s: {missing} sample(s) ({:.4} s) missing, {what}",
                missing as f64 * setup.t_s()
            );
        } else if n == GAP_LINES {
            eprintln!("{name}: more gaps: counted in the summary line");
        }
        self.missing += missing;
        if bridged {
            self.bridged += 1;
        } else {
            self.restarted += 1;
            self.missing_restarted += missing;
        }
    }
}

/// One sample decided: its index in the stream, the detector's step (the statistics the
/// events come from), each observer's latest size estimate and band, and its events.
struct Decided {
    seq: u64,
    step: DetectorStep,
    estimates: [Option<(f64, f64)>; 4],
    events: Vec<AlarmEvent>,
}

/// The bank, the fault-size estimators and the detector over one recording, sample by
/// sample, as the live workers and the aggregator run them; what was armed and lost.
struct Offline {
    setup: tms_config::Setup,
    bank: ObserverBank,
    sizers: Vec<MagnitudeEstimator>,
    det: Detector,
    seqs: sensor_csv::Sequencer,
    gaps: Gaps,
    /// Samples read, and those on which the detector could vote.
    n: usize,
    armed: usize,
    armed_last: bool,
    unarmed_since: f64,
}

impl Offline {
    fn new(setup: tms_config::Setup, source: ThresholdSource) -> Result<Self> {
        let det = Detector::new(&setup.detection, source).context("thresholds")?;
        let window = setup.detection.window_samples;
        let sizers = (0..4)
            .map(|j| MagnitudeEstimator::for_observer(&setup.plant, &setup.design, j, window))
            .collect();
        Ok(Self {
            bank: ObserverBank::new(&setup.plant, setup.design.clone()),
            seqs: sensor_csv::Sequencer::new(setup.t_s()),
            setup,
            sizers,
            det,
            gaps: Gaps::default(),
            n: 0,
            armed: 0,
            armed_last: false,
            unarmed_since: 0.0,
        })
    }

    /// One recorded sample: what was decided on it, or why its time is refused.
    fn sample(&mut self, name: &str, m: &tms_plant::Measurement) -> Result<Decided> {
        let (seq, missing) = self
            .seqs
            .place_strict(m.t_s)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("{name}: data row {}", m.k + 1))?;
        self.n += 1;
        if missing > 0 {
            // What the live workers do across the same gap.
            let max_gap = self.setup.detection.max_gap_samples;
            let bridged = self.bank.across_gap(missing, &m.y, max_gap);
            self.gaps.report(name, m.t_s, missing, bridged, &self.setup);
            if bridged {
                self.sizers.iter_mut().for_each(MagnitudeEstimator::skip);
            } else {
                self.sizers.iter_mut().for_each(MagnitudeEstimator::reset);
            }
        }
        let known = self.bank.nominal_prediction();
        let sizes: Vec<_> = self
            .sizers
            .iter_mut()
            .map(|e| e.push_seq_with(seq, &m.y, &m.u, known.as_ref()))
            .collect();
        let r = self.bank.step(&m.y, &m.u);
        let decision = self.det.decide(seq, &r.r, ObserverSet::ALL, || {
            (
                std::array::from_fn(|j| sizes[j].map_or(f64::NAN, |e| e.magnitude)),
                std::array::from_fn(|j| sizes[j].map_or(f64::NAN, |e| e.band)),
            )
        });
        let armed = decision.step.armed;
        self.armed += usize::from(armed);
        if self.armed_last && !armed {
            self.unarmed_since = m.t_s;
        }
        self.armed_last = armed;
        Ok(Decided {
            seq,
            step: decision.step,
            estimates: std::array::from_fn(|j| sizes[j].map(|e| (e.magnitude, e.band))),
            events: decision.events,
        })
    }

    /// The thresholds TH_j, once known.
    fn thresholds(&self) -> Option<[f64; 4]> {
        self.det
            .thresholds()
            .map(|t| std::array::from_fn(|j| t[j].threshold))
    }

    /// The summary line, or an error when nothing could be decided: never "healthy"
    /// when the detector could not vote.
    fn summary(&self, name: &str, from: &str, events: usize) -> Result<String> {
        let (n, t_s) = (self.n, self.setup.t_s());
        let Some(th) = self.det.thresholds() else {
            bail!(
                "{name}: only {n} samples ({:.1} s), the baseline needs more ({from}; --baseline)",
                n as f64 * t_s
            );
        };
        let th: Vec<String> = th.iter().map(|t| format!("{:.4e}", t.threshold)).collect();
        let g = &self.gaps;
        // Over the recording's span: the samples of a restarting gap could not be voted on.
        let total_s = (n as u64 + g.missing) as f64 * t_s;
        let unarmed_s = ((n - self.armed) as u64 + g.missing_restarted) as f64 * t_s;
        let gap_text = format!(
            "{} gap(s) ({} bridged, {} restarted)",
            g.bridged + g.restarted,
            g.bridged,
            g.restarted
        );
        if self.armed == 0 {
            bail!(
                "{name}: {n} samples, {gap_text}: not armed for {unarmed_s:.1} s of {total_s:.1} s, no sample could be decided (after the thresholds and after each restarting gap the observers settle for a {:.3} s window and the windows refill before anyone votes): nothing can be said of this recording",
                self.setup.detection.window_samples as f64 * t_s
            );
        }
        let state = state_text(self.det.diagnosis());
        let state = if self.armed_last {
            state
        } else {
            format!(
                "not armed since t = {:.3} s (last decided: {state})",
                self.unarmed_since
            )
        };
        Ok(format!(
            "{name}: {n} samples at {:.1} Hz, {gap_text}, thresholds {from} = [{}], {events} event(s), final state: {state}; not armed for {unarmed_s:.1} s of {total_s:.1} s",
            1.0 / t_s,
            th.join(", "),
        ))
    }
}

fn state_text(d: Diagnosis) -> String {
    match d {
        Diagnosis::Healthy => "healthy".to_string(),
        Diagnosis::Isolated(f) => format!("{} isolated", f.name()),
        Diagnosis::Multiple(s) => format!(
            "{} isolated",
            s.numbers()
                .filter_map(tms_plant::Fault::from_number)
                .map(|f| f.name())
                .collect::<Vec<_>>()
                .join(" + ")
        ),
    }
}

pub fn run(args: Args) -> Result<()> {
    let name = args.file.display().to_string();
    let setup = crate::common::recording_setup(args.config.as_deref(), &args.file)?;
    let reader = sensor_csv::open_recording(&args.file).map_err(anyhow::Error::msg)?;
    let baseline_s = args.baseline.unwrap_or(setup.config.pipeline.baseline_s);
    // A config that names its calibration (`launcher commission` writes one) needs no flag.
    // --baseline asks for the paper's protocol whatever the config names.
    let calibration = match args.baseline {
        Some(_) => None,
        None => args
            .calibration
            .clone()
            .or_else(|| setup.config.pipeline.calibration.clone()),
    };
    let (source, from) = match &calibration {
        Some(p) => (
            crate::calibrate::source(p, &setup)?,
            format!("from {}", p.display()),
        ),
        None => (
            ThresholdSource::Baseline {
                samples: setup.samples(baseline_s),
            },
            format!("from the first {baseline_s} s"),
        ),
    };
    let mut mcap = match &args.mcap {
        Some(p) => {
            let mut meta = crate::mcap_out::metadata("diagnose", &name);
            meta.insert("sample_time_s".into(), setup.t_s().to_string());
            meta.insert("thresholds".into(), from.clone());
            Some(crate::mcap_out::McapOut::create(p, meta)?)
        }
        None => None,
    };
    let mut offline = Offline::new(setup, source)?;
    let mut out = std::io::stdout().lock();
    let mut events = 0usize;
    for row in reader {
        // Events already printed stay printed: a bad row ends the run with an error.
        let m = row
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("rejected after {} good samples", offline.n))?;
        let d = offline.sample(&name, &m)?;
        if let Some(w) = mcap.as_mut() {
            w.sample(d.seq, &m)?;
            w.observers(m.t_s, &d.step, offline.thresholds().as_ref(), &d.estimates)?;
        }
        for e in d.events {
            events += 1;
            let rec = AlarmRecord::new(&e, m.t_s);
            if let Some(w) = mcap.as_mut() {
                w.alarm(&rec)?;
            }
            if args.json {
                writeln!(out, "{}", serde_json::to_string(&rec)?)?;
            } else {
                writeln!(out, "{}", rec.human())?;
            }
            out.flush()?;
        }
    }
    let summary = offline.summary(&name, &from, events);
    if let Ok(s) = &summary {
        eprintln!("{s}");
    }
    if let (Some(w), Some(p)) = (mcap, &args.mcap) {
        let written = w.finish()?;
        eprintln!(
            "{}: {} messages, {} bytes (MCAP, LZ4 chunks, indexed)",
            p.display(),
            written.messages,
            written.bytes
        );
    }
    summary.map(|_| ())
}
