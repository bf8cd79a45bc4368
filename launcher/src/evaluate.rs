//! `launcher evaluate`: the Monte-Carlo Table 4 of MODEL.md 7, magnitude sweeps and the
//! plain-observer comparison.

use crate::common::parse_fault;

fn parse_sweep_fault(s: &str) -> Result<Fault, String> {
    parse_fault(s)?
        .0
        .ok_or_else(|| "a sweep needs a fault: 1..4 or a fault name".to_string())
}
use anyhow::Result;
use std::path::PathBuf;
use tms_config::Setup;
use tms_detection::{Calibration, Statistic};
use tms_evaluation::{
    markdown_table, mdf_table, robustness, run_campaign_observed, sweep_table, CampaignResult,
    Case, MdfDetector, MdfOptions, ThresholdPolicy,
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

/// A detector that `--mdf` measures.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MdfChoice {
    /// The paper's: moving mean of |r|, thresholds from each run's own 4 s baseline.
    Paper,
    /// The paper's statistic on thresholds calibrated on the long healthy recording.
    PaperCal,
    /// Moving mean of r (signed), calibrated.
    SignedCal,
    /// Two-sided CUSUMs on the standardised residual, calibrated, the config's poles.
    CusumCal,
    /// Signed mean with the whitening observer poles fitted on the calibration recording.
    SignedWhite,
    /// CUSUMs with the whitening observer poles fitted on the calibration recording.
    CusumWhite,
    /// The detector of the configuration as it is (statistic, poles); calibrated unless
    /// it is the paper's statistic.
    Config,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Monte-Carlo runs per case R (default 20; with --mdf, runs per grid point, default
    /// 40); run r is seeded S + r in every case.
    #[arg(long)]
    pub runs: Option<usize>,
    /// The minimal detectable fault of each fault for several detectors: the smallest
    /// magnitude on a log grid detected by the matching observer in >= 95 % of R runs
    /// with no cross-detection, and the false alarms in --healthy-runs fault-free runs.
    /// Thresholds are calibrated on a simulated healthy recording of --calibrate-seconds
    /// (default 1200) seeded --calibration-seed.
    /// With --robustness: the MDF search in every robustness case, one table.
    #[arg(long, conflicts_with_all = ["fault", "calibration", "kappa", "plain"])]
    pub mdf: bool,
    /// With --mdf or --robustness: fault-free runs N for the false-alarm count.
    #[arg(long, default_value_t = 500)]
    pub healthy_runs: usize,
    /// With --mdf: the detectors, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        requires = "mdf",
        default_value = "paper,paper-cal,signed-cal,cusum-cal,signed-white,cusum-white"
    )]
    pub detectors: Vec<MdfChoice>,
    /// With --mdf: grid points per decade.
    #[arg(long, default_value_t = 40, requires = "mdf")]
    pub points_per_decade: usize,
    /// With --mdf: the bottom of the magnitude grid.
    #[arg(long, default_value_t = 1e-6, requires = "mdf")]
    pub min_magnitude: f64,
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
    #[command(flatten)]
    pub plant: crate::common::PlantArgs,
    /// The robustness table instead: the flight profile with PI control, plant/model
    /// mismatch (UA +-10 %, HEX coolant mass +-20 %), the RK4 plant; false alarms in
    /// --healthy-runs fault-free runs, detection of each fault in --runs runs.
    #[arg(long)]
    pub robustness: bool,
    /// With --mdf: first fit these plant parameters (comma-separated, of ua_w_per_k,
    /// m_h_hex_kg; the latter is refused on such a recording) on the first 120 s of the
    /// healthy calibration recording, and design every detector on the fitted model (the
    /// simulated plant stays the config's, with its [scenario.mismatch]).
    #[arg(long, value_delimiter = ',', requires = "mdf")]
    pub identify: Vec<String>,
}

pub fn run(mut args: Args) -> Result<()> {
    if args.mdf {
        return run_mdf(&args);
    }
    let runs = args.runs.unwrap_or(20);
    args.runs = Some(runs);
    anyhow::ensure!(runs >= 1, "--runs must be >= 1");
    let base = crate::common::simulated_setup(args.config.as_deref(), |c| args.plant.apply(c))?;
    if args.robustness {
        return run_robustness(&args, &base, runs);
    }
    let cases = cases(&args)?;
    let forms = forms(&args, &base);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()?;
    let calibrated = args.calibration.is_some() || args.calibrate_seconds.is_some();
    anyhow::ensure!(
        args.kappa.is_empty() || calibrated,
        "--kappa needs calibrated thresholds (--calibration or --calibrate-seconds)"
    );
    let campaigns = forms.len() * args.kappa.len().max(1);
    let pb = crate::progress::bar((campaigns * cases.len() * runs) as u64, args.quiet);
    let on_run = || pb.inc(1);
    let mut results: Vec<CampaignResult> = Vec::new();
    for form in forms {
        let mut cfg = base.config.clone();
        cfg.observer.form = form;
        let setup = cfg.setup()?;
        let cal = match (&args.calibration, args.calibrate_seconds) {
            (Some(p), _) => Some(setup.calibration(p)?.calibration),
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
                run_campaign_observed(&setup, &cases, runs, args.seed, args.plain, policy, &on_run)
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
                    for w in c.warnings_for(&setup.detection) {
                        eprintln!("warning: {w}");
                    }
                });
            }
            let mut r = campaign(ThresholdPolicy::calibrated(&setup, &c)?);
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

/// `--robustness`: the robustness cases, as JSON or a table.
fn run_robustness(args: &Args, base: &Setup, runs: usize) -> Result<()> {
    anyhow::ensure!(args.healthy_runs >= 1, "--healthy-runs must be >= 1");
    let rows = robustness::evaluate(base, runs, args.healthy_runs, args.seed);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print!("{}", robustness::markdown(&rows));
    }
    Ok(())
}

/// The cases to run: Table 4, or one fault's sweep over --magnitudes.
fn cases(args: &Args) -> Result<Vec<Case>> {
    Ok(match args.fault {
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
    })
}

/// The observer forms to run: --observer, else the config's.
fn forms(args: &Args, base: &Setup) -> Vec<ObserverForm> {
    match args.observer {
        None => vec![base.config.observer.form],
        Some(FormChoice::OutputInjection) => vec![ObserverForm::OutputInjection],
        Some(FormChoice::Linear) => vec![ObserverForm::Linear],
        Some(FormChoice::Both) => vec![ObserverForm::OutputInjection, ObserverForm::Linear],
    }
}

/// `--mdf`: the minimal detectable fault of every fault for each chosen detector.
fn run_mdf(args: &Args) -> Result<()> {
    let started = std::time::Instant::now();
    let base = crate::common::simulated_setup(args.config.as_deref(), |c| args.plant.apply(c))?;
    let o = MdfOptions {
        runs: args.runs.unwrap_or(40),
        healthy_runs: args.healthy_runs,
        seed: args.seed,
        points_per_decade: args.points_per_decade,
        min_magnitude: args.min_magnitude,
        ..MdfOptions::default()
    };
    anyhow::ensure!(o.runs >= 1, "--runs must be >= 1");
    anyhow::ensure!(o.points_per_decade >= 1, "--points-per-decade must be >= 1");
    anyhow::ensure!(
        o.min_magnitude > 0.0 && o.min_magnitude < o.max_magnitude,
        "--min-magnitude must be in (0, {})",
        o.max_magnitude
    );
    let secs = args.calibrate_seconds.unwrap_or(1200.0);
    anyhow::ensure!(secs > 0.0, "--calibrate-seconds must be > 0");
    let cal_seed = args.calibration_seed;
    let last_seed = o.seed + o.healthy_runs.max(o.runs) as u64;
    anyhow::ensure!(
        cal_seed >= last_seed || cal_seed < o.seed,
        "--calibration-seed {cal_seed} is one of the test runs' seeds {}..{last_seed}: the calibration must be disjoint from them",
        o.seed
    );
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()?;
    if args.robustness {
        return run_robustness_mdf(args, &o, &pool, &base, secs, cal_seed, started);
    }
    let result = mdf_result(args, &o, &pool, base.clone(), secs, cal_seed)?;
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        print!("{}", mdf_table(&result));
        println!(
            "- calibration: simulated healthy recording of {secs} s, seed {cal_seed}; CUSUM drifts [{}], ARL0 {:e} samples per observer",
            base.config
                .detection
                .cusum_drifts
                .iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            base.detection.cusum_arl0_samples
        );
    }
    eprintln!("mdf: {wall:.1} s wall");
    Ok(())
}

/// The MDF search of `args.detectors` for one setup: identification first (if asked),
/// then the calibrations on the healthy recording of `secs` seeded `cal_seed`.
fn mdf_result(
    args: &Args,
    o: &MdfOptions,
    pool: &rayon::ThreadPool,
    mut base: Setup,
    secs: f64,
    cal_seed: u64,
) -> Result<tms_evaluation::MdfResult> {
    if !args.identify.is_empty() {
        let id_secs = secs.min(120.0);
        let (fitted, id) =
            tms_evaluation::identify_simulated(&base, id_secs, cal_seed, &args.identify)?;
        for p in &id.parameters {
            eprintln!(
                "identified on the healthy recording ({id_secs} s, seed {cal_seed}): {} = {:.6e} +- {:.1e} (design value {:.6e}, x{:.4})",
                p.key,
                p.value,
                p.sigma,
                p.nominal,
                p.value / p.nominal
            );
        }
        base = fitted;
    }
    // The calibrations: the config's poles, and the whitening poles fitted on the same
    // healthy recording (never on the test runs).
    let calibrate = |setup: &Setup| -> Result<Calibration> {
        let c = pool.install(|| tms_evaluation::calibrate_simulated(setup, secs, cal_seed))?;
        Ok(c)
    };
    let needs_white = args
        .detectors
        .iter()
        .any(|d| matches!(d, MdfChoice::SignedWhite | MdfChoice::CusumWhite));
    let white = if needs_white {
        let lambda = tms_evaluation::whiten_simulated(&base, secs, cal_seed)?;
        let mut cfg = base.config.clone();
        cfg.observer.lambda = Some(lambda);
        let setup = cfg.setup()?;
        let cal = calibrate(&setup)?;
        eprintln!(
            "whitening poles fitted on the healthy recording ({secs} s, seed {cal_seed}): lambda = [{}]",
            lambda.map(|l| format!("{l:.6}")).join(", ")
        );
        Some((setup, cal))
    } else {
        None
    };
    let mut plain_cal: Option<Calibration> = None;
    let mut detectors = Vec::new();
    for choice in &args.detectors {
        let (label, statistic, whiten) = match choice {
            MdfChoice::Paper => ("paper", Statistic::Paper, false),
            MdfChoice::PaperCal => ("paper-cal", Statistic::Paper, false),
            MdfChoice::SignedCal => ("signed-cal", Statistic::SignedMean, false),
            MdfChoice::CusumCal => ("cusum-cal", Statistic::Cusum, false),
            MdfChoice::SignedWhite => ("signed-white", Statistic::SignedMean, true),
            MdfChoice::CusumWhite => ("cusum-white", Statistic::Cusum, true),
            MdfChoice::Config => ("config", base.detection.statistic, false),
        };
        let (mut setup, cal) = match (&white, whiten) {
            (Some((s, c)), true) => (s.clone(), c.clone()),
            _ => {
                if plain_cal.is_none() {
                    plain_cal = Some(calibrate(&base)?);
                }
                (
                    base.clone(),
                    plain_cal.clone().unwrap_or_else(|| unreachable!()),
                )
            }
        };
        setup.detection.statistic = statistic;
        setup.config.detection.statistic = statistic;
        let policy = if *choice == MdfChoice::Paper
            || (*choice == MdfChoice::Config && statistic == Statistic::Paper)
        {
            ThresholdPolicy::RunBaseline
        } else {
            for w in cal.warnings_for(&setup.detection) {
                eprintln!("warning: {label}: {w}");
            }
            ThresholdPolicy::calibrated(&setup, &cal)?
        };
        detectors.push(MdfDetector {
            label: label.into(),
            setup,
            policy,
        });
    }
    Ok(pool.install(|| tms_evaluation::mdf::search(&detectors, o)))
}

/// `--robustness --mdf`: the MDF search in every robustness case, one table.
fn run_robustness_mdf(
    args: &Args,
    o: &MdfOptions,
    pool: &rayon::ThreadPool,
    base: &Setup,
    secs: f64,
    cal_seed: u64,
    started: std::time::Instant,
) -> Result<()> {
    let mut rows = Vec::new();
    for (name, scenario) in robustness::cases(&base.config.scenario) {
        eprintln!("case: {name}");
        let mut cfg = base.config.clone();
        cfg.scenario = scenario;
        let r = mdf_result(args, o, pool, cfg.setup()?, secs, cal_seed)?;
        rows.push((name, r));
    }
    if args.json {
        let v: Vec<_> = rows
            .iter()
            .map(|(n, r)| serde_json::json!({ "case": n, "mdf": r }))
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        let id = if args.identify.is_empty() {
            String::new()
        } else {
            format!(
                "; {} identified on the first 120 s of it",
                args.identify.join(", ")
            )
        };
        let calibration =
            format!("simulated healthy recording of {secs} s of each case, seed {cal_seed}{id}");
        print!("{}", robustness::mdf_markdown(&rows, o, &calibration));
    }
    eprintln!(
        "robustness mdf: {:.1} s wall",
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
