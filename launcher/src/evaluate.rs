//! `launcher evaluate`: the Monte-Carlo Table 4 of MODEL.md 7, magnitude sweeps and the
//! plain-observer comparison.

use crate::common::{load_setup, parse_fault};

fn parse_sweep_fault(s: &str) -> Result<Fault, String> {
    parse_fault(s)?
        .0
        .ok_or_else(|| "a sweep needs a fault: 1..4 or a fault name".to_string())
}
use anyhow::Result;
use std::path::PathBuf;
use tms_evaluation::{
    markdown_table, run_campaign_observed, sweep_table, CampaignResult, Case, ThresholdPolicy,
};
use tms_observer::ObserverForm;
use tms_plant::Fault;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FormChoice {
    OutputInjection,
    Linear,
    /// Both forms side by side (with --json: an array of two objects).
    Both,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Monte-Carlo runs per case R; run r is seeded S + r in every case.
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// First seed S.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Observer form (default: the config's, output-injection).
    #[arg(long, value_enum)]
    pub observer: Option<FormChoice>,
    /// Sweep one fault (1..4 or a name) instead of Table 4.
    #[arg(long, value_parser = parse_sweep_fault)]
    pub fault: Option<Fault>,
    /// Magnitudes of the sweep, comma-separated (default: the fault's Table 2 value).
    #[arg(long, value_delimiter = ',', requires = "fault")]
    pub magnitudes: Vec<f64>,
    /// Add the plain (non-decoupled) observer as an unstructured baseline.
    #[arg(long)]
    pub plain: bool,
    /// Print JSON (an object with runs, seed, observer_form, cases) instead of markdown.
    #[arg(long)]
    pub json: bool,
    /// Thresholds from this calibration file for every run (instead of each run's own
    /// 4 s baseline); detection armed from the first full window, so an alarm before the
    /// fault counts as a false alarm.
    #[arg(long, conflicts_with = "calibrate_seconds")]
    pub calibration: Option<PathBuf>,
    /// Calibrate first on a simulated healthy recording of this many seconds (seed
    /// --calibration-seed, not one of the runs' seeds), then run with those thresholds.
    #[arg(long)]
    pub calibrate_seconds: Option<f64>,
    /// Seed of the simulated calibration recording.
    #[arg(long, default_value_t = 1_000_000)]
    pub calibration_seed: u64,
    /// With calibrated thresholds: one campaign per kappa, comma-separated (the statistics
    /// stay, the threshold factor changes).
    #[arg(long, value_delimiter = ',')]
    pub kappa: Vec<f64>,
    /// Threads for the runs (default: all cores); the result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// No progress bar (it is drawn on stderr only when stderr is a terminal).
    #[arg(long, short)]
    pub quiet: bool,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The robustness table instead: the flight profile with PI control, plant/model
    /// mismatch (UA +-10 %, HEX coolant mass +-20 %), the RK4 plant; false alarms in
    /// --healthy-runs fault-free runs, detection of each fault in --runs runs.
    #[arg(long)]
    pub robustness: bool,
    /// Fault-free runs per case for the false-alarm count (with --robustness).
    #[arg(long, default_value_t = 500)]
    pub healthy_runs: usize,
}

pub fn run(args: Args) -> Result<()> {
    anyhow::ensure!(args.runs >= 1, "--runs must be >= 1");
    let base = load_setup(args.config.as_deref())?;
    if args.robustness {
        anyhow::ensure!(args.healthy_runs >= 1, "--healthy-runs must be >= 1");
        return crate::robustness::run(&base, args.runs, args.healthy_runs, args.seed, args.json);
    }
    let cases: Vec<Case> = match args.fault {
        None => Case::table4(),
        Some(f) => {
            let mags = if args.magnitudes.is_empty() {
                vec![f.reference_magnitude()]
            } else {
                args.magnitudes.clone()
            };
            for m in &mags {
                anyhow::ensure!(
                    (0.0..1.0).contains(m) && *m > 0.0,
                    "--magnitudes: {m} must be in (0, 1)"
                );
            }
            mags.into_iter().map(|m| Case::fault(f, m)).collect()
        }
    };
    let forms: Vec<ObserverForm> = match args.observer {
        None => vec![base.config.observer.form],
        Some(FormChoice::OutputInjection) => vec![ObserverForm::OutputInjection],
        Some(FormChoice::Linear) => vec![ObserverForm::Linear],
        Some(FormChoice::Both) => vec![ObserverForm::OutputInjection, ObserverForm::Linear],
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()?;
    let calibrated = args.calibration.is_some() || args.calibrate_seconds.is_some();
    anyhow::ensure!(
        args.kappa.is_empty() || calibrated,
        "--kappa needs calibrated thresholds (--calibration or --calibrate-seconds)"
    );
    let campaigns = forms.len() * args.kappa.len().max(1);
    let pb = crate::progress::bar((campaigns * cases.len() * args.runs) as u64, args.quiet);
    let on_run = || pb.inc(1);
    let mut results: Vec<CampaignResult> = Vec::new();
    for form in forms {
        let mut cfg = base.config.clone();
        cfg.observer.form = form;
        let setup = cfg.setup()?;
        let cal = match (&args.calibration, args.calibrate_seconds) {
            (Some(p), _) => Some(crate::calibrate::load(p, &setup.config.detection)?),
            (None, Some(secs)) => {
                anyhow::ensure!(secs > 0.0, "--calibrate-seconds must be > 0");
                Some(tms_evaluation::calibrate_simulated(
                    &setup,
                    secs,
                    args.calibration_seed,
                )?)
            }
            (None, None) => None,
        };
        let campaign = |policy| {
            pb.set_message(form.name());
            pool.install(|| {
                run_campaign_observed(
                    &setup, &cases, args.runs, args.seed, args.plain, policy, &on_run,
                )
            })
        };
        let Some(cal) = cal else {
            results.push(campaign(ThresholdPolicy::RunBaseline));
            continue;
        };
        let kappas = if args.kappa.is_empty() {
            vec![cal.kappa]
        } else {
            args.kappa.clone()
        };
        for k in kappas {
            anyhow::ensure!(k.is_finite() && k > 0.0, "--kappa {k} must be > 0");
            let c = cal.with_kappa(k);
            if !args.json {
                pb.suspend(|| {
                    eprintln!(
                        "{} thresholds, kappa {k}: {} ({} samples, {} independent windows): [{}]",
                        form.name(),
                        c.source,
                        c.samples_used,
                        c.independent_windows,
                        c.thresholds().map(|t| format!("{t:.4e}")).join(", ")
                    );
                    for w in c.warnings() {
                        eprintln!("warning: {w}");
                    }
                });
            }
            let mut r = campaign(ThresholdPolicy::Fixed(c.thresholds()));
            r.thresholds = Some(format!("calibrated, kappa {k}"));
            results.push(r);
        }
    }
    pb.finish_and_clear();
    if args.json {
        let text = if results.len() == 1 {
            serde_json::to_string_pretty(&results[0])?
        } else {
            serde_json::to_string_pretty(&results)?
        };
        println!("{text}");
    } else if args.fault.is_some() {
        print!("{}", sweep_table(&results));
    } else {
        print!("{}", markdown_table(&results));
    }
    Ok(())
}
