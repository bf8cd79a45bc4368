//! `launcher bench`: figures of the offline core and of the live pipeline on this
//! machine. (Criterion has the careful offline version: `cargo bench -p tms-evaluation`.)

use crate::pipeline::{self, Spec};
use anyhow::{Context, Result};
use serde_json::{json, Value};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;
use tms_bus_schema::Shutdown;
use tms_config::Setup;
use tms_detection::{Detector, MovingAverage, ThresholdSource};
use tms_evaluation::{run_campaign, Case};
use tms_observer::{Evaluation, ObserverBank};
use tms_plant::Simulation;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Samples pushed through the pipeline at --speed max for the throughput figure.
    #[arg(long, default_value_t = 1_000_000)]
    pub samples: usize,
    /// Samples at 500 Hz real time for the latency, CPU and memory figures (20,000 = 40 s).
    #[arg(long, default_value_t = 20_000)]
    pub latency_samples: usize,
    /// Repetitions of the throughput run and of the offline campaign; medians are reported.
    #[arg(long, default_value_t = 3)]
    pub repeat: usize,
    /// Lines of the canonical-CSV file fed through the ingest process (file: feed).
    #[arg(long, default_value_t = 1_000_000)]
    pub ingest_lines: usize,
    /// Only the offline figures (no pipeline).
    #[arg(long)]
    pub offline_only: bool,
    /// Time `launcher commission` instead: on 10 minutes of simulated healthy rig flights
    /// (five of `deploy/rig-flights.toml`) at 100, 200 and 1000 Hz, with what it fitted
    /// and chose.
    #[arg(long)]
    pub commission: bool,
    /// One JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// TOML configuration.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The pipeline's computation in one thread: plant, four single observers (as the
/// workers run them), moving averages, detector (as the aggregator runs it).
fn in_process_rate(setup: &Setup, samples: usize) -> f64 {
    let mut scenario = setup.config.scenario.clone();
    scenario.duration_s = samples as f64 * setup.t_s();
    let mut workers: Vec<ObserverBank> = (0..4)
        .map(|j| ObserverBank::single(&setup.plant, setup.design.clone(), j))
        .collect();
    let mut mas: Vec<MovingAverage> = (0..4)
        .map(|_| MovingAverage::new(setup.detection.window_samples))
        .collect();
    let Ok(mut det) = Detector::new(
        &setup.detection,
        ThresholdSource::Baseline { samples: 2000 },
    ) else {
        return f64::NAN;
    };
    let t = Instant::now();
    for m in Simulation::new(&setup.plant, &setup.design.lin, &scenario, None, 1) {
        let mut r = [0.0; 4];
        for j in 0..4 {
            r[j] = workers[j].step(&m.y, &m.u).r[j];
            black_box(mas[j].push(r[j].abs()));
        }
        black_box(det.step(&r));
    }
    samples as f64 / t.elapsed().as_secs_f64()
}

fn pipeline_spec(setup: &Setup, name: &str, steps: usize, speed: tms_replay::Speed) -> Spec {
    Spec {
        name: name.to_string(),
        config_toml: setup.config.to_toml(),
        input: None,
        scenario: tms_replay::ScenarioArgs {
            duration: Some(steps as f64 * setup.t_s()),
            ..Default::default()
        },
        speed,
        baseline_s: 4.0,
        t_s: setup.t_s(),
        // Its journal in the run dir, not in the user's state directory.
        alarm_log: Some(crate::rundir::dir(name).join(tms_alarms::journal::ACTIVE)),
        run: tms_aggregator::new_run_id(),
        feed: None,
        external: false,
        calibration: None,
        record: None,
        restart: tms_config::RestartPolicy::Never,
        restart_limit: 0,
        restart_window_s: 60.0,
        source_text: format!("bench: {steps} samples at {speed}"),
        bridge: false,
        view: None,
    }
}

fn offline(setup: &Setup, repeat: usize) -> Value {
    let cases = Case::table4();
    let threads = rayon::current_num_threads();
    black_box(run_campaign(setup, &cases, 2, 1, false));
    let times: Vec<f64> = (0..repeat.max(1))
        .map(|_| {
            let t = Instant::now();
            black_box(run_campaign(setup, &cases, 20, 1, false));
            t.elapsed().as_secs_f64()
        })
        .collect();
    let meas: Vec<_> = Simulation::new(
        &setup.plant,
        &setup.design.lin,
        &setup.config.scenario,
        None,
        1,
    )
    .collect();
    let mut step_ns = serde_json::Map::new();
    for (name, eval) in [
        ("parity", Evaluation::Parity),
        ("matrix", Evaluation::Matrix),
    ] {
        let mut bank = ObserverBank::with_evaluation(&setup.plant, setup.design.clone(), eval);
        let reps = 100;
        let t = Instant::now();
        for _ in 0..reps {
            for m in &meas {
                black_box(bank.step(black_box(&m.y), black_box(&m.u)));
            }
        }
        let ns = t.elapsed().as_secs_f64() / (reps * meas.len()) as f64 * 1e9;
        step_ns.insert(name.into(), json!(ns));
    }
    json!({
        "evaluate_runs20_s": median(times),
        "evaluate_threads": threads,
        "bank_step_ns": step_ns,
    })
}

/// `--commission`: the wall time of a commissioning on 10 minutes of rig flights per rate.
fn commission(args: &Args) -> Result<()> {
    println!("| rate | samples | wall time [s] | fitted | refused | chosen | held-out peaks |");
    println!("|---:|---:|---:|---|---|---|---|");
    for rate in [100.0, 200.0, 1000.0] {
        let mut cfg = tms_config::Config::read(args.config.as_deref())?;
        cfg.plant.t_s = 1.0 / rate;
        cfg.scenario = tms_evaluation::commission::rig_flights(5);
        cfg.scenario.rate_hz = Some(rate);
        let setup = cfg.setup()?;
        let rec: Vec<_> =
            tms_plant::Simulation::new(&setup.plant, &setup.design.lin, &cfg.scenario, None, 77)
                .collect();
        let mut times = Vec::new();
        let mut last = None;
        for _ in 0..args.repeat.max(1) {
            let t0 = std::time::Instant::now();
            let c = tms_evaluation::commission(
                &cfg,
                &rec,
                "bench",
                &tms_evaluation::CommissionOptions::default(),
                &|_| {},
            )?;
            times.push(t0.elapsed().as_secs_f64());
            last = Some(c);
        }
        let c = last.context("no run")?;
        let keys = |v: Vec<&str>| v.join(", ");
        println!(
            "| {rate} Hz | {} | {:.1} (median of {}) | {} | {} | {} | {} |",
            rec.len(),
            median(times),
            args.repeat.max(1),
            keys(
                c.identification
                    .fit
                    .parameters
                    .iter()
                    .map(|p| p.key)
                    .collect()
            ),
            keys(c.identification.refused.iter().map(|p| p.key).collect()),
            c.chosen().label,
            c.chosen().peak.map(|p| format!("{p:.2}")).join(", ")
        );
    }
    Ok(())
}

pub fn run(args: Args) -> Result<()> {
    if args.commission {
        return commission(&args);
    }
    let setup = crate::common::load_setup(args.config.as_deref())?;
    let mut report = json!({ "offline": offline(&setup, args.repeat) });
    if !args.offline_only {
        let shutdown = Shutdown::install()?;
        let name = format!("bench-{}", std::process::id());
        let obj = report.as_object_mut().context("report")?;
        throughput(&setup, &args, &name, &shutdown, obj)?;
        latency(&setup, &args, &name, &shutdown, obj)?;
        ingest(&setup, &args, &name, &shutdown, obj)?;
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    print_report(&report, &args);
    Ok(())
}

/// One bench pipeline to its end, with the aggregator's summary.
fn run_with_summary(
    spec: &Spec,
    shutdown: &Shutdown,
    what: &str,
) -> Result<(pipeline::Outcome, Value)> {
    let summary_path = crate::rundir::dir(&spec.name).join("summary.json");
    let mut out = pipeline::run(spec, shutdown, |_| {}, Some(&summary_path))
        .with_context(|| what.to_string())?;
    let summary = out
        .summary
        .take()
        .context("no summary from the aggregator")?;
    Ok((out, summary))
}

/// Lossless throughput at --speed max, median of --repeat runs, against the same bank and
/// detector in one process.
fn throughput(
    setup: &Setup,
    args: &Args,
    name: &str,
    shutdown: &Shutdown,
    obj: &mut serde_json::Map<String, Value>,
) -> Result<()> {
    let mut rates = Vec::new();
    let mut lost_total = 0u64;
    let mut wall = Vec::new();
    for _ in 0..args.repeat.max(1) {
        let spec = pipeline_spec(setup, name, args.samples, tms_replay::Speed::Max);
        let t = Instant::now();
        let (out, s) = run_with_summary(&spec, shutdown, "throughput run")?;
        wall.push(t.elapsed().as_secs_f64());
        let samples = s["samples"].as_f64().unwrap_or(0.0);
        rates.push(samples / s["wall_s"].as_f64().unwrap_or(f64::NAN));
        lost_total += s["lost"].as_u64().unwrap_or(0)
            + out.statuses.iter().map(|(_, st)| st.lost).sum::<u64>()
            + (args.samples as u64).saturating_sub(samples as u64);
    }
    let throughput = median(rates.clone());
    let in_process = in_process_rate(setup, args.samples.min(1_000_000));
    obj.insert("throughput_samples_per_s".into(), json!(throughput));
    obj.insert("throughput_runs_samples_per_s".into(), json!(rates));
    obj.insert("throughput_wall_s".into(), json!(wall));
    obj.insert("samples".into(), json!(args.samples));
    obj.insert("samples_lost".into(), json!(lost_total));
    obj.insert("in_process_samples_per_s".into(), json!(in_process));
    obj.insert(
        "pipeline_over_in_process".into(),
        json!(throughput / in_process),
    );
    Ok(())
}

/// Latency, CPU and memory at 500 Hz in real time.
fn latency(
    setup: &Setup,
    args: &Args,
    name: &str,
    shutdown: &Shutdown,
    obj: &mut serde_json::Map<String, Value>,
) -> Result<()> {
    let spec = pipeline_spec(
        setup,
        name,
        args.latency_samples,
        tms_replay::Speed::Realtime,
    );
    let (out, s) = run_with_summary(&spec, shutdown, "latency run")?;
    let procs: Vec<Value> = out
        .statuses
        .iter()
        .map(|(n, st)| {
            json!({
                "name": n,
                "cpu_pct": if st.uptime_ns > 0 { 100.0 * st.cpu_ns as f64 / st.uptime_ns as f64 } else { f64::NAN },
                "rss_mib": st.max_rss_kib as f64 / 1024.0,
                "samples_in": st.samples_in,
                "lost": st.lost,
            })
        })
        .collect();
    obj.insert("latency_samples".into(), json!(args.latency_samples));
    obj.insert("latency_us".into(), s["latency_us"].clone());
    obj.insert("latency_run_lost".into(), s["lost"].clone());
    obj.insert("processes".into(), json!(procs));
    Ok(())
}

/// Ingest of a canonical-CSV file, parsed and published, through the pipeline; and the
/// parser alone.
fn ingest(
    setup: &Setup,
    args: &Args,
    name: &str,
    shutdown: &Shutdown,
    obj: &mut serde_json::Map<String, Value>,
) -> Result<()> {
    let csv = crate::rundir::base().join(format!("bench-ingest-{}.csv", std::process::id()));
    let mut scenario = setup.config.scenario.clone();
    scenario.duration_s = args.ingest_lines as f64 * setup.t_s();
    sensor_csv::write_csv(
        std::io::BufWriter::new(std::fs::File::create(&csv)?),
        Simulation::new(&setup.plant, &setup.design.lin, &scenario, None, 1),
    )?;
    let parse_rate = {
        let text = std::fs::read_to_string(&csv)?;
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let p = sensor_csv::LineParser::new(&sensor_csv::FeedFormat::default(), &header)?;
        let t = Instant::now();
        let mut n = 0usize;
        for l in lines {
            n += usize::from(black_box(p.parse(l)).is_ok());
        }
        n as f64 / t.elapsed().as_secs_f64()
    };
    let mut spec = pipeline_spec(setup, name, args.ingest_lines, tms_replay::Speed::Max);
    spec.feed = Some(format!("file:{}", csv.display()));
    let run = run_with_summary(&spec, shutdown, "ingest run");
    let _ = std::fs::remove_file(&csv);
    let (out, s_ing) = run?;
    let src = out
        .statuses
        .iter()
        .find(|(n, _)| n == "source")
        .map(|(_, st)| *st)
        .unwrap_or_default();
    let ingest_rate = src.samples_out as f64 / (src.uptime_ns as f64 * 1e-9);
    obj.insert(
        "ingest".into(),
        json!({
            "lines": args.ingest_lines,
            "published": src.samples_out,
            "rejected": src.rejected.iter().sum::<u64>(),
            "lines_per_s_end_to_end": s_ing["samples"].as_f64().unwrap_or(0.0) / s_ing["wall_s"].as_f64().unwrap_or(f64::NAN),
            "lines_per_s_ingest_lifetime": ingest_rate,
            "parse_only_lines_per_s": parse_rate,
        }),
    );
    Ok(())
}

fn print_report(report: &Value, args: &Args) {
    let o = &report["offline"];
    println!(
        "offline: evaluate --runs 20 (100 runs x 10,000 samples x 4 observers, {} threads): median {:.3} s",
        o["evaluate_threads"], o["evaluate_runs20_s"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "offline: bank step, 4 observers: parity {:.1} ns, matrix form {:.1} ns per sample",
        o["bank_step_ns"]["parity"].as_f64().unwrap_or(f64::NAN),
        o["bank_step_ns"]["matrix"].as_f64().unwrap_or(f64::NAN)
    );
    if args.offline_only {
        return;
    }
    println!(
        "pipeline throughput at --speed max: {:.0} samples/s (median of {}), {} lost of {} x {}; in-process {:.0} samples/s; ratio {:.3}",
        report["throughput_samples_per_s"].as_f64().unwrap_or(0.0),
        args.repeat.max(1),
        report["samples_lost"],
        args.samples,
        args.repeat.max(1),
        report["in_process_samples_per_s"].as_f64().unwrap_or(0.0),
        report["pipeline_over_in_process"].as_f64().unwrap_or(0.0)
    );
    let l = &report["latency_us"];
    println!(
        "pipeline latency at 500 Hz over {} samples (sample publish -> aggregator decision): p50 {} us, p99 {} us, p99.9 {} us, max {} us",
        l["samples"], l["p50"], l["p99"], l["p999"], l["max"]
    );
    let i = &report["ingest"];
    println!(
        "ingest of a {}-line canonical CSV (file: feed, through the pipeline): {:.0} lines/s end to end, {} published, {} rejected; parsing alone {:.0} lines/s",
        i["lines"],
        i["lines_per_s_end_to_end"].as_f64().unwrap_or(0.0),
        i["published"],
        i["rejected"],
        i["parse_only_lines_per_s"].as_f64().unwrap_or(0.0)
    );
    for p in report["processes"].as_array().into_iter().flatten() {
        println!(
            "  {:<11} cpu {:>5.2} % of a core, peak RSS {:>5.1} MiB",
            p["name"].as_str().unwrap_or(""),
            p["cpu_pct"].as_f64().unwrap_or(f64::NAN),
            p["rss_mib"].as_f64().unwrap_or(f64::NAN)
        );
    }
}
