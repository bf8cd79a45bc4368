//! `launcher simulate`: the reference scenario as a canonical sensor CSV.

use crate::common::{
    ensure_fault_magnitude, load_setup, parse_fault, parse_magnitude, parse_onset_s, FaultChoice,
};
use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;
use tms_plant::Simulation;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Fault to inject: 0 (none), 1..4 or pump-clog, pump-degradation, fan-degradation, coolant-leak.
    #[arg(long, value_parser = parse_fault, default_value = "0")]
    pub fault: FaultChoice,
    /// Fault magnitude in [0, 1) (default: the spec's Table 2 value of the fault).
    #[arg(long, value_parser = parse_magnitude)]
    pub magnitude: Option<f64>,
    /// Seed of the sensor noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Time at which the fault starts [s] (default: scenario.k_inj x t_s of the config, 4 s).
    #[arg(long, value_parser = parse_onset_s)]
    pub inject_at: Option<f64>,
    /// Number of samples N (default: scenario.n_samples of the config, 10000).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Shape of the fault: step, ramp:SECONDS (incipient, grows to full size) or
    /// intermittent:ON_S,OFF_S.
    #[arg(long, default_value = "step")]
    pub shape: String,
    /// One more fault, present at the same time: FAULT[:MAGNITUDE][@ONSET_S][/SHAPE],
    /// e.g. `coolant-leak:0.5@8` (repeatable).
    #[arg(long = "also-fault")]
    pub also_fault: Vec<String>,
    /// Output CSV file, or - for standard output.
    #[arg(long)]
    pub out: PathBuf,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let mut setup = load_setup(args.config.as_deref())?;
    let magnitude = ensure_fault_magnitude(args.fault.0, args.magnitude)?;
    let sc = &mut setup.config.scenario;
    if let Some(n) = args.steps {
        anyhow::ensure!(n > 0, "--steps must be >= 1");
        sc.n_samples = n;
    }
    let t_s = setup.plant.p.t_s;
    let k_inj = args
        .inject_at
        .map_or(sc.k_inj, |s| tms_replay::onset_sample(s, t_s));
    let faults = tms_plant::fault_list(
        args.fault.0.map(|f| (f, magnitude)),
        k_inj,
        &args.shape,
        &args.also_fault,
        t_s,
    )
    .map_err(anyhow::Error::msg)?;
    let sim = Simulation::with_faults(
        &setup.plant,
        &setup.design.lin,
        &setup.config.scenario,
        &faults,
        args.seed,
    );
    let to_stdout = args.out.as_os_str() == "-";
    let sink: Box<dyn Write> = if to_stdout {
        Box::new(std::io::stdout().lock())
    } else {
        Box::new(
            std::fs::File::create(&args.out)
                .with_context(|| format!("cannot create {}", args.out.display()))?,
        )
    };
    sensor_csv::write_csv(std::io::BufWriter::new(sink), sim)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if !to_stdout {
        eprintln!(
            "wrote {} samples to {} ({}, seed {})",
            setup.config.scenario.n_samples,
            args.out.display(),
            match args.fault.0 {
                Some(f) => format!("{} = {magnitude} from k = {k_inj}", f.symbol()),
                None => "no fault".into(),
            },
            args.seed
        );
    }
    Ok(())
}
