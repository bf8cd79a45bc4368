//! `launcher simulate`: the reference scenario as a canonical sensor CSV.

use crate::common::{ensure_fault_magnitude, load_setup};
use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;
use tms_plant::Simulation;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    pub scenario: tms_replay::ScenarioArgs,
    /// Output CSV file, or - for standard output.
    #[arg(long)]
    pub out: PathBuf,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let mut setup = load_setup(args.config.as_deref())?;
    let sa = &args.scenario;
    let magnitude = ensure_fault_magnitude(sa.fault(), sa.magnitude)?;
    let sc = &mut setup.config.scenario;
    if let Some(d) = sa.duration {
        sc.n_samples = tms_detection::samples_in(d, setup.plant.p.t_s);
    }
    let t_s = setup.plant.p.t_s;
    let k_inj = sa.k_inj(t_s, sc.k_inj);
    let faults = sa.faults(t_s, k_inj)?;
    let sim = Simulation::with_faults(
        &setup.plant,
        &setup.design.lin,
        &setup.config.scenario,
        &faults,
        sa.seed(),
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
            match sa.fault() {
                Some(f) => format!("{} = {magnitude} from k = {k_inj}", f.symbol()),
                None => "no fault".into(),
            },
            sa.seed()
        );
    }
    Ok(())
}
