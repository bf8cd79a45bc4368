//! `launcher`: the command line of the TMS fault detection and diagnosis service.

mod bench;
mod calibrate;
mod common;
mod design;
mod diagnose;
mod evaluate;
mod pipeline;
mod progress;
mod record;
mod report;
mod rundir;
mod simulate;
mod start;

use clap::{Parser, Subcommand};

/// Fault detection and diagnosis for the thermal management system of a PEMFC propulsion
/// unit: a bank of four unknown-input observers, each blind to the disturbances and to
/// three of the four actuator faults (pump clog, pump degradation, fan degradation,
/// coolant leak), so that only the matching observer fires.
#[derive(Parser, Debug)]
#[command(name = "launcher", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Start the live pipeline (replay source, four UIO workers, aggregator) under
    /// supervision and print its alarm and health events. With no arguments: the
    /// reference scenario in real time with a coolant leak of 0.5 at 4 s.
    Start(start::StartArgs),
    /// Print the alarm and health events of a running pipeline; with --remote, the
    /// alarms of the pipelines on other hosts (over Zenoh, through their bridges), each
    /// line tagged with its pipeline and sequence numbers, a missed stretch as a `gap`
    /// line and then the missed events.
    Tail(start::TailArgs),
    /// The processes of a running pipeline: health level, restarts, pid, state, counters,
    /// lag, CPU, memory, and whether its launcher is alive; with --remote, the health of
    /// every pipeline whose bridge answers over Zenoh.
    Status(start::StatusArgs),
    /// Stop a running pipeline.
    Stop(start::StopArgs),
    /// Record the live sample stream of a running pipeline to a capture file.
    Record(record::RecordArgs),
    /// Convert a capture file to canonical CSV.
    Export(record::ExportArgs),
    /// Run one pipeline process (the launcher starts these itself).
    #[command(hide = true, subcommand)]
    Service(Service),
    /// Equilibrium, linearisation and the observer bank with its checks.
    Design(design::Args),
    /// Simulate the reference scenario and write the sensor feed as canonical CSV.
    Simulate(simulate::Args),
    /// Run the observer bank and detection on a recorded CSV feed; print alarm events.
    Diagnose(diagnose::Args),
    /// Monte-Carlo evaluation: the paper's Table 4, magnitude sweeps, plain baseline.
    Evaluate(evaluate::Args),
    /// Thresholds from a healthy recording, with the statistics they rest on.
    Calibrate(calibrate::Args),
    /// Figures and report: the paper's Figs 3-7, Table 4 for both observer forms and the
    /// magnitude sweeps, as PNG, SVG, report.md and a self-contained report.html.
    Report(report::Args),
    /// Time the offline core on this machine (campaign wall time, ns per bank step).
    Bench(bench::Args),
    /// Print the effective configuration (defaults merged with --config) as TOML.
    Config(ConfigArgs),
    /// A minimal Zenoh router (routing only) that bridges and remote readers connect to,
    /// for a fleet without `zenohd`.
    Router(tms_bridge::router::Args),
}

#[derive(Subcommand, Debug)]
enum Service {
    Source(tms_replay::Args),
    Ingest(tms_ingest::Args),
    Worker(tms_uio_worker::Args),
    Aggregator(tms_aggregator::Args),
    Recorder(record::RecordArgs),
    Bridge(tms_bridge::Args),
}

#[derive(clap::Args, Debug)]
struct ConfigArgs {
    /// TOML configuration to merge over the defaults.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
}

fn main() -> std::process::ExitCode {
    // Files this process and its children create (shared memory, alarm log, captures,
    // run dir) are the user's alone: never group- or world-writable.
    nix::sys::stat::umask(nix::sys::stat::Mode::from_bits_truncate(0o077));
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Start(a) => start::start(a),
        Command::Tail(a) => start::tail(a),
        Command::Status(a) => start::status(a),
        Command::Stop(a) => start::stop(a),
        Command::Record(a) => record::record(a),
        Command::Export(a) => record::export(a),
        Command::Service(Service::Recorder(a)) => record::record(a),
        Command::Service(Service::Source(a)) => tms_replay::run(a),
        Command::Service(Service::Ingest(a)) => tms_ingest::run(a),
        Command::Service(Service::Worker(a)) => tms_uio_worker::run(a),
        Command::Service(Service::Aggregator(a)) => tms_aggregator::run(a),
        Command::Service(Service::Bridge(a)) => tms_bridge::run(a),
        Command::Router(a) => tms_bridge::router::run(a),
        Command::Design(a) => design::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Diagnose(a) => diagnose::run(a),
        Command::Evaluate(a) => evaluate::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Report(a) => report::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Config(a) => common::load_setup(a.config.as_deref()).map(|s| {
            print!("{}", s.config.to_toml());
        }),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // Broken pipe (e.g. `| head`) is not an error worth a message.
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return std::process::ExitCode::SUCCESS;
            }
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
