//! `launcher`: the command line of the TMS fault detection and diagnosis service.

mod alarms;
mod bench;
mod calibrate;
mod commission;
mod commission_report;
mod common;
mod cputree;
mod design;
mod diagnose;
mod evaluate;
mod fleet_certs;
mod fleet_operator;
mod floor;
mod mcap_out;
mod operator;
mod pipeline;
mod progress;
mod record;
mod report;
mod rundir;
mod service;
mod simulate;
mod start;
mod status;
mod stop;
mod tail;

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
    Tail(tail::TailArgs),
    /// The processes of a running pipeline: health level, restarts, pid, state, counters,
    /// lag, CPU, memory, and whether its launcher is alive; with --remote, the health of
    /// every pipeline whose bridge answers over Zenoh.
    Status(status::StatusArgs),
    /// Stop a running pipeline.
    Stop(stop::StopArgs),
    /// The event journal of a pipeline, across its runs and rotated files: alarms,
    /// estimates, health changes, operator actions, shelve ends, chattering and floods,
    /// each with its UTC time, run and event_seq; a table, or --json lines.
    Alarms(alarms::AlarmsArgs),
    /// Acknowledge a fault's alarm (unacknowledged -> acknowledged, or
    /// returned-to-normal -> normal); who and when go in the journal. With --remote, on a
    /// rig over the fleet: its bridge records it with this desk's certificate identity in
    /// the pipeline's operator-actions.jsonl and answers.
    Ack(operator::OperatorArgs),
    /// Shelve a fault's alarm: journaled but not announced, for --for DURATION (at most
    /// [alarms] max_shelve_s) or --one-shot until it clears; announced again if still
    /// active when the shelve ends.
    Shelve(operator::ShelveArgs),
    /// End a shelve now.
    Unshelve(operator::OperatorArgs),
    /// Take a fault's alarm out of service (maintenance): journaled, never announced,
    /// until `in-service`.
    OutOfService(operator::OperatorArgs),
    /// Put a fault's alarm back in service (announced at once if its fault is present).
    InService(operator::OperatorArgs),
    /// Record the live sample stream of a running pipeline to a capture file (--mcap: the
    /// samples with the alarm and health events, to MCAP).
    Record(record::RecordArgs),
    /// Convert a capture file (or canonical CSV) to canonical CSV, or its samples to MCAP.
    Export(record::ExportArgs),
    /// Run one pipeline process: the stable interface that `launcher start` and the
    /// systemd units (deploy/systemd) run. A process that refuses its configuration or
    /// input exits with code 78 (EX_CONFIG), which its supervisor does not restart.
    #[command(subcommand)]
    Service(service::Service),
    /// Equilibrium, linearisation and the observer bank with its checks.
    Design(design::Args),
    /// Simulate the reference scenario and write the sensor feed as canonical CSV.
    Simulate(simulate::Args),
    /// Run the observer bank and detection on a recorded CSV feed; print alarm events
    /// (--mcap: and write the run, with every statistic and threshold, to MCAP).
    Diagnose(diagnose::Args),
    /// Monte-Carlo evaluation: the paper's Table 4, magnitude sweeps, plain baseline.
    Evaluate(evaluate::Args),
    /// Thresholds from a healthy recording, with the statistics they rest on.
    Calibrate(calibrate::Args),
    /// Commission the detector on a healthy recording of a rig: identify the plant,
    /// choose the design, fit the transient model and the whitening poles, calibrate,
    /// validate on a held-out part (false alarms, margins, predicted smallest faults),
    /// fall back to a more robust detector where needed; writes DIR/rig.toml,
    /// DIR/calibration.toml and DIR/commissioning.html.
    Commission(commission::Args),
    /// Figures and report: the paper's Figs 3-7, Table 4 for both observer forms and the
    /// magnitude sweeps, as PNG, SVG, report.md and a self-contained report.html.
    Report(report::Args),
    /// Measure on this machine: the offline core, the pipeline's throughput, its latency
    /// and CPU beside the bus's floor, an idle pipeline, N pipelines side by side, commissioning.
    Bench(bench::Args),
    /// One process of the bus's floor that `bench` measures beside the pipeline.
    #[command(hide = true)]
    BenchFloor(floor::NodeArgs),
    /// Print the effective configuration (defaults merged with --config) as TOML.
    Config(ConfigArgs),
    /// A minimal Zenoh router (routing only) that bridges and remote readers connect to,
    /// for a fleet without `zenohd`; with `[fleet.tls]` in --config, TLS with client
    /// certificates and access control: each rig's bridge publishes only under its own
    /// key, desks read and send operator actions, nothing else passes.
    Router(tms_bridge::router::Args),
    /// Make a CA and certificates for a fleet: ca.pem, router.pem, rig-NAME.pem and
    /// desk-NAME.pem with their keys, named as the router's access control admits them
    /// (rig:NAME, desk:NAME, router); with an existing ca.pem and ca.key in --out, signs
    /// the new ones with that CA.
    FleetCerts(fleet_certs::Args),
}

#[derive(clap::Args, Debug)]
struct ConfigArgs {
    /// TOML configuration to merge over the defaults.
    #[arg(long)]
    config: Option<std::path::PathBuf>,
}

/// Logs to the journal, with their levels as priorities, when standard error is the
/// journal (a systemd unit: `JOURNAL_STREAM` names it); to standard error otherwise, as
/// for the processes `launcher start` runs, whose standard error is their log file.
fn init_logging() {
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let journal = stderr_is_journal()
        .then(tracing_journald::layer)
        .and_then(Result::ok);
    match journal {
        Some(layer) => tracing_subscriber::registry()
            .with(filter)
            .with(layer.with_syslog_identifier("tms-fdd".into()))
            .init(),
        // A child's stderr is its log file: colour codes only on a terminal.
        None => tracing_subscriber::fmt()
            .with_writer(std::io::stderr)
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .with_env_filter(filter)
            .init(),
    }
}

/// `JOURNAL_STREAM` is `device:inode` of the journal's stream, and it is our standard
/// error (not a log file a child inherited the variable into).
fn stderr_is_journal() -> bool {
    let Some(stream) = std::env::var_os("JOURNAL_STREAM") else {
        return false;
    };
    let Ok(st) = nix::sys::stat::fstat(std::io::stderr()) else {
        return false;
    };
    stream.to_string_lossy() == format!("{}:{}", st.st_dev, st.st_ino)
}

fn main() -> std::process::ExitCode {
    // Files this process and its children create (shared memory, alarm log, captures,
    // run dir) are the user's alone: never group- or world-writable.
    nix::sys::stat::umask(nix::sys::stat::Mode::from_bits_truncate(0o077));
    init_logging();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Start(a) => start::start(a),
        Command::Tail(a) => tail::tail(a),
        Command::Status(a) => status::status(a),
        Command::Stop(a) => stop::stop(a),
        Command::Alarms(a) => alarms::run(a),
        Command::Ack(a) => operator::request(&a, tms_bus_schema::operator_action::ACK, f64::NAN),
        Command::Shelve(a) => operator::shelve(a),
        Command::Unshelve(a) => {
            operator::request(&a, tms_bus_schema::operator_action::UNSHELVE, f64::NAN)
        }
        Command::OutOfService(a) => operator::request(
            &a,
            tms_bus_schema::operator_action::OUT_OF_SERVICE,
            f64::NAN,
        ),
        Command::InService(a) => {
            operator::request(&a, tms_bus_schema::operator_action::IN_SERVICE, f64::NAN)
        }
        Command::Record(a) => record::record(a),
        Command::Export(a) => record::export(a),
        Command::Service(s) => s.run(),
        Command::Router(a) => tms_bridge::router::run(a),
        Command::FleetCerts(a) => fleet_certs::run(a),
        Command::Design(a) => design::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Diagnose(a) => diagnose::run(a),
        Command::Evaluate(a) => evaluate::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Commission(a) => commission::run(a),
        Command::Report(a) => report::run(a),
        Command::Bench(a) => bench::run(a),
        Command::BenchFloor(a) => floor::node(a),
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
            if service::is_permanent(&e) {
                return std::process::ExitCode::from(tms_bus_schema::EXIT_PERMANENT);
            }
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The command line of every systemd unit parses with the launcher's own
    /// definitions, so a unit cannot drift from the flags; and systemd does not restart
    /// a process that refused its configuration.
    #[test]
    fn every_systemd_unit_runs_a_service_the_launcher_parses() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/systemd");
        let mut units = 0;
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if !name.ends_with(".service") {
                continue;
            }
            let text = std::fs::read_to_string(e.path()).unwrap();
            let exec = text
                .lines()
                .find_map(|l| l.strip_prefix("ExecStart="))
                .unwrap_or_else(|| panic!("{name}: no ExecStart"));
            let mut words = exec.split_whitespace();
            assert_eq!(words.next(), Some("/usr/local/bin/launcher"), "{name}");
            let argv = std::iter::once("launcher").chain(words.map(|w| match w {
                "%i" => "1",
                w => w,
            }));
            let cli = Cli::try_parse_from(argv)
                .unwrap_or_else(|e| panic!("{name}: ExecStart={exec}:\n{e}"));
            assert!(
                matches!(cli.command, Command::Service(_)),
                "{name}: not a `launcher service`"
            );
            assert!(
                text.lines().any(|l| l == "RestartPreventExitStatus=78"),
                "{name}: restarts a process that refused its configuration"
            );
            units += 1;
        }
        assert_eq!(units, 5);
    }

    fn round_trip(s: service::Service) {
        let argv = s.argv().unwrap();
        let back = Cli::try_parse_from(
            ["launcher", "service"]
                .into_iter()
                .map(String::from)
                .chain(argv),
        )
        .unwrap();
        match back.command {
            Command::Service(b) => assert_eq!(b, s),
            other => panic!("{other:?}"),
        }
    }

    /// What `launcher start` renders is what `launcher service` parses, for every process
    /// (the services test their own `Args` the same way).
    #[test]
    fn every_rendered_service_parses_back_into_the_same_value() {
        round_trip(service::Service::Recorder(record::RecordArgs {
            name: "rec".into(),
            out: Some("/tmp/capture.tmscap".into()),
            mcap: Some("/tmp/run.mcap".into()),
            count: Some(5),
            timeout: Some(1.5),
            handshake: true,
        }));
        round_trip(service::Service::Source(tms_replay::Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "s".into(),
                config: Some("/run/c.toml".into()),
            },
            input: None,
            scenario: tms_replay::ScenarioArgs {
                fault: Some(tms_replay::parse_fault("2").unwrap()),
                magnitude: Some(0.2),
                inject_at: Some(6.0),
                duration: Some(0.2),
                seed: Some(3),
                shape: Some("ramp:2".parse().unwrap()),
                also_fault: vec!["4:0.5@8".parse().unwrap()],
            },
            speed: tms_replay::Speed::Max,
            frame_s: tms_replay::Frame(0.004),
            not_before_ns: None,
            resume: false,
        }));
        round_trip(service::Service::Ingest(tms_ingest::Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "i".into(),
                config: None,
            },
            feed: Some("stdin".into()),
            resume: true,
        }));
        round_trip(service::Service::Worker(tms_uio_worker::Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "w".into(),
                config: None,
            },
            observer: 4,
            start_timeout_s: 30.0,
        }));
        round_trip(service::Service::Bridge(tms_bridge::Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "b".into(),
                config: Some("/etc/tms-fdd/config.toml".into()),
            },
            operator_log: Some("/run/operator-actions.jsonl".into()),
        }));
        round_trip(service::Service::View(tms_view::Args {
            pipeline: tms_bus_schema::process::PipelineArgs {
                name: "v".into(),
                config: Some("/etc/tms-fdd/config.toml".into()),
            },
        }));
    }
}
