use clap::Parser;

/// Real-sensor-feed source of the TMS diagnostics pipeline (normally started by `launcher start --feed`).
#[derive(Parser)]
#[command(name = "tms-ingest", version)]
struct Cli {
    #[command(flatten)]
    args: tms_ingest::Args,
}

fn main() -> std::process::ExitCode {
    match tms_ingest::run(Cli::parse().args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tms-ingest: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
