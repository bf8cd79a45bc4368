//! `launcher report`: the paper's Figures 3 to 7, Table 4 for both observer forms and the
//! magnitude sweeps, drawn from this product's runs into one directory (PNG, SVG,
//! report.md and a self-contained report.html).

use crate::common::load_setup;
use crate::progress;
use anyhow::{Context, Result};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;
use tms_evaluation::{
    linearisation_trace, run_campaign_observed, trace_scenario, CampaignResult, Case, Excitation,
    ThresholdPolicy, TraceOptions,
};
use tms_figures::{figure_count, write_report, ReportInputs, Sweep};
use tms_observer::ObserverForm;
use tms_plant::Fault;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Monte-Carlo runs per case R, for Table 4 and for each point of the sweeps; run r
    /// is seeded S + r.
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// First seed S; the figures' single runs use seed S.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Directory to write the figures and the report into (created if missing).
    #[arg(long, default_value = "report")]
    pub out: PathBuf,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// Threads for the runs (default: all cores); the result does not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// TOML configuration (its observer form is the one the figures show; Table 4 and the
    /// sweeps show both forms).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Magnitudes of the sweeps: across each fault's detection limit up to its Table 2 value
/// (and beyond for the leak, the hard case).
pub fn sweep_magnitudes(fault: Fault) -> &'static [f64] {
    match fault {
        Fault::PumpClog => &[0.0005, 0.001, 0.002, 0.005, 0.02, 0.1, 0.4],
        Fault::PumpDegradation => &[0.0001, 0.0002, 0.0005, 0.001, 0.005, 0.05, 0.2],
        Fault::FanDegradation => &[0.002, 0.003, 0.005, 0.01, 0.02, 0.05, 0.2],
        Fault::CoolantLeak => &[0.1, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.7],
    }
}

pub fn run(args: Args) -> Result<()> {
    anyhow::ensure!(args.runs >= 1, "--runs must be >= 1");
    let started = Instant::now();
    let base = load_setup(args.config.as_deref())?;
    let forms = [ObserverForm::OutputInjection, ObserverForm::Linear];
    let setups = forms
        .iter()
        .map(|&form| {
            let mut cfg = base.config.clone();
            cfg.observer.form = form;
            cfg.setup()
                .with_context(|| format!("designing the {} observer bank", form.name()))
        })
        .collect::<Result<Vec<_>>>()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create the report directory {}", args.out.display()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()?;

    let table4_cases = Case::table4();
    let sweep_cases: Vec<(Fault, Vec<Case>)> = Fault::ALL
        .iter()
        .map(|&f| {
            (
                f,
                sweep_magnitudes(f)
                    .iter()
                    .map(|&m| Case::fault(f, m))
                    .collect(),
            )
        })
        .collect();
    let excitations = Excitation::reference_set();
    let campaign_runs = forms.len()
        * args.runs
        * (table4_cases.len() + sweep_cases.iter().map(|(_, c)| c.len()).sum::<usize>());
    let traces = excitations.len() + 1 + Fault::ALL.len();
    let figures = excitations.len() + 5;
    let pb = progress::bar((campaign_runs + traces + figures) as u64, args.quiet);

    // The figures' single runs, with the configured observer form.
    pb.set_message("traces");
    let (linearisation, fault_free, faults) =
        pool.install(|| figure_traces(&base, &excitations, args.seed, &|| pb.inc(1)));

    // Table 4 and the sweeps, both observer forms.
    let on_run = || pb.inc(1);
    let campaign = |s, cases: &[Case]| {
        pool.install(|| {
            run_campaign_observed(
                s,
                cases,
                args.runs,
                args.seed,
                false,
                ThresholdPolicy::RunBaseline,
                &on_run,
            )
        })
    };
    pb.set_message("Table 4");
    let table4: Vec<CampaignResult> = setups.iter().map(|s| campaign(s, &table4_cases)).collect();
    pb.set_message("sweeps");
    let sweeps: Vec<Sweep> = sweep_cases
        .iter()
        .map(|(f, cases)| Sweep {
            fault: *f,
            results: setups.iter().map(|s| campaign(s, cases)).collect(),
        })
        .collect();

    pb.set_message("figures");
    let command = format!(
        "launcher report --runs {} --seed {}{}",
        args.runs,
        args.seed,
        args.config
            .as_ref()
            .map_or(String::new(), |c| format!(" --config {}", c.display()))
    );
    let configuration = configuration_text(&base, args.seed);
    let t_step = base.config.scenario.heat_step_s;
    let inputs = ReportInputs {
        command: &command,
        configuration: &configuration,
        linearisation: &linearisation,
        heat_step_w: base.config.scenario.heat_step_w,
        fault_free: &fault_free,
        // Fig 4's zoom: half a second either side of the heat step.
        estimates_zoom_s: (t_step - 0.5, t_step + 0.5),
        faults: &faults,
        projection_faults: &[Fault::PumpClog, Fault::CoolantLeak],
        table4: &table4,
        sweeps: &sweeps,
    };
    debug_assert_eq!(figure_count(&inputs), figures);
    let paths = write_report(&args.out, &inputs, &|name| {
        pb.set_message(name.to_string());
        pb.inc(1);
    })
    .with_context(|| format!("writing the report into {}", args.out.display()))?;
    pb.finish_and_clear();

    for f in paths.all_files() {
        println!("{}", f.display());
    }
    eprintln!(
        "report: {} figures (PNG + SVG), {} and {}; {campaign_runs} campaign runs, {:.1} s",
        paths.figures.len(),
        paths.markdown.display(),
        paths.html.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The single runs the figures draw: the linearisation check for each excitation, the
/// fault-free run with its estimates, and each fault at its Table 2 magnitude.
fn figure_traces(
    setup: &tms_config::Setup,
    excitations: &[Excitation],
    seed: u64,
    done: &(dyn Fn() + Sync),
) -> (
    Vec<tms_evaluation::LinearisationTrace>,
    tms_evaluation::ScenarioTrace,
    Vec<tms_evaluation::ScenarioTrace>,
) {
    let scenario = |fault: Option<Fault>, opts: TraceOptions| {
        let t = trace_scenario(
            setup,
            fault.map(|f| (f, f.reference_magnitude())),
            seed,
            opts,
        );
        done();
        t
    };
    let (linearisation, (fault_free, faults)) = rayon::join(
        || {
            excitations
                .par_iter()
                .map(|&e| {
                    let t = linearisation_trace(setup, e);
                    done();
                    t
                })
                .collect::<Vec<_>>()
        },
        || {
            rayon::join(
                || {
                    let opts = TraceOptions {
                        estimates: true,
                        plain: false,
                    };
                    scenario(None, opts)
                },
                || {
                    let opts = TraceOptions {
                        estimates: false,
                        plain: true,
                    };
                    Fault::ALL
                        .par_iter()
                        .map(|&f| scenario(Some(f), opts))
                        .collect::<Vec<_>>()
                },
            )
        },
    );
    (linearisation, fault_free, faults)
}

/// The report's configuration line: what the figures were drawn with.
fn configuration_text(base: &tms_config::Setup, seed: u64) -> String {
    let d = &base.detection;
    format!(
        "Figures 3 to 7 use the {} observer form, seed {}; detection M = {}, L = {}, kappa = {}, thresholds from each run's own baseline k < k_inj = {}; N = {} samples at t_s = {} s, heat step {:?} W at k = {}.",
        base.design.form.name(),
        seed,
        d.window_samples,
        d.persistence_samples,
        d.kappa,
        base.config.scenario.k_inj(base.t_s()),
        base.config.scenario.n_samples(base.t_s()),
        base.plant.p.t_s,
        base.config.scenario.heat_step_w,
        base.config.scenario.heat_step_k(base.t_s()),
    )
}
