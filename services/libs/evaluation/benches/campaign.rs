//! Speed of the offline evaluation: the Table 4 campaign (R = 20: 100 runs of 10,000
//! samples through four observers) and one bank step.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use tms_config::Config;
use tms_evaluation::{run_campaign, Case};
use tms_observer::{Evaluation, ObserverBank};
use tms_plant::Simulation;

fn benches(c: &mut Criterion) {
    let setup = Config::default().setup().expect("default config designs");
    let cases = Case::table4();
    let mut g = c.benchmark_group("campaign");
    g.sample_size(10);
    g.bench_function("table4_R20_output_injection", |b| {
        b.iter(|| black_box(run_campaign(&setup, &cases, 20, 1, false)))
    });
    g.finish();

    let samples: Vec<_> = Simulation::new(
        &setup.plant,
        &setup.design.lin,
        &setup.config.scenario,
        None,
        1,
    )
    .collect();
    let mut g = c.benchmark_group("bank_step");
    for (name, eval) in [
        ("parity", Evaluation::Parity),
        ("matrix", Evaluation::Matrix),
    ] {
        let mut bank = ObserverBank::with_evaluation(&setup.plant, setup.design.clone(), eval);
        let mut i = 0;
        g.bench_function(name, |b| {
            b.iter(|| {
                let m = &samples[i % samples.len()];
                i += 1;
                black_box(bank.step(black_box(&m.y), black_box(&m.u)))
            })
        });
    }
    g.finish();
}

criterion_group!(campaign, benches);
criterion_main!(campaign);
