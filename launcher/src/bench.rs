//! `launcher bench`: wall-clock figures of the offline core on this machine.
//! (Criterion has the careful version: `cargo bench -p tms-evaluation`.)

use anyhow::Result;
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;
use tms_evaluation::{run_campaign, Case};
use tms_observer::{Evaluation, ObserverBank};
use tms_plant::Simulation;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Repetitions of the campaign; the median is reported.
    #[arg(long, default_value_t = 7)]
    pub repeat: usize,
    /// Monte-Carlo runs per case R of the timed campaign.
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: Args) -> Result<()> {
    let setup = crate::common::load_setup(args.config.as_deref())?;
    let cases = Case::table4();
    let threads = rayon::current_num_threads();
    let samples = cases.len() * args.runs * setup.config.scenario.n_samples;
    // Warm-up (thread pool, page faults), then timed repetitions.
    black_box(run_campaign(&setup, &cases, args.runs.min(2), 1, false));
    let times: Vec<f64> = (0..args.repeat.max(1))
        .map(|_| {
            let t = Instant::now();
            black_box(run_campaign(&setup, &cases, args.runs, 1, false));
            t.elapsed().as_secs_f64()
        })
        .collect();
    let wall = median(times.clone());
    println!(
        "evaluate --runs {}: {} runs x {} samples x 4 observers on {threads} threads: median {:.3} s (min {:.3}, max {:.3}), {:.1} M samples/s, {:.0} ns per sample per thread",
        args.runs,
        cases.len() * args.runs,
        setup.config.scenario.n_samples,
        wall,
        times.iter().copied().fold(f64::INFINITY, f64::min),
        times.iter().copied().fold(0.0, f64::max),
        samples as f64 / wall / 1e6,
        wall * threads as f64 / samples as f64 * 1e9
    );
    let meas: Vec<_> = Simulation::new(
        &setup.plant,
        &setup.design.lin,
        &setup.config.scenario,
        None,
        1,
    )
    .collect();
    for (name, eval) in [
        ("parity", Evaluation::Parity),
        ("matrix", Evaluation::Matrix),
    ] {
        let mut bank = ObserverBank::with_evaluation(&setup.plant, setup.design.clone(), eval);
        let reps = 200;
        let t = Instant::now();
        for _ in 0..reps {
            for m in &meas {
                black_box(bank.step(black_box(&m.y), black_box(&m.u)));
            }
        }
        let ns = t.elapsed().as_secs_f64() / (reps * meas.len()) as f64 * 1e9;
        println!("bank step ({name} evaluation, 4 observers): {ns:.1} ns per sample");
    }
    let t = Instant::now();
    let reps = 50;
    for s in 0..reps {
        for m in Simulation::new(
            &setup.plant,
            &setup.design.lin,
            &setup.config.scenario,
            None,
            s,
        ) {
            black_box(m);
        }
    }
    let ns = t.elapsed().as_secs_f64() / (reps as usize * meas.len()) as f64 * 1e9;
    println!("plant simulation with sensor noise: {ns:.1} ns per sample");
    Ok(())
}
