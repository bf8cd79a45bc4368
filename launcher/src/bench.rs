//! `launcher bench`: figures of the offline core and of the live pipeline on this
//! machine. (Criterion has the careful offline version: `cargo bench -p tms-evaluation`.)

use crate::pipeline::{self, Spec};
use anyhow::{Context, Result};
use serde_json::{json, Value};
use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};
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
    /// Latency runs: each a run of the bus's floor (a bare iceoryx2 path of the pipeline's
    /// shape, `launcher bench-floor`) then of the pipeline, --latency-samples each; the
    /// medians over the runs and the pipeline's ratio to the floor are reported.
    #[arg(long, default_value_t = 1)]
    pub latency_runs: usize,
    /// Lines of the canonical-CSV file fed through the ingest process (file: feed).
    #[arg(long, default_value_t = 1_000_000)]
    pub ingest_lines: usize,
    /// Only this: N pipelines side by side at 500 Hz in real time (--latency-samples
    /// each), with their lost samples, latency percentiles and CPU per pipeline.
    #[arg(long, value_name = "N")]
    pub pipelines: Option<usize>,
    /// Only this: a pipeline with no data (ingest waiting on a UDP port nobody sends to)
    /// for S seconds, and the CPU of all its processes, the launcher's supervision included.
    #[arg(long, value_name = "S")]
    pub idle: Option<f64>,
    /// The real-time runs (latency, --pipelines) publish in frames of this many seconds,
    /// as a DAQ that sends blocks (the replay's --frame-s; the floor's source alike): one
    /// wake-up per frame, and a sample waits up to a frame before its publish, which the
    /// latency (publish -> decision) does not include. 0: each sample at its own time.
    #[arg(long, default_value_t = tms_replay::Frame::EACH_SAMPLE, value_parser = tms_replay::parse_frame_s)]
    pub frame_s: tms_replay::Frame,
    /// The real-time runs' processes (the pipelines' source, workers and aggregator, the
    /// floor's six) under SCHED_FIFO at this priority, as `[pipeline] rt_priority`;
    /// default: the config's (0: the default scheduler).
    #[arg(long, value_parser = clap::value_parser!(u8).range(0..=99))]
    pub rt_priority: Option<u8>,
    /// The real-time runs' processes (as --rt-priority) on these CPUs only, as
    /// `[pipeline] cpus`, e.g. `--cpus 0`: one pipeline's wake-ups stay on one core.
    /// Default: the config's (none: anywhere).
    #[arg(long, value_delimiter = ',', value_parser = clap::value_parser!(u16).range(0..i64::from(tms_config::MAX_CPUS)))]
    pub cpus: Option<Vec<u16>>,
    /// Only the offline figures (no pipeline).
    #[arg(long)]
    pub offline_only: bool,
    /// Only the latency runs (--latency-runs pairs of the bus's floor and the pipeline).
    #[arg(long)]
    pub latency_only: bool,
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
        frame_s: tms_replay::Frame::EACH_SAMPLE,
        not_before_ns: None,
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
                // Its stages on stderr with the time each began: where the time goes.
                &|m| eprintln!("  {rate} Hz [{:6.1} s] {m}", t0.elapsed().as_secs_f64()),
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
    let mut setup = crate::common::load_setup(args.config.as_deref())?;
    if let Some(p) = args.rt_priority {
        setup.config.pipeline.rt_priority = p;
    }
    if let Some(c) = &args.cpus {
        setup.config.pipeline.cpus = c.clone();
    }
    if let Some(n) = args.pipelines {
        let shutdown = Shutdown::install()?;
        return print_or_json(&scale(&setup, &args, n, &shutdown)?, args.json);
    }
    if let Some(s) = args.idle {
        let shutdown = Shutdown::install()?;
        return print_or_json(&idle(&setup, s, &shutdown)?, args.json);
    }
    if args.latency_only {
        let shutdown = Shutdown::install()?;
        let name = format!("bench-{}", std::process::id());
        let mut report = json!({});
        let obj = report.as_object_mut().context("report")?;
        latency(&setup, &args, &name, &shutdown, obj)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print_latency(&report, &args);
        }
        return Ok(());
    }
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

/// A report of one measurement: JSON, or its `text` lines.
fn print_or_json(report: &Value, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        for l in report["text"].as_array().into_iter().flatten() {
            println!("{}", l.as_str().unwrap_or_default());
        }
    }
    Ok(())
}

/// How long `bench --pipelines N` holds the streams back for the start-ups: this plus
/// the next per pipeline [s]. A pipeline up after it says so in its source's log
/// (`up ... after the common start`).
const START_HOLD_S: f64 = 2.0;
const START_HOLD_PER_PIPELINE_S: f64 = 0.25;
const START_SPREAD_S: f64 = 2.0;

/// `n` pipelines side by side at 500 Hz in real time, each supervised by a thread of
/// this launcher.
fn scale(setup: &Setup, args: &Args, n: usize, shutdown: &Shutdown) -> Result<Value> {
    let pid = std::process::id();
    // The streams start once every pipeline is up (a host's rigs do not all start at
    // once): the start-ups, which compute each bank's design, are not measured. Their
    // phases are spread over a period (a frame, or a sample), as independent rigs'
    // clocks are: started in phase, every pipeline woke at the same instant, and the last
    // of 20 waited for the 19 others (p99 17 ms against 6 ms spread).
    let hold_s = START_HOLD_S + START_HOLD_PER_PIPELINE_S * n as f64;
    let not_before_ns = tms_bus_schema::clock::monotonic_ns() + (hold_s * 1e9) as u64;
    let period_ns = if args.frame_s.is_framed() {
        args.frame_s.0
    } else {
        setup.t_s()
    } * 1e9;
    let phase_ns = |i: usize| ((START_SPREAD_S * 1e9 + period_ns) * i as f64 / n as f64) as u64;
    let results: Vec<Result<(pipeline::Outcome, Value)>> = std::thread::scope(|sc| {
        let handles: Vec<_> = (0..n)
            .map(|i| {
                let mut spec = pipeline_spec(
                    setup,
                    &format!("bench-{pid}-p{i}"),
                    args.latency_samples,
                    tms_replay::Speed::Realtime,
                );
                spec.frame_s = args.frame_s;
                spec.not_before_ns = Some(not_before_ns + phase_ns(i));
                sc.spawn(move || run_with_summary(&spec, shutdown, "scale run"))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a supervisor thread panicked")))
            })
            .collect()
    });
    let mut per = Vec::new();
    for (i, r) in results.into_iter().enumerate() {
        let (out, s) = r.with_context(|| format!("pipeline {i} of {n}"))?;
        let procs = process_figures(&out);
        let decided = s["samples"].as_u64().unwrap_or(0);
        let lost = s["lost"].as_u64().unwrap_or(0)
            + out.statuses.iter().map(|(_, st)| st.lost).sum::<u64>()
            + (args.latency_samples as u64).saturating_sub(decided);
        per.push(json!({
            "lost": lost,
            "latency_us": s["latency_us"],
            "cpu_pct": procs.iter().filter_map(|p| p["cpu_pct"].as_f64()).sum::<f64>(),
        }));
    }
    let col = |f: &dyn Fn(&Value) -> f64| per.iter().map(f).collect::<Vec<f64>>();
    let p50 = col(&|p| p["latency_us"]["p50"].as_f64().unwrap_or(f64::NAN));
    let p99 = col(&|p| p["latency_us"]["p99"].as_f64().unwrap_or(f64::NAN));
    let cpu = col(&|p| p["cpu_pct"].as_f64().unwrap_or(f64::NAN));
    let lost: u64 = per.iter().map(|p| p["lost"].as_u64().unwrap_or(0)).sum();
    let worst_p99 = p99.iter().copied().fold(0.0, f64::max);
    let text = format!(
        "{n} pipelines at 500 Hz{} side by side, {} samples each: {lost} lost in all; latency p50 median {:.0} us (of the pipelines' p50s), p99 median {:.0} us, worst p99 {:.0} us; CPU per pipeline median {:.2} % of a core (its six processes), {:.1} % in all",
        framing(args.frame_s, u64::from(setup.config.pipeline.rt_priority), &setup.config.pipeline.cpus),
        args.latency_samples,
        median(p50),
        median(p99.clone()),
        worst_p99,
        median(cpu.clone()),
        cpu.iter().sum::<f64>()
    );
    Ok(json!({
        "pipelines": n,
        "frame_s": args.frame_s.0,
        "rt_priority": setup.config.pipeline.rt_priority,
        "cpus": setup.config.pipeline.cpus,
        "samples_each": args.latency_samples,
        "lost": lost,
        "worst_p99_us": worst_p99,
        "per_pipeline": per,
        "text": [text],
    }))
}

/// A pipeline with nothing to do for `seconds`: an ingest listening on a UDP port that
/// nobody sends to. The CPU of each process, and of this launcher (its supervision).
fn idle(setup: &Setup, seconds: f64, shutdown: &Shutdown) -> Result<Value> {
    let name = format!("bench-idle-{}", std::process::id());
    let port = std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let mut spec = pipeline_spec(setup, &name, 0, tms_replay::Speed::Realtime);
    spec.feed = Some(format!("udp://127.0.0.1:{port}"));
    let stop = Shutdown::new_flag();
    // The start (processes loading, the bus opening) is not what idling costs: the CPU is
    // read from /proc after a warm-up, and again just before the stop.
    let warmup_s = (seconds / 4.0).min(5.0);
    let me = std::process::id();
    let t0 = Instant::now();
    let (out, window) = std::thread::scope(|sc| {
        let h = sc.spawn(|| pipeline::run(&spec, &stop, |_| {}, None));
        // This thread is the launcher's too: it sleeps in long steps (Ctrl-C is seen
        // within one).
        let wait_until = |s: f64| {
            while t0.elapsed().as_secs_f64() < s && !shutdown.requested() {
                let left = s - t0.elapsed().as_secs_f64();
                std::thread::sleep(std::time::Duration::from_secs_f64(left.clamp(0.0, 1.0)));
            }
        };
        wait_until(warmup_s);
        let (a, ta) = (crate::cputree::tree(me), Instant::now());
        wait_until(seconds);
        let (b, tb) = (crate::cputree::tree(me), Instant::now());
        stop.request();
        let out = h
            .join()
            .unwrap_or_else(|_| Err(anyhow::anyhow!("the supervisor thread panicked")));
        (
            out,
            (crate::cputree::since(&a, &b), (tb - ta).as_secs_f64()),
        )
    });
    let out = out?;
    let (used, window_s) = window;
    let pct = |pid: u32| 100.0 * used.get(&pid).copied().unwrap_or(0) as f64 * 1e-9 / window_s;
    let launcher_pct = pct(me);
    let mut procs = Vec::new();
    for (n, st) in &out.statuses {
        procs.push(json!({ "name": n, "pid": st.pid, "cpu_pct": pct(st.pid) }));
    }
    let total = used.values().sum::<u64>() as f64 * 1e-9 / window_s * 100.0;
    let mut text = vec![format!(
        "idle pipeline (ingest on udp://127.0.0.1:{port}, no data), {window_s:.0} s after a {warmup_s:.0} s warm-up: {total:.2} % of a core for all its processes, the launcher's supervision {launcher_pct:.2} % of it"
    )];
    for p in &procs {
        text.push(format!(
            "  {:<11} cpu {:>5.3} % of a core",
            p["name"].as_str().unwrap_or(""),
            p["cpu_pct"].as_f64().unwrap_or(f64::NAN)
        ));
    }
    Ok(json!({
        "idle_s": window_s,
        "warmup_s": warmup_s,
        "cpu_pct_total": total,
        "launcher_cpu_pct": launcher_pct,
        "processes": procs,
        "text": text,
    }))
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
    // A run that went through leaves nothing: its figures are read. A failed one keeps
    // its run dir (the processes' logs) for the error's reader.
    let _ = std::fs::remove_dir_all(crate::rundir::dir(&spec.name));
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

/// CPU [% of a core] and peak RSS of each process of a finished run.
fn process_figures(out: &pipeline::Outcome) -> Vec<Value> {
    out.statuses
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
        .collect()
}

/// Latency, CPU and memory at 500 Hz in real time, beside the bus's floor measured in the
/// same run: --latency-runs pairs (floor, then pipeline), medians reported.
fn latency(
    setup: &Setup,
    args: &Args,
    name: &str,
    shutdown: &Shutdown,
    obj: &mut serde_json::Map<String, Value>,
) -> Result<()> {
    let rate_hz = 1.0 / setup.t_s();
    let mut runs = Vec::new();
    let mut procs = Vec::new();
    // CPU while the samples flow, read from /proc after the start (the processes' own
    // counters include their start, which over a short run outweighs the rest).
    let warmup = Duration::from_secs(3);
    let steady = |w: &Option<crate::cputree::Window>| w.as_ref().map(|w| w.total_pct());
    for _ in 0..args.latency_runs.max(1) {
        let sampler = crate::cputree::Sampler::start(warmup);
        let floor = crate::floor::measure(&crate::floor::FloorRun {
            samples: args.latency_samples as u64,
            rate_hz,
            frame: args.frame_s,
            rt_priority: setup.config.pipeline.rt_priority,
            cpus: setup.config.pipeline.cpus.clone(),
        })
        .context("the bus's floor")?;
        let floor_steady = sampler.finish();
        let mut spec = pipeline_spec(
            setup,
            name,
            args.latency_samples,
            tms_replay::Speed::Realtime,
        );
        spec.frame_s = args.frame_s;
        let sampler = crate::cputree::Sampler::start(warmup);
        let (out, s) = run_with_summary(&spec, shutdown, "latency run")?;
        let pipeline_steady = sampler.finish();
        procs = process_figures(&out);
        if let Some(w) = &pipeline_steady {
            for (p, (_, st)) in procs.iter_mut().zip(&out.statuses) {
                p["cpu_pct_steady"] = json!(w.pct(st.pid));
            }
        }
        let cpu_total: f64 = procs.iter().filter_map(|p| p["cpu_pct"].as_f64()).sum();
        let ratio = |q: &str| {
            s["latency_us"][q].as_f64().unwrap_or(f64::NAN)
                / floor["latency_us"][q].as_f64().unwrap_or(f64::NAN)
        };
        runs.push(json!({
            "pipeline_us": s["latency_us"],
            "floor_us": floor["latency_us"],
            "p50_over_floor": ratio("p50"),
            "p99_over_floor": ratio("p99"),
            "lost": s["lost"],
            "pipeline_cpu_pct": cpu_total,
            "floor_cpu_pct": floor["cpu_pct_total"],
            "pipeline_cpu_pct_steady": steady(&pipeline_steady),
            "floor_cpu_pct_steady": steady(&floor_steady),
        }));
    }
    let med = |f: &dyn Fn(&Value) -> f64| median(runs.iter().map(f).collect());
    obj.insert("latency_samples".into(), json!(args.latency_samples));
    obj.insert("frame_s".into(), json!(args.frame_s.0));
    obj.insert(
        "rt_priority".into(),
        json!(setup.config.pipeline.rt_priority),
    );
    obj.insert("cpus".into(), json!(setup.config.pipeline.cpus));
    obj.insert("latency_runs".into(), json!(runs));
    obj.insert(
        "latency_median".into(),
        json!({
            "p50_us": med(&|r| r["pipeline_us"]["p50"].as_f64().unwrap_or(f64::NAN)),
            "p99_us": med(&|r| r["pipeline_us"]["p99"].as_f64().unwrap_or(f64::NAN)),
            "p999_us": med(&|r| r["pipeline_us"]["p999"].as_f64().unwrap_or(f64::NAN)),
            "floor_p50_us": med(&|r| r["floor_us"]["p50"].as_f64().unwrap_or(f64::NAN)),
            "floor_p99_us": med(&|r| r["floor_us"]["p99"].as_f64().unwrap_or(f64::NAN)),
            "p50_over_floor": med(&|r| r["p50_over_floor"].as_f64().unwrap_or(f64::NAN)),
            "p99_over_floor": med(&|r| r["p99_over_floor"].as_f64().unwrap_or(f64::NAN)),
            "pipeline_cpu_pct": med(&|r| r["pipeline_cpu_pct"].as_f64().unwrap_or(f64::NAN)),
            "pipeline_cpu_pct_steady": med(&|r| r["pipeline_cpu_pct_steady"].as_f64().unwrap_or(f64::NAN)),
            "floor_cpu_pct_steady": med(&|r| r["floor_cpu_pct_steady"].as_f64().unwrap_or(f64::NAN)),
        }),
    );
    // The last run's: what `processes` always was.
    obj.insert(
        "latency_us".into(),
        runs[runs.len() - 1]["pipeline_us"].clone(),
    );
    obj.insert(
        "latency_run_lost".into(),
        runs[runs.len() - 1]["lost"].clone(),
    );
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
    print_latency(report, args);
    let i = &report["ingest"];
    println!(
        "ingest of a {}-line canonical CSV (file: feed, through the pipeline): {:.0} lines/s end to end, {} published, {} rejected; parsing alone {:.0} lines/s",
        i["lines"],
        i["lines_per_s_end_to_end"].as_f64().unwrap_or(0.0),
        i["published"],
        i["rejected"],
        i["parse_only_lines_per_s"].as_f64().unwrap_or(0.0)
    );
}

/// How the real-time runs publish, as text: "" sample by sample, else the frame and the
/// wait it adds before a sample's publish; then the scheduler and the CPUs, if set.
fn framing(frame: tms_replay::Frame, rt_priority: u64, cpus: &[u16]) -> String {
    let mut s = String::new();
    if frame.is_framed() {
        s += &format!(
            " in frames of {frame} s (a sample waits up to {} ms before its publish)",
            frame.0 * 1e3
        );
    }
    if rt_priority > 0 {
        s += &format!(" under SCHED_FIFO {rt_priority}");
    }
    match cpus {
        [] => s,
        [c] => s + &format!(" on CPU {c}"),
        _ => s + &format!(" on CPUs {cpus:?}"),
    }
}

/// A JSON array of CPU numbers, as `[pipeline] cpus`.
fn cpus_of(v: &Value) -> Vec<u16> {
    v.as_array()
        .into_iter()
        .flatten()
        .filter_map(|c| c.as_u64().and_then(|c| u16::try_from(c).ok()))
        .collect()
}

/// The latency runs and their medians, as text.
fn print_latency(report: &Value, args: &Args) {
    for (i, r) in report["latency_runs"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
    {
        let (l, f) = (&r["pipeline_us"], &r["floor_us"]);
        println!(
            "latency run {}: pipeline at 500 Hz{} over {} samples (sample publish -> aggregator decision): p50 {} us, p99 {} us, p99.9 {} us, max {} us; the bus's floor (same shape, no computation) p50 {} us, p99 {} us; ratio p50 {:.2}, p99 {:.2}; CPU pipeline {:.2} %, floor {:.2} % of a core ({:.2} % and {:.2} % while the samples flow)",
            i + 1,
            framing(args.frame_s, report["rt_priority"].as_u64().unwrap_or(0), &cpus_of(&report["cpus"])),
            l["samples"], l["p50"], l["p99"], l["p999"], l["max"], f["p50"], f["p99"],
            r["p50_over_floor"].as_f64().unwrap_or(f64::NAN),
            r["p99_over_floor"].as_f64().unwrap_or(f64::NAN),
            r["pipeline_cpu_pct"].as_f64().unwrap_or(f64::NAN),
            r["floor_cpu_pct"].as_f64().unwrap_or(f64::NAN),
            r["pipeline_cpu_pct_steady"].as_f64().unwrap_or(f64::NAN),
            r["floor_cpu_pct_steady"].as_f64().unwrap_or(f64::NAN),
        );
    }
    let m = &report["latency_median"];
    println!(
        "latency, median of {} run(s): p50 {} us, p99 {} us, p99.9 {} us; floor p50 {} us; p50 over floor {:.2}; pipeline CPU {:.2} % of a core ({:.2} % while the samples flow; the floor {:.2} %)",
        args.latency_runs.max(1), m["p50_us"], m["p99_us"], m["p999_us"], m["floor_p50_us"],
        m["p50_over_floor"].as_f64().unwrap_or(f64::NAN),
        m["pipeline_cpu_pct"].as_f64().unwrap_or(f64::NAN),
        m["pipeline_cpu_pct_steady"].as_f64().unwrap_or(f64::NAN),
        m["floor_cpu_pct_steady"].as_f64().unwrap_or(f64::NAN),
    );
    for p in report["processes"].as_array().into_iter().flatten() {
        println!(
            "  {:<11} cpu {:>5.2} % of a core ({:.2} % while the samples flow), peak RSS {:>5.1} MiB",
            p["name"].as_str().unwrap_or(""),
            p["cpu_pct"].as_f64().unwrap_or(f64::NAN),
            p["cpu_pct_steady"].as_f64().unwrap_or(f64::NAN),
            p["rss_mib"].as_f64().unwrap_or(f64::NAN)
        );
    }
}
