//! `launcher simulate`: the reference scenario as a canonical sensor CSV.

use crate::common::ensure_fault_magnitude;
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
    #[command(flatten)]
    pub plant: crate::common::PlantArgs,
    /// TOML configuration (its [scenario] section describes the simulated rig, e.g.
    /// deploy/rig.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let sa = &args.scenario;
    let magnitude = ensure_fault_magnitude(sa.fault(), sa.magnitude)?;
    let setup = crate::common::simulated_setup(args.config.as_deref(), |c| {
        args.plant.apply(c);
        if let Some(d) = sa.duration {
            c.scenario.duration_s = d;
        }
    })?;
    let t_s = setup.t_s();
    let k_inj = sa.k_inj(t_s, setup.config.scenario.k_inj(t_s));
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
            "wrote {} s at {:.1} Hz to {} ({}, seed {})",
            setup.config.scenario.duration_s,
            1.0 / t_s,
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
